"""Arc-length placement of the silhouette on the contour (charanim_usd.fit.arclength)."""

from __future__ import annotations

import numpy as np
import pytest

from charanim_usd.errors import ContourError, CorrespondenceError
from charanim_usd.fit.arclength import (
    arc_length_parameters,
    arc_length_targets,
    point_at,
    silhouette_parameters,
)

# unit square, CCW, perimeter 4: points at u = 0, .25, .5, .75
SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


def _cyc_dist(a, b):
    d = np.mod(a - b, 1.0)
    return np.minimum(d, 1.0 - d)


def test_parameters_of_square():
    np.testing.assert_allclose(arc_length_parameters(SQUARE), [0.0, 0.25, 0.5, 0.75], atol=1e-15)


def test_parameters_uneven_segments():
    loop = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 1.0], [0.0, 1.0]])  # perimeter 8
    np.testing.assert_allclose(arc_length_parameters(loop), [0.0, 3 / 8, 4 / 8, 7 / 8])


def test_point_at_hand_values_and_wrap():
    pts = point_at(SQUARE, [0.0, 0.125, 0.5, 0.875, 1.0, -0.125, 0.3])
    np.testing.assert_allclose(
        pts, [[0, 0], [0.5, 0], [1, 1], [0, 0.5], [0, 0], [0, 0.5], [1, 0.2]], atol=1e-12
    )


def test_point_at_roundtrip_with_duplicate_points():
    loop = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    u = arc_length_parameters(loop)
    np.testing.assert_allclose(point_at(loop, u), loop, atol=1e-12)


def test_correspondences_hit_exactly_and_between_is_even():
    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(0, 2 * np.pi, 300))
    contour = np.c_[2 * np.cos(t), np.sin(t)]  # uneven sampling of an ellipse
    n = 97
    sil = np.array([90, 5, 30, 31, 60])  # wraps on the silhouette loop
    u = np.array([0.1, 0.3, 0.5, 0.55, 0.95])  # wraps only from the last back to the first
    targets = arc_length_targets(contour, n, sil, u)
    assert targets.shape == (n, 2)
    np.testing.assert_allclose(targets[sil], point_at(contour, u), atol=1e-12)
    u_all = silhouette_parameters(n, sil, u)
    np.testing.assert_array_equal(u_all[sil], u)
    # between sil 5 and 30 (25 steps) the parameter steps are all (0.5-0.3)/25
    steps = np.diff(u_all[5:31])
    np.testing.assert_allclose(steps, 0.2 / 25, rtol=1e-12)
    # across the wrap of the silhouette: 60 -> 90 covers u .95 -> .1 (+1): 30 steps of 0.15/30
    idx = np.arange(60, 91)
    np.testing.assert_allclose(_cyc_dist(np.diff(u_all[idx]), 0.0), 0.15 / 30, rtol=1e-9)
    # evenly spaced by arc length along C: the contour length between consecutive targets
    # (measured on the polyline through the contour points in between) is constant
    cum = np.r_[0, np.cumsum(np.linalg.norm(np.diff(np.vstack([contour, contour[:1]]), axis=0), axis=1))]
    s = u_all[5:31] * cum[-1]
    seg = np.diff(s)
    np.testing.assert_allclose(seg, seg[0], rtol=1e-12)
    inside = (cum[:-1] > s[0]) & (cum[:-1] < s[-1])
    path = np.vstack([targets[5], contour[inside], targets[30]])
    chord_sum = np.linalg.norm(np.diff(path, axis=0), axis=1).sum()
    np.testing.assert_allclose(chord_sum, s[-1] - s[0], rtol=1e-9)
    # adjacent correspondences 30, 31: nothing in between
    assert u_all[30] == 0.5 and u_all[31] == 0.55


def test_wrap_on_contour():
    n = 10
    sil = np.array([0, 5])
    u = np.array([0.8, 0.2])  # second one after wrapping on the contour
    u_all = silhouette_parameters(n, sil, u)
    expected = np.mod(np.r_[0.8 + 0.08 * np.arange(5), 0.2 + 0.12 * np.arange(5)], 1.0)
    np.testing.assert_allclose(u_all, expected, atol=1e-12)


def test_single_correspondence_spreads_whole_loop():
    n = 8
    u_all = silhouette_parameters(n, [3], [0.5])
    np.testing.assert_allclose(u_all[3], 0.5)
    np.testing.assert_allclose(np.mod(np.diff(np.roll(u_all, -3)), 1.0), 1 / 8, atol=1e-12)
    targets = arc_length_targets(SQUARE, n, [3], [0.5])
    np.testing.assert_allclose(targets[3], [1, 1])
    np.testing.assert_allclose(targets[5], [0, 1], atol=1e-12)  # u = 0.5 + 2/8
    np.testing.assert_allclose(targets[7], [0, 0], atol=1e-12)  # u = 0.5 + 4/8 = 1 -> point 0
    np.testing.assert_allclose(targets[0], [0.5, 0], atol=1e-12)  # u = 0.5 + 5/8 - 1


@pytest.mark.parametrize(
    "sil,u,match",
    [
        ([], [], "no correspondences"),
        ([0, 5], [0.1], "silhouette positions but"),
        ([0, 10], [0.1, 0.2], "outside the loop"),
        ([-1, 3], [0.1, 0.2], "outside the loop"),
        ([0, 3], [0.1, 1.0], r"outside \[0, 1\)"),
        ([0, 3], [0.1, np.nan], r"outside \[0, 1\)"),
        ([0, 3, 3], [0.1, 0.2, 0.3], "same silhouette position"),
        ([0, 3, 6], [0.1, 0.2, 0.2], "same contour parameter"),
        ([0, 6, 3], [0.1, 0.2, 0.3], "not cyclically increasing"),
        ([5, 0, 7], [0.1, 0.2, 0.3], "not cyclically increasing"),
        ([0, 3, 6], [0.5, 0.2, 0.9], "not cyclically increasing"),
        ([0.5, 3], [0.1, 0.2], "must be integers"),
    ],
)
def test_bad_correspondences_refused(sil, u, match):
    with pytest.raises(CorrespondenceError, match=match):
        arc_length_targets(SQUARE, 10, sil, u)


def test_wrapped_sequences_accepted():
    # one wrap on each loop, in different places
    u_all = silhouette_parameters(10, [7, 9, 2], [0.3, 0.9, 0.1])
    assert u_all[7] == 0.3 and u_all[9] == 0.9 and u_all[2] == 0.1
    assert np.all((u_all >= 0) & (u_all < 1))


def test_bad_contour_refused():
    with pytest.raises(ContourError, match="zero length"):
        arc_length_targets(np.zeros((5, 2)), 4, [0], [0.0])
    with pytest.raises(ContourError, match=r"\(N, 2\)"):
        arc_length_parameters(np.zeros((5, 3)))
    with pytest.raises(CorrespondenceError, match="integer"):
        silhouette_parameters(4.5, [0], [0.0])
