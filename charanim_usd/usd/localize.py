"""Self-contained output folders: the template localized into the folder, and the check that nothing
a stage needs lies outside it.

A fitted layer holds opinions *over* the template (it sublayers it), so an output folder is whole only
with the template beside it. :func:`localize_template` copies the template and every layer and asset
its stage composes (sublayers, references, payloads, textures and other asset-valued attributes, as
``UsdUtils.ComputeAllDependencies`` finds them) into a folder of the output, through
``UsdUtils.LocalizeAsset``: asset paths that pointed outside the template's folder are rewritten to the
copies, so the copy resolves everything inside the folder. A ``.usdz`` template is copied as the one
file it is. :func:`dependencies_outside` lists what a written stage still resolves outside a folder
(or cannot resolve at all): empty for a folder that can be copied, moved or zipped alone.
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

from charanim_usd.errors import CharanimError, StageReadError

__all__ = [
    "TEMPLATE_FOLDER",
    "DRAWING_FOLDER",
    "localize_template",
    "copy_files",
    "repoint_asset_paths",
    "dependencies_outside",
    "folder_size",
]

log = logging.getLogger(__name__)

#: The folder of an output that holds the localized template.
TEMPLATE_FOLDER = "template"
#: The folder of an output that holds copies of the drawing and its mask (the fit's prims name them).
DRAWING_FOLDER = "drawing"


def localize_template(template, folder) -> Path:
    """Copy ``template`` and everything its stage composes into ``folder``.

    Parameters
    ----------
    template : path-like
        The template stage (``.usd``, ``.usda``, ``.usdc`` or ``.usdz``).
    folder : path-like
        Created if missing; the copy keeps the template's file name.

    Returns
    -------
    pathlib.Path
        The localized template (``folder / template.name``).

    Raises
    ------
    StageReadError
        The template does not exist.
    CharanimError
        USD could not localize it (an unreadable layer), or the copy still depends on a file outside
        ``folder``.
    """
    from pxr import Tf, UsdUtils

    src = Path(template)
    if not src.is_file():
        raise StageReadError(f"{src}: no such file")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    dst = folder / src.name
    if src.suffix.lower() == ".usdz":  # a package holds its layers and assets already
        shutil.copyfile(src, dst)
        return dst
    try:
        ok = UsdUtils.LocalizeAsset(str(src.resolve()), str(folder.resolve()))
    except Tf.ErrorException as exc:
        raise StageReadError(
            f"{src}: USD cannot read the template or a layer it composes: {_reason(exc)}"
        ) from None
    if not ok:
        raise CharanimError(f"{src}: USD could not copy the template and its dependencies into {folder}")
    if not dst.is_file():
        raise CharanimError(f"{src}: localizing the template into {folder} did not write {dst.name}")
    outside = dependencies_outside(dst, folder)
    if outside:
        raise CharanimError(
            f"{src}: the localized template still needs {outside[0]} outside {folder} "
            "(give --reference-template to refer to the template where it is)"
        )
    log.debug("template %s localized into %s (%d bytes)", src, folder, folder_size(folder))
    return dst


def copy_files(files, folder) -> list:
    """Copy each file of ``files`` (None entries stay None) into ``folder`` under its own name.

    Returns
    -------
    list
        The copies' paths (None where ``files`` had None), in order.

    Raises
    ------
    CharanimError
        Two files of the same name.
    """
    folder = Path(folder)
    copies, names = [], set()
    for src in files:
        if src is None:
            copies.append(None)
            continue
        src = Path(src)
        if src.name in names:
            raise CharanimError(f"{src}: another input of the same name goes into {folder} already")
        names.add(src.name)
        folder.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, folder / src.name)
        copies.append(folder / src.name)
    return copies


def repoint_asset_paths(layer_path, targets: dict) -> None:
    """Point the asset paths of a layer file that resolve to given files at other files instead.

    Parameters
    ----------
    layer_path : path-like
        The layer, rewritten in place (atomically, :func:`charanim_usd.usd.stage.save_layer`).
    targets : dict
        Original file (path-like) -> its replacement (path-like); every sublayer, reference, payload
        and asset-valued attribute of the layer that resolves to an original is written as the
        replacement's path relative to the layer.
    """
    from pxr import Sdf, UsdUtils

    from charanim_usd.usd.stage import relative_asset_path, save_layer

    layer = Sdf.Layer.FindOrOpen(str(layer_path))
    if layer is None:
        raise StageReadError(f"{layer_path}: USD cannot read this layer")
    moved = {str(Path(src).resolve()): Path(dst) for src, dst in targets.items()}

    def repoint(asset: str) -> str:
        if not asset:
            return asset
        outer, bracket, inner = asset.partition("[")
        found = moved.get(str(Path(layer.ComputeAbsolutePath(outer)).resolve()))
        if found is None:
            return asset
        return relative_asset_path(found, layer_path) + (bracket + inner if bracket else "")

    UsdUtils.ModifyAssetPaths(layer, repoint)
    save_layer(layer, layer_path)


def dependencies_outside(stage_path, folder) -> list:
    """The layers and assets of a stage that resolve outside ``folder`` or do not resolve.

    Parameters
    ----------
    stage_path : path-like
        A stage file (a ``.usdz`` package is one file: what is inside it is inside the folder).
    folder : path-like

    Returns
    -------
    list of str
        Resolved paths outside ``folder``, then ``unresolved: <asset path>`` for what USD could not
        find; empty when the folder is self-contained for this stage.
    """
    from pxr import UsdUtils

    folder = Path(folder).resolve()
    layers, assets, unresolved = UsdUtils.ComputeAllDependencies(str(Path(stage_path).resolve()))
    outside = []
    for item in [*(layer.realPath for layer in layers), *assets]:
        if not item:
            continue
        # a packaged file resolves as package.usdz[inner/file]: the package is the file on disk
        on_disk = Path(item.split("[", 1)[0]).resolve()
        if not on_disk.is_relative_to(folder):
            outside.append(str(on_disk))
    return sorted(set(outside)) + [f"unresolved: {p}" for p in unresolved]


def _reason(exc) -> str:
    """The first line of a Tf error's message, without its C++ location."""
    text = " ".join(str(exc).split())
    return text.rsplit(" : ", 1)[-1].strip("'")[:300]


def folder_size(folder) -> int:
    """Bytes of the files under ``folder``."""
    return sum(p.stat().st_size for p in Path(folder).rglob("*") if p.is_file())
