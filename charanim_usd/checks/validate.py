"""Validation of USD stages for CI: named rules that turn a stage into findings.

A rule is a small function ``rule(ctx) -> list[Finding]`` with a name and a doc, listed in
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

"Seen from the front" is defined in :mod:`charanim_usd.checks.loops`. The rules live in modules by
domain (``rules_usd``, ``rules_charanim``, ``rules_skinning``, ``rules_assets``, ``rules_extents``);
the same rules are ``pxr.UsdValidation`` validators too (:mod:`charanim_usd.checks.usd_plugin`).
"""

from __future__ import annotations

import numpy as np

from charanim_usd.checks import (
    rules_assets,
    rules_charanim,
    rules_extents,
    rules_quality,
    rules_skinning,
    rules_usd,
)
from charanim_usd.checks.context import RuleContext
from charanim_usd.checks.findings import SEVERITIES, Finding, Rule, ValidationReport
from charanim_usd.checks.loops import loop_self_intersections, loop_signed_area
from charanim_usd.checks.rules_skinning import WEIGHT_SUM_TOLERANCE
from charanim_usd.errors import CharanimError, ValidationError

__all__ = [
    "SEVERITIES",
    "WEIGHT_SUM_TOLERANCE",
    "LBS_TOLERANCE",
    "DEFAULT_FRAMES",
    "Finding",
    "ValidationReport",
    "Rule",
    "RuleContext",
    "RULES",
    "rule_names",
    "select_rules",
    "run_rule",
    "validate_stage",
    "loop_signed_area",
    "loop_self_intersections",
]

#: Largest allowed deviation of our LBS from UsdSkel's, relative to the character's height.
LBS_TOLERANCE = 1e-5

#: Frames sampled by ``lbs-vs-usdskel`` by default.
DEFAULT_FRAMES = 5

#: The rules, in the order they run.
RULES: list = [
    *rules_usd.RULES,
    *rules_charanim.RULES,
    *rules_skinning.RULES,
    *rules_assets.RULES,
    *rules_extents.RULES,
    *rules_quality.RULES,
]


def rule_names() -> list:
    """Names of the rules, in order."""
    return [r.name for r in RULES]


def select_rules(rules) -> list:
    """The :class:`Rule` objects named by ``rules``.

    Parameters
    ----------
    rules : sequence of str, str or None
        Rule names (a comma-separated string is accepted); None selects every rule.

    Returns
    -------
    list of Rule
        In the order of ``rules`` (of :data:`RULES` for None).

    Raises
    ------
    ValidationError
        An unknown rule name, or no name at all.
    """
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


def run_rule(rule: Rule, ctx: RuleContext) -> list:
    """The findings of one rule; an unexpected failure of the rule is one error finding naming it.

    A rule can fail on odd data (an exception from pxr, numpy or charanim's readers); the failure
    becomes a finding so that the other rules still run.
    """
    from pxr import Tf

    try:
        return list(rule.func(ctx))
    except (
        CharanimError,
        Tf.ErrorException,
        ValueError,
        TypeError,
        IndexError,
        np.linalg.LinAlgError,
    ) as exc:
        return [
            Finding(
                rule.name,
                "error",
                "/",
                f"the rule could not run: {type(exc).__name__}: {' '.join(str(exc).split())[:300]}",
            )
        ]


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
    from pxr import Usd

    from charanim_usd.usd.stage import open_stage

    selected = select_rules(rules)
    if isinstance(path_or_stage, Usd.Stage):
        stage = path_or_stage
        layer = stage.GetRootLayer()
        path = layer.realPath or layer.identifier
    else:
        path = str(path_or_stage)
        stage = open_stage(path, "stage")
    ctx = RuleContext(stage, path, frames, float(tolerance))
    report = ValidationReport(path=path)
    for rule in selected:
        report.findings.extend(run_rule(rule, ctx))
        report.rules_run.append(rule.name)
    report.validators_run = list(ctx.validators_run)
    return report
