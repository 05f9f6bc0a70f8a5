"""Tests of io/image.py and fit/contour.py: reading images, silhouette masks, the contour loop C."""

from __future__ import annotations

import numpy as np
import pytest

from charanim_usd.errors import ContourError, ImageError
from charanim_usd.core.geometry import signed_area, transform_points_2d
from charanim_usd.fit.contour import extract_contour, similarity_to_bbox
from charanim_usd.io.image import read_image, write_image
from charanim_usd.layers.fit import read_contour

H, W, CX, CY, R = 120, 160, 70.3, 58.7, 40.0


def aa_disc(h=H, w=W, cx=CX, cy=CY, r=R, ss=8):
    """Anti-aliased disc coverage (pixel centres at +0.5), by supersampling."""
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    o = (np.arange(ss) + 0.5) / ss - 0.5
    acc = np.zeros((h, w))
    for a in o:
        for b in o:
            acc += (xx + a - cx) ** 2 + (yy + b - cy) ** 2 <= r * r
    return (acc / ss**2).astype(np.float32)


def perimeter(p):
    return float(np.sum(np.linalg.norm(np.roll(p, -1, 0) - p, axis=1)))


def test_disc_from_alpha_geometry(tmp_path):
    alpha = aa_disc()
    path = write_image(tmp_path / "disc.png", np.dstack([np.full((H, W, 3), 0.3), alpha]), bits=16)
    c = read_contour(path, spacing=1.0)
    assert c.mask_source == "alpha"
    r = np.hypot(c.points_px[:, 0] - CX, c.points_px[:, 1] - CY)
    assert np.abs(r - R).max() < 0.1
    assert abs(np.sqrt(abs(signed_area(c.points_px)) / np.pi) - R) < 0.1
    assert abs(perimeter(c.points_px) - 2 * np.pi * R) < 0.5
    seg = np.linalg.norm(np.roll(c.points, -1, 0) - c.points, axis=1)
    assert seg.std() / seg.mean() < 0.01  # even spacing, including the closing segment
    assert signed_area(c.points) > 0  # CCW in stage space (y up)...
    assert signed_area(c.points_px) < 0  # ...which is CW in pixels (y down)
    assert np.argmax(c.points[:, 1]) == 0  # starts at the top
    assert c.mask.shape == (H, W) and c.resolution == (W, H)


def test_binary_rectangle_via_background_key_and_mask(tmp_path):
    img = np.ones((100, 140, 3), np.float32)
    img[20:70, 30:110] = [0.8, 0.1, 0.1]  # 80 x 50 px red rectangle on white, no alpha
    path = write_image(tmp_path / "rect.png", img)
    c = read_contour(path, n_points=400)
    assert c.mask_source == "backgroundKey" and len(c.points) == 400
    # Within 0.5 px of the true edges everywhere (the smoothed corners are slightly rounded).
    assert abs(abs(signed_area(c.points_px)) - 80 * 50) < 0.5 * 260
    lo, hi = c.points_px.min(0), c.points_px.max(0)
    np.testing.assert_allclose(lo, [30, 20], atol=0.5)
    np.testing.assert_allclose(hi, [110, 70], atol=0.5)
    mask = np.zeros((100, 140), np.float32)
    mask[20:70, 30:110] = 1
    mpath = write_image(tmp_path / "rect_mask.png", mask)
    cm = read_contour(path, mask=mpath, n_points=400)
    assert cm.mask_source == "mask" and cm.mask_path == str(mpath)
    assert abs(perimeter(cm.points_px) - 2 * (80 + 50)) < 0.05 * 260


def test_similarity_maps_bbox():
    pts = np.array([[10.0, 5.0], [30.0, 5.0], [30.0, 105.0], [10.0, 105.0]])
    box = np.array([[-0.3, 0.0], [0.5, 1.8]])
    M = similarity_to_bbox(pts, box)
    q = transform_points_2d(pts, M)
    assert q[:, 1].min() == pytest.approx(0.0)  # ground line: lowest pixel point (y = 105)
    assert q[:, 1].max() == pytest.approx(1.8)  # same height
    assert q[2, 1] == pytest.approx(0.0)
    assert 0.5 * (q[:, 0].min() + q[:, 0].max()) == pytest.approx(0.1)
    assert np.linalg.det(M[:2, :2]) < 0 and M[0, 0] == pytest.approx(-M[1, 1])  # similarity with a y flip


def test_contour_on_template_bbox(tmp_path):
    path = write_image(tmp_path / "disc.png", aa_disc())  # 1 channel: grey disc on black, keyed
    c = read_contour(path, template_bbox=[[-1, 0], [1, 2]])
    assert c.points[:, 1].min() == pytest.approx(0, abs=1e-9)
    assert c.points[:, 1].max() == pytest.approx(2, abs=1e-9)
    assert signed_area(c.points) > 0


@pytest.mark.parametrize("bits", [8, 16, 32, "half"])
@pytest.mark.parametrize("nch", [1, 2, 3, 4])
def test_bit_depths_and_channels_read_alike(tmp_path, bits, nch):
    rng = np.random.default_rng(1)
    a = rng.random((6, 9, nch)).astype(np.float32)
    ext = "exr" if bits in (32, "half") else "png" if bits == 8 else "tif"
    p = write_image(tmp_path / f"x.{ext}", a, bits=bits)
    got, info = read_image(p)
    assert got.shape == (6, 9, nch) and got.dtype == np.float32
    tol = {8: 0.5 / 255 + 1e-6, 16: 0.5 / 65535 + 1e-7, 32: 0.0, "half": 5e-4}[bits]
    assert np.abs(got - a).max() <= tol
    assert info.alpha_channel == (nch - 1 if nch in (2, 4) else None)


def test_straight_alpha_exact_round_trip(tmp_path):
    a = np.zeros((1, 256, 4), np.float32)
    a[0, :, :3] = 0.8
    a[0, :, 3] = np.arange(256) / 255
    got, _ = read_image(write_image(tmp_path / "a.png", a))
    # Premultiplying on read would lose the colour under low alpha.
    assert np.abs(got[0, 1:, :3] - np.round(0.8 * 255) / 255).max() < 1e-6


def test_extract_contour_takes_arrays(tmp_path):
    """The step reads no file: the arrays of an image give the contour its file gives."""
    pixels = np.dstack([np.full((H, W, 3), 0.3), aa_disc()]).astype(np.float32)
    path = write_image(tmp_path / "disc.png", pixels, bits=16)
    read, info = read_image(path)
    c = extract_contour(read, info, spacing=1.0)
    assert c.image_path == str(path) and c.mask_source == "alpha" and c.mask_path is None
    np.testing.assert_array_equal(c.points_px, read_contour(path, spacing=1.0).points_px)


def test_refusals(tmp_path):
    empty = tmp_path / "empty.png"
    empty.write_bytes(b"")
    with pytest.raises(ImageError, match="empty.png.*0 bytes"):
        read_contour(empty)
    text = tmp_path / "notes.png"
    text.write_text("hello, not a picture\n")
    with pytest.raises(ImageError, match="notes.png: cannot read"):
        read_contour(text)
    blank = write_image(tmp_path / "blank.png", np.ones((20, 30, 3)))
    with pytest.raises(ContourError, match="empty.*--mask"):
        read_contour(blank)
    full = write_image(tmp_path / "full.png", np.ones((20, 30)))
    with pytest.raises(ContourError, match="whole image is not a silhouette"):
        read_contour(blank, mask=full)
    small = write_image(tmp_path / "small.png", np.ones((10, 10)))
    with pytest.raises(ContourError, match="same size"):
        read_contour(blank, mask=small)


@pytest.mark.realdata
@pytest.mark.parametrize("name, min_iou", [("char1", 0.95), ("char2", 0.82), ("char5", 0.87)])
def test_real_drawings(realdata, name, min_iou):
    folder = realdata / "images" / name
    given = read_contour(folder / "texture.png", mask=folder / "mask.png")
    assert given.mask_source == "mask"
    keyed = read_contour(folder / "texture.png")
    assert keyed.mask_source == "backgroundKey"  # texture.png's alpha is fully opaque
    iou = (given.mask & keyed.mask).sum() / (given.mask | keyed.mask).sum()
    assert iou >= min_iou
    for c in (given, keyed):
        assert signed_area(c.points) > 0
        assert abs(abs(signed_area(c.points_px)) - c.mask.sum()) / c.mask.sum() < 0.03


@pytest.mark.realdata
def test_garlic_without_mask(realdata):
    c = read_contour(realdata / "images" / "garlic_nomask.png", spacing=4.0)
    from scipy import ndimage as ndi

    assert c.mask_source == "backgroundKey"
    assert ndi.label(c.mask)[1] == 1
    frac = c.mask.mean()
    assert 0.05 < frac < 0.4  # the garlic, not the sheet of paper (~70 %)
    border = np.concatenate([c.mask[0], c.mask[-1], c.mask[:, 0], c.mask[:, -1]])
    assert not border.any()
    assert signed_area(c.points) > 0


def test_distance_transform_morphology_equals_scipy_morphology():
    """The background key's erosions (city-block distance) and closing (Euclidean distances) are the
    iterated cross erosion and the closing by skimage's disk, pixel for pixel, on random masks."""
    from scipy import ndimage as ndi
    from skimage import morphology

    from charanim_usd.fit.contour import _close, _eroded

    rng = np.random.default_rng(2)
    for _ in range(25):
        h, w = (int(v) for v in rng.integers(3, 120, size=2))
        m = ndi.binary_opening(rng.random((h, w)) > rng.uniform(0.3, 0.8))
        n = int(rng.integers(1, 15))
        assert np.array_equal(_eroded(m, n), ndi.binary_erosion(m, iterations=n))
        r = int(rng.integers(1, 15))
        padded = np.pad(m, r + 1)
        want = ndi.binary_closing(padded, morphology.disk(r))[r + 1 : -r - 1, r + 1 : -r - 1] | m
        assert np.array_equal(_close(m, r), want)
