"""The quality gate: its measures on hand-made cases, its verdict on real fits (against independent
measures written here), the validation rule on a stage with an injected spike, and the CLI's levels."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import ndimage

from charanim_usd.checks.quality import (
    DEFAULT_LEVELS,
    Threshold,
    drawing_coverage,
    outside_distances,
    parse_gate,
    unique_edges,
)
from charanim_usd.checks.validate import validate_stage
from charanim_usd.cli import main
from charanim_usd.core.raster import fill_polygon
from charanim_usd.errors import CharanimError, PoorFitError
from charanim_usd.fit.pipeline import template_arrays
from charanim_usd.layers.fit import fit_character
from charanim_usd.schemas.tokens import FIT_VERDICT


def test_threshold_levels_by_hand():
    above = Threshold(1.0, 2.0, "above")
    assert [above.level(v) for v in (0.5, 1.0, 1.5, 2.0, 2.5, float("nan"))] == [
        "pass",
        "pass",
        "warn",
        "warn",
        "fail",
        "fail",
    ]
    below = Threshold(0.9, 0.5, "below")
    assert [below.level(v) for v in (0.95, 0.7, 0.4)] == ["pass", "warn", "fail"]
    rng = Threshold((0.5, 2.0), (0.3, 3.0), "outside")
    assert [rng.level(v) for v in (1.0, 0.4, 2.5, 0.2, 3.5)] == ["pass", "warn", "warn", "fail", "fail"]


def test_parse_gate_overrides_and_refusals():
    levels = parse_gate(["longestEdge=0.3:0.5", "depthRatio=0.4-2.5:0.2-4"])
    assert (levels["longestEdge"].warn, levels["longestEdge"].fail) == (0.3, 0.5)
    assert levels["depthRatio"].warn == (0.4, 2.5) and levels["depthRatio"].fail == (0.2, 4.0)
    assert levels["silhouetteIoU"] == DEFAULT_LEVELS["silhouetteIoU"]
    for bad in ("nosuch=1:2", "longestEdge=a:b", "longestEdge", "depthRatio=1:2"):
        with pytest.raises(CharanimError, match="--gate"):
            parse_gate([bad])


def test_outside_distances_by_hand():
    mask = np.zeros((20, 30), dtype=bool)
    mask[5:15, 10:20] = True  # pixel centres x 10.5..19.5, y 5.5..14.5
    p2s = np.array([[2.0, 0.0, 0.0], [0.0, -2.0, 0.0], [0.0, 40.0, 1.0]])  # 2 units per pixel, y up
    px = np.array([[15.5, 10.5], [25.5, 10.5], [15.5, 2.5], [45.5, 10.5]])  # inside, 6 right, 3 up, beyond
    xy = np.c_[px, np.ones(4)] @ p2s[:, :2]
    d = outside_distances(xy, mask, p2s)
    assert d[0] == 0.0
    assert d[1] == pytest.approx(2 * 6.0)
    assert d[2] == pytest.approx(2 * 3.0)
    # beyond the image (x = 45.5 > 30): distance to the image's edge plus the edge pixel's distance
    assert d[3] == pytest.approx(2 * (45.5 - 30.0 + (29 - 19)), abs=2.0)


def test_fill_polygon_matches_skimage():
    from skimage.draw import polygon2mask

    t = np.linspace(0, 2 * np.pi, 23, endpoint=False)
    r = 30 + 12 * np.cos(5 * t)
    pts = np.c_[50 + r * np.cos(t), 45 + r * np.sin(t)]
    ours = fill_polygon(pts, 100, 90)
    # skimage takes (row, col) with pixel centres at integers: shift ours' +0.5 centres
    theirs = polygon2mask((90, 100), np.c_[pts[:, 1] - 0.5, pts[:, 0] - 0.5])
    assert ours.sum() > 2000
    assert np.count_nonzero(ours != theirs) <= 0.01 * ours.sum()


def test_drawing_coverage_by_hand():
    mask = np.zeros((64, 64), dtype=bool)
    mask[:, :32] = True  # 2048 pixels
    # 128 samples, one per 4 x 4 block of the left half: with one cell per sample, cells of 4 pixels
    ys, xs = np.mgrid[0:64:4, 0:32:4]
    samples = np.c_[xs.ravel() + 1.0, ys.ravel() + 1.0]
    assert drawing_coverage(samples, mask, per_cell=1) == pytest.approx(1.0)
    # the same number of samples crowded into the top-left quarter of the silhouette
    crowded = np.c_[samples[:, 0] / 2, samples[:, 1] / 2]
    assert drawing_coverage(crowded, mask, per_cell=1) == pytest.approx(0.25)
    # one cell per 16 samples: cells of 16 x 16 pixels, 8 of them, every one sampled
    assert drawing_coverage(samples, mask) == pytest.approx(1.0)
    assert drawing_coverage(np.zeros((0, 2)), mask) == 0.0


def independent_figures(result):
    """Farthest vertex outside the silhouette (exact distance to the nearest inside pixel centre, by a
    k-d tree of the mask's rim pixels) and longest edge, both in heights, measured here without the
    gate's code."""
    from scipy.spatial import cKDTree

    front = result.front_points
    contour = result.contour
    inv = np.linalg.inv(contour.pixel_to_stage)
    px = front[:, :2] @ inv[:2, :2] + inv[2, :2]
    mask = np.asarray(contour.mask, dtype=bool)
    rim = np.argwhere(mask & ~ndimage.binary_erosion(mask))[:, ::-1] + 0.5
    h, w = mask.shape
    ix, iy = np.floor(px[:, 0]).astype(int), np.floor(px[:, 1]).astype(int)
    inside = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
    inside[inside] = mask[iy[inside], ix[inside]]
    d = np.where(inside, 0.0, cKDTree(rim).query(px)[0])
    scale = np.sqrt(abs(np.linalg.det(contour.pixel_to_stage[:2, :2])))
    height = np.ptp(contour.points[:, 1])
    outside = d.max() * scale / height
    _, faces, *_ = template_arrays(result.template)
    e = unique_edges(faces)
    longest = np.linalg.norm(front[e[:, 0]] - front[e[:, 1]], axis=1).max() / height
    return outside, longest


@pytest.mark.parametrize("template", ["bundled", "cesium"])
@pytest.mark.parametrize("name", ["char1", "char2"])
def test_real_drawings_pass_the_gate_and_are_clean(realdata, samples, template, name):
    tpl = (
        samples / "template_humanoid.usda" if template == "bundled" else realdata / "rigs" / "CesiumMan.usdz"
    )
    d = realdata / "images" / name
    result = fit_character(tpl, d / "texture.png", mask=d / "mask.png")
    assert result.quality["verdict"] == "pass", result.quality["worst"]  # no false alarm
    outside, longest = independent_figures(result)
    assert outside <= 0.05 and longest <= 0.25
    gate = result.quality["figures"]
    assert gate["outsideSilhouette"]["value"] == pytest.approx(outside, abs=0.004)
    assert gate["longestEdge"]["value"] == pytest.approx(longest, abs=1e-5)
    assert 0.6 <= gate["depthRatio"]["value"] <= 2.0


@pytest.fixture(scope="module")
def demo_fit(samples, tmp_path_factory):
    out = tmp_path_factory.mktemp("quality") / "fitted.usda"
    assert (
        main(
            [
                "fit",
                "-q",
                str(samples / "template_humanoid.usda"),
                str(samples / "character.png"),
                "-o",
                str(out),
            ]
        )
        == 0
    )
    return out


def test_demo_fit_passes_and_validates_clean(demo_fit):
    from pxr import Usd

    stage = Usd.Stage.Open(str(demo_fit))
    assert stage.GetPrimAtPath("/Humanoid").GetAttribute(FIT_VERDICT).Get() == "pass"
    report = validate_stage(str(demo_fit))
    assert not [f for f in report.findings if f.rule == "fit-quality" and f.severity != "info"]


def test_injected_spike_fails_validation_naming_the_vertex(demo_fit, tmp_path):
    from pxr import Sdf, Usd, UsdGeom

    stage = Usd.Stage.Open(str(demo_fit))
    points = np.array(
        UsdGeom.Mesh(stage.GetPrimAtPath("/Humanoid/Body")).GetPointsAttr().Get(), dtype=np.float64
    )
    height = np.ptp(points[:, 1])
    points[4321, 0] += 2.0 * height
    layer = Sdf.Layer.CreateNew(str(tmp_path / "spiked.usda"))
    layer.subLayerPaths.append(str(demo_fit))
    spiked = Usd.Stage.Open(layer)
    UsdGeom.Mesh(spiked.GetPrimAtPath("/Humanoid/Body")).GetPointsAttr().Set(
        points.astype(np.float32).tolist()
    )
    layer.Save()
    report = validate_stage(str(tmp_path / "spiked.usda"))
    errors = [f for f in report.findings if f.rule == "fit-quality" and f.severity == "error"]
    assert any(
        "outsideSilhouette" in f.message and "vertex 4321 of /Humanoid/Body" in f.message for f in errors
    )
    assert any("longestEdge" in f.message for f in errors)


def test_failed_gate_writes_nothing_and_keep_poor_fit_records_the_verdict(samples, tmp_path, capsys):
    out = tmp_path / "poor.usda"
    args = ["fit", str(samples / "template_humanoid.usda"), str(samples / "character.png"), "-o", str(out)]
    strict = ["--gate", "silhouetteIoU=0.9999:0.9998"]
    assert main([*args, *strict]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "silhouetteIoU" in err[0] and "--keep-poor-fit" in err[0]
    assert not out.exists() and not list(tmp_path.iterdir())
    assert main([*args, "-q", *strict, "--keep-poor-fit"]) == 0
    from pxr import Usd

    stage = Usd.Stage.Open(str(out))
    assert stage.GetPrimAtPath("/Humanoid").GetAttribute(FIT_VERDICT).Get() == "fail"
    report = validate_stage(str(out))
    assert any(
        "stored quality verdict is fail" in f.message for f in report.findings if f.severity == "error"
    )


def test_library_raises_poor_fit_error(samples):
    with pytest.raises(PoorFitError, match="turnedOver|silhouetteIoU"):
        fit_character(
            samples / "template_humanoid.usda",
            samples / "character.png",
            gate=parse_gate(["silhouetteIoU=0.9999:0.9998"]),
        )
    assert json.dumps(DEFAULT_LEVELS["longestEdge"].fail)


def test_usd_warnings_are_one_charanim_line(tmp_path, capfd):
    stage = tmp_path / "sub.usda"
    stage.write_text('#usda 1.0\n(\n    subLayers = [@missing_layer.usda@]\n)\ndef Xform "A" {}\n')
    assert main(["info", str(stage)]) == 0
    err = capfd.readouterr().err.splitlines()
    assert not [line for line in err if line.startswith("Warning: in")]
    (line,) = [line for line in err if "missing_layer.usda" in line]
    assert line.startswith("charanim: warning: USD: Could not load sublayer") and "<0x" not in line
    assert main(["info", str(stage), "-q"]) == 0
    assert capfd.readouterr().err == ""


def test_unknown_annotation_names_are_reported(realdata, tmp_path, caplog):
    import yaml

    cfg = yaml.safe_load((realdata / "images" / "char1" / "char_cfg.yaml").read_text())
    cfg["skeleton"].append({"loc": [10, 10], "name": "tail_tip", "parent": "hip"})
    path = tmp_path / "char_cfg.yaml"
    path.write_text(yaml.safe_dump(cfg))
    from charanim_usd.fit.annotations import annotation_roles
    from charanim_usd.io.annotations import read_annotations

    with caplog.at_level("WARNING", logger="charanim_usd"):
        roles = annotation_roles(read_annotations(path), lambda p: p)
    assert "tail_tip" not in roles and "head" in roles
    (record,) = [r for r in caplog.records if "tail_tip" in r.getMessage()]
    assert str(path) in record.getMessage()


@pytest.fixture(scope="module")
def demo_run(samples, tmp_path_factory):
    from charanim_usd.layers.run import run_pipeline

    out = tmp_path_factory.mktemp("run") / "out"
    run_pipeline(
        samples / "template_humanoid.usda",
        samples / "character.png",
        [samples / "walk.bvh"],
        out,
        resolution=256,
        preview=False,
        verify_frames="3",
    )
    return out


def test_run_report_names_files_inside_the_output_folder(demo_run):
    text = (demo_run / "report.json").read_text()
    assert ".out.run-" not in text
    report = json.loads(text)
    assert (demo_run / report["texture"]["texture"]).is_file() and (
        demo_run / report["texture"]["stage"]
    ).is_file()
    assert report["quality"]["verdict"] == "pass"
    assert {"textureCoverage", "animatedLongestEdge", "animatedEdgeGrowth"} <= set(
        report["quality"]["figures"]
    )


def test_validate_recomputes_texture_coverage_from_the_uvs(demo_run, tmp_path):
    from pxr import Sdf, Usd, UsdGeom

    root = demo_run / "character.usda"
    assert not [f for f in validate_stage(str(root)).findings if f.rule == "fit-quality"]
    # squeeze the atlas of every triangle but the first thousand into one corner of the texture
    layer = Sdf.Layer.CreateNew(str(tmp_path / "squeezed.usda"))
    layer.subLayerPaths.append(str(root))
    stage = Usd.Stage.Open(layer)
    pv = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/Humanoid/Body")).GetPrimvar("st")
    st = np.array(pv.Get(), dtype=np.float64)
    st[1000:] = st[1000:] * 0.01
    pv.Set(st.astype(np.float32).tolist())
    layer.Save()
    found = [f for f in validate_stage(str(tmp_path / "squeezed.usda")).findings if f.rule == "fit-quality"]
    assert any("textureCoverage" in f.message and f.severity == "error" for f in found), found


@pytest.fixture(scope="module")
def hard_cases(tmp_path_factory):
    from charanim_usd.tools.hard_cases import write_cases

    return write_cases(tmp_path_factory.mktemp("hard"))


REFUSED = {"quadruped": "legs", "blob": "blob", "two_figures": "several figures"}


@pytest.mark.parametrize("name", ["quadruped", "blob", "two_figures"])
def test_other_kinds_of_figure_are_refused_before_fitting(samples, hard_cases, tmp_path, capsys, name):
    out = tmp_path / "fit.usda"
    args = ["fit", str(samples / "template_humanoid.usda"), str(hard_cases[name]), "-o", str(out)]
    assert main(args) == 1
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert REFUSED[name] in line and "--force" in line and str(hard_cases[name]) in line
    assert not out.exists()


def test_force_fits_a_refused_drawing_and_the_gate_still_judges_it(samples, hard_cases):
    result = fit_character(
        samples / "template_humanoid.usda", hard_cases["quadruped"], force=True, keep_poor_fit=True
    )
    assert result.quality["verdict"] in ("pass", "warn", "fail")


@pytest.mark.parametrize(
    "template,name",
    [
        ("bundled", n)
        for n in ("tpose", "arms_down", "arms_raised", "legs_apart", "stick_raised", "stick_tpose")
    ]
    + [("cesium", "arms_raised"), ("cesium", "stick_raised")],
)
def test_no_hard_case_is_reported_fine_and_broken(realdata, samples, hard_cases, tmp_path, template, name):
    """Each drawing either passes the gate and is clean by the independent measures, or the gate says
    it is broken (fail, or warn: which makes `validate --strict` fail)."""
    tpl = (
        samples / "template_humanoid.usda" if template == "bundled" else realdata / "rigs" / "CesiumMan.usdz"
    )
    out = tmp_path / "fit.usda"
    result = fit_character(tpl, hard_cases[name], out, keep_poor_fit=True)
    outside, longest = independent_figures(result)
    depth = result.quality["figures"]["depthRatio"]["value"]
    clean = outside <= 0.05 and longest <= 0.25 and 0.5 <= depth <= 2.0
    # the fit-quality rule's findings (CesiumMan's own material fails another rule until textured)
    found = [f for f in validate_stage(str(out)).findings if f.rule == "fit-quality" and f.severity != "info"]
    if result.quality["verdict"] == "pass":
        assert clean, (outside, longest, depth)
        assert found == []
    else:
        assert found, "a poor fit must make validate --strict fail"


def test_extra_arms_are_named_and_a_single_extra_part_is_not(realdata):
    cesium = realdata / "rigs" / "CesiumMan.usdz"
    d = realdata / "images"
    five = fit_character(
        cesium, d / "char5" / "texture.png", mask=d / "char5" / "mask.png", keep_poor_fit=True
    )
    extra = five.quality["figures"]["extraParts"]
    assert extra["value"] >= 4 and extra["level"] == "warn"
    assert extra["where"].count("pixel (") >= 4 and len(extra["tips"]) == extra["value"]
    two = fit_character(cesium, d / "char2" / "texture.png", mask=d / "char2" / "mask.png")
    assert two.quality["figures"]["extraParts"]["value"] <= 1  # a pigtail
    assert two.quality["figures"]["extraParts"]["level"] == "pass"


def test_uncovered_parts_of_a_mesh_with_holes(samples):
    """A third of the triangles kept: the silhouette gets holes, named by where they are; the fit's own
    IoU raster and a fresh raster give the same parts."""
    from charanim_usd.checks.quality import uncovered_parts
    from charanim_usd.fit.pipeline import silhouette_coverage

    result = fit_character(samples / "template_humanoid.usda", samples / "character.png")
    assert result.quality["figures"]["uncoveredDrawing"]["value"] == 0.0
    _, faces, *_ = template_arrays(result.template)
    holes = faces[::3]
    xy, contour = result.front_points[:, :2], result.contour
    fresh = uncovered_parts(xy, holes, contour.mask, contour.pixel_to_stage)
    _, covered = silhouette_coverage(xy, holes, contour)
    reused = uncovered_parts(xy, holes, contour.mask, contour.pixel_to_stage, covered=covered)
    assert fresh[0] > 0 and fresh == reused
    h, w = contour.mask.shape
    assert all(0 <= x < w and 0 <= y < h and contour.mask[int(y), int(x)] for x, y, _ in fresh[1])
