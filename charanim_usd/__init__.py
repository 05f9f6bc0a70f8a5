"""charanim_usd: fit, re-texture and animate a UsdSkel template character from a 2D drawing.

Importing the package registers the charanim USD schemas (see :mod:`charanim_usd.schemas`).
"""

from charanim_usd.errors import CharanimError

__version__ = "0.1.0"

__all__ = ["CharanimError", "__version__"]
