"""Orthographic cameras of the preview: view directions about the character and framing of points.

View space is x right, y up, z toward the viewer; matrices are row-vector (``p @ M``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from charanim_usd.core.geometry import transform_points

__all__ = ["Camera", "frame_cameras", "view_matrix"]


def view_matrix(world_to_front, yaw_degrees: float = 0.0) -> np.ndarray:
    """World space to view space (4, 4), row-vector: the front view turned by ``yaw_degrees``.

    The character is rotated about the view's up axis (y) by ``yaw`` counter-clockwise seen from
    above: 0 is the front, 90 the side (the character's front points to screen right), 180 the back.
    """
    a = math.radians(yaw_degrees)
    c, s = math.cos(a), math.sin(a)
    rot = np.eye(4)
    # row-vector rotation about +y: v @ R
    rot[:3, :3] = [[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]]
    rot[np.abs(rot) < 1e-15] = 0.0
    return np.asarray(world_to_front, dtype=np.float64) @ rot


@dataclass
class Camera:
    """An orthographic camera looking along -z of its view space.

    Attributes
    ----------
    view : ndarray, shape (4, 4)
        World to view space (row-vector).
    window : tuple (xmin, xmax, ymin, ymax)
        View-space rectangle mapped onto the image.
    depth : tuple (zmin, zmax)
        View-space depth range (zmax nearest the viewer);
        :meth:`charanim_usd.preview.gl.Renderer.render` widens it to everything it draws, so nothing
        is clipped in depth.
    size : tuple (width, height) in pixels
    """

    view: np.ndarray
    window: tuple
    depth: tuple
    size: tuple

    @staticmethod
    def bounds(points_list, view) -> np.ndarray:
        """View-space bounds [[xmin, ymin, zmin], [xmax, ymax, zmax]] of points (list of (n, 3))."""
        pts = [np.asarray(p, dtype=np.float64) for p in points_list if len(p)]
        if not pts:
            return np.array([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]])
        v = transform_points(np.concatenate(pts), view)
        return np.array([v.min(axis=0), v.max(axis=0)])

    @classmethod
    def fit(cls, points_list, view, size, margin: float = 0.06, extent=None, depth_points=None) -> Camera:
        """Frame ``points_list`` (world space, list of (n, 3)) with ``margin`` (fraction) on each side.

        ``extent`` (width, height) in view units overrides the framed size (to share a scale across
        tiles); the window keeps the tile's aspect ratio and is centred on the points' bounds.
        ``depth_points`` (list of (n, 3)) widens the depth range (e.g. a backdrop behind).
        """
        w, h = int(size[0]), int(size[1])
        lo, hi = cls.bounds(points_list, view)
        centre = (lo + hi) / 2
        ext = (hi - lo)[:2] if extent is None else np.asarray(extent, dtype=np.float64)
        ext = np.maximum(ext * (1 + 2 * margin), 1e-9)
        aspect = w / h
        width = max(ext[0], ext[1] * aspect)
        height = width / aspect
        window = (
            centre[0] - width / 2,
            centre[0] + width / 2,
            centre[1] - height / 2,
            centre[1] + height / 2,
        )
        if depth_points is not None:
            dlo, dhi = cls.bounds(list(points_list) + list(depth_points), view)
            lo, hi = np.minimum(lo, dlo), np.maximum(hi, dhi)
        pad = max(hi[2] - lo[2], width, height) * 0.05 + 1e-9
        return cls(np.asarray(view, dtype=np.float64), window, (lo[2] - pad, hi[2] + pad), (w, h))

    def project(self, points) -> np.ndarray:
        """Pixel coordinates (n, 2) of world points (n, 3): x to the right, y down, pixel (i, j) spans
        [i, i+1) x [j, j+1) (its centre at i + 0.5, j + 0.5)."""
        v = transform_points(points, self.view)
        x0, x1, y0, y1 = self.window
        w, h = self.size
        return np.stack([(v[:, 0] - x0) / (x1 - x0) * w, (y1 - v[:, 1]) / (y1 - y0) * h], axis=1)


def frame_cameras(frames, mask, view, size, margin) -> list:
    """One camera per frame of a motion, all with the same scale.

    The window is fixed over all frames unless the character travels far (the union of its
    per-frame bounds covers more than twice the area of the largest frame's), then it follows the
    character frame by frame.

    Parameters
    ----------
    frames : list (F) of list of ndarray (n_i, 3)
        World points of each mesh at each frame.
    mask : list of bool
        Which meshes are the character (framed); the others only widen the depth range.
    view : ndarray, shape (4, 4)
        World to view space (row-vector).
    size : tuple (width, height)
        Image size in pixels.
    margin : float
        Free border around the character, as a fraction of its framed size.

    Returns
    -------
    list (F) of Camera
    """
    chars = [[p for p, keep in zip(f, mask) if keep] for f in frames]
    others = [[p for p, keep in zip(f, mask) if not keep] for f in frames]
    boxes = [Camera.bounds(c, view) for c in chars]
    exts = np.array([(b[1] - b[0])[:2] for b in boxes])
    biggest = exts.max(axis=0)
    union = np.array([np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)])
    uext = (union[1] - union[0])[:2]
    if uext[0] * uext[1] <= 2.0 * max(biggest[0] * biggest[1], 1e-18):
        allpts = [p for c in chars for p in c]
        cam = Camera.fit(allpts, view, size, margin, depth_points=[p for o in others for p in o])
        return [cam] * len(frames)
    return [Camera.fit(c, view, size, margin, extent=biggest, depth_points=o) for c, o in zip(chars, others)]
