"""``charanim bvh2usd``: convert a BVH motion to a USD stage with a bound UsdSkel animation."""

from __future__ import annotations

import argparse

from charanim_usd.layers.motion import UNITS, convert_bvh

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


def run(args) -> int:
    """Entry point of ``charanim bvh2usd``; returns 0 (errors raise :class:`CharanimError`)."""
    info = convert_bvh(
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
