"""Thickness refit (charanim_usd.fit.thickness): depth scaled about the bones."""

from __future__ import annotations

import numpy as np
import pytest

from charanim_usd.errors import FitError
from charanim_usd.fit.thickness import bone_segments, distance_to_bones, refit_thickness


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
    np.testing.assert_allclose(ratios, [s, 1.0, 1.0], rtol=1e-12)  # bones 1, 2: no vertices
    # the bone lies at depth zc everywhere: depth scaled by s about zc, not about 0
    np.testing.assert_allclose(z, zc + s * (V[:, 2] - zc), atol=1e-12)
    np.testing.assert_allclose(z.mean(), zc, atol=1e-12)


def test_each_bone_gets_its_own_ratio_and_sloped_bone_depth():
    V, sil = cylinder()
    joints, parents = two_bone_rig()
    joints[1, 2] = 0.5  # the bones slope in depth: bone 1 goes from z=0.5 down to 0
    upper = V[:, 1] > 1
    ji = np.where(upper, 1, 0)[:, None]
    jw = np.ones((len(V), 1))
    fitted = V[:, :2].copy()
    fitted[upper, 0] *= 2.0  # only the upper part widens
    z, ratios = refit_thickness(V, fitted, joints, joints, parents, ji, jw, sil)
    np.testing.assert_allclose(ratios, [1.0, 2.0, 1.0], rtol=1e-12)
    np.testing.assert_allclose(z[~upper], V[~upper, 2], atol=1e-14)
    zb = 0.5 * (2.0 - V[upper, 1])  # depth of bone 1 at the height of each vertex
    np.testing.assert_allclose(z[upper], zb + 2.0 * (V[upper, 2] - zb), atol=1e-12)


def test_guards_zero_distance_and_unbound():
    V, sil = cylinder()
    joints, parents = two_bone_rig()
    # the bone-0 silhouette vertices sit on the bone itself: d_0 = 0 -> ratio 1, no division by 0
    V2 = V.copy()
    V2[sil, :2] = [0.0, 0.5]
    ji = np.zeros((len(V), 1), dtype=int)
    jw = np.ones((len(V), 1))
    jw[:5] = 0.0  # a few unbound vertices keep their depth
    z, ratios = refit_thickness(V2, V2[:, :2] * 3, joints, joints, parents, ji, jw, sil)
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
