"""Benchmark of the self-contained output folder: ``charanim demo`` with the template localized into
the folder (the default) against ``--reference-template`` (the template referred to where it is).

The two runs alternate ``--repeat`` times in one process (same background load for both), each into
a fresh folder; the best and the median of each are printed with the localization's own time (the
``localize`` entry of ``report.json``) and the folder sizes.

Usage::

    python bench/bench_localize.py [--repeat 3] [--resolution 2048]
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import charanim_usd  # noqa: F401  (registers the schemas)
from charanim_usd.cli import main as charanim
from charanim_usd.usd.localize import folder_size


def _demo(out: Path, resolution: int, reference: bool) -> float:
    args = ["demo", "-o", str(out), "-q", "--resolution", str(resolution)]
    if reference:
        args.append("--reference-template")
    t = time.perf_counter()
    if charanim(args) != 0:
        raise SystemExit("charanim demo failed")
    return time.perf_counter() - t


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--resolution", type=int, default=2048)
    args = parser.parse_args(argv)
    times = {"localized": [], "reference": []}
    localize, sizes = [], {}
    with tempfile.TemporaryDirectory(prefix="bench_localize-") as tmp:
        _demo(Path(tmp) / "warm", args.resolution, reference=False)  # first-run imports and caches
        for k in range(args.repeat):
            for kind in ("reference", "localized") if k % 2 else ("localized", "reference"):
                out = Path(tmp) / f"{kind}-{k}"
                times[kind].append(_demo(out, args.resolution, reference=kind == "reference"))
                sizes[kind] = folder_size(out)
                if kind == "localized":
                    localize.append(json.loads((out / "report.json").read_text())["timings"]["localize"])
                shutil.rmtree(out)
    for kind, ts in times.items():
        print(
            f"charanim demo, {kind:9s}: best {min(ts):.2f} s, median {statistics.median(ts):.2f} s "
            f"({args.repeat} runs), folder {sizes[kind] / 1e6:.2f} MB"
        )
    best = min(times["localized"]) / min(times["reference"]) - 1.0
    median = statistics.median(times["localized"]) / statistics.median(times["reference"]) - 1.0
    print(
        f"localization: {100 * best:+.1f}% (best), {100 * median:+.1f}% (median); its own step "
        f"{min(localize):.3f}-{max(localize):.3f} s (target at most +10%)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
