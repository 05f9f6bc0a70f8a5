"""Correspondences between the silhouette loop S and the contour loop C.

"Animating Character Images in 3D Space" places m silhouette vertices on corresponding contour
points (picked by a user), then spaces the other silhouette vertices evenly by arc length
(:mod:`charanim_usd.fit.arclength`). charanim needs no user: :func:`auto_correspondences` finds the
pairs from landmarks (:mod:`charanim_usd.fit.landmarks`) located on S with the template's skeleton
and on C either with 2D joint annotations (:mod:`charanim_usd.fit.annotations`, source
``"annotation"``) or through a cyclic dynamic-time-warping alignment of the two closed curves
(:func:`align_loops`, source ``"auto"``). A user can still give them in a JSON file (source ``"user"``).

A correspondence file (:mod:`charanim_usd.io.correspondences`) gives pairs as JSON objects;
:func:`correspondences_from_pairs` turns them into :class:`Correspondences` against a contour, and
:func:`correspondence_pairs` turns correspondences back into such objects (``contour`` parameters).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from collections.abc import Mapping, Sequence

import numpy as np
from scipy.spatial.distance import cdist

from charanim_usd.errors import ContourError, CorrespondenceError
from charanim_usd.schemas.tokens import PAIR_SOURCES, SOURCE_ANNOTATION, SOURCE_AUTO, SOURCE_USER
from charanim_usd.fit.arclength import arc_length_parameters, point_at
from charanim_usd.fit.landmarks import (
    LIMB_JOINT_LANDMARKS,
    Landmark,
    cyclic_order_keep,
    find_landmarks,
    refine_extremal,
    screen_roles,
    limb_joint_landmarks,
    skeleton_landmarks,
)

__all__ = [
    "SOURCES",
    "Correspondences",
    "correspondences_from_pairs",
    "correspondence_pairs",
    "LoopAlignment",
    "align_loops",
    "auto_correspondences",
]

log = logging.getLogger(__name__)

#: Allowed values of :attr:`Correspondences.source` (the values of ``charanim:sources``).
SOURCES = PAIR_SOURCES


def _first_step_down(values: np.ndarray, order: np.ndarray):
    """``(order[k], order[k + 1])`` for the first k where ``values`` (m,) does not increase, or None."""
    down = np.flatnonzero(np.diff(values) <= 0)
    return (int(order[down[0]]), int(order[down[0] + 1])) if down.size else None


@dataclass
class Correspondences:
    """m pairs (silhouette loop position, contour parameter).

    Attributes
    ----------
    sil_pos : (m,) ndarray of int
        Positions in the silhouette loop S, cyclically increasing.
    contour_u : (m,) ndarray of float
        Normalized arc-length parameters on the contour loop C in [0, 1), cyclically increasing in
        the same cyclic order.
    source : (m,) ndarray of str
        Each in :data:`SOURCES`.
    names : (m,) ndarray of str
        Landmark names, ``""`` where none.
    """

    sil_pos: np.ndarray
    contour_u: np.ndarray
    source: np.ndarray
    names: np.ndarray

    def __post_init__(self):
        self.sil_pos = np.asarray(self.sil_pos).reshape(-1)
        self.contour_u = np.asarray(self.contour_u, dtype=np.float64).reshape(-1)
        m = self.sil_pos.shape[0]
        self.source = np.asarray(
            self.source if np.ndim(self.source) else [self.source] * m, dtype=object
        ).reshape(-1)
        self.names = np.asarray(
            self.names if np.ndim(self.names) else [self.names] * m, dtype=object
        ).reshape(-1)

    def __len__(self) -> int:
        return int(self.sil_pos.shape[0])

    def validate(self, n_sil: int) -> None:
        """Check the pairs against a silhouette loop of ``n_sil`` vertices.

        Cyclic order, precisely: rotate the pairs so that the one with the smallest ``sil_pos`` comes
        first; then ``sil_pos`` must strictly increase, and the contour parameters, taken in that
        order, must wind around C exactly once: their offsets ``(contour_u[k] - contour_u[0]) mod 1``
        strictly increase. (So the pairs may start anywhere in the list, as long as they follow the
        loops.)

        Parameters
        ----------
        n_sil : int
            Number of vertices of the silhouette loop.

        Raises
        ------
        CorrespondenceError
            Lengths differ or m == 0; a silhouette position is not an integer or outside
            ``[0, n_sil)``; a contour parameter is outside [0, 1); a source is unknown; two pairs share
            a silhouette position or a contour parameter; the order is not cyclic on either loop. The
            message names the pair index (in the given list) and the values.
        """
        m = len(self)
        if n_sil is None or int(n_sil) < 1:
            raise CorrespondenceError(f"silhouette loop length must be >= 1, got {n_sil!r}")
        n_sil = int(n_sil)
        for what, arr in (("contour_u", self.contour_u), ("source", self.source), ("names", self.names)):
            if arr.shape[0] != m:
                raise CorrespondenceError(f"{m} silhouette positions but {arr.shape[0]} entries in {what}")
        if m == 0:
            raise CorrespondenceError("no correspondences: at least one pair is needed")
        sil = self.sil_pos
        if sil.dtype.kind not in "iu":
            bad = [k for k, v in enumerate(sil.tolist()) if isinstance(v, bool) or not float(v).is_integer()]
            if bad or sil.dtype.kind not in "f":
                k = bad[0] if bad else 0
                raise CorrespondenceError(
                    f"pair {k}: silhouette position {sil.tolist()[k]!r} is not an integer"
                )
        sil = sil.astype(np.int64)
        for k in range(m):
            if not 0 <= sil[k] < n_sil:
                raise CorrespondenceError(
                    f"pair {k}: silhouette position {int(sil[k])} is past the loop (valid 0 .. {n_sil - 1})"
                )
            u = self.contour_u[k]
            if not (np.isfinite(u) and 0.0 <= u < 1.0):
                raise CorrespondenceError(f"pair {k}: contour parameter {float(u)!r} is outside [0, 1)")
            if self.source[k] not in SOURCES:
                raise CorrespondenceError(
                    f"pair {k}: source {self.source[k]!r} is not one of {', '.join(SOURCES)}"
                )
        for arr, what in ((sil, "silhouette position"), (self.contour_u, "contour parameter")):
            order = np.argsort(arr, kind="stable")
            same = np.flatnonzero(np.diff(arr[order]) == 0)
            if same.size:
                a, b = sorted((int(order[same[0]]), int(order[same[0] + 1])))
                raise CorrespondenceError(f"pairs {a} and {b} share the {what} {arr[a].item()!r}")
        if m < 3:
            return  # any 1 or 2 distinct pairs are in cyclic order
        rot = np.roll(np.arange(m), -int(np.argmin(sil)))
        step = _first_step_down(sil[rot], rot)
        if step is not None:
            a, b = step
            raise CorrespondenceError(
                f"silhouette positions are not cyclically increasing: pair {b} (silhouette {int(sil[b])}) "
                f"follows pair {a} (silhouette {int(sil[a])}) but lies before it on the loop"
            )
        step = _first_step_down(np.mod(self.contour_u[rot] - self.contour_u[rot[0]], 1.0), rot)
        if step is not None:
            a, b = step
            raise CorrespondenceError(
                f"contour parameters are not cyclically increasing in silhouette order: pair {b} "
                f"(silhouette {int(sil[b])}, contour {float(self.contour_u[b]):.6g}) follows pair {a} "
                f"(silhouette {int(sil[a])}, contour {float(self.contour_u[a]):.6g}) on S but not on C "
                "(the contour parameters must wind around C exactly once)"
            )

    def canonical(self) -> Correspondences:
        """The same pairs rotated so that the smallest silhouette position comes first (a copy)."""
        if len(self) == 0:
            return Correspondences(
                self.sil_pos.copy(), self.contour_u.copy(), self.source.copy(), self.names.copy()
            )
        rot = np.roll(np.arange(len(self)), -int(np.argmin(self.sil_pos)))
        return Correspondences(
            self.sil_pos[rot].astype(np.int64),
            self.contour_u[rot].copy(),
            self.source[rot].copy(),
            self.names[rot].copy(),
        )


# ----------------------------------------------------------------------------- file pairs


def _pair_error(where, k, msg) -> CorrespondenceError:
    return CorrespondenceError(f"{where}: pair {k}: {msg}")


def _pair_contour_u(pair, k, where, pts, u_pts) -> float:
    """The contour parameter of one file pair, from its ``contour``, ``contour_index`` or ``contour_px``."""
    keys = [key for key in ("contour", "contour_index", "contour_px") if key in pair]
    if len(keys) != 1:
        raise _pair_error(
            where,
            k,
            "needs exactly one of 'contour', 'contour_index', 'contour_px'"
            + (f" (has {', '.join(keys)})" if keys else ""),
        )
    key, v = keys[0], pair[keys[0]]
    if key == "contour":
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 <= v < 1.0):
            raise _pair_error(where, k, f"'contour' must be a number in [0, 1), got {v!r}")
        return float(v)
    if key == "contour_index":
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < pts.shape[0]:
            raise _pair_error(
                where, k, f"'contour_index' must be an integer in [0, {pts.shape[0]}), got {v!r}"
            )
        return float(u_pts[v])
    if (
        not isinstance(v, list)
        or len(v) != 2
        or any(isinstance(c, bool) or not isinstance(c, (int, float)) for c in v)
    ):
        raise _pair_error(where, k, f"'contour_px' must be [x, y] in pixels, got {v!r}")
    return float(u_pts[int(np.argmin(np.linalg.norm(pts - np.asarray(v, float), axis=1)))])


def correspondences_from_pairs(pairs, contour_points_px, n_sil: int, where: str = "") -> Correspondences:
    """Correspondences from the pair objects of a correspondence file (:mod:`charanim_usd.io.correspondences`).

    Parameters
    ----------
    pairs : list
        The file's ``pairs``: objects with ``silhouette`` and one of ``contour``, ``contour_index``,
        ``contour_px``, optionally ``name`` and ``source``.
    contour_points_px : (N, 2) array_like of float
        The contour loop's points in image pixels (the frame of ``contour_px``; ``contour_index``
        indexes its rows). Arc-length parameters are the same in pixels and in front view space
        since the pixel -> front transform is a similarity.
    n_sil : int
        Number of vertices of the silhouette loop.
    where : str
        Names the file in messages.

    Returns
    -------
    Correspondences
        In file order, validated.

    Raises
    ------
    CorrespondenceError
        Unusable contour points, a malformed pair (the message names the file and the pair index), or
        pairs that fail :meth:`Correspondences.validate` (prefixed with the file name).
    """
    try:
        pts = np.asarray(contour_points_px, dtype=np.float64)
        u_pts = arc_length_parameters(pts)
    except (ContourError, ValueError) as exc:
        raise CorrespondenceError(f"{where}: unusable contour points: {exc}") from None
    sil, us, src, names = [], [], [], []
    for k, pair in enumerate(pairs):
        if not isinstance(pair, dict):
            raise _pair_error(where, k, f"expected an object, got {pair!r}")
        s = pair.get("silhouette")
        if isinstance(s, bool) or not isinstance(s, int):
            raise _pair_error(where, k, f"'silhouette' must be an integer loop position, got {s!r}")
        u = _pair_contour_u(pair, k, where, pts, u_pts)
        name = pair.get("name", "")
        if not isinstance(name, str):
            raise _pair_error(where, k, f"'name' must be a string, got {name!r}")
        source = pair.get("source", SOURCE_USER)
        if source not in SOURCES:
            raise _pair_error(where, k, f"'source' must be one of {', '.join(SOURCES)}, got {source!r}")
        sil.append(s)
        us.append(u)
        src.append(source)
        names.append(name)
    corr = Correspondences(
        np.array(sil, dtype=np.int64),
        np.array(us, dtype=np.float64),
        np.array(src, dtype=object),
        np.array(names, dtype=object),
    )
    try:
        corr.validate(n_sil)
    except CorrespondenceError as exc:
        raise CorrespondenceError(f"{where}: {exc}") from None
    return corr


def correspondence_pairs(corr: Correspondences) -> list[dict]:
    """The pair objects of a correspondence file for ``corr``: ``silhouette``, ``contour`` (the
    parameter), ``name`` where there is one, ``source``."""
    pairs = []
    for s, u, src, name in zip(
        corr.sil_pos.tolist(), corr.contour_u.tolist(), corr.source.tolist(), corr.names.tolist()
    ):
        pair = {"silhouette": int(s), "contour": float(u)}
        if name:
            pair["name"] = str(name)
        pair["source"] = str(src)
        pairs.append(pair)
    return pairs


# ----------------------------------------------------------------------------- alignment


def _features(pts: np.ndarray) -> np.ndarray:
    """Per-point shape descriptor of a loop resampled uniformly by arc length: (K, 7)."""
    K = pts.shape[0]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    ext = np.where(hi - lo > 0, hi - lo, 1.0)
    pos = 2.0 * (pts - 0.5 * (lo + hi)) / ext  # bbox -> [-1, 1]^2
    k = max(1, K // 100)
    t = np.roll(pts, -k, axis=0) - np.roll(pts, k, axis=0)
    ang = np.arctan2(t[:, 1], t[:, 0])
    feats = [1.0 * pos, 0.5 * np.column_stack([np.cos(ang), np.sin(ang)])]
    for frac in (0.02, 0.05, 0.10):
        k = max(1, int(round(frac * K)))
        a = pts - np.roll(pts, k, axis=0)
        b = np.roll(pts, -k, axis=0) - pts
        turn = np.arctan2(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0], np.sum(a * b, axis=1)) / np.pi
        feats.append(0.5 * turn[:, None])
    return np.hstack(feats)


def _dtw_costs(M: np.ndarray, offsets: np.ndarray, penalty: float, keep: bool = False):
    """Closed-loop DTW of S samples 0..K against C samples o..o+K for every offset o (vectorized).

    Returns the total costs (B,) and, with ``keep``, the accumulated cost arrays (B, K+2, K+2)
    (index shifted by one: row/column 0 is the +inf border).
    """
    K = M.shape[0]
    B = offsets.shape[0]
    ii = np.arange(K + 1) % K
    cols = (np.arange(K + 1)[None, :] + offsets[:, None]) % K  # (B, K+1)
    c = M[ii[None, :, None], cols[:, None, :]]  # (B, K+1, K+1)
    D = np.full((B, K + 2, K + 2), np.inf)
    D[:, 1, 1] = c[:, 0, 0]
    for d in range(1, 2 * K + 1):
        i = np.arange(max(0, d - K), min(d, K) + 1)
        j = d - i
        best = np.minimum(D[:, i, j], np.minimum(D[:, i, j + 1], D[:, i + 1, j]) + penalty)
        D[:, i + 1, j + 1] = c[:, i, j] + best
    total = D[:, K + 1, K + 1].copy()
    return (total, D) if keep else (total, None)


@dataclass
class LoopAlignment:
    """A monotone cyclic alignment of S onto C (result of :func:`align_loops`).

    Attributes
    ----------
    samples : int
        K, the number of arc-length samples of each loop.
    offset : int
        Contour sample matched with silhouette sample 0.
    contour_of_sil : (K + 1,) ndarray of float
        Unwrapped contour parameter (may exceed 1) matched with silhouette parameter ``k / K``,
        non-decreasing, ``contour_of_sil[K] == contour_of_sil[0] + 1``.
    cost : float
        Mean descriptor distance along the alignment path.
    """

    samples: int
    offset: int
    contour_of_sil: np.ndarray
    cost: float

    def map(self, sil_u) -> np.ndarray:
        """Contour parameters in [0, 1) of silhouette parameters (array_like of float in [0, 1))."""
        u = np.mod(np.asarray(sil_u, dtype=np.float64), 1.0)
        grid = np.arange(self.samples + 1) / self.samples
        return np.mod(np.interp(u, grid, self.contour_of_sil), 1.0)


def align_loops(sil_xy, contour, samples: int = 256, penalty: float = 0.02) -> LoopAlignment:
    """Optimal monotone cyclic alignment of two closed curves (cyclic dynamic time warping).

    Both loops are resampled to K points by arc length from their point 0; each sample gets a
    descriptor (position normalized to its loop's bounding box, tangent direction, signed turning
    angle over 2 %, 5 % and 10 % of the perimeter: multi-scale integral curvature); DTW on the closed
    sequences searches every cyclic offset (coarse pass with K/2 samples over all offsets, then the
    best coarse offsets refined at K samples) and backtracks the best path. Non-diagonal steps pay
    ``penalty`` to discourage degenerate many-to-one matches.

    Parameters
    ----------
    sil_xy : (n, 2) array_like of float
        Silhouette loop positions, counter-clockwise.
    contour : (N, 2) array_like of float
        Contour loop, counter-clockwise, in a frame roughly aligned with ``sil_xy`` (same up).
    samples : int
        K (>= 32).
    penalty : float
        Cost of a non-diagonal DTW step.

    Returns
    -------
    LoopAlignment

    Raises
    ------
    ContourError
        A loop is malformed (see :func:`charanim_usd.fit.arclength.point_at`).
    CorrespondenceError
        ``samples`` < 32.
    """
    K = int(samples)
    if K < 32:
        raise CorrespondenceError(f"alignment needs at least 32 samples, got {samples}")
    grid = np.arange(K) / K
    fs = _features(point_at(sil_xy, grid))
    fc = _features(point_at(contour, grid))
    # coarse pass over all offsets
    K1 = K // 2
    M1 = cdist(fs[::2], fc[::2], "sqeuclidean")
    total1, _ = _dtw_costs(M1, np.arange(K1), penalty)
    M = cdist(fs, fc, "sqeuclidean")
    cands = set()
    for o in np.argsort(total1)[:3]:
        cands.update(((2 * int(o) + np.arange(-2, 3)) % K).tolist())
    cands = np.array(sorted(cands))
    total, _ = _dtw_costs(M, cands, penalty)
    o = int(cands[int(np.argmin(total))])
    _, D = _dtw_costs(M, np.array([o]), penalty, keep=True)
    D = D[0]
    # backtrack from (K, K) to (0, 0)
    i, j = K, K
    path = [(i, j)]
    while (i, j) != (0, 0):
        opts = []
        if i > 0 and j > 0:
            opts.append((D[i, j], i - 1, j - 1))
        if i > 0:
            opts.append((D[i, j + 1] + penalty, i - 1, j))
        if j > 0:
            opts.append((D[i + 1, j] + penalty, i, j - 1))
        _, i, j = min(opts)
        path.append((i, j))
    path = np.array(path[::-1])
    sums = np.bincount(path[:, 0], weights=path[:, 1], minlength=K + 1)
    counts = np.bincount(path[:, 0], minlength=K + 1)
    jmean = sums / counts
    contour_of_sil = (jmean + o) / K
    cost = float(np.mean(M[path[:, 0] % K, (path[:, 1] + o) % K]))
    return LoopAlignment(K, o, contour_of_sil, cost)


# ----------------------------------------------------------------------------- automatic pairs


def auto_correspondences(
    sil_xy,
    contour,
    *,
    joints_xy=None,
    joint_names: Sequence[str] | None = None,
    parents=None,
    contour_joints: Mapping[str, np.ndarray] | None = None,
    samples: int = 256,
    window: float = 0.03,
    pins: Mapping[str, np.ndarray] | None = None,
    pinned: Sequence[str] = (),
    pins_annotated: Sequence[str] = (),
) -> Correspondences:
    """Correspondences found without a user.

    Landmarks (:data:`charanim_usd.fit.landmarks.LANDMARK_ORDER`, 12 for a humanoid) are found on S
    from the template's skeleton (or from geometry alone when no joints are given). On C:

    - with ``contour_joints`` (2D joint annotations), by the same landmark definitions guided by the
      annotated joints: source ``"annotation"``;
    - otherwise through :func:`align_loops`: each S landmark's arc-length parameter is mapped onto C,
      then moved to the local extremum of the landmark's direction on C (e.g. the highest contour
      point for the head top) if that extremum lies strictly inside a window of ``+- window`` of the
      perimeter around the mapped point; otherwise the mapped point is kept: source ``"auto"``.

    Landmarks whose contour position would break the cyclic order are dropped with a logged warning,
    as are landmarks sharing a silhouette vertex.

    Parameters
    ----------
    sil_xy : (n, 2) array_like of float
        Silhouette loop positions in front view space, counter-clockwise.
    contour : (N, 2) array_like of float
        Contour loop in front view space (or any y-up frame roughly aligned with S), counter-clockwise.
    joints_xy : (J, 2) array_like of float, optional
        Front-view positions of the template's joints.
    joint_names : sequence of str, optional
        Length J.
    parents : (J,) array_like of int, optional
    contour_joints : mapping of str -> (2,) array_like, optional
        CHARACTER-side joint roles of the drawing in the contour's frame, e.g. from
        :func:`charanim_usd.fit.annotations.annotation_roles`.
    samples : int
        Arc-length samples of the alignment.
    window : float
        Half-width, as a fraction of C's perimeter, of the extremum search around a mapped landmark.
    pins : mapping of str -> (2,) array_like, optional
        CHARACTER-side joint roles of the drawing in the contour's frame (its estimated pose, all of
        its joints: they decide the screen sides) for the limb-joint landmarks
        (:data:`~charanim_usd.fit.landmarks.LIMB_JOINT_LANDMARKS`) of the ``pinned`` roles: each is
        found on S from the template's joint and on C from the drawing's, between the contour
        positions of the pairs already made (source ``"auto"``, ``"annotation"`` for the roles in
        ``pins_annotated``).
    pinned : sequence of str
        Character-side roles (``left_elbow``, ``right_foot``, ...) to pin.
    pins_annotated : sequence of str
        The ``pinned`` roles whose position is an annotation.

    Returns
    -------
    Correspondences
        Canonical order (smallest silhouette position first), validated for ``n = len(sil_xy)``.

    Raises
    ------
    CorrespondenceError
        Fewer than 3 landmarks survive, or inputs are malformed.
    ContourError
        A loop is malformed.
    """
    sil_xy = np.asarray(sil_xy, dtype=np.float64)
    contour = np.asarray(contour, dtype=np.float64)
    if joints_xy is not None:
        if joint_names is None or parents is None:
            raise CorrespondenceError("joints_xy needs joint_names and parents")
        sil_lms = skeleton_landmarks(sil_xy, joints_xy, joint_names, parents, limb_joints=bool(pinned))
    else:
        sil_lms = find_landmarks(sil_xy, what="silhouette")
    limb_lms = [lm for lm in sil_lms if lm.name in LIMB_JOINT_LANDMARKS]
    sil_lms = [lm for lm in sil_lms if lm.name not in LIMB_JOINT_LANDMARKS]
    rows = _landmark_pairs(sil_xy, contour, sil_lms, contour_joints, samples, window)
    if pins is not None and pinned and limb_lms:
        rows = _with_pins(rows, contour, limb_lms, pins, pinned, pins_annotated)
    rows = _consistent_pairs(rows)
    corr = Correspondences(
        np.array([r[0] for r in rows], dtype=np.int64),
        np.array([r[1] for r in rows]),
        np.array([r[2] for r in rows], dtype=object),
        np.array([r[3] for r in rows], dtype=object),
    )
    corr.validate(sil_xy.shape[0])
    return corr


def _quietly(fn, *args, **kwargs):
    """``fn(*args, **kwargs)`` with the landmark finder's warnings held back (a second look at a loop
    whose warnings were already given)."""
    logger = logging.getLogger("charanim_usd.fit.landmarks")
    before = logger.disabled
    logger.disabled = True
    try:
        return fn(*args, **kwargs)
    finally:
        logger.disabled = before


def _landmark_pairs(sil_xy, contour, sil_lms, contour_joints, samples, window) -> list[tuple]:
    """One (silhouette position, contour parameter, source, name) row per silhouette landmark: from the
    annotation-guided contour landmark of the same name, else from the loop alignment (refined to the
    landmark direction's extremum within the window)."""
    N = contour.shape[0]
    u_sil = arc_length_parameters(sil_xy)
    u_con = arc_length_parameters(contour)
    con_by_name: dict[str, Landmark] = {}
    guided: set = set()  # the contour landmarks the annotations moved
    if contour_joints is not None:
        plain = {lm.name: lm.index for lm in _quietly(find_landmarks, contour, None, what="contour")}
        for lm in find_landmarks(contour, screen_roles(contour_joints), what="contour"):
            con_by_name[lm.name] = lm
            if plain.get(lm.name) != lm.index:
                guided.add(lm.name)
    alignment = None
    rows = []
    for lm in sil_lms:
        if lm.name in con_by_name:
            # 'annotation' only where the annotations decided the place (a landmark found by the
            # outline's geometry alone, the annotations notwithstanding, is 'auto')
            source = SOURCE_ANNOTATION if lm.name in guided else SOURCE_AUTO
            rows.append((lm.index, float(u_con[con_by_name[lm.name].index]), source, lm.name))
            continue
        if alignment is None:
            alignment = align_loops(sil_xy, contour, samples=samples)
            log.debug(
                "S/C alignment: offset %d of %d samples, mean cost %.4g",
                alignment.offset,
                alignment.samples,
                alignment.cost,
            )
        u = float(alignment.map(u_sil[lm.index]))
        if lm.direction is not None:
            near = int(np.argmin(np.abs(np.mod(u_con - u + 0.5, 1.0) - 0.5)))
            w = max(2, int(round(window * N)))
            k = refine_extremal(contour, near, lm.direction, w)
            if k != near:
                u = float(u_con[k])
        rows.append((lm.index, u, SOURCE_AUTO, lm.name))
    return rows


def _pinned_screen_roles(screen, pins, roles) -> set:
    """The screen-side roles (``screen``: :func:`screen_roles` of all ``pins``) of the
    character-side ``roles``."""
    given = [np.asarray(pins[r], dtype=np.float64).reshape(2) for r in roles if r in pins]
    return {k for k, v in screen.items() if any(np.array_equal(v, g) for g in given)}


def _with_pins(rows, contour, limb_lms, pins, pinned, annotated) -> list[tuple]:
    """``rows`` and the limb-joint pairs of the ``pinned`` roles, in the silhouette's order (the
    contour landmarks found between the contour positions of ``rows``' landmarks)."""
    u_con = arc_length_parameters(contour)
    ends = {r[3]: int(np.argmin(np.abs(np.mod(u_con - r[1] + 0.5, 1.0) - 0.5))) for r in rows}
    screen = screen_roles(pins)
    keep = _pinned_screen_roles(screen, pins, pinned)
    by_annotation = _pinned_screen_roles(screen, pins, annotated)
    joints = {k: v for k, v in screen.items() if k in keep}
    found = {lm.name: lm for lm in limb_joint_landmarks(contour, joints, ends)}
    out = list(rows)
    for lm in limb_lms:
        c = found.get(lm.name)
        if c is None:
            continue
        role = LIMB_JOINT_LANDMARKS[lm.name][0]
        source = SOURCE_ANNOTATION if role in by_annotation else SOURCE_AUTO
        out.append((lm.index, float(u_con[c.index]), source, lm.name))
    return sorted(out, key=lambda r: r[0])


def _consistent_pairs(rows: list[tuple]) -> list[tuple]:
    """The rows with one pair per silhouette vertex, rotated to the smallest silhouette position, in
    cyclic order on the contour (the others dropped with a logged warning).

    Raises
    ------
    CorrespondenceError
        Fewer than 3 rows are left.
    """
    seen, uniq = set(), []
    for r in rows:
        if r[0] in seen:
            log.warning("landmark %s shares silhouette vertex %d with another landmark; dropped", r[3], r[0])
            continue
        seen.add(r[0])
        uniq.append(r)
    if not uniq:
        raise CorrespondenceError("no landmarks found on the silhouette loop")
    start = int(np.argmin([r[0] for r in uniq]))
    uniq = uniq[start:] + uniq[:start]
    keep = cyclic_order_keep(np.array([r[1] for r in uniq]), 1.0)
    for r, k in zip(uniq, keep):
        if not k:
            log.warning(
                "landmark %s (silhouette %d, contour %.4f) breaks the cyclic order on the contour; dropped",
                r[3],
                r[0],
                r[1],
            )
    uniq = [r for r, k in zip(uniq, keep) if k]
    if len(uniq) < 3:
        raise CorrespondenceError(f"only {len(uniq)} consistent landmarks found; at least 3 are needed")
    return uniq
