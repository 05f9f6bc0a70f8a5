"""Joint roles from the words of joint names, whatever the naming convention (no pxr).

The profiles of :mod:`charanim_usd.anim.profiles` name the joints of known conventions exactly;
this module reads any other humanoid's names by their words (:func:`tokens`, :func:`roles_from_names`):

1. A name is split into words: a namespace up to the last ``:`` or ``|`` is dropped
   (``mixamorig:``, ``Beta:``), then the name is cut at ``_ . - space`` and digits and at camelCase
   boundaries (``LeftUpLeg`` -> left up leg, ``LHipJoint`` -> l hip joint, ``lShldr`` -> l shldr).
2. A side marker is a word ``left``/``l``/``lft``/``lt`` or ``right``/``r``/``rt``/``rgt`` anywhere
   in the name (``Left``/``Right`` prefixes, ``l_``/``r_``, ``_L``/``_R``, ``.L``/``.R``, ``Lft``/``Rt``).
3. The remaining words, joined, are looked up in one vocabulary (:data:`LIMB_WORDS`,
   :data:`CENTRE_WORDS`): ``UpperArm``/``UpArm``/``Arm``/``Shoulder``/``Shldr``, ``LowerArm``/
   ``LoArm``/``ForeArm``/``Elbow``, ``UpperLeg``/``UpLeg``/``Thigh``/``Hip``, ``LowerLeg``/
   ``LoLeg``/``Leg``/``Shin``/``Calf``/``Knee``, ``Foot``/``Ankle``, ``Toe``/``ToeBase``/``Ball``,
   ``Clavicle``/``Collar``/``Shoulder``, ``Hand``/``Wrist``; centre ``Hips``/``Hip``/``Pelvis`` (not ``Root``: often a
   joint on the ground under the hips),
   ``Spine``/``Chest``/``Abdomen``/``Torso``/``Back``/``Waist``, ``Neck``, ``Head``. A name with
   any other word (``Roll``, ``Twist``, ``End``, ``Thumb``, ``Index`` ...) has no role.
   A first word most names share that names no body part is a prefix and is dropped (``Bip01 L
   Thigh``, ``DEF-thigh.L``); a side letter glued to a limb word is split (``lfemur``, ``LUArm``);
   ``Bend`` is ignored (Daz's ``lThighBend``) and ``Lower``/``Upper`` around a centre word name a
   part of it (``abdomenLower``); Kinect's ``SpineBase`` is the hips; a vertebra's name (Xsens's
   ``L5``, ``L3``, ``T12``, ``T8``; ``C7``) is a spine (a neck) joint.
4. Words that mean different joints in different conventions are settled per side by what else the
   skeleton has: ``Shoulder`` is the collar bone when an upper-arm word (``Arm``, ``UpArm`` ...) is
   also present, else the upper arm; ``Hip`` is the pelvis side joint when a thigh word is present
   (CMU's ``LHipJoint`` with ``LeftUpLeg``), else the thigh (Biovision's ``LeftHip``); ``Leg`` is
   the shin when a thigh word is present, else the thigh (with ``Knee`` or ``Shin`` as shin);
   ``Foot`` is the toe when an ``Ankle`` is also present (Kinect's ``AnkleLeft``, ``FootLeft``).
5. Spine and neck joints are ordered along the hierarchy from the hips: the spine joint the arms
   hang from (or the last) is ``chest``, those below it are ``spine``, ``spine1``, ``spine2`` from
   the bottom; the first neck joint is ``neck``, the next ``neck1``.

When two joints get one role, the one nearest the root (then first in file order) keeps it.
"""

from __future__ import annotations

import re

__all__ = ["tokens", "split_side", "roles_from_names", "LIMB_WORDS", "CENTRE_WORDS"]

_LEFT = {"left", "l", "lft", "lt"}
_RIGHT = {"right", "r", "rt", "rgt"}

#: joined limb words (a side marker removed) -> part; ``?`` parts are settled by the skeleton
LIMB_WORDS = {
    # upper arm
    "upperarm": "upperarm",
    "uparm": "upperarm",
    "arm": "upperarm",
    "shldr": "upperarm",
    "humerus": "upperarm",
    "armupper": "upperarm",
    "uarm": "upperarm",
    "shoulder": "?shoulder",
    # forearm
    "lowerarm": "forearm",
    "loarm": "forearm",
    "lowarm": "forearm",
    "forearm": "forearm",
    "elbow": "forearm",
    "armlower": "forearm",
    "farm": "forearm",
    "radius": "forearm",
    # hand
    "hand": "hand",
    "wrist": "hand",
    # collar
    "clavicle": "clavicle",
    "collar": "clavicle",
    "clav": "clavicle",
    # thigh
    "upperleg": "thigh",
    "upleg": "thigh",
    "thigh": "thigh",
    "legupper": "thigh",
    "femur": "thigh",
    "hip": "?hip",
    # pelvis side
    "hipjoint": "hip",
    "pelvis": "hip",
    # shin
    "lowerleg": "shin",
    "loleg": "shin",
    "lowleg": "shin",
    "leglower": "shin",
    "shin": "shin",
    "calf": "shin",
    "knee": "shin",
    "tibia": "shin",
    "leg": "?leg",
    # foot, toe
    "foot": "foot",
    "ankle": "foot",
    "toe": "toe",
    "toes": "toe",
    "toebase": "toe",
    "ball": "toe",
}

#: joined centre words -> kind (``spine`` and ``neck`` joints are ordered along the hierarchy)
CENTRE_WORDS = {
    "hips": "hips",
    "hip": "hips",
    "pelvis": "hips",
    "spine": "spine",
    "spinemid": "spine",
    "spineshoulder": "spine",
    "spinebase": "hips",
    "thorax": "spine",
    "ab": "spine",
    "chest": "spine",
    "upperchest": "spine",
    "abdomen": "spine",
    "torso": "spine",
    "lowerback": "spine",
    "back": "spine",
    "upperback": "spine",
    "waist": "spine",
    "neck": "neck",
    "lowerneck": "neck",
    "upperneck": "neck",
    "head": "head",
    "skull": "head",
}

_THIGH_WORDS = {"upperleg", "upleg", "thigh", "legupper", "femur"}
_UPPERARM_WORDS = {"upperarm", "uparm", "arm", "shldr", "humerus", "armupper", "uarm"}

#: a vertebra's name (Xsens MVN): lumbar ``L5``/``L3``, thoracic ``T12``/``T8``, cervical ``C7``
_VERTEBRA = re.compile(r"([LTC])([1-9]|1[0-2])")
_CAMEL = re.compile(r"[A-Z]+(?=[A-Z][a-z])|[A-Z]?[a-z]+|[A-Z]+")
#: words that qualify a joint without changing which it is (Daz's ``lThighBend``)
_NOISE = {"bend"}
#: words before or after a centre word that name a part of it (Daz's ``abdomenLower``, ``chestUpper``)
_PARTS_OF = ("lower", "upper")


def tokens(name: str) -> list:
    """Lower-case words of a joint name, namespace dropped, digits removed.

    >>> tokens("mixamorig:LeftForeArm")
    ['left', 'fore', 'arm']
    >>> tokens("UpperLeg_L"), tokens("lShldr"), tokens("upperleg01.L")
    (['upper', 'leg', 'l'], ['l', 'shldr'], ['upperleg', 'l'])
    """
    base = re.split(r"[:|]", str(name))[-1]
    out = []
    for chunk in re.split(r"[^A-Za-z]+", base):
        out.extend(w.lower() for w in _CAMEL.findall(chunk))
    return out


def split_side(words) -> tuple:
    """``(side, rest)``: ``"l"``, ``"r"`` or None from the side markers among ``words``, and the other words.

    A name with markers of both sides has no side. A first word that is a side letter glued to a
    limb word (``lfemur``, ``rhand`` of the CMU ASF names; ``LUArm`` of OptiTrack, read as ``lu arm``)
    is split when the rest names a limb.
    """
    words = list(words)
    if words and len(words[0]) >= 2 and words[0][0] in "lr" and words[0] not in _LEFT | _RIGHT:
        glued = words[0][1:] + "".join(words[1:])
        if glued in LIMB_WORDS and "".join(words) not in LIMB_WORDS and "".join(words) not in CENTRE_WORDS:
            words = [words[0][0], words[0][1:]] + words[1:]
    sides = {"l" for w in words if w in _LEFT} | {"r" for w in words if w in _RIGHT}
    rest = [w for w in words if w not in _LEFT and w not in _RIGHT]
    if len(sides) != 1:
        return None, list(words) if sides else rest
    return sides.pop(), rest


def _depths(parents):
    d = []
    for p in parents:
        d.append(0 if p < 0 else d[p] + 1)
    return d


def _common_prefix(words_of) -> str | None:
    """A first word that most names share and that names no body part (``Bip01``, ``DEF``), or None."""
    firsts = [w[0] for w in words_of if len(w) > 1]
    if not firsts:
        return None
    top = max(set(firsts), key=firsts.count)
    vocabulary = _LEFT | _RIGHT | set(LIMB_WORDS) | set(CENTRE_WORDS)
    if (
        firsts.count(top) >= 0.6 * len(words_of)
        and top not in vocabulary
        and not any(k.startswith(top) for k in LIMB_WORDS)
    ):
        return top
    return None


def _centre_key(key: str) -> str | None:
    """The centre word a key names: itself, or without a leading/trailing ``lower``/``upper``."""
    if key in CENTRE_WORDS:
        return CENTRE_WORDS[key]
    for part in _PARTS_OF:
        for k in (key.removeprefix(part), key.removesuffix(part)):
            if k != key and k in CENTRE_WORDS:
                return CENTRE_WORDS[k]
    return None


def roles_from_names(names, parents=None) -> dict:
    """Roles (:data:`charanim_usd.anim.profiles.ROLES`) of joints from the words of their names.

    Parameters
    ----------
    names : sequence of str, length J
    parents : sequence of int, length J, optional
        Parent indices (parents precede children); they order the spine and neck chains and settle
        which joint keeps a role two joints claim. Without them the file order does.

    Returns
    -------
    dict of int to str
        Joint index -> role.
    """
    names = [str(n) for n in names]
    J = len(names)
    parents = list(parents) if parents is not None else list(range(-1, J - 1))
    depth = _depths(parents)
    parsed = {}
    centre = {}
    words_of = [tokens(n) for n in names]
    prefix = _common_prefix(words_of)
    for i, words in enumerate(words_of):
        vertebra = _VERTEBRA.fullmatch(re.split(r"[:|]", names[i])[-1])
        if vertebra:  # Xsens: L5, L3, T12, T8 along the spine; C7 the neck
            centre[i] = "neck" if vertebra.group(1) == "C" else "spine"
            continue
        if prefix is not None and words and words[0] == prefix:
            words = words[1:]
        side, rest = split_side(words)
        key = "".join(w for w in rest if w not in _NOISE)
        if side is not None and key in LIMB_WORDS:
            parsed[i] = (side, LIMB_WORDS[key], key)
        elif side is None and _centre_key(key) is not None:
            centre[i] = _centre_key(key)
    out: dict = {}
    for side in ("l", "r"):
        mine = {i: (part, key) for i, (s, part, key) in parsed.items() if s == side}
        keys = {key for _, key in mine.values()}
        has_thigh = bool(keys & _THIGH_WORDS)
        has_upperarm = bool(keys & _UPPERARM_WORDS)
        has_shin = bool(keys & {"lowerleg", "loleg", "lowleg", "leglower", "shin", "calf", "knee", "tibia"})
        has_ankle = "ankle" in keys
        for i, (part, key) in mine.items():
            if key == "foot" and has_ankle:
                part = "toe"  # Kinect: AnkleLeft is the ankle, FootLeft the front of the foot
            elif part == "?shoulder":
                part = "clavicle" if has_upperarm else "upperarm"
            elif part == "?hip":
                part = "hip" if has_thigh else "thigh"
            elif part == "?leg":
                part = "thigh" if has_shin and not has_thigh else "shin"
            mine[i] = (part, key)
        for i in sorted(mine, key=lambda i: (depth[i], i)):
            role = f"{side}_{mine[i][0]}"
            if role not in out.values():
                out[i] = role
    _centre_roles(centre, parents, depth, out)
    return out


def _ancestors(j, parents):
    out = []
    p = parents[j]
    while p >= 0:
        out.append(p)
        p = parents[p]
    return out


def _centre_roles(centre, parents, depth, out) -> None:
    """Add hips, spine..chest, neck, neck1 and head roles to ``out`` (joint index -> role), in place."""
    hips = [i for i, k in centre.items() if k == "hips"]
    if hips:
        out[min(hips, key=lambda i: (depth[i], i))] = "hips"
    spine = sorted((i for i, k in centre.items() if k == "spine"), key=lambda i: (depth[i], i))
    arms = [i for i, r in out.items() if r.endswith(("_clavicle", "_upperarm"))]
    # the chest: the deepest spine joint that is an ancestor of an arm joint (else the last spine joint)
    chest = None
    for i in reversed(spine):
        if any(i in _ancestors(a, parents) for a in arms):
            chest = i
            break
    if chest is None and spine:
        chest = spine[-1]
    if chest is not None:
        below = [i for i in spine if i != chest and i in _ancestors(chest, parents)]
        out[chest] = "chest"
        for i, role in zip(below, ("spine", "spine1", "spine2")):
            out[i] = role
    necks = sorted((i for i, k in centre.items() if k == "neck"), key=lambda i: (depth[i], i))
    for i, role in zip(necks, ("neck", "neck1")):
        out[i] = role
    heads = sorted((i for i, k in centre.items() if k == "head"), key=lambda i: (depth[i], i))
    if heads:
        out[heads[0]] = "head"
