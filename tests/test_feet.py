"""Feet on the retargeted walks (issue 16): apart, on the ground, and their sliding reported.

* :class:`charanim_usd.anim.legs.FeetApart` on a hand-made pair of legs;
* the shared walk on the bundled template, CesiumMan and a wide-hipped fit (char2 fitted on the
  template): the ankles never closer than 50 % of the target's rest ankle distance, and the lowest
  skinned point within 2 % of the height of the rest ground at every frame, measured on the written
  stage through :mod:`charanim_usd.usd.skinning` and linear blend skinning;
* :func:`charanim_usd.checks.feet.foot_sliding` on generated motions of known foot speed.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from charanim_usd.anim.legs import FeetApart


def test_feet_apart_pushes_crossing_ankles_to_the_floor_distance():
    # hips 0, left thigh 1 -> shin 2 -> foot 3, right thigh 4 -> shin 5 -> foot 6 (Y up)
    parents = [-1, 0, 1, 2, 0, 4, 5]
    rest = np.array(
        [[0, 10, 0], [1, 10, 0], [2, 5, 0], [3, 0, 0], [-1, 10, 0], [-2, 5, 0], [-3, 0, 0]], float
    )
    solver = FeetApart(parents, ((1, 3), (4, 6)), rest, ((1, 3), (4, 6)), rest, min_ratio=0.5)
    assert solver.d_t0 == pytest.approx(6.0)
    # frame 0: legs straight down (ankles 2 apart: too close); frame 1: the rest pose (far enough)
    pos = np.stack([rest, rest])
    pos[0, 2] = [1, 5, 0]
    pos[0, 3] = [1, 0, 0]
    pos[0, 5] = [-1, 5, 0]
    pos[0, 6] = [-1, 0, 0]
    rots = [Rotation.identity(2) for _ in parents]
    out = solver.solve(rots, pos, pos)
    assert solver.adjusted == 1
    for k in (1, 2, 4, 5):  # thighs and shins turned at frame 0 only, by about 0.5 / 10 radians
        assert out[k][0].magnitude() == pytest.approx(0.05, abs=2e-3) and out[k][1].magnitude() < 1e-12
    for k in (0, 3, 6):  # the pelvis and the feet keep their orientation
        assert out[k].magnitude().max() < 1e-12
    # the turned legs put the ankles (hip + turned hip->ankle) 3 apart, the floor of 50 % of 6
    ankle_l = pos[0, 1] + out[1][0].apply(pos[0, 3] - pos[0, 1])
    ankle_r = pos[0, 4] + out[4][0].apply(pos[0, 6] - pos[0, 4])
    assert np.linalg.norm(ankle_l - ankle_r) == pytest.approx(3.0, abs=0.05)
    assert ankle_l[0] > 1 and ankle_r[0] < -1  # each pushed away from the other


def test_feet_apart_in_proportion_to_the_hips_across_the_body_not_along_the_stride():
    # a stride: left ankle 3 ahead, right 3 behind, 0.4 apart across the body. The source's hips are
    # half as wide (w_s = 1, target w_t = 2), its legs as long, its ankles 0.4 apart: the feet stand
    # 0.6 inside the hips, so the target's should be at least 0.9 * (2 - 0.6) = 1.26 apart across;
    # the front-back stride is the source's and stays
    parents = [-1, 0, 1, 2, 0, 4, 5]
    rest = np.array(
        [[0, 10, 0], [1, 10, 0], [1, 5, 0], [1, 0, 0], [-1, 10, 0], [-1, 5, 0], [-1, 0, 0]], float
    )
    src = rest.copy()
    src[[1, 2, 3], 0], src[[4, 5, 6], 0] = 0.5, -0.5
    pose = rest.copy()
    pose[2], pose[3] = [0.6, 5, 1.5], [0.2, 0.4, 3.0]
    pose[5], pose[6] = [-0.6, 5, -1.5], [-0.2, 0.4, -3.0]
    spose = pose.copy()
    spose[[1, 4], 0] = 0.5, -0.5
    solver = FeetApart(parents, ((1, 3), (4, 6)), rest, ((1, 3), (4, 6)), src)
    assert solver.hips == pytest.approx(2.0) and solver.leg_ratio == pytest.approx(1.0)
    rots = [Rotation.identity(1) for _ in parents]
    out = solver.solve(rots, pose[None], spose[None])
    assert solver.adjusted == 1
    ankle = [pose[h] + out[h][0].apply(pose[a] - pose[h]) for h, a in ((1, 3), (4, 6))]
    assert ankle[0][0] - ankle[1][0] == pytest.approx(1.26, abs=0.01)  # apart across the body
    assert abs(ankle[0][2] - 3.0) < 0.02 and abs(ankle[1][2] + 3.0) < 0.02  # the stride kept
    # the source's own proportions (hips as wide): nothing to do
    same = FeetApart(parents, ((1, 3), (4, 6)), rest, ((1, 3), (4, 6)), rest)
    same.solve(rots, pose[None], pose[None])
    assert same.adjusted == 0


def feet_figures(target, bvh, out):
    """Animate ``target`` with ``bvh``; (ankle distance over rest, (F,)), (lowest point - ground) / height (F,)."""
    from pxr import Usd

    from charanim_usd.anim.jointmap import assign_roles
    from charanim_usd.anim.lbs import LinearBlendSkinner
    from charanim_usd.layers.animation import animate_stage
    from charanim_usd.usd.skinning import read_skinning

    animate_stage(target, [bvh], out)
    sk = read_skinning(Usd.Stage.Open(str(out))).skeletons[0]
    times = sk.animation.time_samples
    skel = sk.skel_transforms(times)
    world = skel @ sk.skel_to_world
    _, roles, _ = assign_roles(sk.joint_names, sk.parents, sk.bind_transforms[:, 3, :3])
    idx = {r: i for i, r in roles.items()}
    rest = (sk.bind_transforms @ sk.skel_to_world)[:, 3, :3]
    lf, rf = idx["l_foot"], idx["r_foot"]
    ratio = np.linalg.norm(world[:, lf, 3, :3] - world[:, rf, 3, :3], axis=1) / np.linalg.norm(
        rest[lf] - rest[rf]
    )
    to_world = sk.skel_to_world
    lows, rest_y = [], []
    for m in sk.meshes:
        skin = LinearBlendSkinner(m.points, m.joint_indices, m.joint_weights, m.geom_bind, sk.bind_transforms)
        lows.append((skin.solve(skel) @ to_world[:3, :3] + to_world[3, :3])[..., 1].min(axis=1))
        rest_y.append((m.points_bind @ to_world[:3, :3] + to_world[3, :3])[:, 1])
    rest_y = np.concatenate(rest_y)
    return ratio, (np.min(lows, axis=0) - rest_y.min()) / np.ptp(rest_y)


@pytest.fixture(scope="module")
def char2_fit(realdata, samples, tmp_path_factory):
    from charanim_usd.layers.fit import fit_character

    images = realdata / "images" / "char2"
    out = tmp_path_factory.mktemp("char2") / "char2_fit.usda"
    fit_character(
        samples / "template_humanoid.usda",
        images / "texture.png",
        out,
        mask=images / "mask.png",
        annotations=images / "char_cfg.yaml",
    )
    return out


@pytest.mark.parametrize("target", ["template", "CesiumMan", "char2"])
def test_walk_feet_apart_and_on_the_ground(realdata, samples, tmp_path, request, target):
    path = {
        "template": samples / "template_humanoid.usda",
        "CesiumMan": realdata / "rigs" / "CesiumMan.usdz",
    }.get(target)
    if path is None:
        path = request.getfixturevalue("char2_fit")
    ratio, ground = feet_figures(path, realdata / "bvh" / "cmu_walk.bvh", tmp_path / "walk.usda")
    assert len(ratio) == 344
    assert ratio.min() >= 0.5, ratio.min()
    assert np.abs(ground).max() <= 0.02, (ground.min(), ground.max())


def test_a_wide_hipped_fit_walks_with_the_source_leg_directions(char2_fit, realdata, tmp_path):
    """char2's hips are twice as wide for its legs as CMU's: the walk's legs keep the source's
    directions (within 2 degrees, through UsdSkel on the written stage) on every frame where the
    feet-apart rule does not hold the ankles at its floor, and those frames are few."""
    from test_retarget_variants import measure, variant_text

    from charanim_usd.anim.bvh import read_bvh

    motion = read_bvh(realdata / "bvh" / "cmu_walk.bvh")
    motion.motion = motion.motion[::4]
    motion._cache.clear()
    figures, _, _ = measure(char2_fit, variant_text(motion, "original"), tmp_path, "walk")
    held, frames, _ = figures.pop("_apart")
    assert held <= 0.2 * frames, (held, frames)
    legs = {k: v for k, v in figures.items() if k.split("->")[0].endswith(("UpLeg", "Leg"))}
    assert len(legs) == 4, sorted(figures)
    assert max(mean for mean, _, _ in legs.values()) <= 2.0, legs


def _bvh_walker(speed):
    """A standing figure whose hips move along +X by ``speed`` units per frame (10 frames, 10 fps)."""
    legs = []
    for side, x in (("Left", 1.0), ("Right", -1.0)):
        legs.append(
            f"  JOINT {side}UpLeg\n  {{\n    OFFSET {x} 0 0\n    CHANNELS 3 Zrotation Xrotation Yrotation\n"
            f"    JOINT {side}Leg\n    {{\n      OFFSET 0 -5 0\n      CHANNELS 3 Zrotation Xrotation Yrotation\n"
            f"      JOINT {side}Foot\n      {{\n        OFFSET 0 -5 0\n        CHANNELS 3 Zrotation Xrotation Yrotation\n"
            f"        End Site\n        {{\n          OFFSET 0 0 1\n        }}\n      }}\n    }}\n  }}\n"
        )
    head = (
        "  JOINT Spine\n  {\n    OFFSET 0 3 0\n    CHANNELS 3 Zrotation Xrotation Yrotation\n"
        "    JOINT Head\n    {\n      OFFSET 0 7 0\n      CHANNELS 3 Zrotation Xrotation Yrotation\n"
        "      End Site\n      {\n        OFFSET 0 2 0\n      }\n    }\n  }\n"
    )
    text = "HIERARCHY\nROOT Hips\n{\n  OFFSET 0 10 0\n  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
    text += "".join(legs) + head + "}\nMOTION\nFrames: 10\nFrame Time: 0.1\n"
    for f in range(10):
        text += f"{f * speed} 10 0 0 0 0" + " 0 0 0" * 8 + "\n"
    return text


@pytest.mark.parametrize("speed", [0.0, 0.5])
def test_foot_sliding_of_a_known_speed(tmp_path, speed):
    from pxr import Usd

    from charanim_usd.checks.feet import foot_sliding
    from charanim_usd.layers.motion import convert_bvh
    from charanim_usd.usd.skinning import read_skinning

    bvh = tmp_path / "walker.bvh"
    bvh.write_text(_bvh_walker(speed))
    stage = tmp_path / "walker.usda"
    convert_bvh(bvh, stage)
    skinning = read_skinning(Usd.Stage.Open(str(stage)))
    (skel,) = skinning.bare_skeletons
    height = 22.0  # feet at 0, head end at 22
    figures = foot_sliding(skel, skel.animation.time_samples, skinning.time_codes_per_second, "Y", height)
    assert [f["foot"] for f in figures] == ["LeftFoot", "RightFoot"]
    for f in figures:
        assert f["stance_steps"] == 9  # both feet on the ground at every frame
        # speed units per frame at 10 fps, over the height: exactly the sliding figure
        assert f["median_speed"] == pytest.approx(speed * 10 / height)
        assert f["max_speed"] == pytest.approx(speed * 10 / height)


def test_verify_reports_foot_sliding(samples, tmp_path, capsys):
    import json

    from charanim_usd.cli import main
    from charanim_usd.layers.animation import animate_stage

    out = tmp_path / "walk.usda"
    animate_stage(samples / "template_humanoid.usda", [samples / "walk.bvh"], out)
    assert main(["verify", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    feet = {f["foot"]: f for f in report["feet"]}
    assert set(feet) == {"LeftFoot", "RightFoot"}
    for f in feet.values():
        assert f["stance_steps"] > 0 and f["variant"] is None
        assert 0.0 <= f["median_speed"] <= f["p95_speed"] <= f["max_speed"]
    assert main(["verify", str(out)]) == 0
    assert "foot sliding LeftFoot" in capsys.readouterr().out
