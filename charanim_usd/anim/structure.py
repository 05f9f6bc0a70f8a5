"""Joint roles from a humanoid skeleton's shape when its names do not tell them (no pxr).

:func:`roles_from_structure` reads the hierarchy and one pose (joint positions); leaf joints that
are End Sites in all but name (``HeadTop_End``, given by the caller) are left out:

1. The *hips* is the first joint, down from the root, with two or more children. Its branch with
   the most joints is the spine (it carries the arms and the head); of the others (a branch that
   itself forks into two, a pelvis joint carrying both legs, is opened), the two whose end reaches
   lowest along the body's up (hips -> chest) are the legs.
2. Up the spine (following the child with the largest subtree) the *chest* is the first joint with
   two children of three or more joints each. The arms are the largest two of its children with
   subtrees of equal size (mirror limbs; else the two largest); of the others, the one whose
   subtree reaches highest is the neck and head. Spine joints between the hips and the chest are ``spine``,
   ``spine1``, ``spine2`` from the bottom.
3. A limb chain (following the child with the largest subtree; at a fork into several equal toes,
   the middle one) is cut into *bones*: zero-length runs count as their first joint, and the chain
   is cut only where it turns by more than 12 degrees, so a twist or roll joint inside a segment
   (MakeHuman's ``upperarm01`` -> ``upperarm02`` -> ``lowerarm01``) gets no role; a bone at least
   twice as long as its neighbours that holds inner joints is a straight limb (knee or elbow unbent
   at rest) and is cut at its inner joint nearest half its length. The two long bones are the
   consecutive pair of largest summed length: for a leg ``thigh``, ``shin``, then ``foot`` and
   ``toe`` at the ends of that bone and the next, and ``hip`` (a pelvis side joint) for the chain's
   first joint before them; for an arm ``upperarm``, ``forearm``, ``hand``, and ``clavicle`` before
   (a collar in line with the upper arm gives it its first segment); an arm whose chain forks into
   fingers has its hand at the fork and the two bones before it.
4. The neck chain: the first joint is ``neck`` and the next ``neck1``; ``head`` is the first joint
   of the chain with two or more children (eyes, jaw, head top), else its last joint (zero-length
   end joints counting as it).
5. Left and right: the character's left is ``up x forward``, forward being the direction the toes
   point from the feet; without toe joints the direction the knees stand out of their hip-ankle
   lines (knees bend forward), and with straight legs too the horizontal +Z of the BVH convention.
"""

from __future__ import annotations

import numpy as np

from charanim_usd.core.hierarchy import children, subtree_sizes

__all__ = ["roles_from_structure"]


def _subtree(j, kids):
    out, stack = [], [j]
    while stack:
        k = stack.pop()
        out.append(k)
        stack.extend(kids[k])
    return out


def _chain(j, kids, size, pos=None):
    """Joints from ``j`` down the child with the largest subtree; among children of equal largest
    subtrees (toes), with ``pos``, the one pointing most as all the children's mean direction (the middle toe)."""
    out = [j]
    while kids[out[-1]]:
        top = max(size[k] for k in kids[out[-1]])
        tied = [k for k in kids[out[-1]] if size[k] == top]
        if pos is not None and len(tied) > 2:
            mean = np.mean([_unit(pos[k] - pos[out[-1]]) for k in kids[out[-1]]], axis=0)
            out.append(max(tied, key=lambda k: float(_unit(pos[k] - pos[out[-1]]) @ mean)))
        else:
            out.append(min(tied))
    return out


def _unit(v):
    n = np.linalg.norm(v)
    return v / n if n > 0 else v


def roles_from_structure(parents, positions, ends=()) -> dict:
    """Roles (:data:`charanim_usd.anim.profiles.ROLES`) of a humanoid's joints from its shape.

    Parameters
    ----------
    parents : sequence of int, length J
        Parents precede children.
    positions : ndarray, shape (J, 3)
        Joint positions of one pose with the body upright (a rest pose, or a frame of the motion when
        the rest pose is not a standing figure), any up axis.
    ends : collection of int
        Leaf joints that are End Sites in all but name (``HeadTop_End``: joints whose rotation never
        changes); they are left out of the chains, so a chain's last joint is the head or the hand.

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
    ends = {int(j) for j in ends}
    kids = [[k for k in ks if k not in ends] for ks in children(parents)]
    size = subtree_sizes([-1 if j in ends else p for j, p in enumerate(parents)])
    roots = [j for j in range(J) if parents[j] < 0]
    hips = max(roots, key=lambda j: (size[j], -j))
    while len(kids[hips]) == 1:
        hips = kids[hips][0]
    if len(kids[hips]) < 2:
        return {}
    branches = sorted(kids[hips], key=lambda k: (-size[k], k))
    spine0, others = branches[0], branches[1:]
    # up: hips -> chest (the spine's first fork into two large branches), else -> the spine's centroid
    # (hanging arms with many joints can pull the centroid below the hips)
    top = next((j for j in _chain(spine0, kids, size) if sum(size[k] >= 3 for k in kids[j]) >= 2), None)
    up = _unit(pos[top] - pos[hips]) if top is not None else np.zeros(3)
    if np.linalg.norm(up) == 0:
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
    head = next((j for j in nchain if len(kids[j]) >= 2), _nodes(nchain, pos)[-1])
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


def _nodes(chain, pos):
    """The chain's joints with each zero-length run kept as its first joint (positions (J, 3))."""
    span = float(np.linalg.norm(np.ptp(pos[chain], axis=0))) or 1.0
    out = [chain[0]]
    for j in chain[1:]:
        if np.linalg.norm(pos[j] - pos[out[-1]]) >= 1e-3 * span:
            out.append(j)
    return out


def _runs(nodes, pos, straight):
    """Split ``nodes`` into runs (lists of nodes) at each junction turning more than ``straight`` degrees.

    A twist or roll joint (a joint whose bone continues its parent's, as ``upperarm01`` ->
    ``upperarm02``) turns by a few degrees at most, so it stays inside the run of its limb segment.
    """
    runs = [[nodes[0]]]
    cos_max = np.cos(np.radians(straight))
    for k in range(1, len(nodes)):
        if k >= 2:
            a = _unit(pos[nodes[k - 1]] - pos[nodes[k - 2]])
            b = _unit(pos[nodes[k]] - pos[nodes[k - 1]])
            if float(a @ b) < cos_max:
                runs.append([nodes[k - 1]])
        runs[-1].append(nodes[k])
    return runs


def _length(run, pos):
    return float(sum(np.linalg.norm(pos[b] - pos[a]) for a, b in zip(run, run[1:])))


def _split_middle(run, pos):
    """Two runs from one, cut at its inner node nearest half its length (a straight limb's knee or
    elbow: the bones either side of it are of about equal length, twist joints sit off the middle)."""
    total = _length(run, pos)
    at = [_length(run[: k + 1], pos) for k in range(1, len(run) - 1)]
    k = 1 + int(np.argmin([abs(a - 0.5 * total) for a in at]))
    return [run[: k + 1], run[k:]]


def _bones(nodes, pos):
    """Runs of one limb (lists of nodes from the joint to the next bone's start), straight limbs cut in two.

    A run at least twice as long as each neighbouring run and holding inner nodes is a straight limb
    (a rest pose with the knee or elbow unbent): it is cut at its middle (:func:`_split_middle`).
    """
    runs = _runs(nodes, pos, 12.0)
    k = 0
    while k < len(runs):
        run = runs[k]
        n = [_length(r, pos) for r in runs[max(k - 1, 0) : k] + runs[k + 1 : k + 2]]
        if len(run) > 2 and all(_length(run, pos) >= 2.0 * x for x in n):
            runs[k : k + 1] = _split_middle(run, pos)
            k += 2
        else:
            k += 1
    return runs


def _limb(branch, kids, size, pos, names) -> dict:
    """Joint -> part of one limb chain: ``names`` = (before, long 1, long 2, end, after the end).

    The chain (zero-length runs kept as their first joint) is cut into bones where it turns
    (:func:`_bones`), so twist and roll joints inside a segment get no part. For an arm
    (``names[4]`` None) whose chain has a joint with two or more children past its second joint (a
    hand with fingers), that joint is the hand and the two bones before it the long ones; else the
    longest consecutive pair of bones decides. The joint before the first long bone is the chain's
    first (a collar or pelvis side joint). A first long bone starting at the chain's first joint and
    holding inner joints gives its first segment to that joint for an arm (a collar in line with the
    upper arm: twist joints come after the collar), for a leg when it is over 1.35 times the second.
    """
    chain = _chain(branch, kids, size, pos)
    end = None
    if names[4] is None:
        end = next((k for k in range(2, len(chain)) if len(kids[chain[k]]) >= 2), None)
    nodes = _nodes(chain if end is None else chain[: end + 1], pos)
    if len(nodes) < 3:
        return {}
    bones = _bones(nodes, pos)
    if end is not None:
        i = len(bones) - 2
        if i < 0:
            return {}
    else:
        lens = [_length(b, pos) for b in bones]
        i = max(range(len(bones) - 1), key=lambda k: (lens[k] + lens[k + 1], -k), default=None)
        if i is None:
            return {}
    upper, lower = bones[i], bones[i + 1]
    arm = names[4] is None
    if upper[0] == chain[0] and len(upper) > 2 and (arm or _length(upper, pos) > 1.35 * _length(lower, pos)):
        upper = upper[1:]
    out = {upper[0]: names[1], lower[0]: names[2], lower[-1]: names[3]}
    if upper[0] != chain[0]:
        out[chain[0]] = names[0]
    if names[4] is not None and i + 2 < len(bones):
        out[bones[i + 2][-1]] = names[4]
    return out


def _sided(out, branches, roles, pos, left) -> None:
    """Add the roles of two mirror limbs to ``out``, ``l_`` for the one whose joints lie further along ``left``."""
    side = [float(pos[list(r)].mean(axis=0) @ left) if r else 0.0 for r in roles]
    order = ("l", "r") if side[0] >= side[1] else ("r", "l")
    for s, r in zip(order, roles):
        for j, part in r.items():
            out[j] = f"{s}_{part}"
