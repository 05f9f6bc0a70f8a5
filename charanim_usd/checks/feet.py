"""Foot sliding during stance: how fast a foot that should stand still moves, in heights per second.

For one skeleton over the verified time codes (sorted, at least two): the feet are the joints with
the roles ``l_foot``/``r_foot`` and their toes ``l_toe``/``r_toe``
(:func:`charanim_usd.anim.jointmap.assign_roles`). Each of those joints is measured over its own
standing height (its lowest over the motion: an ankle stands higher than a toe); at every frame a
foot's *contact joint* is the one of them nearest its standing height, and the foot is *in stance*
from one frame to the next when that joint is, at both frames, within :data:`STANCE_HEIGHT` of the
character's height of it. Its sliding speed there is the horizontal
distance the contact joint moves between the two frames, over their time (``timeCodesPerSecond``),
divided by the height. A foot planted on the ground scores 0; a skating foot scores its speed.
"""

from __future__ import annotations

import numpy as np

from charanim_usd.anim.jointmap import assign_roles

__all__ = ["STANCE_HEIGHT", "foot_sliding"]

#: Height above the floor, as a fraction of the character's height, under which a foot stands.
STANCE_HEIGHT = 0.005


def foot_sliding(skel, times, time_codes_per_second: float, up_axis: str, height: float) -> list:
    """Stance-foot sliding of one animated skeleton.

    Parameters
    ----------
    skel : SkeletonData
        From :func:`charanim_usd.usd.skinning.read_skinning` (its joint transforms at any time).
    times : sequence of float
        Time codes, sorted; fewer than two give no figure.
    time_codes_per_second : float
    up_axis : {"Y", "Z"}
    height : float
        The character's height (stage units).

    Returns
    -------
    list of dict
        One per foot found: ``skeleton``, ``foot`` (joint name), ``stance_steps`` (frame pairs in
        stance), ``median_speed``, ``p95_speed`` (95th percentile), ``max_speed`` (heights per second;
        0 without stance). The median is the figure of a planted foot; the tail holds the frames
        where a foot lands or lifts within the stance band.
    """
    times = [float(t) for t in times]
    if len(times) < 2 or skel.animation is None or not height > 0:
        return []
    _, roles, _ = assign_roles(skel.joint_names, skel.parents, skel.bind_transforms[:, 3, :3])
    idx = {r: i for i, r in roles.items()}
    feet = [(s, [idx[r] for r in (f"{s}_foot", f"{s}_toe") if r in idx]) for s in "lr" if f"{s}_foot" in idx]
    if not feet:
        return []
    world = skel.skel_transforms(times) @ skel.skel_to_world_at(times)[:, None]
    pos = world[..., 3, :3]  # (F, J, 3)
    up = np.array([0.0, 0.0, 1.0]) if up_axis == "Z" else np.array([0.0, 1.0, 0.0])
    dt = np.diff(np.asarray(times)) / float(time_codes_per_second or 1.0)
    out = []
    for _, joints in feet:
        h = pos[:, joints] @ up  # (F, k)
        h = h - h.min(axis=0)  # each joint over its own standing height
        low = np.argmin(h, axis=1)
        j = np.asarray(joints)[low]
        stance = h[np.arange(len(h)), low] <= STANCE_HEIGHT * height
        steps = stance[:-1] & stance[1:]
        f = np.arange(len(times) - 1)
        move = pos[f + 1, j[:-1]] - pos[f, j[:-1]]
        move -= np.outer(move @ up, up)
        speed = np.linalg.norm(move, axis=1) / np.where(dt > 0, dt, np.inf) / height
        s = speed[steps]
        out.append(
            {
                "skeleton": skel.path,
                "foot": skel.joint_names[joints[0]],
                "stance_steps": int(steps.sum()),
                "max_speed": float(s.max()) if len(s) else 0.0,
                "p95_speed": float(np.percentile(s, 95)) if len(s) else 0.0,
                "median_speed": float(np.median(s)) if len(s) else 0.0,
            }
        )
    return out
