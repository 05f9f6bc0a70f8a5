"""Retargeting BVH files as other capture systems and exporters write them (issue 16).

The variants are generated from the shared BVH files by :mod:`charanim_usd.anim.bvh.variants`
(deterministic): joints renamed in other conventions (side suffixes, short words, prefixes,
namespaces, ``.L``/``.R``, ``Lft``/``Rt``, camelCase, ``joint<k>`` only) and joint frames turned so
that every main ``OFFSET`` lies along +X with a roll (joint orients baked into the channels).

Figures:

* joints mapped: >= 18 of the bundled template's 25 on every humanoid file and variant, and as many
  of CesiumMan's 19 as the file has body parts for;
* bone direction (mean over frames <= 2 degrees) and roll (<= 5 degrees at every frame) of every
  mapped bone, measured on the written stage through :mod:`charanim_usd.usd.skinning` against the
  forward kinematics of this file (:func:`_fk`, scipy Euler angles from the channel columns). The
  roll of bone ``p -> j`` is the twist about the bone of the turn of joint ``p`` since the first
  frame, target against source (so the source's choice of joint frames does not enter); for a
  variant with turned frames the absolute roll (and direction) is also compared with the original
  file's result, bone by bone: within 5 degrees.

Run as a script to print the figures: ``.venv/bin/python tests/test_retarget_variants.py``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from charanim_usd.anim.bvh import parse_bvh, read_bvh, up_axis_rotation
from charanim_usd.anim.bvh.variants import SCHEMES, as_parts, bvh_text, renamed, rotated_frames, with_helpers
from charanim_usd.anim.pipeline import motion_joint_map

HUMANOIDS = [
    "bvhio_example.bvh",
    "cmu_jumping_jacks.bvh",
    "cmu_walk.bvh",
    "makehuman_tpose_zup.bvh",
    "mixamo_prefixed_freebvh.bvh",
    "mocapbank_crlf.bvh",
    "samba_mixed_orders.bvh",
]
VARIANTS = list(SCHEMES) + ["rotated", "rotated+structural"]


def variant_text(motion, kind: str) -> str:
    """BVH text of one variant of ``motion``."""
    if kind == "original":
        return bvh_text(**as_parts(motion))
    if kind.startswith("rotated"):
        parts = rotated_frames(motion)
        if kind.endswith("structural"):
            parts["names"] = renamed(motion, "structural")[0]
        return bvh_text(**parts)
    return bvh_text(**as_parts(motion, renamed(motion, kind)[0]))


def _fk(motion):
    """World rotations (F, J) as scipy Rotations and positions (F, J, 3), BVH space, from the channels."""
    F, J = motion.num_frames, motion.num_joints
    pos = np.zeros((F, J, 3))
    rots = [None] * J
    for j in range(J):
        chans = motion.channels[j]
        base = int(motion.channel_start[j])
        t = np.tile(motion.offsets[j], (F, 1))
        order, cols = "", []
        for k, c in enumerate(chans):
            axis = "XYZ".index(c[0].upper())
            if c.lower().endswith("position"):
                col = motion.motion[:, base + k]
                t[:, axis] = col if motion.position_modes[j] == "replace" else t[:, axis] + col
            else:
                order += "XYZ"[axis]
                cols.append(base + k)
        local = (
            Rotation.from_euler(order, motion.motion[:, cols], degrees=True)
            if order
            else Rotation.identity(F)
        )
        p = motion.parents[j]
        if p < 0:
            rots[j], pos[:, j] = local, t
        else:
            rots[j] = rots[p] * local
            pos[:, j] = pos[:, p] + rots[p].apply(t)
    return rots, pos


def _twist(rot, axis):
    """Twist angle (degrees, (F,)) of rotations ``rot`` about unit ``axis`` ((3,) or (F, 3))."""
    q = rot.as_quat(scalar_first=True)
    a = np.broadcast_to(axis, q[:, 1:].shape)
    ang = 2.0 * np.arctan2(np.sum(q[:, 1:] * a, axis=1), q[:, 0])
    return np.degrees((ang + np.pi) % (2 * np.pi) - np.pi)


def _target_world(stage_path):
    """World joint rotations (list of Rotation (F,)) and positions (F, J, 3) of the written stage."""
    from pxr import Usd

    from charanim_usd.usd.skinning import read_skinning

    sk = read_skinning(Usd.Stage.Open(str(stage_path))).skeletons[0]
    times = sk.animation.time_samples
    w = sk.skel_transforms(times) @ sk.skel_to_world
    m = np.swapaxes(w[..., :3, :3], -1, -2)  # column-vector
    m = m / np.linalg.norm(m, axis=-2, keepdims=True)
    return [Rotation.from_matrix(m[:, j]) for j in range(m.shape[1])], w[..., 3, :3], sk


def measure(target_path, bvh_text_, out_dir, name, up="Y"):
    """Animate ``target_path`` with a BVH text; per mapped bone: direction mean/max and roll max (degrees).

    Returns
    -------
    figures : dict of str to (float, float, float)
        ``"parent->child"`` target joint names -> (mean direction angle, max direction angle, max roll).
        The knee and ankle bones' directions leave out the frames where the feet-apart rule
        (:mod:`charanim_usd.anim.legs`) turned the legs (``figures["_apart"]``: their count, as
        ``(frames, all frames, 0)``).
    target_rotations : list of Rotation
        The target's world joint rotations per frame (for comparing two sources).
    jm : JointMap
    """
    from charanim_usd.layers.animation import animate_stage
    from charanim_usd.usd.template import read_template

    bvh = Path(out_dir) / f"{name}.bvh"
    bvh.write_text(bvh_text_)
    out = Path(out_dir) / f"{name}.usda"
    animate_stage(target_path, [bvh], out)
    template = read_template(target_path)
    motion = read_bvh(bvh)
    jm = motion_joint_map(motion, template)
    rt, pt, sk = _target_world(out)
    rs, ps = _fk(motion)
    up_rot = Rotation.from_matrix(up_axis_rotation(up))  # BVH -> Y up, column-vector
    ps = ps @ up_axis_rotation(up).T
    rs = [up_rot * r for r in rs]
    # the axis-aligned turn taking the target's world to the source's (their rest facing), as
    # test_retarget_bones: estimated from the first frame's left and up axes, snapped to axes
    turn = _facing(pt[0], jm.target_roles, ps[0], jm.source_roles)
    pt = pt @ turn.as_matrix().T
    rt = [turn * r for r in rt]
    # frames where the feet-apart rule turns the legs (ankles at its floor, 55 % of the rest distance):
    # the knee and ankle bones follow that rule there, not the source's direction
    idx = {r: i for i, r in jm.target_roles.items()}
    rest = template.bind_transforms[:, 3, :3]
    d0 = np.linalg.norm(rest[idx["l_foot"]] - rest[idx["r_foot"]])
    apart = np.linalg.norm(pt[:, idx["l_foot"]] - pt[:, idx["r_foot"]], axis=1) <= 0.56 * d0
    leg_ends = {idx[r] for r in ("l_shin", "r_shin", "l_foot", "r_foot") if r in idx}
    figures = {}
    for j, s in sorted(jm.pairs.items()):
        p = template.parents[j]
        while p >= 0 and p not in jm.pairs:
            p = template.parents[p]
        if p < 0:
            continue
        sp = jm.pairs[p]
        ds = ps[:, s] - ps[:, sp]
        if np.linalg.norm(ds, axis=1).max() < 1e-3 * np.ptp(ps[0], axis=0).max():
            continue  # zero-length source bone: no direction to follow
        dt = pt[:, j] - pt[:, p]
        if np.linalg.norm(dt, axis=1).min() < 1e-6 * np.ptp(pt[0], axis=0).max():
            continue  # zero-length target segment: not a bone
        cos = np.sum(dt * ds, 1) / np.linalg.norm(dt, axis=1) / np.linalg.norm(ds, axis=1)
        ang = np.degrees(np.arccos(np.clip(cos, -1, 1)))
        if j in leg_ends and apart.any():
            if apart.all():
                continue
            ang = ang[~apart]
        r_t = rt[p] * rt[p][0].inv()
        r_s = rs[sp] * rs[sp][0].inv()
        d0 = ds[0] / np.linalg.norm(ds[0])
        roll = np.abs(_twist(r_s.inv() * r_t, d0))
        figures[f"{template.joint_names[p]}->{template.joint_names[j]}"] = (
            float(ang.mean()),
            float(ang.max()),
            float(roll.max()),
        )
    figures["_apart"] = (float(apart.sum()), float(len(apart)), 0.0)
    return figures, rt, jm


def _snap(v):
    out = np.zeros(3)
    k = int(np.argmax(np.abs(v)))
    out[k] = np.sign(v[k])
    return out


def _axes(points, roles):
    idx = {r: i for i, r in roles.items()}
    up = _snap(points[idx["head"]] - points[idx["hips"]])
    left = sum(
        points[idx["l_" + p]] - points[idx["r_" + p]]
        for p in ("thigh", "upperarm", "foot", "hand")
        if "l_" + p in idx and "r_" + p in idx
    )
    left = _snap(left - (left @ up) * up)
    return np.array([left, up, np.cross(left, up)])


def _facing(pt, troles, ps, sroles):
    """Column-vector Rotation taking the target's snapped axes onto the source's."""
    return Rotation.from_matrix(_axes(ps, sroles).T @ _axes(pt, troles))


# ------------------------------------------------------------------------------------------ tests
@pytest.mark.parametrize("name", HUMANOIDS)
def test_every_variant_maps_the_body(realdata, samples, name):
    from charanim_usd.usd.template import read_template

    template = read_template(samples / "template_humanoid.usda")
    cesium = read_template(realdata / "rigs" / "CesiumMan.usdz")
    motion = read_bvh(realdata / "bvh" / name)
    base = motion_joint_map(motion, template)
    base_c = motion_joint_map(motion, cesium)
    # CesiumMan's roles this file has a joint for
    have = set(base.source_roles.values())
    mappable_c = sum(1 for r in base_c.target_roles.values() if r in have)
    for kind in VARIANTS:
        v = parse_bvh(variant_text(motion, kind), path=f"{name}:{kind}")
        jm = motion_joint_map(v, template)
        assert len(jm.pairs) >= 18, (name, kind, len(jm.pairs), jm.unmapped_target)
        jc = motion_joint_map(v, cesium)
        assert len(jc.pairs) >= min(mappable_c, 18) - 1, (name, kind, len(jc.pairs), mappable_c)
        if kind != "original":
            # what the names (or the shape alone) say is what the original's names said: the same
            # source joint per target joint, compared with the true one (bvhio's Chest: its profile
            # calls it the lower spine, its words and shape the chest)
            differ = [template.joint_names[t] for t in base.pairs if base.pairs[t] != jm.pairs.get(t)]
            assert len(differ) <= 2, (name, kind, differ)
        if kind == "structural":
            assert set(jm.source_how.values()) <= {"structure"}


@pytest.mark.parametrize("name", HUMANOIDS)
def test_numbered_joints_with_twist_zero_length_and_end_joints_map_as_the_names_do(realdata, samples, name):
    # MakeHuman-style rigs: twist joints splitting each limb bone, zero-length joints, End Sites as
    # joints; every joint named only by its number. Each structural pair is compared with the pair the
    # original file's names give (the true source joint), not just counted.
    from charanim_usd.usd.template import read_template

    motion = read_bvh(realdata / "bvh" / name)
    parts, origin = with_helpers(motion)
    helped = parse_bvh(bvh_text(**parts), path=f"{name}:helpers")
    keep = [i for i, o in enumerate(origin) if o is not None]
    np.testing.assert_allclose(  # the original joints move as before
        helped.world_positions()[:, keep], motion.world_positions()[:, [origin[i] for i in keep]], atol=1e-4
    )
    assert helped.num_joints >= motion.num_joints + 12
    parts["names"] = [f"joint{k}" for k in range(len(parts["names"]))]
    numbered = parse_bvh(bvh_text(**parts), path=f"{name}:numbered")
    new_index = {o: i for i, o in enumerate(origin) if o is not None}
    for target in (samples / "template_humanoid.usda", realdata / "rigs" / "CesiumMan.usdz"):
        template = read_template(target)
        truth = motion_joint_map(motion, template)
        jm = motion_joint_map(numbered, template)
        assert set(jm.source_how.values()) <= {"structure"}
        right = [t for t, s in truth.pairs.items() if jm.pairs.get(t) == new_index[s]]
        wrong = {
            template.joint_names[t]: numbered.joint_names[jm.pairs[t]] for t in jm.pairs if t not in right
        }
        # at least 18 right where the file has the body parts (bvhio has 18: no toes, neck1, lower spine)
        assert len(right) >= min(18, len(truth.pairs) - 1) and len(right) >= len(truth.pairs) - 1, (
            target.name,
            wrong,
        )
        # no helper joint drives a target joint
        assert all(origin[s] is not None for s in jm.pairs.values()), wrong


def test_retarget_map_shows_where_roles_came_from(realdata, samples, tmp_path, capsys):
    from charanim_usd.cli import main

    motion = read_bvh(realdata / "bvh" / "cmu_walk.bvh")
    f = tmp_path / "walk_structural.bvh"
    f.write_text(variant_text(motion, "structural"))
    assert main(["retarget-map", str(f), str(samples / "template_humanoid.usda")]) == 0
    out = capsys.readouterr().out
    assert "LeftUpLeg" in out and "<- joint2" in out and "structure" in out
    g = tmp_path / "walk_suffix.bvh"
    g.write_text(variant_text(motion, "suffix"))
    assert main(["retarget-map", str(g), str(samples / "template_humanoid.usda")]) == 0
    out = capsys.readouterr().out
    assert "<- UpperLeg_L" in out and "names" in out


def _walk(realdata, name, stride):
    motion = read_bvh(realdata / "bvh" / name)
    motion.motion = motion.motion[::stride]  # the figures are per frame; fewer frames, same check
    motion._cache.clear()
    return motion


def absolute_roll(target_path, rt, rt0, jm0):
    """Per mapped target joint with a child: max twist (degrees) about its bone between two results."""
    from charanim_usd.usd.template import read_template

    template = read_template(target_path)
    out = {}
    for j in jm0.pairs:
        kids = [k for k in range(len(template.parents)) if template.parents[k] == j]
        if not kids:
            continue
        axis = template.bind_transforms[kids[0], 3, :3] - template.bind_transforms[j, 3, :3]
        axis = axis @ np.linalg.inv(template.bind_transforms[j, :3, :3])
        if np.linalg.norm(axis) < 1e-6:
            continue
        local = rt0[j].inv() * rt[j]  # the second result's turn in the first's joint frame
        out[jm0.target_roles.get(j, template.joint_names[j])] = float(
            np.abs(_twist(local, axis / np.linalg.norm(axis))).max()
        )
    return out


TARGETS = {
    "template": ("samples", "template_humanoid.usda"),
    "CesiumMan": ("realdata", "rigs/CesiumMan.usdz"),
}


@pytest.mark.parametrize("kind", ["original", "suffix", "structural", "rotated"])
@pytest.mark.parametrize("bvh", ["cmu_walk.bvh", "mixamo_prefixed_freebvh.bvh"])
@pytest.mark.parametrize("target", sorted(TARGETS))
def test_direction_and_roll_of_every_mapped_bone(realdata, samples, tmp_path, target, bvh, kind):
    where, rel = TARGETS[target]
    target_path = (samples if where == "samples" else realdata) / rel
    motion = _walk(realdata, bvh, 4 if bvh == "cmu_walk.bvh" else 1)
    figures, rt, jm = measure(target_path, variant_text(motion, kind), tmp_path, kind)
    figures.pop("_apart")
    assert len(figures) >= 12, figures
    worst_dir = max(v[0] for v in figures.values())
    worst_roll = max(v[2] for v in figures.values())
    assert worst_dir <= 2.0, figures
    assert worst_roll <= 5.0, figures
    if kind == "rotated":
        # turned joint frames (orients baked): every bone turns as in the original file's result,
        # about its own axis too (the rest alignment is taken at a world pose of the motion)
        _, rt0, jm0 = measure(target_path, variant_text(motion, "original"), tmp_path, "original")
        rolls = absolute_roll(target_path, rt, rt0, jm0)
        assert len(rolls) >= 12 and max(rolls.values()) <= 5.0, rolls


def test_a_datasets_files_read_alike_when_the_root_offset_is_the_start_position(realdata):
    # one capture system's files: the root OFFSET is the world start position (1 m up, 4 m back of
    # the origin), the channels the whole translation; one file a long walk, the other a short take
    motion = read_bvh(realdata / "bvh" / "cmu_walk.bvh")
    parts = as_parts(motion)
    values = parts["values"].copy()
    start = np.array([0.0, 100.0, -400.0])
    values[:, :3] = values[:, :3] - values[0, :3] + start
    values[:, 2] += np.linspace(0.0, 800.0, len(values))  # walks 8 m, through the origin
    offsets = parts["offsets"].copy()
    offsets[0] = start
    modes = {}
    for name, rows in (("long", values), ("short", values[:40])):
        text = bvh_text(**{**parts, "offsets": offsets, "values": rows})
        m = parse_bvh(text, path=name)
        modes[name] = m.position_modes[0]
        np.testing.assert_allclose(m.world_positions()[:, 0], rows[:, :3], atol=1e-5)  # no float, no shift
    assert modes == {"long": "replace", "short": "replace"}
    # the long walk's median position is near the origin, far from the offset: a statistic over the
    # motion would call it a delta (the root 1 m up and 4 m back), the short take a replace
    for rows, want in ((values, True), (values[:40], False)):
        v = np.median(rows[:, :3], axis=0)
        assert (np.linalg.norm(v) < 0.5 * np.linalg.norm(v - start)) == want


# exporters' conventions the variants module does not write (held out from the names the tokenizer
# was written against): 3ds Max Biped, Blender, Unreal, Rokoko, Xsens, Mixamo's own
_SIDE = {"l": ("L", "l", "Left"), "r": ("R", "r", "Right")}
_HELD_OUT = {
    "biped": (
        ("Bip01 Pelvis", "Bip01 Spine", "Bip01 Spine1", "Bip01 Spine2", "Bip01 Spine3", "Bip01 Neck",
         "Bip01 Neck1", "Bip01 Head"),
        ("Pelvis", "Thigh", "Calf", "Foot", "Toe0", "Clavicle", "UpperArm", "Forearm", "Hand"),
        "Bip01 {S} {w}",
    ),
    "blender": (
        ("hips", "spine", "spine.001", "spine.002", "chest", "neck", "neck.001", "head"),
        ("pelvis", "thigh", "shin", "foot", "toe", "shoulder", "upper_arm", "forearm", "hand"),
        "{w}.{S}",
    ),
    "unreal": (
        ("pelvis", "spine_01", "spine_02", "spine_03", "spine_04", "neck_01", "neck_02", "head"),
        ("pelvis", "thigh", "calf", "foot", "ball", "clavicle", "upperarm", "lowerarm", "hand"),
        "{w}_{s}",
    ),
    "rokoko": (
        ("Hips", "Spine1", "Spine2", "Spine3", "Spine4", "Neck", "Neck2", "Head"),
        ("Hip", "Thigh", "Shin", "Foot", "Toe", "Shoulder", "Arm", "ForeArm", "Hand"),
        "{Side}{w}",
    ),
    "xsens": (
        ("Pelvis", "L5", "L3", "T12", "T8", "Neck", "Neck2", "Head"),
        ("Hip", "UpperLeg", "LowerLeg", "Foot", "Toe", "Shoulder", "UpperArm", "ForeArm", "Hand"),
        "{Side}{w}",
    ),
    "mixamo": (
        tuple("mixamorig:" + n for n in ("Hips", "Spine", "Spine1", "Spine2", "Spine3", "Neck", "Neck1", "Head")),
        ("HipJoint", "UpLeg", "Leg", "Foot", "ToeBase", "Shoulder", "Arm", "ForeArm", "Hand"),
        "mixamorig:{Side}{w}",
    ),
}  # fmt: skip
_CENTRE_ROLES = ("hips", "spine", "spine1", "spine2", "chest", "neck", "neck1", "head")
_SIDE_PARTS = ("hip", "thigh", "shin", "foot", "toe", "clavicle", "upperarm", "forearm", "hand")


def _held_out_names(motion, convention):
    from charanim_usd.anim.profiles import detect_profile

    centre, parts, pattern = _HELD_OUT[convention]
    _, roles = detect_profile(motion.joint_names)
    names = []
    for j in range(motion.num_joints):
        role = roles.get(j)
        if role is None:  # other joints (fingers, eyes) as the exporter names them: its prefix, a number
            names.append(pattern.split("{")[0] + f"Xtra{j}")
        elif role in _CENTRE_ROLES:
            names.append(centre[_CENTRE_ROLES.index(role)])
        else:
            side, part = role.split("_", 1)
            S, s, Side = _SIDE[side]
            names.append(pattern.format(S=S, s=s, Side=Side, w=parts[_SIDE_PARTS.index(part)]))
    return names


@pytest.fixture(scope="module")
def maps_of_the_originals(realdata, samples):
    """``(template, motion, its joint map)`` for the two targets and two motions, read once."""
    from charanim_usd.usd.template import read_template

    out = []
    for target in (samples / "template_humanoid.usda", realdata / "rigs" / "CesiumMan.usdz"):
        template = read_template(target)
        for name in ("cmu_walk.bvh", "mixamo_prefixed_freebvh.bvh"):
            motion = read_bvh(realdata / "bvh" / name)
            out.append((template, motion, motion_joint_map(motion, template)))
    return out


@pytest.mark.parametrize("convention", sorted(_HELD_OUT))
def test_held_out_exporter_conventions_map_as_the_original(maps_of_the_originals, convention):
    for template, motion, base in maps_of_the_originals:
        name = Path(motion.path).name
        names = _held_out_names(motion, convention)
        renamed_motion = parse_bvh(bvh_text(**as_parts(motion, names)), path=f"{name}:{convention}")
        jm = motion_joint_map(renamed_motion, template)
        assert jm.pairs == base.pairs, (convention, name, template.joint_names[0])
        assert len(jm.pairs) >= 18
        by = [jm.source_how[s] for s in jm.pairs.values()]
        assert by.count("structure") <= 1, (convention, name, by)  # the names decide


def _helpers_text(motion) -> str:
    """The motion with twist, zero-length and end joints, every joint named ``joint<k>``."""
    parts, _ = with_helpers(motion)
    parts["names"] = [f"joint{k}" for k in range(len(parts["names"]))]
    return bvh_text(**parts)


def sweep(targets, out_dir):
    """Figures of every shared humanoid file and variant on each target; feet on the whole walk.

    Prints one line per (target, file, variant): joints mapped, the largest per-bone direction mean
    and max, the largest roll, and for the turned frames the largest absolute roll against the
    original file's result; then the walk's feet (ankle distance over rest, lowest point over height).
    """
    from test_feet import feet_figures

    kinds = ["original", "suffix", "structural", "rotated", "rotated+structural", "helpers"]
    realdata = Path(__import__("os").environ["CHARANIM_REALDATA"])
    for tname, target in targets.items():
        for name in HUMANOIDS:
            m = read_bvh(realdata / "bvh" / name)
            if m.num_frames > 300:
                m.motion = m.motion[::4]
                m._cache.clear()
            base = None
            for kind in kinds:
                text = _helpers_text(m) if kind == "helpers" else variant_text(m, kind)
                figs, rt, jm = measure(target, text, out_dir, f"{tname}_{kind}".replace("+", "_"))
                figs.pop("_apart")
                line = (
                    f"{tname} {name} {kind}: {len(jm.pairs)} mapped, direction mean "
                    f"{max(v[0] for v in figs.values()):.2f} max {max(v[1] for v in figs.values()):.2f}, "
                    f"roll {max(v[2] for v in figs.values()):.2f}"
                )
                if kind == "original":
                    base = (rt, jm)
                elif kind == "rotated":
                    line += f", absolute roll against the original {max(absolute_roll(target, rt, *base).values()):.2g}"
                print(line, flush=True)
        walk = read_bvh(realdata / "bvh" / "cmu_walk.bvh")
        for kind in ("original", "rotated", "helpers"):
            f = Path(out_dir) / f"feet_{kind}.bvh"
            f.write_text(_helpers_text(walk) if kind == "helpers" else variant_text(walk, kind))
            ratio, ground = feet_figures(target, f, Path(out_dir) / f"feet_{kind}.usda")
            print(
                f"{tname} cmu_walk {kind}: ankles >= {ratio.min():.3f} of rest apart, lowest point "
                f"{100 * ground.min():.2g}% .. {100 * ground.max():.2f}% of the height"
            )


if __name__ == "__main__":
    import tempfile

    root = Path(__file__).resolve().parent.parent
    realdata = Path(__import__("os").environ.get("CHARANIM_REALDATA", root.parent / "shared" / "realdata"))
    with tempfile.TemporaryDirectory() as tmp:
        if "--all" in sys.argv:  # every file and variant; --char2: also on char2 fitted on the template
            targets = {
                "template": root / "sample_stages" / "template_humanoid.usda",
                "CesiumMan": realdata / "rigs" / "CesiumMan.usdz",
            }
            if "--char2" in sys.argv:
                from charanim_usd.layers.fit import fit_character

                images = realdata / "images" / "char2"
                targets["char2"] = Path(tmp) / "char2_fit.usda"
                fit_character(
                    targets["template"],
                    images / "texture.png",
                    targets["char2"],
                    mask=images / "mask.png",
                    annotations=images / "char_cfg.yaml",
                )
            sweep(targets, tmp)
            sys.exit(0)
        for target in (
            root / "sample_stages" / "template_humanoid.usda",
            realdata / "rigs" / "CesiumMan.usdz",
        ):
            for bvh in ("cmu_walk.bvh", "mixamo_prefixed_freebvh.bvh"):
                m = read_bvh(realdata / "bvh" / bvh)
                results = {}
                for kind in sys.argv[1:] or ["original", "suffix", "structural", "rotated"]:
                    figs, rt, jm = measure(target, variant_text(m, kind), tmp, kind)
                    results[kind] = (rt, jm)
                    print(f"{target.name} {bvh} {kind}: {len(figs)} bones")
                    apart = figs.pop("_apart")
                    print(f"  legs turned apart on {apart[0]:.0f} of {apart[1]:.0f} frames")
                    for k, (mean, mx, roll) in figs.items():
                        print(f"  {k:<44} direction mean {mean:5.2f} max {mx:5.2f}  roll max {roll:5.2f}")
                if "rotated" in results and "original" in results:
                    rolls = absolute_roll(target, results["rotated"][0], *results["original"])
                    print("  rotated frames against the original file, roll (degrees):")
                    print("   ", ", ".join(f"{r} {v:.1f}" for r, v in rolls.items()))
