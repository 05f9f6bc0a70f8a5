"""Tests of charanim_usd.anim.bvh: parsing, position modes, forward kinematics, malformed files."""

from __future__ import annotations

import re

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from charanim_usd.anim import bvh as bvh_module
from charanim_usd.anim.bvh import BVHMotion, parse_bvh, read_bvh, to_stage_space, up_axis_rotation
from charanim_usd.anim.bvh.fast import parse_fast
from charanim_usd.anim.bvh.parser import parse_bvh_reference
from charanim_usd.anim.bvh.positions import position_modes_of_columns
from charanim_usd.core.rotations import euler_to_quat, matrix_to_quat, quat_multiply, quat_to_matrix
from charanim_usd.errors import BVHParseError, CharanimError

CHAIN = """HIERARCHY
ROOT A
{
	OFFSET 1 2 3
	CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
	JOINT B
	{
		OFFSET 0 1 0
		CHANNELS 3 Zrotation Xrotation Yrotation
		JOINT C
		{
			OFFSET 0 0 2
			CHANNELS 3 Xrotation Zrotation Yrotation
			End Site
			{
				OFFSET 1 0 0
			}
		}
	}
}
MOTION
Frames: 2
Frame Time: 0.5
10 0 0 90 0 0 0 90 0 0 0 0
0 0 0 0 0 0 0 0 0 90 90 0
"""


def test_chain_hand_computed_fk():
    m = parse_bvh(CHAIN, path="chain.bvh")
    assert m.joint_names == ["A", "B", "C"]
    assert m.parents.tolist() == [-1, 0, 1]
    assert m.rotation_orders == ["ZXY", "ZXY", "XZY"]
    np.testing.assert_allclose(m.end_sites[2], [[1, 0, 0]])
    assert m.num_frames == 2 and m.frame_time == 0.5 and m.fps == 2.0
    pos = m.world_positions()
    # frame 0: root replaced to (10,0,0), Rz(90): x->y, y->-x; B: Rx(90): y->z, z->-y
    np.testing.assert_allclose(pos[0, 0], [10, 0, 0], atol=1e-12)
    np.testing.assert_allclose(pos[0, 1], [9, 0, 0], atol=1e-12)  # (10,0,0) + Rz90 (0,1,0)
    np.testing.assert_allclose(pos[0, 2], [11, 0, 0], atol=1e-12)  # + Rz90 Rx90 (0,0,2) = (2,0,0)
    # frame 1: C has "Xrotation Zrotation" 90/90: R = Rx90 Rz90, and takes (1,0,0) to (0,0,1)
    w = m.world_transforms()
    np.testing.assert_allclose(pos[1, 2], [0, 1, 2], atol=1e-12)
    end_site = np.array([1.0, 0, 0, 1]) @ w[1, 2]
    np.testing.assert_allclose(end_site[:3], [0, 1, 3], atol=1e-12)
    # row-vector convention: translation in the last row, rotation part the row-vector rotation
    r_row = m.local_rotations()[1, 2]
    np.testing.assert_allclose([1, 0, 0] @ r_row, [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(m.local_transforms()[1, 2, :3, :3], r_row)
    np.testing.assert_allclose(w[0, 1, 3, :3], pos[0, 1])


def test_euler_matches_scipy_intrinsic():
    rng = np.random.default_rng(0)
    angles = rng.uniform(-180, 180, size=(50, 3))
    for order in ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"):
        q = euler_to_quat(angles, order)
        ref = Rotation.from_euler(order, angles, degrees=True).as_matrix()  # uppercase = intrinsic
        np.testing.assert_allclose(quat_to_matrix(q, normalize=True), np.swapaxes(ref, -1, -2), atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)


def test_rotation_convention_products_round_trips_and_scale():
    """core.rotations: row-vector matrices, ``a * b`` turns by b first, matrix_to_quat inverts."""
    rng = np.random.default_rng(5)
    a, b = rng.normal(size=(2, 40, 4))
    a /= np.linalg.norm(a, axis=-1, keepdims=True)
    b /= np.linalg.norm(b, axis=-1, keepdims=True)
    ab = quat_multiply(a, b)
    np.testing.assert_allclose(quat_to_matrix(ab), quat_to_matrix(b) @ quat_to_matrix(a), atol=1e-12)
    v = rng.normal(size=3)
    ref = Rotation.from_quat(a, scalar_first=True).apply(v)  # scipy: column vectors
    np.testing.assert_allclose(v @ quat_to_matrix(a), ref, atol=1e-12)
    # round trips through both branches of Shepperd's method (trace > 0 and the largest diagonal)
    half_turns = np.array([[0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    for q in np.concatenate([a, half_turns, [[0.1, 0.7, -0.7, 0.1]]]):
        q = q / np.linalg.norm(q)
        back = matrix_to_quat(quat_to_matrix(q))
        np.testing.assert_allclose(back * np.sign(back @ q), q, atol=1e-12)
    # a non-unit quaternion is used as given (no rotation then), unless normalize=True
    assert not np.allclose(quat_to_matrix(2.0 * a[0]), quat_to_matrix(a[0]))
    np.testing.assert_allclose(quat_to_matrix(2.0 * a[0], normalize=True), quat_to_matrix(a[0]), atol=1e-12)
    with pytest.raises(ValueError):
        quat_to_matrix(np.zeros(3))


def _with_position_values(values):
    return (
        "HIERARCHY\nROOT R\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n"
        " JOINT K\n {\n  OFFSET 0 5 0\n  CHANNELS 6 Xposition Yposition Zposition Xrotation Yrotation Zrotation\n"
        "  End Site\n  {\n   OFFSET 0 1 0\n  }\n }\n}\nMOTION\nFrames: 1\nFrame Time: 0.1\n"
        f"0 0 0 {values} 0 0 0\n"
    )


def test_position_mode_detection_and_forcing():
    rep = parse_bvh(_with_position_values("0.1 5.2 0"))
    assert rep.position_modes == ["replace", "replace"]
    np.testing.assert_allclose(rep.world_positions()[0, 1], [0.1, 5.2, 0])
    delta = parse_bvh(_with_position_values("0.1 0.2 0"))
    assert delta.position_modes[1] == "delta"
    np.testing.assert_allclose(delta.world_positions()[0, 1], [0.1, 5.2, 0])
    forced = parse_bvh(_with_position_values("0.1 0.2 0"), position_mode="replace")
    assert forced.position_modes == ["replace", "replace"]
    np.testing.assert_allclose(forced.world_positions()[0, 1], [0.1, 0.2, 0])
    forced = parse_bvh(_with_position_values("0.1 5.2 0"), position_mode="delta")
    np.testing.assert_allclose(forced.world_positions()[0, 1], [0.1, 10.2, 0])
    assert "1 delta" in forced.position_mode_summary()
    with pytest.raises(ValueError):
        parse_bvh(CHAIN, position_mode="sideways")


def test_formatting_variants_parse_identically():
    base = parse_bvh(CHAIN)
    crlf = parse_bvh(CHAIN.replace("\n", "\r\n"))
    mixed = parse_bvh("".join(s + ("\r\n" if i % 2 else "\n") for i, s in enumerate(CHAIN.split("\n"))))
    spaced = (
        CHAIN.replace("\t", "   ").replace("JOINT B\n", "\n\nJOINT B\n\n").replace("0 0 2", "0.0e0 0 2e+0")
    )
    spaced = spaced.replace("Frame Time: 0.5", "Frame Time:\t.5").replace("Frames: 2", "Frames:\t2")
    for other in (crlf, mixed, parse_bvh(spaced)):
        assert other.joint_names == base.joint_names
        np.testing.assert_array_equal(other.motion, base.motion)
        np.testing.assert_allclose(other.world_transforms(), base.world_transforms())
        assert other.frame_time == 0.5


def test_odd_joint_names_and_brace_on_same_line():
    text = (
        "HIERARCHY\nROOT mixamorig:Hips {\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n"
        " JOINT Left Up-Leg.001\n {\n  OFFSET 0 -1 0\n  CHANNELS 1 Zrotation\n  End Site\n  {\n   OFFSET 0 -1 0\n  }\n }\n}\n"
        "MOTION\nFrames: 1\nFrame Time: 8.3333e-3\n0 0 0 90\n"
    )
    m = parse_bvh(text)
    assert m.joint_names == ["mixamorig:Hips", "Left Up-Leg.001"]
    assert m.rotation_orders == ["", "Z"]
    assert m.frame_time == pytest.approx(8.3333e-3)
    np.testing.assert_allclose(m.world_positions()[0, 1], [0, -1, 0], atol=1e-12)


# ---------------------------------------------------------------------- malformed files
def _err(text):
    with pytest.raises(BVHParseError) as info:
        parse_bvh(text, path="walk.bvh")
    assert isinstance(info.value, CharanimError)
    return info.value


def _chain_line(needle):
    return next(i + 1 for i, s in enumerate(CHAIN.split("\n")) if needle in s)


def test_typo_names_file_line_and_expected():
    e = _err(CHAIN.replace("JOINT C", "JIONT C"))
    assert str(e) == f"walk.bvh:{_chain_line('JOINT C')}: expected 'JOINT', 'End Site' or '}}', got 'JIONT'"
    assert e.path == "walk.bvh" and e.line == _chain_line("JOINT C")


def _with_line_ends(text, eol):
    """``text`` with its LF line ends replaced by ``eol`` ("mixed": CRLF, LF and CR in turn)."""
    if eol != "mixed":
        return text.replace("\n", eol)
    parts = text.split("\n")
    return "".join(p + ("\r\n", "\n", "\r")[i % 3] for i, p in enumerate(parts[:-1])) + parts[-1]


def _line_before_motion(text):
    return text.split("\n").index("MOTION")


@pytest.mark.parametrize(
    "name, mutate, needle, words",
    [
        ("truncated", lambda s: s.rsplit("0 0 0 0 0 0 0 0 0 90 90 0", 1)[0], None, "truncated MOTION"),
        ("no frames block", lambda s: s.split("MOTION")[0], None, "MOTION"),
        (
            "too few",
            lambda s: s.replace("10 0 0 90 0 0 0 90 0 0 0 0", "10 0 0 90 0 0 0 90 0 0 0"),
            "10 0 0 90",
            "too few values: expected 12, got 11",
        ),
        (
            "too many",
            lambda s: s.replace("10 0 0 90 0 0 0 90 0 0 0 0", "10 0 0 90 0 0 0 90 0 0 0 0 7"),
            "10 0 0 90",
            "too many values: expected 12, got 13",
        ),
        (
            "extra frame",
            lambda s: s + "0 0 0 0 0 0 0 0 0 0 0 7\n",
            "0 0 0 0 0 0 0 0 0 0 0 7",
            "more frame lines",
        ),
        ("nan", lambda s: s.replace("10 0 0 90", "10 nan 0 90"), "10 nan", "not finite"),
        (
            "inf",
            lambda s: s.replace("0 0 0 0 0 0 0 0 0 90 90 0", "0 0 0 0 0 0 0 0 0 90 -inf 0"),
            "-inf",
            "not finite",
        ),
        (
            "junk number",
            lambda s: s.replace("10 0 0 90", "10 0 zero 90"),
            "zero",
            "expected a number, got 'zero'",
        ),
        (
            "unknown channel",
            lambda s: s.replace(
                "3 Zrotation Xrotation Yrotation\n\t\tJOINT", "3 Zrotation Xrotation Wrotation\n\t\tJOINT"
            ),
            "Wrotation",
            "unknown channel name 'Wrotation'",
        ),
        (
            "count too big",
            lambda s: s.replace(
                "CHANNELS 3 Xrotation Zrotation Yrotation", "CHANNELS 4 Xrotation Zrotation Yrotation"
            ),
            "End Site",
            "channel count mismatch: CHANNELS 4 lists only 3",
        ),
        (
            "count too small",
            lambda s: s.replace(
                "CHANNELS 3 Xrotation Zrotation Yrotation", "CHANNELS 2 Xrotation Zrotation Yrotation"
            ),
            "CHANNELS 2",
            "channel count mismatch: CHANNELS 2 but more",
        ),
        (
            "duplicate",
            lambda s: s.replace("JOINT C", "JOINT A"),
            "JOINT A",
            "duplicate joint name 'A' (first defined on line 2)",
        ),
        ("missing root", lambda s: s.replace("ROOT A", "JOINT A"), "JOINT A", "expected 'ROOT', got 'JOINT'"),
        ("unclosed brace", lambda s: s.replace("}\nMOTION", "MOTION"), "MOTION", "unbalanced braces"),
        (
            "extra brace",
            lambda s: s.replace("}\nMOTION", "}\n}\nMOTION"),
            _line_before_motion,
            "unbalanced braces",
        ),
        (
            "bad offset",
            lambda s: s.replace("OFFSET 0 1 0", "OFFSET 0 one 0"),
            "one",
            "expected a number for OFFSET, got 'one'",
        ),
        ("bad frames", lambda s: s.replace("Frames: 2", "Frames: two"), "two", "integer frame count"),
        ("bad frame time", lambda s: s.replace("Frame Time: 0.5", "Frame Time: 0"), "Frame Time", "positive"),
        ("no hierarchy", lambda s: s.replace("HIERARCHY", "HIERARCHI"), "HIERARCHI", "expected 'HIERARCHY'"),
        ("empty", lambda s: "\n\n", None, "empty file"),
    ],
)
@pytest.mark.parametrize("eol", ["\n", "\r\n", "\r", "mixed"])
def test_malformed(name, mutate, needle, words, eol):
    text = mutate(CHAIN)
    e = _err(_with_line_ends(text, eol))  # line numbers are those of the LF text whatever the line ends
    assert words in str(e), str(e)
    assert str(e).startswith(f"walk.bvh:{e.line}: ") or e.line is None
    if callable(needle):
        assert e.line == needle(text), (name, str(e))
    elif needle is not None:
        assert e.line == next(i + 1 for i, s in enumerate(text.split("\n")) if needle in s), (name, str(e))


def test_zero_frames():
    m = parse_bvh(CHAIN.split("Frames: 2")[0] + "Frames: 0\nFrame Time: 0.5\n")
    assert m.motion.shape == (0, 12) and m.world_transforms().shape == (0, 3, 4, 4)
    e = _err(CHAIN.replace("Frames: 2", "Frames: 0"))
    assert "more frame lines" in str(e)


def test_unreadable_file(tmp_path):
    with pytest.raises(BVHParseError) as info:
        read_bvh(tmp_path / "absent.bvh")
    assert "absent.bvh" in str(info.value) and "cannot read" in str(info.value)


# ---------------------------------------------------------------------- real files
README_COUNTS = {  # (joints, frames) from realdata/README.md (None: not stated there)
    "cmu_walk.bvh": (31, 344),
    "cmu_jumping_jacks.bvh": (31, 125),
    "mixamo_prefixed_freebvh.bvh": (55, None),
    "mocapbank_crlf.bvh": (None, 455),
    "bvhio_example.bvh": (None, 2),
    "usdbvhanim_minimal.bvh": (2, 20),
    "samba_mixed_orders.bvh": (53, 717),
    "makehuman_tpose_zup.bvh": (173, None),
}


def _real_files(realdata):
    files = sorted((realdata / "bvh").glob("*.bvh"))
    assert {f.name for f in files} >= set(README_COUNTS)
    return files


def test_real_files_read(realdata):
    for f in _real_files(realdata):
        m = read_bvh(f)
        text = f.read_bytes().decode("latin-1")
        joints_in_text = len(re.findall(r"^\s*(?:ROOT|JOINT)\s", text, flags=re.M))
        frames_in_text = int(re.search(r"Frames:\s*(\d+)", text).group(1))
        want_j, want_f = README_COUNTS.get(f.name, (None, None))
        assert m.num_joints == (want_j or joints_in_text) == joints_in_text, f.name
        assert m.num_frames == (want_f or frames_in_text) == frames_in_text, f.name
        assert m.motion.shape == (m.num_frames, sum(len(c) for c in m.channels))
        assert len(set(m.joint_names)) == m.num_joints
        assert (m.parents[1:] < np.arange(1, m.num_joints)).all() and m.parents[0] == -1
        assert 0 < m.frame_time < 0.1

        w = m.world_transforms()
        assert np.isfinite(w).all(), f.name
        # rigid bones: joints without position channels stay at |OFFSET| from their parent
        pos = w[..., 3, :3]
        rigid = [j for j in range(1, m.num_joints) if m.position_modes[j] is None]
        bone = np.linalg.norm(pos[:, rigid] - pos[:, m.parents[rigid]], axis=-1)
        np.testing.assert_allclose(
            bone, np.broadcast_to(np.linalg.norm(m.offsets[rigid], axis=-1), bone.shape), atol=1e-9
        )
        # plausible size: the posed extent is comparable with the rest skeleton's
        rest = m.rest_world_transforms()[:, 3, :3]
        rest_size = np.ptp(rest, axis=0).max()
        pose_size = np.ptp(pos.reshape(-1, 3), axis=0).max()
        assert rest_size > 0 and 0.3 * rest_size < pose_size < 5 * rest_size, (f.name, rest_size, pose_size)
        # local rotations agree with scipy's intrinsic Euler angles, joint by joint
        q = m.local_quaternions()
        for j, chans in enumerate(m.channels):
            cols = [m.channel_start[j] + k for k, c in enumerate(chans) if c.endswith("rotation")]
            if len(cols) == 3:
                ref = Rotation.from_euler(m.rotation_orders[j], m.motion[:, cols], degrees=True).as_matrix()
                row = quat_to_matrix(q[:, j], normalize=True)
                np.testing.assert_allclose(row, np.swapaxes(ref, -1, -2), atol=1e-9)


def test_real_mixed_orders_and_names(realdata):
    samba = read_bvh(realdata / "bvh" / "samba_mixed_orders.bvh")
    assert len({o for o in samba.rotation_orders if o}) == 5
    assert all(n.startswith("Beta:") for n in samba.joint_names[1:3])
    jj = read_bvh(realdata / "bvh" / "cmu_jumping_jacks.bvh")
    assert {o for o in jj.rotation_orders if o} == {"ZXY", "ZYX"}
    mix = read_bvh(realdata / "bvh" / "mixamo_prefixed_freebvh.bvh")
    assert all(n.startswith("mixamorig:") for n in mix.joint_names)
    walk = read_bvh(realdata / "bvh" / "cmu_walk.bvh")
    assert walk.frame_time == pytest.approx(0.0083333) and round(walk.fps) == 120


def test_makehuman_delta_positions_keep_legs_apart(realdata):
    path = realdata / "bvh" / "makehuman_tpose_zup.bvh"
    m = read_bvh(path)
    non_root = [mode for j, mode in enumerate(m.position_modes) if m.parents[j] >= 0 and mode]
    assert len(non_root) == 143 and set(non_root) == {"delta"}  # every "CHANNELS 6" but the root's
    height = np.ptp(m.world_positions()[0, :, 2])
    r, left = m.joint_names.index("foot.R"), m.joint_names.index("foot.L")
    apart = np.linalg.norm(m.world_positions()[0, r] - m.world_positions()[0, left])
    assert apart > 0.1 * height
    # feet below the head in Z (Z up)
    assert (
        m.world_positions()[0, r, 2] < m.world_positions()[0, m.joint_names.index("head"), 2] - 0.5 * height
    )
    # read as replacing, the legs collapse (why the detection matters)
    bad = read_bvh(path, position_mode="replace")
    collapsed = np.linalg.norm(bad.world_positions()[0, r] - bad.world_positions()[0, left])
    assert collapsed < 0.02 * height
    assert "143 delta" in m.position_mode_summary()


def test_stage_space_conversion(realdata):
    m = read_bvh(realdata / "bvh" / "makehuman_tpose_zup.bvh")
    sk = to_stage_space(m, scale=2.0, up_axis="z")
    rc = up_axis_rotation("Z")
    np.testing.assert_allclose(rc @ [0, 0, 1], [0, 1, 0])
    expected = m.world_positions() * 2.0 @ rc.T
    np.testing.assert_allclose(sk.world_transforms()[..., 3, :3], expected, atol=1e-9)
    np.testing.assert_allclose(sk.bind[:, 3, :3], 2.0 * m.rest_world_transforms()[:, 3, :3] @ rc.T, atol=1e-9)
    # Y is now up: the head is above the feet
    pos = sk.world_transforms()[0, :, 3, :3]
    assert pos[m.joint_names.index("head"), 1] > pos[m.joint_names.index("foot.R"), 1]
    with pytest.raises(ValueError):
        to_stage_space(m, up_axis="x")
    with pytest.raises(ValueError):
        to_stage_space(m, scale=0.0)


# ---------------------------------------------------------------------- fast path vs reference parser
def _same_motion(a: BVHMotion, b: BVHMotion):
    for name in (
        "path",
        "joint_names",
        "channels",
        "rotation_orders",
        "frame_time",
        "position_modes",
        "line_count",
    ):
        assert getattr(a, name) == getattr(b, name), name
    for name in ("parents", "offsets", "motion", "channel_start"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        np.testing.assert_array_equal(x, y, err_msg=name)
        assert (np.signbit(x) == np.signbit(y)).all(), name  # -0.0 stays -0.0
    assert list(a.end_sites) == list(b.end_sites)
    for j in a.end_sites:
        assert a.end_sites[j].dtype == b.end_sites[j].dtype
        np.testing.assert_array_equal(a.end_sites[j], b.end_sites[j])
        assert a.end_sites[j].shape == b.end_sites[j].shape


def _outcome(fn, text):
    """("ok", motion) or ("error", message, line) of one parser on ``text``."""
    try:
        return ("ok", fn(text, "walk.bvh", "auto"))
    except BVHParseError as e:
        return ("error", str(e), e.line)


def _assert_same_outcome(text):
    got = _outcome(bvh_module.parse_bvh, text)
    want = _outcome(parse_bvh_reference, text)
    assert got[0] == want[0], (text, got, want)
    if got[0] == "ok":
        _same_motion(got[1], want[1])
    else:
        assert got == want, text
    return parse_fast(text, "walk.bvh", "auto") is not None


@pytest.mark.parametrize("eol", ["\n", "\r\n", "\r", "mixed"])
def test_line_ends_parse_identically_and_count_lines(eol):
    text = _with_line_ends(CHAIN, eol)
    m = parse_bvh(text)
    _same_motion(m, parse_bvh_reference(text))
    assert m.line_count == len(CHAIN.split("\n"))
    assert parse_fast(text, "<string>", "auto") is not None  # no fall-back for any line end


def test_fast_path_takes_real_files_and_matches_reference(realdata):
    for f in _real_files(realdata):
        text = f.read_bytes().decode("utf-8")
        for mode in ("auto", "replace", "delta"):
            fast = parse_fast(text, str(f), mode)
            assert fast is not None, f.name  # a usual file must not fall back to the slow parser
            _same_motion(fast, parse_bvh_reference(text, str(f), mode))
        _same_motion(read_bvh(f), parse_bvh_reference(text, str(f)))


_MUTATION_TOKENS = [
    "{",
    "}",
    "}}",
    "JOINT",
    "ROOT",
    "End",
    "Site",
    "OFFSET",
    "CHANNELS",
    "MOTION",
    "motion",
    "Frames:",
    "Frame",
    "Time:",
    "joint",
    "offset",
    "Xrotation",
    "xrotation",
    "Xposition",
    "3",
    "6",
    "7",
    "-1",
    "1.5",
    "1e999",
    "nan",
    "1_0",
    "0x10",
    ".",
    "-",
    "+.5e-3",
    "\u0663",
    "{x",
    "a b",
    "\t",
    "\n",
    "\r",
    "\r\n",
    "\n\n",
    "\x0c",
    "\x85",
]


def _mutate(text, rng):
    """One random edit of a BVH text at a token boundary (delete, insert, replace, join or split)."""
    spans = [m.span() for m in re.finditer(r"\S+", text)]
    a, b = spans[rng.integers(len(spans))]
    tok = _MUTATION_TOKENS[rng.integers(len(_MUTATION_TOKENS))]
    kind = rng.integers(6)
    if kind == 0:
        return text[:a] + text[b:]  # delete a token
    if kind == 1:
        return text[:a] + tok + " " + text[a:]  # insert a token before another
    if kind == 2:
        return text[:a] + tok + text[b:]  # replace a token
    if kind == 3:
        return text[:b] + tok + text[b:]  # glue something to a token's end
    if kind == 4:  # change the whitespace after a token
        c = b + len(text[b:]) - len(text[b:].lstrip())
        return text[:b] + rng.choice([" ", "\n", "\r\n", "\t", "\n \n", ""]) + text[c:]
    return text[:a] + text[a:b].lower() + text[b:]  # lower-case a token


def test_fuzzed_texts_parse_like_the_reference():
    """Random edits of valid files: parse_bvh must give the reference parser's result or its exact error."""
    rng = np.random.default_rng(5)
    bases = [
        CHAIN,
        CHAIN.replace("\n", "\r\n"),
        _with_line_ends(CHAIN, "mixed"),
        _with_position_values("0.1 0.2 0"),
    ]
    fast = total = 0
    for base in bases:
        for _ in range(400):
            text = base
            for _ in range(rng.integers(1, 3)):
                text = _mutate(text, rng)
            fast += _assert_same_outcome(text)
            total += 1
    assert 0.05 * total < fast < 0.95 * total  # both paths were exercised


def test_fuzzed_real_header_parses_like_the_reference(realdata):
    text = (realdata / "bvh" / "bvhio_example.bvh").read_bytes().decode("utf-8")
    rng = np.random.default_rng(7)
    fast = 0
    for _ in range(150):
        fast += _assert_same_outcome(_mutate(text, rng))
    assert fast > 10


def test_latin1_file_reads(tmp_path):
    # not UTF-8: decoded as Latin-1 (the name keeps its accented letter), values as in a UTF-8 file
    text = "HIERARCHY\nROOT h\xe9\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n End Site\n {\n  OFFSET 0 1 0\n }\n}\nMOTION\nFrames: 2\nFrame Time: 0.1\n1 2 3\n4 5 6.5\n"
    path = tmp_path / "latin1.bvh"
    path.write_bytes(text.encode("latin-1"))
    m = read_bvh(path)
    assert m.joint_names == ["h\xe9"]
    np.testing.assert_array_equal(m.motion, [[1, 2, 3], [4, 5, 6.5]])
    assert m.line_count == text.count("\n") + 1


def test_position_modes_follow_the_documented_rule():
    # per joint: "delta" exactly when |v| < 0.5 |v - offset| over its position axes, v the first frame
    rng = np.random.default_rng(3)
    for trial in range(300):
        F = int(rng.integers(0, 6))
        motion = rng.normal(size=(F, 9)) * rng.choice([0.01, 1.0, 100.0])
        offsets = rng.normal(size=(3, 3)) * rng.choice([0.0, 0.01, 1.0, 100.0])
        if trial % 7 == 0:
            motion[:, 3:6] = offsets[1] * 0.75  # near the boundary |v| = 0.5 |v - o| ... and beyond
        cols, axes = [3, 4, 5][: 1 + trial % 3], [2, 0, 1][: 1 + trial % 3]
        joints = [1] * len(cols)
        got = position_modes_of_columns(offsets, motion, cols, joints, axes, 3)
        v = motion[0, cols] if F else np.zeros(len(cols))
        want = "delta" if np.linalg.norm(v) < 0.5 * np.linalg.norm(v - offsets[1, axes]) else "replace"
        assert got == [None, want, None]


def test_channel_order_of_positions_and_rotations_does_not_matter():
    """Some exporters list a joint's rotation channels before its position channels; a joint's local
    transform is still its translation, then its rotations in the order listed (as Blender reads it):
    the same motion with its columns in the other order gives the same world transforms."""
    rng = np.random.default_rng(3)
    values = rng.uniform(-40, 40, size=(4, 9)).round(4)

    def text(root_channels, cols):
        rows = "\n".join(" ".join(f"{v:.4f}" for v in row[cols]) for row in values)
        return (
            f"HIERARCHY\nROOT Hips\n{{\n  OFFSET 0 0 0\n  CHANNELS 6 {root_channels}\n  JOINT Spine\n  {{\n"
            "    OFFSET 0 10 0\n    CHANNELS 3 Zrotation Xrotation Yrotation\n    End Site\n    {\n"
            "      OFFSET 0 5 0\n    }\n  }\n}\n"
            f"MOTION\nFrames: 4\nFrame Time: 0.04\n{rows}\n"
        )

    first = parse_bvh(text("Xposition Yposition Zposition Zrotation Xrotation Yrotation", np.arange(9)))
    last = parse_bvh(
        text(
            "Zrotation Xrotation Yrotation Xposition Yposition Zposition",
            np.array([3, 4, 5, 0, 1, 2, 6, 7, 8]),
        )
    )
    assert last.rotation_orders == first.rotation_orders == ["ZXY", "ZXY"]
    np.testing.assert_allclose(last.world_transforms(), first.world_transforms(), rtol=0, atol=1e-12)
    # and the root really moves by those positions
    np.testing.assert_allclose(first.world_positions()[:, 0], values[:, :3], atol=1e-12)
