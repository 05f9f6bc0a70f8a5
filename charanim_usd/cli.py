"""The ``charanim`` command line: one ``main(argv=None) -> int`` with subcommands.

Each subcommand lives in its own module under :mod:`charanim_usd.commands` and defines
``add_parser(subparsers)``, which adds its parser and sets ``func`` (``func(args) -> int``).
Any :class:`~charanim_usd.errors.CharanimError` becomes one line on stderr and exit code 1;
``--verbose`` shows its traceback as well.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
import traceback

from charanim_usd import progress
from charanim_usd.errors import CharanimError
from charanim_usd.usd.diagnostics import usd_diagnostics_to_log

#: Subcommand modules, in the order ``--help`` lists them.
COMMANDS = [
    "info",
    "plugin_path",
    "fit",
    "run",
    "demo",
    "bvh2usd",
    "verify",
    "validate",
    "preview",
    "texture",
    "retarget_map",
    "animate",
    "batch",
]

#: The package's root logger: every module logs to ``logging.getLogger(__name__)``, a child of it, and
#: the command line sends it to stderr: progress lines at INFO (shown unless ``--quiet``), details at
#: DEBUG (``--verbose``), warnings always but with ``--quiet``.
package_log = logging.getLogger("charanim_usd")


def build_parser() -> argparse.ArgumentParser:
    """Return the top-level parser with every subcommand registered."""
    from charanim_usd import __version__

    parser = argparse.ArgumentParser(
        prog="charanim",
        description="Fit a UsdSkel-rigged template to a character image, re-texture it and animate it.",
    )
    parser.add_argument("--version", action="version", version=f"charanim {__version__}")
    common = argparse.ArgumentParser(add_help=False)
    noise = common.add_mutually_exclusive_group()
    noise.add_argument("-q", "--quiet", action="store_true", help="print only errors")
    noise.add_argument("-v", "--verbose", action="store_true", help="more output; tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMANDS:
        module = importlib.import_module(f"charanim_usd.commands.{name}")
        module.add_parser(sub, parents=[common])
    return parser


class _LineFormatter(logging.Formatter):
    """``charanim: message`` for progress (INFO), ``charanim: warning: message`` for the others, as
    the error line reads ``charanim: error: ...``."""

    def format(self, record: logging.LogRecord) -> str:
        text = super().format(record)
        if record.levelno == logging.INFO:
            return f"charanim: {text}"
        return f"charanim: {record.levelname.lower()}: {text}"


def _setup_logging(args):
    """Send the package's log to stderr for this command; returns what to restore afterwards."""
    saved = (list(package_log.handlers), package_log.level, package_log.propagate)
    level = logging.INFO
    if getattr(args, "quiet", False):
        level = logging.ERROR
    elif getattr(args, "verbose", False):
        level = logging.DEBUG
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_LineFormatter())
    package_log.handlers[:] = [handler]
    package_log.setLevel(level)
    package_log.propagate = False
    return saved


def _restore_logging(saved) -> None:
    package_log.handlers[:], level, package_log.propagate = saved[0], saved[1], saved[2]
    package_log.setLevel(level)


def main(argv=None) -> int:
    """Run the ``charanim`` command line and return its exit code.

    Parameters
    ----------
    argv : list of str, optional
        Arguments without the program name; ``sys.argv[1:]`` when None.

    Returns
    -------
    int
        0 on success, 1 on a :class:`CharanimError` (one line on stderr), 2 on a usage error
        (argparse) or where a subcommand defines it (``validate`` on an unopenable stage).
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
        return int(exc.code or 0)
    saved = _setup_logging(args)
    progress.configure(enabled=False if getattr(args, "quiet", False) else None)
    try:
        with usd_diagnostics_to_log():
            return int(args.func(args) or 0)
    except CharanimError as exc:
        if getattr(args, "verbose", False):
            traceback.print_exc()
        print(f"charanim: error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:  # a file system refusal (permissions, disk full) on input or output
        if getattr(args, "verbose", False):
            traceback.print_exc()
        print(
            f"charanim: error: {exc.filename or ''}: {exc.strerror or exc}".replace(": : ", ": "),
            file=sys.stderr,
        )
        return 1
    except KeyboardInterrupt:
        print("charanim: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 1
    finally:
        _restore_logging(saved)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
