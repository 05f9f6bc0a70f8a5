"""Thickness refit: scale each vertex's depth by how much its bones' silhouette widened or narrowed.

Follows "Animating Character Images in 3D Space" (thickness refit step): for every bone b_k,
d_k is the skin-weighted average distance from the silhouette vertices bound to it to the bone
before the fit, d'_k after the fit (fitted silhouette positions, refitted joints); each vertex's
depth is scaled by ``s_v = sum_k w_vk * d'_k / d_k``.

Definitions used here (front view space, distances in 2D x-y):

* **Bone of joint k**: the skin weights of UsdSkel attach a vertex to a joint, and the vertex
  moves with that joint's frame, i.e. with the bone going from the joint to its children. So
  bone k is the union of the segments from joint k to each of its children (a star for a joint
  with several children, e.g. hips or chest); for a leaf joint it is the joint's point itself.
  The distance from a point to bone k is the smallest 2D distance to those segments.
* **Ratios**: ``r_k = d'_k / d_k``, clipped to ``ratio_range`` (0.5-2 by default: a drawing much
  wider than the template, common in children's drawings, would otherwise get a body several times
  as deep as the template's and slab feet, whose depth is their length). A bone with no silhouette vertex
  bound to it (total weight ~ 0) or with ``d_k`` ~ 0 (below 1e-9 of the silhouette's size) gets
  ratio 1.
* **Scaling about the bone**: a vertex's reference depth is the skin-weighted average, over its
  influences k, of the depth of bone k at the vertex's nearest point on it (interpolated along
  the segment; measured before the fit). The new depth is
  ``z' = z_ref + s_v (z - z_ref)``, so a character standing away from z = 0 keeps its place and
  a uniform 2D scale by s about the bones scales depth by s about the bones. Vertices with no
  influence keep their z. The skeleton refit keeps joint depths, so the bones' depth is the
  same before and after.

No pxr here.
"""

from __future__ import annotations

import numpy as np

from charanim_usd.errors import FitError
from charanim_usd.fit.skeleton import checked_parents

__all__ = ["bone_segments", "distance_to_bones", "refit_thickness"]


def bone_segments(joints, parents):
    """Segments of every joint's bone (joint -> each child; a point for a leaf).

    Parameters
    ----------
    joints : (J, 3) array_like of float
    parents : (J,) array_like of int (-1 for roots)

    Returns
    -------
    owner : (S,) ndarray of int
        Joint of each segment, sorted (every joint owns at least one segment).
    start, end : (S, 3) ndarray of float
        Segment end points.
    """
    X = np.asarray(joints, dtype=np.float64)
    par = checked_parents(parents, X.shape[0])
    J = X.shape[0]
    child = np.flatnonzero(par >= 0)
    has_child = np.zeros(J, dtype=bool)
    has_child[par[child]] = True
    leaves = np.flatnonzero(~has_child)
    owner = np.concatenate([par[child], leaves])
    other = np.concatenate([child, leaves])
    order = np.argsort(owner, kind="stable")
    owner, other = owner[order], other[order]
    return owner, X[owner], X[other]


def distance_to_bones(points_xy, joint_ids, joints, parents):
    """2D distance from points to given bones, and the bone's depth at the nearest point.

    Parameters
    ----------
    points_xy : (P, 2) array_like of float
    joint_ids : (P,) array_like of int
        Bone (joint) to measure each point against.
    joints : (J, 3) array_like of float
    parents : (J,) array_like of int

    Returns
    -------
    distance : (P,) ndarray of float
    depth : (P,) ndarray of float
        z of the nearest point on the bone.
    """
    p = np.asarray(points_xy, dtype=np.float64)
    jid = np.asarray(joint_ids, dtype=np.int64)
    owner, a, b = bone_segments(joints, parents)
    J = np.asarray(joints).shape[0]
    count = np.bincount(owner, minlength=J)
    first = np.concatenate(([0], np.cumsum(count)[:-1]))
    rep = count[jid]  # >= 1 for every joint
    off = np.concatenate(([0], np.cumsum(rep)[:-1]))
    row_pair = np.repeat(np.arange(jid.size), rep)
    seg = first[jid][row_pair] + (np.arange(rep.sum()) - off[row_pair])
    e = b[seg, :2] - a[seg, :2]
    ee = np.einsum("ij,ij->i", e, e)
    t = np.einsum("ij,ij->i", p[row_pair] - a[seg, :2], e)
    t = np.clip(np.divide(t, ee, out=np.zeros_like(t), where=ee > 0), 0.0, 1.0)
    near = a[seg, :2] + t[:, None] * e
    dist = np.linalg.norm(p[row_pair] - near, axis=1)
    z = a[seg, 2] + t * (b[seg, 2] - a[seg, 2])
    order = np.lexsort((dist, row_pair))  # by point, then by distance
    pick = order[off]
    return dist[pick], z[pick]


def refit_thickness(
    vertices,
    fitted_xy,
    joints_before,
    joints_after,
    parents,
    joint_indices,
    joint_weights,
    silhouette,
    ratio_range=(0.5, 2.0),
):
    """New vertex depths from the change of the bones' silhouette distances.

    Parameters
    ----------
    vertices : (n, 3) array_like of float
        Front-view vertices before the fit (their z is the depth to rescale).
    fitted_xy : (n, 2) array_like of float
        Front-view x-y after the fit (ARAP result).
    joints_before, joints_after : (J, 3) array_like of float
        Front-view joint positions before the fit and after the skeleton refit.
    parents : (J,) array_like of int
        Parent joint, -1 for roots.
    joint_indices, joint_weights : (n, k) array_like
        Skin influences (indices into the J joints; weights summing to 1 per vertex, or 0 for
        unbound vertices).
    silhouette : (s,) array_like of int
        Vertex indices of the silhouette loop S.
    ratio_range : (float, float)
        Bounds of the ratios d'_k / d_k.

    Returns
    -------
    z : (n,) ndarray of float
        New front-view depth of every vertex (x-y are ``fitted_xy``).
    ratios : (J,) ndarray of float
        d'_k / d_k per joint's bone (1 where guarded).

    Raises
    ------
    FitError
        Shapes that do not match, indices out of range, non-finite input.
    """
    V = np.asarray(vertices, dtype=np.float64)
    Q = np.asarray(fitted_xy, dtype=np.float64)
    X0 = np.asarray(joints_before, dtype=np.float64)
    X1 = np.asarray(joints_after, dtype=np.float64)
    if V.ndim != 2 or V.shape[1] != 3:
        raise FitError(f"thickness: vertices must be (n, 3), got {V.shape}")
    n = V.shape[0]
    if Q.shape != (n, 2):
        raise FitError(f"thickness: fitted x-y must be ({n}, 2), got {Q.shape}")
    if X0.ndim != 2 or X0.shape[1] != 3 or X1.shape != X0.shape:
        raise FitError(f"thickness: joints must be two (J, 3) arrays, got {X0.shape} and {X1.shape}")
    for name, arr in (("vertices", V), ("fitted x-y", Q), ("joints", X0), ("fitted joints", X1)):
        if not np.all(np.isfinite(arr)):
            raise FitError(f"thickness: {name} contain NaN or inf")
    J = X0.shape[0]
    par = checked_parents(parents, J)
    ji = np.asarray(joint_indices)
    jw = np.asarray(joint_weights, dtype=np.float64)
    if ji.ndim == 1:
        ji, jw = ji[:, None], jw[:, None]
    if ji.shape != jw.shape or ji.shape[0] != n:
        raise FitError(f"thickness: influences {ji.shape} / {jw.shape} do not match {n} vertices")
    if ji.size and (ji.dtype.kind not in "iu" or ji.min() < 0 or ji.max() >= J):
        raise FitError(f"thickness: joint indices must be integers in [0, {J})")
    sil = np.asarray(silhouette)
    if sil.ndim != 1 or sil.dtype.kind not in "iu" or (sil.size and (sil.min() < 0 or sil.max() >= n)):
        raise FitError(f"thickness: silhouette must be a 1-D array of vertex indices in [0, {n})")
    ji = ji.astype(np.int64)
    lo, hi = float(ratio_range[0]), float(ratio_range[1])

    # --- d_k and d'_k over the silhouette vertices ------------------------------------------
    sj, sw = ji[sil].ravel(), jw[sil].ravel()
    sv = np.repeat(sil, ji.shape[1])
    keep = sw > 0
    sj, sw, sv = sj[keep], sw[keep], sv[keep]
    d0, _ = distance_to_bones(V[sv, :2], sj, X0, par)
    d1, _ = distance_to_bones(Q[sv], sj, X1, par)
    wsum = np.bincount(sj, sw, minlength=J)
    dk0 = np.bincount(sj, sw * d0, minlength=J)
    dk1 = np.bincount(sj, sw * d1, minlength=J)
    span = np.ptp(V[sil, :2], axis=0) if sil.size else np.ones(2)
    size = float(np.hypot(*span)) or 1.0
    ok = wsum > 1e-12
    dk0 = np.divide(dk0, wsum, out=np.zeros(J), where=ok)
    dk1 = np.divide(dk1, wsum, out=np.zeros(J), where=ok)
    ok &= dk0 > 1e-9 * size
    ratios = np.ones(J)
    ratios[ok] = np.clip(dk1[ok] / dk0[ok], lo, hi)

    # --- depth about the bones ----------------------------------------------------------------
    k = ji.shape[1]
    vv = np.repeat(np.arange(n), k)
    jj, ww = ji.ravel(), jw.ravel()
    keep = ww > 0
    vv, jj, ww = vv[keep], jj[keep], ww[keep]
    _, zb = distance_to_bones(V[vv, :2], jj, X0, par)
    vsum = np.bincount(vv, ww, minlength=n)
    bound = vsum > 1e-12
    zref = np.divide(np.bincount(vv, ww * zb, minlength=n), vsum, out=V[:, 2].copy(), where=bound)
    scale = np.divide(np.bincount(vv, ww * ratios[jj], minlength=n), vsum, out=np.ones(n), where=bound)
    z = zref + scale * (V[:, 2] - zref)
    return z, ratios
