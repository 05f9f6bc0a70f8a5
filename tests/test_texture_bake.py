"""Texture bake: front fidelity, occlusion, no holes, no background bleed, file round trips."""

from __future__ import annotations

import numpy as np
import pymeshlab
import pytest
from scipy import ndimage

from charanim_usd.errors import ImageError, TextureError
from charanim_usd.texture.atlas import build_atlas
from charanim_usd.io.image import read_image
from charanim_usd.core.raster import rasterize_triangles, sample_bilinear
from charanim_usd.texture.bake import bake_texture, depth_buffer, pad_texture, write_texture

H = W = 128
SCALE = 50.0
# [x, y, 1] @ P: pixel coordinates (x right, y down, pixel (i, j) centred at (i + 0.5, j + 0.5)) ->
# front view (X right, Y up), the image's centre (64, 64) at 0.
P = np.array([[1 / SCALE, 0, 0], [0, -1 / SCALE, 0], [-64 / SCALE, 64 / SCALE, 1]])


def sphere(subdiv=4, radius=1.0, centre=(0, 0, 0)):
    ms = pymeshlab.MeshSet()
    ms.create_sphere(subdiv=subdiv)
    m = ms.current_mesh()
    return m.vertex_matrix() * radius + np.asarray(centre), m.face_matrix().astype(np.int64)


def pattern():
    yy, xx = np.mgrid[0:H, 0:W]
    img = np.stack(
        [
            ((xx // 16 + yy // 16) % 2).astype(float),  # checker
            0.5 + 0.45 * np.sin(xx / 4.0),  # stripes
            yy / H,
        ],
        axis=-1,
    )
    return ndimage.gaussian_filter(img, (1.0, 1.0, 0)).astype(np.float32)


def visible_points(v, f, pixels):
    """Brute force: the nearest (largest z) triangle under each pixel's centre, and barycentrics.

    ``pixels`` (N, 2) are pixel (column, row) indices; their centres are at +0.5.
    """
    inv = np.linalg.inv(P)
    pv = v[:, :2] @ inv[:2, :2] + inv[2, :2]
    best_z = np.full(len(pixels), -np.inf)
    best_t = np.full(len(pixels), -1)
    best_b = np.zeros((len(pixels), 3))
    a, b, c = pv[f[:, 0]], pv[f[:, 1]], pv[f[:, 2]]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    ok = np.abs(det) > 1e-12
    for i0 in range(0, len(pixels), 256):
        p = pixels[i0 : i0 + 256, None, :] + 0.5
        with np.errstate(divide="ignore", invalid="ignore"):
            l1 = (
                (p[..., 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (p[..., 1] - a[:, 1])
            ) / det
            l2 = (
                (b[:, 0] - a[:, 0]) * (p[..., 1] - a[:, 1]) - (p[..., 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
            ) / det
            l0 = 1 - l1 - l2
            inside = ok & (l0 >= 0) & (l1 >= 0) & (l2 >= 0)
            z = l0 * v[f[:, 0], 2] + l1 * v[f[:, 1], 2] + l2 * v[f[:, 2], 2]
            z = np.where(inside, z, -np.inf)
        t = z.argmax(1)
        r = np.arange(len(t))
        best_z[i0 : i0 + 256] = z[r, t]
        best_t[i0 : i0 + 256] = np.where(np.isfinite(z[r, t]), t, -1)
        best_b[i0 : i0 + 256] = np.stack([l0[r, t], l1[r, t], l2[r, t]], 1)
    return best_t, best_b, best_z


def lookup(texture, st):
    """Independent bilinear texture lookup (scipy), st (0, 0) bottom-left, texel centres at +0.5."""
    r = texture.shape[0]
    rows = (1 - st[:, 1]) * r - 0.5
    cols = st[:, 0] * r - 0.5
    return np.stack(
        [
            ndimage.map_coordinates(texture[..., k], [rows, cols], order=1, mode="nearest")
            for k in range(texture.shape[2])
        ],
        axis=1,
    )


@pytest.fixture(scope="module")
def baked_sphere():
    v, f = sphere()
    atlas = build_atlas(v, f, resolution=512, padding=4)
    img = pattern()
    mask = np.isfinite(depth_buffer(v, f, P, W, H))
    bake = bake_texture(v, f, atlas.st, atlas.st_indices, img, mask, P, resolution=512)
    return v, f, atlas, img, mask, bake


def test_depth_buffer_matches_brute_force():
    v, f = sphere(3)
    depth = depth_buffer(v, f, P, W, H)
    rng = np.random.default_rng(0)
    pix = rng.integers(0, W, size=(300, 2))
    _, _, z = visible_points(v, f, pix.astype(float))
    np.testing.assert_allclose(depth[pix[:, 1], pix[:, 0]], z, atol=1e-9)
    # A sphere of radius 1 seen from the front: depth is close to sqrt(1 - r^2).
    inside = np.isfinite(z)
    xy = (np.c_[pix[inside] + 0.5, np.ones(inside.sum())] @ P)[:, :2]
    np.testing.assert_allclose(z[inside], np.sqrt(np.clip(1 - (xy**2).sum(1), 0, 1)), atol=0.03)


def test_rasterize_hand_computed_triangle():
    # Right triangle (0.5,0.5) (4.5,0.5) (0.5,4.5): pixel centres (x + 0.5, y + 0.5) with x + y <= 4 -> 15.
    corners = np.array([[0.5, 0.5], [4.5, 0.5], [0.5, 4.5]])
    tri, x, y, bary = rasterize_triangles(corners[None], 10, 10)
    assert len(tri) == 15
    assert ((x + y) <= 4).all()
    np.testing.assert_allclose(bary @ corners, np.c_[x, y] + 0.5)


def brute_force_raster(tri_xy, width, height):
    """Every pixel of each triangle's bounding box, kept by the barycentric test (tolerance 1e-9).

    ``tri_xy`` are in centre coordinates: pixel (i, j)'s centre at (i, j).
    """
    out = set()
    bary = {}
    for t, (a, b, c) in enumerate(np.asarray(tri_xy, float)):
        det = (b[0] - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (b[1] - a[1])
        if abs(det) <= 1e-12:
            continue
        xs = range(
            max(int(np.ceil(min(a[0], b[0], c[0]) - 1e-9)), 0),
            min(int(np.floor(max(a[0], b[0], c[0]) + 1e-9)), width - 1) + 1,
        )
        ys = range(
            max(int(np.ceil(min(a[1], b[1], c[1]) - 1e-9)), 0),
            min(int(np.floor(max(a[1], b[1], c[1]) + 1e-9)), height - 1) + 1,
        )
        for y in ys:
            for x in xs:
                l1 = ((x - a[0]) * (c[1] - a[1]) - (c[0] - a[0]) * (y - a[1])) / det
                l2 = ((b[0] - a[0]) * (y - a[1]) - (x - a[0]) * (b[1] - a[1])) / det
                if min(l1, l2, 1 - l1 - l2) >= -1e-9:
                    out.add((t, x, y))
                    bary[(t, x, y)] = (1 - l1 - l2, l1, l2)
    return out, bary


def test_rasterize_matches_brute_force():
    rng = np.random.default_rng(3)
    tri = rng.random((400, 3, 2)) * 30 - 3  # some reach outside the 24 x 20 grid
    tri[:60] = np.round(tri[:60])  # corners on pixel centres: centres exactly on edges
    tri[60:80, 2] = tri[60:80, 1]  # degenerate
    tri[80:120, 1, 1] = tri[80:120, 0, 1]
    tri[80:120, :2, 1] = np.round(tri[80:120, :2, 1])  # an edge along a sample row
    tri[120:160, 1, 0] = tri[120:160, 0, 0]
    tri[120:160, :2, 0] = np.round(tri[120:160, :2, 0])  # an edge along a sample column
    tri[160:170] *= 1e-3  # tiny
    t, x, y, b = rasterize_triangles(tri + 0.5, 24, 20)
    want, bary = brute_force_raster(tri, 24, 20)
    got = list(zip(t.tolist(), x.tolist(), y.tolist()))
    assert len(got) == len(set(got))  # each (triangle, sample) once
    assert set(got) == want and len(want) > 1000
    np.testing.assert_allclose(b, [bary[k] for k in got], atol=1e-12)
    # triangle, then row, then column order
    assert np.all(np.diff(t * 10**6 + y * 1000 + x) > 0)


def test_rasterize_sub_pixel_triangles_matches_brute_force():
    """A fine mesh seen on a coarse grid (triangles smaller than a pixel, most holding no pixel
    centre, which the rasterizer skips before its per-triangle work): the same pixels, barycentric
    coordinates and values as the brute-force test, in triangle order."""
    from charanim_usd.core.raster import interpolate_triangles

    rng = np.random.default_rng(21)
    m = 4000
    tri = rng.uniform(-2, 34, size=(m, 1, 2)) + rng.normal(scale=0.4, size=(m, 3, 2))
    tri[::50] = tri[::50].round()  # some corners on pixel centres
    t, x, y, b = rasterize_triangles(tri + 0.5, 32, 30)
    want, bary = brute_force_raster(tri, 32, 30)
    got = list(zip(t.tolist(), x.tolist(), y.tolist()))
    assert set(got) == want and 0 < len(want) < m  # many triangles cover no centre
    np.testing.assert_allclose(b, [bary[k] for k in got], atol=1e-12)
    values = rng.normal(size=(m, 3, 2))
    ti, key, vals = interpolate_triangles(tri + 0.5, values, 32, 30)
    np.testing.assert_array_equal(ti, t)
    np.testing.assert_array_equal(key, y * 32 + x)
    np.testing.assert_allclose(vals, np.einsum("nc,ncq->nq", b, values[t]), atol=1e-9)


def test_bake_covers_every_rasterized_texel(baked_sphere):
    v, f, atlas, img, mask, bake = baked_sphere
    uv = atlas.corner_st
    tex_xy = np.stack([uv[..., 0] * 512, (1 - uv[..., 1]) * 512], -1)
    _, tx, ty, _ = rasterize_triangles(tex_xy, 512, 512)
    ref = np.zeros((512, 512), bool)
    ref[ty, tx] = True
    assert bake.covered[ref].all()  # no hole
    # and nothing more than rounding at edges
    assert (bake.covered & ~ref).sum() <= 1e-4 * ref.sum()


def test_pad_texture_hand_cases():
    tex = np.zeros((16, 16, 3), np.float32)
    cov = np.zeros((16, 16), bool)
    cov[2:5, 1:4] = True
    tex[2:5, 1:4] = [1, 0, 0]
    cov[10:14, 11:15] = True
    tex[10:14, 11:15] = [0, 0, 1]
    tex[~cov] = [1, 0, 1]  # what was there (a background) must not survive
    for factor in (1, 2, 4):
        out = pad_texture(tex, cov, factor=factor)
        np.testing.assert_array_equal(out[cov], tex[cov])
        # every gutter texel is one of the two chart colours: nearest-chart edge extension
        red = np.all(out == [1, 0, 0], axis=2)
        blue = np.all(out == [0, 0, 1], axis=2)
        assert (red | blue).all()
        yy, xx = np.mgrid[0:16, 0:16]
        d_red = np.hypot(
            np.clip(yy - 4, 0, None) + np.clip(2 - yy, 0, None),
            np.clip(xx - 3, 0, None) + np.clip(1 - xx, 0, None),
        )
        d_blue = np.hypot(
            np.clip(yy - 13, 0, None) + np.clip(10 - yy, 0, None),
            np.clip(xx - 14, 0, None) + np.clip(11 - xx, 0, None),
        )
        margin = 2 * factor  # a coarse cell decides for its f x f texels
        assert red[d_red + margin < d_blue].all() and blue[d_blue + margin < d_red].all()
    # factor 1 is the exact nearest covered texel; the first ring of a coarse cell is its own chart
    exact = pad_texture(tex, cov, factor=1)
    coarse = pad_texture(tex, cov, factor=2)
    ring = ndimage.binary_dilation(cov) & ~cov
    np.testing.assert_array_equal(coarse[ring], exact[ring])
    # odd sizes are padded internally
    out = pad_texture(tex[:15, :13], cov[:15, :13], factor=4)
    assert out.shape == (15, 13, 3)
    np.testing.assert_array_equal(out[cov[:15, :13]], tex[:15, :13][cov[:15, :13]])


def test_front_fidelity(baked_sphere):
    v, f, atlas, img, mask, bake = baked_sphere
    inner = ndimage.binary_erosion(mask, iterations=2)
    yy, xx = np.nonzero(inner)
    pixels = np.c_[xx, yy].astype(float)
    t, b, _ = visible_points(v, f, pixels)
    assert (t >= 0).all()
    st = np.einsum("ij,ijk->ik", b, atlas.corner_st[t])
    got = lookup(bake.texture, st)
    want = img[yy, xx]
    mae = np.abs(got - want).mean(axis=0)
    assert (mae <= 2 / 255).all(), mae
    # the pipeline's own figure (z-buffered fragments) agrees with this ray-cast one
    from charanim_usd.texture.pipeline import front_fidelity

    own, count = front_fidelity(v, f, atlas.corner_st, bake.texture, img, mask, P)
    assert count == len(yy)
    np.testing.assert_allclose(own, mae, atol=2e-4)


def test_no_holes_and_no_background(baked_sphere):
    v, f, atlas, img, mask, bake = baked_sphere
    assert np.isfinite(bake.texture).all()
    # Every covered texel is lit; the sphere has front and back: about half its texels are seen.
    assert bake.covered.sum() > 0.3 * bake.covered.size
    assert 0.35 < bake.seen.sum() / bake.covered.sum() < 0.6
    # Background colour (magenta, absent from the character) never appears anywhere in the texture.
    img2 = img.copy()
    img2[~mask] = [1.0, 0.0, 1.0]
    bake2 = bake_texture(v, f, atlas.st, atlas.st_indices, img2, mask, P, resolution=512)
    dist = np.abs(bake2.texture - np.array([1.0, 0.0, 1.0])).max(axis=2)
    assert dist.min() > 0.1
    # nor in any mip level (2 x 2 box filter down to 1 x 1): the gutter holds chart colours only
    level = bake2.texture
    while level.shape[0] > 1:
        level = 0.25 * (level[0::2, 0::2] + level[1::2, 0::2] + level[0::2, 1::2] + level[1::2, 1::2])
        assert np.abs(level - np.array([1.0, 0.0, 1.0])).max(axis=2).min() > 0.1, level.shape
    # Inside the mask the magenta does not matter: both bakes agree on seen texels 2 px in.
    np.testing.assert_allclose(bake2.texture[bake.seen].mean(0), bake.texture[bake.seen].mean(0), atol=0.02)


def test_back_is_the_mirrored_front(baked_sphere):
    v, f, atlas, img, mask, bake = baked_sphere
    # A back point (-z) at the same x-y as a front point takes the same colour.
    rng = np.random.default_rng(1)
    pick = rng.choice(np.flatnonzero(np.abs(v[:, :2]).max(1) < 0.6), 50)
    front = pick[v[pick, 2] > 0]
    back_pts = v[front] * np.array([1, 1, -1])
    # Find back vertices by position.
    from scipy.spatial import cKDTree

    d, back = cKDTree(v).query(back_pts)
    assert d.max() < 1e-6  # the icosphere is mirror-symmetric in z
    vm = atlas.vmapping[atlas.st_indices]
    st_of = {}
    for corner, point in enumerate(vm):
        st_of.setdefault(point, atlas.st[atlas.st_indices[corner]])
    st_f = np.array([st_of[i] for i in front])
    st_b = np.array([st_of[i] for i in back])
    diff = np.abs(lookup(bake.texture, st_b) - lookup(bake.texture, st_f))
    # Vertices sit on chart borders, where the lookup blends in edge-extended texels: compare means.
    assert diff.mean() < 0.01 and diff.max() < 0.1, (diff.mean(), diff.max())


def test_occluded_surface_is_unseen():
    big_v, big_f = sphere(4, 1.0)
    small_v, small_f = sphere(3, 0.4, centre=(0.2, 0.1, 1.5))
    v = np.vstack([big_v, small_v])
    f = np.vstack([big_f, small_f + len(big_v)])
    n_big = len(big_f)
    atlas = build_atlas(v, f, resolution=512, padding=4)
    img = pattern()
    mask = np.isfinite(depth_buffer(v, f, P, W, H))
    bake = bake_texture(v, f, atlas.st, atlas.st_indices, img, mask, P, resolution=512)
    # Texel centres of the big sphere's front-facing triangles: those under the small sphere
    # (x-y within 0.35 of its centre) are unseen, those far from it (> 0.5) are seen.
    uv = atlas.corner_st
    tex_xy = np.stack([uv[..., 0] * 512, (1 - uv[..., 1]) * 512], -1)
    tri, tx, ty, bary = rasterize_triangles(tex_xy, 512, 512)
    pts = np.einsum("ij,ijk->ik", bary, v[f[tri]])
    big_front = (tri < n_big) & (pts[:, 2] > 0.3)
    r = np.hypot(pts[:, 0] - 0.2, pts[:, 1] - 0.1)
    under = big_front & (r < 0.35)
    clear = big_front & (r > 0.5)
    assert under.sum() > 500 and clear.sum() > 500
    assert not bake.seen[ty[under], tx[under]].any()
    assert bake.seen[ty[clear], tx[clear]].mean() > 0.99
    # The small sphere's front is seen.
    small_front = (tri >= n_big) & (pts[:, 2] > 1.5 + 0.2)
    assert bake.seen[ty[small_front], tx[small_front]].mean() > 0.99


def test_back_nearest_fills_unseen_from_seen():
    v, f = sphere(3)
    atlas = build_atlas(v, f, resolution=256)
    img = pattern()
    mask = np.isfinite(depth_buffer(v, f, P, W, H))
    bake = bake_texture(v, f, atlas.st, atlas.st_indices, img, mask, P, resolution=256, back="nearest")
    seen_colours = bake.texture[bake.seen]
    # Every texel's colour is one of the seen texels' colours.
    got = bake.texture[bake.covered & ~bake.seen]
    assert len(got) > 0
    ref = {tuple(c) for c in seen_colours.round(6)}
    assert all(tuple(c) in ref for c in got.round(6)[:500])


@pytest.mark.parametrize("ext,tol", [(".png", 0.5 / 255 + 1e-6), (".exr", 1e-3), (".tx", 1.5 / 255)])
def test_write_read_round_trip(tmp_path, ext, tol):
    rng = np.random.default_rng(2)
    tex = ndimage.gaussian_filter(rng.random((64, 64, 3)), (2, 2, 0)).astype(np.float32)
    out = write_texture(tmp_path / f"t{ext}", tex)
    assert out.exists() and [p.name for p in tmp_path.iterdir()] == [f"t{ext}"]
    back, _ = read_image(out)
    assert back.shape == tex.shape
    np.testing.assert_allclose(back, tex, atol=tol)
    if ext == ".tx":
        import OpenImageIO as oiio

        inp = oiio.ImageInput.open(str(out))
        spec = inp.spec()
        assert spec.tile_width > 0
        levels = 0
        while inp.seek_subimage(0, levels):
            levels += 1
        inp.close()
        assert levels == 7  # 64, 32, ..., 1


def test_bad_inputs(tmp_path):
    v, f = sphere(1)
    img = pattern()
    mask = np.zeros((H, W), bool)
    st = np.zeros((3, 2))
    sti = np.zeros(3 * len(f), int)
    with pytest.raises(ImageError, match="empty"):
        bake_texture(v, f, st, sti, img, mask, P, resolution=16)
    mask[60:70, 60:70] = True
    with pytest.raises(ImageError, match="does not match"):
        bake_texture(v, f, st, sti, img[:10], mask, P, resolution=16)
    with pytest.raises(TextureError, match="pixel_to_stage"):
        bake_texture(v, f, st, sti, img, mask, np.zeros((3, 3)), resolution=16)
    with pytest.raises(TextureError, match="st_indices"):
        bake_texture(v, f, st, sti[:-1], img, mask, P, resolution=16)
    with pytest.raises(TextureError, match="back"):
        bake_texture(v, f, st, sti, img, mask, P, resolution=16, back="grey")
    with pytest.raises(TextureError, match="pad_factor"):
        bake_texture(v, f, st, sti, img, mask, P, resolution=16, pad_factor=0)
    with pytest.raises(TextureError, match="at least one texel"):
        pad_texture(np.zeros((4, 4, 3)), np.zeros((4, 4), bool))
    with pytest.raises(TextureError, match="at least one texel"):
        pad_texture(np.zeros((4, 4, 3)), np.ones((4, 5), bool))
    with pytest.raises(TextureError, match=r"\.png, \.exr or \.tx"):
        write_texture(tmp_path / "t.jpg", np.zeros((4, 4, 3)))
    with pytest.raises(ImageError, match="no such image file"):
        read_image(tmp_path / "missing.png")


def test_sample_bilinear_hand_computed():
    img = np.array([[[0.0], [1.0]], [[2.0], [3.0]]])
    np.testing.assert_allclose(
        sample_bilinear(img, np.array([[0.5, 0.5], [0.0, 1.0], [5, -1]]))[:, 0], [1.5, 2.0, 1.0]
    )
    # one column, one row: clamped, interpolated along the other axis only
    col = np.array([[[0.0]], [[4.0]], [[8.0]]])
    np.testing.assert_allclose(sample_bilinear(col, np.array([[0.7, 1.25], [-3, 9]]))[:, 0], [5.0, 8.0])
    row = np.array([[[0.0, 10.0], [4.0, 20.0]]])
    np.testing.assert_allclose(
        sample_bilinear(row, np.array([[0.25, 0.0], [2.0, 0.5]])), [[1.0, 12.5], [4.0, 20.0]]
    )
