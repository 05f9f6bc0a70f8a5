"""The fold-over repair of a fit's deformed front view, and the clean-up after it: the silhouette
loop pinned, turned-over triangles untangled (Tutte re-embedding of folded patches, the monotone
untangler, then the barrier method of :mod:`charanim_usd.fit.barrier`), free vertices the repair
pushed out of the drawing pulled back in, and vertices below the ground line lifted onto it.

Used by step 4 of :func:`charanim_usd.fit.pipeline.fit_template`.
"""

from __future__ import annotations

import logging

import numpy as np

from charanim_usd.fit.barrier import barrier_untangle
from charanim_usd.fit.foldover import contain, folded, grow_region, reembed, untangle

__all__ = ["contain_again", "lift_to_ground", "repair_folds", "repair_folds_near"]

log = logging.getLogger(__name__)


def contain_again(rest_xy, xy, faces, loop, contour, flipped: int, rounds: int = 3, iou=None):
    """The fold repair's last resort (the barrier method) may push free vertices out of the drawing's
    silhouette; pull them back in (:func:`contain`) and untangle what that turns over, kept when it
    leaves no more turned-over triangles than before.

    When the local untangler alone leaves more, the barrier method untangles it and its result is
    pulled in and untangled again (up to ``rounds`` times in all); that result is kept only when it
    leaves no more turned-over triangles, fewer vertices outside and, with ``iou`` (a callable:
    x-y (n, 2) -> IoU with the drawing), an IoU at least :data:`IOU_KEPT` of the original's (the
    barrier method can shrink a limb to lift a fold). Returns (xy (n, 2), flipped, vertices moved).
    """
    inside, moved = contain(xy, loop, contour.mask, contour.pixel_to_stage)
    if not moved:
        return xy, flipped, 0
    out, left, _ = untangle(rest_xy, inside, faces, loop)
    if left <= flipped:
        return out, left, int(moved)
    best = None  # (vertices outside, xy, folds) of the best try that folds no more than before
    for _ in range(rounds - 1):
        out, left, _ = barrier_untangle(rest_xy, out, faces, loop)
        again, outside = contain(out, loop, contour.mask, contour.pixel_to_stage)
        if left <= flipped and (best is None or outside < best[0]):
            best = (outside, out, left)
        if not outside:
            break
        out, left, _ = untangle(rest_xy, again, faces, loop)
        if left <= flipped:
            best = (contain(out, loop, contour.mask, contour.pixel_to_stage)[1], out, left)
            break
    if best is None or best[0] >= moved or (iou is not None and iou(best[1]) < iou(xy) - IOU_KEPT):
        return xy, flipped, 0
    return best[1], best[2], int(moved - best[0])


#: How much IoU the barrier round of :func:`contain_again` may cost.
IOU_KEPT = 0.002


def lift_to_ground(rest_xy, xy, faces, loop, contour, flipped: int, rounds: int = 3):
    """Free vertices below the drawing's lowest point go up onto it, so the soles stand on the ground.

    The silhouette loop lies on the contour, whose lowest point is the ground line the character
    stands on (the template's, unless a pixel-to-stage map was given); the fold repair can still carry
    free vertices of the soles' back layer below it (where a foot is drawn smaller than the
    template's: a few centimetres on real drawings), which puts the feet through the floor at rest.
    Each round sets those vertices' y to the ground line and untangles what that turns over (the local
    untangler, then the barrier method); the result is kept when it leaves no more turned-over
    triangles than before. Returns (xy (n, 2), flipped, vertices lifted).
    """
    ground = float(contour.points[:, 1].min())
    free = np.ones(len(xy), dtype=bool)
    free[loop] = False
    out, left, lifted = xy, flipped, 0
    for _ in range(rounds):
        low = free & (out[:, 1] < ground)
        if not low.any():
            break
        out = out.copy()
        out[low, 1] = ground
        lifted += int(low.sum())
        out, left, _ = untangle(rest_xy, out, faces, loop)
        if left:
            out, left, _ = barrier_untangle(rest_xy, out, faces, loop)
    if left > flipped:
        return xy, flipped, 0
    return out, left, lifted


def repair_folds_near(rest_xy, xy, faces, loop):
    """:func:`repair_folds` on the part of the mesh around its folded triangles (8 rings at 64k points,
    as many more as the mesh is finer), the rest held: what a proxy's interpolation folds is local, so
    the cost follows the folded area, not the mesh's size. What is still folded then goes to
    ``repair_folds`` on the whole mesh. Returns what ``repair_folds`` returns."""
    bad = folded(rest_xy, xy, faces)
    if not bad.any():
        return repair_folds(rest_xy, xy, faces[:0], loop[:0])
    rings = max(8, int(round(8 * np.sqrt(len(xy) / 64000))))
    region, held = grow_region(faces, bad, len(xy), rings)
    verts = np.unique(faces[region])
    local = np.full(len(xy), -1, dtype=np.int64)
    local[verts] = np.arange(verts.size)
    is_loop = np.zeros(len(xy), dtype=bool)
    is_loop[loop] = True
    fixed = np.flatnonzero(held[verts] | is_loop[verts])
    sub, _, counts = repair_folds(rest_xy[verts], xy[verts], local[faces[region]], fixed, warn=False)
    out = xy.copy()
    out[verts] = sub
    if folded(rest_xy, out, faces).any():  # what the held border kept in: the whole mesh, from there
        out, flipped, more = repair_folds(rest_xy, out, faces, loop)
        return out, flipped, {k: counts[k] + more[k] for k in counts}
    return out, 0, counts


def repair_folds(rest_xy, xy, faces, loop, warn: bool = True):
    """The fold-over repair of a deformed x-y (n, 2) with ``loop`` pinned.

    Mirrored patches first (a Tutte re-embedding of each folded region, kept where it folds less),
    then the monotone untangler on what is left; a second pass catches what the first one uncovered.
    What the local steps leave stuck (folds hemmed in by the pinned rim) goes to the barrier method.
    ``warn`` logs a warning when folds are left (not for a part of a mesh that is repaired further).

    Returns
    -------
    xy : ndarray, shape (n, 2)
    flipped : int
        Front-facing triangles still turned over.
    counts : dict
        ``foldoverRepairedVertices``, ``foldoverRegionsReembedded``, ``foldoverBarrierMovedVertices``.
    """
    reembedded = repaired = 0
    flipped = 1
    for k in range(2):
        xy, regions = reembed(rest_xy, xy, faces, loop)
        reembedded += regions
        if k and not regions:
            break
        xy, flipped, moved = untangle(rest_xy, xy, faces, loop)
        repaired += moved
        if not flipped:
            break
    barrier_moved = 0
    if flipped:
        xy, flipped, barrier_moved = barrier_untangle(rest_xy, xy, faces, loop)
    if repaired:
        log.debug("fold-over repair moved %d free vertices", repaired)
    if flipped and warn:
        log.warning("the fit turned over %d front-facing triangles that could not be repaired", flipped)
    counts = {
        "foldoverRepairedVertices": int(repaired),
        "foldoverRegionsReembedded": int(reembedded),
        "foldoverBarrierMovedVertices": int(barrier_moved),
    }
    return xy, flipped, counts
