"""Step 7 on arrays: mesh hygiene, UV atlas, bake, front fidelity, background plate, per-mesh UVs.

:func:`texture_arrays` takes the fitted meshes in front view space, the drawing and its silhouette
and returns what the material layer authors: the atlas, the baked texture (and the values it will
hold once written), the plate, and the figures. :func:`mesh_st` expresses the atlas on one mesh's
authored polygons. No USD here: :mod:`charanim_usd.layers.material` reads the stage and writes the
layer.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from charanim_usd.core.geometry import face_normals, triangulate
from charanim_usd.core.raster import rasterize_triangles, to_pixels
from charanim_usd.errors import TextureError
from charanim_usd.texture.atlas import Atlas, build_atlas
from charanim_usd.texture.bake import SIDE, Bake, bake_texture, sample_texture
from charanim_usd.texture.meshcheck import check_mesh
from charanim_usd.texture.plate import make_plate
from charanim_usd.texture.strokes import find_strokes

__all__ = [
    "Laps",
    "FrontMesh",
    "TexturedArrays",
    "MeshST",
    "texture_arrays",
    "front_fidelity",
    "written_values",
    "mesh_st",
    "face_vertex_positions",
    "polygon_st_indices",
]

log = logging.getLogger(__name__)

#: With ``back="clean"``: linear texel density of the faces that do not face the front
#: (|n.z| <= SIDE or away: their colours are the softened back and the median-filtered side)
#: relative to the front-facing ones, whose texels show the drawing: the front gets the larger
#: share of the texture (the back's softening spans tens of texels, the side's median about ten).
OTHER_SCALE = 0.3
#: Largest chart (in mean face areas) of the front-priority atlas (:func:`_character_atlas`).
SPLIT_CHART_FACES = 100


class Laps:
    """Seconds per named phase: each call books the time since the previous one."""

    def __init__(self):
        self.timings: dict[str, float] = {}
        self.start = self.tic = time.perf_counter()

    def __call__(self, name: str) -> None:
        now = time.perf_counter()
        self.timings[name] = self.timings.get(name, 0.0) + now - self.tic
        self.tic = now

    def elapsed(self) -> float:
        """Seconds since the first phase started."""
        return time.perf_counter() - self.start

    def restart(self) -> None:
        """The next phase starts now (time since the last call is not booked)."""
        self.tic = time.perf_counter()


@dataclass(frozen=True)
class FrontMesh:
    """One fitted mesh in front view space.

    Attributes
    ----------
    name : str
        For messages and reports (the prim path).
    points : (n, 3) float64
        Points in front view space (x right, y up, z toward the viewer).
    faces : (m, 3) int
        Triangles in authored winding.
    flip : bool
        The authored winding is clockwise seen from outside in front view space (a left-handed
        orientation or a mirroring transform, not both): the bake reverses it.
    """

    name: str
    points: np.ndarray
    faces: np.ndarray
    flip: bool


@dataclass
class TexturedArrays:
    """What :func:`texture_arrays` made.

    Attributes
    ----------
    vertices : (n, 3) float64
        All meshes' points, concatenated.
    faces : (m, 3) int64
        All meshes' triangles (authored winding), indexing ``vertices``.
    tri_offsets : list of int
        Mesh i owns triangles ``tri_offsets[i]:tri_offsets[i + 1]``.
    atlas : Atlas
    bake : Bake
    front_mae : (C,) float64
        :func:`front_fidelity` of the texture as written.
    fidelity_pixels : int
    plate : (H, W, C) float32 or None
        The background plate (None without a backdrop).
    mesh_reports : dict
        Mesh name -> hygiene summary line.
    outline : Outline or None
        The drawing's outline (:func:`charanim_usd.texture.strokes.find_outline`); its strokes are
        inpainted in the baked colours and left out of the fidelity.
    """

    vertices: np.ndarray
    faces: np.ndarray
    tri_offsets: list
    atlas: Atlas
    bake: Bake
    front_mae: np.ndarray
    fidelity_pixels: int
    plate: np.ndarray | None
    mesh_reports: dict = field(default_factory=dict)
    outline: object = None


def written_values(texture: np.ndarray, fmt: str) -> np.ndarray:
    """The values a texture holds once written: clipped to [0, 1], 8-bit (``png``, ``tx``) or half."""
    if fmt in ("png", "tx"):
        return np.rint(np.clip(texture, 0, 1) * 255.0) / 255.0
    return np.clip(texture, 0, 1).astype(np.float16).astype(np.float32)


def texture_arrays(
    meshes,
    image: np.ndarray,
    mask: np.ndarray,
    pixel_to_stage: np.ndarray,
    *,
    resolution: int,
    fmt: str,
    back: str,
    padding: int,
    backdrop: bool,
    plate_method: str,
    laps: Laps,
    outline: bool | None = None,
    back_colours: np.ndarray | None = None,
) -> TexturedArrays:
    """Atlas, bake, fidelity and plate of the fitted meshes, as one mesh (occlusion between meshes counts).

    Parameters
    ----------
    meshes : sequence of FrontMesh
    image : (H, W, 3) float32
        The drawing's colours.
    mask : (H, W) bool
        The character's silhouette.
    pixel_to_stage : (3, 3) float
        The fit's row-vector map of pixel coordinates to front view (:mod:`charanim_usd.core.raster`).
    resolution, padding
        Texture size and texels between charts (:func:`charanim_usd.texture.bake.bake_texture`,
        :func:`charanim_usd.texture.atlas.build_atlas`).
    back : {"clean", "mirror", "nearest", "image"}
        Colour of surface the front does not see: ``"clean"`` the drawing at the same x-y with its
        strokes and fine interior detail inpainted (:func:`charanim_usd.texture.strokes.find_strokes`);
        ``"mirror"`` the drawing (outline removed) at the same x-y; ``"nearest"`` the nearest seen
        texel; ``"image"`` ``back_colours``. Side-facing surface takes the back's colours (``clean``:
        band-free), pulled inside the silhouette.
    fmt : {"png", "exr", "tx"}
        The texture's file format: the fidelity is measured on the values it will hold.
    backdrop : bool
        Make the plate.
    plate_method : str
        :func:`charanim_usd.texture.plate.make_plate`'s method.
    laps : Laps
        Books ``meshcheck``, ``atlas``, ``strokes``, ``bake_<phase>``, ``fidelity``, ``plate``.
    outline : bool, optional
        Remove the drawing's outline from the baked colours: None when it has one, False never.
    back_colours : (H, W, C) float, optional
        With ``back="image"``: a drawing of the back in the drawing's pixel grid
        (:func:`charanim_usd.texture.backimage.back_colours`), the colour of unseen surface.

    Returns
    -------
    TexturedArrays
    """
    offsets, tri_offsets = [0], [0]
    vs, fs, bake_fs = [], [], []
    for m in meshes:
        f = np.asarray(m.faces).astype(np.int64) + offsets[-1]
        vs.append(m.points)
        fs.append(f)
        bake_fs.append(f[:, [0, 2, 1]] if m.flip else f)
        offsets.append(offsets[-1] + len(m.points))
        tri_offsets.append(tri_offsets[-1] + len(f))
    verts = np.concatenate(vs)
    faces = np.concatenate(fs)
    bake_faces = np.concatenate(bake_fs)
    flipped = np.any(bake_faces != faces, axis=1)

    reports = {}
    skip = np.zeros(len(faces), dtype=bool)
    for i, m in enumerate(meshes):
        rep = check_mesh(vs[i], fs[i] - offsets[i], name=m.name)
        reports[m.name] = rep.summary()
        skip[tri_offsets[i] : tri_offsets[i + 1]] = rep.atlas_skip
        (log.debug if rep.clean else log.warning)("%s: %s", m.name, rep.summary())
    laps("meshcheck")

    atlas = _character_atlas(verts, faces, bake_faces, skip, resolution, padding, back)
    laps("atlas")
    st_idx = atlas.st_indices.reshape(-1, 3)
    bake_idx = np.where(flipped[:, None], st_idx[:, [0, 2, 1]], st_idx).ravel()
    strokes = find_strokes(image, mask, outline=outline)
    laps("strokes")
    bake = bake_texture(
        verts,
        bake_faces,
        atlas.st,
        bake_idx,
        strokes.front,
        mask,
        pixel_to_stage,
        resolution=resolution,
        back="nearest" if back == "nearest" else "mirror",
        unseen={"clean": strokes.back, "image": back_colours}.get(back, strokes.front),
        side=strokes.side if back in ("clean", "image") else None,
        side_inset=strokes.side_inset,
    )
    for k, v in bake.timings.items():
        laps.timings[f"bake_{k}"] = v
    laps.restart()
    written = written_values(bake.texture, fmt)
    band = strokes.outline.strokes
    removed = outline is not False and band.any()
    keep = mask & ~ndimage.binary_dilation(band, iterations=2) if removed else mask
    mae, count = front_fidelity(verts, faces, atlas.corner_st, written, image, keep, pixel_to_stage)
    laps("fidelity")
    plate = make_plate(image, mask, method=plate_method) if backdrop else None
    laps("plate")
    return TexturedArrays(
        vertices=verts,
        faces=faces,
        tri_offsets=tri_offsets,
        atlas=atlas,
        bake=bake,
        front_mae=mae,
        fidelity_pixels=count,
        plate=plate,
        mesh_reports=reports,
        outline=strokes.outline,
    )


def _character_atlas(verts, faces, bake_faces, skip, resolution, padding, back) -> Atlas:
    """The atlas of the character's triangles: with ``back="clean"`` the front-facing ones (|n.z|
    above :data:`SIDE` in the bake's winding ``bake_faces``) charted at full density and the others
    at :data:`OTHER_SCALE`, in charts of at most :data:`SPLIT_CHART_FACES` faces (the two meshes
    xatlas then packs cost as much as one with the default charts); else one mesh."""
    if back != "clean":  # the other backs show a drawing's detail: the same density
        return build_atlas(verts, faces, resolution=resolution, padding=padding, skip_faces=skip)
    normal = face_normals(verts, bake_faces)
    front_facing = normal[:, 2] > SIDE * np.linalg.norm(normal, axis=1)
    return build_atlas(
        verts,
        faces,
        resolution=resolution,
        padding=padding,
        skip_faces=skip,
        chart_faces=SPLIT_CHART_FACES,
        priority=front_facing,
        other_scale=OTHER_SCALE,
    )


def front_fidelity(
    vertices: np.ndarray,
    faces: np.ndarray,
    corner_st: np.ndarray,
    texture: np.ndarray,
    image: np.ndarray,
    mask: np.ndarray,
    pixel_to_stage: np.ndarray,
    inset: int = 2,
):
    """Front fidelity of a texture: texture at each pixel's front-most surface point vs the pixel.

    Parameters
    ----------
    vertices : (n, 3) float
        Front view space points.
    faces : (m, 3) int
    corner_st : (m, 3, 2) float
        UV of every triangle corner.
    texture : (R, R, C) float
        Row 0 at t = 1 (as :func:`charanim_usd.texture.bake.bake_texture` makes it).
    image : (H, W, C) float
    mask : (H, W) bool
    pixel_to_stage : (3, 3) float
        Row-vector map of pixel coordinates to front view (:mod:`charanim_usd.core.raster`).
    inset : int
        Pixels measured are ``inset`` pixels inside the mask (binary erosion). A mask with the
        outline band taken out measures the fidelity away from the band.

    Returns
    -------
    mae : (C,) float64
        Mean absolute error per channel.
    count : int
        Pixels measured (inside the eroded mask and covered by the mesh).
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    h, w = mask.shape
    pix = to_pixels(v[:, :2], pixel_to_stage)
    tri, x, y, bary = rasterize_triangles(pix[f], w, h)
    z = np.einsum("ij,ij->i", bary, v[f[tri], 2])
    key = y * w + x
    # per pixel, the fragment of the largest z (the first of equals): a z-buffer, then one per key
    zbuf = np.full(h * w, -np.inf)
    np.maximum.at(zbuf, key, z)
    front = np.flatnonzero(z >= zbuf[key])
    sel = front[np.unique(key[front], return_index=True)[1]]
    inner = ndimage.binary_erosion(mask, iterations=int(inset)) if inset > 0 else mask
    sel = sel[inner[y[sel], x[sel]]]
    if len(sel) == 0:
        return np.full(texture.shape[2], np.nan), 0
    st = np.einsum("ij,ijk->ik", bary[sel], np.asarray(corner_st)[tri[sel]])
    got = sample_texture(np.asarray(texture, dtype=np.float32), st)
    want = image[y[sel], x[sel], : texture.shape[2]]
    return np.abs(got.astype(np.float64) - want).mean(axis=0), int(len(sel))


# ------------------------------------------------------------------------------------------ topology


@dataclass(frozen=True)
class MeshST:
    """The atlas expressed on one mesh (:func:`mesh_st`).

    Attributes
    ----------
    st : (k, 2) float
        The UV values the mesh uses.
    indices : (F,) int64
        Index into ``st`` per authored face-vertex (``polygons``), else per fan-triangle corner.
    fvpos : (m, 3) int64
        The authored face-vertex position of every fan-triangle corner.
    polygons : bool
        The atlas can be expressed on the authored polygons; False: the mesh must be authored as
        its fan triangulation.
    """

    st: np.ndarray
    indices: np.ndarray
    fvpos: np.ndarray
    polygons: bool


def face_vertex_positions(counts: np.ndarray) -> np.ndarray:
    """(m, 3) int64: the authored face-vertex position of every fan-triangle corner of polygons ``counts``."""
    counts = np.asarray(counts, dtype=np.int64)
    return triangulate(counts, np.arange(int(counts.sum())))[0]


def polygon_st_indices(fvpos: np.ndarray, tri_idx: np.ndarray, n_fv: int):
    """Per authored face-vertex st index, or None when triangles of a polygon disagree on a corner."""
    per_fv = np.full(n_fv, -1, dtype=np.int64)
    per_fv[fvpos.ravel()] = tri_idx.ravel()
    if np.any(per_fv < 0) or not np.array_equal(per_fv[fvpos.ravel()], tri_idx.ravel()):
        return None
    return per_fv


def mesh_st(tri_st_indices: np.ndarray, st: np.ndarray, counts, topology: str, name: str) -> MeshST:
    """One mesh's UVs from the atlas.

    Parameters
    ----------
    tri_st_indices : (m, 3) int
        The atlas's st index of each of the mesh's fan-triangle corners.
    st : (k, 2) float
        The atlas's UV values.
    counts : (P,) int
        The mesh's ``faceVertexCounts``.
    topology : {"auto", "triangles"}
        ``"auto"`` keeps the polygons where every triangle of a polygon agrees on each of its
        corners; ``"triangles"`` always gives per-triangle-corner indices.
    name : str
        For messages.

    Returns
    -------
    MeshST

    Raises
    ------
    TextureError
        A triangle mesh whose triangles disagree with themselves (the atlas does not match it).
    """
    used, inv = np.unique(tri_st_indices, return_inverse=True)
    local_idx = inv.reshape(tri_st_indices.shape)
    counts = np.asarray(counts)
    fvpos = face_vertex_positions(counts)
    per_fv = None
    if topology == "auto":
        per_fv = polygon_st_indices(fvpos, local_idx, int(counts.sum()))
        if per_fv is None and np.all(counts == 3):
            raise TextureError(f"{name}: atlas indices do not match the triangle corners")
    if per_fv is None:
        return MeshST(st=st[used], indices=local_idx.ravel(), fvpos=fvpos, polygons=False)
    return MeshST(st=st[used], indices=per_fv, fvpos=fvpos, polygons=True)
