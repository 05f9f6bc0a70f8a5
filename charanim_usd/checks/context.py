"""The context the validation rules share: the open stage and what several rules read from it."""

from __future__ import annotations

import numpy as np

from charanim_usd.checks.loops import contour_fit
from charanim_usd.schemas.tokens import CONTOUR

__all__ = ["RuleContext"]


class RuleContext:
    """The open stage and what several rules read from it (computed once, on demand).

    Parameters
    ----------
    stage : pxr.Usd.Stage
    path : str
        The stage's root layer (file path or identifier), for reports.
    frames : int, str or sequence of float
        Frames for ``lbs-vs-usdskel`` (see :func:`charanim_usd.checks.verify.select_frames`).
    tolerance : float
        Largest deviation of our LBS from UsdSkel's, relative to the character's height.
    """

    def __init__(self, stage, path: str, frames, tolerance: float):
        from pxr import Usd

        self.stage = stage
        self.path = path
        self.frames = frames
        self.tolerance = tolerance
        self.earliest = Usd.TimeCode.EarliestTime()
        self.prims = list(stage.Traverse(Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)))
        self.validators_run = []
        self._frames_by_scope = {}

    def of_type(self, type_name: str) -> list:
        return [p for p in self.prims if p.GetTypeName() == type_name]

    def get(self, prim, name, default=None):
        attr = prim.GetAttribute(name)
        if not attr or not attr.HasAuthoredValue():
            return default
        value = attr.Get(self.earliest)
        return default if value is None else value

    def points(self, prim) -> np.ndarray:
        value = self.get(prim, "points")
        return np.zeros((0, 3)) if value is None else np.asarray(value, dtype=np.float64).reshape(-1, 3)

    def front_frame(self, prim):
        """``(to_front, source)``: to_front maps prim-space points (n, 3) to front-view (x, y) (n, 2).

        From the CharanimContour of the prim's scope (see the module doc), else None.
        """
        scope = prim.GetParent()
        key = str(scope.GetPath())
        if key not in self._frames_by_scope:
            self._frames_by_scope[key] = None
            for c in scope.GetChildren():
                if c.GetTypeName() == CONTOUR:
                    fit = contour_fit(self, c)
                    if fit is not None and fit[1] <= 1e-3:
                        self._frames_by_scope[key] = (fit[0], str(c.GetPath()))
                        break
        return self._frames_by_scope[key]
