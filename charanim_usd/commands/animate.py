"""``charanim animate``: retarget BVH motions onto a character and write an animated stage."""

from __future__ import annotations

import argparse

EPILOG = """\
example:
  charanim animate character.usda walk.bvh -o character_walk.usda
  charanim animate character.usda walk.bvh jump.bvh -o moves.usd --in-place --fps 30 --range 0:240

The output stage sublayers the input (relative path; the input is never modified; with several
motions it references the input's root prim when it has one) and adds a SkelAnimation
<SkelRoot>/CharanimMotion bound to the Skeleton (skel:animationSource). With several
motions each becomes a variant of the 'motion' variant set on the SkelRoot, named after its file.
timeCodesPerSecond = framesPerSecond = the (first) motion's rate or --fps, time codes from 0.
--range a:b keeps frames a..b-1 of each motion; --fps resamples (slerp rotations, lerp translations).
The map file format is described in 'charanim retarget-map --help'.
"""


def add_parser(subparsers, parents=()):
    """Register ``animate`` on ``subparsers``; sets ``func`` to :func:`run`."""
    p = subparsers.add_parser(
        "animate",
        parents=list(parents),
        help="retarget BVH motions onto a character and write an animated stage",
        description="Retarget BVH motions onto a UsdSkel character and write them as bound SkelAnimations.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("stage", metavar="STAGE", help="the character stage (not modified)")
    p.add_argument("motions", metavar="MOTION.bvh", nargs="+", help="one or more BVH files")
    p.add_argument(
        "-o", "--output", required=True, metavar="OUT.usd", help="stage to write (.usd, .usda, .usdc)"
    )
    p.add_argument("--map", dest="map_file", metavar="FILE", help="user joint map (JSON or YAML)")
    p.add_argument("--in-place", action="store_true", help="remove the root's horizontal travel")
    p.add_argument("--range", dest="frame_range", metavar="a:b", help="frames a..b-1 of each motion")
    p.add_argument("--fps", type=float, metavar="F", help="resample to F frames per second")
    p.add_argument("--skel-root", metavar="PATH", help="SkelRoot prim path when the stage has several")
    p.add_argument(
        "--up", choices=["auto", "y", "z"], default="auto", help="up axis of the BVH (default auto)"
    )
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    """Entry point of ``charanim animate``; returns 0 (errors raise CharanimError)."""
    from charanim_usd.layers.animation import animate_stage

    info = animate_stage(
        args.stage,
        args.motions,
        args.output,
        map_file=args.map_file,
        in_place=args.in_place,
        frame_range=args.frame_range,
        fps=args.fps,
        skel_root=args.skel_root,
        up=args.up,
    )
    if not getattr(args, "quiet", False):
        for m in info["motions"]:
            where = f" (variant {m['variant']})" if m["variant"] else ""
            print(
                f"{m['file']}{where}: {m['frames']} frames at {m['fps']:g} fps, {m['mapped']} joints mapped "
                f"({m['source_profile'] or 'user map'} -> {m['target_profile'] or 'user map'}), "
                f"hip ratio {m['hip_ratio']:.3g}"
            )
        print(
            f"wrote {info['out']}: {info['animation']}, {info['time_codes_per_second']:g} time codes per second"
        )
    return 0
