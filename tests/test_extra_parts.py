"""Drawings with more limbs than the template (fit/extra_parts.py): the parts found, cut off the
contour, fitted without folds, named by the quality gate and cut again identically from the stage."""

from __future__ import annotations

import numpy as np
import pytest

from charanim_usd.core.raster import fill_polygon, rasterize_triangles
from charanim_usd.core.geometry import transform_points_2d
from charanim_usd.errors import FitError
from charanim_usd.fit.extra_parts import cut_extra_parts, find_extra_parts, parts_from_json
from charanim_usd.fit.landmarks import joint_roles
from charanim_usd.fit.pipeline import _contour, _rest_view
from charanim_usd.io.image import read_image
from charanim_usd.layers.fit import fit_character
from charanim_usd.tools.hard_cases import CASES, write_cases
from charanim_usd.usd.template import read_template


def _capsule_ends(name, first, out: float = 1.0):
    """The far ends (k, 2) of the case's capsules from index ``first`` on, pixels, pushed out by
    ``out`` times their radius (1: where the outline ends; 0: where the skeleton ends)."""
    ends = []
    for x0, y0, x1, y1, r in CASES[name][1][first:]:
        d = np.array([x1 - x0, y1 - y0])
        ends.append(np.array([x1, y1]) + out * r * d / np.linalg.norm(d))
    return np.array(ends)


#: The extra limbs of each case: capsules from this index on (a T-posed figure has 5 capsules).
EXTRA_FROM = {"four_arms": 5, "six_arms_antennae": 5}


@pytest.fixture(scope="module")
def drawings(tmp_path_factory):
    return write_cases(tmp_path_factory.mktemp("extra"), ["tpose", "four_arms", "six_arms_antennae"])


@pytest.fixture(scope="module")
def bundled(samples):
    return read_template(samples / "template_humanoid.usda").normalized()


def _full_contour(template, path):
    front, faces, joints, loop = _rest_view(template, None)
    pixels, info = read_image(path)
    contour = _contour(pixels, info, None, None, front[loop, :2], None, 1.0)
    box = np.array([front[loop, :2].min(axis=0), front[loop, :2].max(axis=0)])
    roles = joint_roles(template.joint_names, template.parents)
    return contour, (front[:, :2], faces, joints[:, :2], roles), box


@pytest.mark.parametrize("name", ["four_arms", "six_arms_antennae"])
def test_the_extra_limbs_are_found_and_cut_at_their_base(bundled, drawings, name):
    contour, view, box = _full_contour(bundled, drawings[name])
    parts = find_extra_parts(contour, *view)
    truth = _capsule_ends(name, EXTRA_FROM[name], out=0.0)
    assert len(parts) == len(truth)
    tips = np.array([p.tip for p in parts])
    d = np.linalg.norm(tips[:, None] - truth[None], axis=2)
    # every extra limb's tip (its skeleton's end) found once, within 4 px of the drawn capsule's end
    assert sorted(np.argmin(d, axis=1).tolist()) == list(range(len(truth)))
    assert d.min(axis=1).max() <= 4.0
    cut = cut_extra_parts(contour, parts, box)
    w, h = contour.resolution
    mask = contour.mask
    # the cut silhouette is the drawing less the parts' regions; each region's area is its share
    for p in parts:
        n = len(contour.points_px)
        arc = (p.start + np.arange((p.end - p.start) % n + 1)) % n
        region = fill_polygon(contour.points_px[arc], w, h) & mask
        assert abs(region.sum() / mask.sum() - p.share) < 0.01
        assert not (cut.fit_mask & region).any()
    assert (cut.fit_mask <= mask).all() and cut.fit_mask.sum() < mask.sum()
    # the cut loop runs inside the drawing (chords across the limbs' bases), and still reaches the
    # ends of the template's own arms, legs and head (those capsules are the first five)
    inside = fill_polygon(cut.points_px, w, h)
    assert (inside & ~mask).sum() < 0.002 * mask.sum()
    own = _capsule_ends(name, 1)[:4]
    reach = np.linalg.norm(cut.points_px[None] - own[:, None], axis=2).min(axis=1)
    assert reach.max() <= 3.0
    # the loop keeps the contour's conventions: point 0 topmost, mapped by the new placement
    np.testing.assert_allclose(cut.points, transform_points_2d(cut.points_px, cut.pixel_to_stage))
    assert np.argmax(cut.points[:, 1]) == 0
    assert cut.points[:, 1].min() == pytest.approx(box[0, 1]) and cut.points[:, 1].max() == pytest.approx(
        box[1, 1]
    )


def test_a_figure_with_the_templates_limbs_has_no_extra_parts(bundled, drawings):
    contour, view, _ = _full_contour(bundled, drawings["tpose"])
    assert find_extra_parts(contour, *view) == ()


def test_stored_parts_are_checked():
    good = {"contour": [3, 40], "tipPx": [1.0, 2.0], "share": 0.1}
    assert parts_from_json([good], 100)[0].to_json() == good
    for bad in (
        {"contour": [3, 400], "tipPx": [1, 2], "share": 0.1},
        {"contour": [3]},
        "x",
        {"contour": [3, 3], "tipPx": [1, 2], "share": 0},
    ):
        with pytest.raises(FitError, match="extraParts"):
            parts_from_json([bad], 100, where="s.usda")
    with pytest.raises(FitError, match="must be a list"):
        parts_from_json({"contour": [1, 2]}, 100)


def _independent_iou(result, path):
    """IoU of the fitted front view against the drawing's alpha, rasterized here."""
    pixels, _ = read_image(path)
    mask = pixels[..., 3] > 0.5
    h, w = mask.shape
    px = transform_points_2d(result.front_points[:, :2], np.linalg.inv(result.contour.pixel_to_stage))
    faces = np.concatenate(
        [
            m.faces + o
            for m, o in zip(
                result.template.meshes, np.cumsum([0] + [len(m.points) for m in result.template.meshes])
            )
        ]
    )
    _, x, y, _ = rasterize_triangles(px[faces], w, h)
    covered = np.zeros_like(mask)
    covered[y, x] = True
    return (covered & mask).sum() / (covered | mask).sum()


@pytest.fixture(scope="module")
def four_arms_fit(bundled, drawings, tmp_path_factory):
    out = tmp_path_factory.mktemp("four_arms") / "fit.usda"
    return fit_character(bundled, drawings["four_arms"], out, keep_poor_fit=True), out


def test_extra_arms_are_fitted_without_folds_and_named(four_arms_fit, drawings):
    result, _ = four_arms_fit
    assert result.flipped == 0
    extra = result.quality["figures"]["extraParts"]
    assert extra["level"] == "warn" and extra["value"] == 2
    assert result.quality["verdict"] != "fail"
    truth = _capsule_ends("four_arms", 5, out=0.0)
    for tip in truth:
        assert f"pixel ({tip[0]:.0f}, {tip[1]:.0f})" in extra["where"] or any(
            np.hypot(*(np.array(p["tipPx"]) - tip)) <= 4 for p in extra["cut"]
        )
    assert "lower left" in extra["where"] and "lower right" in extra["where"]
    # the IoU is measured against the whole drawing: the uncovered arms count against it
    share = sum(p["share"] for p in extra["cut"])
    assert result.iou == pytest.approx(_independent_iou(result, drawings["four_arms"]), abs=1e-9)
    assert 1.0 - share - 0.03 <= result.iou <= 1.0 - 0.5 * share
    # the fit that did not cut folded: what the parameters record
    assert result.parameters["extraPartsUncut"]["flippedTriangles"] > 0
    assert result.quality["figures"]["outsideSilhouette"]["value"] <= 0.02


def test_the_stage_stores_the_cut_contour_and_refits_exactly(four_arms_fit, drawings):
    from charanim_usd.edit import EditSession
    from charanim_usd.usd.fit_prims import read_fit_prims

    result, out = four_arms_fit
    stored = read_fit_prims(out)
    np.testing.assert_array_equal(stored["contour_points_px"], result.contour.points_px.astype(np.float32))
    again = fit_character(result.template, drawings["four_arms"], from_stage=out, keep_poor_fit=True)
    np.testing.assert_array_equal(again.contour.points_px, result.contour.points_px)
    np.testing.assert_array_equal(again.contour.pixel_to_stage, result.contour.pixel_to_stage)
    tol = 1e-6 if result.parameters.get("poseAngles") else 1e-9
    np.testing.assert_allclose(again.front_points, result.front_points, atol=tol)
    assert again.parameters["extraParts"] == result.parameters["extraParts"]
    session = EditSession(out)
    np.testing.assert_array_equal(session.contour.points_px, result.contour.points_px)
    np.testing.assert_array_equal(session.contour.pixel_to_stage, result.contour.pixel_to_stage)


def test_the_validator_measures_against_the_whole_drawing(four_arms_fit):
    """The stored contour is the cut one; the validator adds the stored parts' outlines back, so
    its IoU (recomputed from the stage) is the fit's, against the whole drawing."""
    from pxr import Usd

    from charanim_usd.checks.context import RuleContext
    from charanim_usd.checks.rules_quality import stage_quality

    result, out = four_arms_fit
    stage = Usd.Stage.Open(str(out))
    root = stage.GetPrimAtPath(result.template.skel_root_path)
    quality, _ = stage_quality(str(out), root, RuleContext(stage, str(out), None, 1e-5))
    figures = quality.to_json()["figures"]
    assert figures["silhouetteIoU"]["value"] == pytest.approx(result.iou, abs=2e-3)
    assert figures["turnedOver"]["value"] == 0.0
