"""Joint roles from a humanoid skeleton's shape when its names do not tell them (no pxr).

:func:`roles_from_structure` reads the hierarchy and one pose (joint positions):

1. The *hips* is the first joint, down from the root, with two or more children. Its branch with
   the most joints is the spine (it carries the arms and the head); of the others (a branch that
   itself forks into two, a pelvis joint carrying both legs, is opened), the two whose end reaches
   lowest along the body's up (hips -> centroid of the spine branch) are the legs.
2. Up the spine (following the child with the largest subtree) the *chest* is the first joint with
   two children of three or more joints each. The arms are the largest two of its children with
   subtrees of equal size (mirror limbs; else the two largest); of the others, the one whose
   subtree reaches highest is the neck and head. Spine joints between the hips and the chest are ``spine``,
   ``spine1``, ``spine2`` from the bottom.
3. A limb chain (following the child with the largest subtree) has its two long bones where the sum
   of two consecutive segment lengths is largest: for a leg ``thigh``, ``shin``, then ``foot`` and
   ``toe`` after them and ``hip`` (a pelvis side joint) before; for an arm ``upperarm``, ``forearm``,
   ``hand``, and ``clavicle`` before; an arm whose chain forks into fingers has its hand at the fork.
4. The neck chain: the first joint is ``neck`` and the next ``neck1``; ``head`` is the first joint
   of the chain with two or more children (eyes, jaw, head top), else its last joint.
5. Left and right: the character's left is ``up x forward``, forward being the direction the toes
   point from the feet; without toe joints the direction the knees stand out of their hip-ankle
   lines (knees bend forward), and with straight legs too the horizontal +Z of the BVH convention.
"""

from __future__ import annotations

import numpy as np

__all__ = ["roles_from_structure"]


def _children(parents):
    kids = [[] for _ in parents]
    for j, p in enumerate(parents):
        if p >= 0:
            kids[p].append(j)
    return kids


def _sizes(parents):
    size = np.ones(len(parents), dtype=int)
    for j in range(len(parents) - 1, -1, -1):
        if parents[j] >= 0:
            size[parents[j]] += size[j]
    return size


def _subtree(j, kids):
    out, stack = [], [j]
    while stack:
        k = stack.pop()
        out.append(k)
        stack.extend(kids[k])
    return out


def _chain(j, kids, size):
    out = [j]
    while kids[out[-1]]:
        out.append(max(kids[out[-1]], key=lambda k: (size[k], -k)))
    return out


def _long_pair(chain, pos):
    """Index ``i`` of the chain where segments ``i`` and ``i + 1`` are longest together (a joint follows)."""
    seg = np.linalg.norm(np.diff(pos[chain], axis=0), axis=1)
    best, best_len = None, -1.0
    for i in range(len(chain) - 2):
        s = seg[i] + seg[i + 1]
        if s > best_len + 1e-9:
            best, best_len = i, s
    return best


def _unit(v):
    n = np.linalg.norm(v)
    return v / n if n > 0 else v


def roles_from_structure(parents, positions) -> dict:
    """Roles (:data:`charanim_usd.anim.profiles.ROLES`) of a humanoid's joints from its shape.

    Parameters
    ----------
    parents : sequence of int, length J
        Parents precede children.
    positions : ndarray, shape (J, 3)
        Joint positions of one pose with the body upright (a rest pose, or a frame of the motion when
        the rest pose is not a standing figure), any up axis.

    Returns
    -------
    dict of int to str
        Joint index -> role; empty when the skeleton has no hips with a spine and two legs.
    """
    parents = [int(p) for p in parents]
    pos = np.asarray(positions, dtype=np.float64)
    J = len(parents)
    if J < 6:
        return {}
    kids, size = _children(parents), _sizes(parents)
    roots = [j for j in range(J) if parents[j] < 0]
    hips = max(roots, key=lambda j: (size[j], -j))
    while len(kids[hips]) == 1:
        hips = kids[hips][0]
    if len(kids[hips]) < 2:
        return {}
    branches = sorted(kids[hips], key=lambda k: (-size[k], k))
    spine0, others = branches[0], branches[1:]
    up = _unit(pos[_subtree(spine0, kids)].mean(axis=0) - pos[hips])
    if len(others) == 1:  # a pelvis joint carrying both legs
        j = others[0]
        while len(kids[j]) == 1:
            j = kids[j][0]
        others = kids[j]
    if len(others) < 2 or not np.any(up):
        return {}
    low = {b: float(min(pos[_subtree(b, kids)] @ up)) for b in others}
    legs = sorted(others, key=lambda b: (low[b], b))[:2]
    out: dict = {hips: "hips"}
    leg_roles = [_limb(b, kids, size, pos, ("hip", "thigh", "shin", "foot", "toe")) for b in legs]
    # forward: from the feet to the toes; left = up x forward
    fwd = np.zeros(3)
    for r in leg_roles:
        inv = {v: k for k, v in r.items()}
        if "foot" in inv and "toe" in inv:
            fwd += pos[inv["toe"]] - pos[inv["foot"]]
    fwd -= (fwd @ up) * up
    if np.linalg.norm(fwd) < 1e-9:
        # no toes: the knees bend forward (the knee ahead of its hip-ankle line), when they bend
        bend = np.zeros(3)
        for r in leg_roles:
            inv = {v: k for k, v in r.items()}
            if all(k in inv for k in ("thigh", "shin", "foot")):
                bend += pos[inv["shin"]] - 0.5 * (pos[inv["thigh"]] + pos[inv["foot"]])
        bend -= (bend @ up) * up
        leg = np.ptp(pos, axis=0).max()
        fwd = bend if np.linalg.norm(bend) > 0.01 * leg else np.array([0.0, 0.0, 1.0]) - up[2] * up
    left = np.cross(up, _unit(fwd))
    _sided(out, legs, leg_roles, pos, left)

    chain = _chain(spine0, kids, size)
    chest = None
    for j in chain:
        if sum(size[k] >= 3 for k in kids[j]) >= 2:
            chest = j
            break
    if chest is None:
        return out
    for j, role in zip(chain[: chain.index(chest)], ("spine", "spine1", "spine2")):
        out[j] = role
    out[chest] = "chest"
    arms = _arms(kids[chest], size)
    rest = [k for k in kids[chest] if k not in arms]
    if not rest:
        return out
    top = {k: float(max(pos[_subtree(k, kids)] @ up)) for k in rest}
    neck = max(rest, key=lambda k: (top[k], -k))
    if len(arms) == 2:
        arm_roles = [
            _limb(b, kids, size, pos, ("clavicle", "upperarm", "forearm", "hand", None)) for b in arms
        ]
        _sided(out, arms, arm_roles, pos, left)
    nchain = _chain(neck, kids, size)
    head = next((j for j in nchain if len(kids[j]) >= 2), nchain[-1])
    before = nchain[: nchain.index(head)]
    for j, role in zip(before, ("neck", "neck1")):
        out[j] = role
    out[head] = "head"
    return out


def _arms(children, size) -> list:
    """The two arms among the chest's children: the largest pair of equal subtree sizes (mirror
    limbs), else the two largest subtrees."""
    by_size = sorted(children, key=lambda k: (-size[k], k))
    for a, b in zip(by_size, by_size[1:]):
        if size[a] == size[b] and size[a] >= 3:
            return [a, b]
    return by_size[:2]


def _limb(branch, kids, size, pos, names) -> dict:
    """Joint -> part of one limb chain: ``names`` = (before, long 1, long 2, end, after the end).

    For an arm (``names[4]`` None) whose chain has a joint with two or more children past its second
    joint (a hand with fingers), that joint (or the first joint of a zero-length run ending at it)
    is the hand and the two bones before it the long ones; else the longest consecutive pair decides.
    """
    chain = _chain(branch, kids, size)
    i = _long_pair(chain, pos)
    if names[4] is None:
        hand = next((k for k in range(2, len(chain)) if len(kids[chain[k]]) >= 2), None)
        span = float(np.linalg.norm(np.ptp(pos[chain], axis=0))) or 1.0
        if hand is not None:
            while hand > 2 and np.linalg.norm(pos[chain[hand]] - pos[chain[hand - 1]]) < 1e-3 * span:
                hand -= 1
            i = hand - 2
    if i is None:
        return {}
    out = {chain[i]: names[1], chain[i + 1]: names[2], chain[i + 2]: names[3]}
    if i >= 1:
        out[chain[i - 1]] = names[0]
    if names[4] is not None and i + 3 < len(chain):
        out[chain[i + 3]] = names[4]
    return out


def _sided(out, branches, roles, pos, left) -> None:
    """Add the roles of two mirror limbs to ``out``, ``l_`` for the one whose joints lie further along ``left``."""
    side = [float(pos[list(r)].mean(axis=0) @ left) if r else 0.0 for r in roles]
    order = ("l", "r") if side[0] >= side[1] else ("r", "l")
    for s, r in zip(order, roles):
        for j, part in r.items():
            out[j] = f"{s}_{part}"
