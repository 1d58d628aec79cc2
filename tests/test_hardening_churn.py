"""The churn benchmark (slow): a real server (uvicorn as ``ecoheat serve`` configures it, in a
subprocess; the tick loop in its own process) with the paced loop; 200 clients connecting and
disconnecting as fast as they are let, 2 that never read, and one healthy tablet whose frames
are measured. Prints the figures; asserts only what holds on any machine (the timing targets
are benchmark figures, not timed tests: on a 2-core box the load generator itself takes a
core). ``scripts/bench_faults.py`` runs ``churn_benchmark`` for its figures."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import pytest

websockets = pytest.importorskip("websockets")
from websockets.sync.client import connect as sync_connect  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


CHURNER = """
import asyncio, json, time
import websockets
counts = {{"accepted": 0, "refused": 0, "errors": 0}}
async def churner(end):
    while time.monotonic() < end:
        try:
            async with websockets.connect({url!r}, open_timeout=5, close_timeout=1) as ws:
                counts["accepted"] += 1
                await asyncio.wait_for(ws.recv(), 2)
        except websockets.exceptions.InvalidStatus:
            counts["refused"] += 1
            await asyncio.sleep(0.05)
        except Exception:
            counts["errors"] += 1
            await asyncio.sleep(0.05)
async def main():
    end = time.monotonic() + {duration_s}
    await asyncio.gather(*(churner(end) for _ in range({n})))
asyncio.run(main())
print(json.dumps(counts))
"""


ADMIT_ALL = {"max_clients": 1000, "max_clients_per_addr": 1000, "max_connections_per_addr": 1000,
             "ws_connects_per_s": 100000.0,
             "ws_connect_burst": 100000}  # caps high enough to admit every client


def churn_benchmark(tmp_path, *, duration_s=6.0, churners=200, limits: dict | None = None,
                    warmup_s: float = 1.5) -> dict:
    """Run the benchmark; ``limits``: Settings overrides (``ADMIT_ALL``; ``None``: the
    defaults). The jitter figures are the server's window (the last 60 s of ticks): a run of
    >= 60 s measures the churn alone."""
    port = _free_port()
    overrides = repr(dict(limits or {}))
    code = f"""
import sys; sys.path[:0] = [{str(ROOT)!r}, {str(ROOT / 'server')!r}]
import uvicorn
from ecoheat_server.app import create_app
from ecoheat_server.commands import serve
from ecoheat_server.settings import Settings
from ecoheat_server.sources import RunParams
settings = Settings(port={port}, runs_dir={str(tmp_path)!r}, **{overrides})
app = create_app(settings, params=RunParams(scenario="default", heating="eco", can_sim=True))
sock = serve.listen_socket("127.0.0.1", {port})
uvicorn.Server(serve.uvicorn_config(app, settings, level="error")).run(sockets=[sock])
"""
    srv = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE)
    base, url = f"http://127.0.0.1:{port}", f"ws://127.0.0.1:{port}/ws/advisory"
    try:
        for _ in range(300):
            try:
                urllib.request.urlopen(base + "/api/health", timeout=1)
                break
            except OSError:
                time.sleep(0.1)
        stop = threading.Event()
        seen: list[tuple[float, int]] = []

        def healthy() -> None:
            with sync_connect(url, open_timeout=10) as ws:
                while not stop.is_set():
                    try:
                        seen.append((time.perf_counter(), json.loads(ws.recv(timeout=1))["seq"]))
                    except TimeoutError:
                        continue

        h = threading.Thread(target=healthy, daemon=True)
        h.start()
        time.sleep(warmup_s)
        stalled = []
        for _ in range(2):  # handshake, then never read a byte
            s = socket.create_connection(("127.0.0.1", port))
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            s.sendall((f"GET /ws/advisory HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket"
                       f"\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
                       f"Sec-WebSocket-Version: 13\r\n\r\n").encode())
            stalled.append(s)
        # the churners in a process of their own (their GIL is not the healthy client's)
        gen = subprocess.Popen([sys.executable, "-c", CHURNER.format(url=url, n=churners,
                                                                    duration_s=duration_s)],
                               stdout=subprocess.PIPE, text=True)
        t0 = time.perf_counter()
        time.sleep(duration_s)
        t_req = time.perf_counter()
        st = json.load(urllib.request.urlopen(base + "/api/status", timeout=10))
        status_s = time.perf_counter() - t_req
        stop.set()
        counts = json.loads(gen.communicate(timeout=30)[0].strip().splitlines()[-1])
        h.join(5)
        for s in stalled:
            s.close()
    finally:
        srv.terminate()
        srv.wait(30)  # a loaded machine: the loop worker child stops first
    mine = [(t, q) for t, q in seen if t >= t0]
    gaps = [b[0] - a[0] for a, b in zip(mine, mine[1:])]
    run = st["run"]
    return {"jitter_ms_p50": run["jitter_ms_p50"], "jitter_ms_p99": run["jitter_ms_p99"],
            "jitter_ms_max": run["jitter_ms_max"], "overruns": run["overruns"],
            "healthy_frames": len(mine), "healthy_max_gap_ms": round(1e3 * max(gaps), 1),
            "healthy_skipped": sum(b[1] - a[1] - 1 for a, b in zip(mine, mine[1:])),
            "status_s": round(status_s, 3), "clients": counts, "refused": st["refused"],
            "send_delay_ms_p99": st["broadcast"]["send_delay_ms_p99"],
            "stalled_dropped": st["broadcast"]["clients_dropped_for_timeout"]
            + st["refused"].get("ws_idle", 0), "duration_s": duration_s}


def test_churn_with_the_default_limits(tmp_path):
    r = churn_benchmark(tmp_path)
    print("\nchurn, default limits:", json.dumps(r))
    # 200 clients from one address: the per-address cap turns most away, the rate limit the rest
    assert r["refused"].get("ws_per_addr", 0) > 0 and r["clients"]["accepted"] > 0
    assert r["healthy_frames"] >= 0.8 * 10 * r["duration_s"]  # the tablet kept streaming
    assert r["status_s"] < 2.0


def test_churn_with_caps_high_enough_to_admit_every_client(tmp_path):
    r = churn_benchmark(tmp_path, limits=ADMIT_ALL)
    print("\nchurn, every client admitted:", json.dumps(r))
    assert r["refused"].get("ws_rate", 0) == 0 and r["refused"].get("ws_per_addr", 0) == 0
    assert r["healthy_frames"] >= 0.5 * 10 * r["duration_s"]
