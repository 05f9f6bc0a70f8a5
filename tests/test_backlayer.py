"""The back sheet of a deformed front view follows its front sheet (charanim_usd.fit.backlayer)."""

from __future__ import annotations

import numpy as np

from charanim_usd.core.geometry import triangle_signed_areas
from charanim_usd.fit.backlayer import (
    BACK_FACING,
    coarse_overlap,
    follow_front,
    follow_front_kept,
    front_surface_in_front,
)
from test_silhouette import uv_sphere as unit_sphere


def uv_sphere(nu=40, nv=21, radii=(1.0, 1.0, 1.0), centre=(0.0, 0.0, 0.0)):
    """A closed UV sphere (points (n, 3), faces (m, 3)) wound outwards: its triangles facing +z have
    positive signed area in x-y."""
    pts, F = unit_sphere(nu, nv)
    pts = pts * np.asarray(radii) + np.asarray(centre)
    # outward winding: the 3D normal points away from the centre
    tri = pts[F]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    outward = np.einsum("ij,ij->i", normal, tri.mean(axis=1) - np.asarray(centre)) > 0
    F[~outward] = F[~outward][:, ::-1]
    return pts, F


def _sheets(points, faces):
    s = triangle_signed_areas(points[:, :2], faces)
    front = s > 1e-6 * np.abs(s).max()
    on_front = np.zeros(len(points), dtype=bool)
    on_front[faces[front].ravel()] = True
    return front, s < -1e-6 * np.abs(s).max(), on_front


def test_back_sheet_takes_the_front_sheets_affine_map():
    pts, F = uv_sphere(radii=(0.6, 1.0, 0.4))
    front, back, on_front = _sheets(pts, F)
    A = np.array([[1.3, 0.2], [-0.1, 0.7]])
    t = np.array([0.25, -0.4])
    xy = pts[:, :2] @ A + t
    rng = np.random.default_rng(3)
    scrambled = xy.copy()
    scrambled[~on_front] += rng.normal(scale=0.3, size=(np.count_nonzero(~on_front), 2))
    assert (triangle_signed_areas(scrambled, F)[back] > 0).sum() > 50  # the back sheet is folded
    out, moved = follow_front(pts, scrambled, F, np.zeros(0, dtype=np.int64))
    # the front sheet and everything on it is not touched
    np.testing.assert_array_equal(out[on_front], scrambled[on_front])
    # every vertex of the back sheet (all its triangles facing away by more than BACK_FACING) has
    # the front surface in front of it and gets the affine map exactly
    tri = pts[F]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nz = normal[:, 2] / np.linalg.norm(normal, axis=1)
    rim = np.zeros(len(pts), dtype=bool)
    rim[F[nz >= -BACK_FACING].ravel()] = True
    assert set(moved.tolist()) == set(np.flatnonzero(~rim).tolist())
    assert len(moved) > 0.8 * np.count_nonzero(~on_front)
    np.testing.assert_allclose(out[moved], xy[moved], atol=1e-12)
    # so no triangle of the back sheet is turned over (their signed areas keep the rest sign)
    sheet = np.all(np.isin(F, moved), axis=1)
    assert sheet.sum() > 0.7 * back.sum()
    assert np.all(triangle_signed_areas(out, F)[sheet] < 0)


def test_a_part_in_front_does_not_carry_the_back_behind_it():
    # a small sphere in front of a big one, overlapping it in the front view (an arm before a torso)
    big, fb = uv_sphere(radii=(1.0, 1.0, 0.5))
    small, fs = uv_sphere(radii=(0.3, 0.3, 0.3), centre=(0.2, 0.1, 1.2))
    pts = np.vstack([big, small])
    F = np.vstack([fb, fs + len(big)])
    is_small = np.r_[np.zeros(len(big), bool), np.ones(len(small), bool)]
    _, _, on_front = _sheets(pts, F)
    # the front of the big sphere stays, the small one's front moves by a translation
    shift = np.array([0.5, -0.2])
    xy = pts[:, :2] + np.where(is_small[:, None], shift, 0.0)
    scrambled = xy.copy()
    scrambled[~on_front] = 0.0
    out, moved = follow_front(pts, scrambled, F, np.zeros(0, dtype=np.int64))
    np.testing.assert_allclose(out[moved], xy[moved], atol=1e-12)
    behind = ~is_small & ~on_front & (np.linalg.norm(pts[:, :2] - [0.2, 0.1], axis=1) < 0.25)
    assert behind.sum() >= 5 and np.all(np.isin(np.flatnonzero(behind), moved))
    np.testing.assert_allclose(out[behind], pts[behind, :2], atol=1e-12)  # the big sphere's own front


def test_hits_are_the_nearest_front_triangle_above():
    # two parallel front-facing triangles above a point: the nearer one (in +z) is hit, with its
    # barycentric coordinates; a point outside every triangle gets none
    pts = np.array(
        [
            [0, 0, 1.0],
            [2, 0, 1.0],
            [0, 2, 1.0],
            [0, 0, 3.0],
            [2, 0, 3.0],
            [0, 2, 3.0],
            [0.5, 0.5, 0.0],
            [3, 3, 0.0],
        ]
    )
    faces = np.array([[0, 1, 2], [3, 4, 5]])
    face, bary = front_surface_in_front(pts, faces, np.array([6, 7]), np.array([0, 1]))
    assert face.tolist() == [0, -1]
    np.testing.assert_allclose(bary[0], [0.5, 0.25, 0.25])
    np.testing.assert_array_equal(bary[1], 0.0)


def test_kept_only_when_the_score_does_not_drop():
    pts, F = uv_sphere(radii=(0.6, 1.0, 0.4))
    xy = pts[:, :2] * [1.2, 0.9]
    _, sheet = follow_front(pts, xy, F, np.zeros(0, dtype=np.int64))
    scrambled = xy.copy()
    scrambled[sheet] += 0.2
    calls = []

    def score(p):  # how far the back sheet is from where the front sheet's map takes it (negated)
        calls.append(1)
        return -float(np.abs(p - xy).sum())

    out, moved = follow_front_kept(pts, scrambled, F, np.zeros(0, dtype=np.int64), score)
    assert moved > 0 and np.abs(out - xy).sum() < 1e-9 and len(calls) == 2
    out, moved = follow_front_kept(pts, scrambled, F, np.zeros(0, dtype=np.int64), lambda p: -score(p))
    assert moved == 0
    np.testing.assert_array_equal(out, scrambled)


def test_coarse_overlap_is_the_fits_iou_on_a_coarser_grid():
    from charanim_usd.fit.pipeline import projection_coverage

    pts, F = uv_sphere(radii=(0.6, 1.0, 0.4))
    mask = np.zeros((400, 300), dtype=bool)
    mask[60:340, 90:230] = True  # a box: the sphere's disc (radii 0.6 x 1.0 at 150 px a unit) overlaps it
    pixel_to_stage = np.array([[1 / 150, 0, 0], [0, -1 / 150, 0], [-1.0, 400 / 300, 1]])
    xy = pts[:, :2]
    full = projection_coverage(xy, F, mask, pixel_to_stage)[0]
    assert 0.5 < full < 0.95
    assert coarse_overlap(mask, pixel_to_stage, F, rows=400)(xy) == full  # every pixel: the same figure
    assert abs(coarse_overlap(mask, pixel_to_stage, F, rows=100)(xy) - full) < 0.02
