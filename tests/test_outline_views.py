"""Outline strokes removed and restored as an outline shell; a back of its own; sides without the
outline's colour: on a drawn ellipsoid (dark outline ring, two eyes, one stripe) fitted as a
one-joint skinned template, measured from the written stage (UsdSkel points, bound texture), and
the preview drawing the shell with back-face culling.
"""

from __future__ import annotations

import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdShade, UsdSkel
from scipy import ndimage

from charanim_usd.checks.views import _front_and_back, fine_detail_map, view_quality
from charanim_usd.layers.material import texture_character
from charanim_usd.texture.shell import inflate
from charanim_usd.texture.strokes import find_outline, find_strokes, linear_to_srgb, srgb_to_linear
from charanim_usd.layers.view_stage import read_view_stage
from test_layer_material import H, W, ellipse_mask, make_fitted, write_png

SKIN = np.float32([0.92, 0.72, 0.55])
INK = np.float32([0.12, 0.06, 0.32])
STRIPE = np.float32([0.15, 0.55, 0.25])
RING_PX = 4  # the outline's width in the drawing
EYES = [(80, 60), (120, 60)]  # (x, y) centres, radius 5


def drawing():
    """The ellipse mask's drawing: skin, a 4 px ink ring along the silhouette, two ink eyes and a
    16 px stripe across the body (touching the silhouette at both ends)."""
    mask = ellipse_mask()
    yy, xx = np.mgrid[0:H, 0:W]
    img = np.ones((H, W, 3), np.float32)
    img[mask] = SKIN
    img[mask & (yy >= 130) & (yy < 146)] = STRIPE
    for x, y in EYES:
        img[(xx - x) ** 2 + (yy - y) ** 2 <= 25] = INK
    depth = ndimage.distance_transform_edt(mask)
    img[mask & (depth <= RING_PX)] = INK
    return img, mask


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("outline")
    fit = make_fitted(folder, quads=False)
    img, mask = drawing()
    write_png(folder / "drawing.png", img)
    (folder / "out").mkdir()
    default = folder / "out" / "default.usda"
    result = texture_character(fit, default, resolution=512, backdrop=False)
    mirror = folder / "out" / "mirror.usda"
    texture_character(fit, mirror, resolution=512, back="mirror", outline=False, backdrop=False)
    return fit, default, mirror, result, img, mask


def test_outline_found_with_its_colour_and_width():
    img, mask = drawing()
    found = find_outline(img, mask)
    assert found.present
    assert np.abs(found.colour - INK).max() < 0.02
    assert abs(found.width_px - RING_PX) <= 1.5, found.width_px
    depth = ndimage.distance_transform_edt(mask)
    assert found.band[mask & (depth <= RING_PX)].mean() > 0.99
    assert not found.band[mask & (depth > RING_PX + 3)].any()  # the eyes are not the outline


def test_no_outline_on_flat_parts_running_to_the_silhouette():
    mask = ellipse_mask()
    xx = np.mgrid[0:H, 0:W][1]
    img = np.ones((H, W, 3), np.float32)
    for k, colour in enumerate([SKIN, STRIPE, INK, [0.9, 0.2, 0.2]]):
        img[mask & (xx // 25 % 4 == k)] = colour
    assert not find_outline(img, mask).present


def test_strokes_and_detail_inpainted_stripe_kept():
    img, mask = drawing()
    s = find_strokes(img, mask)
    for x, y in EYES:  # the front keeps the eyes, the clean colours lose them
        assert np.abs(s.front[y, x] - INK).max() < 1e-6
        assert np.abs(s.clean[y, x] - SKIN).max() < 0.06, s.clean[y, x]
    assert np.abs(s.clean[138, 100] - STRIPE).max() < 0.03  # a large pattern stays
    ring = mask & (ndimage.distance_transform_edt(mask) <= 2)
    far = np.linalg.norm(s.front[ring] - INK, axis=1)
    assert (far > 0.3).mean() > 0.95  # the outline band is inpainted from inside colours
    kept = mask & ~s.outline.strokes  # inside the silhouette and off the strokes: the drawing itself
    assert np.array_equal(s.front[kept], img[kept])


def test_srgb_round_trip():
    c = np.linspace(0, 1, 11)
    assert np.allclose(linear_to_srgb(srgb_to_linear(c)), c, atol=1e-9)
    assert abs(srgb_to_linear(0.5) - 0.21404) < 1e-4


def test_inflate_sphere_with_seam_and_fold():
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.create_sphere(subdiv=3)
    v = ms.current_mesh().vertex_matrix()
    f = ms.current_mesh().face_matrix().astype(np.int64)
    # split vertex 0 into a duplicate used by one of its faces (a seam)
    dup = np.flatnonzero((f == 0).any(axis=1))[0]
    v2 = np.vstack([v, v[:1]])
    f2 = f.copy()
    f2[dup] = np.where(f[dup] == 0, len(v), f[dup])
    out, keep = inflate(v2, f2, 0.05, smooth=0, fair=0)
    assert np.allclose(np.linalg.norm(out, axis=1), 1.05, atol=2e-3)
    faired, _ = inflate(v2, f2, 0.05)  # Taubin smoothing keeps the size
    assert np.allclose(np.linalg.norm(faired, axis=1), 1.05, atol=0.01)
    assert np.allclose(out[0], out[-1])  # the seam's copies move together
    assert keep.all()
    f3 = f.copy()
    f3[7] = f3[7, ::-1]  # a turned-over face
    _, keep3 = inflate(v, f3, 0.05)
    assert not keep3[7] and keep3.sum() == len(f) - 1


def test_shell_prim_skinned_like_the_mesh(runs):
    fit, default, mirror, result, img, mask = runs
    stage = Usd.Stage.Open(str(default))
    body, shell = stage.GetPrimAtPath("/Char/Body"), stage.GetPrimAtPath("/Char/Body_Outline")
    assert result.outline_shells == ["/Char/Body_Outline"] and shell.IsValid()
    assert shell.GetCustomDataByKey("charanim:outlineShell") is True
    mesh = UsdGeom.Mesh(shell)
    assert mesh.GetDoubleSidedAttr().Get() is False
    assert mesh.GetPurposeAttr().Get() == UsdGeom.Tokens.proxy  # shown by usdview, left out by Blender
    a, b = UsdSkel.BindingAPI(body), UsdSkel.BindingAPI(shell)
    assert b.GetSkeletonRel().GetTargets() == a.GetSkeletonRel().GetTargets()
    assert list(b.GetJointIndicesPrimvar().Get()) == list(a.GetJointIndicesPrimvar().Get())
    assert list(b.GetJointWeightsPrimvar().Get()) == list(a.GetJointWeightsPrimvar().Get())
    # reversed winding: the shell encloses negative volume where the mesh encloses positive
    pts = np.asarray(mesh.GetPointsAttr().Get(), float)
    tri = np.asarray(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3)
    vol = np.einsum("ij,ij->i", pts[tri[:, 0]], np.cross(pts[tri[:, 1]], pts[tri[:, 2]])).sum()
    assert vol < 0
    # offset: half the drawn line (0.5 * 4 px * 0.01 stage units per pixel) outward
    src = np.asarray(UsdGeom.Mesh(body).GetPointsAttr().Get(), float)
    offset = np.linalg.norm(pts - src, axis=1)
    assert abs(np.median(offset) - 0.5 * RING_PX * 0.01) < 0.006, np.median(offset)
    centre = src.mean(axis=0)
    assert (np.linalg.norm(pts - centre, axis=1) > np.linalg.norm(src - centre, axis=1)).mean() > 0.99
    material = UsdShade.MaterialBindingAPI(shell).ComputeBoundMaterial()[0]
    surface = material.ComputeSurfaceSource()[0]
    emit = np.asarray(surface.GetInput("emissiveColor").Get())
    assert np.abs(linear_to_srgb(emit) - INK).max() < 0.03
    assert np.allclose(surface.GetInput("diffuseColor").Get(), 0.0)


def test_no_outline_option_writes_no_shell(runs):
    fit, default, mirror, result, img, mask = runs
    stage = Usd.Stage.Open(str(mirror))
    assert not stage.GetPrimAtPath("/Char/Body_Outline")


def test_view_quality_from_the_written_stage(runs):
    fit, default, mirror, result, img, mask = runs
    vs = read_view_stage(default)
    assert abs(vs.outline_px - 0.5 * RING_PX) < 0.6
    band = 4 * vs.outline_px + 2  # as bench/bench_views.py: twice the drawn line plus 2 pixels
    q = view_quality(
        vs.corners, vs.corner_st, vs.texture, vs.drawing, vs.mask, vs.pixel_to_stage, INK, band_px=band
    )
    vm = read_view_stage(mirror)
    qm = view_quality(
        vm.corners, vm.corner_st, vm.texture, vm.drawing, vm.mask, vm.pixel_to_stage, INK, band_px=band
    )
    assert qm.back_detail_correlation > 0.8  # the mirror puts the eyes on the back
    assert q.back_detail_correlation <= 0.2, q.back_detail_correlation
    assert q.front_pixels > 5000 and max(q.front_mae) <= 2 / 255, q.front_mae * 255
    # side-facing area seen from the front (and the back): none in ink; the mirror smears the ring there
    assert q.side_outline_share[0] <= 0.01 and q.side_outline_share[180] <= 0.01, q.side_outline_share
    # the back: skin where the eyes are, the stripe continues
    (_, _), (back, facing) = _front_and_back(
        vs.corners, vs.corner_st, vs.texture, vs.pixel_to_stage, vs.mask.shape
    )
    for x, y in EYES:
        assert facing[y, x] and np.abs(back[y, x] - SKIN).max() < 0.08, back[y, x]
    assert np.abs(back[138, 100] - STRIPE).max() < 0.1, back[138, 100]


def test_side_texels_from_inside_not_the_silhouette_pixel():
    from charanim_usd.checks.views import side_outline_share
    from charanim_usd.texture.atlas import build_atlas
    from charanim_usd.texture.bake import bake_texture
    from test_layer_material import M, cube_sphere

    pts, polys = cube_sphere()
    faces = np.concatenate([polys[:, [0, 1, 2]], polys[:, [0, 2, 3]]])
    img, mask = drawing()
    atlas = build_atlas(pts, faces, resolution=256, padding=4)
    corners = pts[faces]
    corner_st = atlas.st[atlas.st_indices].reshape(-1, 3, 2)
    plain = bake_texture(pts, faces, atlas.st, atlas.st_indices, img, mask, M, resolution=256)
    clean = find_strokes(img, mask).clean
    pulled = bake_texture(pts, faces, atlas.st, atlas.st_indices, img, mask, M, resolution=256, unseen=clean)
    smeared = side_outline_share(corners, corner_st, plain.texture, INK, azimuths=(0,))[0]
    inside = side_outline_share(corners, corner_st, pulled.texture, INK, azimuths=(0,))[0]
    assert smeared > 0.5, smeared  # one silhouette pixel (ink) stretched over every side triangle
    assert inside <= 0.01, inside


def test_fine_detail_map_hand_case():
    lum = np.zeros((21, 21))
    lum[10, 10] = 1.0
    valid = np.ones_like(lum, bool)
    d = fine_detail_map(lum, valid, 1.0)
    assert d[10, 10] > 0.8 and d[0, 0] == pytest.approx(0.0, abs=1e-9)
    assert abs(d.sum()) < 1e-6  # a mean-removing filter


def test_preview_draws_the_shell_as_a_silhouette_line(runs):
    from charanim_usd.preview.camera import Camera, view_matrix
    from charanim_usd.preview.gl import BACKGROUND, Renderer, renderer_status
    from charanim_usd.preview.scene import open_scene

    status = renderer_status()
    if status is not None:
        pytest.skip(status)
    fit, default, mirror, result, img, mask = runs
    scene = open_scene(default)
    shell = [m for m in scene.meshes if m.path.endswith("_Outline")]
    assert len(shell) == 1 and shell[0].cull and not [m for m in scene.meshes if m.cull and m is not shell[0]]
    rest = scene.rest_points()
    size = (120, 160)
    renderer = Renderer(size, ambient=1.0, samples=0)
    for yaw in (0.0, 90.0, 180.0):
        cam = Camera.fit(rest, view_matrix(scene.world_to_front, yaw), size, margin=0.05)
        pic = renderer.render(scene, rest, cam)
        covered = np.abs(pic - np.float32(BACKGROUND)).max(axis=-1) > 3 / 255
        # the preview shows constant colours as stored: the shell's emission is the linear ink
        ink = np.linalg.norm(pic - srgb_to_linear(INK), axis=-1) < 0.12
        inner = ndimage.binary_erosion(covered, iterations=4)
        rim = covered & ~ndimage.binary_erosion(covered, iterations=1)
        assert ink[rim].mean() > 0.8, (yaw, ink[rim].mean())  # the line around the silhouette
        assert ink[inner].mean() < 0.15, (yaw, ink[inner].mean())  # the shell does not cover the body


@pytest.mark.slow
def test_blender_imports_the_character_without_its_shell(runs, tmp_path):
    """Blender's importer sets no back-face culling (a shell there would hide the character behind a
    dark hull) and leaves the proxy purpose out by default: the character imports, the shell not."""
    from test_interop_blender import _blender_python, _imports_bpy, _probe

    python = _blender_python()
    if python is None or not _imports_bpy(python):
        pytest.skip("no Python with bpy (see tests/test_interop_blender.py)")
    fit, default, mirror, result, img, mask = runs
    report, _ = _probe(python, default, tmp_path, frames=(0,))
    names = {m["name"] for m in report["meshes"]}
    assert "Body" in names and not any(n.endswith("_Outline") for n in names), names


def test_back_image_is_put_behind_mirrored(runs, tmp_path):
    """``--back image FILE``: a drawing of the back (transparent around it) on the same silhouette,
    with a brown patch on its right half: seen from behind that is the character's right, the
    front drawing's left half."""
    from charanim_usd.cli import main

    fit, default, mirror, result, img, mask = runs
    xx = np.mgrid[0:H, 0:W][1]
    centre = int(round(np.nonzero(mask)[1].mean()))
    back = np.zeros((H, W, 4), np.float32)
    back[mask, :3] = SKIN
    back[mask & (xx > centre + 10), :3] = [0.4, 0.25, 0.1]
    back[..., 3] = mask
    write_png(tmp_path / "back.png", back)
    out = tmp_path / "back.usda"
    assert (
        main(
            [
                "texture",
                str(fit),
                "-o",
                str(out),
                "--resolution",
                "256",
                "--back",
                "image",
                str(tmp_path / "back.png"),
                "-q",
            ]
        )
        == 0
    )
    vs = read_view_stage(out)
    (_, _), (rear, facing) = _front_and_back(
        vs.corners, vs.corner_st, vs.texture, vs.pixel_to_stage, vs.mask.shape
    )
    y = 150
    left, right = centre - 30, centre + 30
    assert facing[y, left] and facing[y, right]
    assert np.abs(rear[y, left] - [0.4, 0.25, 0.1]).max() < 0.08, rear[y, left]
    assert np.abs(rear[y, right] - SKIN).max() < 0.08, rear[y, right]
    assert main(["texture", str(fit), "-o", str(tmp_path / "bad.usda"), "--back", "image", "-q"]) == 1


def _projected(points, faces, size=400, extent=1.4):
    """Orthographic front projection of a mesh: the (size, size) pixels its triangles cover."""
    from charanim_usd.core.raster import rasterize_triangles

    px = (points[:, :2] + extent) / (2 * extent) * size
    _, x, y, _ = rasterize_triangles(px[faces], size, size)
    out = np.zeros((size, size), dtype=bool)
    out[y, x] = True
    return out


def test_shell_envelopes_a_wrinkled_thin_body():
    """A thin body (an ellipsoid 0.25 deep) whose rim is wrinkled (radius 1 +- 0.08, 48 ridges),
    line width 0.04: the shell's projection covers the whole rim just outside the body's, as one
    piece (a clean line). The offset smoothed on its own (Taubin on the offset points) cuts
    through the ridges, and the faces the offset turns over leave holes: its line breaks."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.create_sphere(subdiv=5)
    v = ms.current_mesh().vertex_matrix().copy()
    f = ms.current_mesh().face_matrix().astype(np.int64)
    theta = np.arctan2(v[:, 1], v[:, 0])
    v[:, :2] *= (1.0 + 0.08 * np.sin(48 * theta))[:, None]
    v[:, 2] *= 0.25
    width = 0.04
    shell, keep = inflate(v, f, width)
    body = _projected(v, f)
    rim = ndimage.binary_dilation(body, iterations=1) & ~body
    line = _projected(shell, f[keep]) & ~body
    assert line[rim].mean() > 0.99, line[rim].mean()
    assert ndimage.label(line, structure=np.ones((3, 3)))[1] == 1
    # the line is about the width wide: 0.04 of 2.8 over 400 pixels is 5.7 pixels (more over valleys)
    assert 4.0 < line.sum() / rim.sum() < 12.0, line.sum() / rim.sum()
    # the offset points themselves smoothed, the faces the offset turns over left out
    plain, keep_plain = inflate(v, f, width, fair=0)
    from scipy import sparse

    i, j = f[:, [0, 1, 2]].ravel(), f[:, [1, 2, 0]].ravel()
    adj = sparse.coo_matrix((np.ones(len(i)), (i, j)), shape=(len(v), len(v))).tocsr()
    adj = ((adj + adj.T) > 0).astype(float)
    mean_of = sparse.diags(1.0 / np.asarray(adj.sum(axis=1)).ravel()) @ adj
    for _ in range(10):
        for factor in (0.5, -0.53):
            plain = plain + factor * (mean_of @ plain - plain)
    old = _projected(plain, f[keep_plain]) & ~body
    assert old[rim].mean() < 0.9 and ndimage.label(old, structure=np.ones((3, 3)))[1] > 20, old[rim].mean()


def test_wrinkled_real_fit_outline_is_one_line(realdata, samples, tmp_path):
    """char1 (a marker drawing fitted with wrinkled arm and leg rims): the shell's line, rendered
    from the front and the back (600 x 700), is one piece round the silhouette like the drawing's
    own line, covers the rim, and draws few hairs over the body."""
    from charanim_usd.checks.views import outline_line
    from charanim_usd.layers.fit import fit_character
    from charanim_usd.preview.gl import BACKGROUND, renderer_status
    from charanim_usd.preview.sheet import shell_views

    status = renderer_status()
    if status is not None:
        pytest.skip(status)
    drawing = realdata / "images" / "char1"
    fit_character(
        samples / "template_humanoid.usda",
        drawing / "texture.png",
        tmp_path / "fit.usdc",
        mask=drawing / "mask.png",
    )
    texture_character(tmp_path / "fit.usdc", tmp_path / "m.usda", resolution=256, backdrop=False)
    drawn = find_outline(*_drawing_and_mask(drawing))
    pieces = ndimage.label(drawn.band, structure=np.ones((3, 3)))[1]
    for yaw, (with_shell, without) in shell_views(tmp_path / "m.usda").items():
        got = outline_line(with_shell, without, BACKGROUND)
        # measured 3 pieces from the front and 5 from the back (four long runs round the figure, a
        # 36-pixel one between the legs), against 70-81 with the shell that smoothed its own offset
        # points
        assert got["pieces"] <= max(6, pieces + 5), (yaw, got, pieces)
        # over the body, measured 0.06 from the front and 0.003 from the back; 0.10 and 0.02 where a
        # fit posed the legs like the drawing's (at rest they stand together, and the crotch and the
        # toes seen over their soles are contours the shell draws over the body, as it should)
        assert got["rim"] > 0.98 and got["overBody"] < 0.12, (yaw, got)


def _drawing_and_mask(folder):
    from test_layer_material import read_png

    img = read_png(folder / "texture.png")[..., :3]
    mask = read_png(folder / "mask.png")
    return img, (mask[..., 0] if mask.ndim == 3 else mask) > 0.5


def test_the_outline_shell_is_read_as_a_shell_and_does_not_stand_on_the_ground(runs):
    """The one reader of skinning marks the texture step's outline shells; the retargeter's ground
    contact leaves them out, so an outlined character stands on its feet, not on its line."""
    from charanim_usd.anim.pipeline import _ground_points
    from charanim_usd.usd.template import read_template

    fit, default, mirror, *_ = runs
    template = read_template(default)
    shells = [m for m in template.meshes if m.outline_shell]
    body = [m for m in template.meshes if not m.outline_shell]
    assert shells and body
    assert not any(m.outline_shell for m in read_template(mirror).meshes)  # --no-outline: none
    points, ji, jw = _ground_points(template)
    assert len(points) == sum(len(m.points_bind) for m in body)
    lowest_body = min(float(m.points_bind[:, 1].min()) for m in body)
    lowest_shell = min(float(m.points_bind[:, 1].min()) for m in shells)
    assert lowest_shell < lowest_body  # the shell reaches below the soles: the height it would add
    assert float(points[:, 1].min()) == lowest_body
    assert ji.shape == jw.shape == (len(points), ji.shape[1])


def test_detail_between_two_parts_found_on_grainy_paper():
    """A photographed drawing's detail: a button on the line between two coloured halves (enclosed by
    the inside, by neither half alone) is detail; a stripe running to the silhouette is not; the
    paper's grain (noise of 0.06 per pixel, 4 pixels per analysis pixel) makes no detail."""
    from charanim_usd.texture.strokes import fine_detail

    h, w = 900, 1200
    yy, xx = np.mgrid[0:h, 0:w]
    mask = ((xx - 600) / 500.0) ** 2 + ((yy - 450) / 400.0) ** 2 <= 1.0
    img = np.where((xx < 600)[..., None], SKIN, STRIPE).astype(np.float32)
    stripe = mask & (np.abs(yy - 650) < 25)
    img[stripe] = [0.85, 0.2, 0.2]
    button = (xx - 600) ** 2 + (yy - 350) ** 2 <= 30**2
    img[button] = INK
    img += np.random.default_rng(3).normal(0.0, 0.06, img.shape).astype(np.float32)
    detail = fine_detail(np.clip(img, 0, 1), mask)
    assert detail[button].mean() > 0.95
    core = stripe & (np.abs(yy - 650) < 12)  # its edges' blended colours may go with the fill
    assert detail[core].mean() < 0.02, detail[core].mean()
    rest = mask & ~ndimage.binary_dilation(button | stripe, iterations=12)
    assert detail[rest].mean() < 0.02, detail[rest].mean()
