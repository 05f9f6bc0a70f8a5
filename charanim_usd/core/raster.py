"""Triangle rasterisation and pixel lookups, in one pixel convention.

Pixel convention
----------------
Pixel coordinates are continuous, x to the right and y down: pixel (column i, row j) covers
[i, i + 1) x [j, j + 1) and has its centre at (i + 0.5, j + 0.5); a W x H image spans [0, W] x [0, H].
The fit's ``charanim:pixelToStage`` maps these coordinates to the front view (:func:`to_pixels` is its
inverse), and a texture of W x H texels is the same grid laid over st, (0, 0) bottom-left
(:func:`st_to_pixels`).

A triangle covers a pixel when it contains the pixel's centre. Lookups work in *centre coordinates*
``c = p - 0.5`` (:func:`to_centres`), in which pixel (i, j)'s centre is the integer point (i, j):
``rint(c)`` is the pixel a point falls in, and bilinear interpolation between the four nearest
centres (:func:`sample_bilinear`) takes its weights from the fractional part of ``c``. Every function
here takes pixel coordinates, except :func:`sample_bilinear`, which takes centre coordinates.

Matrices are row-vector 2D affine maps: ``[x, y, 1] @ pixel_to_stage = [X, Y, 1]``.
"""

from __future__ import annotations

import numpy as np

from charanim_usd.progress import progress

__all__ = [
    "CENTRE",
    "to_pixels",
    "to_centres",
    "st_to_pixels",
    "rasterize_triangles",
    "covered_pixels",
    "mask_iou",
    "interpolate_triangles",
    "sample_bilinear",
    "fill_polygon",
]

#: Offset of a pixel's centre from its corner, along x and y.
CENTRE = 0.5


def to_pixels(points_xy: np.ndarray, pixel_to_stage: np.ndarray) -> np.ndarray:
    """Front-view (X, Y) (N, 2) to pixel coordinates (N, 2) through the inverse of ``pixel_to_stage``."""
    inv = np.linalg.inv(pixel_to_stage)
    return points_xy @ inv[:2, :2] + inv[2, :2]


def to_centres(pixel_xy: np.ndarray) -> np.ndarray:
    """Pixel coordinates (..., 2) to centre coordinates (..., 2): pixel (i, j)'s centre to (i, j)."""
    return pixel_xy - CENTRE


def st_to_pixels(st: np.ndarray, width: int, height: int) -> np.ndarray:
    """Texture coordinates (..., 2), (0, 0) bottom-left, to pixel coordinates (..., 2) of a
    ``width`` x ``height`` texture whose row 0 is at t = 1: ``(s W, (1 - t) H)``."""
    return np.stack([st[..., 0] * width, (1.0 - st[..., 1]) * height], axis=-1)


_CHUNK = 2_000_000  # pixels per vectorised chunk
_EPS = 1e-9  # barycentric tolerance of the inside test: a centre on an edge is covered


def _edge_coefficients(tri_xy: np.ndarray):
    """Barycentric coordinates of 2D triangles (m, 3, 2) as affine functions of the position.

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
    """Per triangle and pixel row, the span of pixel columns whose centres the triangle covers.

    Parameters
    ----------
    tri_xy : (m, 3, 2) float64
        Corners in centre coordinates.
    width, height : int
    widen : float
        Each span reaches ``widen`` of a pixel beyond the triangle's edges (so that it holds every
        pixel the barycentric test with tolerance 1e-9 covers, despite rounding).

    Returns
    -------
    k : (c, 3, 3) float64
        Barycentric coefficients (see :func:`_edge_coefficients`) of the c triangles whose bounding
        box holds a pixel centre (the others cover nothing: on a fine mesh seen at a coarse grid,
        most of them), in triangle order.
    cand : (c,) int64
        Those triangles (the rows of ``k``).
    row_k, row_y, row_x0, row_n : (R,) int64
        For each non-empty span: its triangle's row of ``k`` (its triangle: ``cand[row_k]``), its row,
        its first column and its length, in triangle then row order.
    """
    xs, ys = tri_xy[..., 0], tri_xy[..., 1]
    with np.errstate(invalid="ignore"):  # (np.minimum of the columns: a reduction over 3 is slower)
        y0 = np.clip(np.ceil(np.minimum(np.minimum(ys[:, 0], ys[:, 1]), ys[:, 2]) - 1e-9), 0, height)
        y1 = np.clip(np.floor(np.maximum(np.maximum(ys[:, 0], ys[:, 1]), ys[:, 2]) + 1e-9), -1, height - 1)
        x0 = np.clip(np.ceil(np.minimum(np.minimum(xs[:, 0], xs[:, 1]), xs[:, 2]) - 1e-9), 0, width)
        x1 = np.clip(np.floor(np.maximum(np.maximum(xs[:, 0], xs[:, 1]), xs[:, 2]) + 1e-9), -1, width - 1)
    cand = np.flatnonzero((y1 >= y0) & (x1 >= x0))  # NaN corners compare False: no candidate
    k, valid = _edge_coefficients(tri_xy[cand])
    y0, y1, x0, x1 = y0[cand], y1[cand], x0[cand], x1[cand]
    big = np.float64(4.0 * (width + height + 8))
    nrows = np.where(valid, np.maximum(y1 - y0 + 1, 0), 0).astype(np.int64)
    empty = np.zeros(0, dtype=np.int64)
    if nrows.sum() == 0:
        return k, cand, empty, empty, empty, empty
    row_k = np.repeat(np.arange(len(nrows)), nrows)
    row_y = np.arange(len(row_k)) - np.repeat(np.cumsum(nrows) - nrows, nrows) + y0.astype(np.int64)[row_k]
    kr = k[row_k]  # (R, 3, 3)
    a = kr[:, :, 0]
    # inside: l_i = a_i x + cst_i >= 0 for the three i, with cst_i = b_i y + c_i + eps
    cst = kr[:, :, 1] * row_y[:, None].astype(np.float64) + kr[:, :, 2] + _EPS
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = -cst / a
    lo = np.where(a > 0, bound, -big).max(axis=1)
    hi = np.where(a < 0, bound, big).min(axis=1)
    flat_out = ((a == 0) & (cst < 0)).any(axis=1)  # an edge parallel to the row, row outside it
    xs = np.maximum(np.ceil(np.clip(lo, -big, big) - widen), x0[row_k])
    xe = np.minimum(np.floor(np.clip(hi, -big, big) + widen), x1[row_k])
    n = np.where(flat_out, 0, np.maximum(xe - xs + 1, 0)).astype(np.int64)
    keep = n > 0
    return k, cand, row_k[keep], row_y[keep], xs[keep].astype(np.int64), n[keep]


def _span_chunks(row_n: np.ndarray, chunk: int = _CHUNK):
    """(start, end) row ranges of about ``chunk`` pixels each."""
    if len(row_n) == 0:
        return []
    csum = np.cumsum(row_n)
    cuts = np.searchsorted(csum, np.arange(chunk, csum[-1], chunk), "right")
    starts = np.concatenate([[0], cuts, [len(row_n)]])
    return [(int(s), int(e)) for s, e in zip(starts[:-1], starts[1:]) if e > s]


def _expand(row_x0, row_n, s, e):
    """Pixels of rows ``s:e``: (row index (N,), column (N,)), int64."""
    n = row_n[s:e]
    rows = np.repeat(np.arange(s, e), n)
    x = np.arange(int(n.sum()), dtype=np.int64) - np.repeat(np.cumsum(n) - n, n) + row_x0[rows]
    return rows, x


def rasterize_triangles(tri_px: np.ndarray, width: int, height: int):
    """Pixels of a ``width`` x ``height`` grid whose centres 2D triangles cover.

    Parameters
    ----------
    tri_px : (m, 3, 2) float
        Triangle corners in pixel coordinates.
    width, height : int

    Returns
    -------
    tri : (N,) int64
        Triangle of each covered pixel (a pixel whose centre is on a shared edge is listed once per
        triangle).
    x, y : (N,) int64
        Pixel column and row.
    bary : (N, 3) float64
        Barycentric coordinates of the pixel centre in its triangle.

    Notes
    -----
    A pixel is covered when the three barycentric coordinates of its centre are >= -1e-9.
    Degenerate triangles (zero area in 2D) cover nothing. Scanline rasterisation, vectorised: each
    triangle's rows get the column span its three edges leave (so only a few pixels per row are
    tested in vain), the spans are expanded with ``np.repeat`` in chunks of about two million pixels,
    and the exact barycentric test keeps the covered ones. Pixels come in triangle, row, column order.
    """
    tri_xy = to_centres(np.asarray(tri_px, dtype=np.float64))
    k, cand, row_k, row_y, row_x0, row_n = _row_spans(tri_xy, width, height)
    row_tri = cand[row_k]
    out_t, out_x, out_y, out_b = [], [], [], []
    chunks = _span_chunks(row_n)
    if len(chunks) > 4:  # a long raster: a progress bar in a terminal
        chunks = progress(chunks, desc="rasterizing", unit="chunk")
    for s, e in chunks:
        rows, x = _expand(row_x0, row_n, s, e)
        t = row_tri[rows]
        y = row_y[rows]
        kk = k[row_k[rows]]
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


def covered_pixels(tri_px: np.ndarray, width: int, height: int, out: np.ndarray | None = None) -> np.ndarray:
    """The pixels (height, width) bool whose centres the triangles ``tri_px`` (m, 3, 2) (pixel
    coordinates) cover (:func:`rasterize_triangles`), set in ``out`` when given (its other pixels kept:
    the union with what it holds)."""
    _, x, y, _ = rasterize_triangles(tri_px, width, height)
    out = np.zeros((height, width), dtype=bool) if out is None else out
    out[y, x] = True
    return out


def mask_iou(covered: np.ndarray, mask: np.ndarray) -> float:
    """|covered and mask| / |covered or mask| of two (H, W) bool images (0 when both are empty)."""
    union = np.count_nonzero(covered | mask)
    return float(np.count_nonzero(covered & mask) / union) if union else 0.0


def interpolate_triangles(
    tri_px: np.ndarray, values: np.ndarray, width: int, height: int, desc: str = "", dtype=np.float64
):
    """Rasterise 2D triangles and interpolate per-corner values linearly at each covered pixel centre.

    Parameters
    ----------
    tri_px : (m, 3, 2) float
        Corners in pixel coordinates.
    values : (m, 3, q) float
        Per-corner values.
    width, height : int
    desc : str
        Progress bar label for a long raster (none when empty).
    dtype : numpy float type
        Of the interpolated values. The per-triangle maps are built in float64 and the row's value at
        column 0 is cast once, so float32 errs by ~1e-7 of the value plus the span (far below a
        pixel for pixel positions) and halves the memory traffic.

    Returns
    -------
    tri : (N,) int64
    key : (N,) int64
        ``y * width + x`` of each covered pixel (column x, row y).
    vals : (N, q) ``dtype``
        The interpolated values.

    Notes
    -----
    The covered pixels are those of :func:`rasterize_triangles` plus any whose centre is within 1e-7
    of a pixel outside a triangle's edge (rounding): the spans are exact, so no pixel is tested in
    vain. The barycentric interpolation is one affine map of the centre position per triangle,
    evaluated per row once and per pixel with one multiply-add per value.
    """
    tri_xy = to_centres(np.asarray(tri_px, dtype=np.float64))
    values = np.asarray(values, dtype=np.float64)
    k, cand, row_k, row_y, row_x0, row_n = _row_spans(tri_xy, width, height, widen=1e-7)
    row_tri = cand[row_k]
    q = values.shape[2]
    # value(x, y) = sum_i l_i(x, y) V_i = gx x + gy y + g0 per triangle
    g = np.einsum("mic,miq->mcq", k, values[cand])  # (c, 3 [x, y, 1], q)
    gr = g[row_k]
    slope = np.ascontiguousarray(gr[:, 0], dtype=dtype)  # (R, q)
    # the row's value at column 0, in float64 before the cast: per pixel only slope * x is added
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


def sample_bilinear(image: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Bilinear lookup with clamped borders.

    Parameters
    ----------
    image : (H, W, C) float
    xy : (N, 2) float
        Centre coordinates (:func:`to_centres`): pixel (i, j)'s centre is at (i, j).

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
    # np.take on rows: faster than fancy indexing flat[i] for (N, C) gathers
    p00 = np.take(flat, i, axis=0)
    top = p00 + (np.take(flat, i + dx, axis=0) - p00) * fx
    p01 = np.take(flat, i + dy, axis=0)
    bot = p01 + (np.take(flat, i + dy + dx, axis=0) - p01) * fx
    return top + (bot - top) * fy


def fill_polygon(points_px: np.ndarray, width: int, height: int) -> np.ndarray:
    """The pixels (H, W) bool whose centre lies inside a closed polygon (even-odd rule).

    Parameters
    ----------
    points_px : ndarray, shape (N, 2)
        The polygon's vertices in pixel coordinates (closed implicitly: the last joins the first).
    width, height : int

    Returns
    -------
    ndarray of bool, shape (height, width)
    """
    p = np.asarray(points_px, dtype=np.float64).reshape(-1, 2)
    out = np.zeros((int(height), int(width)), dtype=bool)
    if len(p) < 3:
        return out
    a, b = p, np.roll(p, -1, axis=0)
    lo, hi = np.minimum(a[:, 1], b[:, 1]), np.maximum(a[:, 1], b[:, 1])
    # rows whose centre y = j + 0.5 an edge crosses, half-open [lo, hi) so a vertex counts once
    j0 = np.clip(np.ceil(lo - CENTRE), 0, height).astype(np.int64)
    j1 = np.clip(np.ceil(hi - CENTRE), 0, height).astype(np.int64)
    n = np.maximum(j1 - j0, 0)
    if not n.any():
        return out
    edge = np.repeat(np.arange(len(p)), n)
    row = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n) + j0[edge]
    y = row + CENTRE
    t = (y - a[edge, 1]) / (b[edge, 1] - a[edge, 1])
    x = a[edge, 0] + t * (b[edge, 0] - a[edge, 0])
    order = np.lexsort((x, row))
    row, x = row[order], x[order]
    # crossings pair up along each row: fill centres i + 0.5 in [x_2k, x_2k+1)
    starts, ends = x[0::2], x[1::2]
    rows = row[0::2]
    c0 = np.clip(np.ceil(starts - CENTRE), 0, width).astype(np.int64)
    c1 = np.clip(np.ceil(ends - CENTRE), 0, width).astype(np.int64)
    for r, s, e in zip(rows, c0, c1):
        out[r, s:e] = True
    return out
