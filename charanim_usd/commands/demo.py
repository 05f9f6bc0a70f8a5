"""``charanim demo``: ``charanim run`` on the bundled sample stages into ``./charanim-demo/``."""

from __future__ import annotations

from pathlib import Path

from charanim_usd.commands.run import add_run_options, run_from_args
from charanim_usd.errors import CharanimError


def sample_stages() -> Path:
    """The bundled sample stages folder (in the source tree, or installed with the package)."""
    here = Path(__file__).resolve().parents[2] / "sample_stages"
    installed = Path(__file__).resolve().parents[1] / "sample_stages"
    for folder in (here, installed):
        if (folder / "template_humanoid.usda").is_file():
            return folder
    raise CharanimError(f"the sample stages are not installed (looked in {here} and {installed})")


def add_parser(sub, parents):
    p = sub.add_parser(
        "demo",
        parents=parents,
        help="run the whole pipeline on the bundled sample stages into ./charanim-demo/",
        description="Fit the bundled template to the bundled drawing, texture it, animate it with the "
        "bundled walk and verify it: 'charanim run' on sample_stages/ into ./charanim-demo/.",
        epilog="example: charanim demo && usdview charanim-demo/character.usda",
    )
    p.add_argument("-o", "--output", default="charanim-demo", metavar="OUTDIR", help="output folder")
    add_run_options(p)
    p.set_defaults(func=run)


def run(args) -> int:
    folder = sample_stages()
    return run_from_args(
        args, folder / "template_humanoid.usda", folder / "character.png", [folder / "walk.bvh"], args.output
    )
