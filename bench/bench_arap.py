"""Benchmark of charanim_usd.fit.arap on a ~20,000-vertex projected closed 3D mesh.

A triangulated ellipsoid (convex hull of Fibonacci points; front and back layers overlap in the
projection, the rim triangles are seen edge-on) projected to x-y, with the ~400 vertices nearest
to the rim (|z| smallest) as constraints, like a silhouette loop. Prints the matrix build time,
the factor time, the re-solve time, and the same factorization with scipy's default ``splu``
(COLAMD, partial pivoting) as the same-run baseline. Targets: factor <= 0.5 s,
re-solve <= 20 ms.

Run: python bench/bench_arap.py [--vertices 20000] [--constraints 400]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.sparse.linalg import splu
from scipy.spatial import ConvexHull

from charanim_usd.fit.arap import ARAPDeformer, _factor


def ellipsoid(n: int):
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    th = np.pi * (1 + 5**0.5) * i
    X = np.c_[np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)]
    return X * [0.4, 1.0, 0.25], ConvexHull(X).simplices


def median_time(fn, repeat: int) -> float:
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vertices", type=int, default=20000)
    ap.add_argument("--constraints", type=int, default=400)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()

    V, F = ellipsoid(args.vertices)
    P = V[:, :2]
    con = np.argsort(np.abs(V[:, 2]))[: args.constraints]
    print(f"mesh: {len(V)} vertices, {len(F)} triangles, {len(con)} constraints")

    t = time.perf_counter()
    arap = ARAPDeformer(P, F, con)
    total = time.perf_counter() - t
    G1, G2 = arap.matrices
    print(
        f"constructor total           {total * 1e3:8.1f} ms  (build {arap.timings['build'] * 1e3:.1f} ms,"
        f" factor {arap.timings['factor'] * 1e3:.1f} ms)"
    )

    f_ours = median_time(lambda: (_factor(G1, "1"), _factor(G2, "2")), args.repeat)
    f_def = median_time(lambda: (splu(G1.tocsc()), splu(G2.tocsc())), args.repeat)
    print(f"factor both, MMD_AT_PLUS_A+symmetric  {f_ours * 1e3:8.1f} ms   (target <= 500 ms)")
    print(f"factor both, scipy default splu       {f_def * 1e3:8.1f} ms   baseline, x{f_def / f_ours:.1f}")

    rng = np.random.default_rng(0)
    q = P[con] * [1.3, 0.9] + rng.normal(scale=0.01, size=(len(con), 2))
    arap.solve(q)
    s_ours = median_time(lambda: arap.solve(q), max(args.repeat, 10))
    print(f"re-solve (both steps)                 {s_ours * 1e3:8.1f} ms   (target <= 20 ms)")
    lu1d, lu2d = splu(G1.tocsc()), splu(G2.tocsc())
    rhs1, rhs2 = np.ones(G1.shape[0]), np.ones((G2.shape[0], 2))
    b_ours = median_time(lambda: (arap._lu1.solve(rhs1), arap._lu2.solve(rhs2)), 20)
    b_def = median_time(lambda: (lu1d.solve(rhs1), lu2d.solve(rhs2)), 20)
    print(f"back-substitution only, ours          {b_ours * 1e3:8.1f} ms")
    print(f"back-substitution only, default splu  {b_def * 1e3:8.1f} ms   baseline, x{b_def / b_ours:.1f}")
    print(
        f"fill: ours L+U nnz {arap._lu1.L.nnz + arap._lu1.U.nnz + arap._lu2.L.nnz + arap._lu2.U.nnz}, "
        f"default {lu1d.L.nnz + lu1d.U.nnz + lu2d.L.nnz + lu2d.U.nnz}"
    )


if __name__ == "__main__":
    main()
