"""Benchmark of charanim edit's server side: what one drag costs, against refitting from scratch.

On a fit of the bundled template (16k points) to ``character.png``: the session's opening (read,
contour, ARAP factorization), then, per slide of a pair, the live update the page waits for (targets
and ARAP back-substitution, turned-over triangles, pixels and the binary answer) and the live figures
the page asks for next (coarse IoU). Baselines measured in the same run: the full fit of the same pairs
(what Save and the 3D view's refresh on release run) and the ARAP factorization a re-solve avoids.
Then the re-solve alone at 20,000 points (bench_arap's projected ellipsoid, 400 pinned vertices),
through the editor's coupling module :class:`charanim_usd.edit.deform.LiveDeformer`, and the cheaper
per-drag path that was considered, step 1 of ARAP alone, with how far its mesh is from the full solve.

Run: python bench/bench_edit.py [--repeat 21]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from bench_arap import ellipsoid  # noqa: E402

from charanim_usd.core.raster import to_pixels  # noqa: E402
from charanim_usd.edit import EditSession  # noqa: E402
from charanim_usd.edit.deform import LiveDeformer  # noqa: E402
from charanim_usd.edit.server import pack  # noqa: E402
from charanim_usd.layers.fit import fit_character  # noqa: E402


def ms(values) -> str:
    v = np.asarray(values) * 1e3
    return f"median {np.median(v):6.1f} ms, p95 {np.percentile(v, 95):6.1f} ms"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=21)
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        fitted = Path(tmp) / "fitted.usda"
        fit_character(
            ROOT / "sample_stages/template_humanoid.usda", ROOT / "sample_stages/character.png", fitted
        )
        t = time.perf_counter()
        s = EditSession(fitted)
        opened = time.perf_counter() - t
        print(f"bundled template: {len(s.front)} points, {len(s.faces)} triangles, {len(s.loop)} pinned")
        print(
            f"session open                {opened:6.2f} s  (read {s.timings['read']:.2f}, contour "
            f"{s.timings['contour']:.2f}, ARAP factor {s.timings['factor']:.2f})"
        )
        k = 3
        c = s.pairs
        lo, span = c.contour_u[k], (c.contour_u[k + 1] - c.contour_u[k]) % 1.0
        live_t, solve_t, fig_t = [], [], []
        for i in range(args.repeat):
            t = time.perf_counter()
            s.slide(k, float((lo + span * (0.05 + 0.4 * i / args.repeat)) % 1.0), merge_key=1)
            live = s.solve()
            pack(
                {"pairs": s.pair_list()},
                {"xy": to_pixels(live.xy, s.contour.pixel_to_stage), "folded": s.faces[live.folded]},
            )
            live_t.append(time.perf_counter() - t)
            solve_t.append(s.deformer.last_solve_seconds)
            t = time.perf_counter()
            s.live_figures(live)
            fig_t.append(time.perf_counter() - t)
        print(f"live update (one slide)     {ms(live_t)}")
        print(f"  of which ARAP re-solve    {ms(solve_t)}")
        print(f"live figures (coarse IoU)   {ms(fig_t)}")
        refit = []
        for i in range(3):
            s.slide(k, float((lo + span * (0.1 + 0.1 * i)) % 1.0))
            t = time.perf_counter()
            s.refit()
            refit.append(time.perf_counter() - t)
        print(f"baseline: full fit          {ms(refit)}  (on release and Save)")
        arap = s.deformer._arap
        targets = s.targets()
        m = s.contour.pixel_to_stage
        off_px = np.hypot(
            *(to_pixels(arap.solve_similarity(targets), m) - to_pixels(arap.solve(targets), m)).T
        )
        print(
            f"step 1 only vs the full solve: {np.median(off_px):.1f} px median, "
            f"{np.percentile(off_px, 95):.1f} px p95 apart (why every drag runs both steps)"
        )

    V, F = ellipsoid(20000)
    con = np.argsort(np.abs(V[:, 2]))[:400]
    t = time.perf_counter()
    d = LiveDeformer(V, F, con)
    factor = time.perf_counter() - t
    rng = np.random.default_rng(0)
    solve = []
    for _ in range(args.repeat):
        q = V[con, :2] * 1.1 + rng.normal(scale=0.01, size=(len(con), 2))
        d.solve(q)
        solve.append(d.last_solve_seconds)
    print(f"20,000 points: re-solve     {ms(solve)}  (target <= 10 ms)")
    print(f"baseline: build + factor    {factor * 1e3:6.1f} ms  (what a re-solve avoids)")
    # the cheaper per-drag path considered: step 1 of ARAP alone (the similarity result), same deformer
    arap = d._arap
    step1 = []
    for _ in range(args.repeat):
        q = V[con, :2] * 1.1 + rng.normal(scale=0.01, size=(len(con), 2))
        t = time.perf_counter()
        one = arap.solve_similarity(q)
        step1.append(time.perf_counter() - t)
    off = np.hypot(*(one - arap.solve(q)).T) / np.ptp(V[:, 1])
    print(
        f"20,000 points: step 1 only  {ms(step1)}  (not used: {np.median(off) * 100:.2f}% of the height "
        f"from the full solve, median; {np.percentile(off, 95) * 100:.2f}% p95)"
    )


if __name__ == "__main__":
    main()
