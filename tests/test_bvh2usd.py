"""Tests of charanim_usd.usd.skel_writer and ``charanim bvh2usd``: UsdSkel is the judge of the FK."""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel

from charanim_usd.anim.bvh import parse_bvh, read_bvh, to_stage_space, up_axis_rotation
from charanim_usd.core.rotations import quat_to_matrix
from charanim_usd.usd.skel_writer import (
    JOINT_NAMES_ATTR,
    bind_animation,
    make_joint_paths,
    write_animation,
    write_skeleton,
)
from charanim_usd.usd.stage import save_layer
from charanim_usd.cli import main
from charanim_usd.anim.bvh import frames_per_second
from charanim_usd.layers.motion import (
    ANIMATION_PATH,
    SKEL_ROOT_PATH,
    SKELETON_PATH,
    convert_bvh,
)


def _usdskel_world(path):
    """Joint world transforms (F, J, 4, 4) at every authored frame, computed by UsdSkel."""
    stage = Usd.Stage.Open(str(path))
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetPrimAtPath(SKEL_ROOT_PATH))
    cache.Populate(root, Usd.TraverseInstanceProxies())
    query = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath(SKELETON_PATH)))
    assert query.GetAnimQuery().GetPrim().GetPath() == Sdf.Path(ANIMATION_PATH)
    xf = UsdGeom.XformCache()
    out = []
    start, end = int(stage.GetStartTimeCode()), int(stage.GetEndTimeCode())
    for t in range(start, end + 1):
        xf.SetTime(t)
        out.append(np.array(query.ComputeJointWorldTransforms(xf)))
    return stage, np.array(out)


def test_make_joint_paths_valid_and_unique():
    names = ["mixamorig:Hips", "a.b", "a:b", "Left Leg", "1st-toe", "a.b"]
    parents = [-1, 0, 0, 0, 3, 1]
    paths = make_joint_paths(names, parents)
    assert len(set(paths)) == len(paths)
    assert paths[0] == "mixamorig_Hips"
    assert paths[1] == "mixamorig_Hips/a_b" and paths[2] == "mixamorig_Hips/a_b_1"
    assert paths[5].startswith(paths[1] + "/")
    for p in paths:
        assert all(Sdf.Path.IsValidIdentifier(tok) for tok in p.split("/")), p
    # a valid topology for UsdSkel
    topo = UsdSkel.Topology(paths)
    assert topo.Validate()[0]
    np.testing.assert_array_equal(np.array(topo.GetParentIndices()), parents)


def test_writer_quaternion_layouts_and_scales(tmp_path):
    rng = np.random.default_rng(1)
    F, J = 4, 3
    joints = make_joint_paths(["a", "b", "c"], [-1, 0, 1])
    q = rng.normal(size=(F, J, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    t = rng.normal(size=(F, J, 3))
    s = rng.uniform(0.5, 2, size=(F, J, 3)).astype(np.float16)
    for layout, rot in (("wxyz", q), ("xyzw", q[..., [1, 2, 3, 0]])):
        stage = Usd.Stage.CreateInMemory()
        anim = write_animation(
            stage, "/A", joints, t, rot, scales=s, time_codes=np.arange(F) * 2.0, quat_layout=layout
        )
        assert anim.GetRotationsAttr().GetTimeSamples() == [0.0, 2.0, 4.0, 6.0]
        got = anim.GetRotationsAttr().Get(4.0)
        g = got[1]
        np.testing.assert_allclose([g.GetReal(), *g.GetImaginary()], q[2, 1], atol=1e-6)
        np.testing.assert_allclose(np.array(anim.GetTranslationsAttr().Get(6.0)), t[3], atol=1e-6)
        np.testing.assert_allclose(np.array(anim.GetScalesAttr().Get(2.0), dtype=float), s[1], atol=1e-3)
        # UsdSkel's local matrix: scale, then R(q).T (row vectors), then translate
        local = np.array(UsdSkel.Cache().GetAnimQuery(anim).ComputeJointLocalTransforms(2.0))
        expect = np.zeros((J, 4, 4))
        expect[:, :3, :3] = s[1].astype(float)[:, :, None] * quat_to_matrix(q[1], normalize=True)
        expect[:, 3, :3] = t[1]
        expect[:, 3, 3] = 1
        np.testing.assert_allclose(local, expect, atol=1e-5)
    with pytest.raises(ValueError):
        write_animation(Usd.Stage.CreateInMemory(), "/A", joints, t, q, quat_layout="zyxw")
    with pytest.raises(ValueError):
        write_animation(Usd.Stage.CreateInMemory(), "/A", joints, t[:, :2], q)


def test_local_matrix_convention_matches_gf():
    rng = np.random.default_rng(2)
    q = rng.normal(size=(20, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    for qi, r in zip(q, quat_to_matrix(q, normalize=True)):
        gm = np.array(Gf.Matrix4d().SetRotate(Gf.Rotation(Gf.Quatd(*qi))))
        np.testing.assert_allclose(gm[:3, :3], r, atol=1e-12)  # Gf and quat_to_matrix: row-vector


def test_skeleton_and_binding_round_trip(tmp_path):
    m = parse_bvh(
        "HIERARCHY\nROOT a:b\n{\n OFFSET 0 1 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
        " JOINT c.d\n {\n  OFFSET 0 2 0\n  CHANNELS 3 Zrotation Xrotation Yrotation\n  End Site\n  {\n   OFFSET 0 1 0\n  }\n }\n}\n"
        "MOTION\nFrames: 2\nFrame Time: 0.04\n0 1 0 0 0 0 0 0 0\n1 1 0 90 0 0 0 90 0\n"
    )
    stage = Usd.Stage.CreateInMemory()
    joints = make_joint_paths(m.joint_names, m.parents)
    bind = m.rest_world_transforms()
    rest = np.broadcast_to(np.eye(4), (2, 4, 4)).copy()
    rest[:, 3, :3] = m.offsets
    UsdSkel.Root.Define(stage, "/R")
    skel = write_skeleton(stage, "/R/S", joints, bind, rest, joint_names=m.joint_names)
    write_animation(stage, "/R/A", joints, m.local_translations(), m.local_quaternions())
    bind_animation(skel, "/R/A")
    out = tmp_path / "round.usda"
    save_layer(stage.GetRootLayer(), out)
    back = Usd.Stage.Open(str(out))
    s = UsdSkel.Skeleton(back.GetPrimAtPath("/R/S"))
    assert list(s.GetJointsAttr().Get()) == ["a_b", "a_b/c_d"]
    assert list(back.GetPrimAtPath("/R/S").GetAttribute(JOINT_NAMES_ATTR).Get()) == ["a:b", "c.d"]
    np.testing.assert_allclose(np.array(s.GetBindTransformsAttr().Get()), bind)
    np.testing.assert_allclose(np.array(s.GetRestTransformsAttr().Get()), rest)
    assert UsdSkel.BindingAPI(s.GetPrim()).GetAnimationSourceRel().GetTargets() == [Sdf.Path("/R/A")]
    with pytest.raises(ValueError):
        write_skeleton(stage, "/R/S2", joints, bind[:1], rest)
    assert [p.name for p in tmp_path.iterdir()] == ["round.usda"]  # no temporary file left


def test_frames_per_second_snaps():
    assert frames_per_second(0.0083333) == 120.0
    assert frames_per_second(0.041667) == 24.0
    assert frames_per_second(0.0333333) == 30.0
    assert frames_per_second(0.07) == pytest.approx(1 / 0.07)


def _up(name):
    return "z" if "zup" in name else "y"


def test_every_real_file_matches_usdskel(realdata, tmp_path):
    files = sorted((realdata / "bvh").glob("*.bvh"))
    assert len(files) >= 8
    for f in files:
        up = _up(f.name)
        scale = 2.5 if "walk" in f.name else None
        out = tmp_path / f"{f.stem}.usdc"
        info = convert_bvh(f, out, scale=scale, up=up)
        m = read_bvh(f)
        c = np.eye(4)
        c[:3, :3] = up_axis_rotation(up).T
        s = scale or 1.0
        expected = m.world_transforms().copy()
        expected[..., 3, :3] *= s
        expected = expected @ c
        stage, got = _usdskel_world(out)
        assert got.shape == expected.shape, f.name
        height = np.ptp(expected[..., 3, 1])
        assert height > 0
        err = np.abs(got[..., 3, :3] - expected[..., 3, :3]).max()
        assert err <= 1e-4 * height, (f.name, err, height)
        np.testing.assert_allclose(got[..., :3, :3], expected[..., :3, :3], atol=1e-5)
        sk_world = to_stage_space(m, scale=s, up_axis=up).world_transforms()
        assert np.abs(sk_world[..., 3, :3] - got[..., 3, :3]).max() <= 1e-4 * height
        # stage metadata
        assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
        assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(0.01)
        assert stage.GetTimeCodesPerSecond() == stage.GetFramesPerSecond() == info["fps"]
        assert info["fps"] == pytest.approx(1.0 / m.frame_time, rel=1e-3)
        assert stage.GetStartTimeCode() == 0 and stage.GetEndTimeCode() == m.num_frames - 1
        assert stage.GetDefaultPrim().GetPath() == Sdf.Path(SKEL_ROOT_PATH)
        names = list(stage.GetPrimAtPath(SKELETON_PATH).GetAttribute(JOINT_NAMES_ATTR).Get())
        assert names == m.joint_names
        # bind transforms are the rest pose in skeleton space
        skel = UsdSkel.Skeleton(stage.GetPrimAtPath(SKELETON_PATH))
        bind = np.array(skel.GetBindTransformsAttr().Get())
        rest_bvh = m.rest_world_transforms()
        rest_bvh[:, 3, :3] *= s
        np.testing.assert_allclose(bind, rest_bvh @ c, atol=1e-9 * max(1.0, height))


def test_zup_source_is_y_up_in_stage(realdata, tmp_path):
    out = tmp_path / "mh.usda"
    convert_bvh(realdata / "bvh" / "makehuman_tpose_zup.bvh", out, up="z", units="m")
    stage, got = _usdskel_world(out)
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    pos = got[0, :, 3, :3]
    m = read_bvh(realdata / "bvh" / "makehuman_tpose_zup.bvh")
    head, foot = m.joint_names.index("head"), m.joint_names.index("foot.L")
    assert pos[head, 1] - pos[foot, 1] > 0.8 * np.ptp(pos[:, 1])  # standing along +Y
    assert np.ptp(pos[:, 1]) > 3 * np.ptp(pos[:, 2])  # thin in depth


def test_cli_in_process(realdata, tmp_path, capsys):
    src = realdata / "bvh" / "cmu_jumping_jacks.bvh"
    out = tmp_path / "jj.usda"
    assert main(["bvh2usd", str(src), "-o", str(out), "--units", "inch", "--position-mode", "replace"]) == 0
    printed = capsys.readouterr().out.strip().splitlines()
    assert len(printed) == 1 and "31 joints" in printed[0] and "root 1 replace" in printed[0]
    stage = Usd.Stage.Open(str(out))
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(0.0254)
    assert main(["bvh2usd", "--help"]) == 0
    assert "example:" in capsys.readouterr().out
    assert main(["bvh2usd", str(src), "-o", str(out), "--units", "cm", "--scale", "2"]) == 2  # exclusive


def test_cli_error_path(tmp_path, capsys):
    bad = tmp_path / "walk.bvh"
    bad.write_text(
        "HIERARCHY\nROOT A\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n JIONT B\n}\n"
    )
    out = tmp_path / "walk.usdc"
    assert main(["bvh2usd", str(bad), "-o", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{bad}:6:" in err[0] and "'JIONT'" in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["walk.bvh"]
    # an existing output is left untouched on error
    out.write_bytes(b"previous")
    assert main(["bvh2usd", str(bad), "-o", str(out)]) == 1
    assert out.read_bytes() == b"previous"
    assert main(["bvh2usd", str(bad), "-o", str(tmp_path / "x.obj")]) == 1
    assert "x.obj" in capsys.readouterr().err
