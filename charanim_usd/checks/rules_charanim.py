"""Rules on charanim's own prims: contour and silhouette loops, their correspondences, CharanimFitAPI.

The loops' orientation is judged "seen from the front" (see :mod:`charanim_usd.checks.loops`).
"""

from __future__ import annotations

import json
import math

import numpy as np

from charanim_usd.checks.findings import Finding, Rule
from charanim_usd.checks.loops import (
    contour_fit,
    contour_front_px,
    front_positions,
    loop_prims,
    loop_self_intersections,
    loop_signed_area,
    plane_basis,
)
from charanim_usd.errors import CharanimError
from charanim_usd.schemas.tokens import (
    ARC_LENGTH,
    CONTOUR,
    CONTOUR_INDICES,
    CONTOUR_PARAMETERS,
    CONTOUR_REL,
    CORRESPONDENCES,
    FIT_API,
    FIT_ATTRIBUTES,
    FIT_JOINTS,
    FIT_PARAMETERS,
    FIT_QUALITY,
    FIT_VERDICT,
    FIT_SILHOUETTE_IOU,
    FIT_THICKNESS_RATIOS,
    IMAGE_RESOLUTION,
    MESH_POINT_OFFSETS,
    MESHES,
    NAMES,
    PIXEL_TO_STAGE,
    POINTS_PX,
    SILHOUETTE,
    SILHOUETTE_POSITIONS,
    SILHOUETTE_REL,
    SOURCE_USER,
    SOURCES,
    VERTEX_INDICES,
)

__all__ = [
    "RULES",
    "rule_loops_closed",
    "rule_loops_ccw",
    "rule_loops_simple",
    "rule_contour_arrays",
    "rule_silhouette_indices",
    "rule_correspondences",
    "rule_fit_api",
]


def rule_loops_closed(ctx) -> list:
    """CharanimContour and CharanimSilhouette curves are closed loops.

    ``wrap`` = periodic (else usdview draws an open curve and the loop's last edge is lost),
    ``curveVertexCounts`` = [number of points] (one curve), at least 3 points; ``type`` = linear
    (warning otherwise: a cubic curve does not pass through the loop's points).
    """
    from pxr import UsdGeom

    out = []
    name = "charanim-loops-closed"
    for prim in loop_prims(ctx):
        where = str(prim.GetPath())
        curves = UsdGeom.BasisCurves(prim)
        n = len(ctx.points(prim))
        if n < 3:
            out.append(Finding(name, "error", where, f"'points' has {n} point(s); a loop needs at least 3"))
        wrap = curves.GetWrapAttr().Get()
        if wrap != UsdGeom.Tokens.periodic:
            out.append(
                Finding(
                    name, "error", where, f"wrap is '{wrap}': the loop is open; author wrap = \"periodic\""
                )
            )
        counts = ctx.get(prim, "curveVertexCounts")
        counts = [] if counts is None else [int(c) for c in counts]
        if counts != [n]:
            out.append(
                Finding(
                    name,
                    "error",
                    where,
                    f"curveVertexCounts is {counts[:5]}{'...' if len(counts) > 5 else ''}, "
                    f"expected [{n}] (one curve through all {n} points)",
                )
            )
        ctype = curves.GetTypeAttr().Get()
        if ctype != UsdGeom.Tokens.linear:
            out.append(Finding(name, "warning", where, f"type is '{ctype}', expected 'linear'"))
    return out


def rule_loops_ccw(ctx) -> list:
    """Contour and silhouette loops are counter-clockwise seen from the front.

    The contour's ``charanim:pointsPx`` mapped by ``charanim:pixelToStage`` (front view, y up) must
    have a positive shoelace area, and every loop's points projected into its scope's front view
    (module doc) too.
    """
    out = []
    name = "charanim-loops-ccw"
    for prim in loop_prims(ctx):
        where = str(prim.GetPath())
        if prim.GetTypeName() == CONTOUR:
            front_px = contour_front_px(ctx, prim)
            if front_px is not None and len(front_px) >= 3:
                out.extend(_clockwise(name, where, POINTS_PX, front_px, f"after {PIXEL_TO_STAGE}, y up"))
        got = front_positions(ctx, prim)
        if got is None:
            continue
        pos, how = got
        if pos is None:
            out.append(Finding(name, "info", where, f"orientation not checked: {how}"))
            continue
        out.extend(_clockwise(name, where, "'points' loop", pos, f"in the {how}"))
    return out


def _clockwise(name: str, where: str, what: str, front, frame: str) -> list:
    """An error of rule ``name`` when a loop's front-view signed area is not positive.

    Parameters
    ----------
    name : str
        The rule's name.
    where : str
        Prim path.
    what : str
        The loop named in the message.
    front : ndarray, shape (n, 2)
        The loop's points in a front view, y up.
    frame : str
        The front view named in the message.
    """
    area = loop_signed_area(front)
    if area > 0:
        return []
    message = f"{what} is clockwise seen from the front (signed area {area:.4g} {frame}; expected > 0)"
    return [Finding(name, "error", where, message)]


def rule_loops_simple(ctx) -> list:
    """Contour and silhouette loops do not intersect themselves.

    Points are taken to the front view (module doc; their plane of best fit without a contour to
    define it); non-adjacent segments that cross properly
    are an error, segments that only touch (a repeated vertex, a vertex on another segment) a
    warning.
    """
    out = []
    name = "charanim-loops-simple"
    for prim in loop_prims(ctx):
        pts = ctx.points(prim)
        if len(pts) < 4 or not np.isfinite(pts).all():
            continue
        got = front_positions(ctx, prim)
        if got is not None and got[0] is not None and ctx.front_frame(prim) is not None:
            flat = got[0]
        else:
            c, u, v, _, _ = plane_basis(pts)
            flat = np.c_[(pts - c) @ u, (pts - c) @ v]
        crossings, touchings = loop_self_intersections(flat)
        where = str(prim.GetPath())
        if crossings:
            pairs = ", ".join(f"{i}-{j}" for i, j in crossings[:5])
            out.append(
                Finding(
                    name,
                    "error",
                    where,
                    f"the loop crosses itself: segments {pairs}{' ...' if len(crossings) > 5 else ''} "
                    f"(segment i joins point i to i+1)",
                )
            )
        if touchings:
            pairs = ", ".join(f"{i}-{j}" for i, j in touchings[:5])
            out.append(
                Finding(
                    name,
                    "warning",
                    where,
                    f"the loop touches itself: segments {pairs}{' ...' if len(touchings) > 5 else ''}",
                )
            )
    return out


def rule_contour_arrays(ctx) -> list:
    """CharanimContour arrays agree: one pixel position and one arc length per point.

    Arc lengths start at 0 and increase strictly within [0, 1); ``charanim:imageResolution`` is
    positive; ``charanim:pixelToStage`` is an invertible 2D map that takes ``pointsPx`` onto
    ``points`` (affine fit residual <= 1e-3 of the loop's size).
    """
    out = []
    name = "charanim-contour-arrays"
    for prim in ctx.of_type(CONTOUR):
        where = str(prim.GetPath())
        n = len(ctx.points(prim))
        px = ctx.get(prim, POINTS_PX)
        if px is None:
            out.append(
                Finding(
                    name,
                    "warning",
                    where,
                    f"{POINTS_PX} is not authored (cannot check the fit against the image)",
                )
            )
        elif len(px) != n:
            out.append(Finding(name, "error", where, f"{POINTS_PX} has {len(px)} entries for {n} points"))
        u = ctx.get(prim, ARC_LENGTH)
        if u is not None:
            u = np.asarray(u, dtype=np.float64)
            if len(u) != n:
                out.append(Finding(name, "error", where, f"{ARC_LENGTH} has {len(u)} entries for {n} points"))
            elif n:
                if not np.isfinite(u).all() or u.min() < 0 or u.max() >= 1:
                    out.append(
                        Finding(name, "error", where, f"{ARC_LENGTH} values must be finite and in [0, 1)")
                    )
                elif abs(u[0]) > 1e-6:
                    out.append(
                        Finding(
                            name,
                            "error",
                            where,
                            f"{ARC_LENGTH} starts at {u[0]:.6g}, expected 0 (point 0)",
                        )
                    )
                if np.isfinite(u).all() and (np.diff(u) <= 0).any():
                    k = int(np.flatnonzero(np.diff(u) <= 0)[0])
                    out.append(
                        Finding(
                            name,
                            "error",
                            where,
                            f"{ARC_LENGTH} does not increase at point {k + 1} ({u[k]:.6g} -> {u[k + 1]:.6g})",
                        )
                    )
        res = ctx.get(prim, IMAGE_RESOLUTION)
        if res is not None and not (int(res[0]) > 0 and int(res[1]) > 0):
            out.append(
                Finding(name, "error", where, f"{IMAGE_RESOLUTION} is {tuple(res)}, expected positive")
            )
        m = ctx.get(prim, PIXEL_TO_STAGE)
        if m is not None:
            m = np.array(m, dtype=np.float64).reshape(3, 3)
            det = float(np.linalg.det(m[:2, :2]))
            if not np.isfinite(m).all() or abs(det) < 1e-300:
                out.append(Finding(name, "error", where, f"{PIXEL_TO_STAGE} is not invertible"))
            elif px is not None and len(px) == n:
                fit = contour_fit(ctx, prim)
                if fit is not None and not fit[1] <= 1e-3:
                    out.append(
                        Finding(
                            name,
                            "error",
                            where,
                            f"'points' are not {POINTS_PX} mapped by {PIXEL_TO_STAGE} "
                            f"(an affine fit misses by {fit[1]:.3g} of the loop's size; points "
                            "reordered or edited without the pixels?)",
                        )
                    )
    return out


def _mesh_targets(prim, rel_name):
    rel = prim.GetRelationship(rel_name)
    return list(rel.GetForwardedTargets()) if rel else []


def rule_silhouette_indices(ctx) -> list:
    """CharanimSilhouette indices are in range of the meshes they index.

    ``charanim:meshes`` targets Mesh prims; ``charanim:meshPointOffsets`` has one entry per target,
    the running count of their points (0, n0, n0+n1, ...); every ``charanim:vertexIndices`` value
    is in [0, total points); one index per loop point.
    """
    from pxr import UsdGeom

    out = []
    name = "charanim-silhouette-indices"
    for prim in ctx.of_type(SILHOUETTE):
        where = str(prim.GetPath())
        targets = _mesh_targets(prim, MESHES)
        counts = []
        if not targets:
            out.append(Finding(name, "error", where, f"{MESHES} targets no mesh"))
        for t in targets:
            mesh = ctx.stage.GetPrimAtPath(t)
            if not mesh or not mesh.IsA(UsdGeom.Mesh):
                out.append(
                    Finding(
                        name,
                        "error",
                        where,
                        f"{MESHES} target {t} is {'missing' if not mesh else 'a ' + mesh.GetTypeName()}, not a Mesh",
                    )
                )
                counts = None
                break
            counts.append(len(ctx.points(mesh)))
        idx = ctx.get(prim, VERTEX_INDICES)
        if idx is None:
            out.append(Finding(name, "error", where, f"{VERTEX_INDICES} is not authored"))
            continue
        idx = np.asarray(idx, dtype=np.int64)
        n = len(ctx.points(prim))
        if len(idx) != n:
            out.append(
                Finding(name, "error", where, f"{VERTEX_INDICES} has {len(idx)} entries for {n} points")
            )
        if not counts:
            continue
        expected = np.r_[0, np.cumsum(counts)[:-1]].astype(np.int64)
        offsets = ctx.get(prim, MESH_POINT_OFFSETS)
        if offsets is None:
            if len(counts) > 1:
                out.append(
                    Finding(
                        name,
                        "error",
                        where,
                        f"{MESH_POINT_OFFSETS} is not authored for {len(counts)} meshes",
                    )
                )
        elif np.asarray(offsets, dtype=np.int64).tolist() != expected.tolist():
            out.append(
                Finding(
                    name,
                    "error",
                    where,
                    f"{MESH_POINT_OFFSETS} is {list(offsets)[:6]}, expected {expected.tolist()[:6]} "
                    f"(running point counts of the {MESHES} targets)",
                )
            )
        total = int(sum(counts))
        bad = np.flatnonzero((idx < 0) | (idx >= total))
        if len(bad):
            out.append(
                Finding(
                    name,
                    "error",
                    where,
                    f"{len(bad)} {VERTEX_INDICES} out of range [0, {total}): "
                    f"loop position {int(bad[0])} has {int(idx[bad[0]])}",
                )
            )
    return out


def rule_correspondences(ctx) -> list:
    """CharanimCorrespondences are consistent and cyclically increasing on both loops.

    ``charanim:contour`` targets one CharanimContour, ``charanim:silhouette`` one
    CharanimSilhouette; ``charanim:contourParameters``, ``charanim:contourIndices``,
    ``charanim:sources`` and ``charanim:names`` (where authored) have one entry per silhouette
    position; contour indices are -1 or a contour point; the pairs pass
    ``Correspondences.validate`` (positions in range, parameters in [0, 1), cyclic on both loops).
    """
    from charanim_usd.fit.correspondence import Correspondences

    out = []
    name = "charanim-correspondences"
    for prim in ctx.of_type(CORRESPONDENCES):
        where = str(prim.GetPath())
        loops = {}
        for rel_name, type_name in ((CONTOUR_REL, CONTOUR), (SILHOUETTE_REL, SILHOUETTE)):
            targets = _mesh_targets(prim, rel_name)
            target = ctx.stage.GetPrimAtPath(targets[0]) if len(targets) == 1 else None
            if len(targets) != 1:
                out.append(
                    Finding(
                        name, "error", where, f"{rel_name} has {len(targets)} targets, expected 1 {type_name}"
                    )
                )
            elif not target or target.GetTypeName() != type_name:
                got = "a missing prim" if not target else f"a {target.GetTypeName() or 'typeless'} prim"
                out.append(
                    Finding(
                        name, "error", where, f"{rel_name} targets {targets[0]}, {got}, not a {type_name}"
                    )
                )
            else:
                loops[type_name] = target
        sil_pos = ctx.get(prim, SILHOUETTE_POSITIONS)
        contour_u = ctx.get(prim, CONTOUR_PARAMETERS)
        if sil_pos is None or contour_u is None:
            out.append(
                Finding(
                    name,
                    "error",
                    where,
                    f"{SILHOUETTE_POSITIONS} and {CONTOUR_PARAMETERS} must both be authored",
                )
            )
            continue
        m = len(sil_pos)
        arrays = {CONTOUR_PARAMETERS: contour_u}
        for opt in (CONTOUR_INDICES, SOURCES, NAMES):
            value = ctx.get(prim, opt)
            if value is not None:
                arrays[opt] = value
        short = False
        for key, value in arrays.items():
            if len(value) != m:
                out.append(
                    Finding(
                        name, "error", where, f"{key} has {len(value)} entries for {m} silhouette positions"
                    )
                )
                short = True
        if short:
            continue
        if CONTOUR in loops and CONTOUR_INDICES in arrays:
            ci = np.asarray(arrays[CONTOUR_INDICES], dtype=np.int64)
            nc = len(ctx.points(loops[CONTOUR]))
            bad = np.flatnonzero((ci < -1) | (ci >= nc))
            if len(bad):
                out.append(
                    Finding(
                        name,
                        "error",
                        where,
                        f"{CONTOUR_INDICES}: pair {int(bad[0])} has {int(ci[bad[0]])}, "
                        f"expected -1 or a contour point in [0, {nc})",
                    )
                )
        if SILHOUETTE not in loops:
            continue
        sil_prim = loops[SILHOUETTE]
        idx = ctx.get(sil_prim, VERTEX_INDICES)
        n_sil = len(idx) if idx is not None else len(ctx.points(sil_prim))
        corr = Correspondences(
            sil_pos=np.asarray(sil_pos, dtype=np.int64),
            contour_u=np.asarray(contour_u, dtype=np.float64),
            source=[str(s) for s in arrays.get(SOURCES, [SOURCE_USER] * m)],
            names=[str(s) for s in arrays.get(NAMES, [""] * m)],
        )
        try:
            corr.validate(n_sil)
        except CharanimError as exc:
            out.append(
                Finding(
                    name, "error", where, f"{exc} (silhouette loop {sil_prim.GetPath()} of {n_sil} vertices)"
                )
            )
    return out


def _quality_findings(name: str, where: str, verdict, quality) -> list:
    """``charanim:fit:quality`` is a JSON object whose verdict is ``charanim:fit:verdict``."""
    if quality is None:
        return []
    try:
        data = json.loads(quality)
        if not isinstance(data, dict):
            raise ValueError("not an object")
    except ValueError as exc:
        return [Finding(name, "error", where, f"{FIT_QUALITY} is not a JSON object ({exc})")]
    if data.get("verdict") != verdict:
        return [
            Finding(
                name,
                "error",
                where,
                f"{FIT_QUALITY} says verdict {data.get('verdict')!r} but {FIT_VERDICT} is {verdict!r}",
            )
        ]
    return []


def rule_fit_api(ctx) -> list:
    """CharanimFitAPI attributes are present and sane.

    Applied to a SkelRoot; template, image, parameters (a JSON object), version, silhouetteIoU
    (finite, in [0, 1]), joints and thicknessRatios (one finite positive ratio per joint) authored;
    ``charanim:fit:joints`` are the joints of the SkelRoot's skeleton, in its order.
    """
    from pxr import UsdSkel

    from charanim_usd.usd.skinning import bound_skeleton_joints

    out = []
    name = "charanim-fit-api"
    for prim in ctx.prims:
        if FIT_API not in prim.GetAppliedSchemas():
            continue
        where = str(prim.GetPath())
        if not prim.IsA(UsdSkel.Root):
            out.append(
                Finding(
                    name,
                    "warning",
                    where,
                    f"{FIT_API} is applied to a {prim.GetTypeName() or 'typeless'} prim, expected a SkelRoot",
                )
            )
        values = {}
        for attr in FIT_ATTRIBUTES:
            value = ctx.get(prim, attr)
            if value is None and attr not in (FIT_VERDICT, FIT_QUALITY):  # the gate's: optional
                out.append(Finding(name, "error", where, f"{attr} is not authored"))
            values[attr] = value
        out.extend(_quality_findings(name, where, values[FIT_VERDICT], values[FIT_QUALITY]))
        if values[FIT_PARAMETERS] is not None:
            try:
                params = json.loads(values[FIT_PARAMETERS])
                if not isinstance(params, dict):
                    raise ValueError("not an object")
            except ValueError as exc:
                out.append(Finding(name, "error", where, f"{FIT_PARAMETERS} is not a JSON object ({exc})"))
        iou = values[FIT_SILHOUETTE_IOU]
        if iou is not None and not (math.isfinite(iou) and 0.0 <= iou <= 1.0):
            out.append(Finding(name, "error", where, f"{FIT_SILHOUETTE_IOU} is {iou!r}, expected in [0, 1]"))
        joints = [str(j) for j in values[FIT_JOINTS]] if values[FIT_JOINTS] is not None else None
        ratios = values[FIT_THICKNESS_RATIOS]
        if ratios is not None:
            r = np.asarray(ratios, dtype=np.float64)
            bad = np.flatnonzero(~(np.isfinite(r) & (r > 0)))
            if len(bad):
                out.append(
                    Finding(
                        name,
                        "error",
                        where,
                        f"{FIT_THICKNESS_RATIOS}: {len(bad)} value(s) not finite and positive "
                        f"(joint {int(bad[0])}: {r[bad[0]]!r})",
                    )
                )
            if joints is not None and len(r) != len(joints):
                out.append(
                    Finding(
                        name,
                        "error",
                        where,
                        f"{FIT_THICKNESS_RATIOS} has {len(r)} values for {len(joints)} {FIT_JOINTS}",
                    )
                )
        if joints is not None and prim.IsA(UsdSkel.Root):
            skeletons = bound_skeleton_joints(prim)
            if skeletons and not any(len(s) == len(joints) for s in skeletons):
                out.append(
                    Finding(
                        name,
                        "error",
                        where,
                        f"{FIT_JOINTS} has {len(joints)} joints, the skeleton has "
                        f"{' / '.join(str(len(s)) for s in skeletons)}",
                    )
                )
            elif skeletons and joints not in skeletons:
                out.append(
                    Finding(
                        name,
                        "warning",
                        where,
                        f"{FIT_JOINTS} are not the skeleton's joints in skeleton order",
                    )
                )
    return out


RULES = [
    Rule("charanim-loops-closed", rule_loops_closed),
    Rule("charanim-loops-ccw", rule_loops_ccw),
    Rule("charanim-loops-simple", rule_loops_simple),
    Rule("charanim-contour-arrays", rule_contour_arrays),
    Rule("charanim-silhouette-indices", rule_silhouette_indices),
    Rule("charanim-correspondences", rule_correspondences),
    Rule("charanim-fit-api", rule_fit_api),
]
