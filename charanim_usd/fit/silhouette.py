"""The silhouette loop S of a template: the outer outline of its front view, as mesh vertex indices.

"Animating Character Images in 3D Space" matches the image contour against the template's silhouette seen
from the front. A projected closed mesh has no boundary edges, so the silhouette is the outer boundary of
the UNION of all projected triangles (x-y). It is computed in three steps:

1. **Contour edges** (numpy). Vertices that project to the same x-y are welded (exactly equal
   coordinates only, so nothing moves). A projected edge that has a non-degenerate triangle on each of
   its two sides is covered on both sides along its whole open length, so no point of it can be on the
   outline; the other edges (boundary edges, fold edges where the surface turns away from the viewer,
   non-manifold edges) are the contour edges. Every outline point lies on a contour edge (or on a vertex
   of one), so the outer boundary of the union of the triangles incident to contour edges is the outer
   boundary of the union of all triangles: only the contour edges (and, should step 2 fall back, the
   few hundred triangles of tens of thousands incident to them) are used. The side of each edge a triangle lies on comes from the sign of the triangle's
   area, so every triangle is either used whole or dropped (zero or near-zero projected area) whole.
2. **Outer rings** (shapely 2, GEOS). The union's boundary is made of contour edges only, so the
   planar arrangement of the contour edges (their line strings noded by a union, then polygonized)
   has the union's outside as its unbounded face, and its bounded faces tile the filled pieces of the
   union: their coverage union (faces that do not overlap: a cheap merge) gives each piece's outer
   ring. That overlays a few thousand segments instead of the triangles, which overlap along the
   rim's layers (at 256k points 0.2 s against 2 s for the triangles' union). Should GEOS fail on it,
   the union of the contour triangles is computed instead (GEOS OverlayNG, robust predicates; on a
   topology failure, again with snap rounding on a grid of ``eps``): the outer boundary is then the
   boundary of the unbounded piece of ``bounding box - union``, whose holes are the filled outlines of
   the disjoint pieces (this also holds where pieces of the union touch only at points, e.g. the chain
   of edge-on slivers along the rim of a smooth closed mesh). The largest piece's ring is the outline
   (of pieces of equal area, the one reaching highest, then furthest left).
3. **Loop**: the outline's coordinates that are mesh vertices (within ``eps``), in boundary order, mapped
   to vertex indices. Outline corners where two projected edges cross are no mesh vertices and are left
   out (they stay in ``outline``). Leaving one out replaces two outline segments by a chord; where such a
   chord would cross or touch another loop segment (thin overlapping limbs), the loop vertex whose
   removal changes the enclosed area least among the two segments' ends is dropped too, until the
   vertex loop is a simple polygon. So the loop is: the mesh vertices on the outer outline, in order,
   minus the few whose chords would make it self-intersect.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import shapely

from charanim_usd.core.arrays import unique
from charanim_usd.core.geometry import signed_area
from charanim_usd.errors import SilhouetteError

__all__ = ["Silhouette", "cached_silhouette_loop", "silhouette_loop"]

log = logging.getLogger(__name__)


@dataclass
class Silhouette:
    """The silhouette loop S.

    Attributes
    ----------
    loop : (k,) int64
        Indices into the input vertex array of the mesh vertices on the outer outline, in boundary order,
        counter-clockwise in front view (x right, y up), each at most once, forming a simple polygon;
        loop[0] is the topmost one (the leftmost of those). Where several vertices project to the same
        point, the lowest index stands for all of them.
    points : (k, 2) float64
        ``vertices[loop, :2]``.
    area : float
        Area enclosed by the exact outline (including crossing points), front-view units squared.
    outline : (p, 2) float64
        The exact outline polygon, crossing points included, counter-clockwise, not repeating its first
        point; it starts at ``points[0]``.
    component_areas : (c,) float64
        Areas enclosed by the outer outlines of all disjoint pieces of the projected union, largest first
        (at most ``max_components``); the loop is the outline of the first.
    """

    loop: np.ndarray
    points: np.ndarray
    area: float
    outline: np.ndarray
    component_areas: np.ndarray


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _contour_triangles(P, T):
    """Non-degenerate triangles of ``T`` (node indices into ``P`` (q, 2)), those incident to a contour
    edge, and the contour edges.

    Returns ``(kept (t, 3), contour (c, 3), edges (e, 2))``.
    """
    a, b, c = P[T[:, 0]], P[T[:, 1]], P[T[:, 2]]
    area2 = _cross(b - a, c - a)
    scale = np.maximum(
        np.maximum(np.abs(b - a).max(axis=1), np.abs(c - b).max(axis=1)), np.abs(a - c).max(axis=1)
    )
    good = np.abs(area2) > 1e-12 * scale * scale
    T, area2 = T[good], area2[good]
    m = len(T)
    E = np.concatenate([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]])
    # The third vertex is left of the directed edge a->b (b->c, c->a) iff the triangle is CCW.
    left = np.tile(area2 > 0, 3) == (E[:, 0] < E[:, 1])
    E = np.sort(E, axis=1)
    key = E[:, 0] * np.int64(len(P)) + E[:, 1]
    _, first, inv = np.unique(key, return_index=True, return_inverse=True)
    bits = np.zeros(int(inv.max()) + 1 if len(inv) else 0, dtype=np.int8)
    np.bitwise_or.at(bits, inv, np.where(left, 1, 2).astype(np.int8))
    on_contour = bits[inv] != 3
    incident = np.zeros(m, bool)
    np.logical_or.at(incident, np.tile(np.arange(m), 3), on_contour)
    return T, T[incident], E[first[bits != 3]]


def _outer_rings(P, T, eps, edges=None):
    """Exterior rings of the filled pieces of the union of triangles ``P[T]`` (shapely LinearRings).

    With the contour ``edges`` (e, 2) they come from the planar arrangement of those segments: noded
    (a union of the line strings) and polygonized, its bounded faces tile the filled pieces, so their
    coverage union (no overlaps: a cheap merge) has the same exterior rings. The union's boundary is
    made of contour edges only, so the arrangement's unbounded face is the union's outside. That is
    an overlay of e segments instead of c triangles overlapping along the rim's layers (at 256k
    points: 0.2 s against 2 s). Should GEOS fail on it, the triangles' union is computed instead.
    """
    if edges is not None and len(edges):
        try:
            noded = shapely.union_all(shapely.linestrings(P[edges]))
            faces = shapely.get_parts(shapely.polygonize(shapely.get_parts(noded)))
            if len(faces):
                pieces = shapely.get_parts(shapely.coverage_union_all(faces))
                return shapely.get_exterior_ring(pieces)
        except shapely.errors.GEOSException as exc:
            log.debug(
                "silhouette: the contour edges' arrangement failed in GEOS (%s); unioning triangles", exc
            )
    polys = shapely.polygons(P[T])
    lo, hi = P.min(axis=0), P.max(axis=0)
    pad = float((hi - lo).max())
    box = shapely.box(*(lo - pad), *(hi + pad))
    for grid in (None, eps):
        try:
            union = shapely.union_all(polys, grid_size=grid)
            outside = shapely.get_parts(shapely.difference(box, union, grid_size=grid))
            break
        except shapely.errors.GEOSException as exc:
            if grid is not None:
                raise SilhouetteError(f"the union of the projected triangles failed in GEOS: {exc}") from exc
            log.debug(
                "silhouette: GEOS overlay failed (%s); retrying with snap rounding on a %.3g grid", exc, eps
            )
    # The unbounded piece is the one whose exterior is the padded box (the largest exterior).
    ext_area = shapely.area(shapely.polygons(shapely.get_exterior_ring(outside)))
    o = outside[int(np.argmax(ext_area))]
    n = int(shapely.get_num_interior_rings(o))
    return shapely.get_interior_ring(o, np.arange(n))


def _largest_first(rings, areas) -> np.ndarray:
    """Order (r,) of the rings by area, largest first; rings whose areas agree to 1e-9 of the largest
    by their topmost point (higher first, then the leftmost), so that the choice among equal pieces
    depends on the geometry only, not on the order an overlay returned them in."""
    if not len(rings):
        return np.zeros(0, dtype=np.int64)
    top = np.empty(len(rings))
    left = np.empty(len(rings))
    for i, r in enumerate(rings):
        xy = shapely.get_coordinates(r)
        top[i] = xy[:, 1].max()
        left[i] = xy[xy[:, 1] == top[i], 0].min()
    level = np.round(areas / (1e-9 * max(float(areas.max()), 1e-300)))
    return np.lexsort((left, -top, -level))


def _vertices_on_outline(P, rep, ring, eps):
    """Nodes of ``P`` (q, 2) within ``eps`` of the closed polygon ``ring`` (p, 2), in ring order, each once.

    ``rep`` (q,) is the lowest vertex index of each node; of nodes within ``eps`` of each other, the one
    with the lowest ``rep`` is kept.

    Besides the ring's own corners this finds vertices lying on a ring segment (T-junctions, collinear
    overlapping edges, vertices of edge-on triangles); crossing points of the ring are no nodes.
    """
    p = len(ring)
    seg = shapely.linestrings(np.stack([ring, np.roll(ring, -1, axis=0)], axis=1))
    lo, hi = ring.min(axis=0) - eps, ring.max(axis=0) + eps
    cand = np.flatnonzero(np.all((lo <= P) & (hi >= P), axis=1))
    pi, si = shapely.STRtree(seg).query(shapely.points(P[cand]), predicate="dwithin", distance=eps)
    a, b = ring[si], ring[(si + 1) % p]
    w = b - a
    q = P[cand[pi]]
    t = np.clip(np.einsum("ij,ij->i", q - a, w) / np.maximum(np.einsum("ij,ij->i", w, w), 1e-300), 0.0, 1.0)
    d = np.linalg.norm(a + t[:, None] * w - q, axis=1)
    # one place per node: its nearest segment; order by segment then by position along it
    best = np.lexsort((d, pi))
    best = best[np.r_[True, pi[best][1:] != pi[best][:-1]]]
    key = (si[best] + t[best]) % p
    seq = cand[pi[best]][np.argsort(key, kind="stable")]
    if len(seq) > 1:  # a run of nodes closer than eps to each other along the outline is one loop vertex
        step = np.linalg.norm(np.diff(P[seq], axis=0, append=P[seq[:1]]), axis=1) > eps
        run = np.cumsum(np.r_[False, step[:-1]])
        if not step[-1] and run[-1] > 0:  # the last run continues the first one
            run[run == run[-1]] = 0
        # the node whose vertex index is lowest stands for its run; runs stay in outline order
        o = np.lexsort((rep[seq], run))
        seq = seq[o][np.r_[True, run[o][1:] != run[o][:-1]]]
    return seq


def _crossing_pairs(Q):
    """Pairs (i, j), i < j, of non-adjacent segments of the closed polygon Q (k, 2) that intersect or touch."""
    k = len(Q)
    if k < 4:
        return np.zeros((0, 2), np.int64)
    seg = shapely.linestrings(np.stack([Q, np.roll(Q, -1, axis=0)], axis=1))
    i, j = shapely.STRtree(seg).query(seg, predicate="intersects")
    d = (j - i) % k
    keep = (i < j) & (d != 1) & (d != k - 1)
    return np.column_stack([i[keep], j[keep]])


def _make_simple(order, Q, max_drop):
    """Drop loop vertices until the closed polygon ``Q[order]`` is simple; returns the kept positions."""
    order = np.asarray(order)
    dropped = 0
    while len(order) > 3:
        pairs = _crossing_pairs(Q[order])
        if len(pairs) == 0:
            return order, True
        k = len(order)
        # Candidates: the ends of the first offending pair's segments; drop the one whose removal changes
        # the enclosed area least (the tip of the smallest triangle prev-v-next).
        i, j = pairs[0]
        cand = np.unique(np.array([i, (i + 1) % k, j, (j + 1) % k]))
        prv, nxt = Q[order[(cand - 1) % k]], Q[order[(cand + 1) % k]]
        tri = np.abs(_cross(Q[order[cand]] - prv, nxt - prv))
        order = np.delete(order, cand[int(np.argmin(tri))])
        dropped += 1
        if dropped >= max_drop:
            break
    return order, len(_crossing_pairs(Q[order])) == 0


def silhouette_loop(vertices, faces, *, eps=None, max_components=64) -> Silhouette:
    """The front-view silhouette loop S of a template: outer boundary of the union of projected triangles.

    Follows the silhouette step of "Animating Character Images in 3D Space" (the template's outline seen
    from the front, as an ordered loop of mesh vertices); the method is described in the module docstring.

    Parameters
    ----------
    vertices : (n, 3) or (n, 2) float array
        All skinned meshes' points, concatenated, in front view space (x right, y up; z is ignored).
    faces : (m, 3) int array
        Triangles indexing ``vertices``.
    eps : float, optional
        Geometric tolerance (default ``1e-9`` times the projected bounding-box diagonal): an outline point
        within ``eps`` of a mesh vertex is that vertex; also the snap-rounding grid used if GEOS fails on
        the plain floating-point overlay.
    max_components : int
        How many disjoint pieces of the projection are reported in ``component_areas`` at most.

    Returns
    -------
    Silhouette

    Raises
    ------
    SilhouetteError
        Bad array shapes or indices, non-finite coordinates, no triangle with a non-zero projected area
        (no front-facing silhouette), or the union failed in GEOS even with snap rounding.
    """
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces)
    if V.ndim != 2 or V.shape[1] not in (2, 3) or len(V) < 3:
        raise SilhouetteError(f"vertices must be an (n, 3) array with n >= 3, got shape {V.shape}")
    if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0 or not np.issubdtype(F.dtype, np.integer):
        raise SilhouetteError(
            f"faces must be a non-empty (m, 3) integer array, got shape {F.shape} {F.dtype}"
        )
    if F.min() < 0 or F.max() >= len(V):
        raise SilhouetteError(f"faces index vertices outside 0..{len(V) - 1} (min {F.min()}, max {F.max()})")
    V2 = np.ascontiguousarray(V[:, :2])
    used = unique(F)
    if not np.all(np.isfinite(V2[used])):
        raise SilhouetteError("vertices used by faces have non-finite coordinates")
    diag = float(np.linalg.norm(V2[used].max(axis=0) - V2[used].min(axis=0)))
    if diag <= 0:
        raise SilhouetteError("all vertices project to one point: no front-facing silhouette")
    eps = float(eps) if eps is not None else 1e-9 * diag
    if not eps > 0:
        raise SilhouetteError(f"eps must be > 0, got {eps}")

    # Weld vertices with exactly the same x-y into nodes; the lowest vertex index represents a node.
    P, first, inv = np.unique(V2[used], axis=0, return_index=True, return_inverse=True)
    inv = inv.ravel()
    rep = used[first]  # np.unique's first occurrence in ascending ``used`` is the lowest index
    node_of = np.full(len(V), -1, dtype=np.int64)
    node_of[used] = inv
    kept, contour, edges = _contour_triangles(P, node_of[F])
    if len(kept) == 0:
        raise SilhouetteError(
            "every triangle is degenerate seen from the front (zero projected area): "
            "no front-facing silhouette"
        )

    rings = _outer_rings(P, contour, eps, edges)
    if len(rings) == 0:
        raise SilhouetteError("the projected triangles enclose no area: no front-facing silhouette")
    areas = shapely.area(shapely.polygons(rings))
    rank = _largest_first(rings, areas)
    ring = shapely.get_coordinates(rings[rank[0]])[:-1]
    if signed_area(ring) < 0:
        ring = ring[::-1]

    seq = _vertices_on_outline(P, rep, ring, eps)
    if len(seq) < 3:
        raise SilhouetteError(
            f"only {len(seq)} mesh vertices lie on the outer outline: no usable silhouette loop"
        )
    seq, simple = _make_simple(seq, P, max_drop=len(seq))
    if not simple:
        log.warning("silhouette: the vertex loop of %d vertices still self-intersects", len(seq))
    if signed_area(P[seq]) < 0:  # a loop left self-intersecting by _make_simple can wind either way
        seq = seq[::-1]
    loop = rep[seq]
    top = int(np.lexsort((V2[loop, 0], -V2[loop, 1]))[0])
    loop = np.roll(loop, -top)
    points = V2[loop].copy()
    start = int(np.argmin(np.linalg.norm(ring - points[0], axis=1)))
    return Silhouette(
        loop=loop,
        points=points,
        area=float(areas[rank[0]]),
        outline=np.roll(ring, -start, axis=0),
        component_areas=areas[rank[:max_components]].astype(np.float64),
    )


#: How many meshes' loops :func:`cached_silhouette_loop` keeps.
_KEPT_LOOPS = 8
_LOOPS: dict = {}  # content digest of (x-y, faces) -> Silhouette, oldest first


def cached_silhouette_loop(vertices, faces) -> Silhouette:
    """:func:`silhouette_loop` of a mesh, kept for the last few meshes (by their content).

    A template's rest-pose silhouette is the same for every drawing fitted to it: a drawing whose
    posed fit is not kept is fitted again from the rest pose, one that leaves folds is fitted again
    without its extra parts, and a batch fits many drawings to one template. The key is a digest of
    the x-y and faces (milliseconds at 256k points, against seconds for the loop), so a changed mesh
    is never served another's loop. The result is a copy (the caller may change it).
    """
    import copy
    import hashlib

    xy = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64)[:, :2])
    f = np.ascontiguousarray(np.asarray(faces, dtype=np.int64))
    key = hashlib.blake2b(
        xy.tobytes() + f.tobytes() + repr((xy.shape, f.shape)).encode(), digest_size=20
    ).digest()
    if key not in _LOOPS:
        _LOOPS[key] = silhouette_loop(vertices, faces)
        while len(_LOOPS) > _KEPT_LOOPS:
            del _LOOPS[next(iter(_LOOPS))]
    return copy.deepcopy(_LOOPS[key])
