"""The drawing's outline strokes and fine interior detail, found and inpainted.

A drawn outline (the line along the silhouette, and the strokes joined to it that separate parts)
is view-dependent: seen from the front it is the silhouette, not paint on the side of the body.
Fine interior detail (eyes, mouth, buttons, lettering) belongs to the front only. This module
finds both in the image and gives the colour fields the bake samples:

- ``front``: the image with the outline and the strokes joined to it (lines between parts)
  inpainted from the colours around them (the line is restored as a view-dependent outline shell,
  :mod:`charanim_usd.usd.outline`);
- ``clean``: the image with every outline stroke and every piece of fine interior detail inpainted,
  and the outside filled from the inside: the colour of surface seen from the side or the back.

Outline: the colours of the silhouette's inner ring (pixels within 2 pixels of the outside) are
one ink colour when most of them lie close to their median; the ink-coloured pixels connected to
the ring are the outline strokes, and their mean thickness (area over ring length, within a depth
cap) is the line width. A drawing whose ring holds many colours (flat-shaded parts running up to
the silhouette) has no outline.

Fine detail: the image (outline removed), averaged over the analysis grid's cells and median
filtered (a paper's grain is no region), is quantised to a few colours (k-means, centres closer
than :data:`COLOUR_MERGE` taken as one), split into
connected regions, and a region is detail when the inside encloses it (less than 10 % of its
outer ring lies outside the silhouette: an eye on a face, a button between two stripes) and it is
smaller than ``detail_area`` of the silhouette, or when it is tiny (noise). Stripes, belts and
other bands that run to the silhouette are kept: the back keeps each part's colours and large
patterns but not its interior detail.

All fills are OpenImageIO's push-pull (:func:`charanim_usd.texture.plate.fill_holes`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.cluster.vq import kmeans2
from scipy.sparse.csgraph import connected_components

from charanim_usd.texture.images import cell_means, image_and_mask, upsample
from charanim_usd.texture.plate import fill_holes

__all__ = [
    "Outline",
    "Strokes",
    "find_outline",
    "fine_detail",
    "find_strokes",
    "without_outline",
    "srgb_to_linear",
    "linear_to_srgb",
]

#: Share of the inner ring that must lie close to its median colour for the drawing to have an outline.
RING_SHARE = 0.6
#: The back's Gaussian softening, as a share of the square root of the silhouette's area.
BACK_SOFTNESS = 0.02
#: The side colour's median filter: 5 pixels of the image scaled to 384 / SIDE_COARSE pixels (10
#: of 384): a band up to about half as thick (a sole's rim line, a seam, a stroke) does not show on
#: side-facing surface. The coarser grid makes the filter 13 times cheaper than 9 pixels at 384.
SIDE_COARSE = 2
#: Share of its surroundings' contrast to the ink by which a faint ink pixel is darker than them.
FAINT_SHARE = 0.35
#: k-means colours of the detail's quantisation closer than this (RGB in [0, 1]) are one colour.
COLOUR_MERGE = 0.1
#: Largest colour distance (RGB in [0, 1]) of an ink pixel from the outline colour.
INK_TOLERANCE = 0.22


@dataclass(frozen=True)
class Outline:
    """The drawing's outline.

    Attributes
    ----------
    present : bool
        The silhouette's inner ring is one ink colour.
    colour : (3,) float64
        Median colour of the ring (as the image encodes it, sRGB for a PNG).
    width_px : float
        Mean stroke thickness in pixels (0 without an outline).
    band : (H, W) bool
        Ink pixels joined to the ring within the depth cap, grown by one pixel: the silhouette line.
    strokes : (H, W) bool
        All ink pixels joined to the ring (interior part-separating strokes too), grown by two pixels.
    ring_share : float
        Share of ring pixels close to the median colour.
    """

    present: bool
    colour: np.ndarray
    width_px: float
    band: np.ndarray
    strokes: np.ndarray
    ring_share: float


@dataclass(frozen=True)
class Strokes:
    """What :func:`find_strokes` gives the bake.

    Attributes
    ----------
    outline : Outline
    detail : (H, W) bool
        Fine interior detail pixels.
    front : (H, W, C) float32
        The image with the outline and the strokes joined to it inpainted (the image itself
        without an outline).
    clean : (H, W, C) float32
        Strokes and detail inpainted, outside the silhouette filled from the inside.
    side : (H, W, C) float32
        ``clean`` median-filtered over 10 / 384 of the image's longer side (:data:`SIDE_COARSE`): the colour of
        side-facing surface, which shows no band thinner than that (a sole's rim line, a seam).
    side_px : int
        That filter's size in image pixels.
    side_inset : int
        How far inside the silhouette side-facing surface takes its colour, in image pixels: past
        the silhouette's band (5 pixels of the image scaled to 384, 3 at least).
    back : (H, W, C) float32
        ``clean`` smoothed by a Gaussian of :data:`BACK_SOFTNESS` times the square root of the
        silhouette's area: the colour of the back, whose parts and large patterns (stripes, belts)
        show with soft edges and none of the front's fine edges.
    """

    outline: Outline
    detail: np.ndarray
    front: np.ndarray
    clean: np.ndarray
    side: np.ndarray
    side_px: int
    back: np.ndarray
    side_inset: int = 3


def srgb_to_linear(c) -> np.ndarray:
    """sRGB-encoded values in [0, 1] -> linear (the IEC 61966-2-1 curve)."""
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _ink_layer(rgb, mask, depth, cap):
    """The depth layer (1-pixel shell inside the silhouette) most concentrated on one colour that
    differs from the interior: (colour, share) or (None, best share)."""
    interior = mask & (depth > cap)
    inner = np.median(rgb[interior][::7], axis=0) if interior.sum() > 8 else None
    near = np.flatnonzero((mask & (depth <= np.ceil(cap))).ravel())
    layer_of = np.ceil(depth.ravel()[near]).astype(np.int64)
    colours = rgb.reshape(-1, rgb.shape[-1])[near]
    order = np.argsort(layer_of, kind="stable")
    bounds = np.searchsorted(layer_of[order], np.arange(1, int(np.ceil(cap)) + 2))
    best, best_share = None, 0.0
    for d in range(1, int(np.ceil(cap)) + 1):
        layer = colours[order[bounds[d - 1] : bounds[d]]]
        if len(layer) < 8:
            continue
        colour = np.median(layer, axis=0).astype(np.float64)
        share = float((np.linalg.norm(layer - colour, axis=1) < INK_TOLERANCE).mean())
        distinct = inner is None or float(np.linalg.norm(inner - colour)) > INK_TOLERANCE
        if distinct and share > best_share:
            best, best_share = colour, share
    return best, best_share


def linear_to_srgb(c) -> np.ndarray:
    """Linear values in [0, 1] -> sRGB-encoded (the inverse of :func:`srgb_to_linear`)."""
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055)


def find_outline(image: np.ndarray, mask: np.ndarray) -> Outline:
    """Find the outline of a drawing (see the module's description).

    Parameters
    ----------
    image : (H, W, C) float, values in [0, 1]
    mask : (H, W) bool

    Returns
    -------
    Outline
    """
    img, mask = image_and_mask(image, mask, "outline", dtype=np.float32)
    rgb = img[..., :3]
    depth = ndimage.distance_transform_edt(mask)
    none = np.zeros(mask.shape, dtype=bool)
    cap = max(3.0, 0.04 * float(np.sqrt(mask.sum())))
    colour, share = _ink_layer(rgb, mask, depth, cap)
    if colour is None or share < RING_SHARE:
        return Outline(False, np.zeros(3) if colour is None else colour, 0.0, none, none, share)
    ink = mask & (np.linalg.norm(rgb - colour.astype(np.float32), axis=2) < INK_TOLERANCE)
    labels, _ = ndimage.label(ink, structure=np.ones((3, 3), bool))
    near = ink & (depth <= cap)
    joined = np.unique(labels[near])
    joined = joined[joined > 0]
    sizes = np.bincount(labels[near], minlength=labels.max() + 1)
    joined = joined[sizes[joined] >= 0.01 * near.sum()]  # specks near the edge are not the line
    strokes = np.isin(labels, joined)
    near = strokes & (depth <= cap)
    edge = mask & (depth <= 1.0)
    width = float(near.sum()) / max(float(edge.sum()), 1.0)
    strokes = _grown_strokes(rgb, mask, strokes, colour, width)
    # the line starts at the first 1-pixel layer that is mostly ink (a mask drawn a little wider
    # than the line leaves a margin before it) and is about ``width`` deep
    layers = np.ceil(depth[mask & (depth <= cap)]).astype(np.int64)
    inked = np.bincount(layers, weights=near[mask & (depth <= cap)], minlength=int(cap) + 2)
    counts = np.maximum(np.bincount(layers, minlength=int(cap) + 2), 1)
    start = int(np.argmax(inked / counts >= 0.5)) - 1 if (inked / counts >= 0.5).any() else 0
    near &= depth <= max(start, 0) + 1.5 * width + 1.0
    grow = np.ones((3, 3), bool)
    band = ndimage.binary_dilation(near, grow) & mask
    band |= _margin(near, mask, depth, max(start, 0) + 1.0)
    strokes = ndimage.binary_dilation(strokes, grow, iterations=2) & mask  # the anti-aliased rim too
    return Outline(True, colour, width, band, strokes | band, share)


def _grown_strokes(rgb, mask, seeds, colour, width):
    """The strokes ``seeds`` grown through the faint parts of the same lines (hysteresis).

    A pencil or pen line fades along its length and where it crosses another: pixels there are
    farther from the ink colour than :data:`INK_TOLERANCE` but still a line. A *faint ink* pixel
    is darker than its surroundings with thin dark lines removed (a grey closing of the luminance
    over about twice the line's width) by at least :data:`FAINT_SHARE` of that surrounding's
    contrast to the ink, or at least as dark as the ink and darker than its surroundings (a line
    in shadow, pressed harder), and within twice :data:`INK_TOLERANCE` of the ink colour. Faint ink
    connected to a stroke, or within 2 pixels of one (a break in the line), joins it. Large
    dark regions are no faint ink (the closing keeps them), so only lines grow.
    """
    lum = rgb @ np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
    ink_lum = float(np.dot(colour[:3], [0.2126, 0.7152, 0.0722]))
    k = 2 * int(np.ceil(width)) + 3
    paper = ndimage.grey_closing(lum, size=(k, k))
    contrast = paper - ink_lum
    darker = lum < paper - 0.02  # darker than the surroundings: a line, not a region the closing kept
    faint = mask & darker & (((contrast > 0.08) & (lum < paper - FAINT_SHARE * contrast)) | (lum <= ink_lum))
    faint &= np.linalg.norm(rgb - colour.astype(np.float32), axis=2) < 2.0 * INK_TOLERANCE
    faint &= ~seeds
    if not faint.any() or not seeds.any():
        return seeds
    eight = np.ones((3, 3), bool)
    labels, _ = ndimage.label(faint, structure=eight)
    gap = 2
    reach = ndimage.binary_dilation(seeds, eight, iterations=gap)
    joined = np.unique(labels[reach & (labels > 0)])
    return seeds | np.isin(labels, joined[joined > 0])


def _margin(line, mask, depth, deepest):
    """Mask pixels between the ``line`` and the silhouette's edge: regions the line cuts off whose
    pixels all lie within ``deepest`` pixels of the edge (the margin of a mask drawn a little wider
    than the line; a limb the line encloses is deeper and stays)."""
    free = mask & ~line
    labels, n = ndimage.label(free)
    if n == 0:
        return np.zeros(mask.shape, dtype=bool)
    top = ndimage.maximum(depth, labels, index=np.arange(1, n + 1))
    thin = np.concatenate([[False], np.asarray(top) <= deepest])
    return thin[labels] & free


def _enclosed(labels, n, outside_label, examine, outside_share: float = 0.1):
    """Per region (index 0 unused): whether less than ``outside_share`` of its outer ring lies
    outside the silhouette, i.e. the inside encloses it (one region or several: an eye on a face,
    a button on the line between two stripes). Only regions with ``examine[i]`` are looked at."""
    enclosed = np.zeros(n + 1, dtype=bool)
    grow = np.ones((3, 3), bool)
    for i, sl in enumerate(ndimage.find_objects(labels), start=1):
        if sl is None or i > n or not examine[i]:
            continue
        sl = tuple(slice(max(s.start - 2, 0), s.stop + 2) for s in sl)
        sub = labels[sl]
        filled = ndimage.binary_fill_holes(sub == i)
        ring = ndimage.binary_dilation(filled, grow, iterations=2) & ~filled
        around = sub[ring]
        enclosed[i] = around.size > 0 and float((around == outside_label).mean()) < outside_share
    return enclosed


def fine_detail(
    image: np.ndarray, mask: np.ndarray, *, colours: int = 10, detail_area: float = 0.03, scale_px: int = 384
) -> np.ndarray:
    """Fine interior detail: small regions that one other region encloses (see the module's description).

    Parameters
    ----------
    image : (H, W, C) float
        The drawing with its outline removed.
    mask : (H, W) bool
    colours : int
        k-means colours of the quantisation.
    detail_area : float
        Largest enclosed region, as a share of the silhouette's area.
    scale_px : int
        The analysis runs on the image scaled so that its longer side is at most this many pixels.

    Returns
    -------
    (H, W) bool
        Detail pixels (holes of detail regions included), inside ``mask``.
    """
    img, mask = image_and_mask(image, mask, "detail", dtype=np.float32)
    h, w = mask.shape
    step = _analysis_step((h, w), scale_px)
    hh, ww = h // step * step, w // step * step
    # each analysis pixel the mean of its cell and a 3 x 3 median over those: a photographed
    # paper's grain and a pen's speckle are not regions of their own
    small = ndimage.median_filter(cell_means(img[..., :3], step), size=(3, 3, 1), mode="nearest")
    m_small = cell_means(mask, step) > 0.5
    if m_small.sum() < 16:
        return np.zeros(mask.shape, dtype=bool)
    pix = small[m_small].astype(np.float64)
    rng = np.random.default_rng(0)
    sample = pix[rng.choice(len(pix), size=min(len(pix), 20000), replace=False)]
    k = int(min(colours, len(np.unique(np.round(sample * 64), axis=0))))
    centres, _ = kmeans2(sample, k, minit="++", seed=rng)
    d = ((pix[:, None, :] - centres[None]) ** 2).sum(axis=2)
    # k-means splits one noisy colour into several: centres closer than COLOUR_MERGE are one colour
    close = np.linalg.norm(centres[:, None] - centres[None], axis=2) < COLOUR_MERGE
    k, group = connected_components(close, directed=False)
    quant = np.full(m_small.shape, -1, dtype=np.int64)
    quant[m_small] = group[np.argmin(d, axis=1)]
    labels = np.zeros(m_small.shape, dtype=np.int64)
    n = 0
    for c in range(k):
        lab, nc = ndimage.label(quant == c)
        labels[lab > 0] = lab[lab > 0] + n
        n += nc
    outside = n + 1
    labels[~m_small] = outside
    area = np.bincount(labels.ravel(), minlength=n + 2)
    total = float(m_small.sum())
    ids = np.arange(n + 2)
    region = (ids <= n) & (ids > 0)
    tiny = region & (area < 0.0004 * total)
    detail_ids = tiny | _enclosed(labels, outside, outside, region & ~tiny & (area < detail_area * total))
    small_detail = detail_ids[labels]
    small_detail = ndimage.binary_fill_holes(small_detail) & m_small
    full = np.zeros((h, w), dtype=bool)
    full[:hh, :ww] = np.repeat(np.repeat(small_detail, step, axis=0), step, axis=1)
    full = ndimage.binary_dilation(full, np.ones((3, 3), bool), iterations=max(1, step // 2 + 1))
    return full & mask


def find_strokes(image: np.ndarray, mask: np.ndarray, *, outline: bool | None = None) -> Strokes:
    """The outline, the fine detail and the two colour fields the bake samples.

    Parameters
    ----------
    image : (H, W, C) float
    mask : (H, W) bool
    outline : bool, optional
        None: remove the outline band from ``front`` when the drawing has one; False: ``front`` is
        the image (the strokes are still left out of ``clean``).

    Returns
    -------
    Strokes
    """
    img, mask = image_and_mask(image, mask, "strokes", dtype=np.float32)
    found = find_outline(img, mask)
    # the outline and the strokes joined to it (lines between parts) are view-dependent: out of the
    # front's colours too (the outline shell draws the line wherever the surface turns away)
    front = img if outline is False or not found.present else _fill(img, found.strokes | ~mask)
    unstroked = _fill(img, found.strokes | ~mask) if outline is False and found.strokes.any() else front
    detail = fine_detail(unstroked, mask)
    clean = _fill(front, found.strokes | detail | ~mask)
    step = _analysis_step(mask.shape)
    coarse = SIDE_COARSE * step
    side_small = ndimage.median_filter(clean[::coarse, ::coarse], size=(5, 5, 1), mode="nearest")
    sigma = BACK_SOFTNESS * float(np.sqrt(mask.sum())) / step
    back_small = ndimage.gaussian_filter(
        clean[::step, ::step], (sigma, sigma, 0), mode="nearest", truncate=3.0
    )
    return Strokes(
        outline=found,
        detail=detail,
        front=front,
        clean=clean,
        side=upsample(side_small, mask.shape),
        side_px=5 * coarse,
        side_inset=max(3, 5 * step),
        back=upsample(back_small, mask.shape),
    )


def _analysis_step(shape, scale_px: int = 384) -> int:
    """The stride that brings an image's longer side to at most ``scale_px`` pixels."""
    return max(1, int(np.ceil(max(shape[:2]) / float(scale_px))))


def without_outline(image: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``image`` (H, W, C) with its outline strokes (:func:`find_outline` in ``mask`` (H, W))
    inpainted from the colours around them, as :func:`find_strokes` gives ``front``; unchanged when
    the drawing has no outline."""
    img, mask = image_and_mask(image, mask, "strokes", dtype=np.float32)
    found = find_outline(img, mask)
    return _fill(img, found.strokes | ~mask) if found.present else img


def _fill(img, hole):
    """``img`` with ``hole`` filled from the pixels outside it (:func:`charanim_usd.texture.plate.fill_holes`)."""
    if not hole.any() or hole.all():
        return img
    return fill_holes(img, hole)
