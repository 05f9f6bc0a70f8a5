"""The fit, step by step, on arrays: contour, silhouette, correspondences, arc-length targets, ARAP,
skeleton refit, thickness refit, figures.

Follows "Animating Character Images in 3D Space" (steps 1 to 6). Each step is its own module in
:mod:`charanim_usd.fit`; :func:`fit_template` runs them in order on a
:class:`~charanim_usd.usd.template.Template` (plain arrays: no pxr here) and returns a :class:`FitResult`
that :mod:`charanim_usd.usd.fit_prims` turns into a stage.

The seconds each step takes are recorded in ``FitResult.timings``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from charanim_usd.core.raster import covered_pixels, mask_iou
from charanim_usd.core.geometry import transform_points_2d
from charanim_usd.errors import CorrespondenceError, FitError
from charanim_usd.fit.arap import ARAPDeformer, coincident_pairs
from charanim_usd.fit.backlayer import coarse_overlap, follow_front_kept
from charanim_usd.fit.arclength import arc_length_parameters, arc_length_targets
from charanim_usd.fit.contour import Contour, extract_contour
from charanim_usd.fit.extra_parts import STUB, cut_extra_parts, find_extra_parts, parts_from_json
from charanim_usd.fit.landmarks import joint_roles
from charanim_usd.fit.posing import FrontPose, fitted_pose, pose_front, pose_step, replace_placement
from charanim_usd.fit.correspondence import Correspondences
from charanim_usd.fit.pairs import fit_correspondences
from charanim_usd.fit.foldover import contain, ear_targets, folded
from charanim_usd.fit.repair import contain_again, lift_to_ground, repair_folds, repair_folds_near
from charanim_usd.fit.proxy import PROXY_THRESHOLD, ProxyARAPDeformer
from charanim_usd.fit.silhouette import cached_silhouette_loop
from charanim_usd.fit.skeleton import SkeletonRefit, rebuild_transforms
from charanim_usd.fit.endon import EndOnParts
from charanim_usd.fit.structure import check_structure
from charanim_usd.fit.thickness import refit_thickness

__all__ = [
    "FitResult",
    "fit_template",
    "template_arrays",
    "silhouette_iou",
    "silhouette_coverage",
    "projection_coverage",
]

log = logging.getLogger(__name__)


@dataclass
class FitResult:
    """What a fit produces: arrays for the writer, and the figures.

    Attributes
    ----------
    template : Template
        The template that was fitted (unchanged).
    points_bind : list of ndarray, each (n_i, 3)
        Fitted skeleton-space points of every skinned mesh (``template.meshes`` order).
    bind_transforms, rest_transforms : ndarray, shape (J, 4, 4)
        Fitted skeleton-space bind and joint-local rest transforms (rest pose = bind pose).
    front_points : ndarray, shape (N, 3)
        All fitted points in front view space (meshes concatenated), in the drawing's pose (on the
        drawing); ``points_bind`` are the same points carried back to the template's rest pose.
    contour : Contour
    contour_u : ndarray, shape (K,)
        Arc-length parameter of each contour point.
    silhouette : ndarray of int, shape (n,)
        The silhouette loop (indices into the concatenated points).
    correspondences : Correspondences
    targets : ndarray, shape (n, 2)
        Where the silhouette vertices were placed on the contour.
    thickness_ratios : ndarray, shape (J,)
    iou : float
        Silhouette IoU of the fitted mesh's front projection against the image's mask.
    flipped : int
        Front-facing triangles that the fit turned over.
    plane_depth : float
        Front-view depth of the plane the contour is drawn on (the template's front-most depth).
    parameters : dict
        The options of the fit (JSON-ready).
    timings : dict
        Seconds per step.
    covered : ndarray of bool, shape (H, W), optional
        The image pixels the fitted mesh's front projection covers (what the IoU was measured on).
    reference_front : ndarray, shape (N, 3), optional
        The template's front view the fit started from (posed like the drawing when it was posed):
        what turned-over triangles and edge growth are measured against.
    drawing_pose : DrawingPose, optional
        The drawing's 2D pose (:mod:`charanim_usd.fit.pose`) when the template was posed.
    quality : dict, optional
        The quality gate's verdict and figures, JSON-ready (set by
        :func:`charanim_usd.layers.fit.fit_character`; see :mod:`charanim_usd.checks.quality`).
    """

    template: object
    points_bind: list
    bind_transforms: np.ndarray
    rest_transforms: np.ndarray
    front_points: np.ndarray
    contour: Contour
    contour_u: np.ndarray
    silhouette: np.ndarray
    correspondences: Correspondences
    targets: np.ndarray
    thickness_ratios: np.ndarray
    iou: float
    flipped: int
    plane_depth: float
    parameters: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    joints_front: np.ndarray | None = None
    joints_front_before: np.ndarray | None = None
    quality: dict | None = None
    covered: np.ndarray | None = None
    reference_front: np.ndarray | None = None
    drawing_pose: object | None = None

    def report(self) -> dict:
        """The figures as a JSON-ready dict."""
        names = self.template.joint_names
        return {
            "template": self.template.path,
            "image": self.contour.image_path,
            "maskSource": self.contour.mask_source,
            "silhouetteIoU": round(float(self.iou), 6),
            "flippedTriangles": int(self.flipped),
            "silhouetteVertices": int(len(self.silhouette)),
            "contourPoints": int(len(self.contour.points)),
            "correspondences": [
                {"name": str(n), "silhouette": int(s), "contour": round(float(u), 6), "source": str(src)}
                for s, u, src, n in zip(
                    self.correspondences.sil_pos,
                    self.correspondences.contour_u,
                    self.correspondences.source,
                    self.correspondences.names,
                )
            ],
            "thicknessRatios": {n: round(float(r), 6) for n, r in zip(names, self.thickness_ratios)},
            "quality": self.quality,
            "timings": {k: round(v, 4) for k, v in self.timings.items()},
            "drawingPose": None if self.drawing_pose is None else self.drawing_pose.report(),
            "parameters": self.parameters,
        }


def template_arrays(template):
    """The template's meshes as one front-view mesh with padded influences.

    Returns
    -------
    front : ndarray, shape (N, 3)
    faces : ndarray of int, shape (M, 3)
    offsets : ndarray of int, shape (len(meshes) + 1,)
    joint_indices : ndarray of int, shape (N, k)
    joint_weights : ndarray, shape (N, k)
        ``k`` is the largest influence count of any mesh; shorter ones are padded with weight 0.
    """
    points, faces, offsets = template.concatenated()
    k = max(m.influences for m in template.meshes)
    ji = np.zeros((len(points), k), dtype=np.int64)
    jw = np.zeros((len(points), k))
    for i, mesh in enumerate(template.meshes):
        a, b = offsets[i], offsets[i + 1]
        ji[a:b, : mesh.influences] = mesh.joint_indices
        jw[a:b, : mesh.influences] = mesh.joint_weights
    return template.to_front(points), faces, offsets, ji, jw


def silhouette_iou(front_xy: np.ndarray, faces: np.ndarray, contour: Contour) -> float:
    """IoU of a mesh's front projection against the image's mask (:func:`silhouette_coverage`)."""
    return silhouette_coverage(front_xy, faces, contour)[0]


def silhouette_coverage(front_xy: np.ndarray, faces: np.ndarray, contour: Contour):
    """:func:`projection_coverage` against the contour's mask, in its image's pixel grid."""
    return projection_coverage(front_xy, faces, contour.mask, contour.pixel_to_stage)


def projection_coverage(
    front_xy: np.ndarray, faces: np.ndarray, mask: np.ndarray, pixel_to_stage: np.ndarray
):
    """IoU of a mesh's front projection, rasterized in a mask's pixel grid, against the mask.

    Parameters
    ----------
    front_xy : ndarray, shape (N, 2)
        Front-view x-y of the mesh's points.
    faces : ndarray of int, shape (M, 3)
    mask : ndarray of bool, shape (H, W)
        The silhouette.
    pixel_to_stage : ndarray, shape (3, 3)
        Pixel-to-front-view similarity (row vectors).

    Returns
    -------
    iou : float
        |A and B| / |A or B| over pixels (a pixel is covered when its centre is).
    covered : ndarray of bool, shape (H, W)
        The pixels the projection covers.
    """
    mask = np.asarray(mask, dtype=bool)
    height, width = mask.shape
    px = transform_points_2d(front_xy, np.linalg.inv(pixel_to_stage))
    covered = covered_pixels(px[faces], width, height)
    return mask_iou(covered, mask), covered


class _Clock:
    """Seconds per step: :meth:`lap` records the time since the previous lap under a step's name."""

    def __init__(self):
        self.timings: dict[str, float] = {}
        self._last = time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.timings[name] = now - self._last
        self._last = now


def fit_template(
    template,
    pixels,
    info,
    *,
    mask=None,
    mask_path=None,
    pixel_to_stage=None,
    correspondences=None,
    correspondence_pairs=None,
    correspondence_file=None,
    silhouette=None,
    annotations=None,
    contour_spacing: float = 1.0,
    contour=None,
    force: bool = False,
    proxy: bool | None = None,
    pose: bool = True,
    pose_angles: dict | None = None,
    extra_parts: list | None = None,
) -> FitResult:
    """Fit a template's shape and skeleton to the character in an image.

    Parameters
    ----------
    template : Template
        From :func:`charanim_usd.usd.template.read_template`.
    pixels, info : (H, W, C) float array and ImageInfo
        The drawing (:func:`charanim_usd.io.image.read_image`); unused when ``contour`` is given.
    mask, mask_path : (H, W) float array and str, optional
        A silhouette mask (:func:`charanim_usd.io.image.read_mask`) and its file's name; without it the
        alpha channel or a background key is used.
    pixel_to_stage : ndarray, shape (3, 3), optional
        A user-given pixel-to-front-view similarity; by default the character is put on the
        template's silhouette (same height, ground line and horizontal centre).
    correspondences : Correspondences, optional
        Pairs given directly (for example read back from an edited stage).
    correspondence_pairs, correspondence_file : list and str, optional
        A correspondence file's pair objects (:mod:`charanim_usd.io.correspondences`) and its name.
    silhouette : ndarray of int, shape (n,), optional
        A silhouette loop to use instead of computing it (the one stored with edited correspondences).
    annotations : Annotations, optional
        2D joint annotations of the drawing (:func:`charanim_usd.io.annotations.read_annotations`).
    contour_spacing : float
        Spacing of the contour samples, in image pixels.
    contour : Contour, optional
        A contour already extracted (skips step 1).
    force : bool
        Fit a drawing that :func:`~charanim_usd.fit.structure.check_structure` refuses.
    proxy : bool, optional
        Deform through a bounded-size proxy (:mod:`charanim_usd.fit.proxy`) and carry the result to
        every vertex; by default for meshes of more than ``PROXY_THRESHOLD`` points.

    pose : bool
        Pose the template like the drawing before fitting its shape (:mod:`charanim_usd.fit.pose`,
        :mod:`charanim_usd.fit.posing`); not with a given silhouette loop, correspondences or
        correspondence pairs (an edited fit: their silhouette positions are positions in the loop of
        the rest pose, or of ``pose_angles``). A posed fit that leaves turned-over triangles or
        an IoU below :data:`POSE_CHECK_IOU` is fitted again from the rest pose, and the better of the two (fewer folds, then the higher IoU)
        is returned (``parameters["poseRejected"]`` says so).
    pose_angles : dict of str -> float, optional
        Joint name -> front-plane rotation in degrees (the ``poseAngles`` a posed fit stores in its
        parameters): pose the template so instead of estimating the drawing's pose.
    extra_parts : list of dict, optional
        The ``extraParts`` a fit stores in its parameters (:mod:`charanim_usd.fit.extra_parts`): cut
        them off the contour and fit that. Without them (and without given correspondences, a
        silhouette loop or a contour), a fit that leaves turned-over triangles is tried again on
        the contour without the drawing's extra parts (protrusions the template has no limb for),
        and the better one (fewer folds, then the higher IoU) is kept.

    Returns
    -------
    FitResult

    Raises
    ------
    ShapeMismatchError
        The drawing is plainly another kind of figure than the template (unless ``force``).
    ContourError, SilhouetteError, CorrespondenceError, FitError
        From the step that failed; the message names the file or what is wrong.
    """
    kwargs = dict(
        mask=mask,
        mask_path=mask_path,
        pixel_to_stage=pixel_to_stage,
        correspondences=correspondences,
        correspondence_pairs=correspondence_pairs,
        correspondence_file=correspondence_file,
        silhouette=silhouette,
        annotations=annotations,
        contour_spacing=contour_spacing,
        contour=contour,
        force=force,
        proxy=proxy,
    )
    if extra_parts is not None and contour is None:
        kwargs["contour"] = _stored_cut(template, pixels, info, kwargs, extra_parts)
    result = _fit_posed(template, pixels, info, pose, pose_angles, kwargs)
    edited = correspondences is not None or silhouette is not None or correspondence_pairs is not None
    if result.flipped and not edited and kwargs["contour"] is None:
        result = _fit_without_extra_parts(template, pixels, info, pose, pose_angles, kwargs, result)
    if result.contour.extra_parts:
        result.parameters["extraParts"] = [p.to_json() for p in result.contour.extra_parts]
    return result


def _fit_posed(template, pixels, info, pose, pose_angles, kwargs) -> FitResult:
    """:func:`fit_template` on one contour: from the drawing's pose, and from the rest pose when the
    pose made it worse."""
    result = _fit_once(template, pixels, info, pose=pose, pose_angles=pose_angles, **kwargs)
    if result.parameters.get("poseAngles"):
        _as_stored(result)
    posed = bool(result.parameters.get("poseAngles")) and result.parameters.get("poseSource") == "drawing"
    drawn = result.drawing_pose
    untipped = _untipped(result, drawn=drawn) if posed else 0
    at_rest = _rest_folds(result) if posed else 0
    if posed and (result.flipped or result.iou < POSE_CHECK_IOU or untipped or at_rest > REST_FOLDS):
        # the pose must not make the fit worse: with folds left (in the drawing's pose, or more than
        # a few at rest, where the carry back squeezed a joint), a poor IoU or a limb tip of the
        # drawing no limb tip of the template was fitted to, the fit from the rest pose is tried too
        # and the better one (fewer folds, then fewer such tips, then the higher IoU) is kept
        rest = _fit_once(template, pixels, info, pose=False, pose_angles=None, drawn=drawn, **kwargs)
        log.info(
            "posed fit left %d folds (IoU %.4f); from the rest pose %d (IoU %.4f)",
            result.flipped,
            result.iou,
            rest.flipped,
            rest.iou,
        )
        folds = result.flipped + (at_rest if at_rest > REST_FOLDS else 0)
        if (rest.flipped, _untipped(rest, drawn=drawn), -rest.iou) < (folds, untipped, -result.iou):
            rest.parameters["poseRejected"] = {
                "poseAngles": result.parameters["poseAngles"],
                "flippedTriangles": int(result.flipped),
                "flippedAtRest": int(at_rest),
                "silhouetteIoU": round(float(result.iou), 6),
            }
            rest.drawing_pose = result.drawing_pose
            return rest
    return result


def _rest_view(template, silhouette):
    """The template's rest front view (N, 3), faces, joints (J, 3) and silhouette loop (the given one)."""
    front, faces, _, _, _ = template_arrays(template)
    return (
        front,
        faces,
        template.to_front(template.joint_positions()),
        _silhouette_loop(front, faces, silhouette),
    )


def _stored_cut(template, pixels, info, kw, stored) -> Contour:
    """The contour a fit that stored ``extraParts`` fitted: the drawing's, the parts cut off, put on
    the template's rest silhouette (or the user's pixel-to-stage map)."""
    front, _, _, loop = _rest_view(template, kw["silhouette"])
    user = kw["pixel_to_stage"]
    full = extract_contour(
        pixels,
        info,
        mask=kw["mask"],
        mask_path=kw["mask_path"],
        pixel_to_stage=user,
        spacing=kw["contour_spacing"],
    )
    parts = parts_from_json(stored, len(full.points_px), where=f"{full.image_path}: the stored fit's")
    box = None if user is not None else np.array([front[loop, :2].min(axis=0), front[loop, :2].max(axis=0)])
    return cut_extra_parts(full, parts, box)


def _fit_without_extra_parts(template, pixels, info, pose, pose_angles, kwargs, result) -> FitResult:
    """A fit that left folds, tried again with the drawing's extra parts cut off its contour
    (:mod:`charanim_usd.fit.extra_parts`), a stub of each left (``STUB``) and, if that folds, cut at
    their base; the best (fewer folds, then the higher IoU; one that still folds only within
    :data:`CUT_IOU_LOSS` of ``result``'s IoU) of these and ``result`` is kept."""
    front, faces, joints, loop = _rest_view(template, None)
    roles = joint_roles(template.joint_names, template.parents)
    user = kwargs["pixel_to_stage"] is not None
    box = None if user else np.array([front[loop, :2].min(axis=0), front[loop, :2].max(axis=0)])
    best, tried = result, []
    for stub in (STUB, 0.0):
        parts = find_extra_parts(result.contour, front[:, :2], faces, joints[:, :2], roles, stub=stub)
        if not parts:
            break
        contour = cut_extra_parts(result.contour, parts, box)
        cut = _fit_posed(template, pixels, info, pose, pose_angles, {**kwargs, "contour": contour})
        log.info(
            "fit left %d folds (IoU %.4f); %d extra parts cut off the contour (stub %g): %d (IoU %.4f)",
            result.flipped,
            result.iou,
            len(parts),
            stub,
            cut.flipped,
            cut.iou,
        )
        tried.append(
            {
                "stub": stub,
                "parts": len(parts),
                "flippedTriangles": int(cut.flipped),
                "silhouetteIoU": round(float(cut.iou), 6),
            }
        )
        better = (cut.flipped, -cut.iou) < (best.flipped, -best.iou)
        if better and (not cut.flipped or cut.iou >= result.iou - CUT_IOU_LOSS):
            best = cut
        if not cut.flipped:
            break
    if tried:
        best.parameters["extraPartsTried"] = tried
        best.parameters["extraPartsUncut"] = {
            "flippedTriangles": int(result.flipped),
            "silhouetteIoU": round(float(result.iou), 6),
        }
    return best


#: A fit with extra parts cut off that still folds is kept (having fewer folds) only when its IoU is
#: at most this much below the fit that did not cut: uncovering more of the drawing is paid for by
#: leaving no folds, not by leaving fewer.
CUT_IOU_LOSS = 0.02

#: A posed fit below this IoU (or with folds) is checked against the fit from the rest pose.
POSE_CHECK_IOU = 0.97
#: Turned-over triangles a posed fit may leave at rest (:func:`_rest_folds`) before the rest fit is tried.
REST_FOLDS = 8


#: The limb ends (and head) whose fitted joint :func:`_untipped` compares with the drawing's pose.
TIP_ROLES = ("head", "left_hand", "right_hand", "left_foot", "right_foot")


def _untipped(result: FitResult, near: float = 0.12, drawn=None) -> int:
    """Limb ends of the drawing the fit did not put a limb end of the template on.

    On a drawing with limbs drawn as strokes (``drawn``, a :class:`~charanim_usd.fit.pose.DrawingPose`
    with ``strokes``), the :data:`TIP_ROLES` whose fitted joint is farther than ``near`` heights from
    the drawing's pose (the outline's protrusions take the corner of a stick figure's shoulder for a
    tip, and miss a hand hanging down); else the protrusion tips of the drawing
    (:mod:`~charanim_usd.fit.structure`) farther than ``near`` heights from every protrusion tip of
    the template's silhouette where the fit put it."""
    from charanim_usd.fit.structure import silhouette_structure

    if drawn is not None and drawn.joints and drawn.strokes:
        roles = joint_roles(result.template.joint_names, result.template.parents)
        height = float(np.ptp(result.contour.points_px[:, 1]))
        fitted = transform_points_2d(result.joints_front[:, :2], np.linalg.inv(result.contour.pixel_to_stage))
        far = [
            np.linalg.norm(fitted[roles[r]] - np.asarray(drawn.joints[r])) > near * height
            for r in TIP_ROLES
            if r in roles and r in drawn.joints
        ]
        return int(np.count_nonzero(far))

    drawing = silhouette_structure(result.contour.points).tips
    reference = result.reference_front[result.silhouette, :2]
    tips = result.front_points[result.silhouette, :2][silhouette_structure(reference).indices]
    if not len(drawing) or not len(tips):
        return int(len(drawing))
    height = float(np.ptp(result.contour.points[:, 1]))
    d = np.linalg.norm(drawing[:, None, :] - tips[None, :, :], axis=2).min(axis=1)
    return int(np.count_nonzero(d > near * height))


def _rest_folds(result: FitResult) -> int:
    """Template front-facing triangles a posed fit's rest points turn over: the carry back through
    the inverse blended transforms can squeeze a joint, and every motion starts from the rest."""
    t_front, faces, _, _, _ = template_arrays(result.template)
    rest = result.template.to_front(np.concatenate(result.points_bind))
    return int(np.count_nonzero(folded(t_front[:, :2], rest[:, :2], faces)))


def _as_stored(result: FitResult) -> None:
    """A posed fit as its stage gives it back: its rest points (as the float32 they are stored as)
    skinned into the stored ``poseAngles`` about the fitted joints (``front_points``), against the
    template skinned into the pose the fit started from (``poseStartAngles``, ``reference_front``), and the
    front-facing triangles that turns over counted in ``flipped`` (the validator's measure: where a
    vertex's blended transform is nearly singular, rounding can turn a tiny triangle over)."""
    template = result.template
    t_front, faces, _, ji, jw = template_arrays(template)
    angles = result.parameters["poseAngles"]
    rest = template.to_front(np.concatenate(result.points_bind).astype(np.float32).astype(np.float64))
    joints = template.to_front(result.bind_transforms[:, 3, :3])
    pose = FrontPose.from_degrees(joints, template.parents, template.joint_names, angles)
    result.front_points = pose.pose(rest, ji, jw)
    start = result.parameters.get("poseStartAngles", angles)
    result.reference_front = pose_front(template, t_front, ji, jw, start)
    again = int(np.count_nonzero(folded(result.reference_front[:, :2], result.front_points[:, :2], faces)))
    result.flipped = max(result.flipped, again)


def _fit_once(template, pixels, info, *, pose, pose_angles, drawn=None, **kw) -> FitResult:
    """One fit (:func:`fit_template`), from the drawing's pose or from the rest pose; ``drawn`` (a
    :class:`~charanim_usd.fit.pose.DrawingPose` of the same contour) guides the correspondences of a
    fit from the rest pose."""
    mask, mask_path, pixel_to_stage = kw["mask"], kw["mask_path"], kw["pixel_to_stage"]
    correspondences, silhouette, annotations = kw["correspondences"], kw["silhouette"], kw["annotations"]
    correspondence_pairs, correspondence_file = kw["correspondence_pairs"], kw["correspondence_file"]
    contour_spacing, contour, force, proxy = kw["contour_spacing"], kw["contour"], kw["force"], kw["proxy"]
    clock = _Clock()
    rest_front, faces, offsets, ji, jw = template_arrays(template)
    rest_joints = template.to_front(template.joint_positions())
    clock.lap("arrays")
    # step 0: the drawing's 2D pose, and the template posed like it (front-plane limb rotations, LBS)
    # step 2: the silhouette loop S; step 1: the contour loop C, put on the template's silhouette
    posing, front, joints_front, loop, contour = _start(
        template,
        (rest_front, faces, ji, jw, rest_joints),
        (pixels, info, mask, mask_path, pixel_to_stage, contour_spacing, contour),
        silhouette,
        annotations,
        (
            pose_angles,
            pose and silhouette is None and correspondences is None and correspondence_pairs is None,
        ),
        clock,
    )
    _check_figure(contour, front[loop, :2], force)
    contour_u = arc_length_parameters(contour.points)
    clock.lap("contour")

    # step 3: correspondences, then every silhouette vertex on C, evenly by arc length between them
    file_pairs = None if correspondence_pairs is None else (correspondence_pairs, correspondence_file)
    drawn = drawn if posing is None else posing.drawing
    correspondences, source = fit_correspondences(
        template, front[loop, :2], contour, joints_front, correspondences, file_pairs, annotations, drawn
    )
    clock.lap("correspondences")
    targets, ears = contour_targets(front, faces, loop, contour, correspondences)
    clock.lap("arclength")

    # step 4: ARAP on T_xy with the silhouette as hard constraints, then the fold-over repair
    parts = EndOnParts(front, joints_front, template.parents, ji, jw, loop)
    xy, spilled, flipped, folds = deform_to_targets(front, faces, loop, targets, contour, proxy, clock, parts)

    # steps 5 and 6: skeleton and thickness refit
    fitted_front, joints_after, ratios, folds["backFollowedFront"] = _refit(
        template, (front, faces, ji, jw, loop), xy, joints_front, contour, clock
    )
    # back to the template's rest pose: the bind pose the stage stores and the retargeting measures
    ground = float(rest_front[:, 1].min())
    rest_fitted, bind, rest = _to_rest(template, posing, fitted_front, joints_after, ji, jw, ground)
    fitted_skel = template.from_front(rest_fitted)
    iou, covered = silhouette_coverage(fitted_front[:, :2], faces, contour)
    clock.lap("figures")
    parameters = _parameters(
        source, correspondences, contour, pixel_to_stage, contour_spacing, folds, spilled, ears
    )
    if posing is not None:
        parameters.update(posing.parameters(template.joint_names))
    return FitResult(
        template=template,
        points_bind=[fitted_skel[offsets[i] : offsets[i + 1]] for i in range(len(template.meshes))],
        bind_transforms=bind,
        rest_transforms=rest,
        front_points=fitted_front,
        contour=contour,
        contour_u=contour_u,
        silhouette=loop,
        correspondences=correspondences,
        targets=targets,
        thickness_ratios=np.asarray(ratios, dtype=np.float64),
        iou=iou,
        flipped=flipped,
        plane_depth=float(front[:, 2].max()),
        parameters=parameters,
        timings=clock.timings,
        joints_front=joints_after,
        joints_front_before=joints_front,
        covered=covered,
        reference_front=front,
        drawing_pose=None if posing is None else posing.drawing,
    )


def _start(template, arrays, drawing, silhouette, annotations, posing_opts, clock: _Clock):
    """Steps 0-2: the pose the fit starts from, the silhouette loop S of the template in it and the
    contour loop C put on that silhouette.

    ``arrays`` are the template's rest front view, faces, influences and joints; ``drawing`` the
    image, mask, their names, a user pixel-to-stage map, the contour spacing and a contour already
    extracted; ``posing_opts`` the given pose angles and whether to estimate the drawing's pose.
    Returns (Posing or None, front (N, 3), joints (J, 3), loop (n,), Contour).
    """
    rest_front, faces, ji, jw, rest_joints = arrays
    pixels, info, mask, mask_path, pixel_to_stage, spacing, contour = drawing
    pose_angles, estimate = posing_opts
    posing = None
    loop = _silhouette_loop(rest_front, faces, silhouette)
    clock.lap("silhouette")
    if pose_angles is not None or estimate:
        contour = contour or _contour(
            pixels, info, mask, mask_path, rest_front[loop, :2], pixel_to_stage, spacing
        )
        posing = pose_step(
            template, rest_front, faces, (ji, jw), rest_joints, contour, annotations, pose_angles
        )
        clock.lap("pose")
    front, joints = rest_front, rest_joints
    if posing is not None and not posing.pose.is_rest:
        front, joints = posing.pose.pose(rest_front, ji, jw), posing.pose.joints
        loop = _silhouette_loop(front, faces, silhouette)
        clock.lap("posed_silhouette")
        if pixel_to_stage is None:
            contour = replace_placement(contour, front[loop, :2])
    contour = contour or _contour(pixels, info, mask, mask_path, front[loop, :2], pixel_to_stage, spacing)
    return posing, front, joints, loop, contour


def _to_rest(template, posing, fitted_front, joints_after, ji, jw, ground: float):
    """The fitted front view (N, 3) and joints (J, 3) carried back from the pose the fit started in
    to the template's rest pose (:func:`~charanim_usd.fit.posing.fitted_pose`, whose angles the
    parameters then store, and :meth:`~charanim_usd.fit.posing.FrontPose.unpose`), and the
    skeleton-space bind and joint-local rest transforms (J, 4, 4) of the fitted joints. No point
    goes below ``ground`` (the template's lowest point) at rest."""
    if posing is not None and not posing.pose.is_rest:
        posing.start = posing.pose
        posing.pose = fitted_pose(
            posing.pose, joints_after, joint_roles(template.joint_names, template.parents)
        )
        fitted_front, joints_after = posing.pose.unpose(fitted_front, joints_after, ji, jw)
        # the soles stand on the template's ground at rest (turning a leg back can take a sole below)
        fitted_front[:, 1] = np.maximum(fitted_front[:, 1], ground)
    bind, rest = rebuild_transforms(
        template.bind_transforms, template.parents, template.from_front(joints_after)
    )
    return fitted_front, bind, rest


def _refit(template, mesh, xy, joints_front, contour: Contour, clock: _Clock):
    """Steps 5 and 6: the joints follow the deformed mesh, then the back sheet follows the front
    sheet (:func:`~charanim_usd.fit.backlayer.follow_front_kept`; after the joints, which keep the
    triangles they were recorded in as the repair left them) and the depths are refitted about the
    bones. ``mesh`` is the front view the fit started from (n, 3), its faces, influences and
    silhouette loop.

    Returns the fitted front-view points (n, 3), the fitted front-view joints (J, 3), the thickness
    ratios (J,) and the vertices the back sheet's step moved.
    """
    front, faces, ji, jw, loop = mesh
    refit = SkeletonRefit(joints_front, front, faces, ji, jw, template.parents)
    joints_after = refit.solve(xy)
    clock.lap("skeleton")
    score = coarse_overlap(contour.mask, contour.pixel_to_stage, faces)
    xy, followed = follow_front_kept(front, xy, faces, loop, score)
    clock.lap("back_sheet")
    z, ratios = refit_thickness(front, xy, joints_front, joints_after, template.parents, ji, jw, loop)
    fitted_front = np.c_[xy, z]
    if not np.all(np.isfinite(fitted_front)):
        raise FitError("the thickness refit produced non-finite depths")
    clock.lap("thickness")
    return fitted_front, joints_after, ratios, followed


def _parameters(source, corr, contour, pixel_to_stage, contour_spacing, folds, spilled, ears) -> dict:
    """The options and counts of a fit, JSON-ready (``FitResult.parameters``)."""
    return {
        "correspondenceSource": source,
        "correspondences": int(len(corr.sil_pos)),
        "contourSpacingPx": float(contour_spacing),
        "maskSource": contour.mask_source,
        "userPixelToStage": pixel_to_stage is not None,
        **folds,
        "spilledVerticesPulledIn": int(spilled),
        "earTargetsMovedInwards": int(len(ears)),
    }


def _silhouette_loop(front: np.ndarray, faces: np.ndarray, silhouette) -> np.ndarray:
    """Step 2: the silhouette loop (n,) int of the front-view mesh, or the given one, checked."""
    if silhouette is None:
        return cached_silhouette_loop(front, faces).loop
    loop = np.asarray(silhouette, dtype=np.int64)
    if loop.ndim != 1 or len(loop) < 3 or loop.min() < 0 or loop.max() >= len(front):
        raise CorrespondenceError(
            f"the stored silhouette loop indexes vertices outside the template's {len(front)} points"
        )
    return loop


def _check_figure(contour: Contour, sil_xy: np.ndarray, force: bool) -> None:
    """Refuse a drawing that is plainly another kind of figure than the template (unless ``force``):
    :func:`~charanim_usd.fit.structure.check_structure` of the contour against the silhouette (n, 2)."""
    if not force:
        second = contour.info.get("second_component", 0.0)
        check_structure(contour.points, sil_xy, second_component=second, where=contour.image_path)


def _contour(pixels, info, mask, mask_path, sil_xy, pixel_to_stage, spacing) -> Contour:
    """Step 1: the contour loop C of the drawing, put on the bounding box of the silhouette ``sil_xy``
    (n, 2) unless ``pixel_to_stage`` is given."""
    return extract_contour(
        pixels,
        info,
        mask=mask,
        mask_path=mask_path,
        template_bbox=np.array([sil_xy.min(axis=0), sil_xy.max(axis=0)]),
        pixel_to_stage=pixel_to_stage,
        spacing=spacing,
    )


def contour_targets(front, faces, loop, contour: Contour, corr: Correspondences):
    """Step 3 (cont.): the target (n, 2) of every silhouette vertex on the contour, evenly by arc length
    between the correspondences, and the loop positions moved inwards as ears (:func:`ear_targets`).

    An "ear" (a front-facing triangle with its three corners on the loop) that the targets turn over
    cannot be repaired by free vertices: one corner is nudged a fraction of a pixel inwards.
    """
    targets = arc_length_targets(contour.points, len(loop), corr.sil_pos, corr.contour_u)
    return ear_targets(front[:, :2], targets, faces, loop, keep=corr.sil_pos)


def _arap(front, faces, loop, targets, clock: _Clock) -> np.ndarray:
    """Step 4: ARAP of the front view's x-y (n, 2) with the silhouette ``loop`` pinned on ``targets``."""
    height = max(float(np.ptp(front[:, 1])), 1e-12)
    links = coincident_pairs(front, 1e-6 * height)
    deformer = ARAPDeformer(front[:, :2], faces, loop, links=links)
    clock.lap("arap_factor")
    xy = deformer.solve(targets)
    if not np.all(np.isfinite(xy)):
        raise FitError("the ARAP solve produced non-finite positions")
    clock.lap("arap_solve")
    return xy


def deform_to_targets(
    front, faces, loop, targets, contour: Contour, proxy=None, clock: _Clock | None = None, parts=None
):
    """Step 4: ARAP (through a proxy for a large mesh, or when ``proxy`` says so), the parts seen
    end-on carried onto their outline by its warp (``parts``, an :class:`~charanim_usd.fit.endon.EndOnParts`),
    containment and fold repair. Returns the x-y (n, 2), the vertices pulled inside, the folds left
    and the repair's counts."""
    clock = _Clock() if clock is None else clock
    if proxy is None:
        proxy = len(front) > PROXY_THRESHOLD
    if proxy:
        xy, proxy_vertices = _arap_proxy(front, faces, loop, targets, contour, clock)
    else:
        xy, proxy_vertices = _arap(front, faces, loop, targets, clock), 0
    end_on = 0
    if parts is not None:
        xy, end_on = parts.solve(xy)
        clock.lap("end_on")
    xy, spilled = contain(xy, loop, contour.mask, contour.pixel_to_stage)
    xy, flipped, folds = repair_folds_near(front[:, :2], xy, faces, loop)
    xy, flipped, folds["containedAfterRepair"] = contain_again(
        front[:, :2], xy, faces, loop, contour, flipped
    )
    xy, flipped, folds["liftedToGround"] = lift_to_ground(front[:, :2], xy, faces, loop, contour, flipped)
    folds["proxyVertices"] = int(proxy_vertices)
    folds["endOnParts"] = int(end_on)
    clock.lap("foldover")
    return xy, spilled, flipped, folds


def _arap_proxy(front, faces, loop, targets, contour: Contour, clock: _Clock) -> np.ndarray:
    """Step 4 through a proxy: ARAP, containment and fold repair of the proxy, carried to every vertex
    (n, 2); the loop lands exactly on ``targets`` (the full mesh's repair follows in the caller).
    Returns the positions and the proxy's vertex count."""
    height = max(float(np.ptp(front[:, 1])), 1e-12)
    deformer = ProxyARAPDeformer(front, faces, loop, links=coincident_pairs(front, 1e-6 * height))
    clock.lap("arap_factor")
    pxy = deformer.solve_proxy(targets)
    if not np.all(np.isfinite(pxy)):
        raise FitError("the ARAP solve produced non-finite positions")
    clock.lap("arap_solve")
    pv, ploop = deformer.proxy.vertices, np.arange(len(loop))
    pxy, _ = contain(pxy, ploop, contour.mask, contour.pixel_to_stage)
    # every proxy triangle is repaired (front- and back-facing alike): a full triangle inside a proxy
    # triangle turns over with it, whichever way the proxy triangle faces
    pxy, _, _ = repair_folds(front[pv, :2], pxy, deformer.proxy.facing_front(), ploop)
    clock.lap("proxy_foldover")
    return deformer.carry(pxy, targets), len(pv)
