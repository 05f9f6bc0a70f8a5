"""Benchmark of the whole fit (charanim_usd.fit.pipeline.fit_template): where the time goes.

Runs the fit (on the image's arrays, read once beforehand) of the bundled template (16,002 points) to
``sample_stages/character.png`` (768 x 1024 pixels) and, when the real data is present, of CesiumMan to
char1 and char2, ``--repeat`` times each, and prints the best time of every step (``FitResult.timings``), the fold count and the IoU. Then the
ARAP factorization and re-solve of the bundled template's actual system, against scipy's default
``splu`` (COLAMD, partial pivoting) on the same matrices as the same-run baseline. Prints the load
average before and after: the machine is shared, compare ratios. Targets: whole fit of a
20,000-point template to a 1,000-pixel-tall image <= 2 s, factor <= 0.5 s, re-solve <= 20 ms.

Run: python bench/bench_fit.py [--repeat 3] [--template stage.usda]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
from scipy.sparse.linalg import splu

from charanim_usd.checks.gate import fit_quality
from charanim_usd.fit.arap import ARAPDeformer, coincident_pairs
from charanim_usd.fit.pipeline import fit_template, template_arrays
from charanim_usd.fit.silhouette import silhouette_loop
from charanim_usd.io.image import read_image, read_mask
from charanim_usd.usd.template import read_template

ROOT = Path(__file__).resolve().parents[1]
REALDATA = Path(os.environ.get("CHARANIM_REALDATA", ROOT.parent / "shared" / "realdata"))


def load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f} {five:.2f} {fifteen:.2f}"


def best(fn, repeat):
    ts = []
    out = None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return min(ts), out


def bench_case(name, template_path, image, mask, repeat):
    template = read_template(template_path)
    pixels, info = read_image(image)
    soft = None if mask is None else read_mask(mask)
    runs = []
    for _ in range(repeat):
        t = time.perf_counter()
        r = fit_template(template, pixels, info, mask=soft, mask_path=mask)
        runs.append((time.perf_counter() - t, r))
    total, r = min(runs, key=lambda x: x[0])
    steps = {k: min(run.timings[k] for _, run in runs) for k in r.timings}
    n = len(r.front_points)
    print(
        f"\n{name}: {n} points, image {r.contour.resolution[0]}x{r.contour.resolution[1]}; "
        f"IoU {r.iou:.4f}, folded {r.flipped}, best whole fit {total:.3f} s "
        f"({total / n * 2e4:.3f} s scaled to 20,000 points)"
    )
    for k, v in sorted(steps.items(), key=lambda kv: -kv[1]):
        print(f"  {k:16s} {v * 1e3:8.1f} ms")
    gate, quality = best(lambda: fit_quality(r), repeat)
    print(
        f"  quality gate     {gate * 1e3:8.1f} ms  ({gate / total:.1%} of the fit; target <= 5%): "
        f"{quality.verdict}, worst {quality.describe(quality.worst())}"
    )
    return template


def bench_arap(template, repeat):
    front, faces, *_ = template_arrays(template)
    loop = silhouette_loop(front, faces).loop
    links = coincident_pairs(front, 1e-6 * np.ptp(front[:, 1]))
    t_ctor, arap = best(lambda: ARAPDeformer(front[:, :2], faces, loop, links=links), repeat)
    G1, G2 = arap.matrices
    t_def, _ = best(lambda: (splu(G1.tocsc()), splu(G2.tocsc())), repeat)
    q = front[loop, :2] * [1.1, 0.95]
    arap.solve(q)
    t_solve, _ = best(lambda: arap.solve(q), 10)
    print(f"\nARAP on the bundled template ({arap.n_free} free vertices, {len(loop)} constrained):")
    print(
        f"  constructor (build + factor)        {t_ctor * 1e3:8.1f} ms  (factor {arap.timings['factor'] * 1e3:.1f} ms;"
        f" target <= 500)"
    )
    print(f"  factor, scipy default splu          {t_def * 1e3:8.1f} ms  baseline")
    print(f"  re-solve (both steps)               {t_solve * 1e3:8.1f} ms  (target <= 20)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument(
        "--template",
        type=Path,
        default=ROOT / "sample_stages" / "template_humanoid.usda",
        help="the template fitted to sample_stages/character.png (default: the bundled one)",
    )
    args = ap.parse_args()
    print(load())
    tpl = bench_case(
        f"{args.template.name} + character.png",
        args.template,
        ROOT / "sample_stages" / "character.png",
        None,
        args.repeat,
    )
    if (REALDATA / "rigs" / "CesiumMan.usdz").exists():
        for char in ("char1", "char2"):
            d = REALDATA / "images" / char
            bench_case(
                f"CesiumMan + {char}",
                REALDATA / "rigs" / "CesiumMan.usdz",
                d / "texture.png",
                d / "mask.png",
                args.repeat,
            )
    bench_arap(tpl, args.repeat)
    print("\n" + load())


if __name__ == "__main__":
    main()
