"""The stage of one BVH motion (``charanim bvh2usd``): a SkelRoot with its Skeleton and a bound
SkelAnimation, in the BVH's units, Y up, one time code per frame.

The layer stands alone (it is not over a template): it is how a motion is looked at, checked or handed
to another tool before it is retargeted.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from charanim_usd.errors import CharanimError

__all__ = ["UNITS", "SKEL_ROOT_PATH", "SKELETON_PATH", "ANIMATION_PATH", "convert_bvh"]

#: Metres per unit of the ``--units`` choices.
UNITS = {"cm": 0.01, "m": 1.0, "inch": 0.0254}
#: Prim paths of the stage written.
SKEL_ROOT_PATH = "/Motion"
SKELETON_PATH = "/Motion/Skeleton"
ANIMATION_PATH = "/Motion/Animation"


def convert_bvh(bvh_path, out_path, scale=None, units=None, up="y", position_mode="auto") -> dict:
    """Read ``bvh_path`` and write the stage ``out_path`` atomically.

    Parameters
    ----------
    bvh_path, out_path : str or path-like
    scale : float, optional
        Length multiplier (the stage is then in centimetres); exclusive with ``units``.
    units : {"cm", "m", "inch"}, optional
        Unit of the BVH lengths (default cm), written as ``metersPerUnit``.
    up : {"y", "z"}
        Up axis of the BVH.
    position_mode : {"auto", "replace", "delta"}

    Returns
    -------
    dict
        ``joints``, ``frames``, ``fps``, ``meters_per_unit``, ``position_modes`` (list per joint),
        ``summary`` (one line).

    Raises
    ------
    BVHParseError
        The BVH is malformed.
    CharanimError
        Bad output path or options.
    """
    from pxr import Sdf, Usd, UsdGeom, UsdSkel, Vt

    from charanim_usd.anim.bvh import frames_per_second, read_bvh, to_stage_space
    from charanim_usd.usd.skel_writer import (
        POSITION_MODES_ATTR,
        SOURCE_BVH_KEY,
        bind_animation,
        make_joint_paths,
        set_stage_timing,
        write_animation,
        write_skeleton,
    )
    from charanim_usd.usd.guard import guard_stage_outputs
    from charanim_usd.usd.stage import save_layer

    out = Path(out_path)
    if out.suffix not in (".usd", ".usda", ".usdc"):
        raise CharanimError(f"{out}: output must end in .usd, .usda or .usdc")
    guard_stage_outputs([("-o", out)], inputs=[bvh_path])
    if scale is not None and units is not None:
        raise CharanimError("--scale and --units are exclusive")
    if scale is not None:
        if not (math.isfinite(scale) and scale > 0):
            raise CharanimError(f"--scale must be a positive number, got {scale}")
        mpu = UNITS["cm"]
    else:
        scale = 1.0
        mpu = UNITS[units or "cm"]

    motion = read_bvh(bvh_path, position_mode=position_mode)
    if motion.num_frames == 0:
        raise CharanimError(f"{bvh_path}: the motion has no frames")
    sk = to_stage_space(motion, scale=scale, up_axis=up)
    for values in (sk.translations, sk.bind, sk.rest):
        if not (np.isfinite(values).all() and np.abs(values).max(initial=0.0) < 1e30):
            raise CharanimError(
                f"{bvh_path}: lengths reach {np.abs(values).max():.3g} once scaled; "
                "beyond what a float stage holds (check --scale and the file's values)"
            )
    joints = make_joint_paths(motion.joint_names, motion.parents)
    fps = frames_per_second(motion.frame_time)

    stage = Usd.Stage.CreateInMemory(out.name)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    set_stage_timing(stage, fps, 0, motion.num_frames - 1)
    root = UsdSkel.Root.Define(stage, SKEL_ROOT_PATH)
    stage.SetDefaultPrim(root.GetPrim())
    skel = write_skeleton(stage, SKELETON_PATH, joints, sk.bind, sk.rest, joint_names=motion.joint_names)
    prim = skel.GetPrim()
    modes = prim.CreateAttribute(POSITION_MODES_ATTR, Sdf.ValueTypeNames.StringArray, custom=True)
    modes.Set(Vt.StringArray([m or "" for m in motion.position_modes]))
    prim.SetCustomDataByKey(SOURCE_BVH_KEY, str(bvh_path))
    write_animation(stage, ANIMATION_PATH, joints, sk.translations, sk.rotations)
    bind_animation(skel, ANIMATION_PATH)
    save_layer(stage.GetRootLayer(), out)
    return {
        "joints": motion.num_joints,
        "frames": motion.num_frames,
        "fps": fps,
        "meters_per_unit": mpu,
        "position_modes": list(motion.position_modes),
        "summary": motion.position_mode_summary(),
    }
