"""charanim preview of a stage with a Skeleton and no mesh (``bvh2usd`` output): bones drawn as sticks.

The sticks are checked against UsdSkel itself: every stick's tip is its child joint and its base its
parent joint at every frame (``SkeletonQuery.ComputeJointWorldTransforms``), and the rendered tiles
cover the projection of the skeleton.
"""

from __future__ import annotations

import numpy as np
import pytest

from charanim_usd.preview.skeleton import LEFT_COLOUR, RIGHT_COLOUR, bone_sticks


def _convert(realdata, tmp_path, name="cmu_walk.bvh"):
    from charanim_usd.layers.motion import convert_bvh

    out = tmp_path / "motion.usda"
    convert_bvh(realdata / "bvh" / name, out)
    return out


def test_sticks_of_a_two_bone_chain_by_hand():
    bind = np.tile(np.eye(4), (3, 1, 1))
    bind[1, 3, :3] = [0.0, 2.0, 0.0]
    bind[2, 3, :3] = [0.0, 2.0, 1.0]
    pts, tris, idx, cols = bone_sticks(bind, [-1, 0, 1])
    assert pts.shape == (12, 3) and tris.shape == (16, 3) and cols.shape == (16, 3)
    np.testing.assert_allclose(pts[0], [0, 0, 0])
    np.testing.assert_allclose(pts[5], [0, 2, 0])
    np.testing.assert_allclose(pts[11], [0, 2, 1])
    assert idx[:6, 0].tolist() == [0] * 6 and idx[6:, 0].tolist() == [1] * 6
    # the ring sits 15 % along the first bone at radius min(0.08 * 2, 0.025 * height 2) = 0.05
    ring = pts[1:5]
    np.testing.assert_allclose(ring[:, 1], 0.3)
    np.testing.assert_allclose(np.linalg.norm(ring[:, [0, 2]], axis=1), 0.05)


def test_sticks_follow_usdskel_joints(realdata, tmp_path):
    from pxr import Usd, UsdGeom, UsdSkel

    from charanim_usd.preview.scene import open_scene

    stage_path = _convert(realdata, tmp_path)
    scene = open_scene(stage_path)
    assert len(scene.meshes) == 1 and scene.meshes[0].path.endswith("/bones")
    assert [m.name for m in scene.motions] == ["animation"] and len(scene.motions[0].times) == 344
    times = [0.0, 100.0, 343.0]
    posed = scene.points_at(times)
    stage = Usd.Stage.Open(str(stage_path))
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath("/Motion/Skeleton"))
    query = UsdSkel.Cache().GetSkelQuery(skel)
    parents = list(query.GetTopology().GetParentIndices())
    bind = np.array(skel.GetBindTransformsAttr().Get()).reshape(-1, 4, 4)
    _, tris, idx, _ = bone_sticks(bind, parents)
    joints_of_sticks = idx[::6, 0]
    for f, t in enumerate(times):
        world = np.array(query.ComputeJointWorldTransforms(UsdGeom.XformCache(t))).reshape(-1, 4, 4)
        pts = posed[f][0].reshape(-1, 6, 3)
        assert len(pts) == len(joints_of_sticks)
        np.testing.assert_allclose(pts[:, 0], world[joints_of_sticks, 3, :3], atol=1e-4)
        # each tip is a child of its base joint, at that child's UsdSkel position
        kids = [
            next(
                k
                for k in range(len(parents))
                if parents[k] == p and np.allclose(pts[i, 5], world[k, 3, :3], atol=1e-3)
            )
            for i, p in enumerate(joints_of_sticks)
        ]
        assert len(kids) == len(pts)


def test_left_and_right_bones_are_coloured(realdata, tmp_path):
    from charanim_usd.anim.bvh import read_bvh

    m = read_bvh(realdata / "bvh" / "cmu_walk.bvh")
    _, _, idx, cols = bone_sticks(m.rest_world_transforms(), m.parents, m.joint_names)
    base = [m.joint_names[j] for j in idx[::6, 0]]
    colour = {b: tuple(c) for b, c in zip(base, cols[::8])}
    assert colour["LeftUpLeg"] == LEFT_COLOUR and colour["RightUpLeg"] == RIGHT_COLOUR
    assert colour["LeftForeArm"] == LEFT_COLOUR and colour["RightForeArm"] == RIGHT_COLOUR


def test_preview_of_bvh2usd_output(realdata, tmp_path, capsys):
    from charanim_usd.cli import main
    from charanim_usd.io.image import read_image
    from charanim_usd.preview.gl import BACKGROUND, renderer_status

    if renderer_status() is not None:
        pytest.skip(renderer_status())
    stage = _convert(realdata, tmp_path)
    out = tmp_path / "p.png"
    rc = main(
        ["preview", str(stage), "-o", str(out), "--size", "64x96", "--frames", "3", "--views", "front,side"]
    )
    assert rc == 0, capsys.readouterr().err
    img, info = read_image(out)
    assert (info.width, info.height) == (3 * 64 + 4 * 4, 3 * 96 + 4 * 4)
    img = np.asarray(img, dtype=np.float32)[..., :3]
    img = img / 255.0 if img.max() > 1.5 else img
    for row in range(3):
        for col in range(3):
            y0, x0 = 4 + row * 100, 4 + col * 68
            tile = img[y0 : y0 + 96, x0 : x0 + 64]
            covered = np.abs(tile - np.asarray(BACKGROUND, np.float32)).max(axis=-1) > 3 / 255
            assert covered.sum() > 40, (row, col)  # the skeleton is drawn in every tile
    assert "animation (side)" in capsys.readouterr().out
