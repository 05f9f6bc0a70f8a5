"""The fit-quality rule: the quality gate's figures recomputed from the stage itself.

Nothing stored is trusted: the fitted meshes' rest points are read back through the one reader
(:func:`charanim_usd.usd.template.read_template`), the drawing's silhouette is the CharanimContour's
pixel loop filled in its image grid, and the template is the one ``charanim:fit:template`` names
(the template-relative figures are left out, with a note, when it does not resolve). The stored
verdict (``charanim:fit:verdict``) is reported too: a fit kept with ``--keep-poor-fit`` stays marked.
"""

from __future__ import annotations

import numpy as np

from charanim_usd.checks.depth import depth_figure
from charanim_usd.checks.findings import Finding, Rule
from charanim_usd.checks.gate import dominant_joints, outside_figure, turned_over_figure, vertex_namer
from charanim_usd.checks.quality import (
    Figure,
    Quality,
    drawing_coverage,
    mesh_figures,
)
from charanim_usd.core.raster import (
    fill_polygon,
    interpolate_triangles,
    st_to_pixels,
    to_pixels,
)
from charanim_usd.errors import CharanimError
from charanim_usd.fit.pipeline import projection_coverage, template_arrays
from charanim_usd.fit.posing import pose_front
from charanim_usd.fit.extra_parts import stored_outlines
from charanim_usd.fit.landmarks import joint_roles
from charanim_usd.usd.fit_inputs import stored_parameters, stored_pose_angles
from charanim_usd.schemas.tokens import (
    CONTOUR,
    FIT_API,
    FIT_QUALITY,
    FIT_TEMPLATE,
    FIT_VERDICT,
    IMAGE_RESOLUTION,
    PIXEL_TO_STAGE,
    POINTS_PX,
    VERDICT_FAIL,
    VERDICT_WARN,
)

__all__ = ["RULES", "rule_fit_quality", "stage_quality"]

NAME = "fit-quality"


def _contour(ctx, root):
    """(mask (H, W) bool, pixel_to_stage (3, 3), contour prim path, rows (2,): the first and last
    image row the contour loop covers) of the fitted SkelRoot, or None. The mask is the loop's, with
    the extra parts the fit cut off it (``extraParts`` outlines) added back: the whole drawing; the
    rows are the fitted character's height (the loop's)."""
    for prim in ctx.prims:
        if prim.GetTypeName() != CONTOUR or not str(prim.GetPath()).startswith(str(root.GetPath()) + "/"):
            continue
        px, res, m = (ctx.get(prim, n) for n in (POINTS_PX, IMAGE_RESOLUTION, PIXEL_TO_STAGE))
        if px is None or res is None or m is None or len(px) < 3:
            return None
        px = np.asarray(px, dtype=np.float64).reshape(-1, 2)
        w, h = (int(v) for v in res)
        if w <= 0 or h <= 0 or w * h > 400_000_000:
            return None
        mask = fill_polygon(px, w, h)
        rows = np.flatnonzero(mask.any(axis=1))
        if not len(rows):
            return None
        # the parts of the drawing the fit cut off its contour (extra arms...) are still the drawing's
        for outline in stored_outlines(stored_parameters(root)):
            mask |= fill_polygon(outline, w, h)
        return mask, np.array(m, dtype=np.float64).reshape(3, 3), str(prim.GetPath()), rows[[0, -1]]
    return None


def _template_path(root) -> str:
    """The resolved path of the template ``charanim:fit:template`` names ("" when it does not resolve)."""
    attr = root.GetAttribute(FIT_TEMPLATE)
    value = attr.Get() if attr else None
    return getattr(value, "resolvedPath", "") if value is not None else ""


def _template(root, skel_root: str):
    """The template ``charanim:fit:template`` names, read, or None when it does not resolve."""
    from charanim_usd.usd.template import read_template

    resolved = _template_path(root)
    if not resolved:
        return None
    try:
        return read_template(resolved, skel_root=skel_root).normalized()
    except CharanimError:
        try:
            return read_template(resolved).normalized()
        except CharanimError:
            return None


def stage_quality(stage_path: str, root, ctx=None):
    """The quality figures of one fitted SkelRoot, recomputed from the stage.

    Returns
    -------
    quality : Quality or None
        None when the stage has no contour to judge against.
    notes : list of str
        What could not be measured and why.
    """
    import dataclasses

    from charanim_usd.usd.outline import is_outline_shell
    from charanim_usd.usd.template import read_template

    notes = []
    contour = _contour(ctx, root)
    if contour is None:
        return None, ["no CharanimContour with pixels, resolution and pixelToStage under the SkelRoot"]
    mask, p2s, _, rows = contour
    fitted = read_template(stage_path, skel_root=str(root.GetPath())).normalized()
    # the outline shells (the line restored around the silhouette) are not the fitted surface
    surface = [m for m in fitted.meshes if not is_outline_shell(root.GetStage().GetPrimAtPath(m.path))]
    if len(surface) < len(fitted.meshes):
        fitted = dataclasses.replace(fitted, meshes=surface)
    front, faces, offsets, ji, jw = template_arrays(fitted)
    rest = front
    # a fit that posed the template like the drawing is judged in that pose (its rest is another)
    angles = stored_pose_angles(root)
    front = pose_front(fitted, front, ji, jw, angles)
    height = float(np.ptp(np.array([[0.0, rows[0], 1.0], [0.0, rows[-1] + 1.0, 1.0]]) @ p2s[:, 1]))
    bone = dominant_joints(ji, jw)
    where = vertex_namer([m.path for m in fitted.meshes], offsets)
    names = fitted.joint_names
    quality = Quality()
    quality.add(outside_figure(front[:, :2], mask, p2s, height, where, bone, names))
    template = _template(root, str(root.GetPath()))
    reference = None
    if template is not None:
        t_front, t_faces, _, t_ji, t_jw = template_arrays(template)
        if len(t_front) == len(front) and np.array_equal(t_faces, faces):
            # the template in the pose the fit started from: what its folds are counted against
            reference = pose_front(template, t_front, t_ji, t_jw, stored_pose_angles(root, "poseStartAngles"))
        else:
            notes.append("the template's topology differs from the fitted meshes'")
    else:
        notes.append("charanim:fit:template does not resolve: edge, growth, depth and fold figures left out")
    figures = mesh_figures(front, reference, faces, height, bone=bone, names=names, where=where)
    if reference is None:  # a low-poly mesh has long edges by design: judged only against a template
        figures = [f for f in figures if f.name != "longestEdge"]
    quality.extend(figures)
    if reference is not None:
        quality.add(turned_over_figure(reference[:, :2], front[:, :2], faces, where))
        quality.add(
            depth_figure(
                rest,
                t_front,
                bone,
                fitted.to_front(fitted.joint_positions()),
                template.to_front(template.joint_positions()),
                fitted.parents,
                names,
                joint_roles(names, fitted.parents).get("head"),
            )
        )
    quality.add(Figure("silhouetteIoU", projection_coverage(front[:, :2], faces, mask, p2s)[0]))
    coverage = _texture_coverage(ctx.stage, fitted, front, offsets, mask, p2s, _template_layers(root))
    if coverage is None:
        notes.append(
            "no charanim UV atlas ('st' of the texture step) on every fitted mesh: textureCoverage left out"
        )
    else:
        quality.add(Figure("textureCoverage", coverage))
    return quality, notes


def _template_layers(root) -> set:
    """Real paths of the layers of the template ``charanim:fit:template`` names (empty when it does not
    resolve)."""
    import os

    from pxr import Sdf

    resolved = _template_path(root)
    layer = Sdf.Layer.FindOrOpen(resolved) if resolved else None
    if layer is None:
        return set()
    out, todo = set(), [layer]
    while todo:
        lay = todo.pop()
        path = os.path.realpath(lay.realPath) if lay.realPath else lay.identifier
        if path in out:
            continue
        out.add(path)
        for sub in lay.subLayerPaths:
            found = Sdf.Layer.FindOrOpenRelativeToLayer(lay, sub)
            if found is not None:
                todo.append(found)
    return out


def _charanim_uvs(primvar, template_layers: set) -> bool:
    """Whether a mesh's ``st`` is the texture step's atlas, not the template's own UVs: its strongest
    opinion is authored outside the template's layers."""
    import os

    stack = primvar.GetAttr().GetPropertyStack()
    if not stack:
        return False
    layer = stack[0].layer
    return (os.path.realpath(layer.realPath) if layer.realPath else layer.identifier) not in template_layers


def _texture_coverage(stage, fitted, front, offsets, mask, p2s, template_layers, resolution: int = 1024):
    """``textureCoverage`` from the stage's UVs: the front-facing triangles rasterized in st space on a
    ``resolution``-square grid, each texel's image pixel interpolated from its corners' front-view
    positions, then :func:`~charanim_usd.checks.quality.drawing_coverage` (occlusion is not tested: an
    upper bound of what the bake sees). None when a mesh has no usable ``st`` primvar."""
    from pxr import UsdGeom

    from charanim_usd.core.geometry import triangle_signed_areas, triangulate

    texels = []
    for i, mesh in enumerate(fitted.meshes):
        pv = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath(mesh.path)).GetPrimvar("st")
        if not pv or not pv.HasValue() or not _charanim_uvs(pv, template_layers):
            return None
        st = np.asarray(pv.Get(), dtype=np.float64).reshape(-1, 2)
        indices = pv.GetIndices()
        interp = pv.GetInterpolation()
        if interp == UsdGeom.Tokens.faceVarying:
            n_fv = int(np.sum(mesh.face_vertex_counts))
            corners, _ = triangulate(mesh.face_vertex_counts, np.arange(n_fv), where=mesh.path)
        elif interp in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying):
            corners = mesh.faces
        else:
            return None
        idx = np.asarray(indices, dtype=np.int64) if indices else np.arange(len(st))
        if corners.size and (corners.max() >= len(idx) or idx.max(initial=0) >= len(st)):
            return None
        pts = front[offsets[i] : offsets[i + 1], :2]
        keep = triangle_signed_areas(pts, mesh.faces) > 0
        tri_st = st[idx[corners[keep]]]
        tri_img = to_pixels(pts[mesh.faces[keep]].reshape(-1, 2), p2s).reshape(-1, 3, 2)
        _, _, vals = interpolate_triangles(
            st_to_pixels(tri_st, resolution, resolution), tri_img, resolution, resolution
        )
        texels.append(vals)
    return drawing_coverage(np.concatenate(texels) if texels else np.zeros((0, 2)), mask)


def rule_fit_quality(ctx) -> list:
    """Fitted characters are not visibly broken: the quality gate's figures, recomputed from the stage.

    For each SkelRoot with CharanimFitAPI: how far any vertex lies outside the CharanimContour's
    silhouette in the front view, the longest edge, edge and triangle growth and depth against the
    template ``charanim:fit:template`` names, triangles turned over, and the silhouette IoU, judged
    against the gate's default levels (errors at ``fail``, warnings at ``warn``); and the verdict the
    stage stores (a fit kept with ``--keep-poor-fit``).
    """
    out = []
    for root in ctx.prims:
        if not root.HasAPI(FIT_API):
            continue
        path = str(root.GetPath())
        try:
            quality, notes = stage_quality(ctx.path, root, ctx)
        except CharanimError as exc:
            out.append(Finding(NAME, "warning", path, f"the fit's quality cannot be measured: {exc}"))
            continue
        out.extend(Finding(NAME, "info", path, note) for note in notes)
        if quality is not None:
            for figure in quality.bad():
                severity = "error" if figure.level == "fail" else "warning"
                out.append(Finding(NAME, severity, path, quality.describe(figure)))
        verdict = ctx.get(root, FIT_VERDICT)
        if verdict in (VERDICT_FAIL, VERDICT_WARN):
            stored = ctx.get(root, FIT_QUALITY) or ""
            worst = ""
            try:
                import json

                worst = json.loads(stored).get("worst") or ""
            except ValueError:
                pass
            severity = "error" if verdict == VERDICT_FAIL else "warning"
            out.append(Finding(NAME, severity, path, f"the stored quality verdict is {verdict}: {worst}"))
    return out


RULES = [Rule(NAME, rule_fit_quality)]
