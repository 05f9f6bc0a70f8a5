"""Our reference linear blend skinning against UsdSkel's own, frame by frame.

For every skinned mesh of every SkelRoot and each selected frame (and, for a SkelRoot with a
``motion`` variant set, with each of its variants selected), the points are skinned twice:

- by us: the animation's raw joint components (mapped to the skeleton's joint order,
  :mod:`charanim_usd.usd.skinning`) -> ``lbs.make_transforms`` -> ``lbs.local_to_skel`` ->
  ``lbs.LinearBlendSkinner`` (the formula of ``UsdSkelSkinPointsLBS``, in float64);
- by UsdSkel: ``SkeletonQuery.ComputeSkinningTransforms(time)`` then
  ``SkinningQuery.ComputeSkinnedPoints(xforms, points, time)`` (float32 points).

Both results (skeleton space) are taken to world space by the skeleton's local-to-world transform
at that time, and the distance between them is measured per point. Deviations are reported relative
to the character's height: the extent of the rest points (``points @ geomBindTransform``, in world
space) along the stage's up axis (the largest extent when that one is zero, e.g. a flat grid).
The stage fails when the largest relative deviation exceeds the tolerance.

Animated skeletons also get the stance-foot sliding figure (:mod:`charanim_usd.checks.feet`),
reported per foot, never failing the stage.

Meshes skinned with ``dualQuaternion`` are listed as skipped; meshes UsdSkel does not skin
(no binding) are listed as unbound and compared to nothing.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass, field

import numpy as np

from charanim_usd.usd.variants import VARIANT_SET
from charanim_usd.errors import TemplateError, ValidationError

log = logging.getLogger(__name__)

__all__ = [
    "verify_stage",
    "select_frames",
    "check_frames_spec",
    "VerifyReport",
    "MeshDeviation",
    "DEFAULT_TOLERANCE",
]

DEFAULT_TOLERANCE = 1e-5


@dataclass
class MeshDeviation:
    """Our skinning against UsdSkel's for one mesh over the selected frames.

    Deviations are world-space distances in stage units; ``*_relative`` are divided by ``height``.
    ``worst_time`` is None for the default time code.
    """

    skel_root: str
    skeleton: str
    mesh: str
    points: int
    frames: int
    rigid: bool
    height: float
    max_deviation: float
    rms_deviation: float
    max_relative: float
    rms_relative: float
    worst_time: float | None
    worst_point: int
    weight_sum_error: float
    variant: str | None = None


@dataclass
class VerifyReport:
    """Result of :func:`verify_stage`.

    Attributes
    ----------
    path : str
    tolerance : float
        Largest allowed deviation relative to the character's height.
    frames : list of (float or None)
        Time codes evaluated (None: the default time code).
    up_axis : str
    meshes : list of MeshDeviation
        One per mesh, and per ``motion`` variant of its SkelRoot when it has that variant set
        (``MeshDeviation.variant``: the variant's name).
    skipped : list of dict
        ``{"path", "reason"}`` for skinned meshes not compared (e.g. dual-quaternion skinning).
    unbound : list of dict
        ``{"path", "reason"}`` for meshes under a SkelRoot that UsdSkel does not skin.
    failures : list of dict
        ``{"path", "time", "reason"}`` where UsdSkel could not skin a mesh; any failure fails the stage.
    feet : list of dict
        Stance-foot sliding per foot of each animated skeleton (and ``variant``), in heights per
        second (:func:`charanim_usd.checks.feet.foot_sliding`); reported, never failing the stage.
    """

    path: str
    tolerance: float
    frames: list
    up_axis: str
    meshes: list = field(default_factory=list)
    skipped: list = field(default_factory=list)
    unbound: list = field(default_factory=list)
    failures: list = field(default_factory=list)
    feet: list = field(default_factory=list)

    @property
    def max_relative(self) -> float:
        """Largest deviation relative to height over all meshes and frames (0 without meshes)."""
        return max((m.max_relative for m in self.meshes), default=0.0)

    @property
    def ok(self) -> bool:
        """True when every compared mesh is within tolerance and UsdSkel skinned every mesh."""
        return not self.failures and self.max_relative <= self.tolerance

    def to_dict(self) -> dict:
        """A JSON-ready dictionary (``ok`` and ``max_relative`` included)."""
        out = asdict(self)
        out["ok"] = self.ok
        out["max_relative"] = self.max_relative
        return out

    def format(self) -> str:
        """Human-readable multi-line summary."""
        frames = self.frames
        if frames == [None]:
            when = "the default time"
        elif len(frames) == 1:
            when = f"1 frame ({_fmt_time(frames[0])})"
        else:
            when = f"{len(frames)} frames ({_fmt_time(frames[0])}..{_fmt_time(frames[-1])})"
        lines = [f"{self.path}: our LBS vs UsdSkel at {when}, tolerance {self.tolerance:g} of height"]
        for m in self.meshes:
            status = "ok" if m.max_relative <= self.tolerance else "FAIL"
            variant = f" [{VARIANT_SET}={m.variant}]" if m.variant is not None else ""
            lines.append(
                f"  {m.mesh}{variant}: {m.points} points{' (rigid)' if m.rigid else ''}, height {m.height:.4g}: "
                f"max {m.max_relative:.3g} of height ({m.max_deviation:.3g} units, point {m.worst_point} "
                f"at t={_fmt_time(m.worst_time)}), rms {m.rms_relative:.3g}  {status}"
            )
            if m.weight_sum_error > 1e-3:
                lines.append(
                    f"    note: joint weights do not sum to 1 (off by up to {m.weight_sum_error:.3g})"
                )
        for s in self.skipped:
            lines.append(f"  {s['path']}: skipped ({s['reason']})")
        for u in self.unbound:
            lines.append(f"  {u['path']}: not skinned, follows its own xform ({u['reason']})")
        for f in self.failures:
            lines.append(f"  {f['path']}: UsdSkel failed at t={_fmt_time(f['time'])}: {f['reason']}")
        for f in self.feet:
            variant = f" [{VARIANT_SET}={f['variant']}]" if f.get("variant") is not None else ""
            lines.append(
                f"  foot sliding{variant} {f['foot']}: {f['stance_steps']} stance steps, median "
                f"{f['median_speed']:.3g}, 95th percentile {f['p95_speed']:.3g}, max {f['max_speed']:.3g} heights/s"
            )
        verdict = "OK" if self.ok else "FAIL"
        lines.append(f"result: {verdict} (largest deviation {self.max_relative:.3g} of height)")
        return "\n".join(lines)


def _fmt_time(t) -> str:
    return "default" if t is None else f"{t:g}"


#: most frames a range ``a:b`` may name (a typo such as 0:1e12 would otherwise allocate without end)
MAX_FRAMES = 10_000_000


def check_frames_spec(spec) -> None:
    """Refuse a malformed ``--frames`` / ``--verify-frames`` value before any stage is read.

    Raises
    ------
    ValidationError
        Not ``all``, ``a:b`` (a <= b, at most :data:`MAX_FRAMES` frames) or a count N >= 1.
    """
    if spec is not None and isinstance(spec, (str, int, np.integer)):
        _parse_frames_spec(spec)


def _parse_frames_spec(spec):
    """A ``--frames`` value as ``"all"``, a range ``(a, b)`` or a count ``n`` (see
    :func:`check_frames_spec`)."""
    text = str(spec).strip()
    if text == "all":
        return "all"
    if ":" in text:
        a, _, b = text.partition(":")
        try:
            a, b = float(a), float(b)
        except ValueError:
            raise ValidationError(f"--frames {spec!r}: expected 'all', 'a:b' or a count N") from None
        if not (math.isfinite(a) and math.isfinite(b)) or b < a:
            raise ValidationError(f"--frames {spec!r}: need a <= b")
        if b - a >= MAX_FRAMES:
            raise ValidationError(f"--frames {spec!r}: more than {MAX_FRAMES} frames")
        return a, b
    try:
        n = int(text)
    except ValueError:
        raise ValidationError(f"--frames {spec!r}: expected 'all', 'a:b' or a count N") from None
    if n < 1:
        raise ValidationError(f"--frames {spec!r}: the count must be at least 1")
    if n > MAX_FRAMES:
        raise ValidationError(f"--frames {spec!r}: more than {MAX_FRAMES} frames")
    return n


def select_frames(spec, skinning) -> list:
    """Time codes to verify.

    Parameters
    ----------
    spec : str, int, sequence of float or None
        ``'all'`` / None: every integer frame of the stage's time range (the animation's time
        samples when the stage authors no range; the default time when nothing is animated);
        ``'a:b'``: frames a..b inclusive, step 1; ``N`` (int or digit string): N frames evenly
        spaced over that range, rounded to whole frames (fewer when the range has fewer);
        a sequence: those time codes.
    skinning : charanim_usd.usd.skinning.StageSkinning

    Returns
    -------
    list of (float or None)
        None stands for the default time code.

    Raises
    ------
    ValidationError
        On a malformed spec.
    """
    if spec is not None and not isinstance(spec, (str, int, np.integer)):
        times = [float(t) for t in spec]
        if not times:
            raise ValidationError("--frames: no time code given")
        return times
    parsed = "all" if spec is None else _parse_frames_spec(spec)
    animated = any(s.animation is not None for s in skinning.skeletons)
    if skinning.has_time_range:
        start, end = skinning.start_time, skinning.end_time
    else:
        samples = skinning.animation_times()
        start, end = (samples[0], samples[-1]) if samples else (0.0, 0.0)
    if parsed == "all":
        if not animated:
            return [None]
        if skinning.has_time_range:
            return [float(t) for t in np.arange(start, end + 0.5)]
        return [float(t) for t in skinning.animation_times()] or [None]
    if isinstance(parsed, tuple):
        a, b = parsed
        return [float(t) for t in np.arange(a, b + 0.5)]
    n = parsed
    if not animated and not skinning.has_time_range:
        return [None]
    return [float(t) for t in np.unique(np.round(np.linspace(start, end, n)))]


def _height(points_world: np.ndarray, up_axis: str) -> float:
    axis = 2 if up_axis.upper() == "Z" else 1
    extent = points_world.max(axis=0) - points_world.min(axis=0)
    h = float(extent[axis])
    if h <= 1e-12 * max(float(extent.max()), 1e-300):
        h = float(extent.max())
    return h if h > 0 else 1.0


def _world_distances(a: np.ndarray, b: np.ndarray, xf: np.ndarray) -> np.ndarray:
    """Distances (F, n) between two sets of (F, n, 3) points once both are mapped by the (F, 4, 4)
    affine transforms (row vectors): their difference times the linear part, the translation
    cancelling (no second map, no subtraction of two large world-space arrays). Frame by frame and
    elementwise: a BLAS product of (n, 3) by (3, 3) gains nothing from BLAS's threads and, on a shared
    machine, loses much to them."""
    out = np.empty(a.shape[:2], dtype=np.float64)
    for f in range(len(a)):
        d = a[f] - b[f]
        m = xf[f, :3, :3]
        w = d[:, :1] * m[0] + d[:, 1:2] * m[1] + d[:, 2:3] * m[2]
        out[f] = np.sqrt(np.einsum("ij,ij->i", w, w))
    return out


def verify_stage(path, frames="all", tolerance: float = DEFAULT_TOLERANCE) -> VerifyReport:
    """Compare our linear blend skinning with UsdSkel's for every skinned mesh of a stage.

    A SkelRoot with a ``motion`` variant set (several motions, as ``charanim animate`` writes them) is
    verified with each of its variants selected in turn, in the stage's session layer (the file is not
    touched; the session layer's own selection, if any, is put back afterwards).

    Parameters
    ----------
    path : str, os.PathLike or pxr.Usd.Stage
    frames : str, int or sequence of float
        See :func:`select_frames` (default ``'all'``).
    tolerance : float
        Largest allowed deviation relative to the character's height.

    Returns
    -------
    VerifyReport
        ``report.ok`` tells whether the stage passes.

    Raises
    ------
    StageReadError
        If the stage cannot be opened.
    TemplateError
        If the stage has no SkelRoot or no skinned mesh, or its skinning data are malformed.
    ValidationError
        On a malformed frame spec or a negative tolerance.
    """
    from pxr import Usd

    from charanim_usd.usd.skinning import read_skinning

    tolerance = float(tolerance)
    if not tolerance >= 0:
        raise ValidationError(f"tolerance must be >= 0, got {tolerance}")
    skinning = read_skinning(path)
    if not any(s.meshes for s in skinning.skeletons):
        unbound = [u.path for c in skinning.characters for u in c.unbound_meshes]
        extra = f" (meshes not skinned by UsdSkel: {', '.join(unbound)})" if unbound else ""
        raise TemplateError(f"{skinning.path}: no skinned mesh to verify{extra}")
    times = select_frames(frames, skinning)
    codes = [Usd.TimeCode.Default() if t is None else Usd.TimeCode(t) for t in times]
    report = VerifyReport(path=skinning.path, tolerance=tolerance, frames=times, up_axis=skinning.up_axis)
    for character in skinning.characters:
        report.unbound.extend({"path": u.path, "reason": u.reason} for u in character.unbound_meshes)
    for character, variant in each_motion(skinning):
        _compare(skinning.stage, character, codes, times, report, variant)
    return report


def each_motion(skinning):
    """Every character of a stage with each of its motions: ``(CharacterData, variant name or None)``.

    A SkelRoot with a ``motion`` variant set is yielded once per variant, selected in turn in the
    stage's session layer (the file is not touched; the session layer's own selection, if any, is put
    back afterwards, also when the caller stops early); others once, with ``None``.

    Parameters
    ----------
    skinning : StageSkinning
        From :func:`charanim_usd.usd.skinning.read_skinning`.
    """
    from pxr import Usd

    from charanim_usd.usd.skinning import read_skinning

    stage = skinning.stage
    motion_sets = {}  # SkelRoot path -> its motion variant names
    for character in skinning.characters:
        vset = stage.GetPrimAtPath(character.path).GetVariantSets().GetVariantSet(VARIANT_SET)
        if vset and vset.GetVariantNames():
            motion_sets[character.path] = vset.GetVariantNames()
    for character in skinning.characters:
        if character.path not in motion_sets:
            yield character, None
    session = stage.GetSessionLayer()
    for root_path, names in motion_sets.items():
        spec = session.GetPrimAtPath(root_path)
        before = spec.variantSelections.get(VARIANT_SET) if spec else None
        vset = stage.GetPrimAtPath(root_path).GetVariantSets().GetVariantSet(VARIANT_SET)
        try:
            for name in names:
                with Usd.EditContext(stage, session):
                    vset.SetVariantSelection(name)
                (character,) = [c for c in read_skinning(stage).characters if c.path == root_path]
                yield character, name
        finally:  # the session layer as it was
            with Usd.EditContext(stage, session):
                if before is None:
                    vset.ClearVariantSelection()
                    if not spec:
                        session.RemoveInertSceneDescription()
                else:
                    vset.SetVariantSelection(before)


def _compare(stage, character, codes, times, report, variant) -> None:
    """Skin the meshes of one SkelRoot (as composed now) both ways; append to ``report``."""
    from charanim_usd.anim.lbs import LinearBlendSkinner
    from charanim_usd.usd.skinning import UsdSkelEvaluator

    usdskel = UsdSkelEvaluator(stage, character.path)
    rest_world = [
        m.points_bind @ s.skel_to_world[:3, :3] + s.skel_to_world[3, :3]
        for s in character.skeletons
        for m in s.meshes
    ]
    if not rest_world:
        return
    height = _height(np.vstack(rest_world), report.up_axis)
    if None not in times:
        from charanim_usd.checks.feet import foot_sliding

        tcps = float(stage.GetTimeCodesPerSecond())
        for skel in character.skeletons:
            for f in foot_sliding(skel, times, tcps, report.up_axis, height):
                report.feet.append({**f, "variant": variant})
    for skel in character.skeletons:
        if not skel.meshes:
            continue
        ours_skel = skel.skel_transforms(codes)  # (F, J, 4, 4)
        to_world = skel.skel_to_world_at(codes)  # (F, 4, 4)
        theirs_xf = usdskel.skinning_transforms(skel.path, codes)
        for mesh in skel.meshes:
            if mesh.skinning_method != "classicLinear":
                if variant is None or not any(x["path"] == mesh.path for x in report.skipped):
                    report.skipped.append(
                        {"path": mesh.path, "reason": f"skel:skinningMethod is {mesh.skinning_method}"}
                    )
                continue
            if mesh.time_varying_binding:
                log.warning(
                    "%s: joint influences or geomBindTransform are time-sampled; "
                    "read at the earliest time only",
                    mesh.path,
                )
            skinner = LinearBlendSkinner(
                mesh.points, mesh.joint_indices, mesh.joint_weights, mesh.geom_bind, skel.bind_transforms
            )
            ours = skinner.solve(ours_skel)  # (F, n, 3) skeleton space
            theirs, failed_frame = _usdskel_points(usdskel, mesh, theirs_xf, codes, len(skel.joints))
            if theirs is None:
                where = mesh.path if variant is None else f"{mesh.path} [{VARIANT_SET}={variant}]"
                report.failures.append(
                    {
                        "path": where,
                        "time": times[failed_frame],
                        "reason": "ComputeSkinningTransforms/ComputeSkinnedPoints failed",
                    }
                )
                continue
            dist = _world_distances(ours, theirs, to_world)  # (F, n)
            worst_f, worst_p = np.unravel_index(int(np.argmax(dist)), dist.shape)
            max_dev = float(dist[worst_f, worst_p])
            rms_dev = float(np.sqrt(np.mean(dist**2)))
            report.meshes.append(
                MeshDeviation(
                    skel_root=character.path,
                    skeleton=skel.path,
                    mesh=mesh.path,
                    points=int(mesh.points.shape[0]),
                    frames=len(codes),
                    rigid=mesh.rigid,
                    height=height,
                    max_deviation=max_dev,
                    rms_deviation=rms_dev,
                    max_relative=max_dev / height,
                    rms_relative=rms_dev / height,
                    worst_time=times[worst_f],
                    worst_point=int(worst_p),
                    weight_sum_error=float(np.abs(mesh.joint_weights.sum(axis=1) - 1.0).max()),
                    variant=variant,
                )
            )


def _usdskel_points(usdskel, mesh, xforms: list, codes: list, n_joints: int):
    """UsdSkel's skinned points of one mesh at each time code.

    Parameters
    ----------
    usdskel : charanim_usd.usd.skinning.UsdSkelEvaluator
        UsdSkel's skinning of the mesh's SkelRoot.
    mesh : charanim_usd.usd.skel_data.SkinnedMeshData
        The mesh; its rest ``points`` (n, 3) are skinned as float32, as UsdSkel stores them.
    xforms : list of pxr.Vt.Matrix4dArray or None
        ``SkeletonQuery.ComputeSkinningTransforms`` at each time code (None where it failed).
    codes : list of pxr.Usd.TimeCode
    n_joints : int
        Joints of the skeleton: a transform array of another length is a failure.

    Returns
    -------
    skinned : ndarray, shape (F, n, 3), or None
        Skeleton-space points, float64; None when UsdSkel failed at some frame.
    failed_frame : int or None
        Index in ``codes`` of the first frame UsdSkel failed at.
    """
    skinned = np.empty((len(codes), len(mesh.points), 3), dtype=np.float64)
    for f, code in enumerate(codes):
        xf = xforms[f]
        pts = (
            usdskel.skinned_points(mesh.path, mesh.points, xf, code)
            if xf is not None and len(xf) == n_joints
            else None
        )
        if pts is None:
            return None, f
        skinned[f] = pts
    return skinned, None
