"""Retarget a BVH motion onto any skeleton: rest-pose alignment, root motion (no pxr).

Which source joint drives which target joint is the joint map of :mod:`charanim_usd.anim.jointmap`.

Method
------
Both skeletons are put in one *common frame*: Y up, the character's left along +X, facing +Z (the
front view space of the fitted character). The source (a BVH) is converted with
:func:`charanim_usd.anim.bvh.to_stage_space` (its up axis detected from the spine, or given), the
target with its ``front`` matrix (skeleton space -> front view); each is then turned about Y by a
multiple of 90 degrees so that its left-right axis (mean of the left minus right joints of the
paired roles) is +X (:func:`facing_rotation`). Only rotations (and the target's ``front`` scale)
enter these frames, so bone directions are comparable.

For every mapped target joint ``j`` with source joint ``s`` (column-vector rotations, world =
common frame, ``G`` a joint's world orientation, subscript 0 the rest pose)::

    G_t[j](f) = S_j(f) * D_s(f) * A_j * G_t0[j]      with   D_s(f) = G_s[s](f) * G_s0[s]^-1

* ``D_s`` is the source joint's world-space motion relative to its own rest pose.
* ``A_j`` is the *rest alignment*, computed once, parents first: the nearest mapped ancestor's
  alignment ``A_p`` (so no joint is rolled about its bone against its parent), then the swing that
  turns the target's rest bone direction (turned by ``A_p``) onto the source's (so a T-pose source
  drives an A-pose target), then, for a joint with several branches (hips, chest), the twist about
  that bone that best aligns the other branches (least squares, in the plane normal to the bone).
  The source's "rest" (``source_bind``) is what the caller gives: the pipeline gives a frame of
  the motion (``rest_reference=False``, :func:`charanim_usd.anim.pipeline.retarget_motion`), a
  world pose, so the result does not depend on the file's joint frames. If every source joint's
  frame is turned by a constant ``C_s`` (joint orients baked into the channels), ``G'_s = G_s C_s``
  at every frame, so ``D'_s = G'_s(f) G'_s(f0)^-1 = D_s`` and the positions at ``f0`` are the same:
  the result is identical. The file's own rest pose (all channels zero) does not have this
  property: its world rotations are the identity whatever the frames, so a turned file's rest
  pose is another figure (a line of +X offsets), and even two files whose rest poses have the same
  shape can differ by a turn of each limb joint about its bone.
* ``S_j(f)`` is a per-frame swing that makes the main bone direction exact when the source has
  joints between ``s`` and the bone's end that the target lacks (e.g. CMU's Spine between LowerBack
  and Spine1 for a target with fewer spine joints); it is the identity for a rigid source bone, and
  it is not applied when the main bone is *extended* (below): the joint then turns exactly as its
  source joint does.

A *bone* of ``j`` is the segment to the first mapped joint ``c`` down each branch of the target
(unmapped joints between them keep their rest pose, so the segment is rigid with ``j``). A
zero-length target segment is not a bone (its end joint carries its own bones). A zero-length
source segment (CMU's Neck and collars sit on Spine1, its LHipJoint and LowerBack on Hips) is
*extended* down the source chain (to the child with the largest subtree) until it has a length; it
orients the joint at rest but is not a bone of the accuracy figure (:attr:`Bone.primary` is False),
since the source gives it no direction. The *main* bone of ``j`` is the branch most aligned with the
bone coming into ``j`` (or with up for the root).

Several branches of one joint (hips -> spine and thighs, chest -> neck and shoulders) cannot all be
aligned by a rotation when the angles between them differ between the source and target rest poses
(CesiumMan's shoulders sit 10-20 degrees away from where CMU's chest -> arm segments point). So:

1. The joint's rotation is the weighted best fit of its branches with the main one weighted
   infinitely: the swing that aligns the main bone, then the twist about it that best aligns the
   others (least squares, in the plane normal to the bone).
2. For each remaining side branch ``j -> c`` with a real source segment, ``c``'s local translation
   (in its parent's frame) is turned, keeping its length, so that ``j -> c`` points exactly along the
   source's ``s -> src(c)`` at every frame (:meth:`Retargeter._offsets`). UsdSkel animations carry
   per-joint translations, so this is an ordinary animation; no bone stretches.

What an animator sees: the pelvis and the chest turn exactly as the source's pelvis and chest (not
with its lower back or neck, which is why extended main bones get no per-frame swing), and the
shoulder and hip sockets move on the chest and pelvis only as the source's collar and hip joints
move; with the CMU files, whose collars hold still, the socket offset is a constant turn (the rest
mismatch, about 7-20 degrees, up to 2 % of the height on CesiumMan) and does not move from frame
to frame. Targets whose side branches already match (the bundled template) are untouched. Every
mapped bone of the accuracy figure then has the source's world direction at every frame.

A joint without a bone (a hand, a head) applies ``D_s`` after its ancestor's ``A_p``. Unmapped target joints keep their
rest local rotation and translation. World orientations are turned into local ones through the
target hierarchy.

Root motion: the top mapped joint (normally the hips) takes the translation. Horizontally it moves
by the source root's travel since the first frame times ``k``, the ratio of hip heights (target
hip height over the source's, both measured with the target posed in the source's rest pose, from
the root down to the lowest foot joint), so the stride fits the new legs; ``in_place`` removes it.
Vertically, the source's foot clearance (height of its lowest foot joint, each foot joint counted
above its own rest height, over the motion's floor, see :func:`_floor`) times ``k`` becomes the
height of the target's lowest point above its rest ground (the lowest skinned point near the feet
when the mesh is given, else the lowest foot joint), and the root is placed accordingly through the
target's own leg pose:
the feet stay on the ground (no floating, no sinking) even when leg proportions differ, and this
equals scaling the root height by ``k`` when they do not. *Foot joints* are the mapped target joints
whose rest height is within 15 % of the root's height above the lowest mapped joint. Before the
root is placed, the legs are turned apart where the ankles come too close (``legs``,
:class:`~charanim_usd.anim.legs.FeetApart`).

Quaternions are ``(w, x, y, z)`` and matrices exchanged with callers follow USD's row-vector
convention (:mod:`charanim_usd.core.rotations`); inside, orientations are scipy ``Rotation`` objects,
which act on column vectors (the formulas above are written in those terms).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from charanim_usd.anim.legs import FeetApart
from charanim_usd.core.hierarchy import children
from charanim_usd.core.rotations import nearest_rotation, sign_continuous, slerp, swing_quat
from charanim_usd.errors import RetargetError

__all__ = [
    "detect_up_axis",
    "facing_rotation",
    "Retargeter",
    "Retargeted",
    "resample",
]

log = logging.getLogger(__name__)

_LR_PARTS = ("hip", "thigh", "shin", "foot", "upperarm", "forearm", "hand", "clavicle", "toe")


# ---------------------------------------------------------------------------------------- frames
def detect_up_axis(rest_positions, roles) -> str:
    """Up axis of a BVH from its rest pose: the axis the spine (hips -> chest/neck/head) runs along.

    Parameters
    ----------
    rest_positions : ndarray, shape (J, 3)
        Rest joint positions in BVH space.
    roles : dict of int to str

    Returns
    -------
    str
        ``"Z"`` when the spine runs along +Z, else ``"Y"`` (also when the roles are not enough).
    """
    idx = {r: i for i, r in roles.items()}
    if "hips" not in idx:
        return "Y"
    for top in ("head", "neck1", "neck", "chest", "spine1", "spine"):
        if top in idx:
            v = np.asarray(rest_positions[idx[top]]) - np.asarray(rest_positions[idx["hips"]])
            if np.linalg.norm(v) > 0:
                axis = int(np.argmax(np.abs(v)))
                return "Z" if axis == 2 and v[2] > 0 else "Y"
    return "Y"


def facing_rotation(positions, roles) -> np.ndarray:
    """Turn about Y, by a multiple of 90 degrees, taking the character's left to +X.

    Parameters
    ----------
    positions : ndarray, shape (J, 3)
        Rest joint positions in a Y-up space.
    roles : dict of int to str
        Joint roles; the left-right axis is the mean of ``l_* - r_*`` over paired roles.

    Returns
    -------
    ndarray, shape (3, 3)
        Row-vector rotation (``p @ R``); the identity when no pair is known.
    """
    idx = {r: i for i, r in roles.items()}
    vecs = [
        positions[idx["l_" + p]] - positions[idx["r_" + p]]
        for p in _LR_PARTS
        if "l_" + p in idx and "r_" + p in idx
    ]
    if not vecs:
        return np.eye(3)
    v = np.mean(vecs, axis=0)
    ang = math.atan2(-v[2], v[0])  # angle of the left vector from +X, turning about +Y
    k = int(round(ang / (math.pi / 2))) % 4
    c, s = [(1, 0), (0, 1), (-1, 0), (0, -1)][k]
    # rotate by -ang about Y (column vector): x' = c x - s z ... written as a row-vector matrix
    rot = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]]).T
    return rot


def _swing(a, b):
    """Rotations (scipy) taking unit vectors ``a`` to ``b``, shapes (..., 3), the shortest arc."""
    return Rotation.from_quat(swing_quat(a, b), scalar_first=True)


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _subtree_sums(parents, counts):
    """Sum of ``counts`` (J,) over each joint's subtree, itself included; parents precede children."""
    total = np.array(counts, dtype=int)
    for j in range(len(parents) - 1, -1, -1):
        if parents[j] >= 0:
            total[parents[j]] += total[j]
    return total


def _check_order(parents, what):
    for j, p in enumerate(parents):
        if p >= j:
            raise RetargetError(
                f"{what}: joint {j} comes before its parent {p}; parents must precede children"
            )


# ---------------------------------------------------------------------------------------- solver
@dataclass
class Bone:
    """A target segment ``joint -> child`` driven by the source segment ``source -> source_end``.

    Attributes
    ----------
    joint, child : int
        Target joints; ``joint`` is ``child``'s nearest mapped ancestor.
    source, source_end : int
        Source joints: those mapped to ``joint`` and ``child``, or for an *extended* segment (the
        source's ``child`` joint sits on its ``joint``) a joint further down the source chain.
    primary : bool
        True for a mapped bone of the accuracy figure (its source segment has a length): its world
        direction is the source's at every frame. False for an extended segment, which only orients
        the joint in the rest alignment.
    main : bool
        True for the branch that orients ``joint``; False for a side branch, whose ``child``
        translation is turned instead.
    """

    joint: int
    child: int
    source: int
    source_end: int
    primary: bool
    main: bool = True


@dataclass
class Retargeted:
    """A retargeted motion in the target's joint order, ready for a SkelAnimation.

    Attributes
    ----------
    translations : ndarray, shape (F, J, 3)
        Joint-local translations (skeleton units).
    rotations : ndarray, shape (F, J, 4)
        Joint-local unit quaternions ``(w, x, y, z)``, sign-continuous over frames.
    scales : ndarray, shape (J, 3)
        Joint-local scales (those of the rest pose).
    root : int
        Index of the target joint carrying the root motion.
    hip_ratio : float
        ``k``, target hip height over source hip height.
    bones : list of Bone
    source_to_common : ndarray, shape (3, 3)
        Row-vector rotation from the source's Y-up stage space to the common frame.
    target_to_common : ndarray, shape (4, 4)
        Row-vector transform from the target's skeleton space to the common frame.
    """

    translations: np.ndarray
    rotations: np.ndarray
    scales: np.ndarray
    root: int
    hip_ratio: float
    bones: list
    source_to_common: np.ndarray
    target_to_common: np.ndarray

    @property
    def num_frames(self) -> int:
        return int(self.translations.shape[0])


class Retargeter:
    """Retarget source joint motion onto a target skeleton (the method of the module docstring).

    The constructor precomputes the common frames, the bones, the rest alignments and the hip
    ratio; :meth:`solve` maps any number of frames.

    Parameters
    ----------
    source_parents : array-like, shape (Js,), int
        Parents precede children.
    source_bind : ndarray, shape (Js, 4, 4)
        Source rest pose, joint-to-stage transforms (Y up; ``SkelSpaceMotion.bind``).
    target_parents : array-like, shape (Jt,), int
    target_bind : ndarray, shape (Jt, 4, 4)
        Target bind transforms, skeleton space. Its rest local transforms are taken as
        ``bind_j @ inv(bind_parent)`` (the pose the meshes are bound in).
    pairs : dict of int to int
        Target joint -> source joint (:attr:`charanim_usd.anim.jointmap.JointMap.pairs`).
    source_to_common : ndarray, shape (3, 3)
        Row-vector rotation, source stage space -> common frame.
    target_to_common : ndarray, shape (4, 4)
        Row-vector transform, target skeleton space -> common frame.
    foot_joints : sequence of int, optional
        Target joints used for ground contact; by default the mapped joints near the ground.
    ground_points : tuple (points (n, 3), joint_indices (n, k), joint_weights (n, k)), optional
        The target's skinned rest points (skeleton space, bind pose) with their influences (target
        joint indices, weights summing to 1). When given, the target's ground contact is the lowest
        skinned point near the feet (rest height within 15 % of the root height above the lowest
        point) rather than the lowest foot joint: what a viewer sees touching the ground.
    rest_reference : bool
        True when ``source_bind`` is the source's rest pose; False when it is a frame of the motion
        (a BVH whose rest pose is no standing figure): a joint whose main bone is extended then takes
        its ancestor's rest alignment unchanged (:meth:`_inherited`).
    legs : tuple of two (thigh, foot) target joints, optional
        The left and right legs: the ankles are then kept apart (:class:`~charanim_usd.anim.legs.FeetApart`).
    stand : ndarray, shape (Js, 3), optional
        Source joint positions (stage space) of a pose with both feet down: the source feet's rest
        heights (each foot joint's height above the lowest) are taken there rather than in
        ``source_bind`` (a frame of the motion where a foot may be lifted).

    Raises
    ------
    RetargetError
        No pairs, an index out of range or a hierarchy whose parents do not precede children.
    """

    def __init__(
        self,
        source_parents,
        source_bind,
        target_parents,
        target_bind,
        pairs,
        source_to_common=None,
        target_to_common=None,
        foot_joints=None,
        ground_points=None,
        rest_reference=True,
        legs=None,
        stand=None,
    ):
        self.rest_reference = bool(rest_reference)
        self.sp = np.asarray(source_parents, dtype=int)
        self.tp = np.asarray(target_parents, dtype=int)
        _check_order(self.sp, "source skeleton")
        _check_order(self.tp, "target skeleton")
        sb = np.asarray(source_bind, dtype=np.float64)
        tb = np.asarray(target_bind, dtype=np.float64)
        self.tb = tb
        Js, Jt = len(self.sp), len(self.tp)
        if sb.shape != (Js, 4, 4) or tb.shape != (Jt, 4, 4):
            raise RetargetError(
                f"bind transforms must be (J, 4, 4): got source {sb.shape}, target {tb.shape}"
            )
        self.pairs = {int(t): int(s) for t, s in pairs.items()}
        if not self.pairs:
            raise RetargetError("no mapped joints to retarget")
        for t, s in self.pairs.items():
            if not (0 <= t < Jt and 0 <= s < Js):
                raise RetargetError(f"joint pair ({t}, {s}) out of range ({Jt} target, {Js} source joints)")
        self.cs = np.eye(3) if source_to_common is None else np.asarray(source_to_common, dtype=np.float64)
        self.mt = np.eye(4) if target_to_common is None else np.asarray(target_to_common, dtype=np.float64)
        self.mt_inv = np.linalg.inv(self.mt)
        self.ct = Rotation.from_matrix(nearest_rotation(self.mt[:3, :3]).T)  # column-vector, skel -> common

        # rest poses in the common frame
        self.ps0 = sb[:, 3, :3] @ self.cs
        self.gs0 = Rotation.from_matrix(np.swapaxes(nearest_rotation(sb[:, :3, :3] @ self.cs), -1, -2))
        self.pt0 = tb[:, 3, :3] @ self.mt[:3, :3] + self.mt[3, :3]
        self.gt0 = Rotation.from_matrix(
            np.swapaxes(nearest_rotation(tb[:, :3, :3] @ self.mt[:3, :3]), -1, -2)
        )
        # target rest locals (bind-derived): translation, rotation, scale
        local = tb.copy()
        for j, p in enumerate(self.tp):
            if p >= 0:
                local[j] = tb[j] @ np.linalg.inv(tb[p])
        self.rest_local_t = local[:, 3, :3].copy()
        self.rest_local_s = np.linalg.norm(local[:, :3, :3], axis=2)
        self.rest_local_r = [None] * Jt
        for j, p in enumerate(self.tp):
            self.rest_local_r[j] = (self.gt0[p].inv() * self.gt0[j]) if p >= 0 else self.gt0[j]
        # offset of each joint in its parent's rest frame (common units), for FK
        self.offset = np.zeros((Jt, 3))
        for j, p in enumerate(self.tp):
            if p >= 0:
                self.offset[j] = self.gt0[p].inv().apply(self.pt0[j] - self.pt0[p])

        mapped_pts = np.array([self.pt0[t] for t in self.pairs])
        span = float(np.ptp(mapped_pts, axis=0).max()) if len(mapped_pts) > 1 else 1.0
        self.eps_t = 1e-3 * max(span, 1e-12)
        src_pts = np.array([self.ps0[s] for s in self.pairs.values()])
        self.eps_s = 1e-3 * max(float(np.ptp(src_pts, axis=0).max()) if len(src_pts) > 1 else 1.0, 1e-12)
        self.root = self._root_joint()
        self.bones = []
        self.align = {}
        self.primary = {}
        self.branches = []
        self._build_bones()
        self.inherit = {j: self._inherited(j) for j in self.pairs if j not in self.align}
        low = min(self.pt0[t, 1] for t in self.pairs)
        h = self.pt0[self.root, 1] - low
        if foot_joints is None:
            foot_joints = [t for t in self.pairs if t != self.root and self.pt0[t, 1] - low <= 0.15 * h]
        self.feet = [int(t) for t in foot_joints if int(t) in self.pairs]
        self.ground = float(min(self.pt0[t, 1] for t in self.feet)) if self.feet else None
        if self.feet:
            ps_stand = self.ps0 if stand is None else np.asarray(stand, dtype=np.float64) @ self.cs
            ys = np.array([ps_stand[self.pairs[t], 1] for t in self.feet])
            self.feet_rest_s = ys - ys.min()
            self.feet_rest_t = np.array([self.pt0[t, 1] for t in self.feet]) - self.ground
        self.hip_ratio = self._hip_ratio()
        self.feet_apart = None
        if legs is not None and all(j in self.pairs for leg in legs for j in leg):
            slegs = [(self.pairs[t], self.pairs[f]) for t, f in legs]
            self.feet_apart = FeetApart(self.tp, legs, self.pt0, slegs, self.ps0)
        self.ground_points = None
        if ground_points is not None and self.feet:
            self._set_ground_points(*ground_points, height=h)

    def _set_ground_points(self, points, joint_indices, joint_weights, height):
        """Keep the skinned points near the ground (rest height < 15 % of the root's height)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3) @ self.mt[:3, :3] + self.mt[3, :3]
        ji = np.asarray(joint_indices, dtype=int).reshape(len(pts), -1)
        jw = np.asarray(joint_weights, dtype=np.float64).reshape(len(pts), -1)
        if len(pts) == 0:
            return
        low = pts[:, 1].min()
        keep = pts[:, 1] - low <= 0.15 * max(height, 1e-12)
        self.mesh_ground = float(low)
        self.ground_points = pts[keep]
        self.ground_ji = ji[keep]
        self.ground_jw = jw[keep]
        # each influence's rest offset in its joint's rest frame
        self.ground_local = np.stack(
            [
                self.gt0[self.ground_ji[:, i]]
                .inv()
                .apply(self.ground_points - self.pt0[self.ground_ji[:, i]])
                for i in range(ji.shape[1])
            ],
            axis=1,
        )  # (n, k, 3)

    def _lowest_point(self, rots, pos) -> np.ndarray:
        """Lowest height (F,) of the kept skinned points (linear blend skinning in the common frame)."""
        F = pos.shape[0]
        n, k = self.ground_ji.shape
        y = np.zeros((F, n))
        for j in np.unique(self.ground_ji):
            sel = self.ground_ji == j  # (n, k)
            rows, cols = np.nonzero(sel)
            w = self.ground_jw[rows, cols]
            local = self.ground_local[rows, cols]  # (m, 3)
            m = rots[j].as_matrix()  # (F, 3, 3)
            world_y = np.einsum("fc,mc->fm", m[:, 1, :], local) + pos[:, j, 1][:, None]
            np.add.at(y, (slice(None), rows), w[None, :] * world_y)
        return y.min(axis=1)

    # -------------------------------------------------------------- setup
    def _root_joint(self) -> int:
        def mapped_ancestor(t):
            p = self.tp[t]
            while p >= 0:
                if p in self.pairs:
                    return True
                p = self.tp[p]
            return False

        tops = [t for t in self.pairs if not mapped_ancestor(t)]
        mapped = np.zeros(len(self.tp), dtype=int)
        for t in self.pairs:
            mapped[t] = 1
        count = _subtree_sums(self.tp, mapped)
        return max(tops, key=lambda t: (count[t], -t))

    def _first_mapped(self, j):
        kids = children(self.tp)
        out, stack = [], list(reversed(kids[j]))
        while stack:
            c = stack.pop()
            if c in self.pairs:
                out.append(c)
            else:
                stack.extend(reversed(kids[c]))
        return out

    def _build_bones(self):
        skids = children(self.sp)
        ssize = _subtree_sums(self.sp, np.ones(len(self.sp), dtype=int))
        for j, s in self.pairs.items():
            cands = []
            for c in self._first_mapped(j):
                vt = self.pt0[c] - self.pt0[j]
                if np.linalg.norm(vt) < self.eps_t:
                    continue
                e = self.pairs[c]
                vs = self.ps0[e] - self.ps0[s]
                while np.linalg.norm(vs) < self.eps_s:
                    if not skids[e]:
                        e = None
                        break
                    e = max(skids[e], key=lambda k: (ssize[k], -k))
                    vs = self.ps0[e] - self.ps0[s]
                if e is None:
                    continue
                cands.append((c, e, _unit(vt), _unit(vs)))
            if not cands:
                continue
            # reference direction: the bone coming into j, or up for a joint without one
            ref = np.array([0.0, 1.0, 0.0])
            p = self.tp[j]
            while p >= 0:
                v = self.pt0[j] - self.pt0[p]
                if np.linalg.norm(v) >= self.eps_t:
                    ref = _unit(v)
                    break
                p = self.tp[p]
            k = int(np.argmax([float(vt @ ref) for _, _, vt, _ in cands]))
            c, e, vt, vs = cands[k]
            base = self._inherited(j)
            swing = _swing(base.apply(vt), vs)[0] * base
            others = [x for i, x in enumerate(cands) if i != k]
            twist = Rotation.identity()
            if others:
                u = swing.apply(np.array([x[2] for x in others]))
                v = np.array([x[3] for x in others])
                u = u - np.outer(u @ vs, vs)
                v = v - np.outer(v @ vs, vs)
                sin = float(np.sum(np.cross(u, v) @ vs))
                cos = float(np.sum(u * v))
                if abs(sin) + abs(cos) > 1e-12:
                    twist = Rotation.from_rotvec(math.atan2(sin, cos) * vs)
            extended = e != self.pairs[c]
            # a source aligned at a motion frame: an extended segment's direction there includes the
            # turns of the joints it passes (a bent neck), which are no part of this joint's rest
            self.align[j] = base if extended and not self.rest_reference else twist * swing
            self.primary[j] = (c, e, vs)
            for i, (cc, ee, _, _) in enumerate(cands):
                self.bones.append(Bone(j, cc, s, ee, ee == self.pairs[cc], i == k))
                if i != k and ee == self.pairs[cc]:
                    self._add_branch(j, cc, s, ee)

    def _inherited(self, j) -> Rotation:
        """Rest alignment of ``j``'s nearest ancestor that has one (identity for none).

        A joint's own alignment starts from it, so that a joint turns with its parent's alignment and
        only the shortest swing is added: no bone is rolled about its axis against its parent where
        the rest poses differ (a source aligned at a frame where the figure is turned).
        """
        p = self.tp[j]
        while p >= 0:
            if p in self.align:
                return self.align[p]
            p = self.tp[p]
        return Rotation.identity()

    def _add_branch(self, j, c, s, e):
        """Record side branch ``j -> c`` (source ``s -> e``) whose child translation follows the source.

        The segment from ``j`` to ``c`` in ``j``'s rest-oriented frame is ``a + B t`` with ``t`` the
        offset of ``c`` in its parent's rest-oriented frame, ``a`` the (rigid) offset of that parent
        and ``B`` its rest orientation relative to ``j`` (unmapped joints in between are rigid).
        """
        p = self.tp[c]
        b = self.gt0[j].inv() * self.gt0[p]
        a = self.gt0[j].inv().apply(self.pt0[p] - self.pt0[j])
        # offset (common units, parent rest orientation) -> joint-local translation (skeleton units)
        lin = self.tb[p][:3, :3] @ self.mt[:3, :3] @ self.gt0[p].as_matrix()
        self.branches.append((j, c, s, e, a, b, np.linalg.inv(lin)))

    def _world_rotations(self, gs, ps):
        """Target world orientations (list of Rotation of length F) from source ones."""
        F = len(ps)
        out = [None] * len(self.tp)
        for j in range(len(self.tp)):
            if j in self.pairs:
                s = self.pairs[j]
                d = gs[s] * self.gs0[s].inv()
                if j in self.align and self.primary[j][1] == self.pairs[self.primary[j][0]]:
                    c, e, vs = self.primary[j]
                    a = d.apply(vs)
                    b = _unit(ps[:, e] - ps[:, s])
                    g = _swing(_unit(a), b) * d * (self.align[j] * self.gt0[j])
                elif j in self.align:  # extended source bone: the joint follows its source joint only
                    g = d * (self.align[j] * self.gt0[j])
                else:
                    g = d * (self.inherit[j] * self.gt0[j])
            else:
                p = self.tp[j]
                if p >= 0:
                    g = out[p] * self.rest_local_r[j]
                else:
                    g = Rotation.from_quat(np.tile(self.gt0[j].as_quat(), (F, 1)))
            out[j] = g
        return out

    def _offsets(self, rots, ps):
        """Joint offsets (F, Jt, 3) in each parent's rest-oriented frame (common units), side branches turned.

        For each side branch ``j -> c`` the offset of ``c`` keeps its length and is turned so that the
        segment ``j -> c`` points along the source's ``s -> e`` at every frame: with ``u`` that
        direction in ``j``'s frame, ``a + B t = lambda u`` and ``|t| = |t0|`` give
        ``lambda = u.a + sqrt((u.a)^2 - |a|^2 + |t0|^2)`` (``a = 0`` for a direct child: ``t = |t0| u``).
        """
        F = len(ps)
        off = np.broadcast_to(self.offset, (F, len(self.tp), 3)).copy()
        for j, c, s, e, a, b, _ in self.branches:
            u = _unit(rots[j].inv().apply(_unit(ps[:, e] - ps[:, s])))  # (F, 3)
            length = float(np.linalg.norm(self.offset[c]))
            ua = u @ a
            lam = ua + np.sqrt(np.maximum(ua * ua - a @ a + length * length, 0.0))
            t = b.inv().apply(lam[:, None] * u - a)
            norm = np.linalg.norm(t, axis=-1, keepdims=True)
            off[:, c] = np.where(norm > 0, t * (length / np.where(norm > 0, norm, 1.0)), self.offset[c])
        return off

    def _positions(self, rots, root_pos, offsets=None):
        """FK positions (F, Jt, 3) of the target in the common frame, root joint at ``root_pos``.

        ``offsets`` (F, Jt, 3) are the joint offsets of :meth:`_offsets` (default: the rest ones).
        """
        F = len(root_pos)
        off = np.broadcast_to(self.offset, (F, len(self.tp), 3)) if offsets is None else offsets
        pos = np.zeros((F, len(self.tp), 3))
        for j, p in enumerate(self.tp):
            if j == self.root:
                pos[:, j] = root_pos
            elif p < 0:
                pos[:, j] = self.pt0[j]
            else:
                pos[:, j] = pos[:, p] + rots[p].apply(off[:, j])
        return pos

    def _hip_ratio(self) -> float:
        sr = self.pairs[self.root]
        gs = [self.gs0[i : i + 1] for i in range(len(self.sp))]
        rots = self._world_rotations(gs, self.ps0[None])
        pos = self._positions(rots, self.pt0[self.root][None], self._offsets(rots, self.ps0[None]))[0]
        if self.feet:
            ht = self.pt0[self.root, 1] - min(pos[t, 1] for t in self.feet)
            hs = self.ps0[sr, 1] - min(self.ps0[self.pairs[t], 1] for t in self.feet)
            if ht > 0 and hs > 0:
                return float(ht / hs)
        ext_t = np.ptp([pos[t] for t in self.pairs], axis=0).max()
        ext_s = np.ptp([self.ps0[s] for s in self.pairs.values()], axis=0).max()
        return float(ext_t / ext_s) if ext_s > 0 else 1.0

    # -------------------------------------------------------------- solve
    def solve(
        self, source_world, in_place: bool = False, frame_time=None, floor_window: float = 0.5
    ) -> Retargeted:
        """Retarget frames of source joint transforms.

        Parameters
        ----------
        source_world : ndarray, shape (F, Js, 4, 4)
            Source joint-to-stage transforms per frame (``SkelSpaceMotion.world_transforms()``), F >= 1.
        in_place : bool
            Remove the root's horizontal travel.
        frame_time : float, optional
            Seconds per frame; with it the source's floor is followed over time (see :func:`_floor`),
            without it the floor is the lowest foot height of the whole motion.
        floor_window : float
            Seconds over which the floor is taken as the lowest foot contact.

        Returns
        -------
        Retargeted
        """
        w = np.asarray(source_world, dtype=np.float64)
        if w.ndim != 4 or w.shape[1:] != (len(self.sp), 4, 4) or w.shape[0] < 1:
            raise RetargetError(f"source_world must be (F, {len(self.sp)}, 4, 4) with F >= 1, got {w.shape}")
        F, Js = w.shape[:2]
        ps = w[..., 3, :3] @ self.cs
        rs = np.swapaxes(nearest_rotation(w[..., :3, :3] @ self.cs), -1, -2)  # (F, Js, 3, 3) column
        gs = [Rotation.from_matrix(rs[:, i]) for i in range(Js)]
        rots = self._world_rotations(gs, ps)
        off = self._offsets(rots, ps)
        sr = self.pairs[self.root]
        rest_root = np.broadcast_to(self.pt0[self.root], (F, 3))
        pos = self._positions(rots, rest_root, off)
        if self.feet_apart is not None:
            rots = self.feet_apart.solve(rots, pos, ps)
            pos = self._positions(rots, rest_root, off)
        root = rest_root.copy()
        k = self.hip_ratio
        if not in_place:
            root[:, [0, 2]] += k * (ps[:, sr, [0, 2]] - ps[0, sr, [0, 2]])
        if self.feet:
            # clearance of each foot joint: its height above the floor minus its rest height
            src = (np.stack([ps[:, self.pairs[t], 1] for t in self.feet], axis=1) - self.feet_rest_s).min(
                axis=1
            )
            src_clear = src - _floor(src, floor_window, frame_time)
            if self.ground_points is not None:
                tgt_clear = self._lowest_point(rots, pos) - self.mesh_ground
            else:
                tgt = np.stack([pos[:, t, 1] for t in self.feet], axis=1) - self.feet_rest_t
                tgt_clear = tgt.min(axis=1) - self.ground
            root[:, 1] += k * src_clear - tgt_clear
        else:
            root[:, 1] += k * (ps[:, sr, 1] - ps[0, sr, 1])

        Jt = len(self.tp)
        quats = np.zeros((F, Jt, 4))
        for j, p in enumerate(self.tp):
            local = (rots[p].inv() * rots[j]) if p >= 0 else (self.ct.inv() * rots[j])
            quats[:, j] = local.as_quat(scalar_first=True)
        quats = sign_continuous(quats)  # q and -q are one rotation; interpolation wants the near one
        trans = np.broadcast_to(self.rest_local_t, (F, Jt, 3)).copy()
        for _, c, _, _, _, _, to_local in self.branches:
            trans[:, c] = off[:, c] @ to_local
        skel_root = (root - self.mt[3, :3]) @ self.mt_inv[:3, :3]
        p = self.tp[self.root]
        if p >= 0:
            # ancestors of the root joint are unmapped: they hold their rest (bind) pose
            inv = np.linalg.inv(self.tb[p])
            trans[:, self.root] = skel_root @ inv[:3, :3] + inv[3, :3]
        else:
            trans[:, self.root] = skel_root
        return Retargeted(
            translations=trans,
            rotations=quats,
            scales=self.rest_local_s.copy(),
            root=int(self.root),
            hip_ratio=float(k),
            bones=list(self.bones),
            source_to_common=self.cs.copy(),
            target_to_common=self.mt.copy(),
        )


def _floor(height, window: float, frame_time) -> np.ndarray:
    """The source's floor height at every frame, from the height of its lowest foot joint (F,).

    Mocap floors are rarely level (a calibration tilt makes the floor of a long walk rise or sink by
    a few percent of the body height), so the floor is a lower envelope of the foot height: its 10th
    percentile over a sliding window of ``window`` seconds (a low percentile rather than the minimum,
    so that a single odd frame, such as the T-pose frame opening many CMU files, does not pull the
    floor down around it), smoothed by a moving average over the same window, and never above the
    foot itself. Flight phases shorter than most of the window (jumps, runs) keep their height.
    Without ``frame_time`` the floor is the global minimum.
    """
    from scipy.ndimage import percentile_filter, uniform_filter1d

    h = np.asarray(height, dtype=np.float64)
    if frame_time is None or not (frame_time > 0) or len(h) < 3:
        return np.full_like(h, h.min())
    size = max(1, int(round(window / frame_time)))
    size += 1 - size % 2
    env = uniform_filter1d(percentile_filter(h, 10, size=size, mode="reflect"), size, mode="reflect")
    return np.minimum(env, h)


# ---------------------------------------------------------------------------------------- resampling
def resample(translations, rotations, src_fps: float, dst_fps: float):
    """Resample an animation to another frame rate (lerp translations, slerp rotations).

    Output frame ``k`` is at time ``k / dst_fps`` seconds, for every such time within the source's
    duration ``(F - 1) / src_fps``.

    Parameters
    ----------
    translations : ndarray, shape (F, J, 3)
    rotations : ndarray, shape (F, J, 4)
        Unit quaternions ``(w, x, y, z)``.
    src_fps, dst_fps : float
        Positive frame rates.

    Returns
    -------
    translations : ndarray, shape (G, J, 3)
    rotations : ndarray, shape (G, J, 4)

    Raises
    ------
    RetargetError
        A frame rate is not positive and finite.
    """
    for name, v in (("source fps", src_fps), ("fps", dst_fps)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise RetargetError(f"{name} must be a positive number, got {v!r}")
    t = np.asarray(translations, dtype=np.float64)
    q = np.asarray(rotations, dtype=np.float64)
    F = t.shape[0]
    n = int(math.floor((F - 1) * dst_fps / src_fps + 1e-9)) + 1
    u = np.arange(n) * (src_fps / dst_fps)
    i0 = np.minimum(np.floor(u + 1e-9).astype(int), F - 1)
    i1 = np.minimum(i0 + 1, F - 1)
    a = np.clip(u - i0, 0.0, 1.0)
    t_out = t[i0] * (1 - a)[:, None, None] + t[i1] * a[:, None, None]
    q_out = slerp(q[i0], q[i1], np.broadcast_to(a[:, None], q[i0].shape[:2]))
    return t_out, sign_continuous(q_out)
