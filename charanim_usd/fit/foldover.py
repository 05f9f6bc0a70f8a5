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

:func:`contain` pulls free vertices that ended up outside the drawing's silhouette back inside.

A patch that the deformation mirrored as a whole is a local minimum of the monotone untangler (no
vertex can move without turning another triangle over). :func:`reembed` runs first: each folded region
(the folded triangles and a few rings around them) gets a Tutte (uniform barycentric) embedding of its
free vertices with its border held, kept only where it folds less. On the bundled sample this takes
the folds left by the untangler from 271 to about 60 and the fold step from ~1.2 s to ~0.4 s, since the
untangler then has far less to do.

What these local steps leave (folds hemmed in by the pinned rim, mirrored patches wider than a
region) goes to :func:`barrier_untangle`: the foldover-free maps method of Garanzha et al. (2021),
an untangling energy with a barrier on each triangle's determinant, minimized by projected Newton on
regions of growing size around each group of folds, with a weak proximity term so that no vertex
shoots out as a spike. On the shared drawings it takes every required fit (bundled template and
CesiumMan, with the bundled drawing, char1 and char2) to zero turned-over front-facing triangles;
see ``bench/bench_fit.py`` for what it costs. Where lifting a group of folds would move a vertex
further than a tenth of the character's height (the six-armed char5, the garlic photo: the template
cannot follow the outline), the group keeps its folds rather than get a spike, and the fit warns.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["signed_areas", "folded", "reembed", "untangle", "barrier_untangle", "contain", "ear_targets"]


def signed_areas(xy: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Signed areas (m,) of triangles (m, 3) on points (n, 2): positive when counter-clockwise."""
    a, b, c = xy[faces[:, 0]], xy[faces[:, 1]], xy[faces[:, 2]]
    return 0.5 * ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1]))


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
    s0 = signed_areas(rest_xy, faces)
    if not len(s0):
        return np.zeros(0, dtype=bool)
    front = s0 > rel * np.abs(s0).max()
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
        i, j, l = np.meshgrid(np.arange(k), np.arange(k), np.arange(k), indexing="ij")
        keep = (i < j) & (j < l)
        _TRIPLES[k] = np.stack([i[keep], j[keep], l[keep]], axis=1)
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
    tr = _triples(k + 4)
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
    t[:, -1] += 1e-12 * (1.0 + np.abs(t[:, -1]))  # on a tie, stay
    q = np.argmax(t, axis=1)
    return V[np.arange(m), q]


def _front_faces(rest_xy, faces, rel):
    s0 = signed_areas(rest_xy, faces)
    if not len(s0):
        return np.zeros(0, dtype=bool), s0
    return s0 > rel * np.abs(s0).max(), s0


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
    xy = np.array(xy, dtype=np.float64, copy=True)
    rest_xy = np.asarray(rest_xy, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    n = len(xy)
    front, s0 = _front_faces(rest_xy, faces, rel)
    F = faces[front]
    area = signed_areas(xy, F)
    bad = area < 0
    if not bad.any():
        return xy, 0, 0
    is_fixed = np.zeros(n, dtype=bool)
    is_fixed[np.asarray(fixed, dtype=np.int64)] = True
    scale2 = np.abs(signed_areas(xy, faces)).sum() / max(np.abs(s0).sum(), 1e-300)
    eps = margin * s0[front] * scale2
    ptr, face_of, corner_of = _incidence(F, n)
    rows = F[:, [0, 1, 2, 1, 2, 0]].ravel()
    cols = F[:, [1, 2, 0, 0, 1, 2]].ravel()
    adj = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    adj.data[:] = 1.0
    degree = np.diff(adj.indptr).astype(np.float64)
    rng = np.random.default_rng(seed)
    moved = np.zeros(n, dtype=bool)
    stuck = np.zeros(n, dtype=bool)
    best, since = int(bad.sum()), 0
    for _ in range(iterations):
        nbad = int(np.count_nonzero(bad))
        if not nbad:
            break
        best, since = (nbad, 0) if nbad < best else (best, since + 1)
        if since > patience:
            break
        cand = np.zeros(n, dtype=bool)
        cand[F[bad].ravel()] = True
        if stuck.any():
            cand[adj[np.flatnonzero(stuck)].indices] = True
        cand &= ~is_fixed
        cv = np.flatnonzero(cand)
        if not len(cv):
            break
        # an independent set: higher priority than every candidate sharing a front-facing triangle
        prio = rng.random(n) * cand
        sub = adj[cv]
        nb = np.zeros(len(cv))
        has = np.diff(sub.indptr) > 0
        if sub.nnz:
            nb[has] = np.maximum.reduceat(prio[sub.indices], sub.indptr[:-1][has])
        sel = cv[prio[cv] > nb]
        f, N, c, valid = _half_planes(
            xy, F, sel, ptr, face_of, corner_of, np.where(area > 0, np.minimum(eps, area), eps)
        )
        P = xy[sel]
        g0 = np.einsum("mkd,md->mk", N, P) - c
        viol = valid & (g0 < 0) & (area[f] <= 0)
        has_viol = viol.any(axis=1)
        X, found = _nearest_in_kernel(P, N, c, valid)
        new = np.where((found & has_viol)[:, None], X, P)
        lp = has_viol & ~found
        if lp.any():
            radius = np.where(valid[lp], np.sqrt(np.einsum("mkd,mkd->mk", N[lp], N[lp])), 0.0).max(axis=1)
            new[lp] = _max_min(P[lp], N[lp], c[lp], valid[lp], viol[lp], radius)
        sm = ~has_viol & (degree[sel] > 0)
        if sm.any():
            # make room for a stuck neighbour: a Laplacian step, clipped so that every front-facing
            # triangle around the vertex stays at least at its current area or the margin
            d = (adj[sel[sm]] @ xy) / degree[sel[sm], None] - P[sm]
            nd = np.einsum("mkd,md->mk", N[sm], d)
            lim = np.where(valid[sm] & (nd < 0), np.maximum(g0[sm], 0.0) / np.where(nd < 0, -nd, 1.0), np.inf)
            new[sm] = P[sm] + np.minimum(1.0, 0.9 * lim.min(axis=1))[:, None] * d
        xy[sel] = new
        moved[sel[np.any(new != P, axis=1)]] = True
        stuck[:] = False
        stuck[sel[lp]] = True
        touched = np.unique(f[valid])
        area[touched] = signed_areas(xy, F[touched])
        bad = area < 0
    return xy, int(np.count_nonzero(bad)), int(np.count_nonzero(moved))


def _grow_region(F: np.ndarray, seed: np.ndarray, n: int, rings: int):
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

    xy = np.array(xy, dtype=np.float64, copy=True)
    rest_xy = np.asarray(rest_xy, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    n = len(xy)
    front, _ = _front_faces(rest_xy, faces, rel)
    F = faces[front]
    bad = signed_areas(xy, F) < 0
    if not bad.any():
        return xy, 0
    region, held = _grow_region(F, bad, n, rings)
    R = F[region]
    held[faces[~front].ravel()] = True  # rim vertices keep the layers' outlines where they are
    held[np.asarray(fixed, dtype=np.int64)] = True
    rows = R[:, [0, 1, 2, 1, 2, 0]].ravel()
    cols = R[:, [1, 2, 0, 0, 1, 2]].ravel()
    A = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    A.data[:] = 1.0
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
    before = np.bincount(fl[signed_areas(xy, R) < 0], minlength=k)
    after = np.bincount(fl[signed_areas(new, R) < 0], minlength=k)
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
    front, s0 = _front_faces(rest_xy, faces, rel)
    ear = front & np.all(pos[faces] >= 0, axis=1)
    if not ear.any():
        return targets, np.zeros(0, dtype=np.int64)
    scale2 = abs(_shoelace(targets)) / max(abs(_shoelace(rest_xy[loop])), 1e-300)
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


def _shoelace(p: np.ndarray) -> float:
    return 0.5 * float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))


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
    from scipy import ndimage

    from charanim_usd.fit.contour import mask_box

    xy = np.array(xy, dtype=np.float64, copy=True)
    mask = np.asarray(mask, dtype=bool)
    h, w = mask.shape
    inv = np.linalg.inv(np.asarray(pixel_to_stage, dtype=np.float64))
    px = np.c_[xy, np.ones(len(xy))] @ inv
    px = px[:, :2] / px[:, 2:3]
    col = np.clip(np.floor(px[:, 0]).astype(np.int64), 0, w - 1)
    row = np.clip(np.floor(px[:, 1]).astype(np.int64), 0, h - 1)
    outside_image = (px[:, 0] < 0) | (px[:, 0] >= w) | (px[:, 1] < 0) | (px[:, 1] >= h)
    out = outside_image | ~mask[row, col]
    out[np.asarray(fixed, dtype=np.int64)] = False
    if not out.any():
        return xy, 0
    if not mask.any():
        return xy, 0
    # nearest inside pixel of every outside vertex's pixel, and the direction toward the inside; on the
    # bounding box of the mask and those pixels (it holds every inside pixel: the same nearest ones),
    # not on the whole image (a photograph's character may cover a small part of it)
    rows, cols = mask_box(mask, 0)
    r0, r1 = min(rows.start, row[out].min()), max(rows.stop, row[out].max() + 1)
    c0, c1 = min(cols.start, col[out].min()), max(cols.stop, col[out].max() + 1)
    _, (ir, ic) = ndimage.distance_transform_edt(~mask[r0:r1, c0:c1], return_indices=True)
    tr, tc = ir[row[out] - r0, col[out] - c0] + r0, ic[row[out] - r0, col[out] - c0] + c0
    target = np.c_[tc + 0.5, tr + 0.5]
    step = target - px[out]
    norm = np.linalg.norm(step, axis=1, keepdims=True)
    target = target + inset * step / np.maximum(norm, 1e-12)
    moved_px = np.c_[target, np.ones(len(target))] @ np.asarray(pixel_to_stage, dtype=np.float64)
    xy[out] = moved_px[:, :2] / moved_px[:, 2:3]
    return xy, int(np.count_nonzero(out))


# --- the last resort: a barrier untangler on regions around the folds that are left ------------------

_THETA = 1.0 / 128.0  # weight of the area term against the shape term (Garanzha et al. 2021)
# Hessian of det(J) with respect to vec(J) = (J00, J01, J10, J11)
_HDET = np.array([[0.0, 0, 0, 1], [0, 0, -1, 0], [0, -1, 0, 0], [1, 0, 0, 0]])


def _chi(d, eps):
    """The regularized determinant (d + sqrt(eps^2 + d^2)) / 2, evaluated without cancellation."""
    s = np.sqrt(eps * eps + d * d)
    return np.where(d >= 0, 0.5 * (d + s), 0.5 * eps * eps / np.maximum(s - d, 1e-300))


def _fatten(P: np.ndarray, quality: float) -> np.ndarray:
    """Reference triangles (t, 3, 2) with the apex of slivers lifted off their longest edge until
    area = ``quality`` * longest edge^2 (an edge-on rim triangle would make the energy needlessly stiff)."""
    P = np.array(P, dtype=np.float64, copy=True)
    L2 = np.stack([np.sum((P[:, (i + 1) % 3] - P[:, i]) ** 2, axis=1) for i in range(3)], axis=1)
    k = np.argmax(L2, axis=1)
    r = np.arange(len(P))
    a, b, c = P[r, k], P[r, (k + 1) % 3], P[r, (k + 2) % 3]
    e = b - a
    L = np.sqrt(np.maximum(L2[r, k], 1e-300))
    nrm = np.stack([-e[:, 1], e[:, 0]], axis=1) / L[:, None]
    area = 0.5 * _cross(e, c - a)
    want = quality * L * L
    thin = area < want
    foot = a + (np.sum((c - a) * e, axis=1) / (L * L))[:, None] * e
    lifted = foot + (2.0 * want / L)[:, None] * nrm
    P[r[thin], (k[thin] + 2) % 3] = lifted[thin]
    return P


def _eigensystem(j, d, a, c, c1, c2):
    """Eigenvectors (t, 4, 4), as columns, and eigenvalues (t, 4) of the untangling energy's Hessian in J.

    The energy is isotropic, a function of I2 = |J|^2 and I3 = det J, so its Hessian has a closed-form
    eigensystem in the frame of J's signed SVD ``J = U diag(s1, s2) V^T`` (U, V rotations; B. Smith,
    F. de Goes, T. Kim, "Analytic eigensystems for isotropic distortion energies", ACM TOG 2019): the
    twist ``U [[0, -1], [1, 0]] V^T / sqrt 2`` with ``2 f_I2 + f_I3``, the flip ``U [[0, 1], [1, 0]] V^T
    / sqrt 2`` with ``2 f_I2 - f_I3``, and two scalings mixing ``U diag(1, 0) V^T`` and
    ``U diag(0, 1) V^T`` by the 2x2 Hessian of f in (s1, s2). Replaces a batched ``eigh``.
    """
    E, F = 0.5 * (j[:, 0] + j[:, 3]), 0.5 * (j[:, 0] - j[:, 3])
    G, H = 0.5 * (j[:, 2] + j[:, 1]), 0.5 * (j[:, 2] - j[:, 1])
    Q, R = np.hypot(E, H), np.hypot(F, G)
    s1, s2 = Q + R, Q - R
    a1, a2 = np.arctan2(G, F), np.arctan2(H, E)
    phi, theta = 0.5 * (a2 + a1), 0.5 * (a2 - a1)
    u0 = np.stack([np.cos(phi), np.sin(phi)], axis=-1)  # U's columns
    u1 = np.stack([-np.sin(phi), np.cos(phi)], axis=-1)
    v0 = np.stack([np.cos(theta), -np.sin(theta)], axis=-1)  # V^T's rows
    v1 = np.stack([np.sin(theta), np.cos(theta)], axis=-1)

    def outer(p, q):
        return (p[:, :, None] * q[:, None, :]).reshape(-1, 4)

    f2 = (1 - _THETA) / c  # df/dI2
    f23 = -(1 - _THETA) * c1 / c**2  # d2f/dI2 dI3
    da, dda = 2 * _THETA * d, 2 * _THETA
    f3 = (da * c - a * c1) / c**2  # df/dI3
    f33 = dda / c - 2 * da * c1 / c**2 - a * c2 / c**2 + 2 * a * c1**2 / c**3
    # the scaling block: d2f/ds_i ds_j, with dI2/ds = 2 s and dI3/ds = (s2, s1)
    A11 = 2 * f2 + 4 * s1 * s2 * f23 + s2 * s2 * f33
    A22 = 2 * f2 + 4 * s1 * s2 * f23 + s1 * s1 * f33
    A12 = f3 + 2 * (s1 * s1 + s2 * s2) * f23 + s1 * s2 * f33
    mean, half = 0.5 * (A11 + A22), np.hypot(0.5 * (A11 - A22), A12)
    ang = 0.5 * np.arctan2(2 * A12, A11 - A22)
    ca, sa = np.cos(ang)[:, None], np.sin(ang)[:, None]
    D1, D2 = outer(u0, v0), outer(u1, v1)
    r2 = np.sqrt(0.5)
    vecs = np.stack(
        [
            ca * D1 + sa * D2,
            -sa * D1 + ca * D2,
            r2 * (outer(u1, v0) - outer(u0, v1)),
            r2 * (outer(u0, v1) + outer(u1, v0)),
        ],
        axis=-1,
    )
    lam = np.stack([mean + half, mean - half, 2 * f2 + f3, 2 * f2 - f3], axis=-1)
    return vecs, lam


class _Barrier:
    """Garanzha's untangling energy of triangles ``T`` (t, 3) over the ``free`` vertices: value,
    gradient and a PSD-projected sparse Hessian, with one regularization ``eps`` per component."""

    def __init__(
        self,
        ref: np.ndarray,
        xy: np.ndarray,
        T: np.ndarray,
        free: np.ndarray,
        comp: np.ndarray,
        proximity: float = 0.1,
    ):
        self.xy, self.T, self.comp = xy, T, comp
        Dm = np.stack([ref[:, 1] - ref[:, 0], ref[:, 2] - ref[:, 0]], axis=-1)  # edges as columns
        Dinv = np.linalg.inv(Dm)
        t = len(T)
        # vec(J) = B q, q = the triangle's corners (x0, y0, x1, y1, x2, y2), J = Ds Dm^-1
        B = np.zeros((t, 4, 6))
        for i in range(2):
            for j in range(2):
                for k in range(2):
                    B[:, 2 * i + j, 2 * (k + 1) + i] += Dinv[:, k, j]
                    B[:, 2 * i + j, i] -= Dinv[:, k, j]
        self.B, self.Bt = B, np.ascontiguousarray(B.transpose(0, 2, 1))
        self.Dinv_cols = np.ascontiguousarray(Dinv.reshape(t, 4).T)  # Dinv00, Dinv01, Dinv10, Dinv11
        self.w = 1.0 / np.bincount(comp)[comp]  # every component weighs the same
        local = np.full(len(xy), -1, dtype=np.int64)
        local[free] = np.arange(len(free))
        self.free = free
        loc = local[T]
        dof = np.stack([2 * loc, 2 * loc + 1], axis=-1).reshape(t, 6)
        dof[np.repeat(loc < 0, 2, axis=1)] = -1
        self.dof = dof
        self.has = dof >= 0
        ok = (dof[:, :, None] >= 0) & (dof[:, None, :] >= 0)
        self.ok, self.rows = ok, np.broadcast_to(dof[:, :, None], (t, 6, 6))[ok]
        self.cols = np.broadcast_to(dof[:, None, :], (t, 6, 6))[ok]
        # the Hessian's CSC pattern, once: entry k of the triangles' blocks (then the diagonal) adds
        # into data[slot[k]], so each assembly is one bincount instead of a COO sort
        nf = 2 * len(free)
        rows = np.concatenate([self.rows, np.arange(nf)])
        cols = np.concatenate([self.cols, np.arange(nf)])
        keys, self.slot = np.unique(cols * nf + rows, return_inverse=True)
        self.indices = (keys % nf).astype(np.int32)
        self.indptr = np.searchsorted(keys // nf, np.arange(nf + 1)).astype(np.int32)
        # a proximity term keeps free vertices near where they start: without it a vertex that only
        # a few front-facing triangles hold can shoot far out (a spike) to lift a fold elsewhere;
        # moving every vertex of a group by one mean edge length costs ``proximity``
        vcomp = np.zeros(len(free), dtype=np.int64)
        vcomp[loc[loc >= 0]] = np.repeat(comp, 3).reshape(-1, 3)[loc >= 0]
        edge2 = np.mean(np.sum((xy[T] - xy[np.roll(T, 1, axis=1)]) ** 2, axis=2))
        self.vcomp = vcomp
        self.vcomp2 = np.repeat(vcomp, 2)
        self.x0 = xy[free].ravel().copy()
        self.wv = np.repeat(proximity / (np.bincount(vcomp)[vcomp] * max(edge2, 1e-300)), 2)

    def jacobians(self, x):
        """vec(J) (t, 4) = (J00, J01, J10, J11) of every triangle: J = Ds Dm^-1, elementwise."""
        q = self.xy.copy()
        q[self.free] = x.reshape(-1, 2)
        P = q[self.T]
        e1, e2 = (P[:, 1] - P[:, 0]).T, (P[:, 2] - P[:, 0]).T  # Ds's columns, as rows
        D = self.Dinv_cols
        return np.stack(
            [
                e1[0] * D[0] + e2[0] * D[2],
                e1[0] * D[1] + e2[0] * D[3],
                e1[1] * D[0] + e2[1] * D[2],
                e1[1] * D[1] + e2[1] * D[3],
            ],
            axis=1,
        )

    def dets(self, x):
        j = self.jacobians(x)
        return j[:, 0] * j[:, 3] - j[:, 1] * j[:, 2]

    def energy(self, x, eps_t, ncomp, derivatives=False, project=True):
        j = self.jacobians(x)
        d = j[:, 0] * j[:, 3] - j[:, 1] * j[:, 2]
        c = _chi(d, eps_t)
        a = (1 - _THETA) * np.einsum("tr,tr->t", j, j) + _THETA * (d * d + 1)
        f = a / c
        dx = x - self.x0
        per = np.bincount(self.comp, self.w * f, minlength=ncomp) + np.bincount(
            self.vcomp2, self.wv * dx * dx, minlength=ncomp
        )
        if not derivatives:
            return per
        s = np.sqrt(eps_t * eps_t + d * d)
        c1, c2 = c / s, 0.5 * eps_t * eps_t / s**3  # chi' and chi''
        gd = np.stack([j[:, 3], -j[:, 2], -j[:, 1], j[:, 0]], axis=-1)
        ga = 2 * (1 - _THETA) * j + 2 * _THETA * d[:, None] * gd
        gf = ga / c[:, None] - (a * c1 / c**2)[:, None] * gd
        if project:  # each 4x4 onto the PSD cone (the energy is polyconvex, not convex, in J)
            vecs, lam = _eigensystem(j, d, a, c, c1, c2)
            lam = np.maximum(lam, 1e-9 * np.abs(lam).max(axis=1, keepdims=True))
            # B^T (V diag(lam) V^T) B = W diag(lam) W^T with W = B^T V, the eigenvectors in corner space
            W = self.Bt @ vecs  # (t, 6, 4)
            Hq = (W * (lam * self.w[:, None])[:, None, :]) @ W.transpose(0, 2, 1)
        else:  # the exact Hessian in J
            dd = gd[:, :, None] * gd[:, None, :]
            ad = ga[:, :, None] * gd[:, None, :]
            Hf = (
                (2 * (1 - _THETA) * np.eye(4) + 2 * _THETA * (dd + d[:, None, None] * _HDET))
                / c[:, None, None]
                - (c1 / c**2)[:, None, None] * (ad + ad.transpose(0, 2, 1))
                - (a / c**2)[:, None, None] * (c2[:, None, None] * dd + c1[:, None, None] * _HDET)
                + (2 * a * c1**2 / c**3)[:, None, None] * dd
            )
            Hq = (self.Bt @ Hf @ self.B) * self.w[:, None, None]
        gq = np.einsum("tqk,tk->tq", self.Bt, gf) * self.w[:, None]
        nf = 2 * len(self.free)
        g = np.bincount(self.dof[self.has], gq[self.has], minlength=nf) + 2.0 * self.wv * dx
        data = np.bincount(
            self.slot, np.concatenate([Hq[self.ok], 2.0 * self.wv]), minlength=len(self.indices)
        )
        H = sp.csc_matrix((data, self.indices, self.indptr), shape=(nf, nf))
        return per, g, H


def _barrier_solve(bar: _Barrier, x, ncomp, stages, newton, margin, budget, patience=8):
    """Minimize the barrier energy with a decreasing eps per component (Garanzha et al. 2021, section 3),
    by projected Newton with a backtracking line search per component. ``budget`` is a one-element list
    of the triangle-steps (triangles times Newton steps) left, spent here. Returns (x, solved (ncomp,)).

    The Newton systems are symmetric positive definite (PSD-projected Hessians plus the proximity
    term's diagonal), so they are solved by a sparse LDL^T factorization (QDLDL, with AMD ordering),
    whose symbolic part is kept while the active dofs stay the same: each further step only refactors
    the values (measured on char2's first region, 2678 dofs: 1.2 ms against 4.8 ms for SuperLU)."""
    import qdldl

    comp_t = bar.comp
    solver, solver_act = None, None
    comp_dof = np.zeros(2 * len(bar.free), dtype=np.int64)
    comp_dof[bar.dof[bar.has]] = np.repeat(comp_t, 6).reshape(-1, 6)[bar.has]

    def dmin(x):
        return np.minimum.reduceat(*_grouped(bar.dets(x), comp_t, ncomp))

    dm = dmin(x)
    eps = np.sqrt(1e-12 + 0.04 * np.minimum(dm, 0.0) ** 2)
    solved = dm > margin
    active = ~solved
    best, since = dm.copy(), np.zeros(ncomp, dtype=np.int64)
    for _ in range(stages):
        if not active.any():
            break
        E0 = bar.energy(x, eps[comp_t], ncomp)
        for _ in range(newton):
            if budget[0] <= 0:
                break
            budget[0] -= len(bar.T)
            E, g, H = bar.energy(x, eps[comp_t], ncomp, derivatives=True)
            act = np.flatnonzero(active[comp_dof])
            Ha = H if len(act) == H.shape[0] else H[act][:, act].tocsc()
            diag = Ha.diagonal()  # every diagonal entry is stored (the proximity term)
            Ha.setdiag(diag + 1e-12 * np.abs(diag).max())
            if solver is not None and np.array_equal(act, solver_act):
                solver.update(Ha)
            else:
                solver, solver_act = qdldl.Solver(Ha), act
            dx = np.zeros_like(x)
            dx[act] = -solver.solve(g[act])
            slope = np.bincount(comp_dof, g * dx, minlength=ncomp)
            step = np.where(active, 1.0, 0.0)
            for _ in range(40):
                En = bar.energy(x + step[comp_dof] * dx, eps[comp_t], ncomp)
                good = np.isfinite(En) & (En <= E + 1e-4 * step * slope)
                retry = active & ~good & (step > 1e-10)
                if not retry.any():
                    break
                step = np.where(retry, 0.5 * step, step)
            step = np.where(np.isfinite(En) & (En <= E + 1e-4 * step * slope), step, 0.0)
            x = x + step[comp_dof] * dx
            if np.all(np.abs(E - En)[active] <= 1e-9 * np.abs(E[active])):
                break
        E1 = bar.energy(x, eps[comp_t], ncomp)
        dm = dmin(x)
        sigma = np.maximum(1.0 - E1 / E0, 0.6)
        mu = (1.0 - sigma) * _chi(dm, eps)
        eps = np.where(dm < mu, 2.0 * np.sqrt(np.maximum(mu * (mu - dm), 0.0)), 1e-10)
        solved |= active & (dm > margin)
        improved = dm > best + 1e-3 * np.abs(best)
        best = np.maximum(best, dm)
        since = np.where(improved, 0, since + 1)
        active &= ~solved & (since < patience) & (budget[0] > 0)
    return x, solved


def _grouped(values, groups, ngroups):
    """``values`` sorted by group and the reduceat offsets (every group non-empty)."""
    order = np.argsort(groups, kind="stable")
    starts = np.searchsorted(groups[order], np.arange(ngroups))
    return values[order], starts


def barrier_untangle(
    rest_xy,
    xy,
    faces,
    fixed,
    rings=(4, 12, 36, 1, 3, 9, 27),
    rel: float = 1e-6,
    quality: float = 0.05,
    margin: float = 1e-3,
    stages: int = 20,
    newton: int = 4,
    max_move: float = 0.1,
    work: int = 1_500_000,
):
    """Lift the folds that are left by a global barrier method on the regions around them.

    Follows V. Garanzha, I. Kaporin, L. Kudryavtseva, F. Protais, N. Ray, D. Sokolov, "Foldover-free
    maps in 50 lines of code" (ACM TOG 40(4), SIGGRAPH 2021): the free vertices of a region minimize
    ``sum_t (1 - theta) |J_t|^2 / chi(det J_t, eps) + theta (det J_t^2 + 1) / chi(det J_t, eps)``,
    ``J_t`` the Jacobian from the rest triangle (scaled to the region's current area; slivers
    fattened to ``quality``) to the deformed one, ``chi`` a regularized determinant whose ``eps`` is
    lowered between minimizations as in the paper until every determinant is positive; each
    minimization is a projected Newton method (per-triangle Hessians projected on the PSD cone, one
    sparse factorization per step). Unlike the local untangler, whole patches move together, so it
    lifts what :func:`untangle` and :func:`reembed` leave stuck (folds hemmed in by the pinned rim).

    A region is the front-facing triangles within ``rings`` rings of a connected group of folds; its
    border and ``fixed`` are held. Each group is solved on its own (its own ``eps``) and kept only if it
    ends with fewer folded triangles; groups that are not solved are tried again with the next, larger
    ``rings``. A group whose result moves a vertex further than ``max_move`` times the height of the
    ``fixed`` vertices (the character) is not kept either: on drawings the template cannot follow (six
    arms), lifting every fold can cost a spike, which an artist sees more than a fold.

    Parameters
    ----------
    rest_xy, xy : ndarray, shape (n, 2)
        Projected rest and deformed points; ``xy`` is not modified.
    faces : ndarray of int, shape (m, 3)
    fixed : ndarray of int, shape (k,)
        Vertices that must not move (the constrained silhouette).
    rings : sequence of int
        Region sizes tried in turn.
    rel : float
        Front-facing threshold, as in :func:`folded`.
    quality, margin : float
        Sliver threshold of the reference triangles; smallest determinant of a solved region.
    stages, newton : int
        Bounds on eps decreases and on Newton steps per decrease.
    max_move : float
        Largest move of a vertex in a kept group, relative to the height of ``fixed``.
    work : int
        Bound on the whole call's effort, in triangle-steps (triangles of a region times Newton steps;
        deterministic, unlike a time limit): bundled template + char2 needs 0.8 million, about 4 s here.

    Returns
    -------
    xy : ndarray, shape (n, 2)
        ``xy[fixed]`` unchanged; only vertices of accepted regions moved.
    remaining : int
        Front-facing triangles still turned over.
    moved : int
        Vertices that were moved.
    """
    from scipy.sparse.csgraph import connected_components

    xy = np.array(xy, dtype=np.float64, copy=True)
    rest_xy = np.asarray(rest_xy, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    n = len(xy)
    front, _ = _front_faces(rest_xy, faces, rel)
    F = faces[front]
    m = len(F)
    if not m:
        return xy, 0, 0
    is_fixed = np.zeros(n, dtype=bool)
    is_fixed[np.asarray(fixed, dtype=np.int64)] = True
    height = float(np.ptp(xy[is_fixed, 1])) if is_fixed.any() else float(np.ptp(xy[:, 1]))
    moved = np.zeros(n, dtype=bool)
    budget = [int(work)]
    for r in rings:
        bad = signed_areas(xy, F) < 0
        if not bad.any() or budget[0] <= 0:
            break
        region, held = _grow_region(F, bad, n, r)
        held |= is_fixed
        T = F[region & np.any(~held[F], axis=1)]
        if not len(T):
            continue
        # groups: free vertices joined by a region triangle (held vertices do not couple them)
        loose = ~held[T]
        rows = np.repeat(T[:, :, None], 3, axis=2)[loose[:, :, None] & loose[:, None, :]]
        cols = np.repeat(T[:, None, :], 3, axis=1)[loose[:, :, None] & loose[:, None, :]]
        A = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
        ncomp, label = connected_components(A, directed=False)
        first_free = T[np.arange(len(T)), np.argmax(loose, axis=1)]
        comp_t = label[first_free]
        used, comp_t = np.unique(comp_t, return_inverse=True)
        ncomp = len(used)
        free = np.flatnonzero(~held & np.isin(label, used) & (np.bincount(T.ravel(), minlength=n) > 0))
        # reference: rest triangles scaled per group to the group's current area
        area_now = np.bincount(comp_t, np.abs(signed_areas(xy, T)), minlength=ncomp)
        area_rest = np.bincount(comp_t, signed_areas(rest_xy, T), minlength=ncomp)
        scale = np.sqrt(area_now / np.maximum(area_rest, 1e-300))[comp_t]
        ref = _fatten(rest_xy[T] * scale[:, None, None], quality)
        bar = _Barrier(ref, xy, T, free, comp_t)
        x, solved = _barrier_solve(bar, xy[free].ravel(), ncomp, stages, newton, margin, budget)
        new = xy.copy()
        new[free] = x.reshape(-1, 2)
        # keep a group's result where it folds less (its triangles are the only ones that changed) and
        # no vertex went further than max_move of the character's height (a spike is worse than a fold)
        before = np.bincount(comp_t, signed_areas(xy, T) < 0, minlength=ncomp)
        after = np.bincount(comp_t, signed_areas(new, T) < 0, minlength=ncomp)
        label_of = np.full(n, -1, dtype=np.int64)
        label_of[free] = np.searchsorted(used, label[free])
        travel = np.zeros(ncomp)
        np.maximum.at(travel, label_of[free], np.linalg.norm(new[free] - xy[free], axis=1))
        keep = (after < before) & (travel <= max_move * height)
        take = free[keep[label_of[free]]]
        moved[take[np.any(new[take] != xy[take], axis=1)]] = True
        xy[take] = new[take]
    remaining = int(np.count_nonzero(signed_areas(xy, F) < 0))
    return xy, remaining, int(np.count_nonzero(moved))
