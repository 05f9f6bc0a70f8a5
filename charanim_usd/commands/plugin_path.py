"""``charanim plugin-path``: the folder to put in ``PXR_PLUGINPATH_NAME``."""

from __future__ import annotations


def add_parser(sub, parents):
    p = sub.add_parser(
        "plugin-path",
        parents=parents,
        help="print the folder to add to PXR_PLUGINPATH_NAME so usdview and UsdValidation clients know charanim",
        description="Print the folder of charanim's USD plugin: its plugInfo.json declares charanim's "
        "validators and includes the schemas' one. Processes that never import charanim_usd (usdview, a DCC, "
        "a UsdValidation client) know the charanim types when PXR_PLUGINPATH_NAME holds it, and run "
        "charanim's validators when charanim_usd is importable there.",
        epilog='example: PXR_PLUGINPATH_NAME="$(charanim plugin-path)" usdview character.usda',
    )
    p.set_defaults(func=run)


def run(args) -> int:
    from charanim_usd.checks.usd_plugin import plugin_path

    print(plugin_path())
    return 0
