"""The quality gate's options, shared by ``charanim fit``, ``run`` and ``demo``."""

from __future__ import annotations


def add_gate_arguments(p) -> None:
    """``--gate NAME=WARN:FAIL`` (repeatable), ``--force`` and ``--keep-poor-fit``."""
    p.add_argument(
        "--gate",
        action="append",
        metavar="NAME=WARN:FAIL",
        help="change a quality figure's warn and fail levels, e.g. longestEdge=0.3:0.5 "
        "(LO-HI:LO-HI for depthRatio; the figures are listed in the README)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="fit a drawing that is plainly another kind of figure than the template "
        "(several figures, a blob, four legs on a two-legged template)",
    )
    p.add_argument(
        "--keep-poor-fit",
        action="store_true",
        help="write a fit the quality gate fails (exit 0; the stage records the verdict)",
    )


def gate_levels(args):
    """The levels the options ask for (the defaults when none is changed)."""
    from charanim_usd.checks.quality import parse_gate

    return parse_gate(args.gate)
