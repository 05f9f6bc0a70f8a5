"""Benchmark: BVH read speed against ``bvhio``, and ``bvh2usd`` of a long synthetic motion.

Run: ``/work/venv/bin/python bench/bench_bvh.py [--realdata DIR] [--repeat N]``

Prints, for every real BVH file, the best-of-N read time of :func:`charanim_usd.anim.bvh.read_bvh`
and of ``bvhio.readAsBvh`` (the baseline, measured in the same run; targets: >= 20x faster), then
the time of ``bvh2usd`` (read + convert + author + save) of a synthetic 10,000-frame, 60-joint
motion to ``.usdc`` (target: <= 2 s). ``bvhio`` is only needed here:
``/work/venv/bin/pip install bvhio``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from charanim_usd.anim.bvh import read_bvh, to_stage_space
from charanim_usd.commands.bvh2usd import convert

ROOT = Path(__file__).resolve().parents[1]


def best_of(fn, repeat):
    """Smallest wall time of ``repeat`` calls of ``fn()`` in seconds."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def synthetic_bvh(path, frames=10_000, joints=60, seed=0):
    """Write a BVH of ``joints`` joints (a branching chain, ZXY) and ``frames`` random frames."""
    rng = np.random.default_rng(seed)
    lines = ["HIERARCHY"]
    depth = 0
    # 6 limbs of 10 joints off the root
    lines += ["ROOT Hips", "{", "  OFFSET 0 90 0", "  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation"]
    count = 1
    limb = 0
    while count < joints:
        n = min(10, joints - count)
        for k in range(n):
            ind = "  " * (k + 1)
            lines += [f"{ind}JOINT limb{limb}_{k}", f"{ind}{{", f"{ind}  OFFSET {rng.uniform(-5, 5):.4f} {rng.uniform(1, 9):.4f} 0",
                      f"{ind}  CHANNELS 3 Zrotation Xrotation Yrotation"]
        ind = "  " * (n + 1)
        lines += [f"{ind}End Site", f"{ind}{{", f"{ind}  OFFSET 0 3 0", f"{ind}}}"]
        for k in reversed(range(n)):
            lines.append("  " * (k + 1) + "}")
        count += n
        limb += 1
    lines.append("}")
    del depth
    channels = 6 + 3 * (joints - 1)
    data = rng.uniform(-90, 90, size=(frames, channels))
    data[:, :3] = rng.uniform(-50, 50, size=(frames, 3))
    lines += ["MOTION", f"Frames: {frames}", "Frame Time: 0.0333333"]
    body = "\n".join(" ".join(f"{v:.5f}" for v in row) for row in data)
    Path(path).write_text("\n".join(lines) + "\n" + body + "\n")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--realdata", default=os.environ.get("CHARANIM_REALDATA", str(ROOT.parent / "shared" / "realdata")))
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)

    try:
        import bvhio
    except ImportError:
        bvhio = None
        print("bvhio is NOT installed: no baseline (install it with /work/venv/bin/pip install bvhio)")

    files = sorted((Path(args.realdata) / "bvh").glob("*.bvh"))
    if not files:
        print(f"no BVH files under {args.realdata}/bvh: read benchmark skipped")
    else:
        print(f"BVH read, best of {args.repeat} (ours: read_bvh parse only; ours+FK adds world_transforms)")
        print(f"{'file':32s} {'KB':>6s} {'ours ms':>9s} {'ours+FK ms':>11s} {'bvhio ms':>10s} {'speed-up':>9s}")
        ratios = []
        for f in files:
            ours = best_of(lambda: read_bvh(f), args.repeat)
            ours_fk = best_of(lambda: read_bvh(f).world_transforms(), args.repeat)
            if bvhio is not None:
                base = best_of(lambda: bvhio.readAsBvh(str(f)), max(1, args.repeat // 2))
                ratio = base / ours
                ratios.append(ratio)
                tail = f"{base * 1e3:10.1f} {ratio:8.1f}x"
            else:
                tail = f"{'-':>10s} {'-':>9s}"
            print(f"{f.name:32s} {f.stat().st_size / 1024:6.0f} {ours * 1e3:9.2f} {ours_fk * 1e3:11.2f} {tail}")
        if ratios:
            print(f"speed-up vs bvhio.readAsBvh: median {statistics.median(ratios):.1f}x, min {min(ratios):.1f}x (target >= 20x)")

    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "synthetic.bvh"
        synthetic_bvh(src)
        size = src.stat().st_size / 2**20
        t_read = best_of(lambda: read_bvh(src), 3)
        m = read_bvh(src)
        t_space = best_of(lambda: to_stage_space(m), 3)
        totals = []
        for k in range(3):
            out = Path(tmp) / f"synthetic{k}.usdc"
            t0 = time.perf_counter()
            convert(src, out)
            totals.append(time.perf_counter() - t0)
        out_mb = out.stat().st_size / 2**20
        print(
            f"bvh2usd synthetic {m.num_frames} frames x {m.num_joints} joints ({size:.1f} MB BVH -> {out_mb:.1f} MB .usdc): "
            f"best {min(totals):.2f} s, median {statistics.median(totals):.2f} s (target <= 2 s); "
            f"of which read {t_read:.2f} s, FK + stage space {t_space:.2f} s"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
