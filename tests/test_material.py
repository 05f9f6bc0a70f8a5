"""Material authoring: a valid UsdPreviewSurface network, relative texture path, face-varying st."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from charanim_usd.checks.usd_plugin import pxr_validators
from pxr import Ar, Sdf, Usd, UsdGeom, UsdShade, UsdValidation

from charanim_usd.errors import TextureError
from charanim_usd.usd.material import TEMPLATE_ST_NAME, author_material, author_st

# Two triangles of a unit square.
POINTS = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)]
FACES = np.array([[0, 1, 2], [0, 2, 3]])


def make_stage(path, with_template_st=False):
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, "/Char")
    stage.SetDefaultPrim(root.GetPrim())
    mesh = UsdGeom.Mesh.Define(stage, "/Char/Body")
    mesh.CreatePointsAttr(POINTS)
    mesh.CreateFaceVertexCountsAttr([3, 3])
    mesh.CreateFaceVertexIndicesAttr(FACES.ravel().tolist())
    mesh.CreateExtentAttr([(0, 0, 0), (1, 1, 0)])
    if with_template_st:
        pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar(
            "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex
        )
        pv.Set([(0, 0), (1, 0), (1, 1), (0, 1)])
    return stage, mesh


def errors_of(stage):
    errs = UsdValidation.ValidationContext(pxr_validators()).Validate(stage)
    return [e for e in errs if e.GetType() == UsdValidation.ValidationErrorType.Error]


def test_material_passes_all_validators_and_moves(tmp_path):
    out = tmp_path / "out"
    (out / "textures").mkdir(parents=True)
    (out / "textures" / "body.png").write_bytes(b"not really a png")
    stage, mesh = make_stage(out / "char.usda")
    st = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    author_st(mesh, st, FACES.ravel())
    material = author_material(stage, "/Char/Body", "textures/body.png", has_alpha=True)
    stage.GetRootLayer().Save()
    assert errors_of(stage) == []
    assert material.GetPath() == Sdf.Path("/Char/Looks/BodyMaterial")

    # The network is wired as the UsdPreviewSurface spec says.
    surface = material.ComputeSurfaceSource()[0]
    assert surface.GetIdAttr().Get() == "UsdPreviewSurface"
    tex = UsdShade.Shader(surface.GetInput("diffuseColor").GetConnectedSources()[0][0].source.GetPrim())
    assert tex.GetIdAttr().Get() == "UsdUVTexture"
    assert tex.GetInput("sourceColorSpace").Get() == "sRGB"
    assert surface.GetInput("opacity").GetConnectedSources()[0][0].sourceName == "a"
    reader = UsdShade.Shader(tex.GetInput("st").GetConnectedSources()[0][0].source.GetPrim())
    assert reader.GetIdAttr().Get() == "UsdPrimvarReader_float2"
    varname = reader.GetInput("varname").GetValueProducingAttributes()[0].Get()
    assert varname == "st"
    bound = UsdShade.MaterialBindingAPI(mesh.GetPrim()).ComputeBoundMaterial()[0]
    assert bound.GetPath() == material.GetPath()
    assert "MaterialBindingAPI" in mesh.GetPrim().GetAppliedSchemas()

    # Move the whole folder: the texture still resolves, to the moved copy.
    moved = tmp_path / "elsewhere" / "deep"
    shutil.copytree(out, moved)
    shutil.rmtree(out)
    stage2 = Usd.Stage.Open(str(moved / "char.usda"))
    file_attr = UsdShade.Shader(stage2.GetPrimAtPath(tex.GetPath())).GetInput("file").Get()
    assert not file_attr.path.startswith("/")
    resolved = file_attr.resolvedPath
    assert resolved and resolved.startswith(str(moved))
    anchored = Sdf.ComputeAssetPathRelativeToLayer(stage2.GetRootLayer(), file_attr.path)
    assert Ar.GetResolver().Resolve(anchored) == resolved


def test_author_st_is_indexed_face_varying_and_keeps_template_uvs(tmp_path):
    stage, mesh = make_stage(tmp_path / "c.usda", with_template_st=True)
    st = np.array([[0.1, 0.2], [0.3, 0.4], [0.5, 0.6], [0.7, 0.8], [0.9, 0.1]])
    idx = np.array([0, 1, 2, 3, 4, 2])
    pv = author_st(mesh, st, idx)
    assert pv.GetInterpolation() == UsdGeom.Tokens.faceVarying
    np.testing.assert_allclose(np.array(pv.ComputeFlattened()), st[idx], atol=1e-7)
    kept = UsdGeom.PrimvarsAPI(mesh).GetPrimvar(TEMPLATE_ST_NAME)
    assert kept.GetInterpolation() == UsdGeom.Tokens.vertex
    np.testing.assert_allclose(np.array(kept.Get()), [(0, 0), (1, 0), (1, 1), (0, 1)])
    # Authoring again does not overwrite the kept template UVs with the new ones.
    author_st(mesh, st * 0.5, idx)
    np.testing.assert_allclose(np.array(kept.Get()), [(0, 0), (1, 0), (1, 1), (0, 1)])


def test_template_st_in_a_referenced_layer(tmp_path):
    base, _ = make_stage(tmp_path / "template.usda", with_template_st=True)
    base.GetRootLayer().Save()
    stage = Usd.Stage.CreateNew(str(tmp_path / "fit.usda"))
    prim = stage.DefinePrim("/Char")
    prim.GetReferences().AddReference("./template.usda")
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/Char/Body"))
    author_st(mesh, np.array([[0.5, 0.5]]), np.zeros(6, int))
    stage.GetRootLayer().Save()
    # The template layer is untouched; the composed stage has both UV sets.
    assert "st_template" not in (tmp_path / "template.usda").read_text()
    api = UsdGeom.PrimvarsAPI(mesh)
    assert np.array(api.GetPrimvar("st_template").Get()).shape == (4, 2)
    np.testing.assert_allclose(np.array(api.GetPrimvar("st").ComputeFlattened()), np.full((6, 2), 0.5))


def test_bad_input(tmp_path):
    stage, mesh = make_stage(tmp_path / "c.usda")
    with pytest.raises(TextureError, match="face-vertices"):
        author_st(mesh, np.zeros((2, 2)), np.zeros(5, int))
    with pytest.raises(TextureError, match="out of range"):
        author_st(mesh, np.zeros((2, 2)), np.full(6, 2))
    with pytest.raises(TextureError, match="relative"):
        author_material(stage, "/Char/Body", "/abs/tex.png")
    with pytest.raises(TextureError, match="/Char/Nope"):
        author_material(stage, "/Char/Nope", "tex.png")
    with pytest.raises(TextureError, match="not a Mesh"):
        author_material(stage, "/Char", "tex.png")
