"""What the tests of ``charanim edit`` share: a fitted stage of the bundled template, and its points."""

from __future__ import annotations

from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TEMPLATE = ROOT / "sample_stages" / "template_humanoid.usda"
IMAGE = ROOT / "sample_stages" / "character.png"


def fit_bundled(folder: Path) -> Path:
    """``charanim fit`` of the bundled template to the bundled drawing, written to ``folder/fitted.usda``."""
    from charanim_usd.cli import main

    out = folder / "fitted.usda"
    assert main(["fit", "-q", str(TEMPLATE), str(IMAGE), "-o", str(out)]) == 0
    return out


def mesh_points(stage_path) -> dict:
    """Every Mesh's points of a stage, by prim path: (n, 3) float32 arrays."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(stage_path))
    return {
        str(p.GetPath()): np.array(UsdGeom.Mesh(p).GetPointsAttr().Get(), dtype=np.float32)
        for p in stage.Traverse()
        if p.IsA(UsdGeom.Mesh)
    }


def folder_state(folder: Path) -> dict:
    """Name -> bytes of every file in a folder (to show that nothing was written or changed)."""
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}
