"""charanim preview: headless renders checked against the stage's geometry computed with pxr itself.

The renderer is moderngl on an EGL context (Mesa llvmpipe). Tests that draw skip only when the
system libraries are missing (``.ci/system-deps.sh`` installs them, so CI runs them); any other
renderer failure fails.
"""

from __future__ import annotations

import ctypes
import glob

import numpy as np
import pytest

from charanim_usd.errors import PreviewError
from charanim_usd.preview.camera import Camera, view_matrix
from charanim_usd.preview.gif import gif_times
from charanim_usd.preview.gl import BACKGROUND, Renderer, renderer_status
from charanim_usd.preview.scene import NEUTRAL_GREY, open_scene
from charanim_usd.preview.sheet import parse_frames, parse_size, render_preview

SIZE = (120, 160)  # tile (width, height): small keeps the suite fast, still 2 px = 1.7 % of the width


def _missing_system_library():
    for lib in ("libEGL.so.1", "libGL.so.1"):
        try:
            ctypes.CDLL(lib)
        except OSError:
            return f"{lib} is not installed (run .ci/system-deps.sh)"
    if (
        not glob.glob("/usr/lib/*/dri/swrast_dri.so")
        + glob.glob("/usr/lib/dri/swrast_dri.so")
        + glob.glob("/usr/lib/*/dri/libdril_dri.so")
    ):
        return "Mesa's software rasterizer (libgl1-mesa-dri) is not installed (run .ci/system-deps.sh)"
    return None


@pytest.fixture(scope="module")
def gl():
    reason = _missing_system_library()
    if reason:
        pytest.skip(reason)
    status = renderer_status()
    assert status is None, status  # libraries are there: the renderer must work
    return True


@pytest.fixture(scope="module")
def cesium(realdata, gl):
    return open_scene(realdata / "rigs" / "CesiumMan.usdz")


def _covered(img, background=BACKGROUND, tol=3 / 255):
    return np.abs(img - np.asarray(background, np.float32)).max(axis=-1) > tol


def _bbox(mask):
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    return cols[0], cols[-1] + 1, rows[0], rows[-1] + 1  # x0, x1, y0, y1 (pixel edges)


def _pxr_rest_points(path):
    """Rest (bind) pose in world space straight from pxr: points @ geomBindTransform @ skeleton l2w."""
    from pxr import Usd, UsdGeom, UsdSkel

    stage = Usd.Stage.Open(str(path))
    out = {}
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh):
            pts = np.array(UsdGeom.Mesh(prim).GetPointsAttr().Get(), dtype=np.float64)
            binding = UsdSkel.BindingAPI(prim)
            gb = np.array(binding.GetGeomBindTransformAttr().Get())
            skel = binding.GetInheritedSkeleton()
            w = np.array(
                UsdGeom.Xformable(skel.GetPrim()).ComputeLocalToWorldTransform(Usd.TimeCode.EarliestTime())
            )
            m = gb @ w
            out[str(prim.GetPath())] = pts @ m[:3, :3] + m[3, :3]
    return out


def _pxr_skinned_points(path, time):
    """World points skinned by UsdSkel itself (SkinningQuery.ComputeSkinnedPoints) at ``time``."""
    from pxr import Usd, UsdGeom, UsdSkel, Vt

    stage = Usd.Stage.Open(str(path))
    cache = UsdSkel.Cache()
    out = {}
    tc = Usd.TimeCode(time)
    for prim in stage.Traverse():
        if prim.IsA(UsdSkel.Root):
            root = UsdSkel.Root(prim)
            cache.Populate(root, Usd.PrimDefaultPredicate)
            for b in cache.ComputeSkelBindings(root, Usd.PrimDefaultPredicate):
                sq = cache.GetSkelQuery(b.GetSkeleton())
                xf = sq.ComputeSkinningTransforms(tc)
                w = np.array(UsdGeom.Xformable(b.GetSkeleton().GetPrim()).ComputeLocalToWorldTransform(tc))
                for q in b.GetSkinningTargets():
                    pts = Vt.Vec3fArray(UsdGeom.Mesh(q.GetPrim()).GetPointsAttr().Get())
                    q.ComputeSkinnedPoints(xf, pts, tc)
                    p = np.array(pts, dtype=np.float64)
                    out[str(q.GetPrim().GetPath())] = p @ w[:3, :3] + w[3, :3]
    return out


# ------------------------------------------------------------------------------------------------
# pure helpers (no renderer)


def test_parse_size_and_frames():
    assert parse_size("64x96") == (64, 96)
    assert parse_size("200X300") == (200, 300)
    for bad in ("64", "x96", "8x8", "64x96x2", "axb", "5000x10"):
        with pytest.raises(ValueError):
            parse_size(bad)
    assert parse_frames("6") == 6
    assert parse_frames("0,10,20.5") == [0.0, 10.0, 20.5]
    for bad in ("0", "65", "a,b", ",", "nan,1"):
        with pytest.raises(ValueError):
            parse_frames(bad)


def test_view_matrix_turns_about_up():
    front = np.eye(4)
    side = view_matrix(front, 90.0)
    back = view_matrix(front, 180.0)
    p = np.array([0.0, 0.0, 1.0])  # a point in front of the character (toward the viewer)
    assert np.allclose(p @ side[:3, :3], [1.0, 0.0, 0.0])  # the character's front points to screen right
    assert np.allclose(p @ back[:3, :3], [0.0, 0.0, -1.0])
    assert np.allclose(np.array([0.0, 1.0, 0.0]) @ side[:3, :3], [0, 1, 0])  # up stays up


def test_camera_fit_projects_bounds_to_margins():
    pts = np.array([[-0.5, 0.0, 0.0], [0.5, 4.0, 0.5]])
    cam = Camera.fit([pts], np.eye(4), (100, 200), margin=0.0)
    px = cam.project(pts)
    # height 4 -> 200 px (the limiting axis, window 2 x 4 units); width 1 -> 50 px centred in 100
    assert np.allclose(px[:, 1], [200.0, 0.0])
    assert np.allclose(px[:, 0], [25.0, 75.0])
    assert cam.depth[0] < 0.0 and cam.depth[1] > 0.5


def test_gif_times_cap_fps_and_count():
    times, fps = gif_times([1.0, 48.0], 24.0, 25.0, 120)
    assert times == [float(t) for t in range(1, 49)] and fps == 24.0
    times, fps = gif_times([0.0, 30.0], 24.0, 12.0, 120)
    assert times[1] - times[0] == 2.0 and fps == 12.0 and times[-1] == 30.0
    times, fps = gif_times([0.0, 999.0], 120.0, 25.0, 50)
    assert len(times) <= 50 and times[0] == 0.0


# ------------------------------------------------------------------------------------------------
# CesiumMan (textured, animated; SkelAnimation outside the SkelRoot; texture inside the usdz)


def test_rest_points_match_pxr(cesium, realdata):
    expected = _pxr_rest_points(realdata / "rigs" / "CesiumMan.usdz")
    got = cesium.rest_points()
    assert [m.path for m in cesium.meshes] == list(expected)
    for m, p in zip(cesium.meshes, got):
        assert np.abs(p - expected[m.path]).max() < 1e-6
    # the packaged texture is found and read through Ar
    look = cesium.meshes[0].parts[0].look
    assert look.texture is not None and look.texture.endswith(".jpg]") and look.st_name == "st"
    assert cesium.textures[look.texture].shape[:2] == (1024, 1024)


def test_front_silhouette_is_the_projected_bounds(cesium, realdata):
    pts = cesium.rest_points()
    cam = Camera.fit(pts, view_matrix(cesium.world_to_front, 0.0), SIZE)
    img = Renderer(SIZE).render(cesium, pts, cam)
    assert img.shape == (SIZE[1], SIZE[0], 3)
    expected = np.concatenate(list(_pxr_rest_points(realdata / "rigs" / "CesiumMan.usdz").values()))
    px = cam.project(expected)
    ex0, ey0 = px.min(axis=0)
    ex1, ey1 = px.max(axis=0)
    mask = _covered(img)
    x0, x1, y0, y1 = _bbox(mask)
    assert abs(x0 - ex0) <= 2 and abs(x1 - ex1) <= 2 and abs(y0 - ey0) <= 2 and abs(y1 - ey1) <= 2
    # the front of a Y-up character: it stands upright, taller than wide (T-pose arms included)
    assert (y1 - y0) > (x1 - x0)
    # outside the projected bounds (2 px slack) every pixel is the background colour exactly
    outside = np.ones_like(mask)
    outside[max(0, int(ey0) - 2) : int(np.ceil(ey1)) + 2, max(0, int(ex0) - 2) : int(np.ceil(ex1)) + 2] = (
        False
    )
    assert np.abs(img[outside] - np.asarray(BACKGROUND, np.float32)).max() <= 1 / 255 + 1e-6
    assert 0.05 < mask.mean() < 0.6


def _uv_covered_texture_mean(scene):
    """Mean texture colour over the texels that the mesh's UV triangles cover (skimage polygons)."""
    from skimage.draw import polygon

    part = scene.meshes[0].parts[0]
    tex = scene.textures[part.look.texture][:, :, :3]
    h, w = tex.shape[:2]
    covered = np.zeros((h, w), dtype=bool)
    for tri in part.st:
        r, c = polygon((1.0 - tri[:, 1]) * h, tri[:, 0] * w, (h, w))
        covered[r, c] = True
    return tex[covered].mean(axis=0), tex.reshape(-1, 3).mean(axis=0)


def test_texture_colours_appear(cesium):
    """Unlit (ambient 1) renders show the texture's colours.

    Front and back together see (almost) the whole surface, so the mean colour of their covered
    pixels (eroded by one pixel: no blend with the background) estimates the texture's mean over the
    UV-covered texels, to within 0.035 per channel (each view weights texels by projected area).
    The tolerance still discriminates: the mean over the WHOLE texture (texels outside the UV charts
    count there) and a neutral grey are both further than that from the UV-covered mean, as the
    last two assertions check.
    """
    from scipy.ndimage import binary_erosion

    uv_mean, whole_mean = _uv_covered_texture_mean(cesium)
    pts = cesium.rest_points()
    unlit = Renderer(SIZE, ambient=1.0)
    lit = Renderer(SIZE)
    means = []
    for yaw in (0.0, 180.0):
        cam = Camera.fit(pts, view_matrix(cesium.world_to_front, yaw), SIZE)
        flat = unlit.render(cesium, pts, cam)
        shaded = lit.render(cesium, pts, cam)
        inner = binary_erosion(_covered(flat), iterations=1)
        means.append(flat[inner].mean(axis=0))
        # Lambert headlight + ambient 0.35: each pixel is its unlit colour times a factor in [0.35, 1]
        assert np.all(shaded[inner] <= flat[inner] + 2 / 255)
        assert np.all(shaded[inner] >= 0.35 * flat[inner] - 2 / 255)
        assert shaded[inner].mean() < flat[inner].mean() - 0.02  # lighting does darken the turned-away parts
    both = np.mean(means, axis=0)
    assert np.abs(both - uv_mean).max() < 0.035
    assert np.abs(whole_mean - uv_mean).max() > 0.035  # the tolerance separates these
    assert np.abs(np.asarray(NEUTRAL_GREY) - uv_mean).min() > 0.035


def test_front_side_back(cesium):
    pts = cesium.rest_points()
    r = Renderer(SIZE)
    lo = [Camera.bounds(pts, view_matrix(cesium.world_to_front, yaw)) for yaw in (0.0, 180.0)]
    extent = np.maximum(lo[0][1] - lo[0][0], lo[1][1] - lo[1][0])[:2]
    imgs = {}
    for name, yaw in (("front", 0.0), ("side", 90.0), ("back", 180.0)):
        v = view_matrix(cesium.world_to_front, yaw)
        imgs[name] = r.render(cesium, pts, Camera.fit(pts, v, SIZE, extent=extent))
    front, back = _covered(imgs["front"]), _covered(imgs["back"])
    # orthographic: the back silhouette is the mirror image of the front one
    mirrored = back[:, ::-1]
    iou = (front & mirrored).sum() / (front | mirrored).sum()
    assert iou > 0.95
    # ... but the pictures differ: the texture on the back is not the one on the front
    both = front & mirrored
    assert np.abs(imgs["front"][both] - imgs["back"][:, ::-1][both]).mean() > 0.05
    # the side view of a T-pose is much narrower than the front
    sx0, sx1, _, _ = _bbox(_covered(imgs["side"]))
    fx0, fx1, _, _ = _bbox(front)
    assert (sx1 - sx0) < 0.6 * (fx1 - fx0)


def test_animation_frame_matches_usdskel(cesium, realdata):
    assert [m.name for m in cesium.motions] == ["animation"]
    motion = cesium.motions[0]
    assert motion.times[0] == 1.0 and motion.times[-1] == 48.0
    t = 20.0
    (posed,) = cesium.points_at([t], motion)
    expected = _pxr_skinned_points(realdata / "rigs" / "CesiumMan.usdz", t)
    height = np.ptp(np.concatenate(cesium.rest_points())[:, 1])
    for m, p in zip(cesium.meshes, posed):
        assert np.abs(p - expected[m.path]).max() < 1e-4 * height  # float32 in UsdSkel
    view = view_matrix(cesium.world_to_front, 0.0)
    rest = cesium.rest_points()
    cam = Camera.fit(rest + posed, view, SIZE)  # one camera for both
    r = Renderer(SIZE)
    img_rest, img_t = r.render(cesium, rest, cam), r.render(cesium, posed, cam)
    m_rest, m_t = _covered(img_rest), _covered(img_t)
    assert (m_rest ^ m_t).sum() > 0.2 * m_rest.sum()  # the arms came down: silhouettes differ a lot
    px = cam.project(np.concatenate(list(expected.values())))
    x0, x1, y0, y1 = _bbox(m_t)
    assert abs(x0 - px[:, 0].min()) <= 2 and abs(x1 - px[:, 0].max()) <= 2
    assert abs(y0 - px[:, 1].min()) <= 2 and abs(y1 - px[:, 1].max()) <= 2


def test_render_preview_sheet_and_gif(realdata, gl, tmp_path):
    import OpenImageIO as oiio
    from pxr import Usd, UsdSkel

    from charanim_usd.io.image import read_image

    path = realdata / "rigs" / "CesiumMan.usdz"
    before = path.read_bytes()
    res = render_preview(
        path, tmp_path / "sheet.png", frames=5, gif=tmp_path / "anim.gif", size=SIZE, max_gif_fps=12.0
    )
    assert path.read_bytes() == before  # the input is never written
    sheet, info = read_image(tmp_path / "sheet.png")
    gap = 4
    assert (info.width, info.height) == (5 * SIZE[0] + 6 * gap, 2 * SIZE[1] + 3 * gap) == res.sheet_size
    assert res.rows[0] == ("rest", ["front", "side", "back"])
    assert res.rows[1][0] == "animation" and len(res.rows[1][1]) == 5
    # the sampled time range as pxr sees it: every 2nd time code (24 tc/s capped at 12 fps)
    stage = Usd.Stage.Open(str(path))
    anim = next(UsdSkel.Animation(p) for p in stage.Traverse() if p.IsA(UsdSkel.Animation))
    samples = anim.GetRotationsAttr().GetTimeSamples()
    expected_frames = int((samples[-1] - samples[0]) // 2) + 1
    inp = oiio.ImageInput.open(str(tmp_path / "anim.gif"))
    fps = inp.spec().getattribute("FramesPerSecond")
    n = 0
    while inp.seek_subimage(n, 0):
        assert (inp.spec().width, inp.spec().height) == SIZE
        n += 1
    inp.close()
    assert n == expected_frames == res.gif_frames
    assert abs(fps[0] / fps[1] - 12.0) < 0.6  # GIF delays are whole 1/100 s
    # the rest row's front tile is the character on the background
    tile = sheet[gap : gap + SIZE[1], gap : gap + SIZE[0], :3]
    assert 0.05 < _covered(tile, tol=4 / 255).mean() < 0.6
    assert not list(tmp_path.glob(".*tmp*"))  # no temporary file left


# ------------------------------------------------------------------------------------------------
# a stage built here: a 'motion' variant set, displayColor, an unskinned backdrop card


def _build_stage(path):
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(10)
    root = UsdSkel.Root.Define(stage, "/Char")
    stage.SetDefaultPrim(root.GetPrim())
    skel = UsdSkel.Skeleton.Define(stage, "/Char/Skel")
    skel.CreateJointsAttr(["a", "a/b"])
    bind = Vt.Matrix4dArray([Gf.Matrix4d(1), Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(0, 1, 0))])
    skel.CreateBindTransformsAttr(bind)
    skel.CreateRestTransformsAttr(
        Vt.Matrix4dArray([Gf.Matrix4d(1), Gf.Matrix4d(1).SetTranslate(Gf.Vec3d(0, 1, 0))])
    )
    # a box from y=1 to y=2 around x=0, bound to joint b
    x, z = 0.25, 0.25
    corners = [(-x, 1, -z), (x, 1, -z), (x, 2, -z), (-x, 2, -z), (-x, 1, z), (x, 1, z), (x, 2, z), (-x, 2, z)]
    quads = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 4, 7, 3), (1, 2, 6, 5), (3, 7, 6, 2), (0, 1, 5, 4)]
    box = UsdGeom.Mesh.Define(stage, "/Char/Box")
    box.CreatePointsAttr([Gf.Vec3f(*c) for c in corners])
    box.CreateFaceVertexCountsAttr([4] * 6)
    box.CreateFaceVertexIndicesAttr([i for q in quads for i in q])
    box.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set([Gf.Vec3f(0.9, 0.1, 0.1)])
    binding = UsdSkel.BindingAPI.Apply(box.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    binding.CreateJointIndicesPrimvar(True, 1).Set([1])
    binding.CreateJointWeightsPrimvar(True, 1).Set([1.0])
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1))
    UsdSkel.BindingAPI.Apply(skel.GetPrim())
    # a backdrop card far behind, unskinned, moved by its own transform, with uniform colours
    card = UsdGeom.Mesh.Define(stage, "/Card")
    card.CreatePointsAttr([(-10, -10, 0), (10, -10, 0), (10, 10, 0), (-10, 10, 0)])
    card.CreateFaceVertexCountsAttr([4])
    card.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    card.CreateDisplayColorPrimvar(UsdGeom.Tokens.uniform).Set([Gf.Vec3f(0.1, 0.6, 0.2)])
    card.AddTranslateOp().Set(Gf.Vec3d(0, 0, -5))
    # two motions: b turns +90 degrees about z ('raise') or about x ('nod') by time 10
    for name, axis in (("raise", Gf.Vec3d(0, 0, 1)), ("nod", Gf.Vec3d(1, 0, 0))):
        anim = UsdSkel.Animation.Define(stage, f"/Anims/{name}")
        anim.CreateJointsAttr(["a", "a/b"])
        anim.CreateTranslationsAttr(Vt.Vec3fArray([Gf.Vec3f(0, 0, 0), Gf.Vec3f(0, 1, 0)]))
        anim.CreateScalesAttr(Vt.Vec3hArray([Gf.Vec3h(1, 1, 1)] * 2))
        rot = anim.CreateRotationsAttr()
        ident = Gf.Quatf(1, 0, 0, 0)
        turned = Gf.Quatf(Gf.Rotation(axis, 90).GetQuat())
        rot.Set(Vt.QuatfArray([ident, ident]), 0)
        rot.Set(Vt.QuatfArray([ident, turned]), 10)
    vset = root.GetPrim().GetVariantSets().AddVariantSet("motion")
    for name in ("raise", "nod"):
        vset.AddVariant(name)
        vset.SetVariantSelection(name)
        with vset.GetVariantEditContext():
            UsdSkel.BindingAPI(skel.GetPrim()).CreateAnimationSourceRel().SetTargets(
                [Sdf.Path(f"/Anims/{name}")]
            )
    vset.SetVariantSelection("raise")
    stage.GetRootLayer().Save()
    return path


def test_motion_variants_display_colour_and_backdrop(gl, tmp_path):
    path = _build_stage(tmp_path / "char.usda")
    before = path.read_bytes()
    scene = open_scene(path)
    assert sorted(m.name for m in scene.motions) == ["nod", "raise"]
    assert all(m.times == [0.0, 10.0] for m in scene.motions)
    paths = [m.path for m in scene.meshes]
    assert paths == ["/Char/Box", "/Card"] and scene.character_mask() == [True, False]
    motions = {m.name: m for m in scene.motions}
    # hand-computed LBS: +90 degrees about z at b (0, 1, 0) takes the box top (0.25, 2, 0.25) to (-1, 1.25, 0.25)
    (raised,) = scene.points_at([10.0], motions["raise"])
    assert np.allclose(raised[0][6], [-1.0, 1.25, 0.25], atol=1e-6)
    (nodded,) = scene.points_at([10.0], motions["nod"])
    assert np.allclose(nodded[0][6], [0.25, 0.75, 1.0], atol=1e-6)  # about x: (y, z) = (1, .25) -> (-.25, 1)
    assert np.allclose(nodded[1], raised[1]) and np.allclose(raised[1][:, 2], -5.0)  # the card stays put
    # unlit render of the front at 'raise' t=10: red box where projected, the card's green elsewhere
    view = view_matrix(scene.world_to_front, 0.0)
    cam = Camera.fit([raised[0]], view, SIZE)
    img = Renderer(SIZE, ambient=1.0, samples=0).render(scene, raised, cam)
    red = np.all(np.abs(img - np.float32([0.9, 0.1, 0.1])) < 2 / 255, axis=-1)
    green = np.all(np.abs(img - np.float32([0.1, 0.6, 0.2])) < 2 / 255, axis=-1)
    assert (red | green).all()
    px = cam.project(raised[0])
    x0, x1, y0, y1 = _bbox(red)
    assert abs(x0 - px[:, 0].min()) <= 2 and abs(x1 - px[:, 0].max()) <= 2
    assert abs(y0 - px[:, 1].min()) <= 2 and abs(y1 - px[:, 1].max()) <= 2
    # the whole sheet: rest row + one row per motion; the file on disk is untouched
    res = render_preview(
        path, tmp_path / "p.png", frames=2, gif=tmp_path / "p.gif", size=SIZE, gif_motion="nod"
    )
    assert [r[0] for r in res.rows] == ["rest", "nod", "raise"] and res.gif_motion == "nod"
    assert res.gif_frames == 11
    assert path.read_bytes() == before
    with pytest.raises(PreviewError, match="no motion named 'walk'"):
        render_preview(path, tmp_path / "q.png", gif=tmp_path / "q.gif", size=SIZE, gif_motion="walk")


# ------------------------------------------------------------------------------------------------
# the command line, in process


def test_cli_preview(realdata, gl, tmp_path, capsys):
    from charanim_usd.cli import main
    from charanim_usd.io.image import read_image

    out = tmp_path / "rf.png"
    rc = main(
        [
            "preview",
            str(realdata / "rigs" / "RiggedFigure.usdz"),
            "-o",
            str(out),
            "--size",
            "64x96",
            "--frames",
            "0,15,30",
            "--gif",
            str(tmp_path / "rf.gif"),
        ]
    )
    assert rc == 0
    _, info = read_image(out)
    assert (info.width, info.height) == (3 * 64 + 4 * 4, 2 * 96 + 3 * 4)
    assert "rf.gif: 31 frames" in capsys.readouterr().out  # time codes 0..30 at 24 fps


@pytest.mark.parametrize("case", ["missing", "not_usd", "folder_output", "no_folder"])
def test_cli_errors_one_line(realdata, tmp_path, capsys, case):
    from charanim_usd.cli import main

    stage = str(realdata / "rigs" / "RiggedFigure.usdz")
    out = str(tmp_path / "p.png")
    if case == "missing":
        stage = str(tmp_path / "nope.usda")
    elif case == "not_usd":
        bad = tmp_path / "bad.usda"
        bad.write_text("this is not USD\n")
        stage = str(bad)
    elif case == "folder_output":
        out = str(tmp_path)
    else:
        out = str(tmp_path / "no" / "p.png")
    rc = main(["preview", stage, "-o", out])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and err[0].startswith("charanim: error: ")
    assert (stage if case in ("missing", "not_usd") else out.rstrip("/")) in err[0]
    assert not (tmp_path / "p.png").exists()
