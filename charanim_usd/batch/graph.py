"""Batch: many characters times many motions as one Dask task graph, idempotent and resumable.

The graph has the pipeline's real dependency structure. Per character ``c`` and each of its motions
``m``::

    fit:c ──► texture:c ──┬─► animate:c/m ──► verify:c/m
                          │         (one per motion)
                          └─► ... ──► assemble:c   (needs every animate:c/*)

and writes, into ``OUTDIR/<c>/``::

    fit.usdc                         fit_character        (sublayers the template)
    material.usdc, material_texture.png, material_backdrop.png     texture_character (sublayers fit.usdc)
    motions/<m>.usdc                 animate_stage, one motion (sublayers ../material.usdc): a complete stage
    motions/<m>.verify.json          verify_stage of that stage (our LBS against UsdSkel)
    character.usda                   the root stage: references material.usdc's root prim and holds a
                                     ``motion`` variant set on the SkelRoot, one variant per motion, each
                                     referencing the SkelAnimation of ``motions/<m>.usdc`` and holding
                                     that motion's bounds; the first motion is selected

Every task has a key: a SHA-256 of its kind, the charanim version, its options, the contents of its
input files (for the template, also of the layers and assets it composes), the relative paths from its output to them (a layer stores those), and its dependencies'
keys. After a task's outputs are in place (each written atomically by the step functions), a stamp
``.<output>.charanim-task.json`` is written atomically beside the first output, recording the key and
the SHA-256 of every output. A task whose stamp holds its key and whose outputs still hash as recorded is
skipped, so a batch killed at any moment and started again redoes only what has no valid stamp.

A task that raises a :class:`~charanim_usd.errors.CharanimError` (a bad image, a malformed BVH...) is
recorded as failed with that message; the tasks that need it fail with "needs <task>, which failed";
every other task still runs. The root stage of a character with some failed motions is written with the
motions that succeeded (without a stamp, so the next run builds it again).

Tasks run on a :class:`dask.distributed.Client`: a ``LocalCluster`` of worker *processes* with one thread
each by default (the steps hold the GIL in numpy/pxr code, and pxr is not fork-safe: Dask's nannies
spawn their workers), or any cluster the caller connects to. The driver submits a task once the tasks it needs are done, at
most one per worker thread, the longest remaining chain first (:func:`_dispatch`); Dask places and
runs it. The workers must see the inputs and the output folder at the same paths as the machine that
builds the graph (a shared file system).
"""

from __future__ import annotations

import hashlib
import heapq
import json
import logging
import os
import sys
import time
import traceback
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from charanim_usd.io.atomic import atomic_write_text
from charanim_usd.errors import CharanimError, ManifestError
from charanim_usd.layers.run import LAYERS

__all__ = [
    "Task",
    "Graph",
    "Summary",
    "build_graph",
    "run_batch",
    "run_task",
    "task_key",
    "stamp_path",
    "SUMMARY_NAME",
    "STAMP_SUFFIX",
]

log = logging.getLogger(__name__)

#: The summary written into the output folder.
SUMMARY_NAME = "batch-summary.json"
#: Stamps are ``.<output name>`` + this suffix, beside the task's first output.
STAMP_SUFFIX = ".charanim-task.json"
KINDS = ("fit", "texture", "animate", "verify", "assemble")


@dataclass
class Task:
    """One node of the batch graph (picklable: plain strings, numbers and dicts).

    Attributes
    ----------
    name : str
        ``fit:<c>``, ``texture:<c>``, ``animate:<c>/<m>``, ``verify:<c>/<m>``, ``assemble:<c>``.
    kind : str
        One of ``KINDS``.
    character : str
    motion : str or None
    deps : list of str
        Names of the tasks whose outputs this one reads.
    args : dict
        What the step needs (absolute paths, options).
    outputs : list of str
        Absolute paths of the files the task always writes; the first one carries the stamp (which also
        records files a step writes only sometimes, such as the backdrop plate).
    key : str
        SHA-256 hex digest of everything the outputs depend on.
    """

    name: str
    kind: str
    character: str
    motion: str | None
    deps: list
    args: dict
    outputs: list
    key: str = ""


@dataclass
class Graph:
    """A batch task graph: tasks in dependency order (every task after the tasks it needs).

    Attributes
    ----------
    out_dir : Path
    tasks : dict
        Name -> Task, topologically ordered.
    """

    out_dir: Path
    tasks: dict = field(default_factory=dict)

    def levels(self) -> dict:
        """Name -> depth (0 for tasks without dependencies, else 1 + the deepest dependency)."""
        depth = {}
        for name, t in self.tasks.items():
            depth[name] = 1 + max((depth[d] for d in t.deps), default=-1)
        return depth


@dataclass
class Summary:
    """What a batch did.

    Attributes
    ----------
    out_dir : str
    tasks : list of dict
        Per task, in graph order: ``task``, ``kind``, ``character``, ``motion``, ``status``
        (``done``, ``skipped`` or ``failed``), ``error`` (None or the message), ``note``, ``seconds``
        (time spent in the task, 0 when skipped before submission), ``worker``.
    seconds : float
        Wall-clock time of the whole batch.
    scheduler : str
        ``serial``, ``local`` (a LocalCluster started for this batch), or the scheduler address.
    """

    out_dir: str
    tasks: list
    seconds: float
    scheduler: str

    def _with(self, status):
        return [t for t in self.tasks if t["status"] == status]

    @property
    def done(self) -> list:
        return self._with("done")

    @property
    def skipped(self) -> list:
        return self._with("skipped")

    @property
    def failed(self) -> list:
        return self._with("failed")

    @property
    def ok(self) -> bool:
        """True when no task failed."""
        return not self.failed

    def status(self, name: str) -> str:
        """The status of the task called ``name``."""
        for t in self.tasks:
            if t["task"] == name:
                return t["status"]
        raise KeyError(name)

    def to_dict(self) -> dict:
        return {
            "out_dir": self.out_dir,
            "scheduler": self.scheduler,
            "seconds": round(self.seconds, 3),
            "counts": {
                "done": len(self.done),
                "skipped": len(self.skipped),
                "failed": len(self.failed),
                "total": len(self.tasks),
            },
            "failed": [{"task": t["task"], "error": t["error"]} for t in self.failed],
            "tasks": self.tasks,
        }

    def format(self) -> str:
        """A few human-readable lines: the counts, then one line per failed task with its reason."""
        lines = [
            f"batch: {len(self.done)} done, {len(self.skipped)} skipped, {len(self.failed)} failed "
            f"of {len(self.tasks)} tasks in {self.seconds:.1f} s ({self.scheduler})"
        ]
        for t in self.failed:
            lines.append(f"  FAILED {t['task']}: {t['error']}")
        for t in self.tasks:
            if t.get("note") and t["status"] != "failed":
                lines.append(f"  note {t['task']}: {t['note']}")
        return "\n".join(lines)


# ------------------------------------------------------------------------------------------ keys


def _sha256_file(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def task_key(kind: str, options: dict, inputs: dict, out: str, deps=(), hashes=None) -> str:
    """The key of a task: SHA-256 over what its outputs depend on.

    Parameters
    ----------
    kind : str
    options : dict
        JSON-serialisable options of the step.
    inputs : dict
        Role -> absolute path (or None) of each input file read directly.
    out : str
        The task's first output; the relative paths from it to the inputs are part of the key (the
        layers store relative asset paths).
    deps : sequence of str
        Keys of the tasks it depends on.
    hashes : dict, optional
        Path -> SHA-256 cache (filled in).

    Returns
    -------
    str
        64 hex digits.
    """
    from charanim_usd import __version__

    hashes = {} if hashes is None else hashes
    files = {}
    folder = Path(out).parent
    for role, p in sorted(inputs.items()):
        if p is None:
            files[role] = None
            continue
        if p not in hashes:
            hashes[p] = _sha256_file(p)
        files[role] = [hashes[p], Path(os.path.relpath(p, folder)).as_posix()]
    doc = {
        "kind": kind,
        "charanim": __version__,
        "options": options,
        "inputs": files,
        "deps": list(deps),
        "out": Path(out).name,
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


def stamp_path(task: Task) -> Path:
    """Where a task's stamp lives: ``.<first output name>.charanim-task.json`` beside that output."""
    first = Path(task.outputs[0])
    return first.with_name(f".{first.name}{STAMP_SUFFIX}")


def read_stamp(task: Task):
    """The task's stamp if it is valid (same key, every output present with the recorded hash), else None."""
    path = stamp_path(task)
    try:
        stamp = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(stamp, dict) or stamp.get("key") != task.key:
        return None
    recorded = stamp.get("outputs")
    folder = Path(task.outputs[0]).parent
    if not isinstance(recorded, dict) or not {Path(o).name for o in task.outputs} <= set(recorded):
        return None
    for name, digest in recorded.items():
        if Path(name).name != name:
            return None
        try:
            if _sha256_file(folder / name) != digest:
                return None
        except OSError:
            return None
    return stamp


def _write_stamp(task: Task, result: dict, seconds: float) -> None:
    from charanim_usd import __version__

    stamp = {
        "task": task.name,
        "key": task.key,
        "charanim": __version__,
        "outputs": {Path(o).name: _sha256_file(o) for o in [*task.outputs, *result.pop("files", [])]},
        "seconds": round(seconds, 3),
        "result": result,
    }
    atomic_write_text(stamp_path(task), json.dumps(stamp, indent=2, sort_keys=True) + "\n")


# ------------------------------------------------------------------------------------------ graph


def build_graph(jobs, out_dir) -> Graph:
    """Build the task graph of a list of character jobs.

    Parameters
    ----------
    jobs : sequence of charanim_usd.batch.manifest.CharacterJob
        As :func:`charanim_usd.batch.manifest.read_manifest` returns them (or built by a script: absolute paths,
        every option of ``FIT_OPTIONS``/``TEXTURE_OPTIONS`` on the character and of
        ``ANIMATION_OPTIONS``/``VERIFY_OPTIONS`` on each motion; missing ones take their defaults).
    out_dir : path-like
        The batch output folder; character ``c`` goes to ``out_dir/c``.

    Returns
    -------
    Graph
        ``3 + 2 M`` tasks per character with ``M`` motions: fit, texture, assemble, and an animate and a
        verify task per motion.

    Raises
    ------
    ManifestError
        Duplicate character or motion names, a character without motions, a missing input file.
    """
    from charanim_usd.batch.manifest import (
        ANIMATION_OPTIONS,
        FIT_OPTIONS,
        OPTION_DEFAULTS,
        TEXTURE_OPTIONS,
        VERIFY_OPTIONS,
    )

    out_dir = Path(out_dir).resolve()
    graph = Graph(out_dir=out_dir)
    hashes: dict = {}
    deps_cache: dict = {}
    seen = set()
    for job in jobs:
        c = job.name
        if c in seen:
            raise ManifestError(f"character {c!r}: duplicate name")
        seen.add(c)
        if not job.motions:
            raise ManifestError(f"character {c!r}: no motion")
        for role in ("template", "image", "mask", "annotations", "correspondences"):
            p = getattr(job, role)
            if p is not None and not Path(p).is_file():
                raise ManifestError(f"character {c!r}: {role} {str(p)!r} does not exist")
        opts = {**OPTION_DEFAULTS, **job.options}
        cdir = out_dir / c
        fit_out = cdir / LAYERS["fit"]
        fit_opts = {k: opts[k] for k in FIT_OPTIONS}
        fit_opts["skel_root"] = job.skel_root
        fit_in = {
            "template": job.template,
            "image": job.image,
            "mask": job.mask,
            "annotations": job.annotations,
            "correspondences": job.correspondences,
        }
        fit = Task(f"fit:{c}", "fit", c, None, [], {**fit_in, **fit_opts}, [str(fit_out)])
        # the layers and assets the template itself brings in (sublayers, references, textures)
        extra = {
            f"template_dep{i}": p for i, p in enumerate(_template_dependencies(job.template, deps_cache))
        }
        fit.key = task_key("fit", fit_opts, {**fit_in, **extra}, str(fit_out), hashes=hashes)

        tex_out = cdir / LAYERS["material"]
        tex_opts = {k: opts[k] for k in TEXTURE_OPTIONS}
        tex_opts["skel_root"] = job.skel_root
        ext = {"png": ".png", "exr": ".exr", "tx": ".tx"}[tex_opts["texture_format"]]
        outs = [str(tex_out), str(cdir / f"material_texture{ext}")]
        # the backdrop plate (written unless the image is transparent outside the character) is recorded
        # in the stamp by the step itself
        tex = Task(f"texture:{c}", "texture", c, None, [fit.name], {"fit": str(fit_out), **tex_opts}, outs)
        # the image and mask are read again by the texture step: their content is in fit.key already
        tex.key = task_key("texture", tex_opts, {}, str(tex_out), deps=[fit.key])
        graph.tasks[fit.name] = fit
        graph.tasks[tex.name] = tex

        anim_names = []
        motion_names = set()
        for mj in job.motions:
            m = mj.name
            if m in motion_names:
                raise ManifestError(f"character {c!r}: motion {m!r} listed twice")
            motion_names.add(m)
            if not Path(mj.path).is_file():
                raise ManifestError(f"character {c!r}: motion {m!r}: {mj.path!r} does not exist")
            mopts = {**OPTION_DEFAULTS, **mj.options}
            a_out = cdir / "motions" / f"{m}.usdc"
            a_opts = {k: mopts[k] for k in ANIMATION_OPTIONS if k != "map_file"}
            a_opts["skel_root"] = job.skel_root
            a_in = {"bvh": mj.path, "map_file": mopts["map_file"]}
            anim = Task(
                f"animate:{c}/{m}",
                "animate",
                c,
                m,
                [tex.name],
                {"material": str(tex_out), **a_in, **a_opts},
                [str(a_out)],
            )
            anim.key = task_key("animate", a_opts, a_in, str(a_out), deps=[tex.key], hashes=hashes)
            v_out = cdir / "motions" / f"{m}.verify.json"
            v_opts = {k: mopts[k] for k in VERIFY_OPTIONS}
            ver = Task(
                f"verify:{c}/{m}", "verify", c, m, [anim.name], {"stage": str(a_out), **v_opts}, [str(v_out)]
            )
            ver.key = task_key("verify", v_opts, {}, str(v_out), deps=[anim.key])
            graph.tasks[anim.name] = anim
            graph.tasks[ver.name] = ver
            anim_names.append(anim.name)
        root = cdir / "character.usda"
        asm = Task(
            f"assemble:{c}",
            "assemble",
            c,
            None,
            anim_names,
            {"material": str(tex_out), "motions": [j.name for j in job.motions]},
            [str(root)],
        )
        asm.key = task_key(
            "assemble",
            {"motions": [j.name for j in job.motions]},
            {},
            str(root),
            deps=[graph.tasks[n].key for n in anim_names],
        )
        graph.tasks[asm.name] = asm
    return graph


def _template_dependencies(template: str, cache: dict) -> list:
    """Files other than ``template`` that its stage composes (sublayers, references, payloads, assets),
    sorted; a ``.usdz`` is one file. Unresolvable ones are left to the fit to report."""
    if template not in cache:
        files = set()
        if not template.lower().endswith(".usdz"):
            from pxr import UsdUtils

            try:
                layers, assets, _ = UsdUtils.ComputeAllDependencies(template)
            except Exception:  # pxr raises Tf errors on unreadable layers: the fit task will say why
                layers, assets = [], []
            for item in [*(lay.realPath for lay in layers), *assets]:
                if item and Path(item).is_file() and Path(item).resolve() != Path(template).resolve():
                    files.add(str(Path(item).resolve()))
        cache[template] = sorted(files)
    return cache[template]


# ------------------------------------------------------------------------------------------ the steps


def _step_fit(task: Task, deps) -> dict:
    from charanim_usd.layers.fit import fit_character

    a = task.args
    Path(task.outputs[0]).parent.mkdir(parents=True, exist_ok=True)
    result = fit_character(
        a["template"],
        a["image"],
        task.outputs[0],
        skel_root=a["skel_root"],
        mask=a["mask"],
        correspondences=a["correspondences"],
        annotations=a["annotations"],
        contour_spacing=a["contour_spacing"],
    )
    rep = result.report()
    return {k: rep[k] for k in ("silhouetteIoU",) if k in rep}


def _step_texture(task: Task, deps) -> dict:
    from charanim_usd.layers.material import texture_character

    a = task.args
    tex = texture_character(
        a["fit"],
        task.outputs[0],
        resolution=a["resolution"],
        fmt=a["texture_format"],
        back=a["back"],
        backdrop=a["backdrop"],
        skel_root=a["skel_root"],
    )
    rep = tex.report()
    out = {k: rep[k] for k in ("frontFidelityMAE255",) if k in rep}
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
    return {
        "skel_root": info["skel_root"],
        "skeleton": info["skeleton"],
        "animation": info["animation"],
        "time_codes_per_second": float(info["time_codes_per_second"]),
        "end_time_code": float(info["end_time_code"]),
        "frames": int(m["frames"]),
        "mapped": int(m["mapped"]),
    }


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
    from charanim_usd.usd.skel_writer import bind_animation, set_stage_timing
    from pxr import UsdSkel

    from charanim_usd.layers.animation import (
        VARIANT_SET,
        author_animated_extents,
        single_root_prim,
        variant_name,
    )
    from charanim_usd.usd.stage import copy_stage_metadata, new_layer_stage, relative_asset_path, save_layer
    from charanim_usd.usd.stage import open_stage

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
    stage = new_layer_stage(root, [] if referenced is not None else [material])
    if referenced is not None:
        stage.DefinePrim(referenced).GetReferences().AddReference(
            relative_asset_path(material, root), referenced
        )
    copy_stage_metadata(material_stage, stage)
    first = ok[0][0]["result"]
    tcps = first["time_codes_per_second"]
    skel_root = stage.OverridePrim(first["skel_root"])
    bind_animation(stage.GetPrimAtPath(first["skeleton"]), first["animation"])
    vset = skel_root.GetVariantSets().AddVariantSet(VARIANT_SET)
    used, names, end = set(), [], 0.0
    for d, layer in ok:
        r = d["result"]
        name = variant_name(d["motion"], used)
        used.add(name)
        names.append(name)
        vset.AddVariant(name)
        vset.SetVariantSelection(name)
        with vset.GetVariantEditContext():
            anim = stage.OverridePrim(r["animation"])
            anim.GetReferences().AddReference(relative_asset_path(layer, root), r["animation"])
        end = max(end, r["end_time_code"] * tcps / r["time_codes_per_second"])
    vset.SetVariantSelection(names[0])
    set_stage_timing(stage, tcps, 0.0, end)
    # each variant's bounds at its motion's time codes as this stage maps them (after its
    # timeCodesPerSecond is set: a motion layer's rate differing from the stage's scales its times)
    times = {}
    for name in names:
        vset.SetVariantSelection(name)
        anim = UsdSkel.Animation(stage.GetPrimAtPath(first["animation"]))
        times[name] = anim.GetRotationsAttr().GetTimeSamples() or [0.0]
    vset.SetVariantSelection(names[0])
    author_animated_extents(
        stage, first["skel_root"], first["skeleton"], times, inside_variants=referenced is not None
    )
    save_layer(stage.GetRootLayer(), root)
    out = {"variants": names}
    if missing:
        out["partial"] = True
        out["note"] = "written without motion(s) " + ", ".join(d["motion"] for d in missing) + " (failed)"
    return out


def _remove_stale_temporaries(task: Task) -> None:
    """Delete temporary files a killed run left beside this task's outputs (``atomic_path`` names them
    ``.<stem>.<random>.tmp<suffix>``); the task is about to rewrite those outputs, so no one else owns them."""
    import re

    for o in [*map(Path, task.outputs), stamp_path(task)]:
        if not o.parent.is_dir():
            continue
        pattern = re.compile(rf"\.{re.escape(o.stem)}\.[A-Za-z0-9_]{{8}}\.tmp{re.escape(o.suffix)}")
        for tmp in o.parent.iterdir():
            if pattern.fullmatch(tmp.name):
                try:
                    tmp.unlink()
                except OSError:
                    pass


_STEPS = {
    "fit": _step_fit,
    "texture": _step_texture,
    "animate": _step_animate,
    "verify": _step_verify,
    "assemble": _step_assemble,
}


def _worker_name() -> str:
    """The Dask worker's address, or ``serial`` outside a worker.

    A Dask worker has imported ``distributed``; a serial run need not import it (0.6 s) to learn so.
    """
    distributed = sys.modules.get("distributed")
    if distributed is None:
        return "serial"
    try:
        return distributed.get_worker().address
    except ValueError:
        return "serial"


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
    out = {
        "task": task.name,
        "kind": task.kind,
        "character": task.character,
        "motion": task.motion,
        "status": "failed",
        "error": None,
        "note": None,
        "seconds": 0.0,
        "worker": _worker_name(),
        "outputs": list(task.outputs),
        "result": None,
    }
    bad = [d for d in deps if d["status"] == "failed"]
    if bad and (task.kind != "assemble" or len(bad) == len(deps)):
        out["error"] = f"needs {bad[0]['task']}, which failed"
        return out
    stamp = None if bad else read_stamp(task)
    if stamp is not None:
        out.update(status="skipped", result=stamp.get("result"))
        return out
    _remove_stale_temporaries(task)
    try:
        result = _STEPS[task.kind](task, deps)
        if not result.get("partial"):
            _write_stamp(task, result, time.perf_counter() - t0)
        out.update(status="done", result=result, note=result.get("note"))
    except CharanimError as exc:
        out["error"] = str(exc)
    except Exception as exc:  # a bug, not bad input: keep the batch going, keep the traceback in the log
        log.error("%s: %s", task.name, traceback.format_exc())
        out["error"] = f"internal error: {type(exc).__name__}: {exc}"
    out["seconds"] = round(time.perf_counter() - t0, 3)
    return out


# ------------------------------------------------------------------------------------------ running


class _Bar:
    """A one-line progress bar on stderr, drawn only when stderr is a terminal."""

    def __init__(self, total: int, enabled=None):
        self.total, self.n, self.failed = total, 0, 0
        self.enabled = sys.stderr.isatty() if enabled is None else enabled

    def update(self, result: dict) -> None:
        self.n += 1
        self.failed += result["status"] == "failed"
        if self.enabled:
            width = 30
            fill = int(width * self.n / max(self.total, 1))
            sys.stderr.write(
                f"\rcharanim batch [{'#' * fill}{'.' * (width - fill)}] {self.n}/{self.total} tasks"
                f"{f', {self.failed} failed' if self.failed else ''}  "
            )
            sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")
            sys.stderr.flush()


def _record(result: dict) -> dict:
    return {
        k: result[k]
        for k in ("task", "kind", "character", "motion", "status", "error", "note", "seconds", "worker")
    }


def _result(task: Task, status: str, error=None, result=None) -> dict:
    return {
        "task": task.name,
        "kind": task.kind,
        "character": task.character,
        "motion": task.motion,
        "status": status,
        "error": error,
        "note": None,
        "seconds": 0.0,
        "worker": None,
        "outputs": list(task.outputs),
        "result": result,
    }


def run_batch(
    graph_or_manifest,
    out_dir=None,
    *,
    client=None,
    workers: int = 2,
    scheduler=None,
    progress=None,
    quiet: bool = True,
    write_summary: bool = True,
) -> Summary:
    """Run a batch graph: skip what is done, run the rest on Dask, record and write the summary.

    Parameters
    ----------
    graph_or_manifest : Graph or path-like
        A graph from :func:`build_graph`, or a manifest file (then ``out_dir`` is required).
    out_dir : path-like, optional
        The output folder, for a manifest.
    client : dask.distributed.Client, optional
        Run on this client (not closed afterwards).
    workers : int
        Without ``client`` or ``scheduler``: the number of worker processes of the LocalCluster started
        for the batch (one thread each); ``0`` runs every task in this process, in graph order.
    scheduler : str, optional
        Address of a running scheduler (``tcp://host:8786``) to connect to instead.
    progress : bool, optional
        Draw a progress bar on stderr (default: when stderr is a terminal).
    quiet : bool
        No lines on stderr (the dashboard address).
    write_summary : bool
        Write ``batch-summary.json`` into the output folder.

    Returns
    -------
    Summary

    Raises
    ------
    ManifestError
        A malformed manifest (before any task runs).
    CharanimError
        The output folder cannot be created, or the scheduler cannot be reached.
    """
    t_start = time.perf_counter()
    if isinstance(graph_or_manifest, Graph):
        graph = graph_or_manifest
    else:
        from charanim_usd.batch.manifest import read_manifest

        if out_dir is None:
            raise CharanimError("run_batch: give out_dir with a manifest")
        graph = build_graph(read_manifest(graph_or_manifest), out_dir)
    try:
        graph.out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CharanimError(f"{graph.out_dir}: cannot create the output folder: {exc}") from None
    tasks = graph.tasks
    results: dict = {}
    # A task whose stamp is valid and whose dependencies are all skipped is skipped here, without a
    # cluster; any other task goes to the workers, which check its stamp again once its inputs exist.
    for name, t in tasks.items():
        if all(results.get(d, {}).get("status") == "skipped" for d in t.deps):
            stamp = read_stamp(t)
            if stamp is not None:
                results[name] = _result(t, "skipped", result=stamp.get("result"))
    todo = [n for n in tasks if n not in results]
    bar = _Bar(len(tasks), progress)
    for name in results:
        bar.update(results[name])
    mode = (
        "serial"
        if (client is None and scheduler is None and workers == 0)
        else ("local" if client is None and scheduler is None else (scheduler or _address(client)))
    )
    try:
        if todo and mode == "serial":
            for name in todo:
                t = tasks[name]
                results[name] = run_task(t, *[results[d] for d in t.deps])
                bar.update(results[name])
        elif todo:
            _run_on_dask(
                tasks, todo, results, bar, client=client, workers=workers, scheduler=scheduler, quiet=quiet
            )
    finally:
        bar.close()
    summary = Summary(
        out_dir=str(graph.out_dir),
        tasks=[_record(results[n]) for n in tasks],
        seconds=time.perf_counter() - t_start,
        scheduler=mode,
    )
    if write_summary:
        atomic_write_text(graph.out_dir / SUMMARY_NAME, json.dumps(summary.to_dict(), indent=2) + "\n")
    return summary


def _address(client) -> str:
    try:
        return client.scheduler.address
    except AttributeError:  # pragma: no cover - depends on the client
        return "client"


#: Rough relative cost of each kind of task (seconds at 512^2 textures on this machine), used only to
#: order the ready tasks: the scheduler runs first the task with the longest remaining chain.
KIND_COST = {"fit": 3.5, "texture": 2.0, "animate": 0.15, "verify": 0.1, "assemble": 0.02}


def _upward_rank(tasks: dict) -> dict:
    """Name -> an integer priority: the estimated cost (``KIND_COST``, in ms) of the longest chain from
    the task to the end of the graph, itself included (HEFT's upward rank). Higher runs first."""
    children: dict = {n: [] for n in tasks}
    for n, t in tasks.items():
        for d in t.deps:
            children[d].append(n)
    rank: dict = {}
    for n in reversed(list(tasks)):
        rank[n] = KIND_COST.get(tasks[n].kind, 1.0) + max((rank[c] for c in children[n]), default=0.0)
    return {n: int(round(1000 * r)) for n, r in rank.items()}


def _import_steps() -> None:
    """Import every step's modules (pxr, scipy, scikit-image, OpenImageIO, xatlas, pymeshlab...)."""
    import charanim_usd.layers.animation
    import charanim_usd.checks.verify
    import charanim_usd.layers.fit
    import charanim_usd.layers.material  # noqa: F401
    from charanim_usd.texture.meshcheck import import_pymeshlab

    import_pymeshlab()


def prepare_worker() -> None:
    """Import what the steps use and give OpenImageIO's thread pool one thread.

    Run once in each worker process before its first task (the LocalCluster preloads this module; on a farm,
    ``dask worker --preload charanim_usd.batch.graph``), so the imports overlap the cluster start-up instead of
    the first task of each kind. One process per core: a library thread pool per process would
    oversubscribe the cores.
    """
    import OpenImageIO as oiio

    # (not pxr's Work.SetConcurrencyLimit(1): measured, it doubles the CPU time of the texture step,
    # a second thread busy at 100 % for no speed-up)
    oiio.attribute("threads", 1)
    _import_steps()


def dask_setup(worker) -> None:
    """Dask preload hook (``--preload charanim_usd.batch.graph``): :func:`prepare_worker` in the worker."""
    prepare_worker()


#: Dask settings of the LocalCluster that ``charanim batch`` starts (not of a cluster of the user's): its
#: periodic housekeeping is slowed down. Measured on this 2-core machine, an idle 2-worker cluster used
#: 10-11 % of a core with Dask's defaults (the workers' statistical profiler sampling every 10 ms, the
#: system monitor every 0.5 s, the event-loop tick every 20 ms, work stealing every 100 ms, the
#: nannies' memory monitor every 0.1 s), 1.6-1.8 % with these; all of it is taken from the tasks. The
#: driver dispatches every task itself, so work stealing has nothing to do; the dashboard's profile
#: page stays empty.
LOCAL_CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.admin.tick.interval": "1s",
    "distributed.scheduler.work-stealing": False,
    "distributed.worker.memory.monitor-interval": "1s",
}


def _local_cluster(workers: int):
    """A LocalCluster of ``workers`` worker processes of one thread each, started and ready.

    No worker runs in the calling process, and the workers are waited for rather than added while
    the first tasks run: measured on this 2-core machine (the bench manifest, alternating runs), a
    worker sharing the process (and its GIL) with the scheduler and the client made the batch
    15.4-17.1 s against 12.7-14.7 s for two worker processes, and adding the processes without waiting
    for them 14.9 s against 12.7 s.
    """
    import dask
    from distributed import LocalCluster

    # One process per core, thread pools at one thread: Dask sets OMP, MKL and OpenBLAS to 1 before
    # spawning; the preload hook (dask_setup) does OpenImageIO and imports the steps.
    # Dask also sets MALLOC_TRIM_THRESHOLD_=65536, which turns off glibc's dynamic mmap threshold:
    # every large numpy temporary becomes an mmap/munmap pair with fresh page faults (measured:
    # fit 1.6 -> 2.2 s, texture 1.6 -> 2.1 s); the workers keep glibc's default, as `--workers 0` does.
    env = {
        k: v
        for k, v in dask.config.get("distributed.nanny.pre-spawn-environ", {}).items()
        if k != "MALLOC_TRIM_THRESHOLD_"
    }
    with dask.config.set({"distributed.nanny.pre-spawn-environ": env, **LOCAL_CLUSTER_CONFIG}):
        return LocalCluster(
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
            silence_logs=logging.ERROR,
            preload=[__name__],
        )


def dashboard_available() -> bool:
    """Whether this process can serve Dask's dashboard: it needs ``bokeh>=3.1`` (the ``dashboard`` extra).

    Without it, Dask's scheduler still serves the dashboard's address (and its ``/health`` and
    ``/metrics`` routes), but the dashboard's pages only say to install bokeh.
    """
    import importlib.util

    return importlib.util.find_spec("bokeh") is not None


def _run_on_dask(tasks, todo, results, bar, *, client, workers, scheduler, quiet) -> None:
    try:
        from distributed import Client
    except ImportError as exc:  # pragma: no cover - a dependency
        raise CharanimError(f"charanim batch needs dask.distributed: {exc}") from None
    cluster = own = None
    if client is None:
        if scheduler is not None:
            try:
                own = client = Client(scheduler, timeout="20s")
            except OSError as exc:
                raise CharanimError(f"cannot reach the Dask scheduler {scheduler}: {exc}") from None
        else:
            if int(workers) < 1:
                raise CharanimError(f"--workers must be at least 1, got {workers}")
            cluster = _local_cluster(int(workers))
            # by address: Client(cluster) waits for every worker of the cluster's spec, i.e. for the
            # worker processes to spawn and import (measured 1.0 s before the first task could start)
            own = client = Client(cluster.scheduler_address)
    try:
        # a cluster of the user's: its scheduler says whether it serves one; ours: only with bokeh here
        dash = client.scheduler_info().get("services", {}).get("dashboard")
        if dash and (cluster is None or dashboard_available()) and not quiet:
            print(f"charanim: Dask dashboard at {client.dashboard_link}", file=sys.stderr, flush=True)
        elif cluster is not None and not quiet:
            print(
                "charanim: no Dask dashboard: it needs bokeh>=3.1 (pip install 'charanim_usd[dashboard]')",
                file=sys.stderr,
                flush=True,
            )
        _dispatch(client, tasks, todo, results, bar)
    finally:
        if own is not None:
            own.close()
        if cluster is not None:
            cluster.close()


def _free_slots(client) -> int:
    """The number of worker threads the scheduler has now (at least 1: a worker may still be starting)."""
    try:
        return max(1, sum(client.nthreads().values()))
    except Exception:  # the scheduler is busy or between workers: keep going with one
        return 1


def _dispatch(client, tasks: dict, todo: list, results: dict, bar, poll: float = 0.2) -> None:
    """Run the tasks ``todo`` on ``client``: a list schedule over Dask's workers.

    A task is submitted only once every task it needs has finished (its dependencies' results, small
    dicts, go with it as plain arguments) and only while fewer tasks are running than the cluster has
    worker threads; the ready task with the highest upward rank (:func:`_upward_rank`, ties in graph
    order) goes first. Dask places it on the idle worker and runs it (retrying it elsewhere if its
    worker dies). Submitting the whole graph at once instead lets Dask assign each task, the moment its
    dependency finishes, to the worker holding that dependency's result, even when that worker has just
    started a long fit and the other one is idle (measured: a texture waited 7-17 s behind another
    character's fit). A task whose dependencies failed is recorded here without a worker.

    The number of threads is read from the scheduler every ``poll`` seconds, so workers that join late
    (the LocalCluster's processes, a farm growing) get tasks as soon as they connect.
    """
    from distributed import wait

    rank = _upward_rank(tasks)
    position = {n: i for i, n in enumerate(tasks)}
    pending = set(todo)
    children: dict = {n: [] for n in tasks}
    for n in todo:
        for d in tasks[n].deps:
            children[d].append(n)
    waiting = {n: sum(d in pending for d in tasks[n].deps) for n in todo}
    ready = [(-rank[n], position[n], n) for n in todo if waiting[n] == 0]
    heapq.heapify(ready)
    token = uuid.uuid4().hex[:8]
    running: dict = {}  # future -> task name

    def finished(name: str, result: dict) -> None:
        results[name] = result
        bar.update(result)
        for c in children[name]:
            waiting[c] -= 1
            if waiting[c] == 0:
                heapq.heappush(ready, (-rank[c], position[c], c))

    while ready or running:
        slots = _free_slots(client) if ready else 0
        while ready and len(running) < slots:
            _, _, name = heapq.heappop(ready)
            t = tasks[name]
            deps = [results[d] for d in t.deps]
            if any(d["status"] == "failed" for d in deps) and (
                t.kind != "assemble" or all(d["status"] == "failed" for d in deps)
            ):
                finished(name, run_task(t, *deps))  # "needs X, which failed": nothing to run
                continue
            fut = client.submit(
                run_task, t, *deps, key=f"charanim-{name}-{token}", pure=False, priority=rank[name]
            )
            running[fut] = name
        if not running:
            continue
        try:
            wait(list(running), timeout=poll, return_when="FIRST_COMPLETED")
        except TimeoutError:  # none finished: look again at the number of workers
            pass
        for fut in [f for f in running if f.done()]:
            name = running.pop(fut)
            try:
                result = fut.result()
            except Exception as exc:  # the worker died (KilledWorker) or the task could not be pickled
                result = _result(tasks[name], "failed", f"task lost: {type(exc).__name__}: {exc}")
            finished(name, result)
