"""Benchmark of the fit (and of `charanim run`) at studio template sizes: 16k, 64k and 256k points.

The larger templates are made from the bundled one by ``tools/subdivide_template.py`` (midpoint
subdivision, skin weights carried over; deterministic, written to a temporary folder, not kept). Each
size runs in its own process so that its peak memory (``ru_maxrss``) is its own. For every size it
prints every step's time of ``fit_template`` (``FitResult.timings``), the whole fit (wall and CPU time:
on a shared machine the CPU time is the steadier figure), the re-solve of
the deformer an editor calls per drag (same constrained vertices, new targets), the peak memory,
and each figure's ratio to the 16k figure of the same run (linear growth is 4x and 16x). With
``--run`` it also runs ``charanim run`` (2048 texture, the bundled walk, every frame verified,
preview) and prints its steps. With ``--full`` it also fits the 64k template through the proxy
(``proxy=True``) and with the full-mesh solve (``proxy=False``, the same run's baseline of the proxy
path) and prints the differences: IoU and the vertex distances, in percent of the height, next to how
far the full solve's own fold repair carries vertices from its ARAP solution. ``--cesium`` does that comparison instead for
CesiumMan (real data) subdivided twice, fitted to char1 and char2.

Targets: whole fit <= 2 s at 64k and <= 8 s at 256k, peak memory <= 2 GB at 256k, re-solve <= 10 ms
at 64k and <= 25 ms at 256k, ``charanim run`` at 256k <= 30 s.

Run: python bench/bench_scale.py [--levels 0 1 2] [--run] [--full] [--repeat 1] | --cesium
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "sample_stages"


def _subdivider():
    spec = importlib.util.spec_from_file_location(
        "subdivide_template", ROOT / "tools" / "subdivide_template.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _template(level: int, folder: Path) -> Path:
    if level == 0:
        return SAMPLES / "template_humanoid.usda"
    path = folder / f"template_l{level}.usdc"
    if not path.exists():
        _subdivider().subdivide_stage(SAMPLES / "template_humanoid.usda", path, level)
    return path


def _child_fit(template: Path, repeat: int, full: bool) -> dict:
    """One size's fit figures (run in a child process)."""
    import charanim_usd  # noqa: F401
    from charanim_usd.edit.deform import LiveDeformer
    from charanim_usd.fit.pipeline import fit_template, template_arrays
    from charanim_usd.io.image import read_image
    from charanim_usd.usd.template import read_template

    tpl = read_template(template)
    pixels, info = read_image(SAMPLES / "character.png")
    runs = []
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        r = fit_template(tpl, pixels, info)
        runs.append((time.perf_counter() - t, time.process_time() - c, r))
    total, cpu, r = min(runs, key=lambda x: x[0])
    runs = [(w, run) for w, _, run in runs]
    out = {
        "points": len(r.front_points),
        "iou": r.iou,
        "flipped": r.flipped,
        "fit": total,
        "fit_cpu": cpu,
        "steps": {k: min(run.timings[k] for _, run in runs) for k in r.timings},
    }
    front, faces, *_ = template_arrays(tpl)
    deformer = LiveDeformer(front, faces, r.silhouette)  # what the editor solves per drag
    rng = np.random.default_rng(0)
    ts = []
    for _ in range(20):  # a drag: the same constrained vertices, targets moved a little each time
        q = r.targets + rng.normal(scale=1e-3 * np.ptp(front[:, 1]), size=r.targets.shape)
        t = time.perf_counter()
        deformer.solve(q)
        ts.append(time.perf_counter() - t)
    out["resolve"] = float(np.median(ts[2:]))
    if full:  # the proxy path and the full-mesh solve, whichever the size picks by default
        fits = {}
        for proxy in (True, False):
            t = time.perf_counter()
            fits[proxy] = (fit_template(tpl, pixels, info, proxy=proxy), time.perf_counter() - t)
        (p, tp), (f, tf) = fits[True], fits[False]
        h = float(np.ptp(f.front_points[:, 1]))
        dev = np.linalg.norm(p.front_points[:, :2] - f.front_points[:, :2], axis=1) / h
        out.update(proxy_fit=tp, proxy_iou=p.iou, proxy_flipped=p.flipped, full_fit=tf, full_iou=f.iou)
        out.update(full_flipped=f.flipped, dev_median=float(np.median(dev)), dev_max=float(dev.max()))
        out["dev_p99"] = float(np.percentile(dev, 99))
        # how far the full solve's own fold repair and clean-up carry vertices from its ARAP solution:
        # the scale of what a different (but as valid) repair path can differ by
        moved = _repair_moves(tpl, pixels, info) / h
        out["repair_p99"], out["repair_max"] = float(np.percentile(moved, 99)), float(moved.max())
    out["peak_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    return out


def _repair_moves(tpl, pixels, info) -> np.ndarray:
    """Distance (n,) of every vertex of the full-mesh fit from its plain ARAP solution: what the fold
    repair and the clean-up after it move (the fit's step 4 run on its own inputs)."""
    from charanim_usd.fit import pipeline

    seen = {}
    step4 = pipeline.deform_to_targets

    def spy(front, faces, loop, targets, contour, proxy=None, clock=None, parts=None):
        seen["args"] = (front, faces, loop, targets, contour)
        out = step4(front, faces, loop, targets, contour, proxy, clock, parts)
        seen["xy"] = out[0]
        return out

    pipeline.deform_to_targets = spy
    try:
        pipeline.fit_template(tpl, pixels, info, proxy=False)
    finally:
        pipeline.deform_to_targets = step4
    front, faces, loop, targets, _ = seen["args"]
    plain = pipeline._arap(front, faces, loop, targets, pipeline._Clock())
    return np.linalg.norm(seen["xy"] - plain, axis=1)


def _cesium(folder: Path) -> None:
    """CesiumMan subdivided twice, fitted to char1 and char2 through the proxy and with the full-mesh
    solve (the same run's baseline): IoU, folds left, vertex distances."""
    import charanim_usd  # noqa: F401
    from charanim_usd.fit.pipeline import fit_template
    from charanim_usd.io.image import read_image, read_mask
    from charanim_usd.usd.template import read_template

    real = Path(os.environ.get("CHARANIM_REALDATA", ROOT.parent / "shared" / "realdata"))
    if not (real / "rigs" / "CesiumMan.usdz").exists():
        print(f"\nCesiumMan: no real data at {real} (set CHARANIM_REALDATA)")
        return
    path = folder / "cesium_l2.usdc"
    _subdivider().subdivide_stage(real / "rigs" / "CesiumMan.usdz", path, 2)
    tpl = read_template(path)
    for char in ("char1", "char2"):
        d = real / "images" / char
        pixels, info = read_image(d / "texture.png")
        mask = read_mask(d / "mask.png")
        runs = {}
        for proxy in (True, False):
            t = time.perf_counter()
            r = fit_template(tpl, pixels, info, mask=mask, mask_path=d / "mask.png", proxy=proxy)
            runs[proxy] = (r, time.perf_counter() - t)
        (a, ta), (b, tb) = runs[True], runs[False]
        h = float(np.ptp(b.front_points[:, 1]))
        dev = np.linalg.norm(a.front_points[:, :2] - b.front_points[:, :2], axis=1) / h
        print(
            f"\nCesiumMan x4 ({len(a.front_points):,d} points) + {char}: proxy IoU {a.iou:.4f}, {a.flipped} folds, "
            f"{ta:.1f} s | full-mesh solve IoU {b.iou:.4f}, {b.flipped} folds, {tb:.1f} s | vertex distance "
            f"median {100 * np.median(dev):.2f}%, 99th percentile {100 * np.percentile(dev, 99):.2f}%, "
            f"max {100 * dev.max():.2f}% of the height"
        )


def _child_run(template: Path, folder: Path) -> dict:
    """One size's `charanim run` figures (run in a child process)."""
    import charanim_usd  # noqa: F401
    from charanim_usd.layers.run import run_pipeline

    t = time.perf_counter()
    res = run_pipeline(
        template, SAMPLES / "character.png", [SAMPLES / "walk.bvh"], folder / f"run_{template.stem}"
    )
    total = time.perf_counter() - t
    return {
        "run": total,
        "steps": dict(res.report.get("timings", {})),
        "peak_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6,
    }


def _spawn(args: list[str]) -> dict:
    out = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True, check=False)
    if out.returncode:
        raise SystemExit(f"child {args} failed:\n{out.stderr}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _ratio(v, base) -> str:
    return f"{v / base:6.1f}x" if base else "   -  "


def _print_table(title: str, rows: dict, key_steps: list[str]) -> None:
    levels = sorted(rows)
    base = rows[levels[0]]
    print(f"\n{title}")
    head = "".join(f"{rows[lv]['points']:>18,d} pts" for lv in levels)
    print(f"  {'step':18s}{head}")
    for k in key_steps:
        cells = []
        for lv in levels:
            v = rows[lv]["steps"].get(k, rows[lv].get(k))
            b = base["steps"].get(k, base.get(k))
            cells.append(f"{v * 1e3:10.1f} ms {_ratio(v, b)}" if v is not None else f"{'-':>20s}")
        print(f"  {k:18s}" + "".join(f"{c:>22s}" for c in cells))
    print(
        f"  {'peak memory':18s}"
        + "".join(
            f"{rows[lv]['peak_gb']:12.2f} GB {_ratio(rows[lv]['peak_gb'], base['peak_gb'])}" for lv in levels
        )
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--levels", type=int, nargs="+", default=[0, 1, 2], help="subdivision levels (0 = bundled)"
    )
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--run", action="store_true", help="also time `charanim run` at every size")
    ap.add_argument("--full", action="store_true", help="also fit the 64k template with the full-mesh solve")
    ap.add_argument("--cesium", action="store_true", help="only CesiumMan x4 + char1/char2, proxy vs full")
    ap.add_argument("--child", nargs=3, metavar=("MODE", "TEMPLATE", "FOLDER"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        mode, template, folder = args.child
        if mode == "run":
            res = _child_run(Path(template), Path(folder))
        else:
            res = _child_fit(Path(template), args.repeat, mode == "fitfull")
        print(json.dumps(res))
        return
    print("load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    if args.cesium:
        with tempfile.TemporaryDirectory(prefix="bench_scale_") as tmp:
            _cesium(Path(tmp))
        return
    with tempfile.TemporaryDirectory(prefix="bench_scale_") as tmp:
        folder = Path(tmp)
        fits, runs = {}, {}
        for lv in args.levels:
            template = _template(lv, folder)
            mode = "fitfull" if (args.full and lv == 1) else "fit"
            fits[lv] = _spawn(["--repeat", str(args.repeat), "--child", mode, str(template), str(folder)])
            if args.run:
                runs[lv] = _spawn(["--child", "run", str(template), str(folder)])
                runs[lv]["points"] = fits[lv]["points"]
        steps = list(fits[args.levels[0]]["steps"]) + [s for lv in args.levels for s in fits[lv]["steps"]]
        steps = list(dict.fromkeys(steps)) + ["fit", "resolve"]
        _print_table("fit_template of character.png (ratio to the first size)", fits, steps)
        for lv in args.levels:
            f = fits[lv]
            print(
                f"  {f['points']:,d} points: IoU {f['iou']:.4f}, {f['flipped']} turned-over triangles, "
                f"fit {f['fit']:.2f} s wall / {f['fit_cpu']:.2f} s CPU"
            )
            if "full_fit" in f:
                print(
                    f"    proxy: {f['proxy_fit']:.2f} s, IoU {f['proxy_iou']:.4f}, {f['proxy_flipped']} turned "
                    f"over | full-mesh solve: {f['full_fit']:.2f} s, IoU {f['full_iou']:.4f}, "
                    f"{f['full_flipped']} turned over\n    proxy - full: IoU "
                    f"{f['proxy_iou'] - f['full_iou']:+.4f}, vertex distance median {100 * f['dev_median']:.2f}% "
                    f"/ 99th percentile {100 * f['dev_p99']:.2f}% / max {100 * f['dev_max']:.2f}% of the height"
                    f"\n    (the full solve's own repair moves vertices from its ARAP solution by "
                    f"{100 * f['repair_p99']:.2f}% at the 99th percentile, {100 * f['repair_max']:.2f}% at most)"
                )
        if runs:
            rsteps = list(dict.fromkeys(s for lv in args.levels for s in runs[lv]["steps"])) + ["run"]
            _print_table("charanim run (2048 texture, walk, verify every frame, preview)", runs, rsteps)
    print("load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))


if __name__ == "__main__":
    main()
