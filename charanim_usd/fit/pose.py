"""The drawing's 2D pose: where its head, arms and legs are, from the silhouette alone or annotations.

No learned model: the silhouette's skeleton (:func:`skimage.morphology.skeletonize` of the mask,
max-pooled to about :data:`WORK_PX` pixels tall so that 2-pixel strokes stay connected) is a graph;
its ends whose own branch is long enough (:func:`_significant_tips`) are the tips of the drawing's limbs. Five of them are the head
and the four limb ends: they are chosen in the order in which the outline visits them (head, screen-left
hand, screen-left foot, screen-right foot, screen-right hand: the order of
:data:`~charanim_usd.fit.landmarks.LANDMARK_ORDER`), the choice closest to the template's own tips
(its rest-pose joints put on the drawing) winning; a drawing with fewer tips leaves roles out. Each
limb's joints are placed along the skeleton path from its tip to where it meets the others' paths,
at the arc-length fractions the same procedure measures on the template's own front view
(:class:`PoseEstimator` precomputes them), so the elbow of a bent arm lands on the bend.

A limb drawn as a stroke (its median half-width along the path, in heights, under
:data:`STROKE_RATIO` of the template's own limb there) has no hand or foot mass beyond its last
joint: the stroke is the bones, so its tip is the hand (foot) joint. Its joints are then placed at the
template's fractions rescaled so that the limb's root keeps its fraction and the last joint lands on
the tip (``DrawingPose.strokes`` names such limbs).

Annotated joints (:mod:`charanim_usd.fit.annotations`) are used where they agree with the drawing: a
joint outside the silhouette (by more than :data:`OUTSIDE_TOLERANCE` of the height) or on the wrong
screen side of the body is reported and the automatic estimate is used instead. Every joint's source
is reported (``annotation``, ``skeleton``, ``annotationRejected``).

Positions are image pixels (x right, y down).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from itertools import combinations

import numpy as np
import scipy.ndimage as ndi
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from charanim_usd.core.geometry import signed_area
from charanim_usd.core.raster import rasterize_triangles

__all__ = ["DrawingPose", "PoseEstimator", "WORK_PX", "OUTSIDE_TOLERANCE", "STROKE_RATIO", "trace_skeleton"]

log = logging.getLogger(__name__)

#: Working height (pixels) of the mask whose skeleton is traced.
WORK_PX = 256
#: An annotated joint farther than this fraction of the drawing's height outside the silhouette is
#: not used.
OUTSIDE_TOLERANCE = 0.03
#: A limb whose drawn half-width is under this fraction of the template's is a stroke.
STROKE_RATIO = 0.5
_SPUR = 0.06  # skeleton branches shorter than this fraction of the height are not limbs
_MISSING = 0.25  # cost of a tip role left out (squared heights)

_LIMBS = {
    "head": ("head",),
    "left_hand": ("left_shoulder", "left_elbow", "left_hand"),
    "right_hand": ("right_shoulder", "right_elbow", "right_hand"),
    "left_foot": ("left_upleg", "left_knee", "left_foot"),
    "right_foot": ("right_upleg", "right_knee", "right_foot"),
}


@dataclass
class DrawingPose:
    """The joints found on a drawing.

    Attributes
    ----------
    joints : dict of str -> ndarray (2,)
        Joint role -> pixel position.
    sources : dict of str -> str
        Joint role -> ``"annotation"``, ``"skeleton"`` or ``"annotationRejected"`` (an annotation that
        contradicted the drawing; the skeleton's estimate is in ``joints``).
    curves : list of ndarray (k, 2)
        The skeleton paths used (tip to junction), pixels, for a guide curve.
    rejected : dict of str -> str
        Why each rejected annotation was not used.
    strokes : list of str
        The limbs (by tip role: ``left_hand``, ``right_foot``, ...) drawn as strokes.
    """

    joints: dict = field(default_factory=dict)
    sources: dict = field(default_factory=dict)
    curves: list = field(default_factory=list)
    rejected: dict = field(default_factory=dict)
    strokes: list = field(default_factory=list)

    def stroke_joints(self) -> list[str]:
        """The middle and end joints (elbow and hand, knee and foot) of the limbs drawn as strokes
        that have a position: where the fit pins the template's joints on the drawing's (the outline's
        arc length says little about where along a stroke a joint is)."""
        return [r for tip in self.strokes for r in _LIMBS[tip][1:] if r in self.joints]

    def report(self) -> dict:
        """JSON-ready: every joint with its position and source."""
        return {
            "joints": {
                r: {"px": [round(float(v), 2) for v in p], "source": self.sources.get(r, "skeleton")}
                for r, p in sorted(self.joints.items())
            },
            "rejectedAnnotations": dict(self.rejected),
            "strokeLimbs": sorted(self.strokes),
        }


# ------------------------------------------------------------------------------------ skeleton graph


def _work_mask(mask: np.ndarray):
    """The mask cropped to its box and max-pooled to about WORK_PX rows: (mask, k, (x0, y0))."""
    ys, xs = np.nonzero(mask)
    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    k = max(1, int((y1 - y0) // WORK_PX))
    h, w = -(-(y1 - y0) // k) * k, -(-(x1 - x0) // k) * k
    crop = np.zeros((h + 2 * k, w + 2 * k), dtype=bool)
    crop[k : k + y1 - y0, k : k + x1 - x0] = mask[y0:y1, x0:x1]
    pooled = crop.reshape(crop.shape[0] // k, k, crop.shape[1] // k, k).any(axis=(1, 3))
    return pooled, k, (x0 - k, y0 - k)


_OFFS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


def _graph(skel: np.ndarray):
    """Pixels (n, 2) [row, col] of a skeleton, their 8-neighbour graph (csr) and degrees (n,)."""
    rc = np.argwhere(skel)
    index = -np.ones(skel.shape, dtype=np.int64)
    index[rc[:, 0], rc[:, 1]] = np.arange(len(rc))
    pad = np.pad(index, 1, constant_values=-1)
    rows, cols, wts = [], [], []
    for dr, dc in _OFFS:
        nb = pad[rc[:, 0] + 1 + dr, rc[:, 1] + 1 + dc]
        ok = nb >= 0
        rows.append(np.flatnonzero(ok))
        cols.append(nb[ok])
        wts.append(np.full(ok.sum(), np.hypot(dr, dc)))
    r, c, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(wts)
    g = sp.csr_matrix((w, (r, c)), shape=(len(rc), len(rc)))
    return rc, g, np.diff(g.indptr)


def _significant_tips(g, dist, pred, length: float) -> np.ndarray:
    """Skeleton ends (pixels no neighbour of which is farther from the root) whose own branch is at
    least ``length`` long: taken from the farthest, each one's branch is its path up to the first pixel
    a path taken before covers (spurs of a blunt end or a bumpy outline are shorter)."""
    n = len(dist)
    reach = np.where(np.isfinite(dist), dist, -1.0)
    nb_max = np.full(n, -1.0)
    rows = np.repeat(np.arange(n), np.diff(g.indptr))
    np.maximum.at(nb_max, rows, reach[g.indices])
    ends = np.flatnonzero((reach > nb_max) & (reach > 0))
    covered = np.zeros(n, dtype=bool)
    kept = []
    for e in ends[np.argsort(-reach[ends])]:
        v = e
        while v >= 0 and not covered[v]:
            v = pred[v]
        base = reach[v] if v >= 0 else 0.0
        if kept and reach[e] - base < length:
            continue
        kept.append(e)
        v = e
        while v >= 0 and not covered[v]:
            covered[v] = True
            v = pred[v]
    return np.asarray(kept, dtype=np.int64)


@dataclass
class _Trace:
    """The skeleton of one mask: pixels in image coordinates, tips, and paths to a root."""

    xy: np.ndarray  # (n, 2) image pixels (x, y)
    tips: np.ndarray  # (t,) pixel indices
    pred: np.ndarray  # (n,) predecessor toward the root
    dist: np.ndarray  # (n,) geodesic distance to the root
    height: float
    radius: np.ndarray | None = None  # (n,) distance to the outside, image pixels

    def path(self, tip: int) -> list:
        out = [tip]
        while self.pred[out[-1]] >= 0:
            out.append(int(self.pred[out[-1]]))
        return out


def _trace(mask: np.ndarray) -> _Trace | None:
    from skimage.morphology import skeletonize

    work, k, (x0, y0) = _work_mask(mask)
    height = float(np.ptp(np.nonzero(mask)[0]) + 1)
    rc, g, deg = _graph(skeletonize(work))
    if len(rc) < 3:
        return None
    labels = sp.csgraph.connected_components(g, directed=False)[1]
    big = labels == np.bincount(labels).argmax()
    centroid = np.argwhere(work).mean(axis=0)
    cand = np.flatnonzero(big)
    root = int(cand[np.argmin(np.linalg.norm(rc[cand] - centroid, axis=1))])
    dist, pred = dijkstra(g, indices=root, return_predecessors=True)
    pred = np.where(pred < 0, -1, pred)
    tips = _significant_tips(g, dist, pred, _SPUR * height / k)
    xy = np.column_stack([(rc[:, 1] + 0.5) * k + x0, (rc[:, 0] + 0.5) * k + y0])
    radius = ndi.distance_transform_edt(work)[rc[:, 0], rc[:, 1]] * k
    return _Trace(xy=xy, tips=tips, pred=pred, dist=dist * k, height=height, radius=radius)


#: The skeleton of a mask (:class:`_Trace`: pixels, limb tips, paths to a root, radii), for other steps.
trace_skeleton = _trace


def _assign(trace: _Trace, contour_px: np.ndarray, priors: dict, order: list) -> dict:
    """Tip role -> tip pixel index: the cyclic-order-keeping choice nearest the priors."""
    tips = trace.tips
    if len(tips) > 12:
        tips = tips[np.argsort(-trace.dist[tips])[:12]]
    pos = trace.xy[tips]
    at = np.argmin(np.linalg.norm(contour_px[None, :, :] - pos[:, None, :], axis=2), axis=1)
    tips = tips[np.argsort(at)]
    h2 = trace.height**2
    roles = [r for r in order if r in priors]
    cost = {(r, t): float(np.sum((trace.xy[t] - priors[r]) ** 2)) / h2 for r in roles for t in tips}
    best, best_cost = {}, _MISSING * len(roles)
    m = min(len(roles), len(tips))
    for chosen in combinations(range(len(tips)), m):
        for rot in range(len(roles)):
            cyc = roles[rot:] + roles[:rot]
            for sub in combinations(range(len(roles)), m):
                c = _MISSING * (len(roles) - m)
                c += sum(cost[(cyc[s], tips[t])] for s, t in zip(sub, chosen))
                if c < best_cost:
                    best_cost = c
                    best = {cyc[s]: int(tips[t]) for s, t in zip(sub, chosen)}
    return best


def _arc(xy: np.ndarray) -> np.ndarray:
    return np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))]


def _limb_paths(trace: _Trace, assigned: dict) -> dict:
    """Tip role -> path (k, 2) from the tip to the first pixel another chosen tip's path shares."""
    paths = {r: trace.path(t) for r, t in assigned.items()}
    out = {}
    for r, p in paths.items():
        others = set()
        for q, pq in paths.items():
            if q != r:
                others.update(pq)
        cut = next((i for i, v in enumerate(p) if v in others), len(p) - 1)
        out[r] = trace.xy[p[: cut + 1]]
    return out


class PoseEstimator:
    """The drawing's joints from its mask, calibrated on the template's own front view.

    Parameters
    ----------
    front_xy : ndarray, shape (N, 2)
        The template's front-view x-y.
    faces : ndarray of int, shape (M, 3)
    joints_xy : ndarray, shape (J, 2)
        The template's front-view joints.
    roles : dict of str -> int
        Joint role -> joint index.
    """

    def __init__(self, front_xy, faces, joints_xy, roles: dict):
        self.roles = {r: j for r, j in roles.items()}
        self._joints_stage = {r: np.asarray(joints_xy[j], float) for r, j in self.roles.items()}
        lo, hi = front_xy.min(axis=0), front_xy.max(axis=0)
        self.scale = (WORK_PX - 8) / (hi[1] - lo[1])
        self._origin = np.array([lo[0], hi[1]])
        w = int(np.ceil((hi[0] - lo[0]) * self.scale)) + 9
        px = self._to_px(front_xy)
        _, x, y, _ = rasterize_triangles(px[faces], w, WORK_PX)
        mask = np.zeros((WORK_PX, w), dtype=bool)
        mask[y, x] = True
        self.template_px = {r: self._to_px(joints_xy[j][None])[0] for r, j in self.roles.items()}
        left = (
            "left"
            if self.template_px.get("left_hand", [1, 0])[0] < self.template_px.get("right_hand", [0, 0])[0]
            else "right"
        )
        right = "right" if left == "left" else "left"
        #: Tip roles in the outline's order (image y down: the loop is clockwise on screen).
        self.order = ["head", f"{left}_hand", f"{left}_foot", f"{right}_foot", f"{right}_hand"]
        #: Tip role -> the template's median half-width along that limb's path (heights).
        self.widths: dict[str, float] = {}
        self.fractions = self._calibrate(mask)

    def _to_px(self, xy):
        xy = np.asarray(xy, dtype=np.float64)
        return np.column_stack(
            [(xy[:, 0] - self._origin[0]) * self.scale + 4, (self._origin[1] - xy[:, 1]) * self.scale + 4]
        )

    def _calibrate(self, mask) -> dict:
        """Joint role -> arc-length fraction (from the tip) along its limb's path on the template."""
        trace = _trace(mask)
        fractions = {}
        if trace is None:
            return fractions
        priors = {r: self.template_px[r] for r in self.order if r in self.template_px}
        contour = trace.xy  # the template's own skeleton stands in for the outline's order
        paths = _limb_paths(trace, _assign_template(trace, priors, contour))
        for tip, path in paths.items():
            s = _arc(path)
            for role in _LIMBS[tip]:
                if role in self.template_px and s[-1] > 0:
                    i = int(np.argmin(np.linalg.norm(path - self.template_px[role], axis=1)))
                    fractions[role] = s[i] / s[-1]
            self.widths[tip] = _half_width(trace, path, s)
        return fractions

    def _limb_fractions(self, tip: str, trace: _Trace, path, s) -> tuple[dict, bool]:
        """Role -> fraction along a drawn limb's path (from its tip), and whether it is a stroke."""
        roles = [r for r in _LIMBS[tip] if r in self.fractions]
        fr = {r: self.fractions[r] for r in roles}
        own = self.widths.get(tip, 0.0)
        if len(roles) < 2 or own <= 0 or _half_width(trace, path, s) >= STROKE_RATIO * own:
            return fr, False
        root, last = fr[roles[0]], fr[roles[-1]]
        if root - last <= 1e-6:
            return fr, False
        return {r: max(0.0, root * (f - last) / (root - last)) for r, f in fr.items()}, True

    def estimate(self, mask, contour_px, pixel_to_stage, annotations=None) -> DrawingPose:
        """The drawing's pose.

        Parameters
        ----------
        mask : ndarray of bool, shape (H, W)
        contour_px : ndarray, shape (K, 2)
            The drawing's outline in pixels, in loop order (either direction).
        pixel_to_stage : ndarray, shape (3, 3)
            The drawing's pixels onto the template's rest front view (puts the template's joints on
            the drawing as priors).
        annotations : dict of str -> ndarray (2,), optional
            Annotated joints by role, pixels.
        """
        pose = DrawingPose()
        contour_px = np.asarray(contour_px, dtype=np.float64)
        if signed_area(contour_px * [1.0, -1.0]) < 0:  # the tips' order assumes a loop CCW with y up
            contour_px = contour_px[::-1]
        trace = _trace(np.asarray(mask, dtype=bool))
        if trace is not None:
            inv = np.linalg.inv(pixel_to_stage)
            priors = {}
            for r in self.order:
                if r in self.roles and r in self._joints_stage:
                    p = np.r_[self._joints_stage[r], 1.0] @ inv
                    priors[r] = p[:2]
            paths = _limb_paths(trace, _assign(trace, contour_px, priors, self.order))
            for tip, path in paths.items():
                pose.curves.append(path)
                s = _arc(path)
                if s[-1] <= 0:
                    continue
                fractions, stroke = self._limb_fractions(tip, trace, path, s)
                if stroke:
                    pose.strokes.append(tip)
                for role, f in fractions.items():
                    at = f * s[-1]
                    pose.joints[role] = np.array([np.interp(at, s, path[:, 0]), np.interp(at, s, path[:, 1])])
                    pose.sources[role] = "skeleton"
        if annotations:
            self._use_annotations(pose, annotations, mask)
        return pose

    def _use_annotations(self, pose: DrawingPose, annotations: dict, mask) -> None:
        """Annotated joints where they agree with the drawing; the others reported and replaced."""
        mask = np.asarray(mask, dtype=bool)
        height = float(np.ptp(np.nonzero(mask)[0]) + 1)
        outside = ndi.distance_transform_edt(~mask)
        cols = np.nonzero(mask.any(axis=0))[0]
        centre = 0.5 * (cols.min() + cols.max())
        auto_sides = {}
        for side in ("left", "right"):
            xs = [pose.joints[r][0] for r in (f"{side}_hand", f"{side}_foot") if r in pose.joints]
            if xs:
                auto_sides[side] = np.sign(np.mean(xs) - centre)
        for role, p in annotations.items():
            p = np.asarray(p, dtype=np.float64)
            x, y = int(np.clip(p[0], 0, mask.shape[1] - 1)), int(np.clip(p[1], 0, mask.shape[0] - 1))
            why = None
            if outside[y, x] > OUTSIDE_TOLERANCE * height:
                why = f"{outside[y, x]:.0f} px outside the silhouette"
            side = role.split("_", 1)[0]
            limb_end = side in auto_sides and role.split("_", 1)[-1] in ("hand", "foot")
            crossed = limb_end and np.sign(p[0] - centre) == -auto_sides[side]
            if why is None and crossed and abs(p[0] - centre) > 0.1 * height:
                why = "on the other screen side than the drawing's limb"
            if why is None:
                pose.joints[role] = p
                pose.sources[role] = "annotation"
            else:
                pose.rejected[role] = why
                pose.sources[role] = "annotationRejected"
                log.warning("annotation %s not used: %s", role, why)


def _half_width(trace: _Trace, path, s) -> float:
    """Median distance to the outside (heights) along the middle of a limb's path (fractions 0.15-0.75
    from the tip: the hand or foot and the junction left out)."""
    if trace.radius is None or s[-1] <= 0:
        return 0.0
    keep = (s >= 0.15 * s[-1]) & (s <= 0.75 * s[-1])
    if not keep.any():
        return 0.0
    idx = np.argmin(np.linalg.norm(trace.xy[None, :, :] - path[keep][:, None, :], axis=2), axis=1)
    return float(np.median(trace.radius[idx])) / trace.height


def _assign_template(trace: _Trace, priors: dict, contour) -> dict:
    """The template's tips: each tip role's nearest skeleton end (the template is the priors' pose)."""
    out = {}
    for r, p in priors.items():
        t = trace.tips[np.argmin(np.linalg.norm(trace.xy[trace.tips] - p, axis=1))]
        out[r] = int(t)
    return out
