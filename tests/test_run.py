"""``charanim demo`` / ``charanim run``: the layered output, its validity (charanim's validator, the rules
of NVIDIA's asset validator re-checked with pxr), redoing one layer, atomic failure, the backdrop."""

from __future__ import annotations

import shutil
import subprocess
import sys

import numpy as np
import pytest

import charanim_usd  # noqa: F401  (registers its USD schemas before pxr's schema registry is built)
from charanim_usd.errors import BVHParseError
from extents_check import check_animated_extents

TEMPLATE_LAYERS = ("template_humanoid.usda", "template_humanoid.usdc")


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """One in-process ``charanim demo`` (texture 512, no preview); its output folder."""
    from charanim_usd.cli import main

    out = tmp_path_factory.mktemp("demo") / "out"
    assert main(["demo", "-o", str(out), "-q", "--resolution", "512", "--no-preview"]) == 0
    return out


@pytest.fixture(scope="module")
def stage(demo):
    from pxr import Usd

    return Usd.Stage.Open(str(demo / "character.usda"))


def _real(layer):
    from pathlib import Path

    return Path(layer.realPath).resolve()


# ------------------------------------------------------------------------------------------ layout


def test_layered_files_and_formats(demo):
    from pxr import Sdf

    from charanim_usd.layers.run import LAYERS

    names = {p.name for p in demo.iterdir()}
    assert {"character.usda", "material_texture.png", "report.json", *LAYERS.values()} <= names
    assert not any(n.startswith(".") for n in names)  # no temporary file left behind
    for name in LAYERS.values():
        assert name.endswith(".usdc")
        assert (demo / name).read_bytes()[:8] == b"PXR-USDC"
        assert Sdf.Layer.FindOrOpen(str(demo / name)).GetFileFormat().formatId == "usdc"
    root = (demo / "character.usda").read_text()
    # a small text layer: metadata, the sublayer and the quality verdict (its JSON names where each
    # figure was measured, so its length varies from fit to fit)
    assert root.startswith("#usda 1.0") and len(root) < 4000


def test_layer_stack_is_root_animation_material_fit_template(stage, demo, samples):
    stack = [_real(layer) for layer in stage.GetLayerStack(includeSessionLayers=False)]
    expected = [demo / n for n in ("character.usda", "animation.usdc", "material.usdc", "fit.usdc")]
    # the template localized into the output folder, byte for byte the bundled one
    expected += [demo / "template" / n for n in TEMPLATE_LAYERS]
    for name in TEMPLATE_LAYERS:
        assert (demo / "template" / name).read_bytes() == (samples / name).read_bytes()
    assert stack == [p.resolve() for p in expected]
    # each layer sublayers exactly the one below it
    layers = stage.GetLayerStack(includeSessionLayers=False)
    for upper, lower in zip(layers, layers[1:]):
        assert len(upper.subLayerPaths) == 1
        assert _real(type(upper).FindOrOpenRelativeToLayer(upper, upper.subLayerPaths[0])) == _real(lower)


def test_no_text_layer_holds_big_arrays_or_many_samples(stage):
    """NVIDIA's UsdAsciiPerformanceChecker, re-checked: text layers have no array > 64, no > 4 samples."""
    from pxr import Sdf

    usda = Sdf.FileFormat.FindById("usda")
    text = [
        layer for layer in stage.GetLayerStack(includeSessionLayers=False) if layer.GetFileFormat() == usda
    ]
    assert [_real(layer).name for layer in text] == ["character.usda", "template_humanoid.usda"]
    for layer in text:
        long = []

        def visit(path, layer=layer, long=long):
            if not path.IsPropertyPath():
                return
            spec = layer.GetPropertyAtPath(path)
            if layer.GetNumTimeSamplesForPath(path) > 4:
                long.append(str(path))
            elif isinstance(spec, Sdf.AttributeSpec) and spec.typeName.isArray:
                values = [spec.default] + [
                    layer.QueryTimeSample(path, t) for t in layer.ListTimeSamplesForPath(path)
                ]
                if any(v is not None and v != Sdf.ValueBlock() and len(v) > 64 for v in values):
                    long.append(str(path))

        layer.Traverse(Sdf.Path.absoluteRootPath, visit)
        assert long == [], layer.identifier


# ------------------------------------------------------------------------------------------ validity


def test_charanim_validator_strict_is_clean(stage):
    from charanim_usd.checks.validate import validate_stage

    report = validate_stage(stage)
    assert [f.message for f in report.errors] == []
    assert [f.message for f in report.warnings] == []
    assert report.ok(strict=True)


def test_skinning_verifies(demo):
    from charanim_usd.checks.verify import verify_stage

    check = verify_stage(demo / "character.usda")
    assert check.ok, check.format()


def test_animated_extents_are_what_usd_computes(stage):
    """NVIDIA's ExtentsChecker, re-checked: at every joint-transform sample of the bound animation, the
    authored Skeleton and SkelRoot extents equal ComputeExtentFromPlugins (to 1e-10), and extentsHint
    equals ModelAPI.ComputeExtentsHint."""
    extents = check_animated_extents(stage, "/Humanoid", "/Humanoid/Skeleton")
    assert len(extents) == 72
    # the character walks along +Z, so its bound moves: the extents really are animated
    assert np.ptp(np.array(extents)[:, 1, 2]) > 50.0


def test_static_extents_and_normals_of_the_fit(stage, samples):
    """Every Boundable's extent is ComputeExtentFromPlugins; the fitted mesh's normals are fresh
    area-weighted vertex normals of its fitted points, outward."""
    import pymeshlab
    from pxr import Usd, UsdGeom

    from charanim_usd.usd.template import read_template

    for prim in Usd.PrimRange(stage.GetDefaultPrim()):
        if prim.IsA(UsdGeom.Gprim):
            b = UsdGeom.Boundable(prim)
            np.testing.assert_allclose(
                np.array(b.GetExtentAttr().Get()),
                np.array(UsdGeom.Boundable.ComputeExtentFromPlugins(b, Usd.TimeCode.Default())),
                rtol=0,
                atol=1e-10,
                err_msg=str(prim.GetPath()),
            )
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Humanoid/Body"))
    assert mesh.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.none
    assert mesh.GetNormalsInterpolation() == UsdGeom.Tokens.vertex
    assert not UsdGeom.PrimvarsAPI(mesh).GetPrimvar("normals").HasAuthoredValue()
    normals = np.array(mesh.GetNormalsAttr().Get(), dtype=np.float64)
    points = np.array(mesh.GetPointsAttr().Get(), dtype=np.float64)
    faces = read_template(stage.GetRootLayer().realPath).meshes[0].faces
    assert normals.shape == points.shape
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)
    # cross-check: pymeshlab's area-weighted vertex normals of the same points and triangles
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(points, faces.astype(np.int32)))
    ms.compute_normal_per_vertex(weightmode="By Area")
    ref = ms.current_mesh().vertex_normal_matrix()
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    assert np.einsum("ij,ij->i", normals, ref).min() > 1 - 1e-5
    # outward: the normals point away from the centre on average
    centred = points - points.mean(axis=0)
    assert np.einsum("ij,ij->i", normals, centred).mean() > 0
    # fresh: not the template's (the fit reshaped the body)
    template = Usd.Stage.Open(str(samples / "template_humanoid.usda"))
    old = np.array(
        UsdGeom.Mesh(template.GetPrimAtPath("/Humanoid/Body")).GetNormalsAttr().Get(), dtype=np.float64
    )
    assert np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", old, normals), -1, 1))).max() > 30.0


def test_vertex_normals_hand_case():
    """Unit tetrahedron (origin and the three axis points, outward counter-clockwise faces)."""
    from charanim_usd.usd.fit_prims import vertex_normals

    p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [5, 5, 5]], dtype=float)  # 4 is unused
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    n = vertex_normals(p, f)
    np.testing.assert_allclose(n[0], -np.ones(3) / np.sqrt(3), atol=1e-7)
    # vertex 1: faces -z (area 1/2), -y (1/2) and the slanted one (sqrt(3)/2, normal (1,1,1)/sqrt(3))
    s = np.array([0.0, -1.0, -1.0]) + np.ones(3)
    np.testing.assert_allclose(n[1], s / np.linalg.norm(s), atol=1e-7)
    np.testing.assert_array_equal(n[4], 0.0)
    np.testing.assert_array_equal(vertex_normals(p, f, left_handed=True), -n)


# ------------------------------------------------------------------------------------- redo, failure


def test_redo_the_material_layer_alone(demo, tmp_path_factory):
    from pxr import Usd

    from charanim_usd.checks.verify import verify_stage
    from charanim_usd.layers.material import texture_character
    from charanim_usd.checks.validate import validate_stage

    redo = demo.parent / (demo.name + "-redo")  # a sibling, at the same depth: relative paths stay right
    shutil.copytree(demo, redo)
    before = (redo / "material_texture.png").read_bytes()
    texture_character(redo / "fit.usdc", redo / "material.usdc", resolution=256)
    assert (redo / "material_texture.png").read_bytes() != before  # really rewritten (256, not 512)
    stage = Usd.Stage.Open(str(redo / "character.usda"))
    assert stage.GetPrimAtPath("/Humanoid/Body").IsValid()
    assert verify_stage(stage).ok
    assert validate_stage(stage).ok(strict=True)


def test_a_failing_run_leaves_nothing(tmp_path, samples):
    from charanim_usd.layers.run import run_pipeline

    inputs = tmp_path / "inputs"
    inputs.mkdir()
    bad = inputs / "bad.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")  # truncated: refused before any step runs
    out = tmp_path / "out"
    with pytest.raises(BVHParseError, match="bad.bvh"):
        run_pipeline(
            samples / "template_humanoid.usda",
            samples / "character.png",
            [bad],
            out,
            resolution=128,
            preview=False,
        )
    assert not out.exists() or list(out.iterdir()) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["inputs"]  # no scratch folder beside it


def test_a_run_failing_at_its_last_step_leaves_nothing(tmp_path, samples):
    """Every layer is written, then the verification fails (a zero tolerance): nothing lands."""
    from charanim_usd.errors import CharanimError
    from charanim_usd.layers.run import run_pipeline

    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("a file of the user's")
    with pytest.raises(CharanimError, match="verification failed"):
        run_pipeline(
            samples / "template_humanoid.usda",
            samples / "character.png",
            [samples / "walk.bvh"],
            out,
            resolution=64,
            preview=False,
            tolerance=0.0,
            frame_range="0:4",
        )
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no scratch folder beside it


# ------------------------------------------------------------------------------------------ backdrop


def test_alpha_cut_drawing_gets_no_backdrop(demo, stage):
    import json

    from charanim_usd.layers.material import BACKDROP_NAME

    report = json.loads((demo / "report.json").read_text())
    assert report["texture"]["backdrop"] is None and report["texture"]["backdropPrim"] is None
    assert not list(demo.glob("*backdrop*"))
    assert not any(p.GetName() == BACKDROP_NAME for p in stage.Traverse())


def test_drawing_with_a_background_gets_the_backdrop_card(realdata, samples, tmp_path):
    from pxr import Usd, UsdGeom

    from charanim_usd.layers.run import run_pipeline
    from charanim_usd.checks.validate import validate_stage

    char = realdata / "images" / "char1"
    result = run_pipeline(
        samples / "template_humanoid.usda",
        char / "texture.png",
        [samples / "walk.bvh"],
        tmp_path / "out",
        mask=char / "mask.png",
        resolution=256,
        preview=False,
    )
    prim_path = result.report["texture"]["backdropPrim"]
    assert prim_path and (tmp_path / "out" / "material_backdrop.png").is_file()
    stage = Usd.Stage.Open(str(result.root))
    card = UsdGeom.Mesh(stage.GetPrimAtPath(prim_path))
    points = np.array(card.GetPointsAttr().Get(), dtype=np.float64)
    counts, idx = list(card.GetFaceVertexCountsAttr().Get()), list(card.GetFaceVertexIndicesAttr().Get())
    assert counts == [4] and len(points) == 4
    # its normals (NVIDIA's NormalsExistChecker): the quad's own, toward the viewer (+Z, front view)
    normals = np.array(card.GetNormalsAttr().Get(), dtype=np.float64)
    a, b, c = points[idx[0]], points[idx[1]], points[idx[2]]
    face = np.cross(b - a, c - a)
    np.testing.assert_allclose(normals, np.tile(face / np.linalg.norm(face), (4, 1)), atol=1e-6)
    assert normals[0, 2] > 0.99
    report = validate_stage(stage)
    assert report.errors == [] and report.warnings == []


# -------------------------------------------------------------------------------------- variants


def test_several_motions_each_variant_has_its_own_bounds(demo, samples, short_walk):
    """With a motion variant set, each variant's authored bounds are its own motion's, exactly what USD
    computes with that variant selected (not a union of the motions), at every time code: the
    character comes in by reference, so the variants' bounds are stronger than its static ones."""
    from pxr import Sdf, Usd, UsdGeom

    from charanim_usd.layers.animation import animate_stage

    out = demo / "two_motions.usdc"
    try:
        animate_stage(demo / "material.usdc", [samples / "walk.bvh", short_walk], out)
        layer = Sdf.Layer.FindOrOpen(str(out))
        (ref,) = layer.GetPrimAtPath("/Humanoid").referenceList.prependedItems
        assert ref.assetPath == "./material.usdc"
        stage = Usd.Stage.Open(str(out))
        assert not stage.GetCompositionErrors()
        root, skel = stage.GetDefaultPrim(), stage.GetPrimAtPath("/Humanoid/Skeleton")
        vset = root.GetVariantSets().GetVariantSet("motion")
        assert vset.GetVariantNames() == ["short", "walk"] and vset.GetVariantSelection() == "walk"
        times = [Usd.TimeCode(t) for t in range(72)]
        computed, authored = {}, {}
        for name in ("walk", "short"):
            vset.SetVariantSelection(name)
            computed[name], authored[name] = (
                np.array(
                    [[f(UsdGeom.Boundable(p), t) for t in times] for p in (skel, root)], dtype=np.float64
                )
                for f in (UsdGeom.Boundable.ComputeExtentFromPlugins, lambda b, t: b.GetExtentAttr().Get(t))
            )
            # the short motion's samples stop at 19 and hold its last pose, as its animation does
            assert UsdGeom.Boundable(skel).GetExtentAttr().GetTimeSamples()[-1] == (
                71 if name == "walk" else 19
            )
            np.testing.assert_array_equal(authored[name], computed[name])
        assert np.abs(computed["walk"][:, 40:] - computed["short"][:, 40:]).max() > 10.0
    finally:
        out.unlink(missing_ok=True)


# ------------------------------------------------------------------------------------------ subprocess


def test_python_m_demo_exits_zero(tmp_path):
    out = tmp_path / "demo"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "charanim_usd",
            "demo",
            "-o",
            str(out),
            "-q",
            "--resolution",
            "256",
            "--no-preview",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert (out / "character.usda").is_file() and (out / "animation.usdc").is_file()


def _snake_bvh(joints: int = 6) -> str:
    """A hips joint and a chain of ``joints`` segments: a skeleton with no limbs."""
    text, close = (
        "HIERARCHY\nROOT Hips\n{\n  OFFSET 0 10 0\n  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n",
        "}\n",
    )
    for k in range(joints):
        text += f"JOINT Seg{k}\n{{\n  OFFSET 0 0 -2\n  CHANNELS 3 Zrotation Xrotation Yrotation\n"
        close = "}\n" + close
    text += "End Site\n{\n  OFFSET 0 0 -1\n}\n" + close
    return text + "MOTION\nFrames: 2\nFrame Time: 0.1\n" + ("0 10 0 0 0 0" + " 0 5 0" * joints + "\n") * 2


def test_a_motion_that_leaves_the_body_undriven_fails_before_the_fit(tmp_path, samples, capsys):
    """A limbless skeleton maps a handful of the template's 25 joints: `run` refuses it at once,
    naming the file, with nothing written (the fit would take seconds, the result a rest pose)."""
    from charanim_usd.cli import main

    snake = tmp_path / "snake.bvh"
    snake.write_text(_snake_bvh())
    out = tmp_path / "out"
    code = main(
        [
            "run",
            str(samples / "template_humanoid.usda"),
            str(samples / "character.png"),
            str(snake),
            "-o",
            str(out),
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1, err
    assert "snake.bvh: maps " in err[0] and "of the target's 25 body joints" in err[0] and "--map" in err[0]
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["snake.bvh"]


@pytest.mark.parametrize("target", ["template", "CesiumMan"])
def test_every_shared_humanoid_motion_drives_the_body(realdata, samples, target):
    from charanim_usd.layers.preflight import preflight_motions

    path = (
        samples / "template_humanoid.usda" if target == "template" else realdata / "rigs" / "CesiumMan.usdz"
    )
    from test_retarget_variants import HUMANOIDS

    for name in HUMANOIDS:  # the shared files with a body (usdbvhanim_minimal.bvh has 2 joints)
        preflight_motions(path, [realdata / "bvh" / name])
