"""Array primitives that numpy has, done the way that scales.

``np.unique(a)`` without ``return_index``/``return_inverse``/``return_counts`` takes numpy's hash-table
path (numpy >= 2.3), which on this machine grows faster than linearly and is far slower than sorting on
the index arrays of a large mesh (measured with numpy 2.4.6 on random int64: 0.50 s at 100k values,
2.4 s at 400k, 13 s at 1.6M, against 0.012, 0.014 and 0.22 s for a sort and a comparison of
neighbours). :func:`unique` is the sorting one.
"""

from __future__ import annotations

import numpy as np

__all__ = ["unique"]


def unique(values) -> np.ndarray:
    """The distinct values of ``values`` (any shape, flattened), ascending, by sorting.

    Parameters
    ----------
    values : array_like
        Numbers (NaN is not treated specially: use ``np.unique`` for floats with NaN).

    Returns
    -------
    distinct : (u,) ndarray
        Same dtype as ``values``; ``np.unique(values)`` for arrays without NaN.
    """
    s = np.sort(np.asarray(values).ravel())
    if s.size < 2:
        return s
    return s[np.r_[True, s[1:] != s[:-1]]]
