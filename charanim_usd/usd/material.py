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
"""

from __future__ import annotations

from pathlib import PurePosixPath

import numpy as np
from pxr import Sdf, UsdGeom, UsdShade, Vt

from charanim_usd.errors import TextureError

__all__ = ["author_material", "author_st", "TEMPLATE_ST_NAME"]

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
