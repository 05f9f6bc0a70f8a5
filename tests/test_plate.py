"""Background plate: exact outside the hole, filled inside from the surroundings."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from charanim_usd.errors import ImageError
from charanim_usd.texture.plate import hole_mask, make_plate
from charanim_usd.io.image import read_image


def disc(h=80, w=100, cx=50, cy=40, r=15):
    yy, xx = np.mgrid[0:h, 0:w]
    return (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r


@pytest.mark.parametrize("method", ["pushpull", "biharmonic"])
def test_constant_background_is_restored(method):
    mask = disc()
    img = np.empty(mask.shape + (3,), np.float32)
    img[:] = [0.2, 0.6, 0.9]
    img[mask] = [1.0, 0.0, 0.0]  # the character
    plate = make_plate(img, mask, dilate=3, method=method)
    np.testing.assert_allclose(plate, np.broadcast_to([0.2, 0.6, 0.9], plate.shape), atol=1 / 255)


@pytest.mark.parametrize("method", ["pushpull", "biharmonic"])
def test_outside_exact_inside_bounded(method):
    rng = np.random.default_rng(0)
    mask = disc()
    img = ndimage.gaussian_filter(rng.random(mask.shape + (3,)), (3, 3, 0)).astype(np.float32)
    img[mask] = 1.0
    plate = make_plate(img, mask, dilate=2, method=method)
    hole = hole_mask(mask, 2)
    assert hole.sum() > mask.sum()
    np.testing.assert_array_equal(plate[~hole], img[~hole])
    assert np.isfinite(plate).all()
    # Inside: within the range of the ring of colours around the hole.
    ring = ndimage.binary_dilation(hole, iterations=15) & ~hole  # about the hole radius
    lo, hi = img[ring].min(0), img[ring].max(0)
    assert (plate[hole] >= lo - 1e-6).all() and (plate[hole] <= hi + 1e-6).all()
    # The character's white is gone.
    assert plate[mask].max() < img[ring].max() + 1e-6


def test_gradient_background_pushpull_is_close():
    mask = disc()
    yy, xx = np.mgrid[0:80, 0:100]
    img = np.stack([xx / 100.0, yy / 80.0, np.full_like(xx, 0.5, dtype=float)], -1).astype(np.float32)
    truth = img.copy()
    img[mask] = 0.0
    plate = make_plate(img, mask, dilate=2)
    hole = hole_mask(mask, 2)
    assert np.abs(plate[hole] - truth[hole]).mean() < 0.03


def test_real_drawing(realdata):
    folder = realdata / "images" / "char1"
    img = read_image(folder / "texture.png")[0][:, :, :3]
    mask = read_image(folder / "mask.png")[0][:, :, 0] > 0.5
    plate = make_plate(img, mask)
    hole = hole_mask(mask, 3)
    np.testing.assert_array_equal(plate[~hole], img[~hole])
    # The paper around char1 is light: the fill stays as light as the surrounding paper.
    ring = ndimage.binary_dilation(hole, iterations=5) & ~hole
    assert abs(plate[hole].mean() - img[ring].mean()) < 0.05


def test_bad_masks():
    img = np.zeros((10, 10, 3), np.float32)
    with pytest.raises(ImageError, match="empty"):
        make_plate(img, np.zeros((10, 10), bool))
    with pytest.raises(ImageError, match="whole image"):
        make_plate(img, np.ones((10, 10), bool))
    with pytest.raises(ImageError, match="does not match"):
        make_plate(img, np.ones((5, 10), bool))
    with pytest.raises(ImageError, match="unknown method"):
        make_plate(img, disc(10, 10, 5, 5, 2), method="magic")


def test_fill_on_a_coarser_grid_matches_the_full_size_fill():
    """fill_holes on a grid of cells (a 600 x 450 image on at most 100 pixels a side: 6 x 6 cells,
    padded by the edge) leaves every pixel outside the hole as it was and fills the hole about as
    close to the true smooth field as the push-pull fill at full size, also where the image is not
    a whole number of cells and the hole runs off its edge."""
    from charanim_usd.texture.plate import fill_holes, pushpull_fill

    h, w = 453, 601
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    img = np.stack([xx / w, yy / h, np.sin(xx / 90.0) * 0.5 + 0.5], axis=-1).astype(np.float32)
    hole = ((xx - 300) / 140) ** 2 + ((yy - 220) / 110) ** 2 <= 1.0
    hole |= (xx > 560) & (yy > 400)  # a hole at the corner, in the cells past the image's edge
    coarse = fill_holes(img, hole, work_px=100)
    assert np.array_equal(coarse[~hole], img[~hole])
    full = pushpull_fill(img, hole)
    # against the field itself: measured mean 0.071 against 0.061, largest 0.24 against 0.20
    err_coarse, err_full = (np.abs(f[hole] - img[hole]).max(axis=1) for f in (coarse, full))
    assert err_coarse.mean() < 1.3 * err_full.mean(), (err_coarse.mean(), err_full.mean())
    assert err_coarse.max() < 1.3 * err_full.max(), (err_coarse.max(), err_full.max())
    same = fill_holes(img, hole, work_px=1000)  # one grid cell per pixel: the full-size fill itself
    np.testing.assert_allclose(same[hole], full[hole], atol=1e-6)
