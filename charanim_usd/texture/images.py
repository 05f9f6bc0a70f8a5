"""The drawing as the texture step takes it: colour channels, silhouette mask, transparency."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from charanim_usd.errors import ImageError

__all__ = ["image_and_mask", "rgb", "transparent_outside", "cell_means", "upsample"]


def image_and_mask(image, mask, what: str, dtype=None):
    """An image and its silhouette mask, checked against each other.

    Parameters
    ----------
    image : (H, W, C) or (H, W) array_like
    mask : (H, W) array_like
        Cast to bool.
    what : str
        Names the caller in error messages.
    dtype : numpy dtype, optional
        Of the returned image; default the image's own.

    Returns
    -------
    image : (H, W, C) ndarray
        A 2D image gets one channel.
    mask : (H, W) bool ndarray

    Raises
    ------
    ImageError
        A mask that does not match the image, or an empty mask.
    """
    img = np.asarray(image, dtype=dtype)
    if img.ndim == 2:
        img = img[:, :, None]
    mask = np.asarray(mask, dtype=bool)
    if img.ndim != 3 or mask.shape != img.shape[:2]:
        raise ImageError(f"{what}: mask shape {mask.shape} does not match image shape {img.shape}")
    if not mask.any():
        raise ImageError(f"{what}: the mask is empty")
    return img, mask


def rgb(pixels: np.ndarray) -> np.ndarray:
    """(H, W, C) -> (H, W, 3) float32: colour channels only (alpha dropped, grey repeated)."""
    if pixels.shape[2] >= 3:
        return np.ascontiguousarray(pixels[..., :3], dtype=np.float32)
    return np.ascontiguousarray(np.repeat(pixels[..., :1], 3, axis=2), dtype=np.float32)


def transparent_outside(mask: np.ndarray, alpha: np.ndarray, margin: int = 3) -> bool:
    """Whether a drawing is transparent well away from its character (an alpha-cut drawing).

    Parameters
    ----------
    mask : (H, W) bool
        The character's silhouette.
    alpha : (H, W) float
        The drawing's alpha channel, in [0, 1].
    margin : int
        Pixels beyond the silhouette (past its anti-aliased edge) that are not looked at.

    Returns
    -------
    bool
        More than 99 % of the pixels beyond the margin have alpha below 1/255: there is no
        background to put behind the character.
    """
    outside = ~ndimage.binary_dilation(mask, iterations=margin)
    return bool(outside.any() and float(np.mean(alpha[outside] < 1.0 / 255.0)) > 0.99)


def cell_means(a, f: int) -> np.ndarray:
    """The means of ``a``'s (H, W, ...) whole ``f`` x ``f`` cells: (H // f, W // f, ...) float, a
    remainder of rows or columns left out (a bool array gives each cell's share of True)."""
    a = np.asarray(a)
    h, w = a.shape[0] // f, a.shape[1] // f
    return a[: h * f, : w * f].reshape(h, f, w, f, *a.shape[2:]).mean(axis=(1, 3))


def upsample(small, shape):
    """A smaller image (h, w, C) back to ``shape`` (H, W) by bilinear interpolation between pixel
    centres (edges clamped): (H, W, C) float32."""
    h, w = shape[:2]
    sh, sw = small.shape[:2]

    def axis(n, m):
        c = np.clip((np.arange(n) + 0.5) * (m / n) - 0.5, 0, m - 1)
        i0 = np.floor(c).astype(np.int64)
        i1 = np.minimum(i0 + 1, m - 1)
        return i0, i1, (c - i0).astype(np.float32)

    y0, y1, fy = axis(h, sh)
    x0, x1, fx = axis(w, sw)
    s = np.asarray(small, dtype=np.float32)
    rows = s[:, x0] * (1 - fx)[None, :, None] + s[:, x1] * fx[None, :, None]  # (sh, W, C)
    out = rows[y0]
    out *= (1 - fy)[:, None, None]
    out += rows[y1] * fy[:, None, None]
    return out
