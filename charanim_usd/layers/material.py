"""``texture_character``: re-texture a fitted character from its own drawing, as a new USD layer.

The method ("Animating Character Images in 3D Space") transfers the colours and patterns of the
image to the fitted model as its texture and plays the character in front of its drawing's
background with the character cut out. This module is the USD edge of that step: it reads the
fitted stage, hands arrays to :func:`charanim_usd.texture.pipeline.texture_arrays` (hygiene, xatlas
UV atlas, projected bake, fidelity, background plate) and authors the result through
:mod:`charanim_usd.usd.material` (UsdPreviewSurface network, ``st``, triangulation, backdrop card).

The output is a new layer that sublayers the fitted stage (by a relative path) and holds only the
texturing opinions: the meshes' ``primvars:st`` (indexed face-varying; the template's own UVs stay
under ``primvars:st_template``), their material and binding, and the backdrop card. The fitted stage
is never modified. Points, joint influences and point order are untouched, so skinning is unchanged.
Pixel coordinates, including the fit's pixel-to-stage map, follow :mod:`charanim_usd.core.raster`.

Topology
--------
xatlas cuts charts along triangle edges, so the atlas gives one ``st`` index per triangle corner.
Where the authored faces are polygons, the indices are written per authored face-vertex when every
triangle of a polygon agrees on each of its corners. When a seam cuts a polygon (across its
fan-triangulation diagonal), that is not expressible on the polygon, and the mesh's topology is
authored as its fan triangulation (``faceVertexCounts`` all 3, ``faceVertexIndices`` the triangles;
the same triangles every consumer already renders), with its topology-bound data remapped
(:func:`charanim_usd.usd.material.author_fan_triangulation`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from charanim_usd.errors import CharanimError, TextureError
from charanim_usd.limits import MAX_TEXTURE_RESOLUTION, limit
from charanim_usd.schemas import tokens
from charanim_usd.usd.fit_prims import FIT_SCOPE

__all__ = [
    "TextureResult",
    "texture_character",
    "read_contour_prim",
    "FORMATS",
    "BACKDROP_NAME",
]

log = logging.getLogger(__name__)

#: Texture file extension per ``fmt``.
FORMATS = {"png": ".png", "exr": ".exr", "tx": ".tx"}
#: Colours of the surface the front does not see (:func:`charanim_usd.texture.pipeline.texture_arrays`).
BACK_MODES = ("clean", "mirror", "nearest", "image")
#: Name of the backdrop card prim.
BACKDROP_NAME = "CharanimBackdrop"


@dataclass
class TextureResult:
    """What :func:`texture_character` wrote and measured.

    Attributes
    ----------
    stage_path, texture_path : Path
        The written layer and the character's texture.
    backdrop_path : Path or None
        The background plate image (None with ``backdrop=False``).
    backdrop_prim : str or None
        Prim path of the backdrop card.
    material_path : str
        The character's Material.
    resolution : int
        Texture size R (R x R).
    chart_count : int
        Charts of the xatlas atlas.
    seen_fraction : float
        Fraction of the covered texels whose surface the front view sees.
    drawing_coverage : float
        Fraction of the drawing's silhouette the front-seen texels sample
        (:func:`charanim_usd.checks.quality.drawing_coverage`; ``textureCoverage`` of the quality gate).
    covered_fraction : float
        Fraction of the texture's texels a triangle covers.
    front_mae : (3,) float
        Front fidelity: mean absolute error per channel (in [0, 1] units, as written: 8-bit
        quantization included for PNG/TX) between the texture looked up at the front-most surface
        point of each pixel and that pixel, over pixels 2 pixels inside the silhouette.
    fidelity_pixels : int
        Pixels the fidelity was measured on.
    triangulated : list of str
        Meshes whose topology was authored as triangles.
    mesh_reports : dict
        Mesh path -> hygiene summary line.
    timings : dict[str, float]
        Seconds per phase.
    outline : Outline or None
        The drawing's outline (:func:`charanim_usd.texture.strokes.find_outline`).
    outline_shells : list of str
        The outline shell prims written.
    """

    stage_path: Path
    texture_path: Path
    backdrop_path: Path | None
    backdrop_prim: str | None
    material_path: str
    resolution: int
    chart_count: int
    seen_fraction: float
    drawing_coverage: float
    covered_fraction: float
    front_mae: np.ndarray
    fidelity_pixels: int
    triangulated: list = field(default_factory=list)
    mesh_reports: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    outline: object = None
    outline_shells: list = field(default_factory=list)

    def report(self) -> dict:
        """JSON-ready figures."""
        return {
            "stage": str(self.stage_path),
            "texture": str(self.texture_path),
            "backdrop": None if self.backdrop_path is None else str(self.backdrop_path),
            "backdropPrim": self.backdrop_prim,
            "material": self.material_path,
            "textureSize": [self.resolution, self.resolution],
            "atlasCharts": self.chart_count,
            "seenFraction": round(float(self.seen_fraction), 6),
            "drawingCoverage": round(float(self.drawing_coverage), 6),
            "coveredFraction": round(float(self.covered_fraction), 6),
            "frontFidelityMAE255": [round(float(v) * 255.0, 4) for v in self.front_mae],
            "frontFidelityPixels": int(self.fidelity_pixels),
            "triangulatedMeshes": list(self.triangulated),
            "outline": None
            if self.outline is None
            else {
                "present": bool(self.outline.present),
                "colour": [round(float(c), 4) for c in self.outline.colour],
                "widthPixels": round(float(self.outline.width_px), 3),
                "shells": list(self.outline_shells),
            },
            "meshHygiene": dict(self.mesh_reports),
            "timings": {k: round(float(v), 4) for k, v in self.timings.items()},
        }


# ------------------------------------------------------------------------------------------ reading


def read_contour_prim(stage, skel_root_path: str, where: str) -> dict:
    """The fit's CharanimContour data.

    Parameters
    ----------
    stage : Usd.Stage
        The fitted stage.
    skel_root_path : str
        The fitted SkelRoot; its ``CharanimFit/Contour`` is preferred, else the one CharanimContour
        prim below it.
    where : str
        The file, for messages.

    Returns
    -------
    dict
        ``prim`` (path str), ``image`` (resolved path str), ``resolution`` (W, H), ``pixel_to_stage``
        (3, 3), ``mask_source`` str, ``mask_file`` (resolved path str or None), ``plane_depth`` float.

    Raises
    ------
    TextureError
        No CharanimContour prim, several, or missing/unresolvable attributes (named).
    """
    from pxr import Sdf, Usd

    root = stage.GetPrimAtPath(skel_root_path)
    prim = stage.GetPrimAtPath(Sdf.Path(skel_root_path).AppendChild(FIT_SCOPE).AppendChild("Contour"))
    if not prim or prim.GetTypeName() != tokens.CONTOUR:
        found = (
            [
                p
                for p in Usd.PrimRange(root, Usd.TraverseInstanceProxies())
                if p.GetTypeName() == tokens.CONTOUR
            ]
            if root
            else []
        )
        if not found:
            raise TextureError(
                f"{where}: no {tokens.CONTOUR} prim under {skel_root_path}: texture a stage "
                "written by 'charanim fit'"
            )
        if len(found) > 1:
            raise TextureError(
                f"{where}: several {tokens.CONTOUR} prims under {skel_root_path} "
                f"({', '.join(str(p.GetPath()) for p in found)})"
            )
        prim = found[0]
    at = f"{where}: {prim.GetPath()}"

    def get(name, required=True):
        attr = prim.GetAttribute(name)
        value = attr.Get() if attr else None
        if value is None and required:
            raise TextureError(f"{at}: {name} is not authored")
        return value

    def asset(name, required=True):
        value = get(name, required)
        if value is None:
            return None
        resolved = value.resolvedPath
        if not resolved:
            raise TextureError(f"{at}: {name} = @{value.path}@ does not resolve to a file")
        return resolved

    m = np.array(get(tokens.PIXEL_TO_STAGE), dtype=np.float64).reshape(3, 3)
    if (
        not np.isfinite(m).all()
        or abs(np.linalg.det(m[:2, :2])) < 1e-300
        or not np.allclose(m[:, 2], [0, 0, 1])
    ):
        raise TextureError(f"{at}: {tokens.PIXEL_TO_STAGE} is not an invertible 2D affine map: {m.tolist()}")
    source = str(get(tokens.MASK_SOURCE))
    if source not in tokens.MASK_SOURCES:
        raise TextureError(f"{at}: unknown {tokens.MASK_SOURCE} {source!r} (mask, alpha or backgroundKey)")
    res = get(tokens.IMAGE_RESOLUTION)
    depth = get(tokens.PLANE_DEPTH, required=False)
    return {
        "prim": str(prim.GetPath()),
        "image": asset(tokens.IMAGE),
        "resolution": (int(res[0]), int(res[1])),
        "pixel_to_stage": m,
        "mask_source": source,
        "mask_file": asset(tokens.MASK_FILE, required=(source == tokens.MASK_SOURCE_MASK)),
        "plane_depth": None if depth is None else float(depth),
    }


# ------------------------------------------------------------------------------------------ inputs


def _check_options(fmt: str, back: str, topology: str, resolution, back_image=None) -> None:
    if fmt not in FORMATS:
        raise TextureError(f"unknown texture format {fmt!r} (png, exr or tx)")
    if back not in BACK_MODES:
        raise TextureError(f"unknown back mode {back!r} ({', '.join(BACK_MODES)})")
    if (back == "image") != (back_image is not None):
        raise TextureError("--back image needs a drawing of the back (and only it takes one)")
    if topology not in ("auto", "triangles"):
        raise TextureError(f"unknown topology mode {topology!r} (auto or triangles)")
    check_texture_resolution(resolution)


def check_texture_resolution(resolution) -> int:
    """``resolution`` if within 16 .. the :data:`~charanim_usd.limits.MAX_TEXTURE_RESOLUTION` limit."""
    top = int(limit(MAX_TEXTURE_RESOLUTION))
    if not 16 <= int(resolution) <= top:
        raise TextureError(
            f"--resolution {resolution}: the texture size must be 16 .. {top} texels "
            f"(the limit is CHARANIM_{MAX_TEXTURE_RESOLUTION})"
        )
    return int(resolution)


def _output_paths(out: Path, fmt: str, backdrop: bool):
    """The texture's and the plate's paths next to the layer (the plate None without a backdrop)."""
    if not out.parent.resolve().is_dir():
        raise CharanimError(f"{out}: output folder {out.parent} does not exist")
    ext = FORMATS[fmt]
    tex_path = out.with_name(f"{out.stem}_texture{ext}")
    plate_path = out.with_name(f"{out.stem}_backdrop{ext}") if backdrop else None
    return tex_path, plate_path


def _read_inputs(fitted: Path, skel_root, targets, back_image=None):
    """The fitted template, its stage and its contour data; refuses ``targets`` that are inputs."""
    from charanim_usd.usd.stage import open_stage
    from charanim_usd.usd.template import read_template

    import dataclasses

    from charanim_usd.usd.outline import is_outline_shell

    tpl = read_template(fitted, skel_root=skel_root)
    src = open_stage(fitted, "fitted stage")
    # a stage textured before carries outline shells: they are written again, not textured
    meshes = [m for m in tpl.meshes if not is_outline_shell(src.GetPrimAtPath(m.path))]
    tpl = dataclasses.replace(tpl, meshes=meshes)
    data = read_contour_prim(src, tpl.skel_root_path, str(fitted))
    from charanim_usd.usd.guard import guard_stage_outputs

    guard_stage_outputs(targets, inputs=[data["image"], data["mask_file"], back_image], stages=[fitted])
    return tpl, src, data


def rebuild_contour(data: dict):
    """The drawing and its contour rebuilt the way the fit made them (same image, same silhouette
    source, same pixel-to-stage map), from :func:`read_contour_prim`'s ``data``.

    Returns the pixels (H, W, C), their :class:`~charanim_usd.io.image.ImageInfo` and the
    :class:`~charanim_usd.fit.contour.Contour`.
    """
    from charanim_usd.fit.contour import extract_contour
    from charanim_usd.io.image import read_image, read_mask

    pixels, pixel_info = read_image(data["image"])
    mask_file = data["mask_file"] if data["mask_source"] == tokens.MASK_SOURCE_MASK else None
    contour = extract_contour(
        pixels,
        pixel_info,
        mask=None if mask_file is None else read_mask(mask_file),
        mask_path=mask_file,
        pixel_to_stage=data["pixel_to_stage"],
    )
    return pixels, pixel_info, contour


def _silhouette(data: dict, fitted: Path, backdrop: bool):
    """The drawing's colours and the silhouette, rebuilt the way the fit made it (same source, same map).

    Returns ``image`` (H, W, 3) float32, ``mask`` (H, W) bool and whether a backdrop can be made
    (not for a drawing that is transparent around its character).
    """
    from charanim_usd.texture.images import rgb, transparent_outside

    pixels, pixel_info, contour = rebuild_contour(data)
    if contour.mask_source != data["mask_source"]:
        log.warning(
            "%s: the fit's silhouette came from %s but the image now gives %s",
            fitted,
            data["mask_source"],
            contour.mask_source,
        )
    w, h = contour.resolution
    if (w, h) != tuple(data["resolution"]):
        raise TextureError(
            f"{fitted}: {data['prim']}: {tokens.IMAGE_RESOLUTION} is {data['resolution']} but "
            f"{data['image']} is {w}x{h}"
        )
    mask = np.asarray(contour.mask, dtype=bool)
    alpha_cut = (
        backdrop
        and pixel_info.alpha_channel is not None
        and data["mask_source"] == tokens.MASK_SOURCE_ALPHA
        and transparent_outside(mask, pixels[..., pixel_info.alpha_channel])
    )
    if alpha_cut:
        # no background to put behind the character
        log.debug("%s: transparent outside the character: no backdrop", data["image"])
        backdrop = False
    return rgb(pixels), mask, backdrop


def _back_colours(path, tpl, src, meshes, mask, p2s):
    """A drawing of the back in the front drawing's grid: the fitted mesh seen from behind fitted to
    it (:func:`charanim_usd.fit.backview.fit_back_view`), its colours at the rear-most surface's
    places in it (:func:`charanim_usd.texture.backimage.back_colours`); None without one."""
    if path is None:
        return None
    from charanim_usd.errors import ContourError, CorrespondenceError, FitError
    from charanim_usd.fit.backview import fit_back_view
    from charanim_usd.fit.posing import FrontPose
    from charanim_usd.io.image import read_image
    from charanim_usd.texture.backimage import back_colours
    from charanim_usd.texture.images import rgb
    from charanim_usd.usd.fit_inputs import stored_pose_angles

    pixels, info = read_image(path)
    points, faces = _joined(meshes)
    joints = tpl.to_front(tpl.joint_positions())
    angles = stored_pose_angles(src.GetPrimAtPath(tpl.skel_root_path))
    if angles:
        joints = FrontPose.from_degrees(joints, tpl.parents, tpl.joint_names, angles).joints
    try:
        fit = fit_back_view(points, faces, joints, tpl.joint_names, tpl.parents, pixels, info)
    except (ContourError, CorrespondenceError, FitError) as exc:
        msg = str(exc) if str(path) in str(exc) else f"{path}: {exc}"
        raise TextureError(f"--back image: {msg}") from exc
    colours, _ = back_colours(rgb(pixels), fit.contour.mask, fit.pixels, points, faces, mask.shape, p2s)
    log.debug("%s: the back fitted with %d correspondences", path, len(fit.correspondences.sil_pos))
    return colours


def _joined(meshes):
    """The front meshes as one: points (N, 3) and triangles (M, 3) counter-clockwise seen from outside."""
    offsets, points, faces = 0, [], []
    for m in meshes:
        f = np.asarray(m.faces, dtype=np.int64)
        faces.append((f[:, [0, 2, 1]] if m.flip else f) + offsets)
        points.append(m.points)
        offsets += len(m.points)
    return np.concatenate(points), np.concatenate(faces)


def _front_meshes(tpl, src) -> list:
    """The template's meshes in front view space, each with whether the bake reverses its winding.

    A fit that posed the template like the drawing stores its ``poseAngles``: the rest-pose meshes are
    skinned into that pose (:class:`~charanim_usd.fit.posing.FrontPose`), where they lie on the drawing.
    """
    from pxr import UsdGeom

    from charanim_usd.fit.posing import pose_front
    from charanim_usd.texture.pipeline import FrontMesh
    from charanim_usd.usd.fit_inputs import stored_pose_angles

    angles = stored_pose_angles(src.GetPrimAtPath(tpl.skel_root_path))
    meshes = []
    for m in tpl.meshes:
        points = pose_front(tpl, tpl.to_front(m.points_bind), m.joint_indices, m.joint_weights, angles)
        prim = src.GetPrimAtPath(m.path)
        left = UsdGeom.Mesh(prim).GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded
        mirror = np.linalg.det(m.geom_bind[:3, :3]) * np.linalg.det(tpl.front[:3, :3]) < 0
        meshes.append(FrontMesh(name=m.path, points=points, faces=m.faces, flip=left != mirror))
    return meshes


# ------------------------------------------------------------------------------------------ authoring


def _new_layer(src, out: Path, fitted: Path, skel_root_path: str):
    """The output layer's stage: it sublayers the fitted stage and takes its metadata and default prim."""
    from pxr import Sdf

    from charanim_usd.usd.stage import copy_stage_metadata, new_layer_stage

    stage = new_layer_stage(out, [fitted])
    copy_stage_metadata(src, stage)
    if not stage.GetRootLayer().defaultPrim:
        # the default prim is a root-layer opinion: take the first one of the layer stack, else the
        # SkelRoot's top-level ancestor, so that the output can be referenced like the template
        names = [layer.defaultPrim for layer in src.GetLayerStack() if layer.defaultPrim]
        stage.GetRootLayer().defaultPrim = (
            names[0] if names else Sdf.Path(skel_root_path).GetPrefixes()[0].name
        )
    return stage


def _author_meshes_st(stage, tpl, arrays, topology: str) -> list:
    """Author every mesh's ``st`` (triangulating the meshes a seam cuts); returns the triangulated ones."""
    from pxr import UsdGeom

    from charanim_usd.texture.pipeline import mesh_st
    from charanim_usd.usd.material import author_fan_triangulation, author_st

    st_idx = arrays.atlas.st_indices.reshape(-1, 3)
    offsets = arrays.tri_offsets
    triangulated = []
    for i, m in enumerate(tpl.meshes):
        geom = UsdGeom.Mesh(stage.GetPrimAtPath(m.path))
        uv = mesh_st(
            st_idx[offsets[i] : offsets[i + 1]], arrays.atlas.st, m.face_vertex_counts, topology, m.path
        )
        if not uv.polygons:
            done = author_fan_triangulation(geom, m.faces, m.face_map, uv.fvpos)
            triangulated.append(m.path)
            log.debug(
                "%s: authored the fan triangulation (a UV seam cuts a polygon)%s",
                m.path,
                ": " + ", ".join(done) if done else "",
            )
        author_st(geom, uv.st, uv.indices)
    return triangulated


def _bind_material(stage, tpl, tex_rel: str):
    """One material for every mesh, bound to the meshes and to their material-bound face subsets.

    The template's materials that nothing binds any more and that fail USD validation are
    deactivated (:func:`charanim_usd.usd.material.deactivate_broken_unbound_materials`).
    """
    from pxr import UsdGeom, UsdShade

    from charanim_usd.checks.usd_plugin import pxr_validators
    from charanim_usd.usd.material import author_material, deactivate_broken_unbound_materials

    material = None
    for m in tpl.meshes:
        prim = stage.GetPrimAtPath(m.path)
        if material is None:
            material = author_material(stage, m.path, tex_rel)
        else:
            UsdShade.MaterialBindingAPI.Apply(prim).Bind(material)
        # face subsets bound to the template's own materials would override the new look
        for subset in UsdGeom.Subset.GetAllGeomSubsets(UsdGeom.Mesh(prim)):
            if (
                subset.GetFamilyNameAttr().Get() == UsdShade.Tokens.materialBind
                or UsdShade.MaterialBindingAPI(subset.GetPrim()).GetDirectBindingRel()
            ):
                UsdShade.MaterialBindingAPI.Apply(subset.GetPrim()).Bind(material)
    deactivate_broken_unbound_materials(stage, {str(material.GetPath())}, pxr_validators())
    return material


def _author_backdrop(stage, out: Path, tpl, p2s, shape, arrays, plate_path, margin: float):
    """The backdrop card showing ``plate_path``: the (H, W) ``shape`` image's rectangle in front view,
    ``margin`` character heights behind the rearmost point. Returns its path (None without a plate)."""
    from charanim_usd.core.geometry import transform_points_2d
    from charanim_usd.usd.material import author_backdrop_card, backdrop_parent
    from charanim_usd.usd.stage import relative_asset_path

    if plate_path is None:
        return None
    verts = arrays.vertices
    plate_rel = relative_asset_path(plate_path, out)
    h, w = shape
    corners_px = np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=np.float64)
    xy = transform_points_2d(corners_px, p2s)
    height = max(float(verts[:, 1].max() - verts[:, 1].min()), 1e-9)
    z = float(verts[:, 2].min()) - margin * height
    corners = np.c_[xy, np.full(4, z)]
    path = backdrop_parent(stage, tpl.skel_root_path).GetPath().AppendChild(BACKDROP_NAME)
    card, _ = author_backdrop_card(stage, path, corners, np.linalg.inv(tpl.world_to_front), plate_rel)
    return str(card.GetPath())


def _author_outline(stage, tpl, meshes, arrays, p2s, outline) -> list:
    """The outline shells (:mod:`charanim_usd.usd.outline`) of every mesh when the drawing has an
    outline (``outline`` None) or when asked (True), inflated around the mesh's rest points; returns
    their paths."""
    from charanim_usd.core.geometry import transform_points
    from charanim_usd.texture.shell import inflate
    from charanim_usd.texture.strokes import srgb_to_linear
    from charanim_usd.usd.outline import author_outline_shell

    found = arrays.outline
    if outline is False or found is None or not found.present:
        if outline is True:
            log.warning("the drawing has no outline: no outline shell written")
        return []
    pixel = float(np.sqrt(abs(np.linalg.det(np.asarray(p2s)[:2, :2]))))
    # half the drawn line lies inside the silhouette: the shell adds the other half outside it
    width = max(0.5 * float(found.width_px), 1.0) * pixel
    colour = srgb_to_linear(found.colour)
    paths, material = [], None
    for m, fm in zip(tpl.meshes, meshes):
        faces = np.asarray(fm.faces, dtype=np.int64)
        outward = faces[:, [0, 2, 1]] if fm.flip else faces
        # the shell is skinned like its mesh, so it is made around the rest points, not around the
        # drawing's pose the bake projects (``fm.points``, posed where the fit posed the template)
        inflated, keep = inflate(tpl.to_front(m.points_bind), outward, width)
        local = transform_points(tpl.from_front(inflated), np.linalg.inv(m.geom_bind))
        prim, material = author_outline_shell(
            stage,
            m.path,
            local,
            np.asarray(m.faces)[keep],
            colour,
            None if material is None else material.GetPath(),
        )
        paths.append(str(prim.GetPath()))
    return paths


def _write_files(stage, out: Path, textures, laps) -> None:
    """Textures first, the layer last; a failure removes what this call wrote."""
    from charanim_usd.texture.bake import write_texture
    from charanim_usd.usd.stage import save_layer

    made = []
    try:
        for path, pixels in textures:
            write_texture(path, pixels)
            made.append(path)
        laps("write_textures")
        save_layer(stage.GetRootLayer(), out)
    except BaseException:
        for p in made:
            if p.exists():
                p.unlink()
        raise
    laps("write_stage")


def _figures(arrays, mask) -> dict:
    """:class:`TextureResult` fields measured on the arrays."""
    from charanim_usd.checks.quality import drawing_coverage

    bake = arrays.bake
    return {
        "chart_count": arrays.atlas.chart_count,
        "seen_fraction": float(bake.seen.sum() / max(bake.covered.sum(), 1)),
        "drawing_coverage": drawing_coverage(bake.seen_px, mask),
        "covered_fraction": float(bake.covered.mean()),
        "front_mae": arrays.front_mae,
        "fidelity_pixels": arrays.fidelity_pixels,
        "mesh_reports": arrays.mesh_reports,
        "outline": arrays.outline,
    }


# ------------------------------------------------------------------------------------------ the step


def texture_character(
    fitted_stage,
    out_path,
    *,
    resolution: int = 2048,
    fmt: str = "png",
    back: str = "clean",
    backdrop: bool = True,
    skel_root=None,
    topology: str = "auto",
    padding: int = 8,
    backdrop_margin: float = 0.1,
    plate_method: str = "pushpull",
    report=None,
    outline: bool | None = None,
    back_image=None,
) -> TextureResult:
    """Re-texture a fitted character from its drawing and write the result as a new layer.

    Parameters
    ----------
    fitted_stage : path-like
        A stage written by ``charanim fit`` (a skinned template with a CharanimContour prim).
    out_path : path-like
        The layer to write (``.usda``, ``.usdc``, ``.usd``); it sublayers ``fitted_stage``. The
        texture goes next to it as ``<stem>_texture.<ext>``, the plate as ``<stem>_backdrop.<ext>``.
    resolution : int
        Texture size (R x R texels).
    fmt : {"png", "exr", "tx"}
        8-bit PNG, half-float EXR, or tiled mip-mapped 8-bit ``.tx`` (OpenImageIO maketx).
    back : {"clean", "mirror", "nearest"}
        Colour of surface the front does not see (:func:`charanim_usd.texture.pipeline.texture_arrays`).
    backdrop : bool
        Write the background plate and its card behind the character.
    skel_root : str, optional
        The SkelRoot, when the stage has several.
    topology : {"auto", "triangles"}
        ``"auto"`` keeps authored polygons where the atlas can be expressed on them and triangulates
        a mesh only where a seam cuts a polygon; ``"triangles"`` always authors the triangulation.
    padding : int
        Texels between atlas charts.
    backdrop_margin : float
        The card's depth behind the mesh's rearmost point, as a fraction of the character's height.
    plate_method : {"pushpull", "biharmonic"}
        Hole filling of the plate (:func:`charanim_usd.texture.plate.make_plate`).
    report : path-like, optional
        Also write :meth:`TextureResult.report` as JSON.
    outline : bool, optional
        Outline band out of the colours, restored as a shell (:mod:`charanim_usd.usd.outline`):
        None when the drawing has an outline, False never.
    back_image : path-like, optional
        With ``back="image"``: a drawing of the back (:mod:`charanim_usd.texture.backimage`).

    Returns
    -------
    TextureResult

    Raises
    ------
    TextureError
        No CharanimContour, an unresolvable image, an unknown format/back/topology, a failed atlas,
        bake or write.
    CharanimError
        The output would overwrite an input, its folder does not exist, USD refused a write.
    ImageError, ContourError
        The image or mask cannot be read, or no silhouette can be rebuilt from them.
    """
    from charanim_usd.texture.pipeline import Laps, texture_arrays
    from charanim_usd.usd.stage import check_layer_name, relative_asset_path

    laps = Laps()
    _check_options(fmt, back, topology, resolution, back_image)
    resolution = int(resolution)
    fitted, out = Path(fitted_stage), check_layer_name(out_path)
    tex_path, plate_path = _output_paths(out, fmt, backdrop)
    targets = [("-o", out), ("texture", tex_path), ("backdrop", plate_path), ("--report", report)]
    tpl, src, data = _read_inputs(fitted, skel_root, targets, back_image)
    laps("read")

    image, mask, backdrop = _silhouette(data, fitted, backdrop)
    plate_path = plate_path if backdrop else None
    p2s = data["pixel_to_stage"]
    laps("silhouette")

    meshes = _front_meshes(tpl, src)
    options = dict(resolution=resolution, fmt=fmt, back=back, padding=padding, backdrop=backdrop)
    options["back_colours"] = _back_colours(back_image, tpl, src, meshes, mask, p2s)
    arrays = texture_arrays(
        meshes, image, mask, p2s, plate_method=plate_method, laps=laps, outline=outline, **options
    )

    stage = _new_layer(src, out, fitted, tpl.skel_root_path)
    triangulated = _author_meshes_st(stage, tpl, arrays, topology)
    material = _bind_material(stage, tpl, relative_asset_path(tex_path, out))
    backdrop_prim = _author_backdrop(stage, out, tpl, p2s, mask.shape, arrays, plate_path, backdrop_margin)
    shells = _author_outline(stage, tpl, meshes, arrays, p2s, outline)
    laps("author")

    textures = [(tex_path, arrays.bake.texture)] + ([(plate_path, arrays.plate)] if backdrop else [])
    _write_files(stage, out, textures, laps)
    laps.timings["total"] = laps.elapsed()

    result = TextureResult(
        stage_path=out,
        texture_path=tex_path,
        backdrop_path=plate_path,
        backdrop_prim=backdrop_prim,
        material_path=str(material.GetPath()),
        resolution=resolution,
        triangulated=triangulated,
        outline_shells=shells,
        timings=laps.timings,
        **_figures(arrays, mask),
    )
    if report is not None:
        from charanim_usd.layers.fit import write_report

        write_report(result.report(), report)
    return result
