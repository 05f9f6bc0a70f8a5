"""A skeleton drawn as bones: one octahedral stick per bone, rigidly bound to its parent joint (numpy).

A stage with a Skeleton and no mesh (``charanim bvh2usd`` output, a bare rig) is previewed through
this mesh: for every joint ``j`` with a parent ``p`` at a distance ``L > 0`` (bind pose, skeleton
space), a stick from ``p`` to ``j``: a ring of four points at 15 % of the way, radius ``0.08 L``
(at most 2.5 % of the skeleton's height), closed by the two ends: 6 points, 8 triangles. All its
points are bound to ``p`` with weight 1, so linear blend skinning moves it as UsdSkel moves the
joint. Bones of the character's left (roles of :func:`charanim_usd.anim.jointmap.assign_roles`)
are blue, of its right orange, the others grey: crossed legs show at a glance.
"""

from __future__ import annotations

import numpy as np

from charanim_usd.anim.jointmap import assign_roles

__all__ = ["LEFT_COLOUR", "RIGHT_COLOUR", "CENTRE_COLOUR", "bone_sticks"]

LEFT_COLOUR = (0.25, 0.45, 0.85)
RIGHT_COLOUR = (0.90, 0.55, 0.20)
CENTRE_COLOUR = (0.70, 0.70, 0.70)

# one stick: base 0, ring 1..4, tip 5
_TRIS = np.array(
    [[0, 2, 1], [0, 3, 2], [0, 4, 3], [0, 1, 4], [5, 1, 2], [5, 2, 3], [5, 3, 4], [5, 4, 1]], dtype=np.int64
)


def _perp(d):
    a = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(d, a)
    u /= np.linalg.norm(u)
    return u, np.cross(d, u)


def bone_sticks(bind_transforms, parents, joint_names=None):
    """Stick geometry of a skeleton's bones in its bind pose.

    Parameters
    ----------
    bind_transforms : ndarray, shape (J, 4, 4)
        Skeleton-space bind transforms (row-vector convention).
    parents : sequence of int, length J
    joint_names : sequence of str, optional
        For the left/right colours.

    Returns
    -------
    points : ndarray, shape (n, 3)
        Skeleton space (bind pose).
    triangles : ndarray of int, shape (m, 3)
    joint_indices : ndarray of int, shape (n, 1)
        The joint each point is bound to (weight 1).
    colours : ndarray, shape (m, 3)
        RGB of each triangle.
    """
    bind = np.asarray(bind_transforms, dtype=np.float64)
    pos = bind[:, 3, :3]
    parents = [int(p) for p in parents]
    height = float(np.ptp(pos, axis=0).max()) if len(pos) > 1 else 1.0
    side = {}
    if joint_names is not None:
        _, roles, _ = assign_roles(joint_names, parents, pos)
        side = {j: r[:2] for j, r in roles.items() if r[:2] in ("l_", "r_")}
    pts, tris, idx, cols = [], [], [], []
    for j, p in enumerate(parents):
        if p < 0:
            continue
        d = pos[j] - pos[p]
        length = float(np.linalg.norm(d))
        if length <= 1e-6 * max(height, 1e-12):
            continue
        d /= length
        r = min(0.08 * length, 0.025 * height)
        u, v = _perp(d)
        mid = pos[p] + 0.15 * length * d
        ring = [mid + r * (np.cos(a) * u + np.sin(a) * v) for a in np.arange(4) * (np.pi / 2)]
        base = len(pts) * 6
        pts.append(np.array([pos[p], *ring, pos[j]]))
        tris.append(_TRIS + base)
        idx.append(np.full(6, p))
        s = side.get(j, side.get(p))
        colour = LEFT_COLOUR if s == "l_" else RIGHT_COLOUR if s == "r_" else CENTRE_COLOUR
        cols.append(np.tile(colour, (len(_TRIS), 1)))
    if not pts:
        return (
            np.zeros((0, 3)),
            np.zeros((0, 3), dtype=np.int64),
            np.zeros((0, 1), dtype=np.int64),
            np.zeros((0, 3)),
        )
    return (
        np.concatenate(pts),
        np.concatenate(tris),
        np.concatenate(idx)[:, None],
        np.concatenate(cols),
    )
