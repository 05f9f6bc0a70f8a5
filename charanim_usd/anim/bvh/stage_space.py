"""A BVH motion in a stage's space: unit scale applied, Y up, ready for UsdSkel (numpy only)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from charanim_usd.anim.bvh.model import BVHMotion
from charanim_usd.core.hierarchy import forward_kinematics
from charanim_usd.core.rotations import matrix_to_quat, quat_multiply, quat_to_matrix

__all__ = ["SkelSpaceMotion", "up_axis_rotation", "to_stage_space"]


@dataclass
class SkelSpaceMotion:
    """A BVH motion converted to a stage's space (unit scale applied, Y up), ready for UsdSkel.

    Attributes
    ----------
    joint_names : list of str, length J
    parents : ndarray, shape (J,), int
    translations : ndarray, shape (F, J, 3)
        Joint-local translations, scaled.
    rotations : ndarray, shape (F, J, 4)
        Joint-local unit quaternions ``(w, x, y, z)``; roots carry the up-axis rotation.
    rest : ndarray, shape (J, 4, 4)
        Joint-local rest transforms (translation = scaled ``OFFSET``), row-vector convention.
    bind : ndarray, shape (J, 4, 4)
        Skeleton-space rest pose transforms, row-vector convention.
    scale : float
    up_axis : str
        Up axis of the source ("Y" or "Z"); the result is always Y up.
    frame_time : float
    """

    joint_names: list
    parents: np.ndarray
    translations: np.ndarray
    rotations: np.ndarray
    rest: np.ndarray
    bind: np.ndarray
    scale: float
    up_axis: str
    frame_time: float
    _world: np.ndarray = field(default=None, repr=False, compare=False)

    def world_transforms(self) -> np.ndarray:
        """Skeleton-space joint transforms at every frame (FK of the above), shape (F, J, 4, 4).

        Row-vector convention; computed on first use.
        """
        if self._world is None:
            local = np.zeros(self.translations.shape[:2] + (4, 4))
            local[..., :3, :3] = quat_to_matrix(self.rotations, normalize=True)
            local[..., 3, :3] = self.translations
            local[..., 3, 3] = 1.0
            self._world = forward_kinematics(local, self.parents)
        return self._world


def up_axis_rotation(up_axis: str) -> np.ndarray:
    """Column-vector rotation taking a ``up_axis``-up space to Y up, shape (3, 3).

    ``R @ v`` for a column vector; its transpose is the row-vector matrix of
    :mod:`charanim_usd.core.rotations` (points rotate as ``p @ R.T``). Z up -> Y up is a -90 degree
    turn about X: ``(x, y, z) -> (x, z, -y)`` (a Z-up character facing -Y then faces +Z).

    Raises
    ------
    ValueError
        ``up_axis`` is not "Y" or "Z" (any case).
    """
    up = str(up_axis).upper()
    if up == "Y":
        return np.eye(3)
    if up == "Z":
        return np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    raise ValueError(f"up_axis must be 'Y' or 'Z', got {up_axis!r}")


def to_stage_space(motion: BVHMotion, scale: float = 1.0, up_axis: str = "Y") -> SkelSpaceMotion:
    """Convert a motion to a Y-up stage space with lengths multiplied by ``scale``.

    Every local translation (and ``OFFSET``) is multiplied by ``scale``; the root joints' local
    transforms are then rotated by :func:`up_axis_rotation` (applied after them, in the parent
    space), so every joint's skeleton-space transform is ``world_bvh`` (scaled) ``@ C`` with ``C``
    the row-vector up-axis rotation.

    Parameters
    ----------
    motion : BVHMotion
    scale : float
        Length multiplier (e.g. 0.01 for centimetres to metres).
    up_axis : {"Y", "Z"}
        Up axis of the BVH data.

    Returns
    -------
    SkelSpaceMotion

    Raises
    ------
    ValueError
        ``scale`` is not a positive finite number or ``up_axis`` is unknown.
    """
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"scale must be a positive number, got {scale!r}")
    up = up_axis_rotation(up_axis).T  # row-vector
    qc = matrix_to_quat(up)
    roots = motion.parents < 0
    t = motion.local_translations() * scale
    q = motion.local_quaternions().copy()
    t[:, roots] = t[:, roots] @ up
    q[:, roots] = quat_multiply(qc, q[:, roots])
    J = motion.num_joints
    rest = np.broadcast_to(np.eye(4), (J, 4, 4)).copy()
    rest[:, 3, :3] = motion.offsets * scale
    rest[roots, :3, :3] = up
    rest[roots, 3, :3] = rest[roots, 3, :3] @ up
    bind = forward_kinematics(rest[None], motion.parents)[0]
    return SkelSpaceMotion(
        joint_names=list(motion.joint_names),
        parents=motion.parents.copy(),
        translations=t,
        rotations=q,
        rest=rest,
        bind=bind,
        scale=float(scale),
        up_axis=str(up_axis).upper(),
        frame_time=motion.frame_time,
    )
