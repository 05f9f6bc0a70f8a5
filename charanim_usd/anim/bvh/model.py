"""The parsed BVH motion: channel tables, local and world transforms, rest pose (numpy only).

Conventions are those of :mod:`charanim_usd.core.rotations`: quaternions ``(w, x, y, z)``, 4x4
matrices in USD's row-vector convention (``[x, y, z, 1] @ M``, translation in ``M[3, :3]``,
``world_child = local_child @ world_parent``). A joint's local transform is its rotation followed
by its translation (``M = R @ T`` in row-vector terms).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from charanim_usd.core.hierarchy import forward_kinematics, joint_depths
from charanim_usd.core.rotations import euler_to_quat, quat_to_matrix

__all__ = ["BVHMotion", "POSITION_MODES", "frames_per_second"]

#: Accepted values of ``position_mode``.
POSITION_MODES = ("auto", "replace", "delta")

#: lower-case channel name -> (kind, axis index)
CHANNEL_NAMES = {
    "xposition": ("position", 0),
    "yposition": ("position", 1),
    "zposition": ("position", 2),
    "xrotation": ("rotation", 0),
    "yrotation": ("rotation", 1),
    "zrotation": ("rotation", 2),
}
#: channel names in their canonical capitalisation, in the order of :data:`CHANNEL_NAMES`
CANONICAL = ["Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"]
AXES = "XYZ"


@dataclass
class BVHMotion:
    """A parsed BVH file.

    Attributes
    ----------
    path : str
        The file read (or ``"<string>"``).
    joint_names : list of str
        Joint names in file order (``ROOT``/``JOINT``; End Sites excluded), length J.
    parents : ndarray, shape (J,), int
        Parent index of each joint, -1 for the root(s). Parents precede children.
    offsets : ndarray, shape (J, 3), float64
        ``OFFSET`` of each joint (rest local translation).
    channels : list of list of str
        Channel names per joint, as listed (canonical capitalisation, e.g. ``"Zrotation"``).
    rotation_orders : list of str
        Rotation order per joint, e.g. ``"ZXY"`` (``""`` for a joint without rotation channels,
        fewer than 3 letters where only some rotation channels exist).
    end_sites : dict of int to ndarray (k, 3)
        ``OFFSET`` of the End Site leaves of each joint that has any (leaf data, not joints).
    frame_time : float
        Seconds per frame.
    motion : ndarray, shape (F, C), float64
        Channel values, one row per frame, C = total channel count.
    channel_start : ndarray, shape (J,), int
        Column of the first channel of each joint in :attr:`motion`.
    position_modes : list of (str or None)
        ``"replace"`` or ``"delta"`` for each joint with position channels (what was used), None
        for a joint without position channels.
    line_count : int
        Lines in the file.
    """

    path: str
    joint_names: list
    parents: np.ndarray
    offsets: np.ndarray
    channels: list
    rotation_orders: list
    end_sites: dict
    frame_time: float
    motion: np.ndarray
    channel_start: np.ndarray
    position_modes: list
    line_count: int = 0
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    # ------------------------------------------------------------------ sizes
    @property
    def num_joints(self) -> int:
        """Number of joints J (End Sites excluded)."""
        return len(self.joint_names)

    @property
    def num_frames(self) -> int:
        """Number of frames F."""
        return int(self.motion.shape[0])

    @property
    def fps(self) -> float:
        """Frames per second, ``1 / frame_time``."""
        return 1.0 / self.frame_time

    # ------------------------------------------------------------ kinematics
    def local_translations(self) -> np.ndarray:
        """Local translation of every joint at every frame.

        Returns
        -------
        ndarray, shape (F, J, 3), float64
            ``OFFSET`` with the position channels applied per :attr:`position_modes`.
        """
        if "t" not in self._cache:
            F, J = self.num_frames, self.num_joints
            t = np.broadcast_to(self.offsets, (F, J, 3)).copy()
            for j, chans in enumerate(self.channels):
                mode = self.position_modes[j]
                if mode is None:
                    continue
                base = self.channel_start[j]
                for k, name in enumerate(chans):
                    kind, axis = CHANNEL_NAMES[name.lower()]
                    if kind != "position":
                        continue
                    col = self.motion[:, base + k]
                    if mode == "replace":
                        t[:, j, axis] = col
                    else:
                        t[:, j, axis] += col
            self._cache["t"] = t
        return self._cache["t"]

    def local_quaternions(self) -> np.ndarray:
        """Local rotation of every joint at every frame as unit quaternions.

        Returns
        -------
        ndarray, shape (F, J, 4), float64
            ``(w, x, y, z)``; identity for a joint without rotation channels.
        """
        if "q" not in self._cache:
            F, J = self.num_frames, self.num_joints
            q = np.zeros((F, J, 4))
            q[..., 0] = 1.0
            groups: dict = {}
            for j, chans in enumerate(self.channels):
                cols = [self.channel_start[j] + k for k, c in enumerate(chans) if c.endswith("rotation")]
                if cols:
                    groups.setdefault(self.rotation_orders[j], []).append((j, cols))
            for order, members in groups.items():
                idx = np.array([j for j, _ in members])
                cols = np.array([c for _, c in members])  # (k, n)
                angles = self.motion[:, cols]  # (F, k, n)
                q[:, idx] = euler_to_quat(angles, order)
            self._cache["q"] = q
        return self._cache["q"]

    def local_rotations(self) -> np.ndarray:
        """Local rotation matrices, row-vector convention (``v' = v @ M``).

        Returns
        -------
        ndarray, shape (F, J, 3, 3), float64
            Matrices of :meth:`local_quaternions` (normalized).
        """
        return quat_to_matrix(self.local_quaternions(), normalize=True)

    def local_transforms(self) -> np.ndarray:
        """Local 4x4 transforms in USD's row-vector convention.

        Returns
        -------
        ndarray, shape (F, J, 4, 4), float64
            ``M[:3, :3]`` the :meth:`local_rotations`, ``M[3, :3] = t``.
        """
        F, J = self.num_frames, self.num_joints
        m = np.zeros((F, J, 4, 4))
        m[..., :3, :3] = self.local_rotations()
        m[..., 3, :3] = self.local_translations()
        m[..., 3, 3] = 1.0
        return m

    def world_transforms(self) -> np.ndarray:
        """Forward kinematics: joint-to-world 4x4 transforms, row-vector convention.

        Returns
        -------
        ndarray, shape (F, J, 4, 4), float64
            ``world[j] = local[j] @ world[parent[j]]`` (BVH space, no unit or up-axis change).
        """
        if "w" not in self._cache:
            self._cache["w"] = forward_kinematics(self.local_transforms(), self.parents)
        return self._cache["w"]

    def world_positions(self) -> np.ndarray:
        """Joint world positions.

        Returns
        -------
        ndarray, shape (F, J, 3), float64
        """
        return self.world_transforms()[..., 3, :3]

    def rest_world_transforms(self) -> np.ndarray:
        """Rest pose (translations = ``OFFSET``, no rotation) joint-to-world transforms.

        Returns
        -------
        ndarray, shape (J, 4, 4), float64
            Row-vector convention; these are the skeleton-space bind transforms.
        """
        local = np.broadcast_to(np.eye(4), (1, self.num_joints, 4, 4)).copy()
        local[0, :, 3, :3] = self.offsets
        return forward_kinematics(local, self.parents)[0]

    def depth(self) -> np.ndarray:
        """Depth of each joint in the hierarchy, shape (J,), 0 for roots."""
        return joint_depths(self.parents, self.path)

    def position_mode_summary(self) -> str:
        """One line: the position mode used for the root(s) and for the other joints."""
        parts = []
        for label, is_root in (("root", True), ("non-root joints", False)):
            counts: dict = {}
            for j, mode in enumerate(self.position_modes):
                if mode is not None and (self.parents[j] < 0) == is_root:
                    counts[mode] = counts.get(mode, 0) + 1
            if counts:
                parts.append(label + " " + ", ".join(f"{n} {m}" for m, n in sorted(counts.items())))
        if not parts:
            return "position channels: none"
        return "position channels: " + "; ".join(parts)


def frames_per_second(frame_time: float) -> float:
    """``1 / frame_time``, snapped to the nearest integer when within 0.1 % (0.0083333 -> 120)."""
    fps = 1.0 / frame_time
    r = round(fps)
    return float(r) if r > 0 and abs(fps - r) <= 1e-3 * fps else fps
