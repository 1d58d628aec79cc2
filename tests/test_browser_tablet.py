"""The tablet page in headless Debian Chromium (Playwright's Python API, no `playwright install`):
it connects, draws the red dot and the blue preview line and moves them, counts signals down,
shows the stale indicator when the server stops sending, and reconnects by itself; and, at phone
portrait / landscape, tablet and 1080p car-screen viewports, lays out without horizontal overflow
with every control on screen and tappable, the instruction as the largest text of the speed panel,
an mph / km/h toggle and night mode from prefers-color-scheme. Screenshots: artifacts/browser/ and
artifacts/tablet-<viewport>.png; at every viewport, during a slow-down and during a stop at a red
light: artifacts/tablet-<viewport>-slow-down.png and -stop.png (real frames of the server's
simulated corridor drive, picked at those moments and fed to the page over its websocket). There,
the countdowns are checked against the frame shown (a red lamp's is the time to its green; the
planner's window is a "pass" window, never called green), the comfort index against the frame's,
and frames with the car's data missing (CAN silent, bad frames) say so in words."""

from __future__ import annotations

import json
import math
import os
import re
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

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian chromium not installed")]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serve(tmp: Path, speedup: float):
    port = free_port()
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "ECOHEAT_TOKEN": TOKEN, "PYTHONPATH": os.pathsep.join(
        [str(root), str(root / "server"), os.environ.get("PYTHONPATH", "")])}
    # the signalized corridor, advised live by the EAD planner: the car launches from rest
    proc = subprocess.Popen([sys.executable, "-m", "ecoheat_server.commands.serve", "--port",
                             str(port), "--scenario", "corridor", "--driving", "eco",
                             "--speedup", str(speedup), "--runs-dir", str(tmp / "runs")],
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


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    yield from _serve(tmp_path_factory.mktemp("browser"), 2)  # at 2x


@pytest.fixture(scope="module")
def fast_server(tmp_path_factory):
    yield from _serve(tmp_path_factory.mktemp("browser-fast"), 4)  # at 4x: reaches a slow-down soon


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
            # every value dims, not only the numbers: the instruction, chart, signals, heating
            dims = page.evaluate("""() => ['#instruction', '#speed', '.unit', '#chart', '#siglist',
                '#tsp', '#trip', '#clock'].map(sel => {
                  let el = document.querySelector(sel), o = 1;
                  for (; el; el = el.parentElement) o *= Number(getComputedStyle(el).opacity);
                  return [sel, o]; })""")
            assert all(o < 0.5 for _, o in dims), dims
            assert float(page.evaluate("getComputedStyle(document.getElementById('stale')).opacity")) == 1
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


VIEWPORTS = {"phone-portrait": (390, 844), "phone-landscape": (844, 390),
             "tablet-landscape": (1024, 768), "tablet-portrait": (768, 1024), "car-1080p": (1920, 1080)}
INSTRUCTION = re.compile(r"^(speed up to \d+ (mph|km/h)|slow to \d+ (mph|km/h)|hold \d+|"
                         r"stop in \d+ (ft|m)|stop|wait|drive normally)$")


def layout_report(page) -> dict:
    """Overflow, the buttons' boxes and whether a tap at their centre reaches them, and the font
    sizes of the speed panel's texts."""
    return page.evaluate("""() => {
        const W = innerWidth, H = innerHeight;
        const buttons = [...document.querySelectorAll('button')].map(b => {
            const r = b.getBoundingClientRect();
            const hit = document.elementFromPoint(r.left + r.width / 2, r.top + r.height / 2);
            return {id: b.id, x: r.left, y: r.top, r: r.right, b: r.bottom, w: r.width, h: r.height,
                    inside: r.left >= 0 && r.top >= 0 && r.right <= W && r.bottom <= H,
                    tappable: !!hit && (hit === b || b.contains(hit))};
        });
        const fonts = [];
        for (const el of document.querySelectorAll('#speeds *')) {
            const own = [...el.childNodes].some(n => n.nodeType === 3 && n.textContent.trim());
            if (own) fonts.push([el.id || el.className, parseFloat(getComputedStyle(el).fontSize)]);
        }
        return {scrollWidth: document.scrollingElement.scrollWidth, innerWidth: W, buttons, fonts,
                instruction: document.getElementById('instruction').innerText.trim(),
                insFont: parseFloat(getComputedStyle(document.getElementById('instruction')).fontSize)};
    }""")


def countdowns_true(page) -> None:
    """Against the frame the page shows (read in the same task as its text): every lamp's
    countdown is its signal's own time to change (a red lamp's: the time to its green), rounded
    up, or "…" when the change is due; never "0 s" or "-0". The planner's window is labelled a
    pass window, never "green" (it is not the signal's green), and opens no earlier than a red or
    yellow lamp changes."""
    shown = page.evaluate("""() => ({now: frame.t_s, signals: frame.signals || [],
        rows: [...document.querySelectorAll('#siglist li.sig')].map(li => ({id: li.dataset.id,
            lamp: li.querySelector('.lamp').className.split(' '),
            countdown: li.querySelector('.countdown').innerText.trim(), text: li.innerText}))})""")
    texts = [r["text"] for r in shown["rows"]]
    assert len(shown["rows"]) == len(shown["signals"]), shown
    for r, s in zip(shown["rows"], shown["signals"]):
        t, ttc = r["text"], s["time_to_change_s"]
        assert "-0" not in t and not re.search(r"(^|\s)0 s", t), texts
        assert not re.search(r"-\d", t), texts  # no negative times or windows
        assert r["id"] == s["id"] and s["state"] in r["lamp"], (r, s)
        assert r["countdown"] == ("--" if ttc is None else f"{math.ceil(ttc)} s" if ttc > 0
                                  else "…"), (r, s)
        assert "green" not in t.lower(), (r, s)  # the lamp says green; no text does
        w, now = s["green_window"], shown["now"]
        m = re.search(r"pass (now|\d+)–(\d+) s", t)
        if w is None:
            assert "pass" not in t, (r, s)
            continue
        a = w["start_s"] - now
        if s["state"] != "green" and ttc is not None and ttc > 0:
            a = max(a, ttc)  # passing starts no earlier than the signal's green
        b = math.floor(w["end_s"] - now)
        if b <= 0 or math.ceil(a) >= b:
            assert m is None, (r, s)  # ended
            continue
        assert m, (r, s)
        start = "now" if a <= 0 else str(math.ceil(a))
        assert m.group(1) == start and int(m.group(2)) == b, (r, s)
        if s["state"] == "red" and ttc is not None:
            assert m.group(1) != "now" and int(m.group(1)) >= math.ceil(ttc), (r, s)


def comfort_shown(page) -> None:
    """The HVAC panel's comfort index (#comfort) shows the frame's PMV (with its word) and PPD."""
    c, text = page.evaluate("[frame.comfort, document.getElementById('comfort').innerText]")
    if c["pmv"] is None:
        assert text == ("…" if c["status"] == "loading" else "--"), (c, text)
        return
    m = re.fullmatch(r"([a-z ]+) ([+-]?\d+\.\d) · (\d+) %", text)
    assert m, (c, text)
    words = [(-2.5, "cold"), (-1.5, "cool"), (-0.5, "slightly cool"), (0.5 - 1e-9, "neutral"),
             (1.5 - 1e-9, "slightly warm"), (2.5 - 1e-9, "warm"), (math.inf, "hot")]
    assert m.group(1) == next(w for top, w in words if c["pmv"] <= top), (c, text)
    assert abs(float(m.group(2)) - c["pmv"]) <= 0.05 + 1e-9, (c, text)
    assert abs(int(m.group(3)) - c["ppd"]) <= 0.5 + 1e-9, (c, text)


def test_layout_at_phone_tablet_and_car_viewports(fast_server):
    from playwright.sync_api import TimeoutError as PlaywrightTimeout
    from playwright.sync_api import sync_playwright

    out = ARTIFACTS.parent
    out.mkdir(parents=True, exist_ok=True)
    errors: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        try:
            for name, (w, h) in VIEWPORTS.items():
                ctx = browser.new_context(viewport={"width": w, "height": h},
                                          color_scheme="dark" if name == "car-1080p" else "light")
                page = ctx.new_page()
                page.on("pageerror", lambda e: errors.append(str(e)))
                page.goto(fast_server + "/", wait_until="domcontentloaded")
                page.wait_for_selector('body[data-connected="1"][data-stale="0"]', timeout=10000)
                page.wait_for_function("document.getElementById('instruction').innerText !== '--'",
                                       timeout=5000)
                rep = layout_report(page)
                assert rep["scrollWidth"] <= rep["innerWidth"], (name, rep)
                assert {b["id"] for b in rep["buttons"]} >= {"units", "theme"}
                for b in rep["buttons"]:
                    assert page.locator("#" + b["id"]).is_visible(), (name, b)
                    assert b["inside"] and b["tappable"], (name, b)
                    assert b["w"] >= 40 and b["h"] >= 36, (name, b)  # a finger-sized target
                assert INSTRUCTION.match(rep["instruction"]), (name, rep["instruction"])
                others = [f for _, f in rep["fonts"]]
                assert rep["insFont"] == max(others), (name, rep["fonts"])
                assert sum(1 for f in others if f == rep["insFont"]) == 1, (name, rep["fonts"])
                countdowns_true(page)
                # night mode follows prefers-color-scheme (dark on the car screen)
                assert ("night" in page.get_attribute("body", "class")) == (name == "car-1080p")
                page.screenshot(path=str(out / f"tablet-{name}.png"))

                # the unit toggle: mph -> km/h everywhere, kept across a reload
                units = page.locator(".unit")
                assert all(t == "mph" for t in units.all_inner_texts())
                page.click("#units")
                assert all(t == "km/h" for t in units.all_inner_texts())
                ins = page.inner_text("#instruction")
                assert "mph" not in ins and " ft" not in ins, ins
                if name == "tablet-landscape":
                    page.reload(wait_until="domcontentloaded")
                    page.wait_for_selector('body[data-stale="0"]', timeout=10000)
                    assert all(t == "km/h" for t in page.locator(".unit").all_inner_texts())
                    rep = layout_report(page)  # km/h texts fit too
                    assert rep["scrollWidth"] <= rep["innerWidth"], (name, rep)
                    page.click("#theme")
                    assert "night" in page.get_attribute("body", "class")
                    page.screenshot(path=str(out / f"tablet-{name}-kmh-night.png"))
                ctx.close()

            # a slow-down or a stop, when the drive gets there (4x: ~1 min of run time in 15 s)
            ctx = browser.new_context(viewport={"width": 1024, "height": 768})
            page = ctx.new_page()
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(fast_server + "/", wait_until="domcontentloaded")
            page.wait_for_selector('body[data-connected="1"][data-stale="0"]', timeout=10000)
            try:  # kind and text read together, in the same frame of the page
                kind, text = page.wait_for_function(
                    "() => { const e = document.getElementById('instruction');"
                    " return ['slow_down', 'stop'].includes(e.dataset.kind)"
                    " && [e.dataset.kind, e.innerText]; }", timeout=45000).json_value()
            except PlaywrightTimeout:
                st = json.loads(urllib.request.urlopen(fast_server + "/api/status", timeout=5).read())
                pytest.fail("no slow-down or stop shown within 45 s (4x: 180 s of the drive); the "
                            f"page shows {page.inner_text('#instruction')!r}, the run {st['run']}")
            page.screenshot(path=str(out / f"tablet-advice-{kind}.png"))
            assert INSTRUCTION.match(text), text
            assert text.startswith("slow to " if kind == "slow_down" else "stop"), (kind, text)
            countdowns_true(page)
            ctx.close()
        finally:
            browser.close()
    assert errors == []


# ---------------------------------------------------------------- a slow-down and a stop
class _FrameSink:
    """A TickLoop sink building every tick's websocket frame as the server does (one
    InstructionFilter for the run: the 2 s hold)."""

    def __init__(self):
        from ecoheat_server.advice import InstructionFilter
        from ecoheat_server.runtime import build_frame

        self.build, self.filter, self.frames = build_frame, InstructionFilter(), []

    def tick(self, k, inp, out, extra):
        self.frames.append(self.build(seq=len(self.frames) + 1, mode="sim", inp=inp, out=out,
                                      extra=extra, tick_unix_s=0.0,
                                      instruction_filter=self.filter))

    def close(self, reason):
        pass


@pytest.fixture(scope="module")
def drive_frames():
    """Every frame of the drive ``ecoheat serve --scenario corridor --driving eco --seed 2``
    simulates (its other defaults: eco heating, -5 C), free-running instead of paced. Seed 2:
    its eco car slows down and also stands at a red light (at I1 and I4); seed 0's no longer
    stands at a red since the planner keeps its glides."""
    from ecoheat_core.loop.params import RunParams
    from ecoheat_core.loop.run import TickLoop, make_sim_source, make_stack

    params = RunParams(scenario="corridor", driving="eco", heating="eco", ambient_c=-5.0, seed=2)
    stack, scen = make_stack(params)
    sink = _FrameSink()
    TickLoop(params=params, stack=stack, source=make_sim_source(params, scen),
             sinks=(sink,)).run()
    return sink.frames


STANDSTILL_MPS = 0.1  # at rest: the page shows 0 (advice.STOPPED_MPS is 0.3)


def _moment(frames, pred) -> int:
    """The middle frame of the longest run of consecutive frames for which ``pred`` holds."""
    best, start = (0, None), None
    for i, f in enumerate(frames + [None]):
        if f is not None and pred(f):
            start = i if start is None else start
        elif start is not None:
            best = max(best, (i - start, start), key=lambda b: b[0])
            start = None
    n, s0 = best
    assert n, "the drive never reaches that state"
    return s0 + n // 2


def _slowing(f) -> bool:
    ins = f["instruction"]
    return (f["preview_valid"] and ins["kind"] == "slow_down" and f["speed_mps"] is not None
            and ins["target_mps"] is not None and f["speed_mps"] - ins["target_mps"] > 0.9)


def _stopped_at_red(f) -> bool:
    return (f["preview_valid"] and f["instruction"]["kind"] in ("stop", "wait")
            and f["speed_mps"] is not None and f["speed_mps"] < STANDSTILL_MPS
            and bool(f["signals"]) and f["signals"][0]["state"] == "red")


def test_slow_down_and_stop_at_every_viewport(fast_server, drive_frames):
    """At each viewport, the page during a slow-down and during a stop at a red light: real
    frames of the simulated drive (the 10 s before the moment, so that the chart's trail is
    the drive's), sent over the page's websocket (Playwright routes it: the server's own
    paced run is not shown). Screenshots artifacts/tablet-<viewport>-slow-down.png / -stop.png."""
    from playwright.sync_api import sync_playwright

    frames = drive_frames
    moments = {"slow-down": _moment(frames, _slowing), "stop": _moment(frames, _stopped_at_red)}
    out = ARTIFACTS.parent
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    for state, i in moments.items():  # the frames shown, for the record
        (ARTIFACTS / f"frame-{state}.json").write_text(json.dumps(frames[i], indent=1) + "\n")
    errors: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        try:
            for name, (w, h) in VIEWPORTS.items():
                ctx = browser.new_context(viewport={"width": w, "height": h},
                                          color_scheme="dark" if name == "car-1080p" else "light")
                page = ctx.new_page()
                page.on("pageerror", lambda e: errors.append(str(e)))
                routes = []
                page.route_web_socket(re.compile(r".*/ws/advisory$"), routes.append)  # mocked
                page.goto(fast_server + "/", wait_until="domcontentloaded")
                page.wait_for_selector('body[data-connected="1"]', timeout=10000)
                ws = routes[-1]
                for state, i in moments.items():
                    lead = frames[max(0, i - 100):i + 1]  # 10 s at 10 Hz
                    for f in lead:
                        ws.send(json.dumps(f))
                    page.wait_for_function(f"document.body.dataset.seq === '{lead[-1]['seq']}'",
                                           timeout=10000)
                    ws.send(json.dumps(lead[-1]))  # fresh: the screenshot is not stale
                    page.wait_for_selector('body[data-stale="0"]', timeout=5000)
                    rep = layout_report(page)
                    kind = page.get_attribute("#instruction", "data-kind")
                    text = rep["instruction"]
                    page.screenshot(path=str(out / f"tablet-{name}-{state}.png"))
                    assert rep["scrollWidth"] <= rep["innerWidth"], (name, state, rep)
                    assert all(b["inside"] and b["tappable"] for b in rep["buttons"]), (name, rep)
                    assert INSTRUCTION.match(text), (name, state, text)
                    speed = page.inner_text("#speed")
                    lamp = page.get_attribute("#siglist li:first-child .lamp", "class")
                    if state == "slow-down":
                        assert kind == "slow_down" and text.startswith("slow to "), (name, text)
                        target = float(text.split()[2])
                        assert float(speed) > target, (name, speed, text)
                    else:
                        assert kind in ("stop", "wait") and text.startswith(("stop", "wait")), \
                            (name, text)
                        assert speed == "0", (name, speed)
                        assert "red" in lamp.split(), (name, lamp)
                    countdowns_true(page)
                    comfort_shown(page)
                    assert not page.locator("#cardata").is_visible()  # the car's data is good
                ctx.close()
        finally:
            browser.close()
    assert errors == []
    assert frames[moments["stop"]]["comfort"]["pmv"] is not None  # a value was compared


# ---------------------------------------------------------------- car data missing
class _CanFault:
    """A source whose car data goes bad between ``from_s`` and ``to_s``: ``silent`` holds the
    last state received (CAN silence: it ages), ``bad`` flags it invalid (bad frames)."""

    def __init__(self, source, kind: str, from_s: float, to_s: float):
        self.source, self.kind, self.from_s, self.to_s = source, kind, from_s, to_s
        self.held = None

    def read(self, k, t, last):
        import dataclasses

        inp = self.source.read(k, t, last)
        if inp is None or not self.from_s <= inp.t_s < self.to_s:
            return inp
        if self.kind == "bad":
            return dataclasses.replace(inp, vehicle=dataclasses.replace(inp.vehicle, valid=False))
        self.held = self.held or inp.vehicle
        return dataclasses.replace(inp, vehicle=self.held)

    def apply(self, out, t_s):
        self.source.apply(out, t_s)


def _faulty_car_frames(kind: str) -> list[dict]:
    from ecoheat_core.loop.params import RunParams
    from ecoheat_core.loop.run import TickLoop, make_sim_source, make_stack

    params = RunParams(scenario="default", heating="eco", ambient_c=-5.0)
    stack, scen = make_stack(params)
    sink = _FrameSink()
    TickLoop(params=params, stack=stack, sinks=(sink,),
             source=_CanFault(make_sim_source(params, scen, end_s=20.0), kind, 10.0, 15.0)).run()
    return sink.frames


def test_missing_car_data_is_said_in_words(fast_server):
    """Frames of a run whose CAN goes silent (the car's state ages) or brings bad frames (the
    state flagged invalid), as the product builds them: the page says "car data missing: <the
    frame's reason>" in a visible line, not only in the badge's tooltip; it goes once the data
    is back."""
    from playwright.sync_api import sync_playwright

    cases = {}
    for kind in ("silent", "bad"):
        frames = _faulty_car_frames(kind)
        bad = [f for f in frames if 12.0 <= f["t_s"] <= 14.0]
        assert bad and all(not f["valid"] and f["reasons"] for f in bad), bad[:1]
        cases[kind] = (bad[-1], frames[-1])  # in the fault, and 5 s after it
    assert cases["silent"][0]["reasons"][0].startswith("vehicle state stale")
    assert cases["bad"][0]["reasons"][0] == "vehicle state flagged invalid"
    errors: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS, headless=True)
        try:
            for name in ("phone-portrait", "tablet-landscape"):
                w, h = VIEWPORTS[name]
                page = browser.new_page(viewport={"width": w, "height": h})
                page.on("pageerror", lambda e: errors.append(str(e)))
                routes = []
                page.route_web_socket(re.compile(r".*/ws/advisory$"), routes.append)
                page.goto(fast_server + "/", wait_until="domcontentloaded")
                page.wait_for_selector('body[data-connected="1"]', timeout=10000)
                for kind, (bad, after) in cases.items():
                    routes[-1].send(json.dumps(bad))
                    page.wait_for_function(f"document.body.dataset.seq === '{bad['seq']}'")
                    line = page.locator("#cardata")
                    assert line.is_visible(), (name, kind)
                    # the tick's own reason (the last; an earlier one may be the last replan's)
                    assert line.inner_text() == "car data missing: " + bad["reasons"][-1], \
                        (name, kind, line.inner_text(), bad["reasons"])
                    assert page.locator("#invalid").is_visible()
                    assert page.inner_text("#instruction") == "drive normally"
                    rep = layout_report(page)
                    assert rep["scrollWidth"] <= rep["innerWidth"], (name, rep)
                    assert rep["insFont"] == max(f for _, f in rep["fonts"]), (name, rep["fonts"])
                    comfort_shown(page)
                    page.screenshot(path=str(ARTIFACTS / f"tablet-{name}-car-data-{kind}.png"))
                    routes[-1].send(json.dumps(after))
                    page.wait_for_function(f"document.body.dataset.seq === '{after['seq']}'")
                    assert after["valid"] and not line.is_visible(), (name, kind, after["reasons"])
                page.close()
        finally:
            browser.close()
    assert errors == []
