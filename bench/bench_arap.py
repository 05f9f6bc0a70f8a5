"""Benchmark of charanim_usd.fit.arap's factorization and re-solve against SuperLU, on real templates.

The bundled template and its midpoint subdivisions (``tools/subdivide_template.py``; level 1 is 64k
points, level 2 256k), with their silhouette loop as the constrained vertices (what the fit and the
editor constrain). For each size it prints the deformer's build and factor time and its re-solve (what
the editor calls per drag: the same constrained vertices, new targets), then, in the same run, the
same two systems factored and back-substituted by the alternatives that were measured to choose the
solver: SuperLU (``splu`` with ``MMD_AT_PLUS_A``, symmetric mode, step 1 in its real form of twice the
unknowns) and CHOLMOD's supernodal mode. SuperLU is skipped above ``--superlu-max`` points (it takes
minutes at 256k). Last, the editor's case of ``bench/bench_edit.py``: a projected ellipsoid of 20k
points with 400 pinned vertices. Target: re-solve <= 10 ms at 20k points (the editor).

Run: python bench/bench_arap.py [--levels 0 1] [--superlu-max 100000] [--repeat 9]
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu
from scipy.spatial import ConvexHull

try:
    from sksparse.cholmod import cholesky
except ImportError:
    raise SystemExit(
        "bench_arap.py compares CHOLMOD with SuperLU: pip install '.[fast]' (scikit-sparse)"
    ) from None

import charanim_usd  # noqa: F401
from charanim_usd.fit.arap import ARAPDeformer, coincident_pairs
from charanim_usd.fit.pipeline import _silhouette_loop, template_arrays
from charanim_usd.usd.template import read_template

ROOT = Path(__file__).resolve().parents[1]


def _template(level: int, folder: Path) -> Path:
    src = ROOT / "sample_stages" / "template_humanoid.usda"
    if level == 0:
        return src
    spec = importlib.util.spec_from_file_location(
        "subdivide_template", ROOT / "tools" / "subdivide_template.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = folder / f"template_l{level}.usdc"
    mod.subdivide_stage(src, out, level)
    return out


def ellipsoid(n: int):
    """A triangulated ellipsoid of ``n`` points (convex hull of Fibonacci points): (n, 3), (m, 3); the
    projected closed mesh of ``bench/bench_edit.py``'s 20k re-solve."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    th = np.pi * (1 + 5**0.5) * i
    X = np.c_[np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)]
    return X * [0.4, 1.0, 0.25], ConvexHull(X).simplices


def bench_ellipsoid(n: int, k: int, repeat: int) -> None:
    """The editor's 20k case: the ellipsoid's x-y with the ``k`` vertices nearest the rim pinned."""
    V, F = ellipsoid(n)
    con = np.argsort(np.abs(V[:, 2]))[:k]
    arap = ARAPDeformer(V[:, :2], F, con)
    q = V[con, :2] * [1.3, 0.9] + np.random.default_rng(0).normal(scale=0.01, size=(k, 2))
    arap.solve(q)
    print(
        f"\nellipsoid {n:,d} points, {k} pinned: factor {arap.timings['factor']:.2f} s,"
        f" re-solve {median_ms(lambda: arap.solve(q), repeat):.1f} ms (target <= 10 ms)"
    )


def median_ms(fn, repeat: int) -> float:
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return 1e3 * float(np.median(ts))


def _superlu(G1c, G2):
    """The previous solver: SuperLU of step 1's real form and of step 2; (factor s, solve ms, fill)."""
    G1 = sp.bmat([[G1c.real, -G1c.imag], [G1c.imag, G1c.real]], format="csc")
    opts = dict(permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
    t = time.perf_counter()
    lu1, lu2 = splu(G1, **opts), splu(sp.csc_matrix(G2), **opts)
    factor = time.perf_counter() - t
    b1, b2 = np.ones(G1.shape[0]), np.ones((G2.shape[0], 2))
    return factor, lambda: (lu1.solve(b1), lu2.solve(b2)), lu1.L.nnz + lu1.U.nnz + lu2.L.nnz + lu2.U.nnz


def _cholmod(G1c, G2, mode: str):
    t = time.perf_counter()
    c1 = cholesky(sp.csc_matrix(G1c), mode=mode, ordering_method="amd")
    c2 = cholesky(sp.csc_matrix(G2), mode=mode, ordering_method="amd")
    factor = time.perf_counter() - t
    b1, b2 = np.ones(G1c.shape[0], dtype=np.complex128), np.ones((G2.shape[0], 2))
    return factor, lambda: (c1(b1), c2(b2))


def bench(template: Path, repeat: int, superlu_max: int) -> None:
    front, faces, *_ = template_arrays(read_template(template))
    loop = _silhouette_loop(front, faces, None)
    height = float(np.ptp(front[:, 1]))
    t = time.perf_counter()
    arap = ARAPDeformer(front[:, :2], faces, loop, links=coincident_pairs(front, 1e-6 * height))
    total = time.perf_counter() - t
    rng = np.random.default_rng(0)
    q = front[loop, :2] * [1.05, 0.97] + rng.normal(scale=1e-3 * height, size=(len(loop), 2))
    arap.solve(q)
    resolve = median_ms(lambda: arap.solve(q), repeat)
    print(
        f"\n{len(front):,d} points, {len(faces):,d} triangles, {len(loop)} constrained, {arap.n_free:,d} free"
    )
    print(
        f"  ours (CHOLMOD simplicial, AMD)  constructor {total:6.2f} s (factor {arap.timings['factor']:.2f} s)"
        f"  re-solve {resolve:7.1f} ms"
    )
    G1c, G2 = arap.matrices
    back = median_ms(
        lambda: (arap._chol1(np.ones(arap.n_free, complex)), arap._chol2(np.ones((arap.n_free, 2)))), repeat
    )
    print(f"    of which back-substitutions {back:7.1f} ms")
    f_sn, solve_sn = _cholmod(G1c, G2, "supernodal")
    print(
        f"  CHOLMOD supernodal, AMD         factor {f_sn:6.2f} s  back-substitutions {median_ms(solve_sn, repeat):7.1f} ms"
    )
    if len(front) <= superlu_max:
        f_lu, solve_lu, fill = _superlu(G1c, G2)
        lu_ms = median_ms(solve_lu, repeat)
        print(
            f"  SuperLU MMD_AT_PLUS_A, real form factor {f_lu:6.2f} s (x{f_lu / arap.timings['factor']:.1f})"
            f"  back-substitutions {lu_ms:7.1f} ms (x{lu_ms / back:.1f}), fill {fill:,d}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--levels", type=int, nargs="+", default=[0, 1], help="subdivision levels (0 = bundled)")
    ap.add_argument("--superlu-max", type=int, default=100_000, help="largest size SuperLU is timed at")
    ap.add_argument("--repeat", type=int, default=9)
    ap.add_argument("--ellipsoid", type=int, default=20000, help="points of the editor's ellipsoid case")
    args = ap.parse_args()
    print("load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))
    with tempfile.TemporaryDirectory(prefix="bench_arap_") as tmp:
        for lv in args.levels:
            bench(_template(lv, Path(tmp)), args.repeat, args.superlu_max)
    bench_ellipsoid(args.ellipsoid, 400, args.repeat)
    print("load average {:.2f} {:.2f} {:.2f}".format(*os.getloadavg()))


if __name__ == "__main__":
    main()
