"""``--back image FILE``: a drawing of the back fitted to the fitted mesh seen from behind by the fit's
own contour machinery, measured from the written stage (UsdSkel's points, the bound texture).

The back drawing is made from the bundled drawing's silhouette by a known warp (seen from behind,
so mirrored, and wider toward the feet: ``x' = cx - (x - cx) s(y)``, ``s`` from 1.1 at the head to
1.35 at the feet), so its contour is not the front's, and painted with a colour code of the back
drawing's own pixel position. Every back-facing surface point the stage shows from behind then
says where in the back drawing its colour came from; the known warp says where it should have come
from.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from charanim_usd.core.raster import rasterize_triangles, sample_bilinear, st_to_pixels, to_centres, to_pixels
from charanim_usd.errors import TextureError
from charanim_usd.layers.fit import fit_character
from charanim_usd.layers.material import texture_character
from charanim_usd.layers.view_stage import read_view_stage
from charanim_usd.texture.backimage import rear_surface_map
from test_layer_material import read_png, write_png

CODE_LO, CODE_SPAN, CODE_B = 0.2, 0.6, 0.55  # R, G = LO + SPAN * position / size; B constant


def _warp_scale(y, top, bottom):
    return 1.1 + 0.25 * np.clip((y - top) / (bottom - top), 0.0, 1.0)


def back_drawing(alpha: np.ndarray):
    """The back drawing (H, W, 4) made from the front drawing's silhouette ``alpha`` (H, W) bool,
    and the front's (top, bottom, centre x) the warp is built on."""
    h, w = alpha.shape
    ys, xs = np.nonzero(alpha)
    top, bottom, cx = ys.min(), ys.max(), 0.5 * (xs.min() + xs.max())
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    source_x = cx - (xx - cx) / _warp_scale(yy, top, bottom)
    mask = ndimage.map_coordinates(alpha.astype(np.float64), [yy, source_x], order=1) > 0.5
    img = np.zeros((h, w, 4), np.float32)
    img[..., 0] = CODE_LO + CODE_SPAN * (xx + 0.5) / w
    img[..., 1] = CODE_LO + CODE_SPAN * (yy + 0.5) / h
    img[..., 2] = CODE_B
    img[..., 3] = mask
    img[~mask, :3] = 0.0
    return img, (top, bottom, cx)


@pytest.fixture(scope="module")
def textured(samples, tmp_path_factory):
    folder = tmp_path_factory.mktemp("backimage")
    drawing = samples / "character.png"
    fit_character(samples / "template_humanoid.usda", drawing, folder / "fit.usdc")
    alpha = read_png(drawing)[..., 3] > 0.5
    back, frame = back_drawing(alpha)
    write_png(folder / "back.png", back)
    out = folder / "material.usda"
    texture_character(folder / "fit.usdc", out, resolution=512, back="image", back_image=folder / "back.png")
    return folder, out, frame


def _rear_colours(vs):
    """Front pixels (k,) x, y, the rear-most surface's texture colour (k, 3) and its unit normal's z."""
    h, w = vs.mask.shape
    c = vs.corners
    px = to_pixels(c[..., :2].reshape(-1, 2), vs.pixel_to_stage).reshape(-1, 3, 2)
    tri, x, y, bary = rasterize_triangles(px, w, h)
    z = np.einsum("ij,ij->i", bary, c[tri, :, 2])
    key = y * w + x
    order = np.lexsort((z, key))  # rear-most first
    first = np.ones(len(order), dtype=bool)
    first[1:] = key[order][1:] != key[order][:-1]
    sel = order[first]
    normal = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
    nz = normal[:, 2] / np.maximum(np.linalg.norm(normal, axis=1), 1e-30)
    st = np.einsum("ij,ijk->ik", bary[sel], vs.corner_st[tri[sel]])
    th, tw = vs.texture.shape[:2]
    colour = sample_bilinear(vs.texture, to_centres(st_to_pixels(st, tw, th)))[:, :3]
    return x[sel], y[sel], colour, nz[tri[sel]]


def test_back_drawing_colours_land_where_the_back_fit_puts_them(textured):
    folder, out, (top, bottom, cx) = textured
    vs = read_view_stage(out)
    h, w = vs.mask.shape
    x, y, colour, nz = _rear_colours(vs)
    back = nz < -0.5  # facing the camera behind the character
    assert back.sum() > 20000
    assert np.mean(np.abs(colour[back, 2] - CODE_B) < 0.03) > 0.98  # the back drawing's colours
    decoded = np.stack(
        [(colour[:, 0] - CODE_LO) / CODE_SPAN * w, (colour[:, 1] - CODE_LO) / CODE_SPAN * h], axis=1
    )
    fx, fy = x + 0.5, y + 0.5
    truth = np.stack([cx - (fx - cx) * _warp_scale(fy, top, bottom), fy], axis=1)
    height = bottom - top
    err = np.linalg.norm(decoded - truth, axis=1)[back] / height
    # the back drawing's similarity alone (the same height and ground, mirrored; no fit of the
    # outline): the measure's scale for a back not fitted to its contour
    box = np.stack([cx - (fx - cx), fy], axis=1)
    sim_err = np.linalg.norm(box - truth, axis=1)[back] / height
    assert np.median(err) < 0.012 and np.percentile(err, 90) < 0.03, (np.median(err), np.percentile(err, 90))
    # measured 2.5-3.1x on the bundled demo: the fold repairs of the front and back fits move with
    # any change of the front fit (the feet's warp moved 93 head vertices by up to 4% of the height)
    assert np.median(sim_err) > 2 * np.median(err), (np.median(sim_err), np.median(err))
    # the decoded places lie in the back drawing's silhouette
    back_mask = read_png(folder / "back.png")[..., 3] > 0.5
    ix = np.clip(decoded[back, 0].astype(int), 0, w - 1)
    iy = np.clip(decoded[back, 1].astype(int), 0, h - 1)
    assert back_mask[iy, ix].mean() > 0.97


def test_back_drawing_that_is_not_the_figure_is_refused(textured, tmp_path):
    folder, _, _ = textured
    h, w = read_png(folder / "back.png").shape[:2]
    yy, xx = np.mgrid[0:h, 0:w]
    blob = np.zeros((h, w, 4), np.float32)
    disc = (xx - w / 2) ** 2 + (yy - h / 2) ** 2 < (0.3 * w) ** 2
    blob[disc] = [0.5, 0.6, 0.7, 1.0]
    write_png(tmp_path / "blob.png", blob)

    def texture_with_back(name):
        texture_character(
            folder / "fit.usdc", tmp_path / "m.usda", resolution=64, back="image", back_image=tmp_path / name
        )

    with pytest.raises(TextureError, match=r"--back image: .*blob\.png.*blob with no head or limbs") as e:
        texture_with_back("blob.png")
    assert "\n" not in str(e.value) and "--force" not in str(e.value)
    write_png(tmp_path / "empty.png", np.zeros((h, w, 4), np.float32))
    with pytest.raises(TextureError, match=r"--back image: .*empty\.png.*empty") as e:
        texture_with_back("empty.png")
    # the back drawing has no mask option: the line says what to do instead of passing --mask
    assert "--mask" not in str(e.value) and "alpha channel" in str(e.value), str(e.value)


def test_rear_surface_map_takes_the_rear_most_surface():
    """Two triangles over the same pixels of a 4 x 4 grid (unit pixels, y up): the one at z = -1
    (values 10 + x) wins over the one at z = +1 (values 100), and the values are interpolated."""
    p2s = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 4.0, 1]])  # pixel (x, y) -> (x, 4 - y)
    pts = np.array([[0, 0, 1], [4, 0, 1], [0, 4, 1], [0, 0, -1], [4, 0, -1], [0, 4, -1]], float)
    faces = np.array([[0, 1, 2], [3, 4, 5]])
    values = np.array([[100.0], [100.0], [100.0], [10.0], [14.0], [10.0]])
    out, covered = rear_surface_map(pts, faces, values, (4, 4), p2s)
    ys, xs = np.nonzero(covered)
    assert len(xs) == 10  # the centres on or below the diagonal x + (4 - y) <= 4
    assert np.allclose(out[ys, xs, 0], 10.0 + (xs + 0.5))
    assert np.isnan(out[~covered]).all()
