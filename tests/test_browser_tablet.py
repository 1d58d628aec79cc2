"""The tablet page in headless Debian Chromium (Playwright's Python API, no `playwright install`):
it connects, draws the red dot and the blue preview line and moves them, counts signals down,
shows the stale indicator when the server stops sending, and reconnects by itself. Screenshots: artifacts/browser/."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest


CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic"]
ARTIFACTS = Path(os.environ.get("ECOHEAT_ARTIFACTS", Path(__file__).resolve().parents[1] / "artifacts")) / "browser"
TOKEN = "browser-test-token-0123456789"

pytestmark = pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian chromium not installed")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("browser")
    port = free_port()
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "ECOHEAT_TOKEN": TOKEN, "PYTHONPATH": os.pathsep.join(
        [str(root), str(root / "server"), os.environ.get("PYTHONPATH", "")])}
    # the signalized corridor, advised live by the EAD planner, at 2x: the car launches from rest
    proc = subprocess.Popen([sys.executable, "-m", "ecoheat_server.commands.serve", "--port",
                             str(port), "--scenario", "corridor", "--driving", "eco",
                             "--speedup", "2", "--runs-dir", str(tmp / "runs")],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    base = f"http://127.0.0.1:{port}"
    try:
        for _ in range(100):
            try:
                urllib.request.urlopen(base + "/api/health", timeout=1).read()
                break
            except OSError:
                if proc.poll() is not None:
                    pytest.fail(f"server exited: {proc.stdout.read()}")
                time.sleep(0.1)
        yield base
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()


def post(base: str, body: dict) -> dict:
    req = urllib.request.Request(base + "/api/session", data=json.dumps(body).encode(),
                                 headers={"Authorization": f"Bearer {TOKEN}",
                                          "Content-Type": "application/json"}, method="POST")
    return json.loads(urllib.request.urlopen(req, timeout=5).read())


def colour_pixels(page) -> dict:
    """Counts of strongly red and strongly blue pixels on the chart canvas."""
    return page.evaluate("""() => {
        const c = document.getElementById('chart');
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
        let red = 0, blue = 0;
        for (let i = 0; i < d.length; i += 4) {
            const [r, g, b] = [d[i], d[i + 1], d[i + 2]];
            if (r > 180 && g < 80 && b < 80) red++;
            if (b > 160 && r < 60 && g < 120) blue++;
        }
        return {red, blue};
    }""")


def test_tablet_page_in_chromium(server):
    from playwright.sync_api import sync_playwright

    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    errors: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(server + "/", wait_until="domcontentloaded")
            page.wait_for_selector('body[data-connected="1"][data-stale="0"]', timeout=10000)
            page.wait_for_function("document.getElementById('chart').dataset.dotY !== undefined",
                                   timeout=5000)
            chart = page.locator("#chart")

            # dot and line render
            px = colour_pixels(page)
            assert px["red"] > 100 and px["blue"] > 100, px
            assert int(chart.get_attribute("data-line-points")) >= 31
            assert float(chart.get_attribute("data-line-ahead-s")) >= 30.0
            first = {k: chart.get_attribute(f"data-{k}") for k in ("dot-y", "line-y0")}
            seq0 = int(page.get_attribute("body", "data-seq"))
            count0 = page.locator(".countdown").first.inner_text()
            speed0 = page.inner_text("#speed")
            page.screenshot(path=str(ARTIFACTS / "tablet-day.png"))

            # ... and move (the car is accelerating), countdowns tick
            page.wait_for_timeout(2000)
            later = {k: chart.get_attribute(f"data-{k}") for k in ("dot-y", "line-y0")}
            assert int(page.get_attribute("body", "data-seq")) >= seq0 + 10  # ~10 Hz frames
            assert float(later["dot-y"]) < float(first["dot-y"])  # faster = higher on the chart
            assert later["line-y0"] != first["line-y0"]
            assert page.inner_text("#speed") != speed0
            count1 = page.locator(".countdown").first.inner_text()
            assert count1 != count0, (count0, count1)
            assert count0.endswith(" s") and count1.endswith(" s")
            assert 1 <= page.locator(".lamp").count() <= 3
            assert page.inner_text("#hvmode").lower() == "eco"  # the server default: the eco-heating MPC
            assert "°C" in page.inner_text("#tsp")

            # night contrast
            page.click("#theme")
            assert "night" in page.get_attribute("body", "class")
            page.screenshot(path=str(ARTIFACTS / "tablet-night.png"))

            # the server stops sending -> stale indicator
            post(server, {"action": "stop"})
            page.wait_for_selector('body[data-stale="1"]', timeout=5000)
            assert page.locator("#stale").is_visible()
            assert "NO DATA" in page.inner_text("#stale")
            page.screenshot(path=str(ARTIFACTS / "tablet-stale.png"))

            # a new run: frames flow again, indicator goes away
            post(server, {"action": "start"})
            page.wait_for_selector('body[data-stale="0"]', timeout=5000)
            assert not page.locator("#stale").is_visible()

            # the connection drops: the page reconnects by itself
            seq_before = int(page.get_attribute("body", "data-seq"))
            page.evaluate("ws.close()")
            page.wait_for_selector('body[data-connected="0"]', timeout=5000)
            page.wait_for_selector('body[data-connected="1"]', timeout=10000)
            page.wait_for_function(f"Number(document.body.dataset.seq) > {seq_before}",
                                   timeout=5000)
        finally:
            browser.close()
    assert errors == []
