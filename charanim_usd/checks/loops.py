"""Loop geometry for the rules on charanim's contour and silhouette loops (numpy only, but the views).

"Seen from the front": the front view of a ``CharanimFit`` scope is taken from its CharanimContour:
``charanim:pointsPx`` mapped by ``charanim:pixelToStage`` are front-view (x, y) positions (y up); the
contour's ``points`` (prim space) are projected on their plane of best fit (the front plane, seen
along its normal) and a least-squares 2D affine map takes them to those positions. The contour's
own orientation is the sign of the shoelace area of ``pointsPx @ pixelToStage`` (positive is
counter-clockwise; the same loop in pixels, y down, is clockwise); a silhouette (or a contour's
``points``) is projected into the front view of the contour of its scope. Without such a contour
the viewer is the stage's convention in world space (Y-up: +Z, Z-up: -Y), the points are projected
on their plane of best fit, and the orientation is left undecided when that plane is seen edge-on
(|normal . viewer| < 0.5).
"""

from __future__ import annotations

import numpy as np

from charanim_usd.schemas.tokens import CONTOUR, PIXEL_TO_STAGE, POINTS_PX, SILHOUETTE

__all__ = [
    "loop_signed_area",
    "loop_self_intersections",
    "plane_basis",
    "contour_front_px",
    "contour_fit",
    "loop_prims",
    "front_positions",
]


def loop_signed_area(points: np.ndarray) -> float:
    """Shoelace signed area of a closed 2D loop: positive when counter-clockwise (y up).

    Parameters
    ----------
    points : ndarray, shape (n, 2)
        The loop, closed implicitly (last point to first).
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def loop_self_intersections(points: np.ndarray, limit: int = 10, max_pairs: int = 2_000_000):
    """Pairs of non-adjacent segments of a closed 2D loop that cross or touch.

    Segment i joins point i to point (i + 1) mod n. Candidate pairs come from a sweep on sorted
    x-intervals (segments whose x-ranges overlap), processed in vectorized chunks of at most
    ``max_pairs`` pairs; they are filtered by y-range overlap, then tested with orientation signs.
    Cost O(n log n + k) for k x-overlapping pairs (k is O(n) for a loop whose segments are short
    compared with its size; O(n^2) at worst, chunked).

    Parameters
    ----------
    points : ndarray, shape (n, 2)
    limit : int
        Stop after this many crossings (and keep at most this many touchings).
    max_pairs : int
        Chunk size (candidate pairs held in memory at once).

    Returns
    -------
    crossings : list of (int, int)
        Segment pairs that cross properly (each strictly on both sides of the other).
    touchings : list of (int, int)
        Segment pairs that meet otherwise (a shared or repeated vertex, a vertex on the other
        segment, collinear overlap), excluding neighbours in the loop.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    n = len(p)
    crossings, touchings = [], []
    if n < 4:
        return crossings, touchings
    a, b = p, np.roll(p, -1, axis=0)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    scale = float(np.abs(p).max()) or 1.0
    eps = 1e-12 * scale * scale
    order = np.argsort(lo[:, 0], kind="stable")
    xlo_sorted = lo[order, 0]
    # for sorted segment s, candidates are sorted segments s+1 .. end[s]-1 (x-ranges overlap)
    end = np.searchsorted(xlo_sorted, hi[order, 0], side="right")
    counts = np.maximum(end - np.arange(n) - 1, 0)
    start = 0
    while start < n and len(crossings) < limit:  # crossings are what matters; touchings as found
        cum = np.cumsum(counts[start:])
        stop = start + max(1, int(np.searchsorted(cum, max_pairs, side="right")))
        c = counts[start:stop]
        if c.sum() == 0:
            start = stop
            continue
        si = np.repeat(np.arange(start, stop), c)
        offs = np.arange(c.sum()) - np.repeat(np.cumsum(c) - c, c)
        sj = si + 1 + offs
        i, j = order[si], order[sj]
        keep = (lo[i, 1] <= hi[j, 1]) & (lo[j, 1] <= hi[i, 1])
        d = np.abs(i - j)
        keep &= (d != 1) & (d != n - 1)
        i, j = i[keep], j[keep]
        start = stop
        if not len(i):
            continue

        def orient(p0, p1, q):
            return (p1[:, 0] - p0[:, 0]) * (q[:, 1] - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (q[:, 0] - p0[:, 0])

        o1 = orient(a[i], b[i], a[j])
        o2 = orient(a[i], b[i], b[j])
        o3 = orient(a[j], b[j], a[i])
        o4 = orient(a[j], b[j], b[i])
        s1, s2, s3, s4 = (np.where(np.abs(o) <= eps, 0, np.sign(o)) for o in (o1, o2, o3, o4))
        proper = (s1 * s2 < 0) & (s3 * s4 < 0)

        # touching: some orientation is zero and that point lies within the other segment's box
        def on_seg(k_seg, q):
            return np.all((q >= lo[k_seg] - 1e-12 * scale) & (q <= hi[k_seg] + 1e-12 * scale), axis=1)

        touch = ~proper & (
            ((s1 == 0) & on_seg(i, a[j]))
            | ((s2 == 0) & on_seg(i, b[j]))
            | ((s3 == 0) & on_seg(j, a[i]))
            | ((s4 == 0) & on_seg(j, b[i]))
        )
        touch &= (s1 * s2 <= 0) & (s3 * s4 <= 0)
        for mask, out in ((proper, crossings), (touch, touchings)):
            for ii, jj in zip(i[mask][: limit - len(out)], j[mask][: limit - len(out)]):
                out.append((int(min(ii, jj)), int(max(ii, jj))))
    return crossings, touchings


def plane_basis(points: np.ndarray):
    """Centroid, two in-plane unit axes and the unit normal of the plane of best fit (SVD)."""
    c = points.mean(axis=0)
    _, s, vt = np.linalg.svd(points - c, full_matrices=False)
    return c, vt[0], vt[1], vt[2], s


def contour_front_px(ctx, prim):
    """Front-view (N, 2) positions of a contour's pixels (pointsPx @ pixelToStage), or None."""
    px = ctx.get(prim, POINTS_PX)
    m = ctx.get(prim, PIXEL_TO_STAGE)
    if px is None or m is None or len(px) == 0:
        return None
    px = np.asarray(px, dtype=np.float64).reshape(-1, 2)
    m = np.array(m, dtype=np.float64).reshape(3, 3)
    return np.c_[px, np.ones(len(px))] @ m[:, :2]


def contour_fit(ctx, prim):
    """Map prim-space points to front (x, y) from a contour: ``(to_front, relative residual)``.

    The contour's points are projected orthogonally on their plane of best fit (the front plane;
    the viewer looks along its normal) and a least-squares 2D affine map takes those plane
    coordinates to ``pointsPx @ pixelToStage``. ``to_front(points (n, 3)) -> (n, 2)``.
    """
    front = contour_front_px(ctx, prim)
    pts = ctx.points(prim)
    if front is None or len(pts) != len(front) or len(pts) < 3 or not np.isfinite(pts).all():
        return None
    c0, u, v, _, _ = plane_basis(pts)
    uv = np.stack([u, v], axis=1)

    def plane(x):
        return np.c_[(np.asarray(x, dtype=np.float64) - c0) @ uv, np.ones(len(x))]

    h = plane(pts)
    b, *_ = np.linalg.lstsq(h, front, rcond=None)
    size = float(np.ptp(front, axis=0).max()) or 1.0
    resid = float(np.abs(h @ b - front).max()) / size

    def to_front(x):
        return plane(x) @ b

    return to_front, resid


def loop_prims(ctx) -> list:
    return ctx.of_type(CONTOUR) + ctx.of_type(SILHOUETTE)


def front_positions(ctx, prim):
    """Front-view (n, 2) positions of a loop prim's points and how they were obtained, or None."""
    pts = ctx.points(prim)
    if len(pts) < 3:
        return None
    frame = ctx.front_frame(prim)
    if frame is not None:
        to_front, src = frame
        return to_front(pts), f"front view of {src}"
    from pxr import UsdGeom

    l2w = np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(ctx.earliest), dtype=np.float64)
    world = pts @ l2w[:3, :3] + l2w[3, :3]
    viewer = (
        np.array([0.0, 0.0, 1.0]) if UsdGeom.GetStageUpAxis(ctx.stage) == "Y" else np.array([0.0, -1.0, 0.0])
    )
    c, u, v, _, _ = plane_basis(world)
    facing = float(np.cross(u, v) @ viewer)
    if abs(facing) < 0.5:
        return None, f"its plane is seen edge-on from the stage's conventional viewer {viewer.tolist()}"
    if facing < 0:
        v = -v  # make u x v point to the viewer
    return np.c_[(world - c) @ u, (world - c) @ v], f"plane of best fit seen from {viewer.tolist()} (world)"
