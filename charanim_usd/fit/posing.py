"""Posing a template in the front plane, and carrying a posed shape back to the rest pose.

The fit deforms the template's front view onto the drawing. A drawing whose arms are raised or
whose legs are apart is far from the template's rest pose, so the template is first posed like the
drawing: each limb bone (upper arm, forearm, thigh, shin) is rotated about the front view's z axis
(the viewing axis) at its root joint so that its projected direction matches the drawing's, within
:data:`LIMITS`. The mesh follows by linear blend skinning with the template's own weights. The fit
then starts from a shape that is already close.

Rotations about the viewing axis leave every depth unchanged, so a pose is one angle per joint and
both directions are closed-form: :meth:`FrontPose.pose` skins rest points into the pose and
:meth:`FrontPose.unpose` inverts each vertex's blended transform (a 2x2 matrix and a translation), so
posing the unposed result again reproduces it to rounding. The fitted skeleton's rest joints are the
posed joints with the pose's rotations undone bone by bone (the bone lengths the fit found, the rest
pose's bone directions): the rest pose stays the template's own (a T-pose for the bundled template, an
A-pose for CesiumMan), which is the pose the retargeting measures its bone directions against.

All arrays are front view space (x right, y up, z toward the viewer).
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np

from charanim_usd.core.geometry import transform_points_2d
from charanim_usd.core.hierarchy import topological_order

__all__ = [
    "LIMITS",
    "LIMB_BONES",
    "MIN_DEGREES",
    "FrontPose",
    "Posing",
    "solve_front_pose",
    "pose_front",
    "fitted_pose",
    "pose_step",
    "replace_placement",
]

log = logging.getLogger(__name__)

#: A limb bone within this many degrees of the drawing's is left as the template has it (the shape
#: fit absorbs such a difference; posing it would only move the mesh for nothing).
MIN_DEGREES = 6.0

#: Bounds (degrees) of the front-plane rotation at a limb joint, relative to the template's rest
#: pose: the upper arm swings from above the head to below the hip, a thigh up to 100 degrees out or
#: across, the elbow and knee bend up to 150 degrees either way (the front view cannot tell a
#: forward bend from a backward one).
LIMITS: dict[str, tuple[float, float]] = {
    "shoulder": (-170.0, 170.0),
    "elbow": (-150.0, 150.0),
    "upleg": (-100.0, 100.0),
    "knee": (-150.0, 150.0),
}

#: Limb bones as (root role, tip role), root before tip along each chain.
LIMB_BONES: tuple[tuple[str, str], ...] = tuple(
    (f"{side}_{a}", f"{side}_{b}")
    for side in ("left", "right")
    for a, b in (("shoulder", "elbow"), ("elbow", "hand"), ("upleg", "knee"), ("knee", "foot"))
)


def _rot(theta: np.ndarray) -> np.ndarray:
    """Row-vector 2D rotations (k, 2, 2) by ``theta`` (k,) radians: ``p @ R`` turns ``p``."""
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], -2)


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


class FrontPose:
    """Front-plane rotations of a skeleton's joints, applied to points by linear blend skinning.

    Parameters
    ----------
    joints : ndarray, shape (J, 3)
        Rest joint positions (front view).
    parents : ndarray of int, shape (J,)
        Parent of each joint, -1 for roots.
    angles : ndarray, shape (J,)
        Rotation (radians, counter-clockwise seen from the front) of each joint's subtree about the
        joint, relative to its parent.
    """

    def __init__(self, joints, parents, angles):
        self.rest_joints = np.asarray(joints, dtype=np.float64)
        self.parents = np.asarray(parents, dtype=np.int64)
        self.angles = np.asarray(angles, dtype=np.float64)
        self.order = topological_order(self.parents)
        theta = np.zeros(len(self.angles))
        for j in self.order:
            p = self.parents[j]
            theta[j] = self.angles[j] + (theta[p] if p >= 0 else 0.0)
        #: World rotation angle (J,) of each joint's frame.
        self.theta = theta
        self.rot = _rot(theta)
        #: Posed joint positions (J, 3).
        self.joints = self.forward(self.rest_joints)

    @property
    def is_rest(self) -> bool:
        return not np.any(self.angles)

    def forward(self, rest_joints) -> np.ndarray:
        """Posed positions (J, 3) of rest joints ``rest_joints`` (J, 3) under this pose's rotations."""
        r = np.asarray(rest_joints, dtype=np.float64)
        out = r.copy()
        for j in self.order:
            p = self.parents[j]
            if p >= 0:
                out[j, :2] = out[p, :2] + (r[j, :2] - r[p, :2]) @ self.rot[p]
        return out

    def backward(self, posed_joints) -> np.ndarray:
        """Rest positions (J, 3) of posed joints (J, 3): each bone turned back by its parent's angle."""
        q = np.asarray(posed_joints, dtype=np.float64)
        out = q.copy()
        for j in self.order:
            p = self.parents[j]
            if p >= 0:
                out[j, :2] = out[p, :2] + (q[j, :2] - q[p, :2]) @ self.rot[p].T
        return out

    def _blend(self, joint_indices, joint_weights, rest_joints, posed_joints):
        """Each vertex's blended 2x2 matrix (n, 2, 2) and translation (n, 2); unbound ones identity."""
        ji = np.asarray(joint_indices, dtype=np.int64)
        jw = np.asarray(joint_weights, dtype=np.float64)
        wsum = jw.sum(axis=1, keepdims=True)
        bound = wsum[:, 0] > 1e-12
        w = np.divide(jw, wsum, out=np.zeros_like(jw), where=wsum > 1e-12)
        # per joint: p' = p_j + (x - r_j) R_j  ->  x R_j + (p_j - r_j R_j)
        shift = posed_joints[:, :2] - np.einsum("ji,jik->jk", rest_joints[:, :2], self.rot)
        a = np.einsum("nk,nkij->nij", w, self.rot[ji])
        t = np.einsum("nk,nki->ni", w, shift[ji])
        a[~bound] = np.eye(2)
        t[~bound] = 0.0
        return a, t

    def pose(self, points, joint_indices, joint_weights) -> np.ndarray:
        """Rest points (n, 3) skinned into the pose (n, 3) with influences (n, k) (weights normalized)."""
        pts = np.asarray(points, dtype=np.float64)
        a, t = self._blend(joint_indices, joint_weights, self.rest_joints, self.joints)
        out = pts.copy()
        out[:, :2] = np.einsum("ni,nij->nj", pts[:, :2], a) + t
        return out

    def unpose(self, posed_points, posed_joints, joint_indices, joint_weights):
        """Posed points (n, 3) and joints (J, 3) carried back to the rest pose.

        Returns
        -------
        points : ndarray, shape (n, 3)
            The rest points whose skinning into the pose (with the returned joints) is ``posed_points``.
        joints : ndarray, shape (J, 3)
            :meth:`backward` of ``posed_joints``.
        """
        q = np.asarray(posed_points, dtype=np.float64)
        pj = np.asarray(posed_joints, dtype=np.float64)
        rest = self.backward(pj)
        a, t = self._blend(joint_indices, joint_weights, rest, pj)
        det = a[:, 0, 0] * a[:, 1, 1] - a[:, 0, 1] * a[:, 1, 0]
        det = np.where(np.abs(det) < 1e-6, 1e-6, det)
        inv = (
            np.stack([np.stack([a[:, 1, 1], -a[:, 0, 1]], -1), np.stack([-a[:, 1, 0], a[:, 0, 0]], -1)], -2)
            / det[:, None, None]
        )
        out = q.copy()
        out[:, :2] = np.einsum("ni,nij->nj", q[:, :2] - t, inv)
        return out, rest

    @classmethod
    def from_degrees(cls, joints, parents, joint_names, degrees: dict) -> FrontPose:
        """A pose from joint name -> degrees (the ``poseAngles`` of a fit's parameters); names not in
        ``joint_names`` are ignored."""
        names = [str(n) for n in joint_names]
        angles = np.zeros(len(names))
        for name, deg in (degrees or {}).items():
            if name in names:
                angles[names.index(name)] = np.radians(float(deg))
        return cls(joints, parents, angles)

    def reposed(self, rest_joints) -> FrontPose:
        """The same angles on other rest joints (J, 3) (e.g. the fitted skeleton's)."""
        return FrontPose(rest_joints, self.parents, self.angles)


def fitted_pose(pose: FrontPose, fitted_joints, roles: dict) -> FrontPose:
    """The pose of a fitted skeleton: the posed limbs' angles re-solved so that the template's rest
    bones point like the fitted (posed) joints ``fitted_joints`` (J, 3), every bone of a limb that
    was posed (the forearm of a posed arm too). Carrying the fit back with it gives those limbs the
    template's rest directions exactly (a clean T- or A-pose), whatever the fit moved the joints
    by; limbs the pose left at rest stay so."""
    posed = {int(j) for j in np.flatnonzero(pose.angles)}
    chains = {}  # (side, limb) -> its bones; a limb any bone of which was posed is re-solved whole
    for a, b in LIMB_BONES:
        limb = "arm" if b.endswith(("elbow", "hand")) else "leg"
        chains.setdefault((a.split("_", 1)[0], limb), []).append((a, b))
    targets = {}
    for bones in chains.values():
        bones = [(a, b) for a, b in bones if a in roles and b in roles]
        if any(int(pose.parents[roles[b]]) in posed for _, b in bones):
            for a, b in bones:
                targets[a] = fitted_joints[roles[a], :2]
                targets[b] = fitted_joints[roles[b], :2]
    refined, _ = solve_front_pose(pose.rest_joints, pose.parents, roles, targets)
    return refined


def pose_front(template, front, joint_indices, joint_weights, degrees) -> np.ndarray:
    """A template's (or a fitted stage's) front view (N, 3) skinned into a fit's ``poseAngles``
    (joint name -> degrees; empty or None: unchanged), about its own rest joints."""
    if not degrees:
        return front
    joints = template.to_front(template.joint_positions())
    pose = FrontPose.from_degrees(joints, template.parents, template.joint_names, degrees)
    return pose.pose(front, joint_indices, joint_weights)


def solve_front_pose(joints, parents, roles: dict, targets: dict, min_degrees: float = 0.0):
    """The limb rotations that turn the template's bones toward the drawing's.

    Parameters
    ----------
    joints : ndarray, shape (J, 3)
        Rest joints (front view).
    parents : ndarray of int, shape (J,)
    roles : dict of str -> int
        Joint role -> joint index (:func:`charanim_usd.fit.landmarks.joint_roles`).
    targets : dict of str -> ndarray (2,)
        The drawing's joints by role, in any frame that is a similarity of the front view without a
        reflection (y up): only bone directions are used.

    Each bone turns about its tip joint's parent (the upper arm about the shoulder, the thigh about
    the hip joint the thigh's mesh is bound to), toward the direction of the drawing's bone.

    Returns
    -------
    pose : FrontPose
    degrees : dict of str -> float
        The rotation applied at each limb root role, in degrees (clamped to :data:`LIMITS`; a turn
        smaller than ``min_degrees`` is not applied).
    """
    J = len(joints)
    angles = np.zeros(J)
    degrees: dict[str, float] = {}
    pose = FrontPose(joints, parents, angles)
    for a, b in LIMB_BONES:
        if a not in roles or b not in roles or a not in targets or b not in targets:
            continue
        jb = roles[b]
        ja = int(parents[jb]) if parents[jb] >= 0 else roles[a]  # the joint the bone turns about
        cur = pose.joints[jb, :2] - pose.joints[ja, :2]
        want = np.asarray(targets[b], float) - np.asarray(targets[a], float)
        if np.linalg.norm(cur) < 1e-9 or np.linalg.norm(want) < 1e-9:
            continue
        delta = _wrap(np.arctan2(want[1], want[0]) - np.arctan2(cur[1], cur[0]))
        if abs(np.degrees(delta)) < min_degrees:
            continue
        lo, hi = LIMITS[a.split("_", 1)[1]]
        total = np.clip(np.degrees(angles[ja] + delta), lo, hi)
        angles[ja] = np.radians(total)
        degrees[a] = round(float(total), 3)
        pose = FrontPose(joints, parents, angles)
    return pose, degrees


@dataclass
class Posing:
    """The pose a fit starts from: the template's rotations and the drawing's pose they came from.

    Attributes
    ----------
    pose : FrontPose
    drawing : DrawingPose
        The drawing's joints and their sources (empty when the angles were given).
    source : str
        ``"drawing"`` (estimated) or ``"given"``.
    """

    pose: FrontPose
    drawing: object
    source: str
    checks: dict = dataclasses.field(default_factory=dict)
    start: FrontPose | None = None

    def parameters(self, joint_names) -> dict:
        """JSON-ready: ``poseAngles`` (joint name -> degrees, the non-zero ones: the fitted skeleton's
        pose, which skins the stored rest meshes onto the drawing), ``poseStartAngles`` (the pose the
        fit started from: a refit from the stage starts there again), ``poseSource`` and
        ``poseLimbChecks``."""

        def named(pose):
            return {
                str(joint_names[j]): round(float(np.degrees(a)), 6)
                for j, a in enumerate(pose.angles)
                if a != 0.0
            }

        out = {
            "poseAngles": named(self.pose),
            "poseStartAngles": named(self.start or self.pose),
            "poseSource": self.source,
            "poseLimbChecks": self.checks,
        }
        if self.drawing.rejected:
            out["rejectedAnnotations"] = dict(self.drawing.rejected)
        return out


def pose_step(
    template, rest_front, faces, influences, rest_joints, contour, annotations=None, pose_angles=None
):
    """The fit's first step: the drawing's pose and the template posed like it.

    Parameters
    ----------
    template : Template
    rest_front : ndarray, shape (N, 3)
        The template's front view (:func:`~charanim_usd.fit.pipeline.template_arrays`).
    faces : ndarray of int, shape (M, 3)
    influences : (ndarray (N, k) of int, ndarray (N, k))
        Joint indices and weights of every point.
    rest_joints : ndarray, shape (J, 3)
        The template's front-view joints.
    contour : Contour
        The drawing's contour, put on the template's rest front view.
    annotations : Annotations, optional
    pose_angles : dict of str -> float, optional
        Joint name -> degrees: use these instead of estimating the drawing's pose.

    Returns
    -------
    Posing
    """
    from charanim_usd.fit.annotations import annotation_roles
    from charanim_usd.fit.landmarks import joint_roles
    from charanim_usd.fit.pose import DrawingPose, PoseEstimator

    names = list(template.joint_names)
    ji, jw = influences
    if pose_angles is not None:
        pose = FrontPose.from_degrees(rest_joints, template.parents, names, pose_angles)
        return Posing(pose, DrawingPose(), "given")
    roles = joint_roles(names, template.parents)
    estimator = PoseEstimator(rest_front[:, :2], faces, rest_joints[:, :2], roles)
    ann = None
    if annotations is not None:
        ann = annotation_roles(annotations, lambda px: np.asarray(px, float), warn_unknown=False)
    drawing = estimator.estimate(contour.shape_mask, contour.points_px, contour.pixel_to_stage, ann)
    targets = {
        r: transform_points_2d(np.asarray(p, float)[None], contour.pixel_to_stage)[0]
        for r, p in drawing.joints.items()
    }
    pose, _ = solve_front_pose(rest_joints, template.parents, roles, targets, MIN_DEGREES)
    pose, checks = _kept_limbs(pose, rest_front, faces, ji, jw, contour, roles, template.parents)
    return Posing(pose, drawing, "drawing", checks)


#: A limb's rotation is kept when it raises the posed template's overlap (IoU) with the drawing by
#: more than this.
KEEP_GAIN = 0.003


def _overlap(front_xy, faces, contour, place, rows: int = 192) -> float:
    """IoU of a front view (n, 2) with the drawing's mask, the drawing put on the bounding box of
    ``place`` (n, 2) like the contour is put on the template, on a grid of about ``rows`` rows."""
    from charanim_usd.core.raster import rasterize_triangles
    from charanim_usd.fit.contour import similarity_to_bbox

    mask = np.asarray(contour.shape_mask, dtype=bool)
    ys = np.nonzero(mask.any(axis=1))[0]
    k = max(1, int(np.ptp(ys) // rows))
    small = mask[::k, ::k]
    m = similarity_to_bbox(contour.points_px, np.array([place.min(axis=0), place.max(axis=0)]))
    px = (transform_points_2d(front_xy, np.linalg.inv(m)) - 0.5) / k + 0.5
    _, x, y, _ = rasterize_triangles(px[faces], small.shape[1], small.shape[0])
    covered = np.zeros(small.shape, dtype=bool)
    covered[y, x] = True
    union = np.count_nonzero(covered | small)
    return float(np.count_nonzero(covered & small) / union) if union else 0.0


def _kept_limbs(pose: FrontPose, rest_front, faces, ji, jw, contour, roles: dict, parents):
    """The pose without the limbs whose rotation takes the template away from the drawing.

    Starting from the whole estimated pose, a limb (an arm: its shoulder and elbow; a leg: its hip and
    knee) goes back to the rest pose when that makes the posed template's front view overlap the
    drawing's silhouette at least as well (the rotation must earn more than :data:`KEEP_GAIN` IoU,
    the drawing placed on the whole pose's box): a wrong estimate (a tuft of hair taken for a hand)
    is not applied.
    Returns the pose and, per limb, ``[IoU posed, IoU with the limb at rest, kept]``.
    """
    angles = pose.angles.copy()
    place = pose.pose(rest_front, ji, jw)[:, :2]
    best = _overlap(place, faces, contour, place)
    checks = {}
    for side in ("left", "right"):
        for limb, parts in (("arm", ("elbow", "hand")), ("leg", ("knee", "foot"))):
            joints = [int(parents[roles[f"{side}_{p}"]]) for p in parts if f"{side}_{p}" in roles]
            joints = [j for j in joints if j >= 0 and angles[j] != 0.0]
            if not joints:
                continue
            trial = angles.copy()
            trial[joints] = 0.0
            posed = FrontPose(pose.rest_joints, parents, trial).pose(rest_front, ji, jw)
            score = _overlap(posed[:, :2], faces, contour, place)
            keep = best - score > KEEP_GAIN
            checks[f"{side}_{limb}"] = [round(best, 4), round(score, 4), bool(keep)]
            if not keep:
                angles, best = trial, score
    return FrontPose(pose.rest_joints, parents, angles), checks


def replace_placement(contour, sil_xy):
    """The contour put on the bounding box of another silhouette loop (n, 2) (the posed template's),
    by the same rule as :func:`~charanim_usd.fit.contour.similarity_to_bbox`."""
    from charanim_usd.fit.contour import similarity_to_bbox

    box = np.array([sil_xy.min(axis=0), sil_xy.max(axis=0)])
    m = similarity_to_bbox(contour.points_px, box)
    return dataclasses.replace(contour, points=transform_points_2d(contour.points_px, m), pixel_to_stage=m)
