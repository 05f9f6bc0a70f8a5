"""Depth shape of a fit (charanim_usd.checks.depth): hand cases, and the targets measured on written
stages of the bundled demo drawing and a real drawing on both templates."""

from __future__ import annotations

import numpy as np
import pytest

from charanim_usd.checks.depth import depth_shape, side_fullness
from charanim_usd.checks.gate import dominant_joints
from charanim_usd.fit.landmarks import joint_roles
from charanim_usd.fit.pipeline import template_arrays
from charanim_usd.layers.fit import fit_character
from charanim_usd.usd.template import read_template


def box(x0, y0, w, h, d, n=4):
    g = np.linspace(0, 1, n)
    X, Y, Z = np.meshgrid(g, g, g, indexing="ij")
    return np.c_[x0 + w * (X.ravel() - 0.5), y0 + h * Y.ravel(), d * (Z.ravel() - 0.5)]


def test_hand_case_slab_head_and_body():
    # joint 0 at the origin, joint 1 (a leaf, the "head") above it: two parts of 64 points each
    joints = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    parents = np.array([-1, 0])
    dom = np.r_[np.zeros(64, dtype=int), np.ones(64, dtype=int)]
    template = np.vstack([box(0, 0, 1.0, 1.0, 0.5), box(0, 1, 1.0, 1.0, 1.0)])
    fitted = np.vstack([box(0, 0, 1.0, 1.0, 0.5), box(0, 1, 0.5, 1.0, 2.0)])  # a narrow, deep head
    s = depth_shape(fitted, template, dom, joints, joints, parents, head=1)
    assert s.parts == pytest.approx({0: 0.5, 1: 4.0})
    assert s.part_excess == pytest.approx(4.0 / 1.6) and s.worst_part == 1
    assert s.head == pytest.approx(4.0) and s.head_over_template == pytest.approx(4.0)
    assert s.body == pytest.approx((2.0 / 2.0) / (1.0 / 2.0))  # depth over height 1 against 0.5


def test_side_fullness_of_a_box_a_ball_and_a_diamond():
    g = np.linspace(-1, 1, 41)
    Y, Z = np.meshgrid(g, g, indexing="ij")
    square = np.c_[np.zeros(Y.size), Y.ravel(), Z.ravel()]
    assert side_fullness(square) == pytest.approx(1.0)
    t = np.linspace(0, 2 * np.pi, 2000, endpoint=False)
    ring = np.c_[np.zeros(2000), np.sin(t), np.cos(t)]
    # ten slices of a circle: the mean of each slice's widest chord over the diameter (0.86)
    y = np.linspace(-1, 1, 11)
    chords = [2 * np.sqrt(1 - min(a * a, b * b)) for a, b in zip(y, y[1:])]  # each slice's widest chord
    assert side_fullness(ring) == pytest.approx(np.mean(chords) / max(chords), abs=0.01)
    diamond = ring.copy()
    diamond[:, 2] = np.sign(ring[:, 2]) * (1 - np.abs(ring[:, 1]))  # |z| = 1 - |y|
    # each slice's extent is its widest, 2 (1 - |inner edge|): 0.4, 0.8, ... 2, 2, ... 0.4 over 2
    assert side_fullness(diamond) == pytest.approx(0.6, abs=0.01)


def test_a_part_the_template_makes_long_in_depth_is_judged_against_its_own_proportion():
    joints = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 1.0, 2.0]])  # 1 -> 2: a foot along z
    parents = np.array([-1, 0, 1])
    dom = np.ones(64, dtype=int)
    foot = box(0, 0, 0.4, 0.2, 1.0)  # 2.5 times as deep as wide (across the shin's direction: x)
    assert depth_shape(foot, foot, dom, joints, joints, parents).part_excess == pytest.approx(1.0)
    longer = box(0, 0, 0.4, 0.2, 1.5)
    assert depth_shape(longer, foot, dom, joints, joints, parents).part_excess == pytest.approx(1.5)


CASES = [("bundled", "demo"), ("cesium", "demo"), ("cesium", "char1")]


@pytest.mark.parametrize("template, drawing", CASES)
def test_written_stage_keeps_a_plausible_depth(realdata, samples, tmp_path, template, drawing):
    tpl_path = (
        samples / "template_humanoid.usda" if template == "bundled" else realdata / "rigs" / "CesiumMan.usdz"
    )
    if drawing == "demo":
        image, mask = samples / "character.png", None
    else:
        image, mask = (
            realdata / "images" / drawing / "texture.png",
            realdata / "images" / drawing / "mask.png",
        )
    out = tmp_path / "fitted.usda"
    result = fit_character(tpl_path, image, out, mask=mask)
    # measured from the written stage: the fitted meshes and skeleton at rest against the template's
    fitted, tpl = read_template(out), read_template(tpl_path)
    front, _, _, ji, jw = template_arrays(fitted)
    ref = template_arrays(tpl)[0]
    head = joint_roles(tpl.joint_names, tpl.parents)["head"]
    dom = dominant_joints(ji, jw)
    joints, ref_joints = fitted.to_front(fitted.joint_positions()), tpl.to_front(tpl.joint_positions())
    s = depth_shape(front, ref, dom, joints, ref_joints, tpl.parents, head)
    assert 0.6 <= s.body <= 1.6
    assert s.part_excess <= 1.0, (tpl.joint_names[s.worst_part], s.parts)
    # the head is round from the side, not a plate: independently, its points' z extent over x extent
    sel = dom == head
    roundness = np.ptp(front[sel, 2]) / np.ptp(front[sel, 0])
    assert s.head == pytest.approx(roundness, rel=1e-6)  # the head's bone is upright: width is along x
    assert s.head >= 0.6
    assert s.head_fullness >= 0.7  # round from the side (0.86), not a wedge (0.6)
    # the gate judged the same figure at fit time
    assert result.quality["figures"]["partDepth"]["value"] == pytest.approx(s.part_excess, abs=0.02)
