"""``charanim preview STAGE -o preview.png [--frames ...] [--gif preview.gif] [--size WxH] [--turntable N]``.

Renders the character headless (OpenGL on EGL, Mesa's software rasterizer when there is no GPU):
a contact sheet of the rest pose from the front, side and back and a few frames of each motion,
and optionally an animated GIF of a motion. See :mod:`charanim_usd.preview`.
"""

from __future__ import annotations

import argparse

from charanim_usd.preview import DEFAULT_SIZE, parse_frames, parse_size, render_preview

__all__ = ["add_parser", "run"]


def _argument_type(parse):
    """An argparse ``type`` that runs ``parse`` and reports its ValueError as a usage error."""

    def convert(text):
        try:
            return parse(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    return convert


def add_parser(sub, parents):
    p = sub.add_parser(
        "preview",
        parents=parents,
        help="render a contact sheet (and a GIF) of a character, headless",
        description="Render the textured character of a stage without a GPU or a display: a contact sheet "
        "with the rest pose from the front, side and back, and a row of frames of each motion (the variants "
        "of a 'motion' variant set on the SkelRoot, else the stage's bound animation); optionally an "
        "animated GIF of one motion (a turntable when the stage has none). The stage is never modified.",
        epilog="example: charanim preview character.usda -o preview.png --gif walk.gif --frames 6 --size 200x280",
    )
    p.add_argument("stage", metavar="STAGE", help="USD stage to render (.usd, .usda, .usdc, .usdz)")
    p.add_argument("-o", "--output", required=True, metavar="PNG", help="contact sheet to write (PNG)")
    p.add_argument(
        "--frames",
        type=_argument_type(parse_frames),
        default=4,
        metavar="N|t1,t2,...",
        help="frames per motion: a count N evenly spaced over the motion (default 4) or time codes",
    )
    p.add_argument("--gif", metavar="GIF", help="also write an animated GIF of a motion")
    p.add_argument("--gif-motion", metavar="NAME", help="motion of the GIF (default: the first)")
    p.add_argument(
        "--size",
        type=_argument_type(parse_size),
        default=DEFAULT_SIZE,
        metavar="WxH",
        help=f"tile size in pixels (default {DEFAULT_SIZE[0]}x{DEFAULT_SIZE[1]})",
    )
    p.add_argument(
        "--views",
        default="front",
        metavar="V1,V2",
        help="views of each motion's frames, among front, side, back (default front): one row per view",
    )
    p.add_argument(
        "--turntable",
        type=int,
        default=0,
        metavar="N",
        help="add a row of N views of the rest pose evenly spaced around the character (front first)",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    result = render_preview(
        args.stage,
        args.output,
        frames=args.frames,
        gif=args.gif,
        size=args.size,
        gif_motion=args.gif_motion,
        motion_views=[v.strip() for v in args.views.split(",") if v.strip()],
        turntable=args.turntable,
    )
    if not getattr(args, "quiet", False):
        print(result.format())
    return 0
