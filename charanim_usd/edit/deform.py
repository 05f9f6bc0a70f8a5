"""The editor's one coupling to the ARAP solver: built once per session, re-solved on every drag.

Sliding a pair along the contour moves the targets of the silhouette vertices between its neighbours,
but never changes WHICH vertices are constrained (the whole silhouette loop S is), so the factorization
of :class:`charanim_usd.fit.arap.ARAPDeformer` is made once when the session opens and each drag is a
back-substitution (:meth:`LiveDeformer.solve`), the whole two-step solve: step 1 alone (the similarity
result) was measured 6-7 px (median) and 37 px (95th percentile) away from it on the bundled template,
too far for a preview of what release shows. Up to :data:`LIVE_PROXY_THRESHOLD` points the drag
solves the full mesh; above it, a bounded-size proxy's ARAP carried to every vertex
(:func:`charanim_usd.fit.proxy.make_deformer`): the full mesh's back-substitutions grow faster than
the mesh (41 ms a drag at 64k points against 7.5 ms through the proxy, ``bench/bench_scale.py``),
and the proxy's preview is 2.1 px (median) and 7.7 px (95th percentile) from the full solve on the
64k template and ``character.png``, closer than step 1. Release runs the full fit, at the fit's own
threshold. Everything the editor needs from
``fit/`` goes through this module, so a different solver behind the same two calls is a change here only.
"""

from __future__ import annotations

import time

import numpy as np

from charanim_usd.fit.arap import coincident_pairs
from charanim_usd.fit.proxy import make_deformer

__all__ = ["LIVE_PROXY_THRESHOLD", "LiveDeformer"]

#: Points closer than this fraction of the template's height are welded (as the fit does).
WELD = 1e-6
#: Above this many points a drag solves a proxy (see the module docstring).
LIVE_PROXY_THRESHOLD = 32_000


class LiveDeformer:
    """ARAP of the template's front view with its silhouette loop pinned, factored once.

    Parameters
    ----------
    front : (N, 3) ndarray
        The template's points in front view space (all meshes concatenated).
    faces : (M, 3) ndarray of int
    loop : (n,) ndarray of int
        The silhouette loop: the constrained vertices, in loop order.

    Attributes
    ----------
    factor_seconds : float
        Time the constructor took (build and factorization).
    last_solve_seconds : float
        Time the last :meth:`solve` took.
    """

    def __init__(self, front: np.ndarray, faces: np.ndarray, loop: np.ndarray):
        t0 = time.perf_counter()
        height = max(float(np.ptp(front[:, 1])), 1e-12)
        links = coincident_pairs(front, WELD * height)
        self._arap = make_deformer(front, faces, loop, links=links, threshold=LIVE_PROXY_THRESHOLD)
        self.factor_seconds = time.perf_counter() - t0
        self.last_solve_seconds = 0.0

    def solve(self, targets: np.ndarray) -> np.ndarray:
        """Deformed front-view x-y (N, 2) of every point with the loop's vertices at ``targets`` (n, 2).

        Raises
        ------
        FitError
            Wrong shape or non-finite targets or solution.
        """
        t0 = time.perf_counter()
        xy = self._arap.solve(targets)
        self.last_solve_seconds = time.perf_counter() - t0
        return xy
