"""Landmarks on a closed outline: head top, hand tips, feet, crotch, armpits, shoulders, neck sides.

Used on both loops of "Animating Character Images in 3D Space": the silhouette loop S of the
template (guided by its skeleton) and the contour loop C of the drawing (guided by 2D joint
annotations, or located through the alignment of :mod:`charanim_usd.fit.correspondence`). The same
definitions are applied to both loops so that the landmarks correspond.

Sides are SCREEN sides: ``screen_left_*`` is the part of the outline with the smaller x in front
view space (x to screen right, y up). A character facing the viewer has its own left hand on the
screen right; joint names give the character's side (``LeftHand``), and :func:`screen_roles` turns
them into screen sides from the joints' x positions, so the loop landmarks never depend on which way
the character faces.

Definitions (loops are counter-clockwise, y up; listed in their order along the loop from the head
top, :data:`LANDMARK_ORDER`):

- ``head_top``: highest point above the head joint (within 0.15 bbox heights of it horizontally);
  without joints the highest point of the loop.
- ``screen_*_hand``: the point farthest along the forearm direction (elbow -> hand) within 1.2 forearm
  lengths of the hand joint; without joints the leftmost / rightmost point.
- ``screen_*_foot``: the lowest outer point (largest ``-y + 0.3 * outward x``) within 0.6 shin lengths of
  the foot or toe joint; without joints the same extremum over that screen half.
- ``crotch``: the highest point of the loop between the two feet (the arc that avoids the head).
- ``screen_*_armpit``: on the arc between the hand tip and the foot of that side, the point nearest to
  the shoulder joint below it; without joints the deepest point of the arc inside its chord.
- ``screen_*_shoulder``: on the arc between the head top and the hand tip, the lowest crossing of the
  vertical line through the shoulder joint (without joints: through the armpit) above it.
- ``screen_*_neck``: on the arc between the head top and the shoulder, the point nearest to the neck
  joint; without a neck joint the deepest point of the arc inside its chord.

With ``limb_joints`` (:func:`find_landmarks`), the limbs' middle and end joints get a landmark on each
side of the limb, :data:`LIMB_JOINT_LANDMARKS`: ``screen_*_elbow_upper`` / ``screen_*_wrist_upper``
on the arc from the shoulder to the hand tip and ``*_lower`` on the arc from the hand tip to the
armpit, ``screen_*_knee_outer`` / ``screen_*_ankle_outer`` on the arc from the armpit to the foot and
``*_inner`` on the arc from the foot to the crotch; each is the point of its arc nearest to its joint
(elbow, hand, knee, foot). Pairing these pins a limb's joints along the outline where the drawing has
them (a stroke's whole length is bone, a raised arm's elbow is not where arc length would put it).

Landmarks with a direction (all but the shoulders) are then moved to the local maximum of
``dot(point, direction)`` within 1.5 % of the perimeter, so that both loops use the same extremal
characterization (see :attr:`Landmark.direction`).
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from collections.abc import Mapping, Sequence

import numpy as np

from charanim_usd.core.geometry import signed_area
from charanim_usd.core.hierarchy import joint_depths
from charanim_usd.errors import CorrespondenceError

__all__ = [
    "ROLES",
    "LANDMARK_ORDER",
    "LIMB_JOINT_LANDMARKS",
    "FULL_ORDER",
    "LIMB_JOINT_REACH",
    "Landmark",
    "joint_roles",
    "screen_roles",
    "find_landmarks",
    "skeleton_landmarks",
    "limb_joint_landmarks",
    "refine_extremal",
    "cyclic_order_keep",
]

log = logging.getLogger(__name__)

_SIDED = ("shoulder", "elbow", "hand", "upleg", "knee", "foot", "toe")
#: Character-side joint roles: central ones and ``left_*`` / ``right_*`` of the sided ones.
#: ``shoulder`` is the shoulder JOINT (root of the upper arm), not the clavicle.
ROLES: tuple[str, ...] = ("head_top", "head", "neck", "chest", "pelvis") + tuple(
    f"{side}_{r}" for side in ("left", "right") for r in _SIDED
)

#: Landmark names in counter-clockwise loop order, starting at the head top.
LANDMARK_ORDER: tuple[str, ...] = (
    "head_top",
    "screen_left_neck",
    "screen_left_shoulder",
    "screen_left_hand",
    "screen_left_armpit",
    "screen_left_foot",
    "crotch",
    "screen_right_foot",
    "screen_right_armpit",
    "screen_right_hand",
    "screen_right_shoulder",
    "screen_right_neck",
)


def _limb_joint_table() -> dict[str, tuple[str, str, str]]:
    out = {}
    for side, s in (("screen_left", -1), ("screen_right", 1)):
        arcs = (
            (("elbow", "elbow", "upper"), ("wrist", "hand", "upper"), "shoulder", "hand"),
            (("wrist", "hand", "lower"), ("elbow", "elbow", "lower"), "hand", "armpit"),
            (("knee", "knee", "outer"), ("ankle", "foot", "outer"), "armpit", "foot"),
            (("ankle", "foot", "inner"), ("knee", "knee", "inner"), "foot", None),
        )
        for first, second, start, end in arcs:
            a = f"{side}_{start}"
            b = f"{side}_{end}" if end else "crotch"
            pair = (first, second)
            if s > 0:  # the screen-right side is walked the other way round
                a, b, pair = b, a, pair[::-1]
            for name, role, where in pair:
                out[f"{side}_{name}_{where}"] = (f"{side}_{role}", a, b)
    return out


#: Landmark -> (joint role, first landmark of its arc, last landmark) for the limb-joint landmarks,
#: screen sides; the arc is walked forward (counter-clockwise) and the landmarks of one arc are listed
#: in that order.
LIMB_JOINT_LANDMARKS: dict[str, tuple[str, str, str]] = _limb_joint_table()


def _full_order() -> tuple[str, ...]:
    out = []
    for name in LANDMARK_ORDER:
        out.append(name)
        # the limb-joint landmarks of the arcs that start here, in their arc order
        out.extend(k for k, (_, a, _) in LIMB_JOINT_LANDMARKS.items() if a == name)
    return tuple(out)


#: :data:`LANDMARK_ORDER` with the limb-joint landmarks in their places along the loop.
FULL_ORDER: tuple[str, ...] = _full_order()


@dataclass
class Landmark:
    """One landmark found on a loop.

    Attributes
    ----------
    name : str
        One of :data:`LANDMARK_ORDER`.
    index : int
        Position in the loop (row of the loop's (n, 2) points).
    direction : (2,) ndarray of float or None
        Unit vector such that the landmark is a local maximum of ``dot(point, direction)`` along the
        loop (None when it is not an extremal landmark, e.g. the shoulder tops).
    """

    name: str
    index: int
    direction: np.ndarray | None


# ----------------------------------------------------------------------------- joint names

_VOCAB = (
    "hand",
    "foot",
    "shldr",
    "forearm",
    "thigh",
    "shin",
    "collar",
    "toe",
    "hip",
    "shoulder",
    "elbow",
    "knee",
    "wrist",
    "ankle",
    "uparm",
    "foream",
    "fingers",
    "thumb",
    "index",
    "buttock",
)
_DROP = {"skeleton", "joint", "jnt", "mixamorig", "bip", "def", "bone", "end", "site"}


def _tokens(name: str) -> list[str]:
    base = re.split(r"[:/|]", name)[-1]
    out: list[str] = []
    for part in re.split(r"[^A-Za-z0-9]+", base):
        for t in re.findall(r"[A-Z]+(?=[A-Z][a-z]|\d|$)|[A-Z]?[a-z]+|[A-Z]+|\d+", part):
            t = t.lower()
            if len(t) > 1 and t[0] in "lr" and t[1:] in _VOCAB:
                out += [t[0], t[1:]]
            else:
                out.append(t)
    return out


def _parse(name: str) -> tuple[str | None, str, bool]:
    """(character side 'left'/'right'/None, body word, is an end/site joint) of a joint name."""
    toks = _tokens(name)
    side = None
    body = []
    for t in toks:
        if t in ("left", "l") and side is None:
            side = "left"
        elif t in ("right", "r") and side is None:
            side = "right"
        elif t.isdigit():
            continue
        elif t not in _DROP:
            body.append(t)
    is_end = any(t in ("end", "site") for t in toks)
    return side, "".join(body), is_end


_UPPERARM = {"arm", "uparm", "upperarm", "shldr", "humerus"}
_ELBOW = {"elbow", "forearm", "lowarm", "lowerarm"}
_UPLEG = {"upleg", "upperleg", "thigh", "hip", "femur"}
_KNEE = {"knee", "leg", "lowleg", "lowerleg", "shin", "calf"}


def joint_roles(joint_names: Sequence[str], parents) -> dict[str, int]:
    """Identify joint roles from joint names.

    Covers CMU/cgspeed (``Head``, ``LeftArm``, ``LeftForeArm``, ``LeftHand``, ``LeftUpLeg``, ``LeftLeg``,
    ``LeftFoot``, ``LeftToeBase``), Daz-style CMU (``LeftCollar``/``LeftShoulder``/``LeftElbow``,
    ``lhand``, ``LeftHip``, ``LeftAnkle``, ``lShldr``, ``lThigh``...), Mixamo and any ``prefix:``
    (``mixamorig:LeftHand``, ``Beta:Head``), CesiumMan/RiggedFigure (``arm_joint_L_1..3``,
    ``leg_joint_L_1..5``, ``neck_joint_1..2``: chains numbered from the root) and MakeHuman
    (``upperarm01.L``, ``lowerarm01.L``, ``wrist.L``, ``upperleg01.L``, ``foot.L``, ``head``).

    Parameters
    ----------
    joint_names : sequence of str, length J
        Joint names (last path token or full paths).
    parents : (J,) array_like of int
        Parent index of each joint, -1 for roots.

    Returns
    -------
    dict of str -> int
        Role (see :data:`ROLES`; CHARACTER sides, from the names) -> joint index. Roles that cannot
        be identified are absent.

    Raises
    ------
    CorrespondenceError
        ``parents`` does not have one entry per joint.
    HierarchyError
        The parents form a cycle.
    """
    names = [str(n) for n in joint_names]
    par = np.asarray(parents, dtype=np.int64).reshape(-1)
    if par.shape[0] != len(names):
        raise CorrespondenceError(f"{len(names)} joint names but {par.shape[0]} parents")
    depth = joint_depths(par)
    parsed = [_parse(n) for n in names]
    roles: dict[str, int] = {}

    def rootmost(cands):
        return min(cands, key=lambda j: (depth[j], j)) if cands else None

    def deepest(cands):
        return max(cands, key=lambda j: (depth[j], -j)) if cands else None

    def pick(role, cands):
        j = rootmost(cands)
        if j is not None and role not in roles:
            roles[role] = j

    central = [j for j, (s, _, _) in enumerate(parsed) if s is None]
    head_top = [
        j
        for j in range(len(names))
        if parsed[j][1] in ("headtop", "headtopend", "headend") or (parsed[j][1] == "head" and parsed[j][2])
    ]
    pick("head_top", head_top)
    pick("head", [j for j in central if parsed[j][1] == "head" and not parsed[j][2]])
    necks = [j for j in central if "neck" in parsed[j][1]]
    pick("neck", necks)
    if "head" not in roles and len(necks) > 1:  # neck chain without a head joint (CesiumMan)
        roles["head"] = deepest(necks)
    pick("chest", [j for j in central if parsed[j][1] in ("chest", "spine2", "chest2", "upperchest")])
    pick("pelvis", [j for j in central if parsed[j][1] in ("hips", "hip", "pelvis", "root")])

    for side in ("left", "right"):
        mine = [j for j, (s, _, _) in enumerate(parsed) if s == side]
        bodies = {}
        for j in mine:
            bodies.setdefault(parsed[j][1], []).append(j)
        for word, slots in (
            ("arm", ("shoulder", "elbow", "hand")),
            ("leg", ("upleg", "knee", "foot", "toe")),
        ):
            chain = sorted(bodies.get(word, []), key=lambda j: (depth[j], j))
            if len(chain) >= 3:  # a numbered chain of identical names: position along it is the role
                for slot, j in zip(slots, chain):
                    roles.setdefault(f"{side}_{slot}", j)
        hands = [j for j in mine if parsed[j][1] == "hand"] or [j for j in mine if parsed[j][1] == "wrist"]
        pick(f"{side}_hand", hands)
        pick(f"{side}_elbow", [j for j in mine if parsed[j][1] in _ELBOW])
        upper = [j for j in mine if parsed[j][1] in _UPPERARM]
        if not upper:
            upper = [j for j in mine if parsed[j][1] == "shoulder"]
        pick(f"{side}_shoulder", upper)
        pick(f"{side}_upleg", [j for j in mine if parsed[j][1] in _UPLEG])
        pick(f"{side}_knee", [j for j in mine if parsed[j][1] in _KNEE])
        feet = [j for j in mine if parsed[j][1] == "foot"] or [j for j in mine if parsed[j][1] == "ankle"]
        pick(f"{side}_foot", feet)
        pick(f"{side}_toe", [j for j in mine if parsed[j][1].startswith("toe")])
    return roles


def screen_roles(roles: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Turn character-side role positions into screen-side ones.

    Parameters
    ----------
    roles : mapping of str -> (2,) array_like
        Character-side roles (:data:`ROLES`) -> front-view position (x screen right, y up).

    Returns
    -------
    dict of str -> (2,) ndarray
        Central roles unchanged; ``screen_left_<r>`` / ``screen_right_<r>`` for the sided ones. An arm's
        (leg's) screen side is decided by the x of its shoulder (upper leg) joint, else (a joint both
        sides share, or one missing) of its hand (foot), then elbow (knee, toe): the smaller x is
        screen left. A limb present on one side only is placed by comparing
        its x with the mean x of all the given joints.
    """
    pos = {k: np.asarray(v, dtype=np.float64).reshape(2) for k, v in roles.items()}
    out = {k: v for k, v in pos.items() if k in ("head_top", "head", "neck", "chest", "pelvis")}
    centre_x = float(np.mean([v[0] for v in pos.values()])) if pos else 0.0
    for limb, keys in (("arm", ("shoulder", "elbow", "hand")), ("leg", ("upleg", "knee", "foot", "toe"))):
        ref = {}
        order = ("shoulder", "hand", "elbow") if limb == "arm" else ("upleg", "foot", "knee", "toe")
        for k in order:  # the first joint both sides have at different x (hips at one point do not tell)
            xs = {side: pos[f"{side}_{k}"][0] for side in ("left", "right") if f"{side}_{k}" in pos}
            if len(xs) == 2 and xs["left"] != xs["right"]:
                ref = xs
                break
        if not ref:
            for side in ("left", "right"):
                for k in order:
                    if f"{side}_{k}" in pos:
                        ref[side] = pos[f"{side}_{k}"][0]
                        break
        if "left" in ref and "right" in ref:
            left_is_screen_left = ref["left"] <= ref["right"]
            mapping = {
                "left": "screen_left" if left_is_screen_left else "screen_right",
                "right": "screen_right" if left_is_screen_left else "screen_left",
            }
        else:
            mapping = {s: ("screen_left" if x < centre_x else "screen_right") for s, x in ref.items()}
        for side, scr in mapping.items():
            for k in keys:
                if f"{side}_{k}" in pos:
                    out[f"{scr}_{k}"] = pos[f"{side}_{k}"]
    return out


# ----------------------------------------------------------------------------- loop geometry


def _arc(n: int, a: int, b: int) -> np.ndarray:
    """Loop indices from a to b (both included) walking forward."""
    return (a + np.arange((b - a) % n + 1)) % n


def _deepest_inside_chord(loop: np.ndarray, arc: np.ndarray) -> int:
    """Point of an arc farthest on the interior side (left, for a CCW loop) of its chord."""
    a, b = loop[arc[0]], loop[arc[-1]]
    d = b - a
    nrm = np.linalg.norm(d)
    if arc.size < 3 or nrm == 0:
        return int(arc[arc.size // 2])
    left = (d[0] * (loop[arc, 1] - a[1]) - d[1] * (loop[arc, 0] - a[0])) / nrm
    inner = arc[1:-1]
    return int(inner[np.argmax(left[1:-1])])


def refine_extremal(loop, index: int, direction, window: int, tol: float | None = None) -> int:
    """Move a loop position to the local maximum of ``dot(point, direction)`` nearby.

    Parameters
    ----------
    loop : (n, 2) array_like of float
        Closed loop.
    index : int
        Starting position.
    direction : (2,) array_like of float
        Direction of the extremum.
    window : int
        Half-width of the search window in loop positions.
    tol : float, optional
        Scores within ``tol`` of the maximum count as maximal (default 0.2 % of the loop's bounding
        box diagonal), so that a flat extremum (the sole of a foot, a straight neck) resolves to the
        middle of its flat run rather than to whichever end the loop's direction reaches first.

    Returns
    -------
    int
        The middle of the run of maximal points within ``index +- window``; ``index`` itself when that
        run reaches the window's border (no local extremum inside: the characterization does not
        hold there).
    """
    loop = np.asarray(loop, dtype=np.float64)
    n = loop.shape[0]
    w = int(min(max(window, 1), (n - 1) // 2))
    idx = (index + np.arange(-w, w + 1)) % n
    score = loop[idx] @ np.asarray(direction, dtype=np.float64)
    if tol is None:
        tol = 2e-3 * float(np.linalg.norm(loop.max(axis=0) - loop.min(axis=0)))
    k = int(np.argmax(score))
    top = score >= score[k] - tol
    lo = k
    while lo > 0 and top[lo - 1]:
        lo -= 1
    hi = k
    while hi < 2 * w and top[hi + 1]:
        hi += 1
    border = max(1, w // 8)
    if lo < border or hi > 2 * w - border:
        return int(index)
    return int(idx[(lo + hi) // 2])


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v)
    return v / n if n > 0 else v


def cyclic_order_keep(values: np.ndarray, period: float) -> np.ndarray:
    """Largest subset of a sequence that is strictly cyclically increasing, from its first element.

    Parameters
    ----------
    values : (m,) array_like of float
        Positions on a cycle of length ``period``, in their intended order.
    period : float
        Length of the cycle.

    Returns
    -------
    keep : (m,) ndarray of bool
        ``values[keep]`` winds around the cycle at most once and strictly increases from
        ``values[0]`` (kept). Computed as a longest increasing subsequence of the offsets from
        ``values[0]``.
    """
    v = np.asarray(values, dtype=np.float64)
    m = v.shape[0]
    keep = np.zeros(m, dtype=bool)
    if m == 0:
        return keep
    off = np.mod(v - v[0], period)
    best = np.zeros(m, dtype=np.int64)  # length of the best chain ending at i (0: i unusable)
    prev = np.full(m, -1, dtype=np.int64)
    best[0] = 1
    for i in range(1, m):
        if not off[i] > 0:
            continue
        ok = np.flatnonzero((best[:i] > 0) & (off[:i] < off[i]))
        k = int(ok[np.argmax(best[ok])])  # ok always holds 0
        best[i], prev[i] = best[k] + 1, k
    i = int(np.argmax(best))
    while i >= 0:
        keep[i] = True
        i = int(prev[i])
    return keep


_SIDES = (("screen_left", -1.0), ("screen_right", 1.0))


def _near(loop: np.ndarray, center, radius) -> np.ndarray:
    return np.flatnonzero(np.linalg.norm(loop - center, axis=1) <= radius)


def _forearm_distance(points: np.ndarray, J) -> np.ndarray:
    """Distance (k,) of points (k, 2) to the nearest forearm (elbow to hand segment) of ``J``
    (screen-side roles), infinite without one."""
    out = np.full(len(points), np.inf)
    for side, _ in _SIDES:
        a, b = J.get(f"{side}_elbow"), J.get(f"{side}_hand")
        if a is None or b is None:
            continue
        ab = b - a
        t = np.clip((points - a) @ ab / max(float(ab @ ab), 1e-300), 0.0, 1.0)
        out = np.minimum(out, np.linalg.norm(points - (a + t[:, None] * ab), axis=1))
    return out


def _head_top(loop, J, height) -> Landmark:
    """The highest point above the head joint (within 0.15 heights of it horizontally and nearer to
    it than to either forearm), else the highest point of the loop."""
    x, y = loop[:, 0], loop[:, 1]
    head = J.get("head_top", J.get("head", J.get("neck")))
    cand = np.array([], dtype=np.int64)
    if head is not None:
        cand = np.flatnonzero((np.abs(x - head[0]) < 0.15 * height) & (y > head[1]))
        # a hand raised beside the head is not the head: points nearer a forearm than the head go
        cand = cand[np.linalg.norm(loop[cand] - head, axis=1) < _forearm_distance(loop[cand], J)]
    i_head = int(cand[np.argmax(y[cand])]) if cand.size else int(np.argmax(y))
    return Landmark("head_top", i_head, np.array([0.0, 1.0]))


def _hand_tip(loop, J, side, s, height) -> Landmark:
    """The point farthest along the forearm within 1.2 forearm lengths of the hand, else the
    outermost point of that side."""
    hand, elbow = J.get(f"{side}_hand"), J.get(f"{side}_elbow")
    if hand is not None:
        d = (
            _unit(hand - elbow)
            if elbow is not None and np.linalg.norm(hand - elbow) > 0
            else np.array([s, 0.0])
        )
        radius = 1.2 * np.linalg.norm(hand - elbow) if elbow is not None else 0.15 * height
        cand = _near(loop, hand, max(radius, 1e-12))
        if cand.size == 0:
            cand = np.argsort(np.linalg.norm(loop - hand, axis=1))[:5]
        i = int(cand[np.argmax((loop[cand] - hand) @ d)])
    else:
        d = np.array([s, 0.0])
        i = int(np.argmax(s * loop[:, 0]))
    return Landmark(f"{side}_hand", i, d)


def _foot(loop, J, side, s, height, cx) -> Landmark:
    """The lowest outer point within 0.6 shin lengths of the foot or toe, else over that screen half."""
    d = _unit([0.3 * s, -1.0])
    foot, toe, knee = J.get(f"{side}_foot"), J.get(f"{side}_toe"), J.get(f"{side}_knee")
    if foot is not None or toe is not None:
        ref = foot if foot is not None else toe
        radius = 0.6 * np.linalg.norm(ref - knee) if knee is not None else 0.12 * height
        radius = max(radius, 0.05 * height)
        cand = _near(loop, ref, radius)
        if toe is not None:
            cand = np.union1d(cand, _near(loop, toe, radius))
        if cand.size == 0:
            cand = np.argsort(np.linalg.norm(loop - ref, axis=1))[:5]
    else:
        cand = np.flatnonzero(s * (loop[:, 0] - cx) > 0)
        if cand.size == 0:
            cand = np.arange(loop.shape[0])
    return Landmark(f"{side}_foot", int(cand[np.argmax(loop[cand] @ d)]), d)


def _armpit(loop, J, found, side, s) -> Landmark | None:
    """On the arc from the hand tip to the foot of that side, the point nearest to the shoulder joint
    below it, else the deepest point of the arc inside its chord."""
    n = loop.shape[0]
    ih, ifoot = found[f"{side}_hand"].index, found[f"{side}_foot"].index
    arc = _arc(n, ih, ifoot) if s < 0 else _arc(n, ifoot, ih)
    if arc.size < 3:
        return None
    sh = J.get(f"{side}_shoulder")
    inner = arc[1:-1]
    cand = inner[loop[inner, 1] < sh[1]] if sh is not None else inner[:0]
    if cand.size:
        i = int(cand[np.argmin(np.linalg.norm(loop[cand] - sh, axis=1))])
    else:
        i = _deepest_inside_chord(loop, arc)
    return Landmark(f"{side}_armpit", i, _unit([-s, 1.0]))


def _shoulder(loop, J, found, side, s) -> Landmark | None:
    """On the arc from the head top to the hand tip, the lowest crossing, above the reference, of the
    vertical through the shoulder joint (without one: through the armpit)."""
    x, y = loop[:, 0], loop[:, 1]
    i_head, ih = found["head_top"].index, found[f"{side}_hand"].index
    arc = _arc(loop.shape[0], i_head, ih) if s < 0 else _arc(loop.shape[0], ih, i_head)
    if arc.size < 3:
        return None
    sh = J.get(f"{side}_shoulder")
    if sh is not None:
        xs, ys = sh
    elif f"{side}_armpit" in found:
        xs, ys = loop[found[f"{side}_armpit"].index]
    else:
        return None
    f = x[arc] - xs
    cross = np.flatnonzero((np.sign(f[:-1]) != np.sign(f[1:])) | (f[:-1] == 0))
    cross = cross[y[arc[cross]] >= ys]
    if cross.size:
        k = cross[np.argmin(y[arc[cross]])]
        i = int(arc[k] if abs(f[k]) <= abs(f[k + 1]) else arc[k + 1])
    else:
        i = int(arc[np.argmin(np.abs(f) + 1e9 * (y[arc] < ys))])
    return Landmark(f"{side}_shoulder", i, None)


def _neck_side(loop, J, found, side, s) -> Landmark | None:
    """On the arc from the head top to the shoulder, the point nearest to the neck joint, else the
    deepest point of the arc inside its chord."""
    if f"{side}_shoulder" not in found:
        return None
    i_head, ish = found["head_top"].index, found[f"{side}_shoulder"].index
    arc = _arc(loop.shape[0], i_head, ish) if s < 0 else _arc(loop.shape[0], ish, i_head)
    if arc.size < 3:
        return None
    inner = arc[1:-1]
    neck = J.get("neck")
    if neck is not None:
        i = int(inner[np.argmin(np.linalg.norm(loop[inner] - neck, axis=1))])
    else:
        i = _deepest_inside_chord(loop, arc)
    return Landmark(f"{side}_neck", i, np.array([-s, 0.0]))


#: A limb-joint landmark farther than this (heights) from its joint is not used.
LIMB_JOINT_REACH = 0.12


def limb_joint_landmarks(loop, joints: Mapping[str, np.ndarray], ends: Mapping[str, int]) -> list[Landmark]:
    """The limb-joint landmarks (:data:`LIMB_JOINT_LANDMARKS`) whose joint and arc ends are known.

    Parameters
    ----------
    loop : (n, 2) array_like of float
        Closed loop, counter-clockwise, y up.
    joints : mapping of str -> (2,) array_like
        SCREEN-side joint roles (:func:`screen_roles`) -> positions in the loop's frame.
    ends : mapping of str -> int
        Landmark name (:data:`LANDMARK_ORDER`) -> position in the loop.

    Returns
    -------
    list of Landmark
        Each the interior point of its arc nearest to its joint, when within
        :data:`LIMB_JOINT_REACH` heights of it (no direction).
    """
    loop = np.asarray(loop, dtype=np.float64)
    n = loop.shape[0]
    height = float(np.ptp(loop[:, 1])) or 1.0
    out = []
    for name, (role, a, b) in LIMB_JOINT_LANDMARKS.items():
        if role not in joints or a not in ends or b not in ends:
            continue
        arc = _arc(n, int(ends[a]), int(ends[b]))
        if arc.size < 3 or arc.size > n // 2:
            continue
        inner = arc[1:-1]
        d = np.linalg.norm(loop[inner] - np.asarray(joints[role], dtype=np.float64).reshape(2), axis=1)
        k = int(np.argmin(d))
        if d[k] <= LIMB_JOINT_REACH * height:
            out.append(Landmark(name, int(inner[k]), None))
    return out


def find_landmarks(
    loop, joints: Mapping[str, np.ndarray] | None = None, *, what: str = "loop", limb_joints: bool = False
) -> list[Landmark]:
    """Find the landmarks of :data:`LANDMARK_ORDER` on a closed counter-clockwise loop.

    Parameters
    ----------
    loop : (n, 2) array_like of float
        Closed loop, counter-clockwise, y up (front view space or y-up pixels), n >= 24.
    joints : mapping of str -> (2,) array_like, optional
        SCREEN-side joint roles (see :func:`screen_roles`) -> positions in the loop's frame. Each
        landmark uses the joints it needs when present and falls back to geometry otherwise (module
        docstring).
    what : str
        Name of the loop in error and log messages.
    limb_joints : bool
        Also the limb-joint landmarks (:data:`LIMB_JOINT_LANDMARKS`) of the joints given.

    Returns
    -------
    list of Landmark
        In loop order (:data:`FULL_ORDER`) starting from ``head_top``, strictly cyclically increasing positions; a
        landmark that would break that order is dropped with a logged warning.

    Raises
    ------
    CorrespondenceError
        The loop is not (n, 2) finite with n >= 24, or is clockwise.
    """
    loop = np.asarray(loop, dtype=np.float64)
    if loop.ndim != 2 or loop.shape[1] != 2 or loop.shape[0] < 24 or not np.all(np.isfinite(loop)):
        raise CorrespondenceError(
            f"{what}: landmarks need a finite (n, 2) loop with n >= 24, got shape {loop.shape}"
        )
    if signed_area(loop) <= 0:
        raise CorrespondenceError(
            f"{what}: loop is clockwise (or degenerate); landmarks need a counter-clockwise loop"
        )
    n = loop.shape[0]
    J = {k: np.asarray(v, dtype=np.float64).reshape(2) for k, v in (joints or {}).items()}
    lo, hi = loop.min(axis=0), loop.max(axis=0)
    height = float(hi[1] - lo[1]) or float(hi[0] - lo[0])
    cx = 0.5 * float(lo[0] + hi[0])
    seg = np.linalg.norm(np.roll(loop, -1, axis=0) - loop, axis=1)
    per_pt = seg.sum() / n
    refine_w = max(2, int(round(0.015 * seg.sum() / per_pt)))
    found: dict[str, Landmark] = {"head_top": _head_top(loop, J, height)}
    for side, s in _SIDES:
        found[f"{side}_hand"] = _hand_tip(loop, J, side, s, height)
        found[f"{side}_foot"] = _foot(loop, J, side, s, height, cx)
    arc = _arc(n, found["screen_left_foot"].index, found["screen_right_foot"].index)
    if arc.size >= 3:  # the crotch: highest point between the feet (screen-left foot -> screen-right, CCW)
        inner = arc[1:-1]
        found["crotch"] = Landmark("crotch", int(inner[np.argmax(loop[inner, 1])]), np.array([0.0, 1.0]))
    for step in (_armpit, _shoulder, _neck_side):
        for side, s in _SIDES:
            lm = step(loop, J, found, side, s)
            if lm is not None:
                found[lm.name] = lm
    for lm in found.values():
        if lm.direction is not None:
            lm.index = refine_extremal(loop, lm.index, lm.direction, refine_w)
    if limb_joints:
        ends = {k: lm.index for k, lm in found.items()}
        found.update({lm.name: lm for lm in limb_joint_landmarks(loop, J, ends)})

    ordered = [found[k] for k in FULL_ORDER if k in found]
    idx = np.array([lm.index for lm in ordered], dtype=np.float64)
    keep = cyclic_order_keep(idx, float(n))
    for lm, k in zip(ordered, keep):
        if not k:
            log.warning(
                "%s: landmark %s at position %d breaks the loop order; dropped", what, lm.name, lm.index
            )
    return [lm for lm, k in zip(ordered, keep) if k]


def skeleton_landmarks(
    loop,
    joints_xy,
    joint_names: Sequence[str],
    parents,
    *,
    what: str = "silhouette",
    limb_joints: bool = False,
) -> list[Landmark]:
    """Landmarks of a silhouette loop guided by the template's skeleton.

    Parameters
    ----------
    loop : (n, 2) array_like of float
        Silhouette loop positions in front view space, counter-clockwise.
    joints_xy : (J, 2) array_like of float
        Front-view positions of the joints.
    joint_names : sequence of str, length J
    parents : (J,) array_like of int
    limb_joints : bool
        See :func:`find_landmarks`.

    Returns
    -------
    list of Landmark
        See :func:`find_landmarks`.

    Raises
    ------
    CorrespondenceError
        Shapes disagree, or the loop is unusable.
    """
    xy = np.asarray(joints_xy, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2 or xy.shape[0] != len(joint_names):
        raise CorrespondenceError(f"joints_xy must be ({len(joint_names)}, 2), got shape {xy.shape}")
    roles = joint_roles(joint_names, parents)
    joints = screen_roles({r: xy[j] for r, j in roles.items()})
    return find_landmarks(loop, joints, what=what, limb_joints=limb_joints)
