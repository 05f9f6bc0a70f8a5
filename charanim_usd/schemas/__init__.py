"""The charanim codeless USD schemas and their registration.

``schema.usda`` is the source; ``generatedSchema.usda`` and ``plugInfo.json`` are what usdGenSchema
produces from it (see :mod:`charanim_usd.schemas.generate`). :func:`register` makes the types known
to USD in this process; it runs when :mod:`charanim_usd` is imported. Processes that never import
charanim_usd (usdview, a DCC) learn the types from ``PXR_PLUGINPATH_NAME`` set to
:func:`plugin_path` (``charanim plugin-path`` prints it).
"""

from __future__ import annotations

from pathlib import Path

from charanim_usd.errors import SchemaRegistrationError
from charanim_usd.schemas.tokens import CONTOUR, CORRESPONDENCES, FIT_API, SCHEMA_TYPES, SILHOUETTE

__all__ = [
    "CONTOUR",
    "SILHOUETTE",
    "CORRESPONDENCES",
    "FIT_API",
    "SCHEMA_TYPES",
    "plugin_path",
    "register",
]


def plugin_path() -> Path:
    """The folder holding the schemas' ``plugInfo.json``: the value for ``PXR_PLUGINPATH_NAME``."""
    return Path(__file__).resolve().parent


def _known(registry) -> list[str]:
    known = []
    for name in (CONTOUR, SILHOUETTE, CORRESPONDENCES):
        if registry.FindConcretePrimDefinition(name) is not None:
            known.append(name)
    if registry.FindAppliedAPIPrimDefinition(FIT_API) is not None:
        known.append(FIT_API)
    return known


def register() -> None:
    """Register the charanim schemas with USD in this process (idempotent).

    Raises
    ------
    SchemaRegistrationError
        When USD's schema registry was built before the plugin was registered (something used
        USD schemas before ``import charanim_usd``) so it cannot learn the types any more, or
        when the plugin files are missing.
    """
    from pxr import Plug, Usd

    folder = plugin_path()
    if not (folder / "plugInfo.json").is_file() or not (folder / "generatedSchema.usda").is_file():
        raise SchemaRegistrationError(
            f"{folder}: plugInfo.json or generatedSchema.usda is missing; reinstall charanim_usd"
        )
    Plug.Registry().RegisterPlugins(str(folder))
    known = _known(Usd.SchemaRegistry())
    if len(known) != len(SCHEMA_TYPES):
        missing = ", ".join(t for t in SCHEMA_TYPES if t not in known)
        raise SchemaRegistrationError(
            f"USD's schema registry was built before charanim_usd registered its schemas, so it "
            f"does not know {missing}. Import charanim_usd before using USD schemas, or set "
            f"PXR_PLUGINPATH_NAME={folder} (what 'charanim plugin-path' prints) in the environment "
            f"before the process starts."
        )
