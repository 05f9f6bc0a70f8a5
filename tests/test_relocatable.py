"""Self-contained output folders and one root stage per motion (``charanim run``/``demo``).

The template (and every layer and asset it composes) is localized into ``OUTDIR/template/`` and the
drawing into ``OUTDIR/drawing/``: the folder, copied or moved, opens with every layer and asset
resolving inside it. ``--reference-template`` keeps the relative reference to the template instead.
With several motions, ``character.<motion>.usda`` selects each motion and carries its time range.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

import charanim_usd  # noqa: F401  (registers the schemas before pxr's registry is built)
from charanim_usd.errors import CharanimError
from charanim_usd.usd.localize import dependencies_outside, localize_template

TEMPLATE = ("template_humanoid.usda", "template_humanoid.usdc")
RUN_OPTIONS = ["-q", "--resolution", "64", "--no-preview", "--verify-frames", "3"]


def _run(samples, motions, out, *extra) -> Path:
    from charanim_usd.cli import main

    args = ["run", str(samples / "template_humanoid.usda"), str(samples / "character.png")]
    assert main([*args, *map(str, motions), "-o", str(out), *RUN_OPTIONS, *extra]) == 0
    return out


@pytest.fixture(scope="module")
def two_motions(tmp_path_factory, samples):
    """A run with walk.bvh and its first 20 frames into a folder whose parents do not exist yet."""
    tmp = tmp_path_factory.mktemp("relocatable")
    header, motion = (samples / "walk.bvh").read_text().split("MOTION\n")
    lines = motion.splitlines()
    short = tmp / "inputs" / "short.bvh"
    short.parent.mkdir()
    short.write_text(header + "MOTION\nFrames: 20\n" + lines[1] + "\n" + "\n".join(lines[2:22]) + "\n")
    return _run(samples, [samples / "walk.bvh", short], tmp / "not" / "yet" / "out")


def _open(path):
    from pxr import Usd

    stage = Usd.Stage.Open(str(path))
    assert not stage.GetCompositionErrors(), stage.GetCompositionErrors()
    return stage


def test_output_folder_holds_the_template_and_the_drawing(two_motions, samples):
    assert sorted(p.name for p in (two_motions / "template").iterdir()) == [
        "template_humanoid.usda",
        "template_humanoid.usdc",
    ]
    for name in ("template_humanoid.usda", "template_humanoid.usdc"):
        assert (two_motions / "template" / name).read_bytes() == (samples / name).read_bytes()
    assert (two_motions / "drawing" / "character.png").read_bytes() == (
        samples / "character.png"
    ).read_bytes()
    for name in ("character.usda", "character.walk.usda", "character.short.usda"):
        assert dependencies_outside(two_motions / name, two_motions) == [], name


def test_moved_folder_opens_whole_and_skins_the_same(two_motions, tmp_path):
    """Copied to a folder at another depth, then the original removed: the same points at every
    frame checked, every layer resolving inside the copy."""
    from charanim_usd.checks.verify import verify_stage

    before = _open(two_motions / "character.usda")
    points_before = np.array(before.GetPrimAtPath("/Humanoid/Body").GetAttribute("points").Get())
    moved = tmp_path / "a" / "b" / "c" / "copy"
    shutil.copytree(two_motions, moved)
    stash = two_motions.with_name("stash")
    two_motions.rename(stash)  # the original is gone while the copy opens
    try:
        stage = _open(moved / "character.usda")
        layers = [Path(layer.realPath).resolve() for layer in stage.GetUsedLayers() if layer.realPath]
        assert all(p.is_relative_to(moved.resolve()) for p in layers), layers
        # root, animation, material (referenced: two motions), fit, the template's two layers
        assert sorted(p.name for p in layers) == sorted(
            ["character.usda", "animation.usdc", "material.usdc", "fit.usdc", *TEMPLATE]
        )
        points = np.array(stage.GetPrimAtPath("/Humanoid/Body").GetAttribute("points").Get())
        np.testing.assert_array_equal(points, points_before)
        assert verify_stage(stage, frames="3").ok
        assert dependencies_outside(moved / "character.usda", moved) == []
    finally:
        stash.rename(two_motions)


def test_one_root_stage_per_motion(two_motions):
    """Each per-motion stage selects its variant, has its motion's time range, the same frame rate
    and bounds that are that motion's (the variant's)."""
    from pxr import UsdGeom

    root = _open(two_motions / "character.usda")
    assert (root.GetStartTimeCode(), root.GetEndTimeCode()) == (0.0, 71.0)
    ends = {}
    for name in ("walk", "short"):
        stage = _open(two_motions / f"character.{name}.usda")
        prim = stage.GetDefaultPrim()
        assert prim.GetVariantSets().GetVariantSet("motion").GetVariantSelection() == name
        assert stage.GetTimeCodesPerSecond() == stage.GetFramesPerSecond() == 30.0
        assert UsdGeom.GetStageUpAxis(stage) == "Y" and UsdGeom.GetStageMetersPerUnit(stage) == 0.01
        ends[name] = (stage.GetStartTimeCode(), stage.GetEndTimeCode())
        extent = UsdGeom.Boundable(prim).GetExtentAttr()
        assert extent.GetTimeSamples()[-1] == ends[name][1]
        # the bounds at the last frame are what USD computes there with this motion
        t = ends[name][1]
        computed = UsdGeom.Boundable.ComputeExtentFromPlugins(UsdGeom.Boundable(prim), t)
        np.testing.assert_allclose(np.array(extent.Get(t)), np.array(computed), atol=1e-4)
        text = (two_motions / f"character.{name}.usda").read_text()
        assert "@./character.usda@" in text and len(text) < 1000
    assert ends == {"walk": (0.0, 71.0), "short": (0.0, 19.0)}


def test_reference_template_keeps_the_relative_reference(samples, tmp_path):
    from pxr import Sdf

    out = _run(samples, [samples / "walk.bvh"], tmp_path / "ref", "--reference-template", "--range", "0:4")
    assert not (out / "template").exists() and not (out / "drawing").exists()
    fit = Sdf.Layer.FindOrOpen(str(out / "fit.usdc"))
    (sub,) = fit.subLayerPaths
    assert Path(fit.ComputeAbsolutePath(sub)).resolve() == (samples / "template_humanoid.usda").resolve()
    assert not (out / "character.walk.usda").exists()  # one motion: character.usda is its stage
    outside = dependencies_outside(out / "character.usda", out)
    assert str((samples / "template_humanoid.usda").resolve()) in outside


def test_usdz_and_its_per_motion_packages(two_motions, samples, tmp_path):
    """With --format usdz, each per-motion stage is a package of its own, whole when moved alone."""
    short = two_motions.parent.parent.parent / "inputs" / "short.bvh"
    out = _run(samples, [samples / "walk.bvh", short], tmp_path / "z", "--format", "usdz", "--range", "0:30")
    alone = tmp_path / "alone"
    alone.mkdir()
    for name in ("character.usdz", "character.walk.usdz", "character.short.usdz"):
        shutil.copy(out / name, alone / name)
    shutil.rmtree(out)
    for name, end in (
        ("character.usdz", 29.0),
        ("character.walk.usdz", 29.0),
        ("character.short.usdz", 19.0),
    ):
        stage = _open(alone / name)
        assert stage.GetPrimAtPath("/Humanoid/Body").GetAttribute("points").Get() is not None
        assert stage.GetEndTimeCode() == end
        assert dependencies_outside(alone / name, alone) == []


def test_localize_template_rewrites_paths_that_leave_its_folder(tmp_path):
    """A template whose sublayer lives beside its folder (``../shared/skel.usda``): the copy holds the
    sublayer too and resolves it inside the copy."""
    from pxr import Usd

    lib = tmp_path / "library"
    (lib / "shared").mkdir(parents=True)
    (lib / "chars").mkdir()
    (lib / "shared" / "skel.usda").write_text(
        '#usda 1.0\ndef Xform "Root"\n{\n    def Xform "FromShared"\n    {\n    }\n}\n'
    )
    (lib / "chars" / "hero.usda").write_text(
        '#usda 1.0\n(\n    subLayers = [@../shared/skel.usda@]\n)\ndef Xform "Root"\n{\n    def Xform "Own"\n    {\n    }\n}\n'
    )
    copy = localize_template(lib / "chars" / "hero.usda", tmp_path / "out" / "template")
    assert copy == tmp_path / "out" / "template" / "hero.usda"
    shutil.rmtree(lib)
    stage = Usd.Stage.Open(str(copy))
    assert stage.GetPrimAtPath("/Root/FromShared").IsValid() and stage.GetPrimAtPath("/Root/Own").IsValid()
    assert dependencies_outside(copy, tmp_path / "out") == []
    assert dependencies_outside(copy, tmp_path / "out" / "template" / "elsewhere") != []


def test_unreadable_template_layer_is_named(tmp_path):
    from charanim_usd.errors import StageReadError

    bad = tmp_path / "bad.usda"
    bad.write_text('#usda 1.0\ndef Xform "Root" { def }\n')
    with pytest.raises(StageReadError, match="bad.usda"):
        localize_template(bad, tmp_path / "out")


def test_output_under_a_file_is_refused(samples, tmp_path):
    from charanim_usd.layers.run import run_pipeline

    (tmp_path / "a_file").write_text("not a folder")
    with pytest.raises(CharanimError, match="exists and is not a folder"):
        run_pipeline(
            samples / "template_humanoid.usda",
            samples / "character.png",
            [samples / "walk.bvh"],
            tmp_path / "a_file" / "out",
            resolution=64,
            preview=False,
        )


def test_a_failed_run_removes_the_parents_it_made(samples, tmp_path):
    from charanim_usd.layers.run import run_pipeline

    with pytest.raises(CharanimError, match="verification failed"):
        run_pipeline(
            samples / "template_humanoid.usda",
            samples / "character.png",
            [samples / "walk.bvh"],
            tmp_path / "new" / "deeper" / "out",
            resolution=64,
            preview=False,
            tolerance=0.0,
            frame_range="0:4",
        )
    assert list(tmp_path.iterdir()) == []
