"""The batch's task functions: one per kind of task, each calling a layer's orchestrator.

:func:`run_task` runs one task on a Dask worker or in the calling process: it skips a task whose stamp
is valid, fails a task whose dependencies failed without running it, and turns a step's
:class:`~charanim_usd.errors.CharanimError` into a failed result, so one bad input fails only the tasks
that need it.
"""

from __future__ import annotations

import json
import logging
import shutil
import sys
import time
import traceback
from functools import partial
from pathlib import Path

from charanim_usd.batch.graph import Task
from charanim_usd.batch.stamps import read_stamp, remove_stale_temporaries, write_stamp
from charanim_usd.checks.gate import stage_animation_figures
from charanim_usd.checks.quality import Figure, Quality
from charanim_usd.errors import CharanimError
from charanim_usd.io.atomic import atomic_write_text

__all__ = ["run_task", "task_result", "failed_dependency"]

log = logging.getLogger(__name__)


def _localized_inputs(task: Task) -> tuple:
    """The fit's (template, image, mask, files): the inputs copied into the character's folder
    (``template/``, ``drawing/``), so that it holds everything its stages name, or the inputs where
    they are with the ``reference_template`` option."""
    from charanim_usd.usd.localize import DRAWING_FOLDER, TEMPLATE_FOLDER, copy_files, localize_template

    a = task.args
    if a.get("reference_template"):
        return a["template"], a["image"], a["mask"], []
    cdir = Path(task.outputs[0]).parent
    # a fresh copy each time: a template that lost a dependency leaves no stale one behind
    _remove_localized(cdir)
    try:
        template = localize_template(a["template"], cdir / TEMPLATE_FOLDER)
        image, mask = copy_files([a["image"], a["mask"]], cdir / DRAWING_FOLDER)
    except BaseException:
        _remove_localized(cdir)
        raise
    files = sorted(
        str(p) for f in (TEMPLATE_FOLDER, DRAWING_FOLDER) for p in (cdir / f).rglob("*") if p.is_file()
    )
    return template, image, mask, files


def _remove_localized(cdir: Path) -> None:
    """Remove the localized inputs of a character's folder (before a new copy, after a failed fit)."""
    from charanim_usd.usd.localize import DRAWING_FOLDER, TEMPLATE_FOLDER

    for name in (TEMPLATE_FOLDER, DRAWING_FOLDER):
        shutil.rmtree(cdir / name, ignore_errors=True)


def _step_fit(task: Task, deps) -> dict:
    from charanim_usd.layers.fit import fit_character

    a = task.args
    Path(task.outputs[0]).parent.mkdir(parents=True, exist_ok=True)
    template, image, mask, files = _localized_inputs(task)
    try:
        result = fit_character(
            template,
            image,
            task.outputs[0],
            skel_root=a["skel_root"],
            mask=mask,
            correspondences=a["correspondences"],
            annotations=a["annotations"],
            contour_spacing=a["contour_spacing"],
            keep_poor_fit=a.get("keep_poor_fit", False),
            force=a.get("force", False),
        )
    except BaseException:
        if files:  # a failed fit leaves nothing behind, its copies of the inputs neither
            _remove_localized(Path(task.outputs[0]).parent)
        raise
    rep = result.report()
    out = {
        "silhouetteIoU": rep["silhouetteIoU"],
        "verdict": rep["quality"]["verdict"],
        "quality": rep["quality"]["worst"],
    }
    if files:
        out["files"] = files
    return out


def _step_texture(task: Task, deps) -> dict:
    from charanim_usd.layers.material import texture_character

    a = task.args
    tex = texture_character(
        a["fit"],
        task.outputs[0],
        resolution=a["resolution"],
        fmt=a["texture_format"],
        back=a["back"],
        back_image=a.get("back_image"),
        backdrop=a["backdrop"],
        skel_root=a["skel_root"],
    )
    rep = tex.report()
    out = {k: rep[k] for k in ("frontFidelityMAE255",) if k in rep}
    out["quality"] = _judged([Figure("textureCoverage", float(rep["drawingCoverage"]))], a["fit"])
    if tex.backdrop_path is not None:
        out["files"] = [str(tex.backdrop_path)]
    return out


def _step_animate(task: Task, deps) -> dict:
    from charanim_usd.layers.animation import animate_stage

    a = task.args
    Path(task.outputs[0]).parent.mkdir(parents=True, exist_ok=True)
    info = animate_stage(
        a["material"],
        [a["bvh"]],
        task.outputs[0],
        map_file=a["map_file"],
        in_place=a["in_place"],
        frame_range=a["frame_range"],
        fps=a["fps"],
        skel_root=a["skel_root"],
        up=a["up"],
    )
    m = info["motions"][0]
    quality = _judged(stage_animation_figures(task.outputs[0]), task.outputs[0])
    return {
        "quality": quality,
        "skel_root": info["skel_root"],
        "skeleton": info["skeleton"],
        "animation": info["animation"],
        "time_codes_per_second": float(info["time_codes_per_second"]),
        "end_time_code": float(info["end_time_code"]),
        "frames": int(m["frames"]),
        "mapped": int(m["mapped"]),
    }


def _judged(figures, where) -> dict:
    """The quality gate's figures of a texture or animate task, judged at the default levels and
    reported (a warning line for any not at ``pass``; the fit task is the one that fails on ``fail``)."""
    quality = Quality().extend(figures)
    for figure in quality.bad():
        log.warning("%s: fit quality: %s: %s", where, figure.level, quality.describe(figure))
    return {n: f.to_json() for n, f in quality.figures.items()}


def _step_verify(task: Task, deps) -> dict:
    from charanim_usd.checks.verify import verify_stage

    a = task.args
    report = verify_stage(a["stage"], frames=a["verify_frames"], tolerance=a["tolerance"])
    doc = report.to_dict()
    doc["path"] = Path(a["stage"]).name  # relative: the output must not depend on where OUTDIR is
    atomic_write_text(task.outputs[0], json.dumps(doc, indent=2, sort_keys=True) + "\n")
    if not report.ok:
        raise CharanimError(
            f"{Path(a['stage']).name}: verification failed: {report.format().splitlines()[-1]}"
        )
    return {"max_relative": report.max_relative, "frames": len(report.frames)}


def _step_assemble(task: Task, deps) -> dict:
    """The root stage: the material layer plus a ``motion`` variant set referencing each motion's animation."""
    from charanim_usd.usd.skel_writer import bind_animation
    from charanim_usd.usd.stage import (
        copy_stage_metadata,
        new_layer_stage,
        open_stage,
        relative_asset_path,
        save_layer,
    )
    from charanim_usd.usd.variants import (
        author_motion_variants,
        set_character,
        single_root_prim,
        variant_name,
        write_motion_stages,
    )

    root = Path(task.outputs[0])
    ok = [(d, Path(d["outputs"][0])) for d in deps if d["status"] != "failed"]
    missing = [d for d in deps if d["status"] == "failed"]
    if not ok:
        raise CharanimError(f"{task.character}: no motion could be animated")
    material = task.args["material"]
    # the character by reference to its root prim, so that each variant's bounds are stronger than
    # the material layer's static ones (an input with several root prims: sublayered, union bounds)
    material_stage = open_stage(material, "material layer")
    referenced = single_root_prim(material_stage)
    stage = new_layer_stage(root)
    set_character(stage.GetRootLayer(), relative_asset_path(material, root), referenced)
    copy_stage_metadata(material_stage, stage)
    first = ok[0][0]["result"]
    tcps = first["time_codes_per_second"]
    stage.OverridePrim(first["skel_root"])
    bind_animation(stage.GetPrimAtPath(first["skeleton"]), first["animation"])
    used, variants, end = set(), [], 0.0
    for d, layer in ok:
        r = d["result"]
        name = variant_name(d["motion"], used)
        used.add(name)
        variants.append(
            (name, partial(_reference_animation, stage, r["animation"], relative_asset_path(layer, root)))
        )
        end = max(end, r["end_time_code"] * tcps / r["time_codes_per_second"])
    names = author_motion_variants(
        stage,
        first["skel_root"],
        first["skeleton"],
        first["animation"],
        variants,
        (tcps, 0.0, end),
        inside_variants=referenced is not None,
    )
    save_layer(stage.GetRootLayer(), root)
    # one root stage per motion beside it, for importers without variant selection
    out = {"variants": names, "files": [str(p) for p in write_motion_stages(root)]}
    if missing:
        out["partial"] = True
        out["note"] = "written without motion(s) " + ", ".join(d["motion"] for d in missing) + " (failed)"
    return out


def _reference_animation(stage, animation_path: str, asset_path: str) -> None:
    """Override ``animation_path`` in the edit target with a reference to that prim of ``asset_path``."""
    stage.OverridePrim(animation_path).GetReferences().AddReference(asset_path, animation_path)


_STEPS = {
    "fit": _step_fit,
    "texture": _step_texture,
    "animate": _step_animate,
    "verify": _step_verify,
    "assemble": _step_assemble,
}


def _worker_name() -> str:
    """The Dask worker's address, or ``serial`` outside a worker.

    A Dask worker has imported ``distributed``; a serial run does not import it to learn so.
    """
    distributed = sys.modules.get("distributed")
    if distributed is None:
        return "serial"
    try:
        return distributed.get_worker().address
    except ValueError:
        return "serial"


def task_result(task: Task, status: str, error=None, result=None, worker=None) -> dict:
    """The record of a task: what :func:`run_task` returns."""
    return {
        "task": task.name,
        "kind": task.kind,
        "character": task.character,
        "motion": task.motion,
        "status": status,
        "error": error,
        "note": None,
        "seconds": 0.0,
        "worker": worker,
        "outputs": list(task.outputs),
        "result": result,
    }


def failed_dependency(task: Task, deps) -> str | None:
    """The name of the failed dependency that stops ``task``, or None.

    Any failed dependency stops a task, except an assemble task, which writes the root stage with the
    motions that did not fail and stops only when every motion failed.
    """
    bad = [d for d in deps if d["status"] == "failed"]
    if bad and (task.kind != "assemble" or len(bad) == len(deps)):
        return bad[0]["task"]
    return None


def run_task(task: Task, *deps) -> dict:
    """Run one task (on a Dask worker or in this process) unless its stamp says it is done.

    Parameters
    ----------
    task : Task
    *deps : dict
        The results of the tasks named in ``task.deps``, in that order.

    Returns
    -------
    dict
        ``task``, ``kind``, ``character``, ``motion``, ``status`` (``done``/``skipped``/``failed``),
        ``error``, ``note``, ``seconds``, ``worker``, ``outputs``, ``result`` (the step's figures, also
        kept in the stamp). Never raises for a failed step: a CharanimError becomes ``error``, any other
        exception ``internal error: Type: message``.
    """
    t0 = time.perf_counter()
    out = task_result(task, "failed", worker=_worker_name())
    if task.args.get("preflight_error"):
        out["error"] = task.args["preflight_error"]  # found before any task ran
        return out
    blocker = failed_dependency(task, deps)
    if blocker is not None:
        out["error"] = f"needs {blocker}, which failed"
        return out
    stamp = None if any(d["status"] == "failed" for d in deps) else read_stamp(task)
    if stamp is not None:
        out.update(status="skipped", result=stamp.get("result"))
        return out
    remove_stale_temporaries(task)
    try:
        result = _STEPS[task.kind](task, deps)
        if not result.get("partial"):
            write_stamp(task, result, time.perf_counter() - t0)
        out.update(status="done", result=result, note=result.get("note"))
    except CharanimError as exc:
        out["error"] = str(exc)
    except Exception as exc:  # a bug, not bad input: keep the batch going, keep the traceback in the log
        log.error("%s: %s", task.name, traceback.format_exc())
        out["error"] = f"internal error: {type(exc).__name__}: {exc}"
    out["seconds"] = round(time.perf_counter() - t0, 3)
    return out
