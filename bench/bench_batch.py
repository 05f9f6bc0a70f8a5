"""Benchmark of ``charanim batch``: 4 characters x 3 motions, 2 Dask worker processes against serial.

Measured in one run, on the same inputs, each into its own output folder (same depth, so the outputs
can be compared byte for byte):

1. serial: every task in this process, in graph order (``run_batch(..., workers=0)``);
2. parallel: a LocalCluster of 2 worker processes, 1 thread each (cluster start-up and shut-down included);
3. again: the parallel batch run a second time with nothing changed (every task skipped by its stamp).

With ``--repeat N`` the serial and parallel runs alternate N times (same background load for both)
and the best of each is reported; the outputs are compared after every pair.

Then the serial run's per-task durations are used to describe how the graph would spread over a
50-node farm: the width of each level of the graph, the critical path, and a greedy list schedule
(each ready task to the first free node) for this batch and for a season-sized one.

Usage::

    python bench/bench_batch.py [--resolution N] [--verify-frames F] [--workers 2] [--repeat N] [--keep DIR]

The manifest uses the tool's own option defaults (``charanim run``'s: 2048^2 textures, every frame
verified), as a studio manifest that sets nothing would; ``--resolution`` and ``--verify-frames`` set
them in the manifest's ``defaults`` (e.g. ``--resolution 512 --verify-frames 10``, a lighter batch in which
the cluster's fixed start-up and shut-down weigh more).
"""

from __future__ import annotations

import argparse
import heapq
import os
import shutil
import sys
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import charanim_usd  # noqa: E402,F401
from charanim_usd.batch.graph import build_graph  # noqa: E402
from charanim_usd.batch.scheduler import run_batch  # noqa: E402
from charanim_usd.batch.stamps import STAMP_SUFFIX  # noqa: E402
from charanim_usd.batch.summary import SUMMARY_NAME  # noqa: E402
from charanim_usd.batch.manifest import OPTION_DEFAULTS, read_manifest  # noqa: E402

SAMPLES = ROOT / "sample_stages"
REAL = ROOT.parent / "shared" / "realdata"


def write_manifest(folder: Path, resolution=None, verify_frames=None) -> Path:
    """4 characters x 3 motions; real drawings and mocap when ../shared/realdata is there.

    ``resolution`` and ``verify_frames`` (None: the tool's defaults) go into the manifest's ``defaults``.
    """
    real = (REAL / "README.md").is_file()
    chars = [
        {"name": "sample", "image": str(SAMPLES / "character.png")},
        {
            "name": "sample_coarse",
            "image": str(SAMPLES / "character.png"),
            "options": {"contour_spacing": 2.0},
        },
    ]
    motions = [{"name": "walk", "file": str(SAMPLES / "walk.bvh")}]
    if real:
        for c in ("char1", "char2"):
            d = REAL / "images" / c
            chars.append(
                {
                    "name": c,
                    "image": str(d / "texture.png"),
                    "mask": str(d / "mask.png"),
                    "annotations": str(d / "char_cfg.yaml"),
                }
            )
        motions += [
            {
                "name": "cmu_walk",
                "file": str(REAL / "bvh" / "cmu_walk.bvh"),
                "options": {"frame_range": "0:120"},
            },
            {"name": "jumping_jacks", "file": str(REAL / "bvh" / "cmu_jumping_jacks.bvh")},
        ]
    else:
        chars += [
            {"name": f"sample{i}", "image": str(SAMPLES / "character.png"), "options": {"contour_spacing": s}}
            for i, s in ((3, 1.5), (4, 2.5))
        ]
        motions += [
            {"name": "walk_b", "file": str(SAMPLES / "walk.bvh"), "options": {"in_place": True}},
            {"name": "walk_c", "file": str(SAMPLES / "walk.bvh"), "options": {"frame_range": "0:20"}},
        ]
    defaults = {
        k: v for k, v in (("resolution", resolution), ("verify_frames", verify_frames)) if v is not None
    }
    data = {
        "version": 1,
        "defaults": defaults,
        "templates": {"humanoid": str(SAMPLES / "template_humanoid.usda")},
        "motions": motions,
        "characters": chars,
    }
    path = folder / "bench.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def tree(folder: Path) -> dict:
    return {
        p.relative_to(folder).as_posix(): p.read_bytes()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and not p.name.endswith(STAMP_SUFFIX) and p.name != SUMMARY_NAME
    }


def schedule(tasks: dict, durations: dict, nodes: int) -> float:
    """Makespan of a greedy list schedule on ``nodes`` single-slot nodes: whenever a node is free it takes
    the ready task (all dependencies finished) that comes first in graph order. No transfer cost: the
    data goes through a shared file system."""
    order = {n: i for i, n in enumerate(tasks)}
    waiting = {n: len(t.deps) for n, t in tasks.items()}
    children = defaultdict(list)
    for n, t in tasks.items():
        for d in t.deps:
            children[d].append(n)
    ready = [order[n] for n, k in waiting.items() if k == 0]
    heapq.heapify(ready)
    names = list(tasks)
    running, now, free, end = [], 0.0, nodes, 0.0
    while ready or running:
        while free and ready:
            n = names[heapq.heappop(ready)]
            heapq.heappush(running, (now + durations[n], order[n]))
            free -= 1
        now, i = heapq.heappop(running)
        end = max(end, now)
        free += 1
        for c in children[names[i]]:
            waiting[c] -= 1
            if waiting[c] == 0:
                heapq.heappush(ready, order[c])
    return end


def critical_path(tasks: dict, durations: dict) -> tuple:
    end, via = {}, {}
    for name, t in tasks.items():
        prev = max(t.deps, key=lambda d: end[d], default=None)
        end[name] = durations[name] + (end[prev] if prev else 0.0)
        via[name] = prev
    last = max(end, key=end.get)
    path = [last]
    while via[path[-1]]:
        path.append(via[path[-1]])
    return end[last], path[::-1]


def farm_report(graph, summary, nodes: int = 50) -> list:
    dur = {t["task"]: t["seconds"] for t in summary.tasks}
    tasks = graph.tasks
    lines = []
    levels = graph.levels()
    width = defaultdict(Counter)
    for n, lv in levels.items():
        width[lv][tasks[n].kind] += 1
    lines.append("graph levels (tasks that can run at once once the level before is done):")
    for lv in sorted(width):
        secs = [dur[n] for n in tasks if levels[n] == lv]
        lines.append(
            f"  level {lv}: {sum(width[lv].values()):3d} tasks ({', '.join(f'{v} {k}' for k, v in width[lv].items())})"
            f", {min(secs):.2f}-{max(secs):.2f} s each"
        )
    cp, path = critical_path(tasks, dur)
    work = sum(dur.values())
    lines.append(f"critical path {cp:.1f} s ({' -> '.join(path)}); total work {work:.1f} s")
    lines.append(
        f"this batch on {nodes} nodes: {schedule(tasks, dur, nodes):.1f} s "
        f"(= the critical path: only {len(graph.tasks) and max(sum(c.values()) for c in width.values())} "
        f"tasks are ever ready at once)"
    )
    by_kind = defaultdict(list)
    for n, t in tasks.items():
        by_kind[t.kind].append(dur[n])
    mean = {k: sum(v) / len(v) for k, v in by_kind.items()}
    # a season: 200 characters x 20 motions, with this run's mean task durations
    from charanim_usd.batch.graph import Graph, Task

    big = Graph(out_dir=graph.out_dir)
    bdur = {}
    for c in range(200):
        big.tasks[f"fit:{c}"] = Task(f"fit:{c}", "fit", str(c), None, [], {}, [])
        big.tasks[f"texture:{c}"] = Task(f"texture:{c}", "texture", str(c), None, [f"fit:{c}"], {}, [])
        anims = []
        for m in range(20):
            a, v = f"animate:{c}/{m}", f"verify:{c}/{m}"
            big.tasks[a] = Task(a, "animate", str(c), str(m), [f"texture:{c}"], {}, [])
            big.tasks[v] = Task(v, "verify", str(c), str(m), [a], {}, [])
            anims.append(a)
        big.tasks[f"assemble:{c}"] = Task(f"assemble:{c}", "assemble", str(c), None, anims, {}, [])
    for n, t in big.tasks.items():
        bdur[n] = mean[t.kind]
    bwork = sum(bdur.values())
    bspan = schedule(big.tasks, bdur, nodes)
    bcp, _ = critical_path(big.tasks, bdur)
    lines.append(
        f"a season, 200 characters x 20 motions ({len(big.tasks)} tasks, mean durations of this run: "
        + ", ".join(f"{k} {v:.2f} s" for k, v in mean.items())
        + "):"
    )
    lines.append(
        f"  serial {bwork / 3600:.2f} h; on {nodes} nodes {bspan / 60:.1f} min (critical path {bcp:.1f} s,"
        f" lower bound work/{nodes} = {bwork / nodes / 60:.1f} min, efficiency {bwork / nodes / bspan:.0%})"
    )
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--resolution", type=int, help=f"texture size (default: the tool's, {OPTION_DEFAULTS['resolution']})"
    )
    ap.add_argument(
        "--verify-frames", help=f"frames verified (default: the tool's, {OPTION_DEFAULTS['verify_frames']!r})"
    )
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--keep", help="keep the outputs in this folder")
    ap.add_argument(
        "--repeat", type=int, default=1, help="alternate serial and parallel runs N times, keep the best"
    )
    args = ap.parse_args(argv)
    folder = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="charanim-bench-batch-"))
    folder.mkdir(parents=True, exist_ok=True)
    try:
        for sub in ("serial", "parallel"):
            shutil.rmtree(folder / sub, ignore_errors=True)
        manifest = write_manifest(folder, args.resolution, args.verify_frames)
        jobs = read_manifest(manifest)
        n_motions = sum(len(j.motions) for j in jobs)
        res = args.resolution or OPTION_DEFAULTS["resolution"]
        frames = args.verify_frames or OPTION_DEFAULTS["verify_frames"]
        print(
            f"manifest: {len(jobs)} characters, {n_motions} (character, motion) pairs, texture {res}^2, "
            f"verify frames {frames!r}"
        )

        # serial and parallel alternate, so both see the same background load; the best of each is kept
        t_serial = t_par = float("inf")
        same = True
        for i in range(args.repeat):
            for sub in ("serial", "parallel"):
                shutil.rmtree(folder / sub, ignore_errors=True)
            load = os.getloadavg()[0]
            g = build_graph(jobs, folder / "serial")
            t = time.perf_counter()
            s = run_batch(g, workers=0)
            dt_serial = time.perf_counter() - t
            if dt_serial < t_serial:
                g_serial, s_serial, t_serial = g, s, dt_serial
            g_par = build_graph(jobs, folder / "parallel")
            t = time.perf_counter()
            s_par = run_batch(g_par, workers=args.workers)
            dt_par = time.perf_counter() - t
            t_par = min(t_par, dt_par)
            same = same and tree(folder / "serial") == tree(folder / "parallel")
            print(
                f"run {i + 1}/{args.repeat}: serial {dt_serial:6.1f} s, parallel {dt_par:6.1f} s "
                f"(ratio {dt_par / dt_serial:.2f}), load average {load:.2f} before, {os.getloadavg()[0]:.2f} after",
                flush=True,
            )

        t = time.perf_counter()
        s_again = run_batch(build_graph(read_manifest(manifest), folder / "parallel"), workers=args.workers)
        t_again = time.perf_counter() - t

        for name, s in (("serial", s_serial), ("parallel", s_par), ("again", s_again)):
            if not s.ok:
                print(f"{name}: {s.format()}")
                return 1
        best = f"best of {args.repeat}, " if args.repeat > 1 else ""
        print(f"serial (1 process):            {t_serial:7.1f} s   {len(s_serial.done)} tasks done")
        print(
            f"parallel ({args.workers} worker processes): {t_par:7.1f} s   ratio {t_par / t_serial:.2f} "
            f"({best}target <= 0.65)   outputs byte-identical to serial (every run): {same}"
        )
        print(
            f"second run, nothing changed:   {t_again:7.2f} s   {len(s_again.skipped)} skipped, "
            f"{t_again / t_par:.1%} of the first (target < 5 %)"
        )
        kinds = defaultdict(float)
        for task in s_serial.tasks:
            kinds[task["kind"]] += task["seconds"]
        print("serial time per kind: " + ", ".join(f"{k} {v:.1f} s" for k, v in kinds.items()))
        for line in farm_report(g_serial, s_serial):
            print(line)
        return 0 if same else 1
    finally:
        if not args.keep:
            shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
