"""Write a fit as USD: the fitted SkelRoot plus the contour, silhouette and correspondence prims.

The output is non-destructive by default: its root layer sublayers the template (by a path relative to
the output) and holds only the fit's opinions (mesh points, normals and extents, skeleton bind and rest
transforms, the Skeleton's and SkelRoot's extents, the ``Charanim*`` prims, ``CharanimFitAPI`` with the
fit's figures). Every extent is what ``UsdGeom.Boundable.ComputeExtentFromPlugins`` computes (what
NVIDIA's asset validator checks); a polygonal mesh gets fresh area-weighted vertex normals of its
fitted points (:func:`vertex_normals`), which UsdSkel skins with the points. ``flatten=True``
writes one self-contained layer instead. The template is never modified.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from charanim_usd import __version__
from charanim_usd.core import geometry
from charanim_usd.core.geometry import transform_points, transform_points_2d
from charanim_usd.errors import CharanimError, CorrespondenceError
from charanim_usd.schemas import tokens as tk
from charanim_usd.usd.stage import (
    copy_stage_metadata,
    new_layer_stage,
    open_stage,
    relative_asset_path,
    save_layer,
)

__all__ = ["FIT_SCOPE", "write_fit_stage", "read_fit_prims", "vertex_normals", "author_quality"]

#: Name of the Scope under the SkelRoot that holds the fit's data prims.
FIT_SCOPE = "CharanimFit"


def _front_to_local(template, root_to_world: np.ndarray) -> np.ndarray:
    """4x4 (row-vector) from front view space to the SkelRoot's local space."""
    return np.linalg.inv(template.world_to_front) @ np.linalg.inv(root_to_world)


def _curve(prim_schema, points: np.ndarray, width: float) -> None:
    from pxr import UsdGeom, Vt

    curves = UsdGeom.BasisCurves(prim_schema.GetPrim())
    curves.CreateTypeAttr().Set(UsdGeom.Tokens.linear)
    curves.CreateWrapAttr().Set(UsdGeom.Tokens.periodic)
    curves.CreateCurveVertexCountsAttr().Set(Vt.IntArray([len(points)]))
    curves.CreatePointsAttr().Set(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
    curves.CreateWidthsAttr().Set(Vt.FloatArray([width]))
    curves.SetWidthsInterpolation(UsdGeom.Tokens.constant)
    curves.CreatePurposeAttr().Set(UsdGeom.Tokens.guide)
    _author_extent(curves)


def _author_extent(boundable) -> None:
    """Author ``extent`` as USD computes it (points padded by half the widest width for curves)."""
    from pxr import Usd, UsdGeom

    extent = UsdGeom.Boundable.ComputeExtentFromPlugins(boundable, Usd.TimeCode.Default())
    if extent is None:
        raise CharanimError(f"{boundable.GetPath()}: USD could not compute its extent")
    boundable.CreateExtentAttr().Set(extent)


def vertex_normals(points: np.ndarray, faces: np.ndarray, left_handed: bool = False) -> np.ndarray:
    """Unit area-weighted vertex normals of a triangle mesh, as USD stores them.

    :func:`charanim_usd.core.geometry.vertex_normals`; ``left_handed`` (``orientation =
    "leftHanded"``) negates them.

    Parameters
    ----------
    points : numpy.ndarray
        (n, 3) float vertex positions.
    faces : numpy.ndarray
        (m, 3) int triangles (a polygon mesh's fan triangulation, in authored winding).
    left_handed : bool

    Returns
    -------
    numpy.ndarray
        (n, 3) float32 unit normals; a vertex that no non-degenerate triangle uses gets (0, 0, 0).
    """
    out = geometry.vertex_normals(points, faces)
    return (-out if left_handed else out).astype(np.float32)


def _author_normals(geom, local: np.ndarray, faces: np.ndarray) -> None:
    """Replace a fitted mesh's normals by ones computed from its fitted points (vertex interpolation,
    so UsdSkel skins them with the points).

    A subdivision surface gets no normals (the subdivision defines them; authored ones would be stale and
    contradict the scheme, so they are blocked). Where the template authored ``primvars:normals`` (which
    wins over ``normals``), that primvar is rewritten, un-indexed, and ``normals`` is blocked, so only
    one set exists.
    """
    from pxr import UsdGeom, Vt

    primvar = UsdGeom.PrimvarsAPI(geom).GetPrimvar(UsdGeom.Tokens.normals)
    if geom.GetSubdivisionSchemeAttr().Get() != UsdGeom.Tokens.none:
        if geom.GetNormalsAttr().HasAuthoredValue():
            geom.GetNormalsAttr().Block()
        if primvar and primvar.HasAuthoredValue():
            primvar.GetAttr().Block()
        return
    left = geom.GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded
    normals = Vt.Vec3fArray.FromNumpy(vertex_normals(local, faces, left_handed=left))
    if primvar and primvar.HasAuthoredValue():
        primvar.Set(normals)
        primvar.SetInterpolation(UsdGeom.Tokens.vertex)
        if primvar.IsIndexed():
            primvar.BlockIndices()
        if geom.GetNormalsAttr().HasAuthoredValue():
            geom.GetNormalsAttr().Block()
        return
    geom.CreateNormalsAttr().Set(normals)
    geom.SetNormalsInterpolation(UsdGeom.Tokens.vertex)


def write_fit_stage(result, out_path, *, flatten: bool = False) -> Path:
    """Write a fit result as a new stage.

    Parameters
    ----------
    result : charanim_usd.fit.pipeline.FitResult
        The fitted arrays, the template they came from, the contour, the silhouette loop, the
        correspondences and the figures.
    out_path : path-like
        ``.usda``, ``.usdc`` or ``.usd``. Written atomically.
    flatten : bool
        Write one self-contained layer instead of opinions over the sublayered template.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    CharanimError
        The output would overwrite the template, or USD refused an edit.
    """
    from pxr import Sdf, Usd, UsdGeom, Vt

    template = result.template
    out = Path(out_path)
    if out.resolve() == Path(template.path).resolve():
        raise CharanimError(f"{out}: refusing to overwrite the template; write the fit to a new file")
    src = open_stage(template.path, "template")
    stage = new_layer_stage(out, [template.path])
    copy_stage_metadata(src, stage)

    with Sdf.ChangeBlock():
        for mesh, points_bind in zip(template.meshes, result.points_bind):
            prim = stage.GetPrimAtPath(mesh.path)
            local = transform_points(points_bind, np.linalg.inv(mesh.geom_bind))
            geom = UsdGeom.Mesh(prim)
            geom.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(local.astype(np.float32)))
            # the template's normals no longer match the fitted shape: fresh ones from the fitted points
            _author_normals(geom, local, mesh.faces)
    for mesh in template.meshes:
        _author_extent(UsdGeom.Mesh(stage.GetPrimAtPath(mesh.path)))
    with Sdf.ChangeBlock():
        skel = stage.GetPrimAtPath(template.skeleton_path)
        skel.GetAttribute("bindTransforms").Set(Vt.Matrix4dArray.FromNumpy(result.bind_transforms))
        skel.GetAttribute("restTransforms").Set(Vt.Matrix4dArray.FromNumpy(result.rest_transforms))

    root = stage.GetPrimAtPath(template.skel_root_path)
    xf = UsdGeom.XformCache(Usd.TimeCode.Default())
    root_to_world = np.array(xf.GetLocalToWorldTransform(root), dtype=np.float64)
    to_local = _front_to_local(template, root_to_world)
    height = max(template.height(), 1e-9)
    width = 0.004 * height
    scope_path = root.GetPath().AppendChild(FIT_SCOPE)
    UsdGeom.Scope.Define(stage, scope_path)

    cprim = _author_contour(stage, scope_path, result, to_local, width, out)
    sprim = _author_silhouette(stage, scope_path, result, to_local, width)
    _author_correspondences(stage, scope_path, result.correspondences, cprim, sprim)
    _author_drawing_pose(stage, scope_path, result, to_local, width)
    _author_fit_api(root, result, out)
    # the refitted joints and the fitted meshes and curves move the Skeleton's and the SkelRoot's bounds
    _author_extent(UsdGeom.Boundable(skel))
    _author_extent(UsdGeom.Boundable(root))

    layer = stage.GetRootLayer()
    if flatten:
        layer = stage.Flatten()
        _relativize_asset_paths(layer, out)
    return save_layer(layer, out)


def _author_contour(stage, scope_path, result, to_local, width, out: Path):
    """The CharanimContour prim: the contour loop as a guide curve on the plane, with its pixel data."""
    from pxr import Gf, Sdf, UsdGeom, Vt

    contour = result.contour
    depth = result.plane_depth
    c3 = np.c_[contour.points, np.full(len(contour.points), depth)]
    cprim = stage.DefinePrim(scope_path.AppendChild("Contour"), tk.CONTOUR)
    _curve(UsdGeom.BasisCurves(cprim), transform_points(c3, to_local), width)
    UsdGeom.Gprim(cprim).CreateDisplayColorAttr().Set(Vt.Vec3fArray([Gf.Vec3f(1.0, 0.3, 0.1)]))
    cprim.GetAttribute(tk.POINTS_PX).Set(Vt.Vec2fArray.FromNumpy(contour.points_px.astype(np.float32)))
    cprim.GetAttribute(tk.ARC_LENGTH).Set(Vt.FloatArray.FromNumpy(result.contour_u.astype(np.float32)))
    cprim.GetAttribute(tk.IMAGE).Set(Sdf.AssetPath(relative_asset_path(contour.image_path, out)))
    cprim.GetAttribute(tk.IMAGE_RESOLUTION).Set(Gf.Vec2i(*[int(v) for v in contour.resolution]))
    cprim.GetAttribute(tk.PIXEL_TO_STAGE).Set(Gf.Matrix3d(*np.asarray(contour.pixel_to_stage, float).ravel()))
    cprim.GetAttribute(tk.MASK_SOURCE).Set(contour.mask_source)
    if contour.mask_path:
        cprim.GetAttribute(tk.MASK_FILE).Set(Sdf.AssetPath(relative_asset_path(contour.mask_path, out)))
    cprim.GetAttribute(tk.PLANE_DEPTH).Set(float(depth))
    return cprim


def _author_silhouette(stage, scope_path, result, to_local, width):
    """The CharanimSilhouette prim: the silhouette loop of the fitted meshes as a guide curve, with its
    vertex indices into the concatenated meshes. The curve lies where the loop was fitted, on the
    drawing: a posed fit's loop in the drawing's pose (``front_points``), like the contour and the
    ``DrawingPose`` guide, not carried back to the rest pose, where limbs turned back toward the
    body can cross it."""
    from pxr import Gf, Sdf, UsdGeom, Vt

    template = result.template
    sil = result.silhouette
    sprim = stage.DefinePrim(scope_path.AppendChild("Silhouette"), tk.SILHOUETTE)
    _, _, offsets = template.concatenated()
    sil_front = np.asarray(result.front_points, dtype=np.float64)[sil]
    _curve(UsdGeom.BasisCurves(sprim), transform_points(sil_front, to_local), width)
    UsdGeom.Gprim(sprim).CreateDisplayColorAttr().Set(Vt.Vec3fArray([Gf.Vec3f(0.1, 0.5, 1.0)]))
    sprim.GetAttribute(tk.VERTEX_INDICES).Set(Vt.IntArray.FromNumpy(np.asarray(sil, dtype=np.int32)))
    sprim.GetAttribute(tk.MESH_POINT_OFFSETS).Set(Vt.IntArray.FromNumpy(offsets[:-1].astype(np.int32)))
    sprim.GetRelationship(tk.MESHES).SetTargets([Sdf.Path(m.path) for m in template.meshes])
    return sprim


def _author_drawing_pose(stage, scope_path, result, to_local, width) -> None:
    """``DrawingPose``: the drawing's 2D skeleton the template was posed by (one open linear guide
    curve per limb path, tip to junction, on the contour's plane), when the fit estimated it."""
    from pxr import Gf, UsdGeom, Vt

    pose = getattr(result, "drawing_pose", None)
    if pose is None or not pose.curves:
        return
    p2s = result.contour.pixel_to_stage
    paths = [transform_points_2d(np.asarray(c, dtype=np.float64), p2s) for c in pose.curves if len(c) >= 2]
    if not paths:
        return
    pts = np.concatenate(paths)
    pts3 = transform_points(np.c_[pts, np.full(len(pts), result.plane_depth)], to_local)
    curves = UsdGeom.BasisCurves.Define(stage, scope_path.AppendChild("DrawingPose"))
    curves.CreateTypeAttr().Set(UsdGeom.Tokens.linear)
    curves.CreateWrapAttr().Set(UsdGeom.Tokens.nonperiodic)
    curves.CreateCurveVertexCountsAttr().Set(Vt.IntArray([len(c) for c in paths]))
    curves.CreatePointsAttr().Set(Vt.Vec3fArray.FromNumpy(pts3.astype(np.float32)))
    curves.CreateWidthsAttr().Set(Vt.FloatArray([width]))
    curves.SetWidthsInterpolation(UsdGeom.Tokens.constant)
    curves.CreatePurposeAttr().Set(UsdGeom.Tokens.guide)
    curves.CreateDisplayColorAttr().Set(Vt.Vec3fArray([Gf.Vec3f(0.1, 0.8, 0.2)]))
    _author_extent(curves)


def _author_correspondences(stage, scope_path, corr, cprim, sprim) -> None:
    """The CharanimCorrespondences prim: the pairs, related to the contour and silhouette prims."""
    from pxr import Vt

    kprim = stage.DefinePrim(scope_path.AppendChild("Correspondences"), tk.CORRESPONDENCES)
    kprim.GetAttribute(tk.SILHOUETTE_POSITIONS).Set(Vt.IntArray([int(v) for v in corr.sil_pos]))
    kprim.GetAttribute(tk.CONTOUR_PARAMETERS).Set(Vt.FloatArray([float(v) for v in corr.contour_u]))
    kprim.GetAttribute(tk.CONTOUR_INDICES).Set(Vt.IntArray([-1] * len(corr.sil_pos)))
    kprim.GetAttribute(tk.SOURCES).Set(Vt.TokenArray([str(s) for s in corr.source]))
    kprim.GetAttribute(tk.NAMES).Set(Vt.StringArray([str(s) for s in corr.names]))
    kprim.GetRelationship(tk.CONTOUR_REL).SetTargets([cprim.GetPath()])
    kprim.GetRelationship(tk.SILHOUETTE_REL).SetTargets([sprim.GetPath()])


def _author_fit_api(root, result, out: Path) -> None:
    """CharanimFitAPI on the SkelRoot, with the fit's inputs, options and figures."""
    from pxr import Sdf, Vt

    template = result.template
    root.ApplyAPI(tk.FIT_API)
    root.GetAttribute(tk.FIT_TEMPLATE).Set(Sdf.AssetPath(relative_asset_path(template.path, out)))
    root.GetAttribute(tk.FIT_IMAGE).Set(Sdf.AssetPath(relative_asset_path(result.contour.image_path, out)))
    root.GetAttribute(tk.FIT_PARAMETERS).Set(json.dumps(result.parameters, sort_keys=True))
    root.GetAttribute(tk.FIT_VERSION).Set(__version__)
    root.GetAttribute(tk.FIT_SILHOUETTE_IOU).Set(float(result.iou))
    root.GetAttribute(tk.FIT_JOINTS).Set(Vt.TokenArray(list(template.joints)))
    root.GetAttribute(tk.FIT_THICKNESS_RATIOS).Set(
        Vt.FloatArray.FromNumpy(np.asarray(result.thickness_ratios, dtype=np.float32))
    )
    if result.quality is not None:
        author_quality(root, result.quality)


def author_quality(root, quality: dict) -> None:
    """The quality gate's verdict and figures (a JSON-ready dict with ``verdict``) on a SkelRoot prim
    (``charanim:fit:verdict``, ``charanim:fit:quality``; CharanimFitAPI is applied)."""
    root.ApplyAPI(tk.FIT_API)
    root.GetAttribute(tk.FIT_VERDICT).Set(str(quality["verdict"]))
    root.GetAttribute(tk.FIT_QUALITY).Set(json.dumps(quality, sort_keys=True))


def _relativize_asset_paths(layer, out: Path) -> None:
    """Make absolute file asset paths of a flattened layer relative to where it is written."""
    from pxr import UsdUtils

    def fix(path: str) -> str:
        if path and Path(path.split("[", 1)[0]).is_absolute():
            outer, bracket, inner = path.partition("[")
            return relative_asset_path(outer, out) + (bracket + inner if bracket else "")
        return path

    UsdUtils.ModifyAssetPaths(layer, fix)


def read_fit_prims(stage_path, skel_root=None) -> dict:
    """Read back the correspondence data a fit wrote (for ``charanim fit --from-stage``).

    Returns
    -------
    dict
        ``silhouette`` (k,) int vertex indices, ``sil_pos`` (m,) int, ``contour_u`` (m,) float,
        ``source`` (m,) str, ``names`` (m,) str, ``contour_points_px`` (N, 2), ``skel_root`` str.

    Raises
    ------
    CorrespondenceError
        No CharanimCorrespondences prim, several, one whose relationships do not lead to its loops, or
        one whose arrays differ in length.
    """
    from pxr import Usd

    stage = open_stage(stage_path)
    prims = [
        p for p in stage.Traverse(Usd.TraverseInstanceProxies()) if p.GetTypeName() == tk.CORRESPONDENCES
    ]
    if skel_root:
        prims = [p for p in prims if str(p.GetPath()).startswith(str(skel_root).rstrip("/") + "/")]
    if not prims:
        raise CorrespondenceError(f"{stage_path}: no {tk.CORRESPONDENCES} prim to fit from")
    if len(prims) > 1:
        raise CorrespondenceError(
            f"{stage_path}: several {tk.CORRESPONDENCES} prims ({', '.join(str(p.GetPath()) for p in prims)}); "
            "choose one with --skel-root"
        )
    kprim = prims[0]
    where = f"{stage_path}: {kprim.GetPath()}"

    def target(rel_name, type_name):
        targets = kprim.GetRelationship(rel_name).GetForwardedTargets()
        prim = stage.GetPrimAtPath(targets[0]) if targets else None
        if not prim or prim.GetTypeName() != type_name:
            raise CorrespondenceError(f"{where}: {rel_name} must target a {type_name} prim")
        return prim

    cprim = target(tk.CONTOUR_REL, tk.CONTOUR)
    sprim = target(tk.SILHOUETTE_REL, tk.SILHOUETTE)

    def get(prim, name):
        value = prim.GetAttribute(name).Get()
        return [] if value is None else list(value)

    sil_pos = np.array(get(kprim, tk.SILHOUETTE_POSITIONS), dtype=np.int64)
    contour_u = np.array(get(kprim, tk.CONTOUR_PARAMETERS), dtype=np.float64)
    source = [str(s) for s in get(kprim, tk.SOURCES)] or [tk.SOURCE_USER] * len(sil_pos)
    names = [str(s) for s in get(kprim, tk.NAMES)] or [""] * len(sil_pos)
    if not (len(sil_pos) == len(contour_u) == len(source) == len(names)):
        raise CorrespondenceError(
            f"{where}: {tk.SILHOUETTE_POSITIONS} ({len(sil_pos)}), {tk.CONTOUR_PARAMETERS} "
            f"({len(contour_u)}), {tk.SOURCES} ({len(source)}) and {tk.NAMES} ({len(names)}) "
            "must have the same length"
        )
    return {
        "skel_root": str(kprim.GetParent().GetParent().GetPath()),
        "silhouette": np.array(get(sprim, tk.VERTEX_INDICES), dtype=np.int64),
        "sil_pos": sil_pos,
        "contour_u": contour_u,
        "source": source,
        "names": names,
        "contour_points_px": np.array(get(cprim, tk.POINTS_PX), dtype=np.float64).reshape(-1, 2),
    }
