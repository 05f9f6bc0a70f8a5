"""Running a batch graph: serially, on a LocalCluster started for the batch, or on a remote scheduler.

Tasks run on a :class:`dask.distributed.Client`: a ``LocalCluster`` of worker *processes* with one thread
each by default (the steps hold the GIL in numpy/pxr code, and pxr is not fork-safe: Dask's nannies
spawn their workers), or any cluster the caller connects to. The driver submits a task once the tasks
it needs are done, at most one per worker thread, the longest remaining chain first (:func:`_dispatch`);
Dask places and runs it. The workers must see the inputs and the output folder at the same paths as the
machine that builds the graph (a shared file system).
"""

from __future__ import annotations

import contextlib
import heapq
import json
import logging
import time
import uuid

from charanim_usd.batch.graph import Graph, build_graph
from charanim_usd.batch.stamps import read_stamp
from charanim_usd.batch.steps import failed_dependency, run_task, task_result
from charanim_usd.batch.summary import SUMMARY_NAME, ProgressBar, Summary, record
from charanim_usd.errors import CharanimError
from charanim_usd.io.atomic import atomic_write_text

log = logging.getLogger(__name__)

__all__ = [
    "run_batch",
    "prepare_worker",
    "dask_setup",
    "dashboard_available",
    "dashboard_answers",
    "KIND_COST",
    "LOCAL_CLUSTER_CONFIG",
]


def run_batch(
    graph_or_manifest,
    out_dir=None,
    *,
    client=None,
    workers: int = 2,
    scheduler=None,
    progress=None,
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
    results = _skip_done(tasks)
    todo = [n for n in tasks if n not in results]
    bar = ProgressBar(len(tasks), progress)
    for name in results:
        bar.update(results[name])
    if client is None and scheduler is None:
        mode = "serial" if workers == 0 else "local"
    else:
        mode = scheduler or _address(client)
    try:
        if todo and mode == "serial":
            for name in todo:
                t = tasks[name]
                results[name] = run_task(t, *[results[d] for d in t.deps])
                bar.update(results[name])
        elif todo:
            _run_on_dask(tasks, todo, results, bar, client=client, workers=workers, scheduler=scheduler)
    finally:
        bar.close()
    summary = Summary(
        out_dir=str(graph.out_dir),
        tasks=[record(results[n]) for n in tasks],
        seconds=time.perf_counter() - t_start,
        scheduler=mode,
    )
    if write_summary:
        atomic_write_text(graph.out_dir / SUMMARY_NAME, json.dumps(summary.to_dict(), indent=2) + "\n")
    return summary


def _skip_done(tasks: dict) -> dict:
    """Name -> skipped result of each task whose stamp is valid and whose dependencies are all skipped.

    Those are skipped here, without a cluster; any other task goes to the workers, which check its
    stamp again once its inputs exist.
    """
    results: dict = {}
    for name, t in tasks.items():
        if all(results.get(d, {}).get("status") == "skipped" for d in t.deps):
            stamp = read_stamp(t)
            if stamp is not None:
                results[name] = task_result(t, "skipped", result=stamp.get("result"))
    return results


def _address(client) -> str:
    try:
        return client.scheduler.address
    except AttributeError:  # pragma: no cover - depends on the client
        return "client"


#: Rough relative cost of each kind of task (seconds, at small textures), used only to order the ready
#: tasks: the scheduler runs first the task with the longest remaining chain.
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

    Run once in each worker process before its first task (the LocalCluster preloads this module; on a
    farm, ``dask worker --preload charanim_usd.batch.scheduler``), so the imports overlap the cluster
    start-up instead of the first task of each kind. One process per core: a library thread pool per
    process would oversubscribe the cores.
    """
    import OpenImageIO as oiio

    # pxr's thread pool is left as it is: Work.SetConcurrencyLimit(1) makes the texture step spend
    # more CPU time for no speed-up
    oiio.attribute("threads", 1)
    _import_steps()


def dask_setup(worker) -> None:
    """Dask preload hook (``--preload charanim_usd.batch.scheduler``): :func:`prepare_worker` in the worker."""
    prepare_worker()


#: Dask settings of the LocalCluster that ``charanim batch`` starts (not of a cluster of the user's): its
#: periodic housekeeping (the workers' statistical profiler, the system monitor, the event-loop tick,
#: work stealing, the nannies' memory monitor) is slowed down or off, since the CPU time it uses is
#: taken from the tasks. The driver dispatches every task itself, so work stealing has nothing to do;
#: the dashboard's profile page stays empty.
LOCAL_CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.admin.tick.interval": "1s",
    "distributed.scheduler.work-stealing": False,
    "distributed.worker.memory.monitor-interval": "1s",
}


def _local_cluster(workers: int):
    """A LocalCluster of ``workers`` worker processes of one thread each, started and ready.

    No worker runs in the calling process, where it would share the GIL with the scheduler and the
    client, and the workers are waited for rather than added while the first tasks run, which makes
    the batch slower.
    """
    import dask
    from distributed import LocalCluster

    # One process per core, thread pools at one thread: Dask sets OMP, MKL and OpenBLAS to 1 before
    # spawning; the preload hook (dask_setup) does OpenImageIO and imports the steps.
    # Dask also sets MALLOC_TRIM_THRESHOLD_=65536, which turns off glibc's dynamic mmap threshold:
    # every large numpy temporary becomes an mmap/munmap pair with fresh page faults, slowing the fit
    # and texture steps; the workers keep glibc's default, as `--workers 0` does.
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


def _run_on_dask(tasks, todo, results, bar, *, client, workers, scheduler) -> None:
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
            # worker processes to spawn and import, before the first task could start
            own = client = Client(cluster.scheduler_address)
    try:
        _log_dashboard(client, own_cluster=cluster is not None)
        _dispatch(client, tasks, todo, results, bar)
    finally:
        if own is not None:
            own.close()
        if cluster is not None:
            cluster.close()


def _log_dashboard(client, own_cluster: bool) -> None:
    """Log the dashboard's address when a page answers there, else why there is none.

    A scheduler serves the dashboard's address whether or not its environment has bokeh; without it
    the pages answer 404, so the address is checked (one HTTP request) before it is given.
    """
    dash = client.scheduler_info().get("services", {}).get("dashboard")
    link = client.dashboard_link if dash else None
    if link and (not own_cluster or dashboard_available()) and dashboard_answers(link):
        log.info("Dask dashboard at %s", link)
    elif own_cluster:
        log.info("no Dask dashboard: it needs bokeh>=3.1 (pip install 'charanim_usd[dashboard]')")
    elif link:
        log.info("no Dask dashboard: %s does not answer (the scheduler's environment needs bokeh>=3.1)", link)


def dashboard_answers(url: str, timeout: float = 3.0) -> bool:
    """Whether an HTTP GET of ``url`` answers with a page (status 2xx after redirects)."""
    import urllib.error
    import urllib.request

    try:
        with urllib.request.urlopen(url, timeout=timeout) as response:
            return 200 <= response.status < 300
    except (urllib.error.URLError, OSError, ValueError):
        return False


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
    started a long fit and the other one is idle. A task whose dependencies failed is recorded here
    without a worker.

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
            if failed_dependency(t, deps) is not None:
                finished(name, run_task(t, *deps))  # "needs X, which failed": nothing to run
                continue
            fut = client.submit(
                run_task, t, *deps, key=f"charanim-{name}-{token}", pure=False, priority=rank[name]
            )
            running[fut] = name
        if not running:
            continue
        with contextlib.suppress(TimeoutError):  # none finished: look again at the number of workers
            wait(list(running), timeout=poll, return_when="FIRST_COMPLETED")
        for fut in [f for f in running if f.done()]:
            name = running.pop(fut)
            try:
                result = fut.result()
            except Exception as exc:  # the worker died (KilledWorker) or the task could not be pickled
                result = task_result(tasks[name], "failed", f"task lost: {type(exc).__name__}: {exc}")
            finished(name, result)
