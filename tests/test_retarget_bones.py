"""Retargeting accuracy on every mapped bone (issue 5), measured independently on the written stage.

The figure (issue 5, "How good it must be"): for every mapped target joint ``j`` whose nearest mapped
ancestor is ``p``, the direction ``world(j) - world(p)`` of the target, by UsdSkel
(``SkeletonQuery.ComputeJointWorldTransforms`` on the stage ``animate_stage`` wrote), against
``world(src(j)) - world(src(p))`` of the source, by the BVH's own forward kinematics after its up-axis
conversion; the mean angle over all frames must be <= 2 degrees. Bones of (near) zero length in the
source are the only ones skipped. On the walk, in every frame the lowest skinned point of the feet
must be within 3 % of the character's height of the rest ground.

The two spaces are related without the retargeter's own frames: the target world is turned into the
source's with the axis-aligned rotation taking the target's rest up (hips -> head) and left
(left minus right limb joints) axes onto the source's, both snapped to the nearest coordinate axis.

Run as a script to print the per-bone figures of the four combinations::

    /work/venv/bin/python tests/test_retarget_bones.py [--stride N]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from charanim_usd.anim.bvh import read_bvh, up_axis_rotation
from charanim_usd.anim.lbs import LinearBlendSkinner
from charanim_usd.anim.profiles import detect_profile
from charanim_usd.anim.jointmap import build_joint_map
from charanim_usd.layers.animation import animate_stage
from charanim_usd.usd.template import read_template

MOTIONS = ["cmu_walk.bvh", "cmu_jumping_jacks.bvh"]
UP = "Y"  # both CMU files are Y up (shared/realdata/README.md)
_SIDED = ("thigh", "shin", "foot", "upperarm", "forearm", "hand")


def _snap(v):
    """The signed coordinate axis nearest to ``v`` (3,)."""
    out = np.zeros(3)
    k = int(np.argmax(np.abs(v)))
    out[k] = np.sign(v[k])
    return out


def _frame(points, roles):
    """Row-vector rotation (3, 3) whose rows are the snapped left, up and forward axes of a rest pose."""
    idx = {r: i for i, r in roles.items()}
    up = _snap(points[idx["head"]] - points[idx["hips"]])
    left = np.sum(
        [
            points[idx["l_" + p]] - points[idx["r_" + p]]
            for p in _SIDED
            if "l_" + p in idx and "r_" + p in idx
        ],
        axis=0,
    )
    left = _snap(left - (left @ up) * up)
    return np.array([left, up, np.cross(left, up)])


def _usdskel_world(stage, skeleton_path, times):
    """World joint transforms (F, J, 4, 4) computed by UsdSkel at the given time codes."""
    from pxr import UsdGeom, UsdSkel

    query = UsdSkel.Cache().GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath(skeleton_path)))
    return np.array(
        [
            np.array(
                query.ComputeJointWorldTransforms(UsdGeom.XformCache(float(t))), dtype=np.float64
            ).reshape(-1, 4, 4)
            for t in times
        ]
    )


def measure(stage_path, bvh_path, out_path, stride: int = 1):
    """Write the retargeted stage and measure it.

    Returns
    -------
    bones : list of (str, str, float, float, float, float)
        Per mapped bone: target parent and child joint names, mean and max angle (degrees), and the
        largest frame-to-frame turn (degrees) of the bone seen from its parent joint, in the target
        (UsdSkel) and in the source (BVH).
    feet : tuple of float
        Lowest skinned foot point minus the rest ground, over the character's height: (min, max)
        over the checked frames.
    stretch : float
        Largest relative change, over joints and frames, of a joint's distance to its parent.
    """
    from pxr import Usd

    info = animate_stage(stage_path, [bvh_path], out_path)
    assert len(info["motions"]) == 1
    template = read_template(stage_path)
    motion = read_bvh(bvh_path)
    tnames = template.joint_names
    snames = list(motion.joint_names)
    pairs = build_joint_map(snames, tnames).pairs  # the map animate used (no user map given)
    stage = Usd.Stage.Open(str(out_path))
    start = stage.GetStartTimeCode()
    step = (stage.GetEndTimeCode() - start) / max(motion.num_frames - 1, 1)
    frames = np.arange(0, motion.num_frames, stride)
    world = _usdskel_world(stage, template.skeleton_path, start + frames * step)
    pt = world[..., 3, :3]
    ps = motion.world_positions()[frames] @ up_axis_rotation(UP).T
    # axis-aligned rotation taking the target world to the source's frame
    _, troles = detect_profile(tnames)
    _, sroles = detect_profile(snames)
    rest_t = (template.bind_transforms @ template.skel_to_world)[:, 3, :3]
    rest_s = motion.rest_world_transforms()[:, 3, :3] @ up_axis_rotation(UP).T
    rot = _frame(rest_t, troles).T @ _frame(rest_s, sroles)
    pt = pt @ rot
    sw = motion.world_transforms()[frames]
    height_s = np.ptp(rest_s, axis=0).max()
    bones = []
    for j in sorted(pairs):
        p = template.parents[j]
        while p >= 0 and p not in pairs:
            p = template.parents[p]
        if p < 0:
            continue
        ds = ps[:, pairs[j]] - ps[:, pairs[p]]
        if np.linalg.norm(ds, axis=-1).max() < 1e-4 * height_s:
            continue  # zero-length source bone
        dt = pt[:, j] - pt[:, p]
        cos = np.sum(dt * ds, -1) / np.linalg.norm(dt, axis=-1) / np.linalg.norm(ds, axis=-1)
        ang = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
        # the bone seen from its parent joint's frame: does it move there more than the source's does?
        local_t = np.einsum("fi,fki->fk", world[:, j, 3, :3] - world[:, p, 3, :3], world[:, p, :3, :3])
        local_s = np.einsum(
            "fi,fki->fk", sw[:, pairs[j], 3, :3] - sw[:, pairs[p], 3, :3], sw[:, pairs[p], :3, :3]
        )
        bones.append(
            (
                tnames[p],
                tnames[j],
                float(ang.mean()),
                float(ang.max()),
                _max_step(local_t),
                _max_step(local_s),
            )
        )
    # feet: lowest skinned point near the feet against the rest ground, in the target's up direction
    up = _frame(rest_t, troles)[1]
    height = template.height()
    skel = world @ np.linalg.inv(template.skel_to_world)
    lows, rest_lows = [], []
    for mesh in template.meshes:
        skin = LinearBlendSkinner(
            mesh.points, mesh.joint_indices, mesh.joint_weights, mesh.geom_bind, template.bind_transforms
        )
        to_world = lambda x: x @ template.skel_to_world[:3, :3] + template.skel_to_world[3, :3]
        rest_lows.append((to_world(mesh.points_bind) @ up).min())
        lows.append((to_world(skin.solve(skel)) @ up).min(axis=1))
    dev = (np.min(lows, axis=0) - min(rest_lows)) / height
    # no stretching: every joint keeps its rest distance to its parent
    par = template.parents
    kids = np.nonzero(par >= 0)[0]
    rest_len = np.linalg.norm(rest_t[kids] - rest_t[par[kids]], axis=-1)
    big = rest_len > 1e-6 * height
    lens = np.linalg.norm(world[:, kids, 3, :3] - world[:, par[kids], 3, :3], axis=-1)
    stretch = float(np.max(np.abs(lens[:, big] - rest_len[big]) / rest_len[big]))
    return bones, (float(dev.min()), float(dev.max())), stretch


def _max_step(v):
    """Largest angle (degrees) between consecutive rows of ``v`` (F, 3)."""
    u = v / np.linalg.norm(v, axis=-1, keepdims=True)
    return (
        float(np.degrees(np.arccos(np.clip(np.sum(u[1:] * u[:-1], -1), -1.0, 1.0))).max())
        if len(u) > 1
        else 0.0
    )


def _targets(realdata, samples):
    return {"template": samples / "template_humanoid.usda", "CesiumMan": realdata / "rigs" / "CesiumMan.usdz"}


@pytest.mark.parametrize("bvh", MOTIONS)
@pytest.mark.parametrize("target", ["template", "CesiumMan"])
def test_every_mapped_bone_follows_its_source(realdata, samples, tmp_path, target, bvh):
    bones, feet, stretch = measure(
        _targets(realdata, samples)[target], realdata / "bvh" / bvh, tmp_path / "out.usdc"
    )
    for parent, child, mean, worst, step_t, step_s in sorted(bones, key=lambda b: -b[2])[:5]:
        print(
            f"{target} {bvh}: {parent} -> {child}: mean {mean:.3f} deg, max {worst:.3f} deg, "
            f"largest turn per frame seen from the parent {step_t:.3f} (source {step_s:.3f}) deg"
        )
    assert len(bones) >= 16  # legs, arms, spine, neck, and the side branches of hips or chest
    bad = [(p, c, round(mean, 3)) for p, c, mean, *_ in bones if mean > 2.0]
    assert not bad
    # sockets do not jump: no bone moves on its parent more than the source's bone does
    jumpy = [(p, c, round(t, 3), round(s, 3)) for p, c, _, _, t, s in bones if t > s + 0.05]
    assert not jumpy
    assert stretch <= 1e-5
    if bvh == "cmu_walk.bvh":
        assert feet[0] >= -0.03 and feet[1] <= 0.03, feet


if __name__ == "__main__":
    import argparse
    import tempfile

    ap = argparse.ArgumentParser()
    ap.add_argument("--stride", type=int, default=1)
    args = ap.parse_args()
    root = Path(__file__).resolve().parents[1]
    from conftest import realdata_dir

    targets = _targets(realdata_dir(), root / "sample_stages")
    with tempfile.TemporaryDirectory() as tmp:
        for name, stage_path in targets.items():
            for bvh in MOTIONS:
                bones, feet, stretch = measure(
                    stage_path, realdata_dir() / "bvh" / bvh, Path(tmp) / "out.usdc", args.stride
                )
                worst = max(bones, key=lambda b: b[2])
                print(
                    f"== {name} / {bvh}: {len(bones)} bones, worst mean {worst[2]:.3f} deg "
                    f"({worst[0]} -> {worst[1]}), feet {feet[0]:+.4f} .. {feet[1]:+.4f} of height, "
                    f"largest bone length change {stretch:.1e}"
                )
                for p, c, mean, mx, step_t, step_s in bones:
                    print(
                        f"   {p:>24} -> {c:<24} mean {mean:7.3f}  max {mx:7.3f} deg; "
                        f"turn/frame on parent {step_t:6.3f} (source {step_s:6.3f})"
                    )
    sys.exit(0)
