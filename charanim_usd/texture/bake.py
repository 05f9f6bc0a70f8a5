"""Texture bake: the drawing projected onto the fitted mesh through its UV atlas.

The method ("Animating Character Images in 3D Space") transfers the image's colours to the model as
its texture; like single-photo texturing methods commonly do, surface that the front view does not
see takes the colour of the image at the same x-y (the "mirrored front").

Every texel whose centre a triangle covers in UV space gets the colour of its surface point:

1. the atlas is rasterised in UV space (:func:`charanim_usd.core.raster.interpolate_triangles`), and
   each covered texel's position in the image and depth in the front view are evaluated from one
   affine map of the texel position per triangle (the barycentric interpolation of its corners);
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
Pixels and texels follow :mod:`charanim_usd.core.raster`: pixel (column i, row j) covers
[i, i + 1) x [j, j + 1). ``pixel_to_stage`` (3, 3) is a row-vector similarity,
``[x, y, 1] @ pixel_to_stage = [X, Y, 1]``, pixel coordinates (y down) to front view (X, Y) (y up),
as the fit stores it. The texture array (R, R, C) has row 0 at the top of the image (t = 1): texel
(column c, row r) has its centre at st = ((c + 0.5) / R, 1 - (r + 0.5) / R).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

from charanim_usd.core.raster import (
    CENTRE,
    interpolate_triangles,
    sample_bilinear,
    st_to_pixels,
    to_centres,
    to_pixels,
)
from charanim_usd.errors import CharanimError, TextureError
from charanim_usd.io.atomic import atomic_path
from charanim_usd.io.image import check_written_image
from charanim_usd.texture.images import image_and_mask

__all__ = [
    "Bake",
    "bake_texture",
    "depth_buffer",
    "sample_texture",
    "fill_outside",
    "pad_texture",
    "write_texture",
    "side_weight",
]


#: Surface whose unit normal has |z| below this faces sideways (:func:`bake_texture`'s ``unseen``).
SIDE = 0.3
#: The side colour blends in from |n.z| = SIDE_HIGH (none) to SIDE_LOW (all): a crumpled patch (a
#: fitted sole, a hand) whose triangles' facing flips about the threshold shows a gradual change,
#: not one triangle of projected colour against its neighbour of side colour. Surface facing the
#: front more than :data:`SIDE` keeps the projection (the front view shows it).
SIDE_LOW, SIDE_HIGH = 0.2, 0.3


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
    seen_px : (S, 2) float32
        The image pixel coordinates (:mod:`charanim_usd.core.raster`) that the seen texels sample.
    timings : dict[str, float]
        Seconds per phase (``raster``, ``depth``, ``shade``, ``pad``).
    """

    texture: np.ndarray
    covered: np.ndarray
    seen: np.ndarray
    seen_px: np.ndarray
    timings: dict


def _check_similarity(pixel_to_stage):
    m = np.asarray(pixel_to_stage, dtype=np.float64)
    if m.shape != (3, 3) or not np.isfinite(m).all():
        raise TextureError(f"bake: pixel_to_stage must be a finite (3, 3) matrix, got shape {m.shape}")
    if abs(np.linalg.det(m[:2, :2])) < 1e-18 or not np.allclose(m[:, 2], [0, 0, 1]):
        raise TextureError(
            "bake: pixel_to_stage must be an invertible row-vector 2D affine map (last column [0, 0, 1])"
        )
    return m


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
        Row-vector similarity pixel coordinates -> front view (X, Y) (:mod:`charanim_usd.core.raster`).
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
    _, key, z = interpolate_triangles(pix[f], v[f][:, :, 2:], width, height)
    depth = np.full(width * height, -np.inf)
    np.maximum.at(depth, key, z[:, 0])
    return depth.reshape(height, width)


def sample_texture(texture: np.ndarray, st: np.ndarray) -> np.ndarray:
    """Bilinear texture lookup at st (N, 2) (USD convention, (0, 0) bottom-left) -> (N, C)."""
    r_h, r_w = texture.shape[:2]
    return sample_bilinear(texture, to_centres(st_to_pixels(st, r_w, r_h)))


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


def _check_mesh_arrays(v, f, st, st_indices) -> None:
    """Raise TextureError unless the mesh and its UV arrays are well formed."""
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


def _seen_texels(corners, tri, vals, depth, p2s, depth_epsilon):
    """Which covered texels the front view sees.

    Parameters
    ----------
    corners : (m, 3, 3) float64
        Triangle corners in front view space.
    tri : (N,) int64
        Triangle of each covered texel.
    vals : (N, 3) float
        Per covered texel: its centre coordinates in the image (x, y) and its depth.
    depth : (H, W) float64
        The front view's depth buffer (:func:`depth_buffer`).
    p2s : (3, 3) float64
        Pixel-to-stage similarity.
    depth_epsilon : float or None
        Base depth tolerance (see :func:`bake_texture`).

    Returns
    -------
    (N,) bool
        Front-facing, inside the image, and within the slope-scaled tolerance of the depth buffer.
    """
    h, w = depth.shape
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    norm = np.linalg.norm(normal, axis=1)
    nz = np.divide(normal[:, 2], norm, out=np.zeros(len(corners)), where=norm > 0)
    pixel_size = float(np.sqrt(abs(np.linalg.det(p2s[:2, :2]))))
    base_eps = 0.5 * pixel_size if depth_epsilon is None else float(depth_epsilon)
    slope = np.sqrt(np.maximum(1.0 - nz**2, 0.0)) / np.maximum(nz, 0.05)
    # per triangle: front-facing, and the depth tolerance (base plus one pixel of depth slope)
    tol = base_eps + pixel_size * slope
    ix = np.rint(vals[:, 0])
    iy = np.rint(vals[:, 1])
    inside_img = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
    pkey = np.where(inside_img, iy * w + ix, 0).astype(np.int64)
    seen_s = inside_img & (nz > 0)[tri]
    seen_s[seen_s] = vals[seen_s, 2] >= depth.ravel()[pkey[seen_s]] - tol[tri[seen_s]]
    return seen_s


def side_weight(corners: np.ndarray) -> np.ndarray:
    """(m,) float32: weight of the side colour of each triangle (m, 3, 3) by its unit normal's |z|
    (facing the front camera): 1 up to :data:`SIDE_LOW`, 0 from :data:`SIDE_HIGH`, linear between."""
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    norm = np.linalg.norm(normal, axis=1)
    facing = np.abs(np.divide(normal[:, 2], norm, out=np.zeros(len(corners)), where=norm > 0))
    return np.clip((SIDE_HIGH - np.asarray(facing, dtype=np.float32)) / (SIDE_HIGH - SIDE_LOW), 0.0, 1.0)


def _pulled_inside(pix, mask, inset):
    """Pixel positions (N, 2) moved to the nearest pixel ``inset`` pixels inside ``mask``."""
    h, w = mask.shape
    inner = ndimage.binary_erosion(mask, iterations=int(inset))
    if not inner.any():
        inner = mask
    iy, ix = ndimage.distance_transform_edt(~inner, return_distances=False, return_indices=True)
    px = np.clip(np.rint(pix[:, 0]), 0, w - 1).astype(np.int64)
    py = np.clip(np.rint(pix[:, 1]), 0, h - 1).astype(np.int64)
    return np.stack([ix[py, px], iy[py, px]], axis=1).astype(np.float32)


def _shade(image, mask, key, pix, seen_s, r, unseen=None, side_w=None, side=None, inset=3):
    """Texel colours: every covered texel takes the (outside-filled) image's colour at its pixel.

    ``unseen`` (H, W, C), when given, colours the texels the front does not see (at the same x-y);
    ``side_w`` (N,) float in [0, 1] is the share of the side colour in each texel: ``side``'s
    colour (default ``unseen``'s) at the nearest pixel ``inset`` pixels inside the silhouette (the
    nearest front surface), seen or not. Returns ``texture`` (r, r, C) float32, ``covered`` and
    ``seen`` (r, r) bool. A texel on an edge shared by two triangles is written twice; either
    sample is right, but seen wins over unseen (written last).
    """
    iy, ix = ndimage.distance_transform_edt(~mask, return_distances=False, return_indices=True)
    colour = sample_bilinear(image.astype(np.float32, copy=False)[iy, ix], pix)
    if unseen is not None:
        other = unseen.astype(np.float32, copy=False)[iy, ix]
        back = ~seen_s
        colour[back] = sample_bilinear(other, pix[back])
        part = np.flatnonzero(side_w > 0) if side_w is not None else np.zeros(0, np.int64)
        if len(part):
            src = other if side is None else side.astype(np.float32, copy=False)[iy, ix]
            w = side_w[part, None].astype(np.float32)
            side_colour = sample_bilinear(src, _pulled_inside(pix[part], mask, inset))
            colour[part] = colour[part] * (1.0 - w) + side_colour * w
    c = image.shape[2]
    texture = np.zeros((r * r, c), dtype=np.float32)
    covered = np.zeros(r * r, dtype=bool)
    seen = np.zeros(r * r, dtype=bool)
    texture[key] = colour
    covered[key] = True
    seen[key[seen_s]] = True
    texture[key[seen_s]] = colour[seen_s]
    return texture.reshape(r, r, c), covered.reshape(r, r), seen.reshape(r, r)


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
    unseen: np.ndarray | None = None,
    side: np.ndarray | None = None,
    side_inset: int = 3,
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
        Row-vector similarity pixel coordinates (y down) -> front view (X, Y), as the fit stores it.
    resolution : int
        Texture size R (R x R texels).
    back : {"mirror", "nearest"}
        Colour of unseen texels: ``"mirror"`` the image (or ``unseen``) at the same x-y (outside
        the silhouette: its nearest inside colour); ``"nearest"`` the colour of the nearest seen
        texel in texture space.
    depth_epsilon : float, optional
        Base depth tolerance in front-view units; default half a pixel's size. A slope term (one
        pixel times the triangle's depth gradient) is added per texel.
    pad_factor : int
        Cell size of the gutter fill (:func:`pad_texture`); 1 is the exact nearest covered texel.
    unseen : (H, W, C) float, optional
        Colours of unseen surface (at its x-y; :func:`charanim_usd.texture.strokes.find_strokes`).
        Given, triangles facing sideways (unit normal's |z| below :data:`SIDE`) take ``side``
        (default ``unseen``) at the nearest pixel ``side_inset`` pixels inside the silhouette (the
        front surface next to them), not the one image pixel their whole triangle projects to; the
        side colour blends in between :data:`SIDE_HIGH` and :data:`SIDE_LOW` (:func:`side_weight`),
        so a crumpled patch whose facing flips between triangles shows no torn seam.
    side : (H, W, C) float, optional
    side_inset : int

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
    timings = {}
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    st = np.asarray(st, dtype=np.float64)
    st_indices = np.asarray(st_indices, dtype=np.int64)
    _check_mesh_arrays(v, f, st, st_indices)
    if back not in ("mirror", "nearest"):
        raise TextureError(f"bake: back must be 'mirror' or 'nearest', got {back!r}")
    if resolution < 2:
        raise TextureError(f"bake: resolution must be >= 2, got {resolution}")
    if int(pad_factor) < 1:
        raise TextureError(f"bake: pad_factor must be >= 1, got {pad_factor}")
    image, mask = image_and_mask(image, mask, "bake")
    p2s = _check_similarity(pixel_to_stage)
    h, w = mask.shape
    r = int(resolution)

    t0 = time.perf_counter()
    tex_px = st_to_pixels(st[st_indices].reshape(-1, 3, 2), r, r)
    corners = v[f]  # (m, 3, 3)
    # Per covered texel: its centre coordinates (x, y) in the image and its depth, interpolated as
    # one affine map of the texel position per triangle (the barycentric interpolation of the
    # corners' values).
    corner_px = to_centres(to_pixels(corners[..., :2].reshape(-1, 2), p2s)).reshape(-1, 3, 2)
    corner_vals = np.concatenate([corner_px, corners[..., 2:]], axis=2)
    tri, key, vals = interpolate_triangles(tex_px, corner_vals, r, r, desc="baking", dtype=np.float32)
    timings["raster"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    depth = depth_buffer(v, f, p2s, w, h)
    timings["depth"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    seen_s = _seen_texels(corners, tri, vals, depth, p2s, depth_epsilon)
    side_w = None
    if unseen is not None:
        unseen, _ = image_and_mask(unseen, mask, "bake (unseen colours)")
        side_w = side_weight(corners)[tri]
    if side is not None:
        side, _ = image_and_mask(side, mask, "bake (side colours)")
    texture, covered, seen = _shade(
        image, mask, key, vals[:, :2], seen_s, r, unseen, side_w, side, inset=side_inset
    )
    timings["shade"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    if back == "nearest" and seen.any():
        ny, nx = ndimage.distance_transform_edt(~seen, return_distances=False, return_indices=True)
        texture = texture[ny, nx]
    elif covered.any():
        texture = pad_texture(texture, covered, factor=pad_factor)
    timings["pad"] = time.perf_counter() - t0
    seen_px = (vals[seen_s, :2] + CENTRE).astype(np.float32)
    return Bake(texture=texture, covered=covered, seen=seen, seen_px=seen_px, timings=timings)


def write_texture(path, texture: np.ndarray, compression_level: int | None = 1) -> Path:
    """Write a texture atomically with OpenImageIO; the format follows the extension.

    Parameters
    ----------
    path : str or Path
        ``.png`` (8-bit), ``.exr`` (half float, zip) or ``.tx`` (tiled, mip-mapped, via
        ``ImageBufAlgo.make_texture``, 8-bit).
    texture : (R, R, C) float in [0, 1]
    compression_level : int or None
        PNG ``png:compressionLevel`` (1 writes much faster than the default, for a slightly larger
        file); None keeps OpenImageIO's default.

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
            err = "" if ok else out.geterror()
            ok = out.close() and ok
            if not ok:
                raise TextureError(f"{path}: write failed: {err or out.geterror() or oiio.geterror()}")
        try:
            check_written_image(tmp_path, path)
        except CharanimError as exc:
            raise TextureError(str(exc)) from None
    return path
