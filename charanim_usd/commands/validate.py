"""``charanim validate STAGE [STAGE ...]``: what a CI job runs on stages.

Runs the rules of :mod:`charanim_usd.checks.validate` (pxr's own UsdValidation validators plus charanim's
rules) on each stage and prints the findings grouped per stage, then a summary line; ``--json``
prints one JSON document instead, ``--junit FILE`` also writes a JUnit XML report (one testsuite
per stage, one testcase per rule, one ``failure`` element per error finding, and per warning with
``--strict``; the ``failures`` attribute counts those elements). Exit 0 when no stage has an
error (nor a warning, with ``--strict``), 1 otherwise, 2 when a stage cannot be opened (one line
on stderr naming the file; the other stages are still validated).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from charanim_usd.errors import StageReadError, ValidationError
from charanim_usd.io.atomic import atomic_write_text

__all__ = ["add_parser", "run", "exit_code"]


def _frames_arg(text: str) -> int:
    import argparse

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a frame count N >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a frame count N >= 1, got {text!r}")
    return value


def add_parser(sub, parents):
    import argparse

    from charanim_usd.checks.validate import DEFAULT_FRAMES, RULES

    rules = "\n".join(f"  {r.name:<28} {r.doc}" for r in RULES)
    p = sub.add_parser(
        "validate",
        parents=parents,
        help="validate stages for CI: pxr's UsdValidation validators plus charanim's rules",
        description="Run every pxr UsdValidation validator that applies and charanim's own rules on "
        "each STAGE, and report findings (rule, severity, prim, message). Works on any stage: rules "
        "with nothing to look at report nothing. Exit 0 without errors (and without warnings with "
        "--strict), 1 otherwise, 2 when a stage cannot be opened.",
        epilog=f"rules:\n{rules}\n\nexamples:\n  charanim validate character.usda\n"
        "  charanim validate out/*.usda --strict --junit reports/validate.xml\n"
        "  charanim validate CesiumMan.usdz --rules skin-weights,lbs-vs-usdskel --frames 10 --json",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("stages", nargs="+", metavar="STAGE", help="USD files to validate")
    p.add_argument("--json", action="store_true", help="print one JSON document instead of text")
    p.add_argument("--junit", metavar="FILE", help="also write a JUnit XML report to FILE")
    p.add_argument("--strict", action="store_true", help="warnings fail too")
    p.add_argument("--rules", metavar="a,b", help="run only these rules (comma-separated names, see below)")
    p.add_argument(
        "--frames",
        type=_frames_arg,
        default=DEFAULT_FRAMES,
        metavar="N",
        help=f"frames sampled by lbs-vs-usdskel (default {DEFAULT_FRAMES})",
    )
    p.set_defaults(func=run)


def exit_code(reports, unopened, strict: bool) -> int:
    """2 if a stage could not be opened, else 1 if a report fails, else 0."""
    if unopened:
        return 2
    return 0 if all(r.ok(strict) for r in reports) else 1


def _write_junit(path: Path, text: str) -> None:
    if path.is_dir():
        raise ValidationError(f"{path}: is a folder; --junit expects a file name")
    atomic_write_text(path, text)


def run(args) -> int:
    from charanim_usd.checks.junit import junit_xml
    from charanim_usd.checks.validate import select_rules, validate_stage

    from charanim_usd.usd.guard import guard_stage_outputs

    select_rules(args.rules)  # an unknown rule name is a usage problem: stop before any work
    if args.junit:
        guard_stage_outputs([("--junit", args.junit)], stages=args.stages)
    reports, unopened = [], []
    quiet = getattr(args, "quiet", False)
    for path in args.stages:
        try:
            report = validate_stage(path, rules=args.rules, frames=args.frames)
        except StageReadError as exc:
            from charanim_usd.cli import error_line

            print(error_line(exc), file=sys.stderr)
            unopened.append((path, str(exc)))
            continue
        reports.append(report)
        if not args.json:
            if not quiet:
                print(report.format())
            elif not report.ok(args.strict):
                print(report.format("warning" if args.strict else "error"))
    code = exit_code(reports, unopened, args.strict)
    errors = sum(r.count("error") for r in reports)
    warnings = sum(r.count("warning") for r in reports)
    if args.json:
        doc = {
            "strict": bool(args.strict),
            "exit_code": code,
            "errors": errors,
            "warnings": warnings,
            "stages": [r.to_dict() for r in reports],
            "unopened": [{"path": p, "error": e} for p, e in unopened],
        }
        print(json.dumps(doc, indent=2))
    elif not quiet or code:
        failed = sum(1 for r in reports if not r.ok(args.strict))
        verdict = {0: "OK", 1: "FAILED", 2: "FAILED (a stage could not be opened)"}[code]
        print(
            f"summary: {len(reports) + len(unopened)} stage(s), {failed} failing, {len(unopened)} not opened; "
            f"{errors} error(s), {warnings} warning(s){' (strict)' if args.strict else ''}: {verdict}"
        )
    if args.junit:
        _write_junit(Path(args.junit), junit_xml(reports, unopened, args.strict))
    return code
