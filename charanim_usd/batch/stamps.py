"""Stamps: what makes a batch idempotent and resumable.

Every task has a key (:func:`task_key`): a SHA-256 of its kind, the charanim version, its options, the
contents of its input files (for the template, also of the layers and assets it composes), the
relative paths from its output to them (a layer stores those), and its dependencies' keys. After a
task's outputs are in place (each written atomically by the step functions), a stamp
``.<output>.charanim-task.json`` is written atomically beside the first output, recording the key and
the SHA-256 of every output. A task whose stamp holds its key and whose outputs still hash as recorded
is skipped, so a batch killed at any moment and started again redoes only what has no valid stamp.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
from pathlib import Path
from typing import TYPE_CHECKING

from charanim_usd.io.atomic import atomic_write_text

if TYPE_CHECKING:
    from charanim_usd.batch.graph import Task

__all__ = [
    "STAMP_SUFFIX",
    "task_key",
    "stamp_path",
    "read_stamp",
    "write_stamp",
    "remove_stale_temporaries",
]

#: Stamps are ``.<output name>`` + this suffix, beside the task's first output.
STAMP_SUFFIX = ".charanim-task.json"


def _sha256_file(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def task_key(kind: str, options: dict, inputs: dict, out: str, deps=(), hashes=None) -> str:
    """The key of a task: SHA-256 over what its outputs depend on.

    Parameters
    ----------
    kind : str
    options : dict
        JSON-serialisable options of the step.
    inputs : dict
        Role -> absolute path (or None) of each input file read directly.
    out : str
        The task's first output; the relative paths from it to the inputs are part of the key (the
        layers store relative asset paths).
    deps : sequence of str
        Keys of the tasks it depends on.
    hashes : dict, optional
        Path -> SHA-256 cache (filled in).

    Returns
    -------
    str
        64 hex digits.
    """
    from charanim_usd import __version__

    hashes = {} if hashes is None else hashes
    files = {}
    folder = Path(out).parent
    for role, p in sorted(inputs.items()):
        if p is None:
            files[role] = None
            continue
        if p not in hashes:
            hashes[p] = _sha256_file(p)
        files[role] = [hashes[p], Path(os.path.relpath(p, folder)).as_posix()]
    doc = {
        "kind": kind,
        "charanim": __version__,
        "options": options,
        "inputs": files,
        "deps": list(deps),
        "out": Path(out).name,
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


def stamp_path(task: Task) -> Path:
    """Where a task's stamp lives: ``.<first output name>.charanim-task.json`` beside that output."""
    first = Path(task.outputs[0])
    return first.with_name(f".{first.name}{STAMP_SUFFIX}")


def read_stamp(task: Task):
    """The task's stamp if it is valid (same key, every output present with the recorded hash), else None."""
    path = stamp_path(task)
    try:
        stamp = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(stamp, dict) or stamp.get("key") != task.key:
        return None
    recorded = stamp.get("outputs")
    folder = Path(task.outputs[0]).parent
    if not isinstance(recorded, dict) or not {Path(o).name for o in task.outputs} <= set(recorded):
        return None
    for name, digest in recorded.items():
        parts = Path(name).parts
        if not parts or Path(name).is_absolute() or ".." in parts:
            return None
        try:
            if _sha256_file(folder / name) != digest:
                return None
        except OSError:
            return None
    return stamp


def write_stamp(task: Task, result: dict, seconds: float) -> None:
    """Write the stamp of a task that just ran: its key, and the SHA-256 of every output.

    ``result``: the step's figures; its ``files`` (outputs written only sometimes) are removed from it
    and recorded with the outputs.
    """
    from charanim_usd import __version__

    folder = Path(task.outputs[0]).parent
    stamp = {
        "task": task.name,
        "key": task.key,
        "charanim": __version__,
        # by path relative to the task's folder (the localized template lives in a sub-folder)
        "outputs": {
            Path(os.path.relpath(o, folder)).as_posix(): _sha256_file(o)
            for o in [*task.outputs, *result.pop("files", [])]
        },
        "seconds": round(seconds, 3),
        "result": result,
    }
    atomic_write_text(stamp_path(task), json.dumps(stamp, indent=2, sort_keys=True) + "\n")


def remove_stale_temporaries(task: Task) -> None:
    """Delete temporary files a killed run left beside this task's outputs (``atomic_path`` names them
    ``.<stem>.<random>.tmp<suffix>``); the task is about to rewrite those outputs, so no one else owns them."""
    for o in [*map(Path, task.outputs), stamp_path(task)]:
        if not o.parent.is_dir():
            continue
        pattern = re.compile(rf"\.{re.escape(o.stem)}\.[A-Za-z0-9_]{{8}}\.tmp{re.escape(o.suffix)}")
        for tmp in o.parent.iterdir():
            if pattern.fullmatch(tmp.name):
                with contextlib.suppress(OSError):
                    tmp.unlink()
