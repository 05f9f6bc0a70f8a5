"""Atomic file writes: the one way charanim puts a file in place.

A writer gets a temporary path in the destination folder (same extension, so libraries that choose
the format from the name still do), writes it, and the file is renamed over the destination only when
the writer returns. A failure, an exception or a killed process never leaves a partial file at the
destination. The file gets the permissions a plain ``open()`` would give it (``0o666`` less the umask),
not ``mkstemp``'s private ``0o600``.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from charanim_usd.errors import CharanimError

__all__ = ["atomic_path", "atomic_write_text"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(out, *, what: str = "output"):
    """Yield a temporary path beside ``out``; rename it to ``out`` if the block succeeds.

    Parameters
    ----------
    out : path-like
        The destination.
    what : str
        Names the file's role in the error message.

    Yields
    ------
    pathlib.Path
        Where to write. It exists (empty) when yielded; the block must (re)write it.

    Raises
    ------
    CharanimError
        The destination folder does not exist.
    """
    out = Path(out)
    folder = out.parent if str(out.parent) else Path(".")
    if not folder.is_dir():
        raise CharanimError(f"{out}: {what} folder {folder} does not exist")
    fd, tmp = tempfile.mkstemp(prefix=f".{out.stem}.", suffix=f".tmp{out.suffix}", dir=folder)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            tmp.unlink()


def atomic_write_text(out, text: str) -> Path:
    """Write text to ``out`` atomically; returns ``out`` as a Path."""
    with atomic_path(out) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(out)
