"""2D joint annotations of a character drawing.

The files are read by :mod:`charanim_usd.io.annotations`; positions are pixels (x to the right, y
DOWN, origin at the top-left corner of the image).

In AnimatedDrawings ``left_*`` is the CHARACTER's left: on the example drawings (which face the
viewer) ``left_hand`` is on the screen-right side of the image. ``neck`` marks the centre of the
head (not the base of the neck), ``torso`` the chest, ``root`` and ``hip`` share the pelvis location.
:data:`ANIMATED_DRAWINGS_ROLES` maps these names to the joint roles of
:mod:`charanim_usd.fit.landmarks`; multi-limbed characters (``left_hand1``, ``left_hand2``...) get
ONE arm per side, see :func:`annotation_roles`.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass, field
from collections.abc import Callable

import numpy as np

from charanim_usd.errors import CorrespondenceError

log = logging.getLogger(__name__)

__all__ = [
    "Annotations",
    "ANIMATED_DRAWINGS_ROLES",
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
    annotations: Annotations, to_front: Callable[[np.ndarray], np.ndarray], *, warn_unknown: bool = True
) -> dict[str, np.ndarray]:
    """Character-side joint roles of AnimatedDrawings annotations, mapped into the contour's frame.

    Parameters
    ----------
    annotations : Annotations
        Read by :func:`charanim_usd.io.annotations.read_annotations`; names as in :data:`ANIMATED_DRAWINGS_ROLES`, optionally with
        a trailing limb number (``left_hand2``). Unknown names are not used (logged as a warning).
    to_front : callable
        ``f(pixels (k, 2)) -> (k, 2)``: pixel positions (y down) to the frame of the contour loop
        (y up), e.g. the contour's pixel -> front-view similarity or :func:`pixels_to_y_up`.
    warn_unknown : bool
        Log the names that are not joints charanim knows.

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
    unknown = sorted(
        name
        for base, members in groups.items()
        if base not in ANIMATED_DRAWINGS_ROLES
        for name in members.values()
    )
    if unknown and warn_unknown:
        log.warning(
            "%s: annotation name(s) %s are not joints charanim knows (%s); not used",
            annotations.path,
            ", ".join(unknown),
            ", ".join(ANIMATED_DRAWINGS_ROLES),
        )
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
