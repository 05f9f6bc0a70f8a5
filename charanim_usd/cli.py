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
    "edit",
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
    common.add_argument(
        "--max-memory",
        metavar="SIZE",
        help="memory ceiling of the command, e.g. 4G (default CHARANIM_MAX_MEMORY, else 1.75G raised by "
        "12K per point of a valid template; 0: none): past it an input fails with one line instead of "
        "exhausting the machine",
    )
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


#: longest error line printed (the rest of a longer message is cut, with '...')
MAX_LINE = 300


def error_line(message) -> str:
    """``charanim: error: message`` on one line of at most :data:`MAX_LINE` characters: control
    characters (newlines in a bad name or token) shown escaped, a long message cut."""
    text = str(message)
    text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in text[: MAX_LINE * 2])
    line = f"charanim: error: {text}"
    return line if len(line) <= MAX_LINE else line[: MAX_LINE - 3] + "..."


def _inputs_of(args) -> str:
    """The files a command was given, for a message that cannot name the one that failed."""
    names = []
    for key in ("template", "image", "stage", "stages", "fitted", "bvh", "motions", "manifest"):
        value = getattr(args, key, None)
        if value:
            names.extend(value if isinstance(value, list) else [value])
    return ", ".join(str(n) for n in names[:3]) or "the command's input"


def _unexpected(exc: BaseException, args) -> str:
    """The one line for an exception that is not a CharanimError (a bug or a library's own error)."""
    if isinstance(exc, MemoryError):
        return f"{_inputs_of(args)}: out of memory (the ceiling is --max-memory / CHARANIM_MAX_MEMORY)"
    if isinstance(exc, RecursionError):
        return f"{_inputs_of(args)}: nested too deeply to read"
    kind = type(exc).__module__.split(".")[0]
    try:
        str(exc)
    except UnicodeDecodeError:
        return f"{_inputs_of(args)}: {type(exc).__name__} (its message is not valid text)"
    if kind == "pxr":  # a USD error that reached no translation: its reason, without the C++ location
        text = " ".join(str(exc).split())
        reason = text.split(" : '", 1)[-1].split("' Error in", 1)[0].rstrip("'")
        return f"{_inputs_of(args)}: USD: {reason}"
    return f"{_inputs_of(args)}: {type(exc).__name__}: {exc} (a bug: please report it, --verbose shows where)"


def _memory_ceiling(args):
    """Apply ``--max-memory`` (or CHARANIM_MAX_MEMORY); returns the limit to restore afterwards."""
    import resource

    from charanim_usd.limits import parse_size, set_memory_ceiling

    saved = resource.getrlimit(resource.RLIMIT_DATA)
    text = getattr(args, "max_memory", None)
    if text is not None:
        try:
            nbytes = parse_size(text)
        except ValueError:
            raise CharanimError(
                f"--max-memory {text[:40]!r}: expected a size such as 4G, 512M or 0"
            ) from None
        set_memory_ceiling(nbytes)
    else:
        set_memory_ceiling()
    return saved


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
    verbose = getattr(args, "verbose", False)
    memory = None
    try:
        memory = _memory_ceiling(args)
        with usd_diagnostics_to_log():
            return int(args.func(args) or 0)
    except CharanimError as exc:
        if verbose:
            traceback.print_exc()
        print(error_line(exc), file=sys.stderr)
        return 1
    except BrokenPipeError:
        return 1
    except OSError as exc:  # a file system refusal (permissions, disk full) on input or output
        if verbose:
            traceback.print_exc()
        where = exc.filename or _inputs_of(args)
        print(error_line(f"{where}: {exc.strerror or exc}"), file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("charanim: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if verbose:
            traceback.print_exc()
        print(error_line(_unexpected(exc, args)), file=sys.stderr)
        return 1
    finally:
        if memory is not None:
            from charanim_usd.limits import release_memory_ceiling

            release_memory_ceiling(memory)
        _restore_logging(saved)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
