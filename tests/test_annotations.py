"""2D joint annotations: AnimatedDrawings char_cfg.yaml and the JSON equivalent."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from charanim_usd.errors import CorrespondenceError
from charanim_usd.fit.annotations import (
    ANIMATED_DRAWINGS_ROLES,
    annotation_roles,
    pixels_to_y_up,
)
from charanim_usd.fit.landmarks import screen_roles
from charanim_usd.io.annotations import read_annotations


@pytest.mark.parametrize(
    "char,count,size", [("char1", 16, (508, 602)), ("char2", 16, (333, 392)), ("char5", 28, (257, 279))]
)
def test_read_char_cfg(realdata, char, count, size):
    path = realdata / "images" / char / "char_cfg.yaml"
    ann = read_annotations(path)
    raw = yaml.safe_load(path.read_text())
    assert len(ann.joints) == count == len(raw["skeleton"])
    assert (ann.width, ann.height) == size == (raw["width"], raw["height"])
    assert ann.joints["root"] == ann.joints["hip"]  # AnimatedDrawings puts both at the pelvis
    for entry in raw["skeleton"]:
        assert ann.joints[entry["name"]] == tuple(float(v) for v in entry["loc"])
        assert ann.parents[entry["name"]] == entry["parent"]
    for x, y in ann.joints.values():
        assert 0 <= x < ann.width and 0 <= y < ann.height


@pytest.mark.parametrize("char", ["char1", "char2"])
def test_left_is_the_characters_left(realdata, char):
    """The drawings face the viewer: AnimatedDrawings left_* joints lie on the screen-right side."""
    ann = read_annotations(realdata / "images" / char / "char_cfg.yaml")
    for part in ("hand", "elbow", "shoulder", "hip", "knee", "foot"):
        assert ann.joints[f"left_{part}"][0] > ann.joints[f"right_{part}"][0]
    scr = screen_roles(annotation_roles(ann, pixels_to_y_up(ann.height)))
    np.testing.assert_allclose(
        scr["screen_right_hand"], [ann.joints["left_hand"][0], ann.height - ann.joints["left_hand"][1]]
    )
    np.testing.assert_allclose(
        scr["screen_left_foot"], [ann.joints["right_foot"][0], ann.height - ann.joints["right_foot"][1]]
    )
    # neck is the head centre in AnimatedDrawings: the 'head' role, above the torso (y up)
    assert scr["head"][1] > scr["chest"][1] > scr["pelvis"][1]


def test_six_arms_keep_one_arm_per_side(realdata):
    ann = read_annotations(realdata / "images" / "char5" / "char_cfg.yaml")
    roles = annotation_roles(ann, pixels_to_y_up(ann.height))
    torso_x = ann.joints["torso"][0]
    for side in ("left", "right"):
        nums = [k[len(f"{side}_hand") :] for k in ann.joints if k.startswith(f"{side}_hand")]
        assert len(nums) == 3
        far = max(nums, key=lambda k: abs(ann.joints[f"{side}_hand{k}"][0] - torso_x))
        for part in ("hand", "elbow", "shoulder"):  # the whole arm comes from the same limb number
            x, y = ann.joints[f"{side}_{part}{far}"]
            np.testing.assert_allclose(roles[f"{side}_{part}"], [x, ann.height - y])


def test_json_equivalent_matches_yaml(realdata, tmp_path):
    src = read_annotations(realdata / "images" / "char2" / "char_cfg.yaml")
    path = tmp_path / "char2.json"
    path.write_text(
        json.dumps(
            {
                "width": src.width,
                "height": src.height,
                "joints": {k: list(v) for k, v in src.joints.items()},
                "parents": src.parents,
            }
        )
    )
    ann = read_annotations(path)
    assert (ann.width, ann.height) == (src.width, src.height)
    assert ann.joints == src.joints and ann.parents == src.parents
    assert set(ANIMATED_DRAWINGS_ROLES) <= set(ann.joints)


def test_json_without_parents(tmp_path):
    path = tmp_path / "a.json"
    path.write_text('{"width": 10, "height": 20, "joints": {"neck": [3, 4], "left_hand": [9, 5.5]}}')
    ann = read_annotations(path)
    assert ann.joints == {"neck": (3.0, 4.0), "left_hand": (9.0, 5.5)}
    assert ann.parents == {"neck": None, "left_hand": None}
    roles = annotation_roles(ann, pixels_to_y_up(20))
    np.testing.assert_allclose(roles["head"], [3.0, 16.0])
    np.testing.assert_allclose(roles["left_hand"], [9.0, 14.5])


BAD_YAML = [
    ("width: 10\nheight: [1, 2\n", r"bad\.yaml:\d+: not valid YAML"),
    ("height: 5\nskeleton:\n- {name: a, loc: [1, 2], parent: null}\n", r"bad\.yaml: missing key 'width'"),
    ("width: 0\nheight: 5\nskeleton: []\n", r"bad\.yaml: 'width' must be a positive integer"),
    ("width: 4\nheight: 5\nskeleton: []\n", r"bad\.yaml: 'skeleton' must be a non-empty list"),
    (
        "width: 4\nheight: 5\nskeleton:\n- {name: a, loc: [1], parent: null}\n",
        r"bad\.yaml: skeleton\[0\]\.loc \('a'\)",
    ),
    (
        "width: 4\nheight: 5\nskeleton:\n- {name: a, parent: null}\n",
        r"bad\.yaml: skeleton\[0\] \('a'\) has no 'loc'",
    ),
    (
        "width: 4\nheight: 5\nskeleton:\n- {name: a, loc: [1, x], parent: null}\n",
        r"skeleton\[0\]\.loc \('a'\)\[1\] must be a finite number",
    ),
    (
        "width: 4\nheight: 5\nskeleton:\n- {name: a, loc: [1, 2], parent: b}\n",
        r"bad\.yaml: joint 'a' has unknown parent 'b'",
    ),
    (
        "width: 4\nheight: 5\nskeleton:\n- {name: a, loc: [1, 2]}\n- {name: a, loc: [1, 2]}\n",
        r"skeleton\[1\]: joint 'a' appears twice",
    ),
    ("- 1\n- 2\n", r"bad\.yaml: expected a mapping"),
]


@pytest.mark.parametrize("text,pattern", BAD_YAML)
def test_bad_yaml_names_file_and_key(tmp_path, text, pattern):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(CorrespondenceError, match=pattern):
        read_annotations(path)


BAD_JSON = [
    ('{"width": 4,\n "height": 5,\n "joints": {"a": [1, 2],}}', r"bad\.json:3: not valid JSON"),
    ('{"width": 4, "height": 5}', r"bad\.json: 'joints' must be a non-empty object"),
    ('{"width": 4, "height": 5, "joints": {"a": [1, 2, 3]}}', r"bad\.json: joints\.a must be a pair"),
    (
        '{"width": 4, "height": 5, "joints": {"a": [1, 2]}, "parents": {"b": "a"}}',
        r"bad\.json: parents\.b: no such joint",
    ),
    (
        '{"width": 4.5, "height": 5, "joints": {"a": [1, 2]}}',
        r"bad\.json: 'width' must be a positive integer",
    ),
]


@pytest.mark.parametrize("text,pattern", BAD_JSON)
def test_bad_json_names_file_and_key(tmp_path, text, pattern):
    path = tmp_path / "bad.json"
    path.write_text(text)
    with pytest.raises(CorrespondenceError, match=pattern):
        read_annotations(path)


def test_missing_and_unknown_files(tmp_path):
    with pytest.raises(CorrespondenceError, match=r"nope\.yaml: annotation file not found"):
        read_annotations(tmp_path / "nope.yaml")
    other = tmp_path / "cfg.txt"
    other.write_text("width: 1")
    with pytest.raises(CorrespondenceError, match=r"cfg\.txt: unknown annotation format '\.txt'"):
        read_annotations(other)


def test_bad_mapping_shape_is_refused(tmp_path):
    path = tmp_path / "a.json"
    path.write_text('{"width": 10, "height": 20, "joints": {"neck": [3, 4]}}')
    ann = read_annotations(path)
    with pytest.raises(CorrespondenceError, match=r"a\.json: pixel -> front mapping returned shape"):
        annotation_roles(ann, lambda p: p[:, :1])
