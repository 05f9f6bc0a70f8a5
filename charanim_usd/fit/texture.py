"""Texture bake: the drawing projected onto the fitted mesh through its UV atlas.

The method ("Animating Character Images in 3D Space") transfers the image's colours to the model as
its texture; like single-photo texturing methods commonly do, surface that the front view does not
see takes the colour of the image at the same x-y (the "mirrored front").

Every texel whose centre a triangle covers in UV space gets the colour of its surface point:

1. the atlas is rasterised in UV space (vectorised barycentric test over each triangle's texel
   bounding box, in chunks) giving, per covered texel, its triangle and barycentric coordinates and
   so its 3D point in front view space;
2. a depth buffer of the mesh seen from the front (orthographic, camera at +z looking down -z) is
   rasterised in the image's pixel grid through the pixel-to-stage similarity;
3. a texel is *seen* when its triangle is front-facing (normal z > 0) and its depth is within a
   slope-scaled epsilon of the depth buffer at its pixel;
4. colours are sampled bilinearly from the image after the outside of the silhouette mask has been
   filled with the nearest inside colour (Euclidean distance transform), so that no lookup near
   the silhouette blends in the background. Seen texels take the colour at their pixel; unseen ones,
   by default (``back="mirror"``), the colour at the same x-y, which is inside the silhouette or
   filled from its nearest inside colour;
5. every texel no triangle covers takes the colour of its nearest covered texel (edge extension over
   the whole gutter), so mip-mapping and filtering never bleed a background colour into a chart.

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

from charanim_usd.atomic import atomic_path
from charanim_usd.progress import progress
from charanim_usd.errors import ImageError, TextureError

__all__ = ["Bake", "bake_texture", "rasterize_triangles", "depth_buffer", "sample_bilinear",
           "sample_texture", "fill_outside", "write_texture", "read_image"]

_CHUNK = 2_000_000  # candidate samples per vectorised chunk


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
    Degenerate triangles (zero area in 2D) cover nothing. Each triangle's bounding box is enumerated
    with ``np.repeat`` in chunks of about two million candidates, and a barycentric inside test keeps
    the covered ones: no Python loop per triangle.
    """
    tri_xy = np.asarray(tri_xy, dtype=np.float64)
    a, b, c = tri_xy[:, 0], tri_xy[:, 1], tri_xy[:, 2]
    det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
    x0 = np.maximum(np.ceil(tri_xy[..., 0].min(1) - 1e-9), 0).astype(np.int64)
    x1 = np.minimum(np.floor(tri_xy[..., 0].max(1) + 1e-9), width - 1).astype(np.int64)
    y0 = np.maximum(np.ceil(tri_xy[..., 1].min(1) - 1e-9), 0).astype(np.int64)
    y1 = np.minimum(np.floor(tri_xy[..., 1].max(1) + 1e-9), height - 1).astype(np.int64)
    bw = np.maximum(x1 - x0 + 1, 0)
    bh = np.maximum(y1 - y0 + 1, 0)
    valid = (np.abs(det) > 1e-12) & np.isfinite(det)
    count = np.where(valid, bw * bh, 0)
    ids = np.flatnonzero(count)
    out_t, out_x, out_y, out_b = [], [], [], []
    if len(ids) == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, empty, np.zeros((0, 3))
    csum = np.cumsum(count[ids])
    starts = np.concatenate([[0], np.searchsorted(csum, np.arange(_CHUNK, csum[-1], _CHUNK), "right"),
                             [len(ids)]])
    inv_det = np.zeros_like(det)
    inv_det[valid] = 1.0 / det[valid]
    # l1 = k0 x + k1 y + k2 and l2 = k3 x + k4 y + k5 per triangle: one gather per sample.
    k = np.empty((len(det), 6), dtype=np.float64)
    k[:, 0] = (c[:, 1] - a[:, 1]) * inv_det
    k[:, 1] = -(c[:, 0] - a[:, 0]) * inv_det
    k[:, 2] = -(k[:, 0] * a[:, 0] + k[:, 1] * a[:, 1])
    k[:, 3] = -(b[:, 1] - a[:, 1]) * inv_det
    k[:, 4] = (b[:, 0] - a[:, 0]) * inv_det
    k[:, 5] = -(k[:, 3] * a[:, 0] + k[:, 4] * a[:, 1])
    chunks = list(zip(starts[:-1], starts[1:]))
    if len(chunks) > 4:  # a long raster (a 2048 bake): a progress bar in a terminal
        chunks = progress(chunks, desc="rasterizing", unit="chunk")
    for s, e in chunks:
        if e <= s:
            continue
        t_ids = ids[s:e]
        n = count[t_ids]
        tri = np.repeat(t_ids, n)
        local = np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)
        w = bw[tri]
        y, x = np.divmod(local, w)
        x += x0[tri]
        y += y0[tri]
        kk = k[tri]
        l1 = kk[:, 0] * x + kk[:, 1] * y + kk[:, 2]
        l2 = kk[:, 3] * x + kk[:, 4] * y + kk[:, 5]
        l0 = 1.0 - l1 - l2
        eps = -1e-9
        inside = (l0 >= eps) & (l1 >= eps) & (l2 >= eps)
        out_t.append(tri[inside])
        out_x.append(x[inside])
        out_y.append(y[inside])
        out_b.append(np.stack([l0[inside], l1[inside], l2[inside]], axis=1))
    return (np.concatenate(out_t), np.concatenate(out_x), np.concatenate(out_y),
            np.concatenate(out_b))


def _check_similarity(pixel_to_stage):
    m = np.asarray(pixel_to_stage, dtype=np.float64)
    if m.shape != (3, 3) or not np.isfinite(m).all():
        raise TextureError(f"bake: pixel_to_stage must be a finite (3, 3) matrix, got shape {m.shape}")
    if abs(np.linalg.det(m[:2, :2])) < 1e-18 or not np.allclose(m[:, 2], [0, 0, 1]):
        raise TextureError("bake: pixel_to_stage must be an invertible row-vector 2D affine map "
                           "(last column [0, 0, 1])")
    return m


def to_pixels(points_xy: np.ndarray, pixel_to_stage: np.ndarray) -> np.ndarray:
    """Front-view (X, Y) (N, 2) to pixel (x, y) (N, 2) through the inverse of ``pixel_to_stage``."""
    inv = np.linalg.inv(pixel_to_stage)
    return points_xy @ inv[:2, :2] + inv[2, :2]


def depth_buffer(vertices: np.ndarray, faces: np.ndarray, pixel_to_stage: np.ndarray,
                 width: int, height: int) -> np.ndarray:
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
    pix = to_pixels(v[:, :2], _check_similarity(pixel_to_stage))
    tri, x, y, bary = rasterize_triangles(pix[faces], width, height)
    z = np.einsum("ij,ij->i", bary, v[faces[tri], 2])
    depth = np.full(width * height, -np.inf)
    np.maximum.at(depth, y * width + x, z)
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
    flat = image.reshape(h * w, -1)
    x = np.clip(xy[:, 0], 0, w - 1)
    y = np.clip(xy[:, 1], 0, h - 1)
    x0 = np.minimum(x.astype(np.int64), max(w - 2, 0))
    y0 = np.minimum(y.astype(np.int64), max(h - 2, 0))
    dx = 1 if w > 1 else 0
    dy = w if h > 1 else 0
    fx = (x - x0).astype(flat.dtype)[:, None]
    fy = (y - y0).astype(flat.dtype)[:, None]
    i = y0 * w + x0
    top = flat[i] + (flat[i + dx] - flat[i]) * fx
    bot = flat[i + dy] + (flat[i + dy + dx] - flat[i + dy]) * fx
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


def bake_texture(vertices: np.ndarray, faces: np.ndarray, st: np.ndarray, st_indices: np.ndarray,
                 image: np.ndarray, mask: np.ndarray, pixel_to_stage: np.ndarray,
                 resolution: int = 2048, back: str = "mirror", depth_epsilon: float | None = None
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

    Returns
    -------
    Bake

    Raises
    ------
    TextureError
        Malformed arrays, a singular ``pixel_to_stage``, an unknown ``back``.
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
        raise TextureError(f"bake: need st (k, 2) and st_indices ({3 * len(f)},), "
                           f"got {st.shape} and {st_indices.shape}")
    if st_indices.min() < 0 or st_indices.max() >= len(st):
        raise TextureError(f"bake: st_indices out of range [0, {len(st)})")
    if back not in ("mirror", "nearest"):
        raise TextureError(f"bake: back must be 'mirror' or 'nearest', got {back!r}")
    if resolution < 2:
        raise TextureError(f"bake: resolution must be >= 2, got {resolution}")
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
    tri, tx, ty, bary = rasterize_triangles(tex_xy, r, r)
    points = np.einsum("ij,ijk->ik", bary, v[f[tri]])
    timings["raster"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    depth = depth_buffer(v, f, p2s, w, h)
    timings["depth"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    e1 = v[f[:, 1]] - v[f[:, 0]]
    e2 = v[f[:, 2]] - v[f[:, 0]]
    normal = np.cross(e1, e2)
    norm = np.linalg.norm(normal, axis=1)
    nz = np.divide(normal[:, 2], norm, out=np.zeros(len(f)), where=norm > 0)
    pixel_size = float(np.sqrt(abs(np.linalg.det(p2s[:2, :2]))))
    base_eps = 0.5 * pixel_size if depth_epsilon is None else float(depth_epsilon)
    slope = np.sqrt(np.maximum(1.0 - nz ** 2, 0.0)) / np.maximum(nz, 0.05)
    tol = base_eps + pixel_size * slope[tri]
    pix = to_pixels(points[:, :2], p2s)
    ix = np.rint(pix[:, 0]).astype(np.int64)
    iy = np.rint(pix[:, 1]).astype(np.int64)
    inside_img = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
    d = np.full(len(tri), -np.inf)
    d[inside_img] = depth[iy[inside_img], ix[inside_img]]
    seen_s = (nz[tri] > 0) & inside_img & (points[:, 2] >= d - tol)

    filled = fill_outside(image.astype(np.float32, copy=False), mask)
    colour = sample_bilinear(filled, pix).astype(np.float32)
    c = image.shape[2]
    texture = np.zeros((r, r, c), dtype=np.float32)
    covered = np.zeros((r, r), dtype=bool)
    seen = np.zeros((r, r), dtype=bool)
    # A texel on an edge shared by two triangles is written twice; either sample is right.
    texture[ty, tx] = colour
    covered[ty, tx] = True
    # Seen wins over unseen on shared texels (written last).
    seen[ty[seen_s], tx[seen_s]] = True
    texture[ty[seen_s], tx[seen_s]] = colour[seen_s]
    timings["shade"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    if back == "nearest" and seen.any():
        src = seen
        ny, nx = ndimage.distance_transform_edt(~src, return_distances=False, return_indices=True)
        texture = texture[ny, nx]
    elif covered.any():
        ny, nx = ndimage.distance_transform_edt(~covered, return_distances=False, return_indices=True)
        texture = texture[ny, nx]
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


def read_image(path) -> np.ndarray:
    """Read an image with OpenImageIO as (H, W, C) float32 in [0, 1], straight (unassociated) alpha.

    Raises
    ------
    ImageError
        The file cannot be read or is empty.
    """
    import OpenImageIO as oiio

    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    inp = oiio.ImageInput.open(str(path), config)
    if inp is None:
        raise ImageError(f"{path}: cannot read image: {oiio.geterror()}")
    try:
        data = inp.read_image(oiio.FLOAT)
    finally:
        inp.close()
    if data is None or data.size == 0:
        raise ImageError(f"{path}: image has no pixels")
    if data.ndim == 2:
        data = data[:, :, None]
    return np.asarray(data, dtype=np.float32)
