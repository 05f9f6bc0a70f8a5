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
