"""Step 3 of the fit: the correspondences between the silhouette loop S and the contour loop C.

Given ones (an edited stage), a correspondence file's pairs, or found automatically
(:func:`charanim_usd.fit.correspondence.auto_correspondences`): landmarks on the contour guided by the
drawing's annotations where they agree with it, and the joints of limbs drawn as strokes pinned
where the drawing's estimated pose (:class:`~charanim_usd.fit.pose.DrawingPose`) has them.
"""

from __future__ import annotations

import numpy as np

from charanim_usd.core.geometry import transform_points_2d
from charanim_usd.fit.annotations import annotation_roles
from charanim_usd.fit.contour import Contour
from charanim_usd.fit.correspondence import auto_correspondences, correspondences_from_pairs

__all__ = ["fit_correspondences", "auto_pairs"]


def fit_correspondences(template, sil_xy, contour, joints_front, given, file_pairs, annotations, drawn=None):
    """Step 3: the ``given`` correspondences, else those of a file's pairs (``file_pairs``: the pair
    objects and the file's name), else found automatically (:func:`auto_pairs`, with the drawing's
    pose ``drawn`` when there is one); rounded to the float32 contour parameters the stage stores and
    validated. Returns (Correspondences, source name)."""
    if given is not None:
        corr, source = given, "given"
    elif file_pairs is not None:
        pairs, name = file_pairs
        corr = correspondences_from_pairs(pairs, contour.points_px, len(sil_xy), where=str(name))
        source = "file"
    else:
        corr, source = auto_pairs(template, sil_xy, contour, joints_front, annotations, drawn)
    # the stage stores the contour parameters as float32: fit with exactly the values it will store,
    # so that fitting again from the written stage (the edit loop) reproduces this fit
    corr.contour_u = corr.contour_u.astype(np.float32).astype(np.float64) % 1.0
    corr.validate(len(sil_xy))
    return corr, source


def auto_pairs(template, sil_xy, contour: Contour, joints_front, annotations, drawn=None):
    """Step 3 without given pairs: correspondences from landmarks, guided on the contour by the
    annotations when there are some (less the roles the drawing's pose ``drawn`` rejected, which
    contradict the drawing). The joints of limbs drawn as strokes are pinned where the drawing's
    pose has them (:meth:`~charanim_usd.fit.pose.DrawingPose.stroke_joints`): along a stroke the
    outline's arc length says nothing of where the elbow or the wrist is. Returns (Correspondences,
    source name)."""
    contour_joints = None
    source = "auto"
    if annotations is not None:
        contour_joints = annotation_roles(
            annotations, lambda px: transform_points_2d(px, contour.pixel_to_stage)
        )
        rejected = () if drawn is None else tuple(drawn.rejected)
        contour_joints = {r: p for r, p in contour_joints.items() if r not in rejected}
        source = "annotations"
    pins, pinned, annotated = None, [], []
    if drawn is not None and drawn.joints and drawn.strokes:
        pins = {
            r: transform_points_2d(np.asarray(p, dtype=np.float64)[None], contour.pixel_to_stage)[0]
            for r, p in drawn.joints.items()
        }
        pinned = drawn.stroke_joints()
        annotated = [r for r in pinned if drawn.sources.get(r) == "annotation"]
    corr = auto_correspondences(
        sil_xy,
        contour.points,
        joints_xy=joints_front[:, :2],
        joint_names=template.joint_names,
        parents=template.parents,
        contour_joints=contour_joints,
        pins=pins,
        pinned=pinned,
        pins_annotated=annotated,
    )
    return corr, source
