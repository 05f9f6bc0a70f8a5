"""Thickness refit (charanim_usd.fit.thickness): depth scaled about the bones."""

from __future__ import annotations

import numpy as np
import pytest

from charanim_usd.errors import FitError
from charanim_usd.fit.thickness import (
    BODY_RANGE,
    RATIO_RANGE,
    SLAB,
    bone_segments,
    distance_to_bones,
    refit_thickness,
)


HEIGHTS = np.linspace(0.1, 1.9, 10)


def cylinder(zc=0.0, x0=0.0, y0=0.0, radius=0.4, n_ring=24, heights=HEIGHTS):
    """Points on an elliptic cylinder around the vertical bone (x0, y0..y0+2, zc)."""
    t = np.linspace(0, 2 * np.pi, n_ring, endpoint=False)
    ring = np.c_[radius * np.cos(t), 0.6 * radius * np.sin(t)]
    V = np.concatenate([np.c_[ring[:, 0] + x0, np.full(n_ring, h + y0), ring[:, 1] + zc] for h in heights])
    # silhouette-like: the vertices at the widest x (left and right sides)
    sil = np.flatnonzero(np.isclose(np.abs(V[:, 0] - x0), radius))
    return V, sil


def two_bone_rig(zc=0.0, x0=0.0, y0=0.0):
    joints = np.array([[x0, y0, zc], [x0, y0 + 1.0, zc], [x0, y0 + 2.0, zc]])
    parents = np.array([-1, 0, 1])
    return joints, parents


def test_bone_segments_star_and_leaf():
    joints = np.array([[0, 0, 0], [0, 1, 0], [1, 0, 0], [-1, 0, 0]], dtype=float)
    owner, a, b = bone_segments(joints, [-1, 0, 0, 0])
    assert owner.tolist() == [0, 0, 0, 1, 2, 3]
    np.testing.assert_array_equal(b[:3], joints[1:])
    np.testing.assert_array_equal(a[3:], b[3:])  # leaves are points
    d, z = distance_to_bones([[0.5, 0.5], [2.0, 0.0], [0.0, 3.0]], [0, 0, 1], joints, [-1, 0, 0, 0])
    np.testing.assert_allclose(d, [0.5, 1.0, 2.0])


def test_identity_fit_gives_ratio_one_and_same_depth():
    V, sil = cylinder(zc=0.3)
    joints, parents = two_bone_rig(zc=0.3)
    ji = np.c_[np.where(V[:, 1] < 1, 0, 1), np.full(len(V), 2)]
    jw = np.c_[np.full(len(V), 0.8), np.full(len(V), 0.2)]
    z, ratios = refit_thickness(V, V[:, :2], joints, joints, parents, ji, jw, sil)
    np.testing.assert_array_equal(ratios, 1.0)
    np.testing.assert_allclose(z, V[:, 2], atol=1e-14)


@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (3.0, -2.0, 5.0)])
def test_uniform_scale_about_bone_scales_depth_about_bone(offset):
    x0, y0, zc = offset
    V, sil = cylinder(zc=zc, x0=x0, y0=y0)
    joints, parents = two_bone_rig(zc=zc, x0=x0, y0=y0)
    ji = np.zeros((len(V), 1), dtype=int)  # everything on bone 0 (segment joint 0 -> joint 1)
    jw = np.ones((len(V), 1))
    s = 1.6
    pivot = np.array([x0, y0])  # joint 0, on the bone
    fitted = pivot + s * (V[:, :2] - pivot)
    joints_after = joints.copy()
    joints_after[:, :2] = pivot + s * (joints[:, :2] - pivot)
    z, ratios = refit_thickness(V, fitted, joints, joints_after, parents, ji, jw, sil)
    # bones 1, 2 have no vertices: they take their neighbour's ratio
    np.testing.assert_allclose(ratios, [s, s, s], rtol=1e-4)
    # the bone lies at depth zc everywhere: depth scaled by s about zc, not about 0
    np.testing.assert_allclose(z, zc + ratios[0] * (V[:, 2] - zc), atol=1e-5)
    np.testing.assert_allclose(z.mean(), zc, atol=1e-9)


@pytest.mark.parametrize("smoothing", [0.0, 0.25])
def test_each_bone_gets_its_own_ratio_smoothed_along_the_skeleton(smoothing):
    V, sil = cylinder()
    joints, parents = two_bone_rig()
    joints[1, 2] = 0.3  # the bones slope in depth (17 degrees): bone 1 goes from z=0.3 down to 0
    upper = V[:, 1] > 1
    ji = np.where(upper, 1, 0)[:, None]
    jw = np.ones((len(V), 1))
    fitted = V[:, :2].copy()
    fitted[upper, 0] *= 2.0  # only the upper part widens
    kw = dict(body_range=None, smoothing=smoothing, rounding=False)
    z, ratios = refit_thickness(V, fitted, joints, joints, parents, ji, jw, sil, **kw)
    # hand-solved: minimise (x0 - 0)^2 + (x1 - log 2)^2 + b (x0 - x1)^2 (+ b (x1 - x2)^2, x2 = x1)
    # (without smoothing the leaf bone 2 has no data and keeps 1)
    b = smoothing
    x0, x1 = b * np.log(2) / (1 + 2 * b), (1 + b) * np.log(2) / (1 + 2 * b)
    np.testing.assert_allclose(ratios, np.exp([x0, x1, x1 if b else 0.0]), rtol=1e-4)
    zb = 0.3 * V[~upper, 1]  # depth of bone 0 at the height of each vertex
    np.testing.assert_allclose(z[~upper], zb + ratios[0] * (V[~upper, 2] - zb), atol=1e-12)
    zb = 0.3 * (2.0 - V[upper, 1])  # depth of bone 1 at the height of each vertex
    np.testing.assert_allclose(z[upper], zb + ratios[1] * (V[upper, 2] - zb), atol=1e-12)


def test_body_depth_kept_within_bounds_of_the_template():
    V, sil = cylinder()
    joints, parents = two_bone_rig()
    ji = np.zeros((len(V), 1), dtype=int)
    jw = np.ones((len(V), 1))
    fitted = V[:, :2] * [5.0, 1.0]  # five times as wide, as tall
    ratio0 = np.ptp(V[:, 2]) / np.ptp(V[:, 1])
    z, r = refit_thickness(V, fitted, joints, joints, parents, ji, jw, sil, body_range=None)
    assert np.ptp(z) / np.ptp(V[:, 1]) / ratio0 == pytest.approx(RATIO_RANGE[1], rel=1e-6)  # clipped at 2.5
    z, r = refit_thickness(V, fitted, joints, joints, parents, ji, jw, sil)
    assert np.ptp(z) / np.ptp(V[:, 1]) / ratio0 == pytest.approx(BODY_RANGE[1], rel=1e-6)
    # a body drawn as thin as a stroke is raised to the floor
    z, r = refit_thickness(V, V[:, :2] * [0.3, 1.0], joints, joints, parents, ji, jw, sil)
    assert np.ptp(z) / np.ptp(V[:, 1]) / ratio0 == pytest.approx(BODY_RANGE[0], rel=1e-6)


def test_thin_part_keeps_a_round_cross_section_no_blade():
    V, sil = cylinder()  # template cross-section 0.8 wide, 0.48 deep
    joints, parents = two_bone_rig()
    ji = np.zeros((len(V), 1), dtype=int)
    jw = np.ones((len(V), 1))
    fitted = V[:, :2] * [0.02, 1.0]  # a stroke: 50 times thinner; the ratio is clipped at 0.15
    z, r = refit_thickness(V, fitted, joints, joints, parents, ji, jw, sil, body_range=None)
    depth, width = np.ptp(z), np.ptp(fitted[:, 0])
    # not the clipped ratio's blade (0.15 * 0.48 deep, 0.016 wide): at most 0.9 * 1.6 times as deep as wide
    assert depth / width == pytest.approx(0.9 * SLAB, rel=1e-3)
    assert depth < 0.15 * 0.48 / 2


def test_part_pointing_into_the_depth_follows_the_limb_length_not_its_width():
    # a shin (0 -> 1, vertical) and a foot (1 -> 2, along z): the foot drawn twice as wide stays as long
    joints = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 1.0, 1.0]])
    parents = np.array([-1, 0, 1])
    t = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    foot = np.concatenate(
        [np.c_[0.2 * np.cos(t), 1.0 + 0.1 * np.sin(t), np.full(16, d)] for d in (0.1, 0.5, 0.9)]
    )
    shin = np.concatenate(
        [np.c_[0.15 * np.cos(t), np.full(16, h), 0.15 * np.sin(t)] for h in (0.2, 0.5, 0.8)]
    )
    V = np.concatenate([shin, foot])
    ji = np.r_[np.zeros(48, dtype=int), np.ones(48, dtype=int)][:, None]
    jw = np.ones((96, 1))
    sil = np.flatnonzero(np.isclose(np.abs(V[:, 0]), 0.2) | np.isclose(np.abs(V[:, 0]), 0.15))
    fitted = V[:, :2].copy()
    fitted[48:, 0] *= 2.0
    for shin_length in (1.0, 0.5):
        after = joints.copy()
        after[1:, 1] = shin_length
        fitted[48:, 1] = V[48:, 1] - 1.0 + shin_length
        z, r = refit_thickness(V, fitted, joints, after, parents, ji, jw, sil, body_range=None, smoothing=0.0)
        assert r[1] == pytest.approx(shin_length, rel=1e-4)  # the foot's length ratio is the shin's
        np.testing.assert_allclose(z[48:], shin_length * V[48:, 2], rtol=1e-5)


def test_stretched_rim_gets_a_round_side_not_a_flange():
    # a sphere whose outline is fitted twice as large while its front and back stay near the centre
    # (the flange a stretched rim leaves): its side view is round again
    lat, lon = np.meshgrid(np.linspace(-1.45, 1.45, 15), np.linspace(0, 2 * np.pi, 32, endpoint=False))
    V = np.c_[
        (np.cos(lat) * np.cos(lon)).ravel(), np.sin(lat).ravel() + 2.0, (np.cos(lat) * np.sin(lon)).ravel()
    ]
    V = np.vstack([V, [[0.0, 3.0, 0.0], [0.0, 1.0, 0.0]]])  # the poles
    joints = np.array([[0.0, 1.0, 0.0], [0.0, 2.0, 0.0]])
    parents = np.array([-1, 0])
    rim = np.flatnonzero(np.isclose(V[:, 2], 0.0, atol=1e-9))
    loop = rim[np.argsort(np.arctan2(V[rim, 1] - 2.0, V[rim, 0]))]
    ji = np.ones((len(V), 1), dtype=int)
    jw = np.ones((len(V), 1))
    centre = np.array([0.0, 2.0])
    fitted = centre + 1.2 * (V[:, :2] - centre)
    fitted[loop] = centre + 2.0 * (V[loop, :2] - centre)
    after = joints.copy()
    after[0, 1] = 0.0
    kw = dict(body_range=None, smoothing=0.0)
    flat, _ = refit_thickness(V, fitted, joints, after, parents, ji, jw, loop, rounding=False, **kw)
    z, r = refit_thickness(V, fitted, joints, after, parents, ji, jw, loop, **kw)
    # front and back close to the template's rim (not the band within a tenth of the part's depth of
    # it, where a vertex's side, front or back, fades out)
    near_rim = (np.abs(V[:, 2]) >= 0.1) & (np.abs(V[:, 2]) < 0.3)
    rho = np.linalg.norm(fitted[near_rim] - centre, axis=1)  # fitted 2D radius: at most 1.2
    ball = np.sqrt(4.0 - rho**2)  # the round side over the fitted outline of radius 2
    assert np.all(np.abs(flat[near_rim]) < 0.6 * ball)  # without rounding: a flange
    assert np.all(np.abs(z[near_rim]) > 0.75 * np.minimum(ball, 2.0))  # rounded
    assert np.abs(z).max() <= r[1] * 1.0 + 1e-9  # never deeper than the part's scaled depth


def test_guards_zero_distance_and_unbound():
    V, sil = cylinder()
    joints, parents = two_bone_rig()
    # the bone-0 silhouette vertices sit on the bone itself: d_0 = 0 -> ratio 1, no division by 0
    V2 = V.copy()
    V2[sil, :2] = [0.0, 0.5]
    ji = np.zeros((len(V), 1), dtype=int)
    jw = np.ones((len(V), 1))
    jw[:5] = 0.0  # a few unbound vertices keep their depth
    z, ratios = refit_thickness(V2, V2[:, :2] * 3, joints, joints, parents, ji, jw, sil, body_range=None)
    np.testing.assert_array_equal(ratios, 1.0)
    assert np.all(np.isfinite(z))
    np.testing.assert_array_equal(z[:5], V2[:5, 2])


def test_bad_input_refused():
    V, sil = cylinder()
    joints, parents = two_bone_rig()
    ji = np.zeros((len(V), 1), dtype=int)
    jw = np.ones((len(V), 1))
    with pytest.raises(FitError, match="fitted x-y"):
        refit_thickness(V, V[:-1, :2], joints, joints, parents, ji, jw, sil)
    with pytest.raises(FitError, match="joint indices"):
        refit_thickness(V, V[:, :2], joints, joints, parents, ji + 7, jw, sil)
    with pytest.raises(FitError, match="silhouette"):
        refit_thickness(V, V[:, :2], joints, joints, parents, ji, jw, np.array([len(V)]))
    with pytest.raises(FitError, match="NaN"):
        refit_thickness(V, np.full((len(V), 2), np.nan), joints, joints, parents, ji, jw, sil)
