"""The quality gate: figures that see the whole fitted mesh, each with a ``warn`` and a ``fail`` level.

A fit can match the drawing's outline (high silhouette IoU) and still be broken in 3D: a vertex
flung far outside the drawing (a needle), triangles stretched across a concavity, depth blown up into
slabs, a texture atlas eaten by one huge triangle. The figures here measure those on arrays (numpy
only, no pxr), so the same functions serve the fit (``charanim fit``/``run``/``batch``, written to
``report.json`` and ``CharanimFitAPI``) and the validation rules, which recompute them from a stage
(:mod:`charanim_usd.checks.rules_quality`).

Figures and their default levels (:data:`DEFAULT_LEVELS`; heights are the drawing's height on the
stage, i.e. the fitted character's):

=====================  =======================================================  =======  =======
figure                 what                                                     warn     fail
=====================  =======================================================  =======  =======
outsideSilhouette      farthest vertex's front projection outside the drawing's  > 0.03   > 0.05
                       silhouette, in heights
longestEdge            longest edge of the fitted mesh, in heights               > 0.22   > 0.25
edgeGrowth             largest edge length ratio fitted / template               > 25     > 60
triangleGrowth         largest triangle area ratio fitted / template             > 200    > 1000
depthRatio             (depth / height) fitted over the template's               outside  outside
                                                                                 0.5-2.0  0.3-3.0
boneDepthRatio         largest per-bone depth extent ratio fitted / template     > 2.5    > 4
partDepth              largest part's depth over its drawn width, over 1.6 (or   > 1      > 2
                       the template's own part's proportion where larger:
                       :mod:`charanim_usd.checks.depth`)
turnedOver             fraction of front-facing triangles the fit turned over   > 0      > 0.08
silhouetteIoU          front projection against the drawing's mask              < 0.93   < 0.80
uncoveredDrawing       share of the silhouette in parts the mesh does not cover    > 0.02   > 0.25
                       (each part at least 0.5%; where they are is named)
extraParts             protrusions of the drawing (arms, antennae...) the fit     > 1      never
                       cut off its contour (left uncovered) or fitted no
                       protrusion of the template to (named by place and
                       pixel; one pigtail, tail or hat is common and harmless)
jointError             largest annotated joint's distance, in heights           > 0.15   > 0.30
textureCoverage        fraction of the drawing's silhouette the texture samples  < 0.80   < 0.50
animatedLongestEdge    longestEdge at sampled frames of every motion             > 0.25   > 0.35
animatedEdgeGrowth     edge length ratio posed / fitted rest, sampled frames     > 12     > 30
=====================  =======================================================  =======  =======

The defaults were chosen from fits of real drawings (the shared children's drawings and photos on
the bundled template and on CesiumMan): good fits sit well inside the ``warn`` levels, needles and
webs far beyond ``fail``. ``--gate NAME=WARN:FAIL`` changes one.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy import ndimage

from charanim_usd.core.geometry import triangle_signed_areas
from charanim_usd.core.raster import CENTRE, rasterize_triangles, to_pixels
from charanim_usd.errors import CharanimError, PoorFitError

__all__ = [
    "LEVELS",
    "Threshold",
    "DEFAULT_LEVELS",
    "Figure",
    "Quality",
    "PoorFitError",
    "parse_gate",
    "outside_distances",
    "uncovered_parts",
    "unique_edges",
    "edge_lengths",
    "growth",
    "depth_figures",
    "turned_over",
    "drawing_coverage",
    "mesh_figures",
]

#: Verdicts from best to worst.
LEVELS = ("pass", "warn", "fail")


@dataclass(frozen=True)
class Threshold:
    """The ``warn`` and ``fail`` levels of one figure.

    ``worse`` is ``"above"`` (larger is worse), ``"below"`` (smaller is worse) or ``"outside"``
    (``warn`` and ``fail`` are (low, high) ranges).
    """

    warn: object
    fail: object
    worse: str
    unit: str = ""

    def level(self, value: float) -> str:
        if value is None or not math.isfinite(value):
            return "fail"
        if self.worse == "above":
            return "fail" if value > self.fail else "warn" if value > self.warn else "pass"
        if self.worse == "below":
            return "fail" if value < self.fail else "warn" if value < self.warn else "pass"
        (wl, wh), (fl, fh) = self.warn, self.fail
        return "fail" if not fl <= value <= fh else "warn" if not wl <= value <= wh else "pass"

    def severity(self, value: float) -> float:
        """How far beyond its ``warn`` level a value is (1 at the level; orders figures of one level)."""
        if value is None or not math.isfinite(value):
            return math.inf
        if self.worse == "above":
            return value / self.warn if self.warn > 0 else (math.inf if value > 0 else 0.0)
        if self.worse == "below":
            return self.warn / value if value > 0 else math.inf
        lo, hi = self.warn
        return max(lo / value if value > 0 else math.inf, value / hi if hi > 0 else math.inf)

    def describe(self, level: str) -> str:
        limit = self.fail if level == "fail" else self.warn
        if self.worse == "outside":
            return f"{level} outside {limit[0]:g}-{limit[1]:g}"
        return f"{level} {self.worse} {limit:g}"


DEFAULT_LEVELS: dict[str, Threshold] = {
    "outsideSilhouette": Threshold(0.03, 0.05, "above", " heights"),
    "longestEdge": Threshold(0.22, 0.25, "above", " heights"),
    "edgeGrowth": Threshold(25.0, 60.0, "above", "x"),
    "triangleGrowth": Threshold(200.0, 1000.0, "above", "x"),
    "depthRatio": Threshold((0.5, 2.0), (0.3, 3.0), "outside", "x"),
    "boneDepthRatio": Threshold(2.5, 4.0, "above", "x"),
    "partDepth": Threshold(1.0, 2.0, "above", "x"),
    "turnedOver": Threshold(0.0, 0.08, "above", " of front triangles"),
    "silhouetteIoU": Threshold(0.93, 0.80, "below"),
    "uncoveredDrawing": Threshold(0.02, 0.25, "above", " of the silhouette"),
    "extraParts": Threshold(1.0, math.inf, "above", " parts"),
    "jointError": Threshold(0.15, 0.30, "above", " heights"),
    "textureCoverage": Threshold(0.80, 0.50, "below"),
    "animatedLongestEdge": Threshold(0.25, 0.35, "above", " heights"),
    "animatedEdgeGrowth": Threshold(12.0, 30.0, "above", "x"),
}


def parse_gate(specs, levels: dict | None = None) -> dict[str, Threshold]:
    """Levels with ``NAME=WARN:FAIL`` overrides (``NAME=LO-HI:LO-HI`` for a range figure).

    Raises
    ------
    CharanimError
        An unknown figure name or a value that is not a number.
    """
    out = dict(DEFAULT_LEVELS if levels is None else levels)
    for spec in specs or ():
        name, sep, rest = str(spec).partition("=")
        name = name.strip()
        if not sep or name not in out:
            raise CharanimError(f"--gate {spec!r}: expected NAME=WARN:FAIL with NAME one of {', '.join(out)}")
        warn, sep, fail = rest.partition(":")
        try:
            if out[name].worse == "outside":
                w = tuple(float(v) for v in warn.split("-"))
                f = tuple(float(v) for v in fail.split("-"))
                if len(w) != 2 or len(f) != 2:
                    raise ValueError
            else:
                w, f = float(warn), float(fail)
        except ValueError:
            raise CharanimError(
                f"--gate {spec!r}: WARN and FAIL must be numbers (LO-HI ranges for {name})"
            ) from None
        out[name] = replace(out[name], warn=w, fail=f)
    return out


@dataclass
class Figure:
    """One measured figure: its value, where it is worst, and its level."""

    name: str
    value: float
    where: str = ""
    details: dict = field(default_factory=dict)
    level: str = "pass"

    def to_json(self, threshold: Threshold | None = None) -> dict:
        out = {"value": _round(self.value), "level": self.level}
        if self.where:
            out["where"] = self.where
        if threshold is not None:
            out["warn"], out["fail"] = threshold.warn, threshold.fail
        out.update(self.details)
        return out


def _round(v):
    if v is None:
        return None
    v = float(v)
    return v if not math.isfinite(v) else round(v, 6)


class Quality:
    """A set of figures judged against levels; the verdict is the worst figure's level.

    Parameters
    ----------
    levels : dict of str -> Threshold, optional
        :data:`DEFAULT_LEVELS` by default (see :func:`parse_gate`).
    """

    def __init__(self, levels: dict | None = None):
        self.levels = dict(DEFAULT_LEVELS if levels is None else levels)
        self.figures: dict[str, Figure] = {}

    def add(self, figure: Figure) -> Figure:
        threshold = self.levels.get(figure.name)
        figure.level = "pass" if threshold is None else threshold.level(figure.value)
        self.figures[figure.name] = figure
        return figure

    def extend(self, figures) -> Quality:
        for f in figures:
            self.add(f)
        return self

    @property
    def verdict(self) -> str:
        return max((f.level for f in self.figures.values()), key=LEVELS.index, default="pass")

    def worst(self) -> Figure | None:
        """The figure of the worst level, the farthest beyond its level among those."""
        if not self.figures:
            return None

        def key(f):
            t = self.levels.get(f.name)
            return (LEVELS.index(f.level), 0.0 if t is None else t.severity(f.value))

        return max(self.figures.values(), key=key)

    def bad(self) -> list:
        """Figures at ``warn`` or ``fail``, worst first."""
        order = {"fail": 0, "warn": 1}
        return sorted((f for f in self.figures.values() if f.level != "pass"), key=lambda f: order[f.level])

    def line(self) -> str:
        """One line: the verdict and the worst figure with where it is."""
        worst = self.worst()
        if worst is None:
            return "fit quality: no figures"
        if worst.level == "pass":
            return f"fit quality: pass ({len(self.figures)} figures within their levels)"
        return f"fit quality: {worst.level}: {self.describe(worst)}"

    def describe(self, figure: Figure) -> str:
        t = self.levels.get(figure.name)
        unit = "" if t is None else t.unit
        text = f"{figure.name} {figure.value:.4g}{unit}"
        if figure.where:
            text += f" at {figure.where}"
        if t is not None and figure.level != "pass":
            text += f" ({t.describe(figure.level)})"
        return text

    def to_json(self) -> dict:
        return {
            "verdict": self.verdict,
            "worst": None if self.worst() is None else self.describe(self.worst()),
            "figures": {n: f.to_json(self.levels.get(n)) for n, f in self.figures.items()},
        }

    @classmethod
    def from_json(cls, data: dict, levels: dict | None = None) -> Quality:
        """A :class:`Quality` with the figures of :meth:`to_json` (re-judged against ``levels``)."""
        quality = cls(levels)
        for name, fig in (data or {}).get("figures", {}).items():
            details = {k: v for k, v in fig.items() if k not in ("value", "level", "where", "warn", "fail")}
            value = fig.get("value")
            quality.add(
                Figure(name, math.nan if value is None else float(value), fig.get("where", ""), details)
            )
        return quality

    def dumps(self) -> str:
        return json.dumps(self.to_json(), sort_keys=True)


# ------------------------------------------------------------------------------------------ measures


def _reduced_mask(mask: np.ndarray, grid: int):
    """``mask`` (H, W) bool reduced by whole ``b`` x ``b`` blocks (a block is inside when any pixel
    is) so that its long side is at most ``grid``; returns (reduced mask, b)."""
    h, w = mask.shape
    b = max(1, math.ceil(max(h, w) / grid))
    if b == 1:
        return mask, 1
    hp, wp = -(-h // b) * b, -(-w // b) * b
    padded = np.zeros((hp, wp), dtype=bool)
    padded[:h, :w] = mask
    return padded.reshape(hp // b, b, wp // b, b).any(axis=(1, 3)), b


def outside_distances(front_xy: np.ndarray, mask: np.ndarray, pixel_to_stage: np.ndarray) -> np.ndarray:
    """How far each point's front projection lies outside the drawing's silhouette.

    A point whose pixel is inside the mask is at 0; any other at its distance to the nearest centre
    of a silhouette pixel on the mask's rim (a k-d tree of the rim pixels: exact, and cheap because
    only the few points outside are queried).

    Parameters
    ----------
    front_xy : ndarray, shape (N, 2)
        Front-view x-y of the points.
    mask : ndarray of bool, shape (H, W)
        The drawing's silhouette.
    pixel_to_stage : ndarray, shape (3, 3)
        The fit's pixel-to-front-view similarity (row vectors).

    Returns
    -------
    ndarray, shape (N,)
        Distances in stage units (inf for every point when the mask is empty).
    """
    from scipy.spatial import cKDTree

    mask = np.asarray(mask, dtype=bool)
    p2s = np.asarray(pixel_to_stage, dtype=np.float64)
    px = to_pixels(np.asarray(front_xy, dtype=np.float64), p2s)
    if not mask.any():
        return np.full(len(px), np.inf)
    h, w = mask.shape
    ix, iy = np.floor(px[:, 0]).astype(np.int64), np.floor(px[:, 1]).astype(np.int64)
    inside = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
    inside[inside] = mask[iy[inside], ix[inside]]
    d = np.zeros(len(px))
    out = ~inside
    if out.any():
        rim = np.argwhere(mask & ~ndimage.binary_erosion(mask, border_value=0))[:, ::-1] + CENTRE
        d[out] = cKDTree(rim).query(px[out])[0]
    return d * math.sqrt(abs(np.linalg.det(p2s[:2, :2])))


def uncovered_parts(
    front_xy: np.ndarray,
    faces: np.ndarray,
    mask: np.ndarray,
    pixel_to_stage: np.ndarray,
    min_part: float = 0.005,
    covered: np.ndarray | None = None,
):
    """Parts of the drawing's silhouette that the fitted mesh does not cover in the front view (extra
    arms, antennae, props the template has no geometry for).

    The mesh's front projection is rasterized on every fourth pixel of the mask; uncovered silhouette
    pixels, opened by one pixel (slivers along the outline are no part), are grouped in connected parts,
    and those of at least ``min_part`` of the silhouette are kept.

    Parameters
    ----------
    front_xy : ndarray, shape (N, 2)
    faces : ndarray of int, shape (M, 3)
    mask : ndarray of bool, shape (H, W)
    pixel_to_stage : ndarray, shape (3, 3)
    min_part : float
        Smallest part kept, as a fraction of the silhouette.
    covered : ndarray of bool, shape (H, W), optional
        The pixels the projection covers, when already rasterized (the fit's IoU raster).

    Returns
    -------
    fraction : float
        The kept parts' share of the silhouette.
    parts : list of (x, y, share)
        Each part's centre in image pixels and its share of the silhouette, largest first.
    """
    step = 4
    small = np.asarray(mask, dtype=bool)[step // 2 :: step, step // 2 :: step]
    total = np.count_nonzero(small)
    if total == 0:
        return 0.0, []
    if covered is not None:
        hit = np.asarray(covered, dtype=bool)[step // 2 :: step, step // 2 :: step]
    else:
        sh, sw = small.shape
        px = to_pixels(np.asarray(front_xy, dtype=np.float64), np.asarray(pixel_to_stage, dtype=np.float64))
        # small pixel (i, j) is full pixel (step i + step / 2, step j + step / 2): its centre, in small
        # pixel units, is (i + 0.5 + 0.5 / step, ...)
        _, x, y, _ = rasterize_triangles((px / step - 0.5 / step)[np.asarray(faces, dtype=np.int64)], sw, sh)
        hit = np.zeros_like(small)
        hit[y, x] = True
    gaps = ndimage.binary_opening(small & ~hit)
    labels, n = ndimage.label(gaps)
    if n == 0:
        return 0.0, []
    sizes = np.bincount(labels.ravel(), minlength=n + 1)[1:]
    keep = np.flatnonzero(sizes >= min_part * total)
    centres = ndimage.center_of_mass(gaps, labels, keep + 1) if len(keep) else []
    parts = sorted(
        (
            (float(cx * step + step / 2), float(cy * step + step / 2), float(sizes[k] / total))
            for k, (cy, cx) in zip(keep, centres)
        ),
        key=lambda p: -p[2],
    )
    return float(sum(p[2] for p in parts)), parts


def unique_edges(faces: np.ndarray) -> np.ndarray:
    """The undirected edges (E, 2) of triangles ``faces`` (M, 3), each once, smaller index first."""
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e.sort(axis=1)
    return np.unique(e, axis=0) if len(e) < 4096 else _unique_rows(e)


def _unique_rows(e: np.ndarray) -> np.ndarray:
    key = e[:, 0] * (int(e.max()) + 1) + e[:, 1]
    _, first = np.unique(key, return_index=True)
    return e[first]


def edge_lengths(points: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Lengths (E,) of ``edges`` (E, 2) between ``points`` (N, D)."""
    return np.linalg.norm(points[edges[:, 0]] - points[edges[:, 1]], axis=1)


def _areas(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    a, b, c = (points[faces[:, i]] for i in range(3))
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def growth(values: np.ndarray, reference: np.ndarray, floor: float) -> np.ndarray:
    """Ratios ``values / max(reference, floor)`` (a zero-length template edge is not infinitely grown)."""
    return values / np.maximum(reference, floor)


def depth_figures(points: np.ndarray, reference: np.ndarray, bone: np.ndarray, min_points: int = 12):
    """Depth of the whole mesh and of each bone's points against the template's.

    Parameters
    ----------
    points, reference : ndarray, shape (N, 3)
        Fitted and template points in front view (z is depth).
    bone : ndarray of int, shape (N,)
        The joint that moves each point most (its dominant influence).
    min_points : int
        Bones with fewer points are not judged on their own.

    Returns
    -------
    depth_ratio : float
        (depth / height) of the fitted points over the template's.
    bone_ratios : dict of int -> float
        Per judged bone: the fitted depth extent of its points over the template's.
    """

    def ratio(p):
        h = float(np.ptp(p[:, 1]))
        return float(np.ptp(p[:, 2])) / h if h > 0 else math.inf

    ref = ratio(reference)
    depth_ratio = ratio(points) / ref if ref > 0 else math.inf
    bone_ratios = {}
    for j in np.unique(bone):
        sel = bone == j
        if np.count_nonzero(sel) < min_points:
            continue
        d0 = float(np.ptp(reference[sel, 2]))
        floor = 0.01 * float(np.ptp(reference[:, 1]))
        bone_ratios[int(j)] = float(np.ptp(points[sel, 2])) / max(d0, floor)
    return depth_ratio, bone_ratios


def turned_over(reference_xy: np.ndarray, xy: np.ndarray, faces: np.ndarray, rel: float = 1e-6):
    """Front-facing triangles of the template that face away in the fitted front view.

    Front-facing and turned over as the fit's fold repair judges them
    (:func:`charanim_usd.fit.foldover.front_faces`: signed area above ``rel`` times the largest, so
    that edge-on rim triangles do not count). Returns (count, number of front-facing triangles, the
    indices of the turned-over ones).
    """
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    s0 = triangle_signed_areas(reference_xy, faces)
    front = s0 > rel * max(float(np.abs(s0).max(initial=0.0)), 1e-300)
    flipped = front & (triangle_signed_areas(xy, faces) < 0)
    return int(np.count_nonzero(flipped)), int(np.count_nonzero(front)), np.flatnonzero(flipped)


def drawing_coverage(texel_px: np.ndarray, mask: np.ndarray, per_cell: int = 16) -> float:
    """How much of the drawing's silhouette a texture samples.

    The silhouette is cut into square cells (the image reduced by whole blocks) so that it has about
    one cell per ``per_cell`` front-seen texels; the coverage is the fraction of silhouette cells that
    at least one seen texel samples. An atlas that spreads its texels over the body samples every cell
    whatever its resolution; when a few huge triangles (a needle, a web) take the atlas, the rest of
    the body gets too few texels and cells go unsampled.

    Parameters
    ----------
    texel_px : ndarray, shape (S, 2)
        Image pixel coordinates that the front-seen texels sample.
    mask : ndarray of bool, shape (H, W)
    per_cell : int
        Seen texels per cell.
    """
    mask = np.asarray(mask, dtype=bool)
    inside = np.count_nonzero(mask)
    if inside == 0 or len(texel_px) == 0:
        return 0.0
    b = max(1, math.ceil(math.sqrt(per_cell * inside / len(texel_px))))
    small, b = _reduced_mask(mask, math.ceil(max(mask.shape) / b))
    total = np.count_nonzero(small)
    sh, sw = small.shape
    ij = np.floor(np.asarray(texel_px, dtype=np.float64) / b).astype(np.int64)
    ok = (ij[:, 0] >= 0) & (ij[:, 0] < sw) & (ij[:, 1] >= 0) & (ij[:, 1] < sh)
    hit = np.zeros(small.shape, dtype=bool)
    hit[ij[ok, 1], ij[ok, 0]] = True
    return float(np.count_nonzero(hit & small) / total)


def mesh_figures(
    points: np.ndarray,
    reference: np.ndarray | None,
    faces: np.ndarray,
    height: float,
    *,
    bone: np.ndarray | None = None,
    names=None,
    where=None,
    prefix: str = "",
) -> list:
    """The shape figures of a fitted (or posed) mesh: longest edge, edge and triangle growth against
    the template, depth (at rest only: ``prefix`` empty).

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        Fitted (or posed) points; in front view when the depth figures are wanted.
    reference : ndarray, shape (N, 3), optional
        The template's points in the same frame (growth and depth are skipped without it).
    faces : ndarray of int, shape (M, 3)
    height : float
        The character's height in the same units.
    bone : ndarray of int, shape (N,), optional
        Dominant joint of each point (for the per-bone depth and for naming places).
    names : sequence of str, optional
        Joint names (for naming places).
    where : callable, optional
        ``where(vertex) -> str`` naming a vertex (mesh and local index); default ``vertex i``.
    prefix : str
        ``"animated"`` for the figures at sampled frames (``animatedLongestEdge``...).
    """
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    edges = unique_edges(faces)
    h = max(float(height), 1e-12)
    place = where or (lambda v: f"vertex {v}")

    def at_edge(e, extra=""):
        a, b = (int(v) for v in edges[e])
        text = f"edge {a}-{b} ({place(a)})"
        if bone is not None and names is not None:
            text += f", bone {names[int(bone[a])]}"
        return text + extra

    def name(n):
        return prefix + n[0].upper() + n[1:] if prefix else n

    lengths = edge_lengths(points, edges)
    out = []
    if len(lengths):
        e = int(np.argmax(lengths))
        out.append(Figure(name("longestEdge"), float(lengths[e] / h), at_edge(e)))
    if reference is None or not len(lengths):
        return out
    # a motion stretching an edge shorter than a hundredth of the height is no needle
    ratios = growth(lengths, edge_lengths(reference, edges), (1e-2 if prefix else 1e-3) * h)
    e = int(np.argmax(ratios))
    out.append(
        Figure(
            name("edgeGrowth"), float(ratios[e]), at_edge(e), {"above25": int(np.count_nonzero(ratios > 25))}
        )
    )
    if prefix:
        return out
    tri = growth(_areas(points, faces), _areas(reference, faces), 1e-6 * h * h)
    t = int(np.argmax(tri))
    out.append(
        Figure(
            "triangleGrowth",
            float(tri[t]),
            f"triangle {t} ({place(int(faces[t, 0]))})",
            {"above200": int(np.count_nonzero(tri > 200))},
        )
    )
    if bone is not None:
        ratio, per_bone = depth_figures(points, reference, bone)
        out.append(Figure("depthRatio", ratio))
        if per_bone:
            j = max(per_bone, key=per_bone.get)
            label = names[j] if names is not None else f"joint {j}"
            out.append(
                Figure(
                    "boneDepthRatio",
                    per_bone[j],
                    f"bone {label}",
                    {"min": round(min(per_bone.values()), 6)},
                )
            )
    return out
