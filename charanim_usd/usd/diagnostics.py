"""USD's own diagnostics (``Tf`` warnings and status messages) routed through charanim's logging.

USD's C++ libraries print warnings straight to stderr (``Warning: in SdfPath at line 129 of ...``),
which breaks the command line's one-line messages and cannot be silenced with ``-q``. Inside
:func:`usd_diagnostics_to_log`, a ``Tf.DiagnosticTrap`` holds them, and on leaving each becomes one
record of the ``charanim_usd.usd`` logger: warnings at WARNING (``charanim: warning: USD: ...``), or at
DEBUG when the block failed (its error is then the one line shown), status messages at DEBUG (shown
with ``-v``). Errors are left alone: USD raises them as
``Tf.ErrorException``, which charanim translates.

The trap sees diagnostics of the thread that enters it; the CLI wraps every command in it.
"""

from __future__ import annotations

import logging
import re
from contextlib import contextmanager

__all__ = ["usd_diagnostics_to_log"]

log = logging.getLogger(__name__)

_ADDRESS = re.compile(r" <0x[0-9a-fA-F]+>")  # object addresses USD appends: noise in a message


@contextmanager
def usd_diagnostics_to_log(logger: logging.Logger | None = None):
    """Hold USD's warnings and status messages while the block runs, then log them (see module doc)."""
    from pxr import Tf

    out = logger or log
    failed = True
    with Tf.DiagnosticTrap() as trap:
        try:
            yield
            failed = False
        finally:
            # when the block fails, its error is the one line to show: USD's warnings on the way there
            # are details (DEBUG, shown with -v)
            level = logging.DEBUG if failed else logging.WARNING
            seen = set()
            for w in trap.GetWarnings():
                text = _ADDRESS.sub("", " ".join(str(w.commentary).split()))
                if text not in seen:  # USD repeats some warnings once per prim or per call
                    seen.add(text)
                    out.log(level, "USD: %s", text)
            for s in trap.GetStatuses():
                out.debug("USD: %s", " ".join(str(s.commentary).split()))
            trap.ClearWarnings()
            trap.ClearStatuses()
