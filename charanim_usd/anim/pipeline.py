"""Step 8 on arrays: BVH motions retargeted onto a character's skeleton, cut and resampled to one rate.

For each BVH file: read it (:func:`~charanim_usd.anim.bvh.read_bvh`), map its joints onto the
template's (:func:`~charanim_usd.anim.jointmap.build_joint_map`, with a user map), bring it into the
stage's frame with the up axis given or detected, retarget every frame
(:class:`~charanim_usd.anim.retarget.Retargeter`), keep the frames of ``frame_range`` and resample to
``fps``. Numpy in and out: the character is the :class:`~charanim_usd.usd.template.Template` already
read, and the clips' joint transforms go to the USD writer as arrays.

Time codes: the stage's ``timeCodesPerSecond`` is ``fps``, or the first motion's rate; a motion at
another rate has its samples at ``frame * timeCodesPerSecond / its rate``.
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass

import numpy as np

from charanim_usd.anim.bvh import frames_per_second, read_bvh, to_stage_space
from charanim_usd.anim.jointmap import assign_roles, build_joint_map, read_map_file
from charanim_usd.anim.retarget import Retargeter, detect_up_axis, facing_rotation, resample
from charanim_usd.errors import RetargetError
from charanim_usd.limits import MAX_FPS, MIN_FPS, limit

__all__ = [
    "MotionResult",
    "Clip",
    "motion_joint_map",
    "retarget_motion",
    "retarget_clips",
    "parse_range",
    "check_fps",
    "user_joint_map",
]

log = logging.getLogger(__name__)


@dataclass
class MotionResult:
    """One motion retargeted onto a character.

    Attributes
    ----------
    path : str
        The BVH file.
    joint_map : JointMap
    retargeted : Retargeted
        All frames of the motion.
    fps : float
        The motion's frame rate (``1 / Frame Time``, snapped to an integer within 0.1 %).
    up_axis : str
        Up axis used for the BVH (``"Y"`` or ``"Z"``).
    """

    path: str
    joint_map: object
    retargeted: object
    fps: float
    up_axis: str


@dataclass
class Clip:
    """The frames of one retargeted motion that go into the stage.

    Attributes
    ----------
    motion : MotionResult
        The whole motion.
    translations : ndarray, shape (F, J, 3)
        Joint-local translations of the kept (and resampled) frames, in the template's joint order.
    rotations : ndarray, shape (F, J, 4)
        Joint-local unit quaternions ``(w, x, y, z)``.
    fps : float
        The clip's frame rate (``fps`` when resampled, else the motion's).
    time_codes : ndarray, shape (F,)
        Each frame's time code at the stage's time codes per second.
    """

    motion: MotionResult
    translations: np.ndarray
    rotations: np.ndarray
    fps: float
    time_codes: np.ndarray


def _target_to_common(template, roles) -> np.ndarray:
    """Skeleton space -> common frame: the template's ``front`` then a quarter-turn fix from its roles."""
    front = np.asarray(template.front, dtype=np.float64)
    pts = template.bind_transforms[:, 3, :3] @ front[:3, :3] + front[3, :3]
    yaw = np.eye(4)
    yaw[:3, :3] = facing_rotation(pts, roles)
    return front @ yaw


def _ground_points(template):
    """The template's skinned bind points, joint indices and weights (padded to one influence count),
    without its outline shells: a drawn line around the character does not stand on the ground (with
    it, an outlined character would stand on its line, raised by the shell's offset)."""
    meshes = [m for m in template.meshes if not m.outline_shell] or list(template.meshes)
    if not meshes:
        return None
    weights = [m.joint_weights for m in meshes]
    k = max(w.shape[1] for w in weights)

    def pad(a, v):
        return np.pad(a, ((0, 0), (0, k - a.shape[1])), constant_values=v)

    return (
        np.concatenate([m.points_bind for m in meshes]),
        np.concatenate([pad(m.joint_indices, 0) for m in meshes]),
        np.concatenate([pad(m.joint_weights, 0.0) for m in meshes]),
    )


def _standing(positions, roles) -> bool:
    """Whether a pose (J, 3) is a standing figure: the legs point away from the spine (> 120 degrees).

    A BVH whose joint frames were turned so that every ``OFFSET`` lies along one axis (joint orients
    baked into the channels, as some exporters write) has a rest pose that is a line, not a figure.
    """
    idx = {r: i for i, r in roles.items()}
    top = next((idx[r] for r in ("head", "neck", "chest", "spine1", "spine") if r in idx), None)
    feet = [idx[r] for r in ("l_foot", "r_foot", "l_shin", "r_shin") if r in idx]
    if "hips" not in idx or top is None or not feet:
        return True
    up = positions[top] - positions[idx["hips"]]
    down = positions[feet].mean(axis=0) - positions[idx["hips"]]
    n = np.linalg.norm(up) * np.linalg.norm(down)
    return bool(n > 0 and float(up @ down) / n < -0.5)


def source_reference(motion):
    """The source pose the joint map's structure pass and the up axis are read from: ``(frame,
    positions (J, 3))`` in BVH space.

    ``frame`` is None for the rest pose (``OFFSET`` only), used when it is a standing figure
    (:func:`_standing`, judged with the roles from the names, else from the rest pose's shape).
    Else it is the frame of the motion where both feet are most level (the feet and toes of the two
    sides at the most equal heights along the hips -> head direction; the first such frame): a world
    pose, which does not depend on how the file chose its joint frames, with both feet down so that
    the feet's rest heights (the floor contact of the retargeter) are those of standing.
    """
    rest = motion.rest_world_transforms()[:, 3, :3]
    _, roles, _ = assign_roles(motion.joint_names, motion.parents)
    if len(roles) < 6:
        _, roles, _ = assign_roles(motion.joint_names, motion.parents, rest, end_joints(motion))
    if _standing(rest, roles) or motion.num_frames == 0:
        return None, rest
    pos = motion.world_positions()
    frame = level_feet_frame(pos, roles)
    return frame, pos[frame]


def level_feet_frame(positions, roles) -> int:
    """The frame where both feet are most level: the feet and toes of the two sides at the most equal
    heights along the hips -> head direction (the first such frame; 0 when a role is missing).

    Parameters
    ----------
    positions : ndarray, shape (F, J, 3)
        World joint positions, any up axis.
    roles : dict of int to str
    """
    pos = np.asarray(positions)
    idx = {r: i for i, r in roles.items()}
    if len(pos) < 2 or not all(r in idx for r in ("hips", "head", "l_foot", "r_foot")):
        return 0
    up = np.mean(pos[:, idx["head"]] - pos[:, idx["hips"]], axis=0)
    up = up / max(float(np.linalg.norm(up)), 1e-12)
    score = np.abs((pos[:, idx["l_foot"]] - pos[:, idx["r_foot"]]) @ up)
    if "l_toe" in idx and "r_toe" in idx:
        score += np.abs((pos[:, idx["l_toe"]] - pos[:, idx["r_toe"]]) @ up)
    return int(np.argmin(score))


def end_joints(motion) -> list:
    """Leaf joints that never rotate over a motion of two or more frames (``HeadTop_End``).

    Some exporters write each End Site as a joint with channels that stay zero; nothing hangs on it,
    so its rotation does not matter: for the shape of the skeleton it is an End Site. (A head that
    holds still at a turn is kept: only the identity counts.)
    """
    if motion.num_frames < 2:
        return []
    q = motion.local_quaternions()
    has_child = np.zeros(motion.num_joints, dtype=bool)
    has_child[[p for p in motion.parents if p >= 0]] = True
    still = np.abs(q[..., 0]).min(axis=0) > 1.0 - 1e-9  # no rotation at any frame
    return [j for j in range(motion.num_joints) if still[j] and not has_child[j]]


def _legs(roles):
    """``((l_thigh, l_foot), (r_thigh, r_foot))`` target joints, or None when a role is missing."""
    idx = {r: i for i, r in roles.items()}
    need = ("l_thigh", "l_foot", "r_thigh", "r_foot")
    if not all(r in idx for r in need):
        return None
    return ((idx["l_thigh"], idx["l_foot"]), (idx["r_thigh"], idx["r_foot"]))


def _closest_frame(positions, template, target_to_common, jm) -> int:
    """The frame whose mapped bones point most as the target's rest bones do (smallest summed angle).

    A source without a standing rest pose is aligned to the target at this frame: the shortest turns
    from the target's rest bones to the source's are then small, and so is the roll they leave
    undetermined. Each bone is compared by its angle to the figure's own hips -> chest axis (the
    figure's heading and lean do not count): the summed difference of the cosines is smallest.
    """
    t = template.bind_transforms[:, 3, :3] @ target_to_common[:3, :3]
    bones = []
    for j, s in jm.pairs.items():
        p = template.parents[j]
        while p >= 0 and p not in jm.pairs:
            p = template.parents[p]
        if p >= 0:
            bones.append((p, j, jm.pairs[p], s))
    if not bones:
        return 0
    tp, tj, sp, sj = (np.array(x) for x in zip(*bones))
    dt = t[tj] - t[tp]
    dt /= np.maximum(np.linalg.norm(dt, axis=1, keepdims=True), 1e-12)
    ds = positions[:, sj] - positions[:, sp]  # (F, B, 3)
    ds /= np.maximum(np.linalg.norm(ds, axis=2, keepdims=True), 1e-12)
    # bone directions relative to each figure's own hips -> chest axis: heading-free comparison
    idx_t = {r: i for i, r in jm.target_roles.items()}
    idx_s = {r: i for i, r in jm.source_roles.items()}
    top = next((r for r in ("chest", "neck", "head", "spine1", "spine") if r in idx_t and r in idx_s), None)
    if "hips" not in idx_t or "hips" not in idx_s or top is None:
        return 0
    ut = t[idx_t[top]] - t[idx_t["hips"]]
    ut /= max(float(np.linalg.norm(ut)), 1e-12)
    us = positions[:, idx_s[top]] - positions[:, idx_s["hips"]]
    us /= np.maximum(np.linalg.norm(us, axis=1, keepdims=True), 1e-12)
    score = np.abs(np.einsum("fbc,fc->fb", ds, us) - dt @ ut).sum(axis=1)
    return int(np.argmin(score))


def motion_joint_map(motion, template, user_map=None, map_path=None, source_path=None):
    """The joint map of a read BVH motion onto a template's skeleton.

    The structure pass (:func:`~charanim_usd.anim.jointmap.assign_roles`) sees the source in its
    reference pose (:func:`source_reference`) and the target in its bind pose.

    Parameters
    ----------
    motion : BVHMotion
        The source motion (its ``joint_names``).
    template : charanim_usd.usd.template.Template
        The target (its ``joint_names`` and full joint paths ``joints``, so user map keys may be paths).
    user_map, map_path, source_path
        As in :func:`~charanim_usd.anim.jointmap.build_joint_map` (``source_path`` may be path-like).

    Returns
    -------
    JointMap
        What :func:`~charanim_usd.anim.jointmap.build_joint_map` returns, or raises.
    """
    _, ref = source_reference(motion)
    return build_joint_map(
        motion.joint_names,
        template.joint_names,
        user_map=user_map,
        target_paths=template.joints,
        map_path=map_path,
        source_path=None if source_path is None else str(source_path),
        source_skeleton=(motion.parents, ref, end_joints(motion)),
        target_skeleton=(template.parents, template.bind_transforms[:, 3, :3]),
    )


def retarget_motion(
    bvh_path,
    template,
    user_map=None,
    map_path=None,
    in_place=False,
    up="auto",
    position_mode="auto",
    motion=None,
) -> MotionResult:
    """Read a BVH and retarget all its frames onto a template's skeleton.

    The rest alignment is taken at the frame whose bones point most as the target's rest bones do
    (:func:`_closest_frame`) and the feet's rest heights at the frame where they are most level
    (:func:`level_feet_frame`): world poses of the motion, so the same motion written with other
    joint frames (joint orients baked into the channels) gives the same result
    (:mod:`charanim_usd.anim.retarget`).

    Parameters
    ----------
    bvh_path : str or path-like
    template : charanim_usd.usd.template.Template
    user_map : dict, optional
        Target joint -> source joint overrides (:func:`~charanim_usd.anim.jointmap.read_map_file`).
    map_path : str, optional
        Names the map file in messages.
    in_place : bool
        Remove the root's horizontal travel.
    up : {"auto", "y", "z"}
        Up axis of the BVH; ``auto`` detects it from the spine.
    position_mode : {"auto", "replace", "delta"}
        Passed to :func:`~charanim_usd.anim.bvh.read_bvh`.
    motion : BVHMotion, optional
        An already read motion (then ``bvh_path`` only names it).

    Returns
    -------
    MotionResult

    Raises
    ------
    BVHParseError
        Malformed BVH.
    RetargetError
        No frames, no common joints, a bad user map.
    """
    if motion is None:
        motion = read_bvh(bvh_path, position_mode=position_mode)
    if motion.num_frames == 0:
        raise RetargetError(f"{bvh_path}: the motion has no frames")
    jm = motion_joint_map(motion, template, user_map=user_map, map_path=map_path, source_path=bvh_path)
    _, ref = source_reference(motion)
    if up == "auto":
        up_axis = detect_up_axis(ref, jm.source_roles)
    else:
        up_axis = str(up).upper()
        if up_axis not in ("Y", "Z"):
            raise RetargetError(f"up axis must be auto, y or z, got {up!r}")
    sk = to_stage_space(motion, 1.0, up_axis)
    mt = _target_to_common(template, jm.target_roles)
    # the rest alignment is taken at a frame of the motion, never at the file's rest pose: a world
    # pose, so the same motion written with other joint frames (orients baked) retargets alike
    world = sk.world_transforms()
    ref_frame = _closest_frame(world[:, :, 3, :3], template, mt, jm)
    source_bind = world[ref_frame]
    stand = world[level_feet_frame(world[:, :, 3, :3], jm.source_roles), :, 3, :3]
    cs = facing_rotation(source_bind[:, 3, :3], jm.source_roles)
    unmapped = jm.unmapped_target
    if unmapped:
        log.warning(
            "%s: %d of %d target joints have no source joint and keep their rest pose: %s",
            bvh_path,
            len(unmapped),
            len(jm.target_names),
            ", ".join(unmapped),
        )
    solver = Retargeter(
        motion.parents,
        source_bind,
        template.parents,
        template.bind_transforms,
        jm.pairs,
        source_to_common=cs,
        target_to_common=mt,
        ground_points=_ground_points(template),
        rest_reference=False,
        legs=_legs(jm.target_roles),
        stand=stand,
    )
    result = solver.solve(sk.world_transforms(), in_place=in_place, frame_time=motion.frame_time)
    return MotionResult(
        path=str(bvh_path),
        joint_map=jm,
        retargeted=result,
        fps=frames_per_second(motion.frame_time),
        up_axis=up_axis,
    )


def parse_range(text, frames: int) -> slice:
    """Parse ``a:b`` (frame indices, half-open like a Python slice; ``a`` or ``b`` may be omitted).

    Raises
    ------
    RetargetError
        Not of that form, or selecting no frame of a ``frames``-frame motion.
    """
    m = re.fullmatch(r"\s*(-?\d*)\s*:\s*(-?\d*)\s*", str(text))
    if not m:
        raise RetargetError(f"--range must be a:b (frame indices, b excluded), got {text!r}")
    a = int(m.group(1)) if m.group(1) not in ("", "-") else None
    b = int(m.group(2)) if m.group(2) not in ("", "-") else None
    sl = slice(a, b)
    n = len(range(*sl.indices(frames)))
    if n == 0:
        raise RetargetError(f"--range {text} selects no frame of a {frames}-frame motion")
    return sl


def check_fps(fps) -> None:
    """Raise :class:`RetargetError` unless ``fps`` is None or a number within the MIN_FPS .. MAX_FPS
    limits (:mod:`charanim_usd.limits`)."""
    if fps is not None and not (math.isfinite(float(fps)) and float(fps) > 0):
        raise RetargetError(f"--fps must be a positive number, got {fps}")
    if fps is not None and not limit(MIN_FPS) <= float(fps) <= limit(MAX_FPS):
        raise RetargetError(
            f"--fps {float(fps):g} is outside {limit(MIN_FPS):g} .. {limit(MAX_FPS):g} "
            f"(CHARANIM_{MIN_FPS} / CHARANIM_{MAX_FPS})"
        )


def user_joint_map(map_file=None, user_map=None) -> dict:
    """The user's joint map: ``map_file`` (:func:`~charanim_usd.anim.jointmap.read_map_file`), then
    ``user_map`` over it; empty when neither is given."""
    umap = dict(read_map_file(map_file)) if map_file is not None else {}
    if user_map:
        umap.update(user_map)
    return umap


def retarget_clips(
    motions,
    template,
    user_map=None,
    map_path=None,
    in_place=False,
    frame_range=None,
    fps=None,
    up="auto",
    position_mode="auto",
):
    """Retarget BVH motions onto a template and cut and resample them to the stage's time codes.

    Parameters
    ----------
    motions : sequence of str
        BVH files.
    template : charanim_usd.usd.template.Template
    user_map : dict, optional
        Target joint -> source joint overrides.
    map_path : str, optional
        Names the map file in messages.
    in_place : bool
        Remove the root's horizontal travel.
    frame_range : str, optional
        ``a:b``, frames of each motion to keep (:func:`parse_range`).
    fps : float, optional
        Resample every motion to this rate (slerp rotations, lerp translations).
    up : {"auto", "y", "z"}
    position_mode : {"auto", "replace", "delta"}

    Returns
    -------
    clips : list of Clip
        One per motion, in order.
    time_codes_per_second : float
        ``fps``, or the first motion's rate.

    Raises
    ------
    BVHParseError, RetargetError
        As :func:`retarget_motion` and :func:`parse_range`.
    """
    found = []
    for m in motions:
        r = retarget_motion(
            m,
            template,
            user_map=user_map,
            map_path=map_path,
            in_place=in_place,
            up=up,
            position_mode=position_mode,
        )
        rt = r.retargeted
        t, q = rt.translations, rt.rotations
        if frame_range is not None:
            sl = parse_range(frame_range, rt.num_frames)
            t, q = t[sl], q[sl]
        rate = r.fps
        if fps is not None and abs(float(fps) - rate) > 1e-9:
            t, q = resample(t, q, rate, float(fps))
            rate = float(fps)
        found.append((r, t, q, rate))
    tcps = float(fps) if fps is not None else found[0][3]
    clips = [
        Clip(r, t, q, rate, np.arange(len(t), dtype=np.float64) * (tcps / rate)) for r, t, q, rate in found
    ]
    return clips, tcps
