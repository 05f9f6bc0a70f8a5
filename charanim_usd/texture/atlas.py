"""UV atlas of a fitted mesh with xatlas, as an indexed face-varying ``st`` that leaves skinning alone.

xatlas (Young, after Zhou et al. 2004's "Iso-charts" segmentation and a Tetris-style packer) splits
vertices along chart seams. The fitted mesh must keep its points, its topology and its joint
influences, so the split vertices are not written back as points: the atlas becomes an *indexed
face-varying* primvar, one ``st`` value per xatlas output vertex and, per triangle corner, the index of
the value that corner uses (``st[st_indices[3 * f + c]]``). xatlas keeps the input face order (verified
here, and by ``tests/test_atlas.py``), and its vertex mapping sends every output vertex back to the
input point it came from.

Texture-space convention: ``st`` is in [0, 1]^2 with (0, 0) at the texture's bottom-left (USD's
convention); the atlas is scaled uniformly (the same factor on s and t) so that texels are square.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from charanim_usd.core.geometry import face_normals
from charanim_usd.errors import TextureError

__all__ = ["Atlas", "build_atlas"]

#: Resolution of the first packing when groups are packed at different scales (``other_scale``):
#: only the charts' shapes are kept from it, so it is coarse (packing cost grows with it).
FIRST_PACK_RESOLUTION = 256
#: Total area of the padded chart boxes over the atlas's area, when packed again. xatlas packs
#: the charts' shapes, tighter than their boxes: at 2.0 the bundled template's atlas comes out
#: about 1.5x the packing resolution, its gaps 5.3 texels at 2048 for the 8 asked (xatlas's own
#: packing of the 3D charts leaves 5.6), with the front fidelity of that packing.
PACK_FILL = 2.0


@dataclass(frozen=True)
class Atlas:
    """An indexed face-varying UV set.

    Attributes
    ----------
    st : (k, 2) float64
        UV values in [0, 1]^2, (0, 0) bottom-left.
    st_indices : (3m,) int64
        Corner ``c`` of triangle ``f`` uses ``st[st_indices[3 * f + c]]``.
    vmapping : (k,) int64
        Input point each ``st`` value belongs to: ``vmapping[st_indices] == faces.ravel()``.
    chart_count : int
        Number of charts xatlas made.
    width, height : int
        The size in texels of xatlas's own atlas before the uniform rescale to [0, 1].
    skipped_faces : (m,) bool
        Faces left out of the parametrization (zero area); their corners reuse a value of the same
        point from a kept face, or the value ``st[-1]`` when the point has none (``vmapping`` -1).
    gap_texels : float
        The realized padding between charts in texels of a ``resolution``-sized texture (xatlas
        matches the requested size only approximately, and the atlas is scaled to fit [0, 1]).
    """

    st: np.ndarray
    st_indices: np.ndarray
    vmapping: np.ndarray
    chart_count: int
    width: int
    height: int
    skipped_faces: np.ndarray
    gap_texels: float = 0.0

    @property
    def corner_st(self) -> np.ndarray:
        """(m, 3, 2) float64: the UV of every triangle corner."""
        return self.st[self.st_indices].reshape(-1, 3, 2)


def _check_mesh(vertices, faces):
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
        raise TextureError(f"atlas: vertices must be a non-empty (n, 3) array, got shape {vertices.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise TextureError(f"atlas: faces must be a non-empty (m, 3) array, got shape {faces.shape}")
    if not np.issubdtype(faces.dtype, np.integer):
        raise TextureError(f"atlas: faces must be integers, got {faces.dtype}")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise TextureError(
            f"atlas: face indices must lie in [0, {len(vertices)}), got [{faces.min()}, {faces.max()}]"
        )
    if not np.isfinite(vertices).all():
        raise TextureError("atlas: vertices contain NaN or infinity")
    return vertices, faces.astype(np.int64)


def zero_area_faces(vertices: np.ndarray, faces: np.ndarray, rel_tol: float = 1e-12) -> np.ndarray:
    """Faces whose area is zero (to ``rel_tol`` times the squared bounding-box diagonal).

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int

    Returns
    -------
    (m,) bool
    """
    v = np.asarray(vertices, dtype=np.float64)
    diag2 = float(np.sum((v.max(0) - v.min(0)) ** 2)) or 1.0
    return np.linalg.norm(face_normals(v, faces), axis=1) <= rel_tol * diag2


def _options(vertices, kept_faces, resolution, padding, bilinear, chart_faces, pack_resolution):
    """xatlas's ChartOptions and PackOptions for :func:`build_atlas`'s arguments."""
    import xatlas

    pack_res = int(resolution) if pack_resolution is None else min(int(pack_resolution), int(resolution))
    pack = xatlas.PackOptions()
    pack.resolution = pack_res
    pack.padding = int(np.ceil(padding * pack_res / resolution))
    pack.bilinear = bool(bilinear)
    charts = xatlas.ChartOptions()
    if chart_faces is not None:
        area = 0.5 * np.linalg.norm(face_normals(vertices, kept_faces), axis=1)
        charts.max_chart_area = float(area.mean() * chart_faces)
    return charts, pack


def _with_skipped_faces(st, indices, vmapping, faces, skip, n_points):
    """The atlas's per-corner indices for every face, the skipped ones included.

    Corners of skipped faces reuse a value of the same point where a kept face has one, else a
    (0, 0) value appended to ``st`` (with vmapping -1). Returns ``st``, ``st_indices`` (m, 3) int64
    and ``vmapping``.
    """
    st_indices = np.empty((len(faces), 3), dtype=np.int64)
    st_indices[~skip] = indices
    if skip.any():
        first = np.full(n_points, -1, dtype=np.int64)
        order = np.arange(len(vmapping))[::-1]
        first[vmapping[order]] = order  # smallest output index per point
        fallback = len(st)
        st = np.vstack([st, [[0.0, 0.0]]])
        vmapping = np.append(vmapping, -1)
        corners = first[faces[skip]]
        corners[corners < 0] = fallback
        st_indices[skip] = corners
    return st, st_indices, vmapping


def _groups(vertices, faces, kept, priority):
    """The meshes xatlas charts: ``(points, faces, face ids, point ids)`` per group of kept faces
    (one group without ``priority``; else the priority faces, then the others)."""
    if priority is None:
        return [(vertices, faces[kept], kept, np.arange(len(vertices)))]
    out = []
    for ids in (kept[priority[kept]], kept[~priority[kept]]):
        if len(ids) == 0:
            continue
        used, local = np.unique(faces[ids], return_inverse=True)
        out.append((vertices[used], local.reshape(-1, 3), ids, used))
    return out


def _check_priority(priority, other_scale, m):
    """``priority`` as a bool array of shape (m,), or None; TextureError when malformed."""
    if priority is None:
        return None
    priority = np.asarray(priority, dtype=bool)
    if priority.shape != (m,) or not 0.0 < float(other_scale) <= 1.0:
        raise TextureError(
            f"atlas: priority must have shape ({m},) and other_scale be in (0, 1], "
            f"got {priority.shape} and {other_scale}"
        )
    return priority


def _repacked(atlas, scales, pack):
    """Pack ``atlas``'s charts again with each group's UVs scaled by its entry in ``scales``.

    xatlas takes one chart-size bound for every mesh of an atlas, so the charts are grown on the
    groups at their true size (the same bound in faces for each) and only this packing sees the
    smaller groups smaller. xatlas's own estimate of the texel scale for UV input misses the
    requested resolution by up to 2x, so the scale is solved here (:func:`_texels_per_unit`) from
    ``pack``'s resolution and :data:`PACK_FILL`, packed as one atlas of whatever size it needs
    (``pack``'s padding and bilinear kept; ``pack`` itself is left as it is). Returns a
    second ``xatlas.Atlas`` holding one UV mesh whose vertices are the first atlas's output
    vertices of every group in turn (same faces, same order).
    """
    import xatlas

    uvs, indices, base = [], [], 0
    for i, scale in enumerate(scales):
        _, ind, uv = atlas.get_mesh(i)
        uvs.append(uv.astype(np.float64) * np.array([atlas.width, atlas.height]) * scale)
        indices.append(ind.astype(np.int64) + base)
        base += len(uv)
    uvs, indices = np.concatenate(uvs), np.concatenate(indices)
    scaled = xatlas.PackOptions()
    scaled.padding, scaled.bilinear, scaled.resolution = pack.padding, pack.bilinear, 0
    scaled.texels_per_unit = _texels_per_unit(uvs, indices, pack.resolution, pack.padding)
    again = xatlas.Atlas()
    again.add_uv_mesh(
        np.ascontiguousarray(uvs, dtype=np.float32), np.ascontiguousarray(indices, dtype=np.uint32)
    )
    charts = xatlas.ChartOptions()
    charts.use_input_mesh_uvs = True
    return _generated(again, charts, scaled)


def _texels_per_unit(uvs, indices, size, padding, fill=PACK_FILL):
    """The texel scale ``t`` at which the charts' boxes, each grown by ``padding`` ``p``, add up
    to ``fill`` times the area of a ``size``-square atlas: the positive root of
    ``sum((w t + p)(h t + p)) = fill size^2`` over the charts' box sizes (w, h) in ``uvs`` (n, 2)
    units, the charts being the connected components of ``indices`` (k, 3). ``size`` grows where
    the padding alone would take more than half of it."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(uvs)
    links = coo_matrix((np.ones(indices.size), (indices.ravel(), np.repeat(indices[:, 0], 3))), shape=(n, n))
    k, label = connected_components(links, directed=False)
    lo = np.full((k, 2), np.inf)
    hi = np.full((k, 2), -np.inf)
    np.minimum.at(lo, label, uvs)
    np.maximum.at(hi, label, uvs)
    w, h = (hi - lo).T
    # padding alone may not fit many charts into a small atlas: let it take at most half the room
    size = max(float(size), np.sqrt(2.0 * k * padding**2 / fill))
    a, b, c = float((w * h).sum()), padding * float((w + h).sum()), k * padding**2 - fill * size**2
    if a <= 0.0:
        raise TextureError(f"atlas: the {k} charts to pack have no area")
    return float((-b + np.sqrt(b * b - 4.0 * a * c)) / (2.0 * a))


def _generate(groups, charts, pack):
    """An ``xatlas.Atlas`` of ``groups`` (one input mesh each), charted and packed."""
    import xatlas

    atlas = xatlas.Atlas()
    for pts, sub_faces, _, _ in groups:
        atlas.add_mesh(
            np.ascontiguousarray(pts, dtype=np.float32), np.ascontiguousarray(sub_faces, dtype=np.uint32)
        )
    return _generated(atlas, charts, pack)


def _generated(atlas, charts, pack):
    """``atlas`` after ``generate``; TextureError when xatlas fails or makes more than one atlas."""
    try:
        atlas.generate(chart_options=charts, pack_options=pack)
    except Exception as exc:  # xatlas raises RuntimeError on bad meshes
        raise TextureError(f"atlas: xatlas failed: {exc}") from exc
    if atlas.atlas_count != 1:
        raise TextureError(f"atlas: xatlas made {atlas.atlas_count} atlases, expected one")
    return atlas


def _joined_meshes(atlas, groups, faces, kept):
    """xatlas's output meshes as one: ``vmapping`` (k,) into the input points, ``indices``
    (len(kept), 3) in group order, ``uvs`` (k, 2) and ``rank`` (len(kept),), which puts group
    order back into ``kept`` order (``indices[rank]``)."""
    vm, ind, uv, order = [], [], [], []
    base = 0
    for i, (_, sub_faces, ids, used) in enumerate(groups):
        vmapping, indices, uvs = atlas.get_mesh(i)
        vmapping = vmapping.astype(np.int64)
        indices = indices.astype(np.int64)
        if indices.shape != sub_faces.shape or not np.array_equal(vmapping[indices], sub_faces):
            raise TextureError("atlas: xatlas changed the face order or corners; cannot map UVs back")
        vm.append(used[vmapping])
        ind.append(indices + base)
        uv.append(uvs)
        order.append(ids)
        base += len(vmapping)
    rank = np.argsort(np.concatenate(order), kind="stable")  # back to kept order
    return np.concatenate(vm), np.concatenate(ind), np.concatenate(uv), rank


def _charted_and_packed(vertices, faces, kept, priority, other_scale, charts, pack):
    """xatlas's charts of the kept faces (two groups with ``priority``), packed once, or twice when
    the groups are packed at different scales (:func:`_repacked`). Returns the last
    ``xatlas.Atlas``, ``vmapping`` (k,) into the input points, ``indices`` (len(kept), 3) in
    ``kept`` order and ``uvs`` (k, 2) as xatlas normalized them."""
    import xatlas

    groups = _groups(vertices, faces, kept, priority)
    scales = [1.0 if priority is None or priority[ids[0]] else float(other_scale) for _, _, ids, _ in groups]
    repack = any(s != 1.0 for s in scales)
    first_pack = xatlas.PackOptions()  # repack: only the charts' shapes are kept from the first
    first_pack.resolution, first_pack.padding, first_pack.bilinear = FIRST_PACK_RESOLUTION, 1, False
    atlas = _generate(groups, charts, first_pack if repack else pack)
    vmapping, indices, uvs, rank = _joined_meshes(atlas, groups, faces, kept)
    if repack:
        atlas = _repacked(atlas, scales, pack)
        vm2, ind2, uvs = atlas.get_mesh(0)
        ind2 = ind2.astype(np.int64)
        if ind2.shape != indices.shape or not np.array_equal(vm2[ind2], indices):
            raise TextureError(
                "atlas: xatlas's packing changed the face order or corners; cannot map UVs back"
            )
        vmapping, indices = vmapping[vm2.astype(np.int64)], ind2
    return atlas, vmapping, indices[rank], uvs


def build_atlas(
    vertices: np.ndarray,
    faces: np.ndarray,
    resolution: int = 2048,
    padding: int = 8,
    skip_faces: np.ndarray | None = None,
    bilinear: bool = True,
    chart_faces: int | None = 200,
    pack_resolution: int | None = 1024,
    max_iterations: int = 0,
    priority: np.ndarray | None = None,
    other_scale: float = 1.0,
) -> Atlas:
    """Parametrize a triangle mesh with xatlas into one square atlas.

    Parameters
    ----------
    vertices : (n, 3) float
        Points (any space; front view space for the fitted character).
    faces : (m, 3) int
        Triangles indexing ``vertices``.
    resolution : int
        Target atlas size in texels, passed to xatlas's ``PackOptions.resolution`` (xatlas matches it
        approximately; the result is then scaled uniformly into [0, 1]^2).
    padding : int
        Texels between charts, ``PackOptions.padding``, at ``resolution``.
    skip_faces : (m,) bool, optional
        Faces to leave out of the parametrization (see :func:`charanim_usd.texture.meshcheck.check_mesh`'s
        ``atlas_skip``). Defaults to the zero-area faces.
    bilinear : bool
        ``PackOptions.bilinear``: leave room for bilinear filtering around charts.
    chart_faces : int or None
        Bounds each chart's area to ``chart_faces`` times the mean face area
        (``ChartOptions.max_chart_area``). xatlas's chart growing and per-chart parametrization cost
        grows faster than linearly with chart size, so bounded charts are much faster to make
        (``bench/bench_texture.py`` measures it). None: xatlas's default (unbounded).
    pack_resolution : int or None
        Resolution xatlas packs at (padding scaled to match), at most ``resolution``. Packing cost
        grows with it while the UVs, normalized to [0, 1], keep full float precision; only the
        charts' placement is on the coarser grid. None packs at ``resolution``.
    max_iterations : int
        ``ChartOptions.max_iterations``: rounds of re-seeding and re-growing the charts after the
        first growth (xatlas's default is 1). 0 keeps the first charts: less time for somewhat more
        charts at the same utilization and front fidelity (``bench/bench_texture.py`` prints both).
    priority : (m,) bool, optional
        Faces parametrized at the full texel density; the others get less texture. The two sets
        are charted as two meshes (so they never share a chart) at their true size, with the same
        chart bound, and packed again with the others' charts scaled by ``other_scale``. The
        character gives its front-facing faces priority: they show the drawing at its own
        resolution, while its back and sides show softened colours. Charting the others scaled
        down instead would let the one area bound (``chart_faces``) hold ``1 / other_scale**2``
        times more of their faces, and chart growing costs more than linearly in a chart's size.
    other_scale : float
        In (0, 1]: linear size of the non-priority faces' charts relative to priority ones.

    Returns
    -------
    Atlas

    Raises
    ------
    TextureError
        On malformed arrays, when every face is skipped, or when xatlas fails or reorders faces.
    """
    vertices, faces = _check_mesh(vertices, faces)
    m = len(faces)
    if skip_faces is None:
        skip = zero_area_faces(vertices, faces)
    else:
        skip = np.asarray(skip_faces, dtype=bool)
        if skip.shape != (m,):
            raise TextureError(f"atlas: skip_faces must have shape ({m},), got {skip.shape}")
    if resolution < 8 or padding < 0:
        raise TextureError(f"atlas: resolution must be >= 8 and padding >= 0, got {resolution}, {padding}")
    if max_iterations < 0:
        raise TextureError(f"atlas: max_iterations must be >= 0, got {max_iterations}")
    kept = np.flatnonzero(~skip)
    if len(kept) == 0:
        raise TextureError("atlas: every face has zero area; nothing to parametrize")

    # every argument is checked before the Atlas exists: destroying an Atlas right after add_mesh
    # (an exception raised in between) can hang in xatlas's TaskScheduler destructor, joining a
    # worker thread that never wakes up
    charts, pack = _options(
        vertices, faces[kept], resolution, padding, bilinear, chart_faces, pack_resolution
    )
    charts.max_iterations = int(max_iterations)
    priority = _check_priority(priority, other_scale, m)
    atlas, vmapping, indices, uvs = _charted_and_packed(
        vertices, faces, kept, priority, other_scale, charts, pack
    )

    width, height = int(atlas.width), int(atlas.height)
    # xatlas normalizes u by width and v by height; rescale uniformly so texels stay square.
    texel = uvs.astype(np.float64) * np.array([width, height], dtype=np.float64)
    scale = float(max(width, height))
    st = texel / scale
    # xatlas's v grows downwards in its image; USD's t grows upwards.
    st[:, 1] = 1.0 - st[:, 1]

    st, st_indices, vmapping = _with_skipped_faces(st, indices, vmapping, faces, skip, len(vertices))
    return Atlas(
        st=st,
        st_indices=st_indices.ravel(),
        vmapping=vmapping,
        chart_count=int(atlas.chart_count),
        width=width,
        height=height,
        skipped_faces=skip,
        gap_texels=float(pack.padding) * resolution / scale,
    )
