"""Reading 2D joint annotation files into :class:`charanim_usd.fit.annotations.Annotations`.

Two file formats are read, both with pixel coordinates (x to the right, y DOWN, origin at the
top-left corner of the image):

* AnimatedDrawings ``char_cfg.yaml`` (facebookresearch/AnimatedDrawings)::

      height: 602
      width: 508
      skeleton:
      - {name: root, parent: null, loc: [264, 397]}
      - {name: hip, parent: root, loc: [264, 397]}
      - {name: torso, parent: hip, loc: [247, 232]}
      ...

* the JSON equivalent (``.json``)::

      {"width": 508, "height": 602,
       "joints": {"neck": [231, 119], "left_hand": [449, 278], ...},
       "parents": {"neck": "torso", ...}}          # "parents" is optional
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from charanim_usd.errors import CorrespondenceError
from charanim_usd.fit.annotations import Annotations
from charanim_usd.io.safeload import loads_json, loads_yaml, read_text

__all__ = ["read_annotations"]


def _number(value, path, key) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise CorrespondenceError(f"{path}: {key} must be a finite number, got {value!r}")
    return float(value)


def _size(doc, path, key) -> int:
    if key not in doc:
        raise CorrespondenceError(f"{path}: missing key '{key}' (image {key} in pixels)")
    v = doc[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or v != int(v) or v <= 0:
        raise CorrespondenceError(f"{path}: '{key}' must be a positive integer, got {v!r}")
    return int(v)


def _point(value, path, key) -> tuple[float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise CorrespondenceError(f"{path}: {key} must be a pair [x, y] of pixels, got {value!r}")
    return (_number(value[0], path, key + "[0]"), _number(value[1], path, key + "[1]"))


def _image_size(doc, path, expected: str) -> tuple[int, int]:
    """``(width, height)`` of an annotation document, which must be a mapping with ``expected`` keys."""
    if not isinstance(doc, dict):
        raise CorrespondenceError(f"{path}: expected {expected}")
    return _size(doc, path, "width"), _size(doc, path, "height")


def _read_yaml(path: Path) -> Annotations:
    doc = loads_yaml(read_text(path, CorrespondenceError, "annotation"), str(path), CorrespondenceError)
    width, height = _image_size(doc, path, "a mapping with 'width', 'height' and 'skeleton'")
    skel = doc.get("skeleton")
    if not isinstance(skel, list) or not skel:
        raise CorrespondenceError(f"{path}: 'skeleton' must be a non-empty list of joints")
    joints: dict[str, tuple[float, float]] = {}
    parents: dict[str, str | None] = {}
    for i, entry in enumerate(skel):
        key = f"skeleton[{i}]"
        if not isinstance(entry, dict):
            raise CorrespondenceError(f"{path}: {key} must be a mapping with 'name', 'loc', 'parent'")
        name = entry.get("name")
        if not isinstance(name, str) or not name:
            raise CorrespondenceError(f"{path}: {key}.name must be a non-empty string, got {name!r}")
        if name in joints:
            raise CorrespondenceError(f"{path}: {key}: joint '{name}' appears twice")
        if "loc" not in entry:
            raise CorrespondenceError(f"{path}: {key} ('{name}') has no 'loc'")
        joints[name] = _point(entry["loc"], path, f"{key}.loc ('{name}')")
        parent = entry.get("parent")
        if parent is not None and not isinstance(parent, str):
            raise CorrespondenceError(f"{path}: {key}.parent ('{name}') must be a joint name or null")
        parents[name] = parent
    for name, parent in parents.items():
        if parent is not None and parent not in joints:
            raise CorrespondenceError(f"{path}: joint '{name}' has unknown parent '{parent}'")
    return Annotations(str(path), width, height, joints, parents)


def _read_json(path: Path) -> Annotations:
    doc = loads_json(read_text(path, CorrespondenceError, "annotation"), str(path), CorrespondenceError)
    width, height = _image_size(doc, path, "an object with 'width', 'height' and 'joints'")
    raw = doc.get("joints")
    if not isinstance(raw, dict) or not raw:
        raise CorrespondenceError(f"{path}: 'joints' must be a non-empty object name -> [x, y]")
    joints = {str(k): _point(v, path, f"joints.{k}") for k, v in raw.items()}
    rawp = doc.get("parents", {})
    if not isinstance(rawp, dict):
        raise CorrespondenceError(f"{path}: 'parents' must be an object name -> parent name")
    parents: dict[str, str | None] = {k: None for k in joints}
    for k, v in rawp.items():
        if k not in joints:
            raise CorrespondenceError(f"{path}: parents.{k}: no such joint in 'joints'")
        if v is not None and v not in joints:
            raise CorrespondenceError(f"{path}: parents.{k}: unknown parent {v!r}")
        parents[k] = v
    return Annotations(str(path), width, height, joints, parents)


def read_annotations(path) -> Annotations:
    """Read 2D joint annotations (AnimatedDrawings ``char_cfg.yaml`` or the JSON equivalent).

    Parameters
    ----------
    path : str or os.PathLike
        ``.yaml``/``.yml`` (AnimatedDrawings) or ``.json`` file; see the module docstring.

    Returns
    -------
    Annotations
        Pixel positions, y down.

    Raises
    ------
    CorrespondenceError
        The file is missing or unreadable, not valid YAML/JSON, or a key is missing or malformed;
        the message names the file and the key.
    """
    p = Path(path)
    if not p.is_file():
        raise CorrespondenceError(f"{p}: annotation file not found")
    ext = p.suffix.lower()
    try:
        if ext in (".yaml", ".yml"):
            return _read_yaml(p)
        if ext == ".json":
            return _read_json(p)
    except UnicodeDecodeError:
        raise CorrespondenceError(f"{p}: not a text file") from None
    raise CorrespondenceError(f"{p}: unknown annotation format '{ext}' (expected .yaml, .yml or .json)")
