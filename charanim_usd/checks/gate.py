"""The quality gate of a fit: its figures (:mod:`charanim_usd.checks.quality`) measured on the arrays
of a :class:`~charanim_usd.fit.pipeline.FitResult`, of the baked texture and of the animated mesh.

:func:`fit_quality` runs after every fit (``charanim fit``, ``run``, ``batch``);
:func:`texture_figure` and :func:`animation_figures` add the texture's and the motions' figures in
``run``. The layers write the result to ``report.json`` (``quality``) and to ``CharanimFitAPI``
(``charanim:fit:verdict``, ``charanim:fit:quality``) and raise :class:`PoorFitError` on ``fail``
unless told to keep a poor fit.
"""

from __future__ import annotations

import logging

import numpy as np

from charanim_usd.checks.depth import depth_figure
from charanim_usd.checks.quality import (
    Figure,
    Quality,
    drawing_coverage,
    mesh_figures,
    outside_distances,
    turned_over,
    uncovered_parts,
)
from charanim_usd.errors import PoorFitError
from charanim_usd.fit.annotations import annotation_roles
from charanim_usd.fit.landmarks import joint_roles
from charanim_usd.fit.pipeline import template_arrays
from charanim_usd.core.geometry import transform_points_2d

__all__ = [
    "fit_quality",
    "enforce",
    "outside_figure",
    "turned_over_figure",
    "texture_figure",
    "animation_figures",
    "vertex_namer",
    "dominant_joints",
]

log = logging.getLogger(__name__)


def enforce(quality: Quality, where, keep_poor_fit: bool = False, added=None) -> dict:
    """Act on a verdict: raise :class:`PoorFitError` on ``fail`` unless ``keep_poor_fit``, else log
    one line naming the worst figure and return the figures, JSON-ready.

    Parameters
    ----------
    quality : Quality
    where : str or path-like
        Names the drawing in the line.
    keep_poor_fit : bool
    added : sequence of str, optional
        The figures a later step just added to a judged fit (the texture's, the motions'): the line
        is logged (as a warning) only when one of them is not at ``pass``. Without it the line is
        logged at INFO on ``pass`` and as a warning otherwise.
    """
    line = f"{where}: {quality.line()}"
    if quality.verdict == "fail" and not keep_poor_fit:
        raise PoorFitError(f"{line}; nothing written (--keep-poor-fit keeps it, --gate changes a level)")
    if added is None:
        log.log(logging.INFO if quality.verdict == "pass" else logging.WARNING, "%s", line)
    elif any(quality.figures[n].level != "pass" for n in added if n in quality.figures):
        log.warning("%s", line)
    return quality.to_json()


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
        ``boneDepthRatio``, ``turnedOver``, ``partDepth``, ``silhouetteIoU`` and (with annotations)
        ``jointError``.
    """
    tpl = result.template
    front_t, faces, offsets, ji, jw = template_arrays(tpl)
    rest_t = front_t
    if getattr(result, "reference_front", None) is not None:
        front_t = np.asarray(result.reference_front, dtype=np.float64)
    fitted = np.asarray(result.front_points, dtype=np.float64)
    contour = result.contour
    height = float(np.ptp(contour.points[:, 1]))
    bone = dominant_joints(ji, jw)
    names = tpl.joint_names
    where = vertex_namer([m.path for m in tpl.meshes], offsets)
    quality = Quality(levels)

    quality.add(
        outside_figure(fitted[:, :2], contour.mask, contour.pixel_to_stage, height, where, bone, names)
    )
    quality.extend(mesh_figures(fitted, front_t, faces, height, bone=bone, names=names, where=where))
    quality.add(turned_over_figure(front_t[:, :2], fitted[:, :2], faces, where))
    if result.joints_front is not None:
        quality.add(
            depth_figure(
                fitted,
                rest_t,
                bone,
                result.joints_front,
                tpl.to_front(tpl.joint_positions()),
                tpl.parents,
                names,
                joint_roles(names, tpl.parents).get("head"),
            )
        )
    quality.add(Figure("silhouetteIoU", float(result.iou)))
    quality.add(uncovered_figure(fitted[:, :2], faces, contour.mask, contour.pixel_to_stage, result.covered))
    quality.add(
        extra_parts_figure(contour, front_t[result.silhouette, :2], fitted[result.silhouette, :2], height)
    )
    if annotations is not None and result.joints_front is not None:
        figure = _joint_error(annotations, contour, tpl, result.joints_front, height)
        if figure is not None:
            quality.add(figure)
    return quality


def uncovered_figure(front_xy, faces, mask, pixel_to_stage, covered=None) -> Figure:
    """``uncoveredDrawing``: the parts of the drawing the template cannot cover, named by where they
    are in the image (:func:`~charanim_usd.checks.quality.uncovered_parts`)."""
    share, parts = uncovered_parts(front_xy, faces, mask, pixel_to_stage, covered=covered)
    where = ", ".join(f"pixel ({x:.0f}, {y:.0f}) ({s:.1%})" for x, y, s in parts[:4])
    if len(parts) > 4:
        where += f" and {len(parts) - 4} more"
    return Figure(
        "uncoveredDrawing",
        share,
        f"parts of the drawing the template does not cover: {where}" if parts else "",
        {"parts": [[round(x, 1), round(y, 1), round(s, 6)] for x, y, s in parts]},
    )


def extra_parts_figure(contour, template_loop, fitted_loop, height: float, near: float = 0.12) -> Figure:
    """``extraParts``: parts of the drawing (a third pair of arms, antennae) the template has no limb
    for: those the fit cut off its contour and left uncovered (``contour.extra_parts``,
    :mod:`charanim_usd.fit.extra_parts`), and the protrusions of the fitted contour
    (:mod:`charanim_usd.fit.structure`) farther than ``near`` heights from every protrusion tip of the
    template's silhouette where the fit put it (stretched over). Each is named by its tip's pixel and
    where it is on the drawing (``upper left``...).

    Parameters
    ----------
    contour : Contour
    template_loop, fitted_loop : ndarray, shape (n, 2)
        The template's silhouette loop in its front view, and the same vertices fitted.
    height : float
    """
    from charanim_usd.core.raster import to_pixels
    from charanim_usd.fit.structure import silhouette_structure

    drawing = silhouette_structure(contour.points)
    template = silhouette_structure(template_loop)
    fitted_tips = fitted_loop[template.indices]
    if len(fitted_tips) and len(drawing.tips):
        d = np.linalg.norm(drawing.tips[:, None, :] - fitted_tips[None, :, :], axis=2).min(axis=1)
    else:
        d = np.full(len(drawing.tips), np.inf)
    cut = list(contour.extra_parts or ())
    # a contour with parts cut off has its protrusions matched to the template's already (its own
    # radius peaks along a kept, bent arm are no extra parts)
    far = drawing.tips[d > near * height] if not cut else np.zeros((0, 2))
    stretched = to_pixels(far, contour.pixel_to_stage).reshape(-1, 2)
    rows, cols = np.nonzero(np.asarray(contour.mask, dtype=bool))
    box = np.array([[cols.min(), rows.min()], [cols.max() + 1, rows.max() + 1]], dtype=np.float64)
    names = [
        f"{_screen_place(p.tip, box)} at pixel ({p.tip[0]:.0f}, {p.tip[1]:.0f}), {p.share:.1%} of the drawing, not covered"
        for p in cut
    ]
    names += [
        f"{_screen_place(xy, box)} at pixel ({xy[0]:.0f}, {xy[1]:.0f}), stretched over" for xy in stretched
    ]
    where = "; ".join(names[:8]) + (f" and {len(names) - 8} more" if len(names) > 8 else "")
    return Figure(
        "extraParts",
        float(len(names)),
        f"parts of the drawing the template has no limb for: {where}" if names else "",
        {
            "tips": [[round(float(x), 1), round(float(y), 1)] for x, y in stretched],
            "cut": [{k: v for k, v in p.to_json().items() if k != "outlinePx"} for p in cut],
        },
    )


def _screen_place(px, box) -> str:
    """Where a pixel (2,) is on a drawing of box ``[[x0, y0], [x1, y1]]`` (pixels, y down): ``top``,
    ``upper left``, ``lower right``, ``bottom``..."""
    (x0, y0), (x1, y1) = box
    fx = (float(px[0]) - x0) / max(x1 - x0, 1e-9)
    fy = (float(px[1]) - y0) / max(y1 - y0, 1e-9)
    vertical = "top" if fy < 0.2 else "upper" if fy < 0.45 else "lower" if fy < 0.8 else "bottom"
    side = "left" if fx < 0.4 else "right" if fx > 0.6 else ""
    if not side:
        return {"upper": "upper middle", "lower": "lower middle"}.get(vertical, vertical)
    return f"{vertical} {side}"


def outside_figure(front_xy, mask, pixel_to_stage, height: float, where, bone, names) -> Figure:
    """``outsideSilhouette``: the farthest point (N, 2) outside the silhouette, in heights, with its
    vertex and bone named (``where(v)``, ``names[bone[v]]``)."""
    out = outside_distances(front_xy, mask, pixel_to_stage) / height
    v = int(np.argmax(out))
    return Figure(
        "outsideSilhouette",
        float(out[v]),
        f"{where(v)}, bone {names[int(bone[v])]}",
        {"above002": int(np.count_nonzero(out > 0.02))},
    )


def turned_over_figure(reference_xy, xy, faces, where) -> Figure:
    """``turnedOver``: the fraction of the template's front-facing triangles the fit turned over, the
    first of them named."""
    count, front, flipped = turned_over(reference_xy, xy, faces)
    return Figure(
        "turnedOver",
        count / max(front, 1),
        f"triangle {int(flipped[0])} ({where(int(faces[flipped[0], 0]))})" if count else "",
        {"count": count},
    )


def _joint_error(annotations, contour, tpl, joints_front, height) -> Figure | None:
    """Largest distance (in heights) between an annotated joint and the fitted joint of its role."""
    ann = annotation_roles(
        annotations, lambda px: transform_points_2d(px, contour.pixel_to_stage), warn_unknown=False
    )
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


def animation_figures(posed_frames, height: float) -> list:
    """``animatedLongestEdge`` and ``animatedEdgeGrowth``: the worst over sampled frames.

    Parameters
    ----------
    posed_frames : iterable of (label, points (N, 3), faces (M, 3), reference (N, 3))
        Skinned points of a mesh at a sampled frame, its triangles and its rest points (growth is
        measured against the fitted rest shape: what the motion adds), labelled for messages (e.g.
        ``"/Humanoid/Body, motion walk, time 12"``).
    height : float
        The character's height.
    """
    worst: dict[str, Figure] = {}
    for label, points, faces, reference in posed_frames:
        for f in mesh_figures(points, reference, faces, height, prefix="animated"):
            if f.name not in worst or f.value > worst[f.name].value:
                f.where = f"{label}, {f.where}" if f.where else label
                worst[f.name] = f
    return list(worst.values())


def stage_animation_figures(stage_path, frames=5) -> list:
    """:func:`animation_figures` of a written stage: every skinned mesh, skinned by the reference LBS
    at ``frames`` frames (see :func:`charanim_usd.checks.verify.select_frames`) of every motion."""
    from pxr import Usd

    from charanim_usd.anim.lbs import LinearBlendSkinner
    from charanim_usd.checks.verify import each_motion, select_frames
    from charanim_usd.usd.skinning import read_skinning
    from charanim_usd.usd.template import read_template

    rest = read_template(stage_path)
    faces = {m.path: m.faces for m in rest.meshes}
    skinning = read_skinning(stage_path)
    times = select_frames(frames, skinning)
    codes = [Usd.TimeCode.Default() if t is None else Usd.TimeCode(t) for t in times]

    def posed():
        for character, variant in each_motion(skinning):
            for skel in character.skeletons:
                xf = skel.skel_transforms(codes)
                for mesh in skel.meshes:
                    if mesh.path not in faces:
                        continue
                    lbs = LinearBlendSkinner(
                        mesh.points,
                        mesh.joint_indices,
                        mesh.joint_weights,
                        mesh.geom_bind,
                        skel.bind_transforms,
                    )
                    reference = mesh.points @ mesh.geom_bind[:3, :3] + mesh.geom_bind[3, :3]
                    motion = f", motion {variant}" if variant else ""
                    for t, points in zip(times, lbs.solve(xf)):
                        yield f"{mesh.path}{motion}, time {t:g}", points, faces[mesh.path], reference

    return animation_figures(posed(), rest.height())
