"""Depth shape of a fitted character: how deep each part is against how wide it is drawn.

A fit changes the front view only; the thickness refit (:mod:`charanim_usd.fit.thickness`) makes
up the depth. These figures say whether the result is a plausible body seen from the side, from
front-view points at rest (the fit's arrays, or a written stage read through UsdSkel):

* **part**, its **drawn width** and **depth**: as :func:`charanim_usd.fit.thickness.part_extents`
  measures them (the points of one dominant joint; their extent across the bone in the front view,
  and in z, what a side view shows).
* ``body``: (depth / height) of all points over the template's (the gate's ``depthRatio``);
  plausible within 0.6-1.6.
* ``parts``: per part, depth / drawn width; ``part_excess``: the largest, over what is allowed,
  ``max(1.6, the template's own part's proportion)`` (a foot is longer than it is wide): above 1,
  a part is a slab.
* the gate's ``partDepth`` is ``part_excess`` (:func:`depth_figure`).
* ``head``: the head's depth / drawn width (its roundness from the side: about 1 for a round
  head, near 0 for a plate), ``head_over_template`` that over the template's, and ``head_fullness``
  the head's side profile (:func:`side_fullness`: about 0.86 for a round head, 0.6 for a wedge, 1
  for a box).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from charanim_usd.fit.thickness import SLAB, part_extents

__all__ = ["DepthShape", "depth_shape", "depth_figure", "side_fullness"]


@dataclass
class DepthShape:
    """What :func:`depth_shape` measured (see the module)."""

    body: float
    part_excess: float
    worst_part: int
    head: float
    head_over_template: float
    head_fullness: float = float("nan")
    parts: dict = field(default_factory=dict)

    def to_json(self, names=None) -> dict:
        def name(j):
            return names[j] if names is not None else str(j)

        return {
            "body": round(self.body, 4),
            "partExcess": round(self.part_excess, 4),
            "worstPart": name(self.worst_part) if self.worst_part >= 0 else "",
            "head": round(self.head, 4),
            "headOverTemplate": round(self.head_over_template, 4),
            "headFullness": round(self.head_fullness, 4),
            "parts": {name(j): round(v, 4) for j, v in self.parts.items()},
        }


def side_fullness(points, bins: int = 10) -> float:
    """How full a part's side profile is: over ``bins`` equal slices of its height, the mean depth
    extent of a slice over the largest (slices with fewer than 3 points skipped): 1 for a box,
    0.86 for an ellipsoid (pi / 4 in the limit of thin slices), 0.6 for a wedge or a diamond; NaN
    for fewer than 2 slices.

    Parameters
    ----------
    points : (N, 3) array_like of float
        Front-view points of the part (y up, z depth).
    """
    P = np.asarray(points, dtype=np.float64)
    if len(P) == 0 or np.ptp(P[:, 1]) <= 0:
        return float("nan")
    k = np.minimum(((P[:, 1] - P[:, 1].min()) / np.ptp(P[:, 1]) * bins).astype(int), bins - 1)
    extents = [np.ptp(P[k == b, 2]) for b in range(bins) if np.count_nonzero(k == b) >= 3]
    if len(extents) < 2 or max(extents) <= 0:
        return float("nan")
    return float(np.mean(extents) / max(extents))


def depth_shape(points, reference, dominant, joints, reference_joints, parents, head=None) -> DepthShape:
    """The depth figures of fitted front-view points against the template's (see the module).

    Parameters
    ----------
    points, reference : (N, 3) array_like of float
        Fitted and template points in front view at rest (z is depth).
    dominant : (N,) array_like of int
        The joint of each point's largest skin weight.
    joints, reference_joints : (J, 3) array_like of float
        Fitted and template joint positions in front view.
    parents : (J,) array_like of int
    head : int, optional
        The head joint (for ``head``; NaN without it or when it has too few points).

    Returns
    -------
    DepthShape
    """
    P = np.asarray(points, dtype=np.float64)
    R = np.asarray(reference, dtype=np.float64)

    def ratio(X):
        h = float(np.ptp(X[:, 1]))
        return float(np.ptp(X[:, 2])) / h if h > 0 else np.inf

    body = ratio(P) / ratio(R) if ratio(R) > 0 else np.inf
    # the bones' directions at rest are the template's (fitted joints only move along them)
    fitted = part_extents(P, dominant, reference_joints, parents)
    template = part_extents(R, dominant, reference_joints, parents)
    parts, excess, worst = {}, 0.0, -1
    for j, (d, w) in fitted.items():
        parts[j] = d / w if w > 0 else np.inf
        if j in template:
            d0, w0 = template[j]
            allowed = max(SLAB, d0 / w0 if w0 > 0 else SLAB)
            if parts[j] / allowed > excess:
                excess, worst = parts[j] / allowed, j
    h, h_rel, full = np.nan, np.nan, np.nan
    if head is not None and head in fitted and head in template:
        h = parts[head]
        d0, w0 = template[head]
        h_rel = h / (d0 / w0) if d0 > 0 and w0 > 0 else np.nan
        full = side_fullness(P[np.asarray(dominant) == head])
    return DepthShape(
        body=body,
        part_excess=excess,
        worst_part=worst,
        head=h,
        head_over_template=h_rel,
        head_fullness=full,
        parts=parts,
    )


def depth_figure(points, reference, dominant, joints, reference_joints, parents, names=None, head=None):
    """``partDepth``: :attr:`DepthShape.part_excess` as a gate figure, naming the worst part, with
    the body's ratio and the head's roundness as details (arguments as :func:`depth_shape`, ``names``
    the joints' names)."""
    from charanim_usd.checks.quality import Figure

    s = depth_shape(points, reference, dominant, joints, reference_joints, parents, head)
    label = "" if s.worst_part < 0 else f"bone {names[s.worst_part] if names is not None else s.worst_part}"
    details = s.to_json(names)
    details.pop("parts")
    return Figure("partDepth", float(s.part_excess), label, details)
