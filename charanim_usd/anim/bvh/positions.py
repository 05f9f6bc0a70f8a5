"""Whether a BVH joint's position channels replace its ``OFFSET`` or add to it (numpy only).

Exporters disagree: Blender, the Bandai Namco dataset and usdBVHAnim write the whole local
translation (``"replace"``), MakeHuman writes a delta added to ``OFFSET`` (``"delta"``). The data
tells them apart joint by joint (:func:`detect_position_modes`), by a rule that reads every file of
one dataset alike, however far each motion travels:

For every joint with position channels, the values of the *first frame* ``v`` are compared with the
``OFFSET`` components ``o`` of the same axes: replacing values sit near the offset (``|v - o|``
small: the OFFSET is the start position, or the rest position the motion starts from), deltas sit
near zero (``|v|`` small). ``"delta"`` is chosen only when the evidence is clear,
``|v| < 0.5 |v - o|``; otherwise ``"replace"`` (the convention of Blender and usdBVHAnim). The
first frame, not a statistic over the motion: a walk that travels far from its start (metres, in a
file whose root OFFSET is the world start position) must not read as a delta, while a shorter take
of the same dataset reads as replace. A zero offset gives the same translation either way.

``position_mode="replace"`` or ``"delta"`` (``--position-mode``) overrides the rule for every joint.
"""

from __future__ import annotations

import numpy as np

from charanim_usd.anim.bvh.model import CHANNEL_NAMES

__all__ = ["detect_position_modes"]


def detect_position_modes(offsets, channels, channel_start, motion, joint_names=None) -> list:
    """Decide joint by joint whether position channels replace ``OFFSET`` or add to it (the rule of
    the module docstring).

    Parameters
    ----------
    offsets : ndarray, shape (J, 3)
    channels : list of list of str
    channel_start : ndarray, shape (J,), int
    motion : ndarray, shape (F, C)
    joint_names : list of str, optional
        Not used by the decision.

    Returns
    -------
    list of (str or None), length J
        ``"replace"``, ``"delta"`` or None (no position channels).
    """
    cols, joints, axes = [], [], []
    for j, chans in enumerate(channels):
        for k, name in enumerate(chans):
            kind, axis = CHANNEL_NAMES[name.lower()]
            if kind == "position":
                cols.append(int(channel_start[j]) + k)
                joints.append(j)
                axes.append(axis)
    return position_modes_of_columns(
        np.asarray(offsets, dtype=np.float64), motion, cols, joints, axes, len(channels)
    )


def position_modes_of_columns(offsets, motion, cols, joints, axes, J):
    """:func:`detect_position_modes` from the position columns.

    Parameters
    ----------
    offsets : ndarray, shape (J, 3), float64
    motion : ndarray, shape (F, C)
    cols, joints, axes : sequence of int or ndarray, shape (P,), int
        ``cols[i]`` is the motion column holding axis ``axes[i]`` of joint ``joints[i]``; ``joints``
        is non-decreasing.
    J : int
        Number of joints.

    Returns
    -------
    list of (str or None), length J
    """
    modes: list = [None] * J
    if len(cols) == 0:
        return modes
    F = motion.shape[0]
    v = motion[0, cols] if F else np.zeros(len(cols))
    joints, axes = np.asarray(joints, dtype=np.int64), np.asarray(axes, dtype=np.int64)
    first = np.flatnonzero(np.concatenate(([True], joints[1:] != joints[:-1])))
    d = v - offsets[joints, axes]
    d_replace = np.sqrt(np.add.reduceat(d * d, first))
    d_delta = np.sqrt(np.add.reduceat(v * v, first))
    for j, is_delta in zip(joints[first].tolist(), (d_delta < 0.5 * d_replace).tolist()):
        modes[j] = "delta" if is_delta else "replace"
    return modes
