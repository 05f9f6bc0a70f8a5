"""The preview's looks follow UsdPreviewSurface: emissive colour (texture or constant) drawn unlit,
``displayColor`` on a mesh with no material; and the ``--turntable`` row of views around the character.

Stages are built here with pxr (a textured card, a box), rendered headless, and read back as pixels.
"""

from __future__ import annotations

import numpy as np
import pytest

from charanim_usd.io.image import read_image, write_image
from charanim_usd.preview.camera import Camera, view_matrix
from charanim_usd.preview.gl import BACKGROUND, Renderer, renderer_status
from charanim_usd.preview.scene import open_scene
from charanim_usd.preview.sheet import render_preview, turntable_yaws

SIZE = (96, 96)
#: The card's texture: 2x2 blocks of these colours (row 0 at the top of the image).
QUADRANTS = np.float32([[[0.9, 0.2, 0.1], [0.1, 0.7, 0.3]], [[0.2, 0.3, 0.9], [0.95, 0.85, 0.2]]])


@pytest.fixture(scope="module")
def gl():
    # test_preview.py fails when the system libraries are there and the renderer does not work
    status = renderer_status()
    if status is not None:
        pytest.skip(status)
    return True


def _card_stage(path, emissive="texture", diffuse=(0.0, 0.0, 0.0)):
    """A unit card in the z = 0 plane facing +z, st (0,0) bottom-left, whose UsdPreviewSurface has
    ``emissiveColor`` from a texture of :data:`QUADRANTS` (or a constant) and a constant diffuse."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, Vt

    tex_path = path.parent / "plate.png"
    write_image(tex_path, np.repeat(np.repeat(QUADRANTS, 32, axis=0), 32, axis=1))
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    card = UsdGeom.Mesh.Define(stage, "/Card")
    card.CreatePointsAttr([(-1, -1, 0), (1, -1, 0), (1, 1, 0), (-1, 1, 0)])
    card.CreateFaceVertexCountsAttr([4])
    card.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    st = UsdGeom.PrimvarsAPI(card).CreatePrimvar(
        "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.vertex
    )
    st.Set(Vt.Vec2fArray([(0, 0), (1, 0), (1, 1), (0, 1)]))
    material = UsdShade.Material.Define(stage, "/Looks/Plate")
    surface = UsdShade.Shader.Define(stage, "/Looks/Plate/Surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*diffuse))
    if emissive == "texture":
        reader = UsdShade.Shader.Define(stage, "/Looks/Plate/Reader")
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
        tex = UsdShade.Shader.Define(stage, "/Looks/Plate/Texture")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set("plate.png")
        tex.CreateInput("wrapS", Sdf.ValueTypeNames.Token).Set("clamp")
        tex.CreateInput("wrapT", Sdf.ValueTypeNames.Token).Set("clamp")
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
        tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
        surface.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(
            tex.ConnectableAPI(), "rgb"
        )
    else:
        surface.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*emissive))
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(card.GetPrim()).Bind(material)
    stage.GetRootLayer().Save()
    return path


def _render_front(path, ambient=0.35):
    scene = open_scene(path)
    rest = scene.rest_points()
    cam = Camera.fit(rest, view_matrix(scene.world_to_front, 0.0), SIZE, margin=0.0)
    return scene, Renderer(SIZE, ambient=ambient, samples=0).render(scene, rest, cam)


def test_emissive_texture_shows_its_colours_unlit(gl, tmp_path):
    scene, img = _render_front(_card_stage(tmp_path / "card.usda"))
    (part,) = scene.meshes[0].parts
    assert part.look.emissive is not None and part.look.emissive.texture is not None
    assert np.allclose(part.colour, 0.0)  # the diffuse is black: all the colour is emission
    h, w = img.shape[:2]
    for r in range(2):
        for c in range(2):
            block = img[r * h // 2 + 8 : (r + 1) * h // 2 - 8, c * w // 2 + 8 : (c + 1) * w // 2 - 8]
            assert np.abs(block - QUADRANTS[r, c]).max() <= 2 / 255, (r, c)
    # seen at a slant the emission is unchanged (unlit): the headlight would darken a diffuse
    view = view_matrix(scene.world_to_front, 60.0)
    cam = Camera.fit(scene.rest_points(), view, SIZE, margin=0.0)
    slant = Renderer(SIZE, ambient=0.35, samples=0).render(scene, scene.rest_points(), cam)
    covered = np.abs(slant - np.float32(BACKGROUND)).max(axis=-1) > 3 / 255
    near = [np.abs(slant[covered] - q).max(axis=-1) <= 2 / 255 for q in QUADRANTS.reshape(4, 3)]
    assert np.mean(np.any(near, axis=0)) > 0.9


def test_emissive_constant_adds_to_lit_diffuse(gl, tmp_path):
    path = _card_stage(tmp_path / "card.usda", emissive=(0.1, 0.2, 0.3), diffuse=(0.4, 0.4, 0.4))
    _, img = _render_front(path)
    # facing the headlight: lambert 1, so lit diffuse = 0.4, plus emission
    assert np.abs(img[20:-20, 20:-20] - np.float32([0.5, 0.6, 0.7])).max() <= 2 / 255


def _box_stage(path, colour=(0.2, 0.55, 0.8)):
    """A 2 x 1 x 0.5 box (wider than deep) with only ``primvars:displayColor``, no material."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    box = UsdGeom.Mesh.Define(stage, "/Box")
    x, y, z = 1.0, 0.5, 0.25
    pts = [(sx * x, sy * y, sz * z) for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
    quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    box.CreatePointsAttr(pts)
    box.CreateFaceVertexCountsAttr([4] * 6)
    box.CreateFaceVertexIndicesAttr([i for q in quads for i in q])
    box.CreateDisplayColorAttr([colour])
    stage.GetRootLayer().Save()
    return path


def test_display_colour_without_material(gl, tmp_path):
    _, img = _render_front(_box_stage(tmp_path / "box.usda"), ambient=1.0)
    # a 2 x 1 front face framed edge to edge across the 96 px square: rows 24..72
    assert np.abs(img[30:66, 6:-6] - np.float32([0.2, 0.55, 0.8])).max() <= 2 / 255
    assert np.abs(img[:18] - np.float32(BACKGROUND)).max() <= 2 / 255


def test_turntable_row_of_views(gl, tmp_path):
    path = _box_stage(tmp_path / "box.usda")
    res = render_preview(path, tmp_path / "t.png", frames=1, size=SIZE, turntable=4, gap=4)
    assert [r[0] for r in res.rows] == ["rest", "turntable"]
    assert res.rows[1][1] == ["0 deg", "90 deg", "180 deg", "270 deg"] and turntable_yaws(4)[1] == 90.0
    assert res.tiles_rendered == 3 + 4
    sheet, _ = read_image(tmp_path / "t.png")
    w, h = SIZE
    assert sheet.shape[:2] == (2 * h + 3 * 4, 4 * w + 5 * 4)
    y = 4 + h + 4
    tiles = [sheet[y : y + h, 4 + c * (w + 4) : 4 + c * (w + 4) + w, :3] for c in range(4)]
    widths = []
    for tile in tiles:
        cols = np.flatnonzero((np.abs(tile - np.float32(BACKGROUND)).max(axis=-1) > 3 / 255).any(axis=0))
        widths.append(cols[-1] - cols[0] + 1)
    # one scale for all views: the box is 2 wide from the front and back, 0.5 from the sides
    assert abs(widths[0] - widths[2]) <= 2 and abs(widths[1] - widths[3]) <= 2
    assert widths[0] / widths[1] == pytest.approx(4.0, rel=0.15)
    assert np.abs(tiles[0] - tiles[1]).max() > 0.2  # the views differ
