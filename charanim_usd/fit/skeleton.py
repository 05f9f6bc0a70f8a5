"""Skeleton refit: joints follow the deformed front-view mesh through barycentric coordinates.

Follows "Animating Character Images in 3D Space" (skeleton refit step): every joint is recorded by
barycentric coordinates in a triangle of the projected template mesh T_xy that contains the
joint's 2D position, and moved with that triangle after the ARAP deformation.

Choice of the triangle (:class:`SkeletonRefit`), among the non-degenerate projected triangles:

1. The triangles whose 2D projection contains the joint's x-y (boundary included).
2. Among those, prefer the ones bound to the joint's bone: a joint is where its parent's bone
   meets its own, so a vertex counts as bound when it has a non-zero skin weight on the joint
   itself or on its parent. Triangles with all three vertices bound come first, then those with
   at least one bound vertex, then the rest.
3. Within the best tier, the triangle nearest to the joint in 3D: since the joint's x-y lies in
   the triangle's projection, that is the smallest ``|z_triangle(x, y) - z_joint|`` (the depth of
   the triangle's plane at the joint's x-y).
4. If no triangle contains the joint, the triangle nearest to it in 2D (point-to-triangle
   distance); its barycentric coordinates are then used unclamped (the joint moves with the
   affine map of that triangle, which is exact for any affine deformation).

Depth: the fit changes x-y only (ARAP in the front view), so a moved joint keeps its z. The
thickness refit (:mod:`charanim_usd.fit.thickness`) scales vertex depth about the bones, so the
bones' depth is what the character keeps.

New transforms (:func:`rebuild_transforms`): the bind transforms get the new joint positions as
translation and keep the template's orientations: a joint whose local +Y points at its only child in
the template (the convention of the bundled template and of DCCs such as Blender, which draw a bone
along its joint's +Y) is turned by the shortest arc that keeps it pointing at its moved child
(:func:`aim_bones`), so the fitted rig poses as well as the template's; every other joint (a
CesiumMan-like rig's own convention, leaves, joints with several children) keeps its rotation and
any scale exactly. The rest transforms are made consistent with them, ``rest_j = bind_j @ inv(bind_parent(j))`` (roots: ``rest_j = bind_j``), so
the fitted character's rest pose is its bind pose and skinning it there is the identity.

Matrices follow USD's row-vector convention: a point transforms as
``[x, y, z, 1] @ M``, translation in ``M[3, :3]``. No pxr here.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from charanim_usd.core.hierarchy import check_parents
from charanim_usd.core.rotations import quat_to_matrix, swing_quat
from charanim_usd.errors import FitError, HierarchyError

__all__ = [
    "SkeletonRefit",
    "rebuild_transforms",
    "aim_bones",
    "AIMED_DEGREES",
    "joint_positions",
    "checked_parents",
    "skin_weight_matrix",
]


def joint_positions(transforms) -> np.ndarray:
    """Translations of (J, 4, 4) row-vector transforms: ``(J, 3)`` joint positions."""
    return np.asarray(transforms, dtype=np.float64)[:, 3, :3].copy()


def checked_parents(parents, n_joints: int) -> np.ndarray:
    """:func:`charanim_usd.core.hierarchy.check_parents` for the fit: (J,) int64 parents.

    Raises
    ------
    FitError
        As :func:`~charanim_usd.core.hierarchy.check_parents` (the fit's steps raise FitError on bad
        arrays).
    """
    try:
        return check_parents(parents, n_joints, "skeleton")
    except HierarchyError as exc:
        raise FitError(str(exc)) from None


def skin_weight_matrix(joint_indices, joint_weights, n_joints: int) -> sp.csr_matrix:
    """Sparse (n, J) matrix of skin weights from (n, k) influence indices and weights.

    Raises
    ------
    FitError
        Shapes differ, or an index is outside ``[0, n_joints)``.
    """
    ji = np.asarray(joint_indices)
    jw = np.asarray(joint_weights, dtype=np.float64)
    if ji.ndim == 1:
        ji, jw = ji[:, None], jw[:, None]
    if ji.shape != jw.shape or ji.ndim != 2:
        raise FitError(f"skin: joint indices {ji.shape} and weights {jw.shape} must be the same (n, k) shape")
    if ji.size and (ji.dtype.kind not in "iu" or ji.min() < 0 or ji.max() >= n_joints):
        raise FitError(f"skin: joint indices must be integers in [0, {n_joints})")
    if not np.all(np.isfinite(jw)):
        raise FitError("skin: joint weights contain NaN or inf")
    n, k = ji.shape
    rows = np.repeat(np.arange(n), k)
    return sp.csr_matrix((jw.ravel(), (rows, ji.ravel())), shape=(n, n_joints))


class SkeletonRefit:
    """Record joints in projected triangles of the front-view mesh and move them with it.

    See the module docstring for the triangle choice (paper: "Animating Character Images in 3D
    Space", skeleton refit).

    Parameters
    ----------
    joints : (J, 3) array_like of float
        Joint positions in front view space (before the fit).
    vertices : (n, 3) array_like of float
        Mesh vertices in front view space (before the fit; all skinned meshes concatenated).
    faces : (m, 3) array_like of int
        Triangles into ``vertices``.
    joint_indices, joint_weights : (n, k) array_like
        Skin influences of every vertex (indices into the J joints).
    parents : (J,) array_like of int
        Parent joint index, -1 for roots.

    Raises
    ------
    FitError
        Malformed arrays, or no non-degenerate projected triangle.

    Attributes
    ----------
    triangle : (J,) ndarray of int
        Index into ``faces`` of each joint's triangle.
    barycentric : (J, 3) ndarray of float
        Barycentric coordinates of each joint's x-y in its triangle (sum 1; unclamped).
    inside : (J,) ndarray of bool
        The triangle contains the joint (False: nearest triangle fallback).
    bound : (J,) ndarray of int
        Tier of the chosen triangle: 2 all vertices bound to the joint or its parent, 1 some, 0 none.
    """

    def __init__(self, joints, vertices, faces, joint_indices, joint_weights, parents):
        X = np.asarray(joints, dtype=np.float64)
        V = np.asarray(vertices, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != 3 or not np.all(np.isfinite(X)):
            raise FitError(f"skeleton: joints must be a finite (J, 3) array, got shape {X.shape}")
        if V.ndim != 2 or V.shape[1] != 3 or not np.all(np.isfinite(V)):
            raise FitError(f"skeleton: vertices must be a finite (n, 3) array, got shape {V.shape}")
        F = np.asarray(faces)
        if F.ndim != 2 or F.shape[1] != 3 or F.dtype.kind not in "iu":
            raise FitError(f"skeleton: faces must be an (m, 3) integer array, got {F.shape} {F.dtype}")
        if F.size and (F.min() < 0 or F.max() >= V.shape[0]):
            raise FitError(f"skeleton: a face index is outside the {V.shape[0]} vertices")
        J = X.shape[0]
        par = checked_parents(parents, J)
        W = skin_weight_matrix(joint_indices, joint_weights, J)
        if W.shape[0] != V.shape[0]:
            raise FitError(f"skin: {W.shape[0]} influence rows for {V.shape[0]} vertices")

        a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
        e1, e2 = b[:, :2] - a[:, :2], c[:, :2] - a[:, :2]
        den = e1[:, 0] * e2[:, 1] - e2[:, 0] * e1[:, 1]
        span = np.ptp(V[:, :2], axis=0) if V.shape[0] else np.zeros(2)
        diag2 = float(span @ span) or 1.0
        good = np.abs(den) > 1e-12 * diag2
        if not good.any():
            raise FitError("skeleton: the mesh has no non-degenerate triangle in the front view")
        gi = np.flatnonzero(good)
        Fg, ag, e1, e2, den = F[gi], a[gi], e1[gi], e2[gi], den[gi]
        zg = np.stack([a[gi, 2], b[gi, 2], c[gi, 2]], axis=1)
        Wc = W.tocsc()

        tri = np.empty(J, dtype=np.int64)
        bary = np.empty((J, 3))
        inside = np.zeros(J, dtype=bool)
        tier_out = np.zeros(J, dtype=np.int64)
        tol = 1e-9
        # x-y boxes of the triangles, grown by what a barycentric tolerance of ``tol`` can reach
        # outside them: only the triangles whose box holds a joint are tried for it
        xy3 = np.stack([ag[:, :2], ag[:, :2] + e1, ag[:, :2] + e2], axis=1)
        lo, hi = xy3.min(axis=1), xy3.max(axis=1)
        grow = (4.0 * tol * (hi - lo).sum(axis=1))[:, None]
        lo, hi = lo - grow, hi + grow
        for j in range(J):  # loop over joints; vectorized over the triangles whose box holds it
            p = X[j, :2]
            near = np.flatnonzero(
                (lo[:, 0] <= p[0]) & (hi[:, 0] >= p[0]) & (lo[:, 1] <= p[1]) & (hi[:, 1] >= p[1])
            )
            d = p - ag[near, :2]
            l1 = (d[:, 0] * e2[near, 1] - e2[near, 0] * d[:, 1]) / den[near]
            l2 = (e1[near, 0] * d[:, 1] - d[:, 0] * e1[near, 1]) / den[near]
            l0 = 1.0 - l1 - l2
            hit = (l0 >= -tol) & (l1 >= -tol) & (l2 >= -tol)
            cont = near[hit]
            l0, l1, l2 = l0[hit], l1[hit], l2[hit]
            wj = Wc[:, j].toarray().ravel()
            if par[j] >= 0:
                wj = wj + Wc[:, par[j]].toarray().ravel()
            if cont.size:
                nb = (wj[Fg[cont]] > 0).sum(axis=1)
                zt = l0 * zg[cont, 0] + l1 * zg[cont, 1] + l2 * zg[cont, 2]
                tier = (nb == 3).astype(np.int64) + (nb > 0)  # 2 all bound, 1 some, 0 none
                order = np.lexsort((np.abs(zt - X[j, 2]), -tier))  # best tier, then nearest
                best = cont[order[0]]
                bary[j] = (l0[order[0]], l1[order[0]], l2[order[0]])
                inside[j] = True
            else:
                best = int(np.argmin(self._dist_to_triangles(p, ag[:, :2], e1, e2)))
                bary[j] = self._barycentric(p, ag[best, :2], e1[best], e2[best], den[best])
            nbb = int((wj[Fg[best]] > 0).sum())
            tier_out[j] = 2 if nbb == 3 else (1 if nbb else 0)
            tri[j] = gi[best]
        self.triangle = tri
        self.barycentric = bary
        self.inside = inside
        self.bound = tier_out
        self._faces = F
        self._z = X[:, 2].copy()
        self.n_vertices = V.shape[0]

    @staticmethod
    def _barycentric(p, a, e1, e2, den) -> tuple:
        """Barycentric coordinates (l0, l1, l2) of the point p (2,) in the triangle a, a + e1, a + e2
        (``den`` its doubled signed area), as the joint loop computes them."""
        d = p - a
        l1 = (d[0] * e2[1] - e2[0] * d[1]) / den
        l2 = (e1[0] * d[1] - d[0] * e1[1]) / den
        return 1.0 - l1 - l2, l1, l2

    @staticmethod
    def _dist_to_triangles(p, a, e1, e2) -> np.ndarray:
        """2D distance from point p to each triangle's three edges (p outside all of them)."""
        best = np.full(a.shape[0], np.inf)
        for s, e in ((a, e1), (a, e2), (a + e1, e2 - e1)):
            ee = np.einsum("ij,ij->i", e, e)
            t = np.clip(np.einsum("ij,ij->i", p - s, e) / np.where(ee > 0, ee, 1.0), 0.0, 1.0)
            best = np.minimum(best, np.linalg.norm(p - (s + t[:, None] * e), axis=1))
        return best

    def solve(self, vertices_xy) -> np.ndarray:
        """Joint positions after the fit.

        Parameters
        ----------
        vertices_xy : (n, 2) or (n, 3) array_like of float
            Fitted front-view vertex positions (only x-y are used).

        Returns
        -------
        joints : (J, 3) ndarray of float
            x-y moved with each joint's triangle (barycentric), z kept.

        Raises
        ------
        FitError
            Wrong shape or non-finite positions.
        """
        P = np.asarray(vertices_xy, dtype=np.float64)
        if P.ndim != 2 or P.shape[0] != self.n_vertices or P.shape[1] not in (2, 3):
            raise FitError(f"skeleton: fitted vertices must be ({self.n_vertices}, 2), got {P.shape}")
        if not np.all(np.isfinite(P[:, :2])):
            raise FitError("skeleton: fitted vertices contain NaN or inf")
        corners = P[self._faces[self.triangle], :2]  # (J, 3, 2)
        xy = np.einsum("jk,jkd->jd", self.barycentric, corners)
        return np.c_[xy, self._z]


def rebuild_transforms(bind_transforms, parents, joints) -> tuple[np.ndarray, np.ndarray]:
    """New bind and rest transforms for moved joints.

    Parameters
    ----------
    bind_transforms : (J, 4, 4) array_like of float
        Template bind transforms, skeleton space, row-vector convention.
    parents : (J,) array_like of int
        Parent index, -1 for roots.
    joints : (J, 3) array_like of float
        New joint positions in skeleton space.

    Returns
    -------
    bind : (J, 4, 4) ndarray
        Upper 3x3 (rotation and any scale) kept or turned with its bone (:func:`aim_bones`),
        translation row ``bind[j, 3, :3] = joints[j]``.
    rest : (J, 4, 4) ndarray
        Local transforms consistent with ``bind``: ``rest[j] = bind[j] @ inv(bind[parents[j]])``,
        ``rest[j] = bind[j]`` for roots; forward kinematics of ``rest`` gives ``bind`` back.

    Raises
    ------
    FitError
        Malformed arrays or singular bind transforms.
    """
    B = np.array(bind_transforms, dtype=np.float64)
    if B.ndim != 3 or B.shape[1:] != (4, 4):
        raise FitError(f"skeleton: bind transforms must be (J, 4, 4), got {B.shape}")
    J = B.shape[0]
    par = checked_parents(parents, J)
    X = np.asarray(joints, dtype=np.float64)
    if X.shape != (J, 3) or not np.all(np.isfinite(X)):
        raise FitError(f"skeleton: joints must be a finite ({J}, 3) array, got {X.shape}")
    B[:, :3, :3] = aim_bones(B, par, X)
    B[:, 3, :3] = X
    try:
        inv = np.linalg.inv(B)
    except np.linalg.LinAlgError as exc:
        raise FitError(f"skeleton: a bind transform is singular: {exc}") from exc
    rest = B.copy()
    has = par >= 0
    rest[has] = B[has] @ inv[par[has]]
    return B, rest


#: A template joint whose local +Y is within this angle of its only child is kept aimed at it.
AIMED_DEGREES = 1.0


def aim_bones(bind_transforms, parents, joints) -> np.ndarray:
    """The upper 3x3 of the bind transforms for moved joints, each aimed bone kept aimed at its child.

    Parameters
    ----------
    bind_transforms : (J, 4, 4) array_like of float
        Template bind transforms, skeleton space, row-vector convention (rows 0-2: the joint's local
        axes, row 3: its position).
    parents : (J,) array_like of int
        Parent index, -1 for roots (checked).
    joints : (J, 3) array_like of float
        New joint positions in skeleton space.

    Returns
    -------
    (J, 3, 3) ndarray
        For a joint with one child (at another position, before and after) whose local +Y (row 1) is
        within :data:`AIMED_DEGREES` of it in the template: the template's 3x3 followed by the
        shortest-arc rotation from the old bone direction to the new one (row 1 then points at the
        moved child, scale and roll carried along); every other joint: the template's 3x3.
    """
    B = np.asarray(bind_transforms, dtype=np.float64)
    X = np.asarray(joints, dtype=np.float64)
    par = np.asarray(parents)
    upper = B[:, :3, :3].copy()
    children = [np.flatnonzero(par == j) for j in range(len(B))]
    cos_aimed = np.cos(np.radians(AIMED_DEGREES))
    for j, kids in enumerate(children):
        if len(kids) != 1:
            continue
        old, new = B[kids[0], 3, :3] - B[j, 3, :3], X[kids[0]] - X[j]
        y = upper[j, 1]
        lengths = np.linalg.norm(old), np.linalg.norm(new), np.linalg.norm(y)
        if min(lengths) < 1e-9 or old @ y < cos_aimed * lengths[0] * lengths[2]:
            continue
        upper[j] = upper[j] @ quat_to_matrix(swing_quat(old / lengths[0], new / lengths[1]))[0]
    return upper
