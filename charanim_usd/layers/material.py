"""``texture_character``: re-texture a fitted character from its own drawing, as a new USD layer.

The method ("Animating Character Images in 3D Space") transfers the colours and patterns of the
image to the fitted model as its texture and plays the character in front of its drawing's
background with the character cut out. This module is the USD edge of that step; the work is done
on arrays by :mod:`charanim_usd.texture.meshcheck` (hygiene), :mod:`charanim_usd.texture.atlas` (xatlas UV
atlas), :mod:`charanim_usd.texture.bake` (projected bake), :mod:`charanim_usd.texture.plate` (background
plate) and :mod:`charanim_usd.usd.material` (UsdPreviewSurface network and ``st``).

The output is a new layer that sublayers the fitted stage (by a relative path) and holds only the
texturing opinions: the meshes' ``primvars:st`` (indexed face-varying; the template's own UVs stay
under ``primvars:st_template``), their material and binding, and the backdrop card. The fitted stage
is never modified. Points, joint influences and point order are untouched, so skinning is unchanged.

Pixel conventions
-----------------
The fit's ``charanim:pixelToStage`` (the contour module's convention) maps continuous pixel
coordinates in which pixel (column i, row j) has its centre at (i + 0.5, j + 0.5) and the image
spans [0, W] x [0, H]. The bake (:mod:`charanim_usd.texture.bake`) puts pixel centres at integer
coordinates. :func:`bake_pixel_to_stage` converts the first to the second (a half-pixel
translation), so that a surface point at the centre of pixel (i, j) takes exactly that pixel's colour.

Topology
--------
xatlas cuts charts along triangle edges, so the atlas gives one ``st`` index per triangle corner.
Where the authored faces are polygons, the indices are written per authored face-vertex when every
triangle of a polygon agrees on each of its corners. When a seam cuts a polygon (across its
fan-triangulation diagonal), that is not expressible on the polygon, and the mesh's topology is
authored as its fan triangulation (``faceVertexCounts`` all 3, ``faceVertexIndices`` the triangles;
the same triangles every consumer already renders). Points and vertex/varying/constant primvars
(joint influences included) are unaffected; face-varying primvars are remapped (as indexed primvars
whose indices pick, per triangle corner, the authored face-vertex it came from), uniform primvars
likewise per triangle from its polygon, a face-varying or uniform ``normals`` attribute is expanded,
``holeIndices`` and face ``GeomSubset`` indices are remapped to the polygons' triangles. Primvars with
``elementSize`` > 1 of these interpolations are blocked (logged).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from charanim_usd.errors import CharanimError, TextureError

__all__ = [
    "TextureResult",
    "texture_character",
    "read_contour_prim",
    "bake_pixel_to_stage",
    "front_fidelity",
    "FORMATS",
    "BACKDROP_NAME",
]

log = logging.getLogger(__name__)

#: Texture file extension per ``fmt``.
FORMATS = {"png": ".png", "exr": ".exr", "tx": ".tx"}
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
    """

    stage_path: Path
    texture_path: Path
    backdrop_path: Path | None
    backdrop_prim: str | None
    material_path: str
    resolution: int
    chart_count: int
    seen_fraction: float
    covered_fraction: float
    front_mae: np.ndarray
    fidelity_pixels: int
    triangulated: list = field(default_factory=list)
    mesh_reports: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)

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
            "coveredFraction": round(float(self.covered_fraction), 6),
            "frontFidelityMAE255": [round(float(v) * 255.0, 4) for v in self.front_mae],
            "frontFidelityPixels": int(self.fidelity_pixels),
            "triangulatedMeshes": list(self.triangulated),
            "meshHygiene": dict(self.mesh_reports),
            "timings": {k: round(float(v), 4) for k, v in self.timings.items()},
        }


# ------------------------------------------------------------------------------------------ conventions


def bake_pixel_to_stage(pixel_to_stage: np.ndarray) -> np.ndarray:
    """The fit's pixel-to-stage matrix in the bake's pixel convention.

    Parameters
    ----------
    pixel_to_stage : (3, 3) float
        Row-vector map of continuous pixel coordinates (pixel centres at +0.5, the contour's and the
        stored ``charanim:pixelToStage``'s convention) to front view (X, Y).

    Returns
    -------
    (3, 3) float64
        The map of pixel coordinates with centres at integers (:mod:`charanim_usd.texture.bake`):
        ``[i, j, 1] @ result == [i + 0.5, j + 0.5, 1] @ pixel_to_stage``.
    """
    shift = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.5, 0.5, 1.0]])
    return shift @ np.asarray(pixel_to_stage, dtype=np.float64)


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
    prim = stage.GetPrimAtPath(Sdf.Path(skel_root_path).AppendPath(Sdf.Path("CharanimFit/Contour")))
    if not prim or prim.GetTypeName() != "CharanimContour":
        found = (
            [
                p
                for p in Usd.PrimRange(root, Usd.TraverseInstanceProxies())
                if p.GetTypeName() == "CharanimContour"
            ]
            if root
            else []
        )
        if not found:
            raise TextureError(
                f"{where}: no CharanimContour prim under {skel_root_path}: texture a stage "
                "written by 'charanim fit'"
            )
        if len(found) > 1:
            raise TextureError(
                f"{where}: several CharanimContour prims under {skel_root_path} "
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

    m = np.array(get("charanim:pixelToStage"), dtype=np.float64).reshape(3, 3)
    if (
        not np.isfinite(m).all()
        or abs(np.linalg.det(m[:2, :2])) < 1e-300
        or not np.allclose(m[:, 2], [0, 0, 1])
    ):
        raise TextureError(f"{at}: charanim:pixelToStage is not an invertible 2D affine map: {m.tolist()}")
    source = str(get("charanim:maskSource"))
    if source not in ("mask", "alpha", "backgroundKey"):
        raise TextureError(f"{at}: unknown charanim:maskSource {source!r} (mask, alpha or backgroundKey)")
    res = get("charanim:imageResolution")
    depth = get("charanim:planeDepth", required=False)
    return {
        "prim": str(prim.GetPath()),
        "image": asset("charanim:image"),
        "resolution": (int(res[0]), int(res[1])),
        "pixel_to_stage": m,
        "mask_source": source,
        "mask_file": asset("charanim:maskFile", required=(source == "mask")),
        "plane_depth": None if depth is None else float(depth),
    }


def _rgb(pixels: np.ndarray) -> np.ndarray:
    """(H, W, C) -> (H, W, 3) float32: colour channels only (alpha dropped, grey repeated)."""
    if pixels.shape[2] >= 3:
        return np.ascontiguousarray(pixels[..., :3], dtype=np.float32)
    return np.ascontiguousarray(np.repeat(pixels[..., :1], 3, axis=2), dtype=np.float32)


# ------------------------------------------------------------------------------------------ measuring


def front_fidelity(
    vertices: np.ndarray,
    faces: np.ndarray,
    corner_st: np.ndarray,
    texture: np.ndarray,
    image: np.ndarray,
    mask: np.ndarray,
    pixel_to_stage: np.ndarray,
    inset: int = 2,
):
    """Front fidelity of a texture: texture at each pixel's front-most surface point vs the pixel.

    Parameters
    ----------
    vertices : (n, 3) float
        Front view space points.
    faces : (m, 3) int
    corner_st : (m, 3, 2) float
        UV of every triangle corner.
    texture : (R, R, C) float
        Row 0 at t = 1 (as :func:`charanim_usd.texture.bake.bake_texture` makes it).
    image : (H, W, C) float
    mask : (H, W) bool
    pixel_to_stage : (3, 3) float
        The stored (contour) convention: pixel centres at +0.5.
    inset : int
        Pixels measured are ``inset`` pixels inside the mask (binary erosion).

    Returns
    -------
    mae : (C,) float64
        Mean absolute error per channel.
    count : int
        Pixels measured (inside the eroded mask and covered by the mesh).
    """
    from scipy import ndimage

    from charanim_usd.texture.bake import rasterize_triangles, sample_texture, to_pixels

    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    h, w = mask.shape
    pix = to_pixels(v[:, :2], bake_pixel_to_stage(pixel_to_stage))
    tri, x, y, bary = rasterize_triangles(pix[f], w, h)
    z = np.einsum("ij,ij->i", bary, v[f[tri], 2])
    key = y * w + x
    order = np.lexsort((-z, key))  # per pixel, the largest z first
    first = np.ones(len(order), dtype=bool)
    first[1:] = key[order][1:] != key[order][:-1]
    sel = order[first]
    inner = ndimage.binary_erosion(mask, iterations=int(inset)) if inset > 0 else mask
    sel = sel[inner[y[sel], x[sel]]]
    if len(sel) == 0:
        return np.full(texture.shape[2], np.nan), 0
    st = np.einsum("ij,ijk->ik", bary[sel], np.asarray(corner_st)[tri[sel]])
    got = sample_texture(np.asarray(texture, dtype=np.float32), st)
    want = image[y[sel], x[sel], : texture.shape[2]]
    return np.abs(got.astype(np.float64) - want).mean(axis=0), int(len(sel))


# ------------------------------------------------------------------------------------------ topology


def _face_vertex_positions(counts: np.ndarray, face_map: np.ndarray) -> np.ndarray:
    """(m, 3) int: the authored face-vertex position of every fan-triangle corner."""
    counts = np.asarray(counts, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    ntri = counts - 2
    t = np.arange(len(face_map)) - np.repeat(np.cumsum(ntri) - ntri, ntri)
    base = starts[face_map]
    return np.stack([base, base + t + 1, base + t + 2], axis=1)


def _polygon_st_indices(fvpos: np.ndarray, tri_idx: np.ndarray, n_fv: int):
    """Per authored face-vertex st index, or None when triangles of a polygon disagree on a corner."""
    per_fv = np.full(n_fv, -1, dtype=np.int64)
    per_fv[fvpos.ravel()] = tri_idx.ravel()
    if np.any(per_fv < 0) or not np.array_equal(per_fv[fvpos.ravel()], tri_idx.ravel()):
        return None
    return per_fv


def _triangulate_topology(
    mesh, faces: np.ndarray, face_map: np.ndarray, fvpos: np.ndarray, skip_primvars=("st",)
) -> list:
    """Author a mesh's fan triangulation on the edit target and remap its topology-bound data.

    Returns the list of what was remapped or blocked, for the log.
    """
    from pxr import Usd, UsdGeom, Vt

    done = []
    prim = mesh.GetPrim()
    fv_flat = fvpos.ravel().astype(np.int32)
    tri_face = np.asarray(face_map, dtype=np.int32)
    api = UsdGeom.PrimvarsAPI(prim)
    for pv in api.GetPrimvarsWithAuthoredValues():
        interp = pv.GetInterpolation()
        if interp not in (UsdGeom.Tokens.faceVarying, UsdGeom.Tokens.uniform):
            continue
        name = pv.GetPrimvarName()
        if pv.GetElementSize() != 1:
            pv.GetAttr().Block()
            if pv.IsIndexed():
                pv.BlockIndices()
            done.append(f"blocked {name} ({interp}, elementSize {pv.GetElementSize()})")
            continue
        pick = fv_flat if interp == UsdGeom.Tokens.faceVarying else tri_face
        values = pv.Get(Usd.TimeCode.Default())
        if values is None:
            continue
        if pv.IsIndexed():
            old = np.asarray(pv.GetIndices(), dtype=np.int32)
            new = old[pick]
        else:
            new = pick
        pv.Set(values)
        pv.SetIndices(Vt.IntArray.FromNumpy(np.ascontiguousarray(new, dtype=np.int32)))
        done.append(f"remapped {name} ({interp})")
    normals = mesh.GetNormalsAttr()
    if normals and normals.HasValue():
        interp = mesh.GetNormalsInterpolation()
        if interp in (UsdGeom.Tokens.faceVarying, UsdGeom.Tokens.uniform):
            n = np.asarray(normals.Get(), dtype=np.float32).reshape(-1, 3)
            pick = fv_flat if interp == UsdGeom.Tokens.faceVarying else tri_face
            normals.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(n[pick])))
            mesh.SetNormalsInterpolation(interp)
            done.append(f"expanded normals ({interp})")
    holes = mesh.GetHoleIndicesAttr().Get()
    if holes is not None and len(holes):
        new_holes = np.flatnonzero(np.isin(tri_face, np.asarray(holes))).astype(np.int32)
        mesh.GetHoleIndicesAttr().Set(Vt.IntArray.FromNumpy(new_holes))
        done.append("remapped holeIndices")
    for subset in UsdGeom.Subset.GetAllGeomSubsets(mesh):
        if subset.GetElementTypeAttr().Get() != UsdGeom.Tokens.face:
            continue
        idx = subset.GetIndicesAttr().Get()
        if idx is None:
            continue
        new_idx = np.flatnonzero(np.isin(tri_face, np.asarray(idx))).astype(np.int32)
        subset.GetIndicesAttr().Set(Vt.IntArray.FromNumpy(new_idx))
        done.append(f"remapped subset {subset.GetPrim().GetName()}")
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(np.full(len(faces), 3, dtype=np.int32)))
    mesh.GetFaceVertexIndicesAttr().Set(
        Vt.IntArray.FromNumpy(np.ascontiguousarray(faces.ravel(), dtype=np.int32))
    )
    return done


# ------------------------------------------------------------------------------------------ backdrop


def _backdrop_parent(stage, skel_root_path: str):
    """Where the card goes: the SkelRoot's parent, or the SkelRoot itself when it is a root prim."""
    root = stage.GetPrimAtPath(skel_root_path)
    parent = root.GetParent()
    if parent.IsPseudoRoot():
        return root
    return parent


def _author_backdrop(stage, parent, corners_front: np.ndarray, front_to_world: np.ndarray, plate_rel: str):
    """A one-quad Mesh with st under ``parent``, its corners at ``corners_front`` (4, 3) front view."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

    from charanim_usd.usd.fit_prims import vertex_normals
    from charanim_usd.usd.material import author_material, author_st
    from charanim_usd.core.geometry import transform_points

    xf = UsdGeom.XformCache(Usd.TimeCode.Default())
    parent_to_world = np.array(xf.GetLocalToWorldTransform(parent), dtype=np.float64)
    to_local = front_to_world @ np.linalg.inv(parent_to_world)
    local = transform_points(corners_front, to_local)
    # counter-clockwise seen from the front (normal toward the viewer); the image's corners in
    # pixel order (y down) are clockwise under a y-flipping pixelToStage. A reflection in to_local
    # needs no change: renderers flip the winding of a mirrored prim themselves.
    x, y = corners_front[:, 0], corners_front[:, 1]
    ccw = float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y)) > 0
    order = [0, 1, 2, 3] if ccw else [0, 3, 2, 1]
    path = parent.GetPath().AppendChild(BACKDROP_NAME)
    card = UsdGeom.Mesh.Define(stage, path)
    card.CreatePointsAttr().Set(Vt.Vec3fArray.FromNumpy(local.astype(np.float32)))
    card.CreateFaceVertexCountsAttr().Set(Vt.IntArray([4]))
    card.CreateFaceVertexIndicesAttr().Set(Vt.IntArray(order))
    card.CreateSubdivisionSchemeAttr().Set(UsdGeom.Tokens.none)
    card.CreateDoubleSidedAttr().Set(True)
    # a polygonal mesh (no subdivision) needs authored normals (NVIDIA's NormalsExistChecker)
    quad = np.array([[order[0], order[1], order[2]], [order[0], order[2], order[3]]])
    card.CreateNormalsAttr().Set(Vt.Vec3fArray.FromNumpy(vertex_normals(local, quad)))
    card.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    card.CreateExtentAttr().Set(
        Vt.Vec3fArray.FromNumpy(np.array([local.min(0), local.max(0)], dtype=np.float32))
    )
    # corners: image top-left, top-right, bottom-right, bottom-left -> st (0,1), (1,1), (1,0), (0,0)
    st = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], dtype=np.float64)
    author_st(card, st[order], np.arange(4))
    material = author_material(stage, path, plate_rel, wrap="clamp", roughness=1.0)
    # unlit look: the plate drives emission, no diffuse response to lights
    surface = UsdShade.Shader(stage.GetPrimAtPath(material.GetPath().AppendChild("PreviewSurface")))
    tex = UsdShade.Shader(stage.GetPrimAtPath(material.GetPath().AppendChild("diffuseTexture")))
    diffuse = surface.GetInput("diffuseColor")
    diffuse.ClearSources()
    diffuse.Set(Gf.Vec3f(0.0, 0.0, 0.0))
    surface.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(tex.GetOutput("rgb"))
    return card, material


def _deactivate_broken_unbound_materials(stage, keep) -> list:
    """Deactivate (in the edit target) Materials nothing binds any more that fail USD validation.

    The template's own material is replaced by the new binding; when it is also invalid (e.g.
    CesiumMan's ``token`` ``inputs:varname`` where UsdPrimvarReader wants a ``string``), it would make
    the output fail ``pxr.UsdValidation`` although no prim uses it. Materials still bound by a prim,
    and valid ones, are left alone. Returns the deactivated paths.
    """
    from pxr import Usd, UsdShade, UsdValidation

    bound = set(keep)
    materials = []
    for prim in stage.Traverse(Usd.TraverseInstanceProxies()):
        if prim.IsA(UsdShade.Material):
            materials.append(prim.GetPath())
        rel = UsdShade.MaterialBindingAPI(prim).GetDirectBindingRel()
        if rel:
            bound.update(str(t) for t in rel.GetTargets())
    unbound = [m for m in materials if str(m) not in bound]
    if not unbound:
        return []
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    errors = UsdValidation.ValidationContext(validators).Validate(stage)
    broken = set()
    for err in errors:
        if err.GetType() != UsdValidation.ValidationErrorType.Error:
            continue
        for site in err.GetSites():
            if site.IsProperty():
                path = site.GetProperty().GetPath().GetPrimPath()
            elif site.IsPrim():
                path = site.GetPrim().GetPath()
            else:
                continue
            for m in unbound:
                if path.HasPrefix(m):
                    broken.add(m)
    for m in sorted(broken):
        stage.GetPrimAtPath(m).SetActive(False)
        log.warning(
            "%s: deactivated the template's material, no longer bound and invalid for USD validation", m
        )
    return [str(m) for m in sorted(broken)]


# ------------------------------------------------------------------------------------------ the step


def texture_character(
    fitted_stage,
    out_path,
    *,
    resolution: int = 2048,
    fmt: str = "png",
    back: str = "mirror",
    backdrop: bool = True,
    skel_root=None,
    topology: str = "auto",
    padding: int = 8,
    backdrop_margin: float = 0.1,
    plate_method: str = "pushpull",
    report=None,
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
    back : {"mirror", "nearest"}
        Colour of surface the front view does not see (see :func:`charanim_usd.texture.bake.bake_texture`).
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
    from pxr import Sdf, UsdGeom, UsdShade

    from charanim_usd.texture.atlas import build_atlas
    from charanim_usd.core.geometry import transform_points_2d as apply_transform_2d
    from charanim_usd.layers.fit import read_contour as extract_contour
    from charanim_usd.io.image import read_image
    from charanim_usd.texture.meshcheck import check_mesh
    from charanim_usd.texture.plate import make_plate
    from charanim_usd.texture.bake import bake_texture, write_texture
    from charanim_usd.usd.material import author_material, author_st
    from charanim_usd.usd.stage import copy_stage_metadata, new_layer_stage, relative_asset_path, save_layer
    from charanim_usd.usd.stage import open_stage
    from charanim_usd.usd.template import read_template

    timings = {}
    t_start = time.perf_counter()
    tic = time.perf_counter()

    def lap(name):
        nonlocal tic
        now = time.perf_counter()
        timings[name] = timings.get(name, 0.0) + now - tic
        tic = now

    if fmt not in FORMATS:
        raise TextureError(f"unknown texture format {fmt!r} (png, exr or tx)")
    if back not in ("mirror", "nearest"):
        raise TextureError(f"unknown back mode {back!r} (mirror or nearest)")
    if topology not in ("auto", "triangles"):
        raise TextureError(f"unknown topology mode {topology!r} (auto or triangles)")
    if int(resolution) < 16:
        raise TextureError(f"texture resolution must be at least 16, got {resolution}")
    resolution = int(resolution)
    fitted = Path(fitted_stage)
    out = Path(out_path)
    if not out.parent.resolve().is_dir():
        raise CharanimError(f"{out}: output folder {out.parent} does not exist")
    ext = FORMATS[fmt]
    tex_path = out.with_name(f"{out.stem}_texture{ext}")
    plate_path = out.with_name(f"{out.stem}_backdrop{ext}") if backdrop else None

    tpl = read_template(fitted, skel_root=skel_root)
    src = open_stage(fitted, "fitted stage")
    data = read_contour_prim(src, tpl.skel_root_path, str(fitted))
    inputs = {Path(p).resolve() for p in (fitted, data["image"], data["mask_file"]) if p}
    for target in (out, tex_path, plate_path):
        if target is not None and target.resolve() in inputs:
            raise CharanimError(f"{target}: refusing to overwrite an input file")
    lap("read")

    # The silhouette, rebuilt the way the fit made it (same source, same map).
    contour = extract_contour(
        data["image"],
        mask=data["mask_file"] if data["mask_source"] == "mask" else None,
        pixel_to_stage=data["pixel_to_stage"],
    )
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
            f"{fitted}: {data['prim']}: charanim:imageResolution is {data['resolution']} but "
            f"{data['image']} is {w}x{h}"
        )
    mask = np.asarray(contour.mask, dtype=bool)
    pixels, pixel_info = read_image(data["image"])
    image = _rgb(pixels)
    if backdrop and pixel_info.alpha_channel is not None and data.get("mask_source") == "alpha":
        from scipy import ndimage

        # well away from the character (past its anti-aliased edge), is the drawing transparent?
        outside = ~ndimage.binary_dilation(mask, iterations=3)
        alpha = pixels[..., pixel_info.alpha_channel]
        if outside.any() and float(np.mean(alpha[outside] < 1.0 / 255.0)) > 0.99:
            # an alpha-cut drawing: there is no background to put behind the character
            log.info("%s: transparent outside the character: no backdrop", data["image"])
            backdrop = False
            plate_path = None
    p2s = data["pixel_to_stage"]
    lap("silhouette")

    # The fitted meshes in front view, as one mesh (occlusion between meshes counts).
    vs, fs, bake_fs, offsets, tri_offsets = [], [], [], [0], [0]
    for m in tpl.meshes:
        v = tpl.to_front(m.points_bind)
        prim = src.GetPrimAtPath(m.path)
        left = UsdGeom.Mesh(prim).GetOrientationAttr().Get() == UsdGeom.Tokens.leftHanded
        mirror = np.linalg.det(m.geom_bind[:3, :3]) * np.linalg.det(tpl.front[:3, :3]) < 0
        f = m.faces.astype(np.int64) + offsets[-1]
        vs.append(v)
        fs.append(f)
        bake_fs.append(f[:, [0, 2, 1]] if left != mirror else f)
        offsets.append(offsets[-1] + len(v))
        tri_offsets.append(tri_offsets[-1] + len(f))
    verts = np.concatenate(vs)
    faces = np.concatenate(fs)
    bake_faces = np.concatenate(bake_fs)
    flipped = np.any(bake_faces != faces, axis=1)

    reports = {}
    skip = np.zeros(len(faces), dtype=bool)
    for i, m in enumerate(tpl.meshes):
        rep = check_mesh(vs[i], fs[i] - offsets[i], name=m.path)
        reports[m.path] = rep.summary()
        skip[tri_offsets[i] : tri_offsets[i + 1]] = rep.atlas_skip
        (log.info if rep.clean else log.warning)("%s: %s", m.path, rep.summary())
    lap("meshcheck")

    atlas = build_atlas(verts, faces, resolution=resolution, padding=padding, skip_faces=skip)
    lap("atlas")
    st_idx = atlas.st_indices.reshape(-1, 3)
    bake_idx = np.where(flipped[:, None], st_idx[:, [0, 2, 1]], st_idx).ravel()
    bake = bake_texture(
        verts,
        bake_faces,
        atlas.st,
        bake_idx,
        image,
        mask,
        bake_pixel_to_stage(p2s),
        resolution=resolution,
        back=back,
    )
    for k, v in bake.timings.items():
        timings[f"bake_{k}"] = v
    tic = time.perf_counter()
    texture = bake.texture
    written = (
        np.rint(np.clip(texture, 0, 1) * 255.0) / 255.0
        if fmt in ("png", "tx")
        else np.clip(texture, 0, 1).astype(np.float16).astype(np.float32)
    )
    mae, count = front_fidelity(verts, faces, atlas.corner_st, written, image, mask, p2s)
    lap("fidelity")
    plate = make_plate(image, mask, method=plate_method) if backdrop else None
    lap("plate")

    # ---- the layer
    stage = new_layer_stage(out, [fitted])
    copy_stage_metadata(src, stage)
    if not stage.GetRootLayer().defaultPrim:
        # the default prim is a root-layer opinion: take the first one of the layer stack, else the
        # SkelRoot's top-level ancestor, so that the output can be referenced like the template
        names = [layer.defaultPrim for layer in src.GetLayerStack() if layer.defaultPrim]
        stage.GetRootLayer().defaultPrim = (
            names[0] if names else Sdf.Path(tpl.skel_root_path).GetPrefixes()[0].name
        )
    tex_rel = relative_asset_path(tex_path, out)
    triangulated = []
    material = None
    for i, m in enumerate(tpl.meshes):
        geom = UsdGeom.Mesh(stage.GetPrimAtPath(m.path))
        idx = st_idx[tri_offsets[i] : tri_offsets[i + 1]]
        used, inv = np.unique(idx, return_inverse=True)
        local_idx = inv.reshape(idx.shape)
        st_m = atlas.st[used]
        counts = np.asarray(m.face_vertex_counts)
        fvpos = _face_vertex_positions(counts, m.face_map)
        per_fv = None
        if topology == "auto":
            per_fv = _polygon_st_indices(fvpos, local_idx, int(counts.sum()))
        if per_fv is None:
            if np.all(counts == 3) and topology == "auto":  # cannot happen: triangles always agree
                raise TextureError(f"{m.path}: atlas indices do not match the triangle corners")
            done = _triangulate_topology(geom, m.faces, m.face_map, fvpos)
            triangulated.append(m.path)
            log.info(
                "%s: authored the fan triangulation (a UV seam cuts a polygon)%s",
                m.path,
                ": " + ", ".join(done) if done else "",
            )
            per_fv = local_idx.ravel()
        author_st(geom, st_m, per_fv)
    for i, m in enumerate(tpl.meshes):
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

    _deactivate_broken_unbound_materials(stage, {str(material.GetPath())})

    backdrop_prim = None
    if backdrop:
        corners_px = np.array([[0, 0], [w, 0], [w, h], [0, h]], dtype=np.float64)
        xy = apply_transform_2d(corners_px, p2s)
        height = max(float(verts[:, 1].max() - verts[:, 1].min()), 1e-9)
        z = float(verts[:, 2].min()) - backdrop_margin * height
        corners = np.c_[xy, np.full(4, z)]
        parent = _backdrop_parent(stage, tpl.skel_root_path)
        card, _ = _author_backdrop(
            stage, parent, corners, np.linalg.inv(tpl.world_to_front), relative_asset_path(plate_path, out)
        )
        backdrop_prim = str(card.GetPath())
    lap("author")

    # ---- files: textures first, the layer last; a failure removes what this call wrote
    made = []
    try:
        write_texture(tex_path, texture)
        made.append(tex_path)
        if backdrop:
            write_texture(plate_path, plate)
            made.append(plate_path)
        lap("write_textures")
        save_layer(stage.GetRootLayer(), out)
    except BaseException:
        for p in made:
            if p.exists():
                p.unlink()
        raise
    lap("write_stage")
    timings["total"] = time.perf_counter() - t_start

    result = TextureResult(
        stage_path=out,
        texture_path=tex_path,
        backdrop_path=plate_path,
        backdrop_prim=backdrop_prim,
        material_path=str(material.GetPath()),
        resolution=resolution,
        chart_count=atlas.chart_count,
        seen_fraction=float(bake.seen.sum() / max(bake.covered.sum(), 1)),
        covered_fraction=float(bake.covered.mean()),
        front_mae=mae,
        fidelity_pixels=count,
        triangulated=triangulated,
        mesh_reports=reports,
        timings=timings,
    )
    if report is not None:
        from charanim_usd.layers.fit import write_report

        write_report(result.report(), report)
    return result
