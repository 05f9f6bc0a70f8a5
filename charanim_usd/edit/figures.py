"""The fit's figures while the user drags: folds, silhouette IoU, and where they come from.

Two kinds of figures are shown. *Live* figures are computed from the ARAP solve of every drag (before the
fit's fold repair): the front-facing triangles it turns over (:func:`charanim_usd.fit.foldover.folded`)
and the silhouette IoU on a coarse pixel grid (the drawing's mask sampled every ``COARSE`` pixels), with
the grid cells where mesh and drawing disagree as the problem areas. *Fit* figures are those of the full
fit (fold repair, exact IoU) that the page asks for when a handle is released, which is what Save writes.

:func:`gate_figures` is the one place the quality gate's figures join these (see its docstring).
"""

from __future__ import annotations

import numpy as np

from charanim_usd.core.geometry import triangle_signed_areas
from charanim_usd.core.raster import rasterize_triangles, to_pixels
from charanim_usd.fit.foldover import front_faces

__all__ = ["COARSE", "LiveFigures", "gate_figures"]

#: Cell size (image pixels) of the live IoU's grid.
COARSE = 4
#: Rest signed area, relative to the largest, above which a triangle is front-facing (as the fit counts).
FRONT_REL = 1e-6


class LiveFigures:
    """Folds and coarse IoU of deformed front views against one drawing's mask.

    Parameters
    ----------
    rest_xy : (N, 2) ndarray
        The template's front-view x-y.
    faces : (M, 3) ndarray of int
    contour : Contour
        Gives the mask, the resolution and the pixel-to-stage similarity.
    cell : int
        Grid cell size in pixels.
    """

    def __init__(self, rest_xy: np.ndarray, faces: np.ndarray, contour, cell: int = COARSE):
        self.rest_xy = np.asarray(rest_xy, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64)
        self.front, _ = front_faces(self.rest_xy, self.faces, FRONT_REL)
        # a drag's fold check looks at the front-facing triangles only (half the mesh's)
        self._front_index = np.flatnonzero(self.front)
        self._front_faces = self.faces[self._front_index]
        self.pixel_to_stage = np.asarray(contour.pixel_to_stage, dtype=np.float64)
        width, height = (int(v) for v in contour.resolution)
        self.cell = int(cell)
        self.grid = (-(-width // self.cell), -(-height // self.cell))  # (w, h) cells
        xs = np.minimum(np.arange(self.grid[0]) * self.cell + self.cell // 2, width - 1)
        ys = np.minimum(np.arange(self.grid[1]) * self.cell + self.cell // 2, height - 1)
        self.mask = np.asarray(contour.mask, dtype=bool)[np.ix_(ys, xs)]

    def folded(self, xy: np.ndarray) -> np.ndarray:
        """Indices (f,) of the front-facing triangles that ``xy`` (N, 2) turns over (as
        :func:`charanim_usd.fit.foldover.folded` counts them, with the front faces found once)."""
        return self._front_index[triangle_signed_areas(xy, self._front_faces) < 0]

    def coarse_iou(self, xy: np.ndarray) -> tuple[float, np.ndarray]:
        """Silhouette IoU of ``xy`` (N, 2) on the coarse grid, and the grid's disagreements.

        Returns
        -------
        iou : float
        problems : (h, w) ndarray of uint8
            0 where mesh and drawing agree, 1 where the drawing is not covered, 2 where the mesh spills
            over the background.
        """
        w, h = self.grid
        px = to_pixels(xy, self.pixel_to_stage) / self.cell
        _, x, y, _ = rasterize_triangles(px[self.faces], w, h)
        covered = np.zeros((h, w), dtype=bool)
        covered[y, x] = True
        union = np.count_nonzero(covered | self.mask)
        iou = float(np.count_nonzero(covered & self.mask) / union) if union else 0.0
        problems = np.zeros((h, w), dtype=np.uint8)
        problems[self.mask & ~covered] = 1
        problems[covered & ~self.mask] = 2
        return iou, problems


def gate_figures(result) -> dict:
    """The figures of a full fit (``FitResult``) as the page shows them on release and after Save.

    The single place the quality gate's figures join the editor's: ``iou`` and ``folds`` (what the fit
    itself measures), then, when the gate has judged the fit (``result.quality``, set by
    :func:`charanim_usd.layers.fit.judge_fit`), its ``verdict``, its ``worst`` figure in words, and each
    figure's value and level (``gate``: outside the silhouette, longest edge and edge growth, the
    spikes, triangle growth, depth ratios, turned-over triangles, IoU).
    """
    out = {"iou": float(result.iou), "folds": int(result.flipped)}
    quality = getattr(result, "quality", None)
    if quality:
        out["verdict"] = quality.get("verdict")
        out["worst"] = quality.get("worst")
        out["gate"] = {
            name: {"value": figure.get("value"), "level": figure.get("level")}
            for name, figure in quality.get("figures", {}).items()
        }
    return out
