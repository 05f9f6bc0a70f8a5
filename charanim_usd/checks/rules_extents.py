"""Rules on what usdview and renderers read to frame and play a stage: extents and the time range."""

from __future__ import annotations

import math

import numpy as np

from charanim_usd.checks.findings import Finding, Rule

__all__ = ["RULES", "rule_extents", "rule_time_range"]


def rule_extents(ctx) -> list:
    """Gprims and PointInstancers author a well-formed extent that bounds them.

    usdview and renderers frame and cull with ``extent``: every Gprim (Mesh, BasisCurves, Points,
    Nurbs..., implicit shapes) and PointInstancer must author one (error; a warning for a skinned
    mesh bound to a skeleton, whose bounds UsdSkel derives from the SkelRoot), with min <= max, finite,
    containing ``UsdGeom.Boundable.ComputeExtentFromPlugins`` at the earliest time (1e-4 of its size).
    A SkelRoot with skinned meshes and no ``extentsHint`` is reported as info (UsdSkel then computes
    the animated bounds itself, more slowly).
    """
    from pxr import UsdGeom, UsdSkel

    out = []
    name = "extents"
    for prim in ctx.prims:
        if prim.IsA(UsdSkel.Root):
            if not UsdGeom.ModelAPI(prim).GetExtentsHintAttr().HasAuthoredValue() and _root_has_skinned(prim):
                out.append(
                    Finding(
                        name,
                        "info",
                        str(prim.GetPath()),
                        "no extentsHint on this SkelRoot (UsdGeom.BBoxCache computes the skinned bounds)",
                    )
                )
            continue
        if not (prim.IsA(UsdGeom.Gprim) or prim.IsA(UsdGeom.PointInstancer)):
            continue
        where = str(prim.GetPath())
        boundable = UsdGeom.Boundable(prim)
        attr = boundable.GetExtentAttr()
        if not attr.HasAuthoredValue():
            if (
                prim.HasAttribute("primvars:skel:jointIndices")
                and UsdSkel.BindingAPI(prim).GetInheritedSkeleton()
            ):
                out.append(
                    Finding(
                        name,
                        "warning",
                        where,
                        f"skinned {prim.GetTypeName()} has no authored extent (UsdSkel bounds the "
                        "SkelRoot from the skeleton padded by the rest extents; author it with "
                        "UsdGeom.Boundable.ComputeExtentFromPlugins)",
                    )
                )
            else:
                out.append(
                    Finding(
                        name,
                        "error",
                        where,
                        f"{prim.GetTypeName()} has no authored extent (usdview and renderers need it to "
                        "frame and cull; compute it with UsdGeom.Boundable.ComputeExtentFromPlugins)",
                    )
                )
            continue
        ext = attr.Get(ctx.earliest)
        ext = np.asarray(ext if ext is not None else [], dtype=np.float64).reshape(-1, 3)
        if ext.shape != (2, 3) or not np.isfinite(ext).all() or (ext[0] > ext[1]).any():
            out.append(
                Finding(name, "error", where, f"extent is malformed: {ext.tolist()} (expected [min, max])")
            )
            continue
        computed = UsdGeom.Boundable.ComputeExtentFromPlugins(boundable, ctx.earliest)
        if computed is None or len(computed) != 2:
            continue
        comp = np.asarray(computed, dtype=np.float64).reshape(2, 3)
        if not np.isfinite(comp).all():
            continue
        tol = 1e-4 * max(float(np.ptp(comp, axis=0).max()), 1e-9)
        if (comp[0] < ext[0] - tol).any() or (comp[1] > ext[1] + tol).any():
            out.append(
                Finding(
                    name,
                    "error",
                    where,
                    f"authored extent {np.round(ext, 6).tolist()} does not contain the prim's computed "
                    f"extent {np.round(comp, 6).tolist()} (stale extent?)",
                )
            )
    return out


def _root_has_skinned(root_prim) -> bool:
    from pxr import Usd

    return any(p.HasAttribute("primvars:skel:jointIndices") for p in Usd.PrimRange(root_prim))


def rule_time_range(ctx) -> list:
    """The stage's time metadata covers the SkelAnimation samples.

    With time samples on any SkelAnimation (translations, rotations, scales, blendShapeWeights):
    startTimeCode/endTimeCode authored and covering the samples (error; usdview plays only that
    range), timeCodesPerSecond authored (warning; it defaults to 24), framesPerSecond, where
    authored, equal to timeCodesPerSecond (warning: playback would skip or repeat samples).
    """
    from pxr import UsdSkel

    out = []
    name = "time-range"
    lo, hi, where = math.inf, -math.inf, None
    for prim in ctx.prims:
        if not prim.IsA(UsdSkel.Animation):
            continue
        anim = UsdSkel.Animation(prim)
        for attr in (
            anim.GetTranslationsAttr(),
            anim.GetRotationsAttr(),
            anim.GetScalesAttr(),
            anim.GetBlendShapeWeightsAttr(),
        ):
            times = attr.GetTimeSamples() if attr else []
            if times:
                if times[0] < lo:
                    lo = times[0]
                    where = where or str(prim.GetPath())
                hi = max(hi, times[-1])
                where = where or str(prim.GetPath())
    if where is None:
        return out
    stage, layer = ctx.stage, ctx.stage.GetRootLayer()
    if not stage.HasAuthoredTimeCodeRange():
        out.append(
            Finding(
                name,
                "error",
                "/",
                f"SkelAnimation samples span {lo:g}..{hi:g} (e.g. {where}) but the stage authors no "
                "startTimeCode/endTimeCode",
            )
        )
    else:
        start, end = stage.GetStartTimeCode(), stage.GetEndTimeCode()
        if start > end:
            out.append(Finding(name, "error", "/", f"startTimeCode {start:g} is after endTimeCode {end:g}"))
        elif lo < start or hi > end:
            out.append(
                Finding(
                    name,
                    "error",
                    "/",
                    f"SkelAnimation samples span {lo:g}..{hi:g} (e.g. {where}), outside the stage's "
                    f"time range {start:g}..{end:g}",
                )
            )
    if not layer.HasTimeCodesPerSecond():
        out.append(
            Finding(
                name,
                "warning",
                "/",
                "timeCodesPerSecond is not authored on the root layer (it defaults to 24)",
            )
        )
    if layer.HasFramesPerSecond() and layer.framesPerSecond != stage.GetTimeCodesPerSecond():
        out.append(
            Finding(
                name,
                "warning",
                "/",
                f"framesPerSecond {layer.framesPerSecond:g} differs from timeCodesPerSecond "
                f"{stage.GetTimeCodesPerSecond():g}",
            )
        )
    return out


RULES = [Rule("extents", rule_extents), Rule("time-range", rule_time_range)]
