"""Texture bake: the drawing projected onto the fitted mesh through its UV atlas.

The method ("Animating Character Images in 3D Space") transfers the image's colours to the model as
its texture; like single-photo texturing methods commonly do, surface that the front view does not
see takes the colour of the image at the same x-y (the "mirrored front").

Every texel whose centre a triangle covers in UV space gets the colour of its surface point:

1. the atlas is rasterised in UV space by vectorised scanline spans (per triangle and texel row,
   the column span its three edges leave; no per-triangle Python loop), and each covered texel's
   pixel position and depth in the front view are evaluated from one affine map of the texel
   position per triangle (the barycentric interpolation of its corners);
2. a depth buffer of the mesh seen from the front (orthographic, camera at +z looking down -z) is
   rasterised in the image's pixel grid through the pixel-to-stage similarity;
3. a texel is *seen* when its triangle is front-facing (normal z > 0) and its depth is within a
   slope-scaled epsilon of the depth buffer at its pixel;
4. colours are sampled bilinearly from the image after the outside of the silhouette mask has been
   filled with the nearest inside colour (Euclidean distance transform), so that no lookup near
   the silhouette blends in the background. Seen texels take the colour at their pixel; unseen ones,
   by default (``back="mirror"``), the colour at the same x-y, which is inside the silhouette or
   filled from its nearest inside colour;
5. every texel no triangle covers takes an edge-extended colour of the covered texels
   (:func:`pad_texture`: the mean of the covered texels of its 2 x 2 cell, else of the nearest
   cell with any, over the whole gutter), so mip-mapping and filtering never bleed a background
   colour into a chart.

Conventions
-----------
- ``pixel_to_stage`` (3, 3) is a row-vector similarity as in the team's 4x4 convention:
  ``[x, y, 1] @ pixel_to_stage = [X, Y, 1]``, pixel (x, y) y-down to front view (X, Y) y-up.
  Pixel (column i, row j) has its centre at (i, j) (numpy / scikit-image indexing).
- The texture array (R, R, C) has row 0 at the top of the image (t = 1); texel (column c, row r)
  has its centre at st = ((c + 0.5) / R, 1 - (r + 0.5) / R).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

from charanim_usd.io.atomic import atomic_path
from charanim_usd.progress import progress
from charanim_usd.errors import ImageError, TextureError

__all__ = [
    "Bake",
    "bake_texture",
    "rasterize_triangles",
    "depth_buffer",
    "sample_bilinear",
    "sample_texture",
    "fill_outside",
    "pad_texture",
    "write_texture",
]


@dataclass(frozen=True)
class Bake:
    """Result of :func:`bake_texture`.

    Attributes
    ----------
    texture : (R, R, C) float32
        Colours in [0, 1] as the image stores them (sRGB-encoded for an 8-bit PNG drawing).
    covered : (R, R) bool
        Texels whose centre a triangle covers.
    seen : (R, R) bool
        Covered texels whose surface point the front view sees (front-facing and not occluded).
    timings : dict[str, float]
        Seconds per phase (``raster``, ``depth``, ``shade``, ``pad``).
    """

    texture: np.ndarray
    covered: np.ndarray
    seen: np.ndarray
    timings: dict


_CHUNK = 2_000_000  # samples per vectorised chunk
_EPS = 1e-9  # barycentric tolerance of the inside test: a sample on an edge is covered


def _edge_coefficients(tri_xy: np.ndarray):
    """Barycentric coordinates of 2D triangles as affine functions of the sample position.

    Returns ``k`` (m, 3, 3) float64 with ``l_i(x, y) = k[:, i, 0] x + k[:, i, 1] y + k[:, i, 2]``, and
    ``valid`` (m,) bool (finite, non-zero area).
    """
    a, b, c = tri_xy[:, 0], tri_xy[:, 1], tri_xy[:, 2]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    valid = (np.abs(det) > 1e-12) & np.isfinite(det) & np.isfinite(tri_xy).all(axis=(1, 2))
    inv_det = np.divide(1.0, det, out=np.zeros_like(det), where=valid)
    k = np.zeros((len(det), 3, 3), dtype=np.float64)
    k[:, 1, 0] = (c[:, 1] - a[:, 1]) * inv_det
    k[:, 1, 1] = -(c[:, 0] - a[:, 0]) * inv_det
    k[:, 1, 2] = -(k[:, 1, 0] * a[:, 0] + k[:, 1, 1] * a[:, 1])
    k[:, 2, 0] = -(b[:, 1] - a[:, 1]) * inv_det
    k[:, 2, 1] = (b[:, 0] - a[:, 0]) * inv_det
    k[:, 2, 2] = -(k[:, 2, 0] * a[:, 0] + k[:, 2, 1] * a[:, 1])
    k[:, 0] = -k[:, 1] - k[:, 2]
    k[:, 0, 2] += 1.0
    k[~valid] = 0.0
    return k, valid


def _row_spans(tri_xy: np.ndarray, width: int, height: int, widen: float = 1e-6):
    """Per triangle and sample row, the span of sample columns the triangle covers.

    Parameters
    ----------
    tri_xy : (m, 3, 2) float64
    width, height : int
    widen : float
        Each span reaches ``widen`` of a sample beyond the triangle's edges (so that it holds every
        sample the barycentric test with tolerance 1e-9 covers, despite rounding).

    Returns
    -------
    k : (m, 3, 3) float64
        Barycentric coefficients (see :func:`_edge_coefficients`).
    row_tri, row_y, row_x0, row_n : (R,) int64
        For each non-empty span: its triangle, its row, its first column and its length, in
        triangle then row order.
    """
    k, valid = _edge_coefficients(tri_xy)
    big = np.float64(4.0 * (width + height + 8))
    with np.errstate(invalid="ignore"):
        y0 = np.clip(np.ceil(tri_xy[..., 1].min(1) - 1e-9), 0, height)
        y1 = np.clip(np.floor(tri_xy[..., 1].max(1) + 1e-9), -1, height - 1)
        x0 = np.clip(np.ceil(tri_xy[..., 0].min(1) - 1e-9), 0, width)
        x1 = np.clip(np.floor(tri_xy[..., 0].max(1) + 1e-9), -1, width - 1)
    nrows = np.where(valid, np.maximum(y1 - y0 + 1, 0), 0).astype(np.int64)
    empty = np.zeros(0, dtype=np.int64)
    if nrows.sum() == 0:
        return k, empty, empty, empty, empty
    row_tri = np.repeat(np.arange(len(nrows)), nrows)
    row_y = (
        np.arange(len(row_tri)) - np.repeat(np.cumsum(nrows) - nrows, nrows) + y0.astype(np.int64)[row_tri]
    )
    kr = k[row_tri]  # (R, 3, 3)
    a = kr[:, :, 0]
    # inside: l_i = a_i x + cst_i >= 0 for the three i, with cst_i = b_i y + c_i + eps
    cst = kr[:, :, 1] * row_y[:, None].astype(np.float64) + kr[:, :, 2] + _EPS
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = -cst / a
    lo = np.where(a > 0, bound, -big).max(axis=1)
    hi = np.where(a < 0, bound, big).min(axis=1)
    flat_out = ((a == 0) & (cst < 0)).any(axis=1)  # an edge parallel to the row, row outside it
    xs = np.maximum(np.ceil(np.clip(lo, -big, big) - widen), x0[row_tri])
    xe = np.minimum(np.floor(np.clip(hi, -big, big) + widen), x1[row_tri])
    n = np.where(flat_out, 0, np.maximum(xe - xs + 1, 0)).astype(np.int64)
    keep = n > 0
    return k, row_tri[keep], row_y[keep], xs[keep].astype(np.int64), n[keep]


def _span_chunks(row_n: np.ndarray, chunk: int = _CHUNK):
    """(start, end) row ranges of about ``chunk`` samples each."""
    if len(row_n) == 0:
        return []
    csum = np.cumsum(row_n)
    cuts = np.searchsorted(csum, np.arange(chunk, csum[-1], chunk), "right")
    starts = np.concatenate([[0], cuts, [len(row_n)]])
    return [(int(s), int(e)) for s, e in zip(starts[:-1], starts[1:]) if e > s]


def _expand(row_x0, row_n, s, e):
    """Samples of rows ``s:e``: (row index (N,), column (N,)), int64."""
    n = row_n[s:e]
    rows = np.repeat(np.arange(s, e), n)
    x = np.arange(int(n.sum()), dtype=np.int64) - np.repeat(np.cumsum(n) - n, n) + row_x0[rows]
    return rows, x


def _raster_affine(
    tri_xy: np.ndarray, values: np.ndarray, width: int, height: int, desc: str = "", dtype=np.float64
):
    """Rasterise 2D triangles and interpolate per-corner values linearly at each covered sample.

    Parameters
    ----------
    tri_xy : (m, 3, 2) float
        Corners in sample coordinates (sample (i, j) centred at (i, j)).
    values : (m, 3, q) float
        Per-corner values.
    width, height : int
    desc : str
        Progress bar label for a long raster (none when empty).
    dtype : numpy float type
        Of the interpolated values. The per-triangle maps are built in float64 and the row's value at
        column 0 is cast once, so float32 (what the bake uses: pixel positions and depths in front
        view units) errs by ~1e-7 of the value plus the span, far below a pixel or the depth test's
        half-pixel tolerance, and halves the memory traffic.

    Returns
    -------
    tri : (N,) int64
    key : (N,) int64
        ``y * width + x`` of each covered sample.
    vals : (N, q) ``dtype``
        The interpolated values.

    Notes
    -----
    The covered samples are those of :func:`rasterize_triangles` plus any within 1e-7 of a sample
    outside a triangle's edge (rounding): the spans are exact, so no sample is tested in vain.
    The barycentric interpolation is one affine map of the sample position per triangle, evaluated
    per row once and per sample with one multiply-add per value.
    """
    tri_xy = np.asarray(tri_xy, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    k, row_tri, row_y, row_x0, row_n = _row_spans(tri_xy, width, height, widen=1e-7)
    q = values.shape[2]
    # value(x, y) = sum_i l_i(x, y) V_i = gx x + gy y + g0 per triangle
    g = np.einsum("mic,miq->mcq", k, values)  # (m, 3 [x, y, 1], q)
    gr = g[row_tri]
    slope = np.ascontiguousarray(gr[:, 0], dtype=dtype)  # (R, q)
    # the row's value at column 0, in float64 before the cast: per sample only slope * x is added
    base = (gr[:, 1] * row_y[:, None].astype(np.float64) + gr[:, 2]).astype(dtype)
    row_key = row_y * width
    out_t, out_k, out_v = [], [], []
    chunks = _span_chunks(row_n)
    if len(chunks) > 4 and desc:
        chunks = progress(chunks, desc=desc, unit="chunk")
    for s, e in chunks:
        rows, x = _expand(row_x0, row_n, s, e)
        val = np.take(slope, rows, axis=0)
        val *= x[:, None].astype(dtype)
        val += np.take(base, rows, axis=0)
        out_v.append(val)
        out_t.append(np.take(row_tri, rows))
        out_k.append(np.take(row_key, rows) + x)
    if not out_t:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, q))
    if len(out_t) == 1:
        return out_t[0], out_k[0], out_v[0]
    return np.concatenate(out_t), np.concatenate(out_k), np.concatenate(out_v)


def rasterize_triangles(tri_xy: np.ndarray, width: int, height: int):
    """Sample centres (integer coordinates) covered by 2D triangles.

    Parameters
    ----------
    tri_xy : (m, 3, 2) float
        Triangle corners in sample coordinates: sample (i, j) has its centre at (i, j),
        ``0 <= i < width``, ``0 <= j < height``.
    width, height : int

    Returns
    -------
    tri : (N,) int64
        Triangle of each covered sample (a sample on a shared edge is listed once per triangle).
    x, y : (N,) int64
        Sample column and row.
    bary : (N, 3) float64
        Barycentric coordinates of the sample centre in its triangle.

    Notes
    -----
    A sample is covered when its three barycentric coordinates are >= -1e-9. Degenerate triangles
    (zero area in 2D) cover nothing. Scanline rasterisation, vectorised: each triangle's rows get
    the column span its three edges leave (so only a few samples per row are tested in vain), the
    spans are expanded with ``np.repeat`` in chunks of about two million samples, and the exact
    barycentric test keeps the covered ones. Samples come in triangle, row, column order.
    """
    tri_xy = np.asarray(tri_xy, dtype=np.float64)
    k, row_tri, row_y, row_x0, row_n = _row_spans(tri_xy, width, height)
    out_t, out_x, out_y, out_b = [], [], [], []
    chunks = _span_chunks(row_n)
    if len(chunks) > 4:  # a long raster (a 2048 bake): a progress bar in a terminal
        chunks = progress(chunks, desc="rasterizing", unit="chunk")
    for s, e in chunks:
        rows, x = _expand(row_x0, row_n, s, e)
        t = row_tri[rows]
        y = row_y[rows]
        kk = k[t]
        xf = x.astype(np.float64)
        yf = y.astype(np.float64)
        l1 = kk[:, 1, 0] * xf + kk[:, 1, 1] * yf + kk[:, 1, 2]
        l2 = kk[:, 2, 0] * xf + kk[:, 2, 1] * yf + kk[:, 2, 2]
        l0 = 1.0 - l1 - l2
        inside = (l0 >= -_EPS) & (l1 >= -_EPS) & (l2 >= -_EPS)
        out_t.append(t[inside])
        out_x.append(x[inside])
        out_y.append(y[inside])
        out_b.append(np.stack([l0[inside], l1[inside], l2[inside]], axis=1))
    if not out_t:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, empty, np.zeros((0, 3))
    return (np.concatenate(out_t), np.concatenate(out_x), np.concatenate(out_y), np.concatenate(out_b))


def _check_similarity(pixel_to_stage):
    m = np.asarray(pixel_to_stage, dtype=np.float64)
    if m.shape != (3, 3) or not np.isfinite(m).all():
        raise TextureError(f"bake: pixel_to_stage must be a finite (3, 3) matrix, got shape {m.shape}")
    if abs(np.linalg.det(m[:2, :2])) < 1e-18 or not np.allclose(m[:, 2], [0, 0, 1]):
        raise TextureError(
            "bake: pixel_to_stage must be an invertible row-vector 2D affine map (last column [0, 0, 1])"
        )
    return m


def to_pixels(points_xy: np.ndarray, pixel_to_stage: np.ndarray) -> np.ndarray:
    """Front-view (X, Y) (N, 2) to pixel (x, y) (N, 2) through the inverse of ``pixel_to_stage``."""
    inv = np.linalg.inv(pixel_to_stage)
    return points_xy @ inv[:2, :2] + inv[2, :2]


def depth_buffer(
    vertices: np.ndarray, faces: np.ndarray, pixel_to_stage: np.ndarray, width: int, height: int
) -> np.ndarray:
    """Orthographic front-view depth buffer in the image's pixel grid.

    Parameters
    ----------
    vertices : (n, 3) float
        Front view space points (camera at +z looking down -z: nearer is larger z).
    faces : (m, 3) int
    pixel_to_stage : (3, 3) float
        Row-vector similarity pixel (x, y) -> front view (X, Y).
    width, height : int
        Image size in pixels.

    Returns
    -------
    (height, width) float64
        Largest z of the surface at each pixel centre, ``-inf`` where no triangle covers it.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    pix = to_pixels(v[:, :2], _check_similarity(pixel_to_stage))
    _, key, z = _raster_affine(pix[f], v[f][:, :, 2:], width, height)
    depth = np.full(width * height, -np.inf)
    np.maximum.at(depth, key, z[:, 0])
    return depth.reshape(height, width)


def sample_bilinear(image: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Bilinear lookup with clamped borders.

    Parameters
    ----------
    image : (H, W, C) float
    xy : (N, 2) float
        Pixel coordinates, pixel (i, j) centred at (i, j).

    Returns
    -------
    (N, C), the image's float dtype
    """
    h, w = image.shape[:2]
    flat = np.ascontiguousarray(image.reshape(h * w, -1))
    x = np.clip(xy[:, 0], 0, w - 1)
    y = np.clip(xy[:, 1], 0, h - 1)
    x0 = np.minimum(x.astype(np.int64), max(w - 2, 0))
    y0 = np.minimum(y.astype(np.int64), max(h - 2, 0))
    fx = (x - x0).astype(flat.dtype)[:, None]
    fy = (y - y0).astype(flat.dtype)[:, None]
    i = y0 * w + x0
    dx = 1 if w > 1 else 0
    dy = w if h > 1 else 0
    # np.take on rows: a few times faster than fancy indexing flat[i] for (N, C) gathers
    p00 = np.take(flat, i, axis=0)
    top = p00 + (np.take(flat, i + dx, axis=0) - p00) * fx
    p01 = np.take(flat, i + dy, axis=0)
    bot = p01 + (np.take(flat, i + dy + dx, axis=0) - p01) * fx
    return top + (bot - top) * fy


def sample_texture(texture: np.ndarray, st: np.ndarray) -> np.ndarray:
    """Bilinear texture lookup at st (N, 2) (USD convention, (0, 0) bottom-left) -> (N, C)."""
    r_h, r_w = texture.shape[:2]
    xy = np.stack([st[:, 0] * r_w - 0.5, (1.0 - st[:, 1]) * r_h - 0.5], axis=1)
    return sample_bilinear(texture, xy)


def fill_outside(image: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Every pixel outside ``mask`` (H, W) takes the colour of the nearest pixel inside it.

    Parameters
    ----------
    image : (H, W, C) float
    mask : (H, W) bool, with at least one True

    Returns
    -------
    (H, W, C) same dtype as ``image``; equal to ``image`` inside the mask.
    """
    iy, ix = ndimage.distance_transform_edt(~mask, return_distances=False, return_indices=True)
    return image[iy, ix]


def pad_texture(texture: np.ndarray, covered: np.ndarray, factor: int = 2) -> np.ndarray:
    """Fill every uncovered texel with an edge-extended colour of the covered ones (the gutter).

    Parameters
    ----------
    texture : (R, S, C) float
    covered : (R, S) bool, with at least one True
    factor : int
        1: each uncovered texel takes the colour of its nearest covered texel (Euclidean distance
        transform at full resolution). ``f > 1``: the same on a grid ``f`` times coarser, whose
        cells hold the mean colour of their covered texels (one push-pull level): an uncovered texel
        takes the mean of the covered texels of its own cell, else that of the nearest cell with
        any. So a texel next to a chart gets the mean of that chart's texels in its cell (within
        ``f`` texels of it), and the rest of the gutter the nearest chart's colour to within ``f``
        texels. The distance transform runs on ``f**2`` times fewer cells.

    Returns
    -------
    (R, S, C) float32
        Equal to ``texture`` on covered texels. The gutter holds covered texels' colours or means
        of them, so no colour that no chart holds (a background) appears there.

    Raises
    ------
    TextureError
        Mismatched shapes, no covered texel, a factor below 1.
    """
    tex = np.asarray(texture, dtype=np.float32)
    cov = np.asarray(covered, dtype=bool)
    if tex.ndim == 2:
        tex = tex[:, :, None]
    h, w, c = tex.shape
    if cov.shape != (h, w) or not cov.any():
        raise TextureError(
            f"pad: covered must be a ({h}, {w}) mask with at least one texel, got shape {cov.shape}"
        )
    if int(factor) < 1:
        raise TextureError(f"pad: factor must be >= 1, got {factor}")
    if factor == 1:
        ny, nx = ndimage.distance_transform_edt(~cov, return_distances=False, return_indices=True)
        return tex[ny, nx]
    f = int(factor)
    hc, wc = -(-h // f), -(-w // f)
    if (hc * f, wc * f) != (h, w):
        tex_p = np.zeros((hc * f, wc * f, c), dtype=np.float32)
        cov_p = np.zeros((hc * f, wc * f), dtype=bool)
        tex_p[:h, :w] = tex
        cov_p[:h, :w] = cov
    else:
        tex_p, cov_p = tex, cov
    zeroed = np.where(cov_p[..., None], tex_p, np.float32(0.0))
    weight = cov_p.astype(np.float32)
    count = np.zeros((hc, wc), dtype=np.float32)
    total = np.zeros((hc, wc, c), dtype=np.float32)
    for dy in range(f):  # strided slices: cheaper than a reduction over interleaved axes
        for dx in range(f):
            count += weight[dy::f, dx::f]
            total += zeroed[dy::f, dx::f]
    have = count > 0
    mean = total / np.maximum(count, 1.0)[..., None]
    ny, nx = ndimage.distance_transform_edt(~have, return_distances=False, return_indices=True)
    coarse = np.take(mean.reshape(-1, c), (ny * wc + nx).ravel(), axis=0).reshape(hc, wc, c)
    up = np.empty((hc, f, wc, f, c), dtype=np.float32)
    up[...] = coarse[:, None, :, None, :]
    out = up.reshape(hc * f, wc * f, c)[:h, :w]
    np.copyto(out, tex, where=cov[..., None])
    return out


def bake_texture(
    vertices: np.ndarray,
    faces: np.ndarray,
    st: np.ndarray,
    st_indices: np.ndarray,
    image: np.ndarray,
    mask: np.ndarray,
    pixel_to_stage: np.ndarray,
    resolution: int = 2048,
    back: str = "mirror",
    depth_epsilon: float | None = None,
    pad_factor: int = 2,
) -> Bake:
    """Bake the image onto the mesh's UV atlas (front projection, depth-tested).

    Parameters
    ----------
    vertices : (n, 3) float
        Fitted mesh points in front view space (x right, y up, z toward the viewer).
    faces : (m, 3) int
        Triangles, counter-clockwise seen from outside (front-facing: normal z > 0).
    st : (k, 2) float
        UV values, (0, 0) bottom-left.
    st_indices : (3m,) int
        Corner c of triangle f uses ``st[st_indices[3 f + c]]``.
    image : (H, W, C) float
        The drawing, values in [0, 1].
    mask : (H, W) bool
        The character's silhouette in the image.
    pixel_to_stage : (3, 3) float
        Row-vector similarity pixel (x, y), y down -> front view (X, Y).
    resolution : int
        Texture size R (R x R texels).
    back : {"mirror", "nearest"}
        Colour of unseen texels: ``"mirror"`` the image at the same x-y (outside the silhouette:
        its nearest inside colour); ``"nearest"`` the colour of the nearest seen texel in texture
        space.
    depth_epsilon : float, optional
        Base depth tolerance in front-view units; default half a pixel's size. A slope term (one
        pixel times the triangle's depth gradient) is added per texel.
    pad_factor : int
        Cell size of the gutter fill (:func:`pad_texture`); 1 is the exact nearest covered texel.

    Returns
    -------
    Bake

    Raises
    ------
    TextureError
        Malformed arrays, a singular ``pixel_to_stage``, an unknown ``back``, ``pad_factor < 1``.
    ImageError
        An image/mask size mismatch or an empty mask.
    """
    import time

    timings = {}
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    st = np.asarray(st, dtype=np.float64)
    st_indices = np.asarray(st_indices, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise TextureError(f"bake: need vertices (n, 3) and faces (m, 3), got {v.shape} and {f.shape}")
    if f.min() < 0 or f.max() >= len(v):
        raise TextureError(f"bake: face indices out of range [0, {len(v)})")
    if st.ndim != 2 or st.shape[1] != 2 or st_indices.shape != (3 * len(f),):
        raise TextureError(
            f"bake: need st (k, 2) and st_indices ({3 * len(f)},), got {st.shape} and {st_indices.shape}"
        )
    if st_indices.min() < 0 or st_indices.max() >= len(st):
        raise TextureError(f"bake: st_indices out of range [0, {len(st)})")
    if back not in ("mirror", "nearest"):
        raise TextureError(f"bake: back must be 'mirror' or 'nearest', got {back!r}")
    if resolution < 2:
        raise TextureError(f"bake: resolution must be >= 2, got {resolution}")
    if int(pad_factor) < 1:
        raise TextureError(f"bake: pad_factor must be >= 1, got {pad_factor}")
    image = np.asarray(image)
    if image.ndim == 2:
        image = image[:, :, None]
    mask = np.asarray(mask, dtype=bool)
    if image.ndim != 3 or mask.shape != image.shape[:2]:
        raise ImageError(f"bake: mask shape {mask.shape} does not match image shape {image.shape}")
    if not mask.any():
        raise ImageError("bake: the mask is empty")
    p2s = _check_similarity(pixel_to_stage)
    h, w = mask.shape
    r = int(resolution)

    t0 = time.perf_counter()
    uv = st[st_indices].reshape(-1, 3, 2)
    tex_xy = np.stack([uv[..., 0] * r - 0.5, (1.0 - uv[..., 1]) * r - 0.5], axis=-1)
    corners = v[f]  # (m, 3, 3)
    # Per covered texel: its pixel (x, y) in the image and its depth, interpolated as one affine map
    # of the texel position per triangle (the barycentric interpolation of the corners' values).
    corner_vals = np.concatenate(
        [to_pixels(corners[..., :2].reshape(-1, 2), p2s).reshape(-1, 3, 2), corners[..., 2:]], axis=2
    )
    tri, key, vals = _raster_affine(tex_xy, corner_vals, r, r, desc="baking", dtype=np.float32)
    timings["raster"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    depth = depth_buffer(v, f, p2s, w, h)
    timings["depth"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    norm = np.linalg.norm(normal, axis=1)
    nz = np.divide(normal[:, 2], norm, out=np.zeros(len(f)), where=norm > 0)
    pixel_size = float(np.sqrt(abs(np.linalg.det(p2s[:2, :2]))))
    base_eps = 0.5 * pixel_size if depth_epsilon is None else float(depth_epsilon)
    slope = np.sqrt(np.maximum(1.0 - nz**2, 0.0)) / np.maximum(nz, 0.05)
    # per triangle: front-facing, and the depth tolerance (base plus one pixel of depth slope)
    tol = base_eps + pixel_size * slope
    pix = vals[:, :2]
    ix = np.rint(pix[:, 0])
    iy = np.rint(pix[:, 1])
    inside_img = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
    pkey = np.where(inside_img, iy * w + ix, 0).astype(np.int64)
    seen_s = inside_img & (nz > 0)[tri]
    seen_s[seen_s] = vals[seen_s, 2] >= depth.ravel()[pkey[seen_s]] - tol[tri[seen_s]]

    filled = fill_outside(image.astype(np.float32, copy=False), mask)
    colour = sample_bilinear(filled, pix)
    c = image.shape[2]
    texture = np.zeros((r * r, c), dtype=np.float32)
    covered = np.zeros(r * r, dtype=bool)
    seen = np.zeros(r * r, dtype=bool)
    # A texel on an edge shared by two triangles is written twice; either sample is right, but
    # seen wins over unseen (written last).
    texture[key] = colour
    covered[key] = True
    seen[key[seen_s]] = True
    texture[key[seen_s]] = colour[seen_s]
    texture = texture.reshape(r, r, c)
    covered = covered.reshape(r, r)
    seen = seen.reshape(r, r)
    timings["shade"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    if back == "nearest" and seen.any():
        ny, nx = ndimage.distance_transform_edt(~seen, return_distances=False, return_indices=True)
        texture = texture[ny, nx]
    elif covered.any():
        texture = pad_texture(texture, covered, factor=pad_factor)
    timings["pad"] = time.perf_counter() - t0
    return Bake(texture=texture, covered=covered, seen=seen, timings=timings)


def write_texture(path, texture: np.ndarray, compression_level: int | None = 1) -> Path:
    """Write a texture atomically with OpenImageIO; the format follows the extension.

    Parameters
    ----------
    path : str or Path
        ``.png`` (8-bit), ``.exr`` (half float, zip) or ``.tx`` (tiled, mip-mapped, via
        ``ImageBufAlgo.make_texture``, 8-bit).
    texture : (R, R, C) float in [0, 1]
    compression_level : int or None
        PNG ``png:compressionLevel`` (1 is ~4x faster than the default at a slightly larger file);
        None keeps OpenImageIO's default.

    Returns
    -------
    Path written.

    Raises
    ------
    TextureError
        Unknown extension, or OpenImageIO failed (its message included).
    """
    import OpenImageIO as oiio

    path = Path(path)
    ext = path.suffix.lower()
    if ext not in (".png", ".exr", ".tx"):
        raise TextureError(f"{path}: texture format must be .png, .exr or .tx")
    if not path.parent.is_dir():
        raise TextureError(f"{path}: folder does not exist")
    tex = np.ascontiguousarray(np.clip(np.asarray(texture, dtype=np.float32), 0.0, 1.0))
    if tex.ndim == 2:
        tex = tex[:, :, None]
    h, w, c = tex.shape
    with atomic_path(path, what="texture") as tmp_path:
        tmp = str(tmp_path)
        if ext == ".tx":
            spec = oiio.ImageSpec(w, h, c, oiio.FLOAT)
            buf = oiio.ImageBuf(spec)
            buf.set_pixels(oiio.ROI(0, w, 0, h, 0, 1, 0, c), tex)
            config = oiio.ImageSpec()
            config.format = oiio.TypeDesc(oiio.UINT8)
            config.attribute("maketx:filtername", "lanczos3")
            config.attribute("oiio:UnassociatedAlpha", 1)
            if not oiio.ImageBufAlgo.make_texture(oiio.MakeTxTexture, buf, tmp, config):
                raise TextureError(f"{path}: maketx failed: {oiio.geterror()}")
        else:
            if ext == ".png":
                data = np.rint(tex * 255.0).astype(np.uint8)
                spec = oiio.ImageSpec(w, h, c, oiio.UINT8)
                if compression_level is not None:
                    spec.attribute("png:compressionLevel", int(compression_level))
            else:
                data = tex.astype(np.float16)
                spec = oiio.ImageSpec(w, h, c, oiio.HALF)
                spec.attribute("compression", "zip")
            spec.attribute("oiio:UnassociatedAlpha", 1)
            out = oiio.ImageOutput.create(tmp)
            if out is None or not out.open(tmp, spec):
                raise TextureError(f"{path}: cannot open for writing: {oiio.geterror()}")
            ok = out.write_image(data)
            out.close()
            if not ok:
                raise TextureError(f"{path}: write failed: {oiio.geterror()}")
    return path
