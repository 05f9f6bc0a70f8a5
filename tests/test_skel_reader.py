"""The one UsdSkel reader (usd/skinning.py): weights as UsdSkel uses them, the rest-data time, the
template built on it, the lenient binding overview and UsdSkel's own skinning."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt

from charanim_usd.errors import StageReadError, TemplateError
from charanim_usd.usd.skinning import (
    REST_TIME,
    UsdSkelEvaluator,
    bound_skeleton_joints,
    diagnose_unbound,
    find_skel_roots,
    has_skinned_mesh,
    normalize_weights,
    read_skinning,
    skel_bindings,
    skel_root_prims,
)
from charanim_usd.usd.stage import as_stage
from charanim_usd.usd.template import read_template

SAMPLES = Path(__file__).resolve().parent.parent / "sample_stages"
POINTS = [(1, 0, 0), (0, 1, 0), (0, 0, 1)]


def _stage(path, *, weights=(2.0, 0.5, 1.0), sampled_points=False, rest=True):
    """One joint translated by (0, 3, 0) at rest, a triangle bound to it with the given weights."""
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdSkel.Root.Define(stage, "/Char")
    skel = UsdSkel.Skeleton.Define(stage, "/Char/Skel")
    skel.GetJointsAttr().Set(["a"])
    skel.GetBindTransformsAttr().Set(Vt.Matrix4dArray([Gf.Matrix4d(1)]))
    if rest:
        skel.GetRestTransformsAttr().Set(Vt.Matrix4dArray([Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(0, 3, 0))]))
    mesh = UsdGeom.Mesh.Define(stage, "/Char/Mesh")
    if sampled_points:  # time samples only, no default value
        mesh.GetPointsAttr().Set(POINTS, 1.0)
        mesh.GetPointsAttr().Set([(5 * x, 5 * y, 5 * z) for x, y, z in POINTS], 2.0)
    else:
        mesh.GetPointsAttr().Set(POINTS)
    mesh.GetFaceVertexCountsAttr().Set([3])
    mesh.GetFaceVertexIndicesAttr().Set([0, 1, 2])
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    binding.CreateJointIndicesPrimvar(False, 1).Set([0, 0, 0])
    binding.CreateJointWeightsPrimvar(False, 1).Set(list(weights))
    stage.Save()
    return path


def test_weights_are_as_authored_and_usdskel_skins_with_them_unnormalized(tmp_path):
    skinning = read_skinning(_stage(tmp_path / "w.usda"))
    (skel,) = skinning.skeletons
    (mesh,) = skel.meshes
    np.testing.assert_array_equal(mesh.joint_weights[:, 0], [2.0, 0.5, 1.0])
    # UsdSkel's own skinning at rest: each point is (point + (0, 3, 0)) * weight, no renormalization
    usdskel = UsdSkelEvaluator(skinning.stage, skinning.characters[0].path)
    (xforms,) = usdskel.skinning_transforms(skel.path, [REST_TIME])
    theirs = usdskel.skinned_points(mesh.path, mesh.points, xforms, REST_TIME)
    expected = (np.array(POINTS, float) + [0, 3, 0]) * np.array([[2.0], [0.5], [1.0]])
    np.testing.assert_allclose(theirs, expected, atol=1e-6)
    # the template sees the same weights; normalizing is the caller's explicit choice
    t = read_template(skinning.path)
    np.testing.assert_array_equal(t.meshes[0].joint_weights, mesh.joint_weights)
    np.testing.assert_array_equal(t.normalized().meshes[0].joint_weights, np.ones((3, 1)))
    assert usdskel.skinned_points(mesh.path, mesh.points, None, REST_TIME) is None


def test_normalize_weights():
    w = normalize_weights([[1.0, 3.0], [0.0, 2.0]])
    np.testing.assert_array_equal(w, [[0.25, 0.75], [0.0, 1.0]])
    with pytest.raises(TemplateError, match=r"body: point 1 has all-zero skin weights"):
        normalize_weights([[1.0, 0.0], [0.0, 0.0]], "body")


def test_template_refuses_all_zero_and_negative_weights(tmp_path):
    with pytest.raises(TemplateError, match=r"/Char/Mesh: point 1 has all-zero skin weights"):
        read_template(_stage(tmp_path / "z.usda", weights=(1.0, 0.0, 1.0)))
    with pytest.raises(TemplateError, match="finite and non-negative"):
        read_template(_stage(tmp_path / "n.usda", weights=(1.0, -1.0, 1.0)))
    # the reader itself reports what is authored (verify compares it with UsdSkel)
    (mesh,) = read_skinning(tmp_path / "z.usda").skeletons[0].meshes
    np.testing.assert_array_equal(mesh.joint_weights[:, 0], [1.0, 0.0, 1.0])


def test_rest_data_time_is_the_earliest_time_code(tmp_path):
    path = _stage(tmp_path / "t.usda", sampled_points=True)
    # USD's value resolution: nothing at the default time, the first sample at the earliest time
    stage = Usd.Stage.Open(str(path))
    attr = stage.GetPrimAtPath("/Char/Mesh").GetAttribute("points")
    assert attr.Get(Usd.TimeCode.Default()) is None
    assert Usd.TimeCode.EarliestTime() == REST_TIME
    (mesh,) = read_skinning(path).skeletons[0].meshes
    np.testing.assert_array_equal(mesh.points, POINTS)
    t = read_template(path)
    np.testing.assert_array_equal(t.meshes[0].points, POINTS)


def test_template_and_reader_agree_on_the_bundled_template():
    path = SAMPLES / "template_humanoid.usda"
    skinning = read_skinning(path)
    (skel,) = skinning.skeletons
    t = read_template(path)
    assert t.skeleton_path == skel.path and t.joints == skel.joints
    np.testing.assert_array_equal(t.parents, skel.parents)
    np.testing.assert_array_equal(t.bind_transforms, skel.bind_transforms)
    np.testing.assert_array_equal(t.rest_transforms, skel.rest_transforms)
    np.testing.assert_array_equal(t.skel_to_world, skel.skel_to_world)
    assert [m.path for m in t.meshes] == [m.path for m in skel.meshes]
    for ours, theirs in zip(t.meshes, skel.meshes, strict=True):
        np.testing.assert_array_equal(ours.points, theirs.points)
        np.testing.assert_array_equal(ours.points_bind, theirs.points_bind)
        np.testing.assert_array_equal(ours.joint_indices, theirs.joint_indices)
        np.testing.assert_array_equal(ours.joint_weights, theirs.joint_weights)
        # the bundled rig's weights sum to 1 up to float32 rounding
        assert np.abs(ours.joint_weights.sum(axis=1) - 1).max() < 1e-6


def test_missing_rest_transforms_come_from_bind(tmp_path):
    path = _stage(tmp_path / "r.usda", rest=False)
    assert read_skinning(path).skeletons[0].rest_transforms is None
    np.testing.assert_array_equal(read_template(path).rest_transforms, np.eye(4)[None])


def test_binding_overview_and_rule_helpers(tmp_path):
    stage = Usd.Stage.Open(str(_stage(tmp_path / "b.usda")))
    (root,) = skel_root_prims(stage)
    (binding,) = skel_bindings(root)
    assert binding.skeleton == "/Char/Skel" and binding.joints == ["a"] and binding.parents == [-1]
    assert binding.animation_source is None
    assert binding.targets == [("/Char/Mesh", 1, "vertex")]
    assert bound_skeleton_joints(root) == [["a"]]
    assert has_skinned_mesh(list(stage.Traverse()))
    assert not has_skinned_mesh([stage.GetPrimAtPath("/Char/Mesh")])
    # a SkelRoot whose mesh lost its binding: nothing bound, joints still listed, a diagnosis
    UsdSkel.BindingAPI(stage.GetPrimAtPath("/Char/Mesh")).GetSkeletonRel().ClearTargets(True)
    assert [b.targets for b in skel_bindings(root)] == []
    assert bound_skeleton_joints(root) == [["a"]]
    assert not has_skinned_mesh([root])
    assert "no mesh is bound to a skeleton" in diagnose_unbound(stage, "b.usda", root)


def test_find_skel_roots_and_as_stage(tmp_path):
    path = _stage(tmp_path / "s.usda")
    stage, name = as_stage(path)
    assert name == str(path)
    same, name2 = as_stage(stage)
    assert same is stage and Path(name2) == path
    assert [str(p.GetPath()) for p in find_skel_roots(stage, name)] == ["/Char"]
    with pytest.raises(TemplateError, match=r"s.usda: /Char/Mesh is a Mesh, not a SkelRoot"):
        find_skel_roots(stage, name, "/Char/Mesh")
    empty = Usd.Stage.CreateInMemory()
    with pytest.raises(TemplateError, match=r"mem: no SkelRoot"):
        find_skel_roots(empty, "mem")
    with pytest.raises(StageReadError, match="no such file"):
        as_stage(tmp_path / "nope.usda")
