"""charanim edit in a real browser: Debian's headless Chromium driven by Playwright.

The command is run as a user runs it (``charanim edit FITTED``, its one printed URL opened), a handle
is dragged with the mouse along the contour at 60 events a second, the mesh on the page follows, the
3D view is refitted on release, Save writes the edited stage. The drag-to-drawn-mesh latency (from the
pointer event to the mesh drawn with the GL work finished) and the start-to-usable-page time are
printed, not asserted (timings belong to bench/ and the README).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest
from edit_support import fit_bundled, folder_state

sync_api = pytest.importorskip("playwright.sync_api")
pytest.importorskip("starlette")
pytest.importorskip("uvicorn")

CHROMIUM = os.environ.get("CHARANIM_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="no chromium executable (.ci/system-deps.sh installs Debian's chromium)"
)
ARGS = ["--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader", "--disable-dev-shm-usage"]


def js(page, expression: str):
    """Evaluate ``expression`` in the page (as a function: the page's CSP forbids eval)."""
    return page.evaluate(f"() => ({expression})")


def wait_for(page, expression: str, timeout: float = 60.0):
    deadline = time.monotonic() + timeout
    while not js(page, expression):
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {expression}; status: {page.inner_text('#status')}")
        page.wait_for_timeout(25)


@pytest.fixture(scope="module")
def edit_command(tmp_path_factory):
    """``charanim edit`` on a fit of the bundled template: (URL, fitted stage, seconds to the URL, t0)."""
    folder = tmp_path_factory.mktemp("edit_browser")
    fitted = fit_bundled(folder)
    log = open(folder.parent / "edit_browser.log", "w")  # noqa: SIM115 (closed below)
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "charanim_usd", "edit", str(fitted)],
        stdout=subprocess.PIPE,
        stderr=log,
        text=True,
    )
    url = proc.stdout.readline().strip()
    assert url.startswith("http://127.0.0.1:") and "/s/" in url, url
    printed = time.perf_counter() - t0
    yield url, fitted, t0, printed
    proc.terminate()
    proc.wait(timeout=30)
    proc.stdout.close()
    log.close()


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        yield b
        b.close()


def _percentile(values, q):
    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


def test_drag_a_handle_see_the_mesh_follow_and_save(browser, edit_command, tmp_path):
    from charanim_usd.usd.fit_prims import read_fit_prims

    url, fitted, t0, printed = edit_command
    before_files = folder_state(fitted.parent)
    page = browser.new_page(viewport={"width": 1400, "height": 900})
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    assert page.goto(url).status == 200
    wait_for(page, "window.editStats.readyAt !== null")
    usable = time.perf_counter() - t0
    # what a user with the browser already open waits: the URL, then the page from navigation to ready
    page_ready = js(page, "window.editStats.readyAt") / 1e3
    wait_for(page, "window.editStats.refits >= 1")  # the 3D view of the fit as it is
    before = np.array(js(page, "Array.from(window.editApp.positions)"))
    pairs = js(page, "window.editApp.pairs")
    k = 3
    gap = (pairs[k + 1]["contour"] - pairs[k]["contour"]) % 1.0
    goal = (pairs[k]["contour"] + 0.35 * gap) % 1.0
    x0, y0 = js(page, f"window.editApp.handleClient({k})")
    x1, y1 = js(page, f"window.editApp.clientAt({goal})")
    page.mouse.move(x0, y0)
    page.mouse.down()
    steps = 40
    for i in range(1, steps + 1):
        page.mouse.move(x0 + (x1 - x0) * i / steps, y0 + (y1 - y0) * i / steps)
        page.wait_for_timeout(16)  # a hand's drag: about 60 pointer events a second
        if i == steps // 2:  # the mesh follows while the button is still down
            wait_for(page, "window.editStats.latencies.length > 0")
            during = np.array(js(page, "Array.from(window.editApp.positions)"))
            assert np.hypot(*(during - before).reshape(-1, 2).T).max() > 1.0
            assert js(page, "window.editStats.refits") == 1
    page.mouse.up()
    # released: the full fit of the edited pairs is shown (2D and 3D views)
    wait_for(page, "window.editApp.version > 0 && window.editStats.fitVersion === window.editApp.version")
    after = np.array(js(page, "Array.from(window.editApp.positions)"))
    moved = np.hypot(*(after - before).reshape(-1, 2).T)
    assert moved.max() > 2.0  # pixels: the mesh followed the handle
    edited = js(page, "window.editApp.pairs")
    assert edited[k]["source"] == "user" and abs(edited[k]["contour"] - goal) < 0.2 * gap
    assert [p["contour"] for i, p in enumerate(edited) if i != k] == [
        p["contour"] for i, p in enumerate(pairs) if i != k
    ]
    page.screenshot(path=str(tmp_path / "edit.png"))

    page.click("#save")
    wait_for(page, "!!window.editStats.saved")
    saved = fitted.with_name("fitted_edit.usda")
    assert js(page, "window.editStats.saved") == str(saved)
    stored = read_fit_prims(saved)
    i = int(np.flatnonzero(stored["sil_pos"] == edited[k]["silhouette"])[0])
    assert stored["source"][i] == "user"
    assert np.float32(stored["contour_u"][i]) == np.float32(edited[k]["contour"])
    assert {n: b for n, b in folder_state(fitted.parent).items() if n != saved.name} == before_files
    stats = json.loads(js(page, "JSON.stringify(window.editStats)"))
    assert not errors and not stats["errors"], (errors, stats["errors"])
    # the drag went over the page's WebSocket (the CSP lets it connect, the Guard let it in)
    assert stats["live"] and all(p["ws"] == 1 for p in stats["phases"]), stats["phases"][:3]
    lat = stats["latencies"]
    print(
        f"\ncharanim edit, bundled template ({len(before) // 2} points): start to usable page "
        f"{printed + page_ready:.2f} s (URL printed {printed:.2f} s after the command ran, page usable "
        f"{page_ready:.2f} s after navigation; {usable:.2f} s with this test opening its tab); "
        f"drag to drawn mesh median {_percentile(lat, 50):.0f} ms, p95 {_percentile(lat, 95):.0f} ms "
        f"over {len(lat)} updates ({stats['dropped']} pointer events coalesced); server solve median "
        f"{_percentile(stats['solves'], 50):.1f} ms"
    )
    marks = ", ".join(f"{k} {v / 1e3:.2f}" for k, v in {**stats["marks"], "ready": stats["readyAt"]}.items())
    print(f"page timeline (s after navigation): {marks}")
    phases = {k: _percentile([p[k] for p in stats["phases"]], 50) for k in stats["phases"][0]}
    print("drag phases, medians (ms): " + ", ".join(f"{k} {v:.1f}" for k, v in phases.items()))
    page.close()


def test_a_second_tab_is_told_and_cannot_edit(browser, edit_command):
    url, *_ = edit_command
    first = browser.new_page()
    first.goto(url)
    wait_for(first, "window.editStats.readyAt !== null")
    second = browser.new_page()
    second.goto(url)
    wait_for(second, "window.editApp && window.editApp.blocked === true")
    assert "another tab" in second.inner_text("#banner")
    assert second.is_disabled("#save")
    second.close()
    first.close()


def test_the_page_needs_the_token(browser, edit_command):
    url, *_ = edit_command
    page = browser.new_page()
    assert page.goto(url.split("/s/")[0] + "/").status == 401
    assert page.goto(url.split("/s/")[0] + "/s/wrong/").status == 403
    page.close()
