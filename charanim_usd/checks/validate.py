"""Validation of USD stages for CI: named rules that turn a stage into findings.

A rule is a small function ``rule(ctx) -> list[Finding]`` with a name and a doc, registered in
:data:`RULES`. :func:`validate_stage` opens a stage (or takes an open one), runs the rules (all of
them, or the ones named) and returns a :class:`ValidationReport`; it never decides pass or fail:
:meth:`ValidationReport.ok` (and the ``charanim validate`` command) do. Every rule works on any
stage: on a stage without charanim prims, without SkelRoot or without animation, the rules that
have nothing to look at return no finding.

Rules (in order):

- ``usd-validators``: every validator of ``pxr.UsdValidation.ValidationRegistry`` that applies,
  run through ``UsdValidation.ValidationContext(validators).Validate(stage)``; each
  ``ValidationError`` becomes a finding whose rule is the validator's name
  (e.g. ``usdShadeValidators:ShaderSdrCompliance``), severity from its error type.
- ``charanim-loops-closed``: CharanimContour / CharanimSilhouette curves are closed loops
  (``wrap`` = periodic, ``curveVertexCounts`` = [len(points)], at least 3 points, type linear).
- ``charanim-loops-ccw``: loops are counter-clockwise seen from the front (see below).
- ``charanim-loops-simple``: loops do not cross themselves (proper crossings: error; touching,
  i.e. a repeated vertex or a vertex on another segment: warning).
- ``charanim-contour-arrays``: ``charanim:pointsPx`` and ``charanim:arcLength`` have one entry per
  point, arc lengths start at 0 and increase in [0, 1), the image resolution is positive, the
  pixel-to-stage similarity is invertible and maps ``pointsPx`` onto ``points``.
- ``charanim-silhouette-indices``: ``charanim:meshes`` targets Mesh prims, ``charanim:meshPointOffsets``
  are the running point counts of those meshes, ``charanim:vertexIndices`` index their
  concatenation, one index per point.
- ``charanim-correspondences``: relationships target a CharanimContour and a CharanimSilhouette,
  array lengths agree, contour indices are in range and the pairs are cyclically increasing on both
  loops (:meth:`charanim_usd.fit.correspondence.Correspondences.validate`).
- ``charanim-fit-api``: CharanimFitAPI attributes present and sane (parameters are a JSON object,
  IoU in [0, 1], thickness ratios finite, positive, one per joint, joints = the skeleton's).
- ``skin-influences``: jointIndices / jointWeights authored together, same interpolation
  (vertex or constant) and elementSize, lengths = elementSize x points (or elementSize),
  geomBindTransform invertible, the mesh bound to a skeleton.
- ``skin-weights``: weights finite, non-negative, each point's weights summing to 1 (1e-4).
- ``skin-joint-indices``: joint indices in range of the mesh's ``skel:joints`` (or the
  skeleton's joints) and every ``skel:joints`` name a joint of the skeleton.
- ``skel-joints``: skeleton topology valid, one bind (and rest) transform per joint, bind transforms
  finite and invertible; animation components one value per animation joint, animation joints
  present in the skeletons that use the animation.
- ``lbs-vs-usdskel``: charanim's reference LBS and UsdSkel agree on sampled frames
  (:func:`charanim_usd.checks.verify.verify_stage`; deviation above ``tolerance`` x height: error).
- ``asset-paths``: every asset / asset[] attribute value (default and time samples) and every
  sublayer, reference and payload resolves (``Sdf.ComputeAssetPathRelativeToLayer`` in the layer
  that authors it, then ``Ar.GetResolver().Resolve`` in the stage's resolver context).
- ``extents``: every Gprim (Mesh, BasisCurves, Points, ...) and PointInstancer authors an extent
  (missing on a skinned mesh: warning),
  well-formed and containing what ``UsdGeom.Boundable.ComputeExtentFromPlugins`` computes; a
  SkelRoot with skinned meshes but no ``extentsHint``: info.
- ``time-range``: with SkelAnimation samples, the stage authors startTimeCode/endTimeCode covering
  them (error), authors timeCodesPerSecond (warning) and a framesPerSecond equal to it (warning).

"Seen from the front": the front view of a ``CharanimFit`` scope is taken from its CharanimContour:
``charanim:pointsPx`` mapped by ``charanim:pixelToStage`` are front-view (x, y) positions (y up); the
contour's ``points`` (prim space) are projected on their plane of best fit (the front plane, seen
along its normal) and a least-squares 2D affine map takes them to those positions. The contour's
own orientation is the sign of the shoelace area of ``pointsPx @ pixelToStage`` (positive is
counter-clockwise; the same loop in pixels, y down, is clockwise); a silhouette (or a contour's
``points``) is projected into the front view of the contour of its scope. Without such a contour
the viewer is the stage's convention in world space (Y-up: +Z, Z-up: -Y), the points are projected
on their plane of best fit, and
the orientation is left undecided (info) when that plane is seen edge-on (|normal . viewer| < 0.5).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np

from charanim_usd.errors import CharanimError, ValidationError

__all__ = [
    "SEVERITIES",
    "Finding",
    "ValidationReport",
    "Rule",
    "RULES",
    "rule_names",
    "validate_stage",
    "loop_signed_area",
    "loop_self_intersections",
]

#: Severities, worst first.
SEVERITIES = ("error", "warning", "info")

#: Largest allowed |sum of a point's weights - 1|.
WEIGHT_SUM_TOLERANCE = 1e-4

#: Largest allowed deviation of our LBS from UsdSkel's, relative to the character's height.
LBS_TOLERANCE = 1e-5

#: Frames sampled by ``lbs-vs-usdskel`` by default.
DEFAULT_FRAMES = 5

_CONTOUR = "CharanimContour"
_SILHOUETTE = "CharanimSilhouette"
_CORRESPONDENCES = "CharanimCorrespondences"
_FIT_API = "CharanimFitAPI"


@dataclass(frozen=True)
class Finding:
    """One thing a rule found.

    Attributes
    ----------
    rule : str
        The rule's name (for ``usd-validators``: the pxr validator's name).
    severity : str
        ``'error'``, ``'warning'`` or ``'info'``.
    prim : str
        The prim (or property) path concerned; ``'/'`` for the stage; for a layer-level problem, the
        layer's identifier.
    message : str
    """

    rule: str
    severity: str
    prim: str
    message: str

    def __post_init__(self):
        if self.severity not in SEVERITIES:
            raise ValueError(f"severity must be one of {SEVERITIES}, got {self.severity!r}")

    def to_dict(self) -> dict:
        return {"rule": self.rule, "severity": self.severity, "prim": self.prim, "message": self.message}


@dataclass
class ValidationReport:
    """Findings of :func:`validate_stage` on one stage.

    Attributes
    ----------
    path : str
        The stage's root layer (file path, or identifier of an in-memory stage).
    findings : list of Finding
    rules_run : list of str
        Names of the rules run, in order.
    validators_run : list of str
        Names of the ``pxr.UsdValidation`` validators run by ``usd-validators`` (empty if not run).
    """

    path: str
    findings: list = field(default_factory=list)
    rules_run: list = field(default_factory=list)
    validators_run: list = field(default_factory=list)

    def count(self, severity: str) -> int:
        """Number of findings of a severity."""
        return sum(1 for f in self.findings if f.severity == severity)

    @property
    def errors(self) -> list:
        return [f for f in self.findings if f.severity == "error"]

    @property
    def warnings(self) -> list:
        return [f for f in self.findings if f.severity == "warning"]

    def ok(self, strict: bool = False) -> bool:
        """No error (and, when ``strict``, no warning)."""
        return not self.errors and not (strict and self.warnings)

    def to_dict(self) -> dict:
        return {
            "path": self.path,
            "rules_run": list(self.rules_run),
            "validators_run": list(self.validators_run),
            "errors": self.count("error"),
            "warnings": self.count("warning"),
            "infos": self.count("info"),
            "findings": [f.to_dict() for f in self.findings],
        }

    def format(self, min_severity: str = "info") -> str:
        """Human-readable text: a header line, then one line per finding down to ``min_severity``."""
        keep = SEVERITIES[: SEVERITIES.index(min_severity) + 1]
        lines = [
            f"{self.path}: {self.count('error')} error(s), {self.count('warning')} warning(s), "
            f"{self.count('info')} info ({len(self.rules_run)} rules"
            + (f", {len(self.validators_run)} USD validators)" if self.validators_run else ")")
        ]
        order = {s: i for i, s in enumerate(SEVERITIES)}
        for f in sorted(self.findings, key=lambda f: order[f.severity]):
            if f.severity in keep:
                lines.append(f"  {f.severity:<7} {f.rule}  {f.prim}: {f.message}")
        return "\n".join(lines)


@dataclass(frozen=True)
class Rule:
    """A named check: ``func(ctx) -> list[Finding]``; its doc is the function's docstring."""

    name: str
    func: object

    @property
    def doc(self) -> str:
        return " ".join((self.func.__doc__ or "").strip().split("\n\n")[0].split())


#: The registered rules, in the order they run.
RULES: list = []


def _rule(name):
    def register(func):
        RULES.append(Rule(name, func))
        return func

    return register


def rule_names() -> list:
    """Names of the registered rules, in order."""
    return [r.name for r in RULES]


# --------------------------------------------------------------------------------------------
# geometry helpers (numpy only)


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


def _plane_basis(points: np.ndarray):
    """Centroid, two in-plane unit axes and the unit normal of the plane of best fit (SVD)."""
    c = points.mean(axis=0)
    _, s, vt = np.linalg.svd(points - c, full_matrices=False)
    return c, vt[0], vt[1], vt[2], s


# --------------------------------------------------------------------------------------------
# the context the rules share


class _Context:
    """The open stage and what several rules read from it (computed once, on demand)."""

    def __init__(self, stage, path: str, frames, tolerance: float):
        from pxr import Usd

        self.stage = stage
        self.path = path
        self.frames = frames
        self.tolerance = tolerance
        self.earliest = Usd.TimeCode.EarliestTime()
        self.prims = list(stage.Traverse(Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)))
        self.validators_run = []
        self._frames_by_scope = {}

    def of_type(self, type_name: str) -> list:
        return [p for p in self.prims if p.GetTypeName() == type_name]

    def get(self, prim, name, default=None):
        attr = prim.GetAttribute(name)
        if not attr or not attr.HasAuthoredValue():
            return default
        value = attr.Get(self.earliest)
        return default if value is None else value

    def points(self, prim) -> np.ndarray:
        value = self.get(prim, "points")
        return np.zeros((0, 3)) if value is None else np.asarray(value, dtype=np.float64).reshape(-1, 3)

    def front_frame(self, prim):
        """``(to_front, source)``: to_front maps prim-space points (n, 3) to front-view (x, y) (n, 2).

        From the CharanimContour of the prim's scope (see the module doc), else None.
        """
        scope = prim.GetParent()
        key = str(scope.GetPath())
        if key not in self._frames_by_scope:
            self._frames_by_scope[key] = None
            for c in scope.GetChildren():
                if c.GetTypeName() == _CONTOUR:
                    fit = _contour_fit(self, c)
                    if fit is not None and fit[1] <= 1e-3:
                        self._frames_by_scope[key] = (fit[0], str(c.GetPath()))
                        break
        return self._frames_by_scope[key]


def _contour_front_px(ctx, prim):
    """Front-view (N, 2) positions of a contour's pixels (pointsPx @ pixelToStage), or None."""
    px = ctx.get(prim, "charanim:pointsPx")
    m = ctx.get(prim, "charanim:pixelToStage")
    if px is None or m is None or len(px) == 0:
        return None
    px = np.asarray(px, dtype=np.float64).reshape(-1, 2)
    m = np.array(m, dtype=np.float64).reshape(3, 3)
    return np.c_[px, np.ones(len(px))] @ m[:, :2]


def _contour_fit(ctx, prim):
    """Map prim-space points to front (x, y) from a contour: ``(to_front, relative residual)``.

    The contour's points are projected orthogonally on their plane of best fit (the front plane;
    the viewer looks along its normal) and a least-squares 2D affine map takes those plane
    coordinates to ``pointsPx @ pixelToStage``. ``to_front(points (n, 3)) -> (n, 2)``.
    """
    front = _contour_front_px(ctx, prim)
    pts = ctx.points(prim)
    if front is None or len(pts) != len(front) or len(pts) < 3 or not np.isfinite(pts).all():
        return None
    c0, u, v, _, _ = _plane_basis(pts)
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


def _loop_prims(ctx) -> list:
    return ctx.of_type(_CONTOUR) + ctx.of_type(_SILHOUETTE)


# --------------------------------------------------------------------------------------------
# rules


@_rule("usd-validators")
def rule_usd_validators(ctx) -> list:
    """Every validator of pxr.UsdValidation's registry that applies, run on the stage.

    ``ValidationContext(validators).Validate(stage)`` runs each validator on the stage, layers and
    prims it applies to (by schema type); each ValidationError becomes a finding named after its
    validator, severity from its type (Error, Warn, Info), prim from its first site.
    """
    from pxr import UsdValidation

    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    ctx.validators_run = sorted(v.GetMetadata().name for v in validators)
    errors = UsdValidation.ValidationContext(validators).Validate(ctx.stage)
    severity = {
        UsdValidation.ValidationErrorType.Error: "error",
        UsdValidation.ValidationErrorType.Warn: "warning",
        UsdValidation.ValidationErrorType.Info: "info",
    }
    out = []
    for e in errors:
        if e.HasNoError():
            continue
        validator = e.GetValidator()
        name = validator.GetMetadata().name if validator else str(e.GetIdentifier()).split(".")[0]
        sites = []
        for s in e.GetSites():
            if s.IsProperty():
                sites.append(str(s.GetProperty().GetPath()))
            elif s.IsPrim():
                sites.append(str(s.GetPrim().GetPath()))
            elif s.GetLayer():
                sites.append(s.GetLayer().identifier)
        where = sites[0] if sites else "/"
        more = (
            f" (also at {', '.join(sites[1:4])}{'...' if len(sites) > 4 else ''})" if len(sites) > 1 else ""
        )
        out.append(
            Finding(
                name,
                severity.get(e.GetType(), "info"),
                where,
                f"[{e.GetName()}] {' '.join(e.GetMessage().split())}{more}",
            )
        )
    return out


@_rule("charanim-loops-closed")
def rule_loops_closed(ctx) -> list:
    """CharanimContour and CharanimSilhouette curves are closed loops.

    ``wrap`` = periodic (else usdview draws an open curve and the loop's last edge is lost),
    ``curveVertexCounts`` = [number of points] (one curve), at least 3 points; ``type`` = linear
    (warning otherwise: a cubic curve does not pass through the loop's points).
    """
    from pxr import UsdGeom

    out = []
    name = "charanim-loops-closed"
    for prim in _loop_prims(ctx):
        where = str(prim.GetPath())
        curves = UsdGeom.BasisCurves(prim)
        n = len(ctx.points(prim))
        if n < 3:
            out.append(Finding(name, "error", where, f"'points' has {n} point(s); a loop needs at least 3"))
        wrap = curves.GetWrapAttr().Get()
        if wrap != UsdGeom.Tokens.periodic:
            out.append(
                Finding(
                    name, "error", where, f"wrap is '{wrap}': the loop is open; author wrap = \"periodic\""
                )
            )
        counts = ctx.get(prim, "curveVertexCounts")
        counts = [] if counts is None else [int(c) for c in counts]
        if counts != [n]:
            out.append(
                Finding(
                    name,
                    "error",
                    where,
                    f"curveVertexCounts is {counts[:5]}{'...' if len(counts) > 5 else ''}, "
                    f"expected [{n}] (one curve through all {n} points)",
                )
            )
        ctype = curves.GetTypeAttr().Get()
        if ctype != UsdGeom.Tokens.linear:
            out.append(Finding(name, "warning", where, f"type is '{ctype}', expected 'linear'"))
    return out


def _front_positions(ctx, prim):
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
    c, u, v, _, _ = _plane_basis(world)
    facing = float(np.cross(u, v) @ viewer)
    if abs(facing) < 0.5:
        return None, f"its plane is seen edge-on from the stage's conventional viewer {viewer.tolist()}"
    if facing < 0:
        v = -v  # make u x v point to the viewer
    return np.c_[(world - c) @ u, (world - c) @ v], f"plane of best fit seen from {viewer.tolist()} (world)"


@_rule("charanim-loops-ccw")
def rule_loops_ccw(ctx) -> list:
    """Contour and silhouette loops are counter-clockwise seen from the front.

    The contour's ``charanim:pointsPx`` mapped by ``charanim:pixelToStage`` (front view, y up) must
    have a positive shoelace area, and every loop's points projected into its scope's front view
    (module doc) too.
    """
    out = []
    name = "charanim-loops-ccw"
    for prim in _loop_prims(ctx):
        where = str(prim.GetPath())
        if prim.GetTypeName() == _CONTOUR:
            front_px = _contour_front_px(ctx, prim)
            if front_px is not None and len(front_px) >= 3:
                area = loop_signed_area(front_px)
                if not area > 0:
                    out.append(
                        Finding(
                            name,
                            "error",
                            where,
                            f"charanim:pointsPx is clockwise seen from the front (signed area "
                            f"{area:.4g} after charanim:pixelToStage, y up; expected > 0)",
                        )
                    )
        got = _front_positions(ctx, prim)
        if got is None:
            continue
        pos, how = got
        if pos is None:
            out.append(Finding(name, "info", where, f"orientation not checked: {how}"))
            continue
        area = loop_signed_area(pos)
        if not area > 0:
            out.append(
                Finding(
                    name,
                    "error",
                    where,
                    f"'points' loop is clockwise seen from the front (signed area {area:.4g} in "
                    f"the {how}; expected > 0)",
                )
            )
    return out


@_rule("charanim-loops-simple")
def rule_loops_simple(ctx) -> list:
    """Contour and silhouette loops do not intersect themselves.

    Points are taken to the front view (module doc; their plane of best fit without a contour to
    define it); non-adjacent segments that cross properly
    are an error, segments that only touch (a repeated vertex, a vertex on another segment) a
    warning.
    """
    out = []
    name = "charanim-loops-simple"
    for prim in _loop_prims(ctx):
        pts = ctx.points(prim)
        if len(pts) < 4 or not np.isfinite(pts).all():
            continue
        got = _front_positions(ctx, prim)
        if got is not None and got[0] is not None and ctx.front_frame(prim) is not None:
            flat = got[0]
        else:
            c, u, v, _, _ = _plane_basis(pts)
            flat = np.c_[(pts - c) @ u, (pts - c) @ v]
        crossings, touchings = loop_self_intersections(flat)
        where = str(prim.GetPath())
        if crossings:
            pairs = ", ".join(f"{i}-{j}" for i, j in crossings[:5])
            out.append(
                Finding(
                    name,
                    "error",
                    where,
                    f"the loop crosses itself: segments {pairs}{' ...' if len(crossings) > 5 else ''} "
                    f"(segment i joins point i to i+1)",
                )
            )
        if touchings:
            pairs = ", ".join(f"{i}-{j}" for i, j in touchings[:5])
            out.append(
                Finding(
                    name,
                    "warning",
                    where,
                    f"the loop touches itself: segments {pairs}{' ...' if len(touchings) > 5 else ''}",
                )
            )
    return out


@_rule("charanim-contour-arrays")
def rule_contour_arrays(ctx) -> list:
    """CharanimContour arrays agree: one pixel position and one arc length per point.

    Arc lengths start at 0 and increase strictly within [0, 1); ``charanim:imageResolution`` is
    positive; ``charanim:pixelToStage`` is an invertible 2D map that takes ``pointsPx`` onto
    ``points`` (affine fit residual <= 1e-3 of the loop's size).
    """
    out = []
    name = "charanim-contour-arrays"
    for prim in ctx.of_type(_CONTOUR):
        where = str(prim.GetPath())
        n = len(ctx.points(prim))
        px = ctx.get(prim, "charanim:pointsPx")
        if px is None:
            out.append(
                Finding(
                    name,
                    "warning",
                    where,
                    "charanim:pointsPx is not authored (cannot check the fit against the image)",
                )
            )
        elif len(px) != n:
            out.append(
                Finding(name, "error", where, f"charanim:pointsPx has {len(px)} entries for {n} points")
            )
        u = ctx.get(prim, "charanim:arcLength")
        if u is not None:
            u = np.asarray(u, dtype=np.float64)
            if len(u) != n:
                out.append(
                    Finding(name, "error", where, f"charanim:arcLength has {len(u)} entries for {n} points")
                )
            elif n:
                if not np.isfinite(u).all() or u.min() < 0 or u.max() >= 1:
                    out.append(
                        Finding(
                            name, "error", where, "charanim:arcLength values must be finite and in [0, 1)"
                        )
                    )
                elif abs(u[0]) > 1e-6:
                    out.append(
                        Finding(
                            name,
                            "error",
                            where,
                            f"charanim:arcLength starts at {u[0]:.6g}, expected 0 (point 0)",
                        )
                    )
                if np.isfinite(u).all() and (np.diff(u) <= 0).any():
                    k = int(np.flatnonzero(np.diff(u) <= 0)[0])
                    out.append(
                        Finding(
                            name,
                            "error",
                            where,
                            f"charanim:arcLength does not increase at point {k + 1} ({u[k]:.6g} -> {u[k + 1]:.6g})",
                        )
                    )
        res = ctx.get(prim, "charanim:imageResolution")
        if res is not None and not (int(res[0]) > 0 and int(res[1]) > 0):
            out.append(
                Finding(name, "error", where, f"charanim:imageResolution is {tuple(res)}, expected positive")
            )
        m = ctx.get(prim, "charanim:pixelToStage")
        if m is not None:
            m = np.array(m, dtype=np.float64).reshape(3, 3)
            det = float(np.linalg.det(m[:2, :2]))
            if not np.isfinite(m).all() or abs(det) < 1e-300:
                out.append(Finding(name, "error", where, "charanim:pixelToStage is not invertible"))
            elif px is not None and len(px) == n:
                fit = _contour_fit(ctx, prim)
                if fit is not None and not fit[1] <= 1e-3:
                    out.append(
                        Finding(
                            name,
                            "error",
                            where,
                            f"'points' are not charanim:pointsPx mapped by charanim:pixelToStage "
                            f"(an affine fit misses by {fit[1]:.3g} of the loop's size; points "
                            "reordered or edited without the pixels?)",
                        )
                    )
    return out


def _mesh_targets(prim, rel_name):
    rel = prim.GetRelationship(rel_name)
    return list(rel.GetForwardedTargets()) if rel else []


@_rule("charanim-silhouette-indices")
def rule_silhouette_indices(ctx) -> list:
    """CharanimSilhouette indices are in range of the meshes they index.

    ``charanim:meshes`` targets Mesh prims; ``charanim:meshPointOffsets`` has one entry per target,
    the running count of their points (0, n0, n0+n1, ...); every ``charanim:vertexIndices`` value
    is in [0, total points); one index per loop point.
    """
    from pxr import UsdGeom

    out = []
    name = "charanim-silhouette-indices"
    for prim in ctx.of_type(_SILHOUETTE):
        where = str(prim.GetPath())
        targets = _mesh_targets(prim, "charanim:meshes")
        counts = []
        if not targets:
            out.append(Finding(name, "error", where, "charanim:meshes targets no mesh"))
        for t in targets:
            mesh = ctx.stage.GetPrimAtPath(t)
            if not mesh or not mesh.IsA(UsdGeom.Mesh):
                out.append(
                    Finding(
                        name,
                        "error",
                        where,
                        f"charanim:meshes target {t} is {'missing' if not mesh else 'a ' + mesh.GetTypeName()}, not a Mesh",
                    )
                )
                counts = None
                break
            counts.append(len(ctx.points(mesh)))
        idx = ctx.get(prim, "charanim:vertexIndices")
        if idx is None:
            out.append(Finding(name, "error", where, "charanim:vertexIndices is not authored"))
            continue
        idx = np.asarray(idx, dtype=np.int64)
        n = len(ctx.points(prim))
        if len(idx) != n:
            out.append(
                Finding(name, "error", where, f"charanim:vertexIndices has {len(idx)} entries for {n} points")
            )
        if not counts:
            continue
        expected = np.r_[0, np.cumsum(counts)[:-1]].astype(np.int64)
        offsets = ctx.get(prim, "charanim:meshPointOffsets")
        if offsets is None:
            if len(counts) > 1:
                out.append(
                    Finding(
                        name,
                        "error",
                        where,
                        f"charanim:meshPointOffsets is not authored for {len(counts)} meshes",
                    )
                )
        elif np.asarray(offsets, dtype=np.int64).tolist() != expected.tolist():
            out.append(
                Finding(
                    name,
                    "error",
                    where,
                    f"charanim:meshPointOffsets is {list(offsets)[:6]}, expected {expected.tolist()[:6]} "
                    "(running point counts of the charanim:meshes targets)",
                )
            )
        total = int(sum(counts))
        bad = np.flatnonzero((idx < 0) | (idx >= total))
        if len(bad):
            out.append(
                Finding(
                    name,
                    "error",
                    where,
                    f"{len(bad)} charanim:vertexIndices out of range [0, {total}): "
                    f"loop position {int(bad[0])} has {int(idx[bad[0]])}",
                )
            )
    return out


@_rule("charanim-correspondences")
def rule_correspondences(ctx) -> list:
    """CharanimCorrespondences are consistent and cyclically increasing on both loops.

    ``charanim:contour`` targets one CharanimContour, ``charanim:silhouette`` one
    CharanimSilhouette; ``charanim:contourParameters``, ``charanim:contourIndices``,
    ``charanim:sources`` and ``charanim:names`` (where authored) have one entry per silhouette
    position; contour indices are -1 or a contour point; the pairs pass
    ``Correspondences.validate`` (positions in range, parameters in [0, 1), cyclic on both loops).
    """
    from charanim_usd.fit.correspondence import Correspondences

    out = []
    name = "charanim-correspondences"
    for prim in ctx.of_type(_CORRESPONDENCES):
        where = str(prim.GetPath())
        loops = {}
        for rel_name, type_name in (("charanim:contour", _CONTOUR), ("charanim:silhouette", _SILHOUETTE)):
            targets = _mesh_targets(prim, rel_name)
            target = ctx.stage.GetPrimAtPath(targets[0]) if len(targets) == 1 else None
            if len(targets) != 1:
                out.append(
                    Finding(
                        name, "error", where, f"{rel_name} has {len(targets)} targets, expected 1 {type_name}"
                    )
                )
            elif not target or target.GetTypeName() != type_name:
                got = "a missing prim" if not target else f"a {target.GetTypeName() or 'typeless'} prim"
                out.append(
                    Finding(
                        name, "error", where, f"{rel_name} targets {targets[0]}, {got}, not a {type_name}"
                    )
                )
            else:
                loops[type_name] = target
        sil_pos = ctx.get(prim, "charanim:silhouettePositions")
        contour_u = ctx.get(prim, "charanim:contourParameters")
        if sil_pos is None or contour_u is None:
            out.append(
                Finding(
                    name,
                    "error",
                    where,
                    "charanim:silhouettePositions and charanim:contourParameters must both be authored",
                )
            )
            continue
        m = len(sil_pos)
        arrays = {"charanim:contourParameters": contour_u}
        for opt in ("charanim:contourIndices", "charanim:sources", "charanim:names"):
            value = ctx.get(prim, opt)
            if value is not None:
                arrays[opt] = value
        short = False
        for key, value in arrays.items():
            if len(value) != m:
                out.append(
                    Finding(
                        name, "error", where, f"{key} has {len(value)} entries for {m} silhouette positions"
                    )
                )
                short = True
        if short:
            continue
        if _CONTOUR in loops and "charanim:contourIndices" in arrays:
            ci = np.asarray(arrays["charanim:contourIndices"], dtype=np.int64)
            nc = len(ctx.points(loops[_CONTOUR]))
            bad = np.flatnonzero((ci < -1) | (ci >= nc))
            if len(bad):
                out.append(
                    Finding(
                        name,
                        "error",
                        where,
                        f"charanim:contourIndices: pair {int(bad[0])} has {int(ci[bad[0]])}, "
                        f"expected -1 or a contour point in [0, {nc})",
                    )
                )
        if _SILHOUETTE not in loops:
            continue
        sil_prim = loops[_SILHOUETTE]
        idx = ctx.get(sil_prim, "charanim:vertexIndices")
        n_sil = len(idx) if idx is not None else len(ctx.points(sil_prim))
        corr = Correspondences(
            sil_pos=np.asarray(sil_pos, dtype=np.int64),
            contour_u=np.asarray(contour_u, dtype=np.float64),
            source=[str(s) for s in arrays.get("charanim:sources", ["user"] * m)],
            names=[str(s) for s in arrays.get("charanim:names", [""] * m)],
        )
        try:
            corr.validate(n_sil)
        except CharanimError as exc:
            out.append(
                Finding(
                    name, "error", where, f"{exc} (silhouette loop {sil_prim.GetPath()} of {n_sil} vertices)"
                )
            )
    return out


def _bound_skeleton_joints(ctx, skel_root_prim):
    """Joint paths of the skeletons bound under a SkelRoot (list of lists)."""
    from pxr import Usd, UsdSkel

    cache = UsdSkel.Cache()
    root = UsdSkel.Root(skel_root_prim)
    predicate = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
    if not cache.Populate(root, predicate):
        return []
    out = []
    for b in cache.ComputeSkelBindings(root, predicate):
        joints = b.GetSkeleton().GetJointsAttr().Get()
        out.append([str(j) for j in (joints or [])])
    if not out:  # skeletons present but nothing bound
        for p in Usd.PrimRange(skel_root_prim):
            if p.IsA(UsdSkel.Skeleton):
                out.append([str(j) for j in (UsdSkel.Skeleton(p).GetJointsAttr().Get() or [])])
    return out


@_rule("charanim-fit-api")
def rule_fit_api(ctx) -> list:
    """CharanimFitAPI attributes are present and sane.

    Applied to a SkelRoot; template, image, parameters (a JSON object), version, silhouetteIoU
    (finite, in [0, 1]), joints and thicknessRatios (one finite positive ratio per joint) authored;
    ``charanim:fit:joints`` are the joints of the SkelRoot's skeleton, in its order.
    """
    from pxr import UsdSkel

    out = []
    name = "charanim-fit-api"
    for prim in ctx.prims:
        if _FIT_API not in prim.GetAppliedSchemas():
            continue
        where = str(prim.GetPath())
        if not prim.IsA(UsdSkel.Root):
            out.append(
                Finding(
                    name,
                    "warning",
                    where,
                    f"CharanimFitAPI is applied to a {prim.GetTypeName() or 'typeless'} prim, expected a SkelRoot",
                )
            )
        values = {}
        for attr in (
            "template",
            "image",
            "parameters",
            "version",
            "silhouetteIoU",
            "joints",
            "thicknessRatios",
        ):
            value = ctx.get(prim, f"charanim:fit:{attr}")
            if value is None:
                out.append(Finding(name, "error", where, f"charanim:fit:{attr} is not authored"))
            values[attr] = value
        if values["parameters"] is not None:
            try:
                params = json.loads(values["parameters"])
                if not isinstance(params, dict):
                    raise ValueError("not an object")
            except ValueError as exc:
                out.append(
                    Finding(name, "error", where, f"charanim:fit:parameters is not a JSON object ({exc})")
                )
        iou = values["silhouetteIoU"]
        if iou is not None and not (math.isfinite(iou) and 0.0 <= iou <= 1.0):
            out.append(
                Finding(name, "error", where, f"charanim:fit:silhouetteIoU is {iou!r}, expected in [0, 1]")
            )
        joints = [str(j) for j in values["joints"]] if values["joints"] is not None else None
        ratios = values["thicknessRatios"]
        if ratios is not None:
            r = np.asarray(ratios, dtype=np.float64)
            bad = np.flatnonzero(~(np.isfinite(r) & (r > 0)))
            if len(bad):
                out.append(
                    Finding(
                        name,
                        "error",
                        where,
                        f"charanim:fit:thicknessRatios: {len(bad)} value(s) not finite and positive "
                        f"(joint {int(bad[0])}: {r[bad[0]]!r})",
                    )
                )
            if joints is not None and len(r) != len(joints):
                out.append(
                    Finding(
                        name,
                        "error",
                        where,
                        f"charanim:fit:thicknessRatios has {len(r)} values for {len(joints)} charanim:fit:joints",
                    )
                )
        if joints is not None and prim.IsA(UsdSkel.Root):
            skeletons = _bound_skeleton_joints(ctx, prim)
            if skeletons and not any(len(s) == len(joints) for s in skeletons):
                out.append(
                    Finding(
                        name,
                        "error",
                        where,
                        f"charanim:fit:joints has {len(joints)} joints, the skeleton has "
                        f"{' / '.join(str(len(s)) for s in skeletons)}",
                    )
                )
            elif skeletons and joints not in skeletons:
                out.append(
                    Finding(
                        name,
                        "warning",
                        where,
                        "charanim:fit:joints are not the skeleton's joints in skeleton order",
                    )
                )
    return out


def _skinned_prims(ctx) -> list:
    """Prims authoring skinning influences (jointIndices or jointWeights primvars)."""
    out = []
    for p in ctx.prims:
        if p.HasAttribute("primvars:skel:jointIndices") or p.HasAttribute("primvars:skel:jointWeights"):
            ji = p.GetAttribute("primvars:skel:jointIndices")
            jw = p.GetAttribute("primvars:skel:jointWeights")
            if (ji and ji.HasAuthoredValue()) or (jw and jw.HasAuthoredValue()):
                out.append(p)
    return out


def _influences(ctx, prim):
    """(indices, weights, element size, interpolation, problems) of a prim's skinning primvars."""
    from pxr import UsdGeom, UsdSkel

    api = UsdSkel.BindingAPI(prim)
    ji_pv, jw_pv = api.GetJointIndicesPrimvar(), api.GetJointWeightsPrimvar()
    problems = []
    ji = jw = None
    if ji_pv and ji_pv.HasAuthoredValue():
        ji = np.asarray(ji_pv.Get(ctx.earliest), dtype=np.int64)
    if jw_pv and jw_pv.HasAuthoredValue():
        jw = np.asarray(jw_pv.Get(ctx.earliest), dtype=np.float64)
    if ji is None or jw is None:
        problems.append(
            f"{'jointWeights' if ji is not None else 'jointIndices'} is not authored "
            f"(primvars:skel:jointIndices and primvars:skel:jointWeights go together)"
        )
        return ji, jw, None, None, problems
    es_i, es_w = ji_pv.GetElementSize(), jw_pv.GetElementSize()
    in_i, in_w = ji_pv.GetInterpolation(), jw_pv.GetInterpolation()
    if es_i != es_w:
        problems.append(f"elementSize of jointIndices ({es_i}) and jointWeights ({es_w}) differ")
    if in_i != in_w:
        problems.append(f"interpolation of jointIndices ({in_i}) and jointWeights ({in_w}) differ")
    if in_i not in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.constant):
        problems.append(f"interpolation is '{in_i}', UsdSkel supports 'vertex' or 'constant'")
    if len(ji) != len(jw):
        problems.append(f"{len(ji)} jointIndices but {len(jw)} jointWeights")
    if es_i < 1:
        problems.append(f"elementSize is {es_i}")
    if problems:
        return ji, jw, None, in_i, problems
    n = len(ctx.points(prim)) if prim.IsA(UsdGeom.PointBased) else None
    expected = es_i if in_i == UsdGeom.Tokens.constant else (None if n is None else n * es_i)
    if expected is not None and len(ji) != expected:
        what = "elementSize" if in_i == UsdGeom.Tokens.constant else f"{n} points x elementSize {es_i}"
        problems.append(f"{len(ji)} joint influences, expected {expected} ({what}, {in_i} interpolation)")
    if len(ji) % es_i:
        problems.append(f"{len(ji)} joint influences is not a multiple of elementSize {es_i}")
        return ji, jw, None, in_i, problems
    return ji, jw, es_i, in_i, problems


@_rule("skin-influences")
def rule_skin_influences(ctx) -> list:
    """Skinning primvars have consistent sizes and the mesh is bound.

    jointIndices and jointWeights authored together, with the same interpolation (vertex or
    constant) and elementSize; lengths = points x elementSize (vertex) or elementSize (constant);
    geomBindTransform finite and invertible; a skeleton bound (``skel:skeleton`` on the prim or an
    ancestor: warning otherwise, UsdSkel does not deform it).
    """
    from pxr import UsdSkel

    out = []
    name = "skin-influences"
    for prim in _skinned_prims(ctx):
        where = str(prim.GetPath())
        _, _, _, _, problems = _influences(ctx, prim)
        out.extend(Finding(name, "error", where, p) for p in problems)
        api = UsdSkel.BindingAPI(prim)
        gb = api.GetGeomBindTransformAttr()
        if gb and gb.HasAuthoredValue():
            m = np.array(gb.Get(ctx.earliest), dtype=np.float64)
            if not np.isfinite(m).all() or abs(np.linalg.det(m)) < 1e-12 * max(
                1.0, np.abs(m[:3, :3]).max() ** 3
            ):
                out.append(Finding(name, "error", where, "primvars:skel:geomBindTransform is not invertible"))
        if not api.GetInheritedSkeleton():
            out.append(
                Finding(
                    name,
                    "warning",
                    where,
                    "joint influences are authored but no skeleton is bound (skel:skeleton on the "
                    "prim or an ancestor): UsdSkel will not deform it",
                )
            )
    return out


@_rule("skin-weights")
def rule_skin_weights(ctx) -> list:
    """Joint weights are finite, non-negative and each point's weights sum to 1 (within 1e-4).

    UsdSkel does not renormalize weights: a point whose weights sum to s is scaled by s about the
    origin of skeleton space.
    """
    out = []
    name = "skin-weights"
    for prim in _skinned_prims(ctx):
        _, jw, es, _, _ = _influences(ctx, prim)
        if jw is None:
            continue
        where = str(prim.GetPath())
        finite = np.isfinite(jw)
        if not finite.all():
            k = int(np.flatnonzero(~finite)[0])
            out.append(
                Finding(
                    name,
                    "error",
                    where,
                    f"{int((~finite).sum())} jointWeights are not finite (index {k}: {jw[k]!r})",
                )
            )
        neg = finite & (jw < 0)
        if neg.any():
            k = int(np.flatnonzero(neg)[0])
            out.append(
                Finding(
                    name,
                    "error",
                    where,
                    f"{int(neg.sum())} jointWeights are negative (index {k}: {jw[k]:.6g})",
                )
            )
        if es is None:
            continue
        sums = jw.reshape(-1, es).sum(axis=1)
        off = ~(np.abs(sums - 1.0) <= WEIGHT_SUM_TOLERANCE)
        if off.any():
            worst = int(np.nanargmax(np.where(np.isfinite(sums), np.abs(sums - 1.0), np.inf)))
            out.append(
                Finding(
                    name,
                    "error",
                    where,
                    f"{int(off.sum())} of {len(sums)} point(s) have weights not summing to 1 "
                    f"(point {worst}: sum {sums[worst]:.6g}; tolerance {WEIGHT_SUM_TOLERANCE:g})",
                )
            )
    return out


@_rule("skin-joint-indices")
def rule_skin_joint_indices(ctx) -> list:
    """Joint indices are in range and the mesh's skel:joints exist in the skeleton.

    Indices refer to the mesh's own ``skel:joints`` when authored, else to the bound skeleton's
    joints; every ``skel:joints`` name must be a joint of the bound skeleton.
    """
    from pxr import UsdSkel

    out = []
    name = "skin-joint-indices"
    for prim in _skinned_prims(ctx):
        ji, _, _, _, _ = _influences(ctx, prim)
        if ji is None:
            continue
        where = str(prim.GetPath())
        api = UsdSkel.BindingAPI(prim)
        skel = api.GetInheritedSkeleton()
        skel_joints = [str(j) for j in (skel.GetJointsAttr().Get() or [])] if skel else None
        mesh_joints = api.GetJointsAttr().Get() if api.GetJointsAttr().HasAuthoredValue() else None
        if mesh_joints is not None:
            mesh_joints = [str(j) for j in mesh_joints]
            if skel_joints is not None:
                known = set(skel_joints)
                missing = [j for j in mesh_joints if j not in known]
                if missing:
                    out.append(
                        Finding(
                            name,
                            "error",
                            where,
                            f"skel:joints names {len(missing)} joint(s) the skeleton {skel.GetPath()} "
                            f"does not have: {', '.join(missing[:3])}",
                        )
                    )
        order = mesh_joints if mesh_joints is not None else skel_joints
        if order is None:
            continue
        what = "skel:joints" if mesh_joints is not None else f"joints of {skel.GetPath()}"
        bad = np.flatnonzero((ji < 0) | (ji >= len(order)))
        if len(bad):
            out.append(
                Finding(
                    name,
                    "error",
                    where,
                    f"{len(bad)} jointIndices out of range [0, {len(order)}) of the {what} "
                    f"(index {int(bad[0])}: {int(ji[bad[0]])})",
                )
            )
    return out


@_rule("skel-joints")
def rule_skel_joints(ctx) -> list:
    """Skeletons and animations are consistent.

    Skeleton: joints authored, unique, a valid topology (parents before children); one
    bindTransform (and restTransform where authored) per joint; bind transforms finite and
    invertible. SkelAnimation: translations, rotations and scales have one value per animation
    joint at every sample; the joints of an animation exist in each skeleton that uses it (none:
    error; some missing: warning, UsdSkel ignores them).
    """
    from pxr import UsdSkel

    out = []
    name = "skel-joints"
    skeleton_joints = {}
    for prim in ctx.prims:
        if not prim.IsA(UsdSkel.Skeleton):
            continue
        where = str(prim.GetPath())
        skel = UsdSkel.Skeleton(prim)
        joints = [str(j) for j in (skel.GetJointsAttr().Get() or [])]
        skeleton_joints[where] = joints
        if not joints:
            out.append(Finding(name, "error", where, "the Skeleton has no joints"))
            continue
        if len(set(joints)) != len(joints):
            dup = next(j for j in joints if joints.count(j) > 1)
            out.append(Finding(name, "error", where, f"joint '{dup}' is listed more than once"))
        else:
            valid, reason = UsdSkel.Topology(joints).Validate()
            if not valid:
                out.append(Finding(name, "error", where, f"invalid joint topology: {reason}"))
        for attr_name, required in (("bindTransforms", True), ("restTransforms", False)):
            attr = prim.GetAttribute(attr_name)
            value = attr.Get(ctx.earliest) if attr and attr.HasAuthoredValue() else None
            if value is None or len(value) == 0:
                if required:
                    out.append(Finding(name, "error", where, f"{attr_name} is not authored"))
                continue
            m = np.asarray(value, dtype=np.float64).reshape(-1, 4, 4)
            if len(m) != len(joints):
                out.append(
                    Finding(
                        name, "error", where, f"{attr_name} has {len(m)} matrices for {len(joints)} joints"
                    )
                )
                continue
            if attr_name == "bindTransforms":
                finite = np.isfinite(m).all(axis=(1, 2))
                det = np.where(finite, np.linalg.det(np.where(finite[:, None, None], m, 0.0)[:, :3, :3]), 0.0)
                scale = np.maximum(np.abs(m[:, :3, :3]).max(axis=(1, 2)), 1e-300) ** 3
                bad = np.flatnonzero(~finite | (np.abs(det) <= 1e-12 * scale))
                if len(bad):
                    out.append(
                        Finding(
                            name,
                            "error",
                            where,
                            f"{len(bad)} bindTransforms are not invertible (joint '{joints[bad[0]]}')",
                        )
                    )
    for prim in ctx.prims:
        if not prim.IsA(UsdSkel.Animation):
            continue
        where = str(prim.GetPath())
        anim = UsdSkel.Animation(prim)
        joints = [str(j) for j in (anim.GetJointsAttr().Get() or [])]
        for attr in (anim.GetTranslationsAttr(), anim.GetRotationsAttr(), anim.GetScalesAttr()):
            if not attr.HasAuthoredValue():
                continue
            times = attr.GetTimeSamples() or [None]
            for t in times:
                value = attr.Get() if t is None else attr.Get(t)
                if value is not None and len(value) != len(joints):
                    when = "default" if t is None else f"time {t:g}"
                    out.append(
                        Finding(
                            name,
                            "error",
                            where,
                            f"{attr.GetName()} at {when} has {len(value)} values for {len(joints)} joints",
                        )
                    )
                    break
        for skel_path, skel_joints in skeleton_joints.items():
            skel_prim = ctx.stage.GetPrimAtPath(skel_path)
            rel = UsdSkel.BindingAPI(skel_prim).GetAnimationSourceRel()
            targets = rel.GetForwardedTargets() if rel else []
            if prim.GetPath() not in targets:
                continue
            known = set(skel_joints)
            missing = [j for j in joints if j not in known]
            if missing and len(missing) == len(joints):
                out.append(
                    Finding(
                        name,
                        "error",
                        where,
                        f"none of the animation's {len(joints)} joints is a joint of {skel_path}",
                    )
                )
            elif missing:
                out.append(
                    Finding(
                        name,
                        "warning",
                        where,
                        f"{len(missing)} animation joint(s) are not joints of {skel_path} and are "
                        f"ignored: {', '.join(missing[:3])}",
                    )
                )
    return out


def _has_skinned_mesh(ctx) -> bool:
    from pxr import Usd, UsdSkel

    predicate = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
    cache = UsdSkel.Cache()
    for prim in ctx.prims:
        if prim.IsA(UsdSkel.Root):
            root = UsdSkel.Root(prim)
            if cache.Populate(root, predicate) and any(
                b.GetSkinningTargets() for b in cache.ComputeSkelBindings(root, predicate)
            ):
                return True
    return False


@_rule("lbs-vs-usdskel")
def rule_lbs_vs_usdskel(ctx) -> list:
    """charanim's reference linear blend skinning agrees with UsdSkel on sampled frames.

    ``verify_stage(stage, frames=N)`` skins every skinned mesh both ways at N frames spread over the
    time range; a largest deviation above the tolerance (1e-5 of the character's height) is an
    error, so is a mesh UsdSkel cannot skin or data the reference cannot read.
    """
    from charanim_usd.checks.verify import verify_stage

    name = "lbs-vs-usdskel"
    if not _has_skinned_mesh(ctx):
        return []
    try:
        report = verify_stage(ctx.stage, frames=ctx.frames, tolerance=ctx.tolerance)
    except CharanimError as exc:
        return [Finding(name, "error", "/", f"skinning cannot be evaluated: {exc}")]
    out = []
    for m in report.meshes:
        if not m.max_relative <= ctx.tolerance:
            out.append(
                Finding(
                    name,
                    "error",
                    m.mesh,
                    f"our LBS and UsdSkel differ by {m.max_relative:.3g} of the height at time "
                    f"{m.worst_time} (point {m.worst_point}); tolerance {ctx.tolerance:g}",
                )
            )
    for f in report.failures:
        out.append(Finding(name, "error", f["path"], f"at time {f['time']}: {f['reason']}"))
    for s in report.skipped:
        out.append(Finding(name, "info", s["path"], f"not compared: {s['reason']}"))
    return out


def _resolves(layer, asset_path: str) -> bool:
    from pxr import Ar, Sdf

    if not asset_path:
        return True
    anchored = Sdf.ComputeAssetPathRelativeToLayer(layer, asset_path) if layer is not None else asset_path
    return bool(str(Ar.GetResolver().Resolve(anchored)))


def _authoring_layer(attr, time=None):
    for spec in attr.GetPropertyStack(_time_code(time)):
        if spec.HasDefaultValue() or spec.layer.GetNumTimeSamplesForPath(spec.path):
            return spec.layer
    return None


def _time_code(time):
    from pxr import Usd

    return Usd.TimeCode.Default() if time is None else Usd.TimeCode(time)


@_rule("asset-paths")
def rule_asset_paths(ctx) -> list:
    """Every asset path resolves: asset attributes, sublayers, references and payloads.

    Asset / asset[] attribute values (default and every time sample) are resolved as USD does,
    anchored to the layer that authors them; a value USD leaves unresolved is tried again with
    ``Sdf.ComputeAssetPathRelativeToLayer`` + ``Ar.GetResolver().Resolve``. Sublayers, references
    and payloads of every layer the stage uses resolve relative to that layer. UDIM paths
    (``<UDIM>``) are not checked (info).
    """
    from pxr import Ar, Sdf

    out = []
    name = "asset-paths"
    binder = Ar.ResolverContextBinder(ctx.stage.GetPathResolverContext())
    try:
        asset_types = (Sdf.ValueTypeNames.Asset, Sdf.ValueTypeNames.AssetArray)
        for prim in ctx.prims:
            for attr in prim.GetAttributes():
                if attr.GetTypeName() not in asset_types or not attr.HasAuthoredValue():
                    continue
                times = [None] + list(attr.GetTimeSamples())
                seen = set()
                for t in times:
                    value = attr.Get() if t is None else attr.Get(t)
                    if value is None:
                        continue
                    values = [value] if isinstance(value, Sdf.AssetPath) else list(value)
                    for v in values:
                        raw = v.path
                        if not raw or raw in seen or v.resolvedPath:
                            continue
                        seen.add(raw)
                        if "<UDIM>" in raw:
                            out.append(
                                Finding(name, "info", str(attr.GetPath()), f"UDIM path @{raw}@ not checked")
                            )
                            continue
                        if _resolves(_authoring_layer(attr, t), raw):
                            continue
                        when = "" if t is None else f" at time {t:g}"
                        out.append(
                            Finding(
                                name,
                                "error",
                                str(attr.GetPath()),
                                f"asset path @{raw}@{when} does not resolve",
                            )
                        )
        for layer in ctx.stage.GetUsedLayers():
            if layer.anonymous and not layer.subLayerPaths and not layer.rootPrims:
                continue
            for sub in layer.subLayerPaths:
                if not _resolves(layer, sub):
                    out.append(
                        Finding(
                            name,
                            "error",
                            layer.identifier,
                            f"sublayer @{sub}@ does not resolve (relative to {layer.identifier})",
                        )
                    )
            specs = []
            layer.Traverse(Sdf.Path.absoluteRootPath, lambda p: specs.append(p) if p.IsPrimPath() else None)
            for path in specs:
                spec = layer.GetPrimAtPath(path)
                if spec is None:
                    continue
                for kind, listop in (("reference", spec.referenceList), ("payload", spec.payloadList)):
                    items = set()
                    for attr in ("explicitItems", "prependedItems", "appendedItems", "addedItems"):
                        items.update(getattr(listop, attr))
                    for item in items:
                        if item.assetPath and not _resolves(layer, item.assetPath):
                            out.append(
                                Finding(
                                    name,
                                    "error",
                                    str(path),
                                    f"{kind} @{item.assetPath}@ does not resolve (in {layer.identifier})",
                                )
                            )
    finally:
        del binder
    return out


@_rule("extents")
def rule_extents(ctx) -> list:
    """Gprims and PointInstancers author a well-formed extent that bounds them.

    usdview and renderers frame and cull with ``extent``: every Gprim (Mesh, BasisCurves, Points,
    Nurbs..., implicit shapes) and PointInstancer must author one (error; a warning for a skinned
    mesh bound to a skeleton, whose bounds UsdSkel derives from the SkelRoot), with min <= max, finite,
    containing ``UsdGeom.Boundable.ComputeExtentFromPlugins`` at the earliest time (1e-4 of its size).
    A SkelRoot with skinned meshes and no ``extentsHint`` is reported as info (UsdSkel then computes
    the animated bounds itself, more slowly).
    """
    from pxr import UsdGeom, UsdSkel

    out = []
    name = "extents"
    for prim in ctx.prims:
        if prim.IsA(UsdSkel.Root):
            if not UsdGeom.ModelAPI(prim).GetExtentsHintAttr().HasAuthoredValue() and _root_has_skinned(prim):
                out.append(
                    Finding(
                        name,
                        "info",
                        str(prim.GetPath()),
                        "no extentsHint on this SkelRoot (UsdGeom.BBoxCache computes the skinned bounds)",
                    )
                )
            continue
        if not (prim.IsA(UsdGeom.Gprim) or prim.IsA(UsdGeom.PointInstancer)):
            continue
        where = str(prim.GetPath())
        boundable = UsdGeom.Boundable(prim)
        attr = boundable.GetExtentAttr()
        if not attr.HasAuthoredValue():
            if (
                prim.HasAttribute("primvars:skel:jointIndices")
                and UsdSkel.BindingAPI(prim).GetInheritedSkeleton()
            ):
                out.append(
                    Finding(
                        name,
                        "warning",
                        where,
                        f"skinned {prim.GetTypeName()} has no authored extent (UsdSkel bounds the "
                        "SkelRoot from the skeleton padded by the rest extents; author it with "
                        "UsdGeom.Boundable.ComputeExtentFromPlugins)",
                    )
                )
            else:
                out.append(
                    Finding(
                        name,
                        "error",
                        where,
                        f"{prim.GetTypeName()} has no authored extent (usdview and renderers need it to "
                        "frame and cull; compute it with UsdGeom.Boundable.ComputeExtentFromPlugins)",
                    )
                )
            continue
        ext = attr.Get(ctx.earliest)
        ext = np.asarray(ext if ext is not None else [], dtype=np.float64).reshape(-1, 3)
        if ext.shape != (2, 3) or not np.isfinite(ext).all() or (ext[0] > ext[1]).any():
            out.append(
                Finding(name, "error", where, f"extent is malformed: {ext.tolist()} (expected [min, max])")
            )
            continue
        computed = UsdGeom.Boundable.ComputeExtentFromPlugins(boundable, ctx.earliest)
        if computed is None or len(computed) != 2:
            continue
        comp = np.asarray(computed, dtype=np.float64).reshape(2, 3)
        if not np.isfinite(comp).all():
            continue
        tol = 1e-4 * max(float(np.ptp(comp, axis=0).max()), 1e-9)
        if (comp[0] < ext[0] - tol).any() or (comp[1] > ext[1] + tol).any():
            out.append(
                Finding(
                    name,
                    "error",
                    where,
                    f"authored extent {np.round(ext, 6).tolist()} does not contain the prim's computed "
                    f"extent {np.round(comp, 6).tolist()} (stale extent?)",
                )
            )
    return out


def _root_has_skinned(root_prim) -> bool:
    from pxr import Usd

    for p in Usd.PrimRange(root_prim):
        if p.HasAttribute("primvars:skel:jointIndices"):
            return True
    return False


@_rule("time-range")
def rule_time_range(ctx) -> list:
    """The stage's time metadata covers the SkelAnimation samples.

    With time samples on any SkelAnimation (translations, rotations, scales, blendShapeWeights):
    startTimeCode/endTimeCode authored and covering the samples (error; usdview plays only that
    range), timeCodesPerSecond authored (warning; it defaults to 24), framesPerSecond, where
    authored, equal to timeCodesPerSecond (warning: playback would skip or repeat samples).
    """
    from pxr import UsdSkel

    out = []
    name = "time-range"
    lo, hi, where = math.inf, -math.inf, None
    for prim in ctx.prims:
        if not prim.IsA(UsdSkel.Animation):
            continue
        anim = UsdSkel.Animation(prim)
        for attr in (
            anim.GetTranslationsAttr(),
            anim.GetRotationsAttr(),
            anim.GetScalesAttr(),
            anim.GetBlendShapeWeightsAttr(),
        ):
            times = attr.GetTimeSamples() if attr else []
            if times:
                if times[0] < lo:
                    lo = times[0]
                    where = where or str(prim.GetPath())
                hi = max(hi, times[-1])
                where = where or str(prim.GetPath())
    if where is None:
        return out
    stage, layer = ctx.stage, ctx.stage.GetRootLayer()
    if not stage.HasAuthoredTimeCodeRange():
        out.append(
            Finding(
                name,
                "error",
                "/",
                f"SkelAnimation samples span {lo:g}..{hi:g} (e.g. {where}) but the stage authors no "
                "startTimeCode/endTimeCode",
            )
        )
    else:
        start, end = stage.GetStartTimeCode(), stage.GetEndTimeCode()
        if start > end:
            out.append(Finding(name, "error", "/", f"startTimeCode {start:g} is after endTimeCode {end:g}"))
        elif lo < start or hi > end:
            out.append(
                Finding(
                    name,
                    "error",
                    "/",
                    f"SkelAnimation samples span {lo:g}..{hi:g} (e.g. {where}), outside the stage's "
                    f"time range {start:g}..{end:g}",
                )
            )
    if not layer.HasTimeCodesPerSecond():
        out.append(
            Finding(
                name,
                "warning",
                "/",
                "timeCodesPerSecond is not authored on the root layer (it defaults to 24)",
            )
        )
    if layer.HasFramesPerSecond() and layer.framesPerSecond != stage.GetTimeCodesPerSecond():
        out.append(
            Finding(
                name,
                "warning",
                "/",
                f"framesPerSecond {layer.framesPerSecond:g} differs from timeCodesPerSecond "
                f"{stage.GetTimeCodesPerSecond():g}",
            )
        )
    return out


# --------------------------------------------------------------------------------------------


def _select_rules(rules) -> list:
    if rules is None:
        return list(RULES)
    names = [r.strip() for r in (rules.split(",") if isinstance(rules, str) else rules) if r.strip()]
    by_name = {r.name: r for r in RULES}
    unknown = [n for n in names if n not in by_name]
    if unknown:
        raise ValidationError(f"unknown rule(s) {', '.join(unknown)}; rules are: {', '.join(by_name)}")
    if not names:
        raise ValidationError("no rule selected")
    return [by_name[n] for n in names]


def validate_stage(
    path_or_stage, rules=None, frames=DEFAULT_FRAMES, tolerance: float = LBS_TOLERANCE
) -> ValidationReport:
    """Run validation rules on a stage and collect their findings.

    Parameters
    ----------
    path_or_stage : str, os.PathLike or pxr.Usd.Stage
    rules : sequence of str or str, optional
        Names of the rules to run (a comma-separated string is accepted); all of :data:`RULES` when
        None.
    frames : int, str or sequence of float
        Frames for ``lbs-vs-usdskel`` (see :func:`charanim_usd.checks.verify.select_frames`):
        N evenly spaced frames by default (5).
    tolerance : float
        Largest deviation of our LBS from UsdSkel's, relative to the character's height.

    Returns
    -------
    ValidationReport

    Raises
    ------
    StageReadError
        The file cannot be opened as a stage.
    ValidationError
        An unknown rule name.

    Notes
    -----
    A rule that fails unexpectedly (an exception from pxr on odd data) yields one error finding
    naming the exception instead of stopping the other rules.
    """
    from pxr import Tf, Usd

    from charanim_usd.usd.stage import open_stage

    selected = _select_rules(rules)
    if isinstance(path_or_stage, Usd.Stage):
        stage = path_or_stage
        layer = stage.GetRootLayer()
        path = layer.realPath or layer.identifier
    else:
        path = str(path_or_stage)
        stage = open_stage(path, "stage")
    ctx = _Context(stage, path, frames, float(tolerance))
    report = ValidationReport(path=path)
    for rule in selected:
        try:
            found = list(rule.func(ctx))
        except (
            CharanimError,
            Tf.ErrorException,
            ValueError,
            TypeError,
            IndexError,
            np.linalg.LinAlgError,
        ) as exc:
            found = [
                Finding(
                    rule.name,
                    "error",
                    "/",
                    f"the rule could not run: {type(exc).__name__}: {' '.join(str(exc).split())[:300]}",
                )
            ]
        report.findings.extend(found)
        report.rules_run.append(rule.name)
    report.validators_run = list(ctx.validators_run)
    return report
