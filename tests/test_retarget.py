"""Retargeting (numpy): joint-name profiles, joint maps, rest-pose alignment, root motion, resampling."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from charanim_usd.anim.bvh import read_bvh, to_stage_space
from charanim_usd.anim.lbs import local_to_skel, make_transforms
from charanim_usd.anim.profiles import PROFILES, detect_profile, name_candidates
from charanim_usd.anim.jointmap import build_joint_map, read_map_file
from charanim_usd.anim.retarget import Retargeter, detect_up_axis, facing_rotation, resample
from charanim_usd.core.rotations import slerp
from charanim_usd.errors import RetargetError


def _bind(positions, rotations=None):
    """Skeleton-space bind transforms (J, 4, 4) from positions and optional row-vector rotations."""
    b = np.tile(np.eye(4), (len(positions), 1, 1))
    b[:, 3, :3] = positions
    if rotations is not None:
        b[:, :3, :3] = rotations
    return b


def _rot_z(deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # column-vector


def _target_positions(result, parents):
    local = make_transforms(
        result.translations, result.rotations, np.broadcast_to(result.scales, result.translations.shape)
    )
    return local_to_skel(local, parents)[..., 3, :3]


# ------------------------------------------------------------------------------ a hand-made arm
def test_elbow_bent_90_degrees_transfers_to_a_differently_posed_target():
    # source: shoulder -> elbow -> wrist along +X (T-pose); frame 1 bends the elbow 90 deg about +Z
    sp = np.array([-1, 0, 1])
    s_bind = _bind(np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]))
    local = np.tile(np.eye(4), (2, 3, 1, 1))
    local[:, 1, 3, :3] = [1, 0, 0]
    local[:, 2, 3, :3] = [1, 0, 0]
    local[1, 1, :3, :3] = _rot_z(90).T  # row-vector rotation
    world = local.copy()
    for j in (1, 2):
        world[:, j] = local[:, j] @ world[:, sp[j]]
    # target: an A-pose arm (pointing down at 45 deg), longer bones, joints with rotated bind frames
    tp = np.array([-1, 0, 1])
    d = np.array([1.0, -1.0, 0.0]) / math.sqrt(2)
    t_pos = np.array([[0.0, 0, 0], 3 * d, 5 * d]) + [0.0, 10.0, 0.0]
    t_rot = np.array([_rot_z(-45).T, _rot_z(30).T, _rot_z(-45).T])
    t_bind = _bind(t_pos, t_rot)
    solver = Retargeter(sp, s_bind, tp, t_bind, {0: 0, 1: 1, 2: 2})
    res = solver.solve(world)
    pos = _target_positions(res, tp)
    upper = pos[:, 1] - pos[:, 0]
    fore = pos[:, 2] - pos[:, 1]
    unit = lambda v: v / np.linalg.norm(v, axis=-1, keepdims=True)
    np.testing.assert_allclose(unit(upper), [[1, 0, 0], [1, 0, 0]], atol=1e-9)
    np.testing.assert_allclose(unit(fore), [[1, 0, 0], [0, 1, 0]], atol=1e-9)
    bend = np.degrees(np.arccos(np.sum(unit(upper) * unit(fore), axis=-1)))
    np.testing.assert_allclose(bend, [0.0, 90.0], atol=1e-7)
    # bone lengths are the target's own
    np.testing.assert_allclose(np.linalg.norm(upper, axis=-1), 3.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(fore, axis=-1), 2.0, atol=1e-9)
    # the primary bones are reported
    assert {(b.joint, b.child) for b in res.bones if b.primary} == {(0, 1), (1, 2)}


def test_side_branches_follow_the_source_by_turning_the_child_translation():
    # chest (0) with a neck (1, main branch) and two shoulders (2, 3); the target's shoulders sit at
    # other angles from the chest than the source's, so no rotation of the chest aligns all three
    sp = np.array([-1, 0, 0, 0])
    s_pos = np.array([[0.0, 0, 0], [0, 1, 0], [1, 0.5, 0], [-1, 0.5, 0]])
    rng = np.random.default_rng(5)
    rots = Rotation.from_rotvec(rng.normal(scale=0.6, size=(6, 3)))
    rots = Rotation.concatenate([Rotation.identity(), rots])
    world = np.tile(np.eye(4), (len(rots), 4, 1, 1))
    world[:, :, :3, :3] = np.swapaxes(rots.as_matrix(), -1, -2)[:, None]  # row-vector, rigid upper body
    world[:, :, 3, :3] = np.einsum("fij,kj->fki", rots.as_matrix(), s_pos)
    tp = np.array([-1, 0, 0, 0])
    t_pos = np.array([[0.0, 0, 0], [0, 2, 0], [1.5, 0, 0], [-0.6, 0.9, 0.3]]) + [0.0, 5.0, 0.0]
    t_bind = _bind(t_pos, np.array([np.eye(3), _rot_z(20).T, _rot_z(-30).T, np.eye(3)]))
    res = Retargeter(sp, _bind(s_pos), tp, t_bind, {0: 0, 1: 1, 2: 2, 3: 3}).solve(world)
    pos = _target_positions(res, tp)
    unit = lambda v: v / np.linalg.norm(v, axis=-1, keepdims=True)
    src = world[:, :, 3, :3]
    for c in (1, 2, 3):
        np.testing.assert_allclose(unit(pos[:, c] - pos[:, 0]), unit(src[:, c] - src[:, 0]), atol=1e-9)
    # no stretching: every local translation keeps its rest length
    rest_len = np.linalg.norm(t_pos[1:] - t_pos[0], axis=-1)
    np.testing.assert_allclose(
        np.linalg.norm(res.translations[:, 1:], axis=-1), np.broadcast_to(rest_len, (7, 3)), rtol=1e-12
    )
    # the main branch's translation is the rest one; the side ones are turned by a constant (the
    # source is rigid, so the shoulders hold still on the chest)
    np.testing.assert_allclose(
        res.translations[:, 1], np.broadcast_to(t_pos[1] - t_pos[0], (7, 3)), atol=1e-12
    )
    for c in (2, 3):
        np.testing.assert_allclose(
            res.translations[:, c], np.broadcast_to(res.translations[0, c], (7, 3)), atol=1e-9
        )
    assert not np.allclose(res.translations[0, 3], t_pos[3] - t_pos[0], atol=1e-3)
    # the chest turns exactly as the source chest (relative to the rest alignment of frame 0)
    q = res.rotations[:, 0]
    chest = Rotation.from_quat(q, scalar_first=True)
    np.testing.assert_allclose((chest * chest[0].inv()).as_matrix(), rots.as_matrix(), atol=1e-9)
    assert [(b.joint, b.child, b.main) for b in res.bones] == [(0, 1, True), (0, 2, False), (0, 3, False)]


def test_side_branch_through_an_unmapped_joint():
    # as above, but the target's left shoulder (3) hangs under an unmapped joint (2) with its own
    # offset and a turned bind frame: the segment chest -> shoulder is a + B t, solved for |t| = |t0|
    sp = np.array([-1, 0, 0, 0])
    s_pos = np.array([[0.0, 0, 0], [0, 1, 0], [1, 0.5, 0], [-1, 0.5, 0]])
    rots = Rotation.concatenate(
        [Rotation.identity(), Rotation.from_rotvec(np.random.default_rng(1).normal(scale=0.6, size=(5, 3)))]
    )
    world = np.tile(np.eye(4), (len(rots), 4, 1, 1))
    world[:, :, :3, :3] = np.swapaxes(rots.as_matrix(), -1, -2)[:, None]
    world[:, :, 3, :3] = np.einsum("fij,kj->fki", rots.as_matrix(), s_pos)
    tp = np.array([-1, 0, 0, 2, 0])
    t_pos = np.array([[0.0, 0, 0], [0, 2, 0], [0.3, 0.2, 0.1], [1.5, 0, 0], [-0.6, 0.9, 0.3]])
    turned = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix().T
    t_bind = _bind(t_pos, np.array([np.eye(3), np.eye(3), turned, np.eye(3), np.eye(3)]))
    res = Retargeter(sp, _bind(s_pos), tp, t_bind, {0: 0, 1: 1, 3: 2, 4: 3}).solve(world)
    pos = _target_positions(res, tp)
    unit = lambda v: v / np.linalg.norm(v, axis=-1, keepdims=True)
    src = world[:, :, 3, :3]
    for c, s in ((1, 1), (3, 2), (4, 3)):
        np.testing.assert_allclose(unit(pos[:, c] - pos[:, 0]), unit(src[:, s] - src[:, 0]), atol=1e-9)
    np.testing.assert_allclose(
        np.linalg.norm(res.translations[:, 3], axis=-1), np.linalg.norm(t_pos[3] - t_pos[2]), rtol=1e-12
    )
    # the unmapped joint keeps its rest local transform
    np.testing.assert_allclose(res.translations[:, 2], np.broadcast_to(t_pos[2], (len(rots), 3)), atol=1e-12)


def test_unmapped_joint_keeps_its_rest_local_rotation():
    sp = np.array([-1, 0, 1])
    s_bind = _bind(np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]))
    local = np.tile(np.eye(4), (1, 3, 1, 1))
    local[:, 1:, 3, :3] = [1, 0, 0]
    local[0, 1, :3, :3] = _rot_z(60).T
    world = local.copy()
    for j in (1, 2):
        world[:, j] = local[:, j] @ world[:, sp[j]]
    t_bind = _bind(
        np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]), np.array([np.eye(3), _rot_z(20).T, np.eye(3)])
    )
    res = Retargeter(sp, s_bind, np.array([-1, 0, 1]), t_bind, {0: 0, 1: 1}).solve(world)
    # joint 2 is unmapped: its local rotation is the rest one, bind_2 @ inv(bind_1) = Rz(-20)
    rest_local = t_bind[2] @ np.linalg.inv(t_bind[1])
    got = make_transforms(res.translations[0, 2], res.rotations[0, 2])
    np.testing.assert_allclose(got, rest_local, atol=1e-9)


# ------------------------------------------------------------------------------ profiles
EXPECTED_PROFILES = {
    "cmu_walk.bvh": "cmu",
    "cmu_jumping_jacks.bvh": "cmu_daz",
    "mixamo_prefixed_freebvh.bvh": "mixamo",
    "samba_mixed_orders.bvh": "mixamo",
    "mocapbank_crlf.bvh": "biovision",
    "bvhio_example.bvh": "biovision",
    "makehuman_tpose_zup.bvh": "makehuman",
    "usdbvhanim_minimal.bvh": None,
}


@pytest.mark.parametrize("name", sorted(EXPECTED_PROFILES))
def test_profile_detection_on_real_bvh(realdata, name):
    motion = read_bvh(realdata / "bvh" / name)
    profile, roles = detect_profile(motion.joint_names)
    assert (profile.name if profile else None) == EXPECTED_PROFILES[name]
    if profile is None:
        return
    got = set(roles.values())
    # every humanoid file names the limbs of both sides and the head
    for role in (
        "hips",
        "head",
        "l_upperarm",
        "r_upperarm",
        "l_forearm",
        "r_forearm",
        "l_thigh",
        "r_thigh",
        "l_shin",
        "r_shin",
        "l_foot",
        "r_foot",
    ):
        assert role in got, (name, role)
    # left joints are on the character's left: in the rest pose, l_* and r_* are mirror images in x
    rest = motion.rest_world_transforms()[:, 3, :3]
    idx = {r: i for i, r in roles.items()}
    up = detect_up_axis(rest, roles)
    assert up == ("Z" if name.startswith("makehuman") else "Y")
    stage = to_stage_space(motion, 1.0, up).bind[:, 3, :3]
    left = stage @ facing_rotation(stage, roles)
    for part in ("upperarm", "thigh", "hand", "foot"):
        assert left[idx["l_" + part], 0] > left[idx["r_" + part], 0]


def test_cesiumman_roles_follow_joint_positions(realdata):
    from charanim_usd.usd.template import read_template

    t = read_template(realdata / "rigs" / "CesiumMan.usdz")
    profile, roles = detect_profile(t.joint_names)
    assert profile.name == "cesiumman" and len(roles) == len(t.joint_names)
    y = t.bind_transforms[:, 3, :3] @ t.front[:3, :3] + t.front[3, :3]
    idx = {r: i for i, r in roles.items()}
    for side in "lr":
        chain = [f"{side}_upperarm", f"{side}_forearm", f"{side}_hand"]
        xs = [abs(y[idx[c], 0]) for c in chain]
        assert xs == sorted(xs)  # shoulder, elbow, wrist further and further out
        legs = [f"{side}_thigh", f"{side}_shin", f"{side}_foot"]
        hs = [y[idx[c], 1] for c in legs]
        assert hs == sorted(hs, reverse=True)
    assert y[idx["l_thigh"], 0] > 0 > y[idx["r_thigh"], 0]  # front view: the character's left is +x
    assert y[idx["head"], 1] > y[idx["neck"], 1] > y[idx["chest"], 1] > y[idx["spine"], 1] > y[idx["hips"], 1]


def test_name_candidates_strip_namespaces_and_prefixes():
    assert name_candidates("mixamorig:Hips") == ["mixamorig:Hips", "Hips"]
    assert "Hips" in name_candidates("mixamorig_Hips")
    assert "torso_joint_1" in name_candidates("Skeleton_torso_joint_1")
    for p in PROFILES:
        assert len(p.roles) >= 12


# ------------------------------------------------------------------------------ joint maps
def test_joint_map_through_roles_and_user_overrides(tmp_path):
    src = ["Hips", "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head", "LeftUpLeg", "RightUpLeg"]
    tgt = [
        "mixamorig_Hips",
        "mixamorig_Spine",
        "mixamorig_Spine2",
        "mixamorig_Head",
        "mixamorig_LeftUpLeg",
        "Tail",
    ]
    jm = build_joint_map(src, tgt)
    assert jm.source_profile == "cmu" and jm.target_profile == "mixamo"
    by_name = {tgt[t]: src[s] for t, s in jm.pairs.items()}
    assert by_name == {
        "mixamorig_Hips": "Hips",
        "mixamorig_Spine": "LowerBack",
        "mixamorig_Spine2": "Spine1",
        "mixamorig_Head": "Head",
        "mixamorig_LeftUpLeg": "LeftUpLeg",
    }
    assert jm.unmapped_target == ["Tail"]
    # a user map (JSON) overrides, extends and unmaps
    f = tmp_path / "map.json"
    f.write_text(json.dumps({"map": {"Tail": "Neck1", "mixamorig_Spine": "Spine", "mixamorig_Head": None}}))
    jm2 = build_joint_map(src, tgt, user_map=read_map_file(f), map_path=str(f))
    by_name = {tgt[t]: src[s] for t, s in jm2.pairs.items()}
    assert by_name["Tail"] == "Neck1" and by_name["mixamorig_Spine"] == "Spine"
    assert "mixamorig_Head" not in by_name and jm2.unmapped_target == ["mixamorig_Head"]
    assert jm2.origin[tgt.index("Tail")] == "user"
    # the JSON description's "map" is itself a valid map file, giving the same map
    g = tmp_path / "again.yaml"
    import yaml

    g.write_text(yaml.safe_dump({"map": jm2.as_dict()["map"]}))
    assert build_joint_map(src, tgt, user_map=read_map_file(g)).pairs == jm2.pairs


def test_joint_map_errors(tmp_path):
    src, tgt = ["Hips", "Spine"], ["Hips", "Spine"]
    with pytest.raises(RetargetError, match="'Nope' is not in the target"):
        build_joint_map(src, tgt, user_map={"Nope": "Hips"}, map_path="m.json")
    with pytest.raises(RetargetError, match="source joint 'Nope'"):
        build_joint_map(src, tgt, user_map={"Hips": "Nope"})
    with pytest.raises(RetargetError, match="walk.bvh: no common joints"):
        build_joint_map(["Root", "Foo"], ["A", "B"], source_path="walk.bvh")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(RetargetError, match="bad.json"):
        read_map_file(bad)
    wrong = tmp_path / "wrong.yaml"
    wrong.write_text("- a\n- b\n")
    with pytest.raises(RetargetError, match="must hold"):
        read_map_file(wrong)
    with pytest.raises(RetargetError, match="cannot read"):
        read_map_file(tmp_path / "missing.json")


# ------------------------------------------------------------------------------ whole motions (arrays)
def test_same_skeleton_twice_as_big_doubles_root_travel_and_keeps_the_pose(realdata):
    motion = read_bvh(realdata / "bvh" / "cmu_walk.bvh")
    sk = to_stage_space(motion)
    world = sk.world_transforms()[::8]
    pairs = {j: j for j in range(motion.num_joints)}
    bind2 = sk.bind.copy()
    bind2[:, 3, :3] *= 2.0
    solver = Retargeter(motion.parents, sk.bind, motion.parents, bind2, pairs)
    assert solver.hip_ratio == pytest.approx(2.0, rel=1e-9)
    res = solver.solve(world)
    pos = _target_positions(res, motion.parents)
    src = world[..., 3, :3]
    # same pose, twice the size: the positions relative to the root are exactly doubled
    np.testing.assert_allclose(pos - pos[:, :1], 2 * (src - src[:, :1]), atol=1e-6 * np.ptp(src))
    travel_t = pos[:, 0, [0, 2]] - pos[0, 0, [0, 2]]
    travel_s = src[:, 0, [0, 2]] - src[0, 0, [0, 2]]
    np.testing.assert_allclose(travel_t, 2 * travel_s, atol=1e-6 * np.ptp(src))
    # in place: no horizontal travel at all
    still = _target_positions(solver.solve(world, in_place=True), motion.parents)
    np.testing.assert_allclose(
        still[:, 0, [0, 2]], np.broadcast_to(bind2[0, 3, [0, 2]], (len(world), 2)), atol=1e-9
    )


# ------------------------------------------------------------------------------ resampling
def test_slerp_and_resample():
    q0 = np.array([1.0, 0, 0, 0])
    q1 = np.array([math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)])  # 90 deg about z
    half = slerp(q0, q1, 0.5)
    np.testing.assert_allclose(half, [math.cos(math.pi / 8), 0, 0, math.sin(math.pi / 8)], atol=1e-12)
    np.testing.assert_allclose(slerp(q0, -q1, 0.5), half, atol=1e-12)  # shortest arc whatever the sign
    F, J = 9, 2
    angles = np.linspace(0, 80, F)
    q = np.zeros((F, J, 4))
    q[..., 0] = np.cos(np.radians(angles) / 2)[:, None]
    q[..., 3] = np.sin(np.radians(angles) / 2)[:, None]
    t = np.zeros((F, J, 3))
    t[..., 0] = np.arange(F)[:, None]
    t2, q2 = resample(t, q, 120.0, 30.0)  # every 4th frame
    np.testing.assert_allclose(t2, t[::4], atol=1e-12)
    np.testing.assert_allclose(q2, q[::4], atol=1e-12)
    t3, q3 = resample(t, q, 10.0, 20.0)  # midpoints in between
    assert len(t3) == 2 * F - 1
    np.testing.assert_allclose(
        t3[1::2, :, 0], np.repeat(np.arange(F - 1)[:, None] + 0.5, J, axis=1), atol=1e-12
    )
    ang = 2 * np.degrees(np.arctan2(q3[1::2, 0, 3], q3[1::2, 0, 0]))
    np.testing.assert_allclose(ang, (angles[:-1] + angles[1:]) / 2, atol=1e-9)
    with pytest.raises(RetargetError):
        resample(t, q, 30.0, 0.0)
