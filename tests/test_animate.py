"""``animate_stage`` and the ``animate`` / ``retarget-map`` commands, checked through UsdSkel on the written stage.

Quality thresholds: for every primary mapped bone, the mean angle between the target bone's world
direction (UsdSkel ``SkeletonQuery.ComputeJointWorldTransforms`` on the written stage) and the source
bone's (the BVH's own forward kinematics) is <= 2 degrees; on the walk, in every frame the lowest
skinned point near the feet (rest height < 15 % of the character's height) is within 3 % of the
character's height of the rest-pose ground (the lowest rest point).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from charanim_usd.anim.bvh import read_bvh, up_axis_rotation
from charanim_usd.anim.lbs import LinearBlendSkinner
from charanim_usd.anim.pipeline import retarget_motion
from charanim_usd.layers.animation import ANIMATION_NAME, animate_stage
from charanim_usd.usd.variants import VARIANT_SET
from charanim_usd.cli import main
from charanim_usd.usd.template import read_template
from extents_check import check_animated_extents

STRIDE = 4  # frames checked: every 4th (a full run is several times slower and finds the same figures)


def _skel_world(stage, template, times):
    """Skeleton-space joint transforms (F, J, 4, 4) by UsdSkel at the given time codes."""
    from pxr import UsdGeom, UsdSkel

    cache = UsdSkel.Cache()
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath(template.skeleton_path))
    query = cache.GetSkelQuery(skel)
    out = []
    for t in times:
        xf = UsdGeom.XformCache(float(t))
        world = np.array(query.ComputeJointWorldTransforms(xf), dtype=np.float64).reshape(-1, 4, 4)
        out.append(world @ np.linalg.inv(np.array(xf.GetLocalToWorldTransform(skel.GetPrim()))))
    return np.array(out)


def _check_quality(stage_path, bvh_path, out, walk: bool):
    from pxr import Usd

    info = animate_stage(stage_path, [bvh_path], out)
    template = read_template(stage_path)
    r = retarget_motion(bvh_path, template)  # same frames and bones as written
    rt = r.retargeted
    motion = read_bvh(bvh_path)
    frames = np.arange(0, motion.num_frames, STRIDE)
    stage = Usd.Stage.Open(str(out))
    assert stage.GetTimeCodesPerSecond() == pytest.approx(info["time_codes_per_second"])
    skel = _skel_world(stage, template, frames)
    # target in the common frame: skeleton space -> common (documented: template.front, quarter turn)
    m = rt.target_to_common
    pt = skel[..., 3, :3] @ m[:3, :3] + m[3, :3]
    # source by the BVH's own FK, Y up, then the documented quarter turn
    ps = motion.world_positions()[frames] @ up_axis_rotation(r.up_axis).T @ rt.source_to_common
    primary = [b for b in rt.bones if b.primary]
    assert len(primary) >= 14  # legs (3 each), arms (2 each), spine, neck...
    worst = 0.0
    for b in primary:
        dt = pt[:, b.child] - pt[:, b.joint]
        ds = ps[:, b.source_end] - ps[:, b.source]
        cos = np.sum(dt * ds, -1) / np.linalg.norm(dt, axis=-1) / np.linalg.norm(ds, axis=-1)
        mean = float(np.degrees(np.arccos(np.clip(cos, -1, 1))).mean())
        worst = max(worst, mean)
        assert mean <= 2.0, (template.joint_names[b.joint], template.joint_names[b.child], mean)
    # every limb joint of the target is driven
    assert len(r.joint_map.pairs) >= 15
    if not walk:
        return worst, None
    # feet: the lowest skinned point near the feet against the rest ground, every checked frame
    height = template.height()
    lows, rest_lows = [], []
    for mesh in template.meshes:
        skin = LinearBlendSkinner(
            mesh.points, mesh.joint_indices, mesh.joint_weights, mesh.geom_bind, template.bind_transforms
        )
        rest = mesh.points_bind @ template.front[:3, :3] + template.front[3, :3]
        rest_lows.append(rest[:, 1].min())
        posed = skin.solve(skel) @ template.front[:3, :3] + template.front[3, :3]  # (F, n, 3)
        lows.append(posed[..., 1].min(axis=1))
    ground = min(rest_lows)
    dev = (np.min(lows, axis=0) - ground) / height
    assert np.all(np.abs(dev) <= 0.03), (dev.min(), dev.max())
    return worst, (float(dev.min()), float(dev.max()))


@pytest.mark.parametrize("bvh", ["cmu_walk.bvh", "cmu_jumping_jacks.bvh"])
def test_quality_on_cesiumman(realdata, tmp_path, bvh):
    _check_quality(
        realdata / "rigs" / "CesiumMan.usdz",
        realdata / "bvh" / bvh,
        tmp_path / "out.usdc",
        walk=bvh == "cmu_walk.bvh",
    )


@pytest.mark.parametrize("bvh", ["cmu_walk.bvh", "cmu_jumping_jacks.bvh"])
def test_quality_on_bundled_template(realdata, samples, tmp_path, bvh):
    template = samples / "template_humanoid.usda"
    if not template.is_file():
        pytest.skip(f"{template} not generated yet (run tools/generate_samples.py)")
    _check_quality(template, realdata / "bvh" / bvh, tmp_path / "out.usdc", walk=bvh == "cmu_walk.bvh")


def test_variants_time_metadata_and_untouched_input(realdata, tmp_path):
    from pxr import Sdf, Usd, UsdSkel

    rig = realdata / "rigs" / "CesiumMan.usdz"
    before = hashlib.sha256(rig.read_bytes()).hexdigest()
    walk, jacks = realdata / "bvh" / "cmu_walk.bvh", realdata / "bvh" / "cmu_jumping_jacks.bvh"
    out = tmp_path / "sub" / "two.usda"
    out.parent.mkdir()
    info = animate_stage(rig, [walk, jacks], out)
    assert hashlib.sha256(rig.read_bytes()).hexdigest() == before
    assert [m["variant"] for m in info["motions"]] == ["cmu_walk", "cmu_jumping_jacks"]
    layer = Sdf.Layer.FindOrOpen(str(out))
    # the rig comes in by a relative reference to its root prim (variant opinions are stronger)
    assert not layer.subLayerPaths
    (ref,) = layer.GetPrimAtPath("/CesiumMan").referenceList.prependedItems
    assert ref.primPath == "/CesiumMan"
    assert not Path(ref.assetPath).is_absolute() and (out.parent / ref.assetPath).resolve() == rig.resolve()
    stage = Usd.Stage.Open(str(out))
    assert not stage.GetCompositionErrors()
    # walk 120 fps: 344 frames at codes 0..343; jumping jacks 30 fps keep real speed at 4 codes a frame
    assert stage.GetTimeCodesPerSecond() == 120 and stage.GetFramesPerSecond() == 120
    assert stage.GetStartTimeCode() == 0 and stage.GetEndTimeCode() == pytest.approx(124 * 4)
    template = read_template(rig)
    root = stage.GetPrimAtPath(template.skel_root_path)
    vset = root.GetVariantSets().GetVariantSet(VARIANT_SET)
    assert vset.GetVariantNames() == ["cmu_jumping_jacks", "cmu_walk"]
    assert vset.GetVariantSelection() == "cmu_walk"
    skel_prim = stage.GetPrimAtPath(template.skeleton_path)
    anim_path = Sdf.Path(template.skel_root_path).AppendChild(ANIMATION_NAME)
    assert UsdSkel.BindingAPI(skel_prim).GetAnimationSourceRel().GetTargets() == [anim_path]

    def bound_samples():
        cache = UsdSkel.Cache()
        q = cache.GetSkelQuery(UsdSkel.Skeleton(skel_prim))
        anim = q.GetAnimQuery()
        assert anim and anim.GetPrim().GetPath() == anim_path
        times = anim.GetJointTransformTimeSamples()
        rots = np.array(anim.GetPrim().GetAttribute("rotations").Get(40.0))
        return times, rots

    t_walk, r_walk = bound_samples()
    assert len(t_walk) == 344 and t_walk[-1] == 343
    # each variant's bounds are its own motion's, exactly what USD computes (not a union of both)
    walk_ext = check_animated_extents(stage, template.skel_root_path, template.skeleton_path)
    vset.SetVariantSelection("cmu_jumping_jacks")
    t_jacks, r_jacks = bound_samples()
    assert len(t_jacks) == 125 and t_jacks[1] == pytest.approx(4.0)
    assert np.abs(r_walk - r_jacks).max() > 0.05
    jacks_ext = check_animated_extents(stage, template.skel_root_path, template.skeleton_path)
    assert np.abs(walk_ext[0] - jacks_ext[0]).max() > 1e-3
    # same joints, in the skeleton's order
    anim = UsdSkel.Animation(stage.GetPrimAtPath(anim_path))
    assert list(anim.GetJointsAttr().Get()) == template.joints


def test_range_fps_and_in_place(realdata, tmp_path):
    from pxr import Usd, UsdSkel

    rig = realdata / "rigs" / "CesiumMan.usdz"
    walk = realdata / "bvh" / "cmu_walk.bvh"
    out = tmp_path / "w.usdc"
    info = animate_stage(rig, [walk], out, frame_range="40:200", fps=30, in_place=True)
    stage = Usd.Stage.Open(str(out))
    assert stage.GetTimeCodesPerSecond() == 30
    # 160 frames at 120 fps span 159/120 s; at 30 fps: frames 0..39
    assert info["motions"][0]["frames"] == 40 and stage.GetEndTimeCode() == 39
    template = read_template(rig)
    anim = UsdSkel.Animation(stage.GetPrimAtPath(info["animation"]))
    full = retarget_motion(walk, template, in_place=True).retargeted
    # resampling 120 -> 30 fps lands on every 4th source frame: the samples are those frames
    for k in (0, 13, 39):
        got = np.array(anim.GetRotationsAttr().Get(float(k)))  # (J, 4) as x, y, z, w
        want = full.rotations[40 + 4 * k][:, [1, 2, 3, 0]]
        dots = np.abs(np.sum(got * want, axis=1))
        assert dots.min() > 1 - 1e-6
    t = np.array([anim.GetTranslationsAttr().Get(float(k)) for k in range(40)])
    root = full.root
    # in place: the root joint's horizontal (world) position does not travel
    world = t[:, root] @ template.skel_to_world[:3, :3]
    horiz = world[:, [0, 2]]
    assert np.ptp(horiz, axis=0).max() < 1e-5


def test_cli_animate_and_retarget_map(realdata, tmp_path, capsys):
    rig = realdata / "rigs" / "CesiumMan.usdz"
    walk = realdata / "bvh" / "cmu_walk.bvh"
    assert main(["retarget-map", str(walk), str(rig), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["source_profile"] == "cmu" and d["target_profile"] == "cesiumman"
    assert d["map"]["Skeleton_torso_joint_1"] == "Hips" and d["map"]["leg_joint_L_2"] == "LeftLeg"
    assert d["unmapped"] == []
    # a user map that unmaps the head: that joint keeps its rest pose
    mapf = tmp_path / "map.yaml"
    mapf.write_text("map:\n  Skeleton_neck_joint_2: null\n")
    assert main(["retarget-map", str(walk), str(rig), "--map", str(mapf)]) == 0
    assert "unmapped target joints (rest pose): Skeleton_neck_joint_2" in capsys.readouterr().out
    out = tmp_path / "cli.usda"
    assert (
        main(["animate", "-q", str(rig), str(walk), "-o", str(out), "--map", str(mapf), "--range", "0:20"])
        == 0
    )
    from pxr import Usd, UsdSkel

    stage = Usd.Stage.Open(str(out))
    template = read_template(rig)
    head = template.joint_names.index("Skeleton_neck_joint_2")
    anim = UsdSkel.Animation(stage.GetPrimAtPath(template.skel_root_path + "/" + ANIMATION_NAME))
    rest = template.bind_transforms[head] @ np.linalg.inv(template.bind_transforms[template.parents[head]])
    from charanim_usd.anim.lbs import make_transforms

    for k in (0, 19):
        q = np.array(anim.GetRotationsAttr().Get(float(k)))[head]
        tr = np.array(anim.GetTranslationsAttr().Get(float(k)))[head]
        m = make_transforms(tr, q[[3, 0, 1, 2]])
        np.testing.assert_allclose(m, rest, atol=1e-5)


@pytest.mark.parametrize("case", ["truncated", "no_common_joints", "bad_range"])
def test_cli_errors_one_line_exit_1_no_output(realdata, tmp_path, capsys, case):
    rig = realdata / "rigs" / "CesiumMan.usdz"
    walk = realdata / "bvh" / "cmu_walk.bvh"
    extra = []
    if case == "truncated":
        bvh = tmp_path / "cut.bvh"
        text = walk.read_bytes().decode()
        bvh.write_text(text[: len(text) // 2])
        expect = "cut.bvh:"
    elif case == "no_common_joints":
        bvh = realdata / "bvh" / "usdbvhanim_minimal.bvh"
        expect = "no common joints"
    else:
        bvh = walk
        extra = ["--range", "500:600"]
        expect = "selects no frame"
    out = tmp_path / "out.usda"
    assert main(["animate", str(rig), str(bvh), "-o", str(out)] + extra) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("charanim: error:") and expect in err[0]
    assert not out.exists() and list(tmp_path.glob(".out.usda*")) == []


def test_missing_mesh_extent_is_authored_in_the_output(realdata, tmp_path):
    """CesiumMan's skinned mesh has no extent; the animated stage gives it its rest extent, exactly what
    USD computes, so charanim's own validator finds nothing about extents in the output."""
    from pxr import Usd, UsdGeom

    from charanim_usd.checks.validate import validate_stage

    rig = realdata / "rigs" / "CesiumMan.usdz"
    template = read_template(rig)
    (mesh_path,) = [m.path for m in template.meshes]
    src = Usd.Stage.Open(str(rig))
    assert not UsdGeom.Boundable(src.GetPrimAtPath(mesh_path)).GetExtentAttr().HasAuthoredValue()
    out = tmp_path / "cesium_walk.usdc"
    animate_stage(rig, [realdata / "bvh" / "cmu_walk.bvh"], out, frame_range="0:30")
    stage = Usd.Stage.Open(str(out))
    mesh = UsdGeom.Boundable(stage.GetPrimAtPath(mesh_path))
    authored = np.array(mesh.GetExtentAttr().Get())
    computed = np.array(UsdGeom.Boundable.ComputeExtentFromPlugins(mesh, Usd.TimeCode.Default()))
    np.testing.assert_array_equal(authored, computed)
    assert authored[1, 2] - authored[0, 2] > 1.0  # a real bound: CesiumMan is 1.5 m tall along z
    findings = [f for f in validate_stage(str(out)).findings if f.rule == "extents"]
    assert findings == []


def test_input_with_several_root_prims_keeps_the_sublayer_and_union_bounds(samples, tmp_path, short_walk):
    """A reference cannot carry a relationship between root prims, so an input with several root prims
    is sublayered; its own extents are then stronger than any variant's, and the authored bounds are
    the union of the motions' bounds at each time code (each motion's own bound is inside them)."""
    from pxr import Sdf, Usd, UsdGeom

    char = tmp_path / "two_roots.usda"
    char.write_text(
        f'#usda 1.0\n(\n    defaultPrim = "Humanoid"\n    subLayers = [@{samples / "template_humanoid.usda"}@]\n)\n\n'
        'def Scope "Extra"\n{\n}\n'
    )
    out = tmp_path / "out.usda"
    animate_stage(char, [samples / "walk.bvh", short_walk], out)
    layer = Sdf.Layer.FindOrOpen(str(out))
    assert len(layer.subLayerPaths) == 1 and not layer.GetPrimAtPath("/Humanoid").referenceList.prependedItems
    stage = Usd.Stage.Open(str(out))
    root, skel = stage.GetPrimAtPath("/Humanoid"), stage.GetPrimAtPath("/Humanoid/Skeleton")
    vset = root.GetVariantSets().GetVariantSet(VARIANT_SET)
    times = [Usd.TimeCode(t) for t in range(72)]
    computed = {}
    for name in ("walk", "short"):
        vset.SetVariantSelection(name)
        computed[name] = np.array(
            [
                [UsdGeom.Boundable.ComputeExtentFromPlugins(UsdGeom.Boundable(p), t) for t in times]
                for p in (skel, root)
            ],
            dtype=np.float64,
        )
    authored = np.array([[UsdGeom.Boundable(p).GetExtentAttr().Get(t) for t in times] for p in (skel, root)])
    union = np.stack(
        [
            np.minimum(computed["walk"][..., 0, :], computed["short"][..., 0, :]),
            np.maximum(computed["walk"][..., 1, :], computed["short"][..., 1, :]),
        ],
        axis=-2,
    )
    np.testing.assert_array_equal(authored, union)
    assert np.abs(computed["walk"][:, 40:] - computed["short"][:, 40:]).max() > 10.0
