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
