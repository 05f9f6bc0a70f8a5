"""The outline shell on the stage: an inverted hull skinned like the character.

For every skinned mesh, a sibling Mesh ``<name>_Outline``: the mesh's points inflated by the
drawing's line width (:func:`charanim_usd.texture.shell.inflate`), its triangles with reversed
winding, ``doubleSided = false``, the same ``skel:skeleton`` binding, ``skel:joints``, joint
indices and weights and ``geomBindTransform`` (so UsdSkel poses it with the same skinning), and
an unlit dark material: a UsdPreviewSurface with a black ``diffuseColor``, no specular response
and the line's colour as ``emissiveColor`` (``primvars:displayColor`` too, for renderers without
materials). Renderers that cull back faces of single-sided gprims (Storm, the preview) draw only
its far side, around the silhouette: the drawing's outline seen from any view. The prims carry
``customData`` ``charanim:outlineShell = True``.

The shell's ``purpose`` is ``proxy``. Renderers that cull back faces show it: usdview (Storm) draws
the proxy purpose by default, and so does charanim's preview for a shell. Blender's USD importer
(4.5) sets no back-face culling on what it imports (``use_backface_culling`` stays False, and Cycles
has none), so a shell there would hide the character behind a dark hull; it leaves the proxy
purpose out by default (``import_proxy=False``), and the character imports without its line. A
renderer that draws only the ``render`` purpose leaves the line out the same way.
"""

from __future__ import annotations

import numpy as np
from pxr import Gf, Sdf, UsdGeom, UsdShade, UsdSkel, Vt

__all__ = ["SHELL_SUFFIX", "author_outline_shell", "is_outline_shell"]

#: Name suffix of a shell prim.
SHELL_SUFFIX = "_Outline"
_MARK = "charanim:outlineShell"


def is_outline_shell(prim) -> bool:
    """True for a prim :func:`author_outline_shell` wrote."""
    return bool(prim.GetCustomDataByKey(_MARK))


def _material(stage, path: Sdf.Path, colour_linear) -> UsdShade.Material:
    material = UsdShade.Material.Define(stage, path)
    surface = UsdShade.Shader.Define(stage, path.AppendChild("PreviewSurface"))
    surface.CreateIdAttr("UsdPreviewSurface")
    colour = Gf.Vec3f(*(float(c) for c in colour_linear))
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.0, 0.0, 0.0))
    surface.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(colour)
    surface.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
    surface.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    surface.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
    surface.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.0, 0.0, 0.0))
    out = surface.CreateOutput("surface", Sdf.ValueTypeNames.Token)
    material.CreateSurfaceOutput().ConnectToSource(out)
    return material


def _copy_skinning(src_prim, dst_prim) -> None:
    """The source's UsdSkel binding properties, as composed, onto the shell."""
    src = UsdSkel.BindingAPI(src_prim)
    dst = UsdSkel.BindingAPI.Apply(dst_prim)
    targets = src.GetSkeletonRel().GetTargets() if src.GetSkeletonRel() else []
    if targets:
        dst.CreateSkeletonRel().SetTargets(targets)
    joints = src.GetJointsAttr().Get() if src.GetJointsAttr() else None
    if joints:
        dst.CreateJointsAttr(joints)
    for get, create in (
        (src.GetJointIndicesPrimvar, dst.CreateJointIndicesPrimvar),
        (src.GetJointWeightsPrimvar, dst.CreateJointWeightsPrimvar),
    ):
        pv = get()
        if pv and pv.HasValue():
            made = create(pv.GetInterpolation() == UsdGeom.Tokens.constant, pv.GetElementSize())
            made.Set(pv.ComputeFlattened())
    bind = src.GetGeomBindTransformAttr()
    if bind and bind.HasValue():
        dst.CreateGeomBindTransformAttr(bind.Get())


def author_outline_shell(stage, mesh_path: str, points, triangles, colour_linear, material_path=None):
    """Author one mesh's outline shell next to it.

    Parameters
    ----------
    stage : Usd.Stage
        Authoring happens on its edit target.
    mesh_path : str
        The skinned mesh the shell follows.
    points : (n, 3) float
        The inflated points, in the mesh's own space and point order.
    triangles : (m, 3) int
        The mesh's triangles in authored winding; the shell reverses them.
    colour_linear : (3,) float
        The line's colour (linear).
    material_path : str, optional
        Reuse this shell material (else one is made under ``<root>/Looks/OutlineMaterial``).

    Returns
    -------
    (Usd.Prim, UsdShade.Material)
    """
    src = stage.GetPrimAtPath(mesh_path)
    path = src.GetPath().GetParentPath().AppendChild(src.GetName() + SHELL_SUFFIX)
    shell = UsdGeom.Mesh.Define(stage, path)
    tris = np.asarray(triangles, dtype=np.int64)[:, ::-1]
    shell.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(points, dtype=np.float32)))
    shell.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(tris), 3, dtype=np.int32)))
    shell.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(tris.ravel().astype(np.int32)))
    shell.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    shell.CreateDoubleSidedAttr(False)
    shell.CreatePurposeAttr(UsdGeom.Tokens.proxy)
    orient = UsdGeom.Mesh(src).GetOrientationAttr().Get()
    shell.CreateOrientationAttr(orient or UsdGeom.Tokens.rightHanded)
    xform = UsdGeom.Xformable(src)
    ops = xform.GetOrderedXformOps()
    if ops:
        shell.AddTransformOp().Set(xform.GetLocalTransformation())
    colour = Gf.Vec3f(*(float(c) for c in colour_linear))
    shell.CreateDisplayColorAttr(Vt.Vec3fArray([colour]))
    _copy_skinning(src, shell.GetPrim())
    shell.GetPrim().SetCustomDataByKey(_MARK, True)
    extent = UsdGeom.Boundable.ComputeExtentFromPlugins(shell, 0.0)
    if extent:
        shell.CreateExtentAttr(extent)
    if material_path is None:
        root = src.GetPath().GetPrefixes()[0]
        looks = root.AppendChild("Looks")
        if not stage.GetPrimAtPath(looks):
            UsdGeom.Scope.Define(stage, looks)
        material = _material(stage, looks.AppendChild("OutlineMaterial"), colour_linear)
    else:
        material = UsdShade.Material(stage.GetPrimAtPath(material_path))
    UsdShade.MaterialBindingAPI.Apply(shell.GetPrim()).Bind(material)
    return shell.GetPrim(), material
