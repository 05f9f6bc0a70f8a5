"""The outline shell's geometry: a smooth envelope of the mesh, the line's width outside it.

An inverted-hull outline is a copy of the mesh pushed out by the line's width, with its faces
reversed: a rasterizer that culls back faces draws only the part of the copy that lies behind the
character, seen around its silhouette as a line of the copy's colour
(:mod:`charanim_usd.usd.outline` writes it). A fitted surface is often wrinkled along its rim (the
fit's ridges on arms and legs): a copy that follows the wrinkles shows their little silhouettes as
hairs, and a copy smoothed on its own sinks between the ridges, so the line breaks into dashes.
The shell is therefore the surface's smoothed copy pushed out by the width plus the height its
nearby ridges stand out of that copy: one smooth line that clears every ridge. Points that share a
position (UV or normal seams of the authored mesh) move together, along the normal of the welded
surface, so the shell has no cracks where the mesh has seams.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse

from charanim_usd.core.geometry import vertex_normals
from charanim_usd.errors import TextureError

__all__ = ["inflate"]


def inflate(
    points: np.ndarray, faces: np.ndarray, width: float, smooth: int = 20, fair: int = 10, reach: int = 1
):
    """Points moved ``width`` along the outward unit normal of the welded surface, and the faces
    worth keeping in the shell.

    The normals are smoothed over ``smooth`` rounds of averaging with their neighbours along the
    mesh's edges (renormalised each round): a wrinkled surface's raw normals cross each other, and
    an offset along them folds the shell through the mesh, where it would show as dark hairs.

    Parameters
    ----------
    points : (n, 3) float
    faces : (m, 3) int
        Triangles counter-clockwise seen from outside (outward normals).
    width : float
        Distance in the points' units (>= 0).
    smooth : int
        Rounds of normal smoothing.
    fair : int
        Rounds of Taubin (lambda 0.5, mu -0.53) smoothing of the surface the shell envelopes
        (:func:`_enveloped`): a fold of the fitted surface narrower than the line would otherwise
        show its own little silhouette line; 0 offsets the surface itself.
    reach : int
        Rings of neighbours over which the envelope clears the surface's ridges.

    Returns
    -------
    points : (n, 3) float64
        A point no non-degenerate triangle uses stays where it is.
    keep : (m,) bool
        Shell faces that face the way the smoothed normals do at their corners. A face turned over
        (a fold the shell keeps) would face outward once the shell is reversed and show in front
        of the character: it is left out of the shell (its hole lies behind the mesh).

    Raises
    ------
    TextureError
        A negative or non-finite width, malformed arrays.
    """
    p = np.asarray(points, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if p.ndim != 2 or p.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise TextureError(f"shell: need points (n, 3) and faces (m, 3), got {p.shape} and {f.shape}")
    if not np.isfinite(width) or width < 0:
        raise TextureError(f"shell: the width must be finite and >= 0, got {width}")
    if len(p) == 0 or len(f) == 0:
        return p.copy(), np.ones(len(f), dtype=bool)
    size = float(np.ptp(p, axis=0).max()) or 1.0
    key = np.rint(p / (1e-7 * size)).astype(np.int64)
    _, weld = np.unique(key, axis=0, return_inverse=True)
    weld = weld.ravel()
    welded_faces = weld[f]
    centre = np.zeros((weld.max() + 1, 3))
    centre[weld] = p
    normals = vertex_normals(centre, welded_faces)
    n = len(centre)
    i = welded_faces[:, [0, 1, 2, 1, 2, 0]].ravel()
    j = welded_faces[:, [1, 2, 0, 0, 1, 2]].ravel()
    adjacency = sparse.coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n)).tocsr()
    adjacency = adjacency + sparse.identity(n, format="csr")
    for _ in range(int(smooth)):
        summed = adjacency @ normals
        length = np.linalg.norm(summed, axis=1, keepdims=True)
        normals = np.divide(summed, length, out=np.zeros_like(summed), where=length > 0)
    shell = centre + width * normals
    if fair > 0:
        shell = _enveloped(centre, normals, adjacency, width, int(fair), int(reach))
    out = shell[weld]
    face_n = np.cross(out[f[:, 1]] - out[f[:, 0]], out[f[:, 2]] - out[f[:, 0]])
    keep = np.einsum("ij,ij->i", face_n, normals[welded_faces].sum(axis=1)) > 0
    return out, keep


def _taubin(points, mean_of, rounds: int):
    """``rounds`` of Taubin's lambda/mu smoothing (0.5, -0.53) of ``points`` (n, 3) with the
    neighbour-mean operator ``mean_of`` (n, n): flattens wrinkles without shrinking a smooth surface."""
    out = points
    for _ in range(rounds):
        for factor in (0.5, -0.53):
            out = out + factor * (mean_of @ out - out)
    return out


def _enveloped(centre, normals, adjacency, width: float, fair: int, reach: int):
    """The shell as a smooth envelope of the surface: the surface's Taubin-smoothed copy, pushed out
    along the smoothed normals by ``width`` plus how far the surface stands out of that copy nearby.

    A wrinkled surface's silhouette is the tops of its ridges; a shell smoothed on its own cuts
    through them (and through a thin body's rim, which smoothing rounds inward), so the line
    breaks into dashes in the valleys between ridges. Here the standing-out height (along the
    normal) is taken at its largest over ``reach`` rings of neighbours, then averaged over as many:
    the shell clears every ridge top near a point by about ``width`` and stays smooth, so the line
    is whole (a little wider over the valleys) and has no folds of its own.
    """
    n = len(centre)
    off = adjacency - sparse.identity(n, format="csr")
    degree = np.asarray(off.sum(axis=1)).ravel()
    mean_of = sparse.diags(np.divide(1.0, degree, out=np.zeros(n), where=degree > 0)) @ off
    smooth = _taubin(centre, mean_of, fair)
    height = np.einsum("ij,ij->i", centre - smooth, normals)
    rows = adjacency.tocsr()
    for _ in range(reach):  # the largest over the ring (the identity is in the adjacency)
        height = np.maximum.reduceat(height[rows.indices], rows.indptr[:-1])
    ring = sparse.diags(1.0 / np.maximum(np.asarray(rows.sum(axis=1)).ravel(), 1.0)) @ rows
    for _ in range(reach):
        height = ring @ height
    return smooth + (width + np.maximum(height, 0.0))[:, None] * normals
