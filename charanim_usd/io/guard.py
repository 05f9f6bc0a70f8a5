"""The output guard: no command ever writes over one of its inputs.

Every command checks, before any work, each file it will write (primary and secondary outputs:
``-o``, ``--report``, ``--junit``, ``--gif``, texture files, the files of a ``run`` folder) against
every file it reads (for USD stages, every layer and asset they compose:
:func:`charanim_usd.usd.guard.guard_stage_outputs` adds those). An output is refused when it is
an input (same path after resolving links, or the same file under another name: a hard link), when
two outputs are one file, or when it is a folder. Names that become file names (``run --name``, the
names of a batch manifest) must be single path components.

Inputs are refused when they are not regular files: a FIFO or a device (``/dev/zero``) would hang
or never end.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from charanim_usd.errors import CharanimError

__all__ = ["check_name", "check_input_file", "guard_outputs", "same_file", "inside"]

#: longest name accepted for a file stem (``--name``, manifest names)
MAX_NAME = 200


def _show(text, limit: int = 60) -> str:
    """A value for a message: repr, cut to ``limit`` characters."""
    r = repr(str(text))
    return r if len(r) <= limit else r[: limit - 4] + "...'"


def check_name(name, what: str = "name") -> str:
    """``name`` if it is usable as one file or folder name, else a :class:`CharanimError`.

    A single path component: not empty, no ``/`` or ``\\``, not ``.`` or ``..``, no control
    characters, at most :data:`MAX_NAME` characters, not starting with ``-`` or ``.``.
    """
    text = str(name)
    problem = None
    if not text:
        problem = "is empty"
    elif len(text) > MAX_NAME:
        problem = f"is {len(text)} characters long (at most {MAX_NAME})"
    elif "/" in text or "\\" in text:
        problem = "holds a path separator; give a single file name"
    elif text in (".", "..") or text.startswith("."):
        problem = "starts with '.'; give a plain file name"
    elif text.startswith("-"):
        problem = "starts with '-'"
    elif any(ord(c) < 32 or ord(c) == 127 for c in text):
        problem = "holds a control character (newline, tab...)"
    if problem:
        raise CharanimError(f"{what} {_show(text)} {problem}")
    return text


def check_input_file(path, what: str = "input") -> Path:
    """``path`` as a Path if it is an existing regular file (links followed).

    Raises
    ------
    CharanimError
        Missing, a folder, or not a regular file (FIFO, device, socket): those would hang or never end.
    """
    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise CharanimError(f"{_short(p)}: no such {what} file") from None
    except OSError as exc:
        raise CharanimError(f"{_short(p)}: cannot read the {what}: {exc.strerror or exc}") from None
    if stat.S_ISDIR(st.st_mode):
        raise CharanimError(f"{_short(p)}: is a folder, not a {what} file")
    if not stat.S_ISREG(st.st_mode):
        kind = "a FIFO" if stat.S_ISFIFO(st.st_mode) else "a device or socket"
        raise CharanimError(f"{_short(p)}: is {kind}, not a regular {what} file")
    return p


def _short(path, limit: int = 160) -> str:
    text = str(path)
    if len(text) > limit or any(ord(c) < 32 for c in text):
        return _show(text, limit)
    return text


def same_file(a, b) -> bool:
    """Whether two paths are one file: the same path once resolved, or the same inode."""
    a, b = Path(a), Path(b)
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def inside(path, folder) -> bool:
    """Whether ``path`` (resolved) is ``folder`` or anywhere below it."""
    p, f = os.path.realpath(path), os.path.realpath(folder)
    return p == f or p.startswith(f.rstrip(os.sep) + os.sep)


def guard_outputs(outputs, inputs) -> None:
    """Refuse, before any work, outputs that would overwrite an input or each other.

    Parameters
    ----------
    outputs : sequence of (str, path-like or None)
        ``(role, path)``: how the message names it (``"-o"``, ``"--report"``...) and the file the
        command will write; None entries are skipped.
    inputs : iterable of path-like
        Every file the command reads (for stages: their layers and assets too).

    Raises
    ------
    CharanimError
        ``OUT: --report would overwrite the input IN``, two outputs that are one file, or an
        output that is an existing folder, FIFO or device.
    """
    inputs = [Path(i) for i in inputs if i is not None]
    seen: list = []
    for role, out in outputs:
        if out is None:
            continue
        out = Path(out)
        if out.is_dir():
            raise CharanimError(f"{_short(out)}: {role} names a folder; give a file name")
        try:
            mode = os.stat(out).st_mode
        except OSError:
            mode = None
        if mode is not None and not stat.S_ISREG(mode):
            kind = "a FIFO" if stat.S_ISFIFO(mode) else "a device or socket"
            raise CharanimError(f"{_short(out)}: {role} is {kind}, not a regular file")
        if str(out.name) and any(ord(c) < 32 for c in out.name):
            raise CharanimError(f"{_short(out)}: {role} holds a control character")
        for src in inputs:
            if same_file(out, src):
                what = "is" if os.path.realpath(out) == os.path.realpath(src) else "is a link to"
                raise CharanimError(
                    f"{_short(out)}: {role} {what} the input {_short(src)}; refusing to overwrite an input"
                )
        for other_role, other in seen:
            if same_file(out, other):
                raise CharanimError(f"{_short(out)}: given as both {other_role} and {role}")
        seen.append((role, out))
