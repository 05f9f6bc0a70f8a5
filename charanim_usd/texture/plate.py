"""Background plate: the drawing with the character cut out and the hole filled from its surroundings.

The method cuts the character out of the image and inpaints where it was, so that the animated
character can play in front of its own drawing's background. The mask is dilated a few pixels (the
anti-aliased outline and pencil strokes around it belong to the character), then the hole is filled
with OpenImageIO's push-pull hole filling (``ImageBufAlgo.fillholes_pushpull``: a pyramid of
alpha-weighted downsamplings, pulled back up; Gortler et al. 1996's push-pull), on a grid of at most
:data:`FILL_PX` pixels a side (:func:`fill_holes`). scikit-image's
biharmonic inpainting (``method="biharmonic"``) is offered for comparison; ``bench/bench_texture.py``
measures both (time, and error on a hole cut in known background).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from charanim_usd.errors import ImageError
from charanim_usd.texture.images import image_and_mask

__all__ = ["make_plate", "hole_mask", "fill_holes", "pushpull_fill"]

#: Longest side, in pixels, of the grid :func:`fill_holes` fills on: a larger image is filled on the
#: means of square cells of its pixels (a cell known when all its pixels are) and the fill scaled
#: back bilinearly. A push-pull fill is smooth, so a 12-megapixel photograph's holes come out alike
#: at 36 times less cost.
FILL_PX = 768


def hole_mask(mask: np.ndarray, dilate: int = 3) -> np.ndarray:
    """The character's mask (H, W) bool dilated by ``dilate`` pixels (8-connected): the plate's hole."""
    mask = np.asarray(mask, dtype=bool)
    if dilate <= 0:
        return mask.copy()
    return ndimage.binary_dilation(mask, structure=np.ones((3, 3), bool), iterations=int(dilate))


def make_plate(image: np.ndarray, mask: np.ndarray, dilate: int = 3, method: str = "pushpull") -> np.ndarray:
    """The image with the character removed and the hole filled from around it.

    Parameters
    ----------
    image : (H, W, C) float
        The drawing (values in [0, 1]); an alpha channel, if any, is filled like the colours.
    mask : (H, W) bool
        The character's silhouette.
    dilate : int
        Pixels the mask is grown by before filling.
    method : {"pushpull", "biharmonic"}
        OpenImageIO push-pull (fast, smooth) or scikit-image biharmonic inpainting.

    Returns
    -------
    (H, W, C) float32
        Equal to ``image`` outside the dilated mask; filled inside.

    Raises
    ------
    ImageError
        A mask that does not match the image, an empty mask, or a mask (dilated) covering the whole
        image (nothing to fill from).
    """
    img, mask = image_and_mask(image, mask, "plate", dtype=np.float32)
    hole = hole_mask(mask, dilate)
    if hole.all():
        raise ImageError("plate: the (dilated) mask covers the whole image; no background to fill from")
    if method == "pushpull":
        filled = fill_holes(img, hole)
    elif method == "biharmonic":
        from skimage.restoration import inpaint_biharmonic

        filled = inpaint_biharmonic(img.astype(np.float64), hole, channel_axis=-1).astype(np.float32)
    else:
        raise ImageError(f"plate: unknown method {method!r} (pushpull or biharmonic)")
    lo = img[~hole].min(axis=0)
    hi = img[~hole].max(axis=0)
    plate = img.copy()
    plate[hole] = np.clip(filled[hole], lo, hi)
    return plate


def fill_holes(img: np.ndarray, hole: np.ndarray, work_px: int = FILL_PX) -> np.ndarray:
    """``img`` (H, W, C) with ``hole`` (H, W) bool push-pull filled from the pixels outside it, on a
    grid of at most ``work_px`` pixels a side (:data:`FILL_PX`).

    Returns (H, W, C) float32, equal to ``img`` outside the hole. Where the image is larger, it is
    averaged over cells of ``f x f`` pixels (``f = ceil(longest side / work_px)``; the image padded
    by its edge to whole cells), a cell is known when none of its pixels is in the hole, the cells
    are filled by :func:`pushpull_fill` and the fill is scaled back by bilinear interpolation
    (:func:`charanim_usd.texture.images.upsample`) into the hole's pixels. When no cell is known
    (a hole through every cell) the image is filled at its own size.
    """
    from charanim_usd.texture.images import cell_means, upsample

    img = np.asarray(img, dtype=np.float32)
    hole = np.asarray(hole, dtype=bool)
    h, w = hole.shape
    f = max(1, int(np.ceil(max(h, w) / float(work_px))))
    filled = None
    if f > 1:
        pad = ((0, -h % f), (0, -w % f))
        cells = cell_means(np.pad(hole, pad, mode="edge"), f) > 0  # any pixel in the hole
        if not cells.all():
            small = cell_means(np.pad(img, pad + ((0, 0),), mode="edge"), f)
            filled = upsample(pushpull_fill(small, cells), (h + pad[0][1], w + pad[1][1]))[:h, :w]
    if filled is None:
        filled = pushpull_fill(img, hole)
    out = img.copy()
    out[hole] = filled[hole]
    return out


def pushpull_fill(img: np.ndarray, hole: np.ndarray) -> np.ndarray:
    """Fill ``hole`` (H, W) bool of ``img`` (H, W, C) float from the pixels around it.

    OpenImageIO's push-pull hole filling (``ImageBufAlgo.fillholes_pushpull``) on the colours
    weighted by ``~hole``. Returns (H, W, C) float32; pixels outside the hole come back equal to
    ``img`` up to float rounding (callers that need them exact copy them back).
    """
    import OpenImageIO as oiio

    from charanim_usd.limits import reserve_memory

    h, w, c = img.shape
    reserve_memory(6 * h * w * (c + 1) * 4)  # with its pyramid and copies: measured 5.4x the RGBA image
    rgba = np.empty((h, w, c + 1), dtype=np.float32)
    keep = (~hole).astype(np.float32)[:, :, None]
    rgba[:, :, :c] = img * keep  # push-pull expects associated (premultiplied) colours
    rgba[:, :, c] = keep[:, :, 0]
    spec = oiio.ImageSpec(w, h, c + 1, oiio.FLOAT)
    spec.alpha_channel = c
    src = oiio.ImageBuf(spec)
    src.set_pixels(oiio.ROI(0, w, 0, h, 0, 1, 0, c + 1), rgba)
    dst = oiio.ImageBuf()
    if not oiio.ImageBufAlgo.fillholes_pushpull(dst, src):
        raise ImageError(f"plate: hole filling failed: {oiio.geterror()}")
    out = dst.get_pixels(oiio.FLOAT)
    alpha = np.maximum(out[:, :, c : c + 1], 1e-12)
    return out[:, :, :c] / alpha
