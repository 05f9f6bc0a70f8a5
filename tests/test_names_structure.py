"""Joint roles from the words of names (anim/names.py) and from the skeleton's shape (anim/structure.py)."""

from __future__ import annotations

import numpy as np
import pytest

from charanim_usd.anim.jointmap import assign_roles
from charanim_usd.anim.names import roles_from_names, split_side, tokens
from charanim_usd.anim.structure import roles_from_structure


@pytest.mark.parametrize(
    "name, side, words",
    [
        ("UpperLeg_L", "l", ["upper", "leg"]),
        ("LoLeg_R", "r", ["lo", "leg"]),
        ("UpArm_L", "l", ["up", "arm"]),
        ("mixamorig:LeftForeArm", "l", ["fore", "arm"]),
        ("Beta:RightHand", "r", ["hand"]),
        ("thigh.L", "l", ["thigh"]),
        ("upperleg01.R", "r", ["upperleg"]),
        ("LftKnee", "l", ["knee"]),
        ("Rt_Ankle", "r", ["ankle"]),
        ("leftUpperArm", "l", ["upper", "arm"]),
        ("lShldr", "l", ["shldr"]),
        ("LHipJoint", "l", ["hip", "joint"]),
        ("r_collar", "r", ["collar"]),
        ("Spine1", None, ["spine"]),
        ("LeftRightThing", None, ["left", "right", "thing"]),  # both sides: no side
    ],
)
def test_side_markers_anywhere(name, side, words):
    assert split_side(tokens(name)) == (side, words)


def test_ambiguous_words_settled_by_the_skeleton():
    # Mixamo: Shoulder is the collar when an Arm exists; Leg is the shin when an UpLeg exists
    mixamo = ["Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "Spine", "LeftShoulder", "LeftArm", "LeftForeArm"]
    roles = roles_from_names(mixamo, [-1, 0, 1, 2, 0, 4, 5, 6])
    assert [roles.get(i) for i in range(8)] == [
        "hips", "l_thigh", "l_shin", "l_foot", "chest", "l_clavicle", "l_upperarm", "l_forearm"
    ]  # fmt: skip
    # Biovision: Shoulder is the upper arm beside a Collar; Hip is the thigh beside a Knee
    bio = ["Hips", "LeftHip", "LeftKnee", "LeftAnkle", "Chest", "LeftCollar", "LeftShoulder", "LeftElbow"]
    roles = roles_from_names(bio, [-1, 0, 1, 2, 0, 4, 5, 6])
    assert [roles.get(i) for i in range(8)] == [
        "hips", "l_thigh", "l_shin", "l_foot", "chest", "l_clavicle", "l_upperarm", "l_forearm"
    ]  # fmt: skip
    # CMU: LHipJoint beside LeftUpLeg is the pelvis side joint; spine joints ordered from the hips
    cmu = ["Hips", "LHipJoint", "LeftUpLeg", "LowerBack", "Spine", "Spine1", "LeftShoulder", "LeftArm"]
    roles = roles_from_names(cmu, [-1, 0, 1, 0, 3, 4, 5, 6])
    assert [roles.get(i) for i in range(8)] == [
        "hips", "l_hip", "l_thigh", "spine", "spine1", "chest", "l_clavicle", "l_upperarm"
    ]  # fmt: skip
    # twist, roll, end and finger joints have no role
    assert roles_from_names(["LeftUpLegRoll", "LeftHandThumb1", "HeadTop_End", "LeftToe_End"]) == {}


def _figure():
    """A stick figure, Y up, facing +Z (left = +X): names, parents, positions (metres)."""
    joints = [
        ("hips", -1, (0, 1.0, 0)),
        ("a", 0, (0.1, 0.95, 0)),  # left thigh
        ("b", 1, (0.1, 0.5, 0.0)),  # knee
        ("c", 2, (0.1, 0.08, 0.0)),  # ankle
        ("d", 3, (0.1, 0.0, 0.12)),  # toe
        ("e", 0, (-0.1, 0.95, 0)),
        ("f", 5, (-0.1, 0.5, 0.0)),
        ("g", 6, (-0.1, 0.08, 0.0)),
        ("h", 7, (-0.1, 0.0, 0.12)),
        ("s1", 0, (0, 1.15, 0)),
        ("s2", 9, (0, 1.35, 0)),  # chest
        ("n", 10, (0, 1.5, 0)),
        ("hd", 11, (0, 1.6, 0)),
        ("cl", 10, (0.05, 1.45, 0)),  # left collar
        ("ua", 13, (0.18, 1.45, 0)),
        ("fa", 14, (0.45, 1.45, 0)),
        ("hn", 15, (0.7, 1.45, 0)),
        ("cr", 10, (-0.05, 1.45, 0)),
        ("ur", 17, (-0.18, 1.45, 0)),
        ("fr", 18, (-0.45, 1.45, 0)),
        ("hr", 19, (-0.7, 1.45, 0)),
    ]
    return [j[0] for j in joints], [j[1] for j in joints], np.array([j[2] for j in joints], float)


WANT = {
    "hips": "hips", "a": "l_thigh", "b": "l_shin", "c": "l_foot", "d": "l_toe",
    "e": "r_thigh", "f": "r_shin", "g": "r_foot", "h": "r_toe", "s1": "spine", "s2": "chest",
    "n": "neck", "hd": "head", "cl": "l_clavicle", "ua": "l_upperarm", "fa": "l_forearm", "hn": "l_hand",
    "cr": "r_clavicle", "ur": "r_upperarm", "fr": "r_forearm", "hr": "r_hand",
}  # fmt: skip


@pytest.mark.parametrize("turn", ["none", "z_up_facing_minus_y", "yawed_30"])
def test_structure_of_a_stick_figure_any_up_axis(turn):
    from scipy.spatial.transform import Rotation

    names, parents, pos = _figure()
    rot = {
        "none": Rotation.identity(),
        "z_up_facing_minus_y": Rotation.from_euler("x", 90, degrees=True),
        "yawed_30": Rotation.from_euler("y", 30, degrees=True),
    }[turn]
    roles = roles_from_structure(parents, rot.apply(pos) + [3.0, -2.0, 1.0])
    assert {names[i]: r for i, r in roles.items()} == WANT


def test_assign_roles_passes_fill_what_the_previous_left():
    names, parents, pos = _figure()
    names = ["Hips"] + names[1:]  # one name a profile knows; the rest only the shape tells
    profile, roles, how = assign_roles(names, parents, pos)
    assert how[0] in ("profile", "names") and all(how[i] == "structure" for i in range(1, len(names)))
    assert {names[i]: r for i, r in roles.items()} == {
        ("Hips" if k == "hips" else k): v for k, v in WANT.items()
    }
    assert roles[0] == "hips" and roles[1] == "l_thigh" and roles[20] == "r_hand"
    # without a pose the structure pass does not run
    _, roles2, _ = assign_roles(names, parents)
    assert set(roles2) == {0}


# conventions of other capture systems and exporters (names as they write them)
CONVENTIONS = {
    "max_biped": [
        "Bip01",
        "Bip01 Pelvis",
        "Bip01 Spine",
        "Bip01 Spine1",
        "Bip01 Neck",
        "Bip01 Head",
        "Bip01 L Clavicle",
        "Bip01 L UpperArm",
        "Bip01 L Forearm",
        "Bip01 L Hand",
        "Bip01 R Clavicle",
        "Bip01 R UpperArm",
        "Bip01 R Forearm",
        "Bip01 R Hand",
        "Bip01 L Thigh",
        "Bip01 L Calf",
        "Bip01 L Foot",
        "Bip01 L Toe0",
        "Bip01 R Thigh",
        "Bip01 R Calf",
        "Bip01 R Foot",
        "Bip01 R Toe0",
    ],
    "unreal": [
        "root",
        "pelvis",
        "spine_01",
        "spine_02",
        "spine_03",
        "neck_01",
        "head",
        "clavicle_l",
        "upperarm_l",
        "lowerarm_l",
        "hand_l",
        "clavicle_r",
        "upperarm_r",
        "lowerarm_r",
        "hand_r",
        "thigh_l",
        "calf_l",
        "foot_l",
        "ball_l",
        "thigh_r",
        "calf_r",
        "foot_r",
        "ball_r",
    ],
    "kinect": [
        "SpineBase",
        "SpineMid",
        "SpineShoulder",
        "Neck",
        "Head",
        "ShoulderLeft",
        "ElbowLeft",
        "WristLeft",
        "HandLeft",
        "ShoulderRight",
        "ElbowRight",
        "WristRight",
        "HandRight",
        "HipLeft",
        "KneeLeft",
        "AnkleLeft",
        "FootLeft",
        "HipRight",
        "KneeRight",
        "AnkleRight",
        "FootRight",
    ],
    "optitrack": [
        "Hip",
        "Ab",
        "Chest",
        "Neck",
        "Head",
        "LShoulder",
        "LUArm",
        "LFArm",
        "LHand",
        "RShoulder",
        "RUArm",
        "RFArm",
        "RHand",
        "LThigh",
        "LShin",
        "LFoot",
        "LToe",
        "RThigh",
        "RShin",
        "RFoot",
        "RToe",
    ],
    "cmu_asf": [
        "root",
        "lhipjoint",
        "lfemur",
        "ltibia",
        "lfoot",
        "ltoes",
        "rhipjoint",
        "rfemur",
        "rtibia",
        "rfoot",
        "rtoes",
        "lowerback",
        "upperback",
        "thorax",
        "lowerneck",
        "upperneck",
        "head",
        "lclavicle",
        "lhumerus",
        "lradius",
        "lwrist",
        "lhand",
        "rclavicle",
        "rhumerus",
        "rradius",
        "rwrist",
        "rhand",
    ],
    "daz_g8": [
        "hip",
        "pelvis",
        "abdomenLower",
        "abdomenUpper",
        "chestLower",
        "chestUpper",
        "neckLower",
        "neckUpper",
        "head",
        "lCollar",
        "lShldrBend",
        "lShldrTwist",
        "lForearmBend",
        "lForearmTwist",
        "lHand",
        "rCollar",
        "rShldrBend",
        "rShldrTwist",
        "rForearmBend",
        "rForearmTwist",
        "rHand",
        "lThighBend",
        "lThighTwist",
        "lShin",
        "lFoot",
        "lToe",
        "rThighBend",
        "rThighTwist",
        "rShin",
        "rFoot",
        "rToe",
    ],
    "xsens": [
        "Pelvis",
        "L5",
        "L3",
        "T12",
        "T8",
        "Neck",
        "Head",
        "RightShoulder",
        "RightUpperArm",
        "RightForeArm",
        "RightHand",
        "LeftShoulder",
        "LeftUpperArm",
        "LeftForeArm",
        "LeftHand",
        "RightUpperLeg",
        "RightLowerLeg",
        "RightFoot",
        "RightToe",
        "LeftUpperLeg",
        "LeftLowerLeg",
        "LeftFoot",
        "LeftToe",
    ],
    "rigify": [
        "DEF-spine",
        "DEF-spine.001",
        "DEF-spine.002",
        "DEF-spine.003",
        "DEF-spine.004",
        "DEF-spine.006",
        "DEF-shoulder.L",
        "DEF-upper_arm.L",
        "DEF-forearm.L",
        "DEF-hand.L",
        "DEF-shoulder.R",
        "DEF-upper_arm.R",
        "DEF-forearm.R",
        "DEF-hand.R",
        "DEF-thigh.L",
        "DEF-shin.L",
        "DEF-foot.L",
        "DEF-toe.L",
        "DEF-thigh.R",
        "DEF-shin.R",
        "DEF-foot.R",
        "DEF-toe.R",
    ],
    "unity": [
        "Hips",
        "Spine",
        "Chest",
        "UpperChest",
        "Neck",
        "Head",
        "LeftShoulder",
        "LeftUpperArm",
        "LeftLowerArm",
        "LeftHand",
        "RightShoulder",
        "RightUpperArm",
        "RightLowerArm",
        "RightHand",
        "LeftUpperLeg",
        "LeftLowerLeg",
        "LeftFoot",
        "LeftToes",
        "RightUpperLeg",
        "RightLowerLeg",
        "RightFoot",
        "RightToes",
    ],
}
EXPECTED = {
    "max_biped": ("Bip01 Pelvis", "Bip01 L Thigh", "Bip01 L Calf", "Bip01 L Foot", "Bip01 L UpperArm", "Bip01 L Forearm", "Bip01 R Hand", "Bip01 Head"),
    "unreal": ("pelvis", "thigh_l", "calf_l", "foot_l", "upperarm_l", "lowerarm_l", "hand_r", "head"),
    "kinect": ("SpineBase", "HipLeft", "KneeLeft", "AnkleLeft", "ShoulderLeft", "ElbowLeft", "WristRight", "Head"),
    "optitrack": ("Hip", "LThigh", "LShin", "LFoot", "LUArm", "LFArm", "RHand", "Head"),
    "cmu_asf": (None, "lfemur", "ltibia", "lfoot", "lhumerus", "lradius", "rwrist", "head"),
    "daz_g8": ("hip", "lThighBend", "lShin", "lFoot", "lShldrBend", "lForearmBend", "rHand", "head"),
    "xsens": ("Pelvis", "LeftUpperLeg", "LeftLowerLeg", "LeftFoot", "LeftUpperArm", "LeftForeArm", "RightHand", "Head"),
    "rigify": (None, "DEF-thigh.L", "DEF-shin.L", "DEF-foot.L", "DEF-upper_arm.L", "DEF-forearm.L", "DEF-hand.R", None),
    "unity": ("Hips", "LeftUpperLeg", "LeftLowerLeg", "LeftFoot", "LeftUpperArm", "LeftLowerArm", "RightHand", "Head"),
}  # fmt: skip
_KEY_ROLES = ("hips", "l_thigh", "l_shin", "l_foot", "l_upperarm", "l_forearm", "r_hand", "head")


@pytest.mark.parametrize("convention", sorted(CONVENTIONS))
def test_names_of_other_systems(convention):
    names = CONVENTIONS[convention]
    roles = roles_from_names(names)
    by_role = {r: names[i] for i, r in roles.items()}
    for role, name in zip(_KEY_ROLES, EXPECTED[convention]):
        if name is not None:
            assert by_role.get(role) == name, (convention, role, by_role.get(role))
    assert len(roles) >= 19, (convention, sorted(set(names) - set(by_role.values())))


@pytest.mark.parametrize("yaw", [0.0, 30.0, 150.0])
def test_structure_without_toes_takes_forward_from_the_knees(yaw):
    from scipy.spatial.transform import Rotation

    names, parents, pos = _figure()
    keep = [i for i, n in enumerate(names) if n not in ("d", "h")]  # no toe joints
    remap = {old: new for new, old in enumerate(keep)}
    names = [names[i] for i in keep]
    parents = [remap.get(parents[i], -1) for i in keep]
    pos = pos[keep].copy()
    pos[[names.index("b"), names.index("f")], 2] = 0.06  # knees bent forward (+Z, the figure's front)
    roles = roles_from_structure(parents, Rotation.from_euler("y", yaw, degrees=True).apply(pos))
    want = {k: v for k, v in WANT.items() if k not in ("d", "h")}
    assert {names[i]: r for i, r in roles.items()} == want


@pytest.mark.parametrize("bent", [False, True])
def test_structure_with_twist_and_zero_length_joints(bent):
    # the stick figure with a twist joint inside every upper arm, forearm, thigh and shin (on the
    # bone, 30 % of the way), a zero-length joint on each hand and ankle; straight or bent limbs
    names, parents, pos = _figure()
    pos = pos.copy()
    if bent:
        pos[[names.index("b"), names.index("f")], 2] = 0.08  # knees forward
        pos[[names.index("hn"), names.index("hr")], 1] = 1.25  # forearms down
    names, parents, pos = list(names), list(parents), list(pos)
    for child in ("b", "c", "f", "g", "fa", "hn", "fr", "hr"):  # split the bone into each of these
        k = names.index(child)
        p = parents[k]
        names.append(child + "_twist")
        parents.append(p)
        pos.append(pos[p] + 0.3 * (pos[k] - pos[p]))
        parents[k] = len(names) - 1
    for j in ("c", "g", "hn", "hr"):  # zero-length joint under the ankle and the hand
        names.append(j + "_zero")
        parents.append(names.index(j))
        pos.append(pos[names.index(j)].copy())
    # parents must precede children: order by depth
    depth = []
    for j in range(len(names)):
        d, p = 0, parents[j]
        while p >= 0:
            d, p = d + 1, parents[p]
        depth.append(d)
    order = sorted(range(len(names)), key=lambda j: (depth[j], j))
    new = {old: i for i, old in enumerate(order)}
    names = [names[j] for j in order]
    parents = [new[parents[j]] if parents[j] >= 0 else -1 for j in order]
    roles = roles_from_structure(parents, np.array([pos[j] for j in order]))
    assert {names[i]: r for i, r in roles.items()} == WANT
