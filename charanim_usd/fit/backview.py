"""The fitted mesh seen from behind, fitted to a drawing of the character's back.

``--back image FILE`` takes a drawing of the back. Its colours belong where the fitted mesh's back
is, and the back drawing's outline, drawn by another hand or in another pose, is not the front's:
the same contour machinery that fitted the template to the front drawing fits the fitted mesh, seen
from behind, to the back drawing:

1. the back view: the fitted front-view mesh turned half a turn about the vertical axis (x and z
   negated: the front view mirrored, the back's surfaces facing the camera, still counter-clockwise
   seen from outside);
2. its silhouette loop S (:func:`~charanim_usd.fit.silhouette.silhouette_loop`), and the back
   drawing's contour loop C (:func:`~charanim_usd.fit.contour.extract_contour`, put on S's box by the
   fit's similarity), refused like a front drawing when it is plainly not the same kind of figure
   (:func:`~charanim_usd.fit.structure.check_structure`);
3. correspondences from the landmarks the skeleton finds on S and their places on C
   (:func:`~charanim_usd.fit.correspondence.auto_correspondences`: in the back view a character's
   left hand is on the screen's left, which the landmarks' screen sides follow), the other loop
   vertices evenly by arc length between them (:func:`~charanim_usd.fit.pipeline.contour_targets`);
4. the back view's x-y deformed as rigidly as possible with S pinned on C, contained in the back
   drawing's silhouette and repaired of folds (:func:`~charanim_usd.fit.pipeline.deform_to_targets`).

Every vertex then has a place in the back drawing (:attr:`BackFit.pixels`): where the surface seen
from behind takes its colour. The mesh itself is not moved (its shape is the front fit's).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from charanim_usd.core.raster import to_pixels
from charanim_usd.errors import CorrespondenceError
from charanim_usd.fit.contour import Contour, extract_contour
from charanim_usd.fit.correspondence import Correspondences, auto_correspondences
from charanim_usd.fit.pipeline import contour_targets, deform_to_targets
from charanim_usd.fit.silhouette import silhouette_loop
from charanim_usd.fit.structure import check_structure

__all__ = ["BackFit", "back_view", "fit_back_view"]

#: What a back drawing whose silhouette cannot be found is told to do (the commands take no mask for it).
BACK_MASK_HINT = "give the back drawing an alpha channel (the character opaque, the rest transparent)"

log = logging.getLogger(__name__)


@dataclass
class BackFit:
    """The fitted mesh's back view fitted to a back drawing (:func:`fit_back_view`).

    Attributes
    ----------
    xy : (N, 2) float64
        Every vertex's deformed back-view position (x pointing to the character's left).
    pixels : (N, 2) float64
        The same in the back drawing's pixel coordinates (``[0, 0]`` the top-left corner).
    contour : Contour
        The back drawing's contour loop C, put on the back silhouette's box.
    loop : (n,) int
        The back view's silhouette loop S (vertex indices).
    correspondences : Correspondences
    targets : (n, 2) float64
        Where the loop's vertices were placed on C.
    """

    xy: np.ndarray
    pixels: np.ndarray
    contour: Contour
    loop: np.ndarray
    correspondences: Correspondences
    targets: np.ndarray


def back_view(points: np.ndarray) -> np.ndarray:
    """Front-view points (N, 3) seen from behind (N, 3): half a turn about the vertical axis."""
    out = np.array(points, dtype=np.float64, copy=True)
    out[:, [0, 2]] *= -1.0
    return out


def fit_back_view(
    front: np.ndarray,
    faces: np.ndarray,
    joints_front: np.ndarray,
    joint_names,
    parents,
    pixels: np.ndarray,
    info,
    *,
    mask=None,
    mask_path=None,
    force: bool = False,
) -> BackFit:
    """Fit the back view of a fitted mesh to a drawing of the back (steps in the module docstring).

    Parameters
    ----------
    front : (N, 3) float
        The fitted mesh in front view space, in the front drawing's pose (on the front drawing).
    faces : (M, 3) int
        Its triangles, counter-clockwise seen from outside.
    joints_front : (J, 3) float
        The fitted joints in the same space and pose.
    joint_names : sequence of str, length J
    parents : (J,) int
    pixels : (h, w, C) float
        The back drawing (:func:`charanim_usd.io.image.read_image`).
    info : ImageInfo
        Its :class:`~charanim_usd.io.image.ImageInfo` (its name is in every message).
    mask, mask_path : optional
        A silhouette mask of the back drawing (else its alpha, else a background key).
    force : bool
        Skip the figure check (:func:`~charanim_usd.fit.structure.check_structure`).

    Returns
    -------
    BackFit

    Raises
    ------
    ContourError
        No silhouette can be found in the back drawing.
    ShapeMismatchError
        The back drawing's silhouette is plainly not the template's kind of figure.
    CorrespondenceError
        Too few landmarks of the back silhouette found a consistent place on the back drawing's contour.
    """
    view = back_view(front)
    faces = np.asarray(faces, dtype=np.int64)
    joints = back_view(joints_front)
    loop = silhouette_loop(view, faces).loop
    sil_xy = view[loop, :2]
    contour = extract_contour(
        pixels,
        info,
        mask=mask,
        mask_path=mask_path,
        template_bbox=np.array([sil_xy.min(axis=0), sil_xy.max(axis=0)]),
        mask_hint=None if mask is not None else BACK_MASK_HINT,
    )
    where = f"{info.path} (the back drawing)"
    if not force:
        second = contour.info.get("second_component", 0.0)
        check_structure(contour.points, sil_xy, second_component=second, where=where, hint="")
    try:
        corr = auto_correspondences(
            sil_xy, contour.points, joints_xy=joints[:, :2], joint_names=joint_names, parents=parents
        )
    except CorrespondenceError as exc:
        raise CorrespondenceError(f"{where}: {exc}") from exc
    targets, _ = contour_targets(view, faces, loop, contour, corr)
    repair_log = logging.getLogger("charanim_usd.fit.repair")
    before, repair_log.disabled = repair_log.disabled, True  # said below, as the back's
    try:
        xy, _, flipped, _ = deform_to_targets(view, faces, loop, targets, contour)
    finally:
        repair_log.disabled = before
    if flipped:
        log.warning(
            "%s: the back fit left %d triangles seen from behind turned over (the back drawing's "
            "colours are mirrored on them)",
            where,
            flipped,
        )
    px = to_pixels(xy, contour.pixel_to_stage)
    return BackFit(xy=xy, pixels=px, contour=contour, loop=loop, correspondences=corr, targets=targets)
