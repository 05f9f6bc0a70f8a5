"""The fold-over repair of a fit's deformed front view, and the clean-up after it: the silhouette
loop pinned, turned-over triangles untangled (Tutte re-embedding of folded patches, the monotone
untangler, then the barrier method of :mod:`charanim_usd.fit.barrier`), free vertices the repair
pushed out of the drawing pulled back in, and vertices below the ground line lifted onto it.

Used by step 4 of :func:`charanim_usd.fit.pipeline.fit_template`.
"""

from __future__ import annotations

import logging

import numpy as np

from charanim_usd.core.geometry import transform_points_2d
from charanim_usd.core.geometry import triangle_signed_areas as signed_areas
from charanim_usd.core.raster import covered_pixels, mask_iou
from charanim_usd.fit.barrier import barrier_untangle, character_height
from charanim_usd.fit.foldover import (
    contain,
    folded,
    grow_region,
    pull_towards,
    reembed,
    untangle,
    vertex_flags,
)

__all__ = [
    "contain_again",
    "lift_to_ground",
    "on_region",
    "REGION_RINGS",
    "repair_folds",
    "repair_folds_near",
]

log = logging.getLogger(__name__)


#: How many rings around a problem a local repair takes in, at every size. A fold the region's
#: held border keeps in goes on to the whole mesh (:func:`repair_folds_near`), and a clean-up that
#: would leave more folds is not kept, so more rings only cost: on the bundled template subdivided
#: to 256k points, 16 rings (the 64k region's width in the coarser mesh's units) gave the same
#: folds (0), IoU (0.9991) and distances from the full-mesh solve (median 0.39%, worst 7.3% of the
#: height) as 8, for 4.1 s more of the repair and clean-up (19.7 s against 15.6 s CPU).
REGION_RINGS = 8


#: A region of more than this share of the mesh's vertices is the whole mesh (:func:`on_region`).
WHOLE_SHARE = 0.5
#: Below this many points :func:`on_region` works on the whole mesh: a whole-mesh repair call's setup
#: is then a few milliseconds, and a held border can leave the local untangler a fold the whole mesh
#: would not (measured on the bundled template: the clean-up cost 0.9 s instead of 0.15 s).
REGION_MIN_POINTS = 32_000


def on_region(fn, rest_xy, xy, faces, fixed, seed, rings: int, rel: float = 1e-6):
    """``fn`` run on the part of the mesh within ``rings`` rings of the ``seed`` triangles, the rest held.

    ``fn(rest_xy, xy, faces, fixed, rel, embed)`` takes the arrays of a mesh and returns its x-y
    first; here it gets the region's vertices (every triangle of theirs is in the region, or they are
    held with ``fixed``), so what it moves never touches a triangle outside the region and the folds
    outside it stay as they were; ``embed(sub)`` gives the whole mesh's x-y (n, 2) with a region x-y
    written in. ``rel`` is rescaled so that the region's triangles are front-facing exactly where
    they are in the whole mesh. A region of more than :data:`WHOLE_SHARE` of the vertices, or any
    region of a mesh of fewer than :data:`REGION_MIN_POINTS` points, is the whole mesh (nothing held
    but ``fixed``). The cost follows the region's size, not the mesh's: every repair
    step builds its incidence and adjacency once per call and walks its candidates per round, which
    on a 256k-point mesh is most of a call that has a few dozen folds to lift.

    Parameters
    ----------
    fn : callable
    rest_xy, xy : ndarray, shape (n, 2)
    faces : ndarray of int, shape (m, 3)
    fixed : ndarray of int
        Vertices that must not move.
    seed : ndarray of bool, shape (m,)
        The triangles the region grows from.
    rings : int
    rel : float
        Front-facing threshold of the whole mesh, as in :func:`~charanim_usd.fit.foldover.folded`.

    Returns
    -------
    xy : ndarray, shape (n, 2)
        ``xy`` with the region's result written in.
    more : tuple
        The rest of what ``fn`` returned (counts on the region).
    """
    n = len(xy)
    xy = np.asarray(xy, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    verts = None
    if n >= REGION_MIN_POINTS:
        region, held = grow_region(faces, seed, n, rings)
        verts = np.flatnonzero(np.bincount(faces[region].ravel(), minlength=n))
    if verts is None or verts.size > WHOLE_SHARE * n:  # the whole mesh, without a held border
        sub, *more = fn(rest_xy, xy, faces, fixed, rel, _Embed(xy, None))
        return sub, tuple(more)
    local = np.full(n, -1, dtype=np.int64)
    local[verts] = np.arange(verts.size)
    sub_faces = local[faces[region]]
    largest = np.abs(signed_areas(rest_xy, faces)).max(initial=0.0)
    local_largest = np.abs(signed_areas(rest_xy[verts], sub_faces)).max(initial=0.0)
    sub_rel = rel * largest / local_largest if local_largest > 0 else rel
    sub_fixed = np.flatnonzero(held[verts] | vertex_flags(n, fixed)[verts])
    embed = _Embed(xy, verts)
    sub, *more = fn(rest_xy[verts], xy[verts], sub_faces, sub_fixed, sub_rel, embed)
    return embed(sub), tuple(more)


class _Embed:
    """``embed(sub)``: the whole mesh's x-y (n, 2) with a region's x-y (r, 2) written in at its
    vertices ``verts`` (r,) (None: the region is the whole mesh, ``sub`` is returned as it is)."""

    def __init__(self, xy: np.ndarray, verts: np.ndarray | None):
        self.xy, self.verts = xy, verts

    def __call__(self, sub: np.ndarray) -> np.ndarray:
        if self.verts is None:
            return sub
        out = self.xy.copy()
        out[self.verts] = sub
        return out


class _RegionIoU:
    """IoU with the drawing's mask (:func:`~charanim_usd.core.raster.mask_iou` of the pixels whose
    centres the mesh's triangles cover) of the whole mesh, for x-y that differ from ``embed.xy`` only
    at the region's vertices (``embed.verts``): the triangles without a corner there are rasterized
    once (at the first call), a call maps the region's vertices to pixels and rasterizes the
    triangles that have a corner among them. The same figure as rasterizing every triangle each time.

    With ``changed`` (indices into the whole mesh), only those vertices may differ from
    ``embed.xy`` in the x-y a call is given, and only the triangles with a corner among them are
    rasterized per call."""

    def __init__(self, faces: np.ndarray, embed: _Embed, contour, changed: np.ndarray | None = None):
        self.mask = np.asarray(contour.mask, dtype=bool)
        self.to_px = np.linalg.inv(contour.pixel_to_stage)
        self.embed, self.faces, self.changed = embed, faces, changed
        self.moving, self.still, self.px = faces, None, None

    def _cover(self, px, faces, out):
        h, w = self.mask.shape
        return covered_pixels(px[faces], w, h, out)

    def __call__(self, sub: np.ndarray) -> float:
        verts = self.embed.verts
        if self.still is None:
            self.still = np.zeros(self.mask.shape, dtype=bool)
            may = verts if self.changed is None else self.changed
            if may is not None:
                self.px = transform_points_2d(self.embed.xy, self.to_px)
                moves = vertex_flags(len(self.px), may)[self.faces].any(axis=1)
                self.moving = self.faces[moves]
                self._cover(self.px, self.faces[~moves], self.still)
        if verts is None:
            px = transform_points_2d(sub, self.to_px)
        else:
            px = self.px.copy()
            px[verts] = transform_points_2d(sub, self.to_px)
        return mask_iou(self._cover(px, self.moving, self.still.copy()), self.mask)


def _moved_faces(faces: np.ndarray, before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """(m,) bool: the triangles of ``faces`` (m, 3) with a corner that moved from ``before`` to
    ``after`` (n, 2)."""
    return np.any(before != after, axis=1)[faces].any(axis=1)


def contain_again(rest_xy, xy, faces, loop, contour, flipped: int, keep_iou: bool = True):
    """The fold repair's last resort (the barrier method) may push free vertices out of the drawing's
    silhouette; pull them back in, each towards its nearest inside point (:func:`contain`) only as
    far as its front-facing triangles allow (:func:`pull_towards`).

    The pull is monotone: it turns nothing over, so it needs no untangling afterwards. (Pulling them
    all the way in folds what the untangler cannot always lift, and the barrier method that lifts it
    moves the freed vertices out again.) It is kept when fewer vertices are left outside and, with
    ``keep_iou``, the IoU of the whole mesh with the drawing's mask is no more than
    :data:`IOU_KEPT` below the original's. All of it runs on the part of the mesh around the
    vertices pulled in (:func:`on_region`), the IoU too (:class:`_RegionIoU`). Returns
    (xy (n, 2), flipped, vertices moved).
    """
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    inside, moved = contain(xy, loop, contour.mask, contour.pixel_to_stage)
    if not moved:
        return xy, flipped, 0
    seed = _moved_faces(faces, xy, inside)

    def step(r_xy, sub, f, fixed, rel, embed, before):
        def region_iou(changed):  # the IoU for x-y of the region that differ at ``changed`` (its own indices)
            return _RegionIoU(faces, embed, contour, changed if embed.verts is None else embed.verts[changed])

        return _contain_again(r_xy, sub, f, fixed, rel, contour, before, region_iou if keep_iou else None)

    return _clean_up_on_region(step, rest_xy, xy, faces, loop, seed, flipped)


def _clean_up_on_region(step, rest_xy, xy, faces, loop, seed, flipped: int):
    """A clean-up ``step(rest_xy, xy, faces, fixed, rel, embed, folds_before) -> (xy, folds, count)``
    run on the region around the ``seed`` triangles (:func:`on_region`), its folds counted there and
    the whole mesh's total kept: ``flipped`` less the region's folds before plus those after.
    Returns (xy (n, 2), flipped, count); the input unchanged when the step did nothing."""

    def local(r_xy, sub, f, fixed, rel, embed):
        before = int(np.count_nonzero(folded(r_xy, sub, f, rel)))
        return (*step(r_xy, sub, f, fixed, rel, embed, before), before)

    out, (left, count, before) = on_region(local, rest_xy, xy, faces, loop, seed, REGION_RINGS)
    if not count:
        return xy, flipped, 0
    return out, flipped - before + left, count


def _contain_again(rest_xy, xy, faces, fixed, rel, contour, flipped, iou):
    """:func:`contain_again` on a mesh (or a region of one); returns (xy, flipped, vertices moved)."""
    inside, moved = contain(xy, fixed, contour.mask, contour.pixel_to_stage)
    if not moved:
        return xy, flipped, 0
    pulled = np.flatnonzero(np.any(inside != xy, axis=1))
    out, reached = pull_towards(rest_xy, xy, faces, fixed, pulled, inside[pulled], rel=rel)
    for _ in range(DRAG_PASSES):
        if reached.all():
            break
        out = _drag(rest_xy, out, faces, fixed, pulled[~reached], inside[pulled[~reached]], rel)
        out, reached = pull_towards(rest_xy, out, faces, fixed, pulled, inside[pulled], rel=rel)
    left = int(np.count_nonzero(folded(rest_xy, out, faces, rel)))
    outside = contain(out, fixed, contour.mask, contour.pixel_to_stage)[1]
    if outside >= moved:
        return xy, flipped, 0
    if iou is not None:
        measure = iou(np.flatnonzero(np.any(out != xy, axis=1)))
        if measure(out) < measure(xy) - IOU_KEPT:
            return xy, flipped, 0
    return out, left, int(moved - outside)


#: Times :func:`contain_again` drags the neighbours of the vertices its pull left short.
DRAG_PASSES = 3


def _drag(rest_xy, xy, faces, fixed, short, goal, rel):
    """Make room for the vertices ``short`` (s,) that a monotone pull left short of ``goal`` (s, 2): each
    of their neighbours moves (monotonely, :func:`pull_towards`) by half the mean of the moves its
    short neighbours still have to make. Returns the x-y (n, 2)."""
    n = len(xy)
    e = np.asarray(faces, dtype=np.int64)[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    e = np.concatenate([e, e[:, ::-1]])
    slot = np.full(n, -1, dtype=np.int64)
    slot[short] = np.arange(short.size)
    e = e[(slot[e[:, 0]] >= 0) & (slot[e[:, 1]] < 0)]  # short vertex -> a neighbour not short
    if not len(e):
        return xy
    rest = goal - xy[short]
    total = np.zeros((n, 2))
    np.add.at(total, e[:, 1], rest[slot[e[:, 0]]])
    count = np.bincount(e[:, 1], minlength=n)
    nb = np.flatnonzero(count)
    moved, _ = pull_towards(
        rest_xy, xy, faces, fixed, nb, xy[nb] + 0.5 * total[nb] / count[nb, None], rel=rel
    )
    return moved


#: How much IoU the monotone pull of :func:`contain_again` may cost.
IOU_KEPT = 0.002


def lift_to_ground(rest_xy, xy, faces, loop, contour, flipped: int, rounds: int = 6):
    """Free vertices below the drawing's lowest point go up onto it, so the soles stand on the ground.

    The silhouette loop lies on the contour, whose lowest point is the ground line the character
    stands on (the template's, unless a pixel-to-stage map was given); the fold repair can still carry
    free vertices of the soles' back layer below it (where a foot is drawn smaller than the
    template's: a few centimetres on real drawings), which puts the feet through the floor at rest.
    Each round sets those vertices' y to the ground line and untangles what that turns over (the local
    untangler, then the barrier method) with the lifted vertices held there; the result is kept when it leaves no more turned-over
    triangles than before. It runs on the part of the mesh around the low vertices
    (:func:`on_region`). Returns (xy (n, 2), flipped, vertices lifted).
    """
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    ground = float(contour.points[:, 1].min())
    low = ~vertex_flags(len(xy), loop) & (np.asarray(xy)[:, 1] < ground)
    if not low.any():
        return xy, flipped, 0
    height = character_height(xy, loop)

    def step(r_xy, sub, f, fixed, rel, embed, before):
        return _lift(r_xy, sub, f, fixed, rel, ground, before, rounds, height)

    return _clean_up_on_region(step, rest_xy, xy, faces, loop, low[faces].any(axis=1), flipped)


def _lift(rest_xy, xy, faces, fixed, rel, ground, flipped, rounds, height):
    """:func:`lift_to_ground` on a mesh (or a region of one); returns (xy, flipped, vertices lifted).

    A lifted vertex is held on the ground line by the local untangler that follows (and in every later
    round), so what it moves cannot carry the vertex below again; what that leaves stuck goes to the
    barrier method with only ``fixed`` held, and a vertex it pushes below is lifted by the next
    round."""
    free = ~vertex_flags(len(xy), fixed)
    held = ~free
    out, left, lifted = xy, flipped, 0
    for _ in range(rounds):
        low = free & (out[:, 1] < ground)
        if not low.any():
            break
        out = out.copy()
        out[low, 1] = ground
        lifted += int(low.sum())
        held |= low
        hold = np.flatnonzero(held)
        out, left, _ = untangle(rest_xy, out, faces, hold, rel=rel)
        if left:  # what holding them leaves stuck, the barrier method may move them for (lifted again)
            out, left, _ = barrier_untangle(rest_xy, out, faces, fixed, rel=rel, height=height)
    if left > flipped:
        return xy, flipped, 0
    return out, left, lifted


def repair_folds_near(rest_xy, xy, faces, loop):
    """:func:`repair_folds` on the part of the mesh around its folded triangles (:data:`REGION_RINGS`
    rings), the rest held: what a deformation folds is local, so the cost follows the folded area,
    not the mesh's size. What is still folded then goes to ``repair_folds`` on the whole mesh.
    Returns what ``repair_folds`` returns."""
    bad = folded(rest_xy, xy, faces)
    if not bad.any():
        return repair_folds(rest_xy, xy, faces[:0], loop[:0])
    height = character_height(xy, loop)

    def local(r_xy, sub, f, fixed, rel, embed):
        return repair_folds(r_xy, sub, f, fixed, warn=False, rel=rel, height=height)

    out, (_, counts) = on_region(local, rest_xy, xy, faces, loop, bad, REGION_RINGS)
    if folded(rest_xy, out, faces).any():  # what the held border kept in: the whole mesh, from there
        out, flipped, more = repair_folds(rest_xy, out, faces, loop)
        return out, flipped, {k: counts[k] + more[k] for k in counts}
    return out, 0, counts


#: Rounds over which the fold repair's untangler must take away 2% of the folds to go on
#: (:func:`~charanim_usd.fit.foldover.untangle`'s ``window``), in a repair that starts with at least
#: :data:`STALL_FOLDS` folded triangles; what it leaves goes to the barrier method. On the bundled
#: template subdivided to 256k points the untangler's tail took 4 s for the last 9% of the folds
#: (941 -> 858 in 136 rounds; 3,750 at the start), and the barrier method lifted them for less. In a
#: smaller repair (a few hundred folds on the bundled template, 1,500 at 64k) the tail is cheap and
#: what it lifts the barrier method would lift by pushing vertices out of the drawing (the farthest
#: vertex outside 0.3% -> 1.6% of the height on character.png), so it runs to the end there.
STALL_ROUNDS = 16
STALL_FOLDS = 2000


def repair_folds(rest_xy, xy, faces, loop, warn: bool = True, rel: float = 1e-6, height=None):
    """The fold-over repair of a deformed x-y (n, 2) with ``loop`` pinned.

    Mirrored patches first (a Tutte re-embedding of each folded region, kept where it folds less),
    then the monotone untangler on what is left; a second pass catches what the first one uncovered.
    What the local steps leave stuck (folds hemmed in by the pinned rim) goes to the barrier method.
    ``warn`` logs a warning when folds are left (not for a part of a mesh that is repaired further).
    ``rel`` is the front-facing threshold (:func:`~charanim_usd.fit.foldover.folded`) and ``height``
    the character's height the barrier method's moves are bounded by (its default: the height of
    ``loop``), both given for a region of a mesh (:func:`on_region`).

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
        xy, regions = reembed(rest_xy, xy, faces, loop, rel=rel)
        reembedded += regions
        if k and not regions:
            break
        window = STALL_ROUNDS if np.count_nonzero(folded(rest_xy, xy, faces, rel)) >= STALL_FOLDS else 0
        xy, flipped, moved = untangle(rest_xy, xy, faces, loop, rel=rel, window=window)
        repaired += moved
        if not flipped:
            break
    barrier_moved = 0
    if flipped:
        xy, flipped, barrier_moved = barrier_untangle(rest_xy, xy, faces, loop, rel=rel, height=height)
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
