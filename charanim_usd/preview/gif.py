"""Animated GIFs of the preview and the checks on a picture's destination."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from charanim_usd.errors import ImageError
from charanim_usd.io.atomic import atomic_path
from charanim_usd.io.image import check_written_image

__all__ = ["check_writable", "gif_times", "write_gif"]


def check_writable(path: Path) -> None:
    """Raise when a picture cannot be written at ``path``.

    Raises
    ------
    ImageError
        ``path`` is a folder, or its folder does not exist or is not writable.
    """
    folder = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise ImageError(f"{path}: is a folder; give a file name for the picture")
    if not folder.is_dir():
        raise ImageError(f"{path}: the folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise ImageError(f"{path}: the folder {folder} is not writable")


def gif_times(times, tcps: float, max_fps: float, max_frames: int):
    """Time codes of a GIF of a motion and its frame rate.

    Every ``step`` time codes from the first sample to the last, ``step`` a whole number >= 1 so
    that the GIF plays at most ``max_fps`` and has at most ``max_frames`` frames.

    Parameters
    ----------
    times : sequence of float
        The motion's sorted time samples (only the first and last are used).
    tcps : float
        Time codes per second of the stage.
    max_fps : float
    max_frames : int

    Returns
    -------
    times : list of float
    fps : float
        Frames per second that play the motion at its speed.
    """
    t0, t1 = float(times[0]), float(times[-1])
    span = t1 - t0
    step = max(1, math.ceil(tcps / max_fps), math.ceil((span + 1) / max_frames))
    count = int(math.floor(span / step + 1e-9)) + 1
    return [t0 + k * step for k in range(count)], tcps / step


def write_gif(path, frames, fps: float) -> Path:
    """Write RGB frames as a looping animated GIF with OpenImageIO, atomically.

    Parameters
    ----------
    path : str or os.PathLike
    frames : sequence of ndarray (H, W, 3) float in [0, 1]
        All of one size.
    fps : float
        Frames per second (GIF stores delays in 1/100 s).

    Returns
    -------
    pathlib.Path

    Raises
    ------
    ImageError
        No frames, mixed sizes, the destination is not writable, or OpenImageIO fails to write
        (no partial file is left).
    """
    import OpenImageIO as oiio

    path = Path(path)
    frames = [np.asarray(f) for f in frames]
    if not frames:
        raise ImageError(f"{path}: no frames to write")
    h, w = frames[0].shape[:2]
    if any(f.shape[:2] != (h, w) for f in frames):
        raise ImageError(f"{path}: frames of different sizes")
    check_writable(path)
    num = max(1, int(round(float(fps) * 100)))
    specs = []
    for _ in frames:
        spec = oiio.ImageSpec(w, h, 3, oiio.UINT8)
        spec.attribute("FramesPerSecond", oiio.TypeRational, (num, 100))
        spec.attribute("oiio:LoopCount", 0)
        spec.attribute("gif:LoopCount", 0)
        specs.append(spec)
    with atomic_path(path, what="GIF") as tmp:
        out = oiio.ImageOutput.create("gif")
        if out is None or not out.open(str(tmp), specs):
            raise ImageError(
                f"{path}: cannot write a GIF: {oiio.geterror() or (out.geterror() if out else '')}"
            )
        for i, frame in enumerate(frames):
            if i and not out.open(str(tmp), specs[i], "AppendSubimage"):
                raise ImageError(f"{path}: cannot append frame {i}: {out.geterror()}")
            pixels = np.ascontiguousarray((np.clip(frame[:, :, :3], 0, 1) * 255 + 0.5).astype(np.uint8))
            if not out.write_image(pixels):
                raise ImageError(f"{path}: cannot write frame {i}: {out.geterror()}")
        if not out.close():
            raise ImageError(f"{path}: cannot write the GIF: {out.geterror() or 'full disk?'}")
        check_written_image(tmp, path, subimages=len(frames))
    return path
