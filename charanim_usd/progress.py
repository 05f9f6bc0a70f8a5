"""Progress bars for work that takes more than a second or so, and none where nobody watches.

Bars go to stderr, only when stderr is a terminal (never in CI logs or pipes) and not ``--quiet``.
:func:`progress` wraps an iterable; it returns the iterable itself when bars are off, so the code
that uses it reads the same either way.
"""

from __future__ import annotations

import sys

__all__ = ["configure", "enabled", "progress"]

_enabled = None  # None: decide by whether stderr is a terminal


def configure(enabled=None) -> None:
    """Force bars on (True) or off (False), or back to automatic (None)."""
    global _enabled
    _enabled = enabled


def enabled() -> bool:
    """Whether progress bars are shown now."""
    if _enabled is not None:
        return bool(_enabled)
    stream = sys.stderr
    return bool(getattr(stream, "isatty", lambda: False)())


def progress(iterable, *, total=None, desc: str = "", unit: str = "it"):
    """Wrap ``iterable`` in a tqdm bar on stderr when bars are on; else return it unchanged."""
    if not enabled():
        return iterable
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, unit=unit, file=sys.stderr, leave=False, dynamic_ncols=True)
