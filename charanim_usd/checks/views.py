"""View quality of a textured character: front fidelity, the back's detail, the sides' outline colour.

Measured on what a renderer sees, from arrays read off the written stage
(:mod:`charanim_usd.layers.view_stage`: UsdSkel's skinned points, the bound texture, the mesh's
``st``), never from the bake's own arrays:

- **front fidelity**: every pixel of the drawing is rasterised against the posed mesh in front
  view (orthographic, the fit's pixel-to-stage map); the texture at the front-most surface point is
  compared with the pixel (mean absolute error per channel), over pixels 2 pixels inside the
  silhouette and away from the outline band (``band_px`` pixels of the silhouette's edge, and half
  that of any pixel in the outline's colour: the outline shell draws those lines);
- **back detail correlation**: the same rasterisation keeps the rear-most surface point (the back
  seen through the character), its texture colour is the back view at the same front-view position;
  fine detail is luminance minus its local mean (a Gaussian of ``detail_sigma`` times the
  silhouette's size, normalised by the mask so the silhouette's edge is no detail); the figure is
  the Pearson correlation of the back's and the drawing's fine detail over pixels covered by
  back-facing surface (1: the front mirrored, 0: unrelated);
- **outline line** (:func:`outline_line`): from a render with the outline shell and one without
  it, the line the shell draws: its pieces (a clean line is one piece around the silhouette, a
  line broken by the surface's wrinkles is many), the share of the silhouette's rim it covers and
  the share of it drawn over the body (dark hairs);
- **side outline share**: for views around the vertical axis, the share of the area of triangles
  facing sideways (|n . v| < 0.3) whose texture is within ``tolerance`` (RGB distance) of the
  outline colour, sampled at 4 points per triangle; and the same share over the side-facing pixels
  each view shows (rasterised, front-most surface), what a person looking at the turntable sees.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from charanim_usd.core.raster import rasterize_triangles, sample_bilinear, st_to_pixels, to_centres, to_pixels

__all__ = [
    "ViewQuality",
    "luminance",
    "fine_detail_map",
    "view_quality",
    "side_outline_share",
    "seen_side_outline_share",
    "extremity_detail",
    "outline_line",
]

#: Barycentric sample points per triangle of the side measure.
_SAMPLES = np.array([[1 / 3, 1 / 3, 1 / 3], [0.6, 0.2, 0.2], [0.2, 0.6, 0.2], [0.2, 0.2, 0.6]])


@dataclass
class ViewQuality:
    """Figures of :func:`view_quality`.

    Attributes
    ----------
    front_mae : (3,) float
        Front fidelity per channel (in [0, 1] units).
    front_pixels : int
    back_detail_correlation : float
    back_pixels : int
    side_outline_share : dict
        View azimuth in degrees -> share of the side-facing area in outline colour.
    side_outline_seen : dict
        The same share over the visible side-facing pixels of each view
        (:func:`seen_side_outline_share`).
    """

    front_mae: np.ndarray
    front_pixels: int
    back_detail_correlation: float
    back_pixels: int
    side_outline_share: dict
    side_outline_seen: dict = None

    def report(self) -> dict:
        """JSON-ready figures."""
        return {
            "frontMAE255": [round(float(v) * 255, 3) for v in self.front_mae],
            "frontPixels": int(self.front_pixels),
            "backDetailCorrelation": round(float(self.back_detail_correlation), 4),
            "backPixels": int(self.back_pixels),
            "sideOutlineShare": {str(k): round(float(v), 5) for k, v in self.side_outline_share.items()},
            "sideOutlineShareMax": round(float(max(self.side_outline_share.values(), default=0.0)), 5),
            "sideOutlineSeen": {
                str(k): round(float(v), 5) for k, v in (self.side_outline_seen or {}).items()
            },
        }


def luminance(rgb: np.ndarray) -> np.ndarray:
    """Rec. 709 luma of (..., 3) values."""
    rgb = np.asarray(rgb, dtype=np.float64)
    return rgb[..., 0] * 0.2126 + rgb[..., 1] * 0.7152 + rgb[..., 2] * 0.0722


def fine_detail_map(lum: np.ndarray, valid: np.ndarray, sigma: float) -> np.ndarray:
    """Luminance minus its local mean (a Gaussian of ``sigma`` pixels over ``valid`` pixels only).

    Parameters
    ----------
    lum, valid : (H, W) float and bool
    sigma : float

    Returns
    -------
    (H, W) float64, 0 outside ``valid``.
    """
    w = valid.astype(np.float64)
    num = ndimage.gaussian_filter(np.where(valid, lum, 0.0), sigma)
    den = ndimage.gaussian_filter(w, sigma)
    mean = np.divide(num, den, out=np.zeros_like(num), where=den > 1e-9)
    return np.where(valid, lum - mean, 0.0)


def _sample(texture, st):
    h, w = texture.shape[:2]
    return sample_bilinear(texture, to_centres(st_to_pixels(st, w, h)))


def _front_and_back(corners, corner_st, texture, p2s, shape):
    """Per pixel of the drawing: texture colour at the front-most and at the rear-most surface
    point, (H, W, 3) each (NaN where no triangle covers), and whether the rear-most one faces back."""
    h, w = shape
    px = to_pixels(corners[..., :2].reshape(-1, 2), p2s).reshape(-1, 3, 2)
    tri, x, y, bary = rasterize_triangles(px, w, h)
    z = np.einsum("ij,ij->i", bary, corners[tri, :, 2])
    key = y * w + x
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    out = []
    for sign in (-1.0, 1.0):  # front-most (largest z) first, then rear-most
        order = np.lexsort((sign * z, key))
        first = np.ones(len(order), dtype=bool)
        first[1:] = key[order][1:] != key[order][:-1]
        sel = order[first]
        st = np.einsum("ij,ijk->ik", bary[sel], corner_st[tri[sel]])
        img = np.full((h * w, 3), np.nan)
        img[key[sel]] = _sample(texture, st)[:, :3]
        faces_back = np.zeros(h * w, dtype=bool)
        faces_back[key[sel]] = normal[tri[sel], 2] < 0
        out.append((img.reshape(h, w, 3), faces_back.reshape(h, w)))
    return out


def side_outline_share(
    corners: np.ndarray,
    corner_st: np.ndarray,
    texture: np.ndarray,
    colour,
    azimuths=(0, 45, 90, 135, 180, 225, 270, 315),
    tolerance: float = 0.15,
    side: float = 0.3,
) -> dict:
    """Share of the side-facing area in outline colour, per view azimuth (degrees about +y).

    Parameters
    ----------
    corners : (m, 3, 3) float
        Triangle corners in front view space (y up, the front camera on +z), outward winding.
    corner_st : (m, 3, 2) float
    texture : (R, S, C) float
    colour : (3,) float
        The outline colour, encoded as the texture is.
    azimuths : sequence of float
    tolerance : float
        RGB distance within which a texel is in outline colour.
    side : float
        |n . v| below this faces sideways.

    Returns
    -------
    dict
        azimuth -> share in [0, 1] (0 when no triangle faces sideways).
    """
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    area = np.linalg.norm(normal, axis=1)
    unit = np.divide(normal, area[:, None], out=np.zeros_like(normal), where=area[:, None] > 0)
    st = np.einsum("kj,mjs->mks", _SAMPLES, corner_st).reshape(-1, 2)
    tex = _sample(np.asarray(texture, dtype=np.float32), st)[:, :3].reshape(len(corners), len(_SAMPLES), 3)
    near = np.linalg.norm(tex - np.asarray(colour, dtype=np.float64)[:3], axis=2) < tolerance
    inked = near.mean(axis=1)
    shares = {}
    for a in azimuths:
        t = np.radians(a)
        v = np.array([np.sin(t), 0.0, np.cos(t)])
        facing = (np.abs(unit @ v) < side) & (area > 0)
        total = float(area[facing].sum())
        shares[a] = float((area[facing] * inked[facing]).sum() / total) if total > 0 else 0.0
    return shares


def _render_view(corners, azimuth, scale):
    """Orthographic view of triangles from ``azimuth`` degrees about +y, ``scale`` pixels per unit.

    Returns ``(w, h, key, tri, bary)`` of the front-most surface point at every covered pixel
    (``key = y * w + x``), and the view direction (3,)."""
    t = np.radians(azimuth)
    v = np.array([np.sin(t), 0.0, np.cos(t)])
    right = np.array([np.cos(t), 0.0, -np.sin(t)])
    x, y, depth = corners @ right, corners[..., 1], corners @ v
    px = np.stack([(x - x.min()) * scale + 1, (y.max() - y) * scale + 1], axis=-1)
    w, h = int(np.ceil(px[..., 0].max())) + 2, int(np.ceil(px[..., 1].max())) + 2
    tri, xs, ys, bary = rasterize_triangles(px, w, h)
    z = np.einsum("ij,ij->i", bary, depth[tri])
    key = ys * w + xs
    order = np.lexsort((-z, key))
    first = np.ones(len(order), dtype=bool)
    first[1:] = key[order][1:] != key[order][:-1]
    sel = order[first]
    return w, h, key[sel], tri[sel], bary[sel], v


def seen_side_outline_share(
    corners: np.ndarray,
    corner_st: np.ndarray,
    texture: np.ndarray,
    colour,
    azimuths=(0, 45, 90, 135, 180, 225, 270, 315),
    tolerance: float = 0.15,
    side: float = 0.3,
    size: int = 400,
) -> dict:
    """Share of the *visible* side-facing surface in outline colour, per view: what a person sees.

    Each view (orthographic, camera at ``azimuth`` degrees about +y, ``size`` pixels per character
    height) is rasterised; of the pixels whose front-most triangle faces sideways (|n . v| < ``side``),
    the share whose texture colour is within ``tolerance`` of ``colour``. Parameters as
    :func:`side_outline_share`.

    Returns
    -------
    dict
        azimuth -> share in [0, 1] (0 when no visible pixel faces sideways).
    """
    corners = np.asarray(corners, dtype=np.float64)
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    unit = np.divide(normal, length, out=np.zeros_like(normal), where=length > 0)
    tex = np.asarray(texture, dtype=np.float32)
    scale = size / (float(np.ptp(corners[..., 1])) or 1.0)
    shares = {}
    for a in azimuths:
        _, _, _, tri, bary, v = _render_view(corners, a, scale)
        sideways = np.abs(unit[tri] @ v) < side
        if not sideways.any():
            shares[a] = 0.0
            continue
        st = np.einsum("ij,ijk->ik", bary[sideways], corner_st[tri[sideways]])
        got = _sample(tex, st)[:, :3]
        shares[a] = float(
            (np.linalg.norm(got - np.asarray(colour, np.float64)[:3], axis=1) < tolerance).mean()
        )
    return shares


def _detail_rms(image, region, sigma):
    """RMS of ``image`` (h, w, 3) minus its local mean (a Gaussian of ``sigma`` pixels over
    ``region`` only), over ``region`` eroded by one pixel (the region's own edge is no detail)."""
    w = region.astype(np.float64)
    den = ndimage.gaussian_filter(w, sigma)
    inner = ndimage.binary_erosion(region) & (den > 1e-9)
    if inner.sum() < 16:
        return np.nan
    out = 0.0
    for c in range(3):
        num = ndimage.gaussian_filter(np.where(region, image[..., c], 0.0), sigma)
        mean = np.divide(num, den, out=np.zeros_like(num), where=den > 1e-9)
        out += float(((image[..., c] - mean)[inner] ** 2).mean())
    return float(np.sqrt(out / 3.0))


def extremity_detail(
    corners: np.ndarray,
    corner_st: np.ndarray,
    texture: np.ndarray,
    drawing: np.ndarray,
    pixel_to_stage: np.ndarray,
    part: np.ndarray,
    azimuths=(45, 90, 135, 225, 270, 315),
    size: int = 400,
    sigma: float = 1.5,
    rest_corners: np.ndarray | None = None,
) -> dict:
    """Fine detail of the texture over some triangles (the feet, the hands) seen from around the
    character, against the drawing's own fine detail over the same triangles seen from the front.

    Each view is rendered as :func:`seen_side_outline_share` renders it (``size`` pixels per
    character height, the texture's colour, no shading); over the pixels whose front-most triangle
    is in ``part``, the colour minus its local mean (a Gaussian of ``sigma`` pixels over those
    pixels) is the fine detail, and its RMS the figure. The reference is the drawing itself,
    sampled at the front view's pixels of the same triangles (prefiltered to the view's scale),
    measured alike. A torn or spiky texture (stripes of unrelated colours, one triangle's colour
    against its neighbour's) scores a ratio well above 1; a texture that continues the drawing's
    colours round the part, about 1 or below.

    Parameters
    ----------
    corners : (m, 3, 3) float
        Triangle corners in front view space (y up, the front camera on +z).
    corner_st : (m, 3, 2) float
    texture : (R, S, C) float
    drawing : (H, W, C) float
    pixel_to_stage : (3, 3) float
    part : (m,) bool
        The triangles measured.
    azimuths : sequence of float
    size : int
    sigma : float
    rest_corners : (m, 3, 3) float, optional
        The triangles in the pose that lies on the drawing (the bind pose, or the drawing's pose
        where the fit posed the template), where the drawing's reference is taken and the scale
        measured, when ``corners`` is another pose (default ``corners``).

    Returns
    -------
    dict
        ``drawing``: the drawing's RMS; ``views``: azimuth -> the texture's RMS; ``ratio``: the
        largest view's over the drawing's (NaN when the part shows fewer than 16 pixels).
    """
    corners = np.asarray(corners, dtype=np.float64)
    part = np.asarray(part, dtype=bool)
    tex = np.asarray(texture, dtype=np.float32)
    drawing = np.asarray(drawing, dtype=np.float32)[..., :3]
    rest = corners if rest_corners is None else np.asarray(rest_corners, dtype=np.float64)
    scale = size / (float(np.ptp(rest[..., 1])) or 1.0)  # the rest pose's height: one scale per character
    pixel = float(np.sqrt(abs(np.linalg.det(np.asarray(pixel_to_stage)[:2, :2]))))
    shrink = 1.0 / max(scale * pixel, 1e-12)  # drawing pixels per view pixel
    blurred = drawing
    if shrink > 1.0:
        blurred = ndimage.gaussian_filter(drawing, (0.5 * shrink, 0.5 * shrink, 0))
    inv = np.linalg.inv(np.asarray(pixel_to_stage, dtype=np.float64))

    def rms(a, colour_of, where=corners):
        w, h, key, tri, bary, _ = _render_view(where, a, scale)
        keep = part[tri]
        img = np.zeros((h * w, 3))
        img[key[keep]] = colour_of(tri[keep], bary[keep])
        region = np.zeros(h * w, dtype=bool)
        region[key[keep]] = True
        return _detail_rms(img.reshape(h, w, 3), region.reshape(h, w), sigma)

    def from_texture(tri, bary):
        return _sample(tex, np.einsum("ij,ijk->ik", bary, corner_st[tri]))[:, :3]

    def from_drawing(tri, bary):
        xy = np.einsum("ij,ijk->ik", bary, rest[tri, :, :2])
        px = np.c_[xy, np.ones(len(xy))] @ inv
        return sample_bilinear(blurred, to_centres(px[:, :2]))[:, :3]

    reference = rms(0, from_drawing, rest)
    views = {a: rms(a, from_texture) for a in azimuths}
    worst = max((v for v in views.values() if np.isfinite(v)), default=np.nan)
    ratio = worst / reference if np.isfinite(worst) and reference > 0 else np.nan
    return {"drawing": reference, "views": views, "ratio": float(ratio)}


def view_quality(
    corners: np.ndarray,
    corner_st: np.ndarray,
    texture: np.ndarray,
    drawing: np.ndarray,
    mask: np.ndarray,
    pixel_to_stage: np.ndarray,
    outline_colour,
    *,
    band_px: float = 0.0,
    detail_sigma: float = 0.005,
    posed_corners: list | None = None,
    drawn_corners: np.ndarray | None = None,
) -> ViewQuality:
    """The three figures of the module's description for one textured character.

    Parameters
    ----------
    corners : (m, 3, 3) float
        The character's triangles at rest (the fitted shape) in front view space, outward winding.
    corner_st : (m, 3, 2) float
    texture : (R, S, C) float, values in [0, 1]
    drawing : (H, W, C) float
    mask : (H, W) bool
    pixel_to_stage : (3, 3) float
        The fit's pixel-to-front-view map.
    outline_colour : (3,) float
    band_px : float
        Width of the outline band left out of the front fidelity (from the silhouette's edge; half
        of it around pixels within 0.25 of ``outline_colour``).
    detail_sigma : float
        The local mean's Gaussian, as a share of the square root of the silhouette's area.
    posed_corners : list of (m, 3, 3), optional
        More poses (e.g. mid-walk) whose side-facing area is measured too; their azimuth keys get
        a ``"@<index>"`` suffix.
    drawn_corners : (m, 3, 3) float, optional
        The triangles in the pose that lies on the drawing, where the fit posed the template like
        the drawing (:attr:`charanim_usd.layers.view_stage.ViewStage.drawn`): the front fidelity
        and the back's detail are compared with the drawing there (default ``corners``).

    Returns
    -------
    ViewQuality
    """
    corners = np.asarray(corners, dtype=np.float64)
    corner_st = np.asarray(corner_st, dtype=np.float64)
    tex = np.asarray(texture, dtype=np.float32)
    drawing = np.asarray(drawing, dtype=np.float64)[..., :3]
    mask = np.asarray(mask, dtype=bool)
    on_drawing = corners if drawn_corners is None else np.asarray(drawn_corners, dtype=np.float64)
    (front, _), (back, back_facing) = _front_and_back(on_drawing, corner_st, tex, pixel_to_stage, mask.shape)
    inner = ndimage.binary_erosion(mask, iterations=2)
    if band_px > 0:  # away from the silhouette's band and from the drawing's ink (the shell's lines)
        ink = np.linalg.norm(drawing - np.asarray(outline_colour, np.float64)[:3], axis=2) < 0.25
        inner &= ndimage.distance_transform_edt(mask) > band_px
        inner &= ndimage.distance_transform_edt(~ink) > 0.5 * band_px
    sel = inner & np.isfinite(front[..., 0])
    mae = np.abs(front[sel] - drawing[sel]).mean(axis=0) if sel.any() else np.full(3, np.nan)

    sigma = max(1.0, detail_sigma * float(np.sqrt(mask.sum())))
    deep = ndimage.binary_erosion(mask, iterations=int(np.ceil(2 * sigma)))
    valid = deep & back_facing & np.isfinite(back[..., 0])
    corr = np.nan
    if valid.sum() > 16:
        d_draw = fine_detail_map(luminance(drawing), mask, sigma)[valid]
        d_back = fine_detail_map(luminance(np.nan_to_num(back)), mask & np.isfinite(back[..., 0]), sigma)[
            valid
        ]
        sd, sb = d_draw.std(), d_back.std()
        corr = (
            float(((d_draw - d_draw.mean()) * (d_back - d_back.mean())).mean() / (sd * sb))
            if sd * sb > 0
            else 0.0
        )
    shares = side_outline_share(corners, corner_st, tex, outline_colour)
    seen = seen_side_outline_share(corners, corner_st, tex, outline_colour)
    for i, pc in enumerate(posed_corners or []):
        pc = np.asarray(pc, dtype=np.float64)
        for a, v in side_outline_share(pc, corner_st, tex, outline_colour).items():
            shares[f"{a}@{i + 1}"] = v
        for a, v in seen_side_outline_share(pc, corner_st, tex, outline_colour).items():
            seen[f"{a}@{i + 1}"] = v
    return ViewQuality(
        front_mae=mae,
        front_pixels=int(sel.sum()),
        back_detail_correlation=corr,
        back_pixels=int(valid.sum()),
        side_outline_share=shares,
        side_outline_seen=seen,
    )


def outline_line(with_shell: np.ndarray, without_shell: np.ndarray, background, min_piece: int = 4) -> dict:
    """The line an outline shell draws, from two renders of one view.

    Parameters
    ----------
    with_shell, without_shell : (H, W, 3) float
        The same view rendered with and without the outline shell (the character alone: no backdrop).
    background : (3,) float
        The renders' background colour.
    min_piece : int
        Pieces of fewer pixels are not counted (a pixel or two of rasterisation noise).

    Returns
    -------
    dict
        ``pieces``: connected pieces (8-neighbours) of the line outside the body; ``rim``: share of
        the pixels just outside the body's silhouette that the line covers; ``overBody``: share of
        the shell's pixels drawn more than a pixel inside the body; ``thickness``: line pixels per
        rim pixel; ``pixels``: line pixels.
    """
    a = np.asarray(with_shell, dtype=np.float64)
    b = np.asarray(without_shell, dtype=np.float64)
    body = np.abs(b - np.asarray(background, dtype=np.float64)).max(axis=-1) > 3 / 255
    drawn = np.abs(a - b).max(axis=-1) > 3 / 255
    line = drawn & ~body
    over = drawn & ndimage.binary_erosion(body, iterations=1)
    labels, count = ndimage.label(line, structure=np.ones((3, 3)))
    sizes = np.bincount(labels.ravel(), minlength=count + 1)[1:]
    rim = ndimage.binary_dilation(body, iterations=1) & ~body
    return {
        "pieces": int((sizes >= min_piece).sum()),
        "rim": float(line[rim].mean()) if rim.any() else 0.0,
        "overBody": float(over.sum() / max(int(drawn.sum()), 1)),
        "thickness": float(line.sum() / max(int(rim.sum()), 1)),
        "pixels": int(line.sum()),
    }
