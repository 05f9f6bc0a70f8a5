"""charanim verify / verify_stage and skinning_io: real rigs, a stage built to exercise joint-order
mapping, ``skel:joints`` subsets and constant interpolation, the CLI in-process and one subprocess."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom, UsdSkel, Vt

from charanim_usd.anim import lbs
from charanim_usd.cli import main
from charanim_usd.checks.verify import select_frames, verify_stage
from charanim_usd.errors import StageReadError, TemplateError, ValidationError
from charanim_usd.usd.skinning import read_skinning

SKEL_JOINTS = ["hip", "hip/spine", "hip/spine/head", "hip/leg"]
PARENTS = np.array([-1, 0, 1, 0])
ANIM_JOINTS = ["hip/spine/head", "hip/leg", "hip", "hip/spine"]  # shuffled relative to the skeleton
MESH_JOINTS = ["hip/spine/head", "hip/spine"]  # the body's own skel:joints subset, in its own order


def _quat_xyzw(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.r_[axis * np.sin(angle / 2), np.cos(angle / 2)]


def build_stage(path, mesh_joints=MESH_JOINTS, frames=5):
    """A 4-joint character: body skinned through a skel:joints subset, a rigidly bound hat
    (constant interpolation), an unbound prop, animation joints shuffled, skeleton moved in world."""
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(frames - 1)
    UsdSkel.Root.Define(stage, "/Char")
    skel = UsdSkel.Skeleton.Define(stage, "/Char/Skel")
    UsdGeom.Xformable(skel).AddTranslateOp().Set(Gf.Vec3d(1.0, 0.0, -2.0))
    UsdGeom.Xformable(skel).AddScaleOp().Set(Gf.Vec3f(2.0, 2.0, 2.0))
    offsets = np.array([[0, 1, 0], [0, 0.5, 0], [0, 0.5, 0], [0.2, -0.5, 0]], float)
    rest = lbs.make_transforms(offsets, np.tile([1.0, 0, 0, 0], (4, 1)))
    skel.CreateJointsAttr(SKEL_JOINTS)
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray.FromNumpy(rest))
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray.FromNumpy(lbs.local_to_skel(rest, PARENTS)))

    anim = UsdSkel.Animation.Define(stage, "/Char/Anim")
    anim.CreateJointsAttr(ANIM_JOINTS)
    order = [SKEL_JOINTS.index(j) for j in ANIM_JOINTS]
    for f in range(frames):
        angles = 0.3 * (f + 1) * np.array([1.0, -0.7, 0.5, 1.3])
        rot = np.array([_quat_xyzw([1, 0.2 * j, 1 - 0.3 * j], a) for j, a in enumerate(angles)])
        trans = offsets + np.array([0, 0.05 * f, 0])
        scales = np.full((4, 3), 1.0 + 0.1 * f)
        anim.CreateTranslationsAttr().Set(Vt.Vec3fArray.FromNumpy(trans[order].astype(np.float32)), f)
        anim.CreateRotationsAttr().Set(Vt.QuatfArray.FromNumpy(rot[order].astype(np.float32)), f)
        anim.CreateScalesAttr().Set(Vt.Vec3hArray.FromNumpy(scales[order].astype(np.float16)), f)
    UsdSkel.BindingAPI.Apply(skel.GetPrim()).CreateAnimationSourceRel().SetTargets([anim.GetPath()])

    rng = np.random.default_rng(7)
    body = UsdGeom.Mesh.Define(stage, "/Char/Body")
    pts = rng.normal(scale=0.3, size=(60, 3)) + [0, 1.5, 0]
    body.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    body.CreateFaceVertexCountsAttr([3] * 20)
    body.CreateFaceVertexIndicesAttr(list(range(60)))
    b = UsdSkel.BindingAPI.Apply(body.GetPrim())
    b.CreateSkeletonRel().SetTargets([skel.GetPath()])
    if mesh_joints is not None:
        b.CreateJointsAttr(mesh_joints)
    idx = np.stack([np.zeros(60, int), np.ones(60, int)], axis=1)
    w = rng.random((60, 2))
    w /= w.sum(axis=1, keepdims=True)
    b.CreateJointIndicesPrimvar(False, 2).Set(Vt.IntArray(idx.ravel().tolist()))
    b.CreateJointWeightsPrimvar(False, 2).Set(Vt.FloatArray(w.ravel().tolist()))
    b.CreateGeomBindTransformAttr(
        Gf.Matrix4d(np.array(lbs.make_transforms([0, 0.1, 0.2], [1.0, 0, 0, 0])).tolist())
    )

    hat = UsdGeom.Mesh.Define(stage, "/Char/Hat")
    hat.CreatePointsAttr([(0, 2.1, 0), (0.1, 2.2, 0), (-0.1, 2.2, 0.1)])
    hat.CreateFaceVertexCountsAttr([3])
    hat.CreateFaceVertexIndicesAttr([0, 1, 2])
    h = UsdSkel.BindingAPI.Apply(hat.GetPrim())
    h.CreateSkeletonRel().SetTargets([skel.GetPath()])
    h.CreateJointIndicesPrimvar(True, 1).Set([2])  # constant: the whole hat follows the head
    h.CreateJointWeightsPrimvar(True, 1).Set([1.0])

    prop = UsdGeom.Mesh.Define(stage, "/Char/Prop")
    prop.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
    prop.CreateFaceVertexCountsAttr([3])
    prop.CreateFaceVertexIndicesAttr([0, 1, 2])
    stage.GetRootLayer().Save()
    return path, idx, w


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    return build_stage(tmp_path_factory.mktemp("verify") / "char.usda")


RIGS = [
    "CesiumMan.usdz",
    "RiggedFigure.usdz",
    "RiggedSimple.usdz",
    "edge_cases/skintest-blender-4.1.usda",
    "edge_cases/simple-skin-test.usda",
]


@pytest.mark.realdata
@pytest.mark.parametrize("name", RIGS)
def test_real_rigs_agree_with_usdskel(realdata, name):
    report = verify_stage(realdata / "rigs" / name, frames=6)
    assert report.meshes, name
    assert report.ok
    for m in report.meshes:
        assert m.max_relative < 1e-5 and m.rms_relative <= m.max_relative
        assert m.height > 0 and m.frames == len(report.frames)


@pytest.mark.realdata
def test_cesiumman_animation_outside_skelroot_and_height(realdata):
    data = read_skinning(realdata / "rigs" / "CesiumMan.usdz")
    (skel,) = data.skeletons
    assert skel.animation is not None
    assert not skel.animation.path.startswith(data.characters[0].path)  # lives outside the SkelRoot
    report = verify_stage(realdata / "rigs" / "CesiumMan.usdz", frames="10:12")
    assert report.frames == [10.0, 11.0, 12.0]
    # the Z_UP Xform turns the character upright in the Y-up stage: height ~1.5 units along Y
    mesh = skel.meshes[0]
    world = mesh.points_bind @ skel.skel_to_world[:3, :3] + skel.skel_to_world[3, :3]
    assert report.meshes[0].height == pytest.approx(np.ptp(world[:, 1]))
    assert np.ptp(world[:, 1]) > np.ptp(world[:, 2])


def test_skinning_io_maps_joint_orders(built):
    path, idx, w = built
    data = read_skinning(path)
    (char,) = data.characters
    (skel,) = char.skeletons
    assert skel.joints == SKEL_JOINTS
    np.testing.assert_array_equal(skel.animation.to_skeleton, [SKEL_JOINTS.index(j) for j in ANIM_JOINTS])
    body, hat = sorted(skel.meshes, key=lambda m: m.path)
    expected = np.array([SKEL_JOINTS.index(MESH_JOINTS[i]) for i in range(2)])[idx]
    np.testing.assert_array_equal(body.joint_indices, expected)
    np.testing.assert_allclose(body.joint_weights, w, atol=1e-7)
    assert hat.rigid and hat.joint_indices.shape == (3, 1) and (hat.joint_indices == 2).all()
    assert [u.path for u in char.unbound_meshes] == ["/Char/Prop"]
    # our skeleton-space joints from raw components == UsdSkel's own composition
    stage = Usd.Stage.Open(str(path))
    query = UsdSkel.Cache().GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath("/Char/Skel")))
    ours = skel.skel_transforms([0.0, 2.5, 4.0])
    for f, t in enumerate([0.0, 2.5, 4.0]):
        np.testing.assert_allclose(ours[f], np.array(query.ComputeJointSkelTransforms(t)), atol=1e-6)


def test_built_stage_verifies(built):
    path, _, _ = built
    report = verify_stage(path)
    assert report.frames == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert sorted(m.mesh for m in report.meshes) == ["/Char/Body", "/Char/Hat"]
    assert [u["path"] for u in report.unbound] == ["/Char/Prop"]
    assert report.ok and 0 < report.max_relative < 1e-6  # float32 rounding in UsdSkel, nothing more


def test_wrong_joint_mapping_would_be_caught(built, tmp_path):
    # Same stage without the body's skel:joints: its indices 0/1 now mean hip/spine instead of
    # head/spine. Both sides read the new binding, so they agree; but the points move differently,
    # which shows the comparison depends on the mapping (no vacuous pass).
    other, _, _ = build_stage(tmp_path / "nojoints.usda", mesh_joints=None)
    a = read_skinning(built[0]).skeletons[0]
    b = read_skinning(other).skeletons[0]
    body_a = next(m for m in a.meshes if m.path == "/Char/Body")
    body_b = next(m for m in b.meshes if m.path == "/Char/Body")
    skel_t = a.skel_transforms([3.0])
    pa = lbs.LinearBlendSkinner(
        body_a.points, body_a.joint_indices, body_a.joint_weights, body_a.geom_bind, a.bind_transforms
    ).solve(skel_t)
    pb = lbs.LinearBlendSkinner(
        body_b.points, body_b.joint_indices, body_b.joint_weights, body_b.geom_bind, b.bind_transforms
    ).solve(skel_t)
    assert np.abs(pa - pb).max() > 1e-2
    assert verify_stage(other, frames=2).ok


def test_every_motion_variant_is_verified(built, tmp_path):
    """A SkelRoot with a ``motion`` variant set is verified once per variant (in the session layer: the
    file and the session's own selection are left as they were)."""
    from pxr import Sdf

    path, _, _ = built
    top = tmp_path / "variants.usda"
    top.write_text(f"""#usda 1.0
(
    startTimeCode = 0
    endTimeCode = 4
    upAxis = "Y"
)

def "Char" (
    prepend references = @{path}@</Char>
    variants = {{
        string motion = "moving"
    }}
    prepend variantSets = "motion"
)
{{
    variantSet "motion" = {{
        "moving" {{
        }}
        "rest" {{
            over "Skel"
            {{
                rel skel:animationSource = None
            }}
        }}
    }}
}}
""")
    before = top.read_bytes()
    report = verify_stage(str(top))
    assert report.ok
    by_variant = {(m.mesh, m.variant): m for m in report.meshes}
    assert sorted(by_variant) == [
        ("/Char/Body", "moving"),
        ("/Char/Body", "rest"),
        ("/Char/Hat", "moving"),
        ("/Char/Hat", "rest"),
    ]
    # each variant really was evaluated with its own animation: the moving one deviates by float32
    # rounding of posed points, the rest pose by the rounding of the bind pose alone
    moving, rest = by_variant[("/Char/Body", "moving")], by_variant[("/Char/Body", "rest")]
    assert moving.rms_relative != rest.rms_relative and moving.max_relative > 0
    assert top.read_bytes() == before
    # a stage passed in: its session layer's selection is put back
    stage = Usd.Stage.Open(str(top))
    vset = stage.GetPrimAtPath("/Char").GetVariantSets().GetVariantSet("motion")
    with Usd.EditContext(stage, stage.GetSessionLayer()):
        vset.SetVariantSelection("rest")
    assert len(verify_stage(stage, frames=2).meshes) == 4
    assert vset.GetVariantSelection() == "rest"
    assert stage.GetSessionLayer().GetPrimAtPath("/Char").variantSelections["motion"] == "rest"
    assert isinstance(stage.GetRootLayer(), Sdf.Layer) and not stage.GetRootLayer().dirty


def test_select_frames(built, realdata):
    data = read_skinning(built[0])
    assert select_frames("all", data) == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert select_frames("1:3", data) == [1.0, 2.0, 3.0]
    assert select_frames(3, data) == [0.0, 2.0, 4.0]
    assert select_frames("50", data) == [0.0, 1.0, 2.0, 3.0, 4.0]
    assert select_frames([0.5], data) == [0.5]
    for bad in ("x", "3:1", "0", "a:b"):
        with pytest.raises(ValidationError):
            select_frames(bad, data)
    static = read_skinning(realdata / "rigs" / "edge_cases" / "simple-skin-test.usda")
    assert select_frames("all", static) == [None] and select_frames(4, static) == [None]


def test_bad_inputs(tmp_path, built):
    with pytest.raises(StageReadError, match="no such file"):
        verify_stage(tmp_path / "missing.usda")
    junk = tmp_path / "junk.usda"
    junk.write_text("this is not usda\n")
    with pytest.raises(StageReadError, match="junk.usda"):
        verify_stage(junk)
    empty = tmp_path / "empty.usda"
    empty_stage = Usd.Stage.CreateNew(str(empty))
    empty_stage.GetRootLayer().Save()
    with pytest.raises(TemplateError, match="no SkelRoot"):
        verify_stage(empty)
    unknown, _, _ = build_stage(tmp_path / "unknown.usda", mesh_joints=["hip/spine/head", "tail"])
    with pytest.raises(TemplateError, match=r"/Char/Body.*'tail'"):
        read_skinning(unknown)
    with pytest.raises(ValidationError):
        verify_stage(built[0], tolerance=-1)


def test_cli_in_process(built, capsys, tmp_path):
    path = str(built[0])
    assert main(["verify", path, "--frames", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] is True and out["frames"] == [0.0, 4.0] and len(out["meshes"]) == 2
    # tolerance 0: UsdSkel skins in float32, so the (real, tiny) rounding deviation fails the stage
    assert main(["verify", path, "--tolerance", "0"]) == 1
    assert "FAIL" in capsys.readouterr().out
    assert main(["verify", str(tmp_path / "missing.usda")]) == 1
    assert "no such file" in capsys.readouterr().err
    assert main(["verify", path, "--frames", "zero"]) == 2
    capsys.readouterr()
    assert main(["verify", "--help"]) == 0
    assert "example: charanim verify" in capsys.readouterr().out


def test_cli_subprocess(built):
    proc = subprocess.run(
        [sys.executable, "-m", "charanim_usd", "verify", str(built[0]), "--frames", "1:2"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert "result: OK" in proc.stdout and "/Char/Hat" in proc.stdout


def test_world_distances_are_those_of_the_mapped_points():
    """verify's distances: both point sets mapped by each frame's affine transform (row vectors,
    translation included), then subtracted, point by point."""
    from charanim_usd.checks.verify import _world_distances

    rng = np.random.default_rng(4)
    a = rng.normal(size=(3, 50, 3))
    b = a + rng.normal(scale=1e-3, size=a.shape)
    xf = np.tile(np.eye(4), (3, 1, 1))
    xf[:, :3, :3] = rng.normal(size=(3, 3, 3))
    xf[:, 3, :3] = rng.normal(scale=10.0, size=(3, 3))
    want = np.array(
        [
            [np.linalg.norm((np.r_[p, 1.0] @ m)[:3] - (np.r_[q, 1.0] @ m)[:3]) for p, q in zip(pa, pb)]
            for pa, pb, m in zip(a, b, xf)
        ]
    )
    np.testing.assert_allclose(_world_distances(a, b, xf), want, rtol=1e-9)
