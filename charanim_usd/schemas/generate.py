"""Regenerate ``generatedSchema.usda`` and ``plugInfo.json`` from ``schema.usda`` with usdGenSchema.

Run after editing ``schema.usda``::

    python -m charanim_usd.schemas.generate            # rewrites the files beside schema.usda
    python -m charanim_usd.schemas.generate OUT_DIR    # writes them into OUT_DIR instead

usdGenSchema (shipped in usd-core as ``pxr.Usd.usdGenSchema``; it needs jinja2) leaves the
``@PLUG_INFO_*@`` placeholders in ``plugInfo.json`` for a build system to fill in. A codeless schema
has no library and no build, so this script fills them in the way USD's own build does for a
resource-only plugin: the plugin's root and resources are the folder holding ``plugInfo.json``.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
SCHEMA = HERE / "schema.usda"
GENERATED = ("generatedSchema.usda", "plugInfo.json")

#: What USD's build substitutes into plugInfo.json for a resource-only plugin.
PLUG_INFO_SUBSTITUTIONS = {
    "@PLUG_INFO_LIBRARY_PATH@": "",
    "@PLUG_INFO_RESOURCE_PATH@": ".",
    "@PLUG_INFO_ROOT@": ".",
}


def generate(out_dir: Path) -> list[Path]:
    """Run usdGenSchema on ``schema.usda`` and write the finished files into ``out_dir``.

    Parameters
    ----------
    out_dir : pathlib.Path
        Destination folder (created if needed).

    Returns
    -------
    list of pathlib.Path
        The written ``generatedSchema.usda`` and ``plugInfo.json``.

    Raises
    ------
    RuntimeError
        When usdGenSchema fails (its output is in the message).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.run(
            [sys.executable, "-m", "pxr.Usd.usdGenSchema", str(SCHEMA), tmp],
            capture_output=True,
            text=True,
        )
        if proc.returncode != 0 or not all((Path(tmp) / name).is_file() for name in GENERATED):
            raise RuntimeError(f"usdGenSchema failed on {SCHEMA}:\n{proc.stdout}\n{proc.stderr}")
        written = []
        for name in GENERATED:
            text = (Path(tmp) / name).read_text()
            if name == "plugInfo.json":
                for key, value in PLUG_INFO_SUBSTITUTIONS.items():
                    text = text.replace(key, value)
            dest = out_dir / name
            dest.write_text(text)
            written.append(dest)
    return written


if __name__ == "__main__":  # pragma: no cover
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else HERE
    for path in generate(target):
        print(path)
