"""``charanim plugin-path``: the folder to put in ``PXR_PLUGINPATH_NAME``."""

from __future__ import annotations


def add_parser(sub, parents):
    p = sub.add_parser(
        "plugin-path",
        parents=parents,
        help="print the folder to add to PXR_PLUGINPATH_NAME so usdview knows the charanim schemas",
        description="Print the folder holding the charanim schemas' plugInfo.json. Processes that never "
        "import charanim_usd (usdview, a DCC) know the charanim types when PXR_PLUGINPATH_NAME holds it.",
        epilog='example: PXR_PLUGINPATH_NAME="$(charanim plugin-path)" usdview character.usda',
    )
    p.set_defaults(func=run)


def run(args) -> int:
    from charanim_usd.schemas import plugin_path

    print(plugin_path())
    return 0
