"""Mesh hygiene before the atlas and the bake, with pymeshlab (MeshLab's topology filters).

What breaks UV atlases and bakes: zero-area faces (no UV area, NaN normals), duplicate vertices
(coincident points that split the surface into cracks and extra charts), non-manifold edges and
vertices (xatlas must cut them into separate charts; depth tests see fins), unreferenced points.
Skinning depends on the point count and order, so nothing here merges or removes points: the only
repair is to leave zero-area faces out of the atlas input (``MeshReport.atlas_skip``, accepted by
:func:`charanim_usd.texture.atlas.build_atlas`), where they would only make degenerate UV triangles;
they keep their place in the mesh's topology. Everything else is reported.
"""

from __future__ import annotations

import sys
import threading
from dataclasses import dataclass, field

import numpy as np

from charanim_usd.errors import TextureError
from charanim_usd.texture.atlas import zero_area_faces

__all__ = ["MeshReport", "check_mesh", "import_pymeshlab"]


@dataclass(frozen=True)
class MeshReport:
    """Counts of defects of a triangle mesh.

    Attributes
    ----------
    points, faces : int
        Sizes of the mesh.
    duplicate_vertices : int
        Points that exactly coincide with an earlier point (a group of k coincident points counts k-1).
    zero_area_faces : int
        Faces of zero area (repeated corner or collinear corners).
    non_manifold_edges : int
        Undirected edges shared by more than two faces (counted directly: pymeshlab's
        ``non_two_manifold_edges`` counts face-edge incidences of such edges, e.g. 4 for one edge
        with 4 faces but 1 for one with 3).
    faces_on_non_manifold_edges : int
        Faces selected by pymeshlab's ``compute_selection_by_non_manifold_edges_per_face``.
    non_manifold_vertices : int
        Vertices whose incident faces do not form one fan (pymeshlab
        ``compute_selection_by_non_manifold_per_vertex``).
    boundary_edges : int
    unreferenced_vertices : int
        Points no face uses.
    connected_components : int
    atlas_skip : (m,) bool
        The repair: faces to leave out of the atlas (the zero-area ones).
    """

    points: int
    faces: int
    duplicate_vertices: int
    zero_area_faces: int
    non_manifold_edges: int
    faces_on_non_manifold_edges: int
    non_manifold_vertices: int
    boundary_edges: int
    unreferenced_vertices: int
    connected_components: int
    atlas_skip: np.ndarray = field(repr=False)

    @property
    def clean(self) -> bool:
        """True when no defect was found (boundaries and several components are not defects)."""
        return not (
            self.duplicate_vertices
            or self.zero_area_faces
            or self.non_manifold_edges
            or self.non_manifold_vertices
            or self.unreferenced_vertices
        )

    def summary(self) -> str:
        """One line for logs and CLI output."""
        return (
            f"{self.points} points, {self.faces} faces: {self.duplicate_vertices} duplicate vertices, "
            f"{self.zero_area_faces} zero-area faces (left out of the atlas), "
            f"{self.non_manifold_edges} non-manifold edges, {self.non_manifold_vertices} "
            f"non-manifold vertices, {self.unreferenced_vertices} unreferenced points, "
            f"{self.boundary_edges} boundary edges, {self.connected_components} components"
        )


def edge_face_counts(faces: np.ndarray, n_points: int) -> np.ndarray:
    """Faces on each undirected edge of a triangle mesh.

    Parameters
    ----------
    faces : (m, 3) int
    n_points : int

    Returns
    -------
    (E,) int64
        For every distinct undirected edge (edges of a repeated corner dropped), how many faces use
        it; a face that lists one edge twice (a degenerate face) counts once.
    """
    f = np.asarray(faces, dtype=np.int64)
    a = f[:, [0, 1, 2]]
    b = f[:, [1, 2, 0]]
    key = np.minimum(a, b) * np.int64(n_points) + np.maximum(a, b)  # (m, 3), int64 keys
    key[a == b] = -1
    key[:, 1] = np.where(key[:, 1] == key[:, 0], -1, key[:, 1])
    key[:, 2] = np.where((key[:, 2] == key[:, 0]) | (key[:, 2] == key[:, 1]), -1, key[:, 2])
    key = key.ravel()
    _, count = np.unique(key[key >= 0], return_counts=True)
    return count


_IMPORT_LOCK = threading.Lock()


def import_pymeshlab():
    """Import pymeshlab, from a thread that lives as long as the process.

    pymeshlab's first import loads MeshLab's plugins as Qt objects owned by the importing thread's
    Qt thread data. When that thread ends before the process (a worker thread, a Dask executor
    thread), Qt frees that data while the plugins still point at it; their destruction at exit then
    writes into freed memory and glibc aborts the interpreter's exit with
    ``malloc_consolidate(): unaligned fastbin chunk detected`` (exit code 134). So the first import
    happens on the main thread, or else on a daemon thread that imports it and then waits forever
    (it never ends, so its Qt thread data is never freed). Later imports are the cached module.

    Returns
    -------
    module
        ``pymeshlab``.
    """
    if "pymeshlab" in sys.modules:
        return sys.modules["pymeshlab"]
    with _IMPORT_LOCK:
        if "pymeshlab" not in sys.modules:
            if threading.current_thread() is threading.main_thread():
                import pymeshlab  # noqa: F401
            else:
                done = threading.Event()
                failure = []

                def keeper():
                    try:
                        import pymeshlab  # noqa: F401
                    except BaseException as exc:  # re-raised in the caller's thread
                        failure.append(exc)
                    done.set()
                    threading.Event().wait()  # never set: the thread stays until the process exits

                threading.Thread(target=keeper, name="charanim-pymeshlab", daemon=True).start()
                done.wait()
                if failure:
                    raise failure[0]
    return sys.modules["pymeshlab"]


def _check_pymeshlab(v: np.ndarray, f: np.ndarray):
    """(faces_on_non_manifold_edges, non_manifold_vertices, boundary_edges, unreferenced,
    components, non_manifold_edges): pymeshlab's topology filters, edges counted directly."""
    pymeshlab = import_pymeshlab()

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=v, face_matrix=f.astype(np.int32)))
    topo = ms.get_topological_measures()
    ms.compute_selection_by_non_manifold_edges_per_face()
    nm_faces = int(ms.current_mesh().selected_face_number())
    ms.set_selection_none()
    ms.compute_selection_by_non_manifold_per_vertex()
    nm_vertices = int(ms.current_mesh().selected_vertex_number())
    edge_count = edge_face_counts(f, len(v))
    return (
        nm_faces,
        nm_vertices,
        int(topo["boundary_edges"]),
        int(topo["unreferenced_vertices"]),
        int(topo["connected_components_number"]),
        int((edge_count > 2).sum()),
    )


def check_mesh(vertices: np.ndarray, faces: np.ndarray, name: str = "mesh") -> MeshReport:
    """Report the defects of a triangle mesh that break atlases and bakes.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int
    name : str
        Named in error messages (e.g. the mesh's prim path).

    Returns
    -------
    MeshReport

    Raises
    ------
    TextureError
        Malformed arrays (wrong shape, indices out of range, non-finite points).

    Notes
    -----
    Duplicate points by one lexicographic sort; edges counted on int64 keys
    ``min * n + max`` with a 1-D ``np.unique`` (much cheaper than a row-wise ``np.unique(axis=0)``);
    the rest from pymeshlab.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise TextureError(f"{name}: need vertices (n, 3) and faces (m, 3), got {v.shape} and {f.shape}")
    if not np.issubdtype(f.dtype, np.integer) or f.min() < 0 or f.max() >= len(v):
        raise TextureError(f"{name}: face indices must be integers in [0, {len(v)})")
    if not np.isfinite(v).all():
        raise TextureError(f"{name}: points contain NaN or infinity")
    f = f.astype(np.int64)

    order = np.lexsort(v.T[::-1])
    sv = v[order]
    duplicates = int(np.all(sv[1:] == sv[:-1], axis=1).sum())
    skip = zero_area_faces(v, f)
    nm_faces, nm_vertices, boundary, unreferenced, components, nm_edges = _check_pymeshlab(v, f)
    return MeshReport(
        points=len(v),
        faces=len(f),
        duplicate_vertices=duplicates,
        zero_area_faces=int(skip.sum()),
        non_manifold_edges=nm_edges,
        faces_on_non_manifold_edges=nm_faces,
        non_manifold_vertices=nm_vertices,
        boundary_edges=boundary,
        unreferenced_vertices=unreferenced,
        connected_components=components,
        atlas_skip=skip,
    )
