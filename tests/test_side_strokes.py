"""Sides and extremities: faint part-separating strokes removed with the outline, the side colour
blended in by facing, the front charted at more texels than the back, and the fine-detail measure
of the feet and hands seen around the character."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from charanim_usd.checks.views import extremity_detail
from charanim_usd.layers.view_stage import extremity_joints, read_view_stage
from charanim_usd.texture.atlas import build_atlas
from charanim_usd.texture.bake import SIDE_HIGH, SIDE_LOW, bake_texture, side_weight
from charanim_usd.texture.strokes import INK_TOLERANCE, find_outline
from test_layer_material import H, M, W, cube_sphere, ellipse_mask

PAPER = np.float32([0.95, 0.95, 0.93])
INK = np.float32([0.20, 0.25, 0.55])


def pencil_drawing():
    """Paper-white ellipse, a 2 px ink ring, a faint line across it (a third of the way from the
    paper to the ink: beyond the ink tolerance) joined to the ring, and an ink eye far from both."""
    mask = ellipse_mask()
    yy, xx = np.mgrid[0:H, 0:W]
    img = np.ones((H, W, 3), np.float32)
    img[mask] = PAPER
    faint = PAPER + 0.6 * (INK - PAPER)
    line = mask & (np.abs(yy - 120) <= 1)
    img[line] = faint
    eye = (xx - 100) ** 2 + (yy - 70) ** 2 <= 16
    img[eye] = INK
    depth = ndimage.distance_transform_edt(mask)
    img[mask & (depth <= 2)] = INK
    return img, mask, line, eye, faint


def test_faint_line_joined_to_the_outline_is_a_stroke_the_eye_is_not():
    img, mask, line, eye, faint = pencil_drawing()
    assert np.linalg.norm(faint - INK) > INK_TOLERANCE  # the plain ink test misses the line
    found = find_outline(img, mask)
    assert found.present
    assert found.strokes[line].mean() > 0.99
    assert not found.strokes[eye].any()


def test_a_large_faint_patch_is_not_a_stroke():
    img, mask, _, _, faint = pencil_drawing()
    yy, xx = np.mgrid[0:H, 0:W]
    patch = mask & (np.abs(yy - 170) <= 15) & (np.abs(xx - 100) <= 30)
    img[patch] = faint  # a faint-coloured region touching the line-free interior, not a line
    img[
        mask
        & (np.abs(yy - 170) <= 15)
        & (np.abs(xx - 100) <= 30)
        & (ndimage.distance_transform_edt(mask) <= 2)
    ] = INK
    found = find_outline(img, mask)
    core = ndimage.binary_erosion(patch, iterations=4)
    assert found.strokes[core].mean() < 0.05


def test_side_weight_hand_computed():
    def tri(nz):  # a triangle whose unit normal has z = nz (tilted about x)
        ny = np.sqrt(1 - nz**2)
        u = np.array([1.0, 0.0, 0.0])
        v = np.cross(np.array([0.0, ny, nz]), u)  # in the plane, perpendicular to u
        return np.array([[0, 0, 0], u, v])

    mid = 0.5 * (SIDE_LOW + SIDE_HIGH)
    corners = np.stack([tri(0.05), tri(-0.1), tri(mid), tri(SIDE_HIGH + 0.05), tri(0.9)])
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    assert np.allclose(
        normal[:, 2] / np.linalg.norm(normal, axis=1), [0.05, -0.1, mid, SIDE_HIGH + 0.05, 0.9]
    )
    assert np.allclose(side_weight(corners), [1.0, 1.0, 0.5, 0.0, 0.0], atol=1e-6)


def _density(atlas, pts, faces):
    """Per face: texture length per unit of surface length (sqrt of the area ratio)."""
    st = atlas.st[atlas.st_indices].reshape(-1, 3, 2)
    a, b = st[:, 1] - st[:, 0], st[:, 2] - st[:, 0]
    uv = 0.5 * np.abs(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
    c = pts[faces]
    area = 0.5 * np.linalg.norm(np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]), axis=1)
    return np.sqrt(uv / area)


def test_priority_faces_get_the_given_density_ratio():
    pts, polys = cube_sphere()
    faces = np.concatenate([polys[:, [0, 1, 2]], polys[:, [0, 2, 3]]])
    front = pts[faces].mean(axis=1)[:, 2] > 0
    atlas = build_atlas(pts, faces, resolution=512, padding=2, priority=front, other_scale=0.5)
    assert np.array_equal(atlas.vmapping[atlas.st_indices], faces.ravel())
    d = _density(atlas, pts, faces)
    ratio = np.median(d[front]) / np.median(d[~front])
    assert ratio == pytest.approx(2.0, rel=0.1), ratio
    plain = _density(build_atlas(pts, faces, resolution=512, padding=2), pts, faces)
    # the front's share of the texture rises from 1/2 to 1/1.25: sqrt(1.6) = 1.26 times the density
    # at equal packing
    assert np.median(d[front]) > 1.1 * np.median(plain[front])


def test_extremity_detail_flat_and_torn():
    pts, polys = cube_sphere()
    faces = np.concatenate([polys[:, [0, 1, 2]], polys[:, [0, 2, 3]]])
    mask = ellipse_mask()
    yy = np.mgrid[0:H, 0:W][0]
    drawing = np.where((yy // 12 % 2 == 0)[..., None], [0.9, 0.2, 0.2], [0.95, 0.95, 0.95]).astype(np.float32)
    atlas = build_atlas(pts, faces, resolution=256, padding=2)
    corners = pts[faces]
    corner_st = atlas.st[atlas.st_indices].reshape(-1, 3, 2)
    part = corners.mean(axis=1)[:, 1] < np.median(corners[..., 1])  # the lower half
    flat = np.full((256, 256, 3), 0.5, np.float32)
    got = extremity_detail(corners, corner_st, flat, drawing, M, part)
    assert got["drawing"] > 0.01  # the stripes' edges are the drawing's detail
    assert got["ratio"] == pytest.approx(0.0, abs=1e-9)
    torn = (
        np.random.default_rng(0).random((256, 256, 3)).astype(np.float32)
    )  # unrelated colours texel by texel
    assert extremity_detail(corners, corner_st, torn, drawing, M, part)["ratio"] > 1.5
    baked = bake_texture(pts, faces, atlas.st, atlas.st_indices, drawing, mask, M, resolution=256).texture
    assert extremity_detail(corners, corner_st, baked, drawing, M, part)["ratio"] < 1.5


def test_extremity_joints_below_feet_and_hands():
    names = ["Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "Spine", "LeftArm", "LeftForeArm"]
    names += ["LeftHand", "LeftHandIndex1", "Head"]
    parents = [-1, 0, 1, 2, 3, 0, 5, 6, 7, 8, 5]
    flags = extremity_joints(names, parents, np.zeros((len(names), 3)))
    assert [names[i] for i in np.flatnonzero(flags["feet"])] == ["LeftFoot", "LeftToeBase"]
    assert [names[i] for i in np.flatnonzero(flags["hands"])] == ["LeftHand", "LeftHandIndex1"]


def test_a_region_darker_than_the_ink_is_not_a_stroke():
    img, mask, _, _, _ = pencil_drawing()
    yy, xx = np.mgrid[0:H, 0:W]
    hair = mask & (yy < 60)  # a dark region (hair, shoes) running up to the outline, darker than the ink
    img[hair] = INK * 0.5
    img[mask & (ndimage.distance_transform_edt(mask) <= 2)] = INK
    found = find_outline(img, mask)
    core = ndimage.binary_erosion(hair, iterations=6)
    assert core.sum() > 100
    assert found.strokes[core].mean() < 0.05


def test_run_takes_a_drawing_of_the_back(tmp_path):
    """``charanim run --back-image FILE``: the drawing given as its own back puts the drawing's
    fine detail on the back (it is seen from behind: the same detail at the mirrored position)
    where the default back has none; a missing back drawing fails before the fit, naming it."""
    from pathlib import Path

    from charanim_usd.checks.views import view_quality
    from charanim_usd.cli import main

    samples = Path(__file__).resolve().parents[1] / "sample_stages"
    args = [
        str(samples / "template_humanoid.usda"),
        str(samples / "character.png"),
        str(samples / "walk.bvh"),
    ]
    quick = ["--no-preview", "--verify-frames", "2", "--range", "0:4", "--resolution", "512", "-q"]
    missing = tmp_path / "nope.png"
    assert main(["run", *args, "-o", str(tmp_path / "x"), "--back-image", str(missing), *quick]) == 1
    assert not (tmp_path / "x").exists()
    out = tmp_path / "run"
    assert main(["run", *args, "-o", str(out), "--back-image", str(samples / "character.png"), *quick]) == 0
    vs = read_view_stage(out / "character.usda")
    q = view_quality(vs.corners, vs.corner_st, vs.texture, vs.drawing, vs.mask, vs.pixel_to_stage, [0, 0, 0])
    mirrored = vs.drawing[:, ::-1]  # seen from behind, the back drawing's left is the front's right
    qm = view_quality(
        vs.corners, vs.corner_st, vs.texture, mirrored, vs.mask[:, ::-1], vs.pixel_to_stage, [0, 0, 0]
    )
    assert q.back_pixels > 1000
    # the default back's correlation is about 0.04 (bench/bench_views.py). The figure here moves
    # with the fold repair's result at the chin, which a change of 0.1% of the feet's warp moves
    # by 2% of the height: 0.19-0.51 over such changes at 2048, the back looking the same
    assert max(q.back_detail_correlation, qm.back_detail_correlation) > 0.15, (
        q.back_detail_correlation,
        qm.back_detail_correlation,
    )
