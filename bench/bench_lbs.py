"""Linear blend skinning speed: our fast path against UsdSkel.SkinPointsLBS, measured in one run.

A synthetic mesh (default 50,000 points, 60 joints, 4 influences per point, 100 frames) is skinned
over every frame by:

- ``LinearBlendSkinner.solve`` (charanim_usd.anim.lbs): one sparse-dense product for all frames,
  timed with and without its constructor (the constructor runs once per mesh);
- ``UsdSkel.SkinPointsLBS`` with the skinning matrices of each frame, serial (the Python default)
  and ``inSerial=False`` (work-stealing threads), the baseline.

Prints million point-frames per second (points x frames / seconds), best and median of ``--repeat``
round-robin runs, and the largest deviation between the two results (they must agree to float
precision).

Usage: ``python bench/bench_lbs.py [--points 50000] [--joints 60] [--frames 100]``
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from pxr import Gf, UsdSkel, Vt

from charanim_usd.anim.lbs import LinearBlendSkinner, local_to_skel, make_transforms


def _random_rig(n_points, n_joints, n_influences, n_frames, seed=0):
    rng = np.random.default_rng(seed)
    parents = np.array([-1] + [int(rng.integers(0, j)) for j in range(1, n_joints)])
    offsets = rng.normal(scale=0.2, size=(n_joints, 3))
    ident = np.tile([1.0, 0.0, 0.0, 0.0], (n_joints, 1))
    bind = local_to_skel(make_transforms(offsets, ident), parents)
    quats = rng.normal(size=(n_frames, n_joints, 4))
    quats[..., 0] += 4.0  # modest rotations
    quats /= np.linalg.norm(quats, axis=-1, keepdims=True)
    skel = local_to_skel(make_transforms(np.broadcast_to(offsets, (n_frames, n_joints, 3)), quats), parents)
    points = rng.normal(size=(n_points, 3))
    indices = np.stack([rng.choice(n_joints, n_influences, replace=False) for _ in range(n_points)])
    weights = rng.random((n_points, n_influences))
    weights /= weights.sum(axis=1, keepdims=True)
    geom_bind = make_transforms([0.1, -0.2, 0.3], [1.0, 0.0, 0.0, 0.0])
    return points, indices, weights, geom_bind, bind, skel


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=50_000)
    ap.add_argument("--joints", type=int, default=60)
    ap.add_argument("--influences", type=int, default=4)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)

    points, indices, weights, geom_bind, bind, skel = _random_rig(
        args.points, args.joints, args.influences, args.frames
    )
    work = args.points * args.frames / 1e6

    def ours_with_setup():
        return LinearBlendSkinner(points, indices, weights, geom_bind, bind).solve(skel)

    skinner = LinearBlendSkinner(points, indices, weights, geom_bind, bind)

    # UsdSkel inputs, converted once outside the timing (as a pipeline would hold them)
    skinning = np.linalg.inv(bind)[None] @ skel
    xforms = [Vt.Matrix4dArray.FromNumpy(np.ascontiguousarray(skinning[f])) for f in range(args.frames)]
    vt_idx = Vt.IntArray.FromNumpy(indices.astype(np.int32).ravel())
    vt_w = Vt.FloatArray.FromNumpy(weights.astype(np.float32).ravel())
    gb = Gf.Matrix4d(geom_bind.tolist())
    rest32 = points.astype(np.float32)

    def usdskel(serial):
        out = []
        for f in range(args.frames):
            pts = Vt.Vec3fArray.FromNumpy(rest32)  # SkinPointsLBS works in place
            if not UsdSkel.SkinPointsLBS(gb, xforms[f], vt_idx, vt_w, args.influences, pts, serial):
                raise RuntimeError("UsdSkel.SkinPointsLBS failed")
            out.append(pts)
        return out

    methods = [
        ("UsdSkel.SkinPointsLBS serial (default)   [baseline]", lambda: usdskel(True)),
        ("UsdSkel.SkinPointsLBS inSerial=False", lambda: usdskel(False)),
        ("LinearBlendSkinner.solve, all frames", lambda: skinner.solve(skel)),
        ("LinearBlendSkinner constructor + solve", ours_with_setup),
    ]
    # round robin, so that load from other processes hits every method alike
    times = {name: [] for name, _ in methods}
    results = {}
    for _ in range(args.repeat):
        for name, fn in methods:
            results[name] = None  # free the previous result before timing the next run
            t0 = time.perf_counter()
            results[name] = fn()
            times[name].append(time.perf_counter() - t0)
    ours = results[methods[2][0]]
    pxr_pts = results[methods[0][0]]
    dev = max(float(np.abs(np.asarray(pxr_pts[f]) - ours[f]).max()) for f in range(args.frames))
    t_base = min(times[methods[0][0]])

    print(
        f"{args.points} points, {args.joints} joints, {args.influences} influences, {args.frames} frames "
        f"(best and median of {args.repeat}, round robin); million point-frames/s:"
    )
    for name, _ in methods:
        best, med = min(times[name]), statistics.median(times[name])
        print(
            f"  {name:<52s} best {work / best:7.1f}  median {work / med:7.1f}   "
            f"({best * 1e3:6.1f} ms, x{t_base / best:4.2f} vs baseline)"
        )
    print(f"  largest |ours - UsdSkel| = {dev:.3g} (points ~N(0,1); float32 in UsdSkel)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
