"""Repair of triangles that the 2D deformation turned over (fold-overs).

The ARAP solve (:mod:`charanim_usd.fit.arap`) pins every silhouette vertex on the contour. A projected
3D mesh has nearly edge-on triangles at its rim and several layers that overlap in projection; where the
drawing's outline bends differently from the template's (armpits, crotch, hands, feet), the pinned rim
can overtake free vertices next to it and front-facing triangles come out clockwise.

:func:`untangle` is a local, monotone untangler on the front-facing triangles, in the spirit of
Freitag and Plassmann, "Local optimization-based simplicial mesh untangling and improvement" (IJNME
2000): a free vertex moves only to a position where every front-facing triangle around it keeps (or
gets) a positive area, so a move never turns any other triangle over and the number of folded
triangles never grows. Per round, an independent set of candidate vertices (no two on a common
front-facing triangle; Luby's random priorities) moves at once, vectorized:

* a vertex of a folded triangle goes to the nearest point of its *kernel* (the convex polygon where all
  its front-facing triangles have area >= a small margin; exact, by enumerating the projections on
  the half-plane lines and their pairwise intersections);
* when that kernel is empty, it maximizes the smallest signed distance to the lines of its folded
  triangles while keeping the others positive (a 3-variable linear program solved by enumerating its
  vertices, the step bounded by the local edge length);
* the free front-facing neighbours of a vertex that is still stuck take a Laplacian step towards the
  mean of their neighbours, clipped to their own kernel, which makes room.

Constrained vertices never move, so the silhouette still lands exactly on the contour. A folded
triangle whose three corners are all constrained cannot be repaired here: :func:`ear_targets` moves
the middle vertex of such an "ear" (three consecutive silhouette vertices where the drawing turns the
other way than the template) a fraction of a pixel inwards before the solve.

:func:`contain` pulls free vertices that ended up outside the drawing's silhouette back inside;
:func:`pull_towards` moves vertices towards such goals monotonely, each only as far as its
front-facing triangles allow (the clean-up after the repair, :mod:`charanim_usd.fit.repair`).

A patch that the deformation mirrored as a whole is a local minimum of the monotone untangler (no
vertex can move without turning another triangle over). :func:`reembed` runs first: each folded region
(the folded triangles and a few rings around them) gets a Tutte (uniform barycentric) embedding of its
free vertices with its border held, kept only where it folds less, which leaves the untangler far less
to do.

What these local steps leave (folds hemmed in by the pinned rim, mirrored patches wider than a region)
goes to :func:`charanim_usd.fit.barrier.barrier_untangle`.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from charanim_usd.core.arrays import unique
from charanim_usd.core.geometry import signed_area, transform_points_2d
from charanim_usd.core.geometry import triangle_signed_areas as signed_areas

__all__ = [
    "folded",
    "front_faces",
    "prepare",
    "vertex_flags",
    "grow_region",
    "folds_per_group",
    "reembed",
    "untangle",
    "pull_towards",
    "contain",
    "ear_targets",
]


def folded(rest_xy: np.ndarray, xy: np.ndarray, faces: np.ndarray, rel: float = 1e-6) -> np.ndarray:
    """Front-facing triangles that are turned over.

    Parameters
    ----------
    rest_xy, xy : ndarray, shape (n, 2)
        Projected points before and after the deformation.
    faces : ndarray of int, shape (m, 3)
    rel : float
        A triangle is front-facing when its rest signed area exceeds ``rel`` times the largest one
        (edge-on rim triangles below that are neither front- nor back-facing).

    Returns
    -------
    ndarray of bool, shape (m,)
    """
    front, _ = front_faces(rest_xy, faces, rel)
    if not len(front):
        return front
    return front & (signed_areas(xy, faces) < 0)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _incidence(faces: np.ndarray, n: int):
    """CSR incidence vertex -> (face, corner): ``ptr`` (n + 1,), ``face`` and ``corner`` (3 m,)."""
    v = faces.ravel()
    order = np.argsort(v, kind="stable")
    ptr = np.zeros(n + 1, np.int64)
    np.add.at(ptr, v + 1, 1)
    return np.cumsum(ptr), order // 3, order % 3


def _half_planes(xy, faces, verts, ptr, face_of, corner_of, tau):
    """Half-planes ``N . v >= c`` saying 'triangle t around vertex v has area >= tau[t]'.

    Returns face (m, K), N (m, K, 2), c (m, K), valid (m, K) for the m vertices ``verts`` (K: largest
    number of triangles around one of them; padding is invalid).
    """
    cnt = ptr[verts + 1] - ptr[verts]
    k = int(cnt.max(initial=0))
    j = np.arange(k)
    valid = j[None, :] < cnt[:, None]
    at = np.where(valid, ptr[verts][:, None] + j[None, :], 0)
    f, cr = face_of[at], corner_of[at]
    a = xy[faces[f, (cr + 1) % 3]]
    b = xy[faces[f, (cr + 2) % 3]]
    e = b - a
    # area(v, a, b) = (a x b + (b - a) x v) / 2
    N = np.stack([-e[..., 1], e[..., 0]], axis=-1)
    c = 2.0 * tau[f] - _cross(a, b)
    return f, N, c, valid


_GROUP_ROWS = 64  # batches of fewer rows are not split by width


def _by_width(fn, P, N, c, valid, *extra):
    """``fn(P, N, c, valid, *extra)`` evaluated per group of rows of equal width (the last valid column
    of ``valid`` (m, K), plus one), the (m, K, ...) arrays ``N``, ``c``, ``valid`` and a first extra
    (m, K) mask cut to that width, the (m, ...) ``P`` and a second extra taken by row. The local solvers
    enumerate pairs and triples of a row's half-planes, a cost of K^3 to K^4 a row: padded to the
    largest star of a batch (10 triangles on the bundled template) every row pays for it, cut to its
    own (6 for most vertices) it costs about a quarter."""
    m, k = valid.shape
    width = np.where(valid.any(axis=1), k - np.argmax(valid[:, ::-1], axis=1), 1)
    # a call costs more than the rows of a small batch: few groups (stars of up to 6, of up to 8,
    # the rest), and none for a small batch
    width = np.where(width <= 6, min(6, k), np.where(width <= 8, min(8, k), k))
    groups = np.unique(width)
    if len(groups) <= 1 or m < _GROUP_ROWS:
        w = int(groups.max()) if len(groups) else k
        more = [e[:, :w] if i == 0 else e for i, e in enumerate(extra)]
        return fn(P, N[:, :w], c[:, :w], valid[:, :w], *more)
    out = None
    for w in groups:
        rows = np.flatnonzero(width == w)
        more = [e[rows, :w] if i == 0 else e[rows] for i, e in enumerate(extra)]
        res = fn(P[rows], N[rows, :w], c[rows, :w], valid[rows, :w], *more)
        res = res if isinstance(res, tuple) else (res,)
        if out is None:
            out = [np.zeros((m, *r.shape[1:]), dtype=r.dtype) for r in res]
        for o, r in zip(out, res, strict=True):
            o[rows] = r
    return tuple(out) if len(out) > 1 else out[0]


def _nearest_in_kernel(P, N, c, valid):
    """Nearest point to each P (m, 2) of the polygon {v : N_k . v >= c_k for valid k}.

    Exact for a 2D convex polygon: the nearest point is P itself, its projection on one line, or the
    intersection of two lines. Returns (points (m, 2), found (m,) bool); found is False where the
    polygon is empty.
    """
    m, k = c.shape
    nn = np.einsum("mkd,mkd->mk", N, N)
    good = valid & (nn > 0)
    tol = 1e-9 * (np.abs(c) + np.sqrt(nn) * np.abs(P).max(axis=1, keepdims=True)) + 1e-300
    s = (c - np.einsum("mkd,md->mk", N, P)) / np.where(good, nn, 1.0)
    cands = [P[:, None, :], np.where(good[..., None], P[:, None, :] + s[..., None] * N, np.inf)]
    if k >= 2:
        i, j = np.triu_indices(k, 1)
        a1, a2 = N[:, i], N[:, j]
        det = _cross(a1, a2)
        ok = good[:, i] & good[:, j] & (np.abs(det) > 1e-12 * np.sqrt(nn[:, i] * nn[:, j]))
        det = np.where(ok, det, 1.0)
        x = (c[:, i] * a2[..., 1] - c[:, j] * a1[..., 1]) / det
        y = (a1[..., 0] * c[:, j] - a2[..., 0] * c[:, i]) / det
        cands.append(np.where(ok[..., None], np.stack([x, y], -1), np.inf))
    X = np.concatenate(cands, axis=1)
    finite = np.all(np.isfinite(X), axis=2)
    X0 = np.where(finite[..., None], X, 0.0)
    g = np.einsum("mkd,mqd->mqk", N, X0) - c[:, None, :]
    feas = finite & np.all((g >= -tol[:, None, :]) | ~good[:, None, :], axis=2)
    d = np.where(feas, np.sum((X0 - P[:, None, :]) ** 2, axis=2), np.inf)
    q = np.argmin(d, axis=1)
    rows = np.arange(m)
    return X0[rows, q], np.isfinite(d[rows, q])


_TRIPLES: dict = {}


def _triples(k: int) -> np.ndarray:
    if k not in _TRIPLES:
        i, j, m = np.meshgrid(np.arange(k), np.arange(k), np.arange(k), indexing="ij")
        keep = (i < j) & (j < m)
        _TRIPLES[k] = np.stack([i[keep], j[keep], m[keep]], axis=1)
    return _TRIPLES[k]


def _max_min(P, N, c, valid, soft, radius):
    """Maximize the smallest signed distance to the ``soft`` lines, keeping the other (hard) half-planes
    and ``|v - P|_inf <= radius``: a linear program in (v, t), solved by enumerating the vertices of its
    feasible set (triples of active constraints). P itself is a candidate, so the result is never worse.
    """
    m, k = c.shape
    nrm = np.sqrt(np.einsum("mkd,mkd->mk", N, N))
    valid = valid & (nrm > 0)
    Nn = N / np.where(valid, nrm, 1.0)[..., None]
    cn = c / np.where(valid, nrm, 1.0)
    box = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])  # radius - e.(v - P) >= 0
    Nn = np.concatenate([Nn, np.broadcast_to(box, (m, 4, 2))], axis=1)
    cn = np.concatenate([cn, np.einsum("bd,md->mb", box, P) - radius[:, None]], axis=1)
    valid = np.concatenate([valid, np.ones((m, 4), bool)], axis=1)
    soft = np.concatenate([soft & valid[:, :k], np.zeros((m, 4), bool)], axis=1)
    # the optimum is a vertex with a soft constraint active (t is bounded by those only): with each
    # row's soft constraints first, only the triples whose first member may be soft are enumerated
    # (a row has one to three soft constraints: 78-186 triples of 14 constraints instead of 364)
    order = np.argsort(~soft, axis=1, kind="stable")
    Nn = np.take_along_axis(Nn, order[..., None], axis=1)
    cn, valid, soft = (np.take_along_axis(a, order, axis=1) for a in (cn, valid, soft))
    tr = _triples(k + 4)
    tr = tr[tr[:, 0] < max(int(soft.sum(axis=1).max(initial=0)), 1)]
    # Cramer's rule on the 3x3 systems [n_x n_y s] (x, y, t) = c, one per triple (s = -1 soft, 0 hard)
    nx, ny, b = Nn[..., 0][:, tr], Nn[..., 1][:, tr], cn[:, tr]
    sv = np.where(soft, -1.0, 0.0)[:, tr]
    r0, r1, r2 = (slice(None), slice(None), 0), (slice(None), slice(None), 1), (slice(None), slice(None), 2)

    def det3(a, bb, cc):
        return (
            a[r0] * (bb[r1] * cc[r2] - bb[r2] * cc[r1])
            - a[r1] * (bb[r0] * cc[r2] - bb[r2] * cc[r0])
            + a[r2] * (bb[r0] * cc[r1] - bb[r1] * cc[r0])
        )

    det = det3(nx, ny, sv)
    ok = valid[:, tr].all(axis=2) & soft[:, tr].any(axis=2) & (np.abs(det) > 1e-12)
    det = np.where(ok, det, 1.0)
    V = np.stack([det3(b, ny, sv) / det, det3(nx, b, sv) / det], axis=-1)
    V = np.where(ok[..., None], V, 0.0)
    V = np.concatenate([V, P[:, None, :]], axis=1)
    ok = np.concatenate([ok, np.ones((m, 1), bool)], axis=1)
    g = np.einsum("mkd,mqd->mqk", Nn, V) - cn[:, None, :]
    hard_ok = np.all(
        (g >= -1e-9 * (1.0 + np.abs(cn[:, None, :]))) | soft[:, None, :] | ~valid[:, None, :], axis=2
    )
    t = np.where(soft[:, None, :], g, np.inf).min(axis=2)
    t = np.where(ok & hard_ok, t, -np.inf)
    stay = np.isfinite(t[:, -1])  # P itself may break a hard half-plane (t = -inf): no tie to break
    t[stay, -1] += 1e-12 * (1.0 + np.abs(t[stay, -1]))  # on a tie, stay
    q = np.argmax(t, axis=1)
    return V[np.arange(m), q]


def front_faces(rest_xy, faces, rel):
    """Front-facing triangles (m,) bool (rest signed area above ``rel`` times the largest one) and the
    rest signed areas (m,)."""
    s0 = signed_areas(rest_xy, faces)
    if not len(s0):
        return np.zeros(0, dtype=bool), s0
    return s0 > rel * np.abs(s0).max(), s0


def prepare(rest_xy, xy, faces, rel):
    """The inputs of a repair as arrays: rest points (n, 2), a float copy of the points (n, 2), faces
    (m, 3) int64, the front-facing mask (m,) and the rest signed areas (m,) (:func:`front_faces`)."""
    xy = np.array(xy, dtype=np.float64, copy=True)
    rest_xy = np.asarray(rest_xy, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    front, s0 = front_faces(rest_xy, faces, rel)
    return rest_xy, xy, faces, front, s0


def vertex_flags(n: int, indices) -> np.ndarray:
    """(n,) bool, True at ``indices``."""
    flags = np.zeros(n, dtype=bool)
    flags[np.asarray(indices, dtype=np.int64)] = True
    return flags


def _adjacency(F: np.ndarray, n: int) -> sp.csr_matrix:
    """(n, n) 0/1 vertex adjacency through the edges of the triangles ``F`` (m, 3)."""
    rows = F[:, [0, 1, 2, 1, 2, 0]].ravel()
    cols = F[:, [1, 2, 0, 0, 1, 2]].ravel()
    adj = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    adj.data[:] = 1.0
    return adj


class _Rows:
    """Rows of a CSR matrix of ones (a vertex adjacency) gathered with numpy: scipy's row indexing
    costs a constant tens of microseconds a call, which the untangler pays several times a round."""

    def __init__(self, adj: sp.csr_matrix):
        self.indptr, self.indices = adj.indptr.astype(np.int64), adj.indices.astype(np.int64)

    def rows(self, rows: np.ndarray):
        """The rows ``rows`` (r,): their CSR ``indptr`` (r + 1,) and ``indices``, in the stored order."""
        start = self.indptr[rows]
        count = self.indptr[rows + 1] - start
        ptr = np.zeros(len(rows) + 1, dtype=np.int64)
        np.cumsum(count, out=ptr[1:])
        return ptr, self.indices[np.repeat(start - ptr[:-1], count) + np.arange(ptr[-1])]

    def sums(self, rows: np.ndarray, values: np.ndarray) -> np.ndarray:
        """``(adj @ values)[rows]`` (r, d) for rows that each have an entry: the rows' neighbours'
        ``values`` (n, d) summed in the stored order (as the sparse product adds them)."""
        start = self.indptr[rows]
        count = self.indptr[rows + 1] - start
        out = values[self.indices[start]].copy()
        for k in range(1, int(count.max(initial=0))):  # left to right, as the sparse product adds
            more = np.flatnonzero(count > k)
            out[more] += values[self.indices[start[more] + k]]
        return out


def folds_per_group(xy: np.ndarray, tris: np.ndarray, group: np.ndarray, ngroups: int) -> np.ndarray:
    """Turned-over triangles of ``tris`` (t, 3) on ``xy`` counted per group (``group`` (t,) in
    ``[0, ngroups)``): (ngroups,) int."""
    return np.bincount(group[signed_areas(xy, tris) < 0], minlength=ngroups)


def untangle(
    rest_xy,
    xy,
    faces,
    fixed,
    iterations: int = 200,
    margin: float = 0.02,
    rel: float = 1e-6,
    seed: int = 0,
    patience: int = 15,
    window: int = 0,
    progress: float = 0.02,
):
    """Lift fold-overs by monotone local moves of free vertices (see the module docstring).

    Parameters
    ----------
    rest_xy : ndarray, shape (n, 2)
        Projected rest points (decide which triangles are front-facing, as :func:`folded`).
    xy : ndarray, shape (n, 2)
        Deformed points; not modified.
    faces : ndarray of int, shape (m, 3)
    fixed : ndarray of int, shape (k,)
        Vertices that must not move (the constrained silhouette).
    iterations : int
        Upper bound on rounds (each round moves one independent set of candidate vertices).
    margin : float
        A repaired triangle gets at least ``margin`` times its rest area (scaled by the deformation's
        overall area ratio), so that it stays counter-clockwise after rounding to float32.
    rel : float
        Front-facing threshold, as in :func:`folded`.
    seed : int
        Seed of the random priorities (the result is deterministic).
    patience : int
        Stop after this many rounds without fewer folded triangles.
    window, progress : int and float
        With ``window`` > 0, also stop when the last ``window`` rounds took away less than ``progress``
        of the folds there were before them (a large repair's slow tail: the barrier method lifts it for less).

    Returns
    -------
    xy : ndarray, shape (n, 2)
        Repaired points: ``xy[fixed]`` unchanged; no front-facing triangle that was counter-clockwise
        is turned over.
    remaining : int
        Front-facing triangles still turned over (those with three fixed corners cannot be repaired).
    moved : int
        Vertices that were moved.
    """
    rest_xy, xy, faces, front, s0 = prepare(rest_xy, xy, faces, rel)
    n = len(xy)
    F = faces[front]
    area = signed_areas(xy, F)
    bad = area < 0
    if not bad.any():
        return xy, 0, 0
    is_fixed = vertex_flags(n, fixed)
    scale2 = np.abs(signed_areas(xy, faces)).sum() / max(np.abs(s0).sum(), 1e-300)
    eps = margin * s0[front] * scale2
    ptr, face_of, corner_of = _incidence(F, n)
    adj = _Rows(_adjacency(F, n))
    degree = np.diff(adj.indptr).astype(np.float64)
    rng = np.random.default_rng(seed)
    moved = np.zeros(n, dtype=bool)
    stuck = np.zeros(n, dtype=bool)
    best, since = int(bad.sum()), 0
    history = []  # folded triangles at the start of each round
    for _ in range(iterations):
        nbad = int(np.count_nonzero(bad))
        if not nbad:
            break
        best, since = (nbad, 0) if nbad < best else (best, since + 1)
        if since > patience:
            break
        history.append(nbad)
        if window and len(history) > window and history[-1 - window] - nbad < progress * history[-1 - window]:
            break
        cand = np.zeros(n, dtype=bool)
        cand[F[bad].ravel()] = True
        if stuck.any():
            cand[adj.rows(np.flatnonzero(stuck))[1]] = True
        cand &= ~is_fixed
        cv = np.flatnonzero(cand)
        if not len(cv):
            break
        # an independent set: higher priority than every candidate sharing a front-facing triangle
        sel = _independent(adj, cv, rng.random(n) * cand)
        f, N, c, valid = _half_planes(
            xy, F, sel, ptr, face_of, corner_of, np.where(area > 0, np.minimum(eps, area), eps)
        )
        P = xy[sel]
        g0 = np.einsum("mkd,md->mk", N, P) - c
        viol = valid & (g0 < 0) & (area[f] <= 0)
        has_viol = viol.any(axis=1)
        X, found = _by_width(_nearest_in_kernel, P, N, c, valid)
        new = np.where((found & has_viol)[:, None], X, P)
        lp = has_viol & ~found
        if lp.any():
            radius = np.where(valid[lp], np.sqrt(np.einsum("mkd,mkd->mk", N[lp], N[lp])), 0.0).max(axis=1)
            new[lp] = _by_width(_max_min, P[lp], N[lp], c[lp], valid[lp], viol[lp], radius)
        sm = ~has_viol & (degree[sel] > 0)
        if sm.any():
            # make room for a stuck neighbour: a Laplacian step, clipped so that every front-facing
            # triangle around the vertex stays at least at its current area or the margin
            d = adj.sums(sel[sm], xy) / degree[sel[sm], None] - P[sm]
            nd = np.einsum("mkd,md->mk", N[sm], d)
            lim = np.where(valid[sm] & (nd < 0), np.maximum(g0[sm], 0.0) / np.where(nd < 0, -nd, 1.0), np.inf)
            new[sm] = P[sm] + np.minimum(1.0, 0.9 * lim.min(axis=1))[:, None] * d
        ring = adj.rows(sel)
        new = _within_ring(P, new, xy, ring, np.diff(ring[0]) > 0)
        xy[sel] = new
        moved[sel[np.any(new != P, axis=1)]] = True
        stuck[:] = False
        stuck[sel[lp]] = True
        touched = unique(f[valid])
        area[touched] = signed_areas(xy, F[touched])
        bad = area < 0
    return xy, int(np.count_nonzero(bad)), int(np.count_nonzero(moved))


def _independent(adj: _Rows, cv: np.ndarray, prio: np.ndarray) -> np.ndarray:
    """The candidates ``cv`` whose priority (``prio`` (n,), 0 off the candidates) is above every
    neighbour's in ``adj``: an independent set (Luby)."""
    sub_ptr, sub_idx = adj.rows(cv)
    nb = np.zeros(len(cv))
    has = np.diff(sub_ptr) > 0
    if len(sub_idx):
        nb[has] = np.maximum.reduceat(prio[sub_idx], sub_ptr[:-1][has])
    return cv[prio[cv] > nb]


def pull_towards(
    rest_xy, xy, faces, fixed, moving, goal, rounds: int = 12, margin: float = 0.02, rel: float = 1e-6
):
    """Move vertices ``moving`` (q,) towards ``goal`` (q, 2), each as far along its straight path as
    its front-facing triangles allow: monotone, like :func:`untangle` (a counter-clockwise triangle
    keeps ``margin`` times its rest area, scaled as there; one under that gets no thinner), so no
    triangle turns over. Per round an independent set of the vertices short of their goal moves at
    once (a move can make room for a neighbour's in the next round); a round costs their stars.

    Parameters
    ----------
    rest_xy, xy : ndarray, shape (n, 2)
        Projected rest points (front-facing test, as :func:`folded`) and the points (not modified).
    faces : ndarray of int, shape (m, 3)
    fixed : ndarray of int
        Vertices that must not move (dropped from ``moving``).
    moving : ndarray of int, shape (q,)
        Distinct vertices.
    goal : ndarray, shape (q, 2)
    rounds, margin, rel
        Round bound; margin and front-facing threshold as in :func:`untangle`.

    Returns
    -------
    xy : ndarray, shape (n, 2)
    reached : ndarray of bool, shape (q,)
        Whether each vertex got to its goal (a fixed one counts as done, where it is).
    """
    rest_xy, xy, faces, front, s0 = prepare(rest_xy, xy, faces, rel)
    n = len(xy)
    moving, goal = np.asarray(moving, dtype=np.int64), np.asarray(goal, dtype=np.float64).reshape(-1, 2)
    reached = vertex_flags(n, fixed)[moving]
    F = faces[front]
    area = signed_areas(xy, F)
    tau = margin * s0[front] * (np.abs(signed_areas(xy, faces)).sum() / max(np.abs(s0).sum(), 1e-300))
    ptr, face_of, corner_of = _incidence(F, n)
    adj = _Rows(_adjacency(F, n))
    rng = np.random.default_rng(0)
    slot = np.full(n, -1, dtype=np.int64)
    slot[moving] = np.arange(moving.size)
    for _ in range(rounds):
        cv = moving[~reached]
        if not cv.size:
            break
        prio = np.zeros(n)
        prio[cv] = rng.random(cv.size) + 1.0
        sel = _independent(adj, cv, prio)
        f, N, c, valid = _half_planes(xy, F, sel, ptr, face_of, corner_of, tau)
        P = xy[sel]
        d = goal[slot[sel]] - P
        g0 = np.einsum("mkd,md->mk", N, P) - c
        nd = np.einsum("mkd,md->mk", N, d)
        # the slack of each half-plane; none for a triangle under the margin (it may not get thinner)
        slack = np.where(area[f] > tau[f], np.maximum(g0, 0.0), 0.0)
        lim = np.where(valid & (nd < 0), slack / np.where(nd < 0, -nd, 1.0), np.inf)
        step = np.minimum(1.0, lim.min(axis=1, initial=np.inf))
        full = step >= 1.0
        step = np.where(full, 1.0, 0.9 * step)  # short of a blocking line: rounding keeps it positive
        xy[sel] = P + step[:, None] * d
        reached[slot[sel[full]]] = True
        touched = unique(f[valid])
        area[touched] = signed_areas(xy, F[touched])
    return xy, reached


def _within_ring(P: np.ndarray, new: np.ndarray, xy: np.ndarray, ring, has: np.ndarray) -> np.ndarray:
    """Moves ``P -> new`` (k, 2) shortened so that each vertex stays inside the bounding box of its
    front-facing neighbours (``ring``: their rows of the adjacency, as ``(indptr, indices)``; ``has``: rows
    with any).

    The kernel of a vertex whose star is only partly front-facing (a rim vertex between the front
    and back layers) is unbounded, and its nearest point can lie far away: unclipped, such a move
    flings a vertex out of the body as a needle. A point on the segment from ``P`` to ``new`` keeps
    every triangle that is positive at both ends positive (a triangle's signed area is affine in one
    corner), so the clipped move is still monotone.
    """
    if not has.any():
        return new
    indptr, indices = ring
    starts = indptr[:-1][has]
    nb = xy[indices]
    lo = np.full_like(P, -np.inf)
    hi = np.full_like(P, np.inf)
    lo[has] = np.minimum.reduceat(nb, starts, axis=0)
    hi[has] = np.maximum.reduceat(nb, starts, axis=0)
    lo = np.minimum(lo, P)
    hi = np.maximum(hi, P)
    d = new - P
    with np.errstate(divide="ignore", invalid="ignore"):
        t_hi = np.where(d > 0, (hi - P) / d, np.inf)
        t_lo = np.where(d < 0, (lo - P) / d, np.inf)
    t = np.clip(np.minimum(t_hi, t_lo).min(axis=1), 0.0, 1.0)
    return P + t[:, None] * d


def grow_region(F: np.ndarray, seed: np.ndarray, n: int, rings: int):
    """Triangles (m,) bool within ``rings`` rings (through shared vertices) of the ``seed`` triangles of
    ``F`` (m, 3) on ``n`` vertices, and the vertices (n,) bool held around them: those of a triangle
    outside the region."""
    m = len(F)
    M = sp.csr_matrix((np.ones(3 * m), (np.repeat(np.arange(m), 3), F.ravel())), shape=(m, n))
    region = np.asarray(seed, dtype=bool).copy()
    for _ in range(int(rings)):
        region = (M @ ((M.T @ region.astype(np.float64)) > 0).astype(np.float64)) > 0
    held = np.ones(n, dtype=bool)
    held[F[region].ravel()] = False
    held[F[~region].ravel()] = True
    return region, held


def reembed(rest_xy, xy, faces, fixed, rings: int = 3, rel: float = 1e-6):
    """Re-embed the neighbourhood of every folded region by a Tutte embedding, where that folds less.

    A patch that the deformation mirrored as a whole (every triangle turned over, its rim free) is a
    local minimum of any monotone untangler: no single vertex can move without turning another
    triangle. Here the front-facing triangles within ``rings`` rings of the folded ones form regions;
    the free vertices of a region (those whose every triangle, front- or back-facing, lies in the region
    and that are not ``fixed``) go to the uniform-weight barycentric (Tutte) embedding of the region
    with its other vertices held where they are, following W. T. Tutte, "How to draw a graph" (Proc.
    London Math. Soc. 1963): fold-free where the held boundary is convex, and in practice much less
    folded than the mirrored patch elsewhere. A region keeps its re-embedding only if it then has fewer
    folded triangles than before; the others are left as they were. Run :func:`untangle` afterwards.

    Parameters
    ----------
    rest_xy, xy : ndarray, shape (n, 2)
        Projected rest and deformed points; ``xy`` is not modified.
    faces : ndarray of int, shape (m, 3)
    fixed : ndarray of int, shape (k,)
        Vertices that must not move (the constrained silhouette).
    rings : int
        How many rings of front-facing triangles around the folded ones a region takes in.
    rel : float
        Front-facing threshold, as in :func:`folded`.

    Returns
    -------
    xy : ndarray, shape (n, 2)
        ``xy[fixed]`` and every vertex outside an accepted region unchanged.
    accepted : int
        Regions re-embedded.
    """
    from scipy.sparse.csgraph import connected_components
    from scipy.sparse.linalg import splu

    rest_xy, xy, faces, front, _ = prepare(rest_xy, xy, faces, rel)
    n = len(xy)
    F = faces[front]
    bad = signed_areas(xy, F) < 0
    if not bad.any():
        return xy, 0
    region, held = grow_region(F, bad, n, rings)
    R = F[region]
    held[faces[~front].ravel()] = True  # rim vertices keep the layers' outlines where they are
    held[np.asarray(fixed, dtype=np.int64)] = True
    A = _adjacency(R, n)
    _, label = connected_components(A, directed=False)
    # a free component that touches no held vertex has no boundary to hang on: leave it
    touches = np.zeros(label.max() + 1, dtype=bool)
    touches[label[(A @ held.astype(np.float64) > 0) & ~held]] = True
    # a vertex with two neighbours would land on the midpoint of their edge: a degenerate triangle
    free = ~held & touches[label] & (np.diff(A.indptr) >= 3)
    fi = np.flatnonzero(free)
    if not len(fi):
        return xy, 0
    L = (sp.diags(np.asarray(A.sum(axis=1)).ravel()) - A).tocsr()
    Lf = L[fi]
    hi = np.flatnonzero(~free)
    new = xy.copy()
    new[fi] = splu(Lf[:, fi].tocsc()).solve(-(Lf[:, hi] @ xy[hi]))
    # keep a region's re-embedding only where it folds less (regions: components of the region graph)
    fl = label[R[:, 0]]
    k = label.max() + 1
    before = folds_per_group(xy, R, fl, k)
    after = folds_per_group(new, R, fl, k)
    keep = (after < before) & np.isin(np.arange(k), label[fi])
    take = free & keep[label]
    xy[take] = new[take]
    return xy, int(np.count_nonzero(keep))


def ear_targets(rest_xy, targets, faces, loop, keep=(), margin: float = 0.02, rel: float = 1e-6):
    """Move constraint targets a little inwards where a front-facing triangle has all three corners
    on the silhouette loop and the targets turn it over.

    Such an "ear" (three consecutive silhouette vertices where the drawing's outline turns the other
    way than the template's) cannot be repaired by moving free vertices. The corner that needs the
    smallest move (not one of ``keep``, the correspondences) goes perpendicular to the opposite edge
    until the triangle has ``margin`` times its rest area (scaled by the loops' area ratio): a fraction
    of a contour sample for the ears met in practice.

    Parameters
    ----------
    rest_xy : ndarray, shape (n, 2)
    targets : ndarray, shape (k, 2)
        Target of each loop vertex (``loop`` order); not modified.
    faces : ndarray of int, shape (m, 3)
    loop : ndarray of int, shape (k,)
    keep : sequence of int
        Loop positions that must not move.
    margin, rel : float
        As in :func:`untangle`.

    Returns
    -------
    targets : ndarray, shape (k, 2)
    moved : ndarray of int
        Loop positions that were moved.
    """
    targets = np.array(targets, dtype=np.float64, copy=True)
    rest_xy = np.asarray(rest_xy, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    loop = np.asarray(loop, dtype=np.int64)
    pos = np.full(len(rest_xy), -1, dtype=np.int64)
    pos[loop] = np.arange(len(loop))
    front, s0 = front_faces(rest_xy, faces, rel)
    ear = front & np.all(pos[faces] >= 0, axis=1)
    if not ear.any():
        return targets, np.zeros(0, dtype=np.int64)
    scale2 = abs(signed_area(targets)) / max(abs(signed_area(rest_xy[loop])), 1e-300)
    locked = np.zeros(len(loop), dtype=bool)
    locked[np.asarray(keep, dtype=np.int64)] = True
    moved = []
    for t in np.flatnonzero(ear):
        p = pos[faces[t]]
        tau = margin * s0[t] * scale2
        best = None
        for k in range(3):
            m, a, b = p[k], p[(k + 1) % 3], p[(k + 2) % 3]
            if locked[m]:
                continue
            e = targets[b] - targets[a]
            nrm = np.array([-e[1], e[0]])
            need = 2.0 * tau - _cross(targets[a], targets[b]) - nrm @ targets[m]
            if need <= 0:
                best = None
                break
            step = need / max(nrm @ nrm, 1e-300) * nrm
            if best is None or step @ step < best[1] @ best[1]:
                best = (m, step)
        if best is not None:
            targets[best[0]] += best[1]
            moved.append(best[0])
    return targets, np.asarray(sorted(set(moved)), dtype=np.int64)


def contain(xy, fixed, mask, pixel_to_stage, inset: float = 0.5):
    """Pull free vertices that the deformation left outside the character's silhouette back inside.

    Where the drawing has a concavity the template lacks (between a pigtail and the head, between the
    legs under a skirt), ARAP can carry interior vertices across the pinned outline. Each such free
    vertex goes to the nearest pixel inside the mask, ``inset`` pixels further in.

    Parameters
    ----------
    xy : ndarray, shape (n, 2)
        Front-view points; not modified.
    fixed : ndarray of int, shape (k,)
        Vertices that must not move.
    mask : ndarray of bool, shape (H, W)
        The image's silhouette.
    pixel_to_stage : ndarray, shape (3, 3)
        Row-vector similarity, pixel centres at +0.5 (as :class:`charanim_usd.fit.contour.Contour`).
    inset : float
        How far inside the mask (pixels) a moved vertex lands.

    Returns
    -------
    xy : ndarray, shape (n, 2)
    moved : int
        Number of vertices moved.
    """
    xy = np.array(xy, dtype=np.float64, copy=True)
    mask = np.asarray(mask, dtype=bool)
    h, w = mask.shape
    px = transform_points_2d(xy, np.linalg.inv(np.asarray(pixel_to_stage, dtype=np.float64)))
    col = np.clip(np.floor(px[:, 0]).astype(np.int64), 0, w - 1)
    row = np.clip(np.floor(px[:, 1]).astype(np.int64), 0, h - 1)
    outside_image = (px[:, 0] < 0) | (px[:, 0] >= w) | (px[:, 1] < 0) | (px[:, 1] >= h)
    out = outside_image | ~mask[row, col]
    out[np.asarray(fixed, dtype=np.int64)] = False
    if not out.any():
        return xy, 0
    if not mask.any():
        return xy, 0
    tr, tc = _nearest_inside(mask, row[out], col[out])
    target = np.c_[tc + 0.5, tr + 0.5]
    step = target - px[out]
    norm = np.linalg.norm(step, axis=1, keepdims=True)
    target = target + inset * step / np.maximum(norm, 1e-12)
    xy[out] = transform_points_2d(target, pixel_to_stage)
    return xy, int(np.count_nonzero(out))


#: Largest mask box (pixels) whose nearest-inside-pixel map :func:`_nearest_inside` keeps between calls
#: (two int32 planes: 128 MB at this size).
_KEPT_BOX = 16_000_000
_INSIDE_MAPS: list = []  # [(mask, its pixel count, _InsideMap)]: the last mask's map


class _InsideMap:
    """The nearest True pixel of a mask to every pixel of a box of it (one distance transform)."""

    def __init__(self, mask: np.ndarray, r0: int, r1: int, c0: int, c1: int):
        from scipy import ndimage

        _, (ir, ic) = ndimage.distance_transform_edt(~mask[r0:r1, c0:c1], return_indices=True)
        self.box = (r0, r1, c0, c1)
        self.rows, self.cols = (ir + r0).astype(np.int32), (ic + c0).astype(np.int32)

    def holds(self, row: np.ndarray, col: np.ndarray) -> bool:
        r0, r1, c0, c1 = self.box
        return bool(row.min() >= r0 and row.max() < r1 and col.min() >= c0 and col.max() < c1)

    def __call__(self, row: np.ndarray, col: np.ndarray):
        r0, _, c0, _ = self.box
        return self.rows[row - r0, col - c0].astype(np.int64), self.cols[row - r0, col - c0].astype(np.int64)


def _nearest_inside(mask: np.ndarray, row: np.ndarray, col: np.ndarray):
    """The nearest True pixel of ``mask`` (H, W) to each pixel (``row``, ``col``) (k,): (rows, cols).

    A Euclidean distance transform of the mask's bounding box grown by a quarter of its size, kept
    for the last mask: the fit pulls vertices in several times per drawing (after the deformation,
    after each repair round), and the transform is most of a call's cost. For pixels outside the
    kept box, the transform of the box holding the mask and those pixels is computed for that call
    (it holds every inside pixel, so both give the nearest one); never the whole image, of which a
    photograph's character may cover a small part.
    """
    from charanim_usd.fit.contour import mask_box

    h, w = mask.shape
    rows, cols = mask_box(mask, 0)
    count = int(np.count_nonzero(mask))  # a mask changed in place is not the kept one
    kept = next((m for k, n, m in _INSIDE_MAPS if k is mask and n == count), None)
    if kept is None:
        pad = max(rows.stop - rows.start, cols.stop - cols.start) // 4 + 1
        r0, r1 = max(rows.start - pad, 0), min(rows.stop + pad, h)
        c0, c1 = max(cols.start - pad, 0), min(cols.stop + pad, w)
        if (r1 - r0) * (c1 - c0) <= _KEPT_BOX:
            kept = _InsideMap(mask, r0, r1, c0, c1)
            _INSIDE_MAPS[:] = [(mask, count, kept)]
    if kept is not None and kept.holds(row, col):
        return kept(row, col)
    box = (min(rows.start, row.min()), max(rows.stop, row.max() + 1))
    box += (min(cols.start, col.min()), max(cols.stop, col.max() + 1))
    return _InsideMap(mask, *box)(row, col)
