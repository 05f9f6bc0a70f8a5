"""``charanim info STAGE``: what a stage holds, at a glance."""

from __future__ import annotations

import json


def add_parser(sub, parents):
    p = sub.add_parser(
        "info",
        parents=parents,
        help="summarize a stage: SkelRoots, skeletons, skinned meshes, time range, charanim prims",
        description="Summarize a USD stage: SkelRoots, skeleton joint count and depth, skinned meshes "
        "with point/face counts and influences, up axis, metersPerUnit, time range, animation sources "
        "and charanim prims.",
        epilog="example: charanim info sample_stages/template_humanoid.usda --json",
    )
    p.add_argument("stages", nargs="+", metavar="STAGE", help="USD file(s) to summarize")
    p.add_argument("--json", action="store_true", help="print JSON for scripts")
    p.set_defaults(func=run)


def run(args) -> int:
    from charanim_usd.usd.summary import format_summary, summarize_stage

    infos = [summarize_stage(path) for path in args.stages]
    if args.json:
        print(json.dumps(infos[0] if len(infos) == 1 else infos, indent=2))
    else:
        print("\n".join(format_summary(info) for info in infos))
    return 0
