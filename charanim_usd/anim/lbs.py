"""Linear blend skinning exactly as UsdSkel defines it, in numpy (no pxr).

UsdSkel ("UsdSkel Introduction: Skinning a Point (Linear Blend Skinning)", and
``UsdSkelSkinPointsLBS``) skins a point given in the mesh's local space, in USD's row-vector
convention, as::

    p_skel = sum_i  w_i * ( [p_local, 1] @ geomBindTransform @ inv(bindTransform[j_i]) @ skelSpace[j_i] )

where ``skelSpace[j]`` is joint ``j``'s transform in skeleton space at the time evaluated,
``bindTransform[j]`` its (skeleton space) bind transform, and ``inv(bind) @ skelSpace`` is what
``UsdSkelSkeletonQuery::ComputeSkinningTransforms`` returns. The weights are used as given (UsdSkel
does not renormalize them); joint influences with weight 0 are skipped.

Matrices follow USD's row-vector convention (``np.array(Gf.Matrix4d)``): a point is
``[x, y, z, 1] @ M``, translation in ``M[3, :3]``, ``world_child = local_child @ world_parent``.
All matrices are assumed affine (last column ``(0, 0, 0, 1)``), as UsdSkel's skinning assumes.
Quaternions and rotation matrices are those of :mod:`charanim_usd.core.rotations`; joint
hierarchies those of :mod:`charanim_usd.core.hierarchy`.

Contents
--------
- :func:`make_transforms`: joint local matrices from translations, quaternions (w, x, y, z) and
  scales, as ``UsdSkel.MakeTransform`` (scale, then rotate, then translate).
- :func:`local_to_skel`: compose joint local transforms into skeleton space.
- :func:`skinning_transforms`: ``inv(bind) @ skelSpace`` per joint.
- :func:`reference`: the formula above, influence by influence, one pose.
- :class:`LinearBlendSkinner`: the fast path: a sparse (points x 4*joints) matrix, built once,
  times every frame's skinning matrices in one sparse-dense product.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from charanim_usd.core.hierarchy import check_parents, topological_order
from charanim_usd.core.rotations import quat_to_matrix
from charanim_usd.errors import SkinningError

__all__ = [
    "make_transforms",
    "local_to_skel",
    "skinning_transforms",
    "reference",
    "LinearBlendSkinner",
]


def make_transforms(translations, rotations, scales=None) -> np.ndarray:
    """Joint local matrices from components, as ``UsdSkel.MakeTransform(s)``.

    ``M = S @ R @ T`` in the row-vector convention: scale first, then rotate, then translate.

    Parameters
    ----------
    translations : array_like, shape (..., 3)
    rotations : array_like, shape (..., 4)
        Quaternions (w, x, y, z), used as given, not renormalized, as USD does;
        ``Vt.QuatfArray`` as numpy is (x, y, z, w): reorder first.
    scales : array_like, shape (..., 3), optional
        Per-axis scales; ones when None.

    Returns
    -------
    numpy.ndarray, shape (..., 4, 4), float64

    Raises
    ------
    SkinningError
        If the component shapes do not agree.
    """
    t = np.asarray(translations, dtype=np.float64)
    q = np.asarray(rotations, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise SkinningError(f"quaternions must have shape (..., 4) (w, x, y, z), got {q.shape}")
    rot = quat_to_matrix(q)  # used as given, not renormalized, as GfMatrix3d::SetRotate(GfQuatd)
    s = np.ones(t.shape) if scales is None else np.asarray(scales, dtype=np.float64)
    if t.shape[-1:] != (3,) or s.shape != t.shape or rot.shape[:-2] != t.shape[:-1]:
        raise SkinningError(
            f"joint transform components disagree: translations {t.shape}, "
            f"rotations {rot.shape[:-2] + (4,)}, scales {s.shape}"
        )
    m = np.zeros(t.shape[:-1] + (4, 4))
    m[..., :3, :3] = s[..., :, None] * rot  # diag(s) @ R
    m[..., 3, :3] = t
    m[..., 3, 3] = 1.0
    return m


def local_to_skel(local, parents) -> np.ndarray:
    """Compose joint local transforms into skeleton space: ``skel[j] = local[j] @ skel[parent[j]]``.

    Parameters
    ----------
    local : array_like, shape (J, 4, 4) or (F, J, 4, 4)
        Joint local transforms (row-vector), in the same joint order as ``parents``.
    parents : array_like of int, shape (J,)
        Parent index of each joint, -1 for roots. Parents need not precede children.

    Returns
    -------
    numpy.ndarray, same shape as ``local``, float64
        Joint transforms in skeleton space (roots: their local transform).

    Raises
    ------
    SkinningError
        If the shapes disagree.
    HierarchyError
        If a parent index is out of range or the hierarchy has a cycle.
    """
    loc = np.asarray(local, dtype=np.float64)
    par = np.asarray(parents, dtype=np.int64).reshape(-1)
    if loc.ndim not in (3, 4) or loc.shape[-2:] != (4, 4) or loc.shape[-3] != len(par):
        raise SkinningError(f"local transforms {loc.shape} do not match {len(par)} parents")
    check_parents(par, len(par))
    out = np.empty_like(loc)
    for j in topological_order(par):
        p = par[j]
        out[..., j, :, :] = loc[..., j, :, :] if p < 0 else loc[..., j, :, :] @ out[..., p, :, :]
    return out


def skinning_transforms(skel_transforms, bind_transforms) -> np.ndarray:
    """``inv(bind[j]) @ skel[j]`` for every joint (and frame), as ``ComputeSkinningTransforms``.

    Parameters
    ----------
    skel_transforms : array_like, shape (J, 4, 4) or (F, J, 4, 4)
    bind_transforms : array_like, shape (J, 4, 4)

    Returns
    -------
    numpy.ndarray, same shape as ``skel_transforms``
    """
    skel = np.asarray(skel_transforms, dtype=np.float64)
    bind = np.asarray(bind_transforms, dtype=np.float64)
    if bind.ndim != 3 or skel.shape[-3:] != bind.shape:
        raise SkinningError(
            f"skeleton-space transforms {skel.shape} do not match bind transforms {bind.shape}"
        )
    return _inverse_bind(bind) @ skel


def _inverse_bind(bind: np.ndarray) -> np.ndarray:
    try:
        return np.linalg.inv(bind)
    except np.linalg.LinAlgError as exc:
        raise SkinningError(f"a bind transform is singular: {exc}") from None


def _check_influences(n_points: int, joint_indices, joint_weights, n_joints: int):
    idx = np.asarray(joint_indices)
    wts = np.asarray(joint_weights, dtype=np.float64)
    if idx.ndim == 1:
        idx = idx[:, None]
    if wts.ndim == 1:
        wts = wts[:, None]
    if idx.shape != wts.shape or idx.ndim != 2 or idx.shape[0] != n_points:
        raise SkinningError(
            f"joint_indices {idx.shape} and joint_weights {wts.shape} must both be ({n_points}, k)"
        )
    if idx.size and not np.issubdtype(idx.dtype, np.integer):
        raise SkinningError(f"joint_indices must be integers, got {idx.dtype}")
    idx = idx.astype(np.int64)
    bad = (idx < 0) | (idx >= n_joints)
    if np.any(bad & (wts != 0)):
        p, i = np.argwhere(bad & (wts != 0))[0]
        raise SkinningError(f"joint_indices[{p}, {i}] = {idx[p, i]} is out of range for {n_joints} joints")
    return idx, wts


def reference(points_local, joint_indices, joint_weights, geom_bind, bind_transforms, skel_transforms):
    """Skin points for one pose, written as the UsdSkel formula (the clear, slow path).

    Parameters
    ----------
    points_local : array_like, shape (n, 3)
        Points as authored on the mesh.
    joint_indices : array_like of int, shape (n, k)
        Influencing joints, indices into the skeleton's joint order.
    joint_weights : array_like, shape (n, k)
        Influence weights, used as given.
    geom_bind : array_like, shape (4, 4)
        ``primvars:skel:geomBindTransform`` (identity when not authored).
    bind_transforms : array_like, shape (J, 4, 4)
        Skeleton-space bind transforms.
    skel_transforms : array_like, shape (J, 4, 4)
        Skeleton-space joint transforms of the pose.

    Returns
    -------
    numpy.ndarray, shape (n, 3), float64
        Skinned points in skeleton space.

    Raises
    ------
    SkinningError
        On inconsistent shapes or a joint index out of range.
    """
    p = np.asarray(points_local, dtype=np.float64).reshape(-1, 3)
    bind = np.asarray(bind_transforms, dtype=np.float64)
    idx, wts = _check_influences(len(p), joint_indices, joint_weights, len(bind))
    skinning = skinning_transforms(skel_transforms, bind)  # (J, 4, 4): inv(bind_j) @ skel_j
    rest = np.hstack([p, np.ones((len(p), 1))]) @ np.asarray(geom_bind, dtype=np.float64)  # [p, 1] @ geomBind
    out = np.zeros((len(p), 3))
    for i in range(idx.shape[1]):  # sum over the k influences of every point
        w = wts[:, i]
        used = w != 0
        m = skinning[idx[used, i]]  # (n_used, 4, 4)
        out[used] += w[used, None] * np.einsum("nc,ncd->nd", rest[used], m)[:, :3]
    return out


class LinearBlendSkinner:
    """Fast linear blend skinning of one mesh over many frames (same result as :func:`reference`).

    The constructor builds a sparse matrix ``A`` (n x 4J) with ``A[p, 4 j + c] = sum of w_{p,i}
    over influences i with j_i = j, times rest[p, c]`` where ``rest = [p_local, 1] @ geomBind``,
    and the bind inverses. :meth:`solve` stacks every frame's skinning matrices
    ``inv(bind_j) @ skel_j`` (first three columns) into a dense (4J x 3F) matrix and forms all
    frames with one sparse-dense product ``A @ M``: skinning is linear in the per-joint matrices.

    Parameters
    ----------
    points_local : array_like, shape (n, 3)
    joint_indices : array_like of int, shape (n, k)
        Indices into the skeleton's joint order (the order of ``bind_transforms``).
    joint_weights : array_like, shape (n, k)
        Used as given (not renormalized), as UsdSkel does.
    geom_bind : array_like, shape (4, 4)
    bind_transforms : array_like, shape (J, 4, 4)

    Raises
    ------
    SkinningError
        On inconsistent shapes, a joint index out of range or a singular bind transform.
    """

    def __init__(self, points_local, joint_indices, joint_weights, geom_bind, bind_transforms):
        p = np.asarray(points_local, dtype=np.float64).reshape(-1, 3)
        bind = np.asarray(bind_transforms, dtype=np.float64)
        if bind.ndim != 3 or bind.shape[1:] != (4, 4):
            raise SkinningError(f"bind_transforms must be (J, 4, 4), got {bind.shape}")
        gb = np.asarray(geom_bind, dtype=np.float64)
        if gb.shape != (4, 4):
            raise SkinningError(f"geom_bind must be (4, 4), got {gb.shape}")
        idx, wts = _check_influences(len(p), joint_indices, joint_weights, len(bind))
        self.n_points = len(p)
        self.n_joints = len(bind)
        self.inverse_bind = _inverse_bind(bind)  # (J, 4, 4)
        rest = np.hstack([p, np.ones((len(p), 1))]) @ gb  # (n, 4)
        used = wts != 0
        rows = np.broadcast_to(np.arange(len(p))[:, None, None], idx.shape + (4,))[used]
        cols = (4 * idx[:, :, None] + np.arange(4))[used]
        vals = (wts[:, :, None] * rest[:, None, :])[used]
        # COO -> CSR sums duplicates (a joint listed twice for one point), as the formula does.
        self.matrix = sp.csr_matrix(
            (vals.ravel(), (rows.ravel(), cols.ravel())), shape=(len(p), 4 * self.n_joints)
        )

    def solve(self, skel_transforms) -> np.ndarray:
        """Skin the mesh for one pose or many frames.

        Parameters
        ----------
        skel_transforms : array_like, shape (J, 4, 4) or (F, J, 4, 4)
            Skeleton-space joint transforms, skeleton joint order.

        Returns
        -------
        numpy.ndarray, shape (n, 3) for one pose, (F, n, 3) for frames, float64
            Skinned points in skeleton space. The (F, n, 3) result is a transposed view of an
            (n, F, 3) buffer (not C-contiguous); copy it if contiguity matters.

        Raises
        ------
        SkinningError
            If the transforms do not have J joints.
        """
        skel = np.asarray(skel_transforms, dtype=np.float64)
        single = skel.ndim == 3
        if single:
            skel = skel[None]
        if skel.ndim != 4 or skel.shape[1:] != (self.n_joints, 4, 4):
            raise SkinningError(
                f"skeleton-space transforms must be (F, {self.n_joints}, 4, 4), got {skel.shape}"
            )
        n_frames = skel.shape[0]
        # (F, J, 4, 3) skinning matrices -> (J, 4, F, 3) -> (4J, 3F)
        m = np.matmul(self.inverse_bind[None], skel[..., :3])
        stacked = np.ascontiguousarray(m.transpose(1, 2, 0, 3)).reshape(4 * self.n_joints, 3 * n_frames)
        out = np.asarray(self.matrix @ stacked).reshape(self.n_points, n_frames, 3)
        return out[:, 0, :] if single else out.transpose(1, 0, 2)

    # a synonym that reads better at call sites about skinning
    skin = solve
