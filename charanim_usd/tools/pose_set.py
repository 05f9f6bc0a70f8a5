"""A deterministic set of posed drawings with their true 2D joints, made from a template.

Each case poses the template's limbs in the front plane (:mod:`charanim_usd.fit.posing`: arms from
80 degrees below to 80 above the horizontal, legs apart and crossed, bent elbows and knees),
stretches the result horizontally (other proportions), and draws it either as an RGBA silhouette with
a striped texture (the posed mesh's front projection) or as a stick figure (bones as 3-8 px strokes, a
disc for the head). The true joints are the posed skeleton's, in the drawing's pixels, by joint role
(:func:`charanim_usd.fit.landmarks.joint_roles`), so drawings made from one template can be compared
with a fit of the other. No randomness: the same call gives the same images.

``python -m charanim_usd.tools.pose_set TEMPLATE OUTDIR`` writes the PNGs and ``truth.json``.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from charanim_usd.core.raster import rasterize_triangles
from charanim_usd.fit.landmarks import joint_roles
from charanim_usd.fit.pipeline import template_arrays
from charanim_usd.fit.posing import solve_front_pose

__all__ = ["PoseCase", "CASES", "STICK_CASES", "draw_pose_case", "write_pose_set"]

HEIGHT_PX = 512
FIGURE_PX = 440


@dataclass(frozen=True)
class PoseCase:
    """One posed drawing.

    ``arms`` (left, right): upper-arm elevation above the horizontal, degrees; ``elbows``: forearm bend
    (positive turns the forearm up); ``legs``: thigh angle out from the vertical (negative crosses it
    over); ``knees``: shin bend (positive turns the shin outwards); ``stretch``: horizontal scale of
    the drawing; ``stroke``: stick-figure stroke width in pixels, 0 for a silhouette.
    """

    name: str
    arms: tuple = (0.0, 0.0)
    elbows: tuple = (0.0, 0.0)
    legs: tuple = (5.0, 5.0)
    knees: tuple = (0.0, 0.0)
    stretch: float = 1.0
    stroke: float = 0.0


CASES: tuple[PoseCase, ...] = (
    PoseCase("tpose"),
    PoseCase("arms_down_80", arms=(-80, -80), legs=(3, 3)),
    PoseCase("arms_down_50", arms=(-50, -50)),
    PoseCase("arms_down_30", arms=(-30, -30), stretch=1.15),
    PoseCase("arms_up_30", arms=(30, 30)),
    PoseCase("arms_up_60", arms=(60, 60), stretch=0.9),
    PoseCase("arms_up_80", arms=(80, 80)),
    PoseCase("wave", arms=(60, -60), elbows=(40, 0)),
    PoseCase("elbows_up", arms=(0, 0), elbows=(80, 80)),
    PoseCase("elbows_down", arms=(20, 20), elbows=(-70, -70), stretch=1.1),
    PoseCase("legs_apart_25", legs=(25, 25)),
    PoseCase("legs_apart_40", arms=(-40, -40), legs=(40, 40), stretch=0.9),
    PoseCase("legs_crossed", arms=(-20, -20), legs=(-8, -8)),
    PoseCase("knees_bent", legs=(25, 25), knees=(-35, -35)),
    PoseCase("star", arms=(45, 45), legs=(30, 30), stretch=1.2),
    PoseCase("asym", arms=(70, -40), elbows=(30, -30), legs=(30, 8), knees=(-20, 0)),
)

STICK_CASES: tuple[PoseCase, ...] = (
    PoseCase("stick_tpose", stroke=6),
    PoseCase("stick_raised", arms=(55, 55), legs=(20, 20), stroke=4),
    PoseCase("stick_down", arms=(-60, -60), legs=(15, 15), stroke=8),
    PoseCase("stick_wave", arms=(70, -20), elbows=(30, 0), legs=(25, 25), stroke=3),
)


def _direction(degrees: float, side: float, down: bool) -> np.ndarray:
    a = np.radians(degrees)
    if down:  # from the vertical, outwards
        return np.array([side * np.sin(a), -np.cos(a)])
    return np.array([side * np.cos(a), np.sin(a)])


def _turn(v: np.ndarray, degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    c, s = np.cos(a), np.sin(a)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def _targets(joints, roles, case: PoseCase) -> dict:
    """The case's joints by role: the rest bone lengths along the case's directions."""
    targets = {}
    for k, side_name in enumerate(("left", "right")):
        r = {n: roles.get(f"{side_name}_{n}") for n in ("shoulder", "elbow", "hand", "upleg", "knee", "foot")}
        if any(v is None for v in r.values()):
            continue
        side = np.sign(joints[r["hand"], 0] - joints[r["shoulder"], 0]) or 1.0
        for root, mid, tip, first, bend, down in (
            ("shoulder", "elbow", "hand", case.arms[k], case.elbows[k], False),
            ("upleg", "knee", "foot", case.legs[k], case.knees[k], True),
        ):
            a, b, c = joints[r[root], :2], joints[r[mid], :2], joints[r[tip], :2]
            d1 = _direction(first, side, down)
            d2 = _turn(d1, side * bend)
            targets[f"{side_name}_{root}"] = a
            targets[f"{side_name}_{mid}"] = a + np.linalg.norm(b - a) * d1
            targets[f"{side_name}_{tip}"] = targets[f"{side_name}_{mid}"] + np.linalg.norm(c - b) * d2
    return targets


def _stripes(px, py):
    return (np.floor((px + py) / 24) % 2).astype(np.float32)


def _capsules(shape, segments, radius) -> np.ndarray:
    h, w = shape
    py, px = np.mgrid[0:h, 0:w] + 0.5
    inside = np.zeros(shape, dtype=bool)
    for (x0, y0), (x1, y1) in segments:
        dx, dy = x1 - x0, y1 - y0
        ll = dx * dx + dy * dy
        t = np.clip(((px - x0) * dx + (py - y0) * dy) / ll, 0, 1) if ll > 0 else 0.0
        inside |= np.hypot(px - (x0 + t * dx), py - (y0 + t * dy)) <= radius
    return inside


_STICK_BONES = (
    ("pelvis", "neck"),
    ("neck", "head"),
    ("neck", "left_shoulder"),
    ("neck", "right_shoulder"),
    ("left_shoulder", "left_elbow"),
    ("left_elbow", "left_hand"),
    ("right_shoulder", "right_elbow"),
    ("right_elbow", "right_hand"),
    ("pelvis", "left_upleg"),
    ("pelvis", "right_upleg"),
    ("left_upleg", "left_knee"),
    ("left_knee", "left_foot"),
    ("right_upleg", "right_knee"),
    ("right_knee", "right_foot"),
)


def draw_pose_case(template, case: PoseCase):
    """The drawing of a case and its true joints.

    Parameters
    ----------
    template : Template
        Read by :func:`charanim_usd.usd.template.read_template` (normalized weights are used).
    case : PoseCase

    Returns
    -------
    rgba : ndarray, shape (512, W, 4), float32
        Straight alpha in [0, 1]; y down.
    joints : dict of str -> [x, y]
        True joint positions in pixels (x right, y down) by role, plus ``head_centre`` for a stick
        figure's head disc.
    """
    tpl = template.normalized()
    front, faces, _, ji, jw = template_arrays(tpl)
    joints = tpl.to_front(tpl.joint_positions())
    roles = joint_roles(tpl.joint_names, tpl.parents)
    if "pelvis" not in roles and "left_upleg" in roles:
        roles["pelvis"] = int(tpl.parents[roles["left_upleg"]])
    pose, _ = solve_front_pose(joints, tpl.parents, roles, _targets(joints, roles, case))
    pts = pose.pose(front, ji, jw)[:, :2] * [case.stretch, 1.0]
    pj = pose.joints[:, :2] * [case.stretch, 1.0]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    scale = FIGURE_PX / (hi[1] - lo[1])
    margin = (HEIGHT_PX - FIGURE_PX) / 2
    width = int(np.ceil((hi[0] - lo[0]) * scale + 2 * margin))

    def to_px(p):
        return np.column_stack([(p[:, 0] - lo[0]) * scale + margin, (hi[1] - p[:, 1]) * scale + margin])

    truth = {r: to_px(pj[j][None])[0].round(3).tolist() for r, j in roles.items()}
    shape = (HEIGHT_PX, width)
    if case.stroke:
        head = np.asarray(truth["head"])
        r_head = 0.075 * FIGURE_PX
        centre = head - [0.0, 0.5 * r_head]
        segs = [(truth[a], truth[b]) for a, b in _STICK_BONES if a in truth and b in truth]
        inside = _capsules(shape, segs, case.stroke / 2)
        py, px = np.mgrid[0 : shape[0], 0 : shape[1]] + 0.5
        inside |= np.hypot(px - centre[0], py - centre[1]) <= r_head
        truth["head_centre"] = centre.round(3).tolist()
    else:
        _, x, y, _ = rasterize_triangles(to_px(pts)[faces], width, HEIGHT_PX)
        inside = np.zeros(shape, dtype=bool)
        inside[y, x] = True
    py, px = np.mgrid[0 : shape[0], 0 : shape[1]] + 0.5
    stripes = _stripes(px, py)
    rgba = np.zeros(shape + (4,), dtype=np.float32)
    rgba[..., 0] = 0.85 - 0.5 * stripes
    rgba[..., 1] = 0.35 + 0.4 * stripes
    rgba[..., 2] = 0.25 + 0.1 * (py / HEIGHT_PX)
    rgba[..., 3] = inside
    rgba[..., :3] *= inside[..., None]
    return rgba, truth


def write_pose_set(template, out_dir, prefix: str = "", cases=CASES + STICK_CASES) -> dict:
    """Write every case as ``OUTDIR/<prefix><name>.png`` and all true joints into ``truth.json``
    (merged with what is there). Returns name -> {"image": path, "joints": ..., "stroke": ...}."""
    from charanim_usd.io.image import write_image

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    index_path = out / "truth.json"
    index = json.loads(index_path.read_text()) if index_path.exists() else {}
    for case in cases:
        rgba, truth = draw_pose_case(template, case)
        path = out / f"{prefix}{case.name}.png"
        write_image(path, rgba)
        index[f"{prefix}{case.name}"] = {"image": str(path), "joints": truth, "stroke": case.stroke}
    index_path.write_text(json.dumps(index, indent=1, sort_keys=True))
    return index


if __name__ == "__main__":  # pragma: no cover - a convenience for looking at the set
    from charanim_usd.usd.template import read_template

    write_pose_set(read_template(sys.argv[1]), sys.argv[2], sys.argv[3] if len(sys.argv) > 3 else "")
