"""A summary of a stage that a TD wants at a glance (``charanim info``).

Works on any stage: a template, a fitted character, a motion asset, or a stage with no UsdSkel at all.
"""

from __future__ import annotations

import os

from charanim_usd.core.hierarchy import joint_depths
from charanim_usd.schemas.tokens import FIT_API, SCHEMA_TYPES
from charanim_usd.usd.skinning import diagnose_unbound, skel_bindings
from charanim_usd.usd.stage import open_stage

__all__ = ["summarize_stage", "format_summary"]


def _depth(parents) -> int:
    """Number of joint levels of a hierarchy (1 for a lone root, 0 for no joint)."""
    return int(joint_depths(parents).max()) + 1 if len(parents) else 0


def _animation_entry(prim) -> dict:
    from pxr import UsdSkel

    anim = UsdSkel.Animation(prim)
    samples = anim.GetRotationsAttr().GetTimeSamples() or anim.GetTranslationsAttr().GetTimeSamples()
    return {
        "path": str(prim.GetPath()),
        "joints": len(anim.GetJointsAttr().Get() or []),
        "samples": len(samples),
        "range": [samples[0], samples[-1]] if samples else None,
    }


def _skel_root_entry(stage, prim, file: str) -> dict:
    """One SkelRoot's skeletons and skinned meshes, from the UsdSkel reader's binding overview."""
    from pxr import UsdGeom

    entry = {"path": str(prim.GetPath()), "skeletons": [], "skinnedMeshes": []}
    for binding in skel_bindings(prim):
        entry["skeletons"].append(
            {
                "path": binding.skeleton,
                "joints": len(binding.parents),
                "depth": _depth(binding.parents),
                "animationSource": binding.animation_source,
            }
        )
        for path, influences, interpolation in binding.targets:
            mesh = UsdGeom.Mesh(stage.GetPrimAtPath(path))
            points = mesh.GetPointsAttr().Get() if mesh else None
            counts = mesh.GetFaceVertexCountsAttr().Get() if mesh else None
            entry["skinnedMeshes"].append(
                {
                    "path": path,
                    "skeleton": binding.skeleton,
                    "points": len(points or []),
                    "faces": len(counts or []),
                    "influencesPerPoint": influences,
                    "interpolation": interpolation,
                }
            )
    if not entry["skinnedMeshes"]:
        entry["problem"] = diagnose_unbound(stage, file, prim)
    return entry


def summarize_stage(path) -> dict:
    """Summarize a USD stage.

    Parameters
    ----------
    path : str or os.PathLike

    Returns
    -------
    dict
        JSON-ready: ``file``, ``upAxis``, ``metersPerUnit``, ``timeRange`` (start, end,
        timeCodesPerSecond), ``skelRoots`` (each with its skeletons: joint count, hierarchy depth,
        animation source; and its skinned meshes: points, faces, influences per point,
        interpolation), and ``charanimPrims`` (path and type of every charanim schema prim, and
        prims with CharanimFitAPI).

    Raises
    ------
    StageReadError
        When the file cannot be opened as USD.
    """
    from pxr import Usd, UsdGeom, UsdSkel

    stage = open_stage(path)
    info = {
        "file": os.fspath(path),
        "defaultPrim": str(stage.GetDefaultPrim().GetPath()) if stage.GetDefaultPrim() else None,
        "upAxis": str(UsdGeom.GetStageUpAxis(stage)),
        "metersPerUnit": float(UsdGeom.GetStageMetersPerUnit(stage)),
        "timeRange": None,
        "skelRoots": [],
        "animations": [],
        "charanimPrims": [],
    }
    if stage.HasAuthoredTimeCodeRange():
        info["timeRange"] = {
            "start": stage.GetStartTimeCode(),
            "end": stage.GetEndTimeCode(),
            "timeCodesPerSecond": stage.GetTimeCodesPerSecond(),
        }
    for prim in stage.Traverse(Usd.TraverseInstanceProxies()):
        type_name = str(prim.GetTypeName())
        if type_name in SCHEMA_TYPES:
            info["charanimPrims"].append({"path": str(prim.GetPath()), "type": type_name})
        if FIT_API in prim.GetAppliedSchemas():
            info["charanimPrims"].append({"path": str(prim.GetPath()), "type": FIT_API})
        if prim.IsA(UsdSkel.Animation):
            info["animations"].append(_animation_entry(prim))
        if prim.IsA(UsdSkel.Root):
            info["skelRoots"].append(_skel_root_entry(stage, prim, os.fspath(path)))
    return info


def format_summary(info: dict) -> str:
    """The human-readable form of :func:`summarize_stage`'s result."""
    lines = [info["file"]]
    lines.append(
        f"  up axis {info['upAxis']}, metersPerUnit {info['metersPerUnit']:g}"
        + (f", default prim {info['defaultPrim']}" if info["defaultPrim"] else "")
    )
    tr = info["timeRange"]
    if tr:
        lines.append(f"  time {tr['start']:g} to {tr['end']:g} at {tr['timeCodesPerSecond']:g} time codes/s")
    else:
        lines.append("  no authored time range")
    if not info["skelRoots"]:
        lines.append("  no SkelRoot")
    for root in info["skelRoots"]:
        lines.append(f"  SkelRoot {root['path']}")
        for skel in root["skeletons"]:
            anim = skel["animationSource"] or "none"
            lines.append(
                f"    Skeleton {skel['path']}: {skel['joints']} joints, depth {skel['depth']}, animation {anim}"
            )
        for mesh in root["skinnedMeshes"]:
            lines.append(
                f"    Mesh {mesh['path']}: {mesh['points']} points, {mesh['faces']} faces, "
                f"{mesh['influencesPerPoint']} influences per point ({mesh['interpolation']})"
            )
        if root.get("problem"):
            lines.append(f"    no skinning resolves: {root['problem'].split(': ', 1)[-1]}")
    for anim in info["animations"]:
        rng = f"{anim['range'][0]:g}-{anim['range'][1]:g}" if anim["range"] else "no samples"
        lines.append(
            f"  SkelAnimation {anim['path']}: {anim['joints']} joints, {anim['samples']} samples ({rng})"
        )
    if info["charanimPrims"]:
        for p in info["charanimPrims"]:
            lines.append(f"  {p['type']} {p['path']}")
    else:
        lines.append("  no charanim prims")
    return "\n".join(lines)
