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

The modules: this one builds the graph (:func:`build_graph`); :mod:`~charanim_usd.batch.stamps` keys
the tasks and records what is done; :mod:`~charanim_usd.batch.steps` runs one task;
:mod:`~charanim_usd.batch.scheduler` runs the graph, serially or on a Dask cluster;
:mod:`~charanim_usd.batch.summary` reports what a batch did.

A task that raises a :class:`~charanim_usd.errors.CharanimError` (a bad image, a malformed BVH...) is
recorded as failed with that message; the tasks that need it fail with "needs <task>, which failed";
every other task still runs. The root stage of a character with some failed motions is written with the
motions that succeeded (without a stamp, so the next run builds it again).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from charanim_usd.batch.manifest import (
    ANIMATION_OPTIONS,
    FIT_OPTIONS,
    OPTION_DEFAULTS,
    TEXTURE_OPTIONS,
    VERIFY_OPTIONS,
)
from charanim_usd.batch.stamps import task_key
from charanim_usd.errors import ManifestError
from charanim_usd.layers.run import LAYERS

__all__ = ["KINDS", "Task", "Graph", "build_graph", "fail_early", "dask_setup"]

#: The kinds of task, in pipeline order.
KINDS = ("fit", "texture", "animate", "verify", "assemble")

_INPUT_ROLES = ("template", "image", "mask", "annotations", "correspondences")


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


def fail_early(graph: Graph, problems: dict) -> None:
    """Make the tasks of inputs known to be bad fail first, without waiting for the tasks they need.

    Parameters
    ----------
    graph : Graph
    problems : dict
        ``(character, motion) -> message``, as :func:`charanim_usd.layers.preflight.preflight_jobs`
        returns them with ``keep_going``. Each such ``animate`` task (the ``fit`` task for a motion
        of None: a bad drawing) loses its dependencies and fails at once with the message (the tasks
        that need it then fail as needing it).
    """
    for (character, motion), message in problems.items():
        name = f"fit:{character}" if motion is None else f"animate:{character}/{motion}"
        task = graph.tasks.get(name)
        if task is not None:
            task.deps = []
            task.args["preflight_error"] = message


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
    out_dir = Path(out_dir).resolve()
    graph = Graph(out_dir=out_dir)
    hashes: dict = {}
    deps_cache: dict = {}
    seen = set()
    for job in jobs:
        _check_job(job, seen)
        cdir = out_dir / job.name
        fit, tex = _character_tasks(job, cdir, hashes, deps_cache)
        graph.tasks[fit.name] = fit
        graph.tasks[tex.name] = tex
        anim_names = []
        for anim, ver in _motion_tasks(job, cdir, tex, hashes):
            graph.tasks[anim.name] = anim
            graph.tasks[ver.name] = ver
            anim_names.append(anim.name)
        asm = _assemble_task(job, cdir, tex, [graph.tasks[n] for n in anim_names])
        graph.tasks[asm.name] = asm
    return graph


def _check_job(job, seen: set) -> None:
    """Raise ManifestError for a duplicate name, no motion, or a missing input file of the character."""
    c = job.name
    if c in seen:
        raise ManifestError(f"character {c!r}: duplicate name")
    seen.add(c)
    if not job.motions:
        raise ManifestError(f"character {c!r}: no motion")
    for role in (*_INPUT_ROLES, "back_image"):
        p = getattr(job, role, None)
        if p is not None and not Path(p).is_file():
            raise ManifestError(f"character {c!r}: {role} {str(p)!r} does not exist")


def _character_tasks(job, cdir: Path, hashes: dict, deps_cache: dict):
    """The fit and texture tasks of a character, keyed; ``hashes`` and ``deps_cache`` are filled in."""
    c = job.name
    opts = {**OPTION_DEFAULTS, **job.options}
    fit_out = cdir / LAYERS["fit"]
    fit_opts = {k: opts[k] for k in FIT_OPTIONS}
    fit_opts["skel_root"] = job.skel_root
    fit_in = {role: getattr(job, role) for role in _INPUT_ROLES}
    fit = Task(f"fit:{c}", "fit", c, None, [], {**fit_in, **fit_opts}, [str(fit_out)])
    # the layers and assets the template itself brings in (sublayers, references, textures)
    extra = {f"template_dep{i}": p for i, p in enumerate(_template_dependencies(job.template, deps_cache))}
    fit.key = task_key("fit", fit_opts, {**fit_in, **extra}, str(fit_out), hashes=hashes)

    tex_out = cdir / LAYERS["material"]
    tex_opts = {k: opts[k] for k in TEXTURE_OPTIONS}
    tex_opts["skel_root"] = job.skel_root
    ext = {"png": ".png", "exr": ".exr", "tx": ".tx"}[tex_opts["texture_format"]]
    outs = [str(tex_out), str(cdir / f"material_texture{ext}")]
    # the backdrop plate (written unless the image is transparent outside the character) is recorded
    # in the stamp by the step itself
    back = {} if job.back_image is None else {"back_image": job.back_image}
    tex = Task(
        f"texture:{c}", "texture", c, None, [fit.name], {"fit": str(fit_out), **tex_opts, **back}, outs
    )
    # the image and mask are read again by the texture step: their content is in fit.key already
    tex.key = task_key("texture", tex_opts, back, str(tex_out), deps=[fit.key], hashes=hashes)
    return fit, tex


def _motion_tasks(job, cdir: Path, tex: Task, hashes: dict) -> list:
    """The (animate, verify) task pairs of a character's motions, keyed, in the character's order."""
    c = job.name
    pairs = []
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
            {"material": tex.outputs[0], **a_in, **a_opts},
            [str(a_out)],
        )
        anim.key = task_key("animate", a_opts, a_in, str(a_out), deps=[tex.key], hashes=hashes)
        v_out = cdir / "motions" / f"{m}.verify.json"
        v_opts = {k: mopts[k] for k in VERIFY_OPTIONS}
        ver = Task(
            f"verify:{c}/{m}", "verify", c, m, [anim.name], {"stage": str(a_out), **v_opts}, [str(v_out)]
        )
        ver.key = task_key("verify", v_opts, {}, str(v_out), deps=[anim.key])
        pairs.append((anim, ver))
    return pairs


def _assemble_task(job, cdir: Path, tex: Task, anims: list) -> Task:
    """The task writing a character's root stage from its animate tasks ``anims``."""
    root = cdir / "character.usda"
    motions = [j.name for j in job.motions]
    asm = Task(
        f"assemble:{job.name}",
        "assemble",
        job.name,
        None,
        [a.name for a in anims],
        {"material": tex.outputs[0], "motions": motions},
        [str(root)],
    )
    asm.key = task_key("assemble", {"motions": motions}, {}, str(root), deps=[a.key for a in anims])
    return asm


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


def dask_setup(worker) -> None:
    """Dask preload hook of ``dask worker --preload charanim_usd.batch.graph``: the same as preloading
    :mod:`charanim_usd.batch.scheduler` (:func:`~charanim_usd.batch.scheduler.prepare_worker`)."""
    from charanim_usd.batch.scheduler import prepare_worker

    prepare_worker()
