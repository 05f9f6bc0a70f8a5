"""Output folders that change all at once: a scratch folder, then one swap.

``charanim run`` writes everything into a scratch folder beside the output folder
(:func:`scratch_folder`) and, when all of it is written and checked, puts it in place with
:func:`replace_folder`: the complete new folder is exchanged with the old one in one atomic
``renameat2(RENAME_EXCHANGE)`` (Linux), so at every instant the output folder's name holds either the
complete old result or the complete new one, never a mix. The old folder is removed only after the
exchange. Where the exchange is not available the old folder is first renamed aside and the new one
renamed in; a kill between the two renames leaves the old folder aside, which the next run puts back.

Files of the old folder that the new run does not write (a user's notes, another motion's files)
are carried into the new folder first, as hard links (copies across file systems), so nothing that
was there is lost.

The scratch folder is removed when the run fails, is interrupted (SIGINT) or terminated (SIGTERM);
after a ``kill -9`` it stays, and the next run for the same output folder removes it (and says so)
once the process that made it is gone. Scratch names are ``.<folder>.run-<pid>-<random>``, folders
put aside ``.<folder>.old-<pid>-<random>``.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import logging
import os
import re
import shutil
import signal
import tempfile
import threading
from pathlib import Path

from charanim_usd.errors import CharanimError
from charanim_usd.io.atomic import os_reason

__all__ = ["scratch_folder", "replace_folder", "sweep", "exchange"]

log = logging.getLogger(__name__)

_AT_FDCWD = -100
_RENAME_EXCHANGE = 2


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _pattern(out_dir: Path) -> re.Pattern:
    return re.compile(rf"\.{re.escape(out_dir.name)}\.(run|old)-(\d+)-[A-Za-z0-9_]+$")


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def sweep(out_dir) -> list:
    """Remove what killed runs left beside ``out_dir``; put back an old result left aside.

    Scratch folders (``.<name>.run-<pid>-*``) of processes that no longer run are removed; a folder put
    aside (``.<name>.old-*``) is renamed back to ``out_dir`` when ``out_dir`` is missing (a kill
    between the two renames of the fallback swap), else removed. Each is logged (a warning).

    Returns
    -------
    list of pathlib.Path
        The folders removed or restored.
    """
    out_dir = Path(out_dir)
    parent = out_dir.resolve().parent
    pattern = _pattern(out_dir)
    done = []
    try:
        entries = sorted(parent.iterdir())
    except OSError:
        return done
    for entry in entries:
        m = pattern.match(entry.name)
        if not m or not entry.is_dir() or _alive(int(m.group(2))):
            continue
        if m.group(1) == "old" and not out_dir.exists():
            os.rename(entry, out_dir)
            log.warning(
                "%s: put back the previous result a killed run had left aside (%s)", out_dir, entry.name
            )
        else:
            shutil.rmtree(entry, ignore_errors=True)
            log.warning("%s: removed %s, left by a killed run", out_dir, entry.name)
        done.append(entry)
    return done


@contextlib.contextmanager
def _terminate_as_interrupt():
    """SIGTERM raises KeyboardInterrupt (as SIGINT does) while the block runs, so cleanup runs."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    old = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


@contextlib.contextmanager
def scratch_folder(out_dir):
    """A new scratch folder beside ``out_dir`` (same parent, so relative paths stay right), removed
    when the block ends however it ends (also on SIGINT and SIGTERM).

    Stale scratch folders of killed runs are swept first (:func:`sweep`).

    Yields
    ------
    pathlib.Path
    """
    out_dir = Path(out_dir)
    sweep(out_dir)
    parent = out_dir.resolve().parent
    with _terminate_as_interrupt():
        try:
            scratch = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.run-{os.getpid()}-", dir=parent))
        except OSError as exc:
            raise CharanimError(f"{out_dir}: cannot write in {parent}: {os_reason(exc)}") from None
        try:
            yield scratch
        finally:
            shutil.rmtree(scratch, ignore_errors=True)


def exchange(a, b) -> bool:
    """Swap two paths atomically (Linux ``renameat2(RENAME_EXCHANGE)``); False where unsupported."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _carry_over(old: Path, new: Path) -> None:
    """Hard-link (or copy) into ``new`` every entry of ``old`` that ``new`` does not have."""

    def link(src, dst):
        try:
            os.link(src, dst, follow_symlinks=False)
        except OSError:
            shutil.copy2(src, dst, follow_symlinks=False)

    for entry in old.iterdir():
        target = new / entry.name
        if target.exists() or target.is_symlink():
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.copytree(entry, target, symlinks=True, copy_function=link)
        else:
            link(entry, target)
    shutil.copystat(old, new)


def replace_folder(new, out_dir) -> None:
    """Put the complete folder ``new`` in place of ``out_dir`` in one step (see the module's docstring).

    Parameters
    ----------
    new : path-like
        The complete new result; a sibling of ``out_dir`` (same file system). It is gone afterwards.
    out_dir : path-like
        The output folder; created when missing, else replaced as a whole (entries ``new`` lacks are
        carried over).

    Raises
    ------
    CharanimError
        The file system refused (permissions, full disk); ``out_dir`` is then as it was.
    """
    new, out_dir = Path(new), Path(out_dir)
    try:
        if not out_dir.exists():
            os.chmod(new, 0o777 & ~_umask())  # a plain mkdir's mode, not mkdtemp's private one
            os.rename(new, out_dir)
            return
        _carry_over(out_dir, new)
        if exchange(new, out_dir):
            shutil.rmtree(new, ignore_errors=True)  # now the old result
            return
        aside = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.old-{os.getpid()}-", dir=new.parent))
        os.rmdir(aside)
        os.rename(out_dir, aside)
        os.rename(new, out_dir)
        shutil.rmtree(aside, ignore_errors=True)
    except OSError as exc:
        raise CharanimError(f"{out_dir}: cannot put the result in place: {os_reason(exc)}") from None
