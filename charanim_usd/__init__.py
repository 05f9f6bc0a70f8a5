"""charanim_usd: fit, re-texture and animate a UsdSkel template character from a 2D drawing.

Importing the package registers the charanim USD schemas (see :mod:`charanim_usd.schemas`); it
raises :class:`~charanim_usd.errors.SchemaRegistrationError` when that is no longer possible in
this process, with the ``PXR_PLUGINPATH_NAME`` remedy in its message.
"""

from charanim_usd.errors import CharanimError, SchemaRegistrationError
from charanim_usd.schemas import plugin_path, register as _register_schemas

__version__ = "0.1.0"

_register_schemas()

from charanim_usd.template import SkinnedMesh, Template, read_template  # noqa: E402

__all__ = [
    "CharanimError",
    "SchemaRegistrationError",
    "SkinnedMesh",
    "Template",
    "__version__",
    "plugin_path",
    "read_template",
]
