"""Repair of triangles that the 2D deformation turned over (fold-overs).

The ARAP solve (:mod:`charanim_usd.fit.arap`) pins every silhouette vertex on the contour. Triangles at
the silhouette rim of a projected 3D mesh are nearly edge-on, and where the contour bends more sharply
than the template (armpits, crotch, neck) the pinned rim can overtake the free vertex next to it, so
that a front-facing triangle comes out clockwise. :func:`untangle` moves only free vertices: a folded
rim sliver (two pinned corners) gets its free corner mirrored across the pinned edge; any other folded
triangle's free corners (and their one-ring) move to the mean of their neighbours over front-facing
triangles (a local Laplacian step, repeated on what is still folded). Constrained vertices never move,
so the silhouette still lands exactly on the contour. What cannot be lifted is counted and reported.

:func:`contain` pulls free vertices that ended up outside the drawing's silhouette back inside it.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["signed_areas", "folded", "untangle"]


def signed_areas(xy: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Signed areas (m,) of triangles (m, 3) on points (n, 2): positive when counter-clockwise."""
    a, b, c = xy[faces[:, 0]], xy[faces[:, 1]], xy[faces[:, 2]]
    return 0.5 * ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1]))


def folded(rest_xy: np.ndarray, xy: np.ndarray, faces: np.ndarray, rel: float = 1e-6) -> np.ndarray:
    """Front-facing triangles that are turned over.

    Parameters
    ----------
    rest_xy, xy : ndarray, shape (n, 2)
        Projected points before and after the deformation.
    faces : ndarray of int, shape (m, 3)
    rel : float
        A triangle is front-facing when its rest signed area exceeds ``rel`` times the largest one
        (edge-on rim triangles below that are neither front- nor back-facing).

    Returns
    -------
    ndarray of bool, shape (m,)
    """
    s0 = signed_areas(rest_xy, faces)
    if not len(s0):
        return np.zeros(0, dtype=bool)
    front = s0 > rel * np.abs(s0).max()
    return front & (signed_areas(xy, faces) < 0)


def untangle(rest_xy, xy, faces, fixed, iterations: int = 200):
    """Lift fold-overs by local Laplacian steps on free vertices.

    Parameters
    ----------
    rest_xy : ndarray, shape (n, 2)
        Projected rest points (decide which triangles are front-facing).
    xy : ndarray, shape (n, 2)
        Deformed points; not modified.
    faces : ndarray of int, shape (m, 3)
    fixed : ndarray of int, shape (k,)
        Vertices that must not move (the constrained silhouette).
    iterations : int
        Upper bound on repair sweeps.

    Returns
    -------
    xy : ndarray, shape (n, 2)
        Repaired points.
    remaining : int
        Front-facing triangles still turned over (those whose three vertices are all fixed cannot
        be repaired here).
    moved : int
        Vertices that were moved.
    """
    xy = np.array(xy, dtype=np.float64, copy=True)
    faces = np.asarray(faces, dtype=np.int64)
    n = len(xy)
    is_fixed = np.zeros(n, dtype=bool)
    is_fixed[np.asarray(fixed, dtype=np.int64)] = True
    # neighbours through front-facing triangles only: averaging over the back layer, which overlaps
    # the front one in projection, would pull a vertex across the fold instead of out of it
    s0 = signed_areas(np.asarray(rest_xy, dtype=np.float64), faces)
    front_faces = faces[s0 > 1e-6 * np.abs(s0).max()] if len(s0) else faces
    rows = front_faces[:, [0, 1, 2, 1, 2, 0]].ravel()
    cols = front_faces[:, [1, 2, 0, 0, 1, 2]].ravel()
    adj = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    adj.data[:] = 1.0
    degree = np.asarray(adj.sum(axis=1)).ravel()
    is_fixed |= degree == 0  # a vertex on no front-facing triangle has nothing to follow
    degree[degree == 0] = 1.0
    moved = np.zeros(n, dtype=bool)
    bad = folded(rest_xy, xy, faces)
    # free corners of rim slivers (triangles with two pinned corners): the Laplacian step must not
    # undo their mirroring
    rim_free = np.zeros(n, dtype=bool)
    two = is_fixed[faces].sum(axis=1) == 2
    rim_free[faces[two][~is_fixed[faces[two]]]] = True
    for _ in range(iterations):
        if not bad.any():
            break
        # a folded sliver on the rim (two pinned corners): mirror its free corner across the
        # pinned edge, which restores its orientation and its area
        tri = faces[bad]
        sliver = tri[is_fixed[tri].sum(axis=1) == 2]
        if len(sliver):
            order = np.argsort(is_fixed[sliver], axis=1, kind="stable")  # free corner first
            c, a, b = (np.take_along_axis(sliver, order, axis=1)[:, i] for i in range(3))
            d = xy[b] - xy[a]
            t = np.einsum("ij,ij->i", xy[c] - xy[a], d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-300)
            foot = xy[a] + t[:, None] * d
            xy[c] = 2.0 * foot - xy[c]
            moved[c] = True
            bad = folded(rest_xy, xy, faces)
            if not bad.any():
                break
        tri = faces[bad]
        tri = tri[is_fixed[tri].sum(axis=1) < 2]
        seeds = np.unique(tri)
        seeds = seeds[~is_fixed[seeds] & ~rim_free[seeds]]
        if not len(seeds):
            # only rim slivers are left: let their free corners follow their neighbours too
            seeds = np.unique(faces[bad])
            seeds = seeds[~is_fixed[seeds]]
            if not len(seeds):
                break
        ring = np.unique(adj[seeds].indices)
        verts = np.union1d(seeds, ring[~is_fixed[ring] & ~rim_free[ring]])
        xy[verts] = (adj[verts] @ xy) / degree[verts, None]
        moved[verts] = True
        bad = folded(rest_xy, xy, faces)
    return xy, int(np.count_nonzero(bad)), int(np.count_nonzero(moved))


def contain(xy, fixed, mask, pixel_to_stage, inset: float = 0.5):
    """Pull free vertices that the deformation left outside the character's silhouette back inside.

    Where the drawing has a concavity the template lacks (between a pigtail and the head, between the
    legs under a skirt), ARAP can carry interior vertices across the pinned outline. Each such free
    vertex goes to the nearest pixel inside the mask, ``inset`` pixels further in.

    Parameters
    ----------
    xy : ndarray, shape (n, 2)
        Front-view points; not modified.
    fixed : ndarray of int, shape (k,)
        Vertices that must not move.
    mask : ndarray of bool, shape (H, W)
        The image's silhouette.
    pixel_to_stage : ndarray, shape (3, 3)
        Row-vector similarity, pixel centres at +0.5 (as :class:`charanim_usd.fit.contour.Contour`).
    inset : float
        How far inside the mask (pixels) a moved vertex lands.

    Returns
    -------
    xy : ndarray, shape (n, 2)
    moved : int
        Number of vertices moved.
    """
    from scipy import ndimage

    xy = np.array(xy, dtype=np.float64, copy=True)
    mask = np.asarray(mask, dtype=bool)
    h, w = mask.shape
    inv = np.linalg.inv(np.asarray(pixel_to_stage, dtype=np.float64))
    px = np.c_[xy, np.ones(len(xy))] @ inv
    px = px[:, :2] / px[:, 2:3]
    col = np.clip(np.floor(px[:, 0]).astype(np.int64), 0, w - 1)
    row = np.clip(np.floor(px[:, 1]).astype(np.int64), 0, h - 1)
    outside_image = (px[:, 0] < 0) | (px[:, 0] >= w) | (px[:, 1] < 0) | (px[:, 1] >= h)
    out = outside_image | ~mask[row, col]
    out[np.asarray(fixed, dtype=np.int64)] = False
    if not out.any():
        return xy, 0
    # nearest inside pixel of every outside pixel, and the direction toward the inside
    _, (ir, ic) = ndimage.distance_transform_edt(~mask, return_indices=True)
    tr, tc = ir[row[out], col[out]], ic[row[out], col[out]]
    target = np.c_[tc + 0.5, tr + 0.5]
    step = target - px[out]
    norm = np.linalg.norm(step, axis=1, keepdims=True)
    target = target + inset * step / np.maximum(norm, 1e-12)
    moved_px = np.c_[target, np.ones(len(target))] @ np.asarray(pixel_to_stage, dtype=np.float64)
    xy[out] = moved_px[:, :2] / moved_px[:, 2:3]
    return xy, int(np.count_nonzero(out))
