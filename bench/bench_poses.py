"""Benchmark of the fit on drawings in other poses, against their true joints.

Draws the pose set of :mod:`charanim_usd.tools.pose_set` from the bundled template and from CesiumMan
(16 silhouettes and 4 stick figures each), fits each drawing with the rest-pose template(s), and
prints per case: silhouette IoU, joint error (median and max over the shoulders, elbows, hands,
knees, feet and head, in drawn heights), turned-over triangles, the farthest vertex outside the
silhouette (heights), the depth-to-height ratio over the template's and the fit's seconds. Then the
summary against the targets of issue 14: IoU >= 0.97 (silhouettes) / >= 0.93 (stick figures), joint
error median <= 3 % and max <= 8 %, 0 turned over, outside <= 2 %.

Run: python bench/bench_poses.py [--templates bundled,cesium] [--only NAME] [--no-pose]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from charanim_usd.checks.gate import fit_quality
from charanim_usd.core.raster import to_pixels
from charanim_usd.fit.landmarks import joint_roles
from charanim_usd.fit.pipeline import fit_template
from charanim_usd.io.image import read_image
from charanim_usd.tools.pose_set import FIGURE_PX, write_pose_set
from charanim_usd.usd.template import read_template

ROOT = Path(__file__).resolve().parents[1]
REALDATA = Path(os.environ.get("CHARANIM_REALDATA", ROOT.parent / "shared" / "realdata"))
TEMPLATES = {
    "bundled": ROOT / "sample_stages" / "template_humanoid.usda",
    "cesium": REALDATA / "rigs" / "CesiumMan.usdz",
}
COMPARED = ("head",) + tuple(
    f"{s}_{r}" for s in ("left", "right") for r in ("shoulder", "elbow", "hand", "knee", "foot")
)


def joint_errors(result, truth: dict) -> np.ndarray:
    """Distances (heights) between fitted and true joints of the compared roles."""
    tpl = result.template
    roles = joint_roles(tpl.joint_names, tpl.parents)
    fitted = to_pixels(result.joints_front[:, :2], result.contour.pixel_to_stage)
    err = [
        np.linalg.norm(fitted[roles[r]] - np.asarray(truth[r])) / FIGURE_PX
        for r in COMPARED
        if r in roles and r in truth
    ]
    return np.asarray(err)


def run_case(template, image, truth, pose: bool):
    pixels, info = read_image(image)
    t = time.perf_counter()
    r = fit_template(template, pixels, info, pose=pose)
    seconds = time.perf_counter() - t
    q = fit_quality(r)
    fig = q.figures
    err = joint_errors(r, truth)
    return {
        "iou": r.iou,
        "median": float(np.median(err)),
        "max": float(err.max()),
        "folds": int(r.flipped),
        "outside": fig["outsideSilhouette"].value,
        "depth": fig["depthRatio"].value if "depthRatio" in fig else float("nan"),
        "seconds": seconds,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--templates", default="bundled,cesium")
    ap.add_argument("--only", default="")
    ap.add_argument("--no-pose", action="store_true", help="fit from the rest pose (the baseline)")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f}")
    names = args.templates.split(",")
    templates = {n: read_template(TEMPLATES[n]) for n in names}
    out = Path(tempfile.mkdtemp(prefix="i14_poses_"))
    index = {}
    for n, tpl in templates.items():
        index.update(write_pose_set(tpl, out, prefix=f"{n}-"))
    rows = []
    for fit_name, tpl in templates.items():
        for case, entry in sorted(index.items()):
            if args.only and args.only not in case:
                continue
            try:
                m = run_case(tpl, entry["image"], entry["joints"], pose=not args.no_pose)
            except Exception as exc:
                print(f"{fit_name:8s} {case:28s} FAILED: {exc}")
                rows.append((fit_name, case, entry["stroke"], None))
                continue
            rows.append((fit_name, case, entry["stroke"], m))
            print(
                f"{fit_name:8s} {case:28s} IoU {m['iou']:.4f}  joints med {m['median']:.3f} "
                f"max {m['max']:.3f}  folds {m['folds']:4d}  outside {m['outside']:.3f}  "
                f"depth {m['depth']:.2f}  {m['seconds']:.2f} s"
            )
    ok = [r for r in rows if r[3] is not None]
    for label, stick in (("silhouettes", False), ("stick figures", True)):
        sel = [m for _, _, s, m in ok if bool(s) == stick]
        if not sel:
            continue
        target = 0.93 if stick else 0.97
        ious = np.array([m["iou"] for m in sel])
        print(
            f"{label}: {len(sel)} fits, IoU min {ious.min():.4f} median {np.median(ious):.4f} "
            f"(>= {target}: {np.count_nonzero(ious >= target)}), joint median of medians "
            f"{np.median([m['median'] for m in sel]):.3f}, worst max {max(m['max'] for m in sel):.3f}, "
            f"fits with folds {sum(m['folds'] > 0 for m in sel)}, outside > 2 %: "
            f"{sum(m['outside'] > 0.02 for m in sel)}, depth ratio range "
            f"{min(m['depth'] for m in sel):.2f}-{max(m['depth'] for m in sel):.2f}"
        )
    print(f"failed: {len(rows) - len(ok)}; load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
