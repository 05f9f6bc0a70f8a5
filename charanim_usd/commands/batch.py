"""``charanim batch MANIFEST.yaml -o OUTDIR [--workers N] [--scheduler tcp://HOST:PORT]``.

Many characters times many motions as one Dask task graph (:mod:`charanim_usd.batch.graph`, run by
:mod:`charanim_usd.batch.scheduler`); the manifest
format is documented in :mod:`charanim_usd.batch.manifest` and ``docs/batch.md``.
"""

from __future__ import annotations

import sys


def add_parser(sub, parents):
    p = sub.add_parser(
        "batch",
        parents=parents,
        help="fit, texture and animate many characters with many motions on a Dask cluster",
        description="Run the pipeline for every character of a manifest and every motion it lists, as a "
        "Dask task graph (fit -> texture -> one animation and one verification per motion -> root stage). "
        "Tasks whose inputs did not change since their outputs were written are skipped, so an interrupted "
        "batch resumes where it stopped. A failed task fails only the tasks that need it. The summary is "
        "printed and written to OUTDIR/batch-summary.json; the exit code is 1 if any task failed.",
        epilog="example: charanim batch batch.yaml -o out/ --workers 2",
    )
    p.add_argument("manifest", help="the batch manifest (YAML or JSON)")
    p.add_argument("-o", "--output", required=True, metavar="OUTDIR", help="output folder")
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=int,
        default=2,
        metavar="N",
        help="worker processes of the local Dask cluster (default 2; 0 runs serially in this process)",
    )
    where.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run on this Dask scheduler instead")
    p.add_argument(
        "--keep-going",
        action="store_true",
        help="run the rest when a motion cannot be read or mapped (its tasks fail at once) instead of "
        "refusing the batch before the first task",
    )
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    p.set_defaults(func=run)


def run(args) -> int:
    import json

    from charanim_usd.batch.graph import build_graph, fail_early
    from charanim_usd.batch.manifest import read_manifest
    from charanim_usd.batch.scheduler import run_batch
    from charanim_usd.errors import CharanimError

    if args.workers is not None and args.workers < 0:
        raise CharanimError(f"--workers must be 0 or more, got {args.workers}")
    from charanim_usd.layers.preflight import preflight_jobs

    from pathlib import Path

    from charanim_usd.batch.summary import SUMMARY_NAME
    from charanim_usd.io.guard import guard_outputs

    # a bad manifest, image header, template, motion, joint map or option fails here, before any task
    guard_outputs([("the batch summary", Path(args.output) / SUMMARY_NAME)], [args.manifest])
    jobs = read_manifest(args.manifest)
    problems = preflight_jobs(jobs, args.output, args.manifest, keep_going=args.keep_going)
    graph = build_graph(jobs, args.output)
    fail_early(graph, problems)
    summary = run_batch(graph, workers=args.workers, scheduler=args.scheduler)
    if args.json:
        print(json.dumps(summary.to_dict(), indent=2))
    elif not args.quiet or not summary.ok:
        print(summary.format(), file=sys.stdout if summary.ok else sys.stderr)
    return 0 if summary.ok else 1
