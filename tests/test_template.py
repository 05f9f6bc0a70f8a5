"""The template reader on real rigs, on stages built here, and its refusals."""

from __future__ import annotations

import numpy as np
import pytest

from charanim_usd.errors import CharanimError, StageReadError, TemplateError
from charanim_usd.core.geometry import triangulate
from charanim_usd.usd.template import read_template

RIGS = {
    # file: (joints, points, influences, up axis)
    "CesiumMan.usdz": (19, 3273, 4, "Y"),
    "RiggedFigure.usdz": (19, 370, 4, "Y"),
    "RiggedSimple.usdz": (2, 160, 4, "Y"),
    "edge_cases/skintest-blender-4.1.usda": (2, 121, 2, "Z"),
}


@pytest.mark.parametrize("name", sorted(RIGS))
def test_real_rigs_read_and_match_usdskel(realdata, name):
    from pxr import Usd, UsdSkel, Vt

    joints, points, influences, up = RIGS[name]
    t = read_template(realdata / "rigs" / name)
    assert t.joint_count == joints
    assert t.up_axis == up
    assert len(t.meshes) == 1
    mesh = t.meshes[0]
    assert mesh.points.shape == (points, 3)
    assert mesh.influences == influences
    np.testing.assert_allclose(mesh.joint_weights.sum(axis=1), 1.0, atol=1e-6)
    assert mesh.joint_indices.min() >= 0 and mesh.joint_indices.max() < joints
    assert mesh.faces.max() < points
    # parents precede children and the bind/rest transforms are consistent in count
    assert all(p < j for j, p in enumerate(t.parents))
    assert t.bind_transforms.shape == t.rest_transforms.shape == (joints, 4, 4)
    # cross-check: UsdSkel's own skinning at the rest pose, in skeleton space, against our arrays
    stage = Usd.Stage.Open(str(realdata / "rigs" / name))
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetPrimAtPath(t.skel_root_path))
    cache.Populate(root, Usd.TraverseInstanceProxies())
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath(t.skeleton_path))
    sq = cache.GetSkinningQuery(stage.GetPrimAtPath(mesh.path))
    squery = cache.GetSkelQuery(skel)
    xforms = squery.ComputeSkinningTransforms(Usd.TimeCode.Default())
    pts = Vt.Vec3fArray.FromNumpy(mesh.points.astype(np.float32))
    assert sq.ComputeSkinnedPoints(xforms, pts, Usd.TimeCode.Default())
    skinned = np.array(pts, dtype=np.float64)
    # our own LBS at the rest pose from the arrays the reader returned
    rest_world = np.array(squery.ComputeJointSkelTransforms(Usd.TimeCode.Default(), True))
    skin = np.linalg.inv(t.bind_transforms) @ rest_world
    hom = np.c_[mesh.points_bind, np.ones(len(mesh.points))]
    ours = np.einsum(
        "nk,nkj->nj", mesh.joint_weights, np.einsum("ni,nkij->nkj", hom, skin[mesh.joint_indices])
    )[:, :3]
    height = max(np.ptp(skinned, axis=0).max(), 1e-9)
    assert np.abs(ours - skinned).max() <= 1e-5 * height


def test_front_view_of_z_up_rig_puts_up_on_y(realdata):
    t = read_template(realdata / "rigs" / "edge_cases" / "skintest-blender-4.1.usda")
    # the world up direction, taken into skeleton space then into front space, is +y
    world_to_front = np.linalg.inv(t.skel_to_world[:3, :3]) @ t.front[:3, :3]
    np.testing.assert_allclose(np.array([0.0, 0.0, 1.0]) @ world_to_front, [0, 1, 0], atol=1e-9)
    np.testing.assert_allclose(t.world_to_front[:3, :3], world_to_front, atol=1e-12)
    # Blender convention: the character faces -Y, so world -Y is front +z
    np.testing.assert_allclose(np.array([0.0, -1.0, 0.0]) @ world_to_front, [0, 0, 1], atol=1e-9)
    np.testing.assert_allclose(world_to_front @ world_to_front.T, np.eye(3), atol=1e-9)


def test_cesiumman_front_view_is_upright(realdata):
    t = read_template(realdata / "rigs" / "CesiumMan.usdz")
    points, faces, offsets = t.concatenated()
    front = t.to_front(points)
    extent = np.ptp(front, axis=0)
    # a standing humanoid in T-pose: tall in y, wide in x, thin in z; feet near y = 0
    assert extent[1] > extent[2] * 3 and extent[0] > extent[2] * 3
    assert abs(front[:, 1].min()) < 0.02 * extent[1]
    np.testing.assert_allclose(t.from_front(front), points, atol=1e-9)
    assert offsets.tolist() == [0, len(points)] and faces.max() == len(points) - 1


@pytest.mark.parametrize(
    "name, needle",
    [
        ("edge_cases/fail-case_usdskel-002.usda", "no joints"),
        ("edge_cases/usdskel-001.usda", "SkelBindingAPI"),
    ],
)
def test_refusals_of_real_files(realdata, name, needle):
    path = realdata / "rigs" / name
    with pytest.raises(TemplateError) as err:
        read_template(path)
    message = str(err.value)
    assert message.startswith(str(path)), message
    assert needle in message
    assert "/" in message.split(": ", 1)[1]  # names a prim path


def test_usdskel_001_message_says_how_to_fix(realdata):
    with pytest.raises(TemplateError, match=r"apiSchemas = \[\"SkelBindingAPI\"\].*BindingAPI.Apply"):
        read_template(realdata / "rigs" / "edge_cases" / "usdskel-001.usda")


def test_no_skelroot(tmp_path):
    from pxr import Usd, UsdGeom

    path = tmp_path / "plain.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.Mesh.Define(stage, "/Mesh")
    stage.Save()
    with pytest.raises(TemplateError, match=r"plain.usda: no SkelRoot"):
        read_template(path)


@pytest.mark.parametrize(
    "content, ext, needle",
    [
        (b"this is not USD at all", ".usda", "USD cannot read"),
        (b"\x89PNG\r\n\x1a\n0000", ".usdc", "USD cannot read"),
        (b"", ".usd", "empty file"),
        (b"hello", ".txt", "not a USD file"),
    ],
)
def test_not_usd(tmp_path, content, ext, needle):
    path = tmp_path / f"thing{ext}"
    path.write_bytes(content)
    with pytest.raises(StageReadError) as err:
        read_template(path)
    assert str(err.value).startswith(str(path)) and needle in str(err.value)
    assert issubclass(StageReadError, CharanimError)


def test_missing_file(tmp_path):
    with pytest.raises(StageReadError, match="no such file"):
        read_template(tmp_path / "nope.usda")


def _two_joint_stage(path, *, constant=False, mesh_joints=None, skel_root=True):
    """A small skinned quad strip built here: 2 joints, 6 points."""
    from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    (UsdSkel.Root if skel_root else UsdGeom.Xform).Define(stage, "/Char")
    skel = UsdSkel.Skeleton.Define(stage, "/Char/Skel")
    skel.GetJointsAttr().Set(["a", "a/b"])
    bind = [Gf.Matrix4d(1), Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(0, 1, 0))]
    skel.GetBindTransformsAttr().Set(Vt.Matrix4dArray(bind))
    skel.GetRestTransformsAttr().Set(
        Vt.Matrix4dArray([Gf.Matrix4d(1), Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(0, 1, 0))])
    )
    mesh = UsdGeom.Mesh.Define(stage, "/Char/Mesh")
    mesh.GetPointsAttr().Set([(0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 1, 0), (0, 2, 0), (1, 2, 0)])
    mesh.GetFaceVertexCountsAttr().Set([4, 4])
    mesh.GetFaceVertexIndicesAttr().Set([0, 1, 3, 2, 2, 3, 5, 4])
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    if constant:
        binding.CreateJointIndicesPrimvar(True, 1).Set([1])
        binding.CreateJointWeightsPrimvar(True, 1).Set([1.0])
    else:
        binding.CreateJointIndicesPrimvar(False, 2).Set([0, 1] * 6)
        binding.CreateJointWeightsPrimvar(False, 2).Set([1, 0, 1, 0, 0.5, 0.5, 0.5, 0.5, 0, 2, 0, 2])
    if mesh_joints:
        binding.CreateJointsAttr().Set(mesh_joints)
    binding.CreateGeomBindTransformAttr().Set(Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(0, 0, 5)))
    stage.Save()
    return path


def test_small_stage_arrays(tmp_path):
    t = read_template(_two_joint_stage(tmp_path / "c.usda"))
    mesh = t.meshes[0]
    assert t.joints == ["a", "a/b"] and t.joint_names == ["a", "b"] and t.parents.tolist() == [-1, 0]
    assert mesh.faces.tolist() == [[0, 1, 3], [0, 3, 2], [2, 3, 5], [2, 5, 4]]
    assert mesh.face_map.tolist() == [0, 0, 1, 1]
    # weights are read as authored, as UsdSkel skins with them; (0, 2) normalize to (0, 1)
    np.testing.assert_array_equal(mesh.joint_weights[4], [0, 2])
    assert not mesh.weights_normalized
    normalized = t.normalized()
    np.testing.assert_allclose(normalized.meshes[0].joint_weights[4], [0, 1])
    assert (
        normalized.meshes[0].weights_normalized and normalized.normalized().meshes[0] is normalized.meshes[0]
    )
    np.testing.assert_allclose(normalized.meshes[0].joint_weights.sum(axis=1), 1.0)
    np.testing.assert_array_equal(mesh.joint_weights[4], [0, 2])  # the original is not modified
    np.testing.assert_allclose(mesh.points_bind[:, 2], 5.0)
    assert t.facing == "+Z"
    np.testing.assert_allclose(t.front, np.eye(4))
    assert t.height() == pytest.approx(2.0)


def test_constant_interpolation_and_mesh_joint_subset(tmp_path):
    t = read_template(_two_joint_stage(tmp_path / "c.usda", constant=True, mesh_joints=["a/b", "a"]))
    mesh = t.meshes[0]
    assert mesh.interpolation == "constant"
    # index 1 into the mesh's own order ["a/b", "a"] is skeleton joint 0 ("a")
    assert mesh.joint_indices.shape == (6, 1) and set(mesh.joint_indices[:, 0]) == {0}


def test_explicit_skel_root_must_be_a_skelroot(tmp_path):
    path = _two_joint_stage(tmp_path / "c.usda")
    with pytest.raises(TemplateError, match=r"/Char/Mesh is a Mesh, not a SkelRoot"):
        read_template(path, skel_root="/Char/Mesh")
    with pytest.raises(TemplateError, match="no prim at /Nope"):
        read_template(path, skel_root="/Nope")


def test_triangulate_fan_and_errors():
    faces, fmap = triangulate(np.array([3, 5]), np.arange(8))
    assert faces.tolist() == [[0, 1, 2], [3, 4, 5], [3, 5, 6], [3, 6, 7]]
    assert fmap.tolist() == [0, 1, 1, 1]
    with pytest.raises(TemplateError, match="face 1 has 2 vertices"):
        triangulate(np.array([3, 2]), np.arange(5), "m")
    with pytest.raises(TemplateError, match="add up to 3"):
        triangulate(np.array([3]), np.arange(4), "m")


def test_a_malformed_second_skel_root_does_not_hide_the_template(tmp_path, caplog):
    """The reader refuses one SkelRoot (a joint index beyond the skeleton); the other is read, with a warning."""
    from pxr import Sdf, Usd, UsdSkel

    good = _two_joint_stage(tmp_path / "good.usda")
    stage = Usd.Stage.Open(str(good))
    Sdf.CopySpec(stage.GetRootLayer(), "/Char", stage.GetRootLayer(), "/Broken")
    broken = UsdSkel.BindingAPI(stage.GetPrimAtPath("/Broken/Mesh"))
    broken.GetSkeletonRel().SetTargets(["/Broken/Skel"])
    broken.GetJointIndicesPrimvar().Set([0, 7] * 6)
    stage.Save()
    with pytest.raises(TemplateError):
        read_template(good, skel_root="/Broken")
    with caplog.at_level("WARNING"):
        t = read_template(good)
    assert t.skel_root_path == "/Char" and len(t.meshes) == 1
    assert any("/Broken" in r.getMessage() for r in caplog.records)
