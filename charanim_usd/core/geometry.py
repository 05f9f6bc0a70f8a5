"""Mesh and polygon primitives shared by every step: normals, signed areas, point transforms, triangulation.

Conventions: points are row vectors; a 4x4 matrix maps them as ``[x, y, z, 1] @ M`` (USD's convention,
translation in the last row). Areas are signed, positive for counter-clockwise loops and triangles in a
y-up frame.
"""

from __future__ import annotations

import numpy as np

from charanim_usd.errors import TemplateError

__all__ = [
    "face_normals",
    "vertex_normals",
    "signed_area",
    "triangle_signed_areas",
    "transform_points",
    "transform_points_2d",
    "triangulate",
]


def _mesh_arrays(points, faces) -> tuple:
    """``points`` as float64 and ``faces`` as (m, 3) int64 arrays (no copy when they already are)."""
    return np.asarray(points, dtype=np.float64), np.asarray(faces, dtype=np.int64).reshape(-1, 3)


def face_normals(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unnormalized triangle normals ``(b - a) x (c - a)`` (twice the area times the unit normal).

    Parameters
    ----------
    points : numpy.ndarray
        (n, 3) vertex positions.
    faces : numpy.ndarray
        (m, 3) int triangles.

    Returns
    -------
    numpy.ndarray
        (m, 3) float64.
    """
    p, f = _mesh_arrays(points, faces)
    return np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])


def vertex_normals(points: np.ndarray, faces: np.ndarray, *, normalize: bool = True) -> np.ndarray:
    """Area-weighted vertex normals of a triangle mesh.

    Each triangle adds its :func:`face_normals` vector to its three corners. A right-handed mesh's
    counter-clockwise faces give outward normals.

    Parameters
    ----------
    points, faces : numpy.ndarray
        (n, 3) vertex positions and (m, 3) int triangles, as in :func:`face_normals`.
    normalize : bool
        Divide each sum by its length (a vertex no non-degenerate triangle uses gets (0, 0, 0));
        False returns the area-weighted sums themselves.

    Returns
    -------
    numpy.ndarray
        (n, 3) float64.
    """
    p, f = _mesh_arrays(points, faces)
    face_n = face_normals(p, f)
    acc = np.zeros_like(p)
    for k in range(3):
        np.add.at(acc, f[:, k], face_n)
    if not normalize:
        return acc
    length = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.divide(acc, length, out=np.zeros_like(acc), where=length > 0)


def signed_area(loop) -> float:
    """Shoelace signed area of a closed polygon.

    Parameters
    ----------
    loop : array_like
        (n, 2) points, closed implicitly (last point to first).

    Returns
    -------
    float
        Positive when the loop runs counter-clockwise in a y-up frame.
    """
    p = np.asarray(loop, dtype=np.float64).reshape(-1, 2)
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def triangle_signed_areas(xy: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Signed areas of 2D triangles.

    Parameters
    ----------
    xy : numpy.ndarray
        (n, 2) points.
    faces : numpy.ndarray
        (m, 3) int triangles.

    Returns
    -------
    numpy.ndarray
        (m,) float64, positive for counter-clockwise triangles (y up).
    """
    a, b, c = xy[faces[:, 0]], xy[faces[:, 1]], xy[faces[:, 2]]
    return 0.5 * ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1]))


def barycentric_2d(p, a, b, c, degenerate: float = 1e-9) -> np.ndarray:
    """2D barycentric coordinates (..., 3) of points ``p`` in triangles ``(a, b, c)`` (all (..., 2));
    -inf where a triangle is degenerate: its doubled area at most ``degenerate`` times the sum of
    its two edges' squared lengths from ``a`` (0: only a zero area)."""
    v0, v1, v2 = b - a, c - a, p - a
    den = v0[..., 0] * v1[..., 1] - v0[..., 1] * v1[..., 0]
    size = np.einsum("...i,...i", v0, v0) + np.einsum("...i,...i", v1, v1)
    ok = np.abs(den) > degenerate * size
    den = np.where(ok, den, 1.0)
    v = (v2[..., 0] * v1[..., 1] - v2[..., 1] * v1[..., 0]) / den
    w = (v0[..., 0] * v2[..., 1] - v0[..., 1] * v2[..., 0]) / den
    bary = np.stack([1.0 - v - w, v, w], axis=-1)
    return np.where(ok[..., None], bary, -np.inf)


def transform_points(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """Map (n, 3) points by a 4x4 row-vector matrix: ``[x, y, z, 1] @ matrix`` (affine, no divide)."""
    p = np.asarray(points, dtype=np.float64)
    m = np.asarray(matrix, dtype=np.float64)
    return p @ m[:3, :3] + m[3, :3]


def transform_points_2d(points, matrix) -> np.ndarray:
    """Map (n, 2) points by a 3x3 row-vector matrix: ``[x, y, 1] @ matrix``, divided by w."""
    p = np.asarray(points, dtype=np.float64)
    h = np.column_stack([p, np.ones(len(p))]) @ np.asarray(matrix, dtype=np.float64)
    return h[:, :2] / h[:, 2:3]


def triangulate(counts: np.ndarray, indices: np.ndarray, where: str = "mesh"):
    """Fan-triangulate polygons.

    Parameters
    ----------
    counts : ndarray of int, shape (F,)
        faceVertexCounts.
    indices : ndarray of int, shape (sum(counts),)
        faceVertexIndices.
    where : str
        Names the mesh in error messages.

    Returns
    -------
    faces : ndarray of int, shape (M, 3)
    face_map : ndarray of int, shape (M,)
        The polygon each triangle comes from.

    Raises
    ------
    TemplateError
        A polygon with fewer than 3 vertices, or counts that do not add up to the indices.
    """
    counts = np.asarray(counts, dtype=np.int64)
    indices = np.asarray(indices, dtype=np.int64)
    if counts.size and counts.min() < 3:
        bad = int(np.argmax(counts < 3))
        raise TemplateError(f"{where}: face {bad} has {counts[bad]} vertices (at least 3 needed)")
    if counts.sum() != indices.size:
        raise TemplateError(
            f"{where}: faceVertexCounts add up to {counts.sum()} but faceVertexIndices has {indices.size} entries"
        )
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    ntri = counts - 2
    face_map = np.repeat(np.arange(counts.size), ntri)
    # corner k of fan triangle t of face f: (start, start + t + 1, start + t + 2)
    tri_in_face = np.arange(face_map.size) - np.repeat(np.cumsum(ntri) - ntri, ntri)
    base = starts[face_map]
    faces = np.stack([base, base + tri_in_face + 1, base + tri_in_face + 2], axis=1)
    return indices[faces], face_map
