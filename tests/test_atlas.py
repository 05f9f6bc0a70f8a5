"""UV atlas: xatlas keeps face order, the face-varying st maps back to the input points."""

from __future__ import annotations

import numpy as np
import pymeshlab
import pytest

from charanim_usd.core.geometry import face_normals
from charanim_usd.errors import TextureError
from charanim_usd.texture.atlas import build_atlas, zero_area_faces


def sphere(subdiv=3):
    ms = pymeshlab.MeshSet()
    ms.create_sphere(subdiv=subdiv)
    m = ms.current_mesh()
    return m.vertex_matrix().copy(), m.face_matrix().astype(np.int64)


def test_xatlas_face_order_and_vmapping():
    import xatlas

    v, f = sphere()
    vm, ind, _ = xatlas.parametrize(v.astype(np.float32), f.astype(np.uint32))
    assert ind.shape == f.shape
    np.testing.assert_array_equal(vm[ind], f)


def test_atlas_is_face_varying_on_the_same_points():
    v, f = sphere()
    a = build_atlas(v, f, resolution=256, padding=2)
    assert a.st_indices.shape == (3 * len(f),)
    # Each corner's st value belongs to the corner's own input point.
    np.testing.assert_array_equal(a.vmapping[a.st_indices], f.ravel())
    # Seams split points: more st values than points, and every point has one.
    assert len(a.st) > len(v)
    assert set(np.unique(a.vmapping)) == set(range(len(v)))
    assert a.st.min() >= 0.0 and a.st.max() <= 1.0
    # Uniform scale: the longer side of xatlas's atlas spans [0, 1].
    span = a.st.max(0) - a.st.min(0)
    assert span.max() > 0.97
    # Charts do not overlap: the UV areas add up to no more than the unit square.
    uv = a.corner_st
    e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    signed = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    area = 0.5 * np.abs(signed)
    assert 0.3 < area.sum() <= 1.0
    # No triangle collapses in UV space (xatlas may mirror whole charts, so the sign is free).
    assert (np.abs(signed) > 1e-9).all()


def test_zero_area_faces_are_skipped_and_reuse_a_corner():
    v, f = sphere(2)
    f2 = np.vstack([f, [[0, 0, 1]], [[3, 4, 3]]])
    skip = zero_area_faces(v, f2)
    np.testing.assert_array_equal(np.flatnonzero(skip), [len(f), len(f) + 1])
    a = build_atlas(v, f2, resolution=128)
    np.testing.assert_array_equal(a.skipped_faces, skip)
    np.testing.assert_array_equal(a.vmapping[a.st_indices], f2.ravel())


def test_bad_input_raises():
    v, f = sphere(1)
    with pytest.raises(TextureError, match="face indices"):
        build_atlas(v, f + len(v))
    with pytest.raises(TextureError, match=r"\(n, 3\)"):
        build_atlas(v[:, :2], f)
    with pytest.raises(TextureError, match="zero area"):
        build_atlas(v, np.array([[0, 0, 1]]))


# --- mesh hygiene (fit/meshcheck.py) feeding the atlas ---------------------------------------------

from charanim_usd.texture.meshcheck import check_mesh  # noqa: E402


def test_meshcheck_clean_sphere():
    v, f = sphere(2)
    rep = check_mesh(v, f)
    assert rep.clean
    assert (rep.points, rep.faces, rep.boundary_edges, rep.connected_components) == (len(v), len(f), 0, 1)


def test_meshcheck_counts_each_defect_and_keeps_points():
    v, f = sphere(2)
    n = len(v)
    # A duplicate of point 0 (used by a new face), a fin on edge (f0[0], f0[1]) to a new point,
    # two zero-area faces on three collinear points of their own, and one unreferenced point.
    a, b = f[0, 0], f[0, 1]
    extra = np.array(
        [v[0], [3.0, 3.0, 3.0], [5.0, 5.0, 5.0], [6.0, 6.0, 6.0], [7.0, 7.0, 7.0], [9.0, 9.0, 9.0]]
    )
    v2 = np.vstack([v, extra])
    dup, fin_tip, c1, c2, c3 = n, n + 1, n + 2, n + 3, n + 4
    f2 = np.vstack([f, [[a, b, fin_tip]], [[dup, b, fin_tip]], [[c1, c2, c3]], [[c1, c3, c3]]])
    rep = check_mesh(v2, f2)
    assert rep.points == len(v2) and rep.faces == len(f2)
    assert rep.duplicate_vertices == 1
    assert rep.zero_area_faces == 2
    np.testing.assert_array_equal(np.flatnonzero(rep.atlas_skip), [len(f) + 2, len(f) + 3])
    assert rep.non_manifold_edges == 1  # edge (a, b) now has three faces
    assert rep.faces_on_non_manifold_edges >= 3
    assert rep.unreferenced_vertices == 1
    assert not rep.clean and "2 zero-area faces" in rep.summary()
    # The repair feeds the atlas and leaves the point count alone.
    atlas = build_atlas(v2, f2, resolution=128, skip_faces=rep.atlas_skip)
    np.testing.assert_array_equal(atlas.skipped_faces, rep.atlas_skip)
    assert atlas.st_indices.shape == (3 * len(f2),)


def test_meshcheck_non_manifold_vertex():
    # Two triangles sharing only vertex 0: a bow-tie.
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [-1, 0, 0], [-1, -1, 0]], float)
    f = np.array([[0, 1, 2], [0, 3, 4]])
    rep = check_mesh(v, f)
    assert rep.non_manifold_vertices == 1
    assert rep.non_manifold_edges == 0 and rep.boundary_edges == 6


def test_meshcheck_bad_input():
    with pytest.raises(TextureError, match="body: face indices"):
        check_mesh(np.zeros((3, 3)), np.array([[0, 1, 3]]), name="body")
    with pytest.raises(TextureError, match="NaN"):
        check_mesh(np.full((3, 3), np.nan), np.array([[0, 1, 2]]))


def test_edge_face_counts_hand_case():
    from charanim_usd.texture.meshcheck import edge_face_counts

    # two triangles on edge (1, 2), a third on it too (a fin), and a degenerate face (3, 3, 4)
    # listing edge (3, 4) twice: counted once
    f = np.array([[0, 1, 2], [2, 1, 3], [1, 2, 4], [3, 3, 4]])
    counts = edge_face_counts(f, 5)
    # edges: 01 02 12 13 23 14 24 34
    assert sorted(counts.tolist()) == sorted([1, 1, 3, 1, 1, 1, 1, 1])
    assert counts.sum() == 10


def test_meshcheck_agrees_with_row_unique_edge_count():
    v, f = sphere(3)
    rng = np.random.default_rng(5)
    f2 = np.vstack([f, f[rng.choice(len(f), 7)][:, [1, 0, 2]]])  # 7 doubled faces: edges with 4 faces
    rep = check_mesh(v, f2)
    edges = np.sort(f2[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, count = np.unique(edges, axis=0, return_counts=True)
    assert rep.non_manifold_edges == int((count > 2).sum()) > 0


def _uv_areas(a):
    uv = a.corner_st
    e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    return 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def _assert_disjoint_charts(a, f, res=256):
    """No texel is covered by two charts' triangles, and the charts are the st components."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from charanim_usd.core.raster import rasterize_triangles

    # faces of one chart share st values (seams split them): connected components over st indices
    idx = a.st_indices.reshape(-1, 3)
    rows = np.repeat(np.arange(len(f)), 3)
    g = coo_matrix((np.ones(rows.size), (rows, len(f) + idx.ravel())), shape=(len(f) + len(a.st),) * 2)
    _, label = connected_components(g, directed=False)
    chart_of = label[: len(f)]
    uv = a.corner_st
    xy = np.stack([uv[..., 0] * res, (1 - uv[..., 1]) * res], -1)
    t, x, y, bary = rasterize_triangles(xy, res, res)
    interior = bary.min(axis=1) > 1e-3  # not on a shared edge
    key = y[interior] * res + x[interior]
    pairs = np.unique(np.c_[key, chart_of[t[interior]]], axis=0)
    assert len(np.unique(pairs[:, 0])) == len(pairs)  # one chart per texel
    assert len(np.unique(chart_of)) == a.chart_count
    return chart_of


@pytest.mark.parametrize("iterations", [0, 1])
def test_chart_iterations_give_valid_atlases(iterations):
    v, f = sphere(3)
    a = build_atlas(v, f, resolution=256, padding=2, max_iterations=iterations)
    np.testing.assert_array_equal(a.vmapping[a.st_indices], f.ravel())
    area = _uv_areas(a)
    assert 0.3 < area.sum() <= 1.0 and (area > 1e-9).all()
    _assert_disjoint_charts(a, f)


@pytest.mark.parametrize("other_scale", [0.4, 0.7])
def test_priority_faces_get_the_texel_density_and_the_others_their_scale(other_scale):
    v, f = sphere(3)
    front = face_normals(v, f)[:, 2] > 0
    a = build_atlas(v, f, resolution=512, padding=2, priority=front, other_scale=other_scale)
    np.testing.assert_array_equal(a.vmapping[a.st_indices], f.ravel())
    chart_of = _assert_disjoint_charts(a, f, res=512)
    assert not np.intersect1d(chart_of[front], chart_of[~front]).size  # never one chart for both
    # texel density: uv area per surface area, the others' at other_scale**2 of the priority's
    density = _uv_areas(a) / (0.5 * np.linalg.norm(face_normals(v, f), axis=1))
    ratio = np.median(density[~front]) / np.median(density[front])
    assert ratio == pytest.approx(other_scale**2, rel=0.1)
    # each chart is the same shape as its faces: per-chart density spread stays small
    assert np.percentile(density[front], 95) / np.percentile(density[front], 5) < 3.0


def test_max_iterations_must_be_non_negative():
    v, f = sphere(1)
    with pytest.raises(TextureError, match="max_iterations"):
        build_atlas(v, f, max_iterations=-1)


def test_priority_atlas_with_more_padding_than_room_is_still_one_atlas():
    # 2 texels of padding per side at 32 texels cannot hold a sphere's charts: the atlas grows
    v, f = sphere(3)
    front = face_normals(v, f)[:, 2] > 0
    a = build_atlas(v, f, resolution=32, padding=4, priority=front, other_scale=0.5, chart_faces=4)
    np.testing.assert_array_equal(a.vmapping[a.st_indices], f.ravel())
    assert a.chart_count > 100 and 0.0 < a.gap_texels < 4
    _assert_disjoint_charts(a, f, res=1024)
