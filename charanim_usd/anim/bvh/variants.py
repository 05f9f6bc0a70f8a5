"""BVH text writer and deterministic variants of a motion: other naming conventions, other joint frames.

The variants are the same motion as other capture systems and exporters write it, for testing the
retargeter on files the repository does not have (numpy and scipy only):

* :func:`renamed`: every joint with a role renamed in a naming convention of :data:`SCHEMES`
  (side suffixes ``UpperLeg_L``, short words ``UpArm_L``/``LoLeg_R``, prefixes ``L_Thigh``,
  namespaces ``mixamorig:LeftUpLeg``, ``thigh.L``, ``LftThigh``/``RtKnee``, camelCase
  ``leftUpperLeg``), other joints ``Aux<k>``; or every joint ``joint<k>`` (``"structural"``: only
  the skeleton's shape tells the roles). The channel data is untouched.
* :func:`rotated_frames`: every joint's frame turned by a constant rotation ``C_j`` so that its
  main child's ``OFFSET`` points along +X, with a roll about that axis (joint orients baked into the
  rotation channels, as Maya-style exporters write). The world motion is the same:
  ``G'_j = G_j C_j``, local rotations ``L'_j = C_parent^-1 L_j C_j``, offsets
  ``t'_j = C_parent^-1 t_j``; the rest pose (all channels zero) is then no standing figure.
* :func:`with_helpers`: the motion with the helper joints other rigs carry (MakeHuman's
  ``upperarm01``/``upperarm02``): a twist joint inside each upper arm, forearm, thigh and shin
  (splitting the bone, turning about it), a zero-length joint under each hand and foot and a joint
  for every End Site. The world motion of the original joints is the same.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from charanim_usd.anim.profiles import detect_profile
from charanim_usd.core.hierarchy import children, subtree_sizes

__all__ = ["SCHEMES", "bvh_text", "as_parts", "renamed", "rotated_frames", "with_helpers"]

_PARTS = {
    "thigh": ("UpperLeg", "UpLeg", "Thigh", "LeftUpLeg", "thigh", "Thigh", "UpperLeg"),
    "shin": ("LowerLeg", "LoLeg", "Calf", "LeftLeg", "shin", "Knee", "LowerLeg"),
    "foot": ("Foot", "Ankle", "Foot", "LeftFoot", "foot", "Ankle", "Foot"),
    "toe": ("Toe", "Ball", "Toe", "LeftToeBase", "toe", "Toe", "Toes"),
    "hip": ("Pelvis", "HipJoint", "HipJoint", "LHipJoint", "pelvis", "HipJoint", "Pelvis"),
    "clavicle": ("Clavicle", "Collar", "Clavicle", "LeftShoulder", "shoulder", "Collar", "Shoulder"),
    "upperarm": ("UpperArm", "UpArm", "UpperArm", "LeftArm", "upper_arm", "Shoulder", "UpperArm"),
    "forearm": ("LowerArm", "LoArm", "Forearm", "LeftForeArm", "forearm", "Elbow", "LowerArm"),
    "hand": ("Hand", "Wrist", "Hand", "LeftHand", "hand", "Wrist", "Hand"),
}
_CENTRE = {
    "hips": ("Hips", "Pelvis", "Pelvis", "Hips", "hips", "Hips", "hips"),
    "spine": ("Spine", "Abdomen", "Spine", "Spine", "spine", "Waist", "spine"),
    "spine1": ("Spine1", "Abdomen2", "Spine1", "Spine1", "spine.001", "Torso", "chest"),
    "spine2": ("Spine2", "Abdomen3", "Spine2", "Spine2", "spine.002", "Back", "chest2"),
    "chest": ("Chest", "Chest", "Chest", "Spine3", "chest", "Chest", "upperChest"),
    "neck": ("Neck", "Neck", "Neck", "Neck", "neck", "Neck", "neck"),
    "neck1": ("Neck1", "Neck2", "Neck1", "Neck1", "neck.001", "Neck2", "neck2"),
    "head": ("Head", "Head", "Head", "Head", "head", "Head", "head"),
}
#: Naming conventions of :func:`renamed` (and ``"structural"``).
SCHEMES = ("suffix", "short", "prefix", "namespaced", "dot", "lft", "camel", "structural")


def _name(role: str, scheme: str) -> str:
    k = SCHEMES.index(scheme)
    if role in _CENTRE:
        base = _CENTRE[role][k]
        return "mixamorig:" + base if scheme == "namespaced" else base
    side, part = role.split("_", 1)
    word = _PARTS[part][k]
    big = "L" if side == "l" else "R"
    if scheme in ("suffix", "short"):
        return f"{word}_{big}"
    if scheme == "prefix":
        return f"{big}_{word}"
    if scheme == "namespaced":
        if word.startswith("LHip"):
            return "mixamorig:" + ("L" if side == "l" else "R") + word[1:]
        return "mixamorig:" + (word if side == "l" else word.replace("Left", "Right", 1))
    if scheme == "dot":
        return f"{word}.{big}"
    if scheme == "lft":
        return ("Lft" if side == "l" else "Rt") + word
    return ("left" if side == "l" else "right") + word  # camel


def renamed(motion, scheme: str) -> tuple:
    """Joint names of ``motion`` in another naming convention.

    Parameters
    ----------
    motion : BVHMotion
        A motion whose names a built-in profile reads (its roles decide the new names).
    scheme : str
        One of :data:`SCHEMES`.

    Returns
    -------
    names : list of str, length J
    roles : dict of int to str
        Joint index -> role of the renamed joints (empty for ``"structural"``).
    """
    if scheme not in SCHEMES:
        raise ValueError(f"scheme must be one of {SCHEMES}, got {scheme!r}")
    if scheme == "structural":
        return [f"joint{j}" for j in range(motion.num_joints)], {}
    _, roles = detect_profile(motion.joint_names)
    names = [_name(roles[j], scheme) if j in roles else f"Aux{j}" for j in range(motion.num_joints)]
    return names, dict(roles)


def as_parts(motion, names=None) -> dict:
    """The arguments of :func:`bvh_text` writing ``motion`` as it is (optionally with other names)."""
    return {
        "names": list(motion.joint_names if names is None else names),
        "parents": np.asarray(motion.parents),
        "offsets": motion.offsets,
        "channels": motion.channels,
        "end_sites": motion.end_sites,
        "frame_time": motion.frame_time,
        "values": motion.motion,
    }


def _main_child(j, kids, size):
    return max(kids[j], key=lambda k: (size[k], -k)) if kids[j] else None


def rotated_frames(motion, roll_step: float = 37.0) -> dict:
    """The motion with every joint frame turned so that its main child's ``OFFSET`` lies along +X.

    ``C_j`` is the shortest rotation from +X to the direction of joint ``j``'s main child offset
    (the child with the largest subtree, else its first End Site), after a roll of
    ``roll_step * (j + 1)`` degrees about +X. Rotation channels become ``Zrotation Xrotation
    Yrotation``; joints with position channels keep them (written as the whole local translation,
    the ``OFFSET`` being that of the first frame).

    Parameters
    ----------
    motion : BVHMotion
    roll_step : float
        Degrees.

    Returns
    -------
    dict
        ``names``, ``parents``, ``offsets`` (J, 3), ``channels`` (per joint), ``end_sites``,
        ``frame_time``, ``values`` (F, C): the arguments of :func:`bvh_text`.
    """
    J, F = motion.num_joints, motion.num_frames
    parents = motion.parents
    kids = children(parents)
    size = subtree_sizes(parents)
    q = motion.local_quaternions()  # (F, J, 4) w x y z, column-vector
    t = motion.local_translations()  # (F, J, 3)
    C = []
    for j in range(J):
        c = _main_child(j, kids, size)
        d = motion.offsets[c] if c is not None else (motion.end_sites.get(j, np.zeros((1, 3)))[0])
        roll = Rotation.from_rotvec([np.radians(roll_step * (j + 1)), 0.0, 0.0])
        n = np.linalg.norm(d)
        if n < 1e-9:
            C.append(roll)
            continue
        d = d / n
        axis = np.cross([1.0, 0.0, 0.0], d)
        s, cth = np.linalg.norm(axis), d[0]
        if s < 1e-9:
            swing = Rotation.identity() if cth > 0 else Rotation.from_rotvec([0.0, 0.0, np.pi])
        else:
            swing = Rotation.from_rotvec(axis / s * np.arctan2(s, cth))
        C.append(swing * roll)
    local = [Rotation.from_quat(q[:, j], scalar_first=True) for j in range(J)]
    channels, cols, offsets, end_sites = [], [], np.zeros((J, 3)), {}
    for j in range(J):
        p = parents[j]
        cp = C[p] if p >= 0 else Rotation.identity()
        new = cp.inv() * local[j] * C[j]
        has_pos = motion.position_modes[j] is not None
        tj = cp.inv().apply(t[:, j])
        offsets[j] = tj[0] if has_pos else cp.inv().apply(motion.offsets[j])
        chans = (["Xposition", "Yposition", "Zposition"] if has_pos else []) + [
            "Zrotation",
            "Xrotation",
            "Yrotation",
        ]
        channels.append(chans)
        if has_pos:
            cols.append(tj)
        cols.append(new.as_euler("ZXY", degrees=True))
        if j in motion.end_sites:
            end_sites[j] = C[j].inv().apply(np.asarray(motion.end_sites[j]))
    values = np.concatenate(cols, axis=1) if cols else np.zeros((F, 0))
    return {
        "names": list(motion.joint_names),
        "parents": np.asarray(parents),
        "offsets": offsets,
        "channels": channels,
        "end_sites": end_sites,
        "frame_time": motion.frame_time,
        "values": values,
    }


_TWIST_AT = {"upperarm": 0.3, "forearm": 0.5, "thigh": 0.2, "shin": 0.5}


def with_helpers(motion, twist_deg: float = 30.0) -> tuple:
    """The motion with twist, zero-length and end joints added (the same world motion).

    * Twist joints: the bone of each upper arm, forearm, thigh and shin (to its main child) is
      split at a fraction of its length (:data:`_TWIST_AT`) by a joint ``<name>Twist`` whose rotation
      is a turn about the bone, ``twist_deg`` times a sine over the motion; the child's rotation
      takes that turn back, so the child and everything below it move as before.
    * Zero-length joints: ``<name>Zero`` at the hand's and the foot's position, between them and
      their children, with no rotation.
    * End joints: every End Site becomes a joint ``<name>End`` (no rotation) with a zero End Site.

    Only the root keeps position channels (another joint's translation is that of the first frame).

    Parameters
    ----------
    motion : BVHMotion
        A motion whose names a built-in profile reads (its roles choose the bones).
    twist_deg : float

    Returns
    -------
    parts : dict
        The arguments of :func:`bvh_text`.
    origin : list of (int or None)
        For each joint of the new file (in file order), the original joint it is, None for a helper.
    """
    _, roles = detect_profile(motion.joint_names)
    J, F = motion.num_joints, motion.num_frames
    parents = motion.parents
    kids = children(parents)
    size = subtree_sizes(parents)
    local = motion.local_quaternions()
    trans = motion.local_translations()
    wave = np.sin(np.linspace(0.0, 2.0 * np.pi, F)) if F > 1 else np.zeros(F)
    joints = []  # (name, parent, offset (3,), rotation (F,) Rotation, translation (F, 3) or None, origin)

    def add(name, parent, offset, rot, tr, origin):
        joints.append((name, parent, np.asarray(offset, dtype=np.float64), rot, tr, origin))
        return len(joints) - 1

    def node(j, parent, turn_back):
        rot = Rotation.from_quat(local[:, j], scalar_first=True)
        if turn_back is not None:
            rot = turn_back.inv() * rot
        # the root keeps its position channels; other joints' translations (rare) stay those of frame 0
        tr = trans[:, j] if motion.position_modes[j] is not None and parents[j] < 0 else None
        offset = trans[0, j]
        if parent is not None and parent[1] is not None:
            offset = (1.0 - parent[1]) * offset  # the rest of a split bone, after the twist joint
        me = add(motion.joint_names[j], -1 if parent is None else parent[0], offset, rot, tr, j)
        role = roles.get(j, "")
        part = role.split("_", 1)[-1]
        main = max(kids[j], key=lambda k: (size[k], -k)) if kids[j] else None
        below = me
        if part in ("hand", "foot") and kids[j]:
            below = add(motion.joint_names[j] + "Zero", me, np.zeros(3), Rotation.identity(F), None, None)
        for k in kids[j]:
            if k == main and part in _TWIST_AT:
                f = _TWIST_AT[part]
                axis = motion.offsets[k] / max(float(np.linalg.norm(motion.offsets[k])), 1e-12)
                turn = Rotation.from_rotvec(np.radians(twist_deg) * wave[:, None] * axis)
                t = add(motion.joint_names[j] + "Twist", below, f * motion.offsets[k], turn, None, None)
                node(k, (t, f), turn)
            else:
                node(k, (below, None), None)
        for e in np.atleast_2d(motion.end_sites.get(j, np.zeros((0, 3)))):
            add(motion.joint_names[j] + "End", below, e, Rotation.identity(F), None, None)

    for j in range(J):
        if parents[j] < 0:
            node(j, None, None)
    names, new_parents, offsets, channels, cols, origin = [], [], [], [], [], []
    for name, parent, offset, rot, tr, org in joints:
        names.append(name)
        new_parents.append(parent)
        offsets.append(offset)
        origin.append(org)
        channels.append(
            (["Xposition", "Yposition", "Zposition"] if tr is not None else [])
            + ["Zrotation", "Xrotation", "Yrotation"]
        )
        if tr is not None:
            cols.append(tr)
        cols.append(rot.as_euler("ZXY", degrees=True))
    end_sites = {i: np.zeros((1, 3)) for i, x in enumerate(joints) if x[5] is None and x[0].endswith("End")}
    parts = {
        "names": names,
        "parents": np.asarray(new_parents),
        "offsets": np.array(offsets),
        "channels": channels,
        "end_sites": end_sites,
        "frame_time": motion.frame_time,
        "values": np.concatenate(cols, axis=1),
    }
    return parts, origin


def bvh_text(names, parents, offsets, channels, end_sites, frame_time, values) -> str:
    """A BVH file's text.

    Parameters
    ----------
    names : sequence of str, length J
    parents : sequence of int, length J
        Parents precede children; children are written in index order.
    offsets : ndarray, shape (J, 3)
    channels : list of list of str
        Channel names per joint (``Xposition`` ... ``Zrotation``), in the order of ``values``.
    end_sites : dict of int to ndarray (k, 3)
    frame_time : float
    values : ndarray, shape (F, C)

    Returns
    -------
    str
    """
    J = len(names)
    kids = children(parents)
    lines = ["HIERARCHY"]

    def node(j, depth):
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if parents[j] < 0 else 'JOINT'} {names[j]}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET " + " ".join(f"{v:.6f}" for v in offsets[j]))
        lines.append(f"{pad}  CHANNELS {len(channels[j])} " + " ".join(channels[j]))
        for k in kids[j]:
            node(k, depth + 1)
        for e in np.atleast_2d(end_sites.get(j, np.zeros((0, 3)))):
            lines.extend(
                [
                    f"{pad}  End Site",
                    pad + "  {",
                    f"{pad}    OFFSET " + " ".join(f"{v:.6f}" for v in e),
                    pad + "  }",
                ]
            )
        lines.append(pad + "}")

    for j in range(J):
        if parents[j] < 0:
            node(j, 0)
    values = np.asarray(values, dtype=np.float64)
    lines += ["MOTION", f"Frames: {len(values)}", f"Frame Time: {frame_time:.8f}"]
    lines += [" ".join(f"{v:.6f}" for v in row) for row in values]
    return "\n".join(lines) + "\n"
