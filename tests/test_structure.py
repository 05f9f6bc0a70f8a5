"""The silhouette's protrusions (fit/structure.py): the peak finder against scipy's, and tips on shapes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import find_peaks

from charanim_usd.fit.structure import prominent_peaks, silhouette_structure


@pytest.mark.parametrize("seed", range(12))
def test_prominent_peaks_are_scipys(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 400))
    x = np.cumsum(rng.normal(size=n))
    if seed % 3 == 0:  # flat runs, at the ends too: rounded values repeat
        x = np.round(x)
    if seed % 4 == 1:
        x = rng.integers(0, 4, size=n).astype(float)
    for prominence in (0.0, 0.5, 2.0, 5.0):
        np.testing.assert_array_equal(prominent_peaks(x, prominence), find_peaks(x, prominence=prominence)[0])


def test_prominent_peaks_hand_case():
    x = np.array([0, 3, 1, 1, 4, 4, 4, 2, 5, 0, 0])
    # local maxima 1 (3), 5 (middle of the 4-run), 8 (5); prominences 2, 2, 5
    np.testing.assert_array_equal(prominent_peaks(x, 0), [1, 5, 8])
    np.testing.assert_array_equal(prominent_peaks(x, 2.5), [8])
    assert prominent_peaks(np.array([1.0, 2.0]), 0).size == 0


def test_star_has_its_points_as_tips():
    # a five-pointed star: five tips, the lowest two at the bottom
    t = np.linspace(0, 2 * np.pi, 500, endpoint=False)
    r = 1.0 + 0.5 * np.cos(5 * (t - np.pi / 2))
    loop = np.c_[r * np.cos(t), r * np.sin(t)]
    s = silhouette_structure(loop)
    assert s.count == 5
    angles = np.sort(np.degrees(np.arctan2(s.tips[:, 1], s.tips[:, 0])) % 360)
    np.testing.assert_allclose(angles, [18, 90, 162, 234, 306], atol=1.0)
    circle = np.c_[np.cos(t), np.sin(t)]
    assert silhouette_structure(circle).count == 0
