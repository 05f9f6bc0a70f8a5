"""``charanim bvh2usd``: convert a BVH motion to a USD stage with a bound UsdSkel animation."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from charanim_usd.errors import CharanimError

#: Metres per unit of the ``--units`` choices.
UNITS = {"cm": 0.01, "m": 1.0, "inch": 0.0254}
#: Prim paths of the stage written.
SKEL_ROOT_PATH = "/Motion"
SKELETON_PATH = "/Motion/Skeleton"
ANIMATION_PATH = "/Motion/Animation"
#: Custom attribute of the Skeleton: the position mode used for each joint ("" without position channels).
POSITION_MODES_ATTR = "charanim:bvhPositionModes"
#: customData key of the Skeleton: the BVH file converted.
SOURCE_BVH_KEY = "charanim:sourceBvh"

EPILOG = """\
example:
  charanim bvh2usd walk.bvh -o walk.usdc --units cm
  charanim bvh2usd tpose.bvh -o tpose.usda --up z --scale 10 --position-mode auto

The stage has upAxis Y, metersPerUnit from --units (default cm; with --scale S every length is
multiplied by S and the result is taken as centimetres), timeCodesPerSecond = framesPerSecond =
1 / Frame Time, time codes 0 .. frames-1. A Z-up motion (--up z) is turned to Y up.
Prims: SkelRoot /Motion, Skeleton /Motion/Skeleton (original joint names in the custom attribute
charanim:bvhJointNames), SkelAnimation /Motion/Animation bound with skel:animationSource.
"""


def add_parser(subparsers, parents=()):
    """Register ``bvh2usd`` on ``subparsers``; sets ``func`` to :func:`run`."""
    p = subparsers.add_parser(
        "bvh2usd",
        parents=list(parents),
        help="convert a BVH motion to a USD stage (SkelRoot, Skeleton, bound SkelAnimation)",
        description="Convert a BVH motion capture file to a USD stage with a UsdSkel Skeleton and a bound SkelAnimation.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("bvh", metavar="MOTION.bvh", help="BVH file to convert")
    p.add_argument(
        "-o", "--output", required=True, metavar="OUT.usd", help="stage to write (.usd, .usdc or .usda)"
    )
    size = p.add_mutually_exclusive_group()
    size.add_argument(
        "--scale", type=float, metavar="S", help="multiply every length by S (result in centimetres)"
    )
    size.add_argument(
        "--units", choices=sorted(UNITS), default=None, help="unit of the BVH lengths (default cm)"
    )
    p.add_argument("--up", choices=["y", "z"], default="y", help="up axis of the BVH (default y)")
    p.add_argument(
        "--position-mode",
        choices=["auto", "replace", "delta"],
        default="auto",
        help="position channels replace OFFSET or add to it (default auto: decided per joint)",
    )
    p.set_defaults(func=run)
    return p


def frames_per_second(frame_time: float) -> float:
    """``1 / frame_time``, snapped to the nearest integer when within 0.1 % (0.0083333 -> 120)."""
    fps = 1.0 / frame_time
    r = round(fps)
    return float(r) if r > 0 and abs(fps - r) <= 1e-3 * fps else fps


def convert(bvh_path, out_path, scale=None, units=None, up="y", position_mode="auto") -> dict:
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

    from charanim_usd.anim.bvh import read_bvh, to_stage_space
    from charanim_usd.usd.skel_writer import (
        bind_animation,
        make_joint_paths,
        set_stage_timing,
        write_animation,
        write_skeleton,
    )
    from charanim_usd.usd.stage import save_layer

    out = Path(out_path)
    if out.suffix not in (".usd", ".usda", ".usdc"):
        raise CharanimError(f"{out}: output must end in .usd, .usda or .usdc")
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


def run(args) -> int:
    """Entry point of ``charanim bvh2usd``; returns 0 (errors raise :class:`CharanimError`)."""
    info = convert(
        args.bvh,
        args.output,
        scale=args.scale,
        units=args.units,
        up=args.up,
        position_mode=args.position_mode,
    )
    if not getattr(args, "quiet", False):
        print(
            f"wrote {args.output}: {info['joints']} joints, {info['frames']} frames at {info['fps']:g} fps; "
            f"{info['summary']}"
        )
    return 0
