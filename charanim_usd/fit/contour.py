"""The contour loop C of a character image: its outer outline as an evenly spaced closed loop in stage space.

Following "Animating Character Images in 3D Space", the character's silhouette mask is found, its outer
boundary traced with sub-pixel accuracy and resampled by arc length, and mapped by a 2D similarity onto the
template's front-view silhouette (same height, same ground line, same horizontal centre).

Pixel coordinates are continuous: x to the right, y DOWN, the image spans [0, W] x [0, H], so the centre
of pixel (column i, row j) is at (i + 0.5, j + 0.5). 3x3 matrices follow the row-vector convention of the
project's 4x4 matrices: a point maps as ``[x, y, 1] @ M``, translation in ``M[2, :2]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage as ndi
from skimage import color, filters, measure, transform

from charanim_usd.core.geometry import signed_area, transform_points_2d
from charanim_usd.errors import ContourError
from charanim_usd.schemas.tokens import MASK_SOURCE_ALPHA, MASK_SOURCE_BACKGROUND_KEY, MASK_SOURCE_MASK

__all__ = [
    "Contour",
    "extract_contour",
    "silhouette_mask",
    "background_key_mask",
    "trace_outer_boundary",
    "resample_closed_loop",
    "similarity_to_bbox",
]


@dataclass
class Contour:
    """The contour loop C of an image.

    Attributes
    ----------
    points_px : (N, 2) float64
        Loop in pixel coordinates (x right, y down, pixel centres at +0.5).
    points : (N, 2) float64
        The same loop in front-view stage space (y up), counter-clockwise, closed implicitly, evenly spaced by
        arc length; point 0 is the topmost point (largest stage y).
    pixel_to_stage : (3, 3) float64
        ``[x, y, 1] @ pixel_to_stage`` maps pixel to stage coordinates (a similarity with a y flip).
    resolution : tuple of int
        ``(W, H)`` of the image.
    mask : (H, W) bool
        The silhouette: largest connected component, holes filled.
    mask_source : str
        ``'mask'``, ``'alpha'`` or ``'backgroundKey'``.
    image_path : str
        Name of the image file the pixels came from.
    mask_path : str or None
        Name of the mask file when ``mask_source == 'mask'``.
    info : dict
        ``channel_names`` and ``alpha_channel`` of the image.
    extra_parts : tuple of ExtraPart or None
        The protrusions cut off the loop (:mod:`charanim_usd.fit.extra_parts`: ``points_px`` and
        ``points`` are then the cut loop, ``mask`` still the whole drawing's); None when the loop has
        not been looked at for them.
    fit_mask : (H, W) bool or None
        The silhouette without the extra parts (None: ``mask``).
    """

    points_px: np.ndarray
    points: np.ndarray
    pixel_to_stage: np.ndarray
    resolution: tuple
    mask: np.ndarray
    mask_source: str
    image_path: str
    mask_path: str | None = None
    info: dict = field(default_factory=dict)
    extra_parts: tuple | None = None
    fit_mask: np.ndarray | None = None

    @property
    def shape_mask(self) -> np.ndarray:
        """The silhouette the template is fitted to: ``fit_mask`` when parts were cut, else ``mask``."""
        return self.mask if self.fit_mask is None else self.fit_mask


# ----------------------------------------------------------------------------------------------- geometry


def similarity_to_bbox(points_px, target_bbox) -> np.ndarray:
    """The pixel -> stage similarity that puts a loop on a target front-view bounding box.

    Same height, same ground line (the loop's lowest point lands on the target's min y), same horizontal
    centre (bounding-box centres). Image y points down, so the map flips y.

    Parameters
    ----------
    points_px : (N, 2) array
        Loop in pixel coordinates.
    target_bbox : (2, 2) array
        ``[[xmin, ymin], [xmax, ymax]]`` of the template silhouette in front view (y up).

    Returns
    -------
    (3, 3) float64
        Row-vector matrix: ``[x, y, 1] @ M``.

    Raises
    ------
    ContourError
        Degenerate loop or target (zero height).
    """
    p = np.asarray(points_px, dtype=np.float64)
    b = np.asarray(target_bbox, dtype=np.float64).reshape(2, 2)
    h_px = p[:, 1].max() - p[:, 1].min()
    h_t = b[1, 1] - b[0, 1]
    if not (h_px > 0 and h_t > 0 and np.all(np.isfinite(b))):
        raise ContourError(
            f"cannot fit the contour (height {h_px} px) onto the template box {b.tolist()}: "
            "zero or invalid height"
        )
    s = h_t / h_px
    cx_px = 0.5 * (p[:, 0].min() + p[:, 0].max())
    cx_t = 0.5 * (b[0, 0] + b[1, 0])
    m = np.zeros((3, 3))
    m[0, 0], m[1, 1], m[2, 2] = s, -s, 1.0
    m[2, 0] = cx_t - s * cx_px
    m[2, 1] = b[0, 1] + s * p[:, 1].max()
    return m


def resample_closed_loop(points, n_points=None, spacing=None) -> np.ndarray:
    """Resample a closed polyline (implicitly closed) to points evenly spaced by arc length.

    Parameters
    ----------
    points : (M, 2) array
    n_points : int, optional
        Number of output points.
    spacing : float, optional
        Target spacing (in the points' units) when ``n_points`` is not given; default 1.0.

    Returns
    -------
    (N, 2) float64
        Starts at ``points[0]``; same direction.
    """
    p = np.asarray(points, dtype=np.float64)
    closed = np.vstack([p, p[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    if total <= 0:
        raise ContourError("cannot resample a contour of zero length")
    if n_points is None:
        n_points = max(8, int(round(total / float(spacing or 1.0))))
    if n_points < 3:
        raise ContourError(f"a contour loop needs at least 3 points, got n_points={n_points}")
    t = np.arange(n_points) * (total / n_points)
    return np.column_stack([np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])])


# ----------------------------------------------------------------------------------------------- masks


def second_component_ratio(mask) -> float:
    """Size of the second-largest connected component of ``mask`` (H, W) bool over the largest's
    (0 for one component): a second figure in the drawing."""
    lbl, n = ndi.label(mask)
    if n < 2:
        return 0.0
    sizes = np.sort(np.bincount(lbl.ravel(), minlength=n + 1)[1:])
    return float(sizes[-2] / sizes[-1])


def _largest_component(mask):
    lbl, n = ndi.label(mask)
    if n == 0:
        return np.zeros_like(mask, dtype=bool)
    sizes = np.bincount(lbl.ravel(), minlength=n + 1)
    sizes[0] = 0
    return lbl == int(np.argmax(sizes))


def mask_box(mask, margin):
    """Slices of the bounding box of ``mask``'s True pixels grown by ``margin`` (clipped to the array)."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    return (
        slice(max(rows[0] - margin, 0), rows[-1] + margin + 1),
        slice(max(cols[0] - margin, 0), cols[-1] + margin + 1),
    )


def _fill_holes(mask):
    """``ndi.binary_fill_holes`` of a non-empty mask, computed on its bounding box grown by one pixel.

    Exact: the grown box's rim is background and connected, so a background region reaches the
    box's rim exactly when it reaches the image's border (on a photograph the character may cover
    a small part of the image; the fill then costs that part only).
    """
    box = mask_box(mask, 1)
    out = np.zeros_like(mask, dtype=bool)
    out[box] = ndi.binary_fill_holes(mask[box])
    return out


def _eroded(mask, n):
    """``ndi.binary_erosion(mask, iterations=n)`` (the cross, outside the image background), computed as
    the pixels farther than ``n`` from the background in the city-block metric: one distance transform
    instead of ``n`` erosion passes (n crosses make the diamond of radius n)."""
    return ndi.distance_transform_cdt(np.pad(mask, 1), metric="taxicab")[1:-1, 1:-1] > n


def _close(mask, radius):
    """Morphological closing by the digital disk of radius ``int(radius)`` (``skimage.morphology.disk``),
    the image surrounded by background, then OR the mask.

    Computed with two exact Euclidean distance transforms instead of ``ndi.binary_closing``: a pixel is
    in the dilation when a mask pixel is within ``r`` of it, in the erosion of that when no pixel
    outside it is within ``r`` (the disk is ``x^2 + y^2 <= r^2``, and the distance of integer offsets
    compares exactly with the integer ``r``).
    """
    if radius < 1:
        return mask
    r = int(radius)
    padded = np.pad(mask, r + 1)
    dilated = ndi.distance_transform_edt(~padded) <= r
    closed = ndi.distance_transform_edt(dilated) > r
    return closed[r + 1 : -r - 1, r + 1 : -r - 1] | mask


def background_key_mask(
    pixels,
    *,
    band=0.02,
    k_mad=5.0,
    lightness_weight=0.25,
    close_radius=0.015,
    max_side=1024,
    max_border_contact=0.3,
):
    """Silhouette mask of a drawing without alpha, keyed against a background estimated from the border.

    The border band's median colour (CIELAB, lightness weighted down so paper shading matters less) is the
    background; the distance image is thresholded at ``min(Otsu, median + k_mad * 1.4826 * MAD)`` of the band
    distances (at least 2 Delta-E), strokes are joined by a morphological closing and enclosed regions
    filled. If the largest region covers much of the border (a sheet of paper photographed on a table), the
    key is repeated inside that region with its own inner border band (up to 3 levels).

    Parameters
    ----------
    pixels : (H, W, C) float array in [0, 1]
    band : float
        Border band width as a fraction of min(H, W).
    k_mad : float
        Threshold in robust standard deviations of the band's distances.
    lightness_weight : float
        Weight of L* against a*, b* in the colour distance.
    close_radius : float
        Closing radius as a fraction of max(H, W) (of the working resolution).
    max_side : int
        The key is computed on a box-filtered copy whose longest side is at most this; the mask is
        upsampled back (bilinear, level 0.5).
    max_border_contact : float
        Fraction of the band covered above which a region is taken as background layer, not character.

    Returns
    -------
    (H, W) float32
        Soft mask in [0, 1] (level 0.5 is the outline); 0 everywhere when nothing was found.
    """
    h, w = pixels.shape[:2]
    rgb = pixels[..., :3] if pixels.shape[2] >= 3 else np.repeat(pixels[..., :1], 3, axis=2)
    f = 1
    while max(h, w) / f > max_side:
        f *= 2
    if f > 1:
        rgb = transform.downscale_local_mean(rgb, (f, f, 1)).astype(np.float32)
    hh, ww = rgb.shape[:2]
    lab = color.rgb2lab(np.clip(rgb, 0, 1))
    lab[..., 0] *= lightness_weight
    b = max(2, int(round(band * min(hh, ww))))
    r = max(1, int(round(close_radius * max(hh, ww))))
    domain = np.ones((hh, ww), bool)
    m = np.zeros((hh, ww), bool)
    for _ in range(3):
        inner = _eroded(domain, b)
        ring = domain & ~inner
        if ring.sum() < 8 or inner.sum() < 8:
            break
        med = np.median(lab[ring], axis=0)
        d = np.linalg.norm(lab - med, axis=2)
        dr = d[ring]
        md = np.median(dr)
        mad = 1.4826 * np.median(np.abs(dr - md))
        dd = d[domain]
        otsu = filters.threshold_otsu(dd) if dd.max() > dd.min() else dd.max()
        t = max(2.0, min(otsu, md + k_mad * mad))
        fg = (d > t) & domain
        filled = ndi.binary_fill_holes(_close(fg, r)) & domain
        m = _largest_component(filled)
        if not m.any() or m[ring].sum() / ring.sum() < max_border_contact:
            break
        domain = _eroded(m, b)
    soft = m.astype(np.float32)
    if f > 1:
        soft = transform.resize(soft, (h, w), order=1, mode="edge", anti_aliasing=False).astype(np.float32)
    return soft


def silhouette_mask(pixels, info, mask=None, mask_path=None):
    """Choose the silhouette source: a user mask, else a varying alpha channel, else a background key.

    Parameters
    ----------
    pixels : (H, W, C) float array
    info : ImageInfo
        What :func:`charanim_usd.io.image.read_image` learned about the image (its ``path`` and
        ``alpha_channel`` are used).
    mask : (H, W) float array, optional
        Soft mask of a mask file (:func:`charanim_usd.io.image.read_mask`; > 0.5 is character).
    mask_path : str, optional
        Name of the mask file, for messages.

    Returns
    -------
    soft : (H, W) float32
        Soft mask in [0, 1].
    source : str
        ``'mask'``, ``'alpha'`` or ``'backgroundKey'``.

    Raises
    ------
    ContourError
        The mask's resolution differs from the image's.
    """
    h, w = pixels.shape[:2]
    if mask is not None:
        if mask.shape[:2] != (h, w):
            raise ContourError(
                f"{mask_path}: the mask is {mask.shape[1]}x{mask.shape[0]} pixels but the image "
                f"{info.path} is {w}x{h}: pass a mask of the same size"
            )
        return mask.astype(np.float32), MASK_SOURCE_MASK
    if info.alpha_channel is not None:
        alpha = pixels[..., info.alpha_channel]
        if float(alpha.max()) - float(alpha.min()) > 0.5:
            return alpha.astype(np.float32), MASK_SOURCE_ALPHA
    return background_key_mask(pixels), MASK_SOURCE_BACKGROUND_KEY


# ----------------------------------------------------------------------------------------------- tracing


def trace_outer_boundary(soft, component, smooth_sigma=1.0):
    """Outer boundary of a mask component with sub-pixel accuracy.

    The soft mask is restricted to a neighbourhood of the (hole-filled) component, lightly smoothed, and
    traced at level 0.5 with marching squares (``skimage.measure.find_contours``); the outer boundary is the
    traced loop enclosing the largest area.

    Parameters
    ----------
    soft : (H, W) float array in [0, 1]
    component : (H, W) bool
        The filled largest component.
    smooth_sigma : float
        Gaussian sigma in pixels (0 disables).

    Returns
    -------
    (M, 2) float64
        Boundary in pixel coordinates (x right, y down, pixel centres at +0.5), not repeated at the end.
    """
    if not component.any():
        raise ContourError("no outline could be traced")
    # Everything below happens within 2 pixels of the component plus the smoothing's reach: on its
    # bounding box grown by that much (the same values: the field is 0 outside, and the Gaussian's
    # reflection at the box's edge only mirrors zeros), not on the whole image.
    reach = 2 + (int(4.0 * smooth_sigma + 0.5) if smooth_sigma > 0 else 0) + 1
    box = mask_box(component, reach)
    component, soft = component[box], soft[box]
    near = ndi.binary_dilation(component, iterations=2)
    field_ = np.where(near, soft, 0.0).astype(np.float64)
    # Inside the filled component, holes of the soft mask are filled as well.
    field_ = np.where(ndi.binary_erosion(component, iterations=2), 1.0, field_)
    field_ = np.pad(field_, 3)
    if smooth_sigma > 0:
        field_ = ndi.gaussian_filter(field_, smooth_sigma)
    loops = [c for c in measure.find_contours(field_, 0.5) if len(c) >= 4]
    if not loops:
        raise ContourError("no outline could be traced")
    areas = [abs(signed_area(c[:, ::-1])) for c in loops]
    c = loops[int(np.argmax(areas))]
    if np.allclose(c[0], c[-1]):
        c = c[:-1]
    return c[:, ::-1] - 3.0 + 0.5 + np.array([box[1].start, box[0].start], dtype=np.float64)


_HINTS = {
    MASK_SOURCE_MASK: "check the mask file (character > 0.5, background 0)",
    MASK_SOURCE_ALPHA: "pass --mask with a silhouette mask",
    MASK_SOURCE_BACKGROUND_KEY: "pass --mask with a silhouette mask, or give the image an alpha channel",
}


def _silhouette_component(soft, source, where, max_border_fraction, mask_hint=None):
    """The largest connected component of ``soft >= 0.5``, holes filled, (H, W) bool.

    Raises
    ------
    ContourError
        The mask is empty, covers the whole image or more than ``max_border_fraction`` of its border,
        or has fewer than 9 pixels; ``where`` names the file in the message.
    """
    hint = _HINTS[source] if mask_hint is None or source == MASK_SOURCE_MASK else mask_hint
    binary = soft >= 0.5
    if not binary.any():
        raise ContourError(f"{where}: the silhouette mask (from {source}) is empty: {hint}")
    comp = _fill_holes(_largest_component(binary))
    border = np.concatenate([comp[0], comp[-1], comp[:, 0], comp[:, -1]])
    if comp.all() or border.mean() > max_border_fraction:
        raise ContourError(
            f"{where}: the silhouette mask (from {source}) covers {'the whole image' if comp.all() else f'{border.mean():.0%} of the image border'}"
            f"; a mask covering the whole image is not a silhouette: {hint}"
        )
    if comp.sum() < 9:
        raise ContourError(
            f"{where}: the silhouette (from {source}) is only {int(comp.sum())} pixels: {hint}"
        )
    return comp


def _pixel_to_stage(outline, height, template_bbox, pixel_to_stage) -> np.ndarray:
    """The (3, 3) pixel -> stage matrix: the user's, else onto the template's box, else a y flip."""
    if pixel_to_stage is not None:
        m = np.asarray(pixel_to_stage, dtype=np.float64)
        if m.shape != (3, 3) or not np.all(np.isfinite(m)) or abs(np.linalg.det(m[:2, :2])) < 1e-300:
            raise ContourError(f"pixel_to_stage must be an invertible 3x3 matrix, got {m.tolist()}")
        return m
    if template_bbox is not None:
        return similarity_to_bbox(outline, template_bbox)
    return np.array([[1.0, 0, 0], [0, -1.0, 0], [0, float(height), 1.0]])


def extract_contour(
    pixels,
    info,
    *,
    mask=None,
    mask_path=None,
    template_bbox=None,
    pixel_to_stage=None,
    n_points=None,
    spacing=None,
    smooth_sigma=1.0,
    max_border_fraction=0.5,
    mask_hint=None,
) -> Contour:
    """The contour loop C of a character image.

    Parameters
    ----------
    pixels : (H, W, C) float array in [0, 1]
        The character drawing (:func:`charanim_usd.io.image.read_image`).
    info : ImageInfo
        The drawing's :class:`charanim_usd.io.image.ImageInfo` (file name, alpha channel, channels).
    mask : (H, W) float array, optional
        Silhouette mask (same size; > 0.5 is character), from :func:`charanim_usd.io.image.read_mask`.
        Without it, the alpha channel is used when it varies, otherwise a background key
        (:func:`background_key_mask`).
    mask_path : str, optional
        Name of the mask file, for messages and :attr:`Contour.mask_path`.
    template_bbox : (2, 2) array, optional
        ``[[xmin, ymin], [xmax, ymax]]`` of the template's front-view silhouette; the pixel -> stage similarity
        then puts the character on it (:func:`similarity_to_bbox`).
    pixel_to_stage : (3, 3) array, optional
        A user-given pixel -> stage matrix (row-vector); wins over ``template_bbox``. Without either, the
        map is a y flip with unit scale (stage = (x, H - y)).
    n_points : int, optional
        Number of loop points. Default: ``spacing`` (pixels, default 1.0).
    spacing : float, optional
        Target spacing in pixels along the outline.
    smooth_sigma : float
        Gaussian smoothing (pixels) of the mask before sub-pixel tracing.
    max_border_fraction : float
        Refuse a mask that covers more than this fraction of the image border.
    mask_hint : str, optional
        What a refusal of a silhouette found without a mask file suggests (by default passing
        ``--mask``: for an image the command takes no mask for, say what to do instead).

    Returns
    -------
    Contour

    Raises
    ------
    ContourError
        A mask of another size, an empty mask, a mask covering (most of) the image or its border, or a
        degenerate outline.
    """
    h, w = pixels.shape[:2]
    mask_path = str(mask_path) if mask is not None and mask_path is not None else None
    soft, source = silhouette_mask(pixels, info, mask, mask_path)
    comp = _silhouette_component(soft, source, mask_path or info.path, max_border_fraction, mask_hint)
    outline = trace_outer_boundary(soft, comp, smooth_sigma)
    m = _pixel_to_stage(outline, h, template_bbox, pixel_to_stage)
    # Counter-clockwise in stage space.
    if signed_area(transform_points_2d(outline, m)) < 0:
        outline = outline[::-1]
    stage = transform_points_2d(outline, m)
    start = int(np.argmax(stage[:, 1]))
    outline = np.roll(outline, -start, axis=0)
    pts_px = resample_closed_loop(outline, n_points=n_points, spacing=spacing)
    return Contour(
        points_px=pts_px,
        points=transform_points_2d(pts_px, m),
        pixel_to_stage=m,
        resolution=(w, h),
        mask=comp,
        mask_source=source,
        image_path=str(info.path),
        mask_path=mask_path,
        info={
            "channel_names": info.channel_names,
            "alpha_channel": info.alpha_channel,
            "second_component": second_component_ratio(soft >= 0.5),
        },
    )
