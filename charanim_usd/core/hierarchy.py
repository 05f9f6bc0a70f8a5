"""Joint hierarchies as parent arrays: validation, depths, topological order, children and subtree
sizes, forward kinematics.

A hierarchy of J joints is an int array ``parents`` of shape (J,): the parent's index, -1 for a root.
Transforms follow USD's row-vector convention, so a joint's world transform is
``world[j] = local[j] @ world[parents[j]]``.
"""

from __future__ import annotations

import numpy as np

from charanim_usd.errors import HierarchyError

__all__ = [
    "check_parents",
    "joint_depths",
    "topological_order",
    "forward_kinematics",
    "children",
    "subtree_sizes",
]


def check_parents(parents, n_joints: int, where: str = "skeleton") -> np.ndarray:
    """Validate a parent array.

    Parameters
    ----------
    parents : array_like
        (J,) integer parent indices, -1 for roots.
    n_joints : int
        J.
    where : str
        Names the hierarchy in error messages.

    Returns
    -------
    numpy.ndarray
        (J,) int64 copy.

    Raises
    ------
    HierarchyError
        Wrong shape or dtype, or an index outside ``[-1, J)`` or equal to the joint's own.
    """
    p = np.asarray(parents)
    if p.shape != (n_joints,) or p.dtype.kind not in "iu":
        raise HierarchyError(
            f"{where}: parents must be a ({n_joints},) integer array, got {p.shape} {p.dtype}"
        )
    p = p.astype(np.int64)
    bad = np.flatnonzero((p < -1) | (p >= n_joints) | (p == np.arange(n_joints)))
    if bad.size:
        j = int(bad[0])
        raise HierarchyError(f"{where}: joint {j} has an invalid parent index {int(p[j])}")
    return p


def joint_depths(parents, where: str = "skeleton") -> np.ndarray:
    """Depth of every joint, 0 for roots, whatever order the joints come in.

    Parameters
    ----------
    parents : array_like
        (J,) int parent indices, -1 for roots.
    where : str
        Names the hierarchy in error messages.

    Returns
    -------
    numpy.ndarray
        (J,) int64.

    Raises
    ------
    HierarchyError
        The parents form a cycle.
    """
    par = np.asarray(parents, dtype=np.int64)
    n = len(par)
    depth = np.full(n, -1, dtype=np.int64)
    for j in range(n):
        chain = []
        k = j
        while k >= 0 and depth[k] < 0:
            if len(chain) > n:
                raise HierarchyError(f"{where}: joint hierarchy has a cycle through joint {j}")
            chain.append(k)
            k = int(par[k])
        d = -1 if k < 0 else int(depth[k])
        for c in reversed(chain):
            d += 1
            depth[c] = d
    return depth


def topological_order(parents, where: str = "skeleton") -> np.ndarray:
    """Joint indices (J,) ordered so that every parent comes before its children (stable by depth)."""
    return np.argsort(joint_depths(parents, where), kind="stable")


def forward_kinematics(local: np.ndarray, parents) -> np.ndarray:
    """Compose local transforms down the hierarchy.

    Parameters
    ----------
    local : numpy.ndarray
        (F, J, 4, 4) joint-to-parent transforms (row-vector convention).
    parents : array_like
        (J,) int parent indices, -1 for roots, in any order.

    Returns
    -------
    numpy.ndarray
        (F, J, 4, 4) float64 joint-to-world transforms ``world[j] = local[j] @ world[parents[j]]``,
        vectorised level by level.
    """
    parents = np.asarray(parents, dtype=np.int64)
    depth = joint_depths(parents)
    world = np.array(local, dtype=np.float64, copy=True)
    for d in range(1, int(depth.max(initial=0)) + 1):
        idx = np.nonzero(depth == d)[0]
        world[:, idx] = local[:, idx] @ world[:, parents[idx]]
    return world


def children(parents) -> list:
    """Each joint's children (lists of joint indices, in index order), from ``parents`` (-1: a root)."""
    kids = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            kids[p].append(j)
    return kids


def subtree_sizes(parents) -> np.ndarray:
    """Joints in each joint's subtree, itself included (J,) int; parents precede children."""
    size = np.ones(len(parents), dtype=int)
    for j in range(len(parents) - 1, -1, -1):
        if parents[j] >= 0:
            size[parents[j]] += size[j]
    return size
