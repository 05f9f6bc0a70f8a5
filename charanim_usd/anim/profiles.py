"""Built-in joint-name profiles: skeleton naming conventions mapped to canonical roles (no pxr).

A *role* is a body part every humanoid has, whatever its rig calls it: ``hips``, ``spine``,
``spine1``, ``spine2``, ``chest`` (the top spine joint, where the collar bones attach), ``neck``,
``neck1``, ``head``, and per side (``l_`` = the character's left, ``r_`` = right) ``hip`` (a pelvis
side joint such as CMU's ``LHipJoint``), ``thigh``, ``shin``, ``foot``, ``toe``, ``clavicle``,
``upperarm``, ``forearm``, ``hand``. A profile maps the joint names of one convention to roles;
several names may share a role (aliases of one convention), but one name has one role.

Retargeting goes target joint -> role -> source joint (:mod:`charanim_usd.anim.retarget`); the
profile of each skeleton is detected as the one matching the most of its joint names
(:func:`detect_profile`). Ties go to the profile listed first in :data:`PROFILES`.

Name matching (:func:`name_candidates`): a joint name matches a profile entry exactly, or after
dropping a namespace prefix up to the last ``:`` or ``|`` (``mixamorig:Hips``, ``Beta:Hips``), or after
dropping a first ``word_`` prefix (``mixamorig_Hips`` as written by ``bvh2usd``,
``Skeleton_torso_joint_1``).

Profiles (the naming conventions they cover):

* ``cmu``: CMU mocap in the cgspeed BVH conversion and the bundled template
  ``sample_stages/template_humanoid.usda``, which uses the same names: Hips, LHipJoint, LeftUpLeg,
  LeftLeg, LeftFoot, LeftToeBase, LowerBack, Spine, Spine1, Neck, Neck1, Head, LeftShoulder (the
  collar bone), LeftArm, LeftForeArm, LeftHand.
* ``mixamo``: Mixamo and Mixamo-derived rigs, with or without a ``prefix:`` (``mixamorig:Hips``,
  ``Beta:Hips``): Hips, Spine, Spine1, Spine2, Neck, Neck1, Head, LeftShoulder, LeftArm,
  LeftForeArm, LeftHand, LeftUpLeg, LeftLeg, LeftFoot, LeftToeBase.
* ``biovision``: classic Biovision/MotionBuilder names: Hips, Chest, Chest2, Neck, Head,
  LeftCollar, LeftShoulder/LeftUpArm, LeftElbow/LeftLowArm, LeftWrist/LeftHand, LeftHip/LeftUpLeg,
  LeftKnee/LeftLowLeg, LeftAnkle/LeftFoot.
* ``cmu_daz``: the CMU conversion with Daz-style names (as in AnimatedDrawings' motions):
  Hips, LHipJoint, LeftHip, LeftKnee, LeftAnkle, LeftToe, lowerback, Chest, Chest2, lowerneck, Neck,
  Head, LeftCollar, LeftShoulder (the upper arm), LeftElbow, LeftWrist (the hand; ``lhand`` is a
  zero-length child of it).
* ``daz``: Daz/Poser Genesis names: hip, abdomen, abdomen2, chest, neck, head, lCollar, lShldr,
  lForeArm, lHand, lThigh, lShin, lFoot, lToe.
* ``makehuman``: the MakeHuman default skeleton: root, spine05 (lowest) ... spine01, neck01, neck02, head, pelvis.L, upperleg01.L, lowerleg01.L, foot.L, toe3-1.L,
  clavicle.L, upperarm01.L, lowerarm01.L, wrist.L (the twist joints upperleg02, lowerleg02,
  upperarm02, lowerarm02 and shoulder01 have no role).
* ``cesiumman``: the CesiumMan glTF sample rig, identified from its rest joint positions:
  torso_joint_1 hips, torso_joint_2 spine, torso_joint_3 chest, neck_joint_1 neck, neck_joint_2
  head; arm_joint_L__4_ / arm_joint_L__3_ / arm_joint_L__2_ are the left shoulder (upper arm), elbow
  (forearm) and wrist (hand), while on the right the numbering runs the other way (arm_joint_R,
  arm_joint_R__2_, arm_joint_R__3_); leg_joint_L_1 / _2 / _3 / _5 are thigh, shin, foot, toe.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "ROLES",
    "Profile",
    "PROFILES",
    "name_candidates",
    "match_profile",
    "detect_profile",
    "mirror_role",
]

_SIDED = ["hip", "thigh", "shin", "foot", "toe", "clavicle", "upperarm", "forearm", "hand"]
#: Every canonical role.
ROLES = ["hips", "spine", "spine1", "spine2", "chest", "neck", "neck1", "head"] + [
    f"{s}_{part}" for s in ("l", "r") for part in _SIDED
]


def mirror_role(role: str) -> str:
    """The same role on the other side (``l_hand`` -> ``r_hand``); centre roles are returned unchanged."""
    if role.startswith("l_"):
        return "r_" + role[2:]
    if role.startswith("r_"):
        return "l_" + role[2:]
    return role


@dataclass(frozen=True)
class Profile:
    """A joint naming convention.

    Attributes
    ----------
    name : str
    roles : dict of str to str
        Joint name -> role (one of :data:`ROLES`).
    """

    name: str
    roles: dict


def _sided(left: dict, right_of) -> dict:
    """``left`` (name -> role with ``l_``) plus its mirror, names mapped by ``right_of(name)``."""
    out = dict(left)
    for name, role in left.items():
        out[right_of(name)] = mirror_role(role)
    return out


def _left_right(name: str) -> str:
    return name.replace("Left", "Right").replace("LHip", "RHip")


#: the left limbs as CMU and Mixamo both name them
_CMU_MIXAMO_LIMBS = {
    "LeftUpLeg": "l_thigh",
    "LeftLeg": "l_shin",
    "LeftFoot": "l_foot",
    "LeftToeBase": "l_toe",
    "LeftShoulder": "l_clavicle",
    "LeftArm": "l_upperarm",
    "LeftForeArm": "l_forearm",
    "LeftHand": "l_hand",
}

_CMU = {
    "Hips": "hips",
    "LowerBack": "spine",
    "Spine": "spine1",
    "Spine1": "chest",
    "Neck": "neck",
    "Neck1": "neck1",
    "Head": "head",
}
_CMU.update(_sided({"LHipJoint": "l_hip", **_CMU_MIXAMO_LIMBS}, _left_right))

_MIXAMO = {
    "Hips": "hips",
    "Spine": "spine",
    "Spine1": "spine1",
    "Spine2": "chest",
    "Neck": "neck",
    "Neck1": "neck1",
    "Head": "head",
}
_MIXAMO.update(_sided(_CMU_MIXAMO_LIMBS, _left_right))

_BIOVISION = {"Hips": "hips", "Chest": "spine", "Chest2": "chest", "Neck": "neck", "Head": "head"}
_BIOVISION.update(
    _sided(
        {
            "LeftCollar": "l_clavicle",
            "LeftShoulder": "l_upperarm",
            "LeftUpArm": "l_upperarm",
            "LeftElbow": "l_forearm",
            "LeftLowArm": "l_forearm",
            "LeftWrist": "l_hand",
            "LeftHand": "l_hand",
            "LeftHip": "l_thigh",
            "LeftUpLeg": "l_thigh",
            "LeftKnee": "l_shin",
            "LeftLowLeg": "l_shin",
            "LeftAnkle": "l_foot",
            "LeftFoot": "l_foot",
            "LeftToe": "l_toe",
        },
        _left_right,
    )
)

_CMU_DAZ = {
    "Hips": "hips",
    "lowerback": "spine",
    "Chest": "spine1",
    "Chest2": "chest",
    "lowerneck": "neck",
    "Neck": "neck1",
    "Head": "head",
}
_CMU_DAZ.update(
    _sided(
        {
            "LHipJoint": "l_hip",
            "LeftHip": "l_thigh",
            "LeftKnee": "l_shin",
            "LeftAnkle": "l_foot",
            "LeftToe": "l_toe",
            "LeftCollar": "l_clavicle",
            "LeftShoulder": "l_upperarm",
            "LeftElbow": "l_forearm",
            "LeftWrist": "l_hand",
        },
        _left_right,
    )
)

_DAZ = {
    "hip": "hips",
    "abdomen": "spine",
    "abdomen2": "spine1",
    "chest": "chest",
    "neck": "neck",
    "head": "head",
}
_DAZ.update(
    _sided(
        {
            "lThigh": "l_thigh",
            "lShin": "l_shin",
            "lFoot": "l_foot",
            "lToe": "l_toe",
            "lCollar": "l_clavicle",
            "lShldr": "l_upperarm",
            "lForeArm": "l_forearm",
            "lHand": "l_hand",
        },
        lambda n: "r" + n[1:],
    )
)

_MAKEHUMAN = {
    "root": "hips",
    "spine05": "spine",
    "spine04": "spine1",
    "spine03": "spine2",
    "spine01": "chest",
    "neck01": "neck",
    "neck02": "neck1",
    "head": "head",
}
_MAKEHUMAN.update(
    _sided(
        {
            "pelvis.L": "l_hip",
            "upperleg01.L": "l_thigh",
            "lowerleg01.L": "l_shin",
            "foot.L": "l_foot",
            "toe3-1.L": "l_toe",
            "clavicle.L": "l_clavicle",
            "upperarm01.L": "l_upperarm",
            "lowerarm01.L": "l_forearm",
            "wrist.L": "l_hand",
        },
        lambda n: n[:-2] + ".R",
    )
)

_CESIUMMAN = {
    "torso_joint_1": "hips",
    "torso_joint_2": "spine",
    "torso_joint_3": "chest",
    "neck_joint_1": "neck",
    "neck_joint_2": "head",
    "arm_joint_L__4_": "l_upperarm",
    "arm_joint_L__3_": "l_forearm",
    "arm_joint_L__2_": "l_hand",
    "arm_joint_R": "r_upperarm",
    "arm_joint_R__2_": "r_forearm",
    "arm_joint_R__3_": "r_hand",
    "leg_joint_L_1": "l_thigh",
    "leg_joint_L_2": "l_shin",
    "leg_joint_L_3": "l_foot",
    "leg_joint_L_5": "l_toe",
    "leg_joint_R_1": "r_thigh",
    "leg_joint_R_2": "r_shin",
    "leg_joint_R_3": "r_foot",
    "leg_joint_R_5": "r_toe",
}

#: Built-in profiles, in tie-break order.
PROFILES = [
    Profile("cmu", _CMU),
    Profile("mixamo", _MIXAMO),
    Profile("biovision", _BIOVISION),
    Profile("cmu_daz", _CMU_DAZ),
    Profile("daz", _DAZ),
    Profile("makehuman", _MAKEHUMAN),
    Profile("cesiumman", _CESIUMMAN),
]


def name_candidates(name: str) -> list:
    """Forms of a joint name tried against a profile, most specific first.

    The name itself, the part after the last ``:`` or ``|`` (a namespace), and the part after the
    first ``_`` (a prefix as ``mixamorig_`` or ``Skeleton_``).
    """
    name = str(name)
    out = [name]
    for sep in (":", "|"):
        if sep in name:
            out.append(name.rsplit(sep, 1)[1])
    base = out[-1]
    if "_" in base:
        out.append(base.split("_", 1)[1])
    return [c for i, c in enumerate(out) if c and c not in out[:i]]


def match_profile(names, profile: Profile) -> dict:
    """Roles of the joints of ``names`` under ``profile``.

    Parameters
    ----------
    names : sequence of str, length J
    profile : Profile

    Returns
    -------
    dict of int to str
        Joint index -> role, for the joints the profile names. When two joints get the same role,
        the first (in ``names`` order) keeps it.
    """
    out: dict = {}
    taken: set = set()
    for i, name in enumerate(names):
        for cand in name_candidates(name):
            role = profile.roles.get(cand)
            if role is not None:
                if role not in taken:
                    out[i] = role
                    taken.add(role)
                break
    return out


def detect_profile(names, profiles=None):
    """The profile matching the most joint names.

    Parameters
    ----------
    names : sequence of str
    profiles : sequence of Profile, optional
        Default :data:`PROFILES`.

    Returns
    -------
    profile : Profile or None
        None when no profile names any joint.
    roles : dict of int to str
        Joint index -> role under that profile (empty when None).
    """
    best, best_roles = None, {}
    for profile in PROFILES if profiles is None else profiles:
        roles = match_profile(names, profile)
        if len(roles) > len(best_roles):
            best, best_roles = profile, roles
    return best, best_roles
