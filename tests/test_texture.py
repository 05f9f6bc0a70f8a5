"""Texture bake: front fidelity, occlusion, no holes, no background bleed, file round trips."""

from __future__ import annotations

import numpy as np
import pymeshlab
import pytest
from scipy import ndimage

from charanim_usd.errors import ImageError, TextureError
from charanim_usd.fit.atlas import build_atlas
from charanim_usd.fit.texture import (bake_texture, depth_buffer, rasterize_triangles, read_image,
                                      sample_bilinear, write_texture)

H = W = 128
SCALE = 50.0
# [x, y, 1] @ P: pixel (x right, y down) -> front view (X right, Y up), centre pixel (63.5, 63.5) at 0.
P = np.array([[1 / SCALE, 0, 0], [0, -1 / SCALE, 0], [-63.5 / SCALE, 63.5 / SCALE, 1]])


def sphere(subdiv=4, radius=1.0, centre=(0, 0, 0)):
    ms = pymeshlab.MeshSet()
    ms.create_sphere(subdiv=subdiv)
    m = ms.current_mesh()
    return m.vertex_matrix() * radius + np.asarray(centre), m.face_matrix().astype(np.int64)


def pattern():
    yy, xx = np.mgrid[0:H, 0:W]
    img = np.stack([((xx // 16 + yy // 16) % 2).astype(float),  # checker
                    0.5 + 0.45 * np.sin(xx / 4.0),  # stripes
                    yy / H], axis=-1)
    return ndimage.gaussian_filter(img, (1.0, 1.0, 0)).astype(np.float32)


def visible_points(v, f, pixels):
    """Brute force: the nearest (largest z) triangle under each pixel centre, and barycentrics."""
    inv = np.linalg.inv(P)
    pv = v[:, :2] @ inv[:2, :2] + inv[2, :2]
    best_z = np.full(len(pixels), -np.inf)
    best_t = np.full(len(pixels), -1)
    best_b = np.zeros((len(pixels), 3))
    a, b, c = pv[f[:, 0]], pv[f[:, 1]], pv[f[:, 2]]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    ok = np.abs(det) > 1e-12
    for i0 in range(0, len(pixels), 256):
        p = pixels[i0:i0 + 256, None, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            l1 = ((p[..., 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (p[..., 1] - a[:, 1])) / det
            l2 = ((b[:, 0] - a[:, 0]) * (p[..., 1] - a[:, 1]) - (p[..., 0] - a[:, 0]) * (b[:, 1] - a[:, 1])) / det
            l0 = 1 - l1 - l2
            inside = ok & (l0 >= 0) & (l1 >= 0) & (l2 >= 0)
            z = l0 * v[f[:, 0], 2] + l1 * v[f[:, 1], 2] + l2 * v[f[:, 2], 2]
            z = np.where(inside, z, -np.inf)
        t = z.argmax(1)
        r = np.arange(len(t))
        best_z[i0:i0 + 256] = z[r, t]
        best_t[i0:i0 + 256] = np.where(np.isfinite(z[r, t]), t, -1)
        best_b[i0:i0 + 256] = np.stack([l0[r, t], l1[r, t], l2[r, t]], 1)
    return best_t, best_b, best_z


def lookup(texture, st):
    """Independent bilinear texture lookup (scipy), st (0, 0) bottom-left, texel centres at +0.5."""
    r = texture.shape[0]
    rows = (1 - st[:, 1]) * r - 0.5
    cols = st[:, 0] * r - 0.5
    return np.stack([ndimage.map_coordinates(texture[..., k], [rows, cols], order=1, mode="nearest")
                     for k in range(texture.shape[2])], axis=1)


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
    xy = (np.c_[pix[inside], np.ones(inside.sum())] @ P)[:, :2]
    np.testing.assert_allclose(z[inside], np.sqrt(np.clip(1 - (xy ** 2).sum(1), 0, 1)), atol=0.03)


def test_rasterize_hand_computed_triangle():
    # Right triangle (0,0) (4,0) (0,4): sample centres with x + y <= 4 -> 15 samples.
    tri, x, y, bary = rasterize_triangles(np.array([[[0, 0], [4, 0], [0, 4]]], float), 10, 10)
    assert len(tri) == 15
    assert ((x + y) <= 4).all()
    np.testing.assert_allclose(bary @ np.array([[0, 0], [4, 0], [0, 4]]), np.c_[x, y])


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
    # Inside the mask the magenta does not matter: both bakes agree on seen texels 2 px in.
    np.testing.assert_allclose(bake2.texture[bake.seen].mean(0), bake.texture[bake.seen].mean(0),
                               atol=0.02)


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
    tex_xy = np.stack([uv[..., 0] * 512 - 0.5, (1 - uv[..., 1]) * 512 - 0.5], -1)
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
    back = read_image(out)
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
    with pytest.raises(TextureError, match=r"\.png, \.exr or \.tx"):
        write_texture(tmp_path / "t.jpg", np.zeros((4, 4, 3)))
    with pytest.raises(ImageError, match="cannot read"):
        read_image(tmp_path / "missing.png")


def test_sample_bilinear_hand_computed():
    img = np.array([[[0.0], [1.0]], [[2.0], [3.0]]])
    np.testing.assert_allclose(sample_bilinear(img, np.array([[0.5, 0.5], [0.0, 1.0], [5, -1]]))[:, 0],
                               [1.5, 2.0, 1.0])
