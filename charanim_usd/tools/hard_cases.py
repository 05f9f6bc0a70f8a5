"""Synthetic hard drawings for the quality gate's tests: figures far from the template's T-pose,
stick figures, figures with more arms than the template (and antennae), a four-legged animal, a
blob, two figures side by side.

Each drawing is built from capsules (segments with a radius) and discs, filled with a striped
pattern and given an alpha channel, at a fixed size: deterministic, no randomness. Run as a script
to write them as PNGs: ``python -m charanim_usd.tools.hard_cases OUTDIR``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

__all__ = ["CASES", "HUMANOID", "draw_case", "write_cases"]

SIZE = (512, 512)  # width, height

# Each case: discs (x, y, r) and capsules (x0, y0, x1, y1, r) in pixels of a 512 x 512 image, y down.
_HEAD = [(256, 80, 42)]


def _humanoid(arm_angle_deg: float, leg_spread: float, limb_r: float, body_r: float, head=_HEAD):
    """A standing figure: head, trunk, two arms at ``arm_angle_deg`` above horizontal, two legs."""
    a = np.radians(arm_angle_deg)
    neck = head[0][1] + head[0][2] - 4  # the trunk starts inside the head
    caps = [(256, neck, 256, 290, body_r)]  # trunk
    for s in (-1, 1):
        sx, sy = 256 + s * min(30, 0.6 * body_r), 150  # shoulders and hips inside the trunk
        caps.append((sx, sy, sx + s * 150 * np.cos(a), sy - 150 * np.sin(a), limb_r))
        hx = 256 + s * min(22, 0.5 * body_r)
        caps.append((hx, 290, hx + s * leg_spread, 480, limb_r))
    return list(head), caps


def _extra_arms(pairs, antennae: bool = False):
    """The T-posed figure with ``pairs`` more pairs of arms below its own (shoulders lower on the
    trunk, pointing down and out) and, with ``antennae``, two thin antennae on the head."""
    discs, caps = _humanoid(0, 40, 16, 48)
    for k in range(pairs):
        y = 200 + 45 * k
        a = np.radians(-25 - 15 * k)
        for s in (-1, 1):
            caps.append((256 + s * 30, y, 256 + s * (30 + 140 * np.cos(a)), y - 140 * np.sin(a), 14))
    if antennae:
        for s in (-1, 1):
            caps.append((256 + s * 20, 50, 256 + s * 75, 8, 5))
    return discs, caps


CASES = {
    # a figure posed like the template (the control): must pass
    "tpose": _humanoid(0, 40, 16, 48),
    "arms_down": _humanoid(-70, 30, 18, 50),
    # more limbs than a humanoid template has: fitted without them, named by the gate
    "four_arms": _extra_arms(1),
    "six_arms_antennae": _extra_arms(2, antennae=True),
    "arms_raised": _humanoid(60, 40, 16, 48),
    "legs_apart": _humanoid(10, 110, 18, 50),
    "stick_raised": _humanoid(55, 45, 3, 4, head=[(256, 80, 36)]),
    "stick_tpose": _humanoid(0, 40, 4, 5, head=[(256, 80, 36)]),
    "quadruped": (
        [(96, 170, 40)],
        [
            (150, 230, 380, 230, 55),  # body
            (110, 180, 160, 220, 25),  # neck
            (170, 260, 170, 440, 15),
            (215, 260, 215, 440, 15),
            (330, 260, 330, 440, 15),
            (375, 260, 375, 440, 15),
            (400, 210, 470, 150, 8),  # tail
        ],
    ),
    "blob": ([(256, 260, 170)], [(180, 260, 330, 260, 160)]),
    "two_figures": (
        [(140, 90, 35), (372, 90, 35)],
        [
            (140, 130, 140, 290, 36),
            (140, 150, 40, 160, 12),
            (140, 150, 240, 160, 12),
            (130, 290, 110, 480, 14),
            (150, 290, 170, 480, 14),
            (372, 130, 372, 290, 36),
            (372, 150, 272, 160, 12),
            (372, 150, 472, 160, 12),
            (362, 290, 342, 480, 14),
            (382, 290, 402, 480, 14),
        ],
    ),
}

#: Cases that are humanoids (to be fitted, not refused).
HUMANOID = ("tpose", "arms_down", "arms_raised", "legs_apart", "stick_raised", "stick_tpose")


def _segment_distance(px, py, x0, y0, x1, y1):
    dx, dy = x1 - x0, y1 - y0
    ll = dx * dx + dy * dy
    t = np.clip(((px - x0) * dx + (py - y0) * dy) / ll, 0.0, 1.0) if ll > 0 else 0.0
    return np.hypot(px - (x0 + t * dx), py - (y0 + t * dy))


def draw_case(name: str) -> np.ndarray:
    """The RGBA drawing (H, W, 4) float32 in [0, 1] of a case of :data:`CASES`."""
    discs, caps = CASES[name]
    w, h = SIZE
    py, px = np.mgrid[0:h, 0:w] + 0.5
    inside = np.zeros((h, w), dtype=bool)
    for x, y, r in discs:
        inside |= np.hypot(px - x, py - y) <= r
    for x0, y0, x1, y1, r in caps:
        inside |= _segment_distance(px, py, x0, y0, x1, y1) <= r
    stripes = (np.floor((px + py) / 24) % 2).astype(np.float32)
    rgba = np.zeros((h, w, 4), dtype=np.float32)
    rgba[..., 0] = 0.85 - 0.5 * stripes
    rgba[..., 1] = 0.35 + 0.4 * stripes
    rgba[..., 2] = 0.25 + 0.1 * (py / h)
    rgba[..., 3] = inside
    rgba[..., :3] *= inside[..., None]
    return rgba


def write_cases(out_dir, names=None) -> dict:
    """Write the cases as PNGs into ``out_dir``; returns name -> path."""
    from charanim_usd.io.image import write_image

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name in names or CASES:
        path = out / f"{name}.png"
        write_image(path, draw_case(name))
        paths[name] = path
    return paths


if __name__ == "__main__":  # pragma: no cover - a convenience for looking at the cases
    for name, path in write_cases(sys.argv[1] if len(sys.argv) > 1 else "hard_cases").items():
        print(name, path)
