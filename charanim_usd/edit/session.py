"""An edit session of a fitted stage: the correspondences, their undo history, the live solve, Save.

:class:`EditSession` is the editor without the browser: a pipeline script or a DCC plug-in opens a
fitted stage, slides, adds or removes correspondence pairs, looks at the live solve and the fit's
figures, and saves. The web page (:mod:`charanim_usd.edit.server`) drives the same object.

What the session keeps from the start: the template's front view, the drawing's contour loop C
(extracted as ``charanim fit`` extracts it, with the fit's recorded mask and spacing), the silhouette
loop S the stage stores, and the ARAP factorization with S pinned (:class:`~charanim_usd.edit.deform.
LiveDeformer`). An edit changes only the pairs; :meth:`EditSession.solve` is arc-length targets and a
back-substitution. :meth:`EditSession.refit` runs the whole fit (fold repair, skeleton, thickness) on
the current pairs, and :meth:`EditSession.save` writes what it gives, so that ``charanim fit TEMPLATE
IMAGE --from-stage SAVED`` reproduces the saved points exactly.
"""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from charanim_usd.edit.deform import LiveDeformer
from charanim_usd.edit.figures import LiveFigures, gate_figures
from charanim_usd.errors import CharanimError, CorrespondenceError
from charanim_usd.fit.arclength import arc_length_parameters, arc_length_targets, silhouette_parameters
from charanim_usd.fit.contour import extract_contour
from charanim_usd.fit.extra_parts import cut_extra_parts, parts_from_json
from charanim_usd.fit.correspondence import Correspondences
from charanim_usd.io.image import read_image, read_mask
from charanim_usd.schemas import tokens as tk
from charanim_usd.usd.fit_inputs import read_fit_inputs
from charanim_usd.usd.fit_prims import read_fit_prims, write_fit_stage
from charanim_usd.usd.template import read_template

__all__ = ["EditSession", "LiveSolve", "edited_path"]

log = logging.getLogger(__name__)

#: Undo steps kept.
HISTORY = 200


@dataclass
class LiveSolve:
    """One live solve of the current pairs.

    Attributes
    ----------
    version : int
        The session's edit count when it was solved.
    xy : (N, 2) ndarray
        Deformed front-view x-y of every template point (before the fit's fold repair).
    folded : (f,) ndarray of int
        Front-facing triangles it turns over.
    seconds : float
        Time of the targets and the ARAP back-substitution.
    """

    version: int
    xy: np.ndarray
    folded: np.ndarray
    seconds: float


def edited_path(fit_layer: Path) -> Path:
    """Where Save writes by default: ``NAME_edit.EXT`` beside the fit layer ``NAME.EXT``."""
    return fit_layer.with_name(f"{fit_layer.stem}_edit{fit_layer.suffix}")


class EditSession:
    """Correct a fit's correspondences and refit, without a browser.

    Parameters
    ----------
    stage : path-like
        A fitted stage (``charanim fit``'s output, or a ``charanim run`` folder's root stage).
    skel_root : str, optional
        The fitted SkelRoot, when the stage has several.
    background : bool
        Factor the live deformer in a thread of its own and return once the inputs are read (the
        editor's page is drawn meanwhile); :meth:`solve` waits for it (:meth:`wait_ready`). By default
        the constructor factors it.

    Attributes
    ----------
    inputs : FitInputs
        Template, drawing, mask and options of the fit (:func:`charanim_usd.usd.fit_inputs.read_fit_inputs`).
    template : Template
        The template, weights normalized (as the fit reads it).
    front, faces : (N, 3) ndarray, (M, 3) ndarray of int
        The template's front view, all meshes concatenated.
    loop : (n,) ndarray of int
        The silhouette loop S.
    contour : Contour
        The drawing's contour loop C; ``contour_u`` (K,) its arc-length parameters.
    version : int
        Number of edits applied (undo and redo count as edits).
    deformer : LiveDeformer or None
        The live solver (None until factored).
    timings : dict
        Seconds spent opening: ``read``, ``contour``, ``factor`` (the last once it is factored).

    Raises
    ------
    CharanimError
        The stage, its template or its drawing cannot be read, or its pairs are invalid.
    """

    def __init__(self, stage, *, skel_root=None, background: bool = False):
        t0 = time.perf_counter()
        self.inputs = read_fit_inputs(stage, skel_root)
        self.template = read_template(self.inputs.template, skel_root=skel_root).normalized()
        points, self.faces, _ = self.template.concatenated()  # what fit.pipeline.template_arrays does
        self.front = self.template.to_front(points)
        angles = self.inputs.parameters.get("poseStartAngles")
        if angles:  # the fit started from the template posed like the drawing: so does the live solve
            from charanim_usd.fit.pipeline import template_arrays
            from charanim_usd.fit.posing import FrontPose

            _, _, _, ji, jw = template_arrays(self.template)
            joints = self.template.to_front(self.template.joint_positions())
            pose = FrontPose.from_degrees(joints, self.template.parents, self.template.joint_names, angles)
            self.front = pose.pose(self.front, ji, jw)
        stored = read_fit_prims(stage, skel_root=self.inputs.skel_root)
        self.loop = np.asarray(stored["silhouette"], dtype=np.int64)
        if len(self.loop) < 3 or self.loop.min() < 0 or self.loop.max() >= len(self.front):
            raise CorrespondenceError(
                f"{stage}: the CharanimSilhouette loop indexes vertices outside the template's "
                f"{len(self.front)} points"
            )
        corr = Correspondences(stored["sil_pos"], stored["contour_u"], stored["source"], stored["names"])
        try:
            corr.validate(len(self.loop))
        except CorrespondenceError as exc:
            raise CorrespondenceError(f"{stage}: {exc}") from None
        t1 = time.perf_counter()
        self.pixels, self.info = read_image(self.inputs.image)
        self.contour = self._contour()
        self.contour_u = arc_length_parameters(self.contour.points)
        self.figures = LiveFigures(self.front[:, :2], self.faces, self.contour)
        t2 = time.perf_counter()
        self.timings = {"read": t1 - t0, "contour": t2 - t1}
        self.deformer = None
        self._factored = threading.Event()
        self._factor_error = None
        if background:
            threading.Thread(target=self._factor, name="charanim-edit-factor", daemon=True).start()
        else:
            self._factor()
            self.wait_ready()
        self._pairs = corr.canonical()
        self._undo: list[Correspondences] = []
        self._redo: list[Correspondences] = []
        self._merge_key = None
        self.version = 0
        self._lock = threading.RLock()
        self._fit = None  # (version, FitResult) of the last refit
        self._live = None  # the last LiveSolve (the figures of a drag reuse it)

    # ------------------------------------------------------------------------------------ inputs
    def _factor(self) -> None:
        """Build and factor the live deformer (in the constructor, or in its own thread)."""
        t = time.perf_counter()
        try:
            self.deformer = LiveDeformer(self.front, self.faces, self.loop)
        except CharanimError as exc:
            self._factor_error = exc
        self.timings["factor"] = time.perf_counter() - t
        self._factored.set()

    @property
    def ready(self) -> bool:
        """The live deformer is factored (always True unless opened with ``background=True``)."""
        return self._factored.is_set() and self._factor_error is None

    def wait_ready(self, timeout: float | None = None) -> None:
        """Wait until the live deformer is factored.

        Raises
        ------
        CharanimError
            The factorization failed (its error), or ``timeout`` seconds passed first.
        """
        if not self._factored.wait(timeout):
            raise CharanimError(f"{self.inputs.stage}: the live solver is not ready after {timeout} s")
        if self._factor_error is not None:
            raise self._factor_error

    def _contour(self):
        """The contour loop C exactly as ``charanim fit`` extracts it for this template and drawing."""
        mask_path = self.inputs.mask
        mask = None if mask_path is None else read_mask(mask_path)
        spacing = self.inputs.parameters.get("contourSpacingPx")
        if spacing is None:
            from charanim_usd.layers.fit import contour_spacing_for

            spacing = contour_spacing_for(self.info.width, self.info.height)
        sil_xy = self.front[self.loop, :2]
        self._spacing = float(spacing)
        box = np.array([sil_xy.min(axis=0), sil_xy.max(axis=0)])
        contour = extract_contour(
            self.pixels,
            self.info,
            mask=mask,
            mask_path=None if mask_path is None else str(mask_path),
            template_bbox=box,
            pixel_to_stage=self.inputs.pixel_to_stage,
            spacing=self._spacing,
        )
        # the fit's extra parts (protrusions the template has no limb for) cut off as it cut them
        parts = parts_from_json(
            self.inputs.parameters.get("extraParts"), len(contour.points_px), where=str(self.inputs.stage)
        )
        return cut_extra_parts(contour, parts, None if self.inputs.pixel_to_stage is not None else box)

    # ------------------------------------------------------------------------------------ pairs
    @property
    def pairs(self) -> Correspondences:
        """A copy of the current pairs (smallest silhouette position first)."""
        with self._lock:
            return self._copy(self._pairs)

    @staticmethod
    def _copy(c: Correspondences) -> Correspondences:
        return Correspondences(c.sil_pos.copy(), c.contour_u.copy(), c.source.copy(), c.names.copy())

    def pair_list(self) -> list[dict]:
        """The current pairs as JSON-ready dicts (``silhouette``, ``contour``, ``source``, ``name``)."""
        c = self.pairs
        return [
            {"silhouette": int(s), "contour": float(u), "source": str(src), "name": str(n)}
            for s, u, src, n in zip(c.sil_pos, c.contour_u, c.source, c.names)
        ]

    @property
    def can_undo(self) -> bool:
        return bool(self._undo)

    @property
    def can_redo(self) -> bool:
        return bool(self._redo)

    def _apply(self, new: Correspondences, merge_key=None) -> None:
        """Validate ``new`` and make it current, with an undo step (one per ``merge_key`` run)."""
        try:
            new.validate(len(self.loop))
        except CorrespondenceError as exc:
            raise CorrespondenceError(f"edit refused, nothing changed: {exc}") from None
        new = new.canonical()
        if merge_key is None or merge_key != self._merge_key:
            self._undo.append(self._pairs)
            del self._undo[:-HISTORY]
        self._merge_key = merge_key
        self._redo.clear()
        self._pairs = new
        self.version += 1

    def _pair_index(self, pair) -> int:
        m = len(self._pairs)
        if isinstance(pair, bool) or not isinstance(pair, (int, np.integer)) or not 0 <= int(pair) < m:
            raise CorrespondenceError(
                f"edit refused, nothing changed: pair {pair!r} is not one of 0 .. {m - 1}"
            )
        return int(pair)

    @staticmethod
    def _parameter(u) -> float:
        if isinstance(u, bool) or not isinstance(u, (int, float, np.floating, np.integer)):
            raise CorrespondenceError(
                f"edit refused, nothing changed: contour parameter {u!r} is not a number"
            )
        u = float(u)
        if not (np.isfinite(u) and 0.0 <= u < 1.0):
            raise CorrespondenceError(
                f"edit refused, nothing changed: contour parameter {u!r} is outside [0, 1)"
            )
        return u

    def slide(self, pair: int, u: float, *, merge_key=None) -> None:
        """Slide pair ``pair`` (an index of :attr:`pairs`) to contour parameter ``u`` in [0, 1).

        Its source becomes ``user``. Consecutive slides with the same ``merge_key`` (one mouse drag)
        are one undo step; by default every slide is its own.

        Raises
        ------
        CorrespondenceError
            No such pair, ``u`` outside [0, 1), or ``u`` past a neighbouring pair (the session is unchanged).
        """
        with self._lock:
            k = self._pair_index(pair)
            u = self._parameter(u)
            new = self._copy(self._pairs)
            new.contour_u[k] = u
            new.source[k] = tk.SOURCE_USER
            self._apply(new, None if merge_key is None else ("slide", k, merge_key))

    def add(self, u: float, silhouette: int | None = None, name: str = "") -> int:
        """Add a pair at contour parameter ``u``; returns its index in :attr:`pairs`.

        ``silhouette`` is its silhouette loop position; by default the one the current pairs put
        nearest ``u`` (so adding a pair does not move anything until it is slid).

        Raises
        ------
        CorrespondenceError
            ``u`` or ``silhouette`` out of range, already a pair's, or out of cyclic order.
        """
        with self._lock:
            u = self._parameter(u)
            n = len(self.loop)
            cur = self._pairs
            if silhouette is None:
                u_all = silhouette_parameters(n, cur.sil_pos, cur.contour_u)
                d = np.abs(np.mod(u_all - u + 0.5, 1.0) - 0.5)
                d[cur.sil_pos] = np.inf
                silhouette = int(np.argmin(d))
            elif isinstance(silhouette, bool) or not isinstance(silhouette, (int, np.integer)):
                raise CorrespondenceError(
                    f"edit refused, nothing changed: silhouette {silhouette!r} is not an index"
                )
            sil = np.append(cur.sil_pos, int(silhouette))
            order = np.argsort(sil, kind="stable")  # the pairs in silhouette order, as validate wants
            new = Correspondences(
                sil[order],
                np.append(cur.contour_u, u)[order],
                np.append(cur.source, tk.SOURCE_USER)[order],
                np.append(cur.names, str(name))[order],
            )
            self._apply(new)
            return int(np.flatnonzero(self._pairs.sil_pos == int(silhouette))[0])

    def remove(self, pair: int) -> None:
        """Remove pair ``pair``; the last pair cannot be removed.

        Raises
        ------
        CorrespondenceError
            No such pair, or it is the only one.
        """
        with self._lock:
            k = self._pair_index(pair)
            if len(self._pairs) == 1:
                raise CorrespondenceError("edit refused, nothing changed: the last pair cannot be removed")
            keep = np.arange(len(self._pairs)) != k
            cur = self._pairs
            self._apply(
                Correspondences(cur.sil_pos[keep], cur.contour_u[keep], cur.source[keep], cur.names[keep])
            )

    def undo(self) -> bool:
        """Undo the last edit; False when there is none."""
        with self._lock:
            if not self._undo:
                return False
            self._redo.append(self._pairs)
            self._pairs = self._undo.pop()
            self._merge_key = None
            self.version += 1
            return True

    def redo(self) -> bool:
        """Redo the last undone edit; False when there is none."""
        with self._lock:
            if not self._redo:
                return False
            self._undo.append(self._pairs)
            self._pairs = self._redo.pop()
            self._merge_key = None
            self.version += 1
            return True

    # ------------------------------------------------------------------------------------ solving
    def targets(self) -> np.ndarray:
        """Where the current pairs put every silhouette vertex on C: (n, 2) front view."""
        c = self.pairs
        return arc_length_targets(self.contour.points, len(self.loop), c.sil_pos, c.contour_u)

    def solve(self) -> LiveSolve:
        """The live ARAP solve of the current pairs (no fold repair): factored once, back-substitution.

        Solved once per edit: asking again before the next edit returns the same :class:`LiveSolve`.
        """
        self.wait_ready()
        with self._lock:
            if self._live is not None and self._live.version == self.version:
                return self._live
            version = self.version
            c = self._pairs
            t0 = time.perf_counter()
            targets = arc_length_targets(self.contour.points, len(self.loop), c.sil_pos, c.contour_u)
            xy = self.deformer.solve(targets)
            seconds = time.perf_counter() - t0
            self._live = LiveSolve(version, xy, self.figures.folded(xy), seconds)
            return self._live

    def live_figures(self, live: LiveSolve) -> dict:
        """Folds and coarse IoU of a live solve, and the coarse grid's problem cells (see :mod:`figures`)."""
        iou, problems = self.figures.coarse_iou(live.xy)
        return {"folds": int(live.folded.size), "iou": iou, "problems": problems}

    def refit(self):
        """The full fit of the current pairs (``FitResult``; cached until the next edit).

        Runs what ``charanim fit --from-stage`` runs: the same contour, the stored silhouette loop and
        the current pairs, then the fold repair, skeleton and thickness refit, the figures and the
        quality gate (``result.quality``; a failing verdict is kept and recorded, not refused: the
        drawing was fitted once already, and the user is correcting it).
        """
        with self._lock:
            version, pairs = self.version, self._copy(self._pairs)
            if self._fit is not None and self._fit[0] == version:
                return self._fit[1]
        # the fit's modules are imported here, not when the session opens: the live solve does not
        # need them, and importing them (scipy.signal and more) would delay the first usable page
        from charanim_usd.fit.pipeline import fit_template
        from charanim_usd.layers.fit import judge_fit

        result = fit_template(
            self.template,
            self.pixels,
            self.info,
            pixel_to_stage=self.inputs.pixel_to_stage,
            correspondences=pairs,
            silhouette=self.loop,
            pose_angles=self.inputs.parameters.get("poseStartAngles") or None,
            contour_spacing=self._spacing,
            contour=self.contour,
            force=True,  # the structure check passed (or was overridden) when the stage was fitted
        )
        judge_fit(result, self.inputs.image, keep_poor_fit=True)
        with self._lock:
            if self.version == version:
                self._fit = (version, result)
        return result

    def fit_figures(self, result) -> dict:
        """The figures of a full fit as the page shows them (the quality gate's hook included)."""
        return gate_figures(result)

    def save(self, out=None, *, in_place: bool = False) -> Path:
        """Refit with the current pairs and write the fit layer (atomically).

        Parameters
        ----------
        out : path-like, optional
            Where to write; by default :func:`edited_path` of the fit layer (``NAME_edit.EXT`` beside it).
        in_place : bool
            Replace the fit layer itself (the layer the fit's provenance is authored in).

        Returns
        -------
        pathlib.Path

        Raises
        ------
        CharanimError
            ``out`` would overwrite the template or the drawing, the input without ``in_place``, or the
            write failed (nothing is left at ``out`` then).
        """
        fit_layer = self.inputs.fit_layer
        if in_place:
            if out is not None:
                raise CharanimError("give an output path or in_place, not both")
            out = fit_layer
        out = Path(out) if out is not None else edited_path(fit_layer)
        protected = [self.inputs.template, self.inputs.image, self.inputs.mask]
        if not in_place:
            protected += [self.inputs.stage, fit_layer]
        for path in protected:
            if path is not None and Path(path).resolve() == out.resolve():
                raise CharanimError(
                    f"{out}: refusing to overwrite an input (pass in_place to replace the fit layer)"
                )
        result = self.refit()
        written = write_fit_stage(result, out)
        log.info("saved %s (IoU %.4f, %d folds)", written, result.iou, result.flipped)
        return written
