"""charanim batch: manifest validation, the task graph, a real local Dask cluster against a serial run,
isolated failures, stamps, and a batch killed half-way then resumed.

One small manifest serves every run: two good characters (the bundled drawing, the second with other
fit options) and a broken image, three motions (two short ranges of the bundled walk, one malformed
BVH), 64-texel textures. Each run goes to its own folder at the same depth, so the relative asset
paths the layers store are the same and the files can be compared byte for byte.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import dask
import numpy as np
import pytest
import yaml

from charanim_usd.batch.graph import build_graph
from charanim_usd.batch.manifest import load_manifest, read_manifest
from charanim_usd.batch.scheduler import dashboard_available, run_batch
from charanim_usd.batch.stamps import STAMP_SUFFIX, read_stamp, task_key
from charanim_usd.batch.summary import SUMMARY_NAME
from charanim_usd.cli import main
from charanim_usd.errors import ManifestError
from extents_check import check_animated_extents

GOOD = {"a", "b"}
MANIFEST = {
    "version": 1,
    "defaults": {"resolution": 64, "contour_spacing": 3.0, "frame_range": "0:6", "verify_frames": "3"},
    "templates": {"humanoid": "template_humanoid.usda"},
    "motions": [
        {"name": "walk", "file": "walk.bvh"},
        {"name": "stride", "file": "walk.bvh", "options": {"frame_range": "4:9", "in_place": True}},
        {"name": "broken", "file": "broken.bvh", "characters": ["a"]},
    ],
    "characters": [
        {"name": "a", "image": "character.png", "template": "humanoid"},
        {
            "name": "b",
            "image": "character.png",
            "back_image": "character.png",
            "options": {"contour_spacing": 4.0},
            "motions": ["walk", "stride"],
        },
        {"name": "bad", "image": "broken.png", "motions": ["walk"]},
    ],
}


@pytest.fixture(scope="module")
def work(tmp_path_factory, samples):
    """A folder with the inputs and the manifest; runs write beside it."""
    root = tmp_path_factory.mktemp("batch")
    inp = root / "in"
    inp.mkdir()
    for name in ("template_humanoid.usda", "template_humanoid.usdc", "character.png", "walk.bvh"):
        if (samples / name).is_file():
            shutil.copy(samples / name, inp / name)
    (inp / "broken.png").write_bytes((samples / "character.png").read_bytes()[:300])
    lines = (samples / "walk.bvh").read_text().splitlines()
    lines[5] = lines[5].replace("JOINT", "JIONT")
    (inp / "broken.bvh").write_text("\n".join(lines) + "\n")
    (inp / "batch.yaml").write_text(yaml.safe_dump(MANIFEST, sort_keys=False))
    return root


def _tree(folder: Path) -> dict:
    """Relative path -> bytes of every output (not the stamps, not the summary)."""
    return {
        p.relative_to(folder).as_posix(): p.read_bytes()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and not p.name.endswith(STAMP_SUFFIX) and p.name != SUMMARY_NAME
    }


def _check_statuses(summary) -> None:
    st = {t["task"]: t for t in summary.tasks}
    assert len(st) == 3 + 2 * 3 + 3 + 2 * 2 + 3 + 2 * 1  # fit, texture, assemble + animate/verify per motion
    assert st["fit:bad"]["status"] == "failed" and "broken.png" in st["fit:bad"]["error"]
    for name in ("texture:bad", "animate:bad/walk", "verify:bad/walk", "assemble:bad"):
        assert st[name]["status"] == "failed" and "which failed" in st[name]["error"], name
    assert st["animate:a/broken"]["status"] == "failed"
    assert "broken.bvh:6:" in st["animate:a/broken"]["error"] and "JIONT" in st["animate:a/broken"]["error"]
    assert st["verify:a/broken"]["error"] == "needs animate:a/broken, which failed"
    failed = {t["task"] for t in summary.failed}
    assert failed == {
        "fit:bad",
        "texture:bad",
        "animate:bad/walk",
        "verify:bad/walk",
        "assemble:bad",
        "animate:a/broken",
        "verify:a/broken",
    }
    assert "broken" in st["assemble:a"]["note"]


@pytest.fixture(scope="module")
def serial(work):
    """The reference: every task in this process, in graph order."""
    out = work / "serial"
    summary = run_batch(work / "in" / "batch.yaml", out, workers=0)
    return out, summary


def test_serial_run_outputs_and_failures(serial):
    out, summary = serial
    _check_statuses(summary)
    assert all(
        t["status"] == "done" for t in summary.tasks if t["task"] not in {x["task"] for x in summary.failed}
    )
    doc = json.loads((out / SUMMARY_NAME).read_text())
    assert doc["counts"] == {"done": 14, "skipped": 0, "failed": 7, "total": 21}
    assert {f["task"] for f in doc["failed"]} == {t["task"] for t in summary.failed}
    for c in GOOD:
        for f in ("fit.usdc", "material.usdc", "material_texture.png", "character.usda"):
            assert (out / c / f).is_file()
    assert not (out / "bad").exists() or not any((out / "bad").rglob("*.usd*"))
    verify = json.loads((out / "a" / "motions" / "walk.verify.json").read_text())
    assert (
        verify["ok"]
        and verify["path"] == "walk.usdc"
        and verify["frames"][0] == 0.0
        and verify["frames"][-1] == 5.0
    )
    assert len(verify["frames"]) == 3


def test_root_stage_variants_compose_each_motion_layer(serial):
    """Each variant of character.usda animates the skeleton exactly as the motion's own layer does."""
    from pxr import Usd, UsdSkel

    out, _ = serial
    root = Usd.Stage.Open(str(out / "a" / "character.usda"))
    prim = root.GetDefaultPrim()
    vset = prim.GetVariantSets().GetVariantSet("motion")
    assert vset.GetVariantNames() == ["stride", "walk"]  # 'broken' failed and is left out
    assert vset.GetVariantSelection() == "walk"
    assert root.GetEndTimeCode() == 5.0  # both ranges keep 6 resp. 5 frames at 30 fps
    for name in ("walk", "stride"):
        vset.SetVariantSelection(name)
        motion = Usd.Stage.Open(str(out / "a" / "motions" / f"{name}.usdc"))
        got, want = [], []
        for stage, acc in ((root, got), (motion, want)):
            cache = UsdSkel.Cache()
            skel_root = UsdSkel.Root(stage.GetDefaultPrim())
            cache.Populate(skel_root, Usd.TraverseInstanceProxies())
            skel = UsdSkel.Skeleton(stage.GetPrimAtPath(f"{skel_root.GetPath()}/Skeleton"))
            query = cache.GetSkelQuery(skel)
            assert query.GetAnimQuery()
            for t in (0.0, 2.0, 4.0):
                acc.append(np.array(query.ComputeJointLocalTransforms(t)))
        assert np.array_equal(np.array(got), np.array(want))
        # and its bounds are that motion's, what USD computes (the material layer's static ones lose)
        assert np.ptp(np.array(got)[:, :, 3, :3], axis=0).max() > 0  # it moves
        # and its bounds are that motion's, what USD computes (the material layer's static ones lose)
        check_animated_extents(root, prim.GetPath(), prim.GetPath().AppendChild("Skeleton"))
    assert not root.GetCompositionErrors()


def test_moved_batch_folder_is_whole_with_one_stage_per_motion(serial, tmp_path):
    """A character's folder holds its template and drawing; moved elsewhere, its root stage and its
    per-motion stages resolve every layer and asset inside it, each per-motion stage with its
    variant selected and that motion's time range."""
    from pxr import Usd

    from charanim_usd.usd.localize import dependencies_outside

    out, _ = serial
    moved = tmp_path / "elsewhere" / "a"
    shutil.copytree(out / "a", moved)
    assert (moved / "template" / "template_humanoid.usda").is_file()
    assert (moved / "drawing" / "character.png").is_file()
    ranges = {}
    for name in ("character.usda", "character.walk.usda", "character.stride.usda"):
        assert dependencies_outside(moved / name, moved) == [], name
        stage = Usd.Stage.Open(str(moved / name))
        assert not stage.GetCompositionErrors()
        assert stage.GetPrimAtPath("/Humanoid/Body").GetAttribute("points").Get() is not None
        vset = stage.GetDefaultPrim().GetVariantSets().GetVariantSet("motion")
        ranges[name] = (vset.GetVariantSelection(), stage.GetStartTimeCode(), stage.GetEndTimeCode())
        assert stage.GetTimeCodesPerSecond() == stage.GetFramesPerSecond() == 30.0
    # walk keeps frames 0-5 (6 frames), stride 4-9 (5 frames), both from time code 0
    assert ranges == {
        "character.usda": ("walk", 0.0, 5.0),
        "character.walk.usda": ("walk", 0.0, 5.0),
        "character.stride.usda": ("stride", 0.0, 4.0),
    }


def test_dashboard_address_only_when_a_page_answers(work):
    """``dashboard_answers``: a page that answers 200, one that answers 404, a port nobody serves; and
    a Dask scheduler here: its dashboard address answers only with bokeh installed."""
    import http.server
    import socket
    import threading

    from distributed import Client, LocalCluster

    from charanim_usd.batch.scheduler import dashboard_answers

    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self):
            self.send_response(200 if self.path == "/status" else 404)
            self.end_headers()
            self.wfile.write(b"ok")

        def log_message(self, *args):
            pass

    server = http.server.HTTPServer(("127.0.0.1", 0), Handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        port = server.server_address[1]
        assert dashboard_answers(f"http://127.0.0.1:{port}/status")
        assert not dashboard_answers(f"http://127.0.0.1:{port}/missing")
    finally:
        server.shutdown()
        server.server_close()
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        free = sock.getsockname()[1]
    assert not dashboard_answers(f"http://127.0.0.1:{free}/status", timeout=1.0)
    with (
        LocalCluster(n_workers=0, processes=False, dashboard_address="127.0.0.1:0") as cluster,
        Client(cluster) as client,
    ):
        assert dashboard_answers(client.dashboard_link) == dashboard_available()


def test_keys_follow_inputs_and_options(work):
    jobs = read_manifest(work / "in" / "batch.yaml")
    g1 = build_graph(jobs, work / "keys")
    jobs[1].options["resolution"] = 128
    g2 = build_graph(jobs, work / "keys")
    same = {n for n in g1.tasks if g1.tasks[n].key == g2.tasks[n].key}
    changed = set(g1.tasks) - same
    # a texture option of b changes b's texture and everything after it, nothing of a or bad
    assert changed == {
        "texture:b",
        "animate:b/walk",
        "verify:b/walk",
        "animate:b/stride",
        "verify:b/stride",
        "assemble:b",
    }
    levels = g1.levels()
    assert [levels[n] for n in ("fit:a", "texture:a", "animate:a/walk", "verify:a/walk", "assemble:a")] == [
        0,
        1,
        2,
        3,
        3,
    ]
    assert g1.tasks["assemble:a"].deps == ["animate:a/walk", "animate:a/stride", "animate:a/broken"]
    # a layer the template sublayers is part of the fit's key
    sub = work / "in" / "template_humanoid.usdc"
    if sub.is_file():
        keep = sub.read_bytes()
        try:
            sub.write_bytes(keep + b"\0")
            g3 = build_graph(read_manifest(work / "in" / "batch.yaml"), work / "keys")
        finally:
            sub.write_bytes(keep)
        assert g3.tasks["fit:a"].key != g1.tasks["fit:a"].key
    # the key is the file's content, not its name or time
    tpl = work / "in" / "template_humanoid.usda"
    k1 = task_key("fit", {}, {"template": str(tpl)}, str(work / "keys" / "a" / "fit.usda"))
    os.utime(tpl, (1, 1))
    assert task_key("fit", {}, {"template": str(tpl)}, str(work / "keys" / "a" / "fit.usda")) == k1


def test_stamp_invalid_when_output_changes(serial, work):
    out, _ = serial
    graph = build_graph(read_manifest(work / "in" / "batch.yaml"), out)
    t = graph.tasks["verify:b/walk"]
    assert read_stamp(t) is not None
    path = Path(t.outputs[0])
    keep = path.read_bytes()
    try:
        path.write_bytes(keep + b" ")
        assert read_stamp(t) is None
    finally:
        path.write_bytes(keep)
    assert read_stamp(t) is not None


@pytest.mark.slow
def test_killed_batch_resumes_on_a_cluster_and_matches_serial(work, serial, capsys):
    """Kill the CLI and its workers once some stamps exist; resume on a 3-process LocalCluster through the
    Python API: it finishes, redoes nothing that was done, and gives the serial run's bytes; a third run
    (the CLI) skips every good task."""
    from distributed import Client, LocalCluster

    ref_dir, _ = serial
    out = work / "killed"
    manifest = work / "in" / "batch.yaml"
    cmd = [
        sys.executable,
        "-m",
        "charanim_usd",
        "batch",
        str(manifest),
        "-o",
        str(out),
        "--workers",
        "2",
        "--keep-going",
        "-q",
    ]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 150
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if len(list(out.rglob(f"*{STAMP_SUFFIX}"))) >= 2:
                break
            time.sleep(0.1)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    stamps = sorted(p.name for p in out.rglob(f"*{STAMP_SUFFIX}"))
    assert 2 <= len(stamps) < 13, stamps  # killed half-way
    assert not (out / SUMMARY_NAME).exists()
    graph = build_graph(read_manifest(manifest), out)
    valid = {n for n, t in graph.tasks.items() if read_stamp(t) is not None}
    assert len(valid) == len(stamps)  # every stamp left behind belongs to complete outputs

    with (
        LocalCluster(n_workers=3, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
        Client(cluster) as client,
    ):
        resumed = run_batch(graph, client=client)
    _check_statuses(resumed)
    assert {t["task"] for t in resumed.skipped} == valid
    assert len(resumed.done) == 14 - len(valid)
    workers = {t["worker"] for t in resumed.done}
    assert len(workers) >= 2, workers  # the tasks really spread over worker processes
    ref, got = _tree(ref_dir), _tree(out)
    assert sorted(got) == sorted(ref)  # no temporary file of the killed run is left
    assert [k for k in ref if ref[k] != got[k]] == []

    capsys.readouterr()
    assert main(["batch", str(manifest), "-o", str(out), "--workers", "2", "--keep-going"]) == 1
    err = capsys.readouterr().err
    assert "batch: 1 done, 13 skipped, 7 failed of 21 tasks" in err and "FAILED animate:a/broken: " in err
    # the dashboard's address only when it can serve pages (Dask's needs bokeh), else why not
    if dashboard_available():
        assert "charanim: Dask dashboard at http" in err
    else:
        assert "Dask dashboard at" not in err and "charanim: no Dask dashboard: it needs bokeh>=3.1" in err
    third = json.loads((out / SUMMARY_NAME).read_text())
    # only what failed, and the root stage written without its failed motion, run again
    assert [t["task"] for t in third["tasks"] if t["status"] == "done"] == ["assemble:a"]
    assert _tree(out) == ref


# ------------------------------------------------------------------------------------------ manifests


def _bad(work, tmp_path, edit):
    data = json.loads(json.dumps(MANIFEST))
    edit(data)
    path = work / "in" / f"bad-{tmp_path.name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


CASES = [
    (
        lambda d: d["characters"][2].update(image="bob.png"),
        "characters[2] 'bad': image 'bob.png' does not exist",
    ),
    (lambda d: d["characters"][1].update(colour="red"), "characters[1] 'b': unknown key 'colour'"),
    (lambda d: d.update(extra=1), "unknown key 'extra'"),
    (
        lambda d: d["characters"][0].update(motions=["walk", "run"]),
        "characters[0] 'a': motion 'run' does not exist in 'motions'",
    ),
    (
        lambda d: d["motions"][2].update(characters=["zed"]),
        "motions[2] 'broken': character 'zed' does not exist in 'characters'",
    ),
    (lambda d: d["characters"][2].update(name="a"), "characters[2] 'a': duplicate name (also"),
    (
        lambda d: d["motions"][0].update(file="nowhere/run.bvh"),
        "motions[0] 'walk': file 'nowhere/run.bvh' does not exist",
    ),
    (
        lambda d: d["motions"][1]["options"].update(resolution=512),
        "motions[1] 'stride': option 'resolution' cannot be set here",
    ),
    (
        lambda d: d["characters"][1]["options"].update(resolution="big"),
        "characters[1] 'b': option 'resolution' must be an integer >= 16, got 'big'",
    ),
    (lambda d: d["defaults"].update(speed=2), "defaults: unknown option 'speed'"),
    (
        lambda d: d["characters"][0].update(back_image="nope.png"),
        "characters[0] 'a': back_image 'nope.png' does not exist",
    ),
    (
        lambda d: d["characters"][1]["options"].update(back="mirror"),
        "characters[1] 'b': give back_image or the option 'back', not both",
    ),
    (lambda d: d["characters"][0].update(template="robot"), "characters[0] 'a': template 'robot' is not in"),
]


@pytest.mark.parametrize(
    "edit,message", CASES, ids=[c[1].split(":")[0] + str(i) for i, c in enumerate(CASES)]
)
def test_malformed_manifest_one_line_error(work, tmp_path, capsys, edit, message):
    path = _bad(work, tmp_path, edit)
    with pytest.raises(ManifestError) as err:
        read_manifest(path)
    assert str(err.value).startswith(f"{path}: {message}")
    out = tmp_path / "out"
    assert main(["batch", str(path), "-o", str(out)]) == 1
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and message in lines[0]
    assert not out.exists()  # nothing ran


def test_back_image_per_character(work, tmp_path, capsys):
    """A character's ``back_image`` reaches its texture task (``back: image``, the file's content in
    the key); one that cannot be read fails the batch before any task, in one line naming the
    manifest, the character and the file."""
    jobs = {j.name: j for j in read_manifest(work / "in" / "batch.yaml")}
    assert jobs["a"].back_image is None and jobs["a"].options["back"] == "clean"
    assert jobs["b"].back_image == str((work / "in" / "character.png").resolve())
    assert jobs["b"].options["back"] == "image"
    graph = build_graph(list(jobs.values()), work / "keys")
    tex = graph.tasks["texture:b"]
    assert tex.args["back"] == "image" and tex.args["back_image"] == jobs["b"].back_image
    assert "back_image" not in graph.tasks["texture:a"].args
    back = tmp_path / "back.png"
    back.write_bytes((work / "in" / "character.png").read_bytes())
    jobs["b"].back_image = str(back)
    before = build_graph(list(jobs.values()), work / "keys").tasks["texture:b"].key
    back.write_bytes(back.read_bytes() + b"\0")
    assert build_graph(list(jobs.values()), work / "keys").tasks["texture:b"].key != before
    path = _bad(work, tmp_path, lambda d: d["characters"][0].update(back_image="walk.bvh"))
    assert main(["batch", str(path), "-o", str(tmp_path / "out")]) == 1
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and f"{path}: character 'a': " in lines[0] and "walk.bvh" in lines[0], lines
    assert not (tmp_path / "out").exists()


def test_manifest_assignment_rules(work):
    jobs = {j.name: j for j in read_manifest(work / "in" / "batch.yaml")}
    assert [m.name for m in jobs["a"].motions] == ["walk", "stride", "broken"]
    assert [m.name for m in jobs["b"].motions] == ["walk", "stride"]
    assert jobs["b"].options["contour_spacing"] == 4.0 and jobs["a"].options["contour_spacing"] == 3.0
    stride = jobs["a"].motions[1]
    assert stride.options["frame_range"] == "4:9" and stride.options["in_place"] is True
    assert (
        jobs["a"].motions[0].options["frame_range"] == "0:6"
        and jobs["a"].motions[0].options["in_place"] is False
    )
    assert jobs["a"].options["resolution"] == 64 and jobs["a"].options["texture_format"] == "png"
    assert Path(jobs["a"].template).is_absolute()
    with pytest.raises(ManifestError, match=r"^m\.json: 'characters' is required"):
        load_manifest(
            {
                "templates": {"t": str(work / "in" / "template_humanoid.usda")},
                "motions": [{"name": "w", "file": str(work / "in" / "walk.bvh")}],
            },
            name="m.json",
        )


def test_json_manifest_and_syntax_error(work, tmp_path):
    path = tmp_path / "batch.json"
    data = json.loads(json.dumps(MANIFEST))
    for key in ("templates",):
        data[key] = {k: str(work / "in" / v) for k, v in data[key].items()}
    for entry in data["motions"]:
        entry["file"] = str(work / "in" / entry["file"])
    for entry in data["characters"]:
        entry["image"] = str(work / "in" / entry["image"])
        if "back_image" in entry:
            entry["back_image"] = str(work / "in" / entry["back_image"])
    path.write_text(json.dumps(data))
    assert [j.name for j in read_manifest(path)] == ["a", "b", "bad"]
    path.write_text('{"templates": {')
    with pytest.raises(ManifestError, match=r"batch\.json:1: not valid JSON"):
        read_manifest(path)


def test_progress_bar_only_on_a_terminal(capsys):
    from charanim_usd.batch.summary import ProgressBar

    bar = ProgressBar(4, enabled=None)  # pytest's captured stderr is not a terminal
    bar.update({"status": "done"})
    bar.close()
    assert capsys.readouterr().err == ""
    bar = ProgressBar(4, enabled=True)
    for status in ("done", "failed", "skipped"):
        bar.update({"status": status})
    bar.close()
    err = capsys.readouterr().err
    assert err.count("\r") == 3 and "3/4 tasks, 1 failed" in err and err.endswith("\n")
    assert "[" + "#" * 22 + "." * 8 + "]" in err  # 3/4 of 30 columns


def test_priority_is_the_longest_remaining_chain(work):
    """Hand-computed upward ranks (KIND_COST in ms) on the test manifest's graph: a character's fit is its
    own cost plus texture, animate and verify; every task outranks the tasks that need it."""
    from charanim_usd.batch.scheduler import KIND_COST, _upward_rank

    graph = build_graph(read_manifest(work / "in" / "batch.yaml"), work / "rank")
    rank = _upward_rank(graph.tasks)
    ms = {k: 1000 * v for k, v in KIND_COST.items()}
    chain = ms["fit"] + ms["texture"] + ms["animate"] + max(ms["verify"], ms["assemble"])
    assert rank["fit:a"] == round(chain)
    assert rank["texture:a"] == round(chain - ms["fit"])
    assert rank["assemble:a"] == round(ms["assemble"])
    for name, t in graph.tasks.items():
        for d in t.deps:
            assert rank[d] > rank[name], (d, name)
    kinds = {t.kind: rank[n] for n, t in graph.tasks.items()}
    assert kinds["fit"] > kinds["texture"] > kinds["animate"] > kinds["verify"]


def test_prepare_worker_limits_thread_pools():
    import OpenImageIO as oiio

    from charanim_usd.batch.scheduler import prepare_worker

    before = oiio.get_int_attribute("threads")
    try:
        prepare_worker()
        assert oiio.get_int_attribute("threads") == 1
        assert "charanim_usd.layers.fit" in sys.modules and "charanim_usd.layers.material" in sys.modules
    finally:
        oiio.attribute("threads", before)


def test_local_cluster_of_worker_processes_leaves_this_process_alone(work, serial):
    """``workers=2`` without a client: two worker processes; same bytes as serial, same failures; this
    process's OpenImageIO pool is not narrowed (a serial run after it is not slowed down)."""
    import OpenImageIO as oiio

    from charanim_usd.batch.scheduler import _local_cluster

    ref_dir, _ = serial
    before = oiio.get_int_attribute("threads")
    out = work / "local2"
    summary = run_batch(work / "in" / "batch.yaml", out, workers=2)
    assert oiio.get_int_attribute("threads") == before
    assert summary.scheduler == "local"
    _check_statuses(summary)
    ref, got = _tree(ref_dir), _tree(out)
    assert sorted(got) == sorted(ref) and [k for k in ref if ref[k] != got[k]] == []
    cluster = _local_cluster(1)
    try:
        assert len(cluster.scheduler_info["workers"]) == 1 == len(cluster.worker_spec)
        assert all(spec["options"]["nthreads"] == 1 for spec in cluster.worker_spec.values())
        # the slowed-down housekeeping reaches the worker process (its profiler is off, its memory
        # monitor runs every second), and this process's own Dask config is as it was
        from distributed import Client

        with Client(cluster.scheduler_address) as client:
            (seen,) = client.run(
                lambda: (
                    dask.config.get("distributed.worker.profile.enabled"),
                    dask.config.get("distributed.worker.memory.monitor-interval"),
                )
            ).values()
        assert tuple(seen) == (False, "1s")
        assert dask.config.get("distributed.worker.profile.enabled") is True
    finally:
        cluster.close()


def test_dispatch_respects_dependencies_threads_and_rank(work, serial):
    """The driver submits a task only after the tasks it needs have finished, never more at once than the
    cluster has threads, and on one thread in rank order: every task of the finished serial output runs
    on the worker (and finds its stamp), its start after every dependency's end (Dask's task stream)."""
    from distributed import Client, LocalCluster, get_task_stream

    from charanim_usd.batch.scheduler import _dispatch, _upward_rank
    from charanim_usd.batch.summary import ProgressBar

    ref_dir, _ = serial
    for nthreads in (1, 2):
        out = work / f"dispatch{nthreads}"  # a copy of the serial output, at the same depth (same keys)
        shutil.rmtree(out, ignore_errors=True)
        shutil.copytree(ref_dir, out)
        graph = build_graph(read_manifest(work / "in" / "batch.yaml"), out)
        tasks = graph.tasks
        stamped = {n for n, t in tasks.items() if read_stamp(t) is not None}
        results: dict = {}
        with (
            LocalCluster(
                n_workers=1, threads_per_worker=nthreads, processes=False, dashboard_address=None
            ) as cluster,
            Client(cluster) as client,
            get_task_stream(client) as stream,
        ):
            _dispatch(client, tasks, list(tasks), results, ProgressBar(len(tasks), False))
        assert sorted(results) == sorted(tasks)
        ran = {n for n, r in results.items() if r["worker"] != "serial"}
        # the failed tasks' dependents are recorded by the driver; everything else ran on the worker
        assert ran == {n for n, r in results.items() if not (r["error"] or "").startswith("needs ")}
        assert {n for n in tasks if results[n]["status"] == "skipped"} == stamped
        span = {}
        for rec in stream.data:
            (ss,) = [s for s in rec["startstops"] if s["action"] == "compute"]
            span[next(n for n in ran if rec["key"].startswith(f"charanim-{n}-"))] = (ss["start"], ss["stop"])
        assert set(span) == ran
        for n in ran:
            assert all(span[n][0] >= span[d][1] for d in tasks[n].deps if d in span), n
        events = sorted(
            [(a, 1) for a, _ in span.values()] + [(b, -1) for _, b in span.values()],
            key=lambda e: (e[0], e[1]),
        )
        running = peak = 0
        for _, step in events:
            running += step
            peak = max(peak, running)
        assert 1 <= peak <= nthreads
        if nthreads == 1:  # one thread: among the ready tasks, the highest rank always went first
            rank = _upward_rank(tasks)
            order = sorted(ran, key=lambda n: span[n][0])
            fits = [n for n in order if tasks[n].kind == "fit"]
            assert order[: len(fits)] == fits  # the fits (highest rank, no dependencies) first
            assert [rank[n] for n in fits] == sorted((rank[n] for n in fits), reverse=True)
