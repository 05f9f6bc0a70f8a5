"""Parts seen end-on (feet, toes): their inside follows their drawn outline by one smooth warp.

A foot points into the depth, so the front view sees it end-on: the toe's front face, the
heel behind it and the sole under them all project into the shoe's outline, as layers of the
2D mesh that only the outline ties to the drawing. ARAP keeps those inner layers as rigid as
it can, so when a drawn shoe is much wider or flatter than the template's the outline stretches
to it while the toe layer stays the template's size and is squashed against the sole: the toe
comes out a thin blade (on the bundled demo its tip keeps under a third of the template's height,
the rest of the foot over a half), seen from the side at rest and as a spike once the foot turns
in a walk.

:class:`EndOnParts` moves the inside of each such part by a thin-plate spline warp of the front
plane (scipy's ``RBFInterpolator``) that takes the template's silhouette vertices of the part to
where the fit put them on the drawing's contour: the template's shoe, carried onto the drawn one
as a whole, its toe as high over the sole as the template's in proportion and its layers (toe
in front, heel behind) on the same warp, so they stay stacked. The spline's affine part scales
the shoe to the drawn width and height; its bending follows an outline that is not an affine
image of the template's (a foot drawn pointing sideways), so the inside stays within it. A
vertex's share of the warp is its skin weight on the part's joints times how much each joint
points into the depth (:func:`charanim_usd.fit.thickness.end_on_share`, the thickness refit's
ramp), so the ankle blends into the leg ARAP placed. Silhouette vertices stay on the contour,
and no vertex goes below the part's lowest one (the drawn sole).
A part with too few silhouette vertices, or whose best affine map would turn it over or flatten
it, keeps ARAP's positions. The fold repair runs after it as after ARAP alone.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import RBFInterpolator

from charanim_usd.fit.skeleton import skin_weight_matrix
from charanim_usd.fit.thickness import bone_directions, end_on_share

__all__ = ["EndOnParts", "MIN_LOOP_VERTICES", "MAX_STRETCH"]

#: Silhouette vertices of a part (share >= 0.5) needed to fit its map.
MIN_LOOP_VERTICES = 6
#: Largest ratio of two singular values: silhouette vertices of a part spread this much more one
#: way than the other (nearly collinear), or an affine map of them stretching one way this much
#: more, are not trusted.
MAX_STRETCH = 8.0


class EndOnParts:
    """The end-on parts of a template in its front view (precomputed), and :meth:`solve`.

    Parameters
    ----------
    front : ndarray, shape (n, 3)
        The template's front-view points (the start of the fit, posed or at rest).
    joints : ndarray, shape (J, 3)
        Its joints in the same view.
    parents : ndarray of int, shape (J,)
    joint_indices, joint_weights : ndarray, shape (n, k)
        Skin influences.
    loop : ndarray of int, shape (m,)
        The silhouette loop S.
    """

    def __init__(self, front, joints, parents, joint_indices, joint_weights, loop):
        front = np.asarray(front, dtype=np.float64)
        parents = np.asarray(parents, dtype=np.int64)
        c = end_on_share(bone_directions(joints, parents)[1])
        weights = skin_weight_matrix(joint_indices, joint_weights, len(parents))
        self.rest = front[:, :2]
        self.on_loop = np.zeros(len(front), dtype=bool)
        self.on_loop[np.asarray(loop, dtype=np.int64)] = True
        self.parts = []  # (vertex ids, their shares, loop vertex ids of the part)
        for part in _connected(np.flatnonzero(c > 0), parents):
            share_v = np.asarray(weights[:, part] @ c[part]).ravel()
            ids = np.flatnonzero(share_v > 1e-6)
            anchors = ids[self.on_loop[ids] & (share_v[ids] >= 0.5)]
            if len(anchors) >= MIN_LOOP_VERTICES:
                self.parts.append((ids, share_v[ids], anchors))

    def solve(self, xy: np.ndarray) -> tuple[np.ndarray, int]:
        """The fitted x-y (n, 2) with each end-on part's inside on its outline's warp.

        Returns the new positions and how many parts were moved.
        """
        out = np.array(xy, dtype=np.float64, copy=True)
        moved = 0
        for ids, share, anchors in self.parts:
            src, dst = _merged(self.rest[anchors], out[anchors])
            if len(src) < MIN_LOOP_VERTICES or not _trusted(src, dst):
                continue
            try:
                warp = RBFInterpolator(src, dst, kernel="thin_plate_spline")
            except np.linalg.LinAlgError:  # degenerate anchors: keep ARAP's positions
                continue
            free = ~self.on_loop[ids]
            v, s = ids[free], share[free, None]
            to = warp(self.rest[v])
            # the spline may carry a sole's inside below the drawn sole: no lower than the part's
            # lowest silhouette vertex (the ground the fit's clean-up would lift it back to)
            to[:, 1] = np.maximum(to[:, 1], dst[:, 1].min())
            out[v] = (1.0 - s) * out[v] + s * to
            moved += 1
        return out, moved


def _merged(src: np.ndarray, dst: np.ndarray):
    """Anchors (k, 2) -> (k, 2) with coincident sources (a seam's split vertices) merged, their
    targets averaged: an interpolating spline needs distinct sources."""
    uniq, inverse = np.unique(src, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    total = np.zeros_like(uniq)
    np.add.at(total, inverse, dst)
    return uniq, total / np.bincount(inverse, minlength=len(uniq))[:, None]


def _trusted(src: np.ndarray, dst: np.ndarray) -> bool:
    """Whether the least-squares affine map from ``src`` (k, 2) to ``dst`` (k, 2) keeps the part's
    orientation and does not flatten it, with sources that are not nearly collinear."""
    spread = np.linalg.svd(src - src.mean(axis=0), compute_uv=False)
    if spread[-1] <= spread[0] / MAX_STRETCH:
        return False
    m, *_ = np.linalg.lstsq(np.c_[src, np.ones(len(src))], dst, rcond=None)
    sv = np.linalg.svd(m[:2], compute_uv=False)
    return bool(np.linalg.det(m[:2]) > 0 and sv[-1] > sv[0] / MAX_STRETCH)


def _connected(joints: np.ndarray, parents: np.ndarray) -> list:
    """The given joints grouped into chains connected through parent links (lists of ids)."""
    chosen = set(int(j) for j in joints)
    root = {}
    for j in sorted(chosen):
        r = j
        while parents[r] >= 0 and int(parents[r]) in chosen:
            r = int(parents[r])
        root.setdefault(r, []).append(j)
    return [np.asarray(v, dtype=np.int64) for v in root.values()]
