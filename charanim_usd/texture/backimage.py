"""A drawing of the character's back, put where the fitted back projection lands in it.

``--back image FILE``: the fitted mesh seen from behind is fitted to the back drawing by the fit's
own machinery (:func:`charanim_usd.fit.backview.fit_back_view`: contour loop, silhouette loop,
landmark correspondences, arc-length spacing, ARAP), which gives every vertex a place in the back
drawing. The bake samples the colour of surface the front does not see in the front drawing's
pixel grid, at the surface point's front-view x-y (:func:`charanim_usd.texture.bake.bake_texture`'s
``unseen``); :func:`back_colours` makes that grid: at each front pixel, the rear-most surface there
(the surface a view from behind shows) is found by rasterising the mesh in the front grid, and its
place in the back drawing, interpolated from its triangle's corners, gives the colour. The back
drawing's own outline is inpainted first (:func:`charanim_usd.texture.strokes.without_outline`):
the outline shell draws the line from behind as from the front.
"""

from __future__ import annotations

import numpy as np

from charanim_usd.core.raster import interpolate_triangles, sample_bilinear, to_centres, to_pixels
from charanim_usd.texture.bake import fill_outside
from charanim_usd.texture.images import image_and_mask
from charanim_usd.texture.strokes import without_outline

__all__ = ["rear_surface_map", "back_colours"]


def rear_surface_map(points, faces, values, front_shape, front_p2s):
    """Per-vertex values at the rear-most surface of each front pixel.

    Parameters
    ----------
    points : (N, 3) float
        The mesh in front view space (larger z nearer the front camera).
    faces : (M, 3) int
    values : (N, q) float
        Per-vertex values, interpolated linearly over each triangle.
    front_shape : (H, W)
        The front drawing's pixel grid.
    front_p2s : (3, 3) float
        Its pixel-to-front-view similarity.

    Returns
    -------
    out : (H, W, q) float64
        At each pixel centre the mesh covers, the values of the surface point with the smallest z
        there (NaN elsewhere).
    covered : (H, W) bool
    """
    h, w = front_shape
    points = np.asarray(points, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    values = np.asarray(values, dtype=np.float64).reshape(len(points), -1)
    px = to_pixels(points[:, :2], np.asarray(front_p2s, dtype=np.float64))
    corner = np.concatenate([points[:, 2:3], values], axis=1)[faces]
    _, key, vals = interpolate_triangles(px[faces], corner, w, h)
    order = np.lexsort((vals[:, 0], key))  # by pixel, then rear-most first
    keys, first = np.unique(key[order], return_index=True)
    out = np.full((h * w, values.shape[1]), np.nan)
    out[keys] = vals[order[first], 1:]
    covered = np.zeros(h * w, dtype=bool)
    covered[keys] = True
    return out.reshape(h, w, -1), covered.reshape(h, w)


def back_colours(
    back_image: np.ndarray,
    back_mask: np.ndarray,
    back_pixels: np.ndarray,
    points: np.ndarray,
    faces: np.ndarray,
    front_shape,
    front_p2s: np.ndarray,
):
    """The back drawing's colours in the front drawing's pixel grid, at the fitted back positions.

    Parameters
    ----------
    back_image : (h, w, C) float
    back_mask : (h, w) bool
        The back drawing's silhouette.
    back_pixels : (N, 2) float
        Every vertex's place in the back drawing, pixel coordinates
        (:attr:`charanim_usd.fit.backview.BackFit.pixels`).
    points : (N, 3) float
        The fitted mesh in front view space, in the front drawing's pose.
    faces : (M, 3) int
    front_shape : (H, W)
    front_p2s : (3, 3) float

    Returns
    -------
    colours : (H, W, C) float32
        At each front pixel, the back drawing's (outline-free) colour at the place of the rear-most
        surface point there; pixels the mesh does not cover take their nearest covered pixel's.
    covered : (H, W) bool
        The front pixels the mesh covers.
    """
    img, mask = image_and_mask(back_image, back_mask, "back image", dtype=np.float32)
    filled = fill_outside(without_outline(img, mask), mask)
    where, covered = rear_surface_map(points, faces, back_pixels, front_shape, front_p2s)
    h, w = covered.shape
    colours = np.zeros((h, w, img.shape[2]), dtype=np.float32)
    colours[covered] = sample_bilinear(filled, to_centres(where[covered]))
    if covered.any() and not covered.all():
        colours = fill_outside(colours, covered)
    return colours, covered
