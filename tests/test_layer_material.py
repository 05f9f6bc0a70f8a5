"""charanim texture: the re-textured stage read back with pxr and OpenImageIO, checked against the image.

The fidelity figure here is measured independently of :func:`charanim_usd.texture.pipeline.front_fidelity`:
topology and ``primvars:st`` come from the WRITTEN stage (pxr), the texture from the WRITTEN file
(OpenImageIO), the lookup is scipy's ``map_coordinates``.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest
from charanim_usd.checks.usd_plugin import pxr_validators
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, UsdSkel, UsdValidation, Vt
from scipy import ndimage

from charanim_usd.cli import main
from charanim_usd.errors import TextureError
from charanim_usd.core.geometry import transform_points, transform_points_2d, triangulate
from charanim_usd.core.raster import CENTRE, rasterize_triangles, to_centres, to_pixels
from charanim_usd.layers.material import BACKDROP_NAME, texture_character
from charanim_usd.usd.template import read_template

# ---------------------------------------------------------------------------------------- helpers

W, H = 200, 220
SCALE = 0.01
# [x, y, 1] @ M (pixel centres at +0.5): image centre (100, 110) -> front (0, 1), y up, 0.01 units/px
M = np.array([[SCALE, 0, 0], [0, -SCALE, 0], [-100 * SCALE, 110 * SCALE + 1.0, 1.0]])
RADII = np.array([0.6, 0.8, 0.35])  # ellipsoid semi-axes, centred at (0, 1, 0)


def cube_sphere(n=10):
    """All-quad closed mesh: a cube's faces split n x n, pushed onto the ellipsoid; outward CCW."""
    points, quads, index = [], [], {}
    g = np.linspace(-1, 1, n + 1)
    for axis in range(3):
        for sign in (1, -1):
            u_ax, v_ax = [a for a in range(3) if a != axis]
            if sign < 0:
                u_ax, v_ax = v_ax, u_ax
            ids = np.empty((n + 1, n + 1), int)
            for i, u in enumerate(g):
                for j, v in enumerate(g):
                    p = np.zeros(3)
                    p[axis], p[u_ax], p[v_ax] = sign, u, v
                    key = tuple(np.round(p, 9))
                    if key not in index:
                        index[key] = len(points)
                        points.append(p)
                    ids[i, j] = index[key]
            for i in range(n):
                for j in range(n):
                    quads.append([ids[i, j], ids[i + 1, j], ids[i + 1, j + 1], ids[i, j + 1]])
    p = np.array(points)
    p = p / np.linalg.norm(p, axis=1, keepdims=True) * RADII + [0, 1.0, 0]
    quads = np.array(quads)
    # orient outward (u x v follows the right-hand rule for the +axis faces; check and fix)
    a, b, c = p[quads[:, 0]], p[quads[:, 1]], p[quads[:, 2]]
    normal = np.cross(b - a, c - a)
    outward = np.einsum("ij,ij->i", normal, a - [0, 1.0, 0]) > 0
    quads[~outward] = quads[~outward][:, ::-1]
    return p, quads


def pattern_image():
    """Smooth but busy colours: stripes (period 12 px), rings, a gradient."""
    yy, xx = np.mgrid[0:H, 0:W] + 0.5
    img = np.stack(
        [
            0.5 + 0.45 * np.sin(2 * np.pi * xx / 12.0),
            0.5 + 0.45 * np.cos(2 * np.pi * np.hypot(xx - 90, yy - 100) / 16.0),
            yy / H,
        ],
        axis=-1,
    )
    return ndimage.gaussian_filter(img, (0.7, 0.7, 0)).astype(np.float32)


def ellipse_mask():
    yy, xx = np.mgrid[0:H, 0:W] + 0.5
    xy = transform_points_2d(np.c_[xx.ravel(), yy.ravel()], M).reshape(H, W, 2)
    return (xy[..., 0] / RADII[0]) ** 2 + ((xy[..., 1] - 1.0) / RADII[1]) ** 2 <= 1.0


def write_png(path, arr):
    arr = np.asarray(arr, dtype=np.float32)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    out = oiio.ImageOutput.create(str(path))
    spec = oiio.ImageSpec(arr.shape[1], arr.shape[0], arr.shape[2], oiio.UINT8)
    assert out.open(str(path), spec)
    out.write_image(np.rint(np.clip(arr, 0, 1) * 255).astype(np.uint8))
    out.close()


def read_png(path):
    inp = oiio.ImageInput.open(str(path))
    data = inp.read_image(oiio.FLOAT)
    inp.close()
    return np.asarray(data, dtype=np.float32)


def make_fitted(folder: Path, quads: bool, contour=True) -> Path:
    """A skinned one-joint template (quads or their triangles) and a 'fit' layer with a CharanimContour."""
    folder.mkdir(parents=True, exist_ok=True)
    pts, polys = cube_sphere()
    if quads:
        counts = np.full(len(polys), 4)
        indices = polys.ravel()
    else:
        counts = np.full(2 * len(polys), 3)
        indices = np.concatenate([polys[:, [0, 1, 2]], polys[:, [0, 2, 3]]], axis=1).reshape(-1)
    tpl_path = folder / "template.usda"
    stage = Usd.Stage.CreateNew(str(tpl_path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    root = UsdSkel.Root.Define(stage, "/Char")
    stage.SetDefaultPrim(root.GetPrim())
    skel = UsdSkel.Skeleton.Define(stage, "/Char/Skel")
    skel.CreateJointsAttr(["root"])
    skel.CreateBindTransformsAttr([Gf.Matrix4d(1)])
    skel.CreateRestTransformsAttr([Gf.Matrix4d(1)])
    mesh = UsdGeom.Mesh.Define(stage, "/Char/Body")
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(counts.astype(np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(indices.astype(np.int32)))
    mesh.CreateExtentAttr([tuple(pts.min(0)), tuple(pts.max(0))])
    mesh.CreateSubdivisionSchemeAttr("none")
    api = UsdGeom.PrimvarsAPI(mesh)
    # topology-bound data a triangulation must carry: face-varying and uniform primvars, a face subset
    fv = api.CreatePrimvar("fvId", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.faceVarying)
    fv.Set(Vt.FloatArray.FromNumpy(np.arange(len(indices), dtype=np.float32)))
    un = api.CreatePrimvar("faceId", Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.uniform)
    un.Set(Vt.IntArray.FromNumpy(np.arange(len(counts), dtype=np.int32)))
    st = api.CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex)
    st.Set(Vt.Vec2fArray.FromNumpy(pts[:, :2].astype(np.float32)))
    UsdGeom.Subset.CreateGeomSubset(mesh, "firstFaces", UsdGeom.Tokens.face, Vt.IntArray([0, 1, 5]))
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    binding.CreateJointIndicesPrimvar(False, 1).Set(Vt.IntArray([0] * len(pts)))
    binding.CreateJointWeightsPrimvar(False, 1).Set(Vt.FloatArray([1.0] * len(pts)))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1))
    UsdSkel.BindingAPI.Apply(root.GetPrim())
    stage.GetRootLayer().Save()

    write_png(folder / "drawing.png", pattern_image())
    write_png(folder / "mask.png", ellipse_mask().astype(np.float32))
    fit_path = folder / "fitted.usda"
    layer = Sdf.Layer.CreateNew(str(fit_path))
    layer.subLayerPaths.append("./template.usda")
    fit = Usd.Stage.Open(layer)
    if contour:
        prim = fit.DefinePrim("/Char/CharanimFit/Contour", "CharanimContour")
        prim.GetAttribute("charanim:image").Set(Sdf.AssetPath("./drawing.png"))
        prim.GetAttribute("charanim:imageResolution").Set(Gf.Vec2i(W, H))
        prim.GetAttribute("charanim:pixelToStage").Set(Gf.Matrix3d(*M.ravel()))
        prim.GetAttribute("charanim:maskSource").Set("mask")
        prim.GetAttribute("charanim:maskFile").Set(Sdf.AssetPath("./mask.png"))
        prim.GetAttribute("charanim:planeDepth").Set(float(RADII[2]))
    layer.Save()
    return fit_path


def written_front_mesh(out: Path):
    """Front-view triangles, per-corner st and texture of a written stage (one mesh), via pxr + OIIO."""
    tpl = read_template(out)
    stage = Usd.Stage.Open(str(out))
    m = tpl.meshes[0]
    geom = UsdGeom.Mesh(stage.GetPrimAtPath(m.path))
    counts = np.array(geom.GetFaceVertexCountsAttr().Get())
    fvi = np.array(geom.GetFaceVertexIndicesAttr().Get())
    pv = UsdGeom.PrimvarsAPI(geom).GetPrimvar("st")
    assert pv.GetInterpolation() == UsdGeom.Tokens.faceVarying
    st_fv = np.array(pv.ComputeFlattened(), dtype=np.float64)  # one value per authored face-vertex
    assert len(st_fv) == len(fvi)
    # the fan triangulation, in face-vertex positions
    tri_fv, _ = triangulate(counts, np.arange(len(fvi)))
    faces = fvi[tri_fv]
    corner_st = st_fv[tri_fv]
    tex_attr = UsdShade.MaterialBindingAPI(geom.GetPrim()).ComputeBoundMaterial()[0]
    shader = stage.GetPrimAtPath(tex_attr.GetPath().AppendChild("diffuseTexture"))
    tex_file = shader.GetAttribute("inputs:file").Get().resolvedPath
    return tpl.to_front(m.points_bind), faces, corner_st, read_png(tex_file)[..., :3], tex_file


def measured_fidelity(verts, faces, corner_st, texture, image, mask, p2s, inset=2):
    """MAE per channel of the texture at each pixel's front-most surface point vs the pixel."""
    pix = verts[:, :2] @ np.linalg.inv(p2s)[:2, :2] + np.linalg.inv(p2s)[2, :2]  # continuous pixels
    tri, x, y, bary = rasterize_triangles(pix[faces], mask.shape[1], mask.shape[0])
    z = np.einsum("ij,ij->i", bary, verts[faces[tri], 2])
    key = y * mask.shape[1] + x
    order = np.lexsort((-z, key))
    keep = np.r_[True, key[order][1:] != key[order][:-1]]
    sel = order[keep]
    inner = ndimage.binary_erosion(mask, iterations=inset)
    sel = sel[inner[y[sel], x[sel]]]
    st = np.einsum("ij,ijk->ik", bary[sel], corner_st[tri[sel]])
    r = texture.shape[0]
    rows, cols = (1.0 - st[:, 1]) * r - 0.5, st[:, 0] * r - 0.5
    got = np.stack(
        [ndimage.map_coordinates(texture[..., c], [rows, cols], order=1, mode="nearest") for c in range(3)],
        axis=1,
    )
    return np.abs(got - image[y[sel], x[sel], :3]).mean(axis=0), len(sel)


def validation_errors(stage):
    errs = UsdValidation.ValidationContext(pxr_validators()).Validate(stage)
    return [e.GetMessage() for e in errs if e.GetType() == UsdValidation.ValidationErrorType.Error]


def digest(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@pytest.fixture
def cli_logging():
    """main() installs a handler on the package logger writing to the (captured) stderr of the
    moment; put the logger back so later tests do not log into a closed stream."""
    import logging

    logger = logging.getLogger("charanim_usd")
    saved = (logger.handlers[:], logger.level, logger.propagate)
    yield
    logger.handlers[:], logger.level, logger.propagate = saved[0], saved[1], saved[2]


# ---------------------------------------------------------------------------------------- tests


def test_half_pixel_convention_hand_case():
    p2s = np.array([[0.02, 0, 0], [0, -0.02, 0], [-1.3, 2.1, 1]])
    assert CENTRE == 0.5
    for i, j in [(0, 0), (3, 7), (199, 219)]:
        # the stage point of the centre of pixel (i, j), the stored convention (i + 0.5, j + 0.5)
        centre = transform_points_2d([[i + 0.5, j + 0.5]], p2s)
        assert np.allclose(to_pixels(centre, p2s), [[i + 0.5, j + 0.5]])
        # and its centre coordinates (the lookups' index space) are the integer point (i, j)
        assert np.allclose(to_centres(to_pixels(centre, p2s)), [[i, j]])


@pytest.fixture(scope="module")
def tri_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tri")
    fit = make_fitted(folder, quads=False)
    before = {p: digest(p) for p in (fit, folder / "template.usda", folder / "drawing.png")}
    out = folder / "out" / "textured.usda"
    out.parent.mkdir()
    result = texture_character(fit, out, resolution=512)
    return folder, fit, out, result, before


def test_triangle_mesh_front_fidelity_from_written_stage(tri_run):
    folder, fit, out, result, before = tri_run
    verts, faces, corner_st, texture, _ = written_front_mesh(out)
    image = read_png(folder / "drawing.png")
    mae, count = measured_fidelity(verts, faces, corner_st, texture, image, ellipse_mask(), M)
    assert count > 10000
    assert mae.max() <= 2.0 / 255, mae * 255
    # the module's own figure agrees with this independent one
    assert np.allclose(result.front_mae, mae, atol=0.2 / 255)
    assert result.triangulated == []
    # the inputs are untouched
    assert {p: digest(p) for p in before} == before


def test_half_pixel_shift_would_fail_fidelity(tri_run):
    """The same bake with the stored matrix used as if centres were integers is measurably worse."""
    from charanim_usd.texture.atlas import build_atlas
    from charanim_usd.texture.bake import bake_texture

    folder, fit, out, result, _ = tri_run
    verts, faces, _, _, _ = written_front_mesh(out)
    image = read_png(folder / "drawing.png")[..., :3]
    mask = ellipse_mask()
    atlas = build_atlas(verts, faces, resolution=512)
    errs = {}
    # "shifted": the stored matrix read as if pixel centres were at integer coordinates
    shifted = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-0.5, -0.5, 1.0]]) @ M
    for name, p2s in (("right", M), ("shifted", shifted)):
        tex = bake_texture(verts, faces, atlas.st, atlas.st_indices, image, mask, p2s, resolution=512).texture
        errs[name] = measured_fidelity(verts, faces, atlas.corner_st, tex, image, mask, M)[0].max()
    assert errs["right"] <= 2.0 / 255
    assert errs["shifted"] > 3 * errs["right"]


def test_triangle_mesh_stage_structure(tri_run):
    folder, fit, out, result, _ = tri_run
    stage = Usd.Stage.Open(str(out))
    assert validation_errors(stage) == []
    layer = stage.GetRootLayer()
    assert list(layer.subLayerPaths) == ["../fitted.usda"]
    # topology not authored: the mesh keeps its triangles
    spec = layer.GetPrimAtPath("/Char/Body")
    assert "faceVertexIndices" not in spec.attributes and "points" not in spec.attributes
    # skinning unchanged
    a, b = read_template(fit), read_template(out)
    for name in ("points_bind", "joint_indices", "joint_weights", "faces"):
        assert np.array_equal(getattr(a.meshes[0], name), getattr(b.meshes[0], name)), name
    # the template's own UVs kept
    body = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/Char/Body"))
    kept = body.GetPrimvar("st_template")
    assert kept.GetInterpolation() == UsdGeom.Tokens.vertex
    assert np.allclose(np.array(kept.Get()), a.meshes[0].points[:, :2], atol=1e-6)
    # the texture's file path is relative and resolves next to the layer
    mat = UsdShade.MaterialBindingAPI(stage.GetPrimAtPath("/Char/Body")).ComputeBoundMaterial()[0]
    tex = stage.GetPrimAtPath(mat.GetPath().AppendChild("diffuseTexture")).GetAttribute("inputs:file").Get()
    assert tex.path == "./textured_texture.png"
    assert Path(tex.resolvedPath) == (out.parent / "textured_texture.png").resolve()
    spec_r = oiio.ImageInput.open(tex.resolvedPath)
    assert (spec_r.spec().width, spec_r.spec().height) == (512, 512)
    spec_r.close()


def test_backdrop_card_behind_in_image_place(tri_run):
    folder, fit, out, result, _ = tri_run
    stage = Usd.Stage.Open(str(out))
    card = UsdGeom.Mesh(stage.GetPrimAtPath(f"/Char/{BACKDROP_NAME}"))
    assert card and result.backdrop_prim == f"/Char/{BACKDROP_NAME}"
    tpl = read_template(out)
    local = np.array(card.GetPointsAttr().Get(), dtype=np.float64)
    xf = UsdGeom.XformCache()
    world = transform_points(local, np.array(xf.GetLocalToWorldTransform(card.GetPrim())))
    # world -> front view: the inverse of the front map's world part
    front = transform_points(world, np.linalg.inv(tpl.skel_to_world) @ tpl.front)
    corners = transform_points_2d([[0, 0], [W, 0], [W, H], [0, H]], M)
    fvi = np.array(card.GetFaceVertexIndicesAttr().Get())
    st = np.array(UsdGeom.PrimvarsAPI(card).GetPrimvar("st").ComputeFlattened())
    st_of_point = dict(zip(fvi.tolist(), map(tuple, st)))
    want_st = {(0.0, 1.0): corners[0], (1.0, 1.0): corners[1], (1.0, 0.0): corners[2], (0.0, 0.0): corners[3]}
    for p, s in st_of_point.items():
        assert np.allclose(front[p, :2], want_st[s], atol=1e-6)
    mesh_front = tpl.to_front(tpl.meshes[0].points_bind)
    assert np.all(front[:, 2] < mesh_front[:, 2].min())
    # facing the viewer (normal +z in front view), extent authored
    n = np.cross(front[fvi[1]] - front[fvi[0]], front[fvi[2]] - front[fvi[0]])
    assert n[2] > 0
    ext = np.array(card.GetExtentAttr().Get())
    assert np.allclose(ext, [local.min(0), local.max(0)], atol=1e-6)
    # not skinned
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetPrimAtPath("/Char"))
    cache.Populate(root, Usd.PrimDefaultPredicate)
    targets = [
        str(t.GetPrim().GetPath())
        for b in cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate)
        for t in b.GetSkinningTargets()
    ]
    assert targets == ["/Char/Body"]
    # the plate: the character removed (inside the hole it no longer shows the stripes)
    plate = read_png(result.backdrop_path)
    image = read_png(folder / "drawing.png")
    mask = ellipse_mask()
    outside = ~ndimage.binary_dilation(mask, np.ones((3, 3), bool), iterations=4)
    assert np.abs(plate - image)[outside].max() <= 1.0 / 255
    inner = ndimage.binary_erosion(mask, iterations=10)
    assert plate[inner][:, 0].std() < 0.5 * image[inner][:, 0].std()


def test_moved_folder_still_resolves(tri_run, tmp_path):
    folder, fit, out, result, _ = tri_run
    moved = tmp_path / "elsewhere" / "deep"
    shutil.copytree(folder, moved)
    stage = Usd.Stage.Open(str(moved / "out" / "textured.usda"))
    for prim in ("/Char/Body", f"/Char/{BACKDROP_NAME}"):
        mat = UsdShade.MaterialBindingAPI(stage.GetPrimAtPath(prim)).ComputeBoundMaterial()[0]
        asset = (
            stage.GetPrimAtPath(mat.GetPath().AppendChild("diffuseTexture")).GetAttribute("inputs:file").Get()
        )
        resolved = Path(asset.resolvedPath)
        assert resolved.is_file() and resolved.is_relative_to(moved.resolve())


@pytest.mark.parametrize("topology", ["triangles", "auto"])
def test_quad_mesh(tmp_path, topology):
    fit = make_fitted(tmp_path, quads=True)
    out = tmp_path / "textured.usda"
    result = texture_character(fit, out, resolution=512, backdrop=False, topology=topology)
    stage = Usd.Stage.Open(str(out))
    assert validation_errors(stage) == []
    src = Usd.Stage.Open(str(fit))
    old = UsdGeom.Mesh(src.GetPrimAtPath("/Char/Body"))
    new = UsdGeom.Mesh(stage.GetPrimAtPath("/Char/Body"))
    old_counts = np.array(old.GetFaceVertexCountsAttr().Get())
    tri_fv, face_map = triangulate(old_counts, np.arange(old_counts.sum()))
    new_counts = np.array(new.GetFaceVertexCountsAttr().Get())
    if topology == "triangles" or result.triangulated:
        assert result.triangulated == ["/Char/Body"]
        assert np.all(new_counts == 3) and len(new_counts) == len(face_map)
        old_fvi = np.array(old.GetFaceVertexIndicesAttr().Get())
        assert np.array_equal(np.array(new.GetFaceVertexIndicesAttr().Get()), old_fvi[tri_fv].ravel())
        # face-varying values follow their corners, uniform values their polygon
        fv = np.array(UsdGeom.PrimvarsAPI(new).GetPrimvar("fvId").ComputeFlattened())
        assert np.array_equal(fv, tri_fv.ravel().astype(float))
        un = np.array(UsdGeom.PrimvarsAPI(new).GetPrimvar("faceId").ComputeFlattened())
        assert np.array_equal(un, face_map)
        subset = UsdGeom.Subset.GetAllGeomSubsets(new)[0]
        assert set(face_map[np.array(subset.GetIndicesAttr().Get())]) == {0, 1, 5}
        assert len(subset.GetIndicesAttr().Get()) == 6
    else:
        assert np.array_equal(new_counts, old_counts)
    assert np.array_equal(np.array(new.GetPointsAttr().Get()), np.array(old.GetPointsAttr().Get()))
    a, b = read_template(fit), read_template(out)
    assert np.array_equal(a.meshes[0].joint_indices, b.meshes[0].joint_indices)
    verts, faces, corner_st, texture, _ = written_front_mesh(out)
    mae, _ = measured_fidelity(
        verts, faces, corner_st, texture, read_png(tmp_path / "drawing.png"), ellipse_mask(), M
    )
    assert mae.max() <= 2.0 / 255, mae * 255


def test_cli_formats_report_and_no_backdrop(tmp_path, capsys, cli_logging):
    fit = make_fitted(tmp_path / "in", quads=False)
    out = tmp_path / "cli.usda"
    report = tmp_path / "r.json"
    code = main(
        [
            "texture",
            str(fit),
            "-o",
            str(out),
            "--resolution",
            "128",
            "--format",
            "exr",
            "--no-backdrop",
            "--report",
            str(report),
        ]
    )
    assert code == 0
    assert (tmp_path / "cli_texture.exr").is_file()
    assert not (tmp_path / "cli_backdrop.exr").exists()
    stage = Usd.Stage.Open(str(out))
    assert not stage.GetPrimAtPath(f"/Char/{BACKDROP_NAME}")
    data = json.loads(report.read_text())
    assert data["textureSize"] == [128, 128] and data["atlasCharts"] >= 1
    assert 0.0 < data["seenFraction"] < 1.0 and len(data["frontFidelityMAE255"]) == 3
    assert {"atlas", "bake_raster", "total"} <= set(data["timings"])
    assert "cli.usda" in capsys.readouterr().out


def test_cli_error_no_contour(tmp_path, capsys, cli_logging):
    fit = make_fitted(tmp_path, quads=False, contour=False)
    out = tmp_path / "never.usda"
    code = main(["texture", str(fit), "-o", str(out), "--resolution", "64"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1
    assert len(err) == 1 and "CharanimContour" in err[0] and str(fit) in err[0]
    assert not out.exists() and not list(tmp_path.glob("never*"))
    with pytest.raises(TextureError, match="format"):
        texture_character(fit, out, fmt="jpg")


def _real_fidelity(fit, image, mask_path, out, resolution):
    result = texture_character(fit, out, resolution=resolution)
    verts, faces, corner_st, texture, _ = written_front_mesh(out)
    stage = Usd.Stage.Open(str(fit))
    contour = [p for p in stage.Traverse() if p.GetTypeName() == "CharanimContour"][0]
    p2s = np.array(contour.GetAttribute("charanim:pixelToStage").Get())
    from charanim_usd.layers.fit import read_contour as extract_contour

    mask = np.asarray(extract_contour(image, mask=mask_path, pixel_to_stage=p2s).mask, dtype=bool)
    if result.outline is not None and result.outline.present:
        # the outline is inpainted out of the texture (the outline shell draws it): measured away
        # from its band, twice the drawn line plus 2 pixels from the silhouette's edge,
        from scipy import ndimage

        mask &= ndimage.distance_transform_edt(mask) > 2 * result.outline.width_px + 2
        # and from the drawing's ink (the lines between parts go too: the shell draws them)
        ink = np.linalg.norm(read_png(image)[..., :3] - result.outline.colour, axis=2) < 0.25
        mask &= ndimage.distance_transform_edt(~ink) > result.outline.width_px + 1
    img = read_png(image)
    mae, count = measured_fidelity(verts, faces, corner_st, texture, img, mask, p2s)
    assert validation_errors(Usd.Stage.Open(str(out))) == []
    return result, mae, count


def test_real_cesiumman_char1(realdata, tmp_path):
    from charanim_usd.layers.fit import fit_character

    image = realdata / "images" / "char1" / "texture.png"
    mask = realdata / "images" / "char1" / "mask.png"
    fit = tmp_path / "fitted.usda"
    fit_character(realdata / "rigs" / "CesiumMan.usdz", image, fit, mask=mask)
    result, mae, count = _real_fidelity(fit, image, mask, tmp_path / "textured.usda", 1024)
    assert result.outline.present  # a marker drawing: its lines are left out of the measure
    assert count > 30000
    assert mae.max() <= 2.0 / 255, mae * 255
    # the backdrop is a sibling of the nested SkelRoot, not under it
    assert result.backdrop_prim == f"/CesiumMan/Geom/Z_UP/Armature/{BACKDROP_NAME}"


def test_sample_template_character(samples, tmp_path):
    template, image = samples / "template_humanoid.usda", samples / "character.png"
    if not (template.is_file() and image.is_file()):
        pytest.skip("sample template/character not generated yet")
    from charanim_usd.layers.fit import fit_character

    fit = tmp_path / "fitted.usda"
    fit_character(template, image, fit)
    # 1024 gives ~2.5/255 on this mesh (its front is a small part of a 16k-point atlas): use 2048
    _, mae, count = _real_fidelity(fit, image, None, tmp_path / "textured.usda", 2048)
    assert count > 10000
    assert mae.max() <= 2.0 / 255, mae * 255


def test_polygon_st_indices_hand_case():
    """A quad and a triangle: kept as polygons when the quad's two triangles agree on shared corners."""
    from charanim_usd.texture.pipeline import face_vertex_positions, polygon_st_indices

    counts = np.array([4, 3])
    fvpos = face_vertex_positions(counts)
    assert fvpos.tolist() == [[0, 1, 2], [0, 2, 3], [4, 5, 6]]
    agree = np.array([[10, 11, 12], [10, 12, 13], [20, 21, 22]])
    assert polygon_st_indices(fvpos, agree, 7).tolist() == [10, 11, 12, 13, 20, 21, 22]
    seam = agree.copy()
    seam[1, 1] = 14  # the second triangle uses another st value on the diagonal's corner 2
    assert polygon_st_indices(fvpos, seam, 7) is None
