"""The quality gate of a fit: its figures (:mod:`charanim_usd.checks.quality`) measured on the arrays
of a :class:`~charanim_usd.fit.pipeline.FitResult`, of the baked texture and of the animated mesh.

:func:`fit_quality` runs after every fit (``charanim fit``, ``run``, ``batch``);
:func:`texture_figure` and :func:`animation_figures` add the texture's and the motions' figures in
``run``. The layers write the result to ``report.json`` (``quality``) and to ``CharanimFitAPI``
(``charanim:fit:verdict``, ``charanim:fit:quality``) and raise :class:`PoorFitError` on ``fail``
unless told to keep a poor fit.
"""

from __future__ import annotations

import numpy as np

from charanim_usd.checks.quality import (
    Figure,
    Quality,
    drawing_coverage,
    mesh_figures,
    outside_distances,
    turned_over,
)
from charanim_usd.fit.annotations import annotation_roles
from charanim_usd.fit.landmarks import joint_roles
from charanim_usd.fit.pipeline import template_arrays
from charanim_usd.core.geometry import transform_points_2d

__all__ = ["fit_quality", "texture_figure", "animation_figures", "vertex_namer", "dominant_joints"]


def dominant_joints(joint_indices: np.ndarray, joint_weights: np.ndarray) -> np.ndarray:
    """The joint (N,) that moves each point most: its influence of largest weight."""
    return joint_indices[np.arange(len(joint_indices)), np.argmax(joint_weights, axis=1)]


def vertex_namer(mesh_paths, offsets):
    """``name(v) -> "vertex i of /Mesh"`` for a vertex ``v`` of the meshes concatenated at ``offsets``."""
    offsets = np.asarray(offsets)

    def name(v: int) -> str:
        m = int(np.searchsorted(offsets, v, side="right") - 1)
        return f"vertex {v - int(offsets[m])} of {mesh_paths[m]}"

    return name


def fit_quality(result, levels=None, annotations=None) -> Quality:
    """The figures of a fit, judged against ``levels``.

    Parameters
    ----------
    result : FitResult
    levels : dict of str -> Threshold, optional
        :data:`~charanim_usd.checks.quality.DEFAULT_LEVELS` by default.
    annotations : Annotations, optional
        The drawing's joint annotations, for ``jointError``.

    Returns
    -------
    Quality
        ``outsideSilhouette``, ``longestEdge``, ``edgeGrowth``, ``triangleGrowth``, ``depthRatio``,
        ``boneDepthRatio``, ``turnedOver``, ``silhouetteIoU`` and (with annotations) ``jointError``.
    """
    tpl = result.template
    front_t, faces, offsets, ji, jw = template_arrays(tpl)
    fitted = np.asarray(result.front_points, dtype=np.float64)
    contour = result.contour
    height = float(np.ptp(contour.points[:, 1]))
    bone = dominant_joints(ji, jw)
    names = tpl.joint_names
    where = vertex_namer([m.path for m in tpl.meshes], offsets)
    quality = Quality(levels)

    out = outside_distances(fitted[:, :2], contour.mask, contour.pixel_to_stage) / height
    v = int(np.argmax(out))
    quality.add(
        Figure(
            "outsideSilhouette",
            float(out[v]),
            f"{where(v)}, bone {names[int(bone[v])]}",
            {"above002": int(np.count_nonzero(out > 0.02))},
        )
    )
    quality.extend(mesh_figures(fitted, front_t, faces, height, bone=bone, names=names, where=where))
    count, front, flipped = turned_over(front_t[:, :2], fitted[:, :2], faces)
    detail = {"count": count}
    quality.add(
        Figure(
            "turnedOver",
            count / max(front, 1),
            f"triangle {int(flipped[0])} ({where(int(faces[flipped[0], 0]))})" if count else "",
            detail,
        )
    )
    quality.add(Figure("silhouetteIoU", float(result.iou)))
    if annotations is not None and result.joints_front is not None:
        figure = _joint_error(annotations, contour, tpl, result.joints_front, height)
        if figure is not None:
            quality.add(figure)
    return quality


def _joint_error(annotations, contour, tpl, joints_front, height) -> Figure | None:
    """Largest distance (in heights) between an annotated joint and the fitted joint of its role."""
    ann = annotation_roles(annotations, lambda px: transform_points_2d(px, contour.pixel_to_stage))
    roles = joint_roles(tpl.joint_names, tpl.parents)
    common = [r for r in ann if r in roles]
    if not common:
        return None
    err = {r: float(np.linalg.norm(joints_front[roles[r], :2] - ann[r])) / height for r in common}
    worst = max(err, key=err.get)
    return Figure(
        "jointError",
        err[worst],
        f"joint {tpl.joint_names[roles[worst]]} (annotation role {worst})",
        {"median": round(float(np.median(list(err.values()))), 6), "joints": len(err)},
    )


def texture_figure(texel_px: np.ndarray, mask: np.ndarray, resolution: int) -> Figure:
    """``textureCoverage`` of a bake: :func:`~charanim_usd.checks.quality.drawing_coverage` of the
    pixels (S, 2) its front-seen texels sample."""
    return Figure("textureCoverage", drawing_coverage(texel_px, mask, resolution))


def animation_figures(posed_frames, faces, reference, height: float, where=None) -> list:
    """``animatedLongestEdge`` and ``animatedEdgeGrowth``: the worst over sampled frames.

    Parameters
    ----------
    posed_frames : iterable of (label, ndarray (N, 3))
        Skinned points at sampled frames (any frame of reference; lengths only), labelled for messages
        (e.g. ``"walk frame 12"``).
    faces : ndarray of int, shape (M, 3)
    reference : ndarray, shape (N, 3)
        The template's rest points in the same units.
    height : float
        The character's height.
    """
    worst: dict[str, Figure] = {}
    for label, points in posed_frames:
        for f in mesh_figures(points, reference, faces, height, where=where, prefix="animated"):
            if f.name not in worst or f.value > worst[f.name].value:
                f.where = f"{label}, {f.where}" if f.where else label
                worst[f.name] = f
    return list(worst.values())
