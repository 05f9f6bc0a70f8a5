"""A bounded-size proxy of a large template mesh, and the interpolation back to every vertex.

The 2D deformation (:mod:`charanim_usd.fit.arap`) and the fold repair cost more than linearly in the
mesh's size (sparse factorization fill, the barrier's Newton systems). A template of hundreds of
thousands of points is deformed through a proxy of a few thousand vertices instead, and the result is
carried to every vertex by a fixed sparse linear map ``W`` (n, p): ``xy = W @ proxy_xy``.

How the proxy is made (all linear in the mesh's size, numpy and scipy only):

1. **Seeds.** The vertices that must stay exact (the silhouette loop) are seeds. The others are
   sampled on a 3D grid: of the vertices in a grid cell that share the cell, the connected component
   and the dominant axis and sign of their normal, the one nearest to the cell's centre is a seed.
   The normal bin keeps the front and the back of a thin part apart (they share cells but not bins);
   the component keeps every separate piece (eyes, accessories) represented. The cell size is set from
   the surface area so that about ``target`` seeds come out, and refined once on the count.
2. **Regions.** Every vertex belongs to its nearest seed along the mesh's edges (multi-source
   Dijkstra, edge lengths in 3D): geodesic Voronoi regions, so the layers that overlap in the front
   projection stay apart.
3. **Proxy triangles.** Every mesh triangle whose three corners lie in three different regions gives
   the proxy triangle of those three seeds, with the mesh triangle's orientation (the dual of the
   region adjacency, as in Voronoi-based remeshing). The proxy's vertices are mesh vertices, so it
   needs no new positions and its rest shape is the template's.
4. **Interpolation.** A seed is carried by itself (a row of ``W`` with one 1): the silhouette loop of
   the full mesh lands exactly where the proxy's does. Every other vertex gets the 3D barycentric
   coordinates of its rest position in the proxy triangle around its seed that contains it best
   (largest smallest coordinate, after projection onto the triangle's plane), clipped to be
   non-negative and renormalized, so each vertex is a convex combination of three proxy vertices
   and a proxy triangle that keeps its orientation keeps the full triangles inside it unfolded.

:class:`ProxyARAPDeformer` is the deformer built on it, with the same ``solve`` interface as
:class:`~charanim_usd.fit.arap.ARAPDeformer`.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra

from charanim_usd.core.geometry import triangle_signed_areas, vertex_normals
from charanim_usd.errors import FitError
from charanim_usd.fit.arap import ARAPDeformer

__all__ = ["ProxyMesh", "ProxyARAPDeformer", "PROXY_VERTICES", "PROXY_THRESHOLD", "make_deformer"]

PROXY_VERTICES = 6000  # interior seeds aimed at (the kept vertices come on top)
PROXY_RINGS = 2  # rings of vertices around the kept ones that are proxy vertices too
PROXY_THRESHOLD = 24000  # meshes with more vertices than this are deformed through a proxy
_CANDIDATES = 24  # proxy triangles tried per vertex at most
_OUTSIDE = 1.0  # how far (in barycentric terms) outside a proxy triangle a vertex may use it (extrapolated)


def _edges(F: np.ndarray) -> np.ndarray:
    """Unique undirected edges (E, 2) of triangles ``F`` (m, 3)."""
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    e = np.sort(e, axis=1)
    return np.unique(e, axis=0)


def _cell_seeds(P, N, comp, keep_mask, h):
    """One seed per (grid cell of size ``h``, component, normal bin): the vertex nearest the cell's
    centre; vertices in ``keep_mask`` are seeds anyway and are not sampled again."""
    lo = P.min(axis=0)
    cell = np.floor((P - lo) / h).astype(np.int64)
    axis = np.argmax(np.abs(N), axis=1)
    sign = np.take_along_axis(N, axis[:, None], axis=1)[:, 0] >= 0
    nbin = 2 * axis + sign
    dims = cell.max(axis=0) + 1
    key = ((cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]) * 6 + nbin
    key = key * (int(comp.max()) + 1) + comp
    d = np.linalg.norm(P - (lo + (cell + 0.5) * h), axis=1)
    cand = np.flatnonzero(~keep_mask)
    order = cand[np.lexsort((d[cand], key[cand]))]
    first = np.r_[True, key[order][1:] != key[order][:-1]]
    return order[first]


def _barycentric_2d(p, a, b, c):
    """2D barycentric coordinates (..., 3) of points ``p`` in triangles ``(a, b, c)`` (all (..., 2));
    -inf where a triangle is degenerate."""
    v0, v1, v2 = b - a, c - a, p - a
    den = v0[..., 0] * v1[..., 1] - v0[..., 1] * v1[..., 0]
    size = np.einsum("...i,...i", v0, v0) + np.einsum("...i,...i", v1, v1)
    ok = np.abs(den) > 1e-9 * size
    den = np.where(ok, den, 1.0)
    v = (v2[..., 0] * v1[..., 1] - v2[..., 1] * v1[..., 0]) / den
    w = (v0[..., 0] * v2[..., 1] - v0[..., 1] * v2[..., 0]) / den
    bary = np.stack([1.0 - v - w, v, w], axis=-1)
    return np.where(ok[..., None], bary, -np.inf)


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
        seeds = self._seeds(P, F, comp, keep, band, target)
        t1 = time.perf_counter()
        _, _, src = dijkstra(graph, directed=False, indices=seeds, min_only=True, return_predecessors=True)
        local = np.full(n, -1, dtype=np.int64)
        local[seeds] = np.arange(seeds.size)
        region = np.where(src >= 0, local[np.maximum(src, 0)], -1)
        region[seeds] = np.arange(seeds.size)
        self.vertices = seeds
        self._rest_xy = P[seeds, :2]
        self.region = region
        self.faces = self._dual(F, region)
        t2 = time.perf_counter()
        self.weights = self._weights(P, seeds, region, self.faces, E)
        self.timings = {"seeds": t1 - t0, "regions": t2 - t1, "weights": time.perf_counter() - t2}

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
    def _seeds(P, F, comp, keep, band, target):
        """Kept vertices first, then the band around them, then about ``target`` grid-sampled ones
        (:func:`_cell_seeds`)."""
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
            s = _cell_seeds(P, N, comp, keep_mask, h)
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
        """The (n, p) complex interpolation matrix (class docstring)."""
        n, p = len(P), len(seeds)
        is_seed = np.zeros(n, dtype=bool)
        is_seed[seeds] = True
        rows, cols, vals = [seeds], [np.arange(p)], [np.ones(p, dtype=np.complex128)]
        others = np.flatnonzero(~is_seed & (region >= 0))
        done = is_seed.copy()
        if len(T) and others.size:
            others, tri, b, in3d = ProxyMesh._containing(P, seeds, region, T, others, E)
            w = b.astype(np.complex128)
            w[in3d] = ProxyMesh._offset_weights(P, seeds, others[in3d], tri[in3d], b[in3d])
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
        return W

    @staticmethod
    def _containing(P, seeds, region, T, others, E):
        """For the mesh vertices ``others`` (q,): the proxy triangle (q, 3) that holds each best, among
        those around its region's seed and the seeds of the regions next to it (``E`` (e, 2): the mesh's
        edges), and the vertex's clipped barycentric coordinates (q, 3) in it; vertices with no
        candidate are dropped (the returned ``others``)."""
        n, p = len(P), len(seeds)
        inc_v = T.ravel()
        inc_t = np.repeat(np.arange(len(T)), 3)
        o = np.argsort(inc_v, kind="stable")
        inc_v, inc_t = inc_v[o], inc_t[o]
        ptr = np.searchsorted(inc_v, np.arange(p + 1))
        cnt = np.minimum(np.diff(ptr), _CANDIDATES)
        # (vertex, region) pairs: its own region and those of its neighbours
        slot = np.full(n, -1, dtype=np.int64)
        slot[others] = np.arange(len(others))
        ev = np.concatenate([E[:, 0], E[:, 1], others])
        er = np.concatenate([region[E[:, 1]], region[E[:, 0]], region[others]])
        keep = (slot[ev] >= 0) & (er >= 0)
        pair = np.unique(slot[ev[keep]] * np.int64(p) + er[keep])
        pv_, pr = pair // p, pair % p
        c = cnt[pr]
        flat_v = np.repeat(pv_, c)
        start = np.repeat(ptr[pr], c)
        within = np.arange(c.sum()) - np.repeat(np.cumsum(c) - c, c)
        flat_t = inc_t[start + within]
        # best candidate per vertex: inside in x-y first, then 3D
        x = P[others[flat_v]]
        corners = seeds[T[flat_t]]
        a, b, cc = P[corners[:, 0]], P[corners[:, 1]], P[corners[:, 2]]
        bary2 = _barycentric_2d(x[:, :2], a[:, :2], b[:, :2], cc[:, :2])
        bary3, dist = _barycentric(x, a, b, cc)
        scale = np.linalg.norm(b - a, axis=-1) + np.linalg.norm(cc - a, axis=-1) + 1e-300
        score2 = bary2.min(axis=1)
        score3 = np.minimum(bary3.min(axis=1), 0.0) - dist / scale
        # in x-y where the vertex lies in (or next to) a proxy triangle: the map is then affine on each
        # proxy triangle of the rest x-y, so nothing inside an unfolded one turns over
        use2 = score2 >= -_OUTSIDE
        score = np.where(use2, 10.0 + score2, np.maximum(score3, -9.0))
        order = np.lexsort((-score, flat_v))
        first = order[np.r_[True, flat_v[order][1:] != flat_v[order][:-1]]]
        # x-y coordinates are used as they are (outside a little: extrapolated, still exact for
        # affine maps); the 3D ones are clipped to the triangle
        w3 = np.clip(bary3[first], 0.0, None)
        w = np.where(use2[first, None], bary2[first], w3)
        s = w.sum(axis=1, keepdims=True)
        w = np.where(s > 0, w / np.where(s > 0, s, 1.0), 1.0 / 3.0)
        return others[flat_v[first]], T[flat_t[first]], w, ~use2[first]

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
        if np.unique(C).size != C.size:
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


def make_deformer(points, faces, constrained, links=None, weighting: str = "quality"):
    """The deformer for a mesh of this size: :class:`~charanim_usd.fit.arap.ARAPDeformer` up to
    ``PROXY_THRESHOLD`` vertices, :class:`ProxyARAPDeformer` above; both have ``solve(targets)``."""
    P = np.asarray(points, dtype=np.float64)
    if len(P) <= PROXY_THRESHOLD:
        return ARAPDeformer(P[:, :2], faces, constrained, links=links, weighting=weighting)
    return ProxyARAPDeformer(P, faces, constrained, links=links, weighting=weighting)
