"""Property-based tests (hypothesis) of the readers of untrusted text: the BVH reader and the manifest
loader (with the bounded YAML/JSON loader under it).

For any generated BVH the reader returns exactly the hierarchy and values written, the fast path and
the reference parser agree, and any mutation of the text gives a BVHMotion or a BVHParseError, never
another exception; any data gives jobs or a ManifestError.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from charanim_usd.anim.bvh import BVHMotion, parse_bvh
from charanim_usd.anim.bvh.parser import parse_bvh_reference
from charanim_usd.batch.manifest import load_manifest
from charanim_usd.errors import BVHParseError, CharanimError, ManifestError
from charanim_usd.io.safeload import loads_json, loads_yaml

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
ROTATIONS = ["Xrotation", "Yrotation", "Zrotation"]
POSITIONS = ["Xposition", "Yposition", "Zposition"]


@st.composite
def bvh_files(draw):
    """(text, parents, channel counts, motion values) of a valid BVH file."""
    n = draw(st.integers(1, 7))
    parents = [-1] + [draw(st.integers(0, j - 1)) for j in range(1, n)]
    channels = []
    for j in range(n):
        rot = draw(st.permutations(ROTATIONS))
        channels.append((POSITIONS + rot) if j == 0 or draw(st.booleans()) else rot)
    frames = draw(st.integers(0, 4))
    count = sum(len(c) for c in channels)
    number = st.decimals(min_value=-1000, max_value=1000, places=3, allow_nan=False, allow_infinity=False)
    values = [[float(draw(number)) for _ in range(count)] for _ in range(frames)]
    offsets = [[float(draw(number)) for _ in range(3)] for _ in range(n)]
    children = {j: [k for k in range(n) if parents[k] == j] for j in range(n)}
    lines = ["HIERARCHY"]

    def node(j, depth):
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if j == 0 else 'JOINT'} j{j}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}  OFFSET {' '.join(f'{v:.3f}' for v in offsets[j])}")
        lines.append(f"{pad}  CHANNELS {len(channels[j])} {' '.join(channels[j])}")
        for k in children[j]:
            node(k, depth + 1)
        if not children[j]:
            lines.extend([f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET 0 1 0", f"{pad}  }}"])
        lines.append(f"{pad}}}")

    node(0, 0)
    lines += ["MOTION", f"Frames: {frames}", "Frame Time: 0.033333"]
    lines += [" ".join(f"{v:.3f}" for v in row) for row in values]
    # the parser's joint order is depth-first, the order node() writes them in
    order = []

    def visit(j):
        order.append(j)
        for k in children[j]:
            visit(k)

    visit(0)
    return "\n".join(lines) + "\n", parents, order, channels, np.array(values).reshape(frames, count), offsets


@SETTINGS
@given(bvh_files())
def test_the_bvh_reader_returns_what_was_written(case):
    text, parents, order, channels, values, offsets = case
    m = parse_bvh(text)
    assert m.joint_names == [f"j{j}" for j in order]
    where = {j: i for i, j in enumerate(order)}
    assert [int(p) for p in m.parents] == [-1 if parents[j] < 0 else where[parents[j]] for j in order]
    assert np.allclose(m.offsets, [offsets[j] for j in order], atol=5e-4)
    # the motion's columns are in file order, which is the depth-first order written
    assert m.motion.shape == values.shape and np.allclose(m.motion, values, atol=5e-4)
    ref = parse_bvh_reference(text)
    assert np.array_equal(ref.motion, m.motion) and np.array_equal(ref.offsets, m.offsets)


def _outcome(parse, text):
    try:
        m = parse(text)
    except BVHParseError as exc:
        return ("error", str(exc))
    assert isinstance(m, BVHMotion)
    return ("ok", m.joint_names, m.motion.tobytes(), m.offsets.tobytes(), m.frame_time)


@SETTINGS
@given(bvh_files(), st.data())
def test_a_mutated_bvh_is_read_or_refused_with_a_bvh_error(case, data):
    text = case[0]
    k = data.draw(st.integers(0, len(text)))
    kind = data.draw(st.sampled_from(["cut", "delete", "insert", "replace_token"]))
    if kind == "cut":
        text = text[:k]
    elif kind == "delete":
        text = text[:k] + text[k + data.draw(st.integers(1, 20)) :]
    elif kind == "insert":
        junk = data.draw(
            st.sampled_from(["{", "}", "JOINT x", "nan", "1e999", "\n", " ", "-", "Frames: 9", "\x00", "é"])
        )
        text = text[:k] + junk + text[k:]
    else:
        tokens = text.split(" ")
        i = data.draw(st.integers(0, len(tokens) - 1))
        tokens[i] = data.draw(st.text(max_size=6))
        text = " ".join(tokens)
    fast, ref = _outcome(parse_bvh, text), _outcome(parse_bvh_reference, text)
    assert fast == ref


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-5, 5) | st.floats(allow_nan=False) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=30,
)
manifest_keys = st.sampled_from(
    ["version", "defaults", "templates", "characters", "motions", "name", "image", "file", "x"]
)


@SETTINGS
@given(st.dictionaries(manifest_keys, json_values, max_size=5))
def test_any_manifest_data_gives_jobs_or_a_manifest_error(doc):
    try:
        jobs = load_manifest(doc, base="/nonexistent")
    except ManifestError:
        return
    assert isinstance(jobs, list)


@SETTINGS
@given(json_values)
def test_the_bounded_loaders_read_json_and_yaml_back(value):
    text = json.dumps(value)
    assert loads_json(text) == value
    # YAML (a superset of JSON) reads it too, but for floats (spelt differently) and characters past
    # U+FFFF (JSON escapes them as surrogate pairs, which YAML keeps as two characters)
    wide = max(map(ord, json.dumps(value, ensure_ascii=False)), default=0) > 0xFFFF
    if not (_has_float(value) or wide):
        assert loads_yaml(text) == value


def _has_float(value):
    if isinstance(value, float):
        return True
    if isinstance(value, dict):
        return any(_has_float(v) for v in value.values())
    if isinstance(value, list):
        return any(_has_float(v) for v in value)
    return False


@SETTINGS
@given(st.text(max_size=200))
def test_any_yaml_text_is_read_or_refused_with_a_package_error(text):
    try:
        loads_yaml(text, "m.yaml")
    except CharanimError as exc:
        assert str(exc).startswith("m.yaml")


@SETTINGS
@given(
    st.dictionaries(st.text("abcdef", min_size=1, max_size=4), st.integers(), min_size=1, max_size=5),
    st.data(),
)
def test_a_duplicate_key_is_refused(doc, data):
    key = data.draw(st.sampled_from(sorted(doc)))
    body = "".join(f"{json.dumps(k)}: {v}\n" for k, v in doc.items())
    with pytest.raises(CharanimError, match="duplicate key"):
        loads_yaml(body + f"{json.dumps(key)}: 0\n", "m.yaml")
    with pytest.raises(CharanimError, match="duplicate key"):
        loads_json(
            "{"
            + ", ".join([*(f"{json.dumps(k)}: {v}" for k, v in doc.items()), f"{json.dumps(key)}: 0"])
            + "}"
        )


@st.composite
def small_images(draw):
    """(uint8 pixels (H, W, C), working pixel limit) with a limit that forces a downscale."""
    h, w, c = draw(st.integers(2, 14)), draw(st.integers(2, 14)), draw(st.sampled_from([1, 3, 4]))
    flat = draw(st.lists(st.integers(0, 255), min_size=h * w * c, max_size=h * w * c))
    top = draw(st.integers(1, max(1, (h * w) // 2)))
    return np.array(flat, dtype=np.uint8).reshape(h, w, c), top


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(small_images())
def test_a_drawing_past_the_working_resolution_reads_as_its_block_means(case):
    """The banded downscale against a direct mean over f x f blocks (colour weighted by alpha),
    f the smallest factor within the limit."""
    import os
    import tempfile

    from charanim_usd.io.image import read_image, read_image_size, working_scale, write_image

    pixels, top = case
    h, w, c = pixels.shape
    old = os.environ.get("CHARANIM_MAX_WORK_PIXELS")
    os.environ["CHARANIM_MAX_WORK_PIXELS"] = str(top)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            path = write_image(f"{tmp}/d.png", pixels)
            got, info = read_image(path)
            size = read_image_size(path, working=True)
            f = working_scale(w, h)
    finally:
        if old is None:
            del os.environ["CHARANIM_MAX_WORK_PIXELS"]
        else:
            os.environ["CHARANIM_MAX_WORK_PIXELS"] = old
    assert (w // f) * (h // f) <= top and (f == 1 or (w // (f - 1)) * (h // (f - 1)) > top)
    blocks = pixels[: h // f * f, : w // f * f].astype(np.float64) / 255.0
    blocks = blocks.reshape(h // f, f, w // f, f, c)
    want = blocks.mean(axis=(1, 3))
    if c == 4:
        a = blocks[..., 3:]
        mean_a = a.mean(axis=(1, 3))
        weighted = (blocks * a).mean(axis=(1, 3)) / np.where(mean_a > 0, mean_a, 1.0)
        want = np.where(mean_a > 0, weighted, want)
        want[..., 3] = mean_a[..., 0]
    assert info.scale == f and got.shape == want.shape == (h // f, w // f, c)
    assert size == (w // f, h // f) and (info.width, info.height) == size
    np.testing.assert_allclose(got, want, atol=2e-6)
