"""charanim_usd.core.arrays: the sorting unique against numpy's own."""

from __future__ import annotations

import numpy as np

from charanim_usd.core.arrays import unique


def test_unique_equals_numpy_on_ints_floats_and_edge_cases():
    rng = np.random.default_rng(0)
    for a in (
        rng.integers(0, 50, size=(300, 3)),  # many repeats, 2-D (flattened)
        rng.integers(0, 2**40, size=5000),  # few repeats
        rng.normal(size=100).round(1),
        np.array([7]),
        np.zeros(0, dtype=np.int64),
    ):
        u = unique(a)
        np.testing.assert_array_equal(u, np.unique(a))
        assert u.dtype == a.dtype
        assert np.all(np.diff(u) > 0)
