"""``charanim verify STAGE``: argument parsing and printing for :mod:`charanim_usd.checks.verify`."""

from __future__ import annotations

import json

from charanim_usd.checks.verify import DEFAULT_TOLERANCE, verify_stage

__all__ = ["add_parser", "run"]


def _frames_arg(text: str) -> str:
    import argparse

    t = text.strip()
    if t != "all" and ":" not in t:
        try:
            if int(t) < 1:
                raise ValueError
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected 'all', 'a:b' or a count N >= 1, got {text!r}"
            ) from None
    return t


def _tolerance_arg(text: str) -> float:
    import argparse

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text!r}")
    return value


def add_parser(sub, parents):
    p = sub.add_parser(
        "verify",
        parents=parents,
        help="check our linear blend skinning against UsdSkel's on every skinned mesh",
        description="Skin every skinned mesh of a stage at the selected frames with charanim's reference "
        "linear blend skinning and with UsdSkel (SkinningQuery.ComputeSkinnedPoints), and report the "
        "largest and RMS deviation relative to the character's height (extent of the rest points along "
        "the up axis). Exit 1 when the largest exceeds the tolerance.",
        epilog="example: charanim verify CesiumMan.usdz --frames 10 --tolerance 1e-5 --json",
    )
    p.add_argument("stage", metavar="STAGE", help="USD file to verify")
    p.add_argument(
        "--frames",
        default="all",
        type=_frames_arg,
        metavar="all|a:b|N",
        help="all frames of the stage's time range (default; the default time when nothing is "
        "animated), frames a..b inclusive, or N evenly spaced frames",
    )
    p.add_argument(
        "--tolerance",
        type=_tolerance_arg,
        default=DEFAULT_TOLERANCE,
        help=f"largest allowed deviation relative to the height (default {DEFAULT_TOLERANCE:g})",
    )
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    report = verify_stage(args.stage, frames=args.frames, tolerance=args.tolerance)
    if args.json:
        print(json.dumps(report.to_dict(), indent=2))
    elif not getattr(args, "quiet", False) or not report.ok:
        print(report.format())
    return 0 if report.ok else 1
