"""UsdPreviewSurface material for the re-textured character, and its ``st`` primvar.

The network follows the UsdPreviewSurface specification (Pixar, "UsdPreviewSurface Specification"):
``UsdPrimvarReader_float2`` reads the mesh's ``st`` and feeds ``UsdUVTexture.inputs:st``; the texture's
``outputs:rgb`` drives ``UsdPreviewSurface.inputs:diffuseColor`` (and ``outputs:a`` its ``opacity`` when
the texture has alpha); the surface shader's ``outputs:surface`` is the Material's. The primvar name
is a Material interface input (``inputs:frame:stPrimvarName``) connected to the reader's ``varname``,
the idiom the specification recommends. The material is bound with ``UsdShade.MaterialBindingAPI``,
applied to the mesh.

The texture file is authored as an asset path RELATIVE to the layer being written (the stage's edit
target), so the output folder can be moved as a whole.

The re-textured character's other opinions are authored here too: a mesh's fan triangulation with
its topology-bound data remapped (:func:`author_fan_triangulation`), the backdrop card showing the
background plate (:func:`author_backdrop_card`), and the deactivation of the template's materials
that nothing binds any more and that fail USD validation (:func:`deactivate_broken_unbound_materials`).
"""

from __future__ import annotations

import logging
from pathlib import PurePosixPath

import numpy as np
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

from charanim_usd.core.geometry import transform_points, vertex_normals
from charanim_usd.errors import TextureError

__all__ = [
    "author_material",
    "author_st",
    "author_fan_triangulation",
    "backdrop_parent",
    "author_backdrop_card",
    "deactivate_broken_unbound_materials",
    "TEMPLATE_ST_NAME",
]

log = logging.getLogger(__name__)

#: Name under which a mesh's pre-existing ``st`` values are kept when new UVs are authored.
TEMPLATE_ST_NAME = "st_template"


def _mesh(stage_or_mesh, path=None) -> UsdGeom.Mesh:
    prim = stage_or_mesh.GetPrimAtPath(path) if path is not None else stage_or_mesh.GetPrim()
    if not prim or not prim.IsValid():
        raise TextureError(f"{path}: no such prim")
    if not prim.IsA(UsdGeom.Mesh):
        raise TextureError(f"{prim.GetPath()}: not a Mesh (type {prim.GetTypeName() or 'none'})")
    return UsdGeom.Mesh(prim)


def author_st(
    mesh: UsdGeom.Mesh,
    st: np.ndarray,
    st_indices: np.ndarray,
    name: str = "st",
    keep_as: str = TEMPLATE_ST_NAME,
) -> UsdGeom.Primvar:
    """Author an indexed face-varying texture-coordinate primvar on a triangle mesh.

    Parameters
    ----------
    mesh : UsdGeom.Mesh
        The mesh; its ``faceVertexIndices`` must have one entry per ``st_indices`` entry, in the same
        order (a triangulated mesh authored as triangles, as the fitted mesh is).
    st : (k, 2) float
        UV values.
    st_indices : (F,) int
        Index into ``st`` of each face-vertex (corner c of face f at ``3 f + c`` for triangles).
    name : str
        Primvar name (``primvars:<name>``).
    keep_as : str
        If the mesh already has a primvar ``name`` with a value (for instance the template's own UVs,
        possibly authored in a referenced layer that cannot be edited or renamed), its values,
        indices and interpolation are first authored, on the edit target, as ``primvars:<keep_as>``,
        unless that primvar exists already. The template's UVs thus stay available under that name.

    Returns
    -------
    UsdGeom.Primvar
        The new primvar.

    Raises
    ------
    TextureError
        Shapes that do not match the mesh's face-vertex count, or indices out of range.
    """
    prim_path = mesh.GetPath()
    st = np.asarray(st, dtype=np.float32)
    idx = np.asarray(st_indices, dtype=np.int64)
    fvi = mesh.GetFaceVertexIndicesAttr().Get()
    n_fv = 0 if fvi is None else len(fvi)
    if st.ndim != 2 or st.shape[1] != 2:
        raise TextureError(f"{prim_path}: st must be (k, 2), got {st.shape}")
    if idx.shape != (n_fv,):
        raise TextureError(
            f"{prim_path}: st_indices has {idx.size} entries but the mesh has {n_fv} "
            "face-vertices (author on the triangulated mesh)"
        )
    if n_fv and (idx.min() < 0 or idx.max() >= len(st)):
        raise TextureError(f"{prim_path}: st_indices out of range [0, {len(st)})")

    api = UsdGeom.PrimvarsAPI(mesh.GetPrim())
    old = api.GetPrimvar(name)
    if old and old.HasValue() and not api.GetPrimvar(keep_as):
        kept = api.CreatePrimvar(keep_as, old.GetTypeName(), old.GetInterpolation(), old.GetElementSize())
        kept.Set(old.Get())
        if old.IsIndexed():
            kept.SetIndices(old.GetIndices())
    pv = api.CreatePrimvar(name, Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
    pv.SetInterpolation(UsdGeom.Tokens.faceVarying)
    pv.Set(Vt.Vec2fArray.FromNumpy(np.ascontiguousarray(st)))
    pv.SetIndices(Vt.IntArray.FromNumpy(np.ascontiguousarray(idx.astype(np.int32))))
    return pv


def author_material(
    stage,
    mesh_prim_path,
    texture_path_relative: str,
    material_path=None,
    wrap: str = "clamp",
    source_color_space: str = "sRGB",
    has_alpha: bool = False,
    st_name: str = "st",
    roughness: float = 0.8,
) -> UsdShade.Material:
    """Author a UsdPreviewSurface material reading a texture through ``st`` and bind it to a mesh.

    Parameters
    ----------
    stage : Usd.Stage
        Authoring happens on its edit target layer.
    mesh_prim_path : str or Sdf.Path
        The mesh to bind.
    texture_path_relative : str
        The texture's path relative to the edit target layer's folder, e.g. ``"textures/body.png"``
        (written with forward slashes; ``./`` is prefixed so USD anchors it to the layer).
    material_path : str or Sdf.Path, optional
        Where the Material goes; default ``<root>/Looks/<mesh name>Material`` where ``<root>`` is the
        mesh's top-level ancestor.
    wrap : {"clamp", "repeat", "mirror", "black"}
        ``wrapS`` and ``wrapT`` of the UsdUVTexture.
    source_color_space : {"sRGB", "raw", "auto"}
        The texture's encoding (an 8-bit PNG of a drawing is sRGB).
    has_alpha : bool
        Connect the texture's alpha to ``opacity``.
    st_name : str
        The primvar the reader reads.
    roughness : float
        ``inputs:roughness`` of the surface.

    Returns
    -------
    UsdShade.Material

    Raises
    ------
    TextureError
        No mesh at the path, an absolute texture path, or an unknown ``wrap``/colour space.
    """
    mesh = _mesh(stage, Sdf.Path(str(mesh_prim_path)))
    rel = str(texture_path_relative).replace("\\", "/")
    if PurePosixPath(rel).is_absolute() or (len(rel) > 1 and rel[1] == ":"):
        raise TextureError(f"{mesh.GetPath()}: texture path must be relative to the layer, got {rel!r}")
    if not rel.startswith(("./", "../")):
        rel = "./" + rel
    if wrap not in ("clamp", "repeat", "mirror", "black"):
        raise TextureError(f"{mesh.GetPath()}: unknown wrap mode {wrap!r}")
    if source_color_space not in ("sRGB", "raw", "auto"):
        raise TextureError(f"{mesh.GetPath()}: unknown sourceColorSpace {source_color_space!r}")

    mesh_path = mesh.GetPath()
    if material_path is None:
        root = mesh_path.GetPrefixes()[0]
        material_path = root.AppendChild("Looks").AppendChild(f"{mesh_path.name}Material")
    material_path = Sdf.Path(str(material_path))
    looks = material_path.GetParentPath()
    if looks != Sdf.Path.absoluteRootPath and not stage.GetPrimAtPath(looks):
        UsdGeom.Scope.Define(stage, looks)

    material = UsdShade.Material.Define(stage, material_path)
    st_input = material.CreateInput("frame:stPrimvarName", Sdf.ValueTypeNames.String)
    st_input.Set(st_name)

    reader = UsdShade.Shader.Define(stage, material_path.AppendChild("stReader"))
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.String).ConnectToSource(st_input)
    reader_out = reader.CreateOutput("result", Sdf.ValueTypeNames.Float2)

    tex = UsdShade.Shader.Define(stage, material_path.AppendChild("diffuseTexture"))
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(Sdf.AssetPath(rel))
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader_out)
    tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(source_color_space)
    tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set(wrap)
    tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set(wrap)
    rgb = tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)

    surface = UsdShade.Shader.Define(stage, material_path.AppendChild("PreviewSurface"))
    surface.CreateIdAttr("UsdPreviewSurface")
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(rgb)
    surface.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(float(roughness))
    surface.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    if has_alpha:
        alpha = tex.CreateOutput("a", Sdf.ValueTypeNames.Float)
        surface.CreateInput("opacity", Sdf.ValueTypeNames.Float).ConnectToSource(alpha)
    surf_out = surface.CreateOutput("surface", Sdf.ValueTypeNames.Token)
    material.CreateSurfaceOutput().ConnectToSource(surf_out)

    binding = UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim())
    binding.Bind(material)
    return material


def author_fan_triangulation(
    mesh: UsdGeom.Mesh, faces: np.ndarray, face_map: np.ndarray, fvpos: np.ndarray
) -> list:
    """Author a mesh's fan triangulation on the edit target and remap its topology-bound data.

    Parameters
    ----------
    mesh : UsdGeom.Mesh
    faces : (m, 3) int
        The fan triangles (point indices).
    face_map : (m,) int
        The polygon each triangle comes from.
    fvpos : (m, 3) int
        The authored face-vertex position of every triangle corner.

    Returns
    -------
    list of str
        What was remapped, expanded or blocked, for the log. Face-varying and uniform primvars
        become indexed primvars picking, per triangle corner (per triangle), the authored value;
        those with ``elementSize`` > 1 are blocked. A face-varying or uniform ``normals`` is
        expanded; ``holeIndices`` and face ``GeomSubset`` indices are remapped to the triangles.
    """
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


def backdrop_parent(stage, skel_root_path: str):
    """Where the card goes: the SkelRoot's parent, or the SkelRoot itself when it is a root prim."""
    root = stage.GetPrimAtPath(skel_root_path)
    parent = root.GetParent()
    if parent.IsPseudoRoot():
        return root
    return parent


def author_backdrop_card(
    stage, path, corners_front: np.ndarray, front_to_world: np.ndarray, plate_rel: str
) -> tuple[UsdGeom.Mesh, UsdShade.Material]:
    """A one-quad Mesh at ``path`` showing the plate, unlit, its corners at ``corners_front``.

    Parameters
    ----------
    stage : Usd.Stage
        Authoring happens on its edit target.
    path : Sdf.Path
        The card; its parent prim must exist.
    corners_front : (4, 3) float
        The image's corners (top-left, top-right, bottom-right, bottom-left) in front view space.
    front_to_world : (4, 4) float
        Row-vector map of front view space to world space.
    plate_rel : str
        The plate image, relative to the edit target layer.

    Returns
    -------
    card : UsdGeom.Mesh
    material : UsdShade.Material
        Its material: the plate drives ``emissiveColor``, ``diffuseColor`` is black.
    """
    parent = stage.GetPrimAtPath(Sdf.Path(path).GetParentPath())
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
    card = UsdGeom.Mesh.Define(stage, path)
    card.CreatePointsAttr().Set(Vt.Vec3fArray.FromNumpy(local.astype(np.float32)))
    card.CreateFaceVertexCountsAttr().Set(Vt.IntArray([4]))
    card.CreateFaceVertexIndicesAttr().Set(Vt.IntArray(order))
    card.CreateSubdivisionSchemeAttr().Set(UsdGeom.Tokens.none)
    # one-sided: seen from behind the character (a back view, a turntable) the card is culled
    # instead of hiding the character from the camera
    card.CreateDoubleSidedAttr().Set(False)
    # a polygonal mesh (no subdivision) needs authored normals (NVIDIA's NormalsExistChecker)
    quad = np.array([[order[0], order[1], order[2]], [order[0], order[2], order[3]]])
    normals = vertex_normals(local, quad).astype(np.float32)
    card.CreateNormalsAttr().Set(Vt.Vec3fArray.FromNumpy(normals))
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


def deactivate_broken_unbound_materials(stage, keep, validators) -> list:
    """Deactivate (in the edit target) Materials nothing binds any more that fail USD validation.

    The template's own material is replaced by the new binding; when it is also invalid (e.g.
    CesiumMan's ``token`` ``inputs:varname`` where UsdPrimvarReader wants a ``string``), it would make
    the output fail ``pxr.UsdValidation`` although no prim uses it. Materials still bound by a prim,
    and valid ones, are left alone.

    Parameters
    ----------
    stage : pxr.Usd.Stage
    keep : set of str
        Material paths to leave alone (the new one).
    validators : sequence of pxr.UsdValidation.Validator
        What "valid" means (the material layer passes pxr's own,
        :func:`charanim_usd.checks.usd_plugin.pxr_validators`).

    Returns
    -------
    list of str
        The deactivated materials' paths.
    """
    from pxr import UsdValidation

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
    # only the unbound materials' prims: the stage as a whole is not finished yet (its texture is
    # written after this), and stage-level validators would report the missing file
    prims = [p for m in unbound for p in Usd.PrimRange(stage.GetPrimAtPath(m))]
    errors = UsdValidation.ValidationContext(list(validators)).Validate(prims)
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
