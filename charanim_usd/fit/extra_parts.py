"""Parts of a drawing the template has no limb for (a third pair of arms, antennae, a tail), and the
contour the template is fitted to without them.

The template has a head, two arms and two legs. Squeezing its silhouette loop S onto a contour with
protrusions it has no limb for stretches it over them and turns triangles over (hundreds on a
six-armed drawing). Here:

1. **The drawing's protrusions** are the limb tips of its silhouette's skeleton
   (:func:`~charanim_usd.fit.pose.trace_skeleton`). A tip's *base* is where its branch leaves the
   maximal disc at the junction with another tip's branch; the contour is cut there by the chord
   between the contour points nearest the base on either side of the tip. A protrusion can be cut
   when the part beyond its base is at least :data:`MIN_LENGTH` of the height long and
   :data:`MIN_ELONGATION` times longer than its base is wide (a bump of hair cannot).
2. **The template's tips** (head, hands, feet) are found the same way on its own front view.
3. **Which are extra**: the drawing's tips are matched to the template's in the order the outline
   visits them (head, screen-left hand, screen-left foot, screen-right foot, screen-right hand), at
   most one role left out; every protrusion that can be cut and that no role takes is an extra
   part. The choice of least cost wins. Per matched role: the squared distance (in heights) between
   the template's tip and the drawing's, the drawing put on the template's box *without its extra
   parts* (cutting antennae brings the template's head down onto the drawn head), plus
   :data:`WIDTH_WEIGHT` times the squared log ratio of the two limbs' widths (an antenna is no
   head). Per role left out: the squared distance from the template's tip to the remaining outline
   (a round head with no skeleton tip is still where the template's head goes), at most
   :data:`MISSING`. Plus :data:`CUT_WEIGHT` times the share of the silhouette cut off.
4. :func:`cut_extra_parts` replaces each extra part's arc of the contour by its chord; the contour
   keeps the whole drawing's mask (the IoU is measured against it) and gets the cut one as
   ``fit_mask`` (what the pose step reads). The chord is put ``stub`` base widths beyond the base
   (:data:`STUB` by default, at most half the part's length): a stub that short the template's
   outline bulges over without folding, and it covers that much more of the drawing.

Whether the fit uses the cut contour is decided by measurement
(:func:`~charanim_usd.fit.pipeline.fit_template`: only a fit that leaves folds is tried again, and
the cut one is kept when it folds less). The parts are stored in the fit's parameters
(``extraParts``: index spans of the full contour, which a refit from the stage and the editor cut
again, exactly) and named by the quality gate's ``extraParts`` figure.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from itertools import combinations

import numpy as np

from charanim_usd.core.geometry import signed_area, transform_points_2d
from charanim_usd.core.raster import fill_polygon, rasterize_triangles
from charanim_usd.errors import FitError

__all__ = [
    "ExtraPart",
    "find_extra_parts",
    "cut_extra_parts",
    "parts_from_json",
    "MIN_LENGTH",
    "MIN_ELONGATION",
    "WIDTH_WEIGHT",
    "DIRECTION_WEIGHT",
    "LENGTH_WEIGHT",
    "CUT_WEIGHT",
    "MISSING",
    "STUB",
    "OUTLINE_POINTS",
    "stored_outlines",
]

#: A protrusion is cut only when it reaches at least this fraction of the height beyond its base.
MIN_LENGTH = 0.08
#: ... and is at least this many times longer than its base is wide.
MIN_ELONGATION = 1.5
#: Weight of the squared log ratio of a matched limb's width to the template's.
WIDTH_WEIGHT = 0.05
#: Weight of one minus the cosine between a matched limb's direction (base to tip) and the template's.
DIRECTION_WEIGHT = 0.3
#: Weight of the squared log ratio of a matched limb's length (base to tip) to the template's.
LENGTH_WEIGHT = 0.1
#: Weight of the share of the silhouette the extra parts take away.
CUT_WEIGHT = 0.2
#: Largest cost of a template tip no drawn tip is matched to (squared heights).
MISSING = 0.25
#: Extra parts are cut this many base widths beyond their base by default (a stub is left).
STUB = 0.75
#: At most about this many points of a part's outline are stored (``outlinePx``).
OUTLINE_POINTS = 160
#: A single part is not cut when it takes more than this share of the silhouette.
MAX_SHARE = 0.25
_TIP_ROLES = ("head", "left_hand", "right_hand", "left_foot", "right_foot")
_MAX_TIPS = 12


@dataclass(frozen=True)
class ExtraPart:
    """A protrusion of the drawing cut off the contour the template is fitted to.

    Attributes
    ----------
    start, end : int
        The contour indices (of the full contour, :func:`~charanim_usd.fit.contour.extract_contour`)
        the chord joins; the arc cut off runs from ``start`` forwards to ``end`` (it may wrap past 0).
    tip : tuple of float
        The protrusion's tip, image pixels.
    share : float
        Its share of the silhouette's area.
    outline : ndarray, shape (k, 2), optional
        The arc cut off, image pixels (:func:`cut_extra_parts` sets it): with the stored contour
        loop it gives back the whole drawing's silhouette (what the validator measures against).
    """

    start: int
    end: int
    tip: tuple
    share: float
    outline: np.ndarray | None = dataclasses.field(default=None, compare=False)

    def to_json(self) -> dict:
        out = {
            "contour": [int(self.start), int(self.end)],
            "tipPx": [round(float(self.tip[0]), 2), round(float(self.tip[1]), 2)],
            "share": round(float(self.share), 6),
        }
        if self.outline is not None:
            step = max(1, -(-len(self.outline) // OUTLINE_POINTS))
            pts = np.vstack([self.outline[:-1:step], self.outline[-1:]])
            out["outlinePx"] = np.round(pts, 2).tolist()
        return out


def parts_from_json(items, n_points: int, where: str = "stage") -> tuple:
    """Stored ``extraParts`` (a list of :meth:`ExtraPart.to_json` dicts) read back and checked against
    a contour of ``n_points`` points.

    Raises
    ------
    FitError
        Not a list of such dicts, or a span outside the contour.
    """
    if items is None:
        return ()
    if not isinstance(items, list):
        raise FitError(f"{where}: extraParts must be a list, got {type(items).__name__}")
    out = []
    for k, item in enumerate(items):
        try:
            a, b = (int(v) for v in item["contour"])
            tip = tuple(float(v) for v in item["tipPx"])
            share = float(item["share"])
            ok = len(tip) == 2 and all(isinstance(v, int) for v in item["contour"])
        except (KeyError, TypeError, ValueError):
            ok = False
        if not ok or not (0 <= a < n_points and 0 <= b < n_points) or a == b:
            raise FitError(
                f"{where}: extraParts[{k}] is not a contour span of two indices in [0, {n_points}) "
                f"with tipPx and share: {item!r}"
            )
        out.append(ExtraPart(a, b, tip, share))
    return tuple(out)


@dataclass
class _Protrusion:
    tip: np.ndarray  # (2,) px
    at: int  # contour index nearest the tip
    width: float  # the limb's median width, px
    direction: np.ndarray  # (2,) unit vector from its base to its tip, front view (y up)
    length: float  # from its base to its tip, px
    arc: np.ndarray | None = None  # contour indices from the chord's start to its end
    share: float = 0.0

    @property
    def cuttable(self) -> bool:
        return self.arc is not None


def _branches(trace):
    """Per tip: (path (k,) of skeleton pixels from the tip to the junction, index of the base on it)."""
    paths = [trace.path(int(t)) for t in trace.tips]
    count = np.zeros(len(trace.xy), dtype=np.int64)
    for p in paths:
        count[p] += 1
    out = []
    for p in paths:
        p = np.asarray(p)
        shared = np.flatnonzero(count[p] >= 2)
        j = int(shared[0]) if len(shared) else len(p) - 1
        d = np.linalg.norm(trace.xy[p[: j + 1]] - trace.xy[p[j]], axis=1)
        outside = np.flatnonzero(d >= trace.radius[p[j]] + 0.5 * trace.radius[p[: j + 1]])
        out.append((p[: j + 1], int(outside.max()) if len(outside) else None))
    return out


def _direction(tip_px, base_px) -> np.ndarray:
    """Unit vector (2,) from a base to a tip given in image pixels, turned to y up."""
    d = (np.asarray(tip_px, float) - np.asarray(base_px, float)) * [1.0, -1.0]
    return d / max(float(np.linalg.norm(d)), 1e-12)


def _limb(trace, path, base):
    """(length beyond the base, base width, median width, unit direction) of a tip's branch, pixels."""
    xy = trace.xy[path]
    stop = len(path) if base is None else base + 1
    length = float(np.sum(np.linalg.norm(np.diff(xy[:stop], axis=0), axis=1))) + trace.radius[path[0]]
    median = 2.0 * float(np.median(trace.radius[path[:stop]]))
    return length, 2.0 * float(trace.radius[path[stop - 1]]), median, _direction(xy[0], xy[stop - 1])


def _protrusions(trace, contour_px: np.ndarray, area: float, stub: float = 0.0) -> list:
    """The drawing's tips (in contour order) with their limbs' shapes and, when they can be cut,
    their arcs: the chord ``stub`` base widths beyond the base."""
    n = len(contour_px)
    seg = np.linalg.norm(np.diff(np.vstack([contour_px, contour_px[:1]]), axis=0), axis=1)
    ds = max(float(seg.mean()), 1e-9)
    out = []
    for (path, base), tip in zip(_branches(trace), trace.tips):
        at = int(np.argmin(np.linalg.norm(contour_px - trace.xy[tip], axis=1)))
        length, width, median, direction = _limb(trace, path, base)
        pro = _Protrusion(trace.xy[tip], at, median, direction, length)
        out.append(pro)
        if base is None or length < MIN_LENGTH * trace.height or length < MIN_ELONGATION * width:
            continue
        window = min(int(np.ceil((2.0 * length + 4.0 * width) / ds)), n // 2 - 1)
        steps = np.arange(1, window + 1)
        if stub > 0:  # the chord across the limb a stub beyond the base, at most half its length
            xy = trace.xy[path[: base + 1]][::-1]
            s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))]
            k = int(np.searchsorted(s, min(stub * width, 0.5 * length)))
            base = base - min(k, base)
            width = max(width, 2.0 * float(trace.radius[path[base]]))
        b_xy = trace.xy[path[base]]
        before, after = (at - steps) % n, (at + steps) % n
        a = int(before[np.argmin(np.linalg.norm(contour_px[before] - b_xy, axis=1))])
        b = int(after[np.argmin(np.linalg.norm(contour_px[after] - b_xy, axis=1))])
        reach = 1.5 * width + 2.0 * ds
        chord = np.linalg.norm(contour_px[a] - contour_px[b])
        if max(np.linalg.norm(contour_px[[a, b]] - b_xy, axis=1)) > reach or chord > 3.0 * width + 4.0 * ds:
            continue
        arc = (a + np.arange((b - a) % n + 1)) % n
        share = abs(signed_area(contour_px[arc])) / max(area, 1.0)
        if share <= MAX_SHARE:
            pro.arc, pro.share = arc, share
    return sorted(out, key=lambda p: p.at)


def _template_tips(front_xy, faces, joints_xy, roles: dict) -> dict:
    """Tip role -> (tip (2,) front view, limb width in heights, unit direction (2,) from the limb's base
    to its tip, limb length in heights) of the template's front view."""
    from charanim_usd.fit.pose import WORK_PX, trace_skeleton

    lo, hi = front_xy.min(axis=0), front_xy.max(axis=0)
    height = max(float(hi[1] - lo[1]), 1e-12)
    scale = (WORK_PX - 8) / height

    def to_px(xy):
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return np.column_stack([(xy[:, 0] - lo[0]) * scale + 4, (hi[1] - xy[:, 1]) * scale + 4])

    w = int(np.ceil((hi[0] - lo[0]) * scale)) + 9
    _, x, y, _ = rasterize_triangles(to_px(front_xy)[faces], w, WORK_PX)
    mask = np.zeros((WORK_PX, w), dtype=bool)
    mask[y, x] = True
    trace = trace_skeleton(mask)
    if trace is None or not len(trace.tips):
        return {}
    branches = dict(zip(trace.tips.tolist(), _branches(trace)))
    out = {}
    for role in _TIP_ROLES:
        if role not in roles:
            continue
        tip = int(
            trace.tips[
                np.argmin(np.linalg.norm(trace.xy[trace.tips] - to_px(joints_xy[roles[role]]), axis=1))
            ]
        )
        length, _, width, direction = _limb(trace, *branches[tip])
        px = trace.xy[tip]
        tip_xy = np.array([(px[0] - 4) / scale + lo[0], hi[1] - (px[1] - 4) / scale])
        out[role] = (tip_xy, width / scale / height, direction, length / scale / height)
    return out


def _screen_order(tips: dict) -> list:
    """The template's tip roles in the outline's order (counter-clockwise, y up, from the head)."""
    left, right = "left", "right"
    if "left_hand" in tips and "right_hand" in tips and tips["left_hand"][0][0] > tips["right_hand"][0][0]:
        left, right = right, left
    order = ["head", f"{left}_hand", f"{left}_foot", f"{right}_foot", f"{right}_hand"]
    return [r for r in order if r in tips]


def _placement(contour_px, removed, bbox):
    """(pixel -> front view map (3, 3), the remaining outline's points (k, 2) in front view)."""
    from charanim_usd.fit.contour import similarity_to_bbox

    rest = contour_px[~removed]
    m = similarity_to_bbox(rest, bbox)
    step = max(1, len(rest) // 400)
    return m, transform_points_2d(rest[::step], m)


def _choice_cost(pros, kept, roles, tips, contour_px, bbox, height_t):
    """The least cost of matching ``roles`` to the kept tips (indices into ``pros``, contour order)
    with every other protrusion that can be cut cut off, and its role -> tip assignment."""
    n = len(contour_px)
    removed = np.zeros(n, dtype=bool)
    share = 0.0
    for i, p in enumerate(pros):
        if i not in kept and p.cuttable:
            removed[p.arc[1:-1]] = True
            share += p.share
    if any(removed[pros[i].at] for i in kept):
        return np.inf, None
    m, outline = _placement(contour_px, removed, bbox)
    scale = abs(np.linalg.det(m[:2, :2])) ** 0.5
    kept_xy = transform_points_2d(np.array([pros[i].tip for i in kept]).reshape(-1, 2), m)
    h2 = height_t**2
    pos = np.array([[np.sum((kept_xy[k] - tips[r][0]) ** 2) / h2 for k in range(len(kept))] for r in roles])
    wid = np.array(
        [
            [np.log(max(pros[i].width * scale / height_t, 1e-6) / max(tips[r][1], 1e-6)) ** 2 for i in kept]
            for r in roles
        ]
    )
    turn = np.array([[1.0 - float(pros[i].direction @ tips[r][2]) for i in kept] for r in roles])
    long = np.array(
        [
            [np.log(max(pros[i].length * scale / height_t, 1e-6) / max(tips[r][3], 1e-6)) ** 2 for i in kept]
            for r in roles
        ]
    )
    pair = pos + WIDTH_WEIGHT * wid + DIRECTION_WEIGHT * turn + LENGTH_WEIGHT * long
    pair = pair.reshape(len(roles), len(kept))
    missing = [min(MISSING, float(np.min(np.sum((outline - tips[r][0]) ** 2, axis=1))) / h2) for r in roles]
    best, assign = np.inf, None
    for rot in range(len(roles)):
        cyc = list(range(rot, len(roles))) + list(range(rot))
        for sub in combinations(range(len(roles)), len(kept)):
            taken = [cyc[s] for s in sub]
            if any(roles[r] != "head" for r in range(len(roles)) if r not in taken):
                continue  # only a head can be drawn without a tip (round); hands and feet stand out
            c = sum(pair[r, k] for k, r in enumerate(taken))
            c += sum(missing[r] for r in range(len(roles)) if r not in taken)
            if c < best:
                best, assign = c, {roles[r]: kept[k] for k, r in enumerate(taken)}
    return best + CUT_WEIGHT * share, assign


def find_extra_parts(contour, template_front_xy, faces, joints_xy, roles: dict, stub: float = STUB) -> tuple:
    """The drawing's protrusions the template has no limb for (see the module docstring).

    Parameters
    ----------
    contour : Contour
        The drawing's full contour (:func:`~charanim_usd.fit.contour.extract_contour`), put on the
        template's front view.
    template_front_xy : ndarray, shape (N, 2)
        The template's front view the contour was put on.
    faces : ndarray of int, shape (M, 3)
    joints_xy : ndarray, shape (J, 2)
        The template's front-view joints.
    roles : dict of str -> int
        Joint role -> joint index (:func:`~charanim_usd.fit.landmarks.joint_roles`).
    stub : float
        Cut each part this many times its base's width beyond its base (at most half its length):
        the stub left is short enough for the template's outline to bulge over without folding,
        and covers that much more of the drawing.

    Returns
    -------
    tuple of ExtraPart
        In contour order; empty when the drawing has no more tips than the template.
    """
    from charanim_usd.fit.pose import trace_skeleton

    mask = np.asarray(contour.mask, dtype=bool)
    trace = trace_skeleton(mask)
    tips = _template_tips(template_front_xy, faces, joints_xy, roles)
    roles_order = _screen_order(tips)
    if trace is None or len(trace.tips) <= len(roles_order) or not roles_order:
        return ()
    if len(trace.tips) > _MAX_TIPS:
        trace.tips = trace.tips[np.argsort(-trace.dist[trace.tips])[:_MAX_TIPS]]
    contour_px = np.asarray(contour.points_px, dtype=np.float64)
    pros = _protrusions(trace, contour_px, float(np.count_nonzero(mask)), stub)
    if not any(p.cuttable for p in pros):
        return ()
    lo, hi = template_front_xy.min(axis=0), template_front_xy.max(axis=0)
    bbox = np.array([lo, hi])
    height_t = float(hi[1] - lo[1])
    best, best_kept = np.inf, None
    for m in (len(roles_order), len(roles_order) - 1):
        for kept in combinations(range(len(pros)), m):
            cost, _ = _choice_cost(pros, list(kept), roles_order, tips, contour_px, bbox, height_t)
            if cost < best:
                best, best_kept = cost, kept
    if best_kept is None:
        return ()
    return _merged([p for i, p in enumerate(pros) if i not in best_kept and p.cuttable], contour_px, mask)


def _merged(pros, contour_px, mask) -> tuple:
    """The parts of the cut protrusions, overlapping arcs joined into one."""
    n = len(contour_px)
    spans = []
    for p in sorted(pros, key=lambda p: int(p.arc[0])):
        a, length = int(p.arc[0]), len(p.arc) - 1
        for s in spans:
            if (a - s[0]) % n <= s[1]:  # starts inside an earlier arc
                s[1] = max(s[1], (a - s[0]) % n + length)
                break
        else:
            spans.append([a, length, p.tip])
    area = max(float(np.count_nonzero(mask)), 1.0)
    out = []
    for a, length, tip in spans:
        arc = (a + np.arange(length + 1)) % n
        share = abs(signed_area(contour_px[arc])) / area
        out.append(ExtraPart(a, int((a + length) % n), (float(tip[0]), float(tip[1])), share))
    return tuple(out)


def cut_extra_parts(contour, parts, template_bbox=None):
    """The contour with each part's arc replaced by its chord.

    Parameters
    ----------
    contour : Contour
        The full contour the parts' indices refer to.
    parts : sequence of ExtraPart
    template_bbox : ndarray, shape (2, 2), optional
        Put the cut contour on this front-view box (:func:`~charanim_usd.fit.contour.similarity_to_bbox`);
        without it the contour's pixel-to-stage map is kept (a user-given one).

    Returns
    -------
    Contour
        ``points_px`` and ``points`` the cut loop (point 0 its topmost point), ``mask`` the whole
        drawing's, ``fit_mask`` the drawing without the parts, ``extra_parts`` the parts.
    """
    from charanim_usd.fit.contour import similarity_to_bbox

    parts = tuple(parts)
    if not parts:
        return dataclasses.replace(contour, extra_parts=())
    px = np.asarray(contour.points_px, dtype=np.float64)
    n = len(px)
    removed = np.zeros(n, dtype=bool)
    chords = {}
    for p in parts:
        arc = (p.start + np.arange((p.end - p.start) % n + 1)) % n
        removed[arc[1:-1]] = True
        chords[p.start] = p.end
    if removed.all() or any(removed[p.start] or removed[p.end] for p in parts):
        raise FitError(f"{contour.image_path}: the extra parts' contour spans overlap")
    ds = float(np.mean(np.linalg.norm(np.diff(np.vstack([px, px[:1]]), axis=0), axis=1)))
    first = int(np.flatnonzero(~removed)[0])
    pieces = []
    for i in np.roll(np.arange(n), -first):
        if removed[i]:
            continue
        pieces.append(px[i][None])
        if i in chords:
            a, b = px[i], px[chords[i]]
            k = int(np.ceil(np.linalg.norm(b - a) / max(ds, 1e-9)))
            t = np.arange(1, k)[:, None] / k
            pieces.append(a + t * (b - a))
    loop = np.vstack(pieces)
    m = contour.pixel_to_stage if template_bbox is None else similarity_to_bbox(loop, template_bbox)
    stage = transform_points_2d(loop, m)
    start = int(np.argmax(stage[:, 1]))
    loop, stage = np.roll(loop, -start, axis=0), np.roll(stage, -start, axis=0)
    w, h = contour.resolution
    cut = np.zeros((h, w), dtype=bool)
    outlined = []
    for p in parts:
        arc = (p.start + np.arange((p.end - p.start) % n + 1)) % n
        cut |= fill_polygon(px[arc], w, h)
        outlined.append(dataclasses.replace(p, outline=px[arc]))
    return dataclasses.replace(
        contour,
        points_px=loop,
        points=stage,
        pixel_to_stage=m,
        fit_mask=np.asarray(contour.mask, dtype=bool) & ~cut,
        extra_parts=tuple(outlined),
    )


def stored_outlines(parameters) -> list:
    """The outlines (each (k, 2), image pixels) of the extra parts a fit's parameters store
    (``extraParts[i]["outlinePx"]``); the malformed ones are left out."""
    items = parameters.get("extraParts") if isinstance(parameters, dict) else None
    out = []
    for item in items if isinstance(items, list) else ():
        try:
            pts = np.asarray(item["outlinePx"], dtype=np.float64)
        except (KeyError, TypeError, ValueError):
            continue
        if pts.ndim == 2 and pts.shape[1] == 2 and len(pts) >= 3 and np.isfinite(pts).all():
            out.append(pts)
    return out
