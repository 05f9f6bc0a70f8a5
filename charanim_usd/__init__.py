"""charanim_usd: fit, re-texture and animate a UsdSkel template character from a 2D drawing.

Importing the package registers the charanim USD schemas (see :mod:`charanim_usd.schemas`); it
raises :class:`~charanim_usd.errors.SchemaRegistrationError` when that is no longer possible in
this process, with the ``PXR_PLUGINPATH_NAME`` remedy in its message. It also registers what
charanim's ``pxr.UsdValidation`` validators run when Plug knows their plugin (see
:mod:`charanim_usd.checks.usd_plugin`).

The public names: :func:`read_template` (a template as arrays), :func:`fit_character` (the fit),
:func:`texture_character`, :func:`animate_stage`, :func:`run_pipeline` (every step into one
folder), :func:`verify_stage` and :func:`validate_stage` (checks), and :class:`CharanimError`, the
base of every error raised on bad input. The heavier ones are imported on first use.
"""

from charanim_usd.errors import CharanimError, SchemaRegistrationError
from charanim_usd.schemas import plugin_path, register as _register_schemas

__version__ = "0.1.0"

_register_schemas()

from charanim_usd.checks.usd_plugin import register as _register_validators  # noqa: E402

_register_validators()

from charanim_usd.usd.template import SkinnedMesh, Template, read_template  # noqa: E402

_LAZY = {
    "fit_character": "charanim_usd.layers.fit",
    "texture_character": "charanim_usd.layers.material",
    "animate_stage": "charanim_usd.layers.animation",
    "run_pipeline": "charanim_usd.layers.run",
    "verify_stage": "charanim_usd.checks.verify",
    "validate_stage": "charanim_usd.checks.validate",
}

__all__ = [
    "CharanimError",
    "SchemaRegistrationError",
    "SkinnedMesh",
    "Template",
    "__version__",
    "plugin_path",
    "read_template",
    *_LAZY,
]


def __getattr__(name):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'charanim_usd' has no attribute {name!r}")
