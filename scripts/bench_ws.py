#!/usr/bin/env python
"""Websocket fan-out benchmark: N tablet clients on loopback + one deliberately stalled client.

Starts ``ecoheat serve`` (sim mode, real time) in a subprocess on a free port, connects N clients
(default 50) that read every frame and one raw client that completes the handshake with a tiny
receive buffer and then never reads. Measures for ``--seconds`` (after a warm-up):
- tick-loop jitter (wake-up lateness of the tick thread, from the server's /api/status), p50/p99/max;
- frame latency tick -> client (client receive time - ``tick_unix_s`` of the frame), p50/p99/max;
- frames per client and sequence gaps (frames a healthy client lost);
- whether the stalled client was dropped by the send timeout;
- CPU use of the server process and of this client process (% of one core).
Targets (issue 5): jitter p99 < 20 ms, latency p99 < 50 ms. Stops by itself: the whole run is
bounded by ``--seconds + 30 s``. Usage: ``python scripts/bench_ws.py [--clients 50] [--json]``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import os
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
JITTER_TARGET_MS = 20.0
LATENCY_TARGET_MS = 50.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cpu_s(pid: int) -> float:
    """utime + stime of a process, s (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def get_json(url: str) -> dict:
    return json.loads(urllib.request.urlopen(url, timeout=5).read())


def pct(xs: list[float], q: float) -> float | None:
    if not xs:
        return None
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, int(round(q * len(s))) - 1))]


class Client:
    def __init__(self) -> None:
        self.latency_s: list[float] = []
        self.frames = 0
        self.gaps = 0  # frames skipped between two received ones
        self.last_seq: int | None = None
        self.error: str | None = None


async def run_client(url: str, c: Client, measuring: asyncio.Event, stop: asyncio.Event) -> None:
    import websockets

    try:
        async with websockets.connect(url, max_size=2**20, ping_interval=None) as ws:
            while not stop.is_set():
                try:
                    msg = await asyncio.wait_for(ws.recv(), 1.0)
                except asyncio.TimeoutError:
                    continue
                now = time.time()
                f = json.loads(msg)
                if measuring.is_set():
                    c.latency_s.append(now - f["tick_unix_s"])
                    c.frames += 1
                    if c.last_seq is not None and f["seq"] > c.last_seq + 1:
                        c.gaps += f["seq"] - c.last_seq - 1
                c.last_seq = f["seq"]
    except Exception as exc:  # report, never hang
        c.error = f"{type(exc).__name__}: {exc}"


def client_worker(url: str, n: int, warmup_s: float, seconds: float, q) -> None:
    """A process of ``n`` clients (so that client-side parsing of 50 streams in one Python thread
    does not dominate the measured latency). Puts (latencies, frames, gaps, errors) on ``q``."""

    async def main():
        clients = [Client() for _ in range(n)]
        measuring, stop = asyncio.Event(), asyncio.Event()
        tasks = [asyncio.create_task(run_client(url, c, measuring, stop)) for c in clients]
        await asyncio.sleep(warmup_s)
        measuring.set()
        t0 = time.process_time()
        await asyncio.sleep(seconds)
        cpu = time.process_time() - t0
        measuring.clear()
        stop.set()
        await asyncio.wait(tasks, timeout=5)
        return clients, cpu

    clients, cpu = asyncio.run(main())
    q.put(([x for c in clients for x in c.latency_s], [c.frames for c in clients],
           sum(c.gaps for c in clients), [c.error for c in clients if c.error], cpu))


def stalled_client(host: str, port: int) -> socket.socket:
    """Handshake, then never read: a tablet whose TCP window closes (tiny receive buffer)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)  # before connect: small window
    s.connect((host, port))
    s.sendall((f"GET /ws/advisory HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
               "Connection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
               "Sec-WebSocket-Version: 13\r\n\r\n").encode())
    s.settimeout(5)
    head = b""
    while b"\r\n\r\n" not in head:
        head += s.recv(1)  # byte by byte: read the 101 response and nothing more
    if b" 101 " not in head.split(b"\r\n", 1)[0]:
        raise RuntimeError(f"stalled client handshake failed: {head[:80]!r}")
    return s


async def bench(args) -> dict:
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    runs = tempfile.mkdtemp(prefix="ecoheat-bench-")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(ROOT), str(ROOT / "server"), os.environ.get("PYTHONPATH", "")])}
    env.pop("ECOHEAT_TOKEN", None)
    proc = subprocess.Popen([sys.executable, "-m", "ecoheat_server.commands.serve", "--port",
                             str(port), "--runs-dir", runs], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        for _ in range(100):
            try:
                get_json(base + "/api/health")
                break
            except OSError:
                if proc.poll() is not None:
                    raise RuntimeError(f"server exited: {proc.stderr.read()}")
                await asyncio.sleep(0.1)
        url = f"ws://127.0.0.1:{port}/ws/advisory"
        ctx = mp.get_context("spawn")
        q = ctx.Queue()
        sizes = [args.clients // args.procs + (i < args.clients % args.procs)
                 for i in range(args.procs)]
        workers = [ctx.Process(target=client_worker, args=(url, n, args.warmup, args.seconds, q),
                               daemon=True) for n in sizes if n]
        for w in workers:
            w.start()
        stalled = stalled_client("127.0.0.1", port) if not args.no_stall else None
        await asyncio.sleep(args.warmup + 1.0)  # workers spawn (~1 s) then warm up themselves
        t0, srv0 = time.perf_counter(), cpu_s(proc.pid)
        await asyncio.sleep(args.seconds / 2)
        mid = await asyncio.to_thread(get_json, base + "/api/status")
        await asyncio.sleep(args.seconds - (time.perf_counter() - t0))
        wall = time.perf_counter() - t0
        srv_cpu = cpu_s(proc.pid) - srv0
        status = get_json(base + "/api/status")
        results = [await asyncio.to_thread(q.get, True, args.seconds + 30) for _ in workers]
        for w in workers:
            w.join(5)
        if stalled is not None:
            stalled.close()
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
    lat = [x for r in results for x in r[0]]
    frames = [f for r in results for f in r[1]]
    me_cpu = sum(r[4] for r in results)
    run = status["run"]
    ms = lambda x: None if x is None else round(1e3 * x, 2)  # noqa: E731
    return {
        "clients": args.clients, "stalled_client": not args.no_stall, "seconds": round(wall, 2),
        "tick_jitter_ms": {"p50": run["jitter_ms_p50"], "p99": run["jitter_ms_p99"],
                           "max": run["jitter_ms_max"], "overruns": run["overruns"],
                           "window_ticks": min(run["ticks"], 600)},
        "stack_step_ms_p99": run["step_ms_p99"],
        "server_send_delay_ms": {"p50": status["broadcast"]["send_delay_ms_p50"],
                                 "p99": status["broadcast"]["send_delay_ms_p99"]},
        "latency_ms": {"p50": ms(pct(lat, 0.50)), "p99": ms(pct(lat, 0.99)),
                       "max": ms(max(lat) if lat else None), "samples": len(lat)},
        "frames_per_client": {"min": min(frames), "max": max(frames),
                              "expected": round(wall * 10)},
        "frames_lost_by_healthy_clients": sum(r[2] for r in results),
        "client_errors": [e for r in results for e in r[3]][:3],
        "client_processes": len(workers),
        "stalled_dropped": status["broadcast"]["clients_dropped_for_timeout"] >= 1,
        "clients_mid_run": mid["clients"],
        "cpu_pct_of_one_core": {"server": round(100 * srv_cpu / wall, 1),
                                "bench_clients": round(100 * me_cpu / wall, 1)},
        "targets": {"jitter_p99_ms": JITTER_TARGET_MS, "latency_p99_ms": LATENCY_TARGET_MS},
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--seconds", type=float, default=20.0, help="measured duration")
    ap.add_argument("--warmup", type=float, default=3.0)
    ap.add_argument("--procs", type=int, default=2, help="client processes (spread the clients)")
    ap.add_argument("--no-stall", action="store_true", help="leave out the stalled client")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if not (1 <= args.clients <= 500 and 0 < args.seconds <= 300 and 1 <= args.procs <= 16):
        ap.error("--clients 1..500, --seconds (0, 300], --procs 1..16")
    try:
        res = asyncio.run(asyncio.wait_for(bench(args), args.seconds + args.warmup + 30))
    except asyncio.TimeoutError:
        print("bench: did not finish in the bounded time", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(res))
        return 0
    j, lt = res["tick_jitter_ms"], res["latency_ms"]
    print(f"{res['clients']} clients in {res['client_processes']} processes + "
          f"{'1 stalled' if res['stalled_client'] else 'no stalled'} client, "
          f"{res['seconds']} s measured")
    print(f"tick jitter  p50 {j['p50']} ms  p99 {j['p99']} ms  max {j['max']} ms  "
          f"(target p99 < {JITTER_TARGET_MS} ms, overruns {j['overruns']})")
    print(f"latency      p50 {lt['p50']} ms  p99 {lt['p99']} ms  max {lt['max']} ms  "
          f"(target p99 < {LATENCY_TARGET_MS} ms, {lt['samples']} frames)")
    sd = res["server_send_delay_ms"]
    print(f"server side  fan-out -> send done p50 {sd['p50']} ms  p99 {sd['p99']} ms "
          f"(event loop share of the latency)")
    fr = res["frames_per_client"]
    print(f"frames/client min {fr['min']} max {fr['max']} (expected ~{fr['expected']}), "
          f"lost by healthy clients {res['frames_lost_by_healthy_clients']}")
    print(f"stalled client dropped by send timeout: {res['stalled_dropped']}; "
          f"clients connected mid-run {res['clients_mid_run']}")
    cpu = res["cpu_pct_of_one_core"]
    print(f"CPU  server {cpu['server']} %  bench clients {cpu['bench_clients']} % (of one core)")
    if res["client_errors"]:
        print(f"client errors: {res['client_errors']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
