"""UV atlas: xatlas keeps face order, the face-varying st maps back to the input points."""

from __future__ import annotations

import numpy as np
import pymeshlab
import pytest

from charanim_usd.errors import TextureError
from charanim_usd.fit.atlas import build_atlas, zero_area_faces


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

from charanim_usd.fit.meshcheck import check_mesh  # noqa: E402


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
    extra = np.array([v[0], [3.0, 3.0, 3.0], [5.0, 5.0, 5.0], [6.0, 6.0, 6.0], [7.0, 7.0, 7.0],
                      [9.0, 9.0, 9.0]])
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
