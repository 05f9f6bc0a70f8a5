"""Benchmark: BVH read speed against ``bvhio``, and ``bvh2usd`` of a long synthetic motion.

Run: ``python bench/bench_bvh.py [--realdata DIR] [--repeat N]``

Prints, for every real BVH file, the best-of-N read time (wall and CPU; the readers timed in
turn, round by round) of :func:`charanim_usd.anim.bvh.read_bvh` and of ``bvhio.readAsBvh`` (the
baseline, measured in the same run), and of opening and reading the file's bytes alone (the floor
under any reader); the total over all files against the speed-up target the script prints; for
the files below that target on their own, the time a reader meeting it would have left to parse
once the file is read; then the time of ``bvh2usd`` (read + convert + author + save) of a
synthetic 10,000-frame, 60-joint motion to ``.usdc``. ``bvhio`` is only needed here
(``pip install bvhio``).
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
from charanim_usd.layers.motion import convert_bvh

ROOT = Path(__file__).resolve().parents[1]


def best_of(fn, repeat):
    """Smallest wall time of ``repeat`` calls of ``fn()`` in seconds."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def _calls_per_sample(fn, floor=0.005):
    """How many calls of ``fn`` make one timing sample of at least ``floor`` seconds (1 for slow calls)."""
    t0 = time.perf_counter()
    fn()
    once = time.perf_counter() - t0
    return max(1, min(1000, int(floor / max(once, 1e-7))))


def best_of_interleaved(fns, repeat):
    """Best per-call (wall, CPU) seconds of each function in ``fns``, sampled in turn.

    The readers are timed round-robin (``repeat`` rounds, each sample ``n`` calls with ``n`` chosen so
    that a sample lasts >= 5 ms), so that both see the same machine load; the CPU time
    (``time.process_time``) is not inflated by other processes on a shared machine.
    """
    counts = [_calls_per_sample(fn) for fn in fns]
    wall = [float("inf")] * len(fns)
    cpu = [float("inf")] * len(fns)
    for _ in range(repeat):
        for i, (fn, n) in enumerate(zip(fns, counts)):
            c0, t0 = time.process_time(), time.perf_counter()
            for _ in range(n):
                fn()
            t1, c1 = time.perf_counter(), time.process_time()
            wall[i] = min(wall[i], (t1 - t0) / n)
            cpu[i] = min(cpu[i], (c1 - c0) / n)
    return wall, cpu


def _read_bytes(path):
    """Open and read a file's bytes: the floor under any reader's time."""
    with open(path, "rb") as fh:
        return fh.read()


def synthetic_bvh(path, frames=10_000, joints=60, seed=0):
    """Write a BVH of ``joints`` joints (a branching chain, ZXY) and ``frames`` random frames."""
    rng = np.random.default_rng(seed)
    lines = ["HIERARCHY"]
    depth = 0
    # 6 limbs of 10 joints off the root
    lines += [
        "ROOT Hips",
        "{",
        "  OFFSET 0 90 0",
        "  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
    ]
    count = 1
    limb = 0
    while count < joints:
        n = min(10, joints - count)
        for k in range(n):
            ind = "  " * (k + 1)
            lines += [
                f"{ind}JOINT limb{limb}_{k}",
                f"{ind}{{",
                f"{ind}  OFFSET {rng.uniform(-5, 5):.4f} {rng.uniform(1, 9):.4f} 0",
                f"{ind}  CHANNELS 3 Zrotation Xrotation Yrotation",
            ]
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
    ap.add_argument(
        "--realdata", default=os.environ.get("CHARANIM_REALDATA", str(ROOT.parent / "shared" / "realdata"))
    )
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)

    try:
        import bvhio
    except ImportError:
        bvhio = None
        print("bvhio is NOT installed: no baseline (pip install 'charanim_usd[bench]')")

    files = sorted((Path(args.realdata) / "bvh").glob("*.bvh"))
    if not files:
        print(f"no BVH files under {args.realdata}/bvh: read benchmark skipped")
    else:
        load = " ".join(f"{v:.2f}" for v in os.getloadavg())
        print(f"load average (1, 5, 15 min): {load} on {os.cpu_count()} CPUs")
        print(
            f"BVH read, best of {args.repeat} interleaved rounds (ours: read_bvh parse only; ours+FK adds "
            "world_transforms; x wall / x CPU: bvhio time over ours)"
        )
        print(
            f"{'file':30s} {'KB':>5s} {'ours ms':>8s} {'ours+FK ms':>10s} {'bvhio ms':>9s} {'x wall':>7s} "
            f"{'ours cpu':>9s} {'bvhio cpu':>9s} {'x CPU':>6s} {'read ms':>8s} {'max x':>6s}"
        )
        ratios, floors, totals = [], [], [0.0, 0.0, 0.0, 0.0]
        for f in files:
            ours_fk = best_of(lambda f=f: read_bvh(f).world_transforms(), args.repeat)
            if bvhio is not None:
                (ours, base, floor), (ours_cpu, base_cpu, _) = best_of_interleaved(
                    [
                        lambda f=f: read_bvh(f),
                        lambda f=f: bvhio.readAsBvh(str(f)),
                        lambda f=f: _read_bytes(f),
                    ],
                    args.repeat,
                )
                floors.append((f.name, base / 20 - floor, base / ours))
                ratios.append((base / ours, base_cpu / ours_cpu))
                for k, v in enumerate((ours, base, ours_cpu, base_cpu)):
                    totals[k] += v
                tail = (
                    f"{base * 1e3:9.2f} {base / ours:6.1f}x {ours_cpu * 1e3:9.3f} {base_cpu * 1e3:9.2f} "
                    f"{base_cpu / ours_cpu:5.1f}x {floor * 1e3:8.3f} {base / floor:5.0f}x"
                )
            else:
                (ours,), _ = best_of_interleaved([lambda f=f: read_bvh(f)], args.repeat)
                tail = f"{'-':>9s}"
            print(
                f"{f.name:30s} {f.stat().st_size / 1024:5.0f} {ours * 1e3:8.3f} {ours_fk * 1e3:10.2f} {tail}"
            )
        if ratios:
            wall_r, cpu_r = [r[0] for r in ratios], [r[1] for r in ratios]
            print(
                f"all {len(files)} files: ours {totals[0] * 1e3:.2f} ms, bvhio {totals[1] * 1e3:.1f} ms wall "
                f"({totals[1] / totals[0]:.1f}x); CPU {totals[2] * 1e3:.2f} ms vs {totals[3] * 1e3:.1f} ms "
                f"({totals[3] / totals[2]:.1f}x) (target >= 20x)"
            )
            print(
                f"per file: wall median {statistics.median(wall_r):.1f}x, "
                f"min {min(wall_r):.1f}x; CPU median {statistics.median(cpu_r):.1f}x, min {min(cpu_r):.1f}x"
            )
            short = [f"{name} {budget * 1e6:.0f} us" for name, budget, x in floors if x < 20]
            if short:
                print(
                    "below 20x, the parse budget a 20x reader would have once the file is read (bvhio / 20 - "
                    "read ms): " + ", ".join(short)
                )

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
            convert_bvh(src, out)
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
