"""Correspondences S <-> C: validation, JSON file, landmarks, cyclic DTW matching."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from skimage import io, measure

from charanim_usd.errors import CorrespondenceError
from charanim_usd.fit.annotations import annotation_roles, pixels_to_y_up
from charanim_usd.fit.arclength import arc_length_parameters, point_at
from charanim_usd.fit.correspondence import (
    Correspondences,
    align_loops,
    auto_correspondences,
)
from charanim_usd.io.annotations import read_annotations
from charanim_usd.io.correspondences import load_correspondences_json, save_correspondences_json
from charanim_usd.fit.landmarks import (
    LANDMARK_ORDER,
    cyclic_order_keep,
    find_landmarks,
    joint_roles,
    screen_roles,
    skeleton_landmarks,
)

# ----------------------------------------------------------------------------- shapes


def _ccw(xy):
    x, y = xy[:, 0], xy[:, 1]
    return xy if np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0 else xy[::-1]


def loop_from_mask(mask, height=None):
    """Largest outline of a boolean mask as a CCW loop in y-up pixels (x = column, y = height - row)."""
    c = max(measure.find_contours(np.pad(mask.astype(float), 1), 0.5), key=len)[:-1]
    h = mask.shape[0] if height is None else height
    return np.ascontiguousarray(_ccw(np.column_stack([c[:, 1] - 1, h - (c[:, 0] - 1)])))


NAMES = [
    "Hips",
    "Spine",
    "Neck",
    "Head",
    "LeftArm",
    "LeftForeArm",
    "LeftHand",
    "RightArm",
    "RightForeArm",
    "RightHand",
    "LeftUpLeg",
    "LeftLeg",
    "LeftFoot",
    "RightUpLeg",
    "RightLeg",
    "RightFoot",
]
PARENT = {
    "Spine": "Hips",
    "Neck": "Spine",
    "Head": "Neck",
    "LeftArm": "Spine",
    "LeftForeArm": "LeftArm",
    "LeftHand": "LeftForeArm",
    "RightArm": "Spine",
    "RightForeArm": "RightArm",
    "RightHand": "RightForeArm",
    "LeftUpLeg": "Hips",
    "LeftLeg": "LeftUpLeg",
    "LeftFoot": "LeftLeg",
    "RightUpLeg": "Hips",
    "RightLeg": "RightUpLeg",
    "RightFoot": "RightLeg",
}
PARENTS = [NAMES.index(PARENT[n]) if n in PARENT else -1 for n in NAMES]


def stick_figure(size=400, arm_drop=0.0, fat=1.0):
    """Rasterized stick figure facing the viewer (its LeftHand on screen right), T-pose.

    ``arm_drop`` lowers the arms by that many degrees from the shoulders; ``fat`` scales the limbs'
    thickness.

    Returns the mask (row 0 at the top) and the joints' (J, 2) positions in y-up pixels
    (y = size - 1 - row).
    """
    H = W = size
    yy, xx = np.mgrid[0:H, 0:W]
    Y = H - 1 - yy
    mask = np.zeros((H, W), bool)

    def capsule(p, q, r):
        p, q = np.asarray(p, float), np.asarray(q, float)
        d = q - p
        t = np.clip(((xx - p[0]) * d[0] + (Y - p[1]) * d[1]) / (d @ d), 0, 1)
        mask[np.hypot(xx - p[0] - t * d[0], Y - p[1] - t * d[1]) <= r] = True

    j = {
        "Hips": (200, 190),
        "Spine": (200, 260),
        "Neck": (200, 300),
        "Head": (200, 320),
        "LeftArm": (230, 290),
        "RightArm": (170, 290),
        "LeftUpLeg": (205, 185),
        "LeftLeg": (235, 110),
        "LeftFoot": (245, 40),
        "RightUpLeg": (195, 185),
        "RightLeg": (165, 110),
        "RightFoot": (155, 40),
    }
    a = np.radians(arm_drop)
    for s, o in (("Left", 1), ("Right", -1)):
        j[s + "ForeArm"] = (200 + o * (30 + 60 * np.cos(a)), 290 - 60 * np.sin(a))
        j[s + "Hand"] = (200 + o * (30 + 120 * np.cos(a)), 290 - 120 * np.sin(a))
    mask[(xx >= 168) & (xx <= 232) & (Y >= 185) & (Y <= 298)] = True  # torso box
    capsule((200, 290), (200, 315), 12)  # neck: x in [188, 212]
    capsule((200, 335), (200, 345), 26)  # head: top at y = 371, bottom at 309
    for s, o in (("Left", 1), ("Right", -1)):
        capsule(j[s + "Arm"], j[s + "ForeArm"], 10 * fat)  # arm: y in [280, 300]
        capsule(j[s + "ForeArm"], j[s + "Hand"], 9 * fat)
        capsule(j[s + "UpLeg"], j[s + "Leg"], 14 * fat)  # the inner edges of the thighs cross at x = 200
        capsule(j[s + "Leg"], j[s + "Foot"], 12 * fat)
        f = j[s + "Foot"]
        capsule((f[0], f[1] - 5), (f[0] + 15 * o, f[1] - 15), 10)
    return mask, np.array([j[n] for n in NAMES], dtype=np.float64)


@pytest.fixture(scope="module")
def figure():
    mask, joints = stick_figure()
    return loop_from_mask(mask, height=mask.shape[0] - 1), joints


def star(n_points, start=0):
    """An asymmetric 5-armed star, CCW, sampled non-uniformly."""
    t = np.linspace(0, 2 * np.pi, n_points, endpoint=False)
    t = t + 0.25 * np.sin(3 * t) / 3  # non-uniform sampling (monotone)
    r = 1.0 + 0.45 * np.cos(5 * t) + 0.15 * np.cos(2 * t + 0.3)
    xy = np.column_stack([r * np.cos(t), r * np.sin(t)])
    return np.roll(xy, -start, axis=0)


def perimeter(xy):
    return float(np.linalg.norm(np.roll(xy, -1, axis=0) - xy, axis=1).sum())


# ----------------------------------------------------------------------------- validation


def corr(sil, u, source="user", names=""):
    return Correspondences(np.array(sil), np.array(u, dtype=float), source, names)


def test_valid_pairs_may_start_anywhere():
    corr([2, 5, 9], [0.1, 0.4, 0.8]).validate(10)
    corr([9, 2, 5], [0.8, 0.1, 0.4]).validate(10)  # rotation of the same pairs
    corr([2, 5, 9], [0.7, 0.9, 0.2]).validate(10)  # contour wraps once
    c = corr([9, 2, 5], [0.8, 0.1, 0.4], names=np.array(["c", "a", "b"], dtype=object)).canonical()
    assert c.sil_pos.tolist() == [2, 5, 9] and c.contour_u.tolist() == [0.1, 0.4, 0.8]
    assert c.names.tolist() == ["a", "b", "c"]


@pytest.mark.parametrize(
    "sil,u,n,pattern",
    [
        (
            [2, 5, 12],
            [0.1, 0.4, 0.8],
            10,
            r"pair 2: silhouette position 12 is past the loop \(valid 0 \.\. 9\)",
        ),
        ([2, -1, 5], [0.1, 0.4, 0.8], 10, r"pair 1: silhouette position -1 is past the loop"),
        ([2, 5, 9], [0.1, 1.0, 0.8], 10, r"pair 1: contour parameter 1\.0 is outside \[0, 1\)"),
        ([2, 5, 5], [0.1, 0.4, 0.8], 10, r"pairs 1 and 2 share the silhouette position 5"),
        ([2, 5, 9], [0.4, 0.1, 0.4], 10, r"pairs 0 and 2 share the contour parameter 0\.4"),
        (
            [2, 9, 5],
            [0.1, 0.4, 0.8],
            10,
            r"silhouette positions are not cyclically increasing: pair 2 \(silhouette 5\) "
            r"follows pair 1 \(silhouette 9\)",
        ),
        (
            [2, 5, 9],
            [0.1, 0.8, 0.4],
            10,
            r"contour parameters are not cyclically increasing in silhouette order: pair 2 "
            r"\(silhouette 9, contour 0\.4\) follows pair 1 \(silhouette 5, contour 0\.8\)",
        ),
        # winds twice around C: 0.1 -> 0.6 -> 0.2 -> 0.7
        ([1, 3, 5, 7], [0.1, 0.6, 0.2, 0.7], 10, r"pair 2 \(silhouette 5, contour 0\.2\) follows pair 1"),
        ([1.5, 3], [0.1, 0.2], 10, r"pair 0: silhouette position 1\.5 is not an integer"),
    ],
)
def test_validation_errors(sil, u, n, pattern):
    with pytest.raises(CorrespondenceError, match=pattern):
        corr(sil, u).validate(n)


def test_validation_of_sources_and_lengths():
    with pytest.raises(
        CorrespondenceError, match=r"pair 1: source 'robot' is not one of user, annotation, auto"
    ):
        Correspondences(
            np.array([1, 2]), np.array([0.1, 0.2]), np.array(["user", "robot"], dtype=object), ""
        ).validate(5)
    with pytest.raises(CorrespondenceError, match=r"2 silhouette positions but 3 entries in contour_u"):
        Correspondences(np.array([1, 2]), np.array([0.1, 0.2, 0.3]), "user", "").validate(5)
    with pytest.raises(CorrespondenceError, match=r"no correspondences"):
        Correspondences(
            np.array([], dtype=int), np.array([]), np.array([], dtype=object), np.array([], dtype=object)
        ).validate(5)


# ----------------------------------------------------------------------------- JSON file


def test_json_round_trip(tmp_path):
    c = Correspondences(
        np.array([7, 1, 4]),
        np.array([0.9, 0.123456789012345, 0.5]),
        np.array(["auto", "user", "annotation"], dtype=object),
        np.array(["crotch", "", "screen_left_hand"], dtype=object),
    )
    contour = star(300)
    path = save_correspondences_json(tmp_path / "pairs.json", c)
    assert [p.name for p in tmp_path.iterdir()] == ["pairs.json"]  # no temporary left behind
    back = load_correspondences_json(path, contour, 10)
    assert back.sil_pos.tolist() == c.sil_pos.tolist()
    assert back.contour_u.tolist() == c.contour_u.tolist()  # exact: JSON keeps doubles
    assert back.source.tolist() == c.source.tolist() and back.names.tolist() == c.names.tolist()


def test_json_contour_index_and_pixels(tmp_path):
    contour = star(300) * 100 + 200
    u = arc_length_parameters(contour)
    path = tmp_path / "p.json"
    path.write_text(
        json.dumps(
            {
                "version": 1,
                "pairs": [
                    {"silhouette": 3, "contour_index": 40, "name": "a"},
                    {"silhouette": 8, "contour_px": (contour[150] + [0.3, -0.2]).tolist()},
                    {"silhouette": 12, "contour": 0.875},
                ],
            }
        )
    )
    c = load_correspondences_json(path, contour, 20)
    np.testing.assert_array_equal(c.contour_u, [u[40], u[150], 0.875])
    assert c.source.tolist() == ["user"] * 3 and c.names.tolist() == ["a", "", ""]


@pytest.mark.parametrize(
    "doc,pattern",
    [
        (
            '{"version": 1, "pairs": [{"silhouette": 1, "contour": 0.1},\n {"silhouette": 2, "contour": 0.2},]}',
            r"p\.json:2: not valid JSON",
        ),
        ('{"version": 2, "pairs": []}', r"p\.json: unsupported version 2"),
        ('{"pairs": [{"contour": 0.1}]}', r"p\.json: pair 0: 'silhouette' must be an integer"),
        (
            '{"pairs": [{"silhouette": 1, "contour": 0.1}, {"silhouette": 2}]}',
            r"p\.json: pair 1: needs exactly one of 'contour', 'contour_index', 'contour_px'",
        ),
        (
            '{"pairs": [{"silhouette": 1, "contour": 0.1, "contour_index": 3}]}',
            r"pair 0: needs exactly one .* \(has contour, contour_index\)",
        ),
        (
            '{"pairs": [{"silhouette": 1, "contour": 1.5}]}',
            r"p\.json: pair 0: 'contour' must be a number in \[0, 1\)",
        ),
        (
            '{"pairs": [{"silhouette": 1, "contour_index": 300}]}',
            r"pair 0: 'contour_index' must be an integer in \[0, 300\)",
        ),
        ('{"pairs": [{"silhouette": 1, "contour_px": [1]}]}', r"pair 0: 'contour_px' must be \[x, y\]"),
        (
            '{"pairs": [{"silhouette": 1, "contour": 0.1, "source": "magic"}]}',
            r"pair 0: 'source' must be one of",
        ),
        (
            '{"pairs": [{"silhouette": 1, "contour": 0.1}, {"silhouette": 5, "contour": 0.3}, {"silhouette": 3, "contour": 0.2}]}',
            r"p\.json: silhouette positions are not cyclically increasing: pair 2 \(silhouette 3\)",
        ),
        (
            '{"pairs": [{"silhouette": 1, "contour": 0.1}, {"silhouette": 50, "contour": 0.3}]}',
            r"p\.json: pair 1: silhouette position 50 is past the loop",
        ),
    ],
)
def test_json_errors_name_file_and_pair(tmp_path, doc, pattern):
    path = tmp_path / "p.json"
    path.write_text(doc)
    with pytest.raises(CorrespondenceError, match=pattern):
        load_correspondences_json(path, star(300), 20)


def test_json_missing_file(tmp_path):
    with pytest.raises(CorrespondenceError, match=r"none\.json: cannot read correspondence file"):
        load_correspondences_json(tmp_path / "none.json", star(300), 20)


# ----------------------------------------------------------------------------- joint roles


def test_joint_roles_of_naming_conventions():
    cg = [
        "Hips",
        "LHipJoint",
        "LeftUpLeg",
        "LeftLeg",
        "LeftFoot",
        "LeftToeBase",
        "Spine",
        "Neck",
        "Head",
        "LeftShoulder",
        "LeftArm",
        "LeftForeArm",
        "LeftHand",
        "LeftHandIndex1",
    ]
    cgp = [-1, 0, 1, 2, 3, 4, 0, 6, 7, 6, 9, 10, 11, 12]
    r = {k: cg[v] for k, v in joint_roles(cg, cgp).items()}
    assert r["left_shoulder"] == "LeftArm"  # cgspeed: LeftShoulder is the clavicle
    assert (r["left_elbow"], r["left_hand"], r["left_knee"], r["left_foot"], r["left_toe"]) == (
        "LeftForeArm",
        "LeftHand",
        "LeftLeg",
        "LeftFoot",
        "LeftToeBase",
    )
    assert (r["head"], r["neck"]) == ("Head", "Neck")
    daz = [
        "Hips",
        "LeftCollar",
        "LeftShoulder",
        "LeftElbow",
        "LeftWrist",
        "lhand",
        "rhand",
        "LeftHip",
        "lowerneck",
        "Head",
    ]
    dzp = [-1, 0, 1, 2, 3, 4, 0, 0, 0, 8]
    r = {k: daz[v] for k, v in joint_roles(daz, dzp).items()}
    assert (r["left_shoulder"], r["left_elbow"], r["left_hand"], r["right_hand"]) == (
        "LeftShoulder",
        "LeftElbow",
        "lhand",
        "rhand",
    )
    assert (r["left_upleg"], r["neck"]) == ("LeftHip", "lowerneck")
    mx = [
        "mixamorig:Hips",
        "mixamorig:Head",
        "mixamorig:HeadTop_End",
        "mixamorig:RightArm",
        "mixamorig:RightHand",
        "Beta:LeftFoot",
    ]
    r = {k: mx[v] for k, v in joint_roles(mx, [-1, 0, 1, 0, 3, 0]).items()}
    assert (r["head"], r["head_top"], r["right_shoulder"], r["right_hand"], r["left_foot"]) == (
        "mixamorig:Head",
        "mixamorig:HeadTop_End",
        "mixamorig:RightArm",
        "mixamorig:RightHand",
        "Beta:LeftFoot",
    )
    mh = ["root", "upperarm01.L", "upperarm02.L", "lowerarm01.L", "lowerarm02.L", "wrist.L", "foot.R", "head"]
    r = {k: mh[v] for k, v in joint_roles(mh, [-1, 0, 1, 2, 3, 4, 0, 0]).items()}
    assert (r["left_shoulder"], r["left_elbow"], r["left_hand"], r["right_foot"], r["head"]) == (
        "upperarm01.L",
        "lowerarm01.L",
        "wrist.L",
        "foot.R",
        "head",
    )


def test_joint_roles_of_cesiumman(realdata):
    pxr = pytest.importorskip("pxr")
    from pxr import Usd, UsdSkel

    stage = Usd.Stage.Open(str(realdata / "rigs" / "CesiumMan.usdz"))
    skel = next(UsdSkel.Skeleton(p) for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))
    joints = [str(j) for j in skel.GetJointsAttr().Get()]
    names = [j.split("/")[-1] for j in joints]
    parents = list(UsdSkel.Topology(joints).GetParentIndices())
    from pxr import UsdGeom

    world = np.array(UsdGeom.Xformable(skel.GetPrim()).ComputeLocalToWorldTransform(0))  # Y-up stage
    bind = (np.array([np.array(m) for m in skel.GetBindTransformsAttr().Get()]) @ world)[:, 3, :3]
    roles = joint_roles(names, parents)
    need = {"head", "neck"} | {
        f"{s}_{r}"
        for s in ("left", "right")
        for r in ("shoulder", "elbow", "hand", "upleg", "knee", "foot", "toe")
    }
    assert need <= set(roles)
    assert pxr is not None
    for s in ("left", "right"):
        sh, el, ha = (bind[roles[f"{s}_{r}"]] for r in ("shoulder", "elbow", "hand"))
        # along the chain, each joint is farther from the spine (x = 0) than its parent
        assert abs(sh[0]) < abs(el[0]) < abs(ha[0])
        up, kn, ft = (bind[roles[f"{s}_{r}"]] for r in ("upleg", "knee", "foot"))
        assert up[1] > kn[1] > ft[1]  # y up: hip above knee above ankle
    assert np.sign(bind[roles["left_hand"], 0]) == -np.sign(bind[roles["right_hand"], 0])
    assert bind[roles["head"], 1] > bind[roles["neck"], 1]


def test_screen_sides_follow_positions_not_names():
    facing = {
        "left_hand": (5.0, 0.0),
        "right_hand": (-5.0, 0.0),
        "left_foot": (1.0, -5.0),
        "right_foot": (-1.0, -5.0),
    }
    scr = screen_roles(facing)
    np.testing.assert_array_equal(scr["screen_right_hand"], [5.0, 0.0])
    np.testing.assert_array_equal(scr["screen_left_foot"], [-1.0, -5.0])
    away = {k: (-x, y) for k, (x, y) in facing.items()}  # seen from the back: names swap screen sides
    scr = screen_roles(away)
    np.testing.assert_array_equal(scr["screen_left_hand"], [-5.0, 0.0])
    np.testing.assert_array_equal(scr["screen_right_foot"], [1.0, -5.0])


def test_screen_sides_of_legs_from_one_hip_joint():
    """Both thighs hanging from one hip joint (the bundled template's): the knees and feet decide."""
    roles = {
        "left_upleg": (0.0, 90.0),
        "right_upleg": (0.0, 90.0),
        "left_knee": (11.0, 50.0),
        "right_knee": (-11.0, 50.0),
        "left_foot": (12.0, 9.0),
        "right_foot": (-12.0, 9.0),
    }
    scr = screen_roles(roles)
    np.testing.assert_array_equal(scr["screen_right_knee"], [11.0, 50.0])
    np.testing.assert_array_equal(scr["screen_left_foot"], [-12.0, 9.0])


def test_limb_joint_landmarks_on_a_hand_made_arm():
    """A horizontal arm (a 10 x 1 bar out of a square body, counter-clockwise): the elbow at x = 5 gets
    the bar's top point above it between the shoulder and the hand tip, and its bottom point between
    the hand tip and the armpit; a joint out of reach gets none."""
    from charanim_usd.fit.landmarks import FULL_ORDER, LIMB_JOINT_LANDMARKS, limb_joint_landmarks

    top = [(x, 1.0) for x in np.arange(0.0, -10.5, -0.5)]  # from the shoulder (0, 1) out to the tip
    bottom = [(x, 0.0) for x in np.arange(-10.0, 0.5, 0.5)]  # back to the armpit (0, 0)
    loop = np.array(top + bottom + [(0.0, -3.0), (3.0, -3.0), (3.0, 4.0), (0.0, 4.0)])
    ends = {
        "screen_left_shoulder": 0,
        "screen_left_hand": len(top) - 1,
        "screen_left_armpit": len(top) + len(bottom) - 1,
    }
    found = {
        lm.name: loop[lm.index] for lm in limb_joint_landmarks(loop, {"screen_left_elbow": (-5.0, 0.5)}, ends)
    }
    assert set(found) == {"screen_left_elbow_upper", "screen_left_elbow_lower"}
    np.testing.assert_allclose(found["screen_left_elbow_upper"], [-5.0, 1.0])
    np.testing.assert_allclose(found["screen_left_elbow_lower"], [-5.0, 0.0])
    assert limb_joint_landmarks(loop, {"screen_left_elbow": (-5.0, 30.0)}, ends) == []
    # every limb-joint landmark sits in the full order between the two ends of its arc
    for name, (_, a, b) in LIMB_JOINT_LANDMARKS.items():
        assert FULL_ORDER.index(a) < FULL_ORDER.index(name) < FULL_ORDER.index(b), name


def test_cyclic_order_keep():
    v = np.array([0.1, 0.3, 0.2, 0.5, 0.05])  # offsets from 0.1: 0, .2, .1, .4, .95
    keep = cyclic_order_keep(v, 1.0)
    assert keep[0] and keep.sum() == 4
    off = np.mod(v[keep] - v[0], 1.0)
    assert np.all(np.diff(off) > 0)
    assert cyclic_order_keep(np.array([3.0, 5.0, 9.0, 1.0]), 10.0).all()  # one wrap is fine
    assert cyclic_order_keep(np.array([3.0, 3.0, 4.0]), 10.0).tolist() == [True, False, True]


# ----------------------------------------------------------------------------- landmarks


def test_stick_figure_landmarks(figure):
    loop, joints = figure
    lms = skeleton_landmarks(loop, joints, NAMES, PARENTS)
    assert [lm.name for lm in lms] == list(LANDMARK_ORDER)
    idx = np.array([lm.index for lm in lms])
    assert np.count_nonzero(np.diff(np.concatenate([idx, idx[:1]])) < 0) == 1  # one wrap: cyclic order
    p = {lm.name: loop[lm.index] for lm in lms}
    x, y = loop[:, 0], loop[:, 1]
    assert p["head_top"][1] == y.max() and abs(p["head_top"][0] - 200) <= 3
    assert p["screen_left_hand"][0] == x.min() and p["screen_right_hand"][0] == x.max()
    assert abs(p["screen_left_hand"][1] - 290) <= 4 and abs(p["screen_right_hand"][1] - 290) <= 4
    for s, o in (("screen_left", -1), ("screen_right", 1)):
        foot = p[f"{s}_foot"]
        assert foot[1] <= y.min() + 2 and o * (foot[0] - 200) > 40  # bottom outer corner of the foot
        arm = p[
            f"{s}_armpit"
        ]  # corner between the arm's lower edge (y = 280) and the torso side (x = 168 / 232)
        assert abs(arm[0] - (200 + o * 32)) <= 6 and 268 <= arm[1] <= 282
        sh = p[f"{s}_shoulder"]  # on the vertical through the shoulder joint (x = 170 / 230), on top
        assert abs(sh[0] - (200 + o * 30)) <= 2 and sh[1] >= 298
        neck = p[f"{s}_neck"]  # the neck's side (x = 188 / 212) between shoulders and head
        assert abs(neck[0] - (200 + o * 12)) <= 1 and 298 <= neck[1] <= 310
    cr = p["crotch"]
    assert abs(cr[0] - 200) <= 2 and 150 <= cr[1] < 185
    # the crotch is the highest point of the inner arc between the feet
    arc = np.arange(lms[5].index, lms[7].index + (len(loop) if lms[7].index < lms[5].index else 0)) % len(
        loop
    )
    assert cr[1] == y[arc].max()


def test_geometry_fallback_agrees_on_extremal_landmarks(figure):
    loop, joints = figure
    with_joints = {lm.name: loop[lm.index] for lm in skeleton_landmarks(loop, joints, NAMES, PARENTS)}
    geo = {lm.name: loop[lm.index] for lm in find_landmarks(loop)}
    assert set(geo) == set(LANDMARK_ORDER)
    for name in (
        "head_top",
        "screen_left_hand",
        "screen_right_hand",
        "screen_left_foot",
        "screen_right_foot",
        "crotch",
        "screen_left_armpit",
        "screen_right_armpit",
        "screen_left_neck",
        "screen_right_neck",
    ):
        assert np.linalg.norm(geo[name] - with_joints[name]) <= 4, name
    for name in ("screen_left_shoulder", "screen_right_shoulder"):  # above the armpit instead of the joint
        assert np.linalg.norm(geo[name] - with_joints[name]) <= 8, name


def test_mirrored_figure_swaps_screen_sides(figure):
    loop, joints = figure
    mloop = _ccw(loop * [-1, 1])
    mj = joints * [-1, 1]
    a = {lm.name: loop[lm.index] for lm in skeleton_landmarks(loop, joints, NAMES, PARENTS)}
    b = {lm.name: mloop[lm.index] for lm in skeleton_landmarks(mloop, mj, NAMES, PARENTS)}
    for name in LANDMARK_ORDER:
        other = name.replace("left", "@").replace("right", "left").replace("@", "right")
        np.testing.assert_allclose(b[other] * [-1, 1], a[name], atol=3.0, err_msg=name)


def test_landmarks_refuse_clockwise_loops(figure):
    loop, _ = figure
    with pytest.raises(CorrespondenceError, match=r"clockwise"):
        find_landmarks(loop[::-1])
    with pytest.raises(CorrespondenceError, match=r"n >= 24"):
        find_landmarks(loop[:10])


# ----------------------------------------------------------------------------- alignment and auto pairs


@pytest.mark.parametrize("start_s,start_c", [(0, 0), (0, 613), (151, 0), (77, 1003)])
def test_star_alignment_independent_of_start(start_s, start_c):
    S = star(180, start_s)
    C = star(1200, start_c) * 2.5 + [10.0, -4.0]
    al = align_loops(S, C)
    u_s = arc_length_parameters(S)
    mapped = (point_at(C, al.map(u_s)) - [10.0, -4.0]) / 2.5
    err = np.linalg.norm(mapped - S, axis=1) / perimeter(S)
    assert err.max() < 0.01
    assert np.all(np.diff(al.contour_of_sil) >= 0)
    assert al.contour_of_sil[-1] == pytest.approx(al.contour_of_sil[0] + 1.0)


@pytest.mark.parametrize("start_s,start_c", [(0, 0), (150, 0), (0, 900), (301, 1777)])
def test_auto_pairs_land_on_the_same_shape_points(figure, start_s, start_c):
    loop, joints = figure
    S = np.roll(loop[::4], -start_s, axis=0)
    C = np.roll(loop, -start_c, axis=0) * 1.7 + [30.0, -12.0]
    c = auto_correspondences(S, C, joints_xy=joints, joint_names=NAMES, parents=PARENTS)
    assert len(c) == 12 and set(c.names) == set(LANDMARK_ORDER)
    assert set(c.source) == {"auto"}
    assert c.sil_pos[0] == c.sil_pos.min()
    c.validate(len(S))
    back = (point_at(C, c.contour_u) - [30.0, -12.0]) / 1.7
    err = np.linalg.norm(back - S[c.sil_pos], axis=1) / perimeter(S)
    assert err.max() < 0.005, dict(zip(c.names, err.round(4)))


def test_auto_pairs_without_joints(figure):
    loop, _ = figure
    S = loop[::3]
    C = np.roll(loop, 500, axis=0) * [0.8, 1.1]  # bbox-aligned but not similar: anisotropic
    c = auto_correspondences(S, C)
    assert len(c) >= 10
    back = point_at(C, c.contour_u) / [0.8, 1.1]
    err = np.linalg.norm(back - S[c.sil_pos], axis=1) / perimeter(S)
    assert err.max() < 0.01, dict(zip(c.names, err.round(4)))


def _char_loop(realdata, char):
    mask = io.imread(realdata / "images" / char / "mask.png") > 127
    return loop_from_mask(mask), mask.shape[0]


def test_real_drawing_matched_with_its_resampled_copy(realdata):
    loop, _ = _char_loop(realdata, "char1")
    S = np.roll(loop[::7], -40, axis=0)  # a coarse "silhouette"
    C = np.roll(loop, -1234, axis=0) * 0.01 - [1.0, 2.0]
    c = auto_correspondences(S, C)
    assert len(c) >= 10
    back = (point_at(C, c.contour_u) + [1.0, 2.0]) / 0.01
    err = np.linalg.norm(back - S[c.sil_pos], axis=1) / perimeter(S)
    assert np.median(err) < 0.005 and err.max() < 0.02, dict(zip(c.names, err.round(4)))


def test_real_drawing_with_annotations(realdata):
    loop, h = _char_loop(realdata, "char1")
    ann = read_annotations(realdata / "images" / "char1" / "char_cfg.yaml")
    roles = annotation_roles(ann, pixels_to_y_up(h))
    S = loop[::5]
    c = auto_correspondences(S, loop, contour_joints=roles)
    assert set(c.source) <= {"annotation", "auto"} and len(c) >= 10
    # 'annotation' exactly where the annotations moved the landmark from where the outline alone puts it
    plain = {lm.name: lm.index for lm in find_landmarks(loop)}
    guided = {lm.name: lm.index for lm in find_landmarks(loop, screen_roles(roles))}
    for name, src in zip(c.names, c.source):
        assert (src == "annotation") == (name in guided and guided[name] != plain.get(name)), name
    assert "annotation" in set(c.source)
    c.validate(len(S))
    got = dict(zip(c.names, point_at(loop, c.contour_u)))
    joints = screen_roles(roles)
    # annotated joints guide the contour landmarks: hand tips beyond the annotated hands, feet below the feet
    for s, o in (("screen_left", -1), ("screen_right", 1)):
        assert o * (got[f"{s}_hand"][0] - joints[f"{s}_hand"][0]) > 0
        assert got[f"{s}_foot"][1] < joints[f"{s}_foot"][1]
    assert got["head_top"][1] > joints["head"][1]
    assert joints["screen_left_upleg"][0] < got["crotch"][0] < joints["screen_right_upleg"][0]
    # the geometric landmarks of the coarse loop are on the same features (within 3 % of the perimeter)
    geo = {lm.name: S[lm.index] for lm in find_landmarks(S)}
    for name in (
        "head_top",
        "screen_left_hand",
        "screen_right_hand",
        "screen_left_foot",
        "screen_right_foot",
        "crotch",
    ):
        assert np.linalg.norm(got[name] - geo[name]) / perimeter(loop) < 0.03, name


@pytest.mark.parametrize("arm_drop,fat", [(25.0, 1.0), (0.0, 1.4), (35.0, 1.3)])
def test_auto_pairs_across_different_shapes(figure, arm_drop, fat):
    """A T-pose template silhouette against a drawing with lowered and/or thicker limbs: each pair
    lands near the drawing's own landmark of that name (found there with the drawing's joints)."""
    loop, joints = figure
    mask, cj = stick_figure(arm_drop=arm_drop, fat=fat)
    C = np.roll(loop_from_mask(mask, height=mask.shape[0] - 1), -333, axis=0)
    S = loop[::4]
    c = auto_correspondences(S, C, joints_xy=joints, joint_names=NAMES, parents=PARENTS)
    assert len(c) >= 10
    truth = {lm.name: C[lm.index] for lm in skeleton_landmarks(C, cj, NAMES, PARENTS)}
    got = dict(zip(c.names, point_at(C, c.contour_u)))
    err = {k: float(np.linalg.norm(got[k] - truth[k]) / perimeter(C)) for k in got}
    assert max(err.values()) < 0.01, err


def test_a_hand_raised_above_the_head_is_not_the_head_top():
    # a stick figure waving with its forearm beside the head and its hand above the head's top
    from charanim_usd.tools.pose_set import PoseCase, draw_pose_case
    from charanim_usd.usd.template import read_template

    tpl = read_template(Path(__file__).resolve().parents[1] / "sample_stages" / "template_humanoid.usda")
    case = PoseCase("wave", arms=(70, -20), elbows=(30, 0), legs=(25, 25), stroke=3)
    rgba, truth = draw_pose_case(tpl, case)
    mask = rgba[..., 3] > 0.5
    h = mask.shape[0]
    loop = loop_from_mask(mask)
    joints = screen_roles({r: np.array([p[0], h - p[1]]) for r, p in truth.items() if r != "head_centre"})
    hands = [truth[f"{s}_hand"] for s in ("left", "right")]
    assert min(p[1] for p in hands) < truth["head_centre"][1] - 0.075 * 440  # above the head's top
    found = {lm.name: loop[lm.index] for lm in find_landmarks(loop, joints)}
    centre = np.array([truth["head_centre"][0], h - truth["head_centre"][1]])
    # on the head disc's top (radius 33 px), and every landmark kept in order
    assert np.linalg.norm(found["head_top"] - centre) < 0.075 * 440 + 3
    assert found["head_top"][1] > centre[1]
    assert {"screen_left_hand", "screen_right_hand", "head_top"} <= set(found)
