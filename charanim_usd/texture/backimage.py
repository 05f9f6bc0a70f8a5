"""A drawing of the character's back, put where the back of the fitted mesh is.

``--back image FILE``: the back drawing's silhouette comes from the same contour machinery as the
front's (:func:`charanim_usd.fit.contour.extract_contour`: its mask file, alpha or background key)
and is put on the front silhouette's bounding box by the same similarity the fit uses
(:func:`charanim_usd.fit.contour.similarity_to_bbox`: same height, same ground line, same horizontal
centre), seen from behind: the back view's x axis is the front's mirrored. Every pixel of the front
drawing's grid then takes the back drawing's colour at the same front-view point, which is what the
bake samples for surface the front does not see (its strokes and fine detail are kept: it is a
drawing of the back, not the front's).
"""

from __future__ import annotations

import numpy as np

from charanim_usd.core.raster import sample_bilinear, to_centres, to_pixels
from charanim_usd.core.geometry import transform_points_2d
from charanim_usd.texture.bake import fill_outside
from charanim_usd.texture.images import image_and_mask

__all__ = ["back_view_map", "back_colours"]


def back_view_map(front_mask: np.ndarray, front_p2s: np.ndarray) -> np.ndarray:
    """The front silhouette's bounding box seen from behind: ``[[xmin, ymin], [xmax, ymax]]`` in
    back-view coordinates (X mirrored), the target of the back drawing's similarity.

    Parameters
    ----------
    front_mask : (H, W) bool
    front_p2s : (3, 3) float
        The fit's pixel-to-stage map of the front drawing.

    Returns
    -------
    (2, 2) float64
    """
    ys, xs = np.nonzero(front_mask)
    corners = np.array(
        [
            [xs.min(), ys.min()],
            [xs.max() + 1, ys.min()],
            [xs.min(), ys.max() + 1],
            [xs.max() + 1, ys.max() + 1],
        ],
        dtype=np.float64,
    )
    xy = transform_points_2d(corners, front_p2s)
    return np.array([[-xy[:, 0].max(), xy[:, 1].min()], [-xy[:, 0].min(), xy[:, 1].max()]])


def back_colours(
    back_image: np.ndarray, back_mask: np.ndarray, back_p2s: np.ndarray, front_shape, front_p2s: np.ndarray
):
    """The back drawing resampled into the front drawing's pixel grid.

    Parameters
    ----------
    back_image : (h, w, C) float
    back_mask : (h, w) bool
    back_p2s : (3, 3) float
        Back pixels -> back-view (X, Y) (X pointing to the character's left seen from behind).
    front_shape : (H, W)
    front_p2s : (3, 3) float

    Returns
    -------
    colours : (H, W, C) float32
        At each front pixel, the back drawing's colour at the same front-view point (outside its
        silhouette: its nearest inside colour).
    inside : (H, W) bool
        Front pixels whose point lies inside the back drawing's silhouette.
    """
    img, mask = image_and_mask(back_image, back_mask, "back image", dtype=np.float32)
    h, w = front_shape
    yy, xx = np.mgrid[0:h, 0:w]
    centres = np.stack([xx.ravel() + 0.5, yy.ravel() + 0.5], axis=1).astype(np.float64)
    xy = transform_points_2d(centres, front_p2s)
    xy[:, 0] = -xy[:, 0]  # seen from behind
    px = to_pixels(xy, np.asarray(back_p2s, dtype=np.float64))
    filled = fill_outside(img, mask)
    colours = sample_bilinear(filled, to_centres(px)).reshape(h, w, -1)
    bh, bw = mask.shape
    ix, iy = np.floor(px[:, 0]).astype(np.int64), np.floor(px[:, 1]).astype(np.int64)
    ok = (ix >= 0) & (ix < bw) & (iy >= 0) & (iy < bh)
    inside = np.zeros(h * w, dtype=bool)
    inside[ok] = mask[iy[ok], ix[ok]]
    return colours.astype(np.float32), inside.reshape(h, w)
