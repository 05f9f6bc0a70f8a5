"""The silhouette loop S of a template: the outer outline of its front view, as mesh vertex indices.

"Animating Character Images in 3D Space" matches the image contour against the template's silhouette seen
from the front. A projected closed mesh has no boundary edges, so the silhouette is the outer boundary of
the UNION of all projected triangles. It is computed exactly, in the plane, by an outer-boundary walk over
the projected mesh edges (gift wrapping on the edge arrangement): start at the leftmost vertex, and at every
point take the incident edge piece that turns first counter-clockwise from the way back (so the outside stays
on the right and the loop runs counter-clockwise), walking along it only up to the first point where another
edge crosses or touches it. Edge crossings are followed through intersection points, which are not mesh
vertices and so are not part of the loop; every mesh vertex met on the outline is. A uniform grid over the
edges keeps each step local.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import SilhouetteError

__all__ = ["Silhouette", "silhouette_loop", "polygon_area"]


@dataclass
class Silhouette:
    """The silhouette loop S.

    Attributes
    ----------
    loop : (k,) int64
        Indices into the input vertex array of the mesh vertices on the outer outline, in boundary order,
        counter-clockwise in front view (x right, y up), each at most once; loop[0] is the topmost one.
        Where several vertices project to the same point (within eps), the lowest index stands for all of them.
    points : (k, 2) float64
        ``vertices[loop, :2]``.
    area : float
        Area enclosed by the exact outline (including crossing points), front-view units squared.
    outline : (p, 2) float64
        The exact outline polygon, crossing points included (CCW).
    component_areas : (c,) float64
        Areas of all disjoint pieces of the projected union found, largest first; the loop is the largest.
    """

    loop: np.ndarray
    points: np.ndarray
    area: float
    outline: np.ndarray
    component_areas: np.ndarray


def polygon_area(points) -> float:
    """Signed shoelace area of a closed (N, 2) polygon; positive when counter-clockwise (y up)."""
    p = np.asarray(points, dtype=np.float64)
    return 0.5 * float(np.dot(p[:, 0], np.roll(p[:, 1], -1)) - np.dot(np.roll(p[:, 0], -1), p[:, 1]))


class _EdgeGrid:
    """Uniform grid of edge bounding boxes (CSR): which edges may touch a query box."""

    def __init__(self, P, E, cell):
        self.P, self.E, self.h = P, E, cell
        a, b = P[E[:, 0]], P[E[:, 1]]
        self.o = P.min(axis=0) - cell
        lo = np.floor((np.minimum(a, b) - self.o) / cell).astype(np.int64)
        hi = np.floor((np.maximum(a, b) - self.o) / cell).astype(np.int64)
        self.n = (np.floor((P.max(axis=0) - self.o) / cell).astype(np.int64) + 2)
        cnt_x, cnt_y = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
        cnt = cnt_x * cnt_y
        rep = np.repeat(np.arange(len(E)), cnt)
        k = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        ix = lo[rep, 0] + k // cnt_y[rep]
        iy = lo[rep, 1] + k % cnt_y[rep]
        cell_id = ix * self.n[1] + iy
        order = np.argsort(cell_id, kind="stable")
        self.edges = rep[order]
        self.starts = np.searchsorted(cell_id[order], np.arange(self.n[0] * self.n[1] + 1))

    def query(self, lo, hi):
        i0 = np.clip(np.floor((np.asarray(lo) - self.o) / self.h).astype(np.int64), 0, self.n - 1)
        i1 = np.clip(np.floor((np.asarray(hi) - self.o) / self.h).astype(np.int64), 0, self.n - 1)
        parts = []
        for ix in range(i0[0], i1[0] + 1):
            c0 = ix * self.n[1] + i0[1]
            c1 = ix * self.n[1] + i1[1]
            parts.append(self.edges[self.starts[c0]:self.starts[c1 + 1]])
        if not parts:
            return np.zeros(0, np.int64)
        return np.unique(np.concatenate(parts))


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _walk(P, E, grid, start, eps, max_steps, trace=None):
    """One outer-boundary walk from node ``start`` (leftmost of its piece). Returns (node list, outline)."""
    p = P[start].copy()
    back = np.array([-1.0, 0.0])
    cur = start
    nodes = [start]
    outline = [p.copy()]
    first_target = None
    moves = {}
    for _ in range(max_steps):
        cand = grid.query(p - eps, p + eps)
        a, b = P[E[cand, 0]], P[E[cand, 1]]
        w = b - a
        ww = np.einsum("ij,ij->i", w, w)
        tproj = np.clip(np.einsum("ij,ij->i", p - a, w) / np.where(ww > 0, ww, 1.0), 0.0, 1.0)
        dist = np.linalg.norm(a + tproj[:, None] * w - p, axis=1)
        on = cand[dist <= eps]
        targets = np.unique(E[on].ravel())
        d = P[targets] - p
        dl = np.linalg.norm(d, axis=1)
        keep = dl > eps
        targets, d, dl = targets[keep], d[keep], dl[keep]
        if len(targets) == 0:
            raise SilhouetteError("the outline walk reached a point with no way on (degenerate projection)")
        ang = np.arctan2(_cross(back, d), d @ back) % (2 * np.pi)
        ang[ang < 1e-9] = 2 * np.pi
        best = np.flatnonzero(ang <= ang.min() + 1e-12)
        target = int(targets[best[np.argmin(dl[best])]])
        if trace is not None:
            trace.append((p.copy(), cur, target, float(ang.min())))
        if first_target is None:
            first_target = target
        elif cur == start and target == first_target:
            return nodes, np.array(outline[:-1])
        if cur >= 0:
            if (cur, target) in moves:
                # Back on a move already made: the walk has closed on itself there (it can happen when the
                # start was reached through a near-degenerate sliver); that cycle is the outline.
                i_node, i_out = moves[(cur, target)]
                return nodes[i_node:-1], np.array(outline[i_out:-1])
            moves[(cur, target)] = (len(nodes) - 1, len(outline) - 1)
        # Walk from p toward the target up to the first crossing or touching edge.
        q = P[target]
        v = q - p
        L = float(np.linalg.norm(v))
        cand = grid.query(np.minimum(p, q) - eps, np.maximum(p, q) + eps)
        a, b = P[E[cand, 0]], P[E[cand, 1]]
        w = b - a
        wl = np.linalg.norm(w, axis=1)
        ap = a - p
        den = _cross(v, w)
        tt = eps / L
        ts = eps / np.where(wl > 0, wl, 1.0)
        nonpar = np.abs(den) > 1e-12 * L * wl
        safe = np.where(nonpar, den, 1.0)
        t = _cross(ap, w) / safe
        s = _cross(ap, v) / safe
        hit = nonpar & (t > tt) & (t < 1 - tt) & (s >= -ts) & (s <= 1 + ts)
        ev_t = [t[hit]]
        ev_node = [np.where(s[hit] < ts[hit], E[cand[hit], 0], np.where(s[hit] > 1 - ts[hit], E[cand[hit], 1], -1))]
        col = ~nonpar & (np.abs(_cross(ap, v)) / L <= eps)
        for end in (0, 1):
            te = np.einsum("ij,j->i", P[E[cand[col], end]] - p, v) / (L * L)
            ok = (te > tt) & (te < 1 - tt)
            ev_t.append(te[ok])
            ev_node.append(E[cand[col][ok], end])
        ev_t = np.concatenate(ev_t)
        ev_node = np.concatenate(ev_node)
        p_old = p
        if len(ev_t):
            tmin = ev_t.min()
            near = ev_t <= tmin + tt
            vnodes = ev_node[near & (ev_node >= 0)]
            if len(vnodes):
                cur = int(vnodes[np.argmin(np.linalg.norm(P[vnodes] - (p + tmin * v), axis=1))])
                p = P[cur].copy()
            else:
                cur = -1
                p = p + tmin * v
        else:
            cur = target
            p = q.copy()
        back = p_old - p
        back /= np.linalg.norm(back)
        outline.append(p.copy())
        if cur >= 0:
            nodes.append(cur)
    raise SilhouetteError(f"the outline walk did not close after {max_steps} steps (degenerate projection)")


def silhouette_loop(vertices, faces, *, eps=None, max_components=64) -> Silhouette:
    """The front-view silhouette loop S of a template: outer boundary of the union of projected triangles.

    Parameters
    ----------
    vertices : (n, 3) or (n, 2) float array
        All skinned meshes' points, concatenated, in front view space (x right, y up; z is ignored).
    faces : (m, 3) int array
        Triangles indexing ``vertices``.
    eps : float, optional
        Geometric tolerance (default ``1e-9`` times the projected bounding-box diagonal): points closer
        than this coincide (vertices are welded on a grid of this size).
    max_components : int
        How many disjoint pieces of the projection are traced at most.

    Returns
    -------
    Silhouette

    Raises
    ------
    SilhouetteError
        Bad array shapes or indices, no triangle with a non-zero projected area (no front-facing
        silhouette), or the walk failed to close.
    """
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces)
    if V.ndim != 2 or V.shape[1] not in (2, 3) or len(V) < 3:
        raise SilhouetteError(f"vertices must be an (n, 3) array with n >= 3, got shape {V.shape}")
    if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0 or not np.issubdtype(F.dtype, np.integer):
        raise SilhouetteError(f"faces must be a non-empty (m, 3) integer array, got shape {F.shape} {F.dtype}")
    if F.min() < 0 or F.max() >= len(V):
        raise SilhouetteError(f"faces index vertices outside 0..{len(V) - 1} (min {F.min()}, max {F.max()})")
    V2 = V[:, :2]
    if not np.all(np.isfinite(V2[np.unique(F)])):
        raise SilhouetteError("vertices used by faces have non-finite coordinates")
    used = np.unique(F)
    diag = float(np.linalg.norm(V2[used].max(axis=0) - V2[used].min(axis=0)))
    if diag <= 0:
        raise SilhouetteError("all vertices project to one point: no front-facing silhouette")
    eps = float(eps) if eps is not None else 1e-7 * diag
    a, b, c = V2[F[:, 0]], V2[F[:, 1]], V2[F[:, 2]]
    area2 = _cross(b - a, c - a)
    F = F[np.abs(area2) > 1e-12 * diag * diag]
    if len(F) == 0:
        raise SilhouetteError("every triangle is degenerate seen from the front (zero projected area): "
                              "no front-facing silhouette")
    # Weld vertices that project to exactly the same point; the lowest index represents them.
    used = np.unique(F)
    _, first, inv = np.unique(np.round(V2[used] / eps), axis=0, return_index=True, return_inverse=True)
    inv = inv.ravel()
    P = V2[used][first]
    rep = np.full(len(P), np.iinfo(np.int64).max, dtype=np.int64)
    np.minimum.at(rep, inv, used)
    node_of = np.full(len(V), -1, dtype=np.int64)
    node_of[used] = inv
    Fn = node_of[F]
    E = np.sort(np.concatenate([Fn[:, [0, 1]], Fn[:, [1, 2]], Fn[:, [2, 0]]]), axis=1)
    E = np.unique(E[E[:, 0] != E[:, 1]], axis=0)
    lengths = np.linalg.norm(P[E[:, 1]] - P[E[:, 0]], axis=1)
    grid = _EdgeGrid(P, E, max(float(np.median(lengths)) * 2.0, diag / 2048.0))
    max_steps = 4 * len(E) + 100
    import skimage.measure as skm

    remaining = np.ones(len(P), bool)
    pieces = []
    for _ in range(max_components):
        idx = np.flatnonzero(remaining)
        if len(idx) == 0:
            break
        start = int(idx[np.lexsort((P[idx, 1], P[idx, 0]))[0]])
        nodes, outline = _walk(P, E, grid, start, eps, max_steps)
        area = polygon_area(outline)
        pieces.append((area, nodes, outline))
        remaining[nodes] = False
        if len(outline) >= 3 and area > 0:
            inside = skm.points_in_poly(P[idx], outline)
            remaining[idx[inside]] = False
        # Nodes on this outline's edges but not visited are on it too (touching within eps): drop them.
        remaining[start] = False
    pieces.sort(key=lambda t: -t[0])
    area, nodes, outline = pieces[0]
    if not area > 0:
        raise SilhouetteError("the projected outline encloses no area: no front-facing silhouette")
    _, first = np.unique(np.asarray(nodes), return_index=True)
    order = np.asarray(nodes)[np.sort(first)]
    loop = rep[order]
    top = int(np.lexsort((V2[loop, 0], -V2[loop, 1]))[0])
    loop = np.roll(loop, -top)
    return Silhouette(loop=loop, points=V2[loop].copy(), area=float(area), outline=outline,
                      component_areas=np.array([t[0] for t in pieces]))
