"""Atomic file writes: the one way charanim puts a file in place.

A writer gets a temporary path in the destination folder (same extension, so libraries that choose
the format from the name still do), writes it, and the file is renamed over the destination only when
the writer returns and the file is on disk: it is flushed (``fsync``, so a full disk is found now and
not at a later write-back) and must not be empty. A failure, an exception or a killed process never
leaves a partial file at the destination; an operating system refusal (full disk, no permission, a
read-only folder) becomes a :class:`~charanim_usd.errors.CharanimError` naming the file and the
reason. The file gets the permissions a plain ``open()`` would give it (``0o666`` less the umask),
not ``mkstemp``'s private ``0o600``.

Within :func:`atomic_group` the renames wait for the end of the block: a command writing several
files (a preview's sheet and GIF) leaves all of them new or all of them as they were.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from charanim_usd.errors import CharanimError

__all__ = ["atomic_path", "atomic_group", "atomic_write_text", "os_reason"]

#: the open :func:`atomic_group` blocks, innermost last: lists of (written temporary, destination)
_GROUPS: list = []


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
    if out.is_dir():
        raise CharanimError(f"{out}: is a folder; the {what} must be a file name")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{out.stem[:80]}.", suffix=f".tmp{out.suffix}", dir=folder)
    except OSError as exc:
        raise CharanimError(f"{out}: cannot write the {what}: {os_reason(exc)}") from None
    os.close(fd)
    tmp = Path(tmp)
    deferred = False
    try:
        yield tmp
        _flush(tmp, out, what)
        os.chmod(tmp, 0o666 & ~_umask())
        if _GROUPS:
            _GROUPS[-1].append((tmp, out, what))
            deferred = True
        else:
            os.replace(tmp, out)
    except OSError as exc:
        raise CharanimError(f"{out}: cannot write the {what}: {os_reason(exc)}") from None
    finally:
        if not deferred and tmp.exists():
            tmp.unlink()


@contextlib.contextmanager
def atomic_group():
    """Hold back the renames of every :func:`atomic_path` in the block until it succeeds.

    On success each written file replaces its destination (in the order written); when the block
    raises, every file written in it is removed and no destination changes.
    """
    pending: list = []
    _GROUPS.append(pending)
    try:
        yield
    except BaseException:
        _GROUPS.remove(pending)
        for tmp, _, _ in pending:
            with contextlib.suppress(OSError):
                tmp.unlink()
        raise
    _GROUPS.remove(pending)
    try:
        for tmp, out, what in pending:
            try:
                os.replace(tmp, out)
            except OSError as exc:
                raise CharanimError(f"{out}: cannot write the {what}: {os_reason(exc)}") from None
    finally:
        for tmp, _, _ in pending:
            with contextlib.suppress(OSError):
                if tmp.exists():
                    tmp.unlink()


def os_reason(exc: OSError) -> str:
    """What an operating system error says, without its path: 'No space left on device'."""
    return exc.strerror or str(exc) or type(exc).__name__


def _flush(tmp: Path, out: Path, what: str) -> None:
    """Put the written file on disk (a full disk fails here, not at write-back) and refuse an empty one."""
    fd = os.open(tmp, os.O_RDONLY)
    try:
        os.fsync(fd)
        size = os.fstat(fd).st_size
    finally:
        os.close(fd)
    if size == 0:
        raise CharanimError(f"{out}: the {what} was written empty (0 bytes); is the disk full?")


def atomic_write_text(out, text: str) -> Path:
    """Write text to ``out`` atomically; returns ``out`` as a Path."""
    with atomic_path(out) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(out)
