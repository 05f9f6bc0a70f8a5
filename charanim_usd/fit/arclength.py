"""Arc-length placement of the silhouette loop on the contour loop.

Step 3 of "Animating Character Images in 3D Space" (the arc-length fit): the m corresponded
silhouette vertices go exactly to their contour points; between two consecutive correspondences
the silhouette vertices in between are evenly spaced along the contour C by arc length.

Conventions: a contour loop C is an (N, 2) float array, closed implicitly (the last point connects to
the first); a position on C is its normalized arc-length parameter u in [0, 1), measured from point 0
in the loop's direction. Silhouette loop positions
are integer indices 0 .. n-1 into the silhouette loop.

Everything here is vectorized numpy; no pxr.
"""

from __future__ import annotations

import numpy as np

from charanim_usd.errors import ContourError, CorrespondenceError

__all__ = [
    "arc_length_parameters",
    "point_at",
    "silhouette_parameters",
    "arc_length_targets",
]


def _check_loop(loop) -> np.ndarray:
    loop = np.asarray(loop, dtype=np.float64)
    if loop.ndim != 2 or loop.shape[1] != 2:
        raise ContourError(f"contour loop must be an (N, 2) array, got shape {loop.shape}")
    if loop.shape[0] < 2:
        raise ContourError(f"contour loop needs at least 2 points, got {loop.shape[0]}")
    if not np.all(np.isfinite(loop)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(loop), axis=1))[0])
        raise ContourError(f"contour loop point {bad} is not finite: {loop[bad].tolist()}")
    return loop


def _cumulative(loop: np.ndarray) -> tuple[np.ndarray, float]:
    """Cumulative arc length at each point (N,) and the total length of the closed loop."""
    seg = np.linalg.norm(np.roll(loop, -1, axis=0) - loop, axis=1)  # seg[i]: point i -> i+1
    total = float(seg.sum())
    if not total > 0.0:
        raise ContourError("contour loop has zero length (all of its points coincide)")
    cum = np.concatenate(([0.0], np.cumsum(seg)))  # (N+1,), cum[N] == total
    return cum, total


def arc_length_parameters(loop) -> np.ndarray:
    """Normalized arc-length parameter of every point of a closed loop.

    Parameters
    ----------
    loop : (N, 2) array_like of float
        Closed loop (the last point connects to the first).

    Returns
    -------
    u : (N,) ndarray of float
        ``u[0] == 0``; ``u[i]`` is the length of the path 0 -> 1 -> ... -> i divided by the total
        length of the closed loop, so all values are in [0, 1) and non-decreasing.

    Raises
    ------
    ContourError
        The loop is not (N, 2) with N >= 2, has non-finite points or zero length.
    """
    loop = _check_loop(loop)
    cum, total = _cumulative(loop)
    return cum[:-1] / total


def point_at(loop, u) -> np.ndarray:
    """Points of a closed loop at normalized arc-length parameters.

    Parameters
    ----------
    loop : (N, 2) array_like of float
        Closed loop.
    u : (k,) array_like of float
        Arc-length parameters; taken modulo 1 (so 1.0 is point 0 again, -0.25 is 0.75).

    Returns
    -------
    points : (k, 2) ndarray of float
        Linear interpolation along the loop's segments (including the closing segment).

    Raises
    ------
    ContourError
        Bad loop (see :func:`arc_length_parameters`).
    CorrespondenceError
        ``u`` holds non-finite values.
    """
    loop = _check_loop(loop)
    u = np.atleast_1d(np.asarray(u, dtype=np.float64))
    if not np.all(np.isfinite(u)):
        raise CorrespondenceError("arc-length parameters must be finite")
    cum, total = _cumulative(loop)
    s = np.mod(u, 1.0) * total
    closed = np.vstack([loop, loop[:1]])
    # segment i spans [cum[i], cum[i+1]]; zero-length segments are never chosen by 'right'.
    i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, loop.shape[0] - 1)
    seglen = cum[i + 1] - cum[i]
    t = np.divide(s - cum[i], seglen, out=np.zeros_like(s), where=seglen > 0)
    return closed[i] + t[:, None] * (closed[i + 1] - closed[i])


def _check_cyclic(values: np.ndarray, period, what: str) -> None:
    """Refuse values that are not strictly increasing around a cycle of the given period."""
    m = values.shape[0]
    if m < 2:
        return
    d = np.diff(values)
    descents = np.flatnonzero(d <= 0)
    eq = np.flatnonzero(d == 0)
    if eq.size:
        i = int(eq[0])
        raise CorrespondenceError(
            f"correspondences {i} and {i + 1} have the same {what} ({values[i]!r}); "
            "each correspondence needs its own position on both loops"
        )
    # strictly increasing cyclically: at most one descent inside, and none if ... the wrap from
    # last to first must then be an ascent modulo the period (values[-1] > values[0] when no descent)
    if descents.size > 1 or (descents.size == 1 and values[-1] >= values[0]):
        i = int(descents[-1] if descents.size > 1 else descents[0])
        raise CorrespondenceError(
            f"{what}s of the correspondences are not cyclically increasing: correspondence {i + 1} "
            f"({values[i + 1]!r}) comes back before correspondence {i} ({values[i]!r}) "
            "after the loop has already wrapped around once"
        )
    if values[-1] == values[0]:
        raise CorrespondenceError(f"correspondences 0 and {m - 1} have the same {what} ({values[0]!r})")


def _check_correspondences(n, sil_pos, u) -> tuple[int, np.ndarray, np.ndarray]:
    if isinstance(n, (bool, np.bool_)) or not isinstance(n, (int, np.integer)):
        raise CorrespondenceError(f"silhouette loop length must be an integer, got {n!r}")
    n = int(n)
    if n < 1:
        raise CorrespondenceError(f"silhouette loop length must be >= 1, got {n}")
    sil_raw = np.asarray(sil_pos)
    u = np.asarray(u, dtype=np.float64)
    if sil_raw.ndim != 1 or u.ndim != 1:
        raise CorrespondenceError(
            f"silhouette positions and contour parameters must be 1-D, got shapes "
            f"{sil_raw.shape} and {u.shape}"
        )
    if sil_raw.shape[0] != u.shape[0]:
        raise CorrespondenceError(
            f"{sil_raw.shape[0]} silhouette positions but {u.shape[0]} contour parameters"
        )
    if sil_raw.shape[0] == 0:
        raise CorrespondenceError("no correspondences: at least one is needed to place the silhouette")
    if sil_raw.dtype.kind not in "iu" and (
        sil_raw.dtype.kind != "f" or not np.all(np.isfinite(sil_raw)) or np.any(sil_raw != np.round(sil_raw))
    ):
        raise CorrespondenceError(f"silhouette positions must be integers, got {sil_raw.tolist()[:8]}")
    sil = sil_raw.astype(np.int64)
    if sil.shape[0] > n:
        raise CorrespondenceError(
            f"{sil.shape[0]} correspondences for a silhouette loop of only {n} vertices"
        )
    bad = np.flatnonzero((sil < 0) | (sil >= n))
    if bad.size:
        i = int(bad[0])
        raise CorrespondenceError(
            f"correspondence {i}: silhouette position {int(sil[i])} is outside the loop [0, {n})"
        )
    badu = np.flatnonzero(~np.isfinite(u) | (u < 0.0) | (u >= 1.0))
    if badu.size:
        i = int(badu[0])
        raise CorrespondenceError(f"correspondence {i}: contour parameter {u[i]!r} is outside [0, 1)")
    _check_cyclic(sil, n, "silhouette position")
    _check_cyclic(u, 1.0, "contour parameter")
    return n, sil, u


def silhouette_parameters(n, sil_pos, u) -> np.ndarray:
    """Contour parameter of every silhouette vertex (arc-length fit of the paper, step 3).

    Parameters
    ----------
    n : int
        Length of the silhouette loop.
    sil_pos : (m,) array_like of int
        Silhouette loop positions of the correspondences, in [0, n), strictly cyclically increasing
        (one wrap-around allowed).
    u : (m,) array_like of float
        Contour parameters of the correspondences, in [0, 1), strictly cyclically increasing.

    Returns
    -------
    u_all : (n,) ndarray of float
        ``u_all[sil_pos[i]] == u[i]``; between correspondences i and i+1 (cyclically), the
        ``g = (sil_pos[i+1] - sil_pos[i]) mod n`` vertices from ``sil_pos[i]`` get
        ``u[i] + j/g * ((u[i+1] - u[i]) mod 1)`` (modulo 1), j = 0 .. g-1. With m == 1 the whole loop
        is spread evenly once around the contour starting from the correspondence.

    Raises
    ------
    CorrespondenceError
        m == 0; lengths differ; positions out of range, not integers, repeated, or not cyclically
        increasing on either loop.
    """
    n, sil, u = _check_correspondences(n, sil_pos, u)
    m = sil.shape[0]
    if m == 1:
        gaps = np.array([n], dtype=np.int64)
        spans = np.array([1.0])
    else:
        gaps = np.mod(np.roll(sil, -1) - sil, n)
        spans = np.mod(np.roll(u, -1) - u, 1.0)
    # walk the silhouette loop from sil[0]: offsets 0..n-1, segment of each offset
    starts = np.concatenate(([0], np.cumsum(gaps)[:-1]))  # offset of correspondence i from sil[0]
    off = np.arange(n, dtype=np.int64)
    seg = np.searchsorted(starts, off, side="right") - 1
    j = off - starts[seg]
    u_off = np.mod(u[seg] + spans[seg] * (j / gaps[seg]), 1.0)
    # exact values at the correspondences (no rounding from the modulo above)
    u_off[starts] = u
    out = np.empty(n, dtype=np.float64)
    out[np.mod(sil[0] + off, n)] = u_off
    return out


def arc_length_targets(contour, n, sil_pos, u) -> np.ndarray:
    """Target position on the contour of every silhouette vertex.

    Follows "Animating Character Images in 3D Space", step 3: correspondences go exactly to their
    contour points; the silhouette vertices between two consecutive correspondences are evenly
    spaced along C by arc length. Wrap-around on both loops is handled.

    Parameters
    ----------
    contour : (N, 2) array_like of float
        Contour loop C, counter-clockwise, closed implicitly.
    n : int
        Length of the silhouette loop S.
    sil_pos : (m,) array_like of int
        Silhouette loop positions of the correspondences (cyclically increasing).
    u : (m,) array_like of float
        Contour arc-length parameters of the correspondences in [0, 1) (cyclically increasing).

    Returns
    -------
    targets : (n, 2) ndarray of float
        Target of silhouette loop vertex i at row i.

    Raises
    ------
    CorrespondenceError
        Malformed correspondences (see :func:`silhouette_parameters`).
    ContourError
        Malformed contour loop.
    """
    contour = _check_loop(contour)
    return point_at(contour, silhouette_parameters(n, sil_pos, u))
