"""Benchmark: depth shape of fits of the real drawings on both templates.

For each drawing of ``$CHARANIM_REALDATA/images`` (char1, char2, char5 with their masks, the
background-keyed garlic photograph) and the bundled ``character.png``, fitted by the bundled template
and by CesiumMan: silhouette IoU, turned-over triangles, and the depth figures of
:func:`charanim_usd.checks.depth.depth_shape` on the fitted rest pose against the template's: the
body's depth-to-height ratio over the template's (target 0.6-1.6), the worst part's depth over its
drawn width against what is allowed (``partExcess``, target <= 1: no part deeper than 1.6x its drawn
width, or than the template's own part's proportion where that is larger, a foot), and the head's
depth over its drawn width (its roundness from the side), that over the template's and the
fullness of its side profile (about 0.86 for a round head, 0.6 for a wedge). Prints the
load average: the machine is shared. (A baseline: the same script with ``PYTHONPATH`` naming an
export of an older commit, given ``checks/depth.py`` and ``fit/thickness.part_extents``.)

Run: python bench/bench_depth.py [--templates bundled,cesium] [--drawings char1,char2,char5,garlic,demo]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from charanim_usd.checks.depth import depth_shape
from charanim_usd.checks.gate import dominant_joints
from charanim_usd.fit.landmarks import joint_roles
from charanim_usd.fit.pipeline import fit_template, template_arrays
from charanim_usd.io.image import read_image, read_mask
from charanim_usd.usd.template import read_template

ROOT = Path(__file__).resolve().parents[1]
REALDATA = Path(os.environ.get("CHARANIM_REALDATA", ROOT.parent / "shared" / "realdata"))
TEMPLATES = {
    "bundled": ROOT / "sample_stages" / "template_humanoid.usda",
    "cesium": REALDATA / "rigs" / "CesiumMan.usdz",
}
DRAWINGS = {
    **{
        n: (REALDATA / "images" / n / "texture.png", REALDATA / "images" / n / "mask.png")
        for n in ("char1", "char2", "char5")
    },
    "garlic": (REALDATA / "images" / "garlic_nomask.png", None),
    "demo": (ROOT / "sample_stages" / "character.png", None),
}


def measure(tpl, name):
    image, mask = DRAWINGS[name]
    pixels, info = read_image(image)
    m = read_mask(mask) if mask else None
    t = time.perf_counter()
    r = fit_template(tpl, pixels, info, mask=m, mask_path=None if mask is None else str(mask))
    seconds = time.perf_counter() - t
    front, _, _, ji, jw = template_arrays(tpl)
    head = joint_roles(tpl.joint_names, tpl.parents).get("head")
    s = depth_shape(
        r.front_points,
        front,
        dominant_joints(ji, jw),
        r.joints_front,
        tpl.to_front(tpl.joint_positions()),
        tpl.parents,
        head,
    )
    worst = tpl.joint_names[s.worst_part] if s.worst_part >= 0 else "-"
    return (
        f"IoU {r.iou:.4f} folds {r.flipped:4d}  body {s.body:.2f}  part excess {s.part_excess:.2f} ({worst})  "
        f"head {s.head:.2f} (over template {s.head_over_template:.2f}, side fullness {s.head_fullness:.2f})  "
        f"{seconds:.1f} s"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--templates", default="bundled,cesium")
    ap.add_argument("--drawings", default="char1,char2,char5,garlic,demo")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f}")
    for tn in args.templates.split(","):
        tpl = read_template(TEMPLATES[tn])
        for dn in args.drawings.split(","):
            print(f"{tn:8s} {dn:7s} {measure(tpl, dn)}", flush=True)
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
