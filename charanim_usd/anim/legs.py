"""Feet kept apart: a retargeted pose's legs turned outward where the ankles would come too close (no pxr).

A motion's legs, carried bone direction by bone direction onto a character with wider hips or
longer legs (or a bind pose with the legs spread, so that the motion's straight legs look pressed
together), can bring one foot through the other. :class:`FeetApart` keeps, at every frame, the
distance between the two ankles at least ``min_ratio * d_t0`` (``d_t0`` the target's rest ankle
distance: no foot through the other), and their separation across the body (along the horizontal
line from the right hip joint to the left one) at least

    ``follow * (w_t + (l_s(f) - w_s) * r)``

with ``l_s(f)`` the source ankles' separation across the body at the frame, ``w_t``, ``w_s`` the
hip widths at the frame (the two thigh joints' separation across the body, target and source: the
retarget turns the hip sockets with the source's) and ``r`` the ratio of leg lengths (hip joint to
ankle): the hips' part of the stance in proportion to the hips, the legs' part (how far the feet
stand in or out of the hips) in proportion to the legs. The source's leg directions give exactly
that stance, so the rule turns nothing while the legs go no further in than the source's (a
wide-hipped character walks with the source's leg directions) and keeps the feet from crossing
under it where they would (none when the source's feet are crossed, as in a dance step); the stride (front-back) is the source's, as the
root travel is. Where either fails, each leg turns about its hip joint (thigh
and shin together, so the knee's bend is kept; the foot keeps its orientation) by the shortest
rotation that moves its ankle half the missing separation across the body, away from the other
ankle. Frames where the ankles are far enough are not changed: bone directions stay the source's.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["FeetApart"]

_UP = np.array([0.0, 1.0, 0.0])


def _horizontal(v):
    return v - np.outer(v @ _UP, _UP) if v.ndim > 1 else v - (v @ _UP) * _UP


def _swing(a, b):
    """Shortest rotations (F,) taking unit vectors ``a`` to ``b`` (F, 3); nearly parallel -> identity."""
    c = np.cross(a, b)
    s = np.linalg.norm(c, axis=1)
    ang = np.arctan2(s, np.sum(a * b, axis=1))
    axis = np.where(s[:, None] > 1e-12, c / np.maximum(s, 1e-12)[:, None], 0.0)
    return Rotation.from_rotvec(axis * ang[:, None])


class FeetApart:
    """Keep the ankles of a retargeted pose apart (the rule of the module docstring).

    Parameters
    ----------
    parents : array-like of int, shape (J,)
        Target hierarchy (parents precede children).
    legs : tuple of two (thigh, foot) target joint indices
        The left and the right leg.
    rest_positions : ndarray, shape (J, 3)
        Target rest joint positions (common frame, Y up).
    source_legs : tuple of two (thigh, foot) source joints
        Source joints driving the two thighs and feet.
    source_rest : ndarray, shape (Js, 3)
        Source rest (reference) positions, common frame.
    min_ratio, follow : float
        Of the formula above.
    """

    def __init__(self, parents, legs, rest_positions, source_legs, source_rest, min_ratio=0.55, follow=0.9):
        self.parents = np.asarray(parents, dtype=int)
        self.legs = [(int(a), int(b)) for a, b in legs]
        pt0 = np.asarray(rest_positions, dtype=np.float64)
        ps0 = np.asarray(source_rest, dtype=np.float64)
        (tl, fl), (tr, fr) = self.legs
        self.d_t0 = float(np.linalg.norm(pt0[fl] - pt0[fr]))
        (sl, sfl), (sr, sfr) = source_legs
        self.source_feet = (int(sfl), int(sfr))
        self.source_hips = (int(sl), int(sr))
        self.w_s = float(np.linalg.norm(ps0[sl] - ps0[sr]))
        self.w_t = float(np.linalg.norm(pt0[tl] - pt0[tr]))
        self.hips = self.w_t / self.w_s if self.w_s > 0 else 0.0
        # leg length ratio (hip joint to ankle, mean of the two legs), target over source
        l_s = np.mean([np.linalg.norm(ps0[f] - ps0[t]) for t, f in ((sl, sfl), (sr, sfr))])
        l_t = np.mean([np.linalg.norm(pt0[f] - pt0[t]) for t, f in self.legs])
        self.leg_ratio = float(l_t / l_s) if l_s > 0 else 0.0
        self.min_ratio = float(min_ratio)
        self.follow = float(follow)
        # the thigh and the joints down to the foot turn; the foot and below keep their orientation
        self.subtrees = [self._chain(t, f) for t, f in self.legs]
        #: frames changed by the last :meth:`solve`
        self.adjusted = 0

    def _chain(self, thigh, foot):
        """Joints from ``thigh`` down to ``foot``'s parent (the foot itself excluded)."""
        out, j = [], self.parents[foot]
        while j >= 0 and j != thigh:
            out.append(int(j))
            j = self.parents[j]
        return [int(thigh)] + out[::-1]

    def minimum(self, source_positions, left, positions=None) -> tuple:
        """The floor ``min_ratio * d_t0`` (F,) of the ankle distance and the lateral minimum
        ``follow * (w_t + (l_s(f) - w_s) * r)`` (F,; 0 where ``l_s <= 0``), ``l_s`` the source
        ankles' separation along ``left`` (F, 3), ``r`` the leg length ratio.

        With the target's joint ``positions`` (F, J, 3), ``w_t`` and ``w_s`` are the two hip joints'
        separations along ``left`` at each frame (the retarget turns the hip sockets with the
        source's, which changes the hips' width across the body), else the rest widths: the legs'
        part of the stance is then exactly what the source's leg directions give, and the rule acts
        only where the legs turn in further than the source's do.
        """
        sl, sr = self.source_feet
        lateral_s = np.sum((source_positions[:, sl] - source_positions[:, sr]) * left, axis=1)
        floor = np.full(len(left), self.min_ratio * self.d_t0)
        w_t, w_s = self.w_t, self.w_s
        if positions is not None:
            (tl, _), (tr, _) = self.legs
            w_t = np.sum((positions[:, tl] - positions[:, tr]) * left, axis=1)
            w_s = np.sum(
                (source_positions[:, self.source_hips[0]] - source_positions[:, self.source_hips[1]]) * left,
                axis=1,
            )
        want = w_t + (lateral_s - w_s) * self.leg_ratio
        return floor, np.where(lateral_s > 0, self.follow * np.maximum(want, 0.0), 0.0)

    def solve(self, rots, pos, source_positions) -> list:
        """World rotations with the legs turned where the ankles are too close.

        Parameters
        ----------
        rots : list of Rotation (F,), length J
            Target world rotations (common frame).
        pos : ndarray, shape (F, J, 3)
            Target joint positions of that pose.
        source_positions : ndarray, shape (F, Js, 3)

        Returns
        -------
        list of Rotation (F,)
            ``rots`` with the leg joints' rotations turned (a new list; the input is unchanged).
        """
        if self.d_t0 <= 0:
            return rots
        (tl, fl), (tr, fr) = self.legs
        sep = pos[:, fl] - pos[:, fr]
        left = _horizontal(pos[:, tl] - pos[:, tr])  # across the body: from the right hip to the left
        left /= np.maximum(np.linalg.norm(left, axis=1, keepdims=True), 1e-12)
        lateral = np.sum(sep * left, axis=1)  # left ankle minus right ankle across the body
        others = np.sum(sep**2, axis=1) - lateral**2  # front-back and vertical parts, kept
        floor, follow = self.minimum(source_positions, left, pos)
        # the lateral separation that gives the floor distance, and the one in proportion to the hips
        want = np.maximum(np.sqrt(np.maximum(floor**2 - others, 0.0)), follow)
        # a source with its feet crossed (a dance step) has no lateral minimum: only the floor holds
        short = (np.sqrt(lateral**2 + others) < floor) | ((follow > 0) & (lateral < follow))
        self.adjusted = int(short.sum())
        if not short.any():
            return rots
        push = np.where(short, np.maximum(want - lateral, 0.0) / 2.0, 0.0)
        direction = left
        out = list(rots)
        for (thigh, foot), sub, sign in zip(self.legs, self.subtrees, (1.0, -1.0)):
            a = pos[:, foot] - pos[:, thigh]
            length = np.linalg.norm(a, axis=1, keepdims=True)
            b = a + sign * push[:, None] * direction
            turn = _swing(
                a / np.maximum(length, 1e-12), b / np.maximum(np.linalg.norm(b, axis=1, keepdims=True), 1e-12)
            )
            for k in sub:
                out[k] = turn * out[k]
        return out
