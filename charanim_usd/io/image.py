"""Reading and writing images with OpenImageIO, as float arrays in [0, 1].

Every format OpenImageIO reads (PNG, JPEG, TIFF, EXR...) at any bit depth (8, 16 bit, half, float)
with 1 to 4 channels comes back as an ``(H, W, C)`` float32 array. Straight (unassociated) alpha is
read exactly: the read config sets ``oiio:UnassociatedAlpha=1`` so that OpenImageIO does not
premultiply colour by alpha.

Drawings bigger than the working resolution (the :data:`~charanim_usd.limits.MAX_WORK_PIXELS` limit,
16 MP by default) are read downscaled by the smallest integer factor ``f`` that brings them within it:
each working pixel is the mean of an ``f`` x ``f`` block (colour weighted by alpha), read a band of
scanlines at a time, so a 100 MP file never exists in memory at full resolution. Every step that
reads the drawing through :func:`read_image` (the fit, the texture bake, the editor) then works in
the same pixel grid; :attr:`ImageInfo.scale` is ``f`` (a pixel position in the file is ``f`` times
the working one), and files' pixel positions (annotations, ``contour_px``) are divided by it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import OpenImageIO as oiio

from charanim_usd.io.atomic import atomic_path
from charanim_usd.io.guard import check_input_file
from charanim_usd.errors import CharanimError, ImageError
from charanim_usd.limits import MAX_IMAGE_PIXELS, MAX_WORK_PIXELS, grant_memory, limit

__all__ = [
    "ImageInfo",
    "read_image",
    "read_mask",
    "read_image_size",
    "working_scale",
    "write_image",
    "check_written_image",
]


@dataclass(frozen=True)
class ImageInfo:
    """What :func:`read_image` learned about a file besides its pixels.

    Attributes
    ----------
    path : str
        The file read.
    width, height : int
        Resolution in pixels of the array read (the working resolution: the file's divided by ``scale``).
    channel_names : tuple of str
        One name per channel, as the file names them (e.g. ``('R', 'G', 'B', 'A')``, ``('Y',)``).
    alpha_channel : int or None
        Index of the alpha channel, or None when the image has none.
    format : str
        OpenImageIO's name of the file format (``'png'``, ``'openexr'``...).
    pixel_type : str
        The stored pixel data type (``'uint8'``, ``'uint16'``, ``'half'``, ``'float'``...).
    scale : int
        File pixels per working pixel along each axis (1 unless the file is past the working
        resolution, :func:`working_scale`).
    """

    path: str
    width: int
    height: int
    channel_names: tuple
    alpha_channel: int | None
    format: str
    pixel_type: str
    scale: int = 1


def _oiio_reason(default: str) -> str:
    msg = oiio.geterror()
    return msg.strip() if msg else default


def _check_file(path) -> str:
    """The path as str, or an ImageError for a folder, a missing file, a FIFO or device, or an empty file."""
    path = str(path)
    try:
        check_input_file(path, "image")
    except CharanimError as exc:
        raise ImageError(str(exc)) from None
    if os.path.getsize(path) == 0:
        raise ImageError(f"{path}: the file is empty (0 bytes), not an image")
    return path


def _open(path: str, config=None):
    """An ImageInput on ``path``, or an ImageError with OpenImageIO's reason."""
    inp = oiio.ImageInput.open(path) if config is None else oiio.ImageInput.open(path, config)
    if inp is None:
        reason = (_oiio_reason("").splitlines() or [""])[0][:200]
        raise ImageError(f"{path}: cannot read the image: {reason or 'not a format OpenImageIO reads'}")
    return inp


def _pending_error(inp) -> str:
    """The error a reader recorded while still returning pixels (a truncated JPEG is read to the
    end, the missing part filled in), or an empty string."""
    flag = getattr(inp, "has_error", False)
    if callable(flag):
        flag = flag()
    return (inp.geterror() or "the file is truncated or corrupt") if flag else ""


def _check_pixels(path: str, spec) -> None:
    """Refuse, from the header, an image bigger than the :data:`~charanim_usd.limits.MAX_IMAGE_PIXELS` limit."""
    top = int(limit(MAX_IMAGE_PIXELS))
    if int(spec.width) * int(spec.height) > top:
        raise ImageError(
            f"{path}: {spec.width}x{spec.height} pixels is more than the limit of {top / 1e6:g} MP "
            f"(set CHARANIM_{MAX_IMAGE_PIXELS} to raise it)"
        )


def working_scale(width: int, height: int) -> int:
    """The smallest integer factor ``f`` with ``(width // f) * (height // f)`` within the
    :data:`~charanim_usd.limits.MAX_WORK_PIXELS` limit (1 for every image within it)."""
    top = max(int(limit(MAX_WORK_PIXELS)), 1)
    f = 1
    while (int(width) // f) * (int(height) // f) > top:
        f += 1
    return f


def _read_downscaled(inp, path: str, spec, f: int) -> np.ndarray:
    """The image's mean over ``f`` x ``f`` blocks, ``(H // f, W // f, C)`` float32, read in bands of
    scanlines (about 32 MB each); the last ``W % f`` columns and ``H % f`` rows are left out. Colour
    is averaged weighted by alpha (so a transparent pixel's colour does not bleed into its block)."""
    width, height, nch = spec.width, spec.height, spec.nchannels
    ow, oh = width // f, height // f
    alpha = spec.alpha_channel if 0 <= spec.alpha_channel < nch else None
    out = np.empty((oh, ow, nch), dtype=np.float32)
    rows = max(1, (32 * 2**20) // max(1, width * nch * 4 * f))
    floating = spec.format.basetype in (oiio.FLOAT, oiio.HALF, oiio.DOUBLE)
    for r0 in range(0, oh, rows):
        r1 = min(oh, r0 + rows)
        band = inp.read_scanlines(0, 0, r0 * f, r1 * f, 0, 0, nch, "float")
        reason = _pending_error(inp)
        if band is None or reason:
            reason = reason or _oiio_reason(inp.geterror() or "the file is truncated or corrupt")
            raise ImageError(f"{path}: cannot read the pixels: {(reason.splitlines() or [''])[0][:200]}")
        band = np.asarray(band, dtype=np.float32).reshape(r1 * f - r0 * f, width, nch)[:, : ow * f]
        if floating:
            band = np.clip(np.nan_to_num(band, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
        if alpha is None:
            out[r0:r1] = _block_mean(band, f)
            continue
        a = band[..., alpha : alpha + 1]
        mean_a = _block_mean(a, f)
        weighted = _block_mean(band * a, f) / np.maximum(mean_a, 1e-12)
        out[r0:r1] = np.where(mean_a > 0, weighted, _block_mean(band, f))
        out[r0:r1, :, alpha] = mean_a[..., 0]
    return out


def _block_mean(band: np.ndarray, f: int) -> np.ndarray:
    """``(R * f, W * f, C)`` -> ``(R, W, C)`` means of ``f`` x ``f`` blocks, as sums of strided slices
    (several times faster than ``mean`` over the axes of a 5-D reshape)."""
    rows, cols = band.shape[0] // f, band.shape[1] // f
    acc = band[0::f].astype(np.float32, copy=True)
    for k in range(1, f):
        acc += band[k::f]
    out = acc[:, 0::f].copy()
    for k in range(1, f):
        out += acc[:, k::f]
    out *= 1.0 / (f * f)
    return out[:rows, :cols]


def read_image(path) -> tuple[np.ndarray, ImageInfo]:
    """Read an image file as float32 pixels in [0, 1].

    Parameters
    ----------
    path : str or os.PathLike
        Any file OpenImageIO reads. Only the first subimage and MIP level is read.

    Returns
    -------
    pixels : (H, W, C) float32 ndarray
        Values in [0, 1] (float images are clipped; NaN becomes 0). Alpha is straight (not premultiplied).
        At the working resolution: the file's, downscaled by :func:`working_scale` when past it.
    info : ImageInfo
        Channel names, which channel is alpha, resolution, format and scale.

    Raises
    ------
    ImageError
        The file does not exist, is empty, is not an image OpenImageIO can read (the message gives
        OpenImageIO's reason), or has zero width or height.
    """
    path = _check_file(path)
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    inp = _open(path, config)
    try:
        spec = inp.spec()
        width, height, nch = spec.width, spec.height, spec.nchannels
        if width <= 0 or height <= 0 or nch <= 0:
            raise ImageError(f"{path}: the image is empty ({width}x{height} pixels, {nch} channels)")
        _check_pixels(path, spec)
        scale = working_scale(width, height)
        try:
            if scale > 1:
                pixels = _read_downscaled(inp, path, spec, scale)
                width, height = width // scale, height // scale
            else:
                pixels = inp.read_image(0, 0, 0, nch, "float")
        except MemoryError:
            raise ImageError(f"{path}: out of memory reading {width}x{height} pixels") from None
        reason = (
            "" if pixels is not None else _oiio_reason(inp.geterror() or "the file is truncated or corrupt")
        )
        reason = reason or _pending_error(inp)
        if reason:
            raise ImageError(f"{path}: cannot read the pixels: {(reason.splitlines() or [''])[0][:200]}")
        info = ImageInfo(
            path=path,
            width=width,
            height=height,
            channel_names=tuple(spec.channelnames),
            alpha_channel=spec.alpha_channel if 0 <= spec.alpha_channel < nch else None,
            format=inp.format_name(),
            pixel_type=str(spec.format),
            scale=scale,
        )
    finally:
        inp.close()
    pixels = np.asarray(pixels, dtype=np.float32).reshape(height, width, nch)
    grant_memory(pixels=width * height)  # read and checked: the ceiling follows the work it is
    if scale == 1 and spec.format.basetype in (oiio.FLOAT, oiio.HALF, oiio.DOUBLE):  # integers: in [0, 1]
        np.nan_to_num(pixels, copy=False, nan=0.0, posinf=1.0, neginf=0.0)
        np.clip(pixels, 0.0, 1.0, out=pixels)
    return pixels, info


def read_mask(path) -> np.ndarray:
    """Read a silhouette mask image as one soft channel.

    Parameters
    ----------
    path : str or os.PathLike
        Any image :func:`read_image` reads; > 0.5 is character.

    Returns
    -------
    (H, W) float32 ndarray
        The alpha channel when the file has one that varies, otherwise the first channel.

    Raises
    ------
    ImageError
        As :func:`read_image`.
    """
    pixels, info = read_image(path)
    ch = info.alpha_channel if info.alpha_channel is not None and pixels.shape[2] > 1 else 0
    soft = pixels[..., ch]
    if info.alpha_channel is not None and np.ptp(soft) == 0:
        soft = pixels[..., 0]
    return soft.astype(np.float32)


_TYPES = {8: oiio.UINT8, 16: oiio.UINT16, 32: oiio.FLOAT, "half": oiio.HALF}


def read_image_size(path, working: bool = False) -> tuple[int, int]:
    """Width and height of an image, from its header only (``working``: of the array
    :func:`read_image` returns, the file's divided by :func:`working_scale`).

    Raises
    ------
    ImageError
        As :func:`read_image`, for a missing, empty or unreadable file.
    """
    path = _check_file(path)
    inp = _open(path)
    spec = inp.spec()
    inp.close()
    if spec.width <= 0 or spec.height <= 0:
        raise ImageError(f"{path}: the image is {spec.width}x{spec.height} pixels (zero-sized)")
    _check_pixels(path, spec)
    if working:
        f = working_scale(spec.width, spec.height)
        return int(spec.width) // f, int(spec.height) // f
    return int(spec.width), int(spec.height)


def check_written_image(tmp, shown, subimages: int = 1) -> None:
    """Read a just-written image file back, every subimage: a full disk or a file size limit can leave
    a truncated file that OpenImageIO's writer reported as written.

    Raises
    ------
    ImageError
        Naming ``shown`` (the destination) and the reader's reason.
    """
    inp = oiio.ImageInput.open(str(tmp))
    ok = inp is not None
    reason = "" if ok else _oiio_reason("")
    try:
        for k in range(subimages if ok else 0):
            if k and not inp.seek_subimage(k, 0):
                ok, reason = False, inp.geterror() or f"subimage {k} missing"
                break
            spec = inp.spec()
            if inp.read_image(k, 0, 0, spec.nchannels, "uint8") is None:
                ok, reason = False, inp.geterror()
                break
    finally:
        if inp is not None:
            inp.close()
    if not ok:
        first = (reason.splitlines() or ["unreadable"])[0][:160]
        raise ImageError(f"{shown}: the written file does not read back ({first}); is the disk full?")


def write_image(path, pixels, *, bits=8, channel_names=None, alpha_channel=None, attributes=None) -> Path:
    """Write an array as an image file, atomically (temporary file in the destination folder, then rename).

    Parameters
    ----------
    path : str or os.PathLike
        Destination; the extension picks the format (8-bit PNG by default).
    pixels : (H, W) or (H, W, C) array
        Float values in [0, 1] (clipped), bool (False -> 0, True -> 1) or uint8/uint16 (scaled to [0, 1]).
    bits : {8, 16, 32, 'half'}
        Stored data type: 8 or 16-bit unsigned, 32-bit float or half float.
    channel_names : sequence of str, optional
        Defaults to Y, YA, RGB, RGBA by channel count.
    alpha_channel : int, optional
        Index of alpha; defaults to the last channel for 2 or 4 channels. Alpha is written straight.
    attributes : dict, optional
        Extra OpenImageIO spec attributes (e.g. ``{'png:compressionLevel': 1}``).

    Returns
    -------
    pathlib.Path
        The written file.

    Raises
    ------
    ImageError
        Bad array shape or bit depth, or OpenImageIO failed to write (the partial file is removed).
    """
    path = Path(path)
    arr = np.asarray(pixels)
    if arr.ndim == 2:
        arr = arr[:, :, None]
    if arr.ndim != 3 or not 1 <= arr.shape[2] <= 4 or arr.shape[0] == 0 or arr.shape[1] == 0:
        raise ImageError(
            f"{path}: cannot write an array of shape {np.shape(pixels)} as an image "
            "(expected (H, W) or (H, W, C) with 1-4 channels)"
        )
    if bits not in _TYPES:
        raise ImageError(f"{path}: unsupported bit depth {bits!r} (use 8, 16, 32 or 'half')")
    if arr.dtype == bool:
        arr = arr.astype(np.float32)
    elif np.issubdtype(arr.dtype, np.integer):
        arr = arr.astype(np.float32) / float(np.iinfo(arr.dtype).max)
    arr = np.clip(np.nan_to_num(arr.astype(np.float32)), 0.0, 1.0)
    h, w, nch = arr.shape
    spec = oiio.ImageSpec(w, h, nch, _TYPES[bits])
    names = (
        list(channel_names)
        if channel_names
        else [["Y"], ["Y", "A"], ["R", "G", "B"], ["R", "G", "B", "A"]][nch - 1]
    )
    if len(names) != nch:
        raise ImageError(f"{path}: {len(names)} channel names for {nch} channels")
    spec.channelnames = tuple(names)
    if alpha_channel is None and nch in (2, 4):
        alpha_channel = nch - 1
    spec.alpha_channel = -1 if alpha_channel is None else int(alpha_channel)
    spec.attribute("oiio:UnassociatedAlpha", 1)
    for key, value in (attributes or {}).items():
        spec.attribute(key, value)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise ImageError(f"{path}: image folder {folder} does not exist")
    with atomic_path(path, what="image") as tmp:
        out = oiio.ImageOutput.create(str(path))
        if out is None:
            raise ImageError(f"{path}: cannot write this format: {_oiio_reason('no OpenImageIO writer')}")
        if not out.open(str(tmp), spec):
            raise ImageError(f"{path}: cannot open for writing: {out.geterror() or _oiio_reason('unknown')}")
        ok = out.write_image(np.ascontiguousarray(arr))
        err = out.geterror() if not ok else ""
        ok = out.close() and ok
        err = err or (out.geterror() if not ok else "")
        if not ok:
            raise ImageError(f"{path}: writing failed: {err or _oiio_reason('unknown')}")
        check_written_image(tmp, path)
    return path
