"""JSON reports: the figures of a step or a run, written atomically."""

from __future__ import annotations

import json
from pathlib import Path

from charanim_usd.io.atomic import atomic_write_text

__all__ = ["write_report"]


def write_report(report: dict, path) -> Path:
    """Write a JSON-ready dict as an indented JSON file (newline-terminated), atomically."""
    return atomic_write_text(path, json.dumps(report, indent=2) + "\n")
