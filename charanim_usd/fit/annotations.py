"""2D joint annotations of a character drawing.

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

In AnimatedDrawings ``left_*`` is the CHARACTER's left: on the example drawings (which face the
viewer) ``left_hand`` is on the screen-right side of the image. ``neck`` marks the centre of the
head (not the base of the neck), ``torso`` the chest, ``root`` and ``hip`` share the pelvis location.
:data:`ANIMATED_DRAWINGS_ROLES` maps these names to the joint roles of
:mod:`charanim_usd.fit.landmarks`; multi-limbed characters (``left_hand1``, ``left_hand2``...) get
ONE arm per side, see :func:`annotation_roles`.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Callable

import numpy as np
import yaml

from charanim_usd.errors import CorrespondenceError

__all__ = [
    "Annotations",
    "ANIMATED_DRAWINGS_ROLES",
    "read_annotations",
    "pixels_to_y_up",
    "annotation_roles",
]

#: AnimatedDrawings joint name (without a trailing limb number) -> character-side joint role of
#: :mod:`charanim_usd.fit.landmarks`. ``neck`` is the head centre in AnimatedDrawings, so it is the
#: ``head`` role; ``root``/``hip`` are the pelvis; the AnimatedDrawings ``*_hip`` joints are the
#: thigh roots (``*_upleg``).
ANIMATED_DRAWINGS_ROLES: dict[str, str] = {
    "root": "pelvis",
    "hip": "pelvis",
    "torso": "chest",
    "neck": "head",
    "left_shoulder": "left_shoulder",
    "left_elbow": "left_elbow",
    "left_hand": "left_hand",
    "right_shoulder": "right_shoulder",
    "right_elbow": "right_elbow",
    "right_hand": "right_hand",
    "left_hip": "left_upleg",
    "left_knee": "left_knee",
    "left_foot": "left_foot",
    "right_hip": "right_upleg",
    "right_knee": "right_knee",
    "right_foot": "right_foot",
}


@dataclass
class Annotations:
    """2D joint annotations of one drawing.

    Attributes
    ----------
    path : str
        File they were read from.
    width, height : int
        Image size in pixels.
    joints : dict of str -> (float, float)
        Joint name -> pixel position (x right, y down), in file order.
    parents : dict of str -> str or None
        Joint name -> parent joint name (None for roots, and for every joint when the file has none).
    """

    path: str
    width: int
    height: int
    joints: dict[str, tuple[float, float]]
    parents: dict[str, str | None] = field(default_factory=dict)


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


def _read_yaml(path: Path) -> Annotations:
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{path}:{mark.line + 1}" if mark is not None else str(path)
        raise CorrespondenceError(f"{where}: not valid YAML ({getattr(exc, 'problem', exc)})") from None
    if not isinstance(doc, dict):
        raise CorrespondenceError(f"{path}: expected a mapping with 'width', 'height' and 'skeleton'")
    width, height = _size(doc, path, "width"), _size(doc, path, "height")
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
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise CorrespondenceError(f"{path}:{exc.lineno}: not valid JSON ({exc.msg})") from None
    if not isinstance(doc, dict):
        raise CorrespondenceError(f"{path}: expected an object with 'width', 'height' and 'joints'")
    width, height = _size(doc, path, "width"), _size(doc, path, "height")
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


def pixels_to_y_up(height: float) -> Callable[[np.ndarray], np.ndarray]:
    """Mapping pixel positions (y down) to y-up pixels ``(x, height - y)``.

    Parameters
    ----------
    height : float
        Image height in pixels.

    Returns
    -------
    callable
        ``f(points (k, 2)) -> (k, 2)``. Use the contour's pixel -> front-view transform instead when
        the contour loop is in front-view stage coordinates.
    """
    h = float(height)

    def to_y_up(points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        return np.column_stack([p[:, 0], h - p[:, 1]])

    return to_y_up


_LIMB_NUMBER = re.compile(r"^(.*?)(\d+)$")


def annotation_roles(
    annotations: Annotations, to_front: Callable[[np.ndarray], np.ndarray]
) -> dict[str, np.ndarray]:
    """Character-side joint roles of AnimatedDrawings annotations, mapped into the contour's frame.

    Parameters
    ----------
    annotations : Annotations
        Read by :func:`read_annotations`; names as in :data:`ANIMATED_DRAWINGS_ROLES`, optionally with
        a trailing limb number (``left_hand2``). Unknown names are ignored.
    to_front : callable
        ``f(pixels (k, 2)) -> (k, 2)``: pixel positions (y down) to the frame of the contour loop
        (y up), e.g. the contour's pixel -> front-view similarity or :func:`pixels_to_y_up`.

    Returns
    -------
    dict of str -> (2,) ndarray
        Role (``head``, ``left_hand``, ``right_foot``...; see
        :data:`charanim_usd.fit.landmarks.ROLES`) -> position. For a numbered limb (several arms),
        the arm whose hand lies farthest horizontally from the ``torso`` (else the mean of all joints)
        is kept, with its own elbow and shoulder.

    Raises
    ------
    CorrespondenceError
        ``to_front`` returns an array of the wrong shape.
    """
    names = list(annotations.joints)
    if not names:
        return {}
    px = np.array([annotations.joints[n] for n in names], dtype=np.float64)
    front = np.asarray(to_front(px), dtype=np.float64)
    if front.shape != px.shape:
        raise CorrespondenceError(
            f"{annotations.path}: pixel -> front mapping returned shape {front.shape}, expected {px.shape}"
        )
    pos = dict(zip(names, front))
    # group numbered limbs: base name -> {number: name}
    groups: dict[str, dict[str, str]] = {}
    for name in names:
        m = _LIMB_NUMBER.match(name)
        base, num = (m.group(1), m.group(2)) if m and m.group(1) in ANIMATED_DRAWINGS_ROLES else (name, "")
        groups.setdefault(base, {})[num] = name
    centre = pos["torso"] if "torso" in pos else front.mean(axis=0)
    chosen: dict[str, str] = {}
    for side in ("left", "right"):
        hands = groups.get(f"{side}_hand", {})
        if len(hands) > 1:
            best = max(sorted(hands), key=lambda k: abs(pos[hands[k]][0] - centre[0]))
            chosen[side] = best
    roles: dict[str, np.ndarray] = {}
    for base, members in groups.items():
        role = ANIMATED_DRAWINGS_ROLES.get(base)
        if role is None:
            continue
        side = base.split("_", 1)[0]
        if len(members) == 1:
            num = next(iter(members))
        elif side in chosen and chosen[side] in members:
            num = chosen[side]
        else:
            num = sorted(members)[0]
        roles[role] = pos[members[num]].copy()
    return roles
