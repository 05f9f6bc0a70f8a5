"""A bounded-size proxy of a large template mesh, and the interpolation back to every vertex.

Why a proxy on top of a better sparse solver: the full mesh's ARAP is factored by CHOLMOD
(:mod:`charanim_usd.fit.arap`; about 40 s of a heavily shared machine at 256k points, where SuperLU took
406 s unshared), but its fill still grows faster than the mesh (L has 9.5M non-zeros for step 2 alone
at 256k) and a back-substitution at 256k takes 0.15-0.35 s, too slow for an editor's drag; and the fold
repair after it (local untangler, barrier Newton steps) grows with the folded area, which grows with the
mesh. On a proxy of a bounded number of interior vertices (plus the rim) both stay near the cost of the
bundled 16k template, and carrying the result to every vertex is one sparse product (3 non-zeros a row).
The price is accuracy: the proxy's ARAP is a coarser energy, so vertices land up to a few percent of the
height from where the full-mesh solve puts them (``bench/bench_scale.py --full``).

How the proxy is made (linear in the mesh's size, numpy and scipy only):

1. **Seeds.** The vertices that must stay exact (the silhouette loop) are seeds, and so are the
   vertices within ``PROXY_RINGS`` edges of them (the rim, where the constraints pull hardest and
   where a projected mesh is seen edge-on, is kept at full resolution). The others are sampled on a
   3D grid: of the vertices that share a grid cell, a connected component and the dominant axis and
   sign of their normal, the one nearest the cell's centre is a seed. The normal bin keeps the front
   and the back of a thin part apart; the component keeps every separate piece (eyes, accessories)
   represented. The cell size is set from the surface area for about ``target`` seeds and refined once.
2. **Regions.** Every vertex belongs to its nearest seed along the mesh's edges (multi-source
   Dijkstra, 3D edge lengths): geodesic Voronoi regions, so the layers that overlap in the front
   projection stay apart.
3. **Proxy triangles.** Every mesh triangle whose corners lie in three different regions gives the
   proxy triangle of those three seeds, with the mesh triangle's orientation (the dual of the region
   adjacency, as in Voronoi-based remeshing). Proxy vertices are mesh vertices: no new positions, and
   in the rim band the proxy's triangles are the mesh's own.
4. **Interpolation** ``xy = W @ proxy_xy`` (W complex, (n, p), at most 3 non-zeros a row). A seed is
   carried by itself, so the silhouette loop lands exactly where the proxy's does. Another vertex
   takes its x-y barycentric coordinates in the proxy triangle (around its region's seed, else around
   a neighbouring region's) that holds it best, used as they are (a vertex a little outside is
   extrapolated): the map is then affine on each proxy triangle, exact for every affine motion and
   orientation-preserving inside a proxy triangle that keeps its orientation. Where no proxy triangle
   holds the vertex in x-y (edge-on parts), it takes its clipped 3D barycentric coordinates plus its
   offset from that barycentric point moved by the similarity that best maps the proxy triangle's rest
   x-y to its deformed x-y (still linear in the proxy's positions, hence the complex weights; exact for
   every similarity).

:class:`ProxyARAPDeformer` is the deformer built on it, with the same ``solve`` interface as
:class:`~charanim_usd.fit.arap.ARAPDeformer` (its re-solve is the proxy's back-substitution plus the
sparse product). The fit (:func:`charanim_usd.fit.pipeline.fit_template`) repairs the proxy's folds
(every proxy triangle, front- or back-facing: a mesh triangle inside one turns over with it), carries
the result, and leaves what the interpolation folds at the scale of the mesh's own triangles (where
a mesh triangle straddles two strongly distorted proxy triangles) to the fold repair of the full
mesh, which is local.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra

from charanim_usd.core.arrays import unique
from charanim_usd.core.geometry import barycentric_2d, triangle_signed_areas, vertex_normals
from charanim_usd.errors import FitError
from charanim_usd.fit.arap import ARAPDeformer

__all__ = ["ProxyMesh", "ProxyARAPDeformer", "PROXY_VERTICES", "PROXY_THRESHOLD", "make_deformer"]

PROXY_VERTICES = 6000  # interior seeds aimed at (the kept vertices come on top)
PROXY_RINGS = 2  # rings of vertices around the kept ones that are proxy vertices too
# meshes with more vertices than this are deformed through a proxy: below it the full solve is
# affordable (CHOLMOD) and closer to itself by definition (CesiumMan subdivided to 41k points fits the
# drawing closer with the full solve, IoU 0.995 against 0.970 through the proxy); above it the full
# mesh's fold repair dominates the fit (about 200 s of a shared machine at 256k)
PROXY_THRESHOLD = 100_000
_MIN_QUALITY = 0.05  # x-y shape quality of a proxy triangle under which the vertices it holds join the proxy
_PASSES = 1  # times the proxy is remade with those vertices
_GRADE = 2.0  # a grid cell is halved where the distance to the kept vertices is under this many cells
_CANDIDATES = 24  # proxy triangles tried per vertex at most
_OUTSIDE = 1.0  # how far (in barycentric terms) outside a proxy triangle a vertex may use it (extrapolated)


def _edges(F: np.ndarray) -> np.ndarray:
    """Unique undirected edges (E, 2) of triangles ``F`` (m, 3)."""
    a = F.ravel()
    b = F[:, [1, 2, 0]].ravel()
    n = np.int64(F.max(initial=0)) + 1
    key = unique(np.minimum(a, b) * n + np.maximum(a, b))
    return np.stack([key // n, key % n], axis=1)


def _cell_seeds(P, N, comp, keep_mask, h, level=None):
    """One seed per (grid level, grid cell, component, normal bin): the vertex nearest the cell's centre.
    A vertex of ``level`` L (n,) is binned in cells of size ``h / 2**L``; vertices in ``keep_mask`` are
    seeds anyway and are not sampled again."""
    level = np.zeros(len(P), dtype=np.int64) if level is None else level
    lo = P.min(axis=0)
    hv = (h / 2.0**level)[:, None]
    cell = np.floor((P - lo) / hv).astype(np.int64)
    axis = np.argmax(np.abs(N), axis=1)
    sign = np.take_along_axis(N, axis[:, None], axis=1)[:, 0] >= 0
    nbin = 2 * axis + sign
    d = np.linalg.norm(P - (lo + (cell + 0.5) * hv), axis=1)
    cand = np.flatnonzero(~keep_mask)
    groups = np.stack([level, cell[:, 0], cell[:, 1], cell[:, 2], nbin, comp], axis=1)[cand]
    order = np.lexsort((d[cand], *groups.T[::-1]))
    g = groups[order]
    first = np.r_[True, np.any(g[1:] != g[:-1], axis=1)]
    return cand[order[first]]


def _quality_2d(a, b, c):
    """Shape quality (...,) of triangles (a, b, c) (all (..., 2)): 4 sqrt(3) area / sum of squared edge
    lengths, 1 for an equilateral triangle, 0 for a degenerate one."""
    e0, e1, e2 = b - a, c - b, a - c
    area = 0.5 * np.abs(e0[..., 0] * (c - a)[..., 1] - e0[..., 1] * (c - a)[..., 0])
    l2 = (e0**2).sum(-1) + (e1**2).sum(-1) + (e2**2).sum(-1)
    return np.divide(4.0 * np.sqrt(3.0) * area, l2, out=np.zeros_like(l2), where=l2 > 0)


def _barycentric(p, a, b, c):
    """3D barycentric coordinates (..., 3) of points ``p`` projected onto the planes of triangles
    ``(a, b, c)`` (all (..., 3)), and the distance of ``p`` from the plane."""
    v0, v1, v2 = b - a, c - a, p - a
    d00 = np.einsum("...i,...i", v0, v0)
    d01 = np.einsum("...i,...i", v0, v1)
    d11 = np.einsum("...i,...i", v1, v1)
    d20 = np.einsum("...i,...i", v2, v0)
    d21 = np.einsum("...i,...i", v2, v1)
    den = d00 * d11 - d01 * d01
    ok = den > 1e-30 * np.maximum(d00 * d11, 1e-300)
    den = np.where(ok, den, 1.0)
    v = np.where(ok, (d11 * d20 - d01 * d21) / den, -1.0)
    w = np.where(ok, (d00 * d21 - d01 * d20) / den, -1.0)
    bary = np.stack([1.0 - v - w, v, w], axis=-1)
    nrm = np.cross(v0, v1)
    ln = np.linalg.norm(nrm, axis=-1)
    dist = np.abs(np.einsum("...i,...i", v2, nrm)) / np.maximum(ln, 1e-300)
    return bary, dist


class _Incidence:
    """The proxy triangles around each proxy vertex (at most ``_CANDIDATES`` each)."""

    def __init__(self, T: np.ndarray, p: int):
        v = T.ravel()
        o = np.argsort(v, kind="stable")
        self.tri = np.repeat(np.arange(len(T)), 3)[o]
        self.ptr = np.searchsorted(v[o], np.arange(p + 1))
        self.cnt = np.minimum(np.diff(self.ptr), _CANDIDATES)

    def candidates(self, slots: np.ndarray, seeds: np.ndarray):
        """Flat (slot, triangle) lists: every triangle around ``seeds[i]`` for ``slots[i]``."""
        c = self.cnt[seeds]
        within = np.arange(c.sum()) - np.repeat(np.cumsum(c) - c, c)
        return np.repeat(slots, c), self.tri[np.repeat(self.ptr[seeds], c) + within]


class ProxyMesh:
    """A proxy of at most about ``target`` + len(keep) vertices of a triangle mesh (module docstring).

    Parameters
    ----------
    points : (n, 3) array_like of float
        Rest positions (3D: the layers of a projected mesh are told apart by them).
    faces : (m, 3) array_like of int
    keep : (k,) array_like of int
        Vertices that must be proxy vertices (carried exactly), e.g. the silhouette loop.
    target : int
        About how many other proxy vertices to sample.

    Attributes
    ----------
    vertices : (p,) ndarray of int
        Mesh vertex of every proxy vertex; ``keep`` first, in its order.
    faces : (t, 3) ndarray of int
        Proxy triangles (indices into ``vertices``).
    weights : scipy.sparse.csr_matrix, shape (n, p)
        The interpolation: mesh positions = ``weights @ proxy positions``; rows sum to 1, at most 3
        non-zeros, a proxy vertex's row is its unit vector.
    region : (n,) ndarray of int
        Proxy vertex whose region (nearest along the edges) each mesh vertex is in.
    timings : dict
        Seconds: ``{'seeds': ..., 'regions': ..., 'weights': ...}``.
    """

    def __init__(self, points, faces, keep=(), target: int = PROXY_VERTICES, rings: int = PROXY_RINGS):
        t0 = time.perf_counter()
        P = np.asarray(points, dtype=np.float64)
        if P.ndim != 2 or P.shape[1] not in (2, 3):
            raise FitError(f"proxy: points must be an (n, 3) array, got shape {P.shape}")
        if P.shape[1] == 2:
            P = np.c_[P, np.zeros(len(P))]
        F = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        keep = np.asarray(keep, dtype=np.int64).ravel()
        n = len(P)
        E = _edges(F)
        length = np.linalg.norm(P[E[:, 0]] - P[E[:, 1]], axis=1)
        # zero-length edges (welded or repeated points) still connect: a tiny positive length
        length = np.maximum(length, 1e-12 * (float(length.max(initial=0.0)) or 1.0))
        graph = sp.coo_matrix((length, (E[:, 0], E[:, 1])), shape=(n, n)).tocsr()
        _, comp = connected_components(graph, directed=False)
        band = self._band(graph, keep, rings)
        seeds = self._seeds(P, F, comp, keep, band, target, graph)
        t1 = time.perf_counter()
        for k in range(1 + _PASSES):
            region = self._regions(graph, seeds)
            T = self._dual(F, region)
            W, poor = self._weights(P, seeds, region, T, E)
            if not poor.size or k == _PASSES:
                break
            # the vertices no good proxy triangle holds become proxy vertices, and the proxy is remade
            seeds = np.concatenate([seeds, poor])
        self.vertices = seeds
        self._rest_xy = P[seeds, :2]
        self.region = region
        self.faces = T
        self.weights = W
        self.timings = {"seeds": t1 - t0, "regions_weights": time.perf_counter() - t1}

    @staticmethod
    def _regions(graph, seeds):
        """The seed (index into ``seeds``) nearest to every vertex along the edges (n,), -1 if none."""
        _, _, src = dijkstra(graph, directed=False, indices=seeds, min_only=True, return_predecessors=True)
        local = np.full(graph.shape[0], -1, dtype=np.int64)
        local[seeds] = np.arange(seeds.size)
        region = np.where(src >= 0, local[np.maximum(src, 0)], -1)
        region[seeds] = np.arange(seeds.size)
        return region

    @staticmethod
    def _band(graph, keep, rings):
        """The vertices (b,) within ``rings`` edges of ``keep`` but not in it, ascending."""
        mask = np.zeros(graph.shape[0], dtype=bool)
        mask[keep] = True
        sym = (graph + graph.T).tocsr()
        reach = mask.copy()
        for _ in range(rings):
            reach |= (sym @ reach.astype(np.float64)) > 0
        return np.flatnonzero(reach & ~mask)

    @staticmethod
    def _seeds(P, F, comp, keep, band, target, graph=None):
        """Kept vertices first, then the band around them, then about ``target`` grid-sampled ones
        (:func:`_cell_seeds`), finer towards the kept vertices (cells halved each time the distance along
        the edges halves, down to about the mesh's edge length) so that the proxy's triangles grade from
        the full resolution at the rim to the coarse ones inside."""
        N = vertex_normals(P, F)
        keep_mask = np.zeros(len(P), dtype=bool)
        keep_mask[keep] = True
        keep_mask[band] = True
        tri = P[F]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
        h = np.sqrt(max(area, 1e-300) / max(target, 1))
        s = _cell_seeds(P, N, comp, keep_mask, h)
        if s.size:
            h *= np.sqrt(s.size / target)
        level = None
        if graph is not None and keep.size and _GRADE:
            dist = dijkstra(graph, directed=False, indices=keep, min_only=True)
            edge = float(np.mean(graph.data)) if graph.nnz else h
            top = max(0, int(np.floor(np.log2(max(h / (2.0 * edge), 1.0)))))
            with np.errstate(divide="ignore"):
                level = np.floor(np.log2(_GRADE * h / np.maximum(dist, 1e-300)))
            level = np.clip(np.nan_to_num(level, nan=0.0, posinf=top), 0, top).astype(np.int64)
        s = _cell_seeds(P, N, comp, keep_mask, h, level)
        return np.concatenate([keep, band, np.sort(s)])

    @staticmethod
    def _dual(F, region):
        """Proxy triangles: the mesh triangles with corners in three regions, once per region triple."""
        R = region[F]
        ok = (R[:, 0] != R[:, 1]) & (R[:, 1] != R[:, 2]) & (R[:, 2] != R[:, 0]) & np.all(R >= 0, axis=1)
        R = R[ok]
        if not len(R):
            return np.zeros((0, 3), dtype=np.int64)
        key = np.sort(R, axis=1)
        _, first = np.unique(key, axis=0, return_index=True)
        return R[np.sort(first)]

    @staticmethod
    def _weights(P, seeds, region, T, E):
        """The (n, p) complex interpolation matrix (class docstring), and the vertices (r,) that no proxy
        triangle of good shape in x-y holds (3D coordinates, a sliver seen from the front, or none)."""
        n, p = len(P), len(seeds)
        is_seed = np.zeros(n, dtype=bool)
        is_seed[seeds] = True
        rows, cols, vals = [seeds], [np.arange(p)], [np.ones(p, dtype=np.complex128)]
        poor = []
        others = np.flatnonzero(~is_seed & (region >= 0))
        done = is_seed.copy()
        if len(T) and others.size:
            others, tri, b, in3d = ProxyMesh._containing(P, seeds, region, T, others, E)
            w = b.astype(np.complex128)
            w[in3d] = ProxyMesh._offset_weights(P, seeds, others[in3d], tri[in3d], b[in3d])
            corner = P[seeds[tri], :2]
            quality = _quality_2d(corner[:, 0], corner[:, 1], corner[:, 2])
            poor.append(others[in3d | (quality < _MIN_QUALITY)])
            rows.append(np.repeat(others, 3))
            cols.append(tri.ravel())
            vals.append(w.ravel())
            done[others] = True
        rest = np.flatnonzero(~done)  # no proxy triangle around their seed: carried by their seed
        rows.append(rest)
        cols.append(np.maximum(region[rest], 0))
        vals.append(np.ones(rest.size, dtype=np.complex128))
        W = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, p))
        W.eliminate_zeros()
        poor.append(rest)
        return W, unique(np.concatenate(poor))

    @staticmethod
    def _containing(P, seeds, region, T, others, E):
        """For the mesh vertices ``others`` (q,): the proxy triangle (q, 3) that holds each best and the
        vertex's barycentric coordinates (q, 3) in it, and whether they are 3D ones (q,) (no proxy
        triangle holds the vertex in x-y). Candidates: the proxy triangles around the seed of the
        vertex's region, then, for a vertex none of them holds in x-y, those around the seeds of the
        regions next to it (``E`` (e, 2): the mesh's edges). Vertices with no candidate are dropped
        (the returned ``others``)."""
        inc = _Incidence(T, len(seeds))
        slot = np.full(len(P), -1, dtype=np.int64)
        slot[others] = np.arange(len(others))
        fv, ft = inc.candidates(np.arange(len(others)), region[others])
        best_t, best_s = ProxyMesh._best_2d(P, seeds, T, others, fv, ft)
        outside = np.flatnonzero(best_s < 0.0)
        if outside.size:  # the regions next to it: neighbours' regions
            mark = np.zeros(len(P), dtype=bool)
            mark[others[outside]] = True
            ev = np.concatenate([E[:, 0], E[:, 1]])
            eu = np.concatenate([E[:, 1], E[:, 0]])
            k = mark[ev] & (region[eu] >= 0) & (region[eu] != region[ev])
            pair = unique(slot[ev[k]] * np.int64(len(seeds)) + region[eu[k]])
            fv2, ft2 = inc.candidates(pair // len(seeds), pair % len(seeds))
            t2, s2 = ProxyMesh._best_2d(P, seeds, T, others, fv2, ft2, len(others))
            better = s2 > best_s
            best_t[better], best_s[better] = t2[better], s2[better]
        has = best_t >= 0
        others, best_t, best_s = others[has], best_t[has], best_s[has]
        corners = seeds[T[best_t]]
        a, b, c = P[corners[:, 0]], P[corners[:, 1]], P[corners[:, 2]]
        x = P[others]
        w = barycentric_2d(x[:, :2], a[:, :2], b[:, :2], c[:, :2])
        in3d = best_s < -_OUTSIDE
        if in3d.any():  # x-y coordinates are used as they are (extrapolated a little); 3D ones clipped
            w3, _ = _barycentric(x[in3d], a[in3d], b[in3d], c[in3d])
            w3 = np.clip(w3, 0.0, None)
            s = w3.sum(axis=1, keepdims=True)
            w[in3d] = np.where(s > 0, w3 / np.where(s > 0, s, 1.0), 1.0 / 3.0)
        return others, T[best_t], w, in3d

    @staticmethod
    def _best_2d(P, seeds, T, others, fv, ft, q=None):
        """Per vertex slot (q,): the candidate triangle (``fv``, ``ft``: flat slot and triangle lists) with
        the largest smallest x-y barycentric coordinate, and that coordinate (-inf: none)."""
        q = len(others) if q is None else q
        best_t = np.full(q, -1, dtype=np.int64)
        best_s = np.full(q, -np.inf)
        if not len(fv):
            return best_t, best_s
        corners = seeds[T[ft]]
        x = P[others[fv], :2]
        bary = barycentric_2d(x, P[corners[:, 0], :2], P[corners[:, 1], :2], P[corners[:, 2], :2])
        score = np.nan_to_num(bary.min(axis=1), nan=-np.inf)
        if np.all(fv[1:] >= fv[:-1]):  # as :meth:`_Incidence.candidates` makes them: one pass, no sort
            starts = np.flatnonzero(np.r_[True, fv[1:] != fv[:-1]])
            top = np.maximum.reduceat(score, starts)
            hit = np.flatnonzero(score == np.repeat(top, np.diff(np.r_[starts, len(fv)])))
            first = hit[np.r_[True, fv[hit][1:] != fv[hit][:-1]]]  # the first of equal scores
        else:
            order = np.lexsort((-score, fv))
            first = order[np.r_[True, fv[order][1:] != fv[order][:-1]]]
        best_t[fv[first]] = ft[first]
        best_s[fv[first]] = score[first]
        return best_t, best_s

    @staticmethod
    def _offset_weights(P, seeds, others, tri, b):
        """Complex weights (q, 3): the barycentric ones plus the vertex's offset from its barycentric
        point, moved by the similarity that best maps the proxy triangle's rest x-y to its deformed x-y
        (linear in the deformed positions, so still one matrix; exact for any 2D similarity)."""
        z = P[:, 0] + 1j * P[:, 1]
        corner = z[seeds[tri]]  # (q, 3)
        offset = z[others] - np.einsum("qk,qk->q", b, corner)
        centred = corner - corner.mean(axis=1, keepdims=True)
        den = np.einsum("qk,qk->q", centred.real, centred.real) + np.einsum(
            "qk,qk->q", centred.imag, centred.imag
        )
        ok = den > 1e-24 * np.maximum(np.abs(offset) ** 2, 1e-300)
        sim = np.where(ok[:, None], np.conj(centred) / np.where(ok, den, 1.0)[:, None], 0.0)
        # a vertex whose triangle has collapsed in x-y keeps its barycentric point (no offset)
        return b + offset[:, None] * sim

    def facing_front(self) -> np.ndarray:
        """The proxy triangles (t, 3), each ordered counter-clockwise in the rest x-y (so that a fold
        repair that only keeps front-facing triangles unfolded keeps every one of them unfolded)."""
        area = triangle_signed_areas(self._rest_xy, self.faces)
        return np.where((area < 0)[:, None], self.faces[:, ::-1], self.faces)

    def interpolate(self, proxy_xy) -> np.ndarray:
        """Positions (n, 2) of every mesh vertex from the proxy vertices' x-y (p, 2)."""
        q = np.asarray(proxy_xy, dtype=np.float64)
        z = self.weights @ (q[:, 0] + 1j * q[:, 1])
        return np.stack([z.real, z.imag], axis=1)


class ProxyARAPDeformer:
    """:class:`~charanim_usd.fit.arap.ARAPDeformer` of a large mesh through a :class:`ProxyMesh`.

    The constrained vertices are proxy vertices, so they are met exactly; every other vertex is the
    interpolation of the proxy's solve. Same interface as ``ARAPDeformer``: the constructor builds and
    factors, :meth:`solve` (what an editor calls per drag) is the proxy's back-substitution plus one
    sparse product.

    Parameters
    ----------
    points : (n, 3) or (n, 2) array_like of float
        Rest positions; x-y is what is deformed, z tells overlapping layers apart for the proxy.
    faces : (m, 3) array_like of int
    constrained : (k,) array_like of int
        The handle vertices, distinct, k >= 1.
    links : (L, 2) array_like of int, optional
        Pairs of mesh vertices kept together; those between proxy vertices are passed on, the others
        are carried by the interpolation (coincident vertices share a region and so their weights).
    weighting : {'quality', 'uniform'}
        As ``ARAPDeformer``.
    target : int
        Proxy vertices sampled besides the constrained ones.

    Attributes
    ----------
    proxy : ProxyMesh
    arap : ARAPDeformer
        The proxy's deformer.
    n_vertices : int
    constrained : (k,) ndarray of int
    timings : dict
        Seconds: ``proxy`` (building the proxy), ``build`` and ``factor`` (the proxy's ARAP).
    """

    def __init__(
        self, points, faces, constrained, links=None, weighting: str = "quality", target=PROXY_VERTICES
    ):
        t0 = time.perf_counter()
        P = np.asarray(points, dtype=np.float64)
        C = np.asarray(constrained, dtype=np.int64).ravel()
        if C.size and (C.min() < 0 or C.max() >= len(P)):
            raise FitError(f"ARAP: constrained index outside the {len(P)} vertices")
        if unique(C).size != C.size:
            raise FitError("ARAP: a constrained vertex is listed twice")
        self.proxy = ProxyMesh(P, faces, keep=C, target=target)
        self.n_vertices = len(P)
        self.constrained = C
        t1 = time.perf_counter()
        local = np.full(len(P), -1, dtype=np.int64)
        local[self.proxy.vertices] = np.arange(self.proxy.vertices.size)
        plinks = None
        if links is not None and len(links):
            L = local[np.asarray(links, dtype=np.int64).reshape(-1, 2)]
            plinks = L[np.all(L >= 0, axis=1)]
        self.arap = ARAPDeformer(
            P[self.proxy.vertices, :2], self.proxy.faces, np.arange(C.size), links=plinks, weighting=weighting
        )
        self.timings = {"proxy": t1 - t0, **self.arap.timings}

    def solve_proxy(self, constraint_positions) -> np.ndarray:
        """The proxy vertices' deformed positions (p, 2) (arguments as :meth:`solve`)."""
        return self.arap.solve(constraint_positions)

    def solve_similarity(self, constraint_positions) -> np.ndarray:
        """Step 1 only, carried to every vertex (n, 2)."""
        return self.proxy.interpolate(self.arap.solve_similarity(constraint_positions))

    def solve(self, constraint_positions) -> np.ndarray:
        """Deformed positions (n, 2) of all vertices; the constrained ones exactly at their targets.

        Parameters
        ----------
        constraint_positions : (k, 2) array_like of float
            Target of each constrained vertex, in the order of ``constrained``.

        Returns
        -------
        positions : (n, 2) ndarray of float

        Raises
        ------
        FitError
            Wrong shape or non-finite positions; non-finite solution.
        """
        return self.carry(self.arap.solve(constraint_positions), constraint_positions)

    def carry(self, proxy_xy, constraint_positions) -> np.ndarray:
        """Every vertex's position (n, 2) from the proxy's (p, 2), the constrained vertices set exactly
        to ``constraint_positions`` (k, 2) (the interpolation already puts them there to rounding)."""
        out = self.proxy.interpolate(proxy_xy)
        out[self.constrained] = np.asarray(constraint_positions, dtype=np.float64)
        return out


def make_deformer(
    points, faces, constrained, links=None, weighting: str = "quality", threshold: int | None = None
):
    """The deformer for a mesh of this size: :class:`~charanim_usd.fit.arap.ARAPDeformer` up to
    ``threshold`` vertices (by default ``PROXY_THRESHOLD``, the fit's), :class:`ProxyARAPDeformer`
    above; both have ``solve(targets)``."""
    P = np.asarray(points, dtype=np.float64)
    if len(P) <= (PROXY_THRESHOLD if threshold is None else threshold):
        return ARAPDeformer(P[:, :2], faces, constrained, links=links, weighting=weighting)
    return ProxyARAPDeformer(P, faces, constrained, links=links, weighting=weighting)
