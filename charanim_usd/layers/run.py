"""``charanim run``: contour, silhouette, correspondences, fit, texture, backdrop, animation and
verification in one go, into one output folder.

Each step writes its own layer and each layer sublayers the one before it::

    character.usda        the root stage a person opens (sublayers animation.usdc); small text
    animation.usdc        SkelAnimation(s), time-sampled Skeleton/SkelRoot extents, a ``motion``
                          variant set with several motions
    material.usdc         UV atlas, UsdPreviewSurface material, backdrop card
    fit.usdc              the fitted SkelRoot (points, normals, extents) and the Charanim* prims,
                          over the template
    material_texture.png, material_backdrop.png, report.json, preview.png
    character.<motion>.usda   with several motions, one root stage per motion (its variant selected)
    template/, drawing/   the template (and what it composes) and the drawing, localized

so that the folder is self-contained (``--reference-template`` refers to the template where it is
instead), and so a later step can be redone (``charanim texture fit.usdc -o material.usdc``, ``charanim animate``)
without redoing the ones before. The three step layers hold big arrays (points, UVs, weights) and
per-frame samples, so they are written as crate (binary) files, which USD reads much faster than
text and NVIDIA's asset validator asks for (``UsdAsciiPerformanceChecker``); the root stage only
sublayers and carries the stage metadata, so it stays a small ``.usda`` you can read (``--format
usdc`` or ``usdz`` changes only it). Everything is first written into a scratch folder beside the output
folder (at the same depth, so relative paths to the inputs stay right), which then replaces the output
folder as a whole in one step (:mod:`charanim_usd.io.folders`): a run that fails, is interrupted or
killed leaves the complete previous result or the complete new one, never a mix. Every check that needs
no fit (motions, joint maps, options, the output guard) runs first (:mod:`charanim_usd.layers.preflight`).
"""

from __future__ import annotations

import logging
import os
import time
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path

from charanim_usd.errors import CharanimError
from charanim_usd.io.folders import replace_folder, scratch_folder
from charanim_usd.layers.preflight import preflight_run as _preflight

__all__ = ["RunResult", "run_pipeline", "LAYERS"]

log = logging.getLogger(__name__)

#: File names of the layers a run writes (the root stage's name is configurable).
LAYERS = {"fit": "fit.usdc", "material": "material.usdc", "animation": "animation.usdc"}


@dataclass
class RunResult:
    """What a run wrote and measured.

    Attributes
    ----------
    out_dir : Path
    root : Path
        The root stage.
    files : list of Path
        Everything written into ``out_dir``.
    report : dict
        The figures of every step (also written as ``report.json``).
    """

    out_dir: Path
    root: Path
    files: list = field(default_factory=list)
    report: dict = field(default_factory=dict)


def run_pipeline(
    template,
    image,
    motions,
    out_dir,
    *,
    root_name: str = "character",
    fmt: str = "usda",
    mask=None,
    correspondences=None,
    annotations=None,
    skel_root=None,
    contour_spacing: float | None = None,
    resolution: int = 2048,
    texture_format: str = "png",
    backdrop: bool = True,
    back: str = "clean",
    back_image=None,
    map_file=None,
    in_place: bool = False,
    frame_range=None,
    fps=None,
    up: str = "auto",
    verify_frames="all",
    tolerance: float = 1e-5,
    preview: bool = True,
    gate=None,
    keep_poor_fit: bool = False,
    force: bool = False,
    reference_template: bool = False,
) -> RunResult:
    """Run every step of charanim and write the layered result into ``out_dir``.

    Parameters
    ----------
    template : path-like
        UsdSkel-rigged template.
    image : path-like
        Character drawing.
    motions : sequence of path-like
        BVH files (at least one); several become variants of a ``motion`` variant set.
    out_dir : path-like
        Output folder (created; existing files of the same names are replaced at the end).
    root_name : str
        File stem of the root stage.
    fmt : {"usda", "usdc", "usdz"}
        Format of the root stage; ``usdz`` packages every layer and image into one file.
    mask, correspondences, annotations, skel_root, contour_spacing
        Options of the fit (:func:`charanim_usd.layers.fit.fit_character`).
    resolution, texture_format, backdrop, back, back_image
        Options of the texture step (:func:`charanim_usd.layers.material.texture_character`).
    map_file, in_place, frame_range, fps, up
        Options of the animation step (:func:`charanim_usd.layers.animation.animate_stage`).
    verify_frames, tolerance
        The verification of the written stage (:func:`charanim_usd.checks.verify.verify_stage`).
    preview : bool
        Render ``preview.png`` (needs the headless renderer; skipped with a warning when unavailable).
    gate, keep_poor_fit, force
        The quality gate's levels, whether to keep a fit it fails and to fit a drawing of another
        kind of figure (:func:`charanim_usd.layers.fit.fit_character`); the texture and the motions
        are judged too. The verdict goes to ``report.json`` and the root stage's CharanimFitAPI.
    reference_template : bool
        Sublayer the template where it is instead of copying it into ``out_dir`` (:func:`_localize_inputs`).

    Returns
    -------
    RunResult

    Raises
    ------
    CharanimError
        From the step that failed (nothing is left in ``out_dir`` from this run).
    """
    motions, out_dir = [Path(m) for m in motions], Path(out_dir)
    _check_run_inputs(template, image, mask, motions, out_dir, fmt)
    # everything that can fail without a fit fails now, not minutes in
    checks = {"root_name": root_name, "resolution": resolution, "verify_frames": verify_frames, "up": up}
    motion_checks = {"skel_root": skel_root, "map_file": map_file, "frame_range": frame_range, "fps": fps}
    inputs = [image, mask, correspondences, annotations, map_file, back_image]
    _preflight(template, motions, out_dir, inputs, **checks, **motion_checks)
    fit_options = dict(
        skel_root=skel_root,
        mask=mask,
        correspondences=correspondences,
        annotations=annotations,
        contour_spacing=contour_spacing,
        gate=gate,
        keep_poor_fit=keep_poor_fit,
        force=force,
    )
    texture_options = dict(resolution=resolution, fmt=texture_format, backdrop=backdrop, back=back)
    anim_options = dict(
        map_file=map_file, in_place=in_place, frame_range=frame_range, fps=fps, skel_root=skel_root, up=up
    )
    made = _make_parents(out_dir)
    report: dict = {"template": str(template), "image": str(image), "motions": [str(m) for m in motions]}
    timings = {}
    texture_options["back_image"] = back_image
    try:
        root_path, files = _run_steps(
            template,
            image,
            motions,
            out_dir,
            report,
            timings,
            root_name,
            fmt,
            fit_options,
            texture_options,
            anim_options,
            reference_template,
            verify_frames,
            tolerance,
            preview,
        )
    except BaseException:
        _remove_made(made)
        raise
    return RunResult(out_dir=out_dir, root=out_dir / root_path.name, files=files, report=report)


def _run_steps(
    template,
    image,
    motions,
    out_dir,
    report,
    timings,
    root_name,
    fmt,
    fit_options,
    texture_options,
    anim_options,
    reference_template,
    verify_frames,
    tolerance,
    preview,
):
    """Every step of a run in a scratch folder beside ``out_dir``, which then replaces ``out_dir`` as a
    whole. Returns (the root stage in the scratch folder, the files now in ``out_dir``)."""
    with scratch_folder(out_dir) as scratch:
        fit_path, material_path, anim_path = (scratch / LAYERS[k] for k in ("fit", "material", "animation"))
        _fit_and_texture(
            template, image, fit_path, material_path, report, timings, fit_options, texture_options
        )
        _animate(material_path, motions, anim_path, report, timings, anim_options, fit_options, image)
        if not reference_template:
            _localize_inputs(scratch, fit_path, (template, image, fit_options["mask"]), timings)
        root_path = _write_roots(scratch / f"{root_name}.{fmt}", anim_path, report)
        root_path = _verify_and_finish(
            root_path, report, timings, verify_frames, tolerance, preview, usdz=fmt == "usdz"
        )
        return root_path, _put_in_place(scratch, out_dir)


def _make_parents(out_dir: Path) -> list:
    """Make the missing parent folders of ``out_dir``; returns them, deepest first."""
    missing = []
    for folder in out_dir.resolve().parents:
        if folder.is_dir():
            break
        if folder.exists():
            raise CharanimError(f"{out_dir}: {folder} exists and is not a folder")
        missing.append(folder)
    for folder in reversed(missing):
        try:
            folder.mkdir()
        except OSError as exc:
            raise CharanimError(
                f"{out_dir}: cannot make the folder {folder}: {exc.strerror or exc}"
            ) from None
    return missing


def _remove_made(made: list) -> None:
    """The parent folders a failed run made, when they are left empty (deepest first)."""
    for folder in made:
        with suppress(OSError):
            folder.rmdir()


def _fit_and_texture(template, image, fit_path, material_path, report, timings, fit_options, texture_options):
    """The fit and texture steps of a run, each judged by the quality gate (``report`` gets their
    figures and ``quality``)."""
    from charanim_usd.layers.fit import fit_character
    from charanim_usd.layers.material import texture_character

    with _step(timings, "fit", f"fitting {Path(template).name} to {Path(image).name}"):
        report["fit"] = fit_character(template, image, fit_path, **fit_options).report()
    resolution = texture_options["resolution"]
    with _step(timings, "texture", f"texturing ({resolution} x {resolution})"):
        report["texture"] = texture_character(
            fit_path, material_path, skel_root=fit_options["skel_root"], **texture_options
        ).report()
    report["quality"] = _judge_texture(report, fit_options["gate"], fit_options["keep_poor_fit"], image)


def _animate(material_path, motions, anim_path, report, timings, anim_options, fit_options, image):
    """The animation step of a run, judged by the quality gate in motion (``report`` gets its figures
    and the updated ``quality``)."""
    from charanim_usd.layers.animation import animate_stage

    with _step(timings, "animation", f"animating {len(motions)} motion(s)"):
        anim = animate_stage(material_path, motions, anim_path, **anim_options)
        report["animation"] = _jsonable(anim)
    report["quality"] = _judge_animation(
        anim_path, report["quality"], fit_options["gate"], fit_options["keep_poor_fit"], image
    )


@contextmanager
def _step(timings: dict, name: str, message: str):
    """Log the step's progress line (INFO) and book its seconds under ``name`` (when it succeeds)."""
    clock = time.perf_counter()
    log.info("%s", message)
    yield
    timings[name] = time.perf_counter() - clock


def _check_run_inputs(template, image, mask, motions: list, out_dir: Path, fmt: str) -> None:
    """Fail before any work: no or malformed motions, an unknown format, an unusable output folder,
    inputs inside it."""
    if not motions:
        raise CharanimError("charanim run needs at least one BVH motion")
    if fmt not in ("usda", "usdc", "usdz"):
        raise CharanimError(f"unknown root stage format {fmt!r} (usda, usdc or usdz)")
    if out_dir.exists() and not out_dir.is_dir():
        raise CharanimError(f"{out_dir}: exists and is not a folder")
    for src in [template, image, mask, *motions]:
        if src is not None and Path(src).resolve().parent == out_dir.resolve():
            # the scratch folder would not see it at the same relative path, and we could replace it
            raise CharanimError(f"{src}: inputs must not live in the output folder {out_dir}")


def _verify_and_finish(
    root_path: Path,
    report: dict,
    timings: dict,
    frames,
    tolerance: float,
    preview: bool,
    usdz: bool,
) -> Path:
    """Verify the written stage, render the preview, package a usdz and write ``report.json``, all
    beside ``root_path``. Returns the root stage to move into place (the package for a usdz)."""
    from charanim_usd.checks.verify import verify_stage
    from charanim_usd.layers.fit import write_report

    scratch = root_path.parent
    with _step(timings, "verify", "verifying skinning against UsdSkel"):
        check = verify_stage(root_path, frames=frames, tolerance=tolerance)
        report["verify"] = check.to_dict()
    if not check.ok:
        raise CharanimError(f"{root_path.name}: verification failed: {check.format().splitlines()[-1]}")
    if preview:
        with _step(timings, "preview", "rendering preview.png"):
            _render_preview(root_path, scratch / "preview.png", report)
    if usdz:
        root_path = _package_usdz(root_path, root_path.with_suffix(".usdz"))
    report["timings"] = {k: round(v, 3) for k, v in timings.items()}
    report["root"] = root_path.name
    write_report(_outside_scratch(report, scratch), scratch / "report.json")
    return root_path


def _judge_texture(report: dict, gate, keep_poor_fit: bool, image) -> dict:
    """The fit's quality with the texture's ``textureCoverage`` added; raises :class:`PoorFitError` on
    ``fail`` unless ``keep_poor_fit``."""
    from charanim_usd.checks.gate import enforce
    from charanim_usd.checks.quality import Figure, Quality

    quality = Quality.from_json(report["fit"]["quality"], gate)
    quality.add(Figure("textureCoverage", float(report["texture"]["drawingCoverage"])))
    return enforce(quality, image, keep_poor_fit, added=["textureCoverage"])


def _judge_animation(anim_path: Path, quality: dict, gate, keep_poor_fit: bool, image) -> dict:
    """The run's quality with the animated mesh's figures at sampled frames of every motion added;
    raises :class:`PoorFitError` on ``fail`` unless ``keep_poor_fit``."""
    from charanim_usd.checks.gate import enforce, stage_animation_figures
    from charanim_usd.checks.quality import Quality

    figures = stage_animation_figures(anim_path)
    judged = Quality.from_json(quality, gate).extend(figures)
    return enforce(judged, image, keep_poor_fit, added=[f.name for f in figures])


def _write_root(root_path: Path, anim_path: Path, quality: dict | None = None) -> Path:
    """The root stage: it sublayers the animation layer, carries the stage metadata and the run's
    quality verdict (over the fitted SkelRoot's CharanimFitAPI)."""
    from charanim_usd.usd.fit_prims import author_quality
    from charanim_usd.usd.stage import copy_stage_metadata, new_layer_stage, open_stage, save_layer

    stage = new_layer_stage(root_path, [anim_path])
    src = open_stage(anim_path)
    copy_stage_metadata(src, stage)
    if quality is not None:
        from charanim_usd.schemas.tokens import FIT_API

        for prim in src.Traverse():
            if prim.HasAPI(FIT_API):
                author_quality(stage.OverridePrim(prim.GetPath()), quality)
    save_layer(stage.GetRootLayer(), root_path)
    return root_path


def _package_usdz(root_path: Path, package: Path) -> Path:
    """Package the root stage with every layer and image it uses into ``package``."""
    from pxr import Sdf, Tf, UsdUtils

    try:
        ok = UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(root_path)), str(package))
    except Tf.ErrorException as exc:
        reason = " ".join(str(exc).split())[-200:]
        raise CharanimError(f"{package.name}: USD could not package the stage: {reason}") from None
    if not ok or not package.is_file() or package.stat().st_size == 0:
        raise CharanimError(f"{package.name}: USD could not package the stage (full disk?)")
    return package


def _localize_inputs(scratch: Path, fit_path: Path, inputs: tuple, timings: dict) -> None:
    """Make the run's folder self-contained: the template and what it composes copied into
    ``template/`` (:func:`charanim_usd.usd.localize.localize_template`), the drawing and mask into
    ``drawing/``, and the fit layer's asset paths to them (its sublayer, the Charanim* prims' image,
    mask and template) pointed at the copies, so that the folder can be copied, moved or zipped alone.
    The fit is made from the inputs where they are, so that its messages name them.
    (``--reference-template`` skips this: the fit layer keeps its relative paths to the inputs.)"""
    from charanim_usd.usd.localize import (
        DRAWING_FOLDER,
        TEMPLATE_FOLDER,
        copy_files,
        localize_template,
        repoint_asset_paths,
    )

    template, image, mask = inputs
    with _step(timings, "localize", f"copying {Path(template).name} into {TEMPLATE_FOLDER}/"):
        copies = [localize_template(template, scratch / TEMPLATE_FOLDER)]
        copies += copy_files([image, mask], scratch / DRAWING_FOLDER)
        repoint_asset_paths(fit_path, {src: dst for src, dst in zip(inputs, copies) if src is not None})


def _write_roots(root_path: Path, anim_path: Path, report: dict) -> Path:
    """The root stage (:func:`_write_root`) and one root stage per motion variant beside it (none for
    a single motion). For a ``.usdz`` the root stage is written as ``.usda`` (packaged at the end)
    and each per-motion stage is packaged as a usdz too. Returns the root stage written."""
    from charanim_usd.usd.variants import write_motion_stages

    usdz = root_path.suffix == ".usdz"
    root_path = _write_root(
        root_path.with_suffix(".usda") if usdz else root_path, anim_path, report["quality"]
    )
    paths = write_motion_stages(root_path)
    if usdz:
        paths = [_package_usdz(p, p.with_suffix(".usdz")) for p in paths]
    report["motion_roots"] = [p.name for p in paths]
    return root_path


def _render_preview(stage_path: Path, png: Path, report: dict) -> None:
    """Render the contact sheet; no headless OpenGL here is a warning, not a failed run."""
    from charanim_usd.errors import PreviewError
    from charanim_usd.preview import render_preview

    try:
        result = render_preview(stage_path, png, frames=4)
    except PreviewError as exc:
        log.warning("no preview: %s", exc)
        report["preview"] = None
        return
    report["preview"] = {
        "file": png.name,
        "tiles": result.tiles_rendered,
        "seconds": round(float(result.render_seconds), 3),
    }


def _put_in_place(scratch: Path, out_dir: Path) -> list:
    """The complete scratch folder becomes ``out_dir`` in one step (:func:`charanim_usd.io.folders.replace_folder`);
    returns the files the run wrote, at their place in ``out_dir``."""
    names = sorted(p.relative_to(scratch) for p in scratch.rglob("*") if p.is_file())
    replace_folder(scratch, out_dir)
    return [out_dir / name for name in names]


def _outside_scratch(value, scratch: Path):
    """``value`` (JSON-ready) with every path into the scratch folder made relative to it: the files
    end up in the output folder, and the report names them relative to it."""
    prefix = str(scratch.resolve()) + os.sep
    alt = str(scratch) + os.sep
    if isinstance(value, dict):
        return {k: _outside_scratch(v, scratch) for k, v in value.items()}
    if isinstance(value, list):
        return [_outside_scratch(v, scratch) for v in value]
    if isinstance(value, str):
        for p in (prefix, alt):
            if value.startswith(p):
                return value[len(p) :]
            value = value.replace(p, "")
    return value


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    return str(value)
