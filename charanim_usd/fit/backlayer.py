"""The back of a fitted front view: the back layer carried by the front layer's deformation.

A template's front view is two sheets joined at the silhouette: the front-facing triangles and, behind
them, the back-facing ones. The fit pins the silhouette on the drawing's outline and keeps the
front-facing triangles from turning over (:mod:`charanim_usd.fit.repair`); the back sheet is solved
with them by ARAP but nothing keeps it unfolded or inside the drawing, and where the drawing is much
thinner than the template (a limb drawn as a stroke, a stick figure's torso) ARAP crumples it:
back-facing triangles turned over and spread across the concavities of the drawing (between a
raised arm and the head, between the legs), webs that the front projection shows.

:func:`follow_front` places every vertex of the back sheet where the front sheet's deformation takes
the front surface in front of it: a ray from the vertex toward the viewer (+z) leaves the closed
surface through the front of the same part (the arm's back vertex through the arm's front, not the
torso's), so the vertex takes that front triangle's barycentric coordinates (in the rest front view)
and lands at the same barycentric position of the deformed triangle. The front sheet's deformation
is a fold-free piecewise-affine map inside the drawing, so the back sheet it carries is unfolded where
its vertices follow one continuous part of the front sheet, and stays inside the drawing's outline.

All arrays are front view space (x right, y up, z toward the viewer).
"""

from __future__ import annotations

import numpy as np

from charanim_usd.core.geometry import barycentric_2d, transform_points_2d, triangle_signed_areas
from charanim_usd.core.raster import covered_pixels, mask_iou

__all__ = [
    "BACK_FACING",
    "SCORE_ROWS",
    "coarse_overlap",
    "follow_front",
    "follow_front_kept",
    "front_surface_in_front",
]

#: A triangle is of the back sheet when its normal points away from the viewer by more than this
#: (minus the z component of its unit normal): the triangles on edge at the rim keep their
#: vertices, so that a front-plane turn of a limb (which changes the facing of the rim's triangles
#: a little where two joints' turns blend) cannot make a moved triangle front-facing.
BACK_FACING = 0.1

#: Rows of the grid on which :func:`coarse_overlap` compares a fit's coverage of the drawing (the
#: choice between two x-y of one mesh needs no more; the full raster of a 1024-pixel drawing costs
#: a few tenths of a second).
SCORE_ROWS = 256


def _cells(lo: np.ndarray, hi: np.ndarray, origin: np.ndarray, size: float):
    """Grid cells (c, 2) int covering boxes ``lo``-``hi`` (m, 2), and the box each cell comes from."""
    a = np.floor((lo - origin) / size).astype(np.int64)
    b = np.floor((hi - origin) / size).astype(np.int64)
    nx, ny = b[:, 0] - a[:, 0] + 1, b[:, 1] - a[:, 1] + 1
    count = nx * ny
    owner = np.repeat(np.arange(len(lo)), count)
    k = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
    cx = a[owner, 0] + k % nx[owner]
    cy = a[owner, 1] + k // nx[owner]
    return np.column_stack([cx, cy]), owner


def front_surface_in_front(points: np.ndarray, faces: np.ndarray, query: np.ndarray, candidates: np.ndarray):
    """The nearest of ``candidates`` triangles in front of (+z) each ``query`` point, and where.

    Parameters
    ----------
    points : ndarray, shape (n, 3)
    faces : ndarray of int, shape (m, 3)
    query : ndarray of int, shape (q,)
        Vertices to look from.
    candidates : ndarray of int, shape (c,)
        Faces that can be hit (the front-facing ones).

    Returns
    -------
    face : ndarray of int, shape (q,)
        The face hit first by the ray from each query vertex toward +z, -1 where none is.
    bary : ndarray, shape (q, 3)
        Barycentric coordinates of the hit in that face (zeros where none is).
    """
    q_xy = points[query, :2]
    tri = points[faces[candidates]]  # (c, 3, 3)
    lo, hi = tri[:, :, :2].min(axis=1), tri[:, :, :2].max(axis=1)
    size = float(np.median(np.max(hi - lo, axis=1))) or 1.0
    origin = np.minimum(lo.min(axis=0), q_xy.min(axis=0))
    cells, owner = _cells(lo, hi, origin, size)
    qcell = np.floor((q_xy - origin) / size).astype(np.int64)
    width = int(max(cells[:, 0].max(), qcell[:, 0].max())) + 1
    key_t = cells[:, 1] * width + cells[:, 0]
    key_q = qcell[:, 1] * width + qcell[:, 0]
    order = np.argsort(key_t, kind="stable")
    key_t, owner = key_t[order], owner[order]
    start = np.searchsorted(key_t, key_q, side="left")
    stop = np.searchsorted(key_t, key_q, side="right")
    n = stop - start
    qi = np.repeat(np.arange(len(query)), n)
    ti = owner[np.repeat(start, n) + np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)]
    a, b, c = tri[ti, 0], tri[ti, 1], tri[ti, 2]
    coords = barycentric_2d(q_xy[qi], a[:, :2], b[:, :2], c[:, :2], degenerate=0.0)
    inside = (coords >= -1e-9).all(axis=1)  # -inf in a degenerate triangle
    w0, w1, w2 = np.where(inside[:, None], coords, 0.0).T
    z = w0 * a[:, 2] + w1 * b[:, 2] + w2 * c[:, 2]
    gap = z - points[query[qi], 2]
    height = float(np.ptp(points[:, 1])) or 1.0
    hit = inside & (gap > -1e-6 * height)
    face = -np.ones(len(query), dtype=np.int64)
    bary = np.zeros((len(query), 3))
    if hit.any():
        qi, ti, gap = qi[hit], ti[hit], gap[hit]
        w = np.column_stack([w0[hit], w1[hit], w2[hit]])
        first = np.lexsort((gap, qi))
        qi, ti, w = qi[first], ti[first], w[first]
        keep = np.r_[True, qi[1:] != qi[:-1]]
        face[qi[keep]] = candidates[ti[keep]]
        bary[qi[keep]] = w[keep]
    return face, bary


def follow_front(rest: np.ndarray, xy: np.ndarray, faces: np.ndarray, loop, rel: float = 1e-6):
    """The back sheet of a deformed front view moved with its front sheet.

    Parameters
    ----------
    rest : ndarray, shape (n, 3)
        The front view the deformation started from (rest or posed template).
    xy : ndarray, shape (n, 2)
        The deformed x-y (its front-facing triangles unfolded).
    faces : ndarray of int, shape (m, 3)
    loop : ndarray of int
        The silhouette loop (not moved).
    rel : float
        Front-facing threshold (:func:`~charanim_usd.fit.foldover.folded`).

    Returns
    -------
    xy : ndarray, shape (n, 2)
        With every vertex all of whose triangles are of the back sheet (:data:`BACK_FACING`) and
        that has a front surface in front of it moved to the deformed position of that surface
        point.
    moved : ndarray of int
        The vertices moved.
    """
    rest = np.asarray(rest, dtype=np.float64)
    xy = np.array(xy, dtype=np.float64, copy=True)
    faces = np.asarray(faces, dtype=np.int64)
    s0 = triangle_signed_areas(rest[:, :2], faces)
    front = s0 > rel * np.abs(s0).max()
    tri = rest[faces]
    area3 = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    back = s0 < -BACK_FACING * area3
    held = np.ones(len(rest), dtype=bool)
    held[faces[back].ravel()] = False
    held[faces[~back].ravel()] = True
    held[np.asarray(loop, dtype=np.int64)] = True
    used = np.zeros(len(rest), dtype=bool)
    used[faces.ravel()] = True
    query = np.flatnonzero(used & ~held)
    if not len(query):
        return xy, query
    face, bary = front_surface_in_front(rest, faces, query, np.flatnonzero(front))
    ok = face >= 0
    corners = xy[faces[face[ok]]]  # (k, 3, 2)
    xy[query[ok]] = np.einsum("kc,kcd->kd", bary[ok], corners)
    return xy, query[ok]


def follow_front_kept(rest, xy, faces, loop, score):
    """:func:`follow_front`, kept when it does not lower ``score`` (the fit's IoU with the drawing,
    a function of the x-y (n, 2)): on a coarse mesh the rim triangles between the two sheets can
    spread further than the crumpled back did. Returns the x-y (n, 2) and the number of vertices
    moved (0 when not kept)."""
    followed, moved = follow_front(rest, xy, faces, loop)
    if not len(moved) or score(followed) < score(xy):
        return np.asarray(xy, dtype=np.float64), 0
    return followed, int(len(moved))


def coarse_overlap(mask, pixel_to_stage, faces, rows: int = SCORE_ROWS):
    """A function of a mesh's x-y (n, 2) giving the IoU of its front projection with ``mask`` (H, W)
    bool on a grid of about ``rows`` rows (every k-th pixel of the mask, k = H // rows);
    ``pixel_to_stage`` (3, 3) maps the mask's pixels to the x-y (row vectors, centres at +0.5)."""
    mask = np.asarray(mask, dtype=bool)
    k = max(1, mask.shape[0] // rows)
    small = mask[::k, ::k]
    to_px = np.linalg.inv(np.asarray(pixel_to_stage, dtype=np.float64))

    def score(xy):
        px = (transform_points_2d(xy, to_px) - 0.5) / k + 0.5
        return mask_iou(covered_pixels(px[faces], small.shape[1], small.shape[0]), small)

    return score
