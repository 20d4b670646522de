"""The live view (hrqp/service/static/index.html) in a real headless browser, against a service.

Debian's Chromium (/usr/bin/chromium, installed by .ci/run) driven by Playwright's Python API;
``playwright install`` is never run (it downloads a browser). Outside CI the test is skipped
when that browser is missing; in CI (``CI`` set) it fails instead.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import queue
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
TOKEN = "view-test-token"
"""The service runs with a token, so the page must pass its URL's ``?token=`` on to /ws."""
NEW_TARGET = (3.0, -2.0)
"""Where the test drags wall10's target (m): reachable, well away from the wall at y = 1.2."""


def _need_browser() -> None:
    if CHROMIUM.exists():
        return
    if os.environ.get("CI"):
        pytest.fail(f"{CHROMIUM} is missing in CI (.ci/run installs Debian's chromium)")
    pytest.skip(f"{CHROMIUM} is missing (apt-get install chromium); the live view is untested")


@contextlib.contextmanager
def _serve(scenario: str):
    """``hrqp serve SCENARIO`` on a free loopback port (with a token); its page's URL."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "hrqp.cli", "serve", scenario, "--host", "127.0.0.1"]
        + ["--port", "0", "--token", TOKEN],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(x) for x in proc.stdout], daemon=True).start()
    try:
        seen, deadline = [], time.monotonic() + 30.0
        while True:
            try:
                line = lines.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                pytest.fail(f"the service printed no view URL within 30 s: {seen}")
            seen.append(line)
            if line.strip().startswith("view: "):
                break
        yield line.split("view: ", 1)[1].strip()
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@pytest.fixture
def service_url():
    """``hrqp serve wall10``'s page."""
    with _serve("wall10") as url:
        yield url


@pytest.fixture
def page(tmp_path):
    """A page of a fresh headless Chromium profile (1100 x 700 CSS pixels, scale 1)."""
    _need_browser()
    if os.environ.get("CI"):
        from playwright.sync_api import sync_playwright
    else:
        sync_playwright = pytest.importorskip("playwright.sync_api").sync_playwright
    with sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(
            str(tmp_path / "profile"),
            executable_path=str(CHROMIUM),
            headless=True,
            args=CHROMIUM_ARGS,
            viewport={"width": 1100, "height": 700},
            device_scale_factor=1,
        )
        try:
            yield context.new_page()
        finally:
            context.close()


# The colour of the canvas at the middle of link 2-3 and at the top-left corner (background),
# read after the next frame is drawn.
PIXELS_JS = """() => new Promise((done) => requestAnimationFrame(() => {
  const h = window.hrqp, pts = h.lastState.points;
  const canvas = document.querySelector('[data-testid=view]'), ctx = canvas.getContext('2d');
  const dpr = canvas.width / canvas.getBoundingClientRect().width;
  const at = (p) => ctx.getImageData(Math.round(p[0] * dpr), Math.round(p[1] * dpr), 1, 1);
  const px = (p) => Array.from(at(p).data);
  const mid = h.worldToScreen(pts[2].map((x, i) => (x + pts[3][i]) / 2));
  done({arm: px(mid), background: px([4, 4])});
}))"""


def _state(page) -> dict:
    return page.evaluate(
        "() => ({tip: hrqp.lastState.tip, code: hrqp.lastState.status.code, t: hrqp.lastState.t,"
        " target: hrqp.target})"
    )


def test_live_view_draws_the_arm_and_drags_the_target(service_url, page, tmp_path):
    start = time.monotonic()
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(f"{service_url}?token={TOKEN}")
    page.wait_for_function(
        "() => window.hrqp && hrqp.connected && hrqp.lastState && hrqp.lastState.points.length > 0",
        timeout=15_000,
    )
    assert page.evaluate("() => hrqp.config.planar") is True
    assert "connected" in page.get_by_test_id("connection").inner_text()

    # The arm is drawn: the canvas at a link's screen position is not the background.
    pixels = page.evaluate(PIXELS_JS)
    assert sum(abs(a - b) for a, b in zip(pixels["arm"], pixels["background"], strict=True)) > 60

    # Drag the target's handle to NEW_TARGET.
    box = page.get_by_test_id("view").bounding_box()
    before = _state(page)
    hx, hy = page.evaluate("() => hrqp.worldToScreen(hrqp.target)")
    nx, ny = page.evaluate("(p) => hrqp.worldToScreen(p)", list(NEW_TARGET))
    assert 0 < nx < box["width"], "the new target is off the view"
    assert 0 < ny < box["height"], "the new target is off the view"
    page.mouse.move(box["x"] + hx, box["y"] + hy)
    page.mouse.down()
    page.mouse.move(box["x"] + nx, box["y"] + ny, steps=15)
    page.mouse.up()
    target = page.evaluate("() => hrqp.target")
    assert math.dist(target, NEW_TARGET) < 0.03, target

    # The tip then closes on it (world coordinates, from the streamed state, over ~2 s).
    d0 = math.dist(before["tip"], NEW_TARGET)
    assert d0 > 1.0
    distances = []
    for _ in range(20):
        page.wait_for_timeout(100)
        distances.append(math.dist(_state(page)["tip"], NEW_TARGET))
    assert distances[-1] < 0.15 * d0, distances
    assert distances[-1] < distances[0] or distances[0] < 0.05, distances

    # The idle heartbeat keeps the watchdog quiet while the page is open.
    page.wait_for_timeout(500)
    state = _state(page)
    assert state["code"] != "watchdog", state
    assert page.get_by_test_id("status").inner_text().split()[0] == state["code"]
    assert page.get_by_test_id("tick").inner_text().endswith("µs")
    assert page.get_by_test_id("misses").inner_text().isdigit()
    assert page.get_by_test_id("clearance").inner_text().endswith("m")

    shot = tmp_path / "service_view.png"
    page.screenshot(path=str(shot))
    if os.environ.get("HRQP_WRITE_SCREENSHOT") == "1":
        shutil.copyfile(shot, REPO / "docs" / "service_view.png")
    assert not errors, errors

    # Once the page is gone, the heartbeat stops and the watchdog brakes the arm.
    page.close()
    assert _watchdog_fires(service_url), "no watchdog status after the page closed"
    assert time.monotonic() - start < 30.0


def _watchdog_fires(view_url: str, within: float = 3.0) -> bool:
    from websockets.sync.client import connect

    url = view_url.replace("http://", "ws://").rstrip("/") + f"/ws?token={TOKEN}"
    with connect(url) as ws:
        ws.send(json.dumps({"v": 1, "type": "hello", "token": TOKEN, "id": 1}))
        ws.send(json.dumps({"v": 1, "type": "subscribe", "rate_hz": 30, "id": 2}))
        deadline = time.monotonic() + within
        while time.monotonic() < deadline:
            message = json.loads(ws.recv(timeout=max(0.01, deadline - time.monotonic())))
            if message["type"] == "state" and message["status"]["code"] == "watchdog":
                return True
    return False


# The colour at the screen position of the wreckage's hull plate (its vertices' centroid).
SOLID_JS = """() => new Promise((done) => requestAnimationFrame(() => {
  const h = window.hrqp, plate = h.config.solids[0];
  const n = plate.vertices.length;
  const c = [0, 1, 2].map((i) => plate.vertices.reduce((s, v) => s + v[i], 0) / n);
  const canvas = document.querySelector('[data-testid=view]'), ctx = canvas.getContext('2d');
  const dpr = canvas.width / canvas.getBoundingClientRect().width, p = h.worldToScreen(c);
  done(Array.from(ctx.getImageData(Math.round(p[0] * dpr), Math.round(p[1] * dpr), 1, 1).data));
}))"""


def test_live_view_draws_a_spatial_arm_among_its_solids(page):
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    with _serve("wreckage") as url:
        page.goto(f"{url}?token={TOKEN}")
        page.wait_for_function(
            "() => window.hrqp && hrqp.connected && hrqp.lastState", timeout=20000
        )
        assert page.evaluate("() => hrqp.config.planar") is False
        assert page.evaluate("() => hrqp.config.solids.length") == 7
        assert len(page.evaluate("() => hrqp.lastState.points")) == 21
        r, g, b, _ = page.evaluate(SOLID_JS)
        assert r - b > 15, f"no solid drawn at the hull plate: {(r, g, b)}"
        page.wait_for_timeout(300)
    assert not errors
