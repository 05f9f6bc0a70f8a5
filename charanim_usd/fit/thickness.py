"""Thickness refit: each part's depth follows its drawn width, with ratios bounded and smoothed along
the skeleton and the whole body's depth kept within bounds of the template's.

Follows "Animating Character Images in 3D Space" (thickness refit step): for every bone b_k,
d_k is the skin-weighted average distance from the silhouette vertices bound to it to the bone
before the fit, d'_k after the fit (fitted silhouette positions, refitted joints); each vertex's
depth is scaled by ``s_v = sum_k w_vk * s_k``, where ``s_k`` is bone k's depth ratio. The
paper's ``s_k = d'_k / d_k`` keeps every part's cross-section (depth over width) as the template's;
this module adds what a drawing's widths need to stay a plausible body in 3D.

Definitions used here (front view space, distances in 2D x-y):

* **Bone of joint k**: the skin weights of UsdSkel attach a vertex to a joint, and the vertex
  moves with that joint's frame, i.e. with the bone going from the joint to its children. So
  bone k is the union of the segments from joint k to each of its children (a star for a joint
  with several children, e.g. hips or chest); for a leaf joint it is the joint's point itself.
  The distance from a point to bone k is the smallest 2D distance to those segments.
* **Width ratio** ``r_k = d'_k / d_k`` (weighted sums over bone k's silhouette vertices). For a
  leaf joint whose axis (from its parent to it) lies in the front plane, the distance is measured
  across that axis (to the line through the joint along it): the half width of a head or a hand,
  not its radius from the joint, which would mix the part's length into its width.
* **Parts that point into the depth** (a foot, toes: the bone's 3D direction ``b`` has a large z
  share ``|b_z| / |b|``): their depth is their length, not a cross-section, and a foot drawn wide
  in the front view is not a deep foot. Their depth follows the length ratio ``L_k`` of the nearest
  bone above them that lies in the front plane (2D length after the fit over before: the shin's for
  a foot), blended by ``c_k``, which ramps from 0 at a z share of 0.4 (about 24 degrees out of the
  front plane) to 1 at 0.8 (about 53 degrees).
* **Smoothing along the skeleton**: the log ratios ``x_k`` minimise
  ``sum_k a_k (x_k - log r_k)^2 + c_k (x_k - log L_k)^2 + smoothing * sum_(parent, child) (x_p - x_c)^2
  + 1e-6 * sum_k x_k^2`` with ``a_k = (1 - c_k) min(1, m_k / 4)`` (``m_k`` the silhouette weight
  of bone k: four silhouette vertices' worth is full confidence): a bone with no silhouette vertex
  (a short hip or clavicle bone) takes its neighbours' ratio, and neighbouring parts differ by
  no more than their drawn widths do. ``d_k`` below 1e-9 of the silhouette's size counts as no data.
* **Bounds**: the ratios are clipped to ``ratio_range`` (0.15-2.5 by default: a limb drawn as a
  stroke gets a thin round limb, not a blade of the template's depth; a part several times as wide
  as the template's is not made several times as deep). Then the whole body's depth-to-height ratio
  over the template's is kept in ``body_range`` (0.7-1.5 by default, inside the 0.6-1.6 a plausible
  body keeps; a wide children's drawing would otherwise get a body as deep as it is wide): the
  ratios above a cap are lowered to it (or those below a floor raised to it), the cap found by
  bisection, so the parts that make the body too deep give way first and the others keep their
  cross-section. Last, no part (the vertices of one dominant joint, :func:`part_extents`) is left
  deeper than ``0.9 * max(slab, d0 / w0)`` times its drawn width (``slab`` 1.6; ``d0 / w0`` the
  template's own part's proportion, larger for a foot; 0.9 because the gate judges the parts again
  at rest, after the fit's pose is undone): its ratio is lowered until it is not.
* **Round cross-sections** (``rounding``): ARAP keeps the template's triangles as rigid as it can,
  so when a drawing is much wider than the template (a big head) the silhouette vertices go out
  to the drawn outline while the front and back vertices stay near the middle, and the band
  between them, made of the template's rim, keeps the rim's zero depth: a flat flange, a wedge seen
  from the side. Each vertex's depth offset ``s_v |z - z_ref|`` is therefore raised by
  ``a_k * max(h1 - r_k h0, 0)`` (blended over the influences like the ratios, times the share the
  bounds left of the unbounded ratio), where ``h0``, ``h1`` are the heights of a round
  cross-section over the part's stretch of the outline before and after the fit
  (:func:`rounded_heights`) and ``a_k`` (at most 1.6) the template part's depth over them: the
  fitted outline's roundness where it is rounder than the scaled template, and no change for a
  fit that scales a part uniformly. Vertices within a tenth of the part's depth of its rim get
  a share of it fading to 0 (their side, front or back, is undecided), parts pointing into the
  depth none, and no offset exceeds the part's largest template offset scaled by ``s_v``.
* **Scaling about the bone**: a vertex's reference depth is the skin-weighted average, over its
  influences k, of the depth of bone k at the vertex's nearest point on it (interpolated along
  the segment; measured before the fit). The new depth is
  ``z' = z_ref + s_v (z - z_ref)``, so a character standing away from z = 0 keeps its place and
  a uniform 2D scale by s about the bones scales depth by s about the bones. Vertices with no
  influence keep their z. The skeleton refit keeps joint depths, so the bones' depth is the
  same before and after.

No pxr here.
"""

from __future__ import annotations

import numpy as np

from charanim_usd.core.hierarchy import children, topological_order
from charanim_usd.errors import FitError
from charanim_usd.fit.skeleton import checked_parents

__all__ = [
    "bone_segments",
    "distance_to_bones",
    "refit_thickness",
    "RATIO_RANGE",
    "BODY_RANGE",
    "SMOOTHING",
    "SLAB",
    "part_extents",
    "bone_axes_2d",
]

#: Bounds of the per-bone depth ratios.
RATIO_RANGE = (0.15, 2.5)
#: Bounds of the whole body's depth-to-height ratio over the template's.
BODY_RANGE = (0.7, 1.5)
#: A part deeper than this many times its drawn width is a slab (unless the template's own part is
#: deeper still: a foot is longer than it is wide).
SLAB = 1.6
#: Weight of the differences between neighbouring bones' log ratios (against 1 for a bone's own data).
SMOOTHING = 0.25

#: The z share of a bone's direction where it starts to count (first value) and fully counts
#: (second) as pointing into the depth (:func:`end_on_share`).
DEPTH_SHARE = (0.4, 0.8)


def bone_segments(joints, parents):
    """Segments of every joint's bone (joint -> each child; a point for a leaf).

    Parameters
    ----------
    joints : (J, 3) array_like of float
    parents : (J,) array_like of int (-1 for roots)

    Returns
    -------
    owner : (S,) ndarray of int
        Joint of each segment, sorted (every joint owns at least one segment).
    start, end : (S, 3) ndarray of float
        Segment end points.
    """
    X = np.asarray(joints, dtype=np.float64)
    par = checked_parents(parents, X.shape[0])
    J = X.shape[0]
    child = np.flatnonzero(par >= 0)
    has_child = np.zeros(J, dtype=bool)
    has_child[par[child]] = True
    leaves = np.flatnonzero(~has_child)
    owner = np.concatenate([par[child], leaves])
    other = np.concatenate([child, leaves])
    order = np.argsort(owner, kind="stable")
    owner, other = owner[order], other[order]
    return owner, X[owner], X[other]


def distance_to_bones(points_xy, joint_ids, joints, parents):
    """2D distance from points to given bones, and the bone's depth at the nearest point.

    Parameters
    ----------
    points_xy : (P, 2) array_like of float
    joint_ids : (P,) array_like of int
        Bone (joint) to measure each point against.
    joints : (J, 3) array_like of float
    parents : (J,) array_like of int

    Returns
    -------
    distance : (P,) ndarray of float
    depth : (P,) ndarray of float
        z of the nearest point on the bone.
    """
    p = np.asarray(points_xy, dtype=np.float64)
    jid = np.asarray(joint_ids, dtype=np.int64)
    owner, a, b = bone_segments(joints, parents)
    J = np.asarray(joints).shape[0]
    count = np.bincount(owner, minlength=J)
    first = np.concatenate(([0], np.cumsum(count)[:-1]))
    rep = count[jid]  # >= 1 for every joint
    off = np.concatenate(([0], np.cumsum(rep)[:-1]))
    row_pair = np.repeat(np.arange(jid.size), rep)
    seg = first[jid][row_pair] + (np.arange(rep.sum()) - off[row_pair])
    e = b[seg, :2] - a[seg, :2]
    ee = np.einsum("ij,ij->i", e, e)
    t = np.einsum("ij,ij->i", p[row_pair] - a[seg, :2], e)
    t = np.clip(np.divide(t, ee, out=np.zeros_like(t), where=ee > 0), 0.0, 1.0)
    near = a[seg, :2] + t[:, None] * e
    dist = np.linalg.norm(p[row_pair] - near, axis=1)
    z = a[seg, 2] + t * (b[seg, 2] - a[seg, 2])
    order = np.lexsort((dist, row_pair))  # by point, then by distance
    pick = order[off]
    return dist[pick], z[pick]


def bone_axes_2d(joints, parents, plane: float = 0.5) -> np.ndarray:
    """(J, 2) unit in-plane direction of each joint's bone: from the joint to its children's mean,
    for a leaf from its parent to it; a bone whose 2D length is below ``plane`` of its 3D length
    (it points into the depth: a foot) takes the direction of the nearest bone above it that does
    not, and (0, 1) when none does."""
    X = np.asarray(joints, dtype=np.float64)
    par = np.asarray(parents, dtype=np.int64)
    kids = children(par)
    out = np.zeros((len(X), 2))
    for j in range(len(X)):
        k = j
        while k >= 0:
            if kids[k]:
                v = X[kids[k]].mean(axis=0) - X[k]
            elif par[k] >= 0:
                v = X[k] - X[par[k]]
            else:
                v = np.zeros(3)
            n2 = float(np.linalg.norm(v[:2]))
            if n2 > 0 and n2 >= plane * float(np.linalg.norm(v)):
                out[j] = v[:2] / n2
                break
            k = par[k]
        else:
            out[j] = (0.0, 1.0)
    return out


def part_extents(points, dominant, joints, parents, min_points: int = 12) -> dict:
    """Per part: joint -> (depth, drawn width) of front-view points.

    A part is the points whose largest skin weight is on one joint (at least ``min_points`` of
    them); its drawn width is their extent across its bone in the front view (along the in-plane
    normal of :func:`bone_axes_2d`), its depth their extent in z.

    Parameters
    ----------
    points : (N, 3) array_like of float
    dominant : (N,) array_like of int
        Each point's joint of largest skin weight.
    joints : (J, 3) array_like of float
        Front-view joint positions giving the bones' directions.
    parents : (J,) array_like of int
    min_points : int
    """
    P = np.asarray(points, dtype=np.float64)
    dom = np.asarray(dominant, dtype=np.int64)
    axes = bone_axes_2d(joints, parents)
    out = {}
    order, starts = _groups(dom)
    for j in np.flatnonzero(np.diff(starts) >= min_points):
        sel = order[starts[j] : starts[j + 1]]
        normal = np.array([-axes[j, 1], axes[j, 0]])
        out[int(j)] = (float(np.ptp(P[sel, 2])), float(np.ptp(P[sel, :2] @ normal)))
    return out


def _check(
    vertices, fitted_xy, joints_before, joints_after, parents, joint_indices, joint_weights, silhouette
):
    """The arrays of :func:`refit_thickness`, checked: (V, Q, X0, X1, parents, ji, jw, sil)."""
    V = np.asarray(vertices, dtype=np.float64)
    Q = np.asarray(fitted_xy, dtype=np.float64)
    X0 = np.asarray(joints_before, dtype=np.float64)
    X1 = np.asarray(joints_after, dtype=np.float64)
    if V.ndim != 2 or V.shape[1] != 3:
        raise FitError(f"thickness: vertices must be (n, 3), got {V.shape}")
    n = V.shape[0]
    if Q.shape != (n, 2):
        raise FitError(f"thickness: fitted x-y must be ({n}, 2), got {Q.shape}")
    if X0.ndim != 2 or X0.shape[1] != 3 or X1.shape != X0.shape:
        raise FitError(f"thickness: joints must be two (J, 3) arrays, got {X0.shape} and {X1.shape}")
    for name, arr in (("vertices", V), ("fitted x-y", Q), ("joints", X0), ("fitted joints", X1)):
        if not np.all(np.isfinite(arr)):
            raise FitError(f"thickness: {name} contain NaN or inf")
    J = X0.shape[0]
    par = checked_parents(parents, J)
    ji = np.asarray(joint_indices)
    jw = np.asarray(joint_weights, dtype=np.float64)
    if ji.ndim == 1:
        ji, jw = ji[:, None], jw[:, None]
    if ji.shape != jw.shape or ji.shape[0] != n:
        raise FitError(f"thickness: influences {ji.shape} / {jw.shape} do not match {n} vertices")
    if ji.size and (ji.dtype.kind not in "iu" or ji.min() < 0 or ji.max() >= J):
        raise FitError(f"thickness: joint indices must be integers in [0, {J})")
    sil = np.asarray(silhouette)
    if sil.ndim != 1 or sil.dtype.kind not in "iu" or (sil.size and (sil.min() < 0 or sil.max() >= n)):
        raise FitError(f"thickness: silhouette must be a 1-D array of vertex indices in [0, {n})")
    return V, Q, X0, X1, par, ji.astype(np.int64), jw, sil


def bone_directions(joints, parents):
    """Each joint's bone direction and how much of it points into the depth.

    Parameters
    ----------
    joints : (J, 3) array_like of float
    parents : (J,) array_like of int

    Returns
    -------
    axis : (J, 3) ndarray of float
        The bone's vector: to its child (the mean over several children), for a leaf from its
        parent to it (zero for a lone root).
    depth_share : (J,) ndarray of float
        ``|axis_z| / |axis|`` for a joint with one child or a leaf, the mean of the children's
        shares for several children (0 for a zero axis).
    """
    X = np.asarray(joints, dtype=np.float64)
    par = np.asarray(parents, dtype=np.int64)
    kids = children(par)
    axis = np.zeros_like(X)
    share = np.zeros(len(X))
    for j, ks in enumerate(kids):
        vecs = X[ks] - X[j] if ks else (X[j] - X[par[j]])[None] if par[j] >= 0 else np.zeros((1, 3))
        norm = np.linalg.norm(vecs, axis=1)
        ok = norm > 0
        axis[j] = vecs.mean(axis=0)
        share[j] = float(np.mean(np.abs(vecs[ok, 2]) / norm[ok])) if ok.any() else 0.0
    return axis, share


def end_on_share(depth_share) -> np.ndarray:
    """How much a bone counts as pointing into the depth, from its z share ``|b_z| / |b|``
    (:func:`bone_directions`): 0 up to :data:`DEPTH_SHARE`'s first value (within about 24
    degrees of the front plane), 1 from its second (beyond about 53 degrees), linear between."""
    lo, hi = DEPTH_SHARE
    return np.clip((np.asarray(depth_share, dtype=np.float64) - lo) / (hi - lo), 0.0, 1.0)


def length_ratios(joints_before, joints_after, parents, depth_share, plane: float = 0.5):
    """2D length ratio (after over before) of each bone that lies in the front plane, inherited down
    the skeleton by the bones that do not (depth share above ``plane``) and by leaves.

    Returns (J,) float (1 for a root with no in-plane bone).
    """
    X0 = np.asarray(joints_before, dtype=np.float64)
    X1 = np.asarray(joints_after, dtype=np.float64)
    par = np.asarray(parents, dtype=np.int64)
    kids = children(par)
    out = np.ones(len(X0))
    for j in topological_order(par):
        inherited = out[par[j]] if par[j] >= 0 else 1.0
        ks = [k for k in kids[j] if np.linalg.norm(X0[k, :2] - X0[j, :2]) > 1e-12]
        if not ks or depth_share[j] > plane:
            out[j] = inherited
            continue
        l0 = np.linalg.norm(X0[ks, :2] - X0[j, :2], axis=1)
        l1 = np.linalg.norm(X1[ks, :2] - X1[j, :2], axis=1)
        out[j] = float(np.exp(np.mean(np.log(np.maximum(l1, 1e-12) / l0))))
    return out


def _half_widths(points_xy, joint_ids, joints, parents, leaf_axis):
    """Distances of silhouette points to their bones (:func:`distance_to_bones`), measured across
    the axis for leaves with an in-plane axis (``leaf_axis`` (J, 2) unit, zero where not)."""
    d, _ = distance_to_bones(points_xy, joint_ids, joints, parents)
    a = leaf_axis[joint_ids]
    rel = np.asarray(points_xy, dtype=np.float64) - np.asarray(joints)[joint_ids, :2]
    across = np.abs(a[:, 0] * rel[:, 1] - a[:, 1] * rel[:, 0])
    return np.where(np.any(a != 0, axis=1), across, d)


def _smoothed(log_r, data, log_l, share, parents, smoothing):
    """The log ratios of the module's smoothing (a J x J symmetric positive definite system)."""
    J = len(log_r)
    A = np.diag(data + share + 1e-6)
    for c, p in enumerate(parents):
        if p >= 0:
            A[[p, c], [p, c]] += smoothing
            A[p, c] -= smoothing
            A[c, p] -= smoothing
    return np.linalg.solve(A, data * log_r + share * log_l) if J else log_r


def _body_bounded(depth_of, ratios, base, body_range, steps: int = 24):
    """Ratios (J,) with the body's depth ratio over ``base`` inside ``body_range``: those above a
    cap lowered to it (or below a floor raised to it), the cap found by bisection."""
    lo, hi = body_range

    def body(r):
        return float(np.ptp(depth_of(r))) / base

    b = body(ratios)
    if lo <= b <= hi or base <= 0:
        return ratios
    if b > hi:
        a, c = 0.0, float(ratios.max())  # body(min(ratios, a)) <= hi < body(min(ratios, c))
        for _ in range(steps):
            m = 0.5 * (a + c)
            a, c = (m, c) if body(np.minimum(ratios, m)) <= hi else (a, m)
        return np.minimum(ratios, a)
    a, c = float(ratios.min()), float(ratios.max()) * lo / max(b, 1e-6) + 1.0
    if body(np.maximum(ratios, c)) < lo:
        return ratios
    for _ in range(steps):
        m = 0.5 * (a + c)
        a, c = (a, m) if body(np.maximum(ratios, m)) >= lo else (m, c)
    return np.maximum(ratios, c)


def rounded_heights(points_xy, loop_xy, loop_part, pair_point, pair_part, part, subdivide: int = 2):
    """Heights of a round cross-section over each part's drawn outline, per (point, part) pair.

    A point at 2D distance ``D`` from the outline's stretch of part k (the loop's segments that
    start at a vertex of part k), where the farthest point of part k is ``M`` from it, gets
    ``sqrt(D (2 M - D))`` for part k (``D`` clipped to ``M``): the front view of a sphere or a
    cylinder of radius ``M`` gives its own depth back. Distances to the part's own stretch, not to
    the whole outline: a neck drawn inside the silhouette, between a head and a collar, is no wide
    part. A part with no stretch gives 0.

    Parameters
    ----------
    points_xy : (n, 2) array_like of float
    loop_xy : (s, 2) array_like of float
        The outline, a closed polyline.
    loop_part : (s,) array_like of int
        Part of each outline vertex.
    pair_point, pair_part : (p,) array_like of int
        The pairs to evaluate (a point and one of its skin influences).
    part : (n,) array_like of int
        Part (dominant joint) of each point: M is taken over these.
    subdivide : int
        Samples per outline segment for the distances.

    Returns
    -------
    (p,) ndarray of float
    """
    from scipy.spatial import cKDTree

    p = np.asarray(points_xy, dtype=np.float64)
    pv, pk = np.asarray(pair_point, dtype=np.int64), np.asarray(pair_part, dtype=np.int64)
    part = np.asarray(part, dtype=np.int64)
    a = np.asarray(loop_xy, dtype=np.float64)
    b = np.roll(a, -1, axis=0)
    t = np.arange(subdivide) / subdivide
    samples = (a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]).reshape(-1, 2)
    labels = np.repeat(np.asarray(loop_part, dtype=np.int64), subdivide)
    out = np.zeros(len(pv))
    pairs, starts = _groups(pk)
    stretch, stretch_starts = _groups(labels)
    own = part[pv] == pk  # the pairs of a point with its own dominant joint
    for k in np.intersect1d(pk, labels):
        tree = cKDTree(samples[stretch[stretch_starts[k] : stretch_starts[k + 1]]])
        sel = pairs[starts[k] : starts[k + 1]]
        d = tree.query(p[pv[sel]])[0]
        m = float(d[own[sel]].max()) if own[sel].any() else 0.0
        d = np.minimum(d, m)
        out[sel] = np.sqrt(np.maximum(d * (2.0 * m - d), 0.0))
    return out


def _groups(labels):
    """Indices sorted by label and where each label's run starts: ``order[starts[k]:starts[k + 1]]``
    are the positions of label k (labels are small non-negative ints)."""
    labels = np.asarray(labels, dtype=np.int64)
    order = np.argsort(labels, kind="stable")
    counts = np.bincount(labels, minlength=int(labels.max(initial=-1)) + 2)
    return order, np.concatenate(([0], np.cumsum(counts)))


def _rounded_depths(V, Q, sil, ji, jw, share, offset, flat, unclipped):
    """``depth_of(ratios) -> (n,)`` offsets from the bones: the template's offsets scaled by the
    ratios, or the round cross-section over the drawn outline where that is deeper, blended over
    each vertex's influences like the skinning (see the module)."""
    vv, jj, ww, vsum, bound = flat
    n, J = len(V), len(share)
    part = part_of(ji, jw)
    if sil.size < 3 or not n:
        return lambda r: offset * _blend(r, flat, n)
    # the influences of weight 0.05 and more carry the rounding (the others change it by a few %)
    big = ww >= 0.05
    rv, rj, rw = vv[big], jj[big], ww[big]
    rsum = np.bincount(rv, rw, minlength=n)
    h0 = rounded_heights(V[:, :2], V[sil, :2], part[sil], rv, rj, part)
    h1 = rounded_heights(Q, Q[sil], part[sil], rv, rj, part)
    # the template's depth over its own round heights, per part (least squares), at most 1.6
    num = np.bincount(rj, rw * np.abs(offset[rv]) * h0, minlength=J)
    den = np.bincount(rj, rw * h0 * h0, minlength=J)
    aspect = np.clip(np.divide(num, den, out=np.zeros(J), where=den > 0), 0.0, 1.6) * (1.0 - share)
    reach = np.zeros(J)
    np.maximum.at(reach, part, np.abs(offset))

    def per_vertex(values, full=False):
        v, w, total = (vv, ww, vsum) if full else (rv, rw, rsum)
        return np.divide(np.bincount(v, w * values, minlength=n), total, out=np.zeros(n), where=total > 1e-12)

    side = np.clip(np.divide(offset, 0.1 * reach[part], out=np.zeros(n), where=reach[part] > 0), -1.0, 1.0)
    free = _blend(unclipped, flat, n)
    # how much rounder the drawn outline is than the template's, scaled: the flange a stretched rim
    # leaves (rim vertices on the outline, the front and back ones far inside) is filled
    grow = np.abs(side) * per_vertex(aspect[rj] * np.maximum(h1 - unclipped[rj] * h0, 0.0))
    reach_v = per_vertex(reach[jj], full=True)

    def depth_of(r):
        scale = _blend(r, flat, n)
        extra = grow * np.minimum(1.0, scale / np.maximum(free, 1e-300))
        # no deeper than the parts' scaled depth
        return np.sign(offset) * np.minimum(
            scale * np.abs(offset) + extra, np.maximum(scale * reach_v, scale * np.abs(offset))
        )

    return depth_of


def _blend(ratios, flat, n):
    """Per-vertex skin-weighted ratio (n,) (1 for unbound vertices)."""
    vv, jj, ww, vsum, bound = flat
    return np.divide(np.bincount(vv, ww * ratios[jj], minlength=n), vsum, out=np.ones(n), where=bound)


def part_of(joint_indices, joint_weights) -> np.ndarray:
    """(n,) int: each vertex's joint of largest skin weight."""
    ji, jw = np.asarray(joint_indices), np.asarray(joint_weights)
    return ji[np.arange(len(ji)), np.argmax(jw, axis=1)] if len(ji) else np.zeros(0, dtype=np.int64)


def _parts_bounded(V, Q, zref, depth_of, ratios, part, joints, parents, slab, rounds: int = 6):
    """Ratios (J,) lowered so that no part is deeper than 0.9 ``slab`` times its drawn width (or
    than 0.9 times the template's own part's proportion, where that is larger; :func:`part_extents`)."""
    before = part_extents(V, part, joints, parents)
    # 10 % inside the bound: the parts are judged again at rest, after the fit's pose is undone
    allowed = {j: 0.9 * max(slab, d / w) if w > 0 else np.inf for j, (d, w) in before.items()}
    ratios = ratios.copy()
    for _ in range(rounds):
        now = part_extents(np.c_[Q, zref + depth_of(ratios)], part, joints, parents)
        over = {j: allowed[j] * w / d for j, (d, w) in now.items() if j in allowed and d > allowed[j] * w}
        if not over:
            break
        for j, f in over.items():
            ratios[j] *= f
    return ratios


def refit_thickness(
    vertices,
    fitted_xy,
    joints_before,
    joints_after,
    parents,
    joint_indices,
    joint_weights,
    silhouette,
    ratio_range=RATIO_RANGE,
    body_range=BODY_RANGE,
    smoothing=SMOOTHING,
    rounding=True,
    slab=SLAB,
):
    """New vertex depths from the change of the bones' silhouette widths (see the module).

    Parameters
    ----------
    vertices : (n, 3) array_like of float
        Front-view vertices before the fit (their z is the depth to rescale).
    fitted_xy : (n, 2) array_like of float
        Front-view x-y after the fit (ARAP result).
    joints_before, joints_after : (J, 3) array_like of float
        Front-view joint positions before the fit and after the skeleton refit.
    parents : (J,) array_like of int
        Parent joint, -1 for roots.
    joint_indices, joint_weights : (n, k) array_like
        Skin influences (indices into the J joints; weights summing to 1 per vertex, or 0 for
        unbound vertices).
    silhouette : (s,) array_like of int
        Vertex indices of the silhouette loop S.
    ratio_range : (float, float)
        Bounds of the per-bone depth ratios.
    body_range : (float, float) or None
        Bounds of the body's (depth / height) over the template's; None: not bounded.
    smoothing : float
        Weight of the neighbouring bones' differences (0: each bone on its own).
    rounding : bool
        Give a part the round cross-section of its drawn outline where that is deeper than the
        template's scaled depth (see the module).
    slab : float or None
        No part deeper than 0.9 times this many times its drawn width (or than 0.9 times the
        template's own part's proportion, where larger); None: not bounded.

    Returns
    -------
    z : (n,) ndarray of float
        New front-view depth of every vertex (x-y are ``fitted_xy``).
    ratios : (J,) ndarray of float
        The depth ratio of every joint's bone.

    Raises
    ------
    FitError
        Shapes that do not match, indices out of range, non-finite input.
    """
    V, Q, X0, X1, par, ji, jw, sil = _check(
        vertices, fitted_xy, joints_before, joints_after, parents, joint_indices, joint_weights, silhouette
    )
    J, n = X0.shape[0], V.shape[0]
    lo, hi = float(ratio_range[0]), float(ratio_range[1])
    axis0, slope = bone_directions(X0, par)
    share = end_on_share(slope)
    is_leaf = np.array([not k for k in children(par)]) & (par >= 0)

    def leaf_axes(X):
        a = np.zeros((J, 2))
        v = X[is_leaf] - X[par[is_leaf]]
        norm = np.linalg.norm(v[:, :2], axis=1)
        flat = norm >= 0.5 * np.linalg.norm(v, axis=1)
        a[np.flatnonzero(is_leaf)[flat & (norm > 0)]] = (v[:, :2] / np.maximum(norm, 1e-300)[:, None])[
            flat & (norm > 0)
        ]
        return a

    # --- width ratios over the silhouette vertices --------------------------------------------
    sj, sw = ji[sil].ravel(), jw[sil].ravel()
    sv = np.repeat(sil, ji.shape[1])
    keep = sw > 0
    sj, sw, sv = sj[keep], sw[keep], sv[keep]
    ax0 = leaf_axes(X0)
    ax1 = leaf_axes(X1) * np.any(ax0 != 0, axis=1)[:, None]
    d0 = _half_widths(V[sv, :2], sj, X0, par, ax0)
    d1 = _half_widths(Q[sv], sj, X1, par, ax1)
    wsum = np.bincount(sj, sw, minlength=J)
    dk0 = np.bincount(sj, sw * d0, minlength=J)
    dk1 = np.bincount(sj, sw * d1, minlength=J)
    span = np.ptp(V[sil, :2], axis=0) if sil.size else np.ones(2)
    size = float(np.hypot(*span)) or 1.0
    ok = (wsum > 1e-12) & (dk0 > 1e-9 * size * np.maximum(wsum, 1e-12))
    log_r = np.zeros(J)
    log_r[ok] = np.log(np.maximum(dk1[ok], 1e-300) / dk0[ok])
    data = np.where(ok, (1.0 - share) * np.minimum(1.0, wsum / 4.0), 0.0)
    log_l = np.log(length_ratios(X0, X1, par, share))
    x = _smoothed(log_r, data, log_l, share * (np.linalg.norm(axis0, axis=1) > 0), par, float(smoothing))
    ratios = np.clip(np.exp(x), lo, hi)

    # --- depth about the bones ----------------------------------------------------------------
    k = ji.shape[1]
    vv = np.repeat(np.arange(n), k)
    jj, ww = ji.ravel(), jw.ravel()
    keep = ww > 0
    vv, jj, ww = vv[keep], jj[keep], ww[keep]
    _, zb = distance_to_bones(V[vv, :2], jj, X0, par)
    vsum = np.bincount(vv, ww, minlength=n)
    bound = vsum > 1e-12
    zref = np.divide(np.bincount(vv, ww * zb, minlength=n), vsum, out=V[:, 2].copy(), where=bound)
    offset = V[:, 2] - zref
    depth_of = _rounded_depths(V, Q, sil, ji, jw, share, offset, (vv, jj, ww, vsum, bound), np.exp(x))
    if not rounding:
        depth_of = lambda r: offset * _blend(r, (vv, jj, ww, vsum, bound), n)
    if body_range is not None and n:
        h0, h1 = float(np.ptp(V[:, 1])), float(np.ptp(Q[:, 1]))
        base = float(np.ptp(V[:, 2])) * h1 / h0 if h0 > 0 else 0.0
        ratios = _body_bounded(lambda r: zref + depth_of(r), ratios, base, body_range)
    if slab is not None:
        ratios = _parts_bounded(V, Q, zref, depth_of, ratios, part_of(ji, jw), X0, par, float(slab))
    return zref + depth_of(ratios), ratios
