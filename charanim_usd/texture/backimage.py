"""A drawing of the character's back, put where the back of the fitted mesh is.

``--back image FILE``: the back drawing's silhouette comes from the same contour machinery as the
front's (:func:`charanim_usd.fit.contour.extract_contour`: its mask file, alpha or background key)
and is put on the front silhouette's bounding box by the same similarity the fit uses
(:func:`charanim_usd.fit.contour.similarity_to_bbox`: same height, same ground line, same horizontal
centre), seen from behind: the back view's x axis is the front's mirrored. Every pixel of the front
drawing's grid then takes the back drawing's colour at the same front-view point, which is what the
bake samples for surface the front does not see (its strokes and fine detail are kept: it is a
drawing of the back, not the front's).

The similarity puts the two silhouettes on the same box; a back drawn a little wider, or with its
arms a little lower, still differs from the front's silhouette inside that box. With both contour
loops given (:func:`contour_warp`), the back drawing is also warped onto the front silhouette: the
loops (evenly spaced by arc length, the back's mirrored) are paired point by point at the cyclic
shift that brings them closest, and the displacement between paired points is carried over the
whole picture by a smoothing thin-plate spline, so the back drawing's outline lands on the
front's and its inside follows smoothly.
"""

from __future__ import annotations

import numpy as np

from charanim_usd.core.raster import sample_bilinear, to_centres, to_pixels
from charanim_usd.core.geometry import transform_points_2d
from charanim_usd.fit.contour import resample_closed_loop
from charanim_usd.texture.bake import fill_outside
from charanim_usd.texture.images import image_and_mask

__all__ = ["back_view_map", "back_colours", "contour_warp"]

#: Loop points paired between the front's and the back's contours.
WARP_POINTS = 256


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


def contour_warp(front_loop: np.ndarray, back_loop: np.ndarray, n: int = WARP_POINTS):
    """The displacement that carries the front silhouette onto the back drawing's, in front view.

    Parameters
    ----------
    front_loop : (N, 2) float
        The front contour in front view (counter-clockwise).
    back_loop : (M, 2) float
        The back drawing's contour in front view (already mirrored: counter-clockwise too).
    n : int
        Points paired.

    Returns
    -------
    callable
        ``(K, 2) front-view points -> (K, 2) displacements``: a paired front loop point moves (to
        within the spline's smoothing) onto its back loop point.
    """
    from scipy.interpolate import RBFInterpolator

    f, b = resample_closed_loop(front_loop, n), resample_closed_loop(back_loop, n)
    cost = [float(((f - np.roll(b, -k, axis=0)) ** 2).sum()) for k in range(n)]
    b = np.roll(b, -int(np.argmin(cost)), axis=0)
    scale = float(np.sqrt(np.ptp(f, axis=0).prod())) or 1.0
    spline = RBFInterpolator(f / scale, (b - f) / scale, kernel="thin_plate_spline", smoothing=1e-3)
    return lambda xy: spline(np.asarray(xy, dtype=np.float64) / scale) * scale


def back_colours(
    back_image: np.ndarray,
    back_mask: np.ndarray,
    back_p2s: np.ndarray,
    front_shape,
    front_p2s: np.ndarray,
    warp=None,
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
    warp : callable, optional
        :func:`contour_warp` of the two silhouettes: evaluated on a grid of at most 128 cells a
        side and interpolated bilinearly between (the spline is smooth).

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
    if warp is not None:
        xy += _coarse_field(warp, (h, w), front_p2s).reshape(-1, 2)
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


def _coarse_field(warp, shape, p2s, cells: int = 128):
    """``warp`` at every pixel centre of a ``shape`` grid (H, W, 2): evaluated on a grid of at most
    ``cells`` a side and interpolated bilinearly."""
    h, w = shape
    step = max(1, int(np.ceil(max(h, w) / cells)))
    gy = np.arange(0, h + step, step, dtype=np.float64)
    gx = np.arange(0, w + step, step, dtype=np.float64)
    yy, xx = np.meshgrid(gy + 0.5, gx + 0.5, indexing="ij")
    grid = warp(transform_points_2d(np.stack([xx.ravel(), yy.ravel()], axis=1), p2s))
    grid = grid.reshape(len(gy), len(gx), 2)
    py, px = np.mgrid[0:h, 0:w]
    return sample_bilinear(grid, np.stack([px.ravel() / step, py.ravel() / step], axis=1)).reshape(h, w, 2)
