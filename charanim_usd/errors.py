"""The one error hierarchy of charanim_usd.

Every error the package raises on bad input is a :class:`CharanimError`. Messages name the culprit:
the file (and line, or prim path) and what is wrong, e.g. ``walk.bvh:12: expected 'JOINT', got 'JIONT'``.
The CLI turns any of them into one line on stderr and exit code 1.
"""

from __future__ import annotations

__all__ = [
    "CharanimError",
    "SchemaRegistrationError",
    "StageReadError",
    "TemplateError",
    "HierarchyError",
    "ImageError",
    "ContourError",
    "SilhouetteError",
    "CorrespondenceError",
    "FitError",
    "PoorFitError",
    "ShapeMismatchError",
    "TextureError",
    "BVHParseError",
    "RetargetError",
    "ValidationError",
    "ManifestError",
    "PreviewError",
    "SkinningError",
]


class CharanimError(Exception):
    """Base class of every error charanim_usd raises on bad input or a failed step."""


class SchemaRegistrationError(CharanimError):
    """The charanim schemas could not be registered with USD's schema registry."""


class StageReadError(CharanimError):
    """A file could not be opened as a USD stage."""


class TemplateError(CharanimError):
    """A stage opened, but it is not a usable UsdSkel-rigged template (prim path in the message)."""


class HierarchyError(TemplateError):
    """A joint hierarchy (parent array) is malformed: a bad parent index or a cycle."""


class ImageError(CharanimError):
    """An image (or mask) could not be read or is unusable."""


class ContourError(CharanimError):
    """No usable character outline could be extracted from an image."""


class SilhouetteError(CharanimError):
    """The template's front-view silhouette loop could not be built."""


class CorrespondenceError(CharanimError):
    """Correspondences between silhouette and contour are malformed or inconsistent."""


class FitError(CharanimError):
    """A fitting step (ARAP, skeleton or thickness refit) failed."""


class TextureError(CharanimError):
    """UV atlas, bake or material authoring failed."""


class BVHParseError(CharanimError):
    """A BVH file is malformed; the message is ``file:line: what was expected``."""

    def __init__(self, path, line, message):
        self.path = str(path)
        self.line = line
        self.detail = message
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {message}")


class RetargetError(CharanimError):
    """A motion could not be retargeted onto a skeleton (bad joint map, no common joints...)."""


class ValidationError(CharanimError):
    """A stage failed validation in a way that stops the command (not a finding)."""


class ManifestError(CharanimError):
    """A batch manifest is malformed (the message names the entry)."""


class PreviewError(CharanimError):
    """A preview cannot be rendered (no headless OpenGL context, nothing to draw)."""


class SkinningError(CharanimError):
    """Skinning inputs are inconsistent: array shapes, joint indices out of range, a singular bind transform."""


class ShapeMismatchError(FitError):
    """The drawing is plainly not the kind of figure the template is (several figures, a blob, four
    legs on a two-legged template; :mod:`charanim_usd.fit.structure`); ``--force`` fits it anyway."""


class PoorFitError(FitError):
    """The quality gate judged a fit broken (:mod:`charanim_usd.checks.quality`); ``--keep-poor-fit``
    keeps it anyway."""
