"""The USD half of the output guard: every file a stage composes counts as an input.

An output named like a sublayer, a referenced layer, a payload or a texture of an input stage would
overwrite it (``animate tex.usda walk.bvh -o fit.usda``, where ``tex.usda`` sublayers ``fit.usda``).
:func:`composed_files` lists them (``UsdUtils.ComputeAllDependencies``: layers and assets, with a
``.usdz`` package's inner files counted as the package), and :func:`guard_stage_outputs` hands them
to :func:`charanim_usd.io.guard.guard_outputs` with the command's other inputs.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

from charanim_usd.io.guard import guard_outputs

__all__ = ["composed_files", "guard_stage_outputs"]

log = logging.getLogger(__name__)


def _file_of(identifier: str) -> str | None:
    """The file on disk of a layer or asset identifier (a package's inner path -> the package)."""
    if not identifier or identifier.startswith("anon:"):
        return None
    k = identifier.find("[")
    if k > 0:
        identifier = identifier[:k]
    return identifier


def composed_files(stage_path) -> list:
    """Every file a stage file reads when opened: itself, its layers and the assets they name.

    Parameters
    ----------
    stage_path : path-like
        A USD file. One that does not open yields itself only (the command will fail on it later with
        its own message).

    Returns
    -------
    list of pathlib.Path
    """
    from pxr import Sdf, Tf, UsdUtils

    files = [Path(stage_path)]
    if not os.path.isfile(stage_path):
        return files
    try:
        layers, assets, _ = UsdUtils.ComputeAllDependencies(Sdf.AssetPath(str(stage_path)))
    except (Tf.ErrorException, RuntimeError, MemoryError) as exc:
        log.debug("%s: dependencies not computed: %s", stage_path, exc)
        return files
    for layer in layers:
        name = _file_of(layer.realPath or layer.identifier)
        if name:
            files.append(Path(name))
    for asset in assets:
        name = _file_of(str(asset))
        if name:
            files.append(Path(name))
    return files


def guard_stage_outputs(outputs, inputs=(), stages=()) -> None:
    """:func:`charanim_usd.io.guard.guard_outputs` with every file of ``stages`` counted as an input.

    Parameters
    ----------
    outputs : sequence of (str, path-like or None)
        ``(role, path)`` of each file the command writes.
    inputs : iterable of path-like
        The command's other inputs (images, BVH files, JSON or YAML files).
    stages : iterable of path-like or pxr.Usd.Stage
        Input stages; open stages contribute the layers they use.

    Raises
    ------
    CharanimError
        An output that is an input, or two outputs that are one file.
    """
    from pxr import Usd

    files = [Path(i) for i in inputs if i is not None]
    for stage in stages:
        if stage is None:
            continue
        if isinstance(stage, Usd.Stage):
            for layer in stage.GetUsedLayers():
                name = _file_of(layer.realPath)
                if name:
                    files.append(Path(name))
        else:
            files.extend(composed_files(stage))
    guard_outputs(outputs, files)
