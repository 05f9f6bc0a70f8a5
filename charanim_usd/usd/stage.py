"""Opening and writing stages and layers: the pxr file edge.

:func:`open_stage` is the one way charanim opens a USD file (every failure becomes a
:class:`~charanim_usd.errors.StageReadError` naming the file); :func:`as_stage` accepts an already open
stage as well. Every stage charanim writes goes through :func:`save_layer`, which writes through
:func:`charanim_usd.io.atomic.atomic_path`: the layer is exported to a temporary file in the destination
folder and renamed into place, so a failed or killed run leaves no partial output. Asset paths are
written relative to the output (:func:`relative_asset_path`), and an input is never overwritten.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from charanim_usd.io.atomic import atomic_path
from charanim_usd.errors import CharanimError, StageReadError

USD_EXTENSIONS = (".usd", ".usda", ".usdc", ".usdz")

__all__ = [
    "check_layer_name",
    "USD_EXTENSIONS",
    "open_stage",
    "as_stage",
    "save_layer",
    "relative_asset_path",
    "new_layer_stage",
    "copy_stage_metadata",
]


def check_layer_name(out_path) -> Path:
    """``out_path`` as a Path if its extension is one a layer is written as (``.usda``, ``.usdc``,
    ``.usd``), else a :class:`CharanimError`: checked before any work, not after it."""
    out = Path(out_path)
    ext = out.suffix.lower()
    if ext not in (".usda", ".usdc", ".usd"):
        raise CharanimError(f"{out}: write .usda, .usdc or .usd (got {ext or 'no extension'})")
    return out


def relative_asset_path(target, out_path) -> str:
    """The asset path of ``target`` as written in a layer saved at ``out_path``.

    Relative (``./x`` or ``../x``) when both are on one file system tree, so the output folder can be
    moved together with what it refers to; POSIX separators.
    """
    target = Path(target).resolve()
    folder = Path(out_path).resolve().parent
    try:
        rel = os.path.relpath(target, folder)
    except ValueError:  # different drives on Windows
        return target.as_posix()
    rel = Path(rel).as_posix()
    return rel if rel.startswith("../") else f"./{rel}"


def new_layer_stage(out_path, sublayers=()):
    """An in-memory stage whose root layer will be saved at ``out_path``.

    Parameters
    ----------
    out_path : path-like
        Where the layer will be written; fixes the file format and anchors relative asset paths.
    sublayers : sequence of path-like
        Layers to sublayer, strongest first; written relative to ``out_path``.

    Returns
    -------
    pxr.Usd.Stage
    """
    from pxr import Sdf, Usd

    out = Path(out_path).resolve()
    ext = out.suffix.lower().lstrip(".") or "usda"
    fmt = Sdf.FileFormat.FindByExtension("usda" if ext == "usda" else "usdc")
    # an in-memory layer whose identifier is the final path: relative asset paths anchor there
    layer = Sdf.Layer.New(fmt, str(out))
    if layer is None:  # the identifier is taken by a layer already open in this process
        layer = Sdf.Layer.CreateAnonymous(f"charanim.{fmt.primaryFileExtension}")
    layer.subLayerPaths[:] = [relative_asset_path(p, out) for p in sublayers]
    stage = Usd.Stage.Open(layer, Usd.Stage.LoadAll)
    return stage


def copy_stage_metadata(src_stage, dst_stage) -> None:
    """Copy upAxis, metersPerUnit, time codes per second, frames per second and the default prim."""
    from pxr import UsdGeom

    UsdGeom.SetStageUpAxis(dst_stage, UsdGeom.GetStageUpAxis(src_stage))
    UsdGeom.SetStageMetersPerUnit(dst_stage, UsdGeom.GetStageMetersPerUnit(src_stage))
    src = src_stage.GetRootLayer()
    if src.HasTimeCodesPerSecond():
        dst_stage.SetTimeCodesPerSecond(src_stage.GetTimeCodesPerSecond())
    if src.HasFramesPerSecond():
        dst_stage.SetFramesPerSecond(src_stage.GetFramesPerSecond())
    if src_stage.HasAuthoredTimeCodeRange():
        dst_stage.SetStartTimeCode(src_stage.GetStartTimeCode())
        dst_stage.SetEndTimeCode(src_stage.GetEndTimeCode())
    if src.defaultPrim:
        dst_stage.GetRootLayer().defaultPrim = src.defaultPrim


def save_layer(layer, out_path) -> Path:
    """Write a layer to ``out_path`` atomically, through :func:`charanim_usd.io.atomic.atomic_path`.

    The layer is exported to a temporary file in the destination folder, then renamed over
    ``out_path``.

    Parameters
    ----------
    layer : pxr.Sdf.Layer
    out_path : path-like
        ``.usda`` (text), ``.usdc`` or ``.usd`` (crate).

    Returns
    -------
    pathlib.Path

    Raises
    ------
    CharanimError
        The output folder does not exist or the export failed; nothing is left at ``out_path``.
    """
    out = check_layer_name(out_path)
    from pxr import Tf

    with atomic_path(out, what="stage") as tmp:
        args = {"format": "usdc"} if out.suffix.lower() == ".usd" else {}
        try:
            ok = layer.Export(str(tmp), args=args)
        except Tf.ErrorException as exc:
            raise CharanimError(f"{out}: USD could not write the layer: {_tf_reason(exc)}") from None
        if not ok:
            raise CharanimError(f"{out}: USD could not write the layer (full disk or no permission?)")
    return out


def open_stage(path, what: str = "stage", *, sublayers: bool = False):
    """Open a USD file read-only, turning every failure into a :class:`StageReadError`.

    Parameters
    ----------
    path : str or os.PathLike
        A ``.usd``, ``.usda``, ``.usdc`` or ``.usdz`` file.
    what : str
        How the message names the file's role ("template", "stage").
    sublayers : bool
        Refuse a stage with a sublayer USD cannot open (USD skips it with a warning, which ``info``
        and ``validate`` report as such); readers of a template ask for it, so that a missing layer
        is named instead of what its absence leaves (no SkelRoot).

    Returns
    -------
    pxr.Usd.Stage

    Raises
    ------
    StageReadError
        Missing file, unknown extension, or a file USD cannot read.
    """
    from pxr import Tf, Usd

    path = Path(path)
    if not path.exists():
        raise StageReadError(f"{path}: no such file")
    if path.is_dir():
        raise StageReadError(f"{path}: is a folder, not a USD {what}")
    if path.suffix.lower() not in USD_EXTENSIONS:
        raise StageReadError(
            f"{path}: not a USD file (extension {path.suffix or 'none'}; expected one of {', '.join(USD_EXTENSIONS)})"
        )
    if path.stat().st_size == 0:
        raise StageReadError(f"{path}: empty file, not a USD {what}")
    try:
        stage = Usd.Stage.Open(str(path), Usd.Stage.LoadAll)
    except Tf.ErrorException as exc:
        raise StageReadError(f"{path}: USD cannot read this file: {_tf_reason(exc)}") from None
    except MemoryError:
        raise StageReadError(f"{path}: out of memory reading this file") from None
    if stage is None:
        raise StageReadError(f"{path}: USD cannot read this file")
    if sublayers:
        _check_sublayers(stage, path)
    return stage


def _check_sublayers(stage, path) -> None:
    """A sublayer USD could not open (it skips those with a warning) is an error naming it."""
    from pxr import Sdf

    for layer in stage.GetLayerStack(includeSessionLayers=False):
        for sub in layer.subLayerPaths:
            if Sdf.Layer.Find(layer.ComputeAbsolutePath(sub)) is None:
                where = "" if layer == stage.GetRootLayer() else f" (in {Path(layer.identifier).name})"
                raise StageReadError(f"{path}: sublayer @{sub[:120]}@{where} cannot be opened")


def as_stage(stage, what: str = "stage"):
    """``stage`` as an open stage, with the name messages give it.

    Parameters
    ----------
    stage : str, os.PathLike or pxr.Usd.Stage
        A file, opened with :func:`open_stage`, or a stage already open (returned as it is).
    what : str
        How messages name the file's role.

    Returns
    -------
    stage : pxr.Usd.Stage
    name : str
        The path as given, or the open stage's root layer file (its identifier when in memory).

    Raises
    ------
    StageReadError
        As :func:`open_stage`.
    """
    from pxr import Usd

    if isinstance(stage, Usd.Stage):
        layer = stage.GetRootLayer()
        return stage, (layer.realPath or layer.identifier)
    return open_stage(stage, what), os.fspath(stage)


def _tf_reason(exc) -> str:
    """The message of a pxr Tf error without its C++ function and source location."""
    try:
        text = str(exc)
    except UnicodeDecodeError:  # the message quotes bytes of a broken file
        text = "the file is not valid UTF-8 text"
    text = " ".join(text.split())
    found = re.findall(r" : '(.*?)'(?= Error in |$)", text)
    return (found[0] if found else text)[:300]
