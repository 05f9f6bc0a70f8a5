"""Faults during a run: kill -9 at several instants, SIGTERM, a write past the file size limit, a full
disk (a real one: a small tmpfs, where mounting is permitted; and ENOSPC injected at the flush), a
read-only folder (a read-only bind mount when running as root, who writes through permissions).

After any of them the output folder holds the complete previous result (byte for byte) or the complete
new one, never a mix; SIGTERM removes the scratch folder; a kill -9 leaves it, and the next run sweeps
it away with a note. Writes that fail leave no file and exit 1 with one line.
"""

from __future__ import annotations

import contextlib
import errno
import json
import logging
import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from charanim_usd.cli import main
from charanim_usd.io.folders import exchange, replace_folder, sweep

SAMPLES = Path(__file__).resolve().parent.parent / "sample_stages"
FAST = ["--resolution", "128", "--no-preview", "--verify-frames", "3", "--range", "0:10", "-q"]


def _untimed(value):
    if isinstance(value, dict):
        return {k: _untimed(v) for k, v in value.items() if k not in ("timings", "seconds")}
    if isinstance(value, list):
        return [_untimed(v) for v in value]
    return value


def _tree(folder: Path) -> dict:
    """File name -> bytes; report.json without its timings and with the scratch folder's name
    (the report names the files where they were written) replaced: what two runs do not share."""
    out = {}
    for p in sorted(folder.iterdir()):
        if p.is_file():
            data = p.read_bytes()
            if p.name == "report.json":
                data = json.dumps(_untimed(json.loads(data)), sort_keys=True).encode()
                data = re.sub(rb"\.out\.run-\d+-[A-Za-z0-9_]+", b"SCRATCH", data)
            out[p.name] = data
    return out


def _scratch(parent: Path, name: str) -> list:
    return sorted(
        p
        for p in parent.iterdir()
        if p.name.startswith(f".{name}.run-") or p.name.startswith(f".{name}.old-")
    )


@pytest.fixture(scope="module")
def done(tmp_path_factory):
    """A folder with the inputs and a complete result of ``charanim run`` in ``out``, and its duration."""
    w = tmp_path_factory.mktemp("faults")
    argv = ["run", *(str(SAMPLES / n) for n in ("template_humanoid.usda", "character.png", "walk.bvh"))]
    clock = time.perf_counter()
    assert main([*argv, "-o", str(w / "out"), *FAST]) == 0
    return w, argv, _tree(w / "out"), time.perf_counter() - clock


def _start(argv, out: Path):
    cmd = [sys.executable, "-m", "charanim_usd", *argv, "-o", str(out), *FAST]
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)


def _kill(proc) -> None:
    with contextlib.suppress(ProcessLookupError):  # it finished first
        os.killpg(proc.pid, signal.SIGKILL)
    proc.communicate()


def _wait_for(predicate, proc, timeout=120.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if predicate():
            return True
        time.sleep(0.005)
    return False


@pytest.mark.parametrize("when", ["early", "middle", "at-the-swap"])
def test_kill_9_leaves_the_old_or_the_new_result_and_the_next_run_sweeps(done, when, caplog):
    w, argv, old, seconds = done
    out = w / "out"
    proc = _start(argv, out)
    try:
        assert _wait_for(lambda: _scratch(w, "out"), proc), proc.stderr.read().decode()
        if when == "at-the-swap":  # report.json is the last file written before the folder swap
            _wait_for(lambda: any((s / "report.json").exists() for s in _scratch(w, "out")), proc)
        else:
            time.sleep({"early": 0.05, "middle": 0.5}[when] * seconds)
    finally:
        _kill(proc)
    # the run is deterministic: the complete new result equals the old one byte for byte
    assert out.is_dir() and _tree(out) == old
    with caplog.at_level(logging.WARNING, logger="charanim_usd"):
        swept = sweep(out)
    assert not _scratch(w, "out")
    assert len(swept) == len(caplog.records) and all("killed run" in r.getMessage() for r in caplog.records)
    assert _tree(out) == old


def test_sigterm_removes_the_scratch_folder(done):
    w, argv, old, _ = done
    out = w / "out"
    proc = _start(argv, out)
    assert _wait_for(lambda: _scratch(w, "out"), proc)
    time.sleep(0.2)
    os.kill(proc.pid, signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err.decode()
    assert err.decode().strip().splitlines()[-1] == "charanim: interrupted"
    assert not _scratch(w, "out")
    assert _tree(out) == old


def test_the_swap_replaces_a_folder_as_a_whole_and_keeps_other_files(tmp_path):
    old = tmp_path / "out"
    old.mkdir()
    (old / "a.txt").write_text("old a")
    (old / "notes.txt").write_text("mine")
    (old / "sub").mkdir()
    (old / "sub" / "x").write_text("x")
    new = tmp_path / ".out.run-1-x"
    new.mkdir()
    (new / "a.txt").write_text("new a")
    (new / "b.txt").write_text("new b")
    replace_folder(new, old)
    assert not new.exists()
    got = {p.relative_to(old).as_posix(): p.read_text() for p in old.rglob("*") if p.is_file()}
    assert got == {"a.txt": "new a", "b.txt": "new b", "notes.txt": "mine", "sub/x": "x"}
    # the exchange itself: two folders trade places in one call
    a, b = tmp_path / "A", tmp_path / "B"
    a.mkdir(), b.mkdir()
    (a / "from_a").touch()
    assert exchange(a, b)
    assert (b / "from_a").exists() and not (a / "from_a").exists()


def test_sweep_puts_back_an_old_result_left_aside(tmp_path):
    aside = tmp_path / ".out.old-999999999-abc"  # a pid that does not run
    aside.mkdir()
    (aside / "character.usda").write_text("#usda 1.0\n")
    stale = tmp_path / ".out.run-999999999-def"
    stale.mkdir()
    assert len(sweep(tmp_path / "out")) == 2
    assert (tmp_path / "out" / "character.usda").is_file() and not aside.exists() and not stale.exists()


def _limited(nbytes):
    def apply():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))

    return apply


@pytest.mark.parametrize("command", ["bvh2usd", "fit-report"])
def test_a_write_past_the_file_size_limit_fails_with_one_line_and_no_file(tmp_path, command):
    """RLIMIT_FSIZE makes the write fail as a full disk does (EFBIG instead of ENOSPC)."""
    out = tmp_path / "o.usda"
    if command == "bvh2usd":
        argv = ["bvh2usd", str(SAMPLES / "walk.bvh"), "-o", str(out)]
    else:
        argv = [
            "fit",
            str(SAMPLES / "template_humanoid.usda"),
            str(SAMPLES / "character.png"),
            "-o",
            str(out),
        ]
    proc = subprocess.run(
        [sys.executable, "-m", "charanim_usd", *argv],
        capture_output=True,
        text=True,
        preexec_fn=_limited(2048),
    )
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("charanim: error")]
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert len(lines) == 1 and "o.usda" in lines[0] and "Traceback" not in proc.stderr, proc.stderr
    assert list(tmp_path.iterdir()) == []


def test_a_full_disk_at_the_flush_fails_with_one_line_and_no_file(tmp_path, monkeypatch, capsys):
    """ENOSPC where a full disk reports it for buffered writes: at the flush (fsync)."""
    import charanim_usd.io.atomic as atomic

    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(atomic.os, "fsync", full)
    out = tmp_path / "walk.usda"
    assert main(["bvh2usd", str(SAMPLES / "walk.bvh"), "-o", str(out)]) == 1
    (line,) = capsys.readouterr().err.splitlines()
    assert line == f"charanim: error: {out}: cannot write the stage: No space left on device"
    assert list(tmp_path.iterdir()) == []


def _mount(*args) -> str:
    """Run ``mount`` with ``args``; its error text, empty when it worked."""
    try:
        proc = subprocess.run(["mount", *args], capture_output=True, text=True, timeout=30)
    except OSError as exc:
        return str(exc)
    return "" if proc.returncode == 0 else (proc.stderr.strip() or f"exit {proc.returncode}")


def _snapshot(folder: Path) -> dict:
    """Relative path -> bytes of every file under ``folder``."""
    return {
        p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


@contextlib.contextmanager
def _read_only(folder: Path):
    """``folder`` made read-only: a read-only bind mount over itself as root (root writes through
    permissions), else its permissions."""
    if os.geteuid() == 0:
        err = _mount("--bind", str(folder), str(folder))
        if err:
            pytest.skip(f"cannot bind-mount here ({err})")
        try:
            err = _mount("-o", "remount,bind,ro", str(folder))
            if err:
                pytest.skip(f"cannot remount read-only here ({err})")
            yield "Read-only file system"
        finally:
            subprocess.run(["umount", "-l", str(folder)], check=False)
        return
    folder.chmod(0o555)
    try:
        yield "Permission denied"
    finally:
        folder.chmod(0o755)


def _one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("charanim: error")]
    assert len(lines) == 1 and "Traceback" not in err, err[-2000:]
    return lines[0]


@pytest.mark.parametrize("command", ["bvh2usd", "run"])
def test_a_read_only_folder_fails_with_one_line_and_keeps_the_old_result(done, tmp_path, capsys, command):
    w, argv, _, _ = done
    folder = tmp_path / "ro"
    folder.mkdir()
    (folder / "w.usda").write_text("#usda 1.0\n(doc = 'old')\n")
    shutil.copytree(w / "out", folder / "out")
    old = _snapshot(folder)
    with _read_only(folder) as reason:
        if command == "bvh2usd":
            code = main(["bvh2usd", str(SAMPLES / "walk.bvh"), "-o", str(folder / "w.usda")])
        else:
            code = main([*argv, "-o", str(folder / "out"), *FAST])
        line = _one_error_line(capsys.readouterr().err)
        assert code == 1 and reason in line, line
        assert ("w.usda" if command == "bvh2usd" else str(folder)) in line, line
        assert _snapshot(folder) == old


@pytest.fixture
def small_disk(tmp_path):
    """A 12 MiB tmpfs mounted in ``tmp_path`` (skips where mounting is not permitted) and a function
    that fills it up to ``free`` bytes left."""
    disk = tmp_path / "disk"
    disk.mkdir()
    err = _mount("-t", "tmpfs", "-o", "size=12m,mode=0755", "tmpfs", str(disk))
    if err:
        pytest.skip(f"cannot mount a tmpfs here ({err}); the injected ENOSPC tests stand in")

    def fill(free: int) -> None:
        st = os.statvfs(disk)
        room = st.f_bavail * st.f_frsize - free
        with open(disk / "filler", "wb") as fh:
            fh.truncate(0)
            fh.write(b"\0" * max(room, 0))  # written, not sparse: tmpfs counts the pages
        assert os.statvfs(disk).f_bavail * os.statvfs(disk).f_frsize <= free + 8192

    try:
        yield disk, fill
    finally:
        subprocess.run(["umount", "-l", str(disk)], check=False)


class _Ran:
    def __init__(self, returncode: int, stderr: str):
        self.returncode, self.stderr = returncode, stderr


def _charanim(capsys, *argv) -> _Ran:
    """``charanim *argv`` in this process (a real full disk needs no child process)."""
    capsys.readouterr()
    code = main([str(a) for a in argv])
    return _Ran(code, capsys.readouterr().err)


def _entries(folder: Path) -> dict:
    """Relative path -> bytes (None for a folder) of everything under ``folder`` but the filler."""
    return {
        p.relative_to(folder).as_posix(): (p.read_bytes() if p.is_file() else None)
        for p in sorted(folder.rglob("*"))
        if p.name != "filler"
    }


@pytest.mark.parametrize("command", ["run", "fit", "texture", "preview-png", "preview-gif"])
def test_a_real_full_disk_fails_with_one_line_and_keeps_the_old_result(done, small_disk, command, capsys):
    """The disk fills up during the command: exit 1, one line, the old result byte for byte, no
    other file (no 0-byte or truncated one, no scratch folder)."""
    w, argv, _, _ = done
    disk, fill = small_disk
    src = w / "out"
    sheet = ["preview", src / "character.usda", "-o", disk / "p.png", "--frames", "4", "-q"]
    if command == "run":
        shutil.copytree(src, disk / "out")
        cmd, free = [*argv, "-o", disk / "out", *FAST], 300_000  # the fit's crate layer alone is bigger
    elif command == "fit":
        (disk / "f.usda").write_text("#usda 1.0\n(doc = 'old')\n")
        cmd = ["fit", SAMPLES / "template_humanoid.usda", SAMPLES / "character.png", "-o", disk / "f.usda"]
        free = 64_000
    elif command == "texture":
        (disk / "m.usda").write_text("#usda 1.0\n(doc = 'old')\n")
        cmd = ["texture", next(src.glob("fit.usd*")), "-o", disk / "m.usda", "--resolution", "128"]
        free = 48_000
    else:
        proc = _charanim(capsys, *sheet)  # the old result, and the size of a sheet
        if "OpenGL" in proc.stderr:
            pytest.skip(f"no headless OpenGL here: {proc.stderr.strip()[-200:]}")
        assert proc.returncode == 0, proc.stderr[-2000:]
        size = (disk / "p.png").stat().st_size
        cmd = sheet + (["--gif", disk / "p.gif"] if command == "preview-gif" else [])
        free = size // 2 if command == "preview-png" else size + 8_000  # the GIF does not fit
    old = _entries(disk)
    fill(free)
    filler = (disk / "filler").stat().st_size
    proc = _charanim(capsys, *cmd)
    line = _one_error_line(proc.stderr)
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert "No space left on device" in line or "is the disk full" in line, line
    assert str(disk) in line, line
    assert (disk / "filler").stat().st_size == filler
    got = _entries(disk)
    assert got == old, (line, sorted(set(got) ^ set(old)) or [k for k in got if got[k] != old[k]])


def test_a_preview_past_the_file_size_limit_fails_and_leaves_no_image(done, tmp_path):
    """OpenImageIO reports a truncated PNG or GIF as written; the written file is read back."""
    w, _, _, _ = done
    cmd = [sys.executable, "-m", "charanim_usd", "preview", str(w / "out" / "character.usda")]
    cmd += ["-o", str(tmp_path / "p.png"), "--gif", str(tmp_path / "p.gif"), "--frames", "2"]
    proc = subprocess.run(cmd, capture_output=True, text=True, preexec_fn=_limited(20000))
    if "OpenGL" in proc.stderr:
        pytest.skip(f"no headless OpenGL here: {proc.stderr.strip()[-200:]}")
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("charanim: error")]
    assert proc.returncode == 1 and len(lines) == 1 and "does not read back" in lines[0], proc.stderr
    assert list(tmp_path.iterdir()) == []
