"""What the silhouette is: its protrusions (head, arms, legs) from the outline's distance to its centre, so that a
drawing the template plainly cannot be (a four-legged animal on a humanoid, a blob, several figures)
is refused before fitting.

A protrusion's *tip* is a peak of the outline's distance from the figure's centre that stands out
from the dips on either side (its prominence) by at least :data:`PROMINENCE` of the figure's
height. A standing humanoid has about five
(head, two hands, two feet), two of them at the bottom (the feet); a four-legged animal seen from the
side has four at the bottom; a blob has none.

:func:`check_structure` compares the drawing's protrusions with the template's silhouette and
raises :class:`~charanim_usd.errors.ShapeMismatchError` (``--force`` skips the check) for:

* **several figures**: a second silhouette component at least :data:`SECOND_FIGURE` of the largest;
* **a blob**: at most two protrusions and fewer at the bottom than the template (no legs);
* **more legs**: at least two more protrusions in the bottom :data:`BOTTOM` of the height than the
  template has (four legs on a two-legged template).

Extra arms, antennae, tails and props are not refused (a humanoid with extra parts is still a
humanoid); the quality gate reports what the fit leaves uncovered.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from charanim_usd.errors import ShapeMismatchError

__all__ = [
    "Structure",
    "silhouette_structure",
    "prominent_peaks",
    "check_structure",
    "PROMINENCE",
    "BOTTOM",
    "SECOND_FIGURE",
]

#: A protrusion's tip stands out from the dips on either side by at least this fraction of the height.
PROMINENCE = 0.06
#: The bottom band of the height whose protrusions count as legs.
BOTTOM = 0.2
#: A second silhouette component at least this fraction of the largest is a second figure.
SECOND_FIGURE = 0.25


@dataclass
class Structure:
    """The protrusions of a closed outline.

    Attributes
    ----------
    tips : ndarray, shape (k, 2)
        The tip of each protrusion (outline coordinates, y up).
    indices : ndarray of int, shape (k,)
        The tips' positions in the outline.
    bottom : int
        Tips in the bottom :data:`BOTTOM` of the height.
    height : float
    """

    tips: np.ndarray
    bottom: int
    height: float
    indices: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    @property
    def count(self) -> int:
        return len(self.tips)


def prominent_peaks(x: np.ndarray, prominence: float) -> np.ndarray:
    """Indices of the peaks of ``x`` (n,) whose prominence is at least ``prominence``.

    The same peaks as ``scipy.signal.find_peaks(x, prominence=prominence)[0]``
    (``tests/test_structure.py`` checks it against scipy): a peak is a sample, or the middle of a
    flat run, higher than its neighbours on both sides (never the first or last sample); its
    prominence is its height over the higher of the lowest points between it and the nearest
    higher sample on either side (or the signal's end). Written here because importing
    ``scipy.signal`` costs every command about 0.8 s (it imports ``scipy.stats``).
    """
    x = np.asarray(x, dtype=np.float64).ravel()
    n = len(x)
    if n < 3:
        return np.zeros(0, dtype=np.int64)
    rises = np.flatnonzero(x[1:-1] > x[:-2]) + 1  # samples higher than the one before
    peaks = []
    for i in rises:
        j = i + 1
        while j < n and x[j] == x[i]:
            j += 1
        if j < n and x[j] < x[i]:
            peaks.append((i + j - 1) // 2)
    out = []
    for k in peaks:
        higher_left = np.flatnonzero(x[:k] > x[k])
        higher_right = np.flatnonzero(x[k + 1 :] > x[k])
        lo = higher_left[-1] + 1 if len(higher_left) else 0
        hi = k + 1 + higher_right[0] if len(higher_right) else n
        base = max(x[lo : k + 1].min(), x[k:hi].min())
        if x[k] - base >= prominence:
            out.append(k)
    return np.asarray(out, dtype=np.int64)


def silhouette_structure(loop: np.ndarray, prominence: float = PROMINENCE) -> Structure:
    """The protrusions of a closed outline (N, 2), y up (see the module docstring)."""
    p = np.asarray(loop, dtype=np.float64).reshape(-1, 2)
    n = len(p)
    lo, hi = p.min(axis=0), p.max(axis=0)
    height = float(hi[1] - lo[1])
    if n < 8 or height <= 0:
        return Structure(np.zeros((0, 2)), 0, height)
    radius = np.linalg.norm(p - p.mean(axis=0), axis=1)
    # the loop is closed: find peaks on three turns and keep those of the middle one
    peaks = prominent_peaks(np.tile(radius, 3), prominence * height)
    peaks = peaks[(peaks >= n) & (peaks < 2 * n)] - n
    peaks = np.sort(peaks)
    tips = p[peaks]
    bottom = int(np.count_nonzero(tips[:, 1] <= lo[1] + BOTTOM * height))
    return Structure(tips, bottom, height, peaks)


def check_structure(
    drawing_loop: np.ndarray,
    template_loop: np.ndarray,
    *,
    second_component: float = 0.0,
    where: str = "drawing",
    hint: str = "; --force fits it anyway",
) -> tuple[Structure, Structure]:
    """Refuse a drawing whose silhouette is plainly not the template's kind of figure.

    Parameters
    ----------
    drawing_loop, template_loop : ndarray, shape (N, 2) and (M, 2)
        The drawing's contour loop and the template's front silhouette loop, y up.
    second_component : float
        Size of the drawing's second-largest silhouette component over the largest's.
    where : str
        Names the drawing in the message.
    hint : str
        Ends the message (how to go on anyway).

    Returns
    -------
    (Structure, Structure)
        The drawing's and the template's.

    Raises
    ------
    ShapeMismatchError
        Several figures, a blob, or more legs than the template (see the module docstring).
    """
    force = hint
    if second_component >= SECOND_FIGURE:
        raise ShapeMismatchError(
            f"{where}: the silhouette has several figures (a second one {second_component:.0%} the size of "
            f"the largest); give a drawing of one character{force}"
        )
    drawing = silhouette_structure(drawing_loop)
    template = silhouette_structure(template_loop)
    if drawing.count <= 2 and drawing.bottom < template.bottom:
        raise ShapeMismatchError(
            f"{where}: the silhouette is a blob with no head or limbs standing out (the template has "
            f"{template.count} protrusions){force}"
        )
    if drawing.bottom >= template.bottom + 2:
        raise ShapeMismatchError(
            f"{where}: the figure stands on {drawing.bottom} legs, the template on {template.bottom} "
            f"(a four-legged animal on a two-legged template?){force}"
        )
    return drawing, template
