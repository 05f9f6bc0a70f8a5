"""Shared fixtures: the bundled sample stages and the real test material in ../shared/realdata."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# Register charanim's schemas before any test touches pxr: USD's schema registry is built once per
# process, and a registry built without them cannot learn them later.
import charanim_usd  # noqa: F401

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT / "sample_stages"


def realdata_dir() -> Path:
    """The real-data folder: ``$CHARANIM_REALDATA`` or ``../shared/realdata`` beside the project."""
    return Path(os.environ.get("CHARANIM_REALDATA", ROOT.parent / "shared" / "realdata"))


@pytest.fixture(scope="session")
def realdata() -> Path:
    """Path of the real test material; skips the test where it is absent."""
    path = realdata_dir()
    if not (path / "README.md").is_file():
        pytest.skip(f"real data not found at {path} (set CHARANIM_REALDATA)")
    return path


@pytest.fixture(scope="session")
def samples() -> Path:
    """Path of the bundled sample stages."""
    return SAMPLES


@pytest.fixture
def short_walk(samples, tmp_path) -> Path:
    """``short.bvh``: the first 20 frames of the bundled ``walk.bvh`` (a second, shorter motion)."""
    header, motion = (samples / "walk.bvh").read_text().split("MOTION\n")
    lines = motion.splitlines()
    short = tmp_path / "short.bvh"
    short.write_text(header + "MOTION\nFrames: 20\n" + lines[1] + "\n" + "\n".join(lines[2:22]) + "\n")
    return short
