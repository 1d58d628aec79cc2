#!/usr/bin/env python
"""Fault-injection figures (issue 13, item 4): what a crash, a faulty car bus, a hostile V2I
sender and a connection storm do, measured with the fault suite's own helpers (the tests in
``tests/test_hardening_*.py`` and ``tests/test_server_live.py`` run the same code; this prints
the figures).

- kill -9 mid-drive (``test_hardening_crash.kill_run``): the tick log, the CAN ``.blf`` and the
  Rerun ``.rrd`` read back by their own readers, and the drive time lost in each;
- CAN silence, a stale (repeated) counter, a bad CRC (``test_server_live.fault_response``):
  ticks from the fault to a flagged fallback, how many of them are the frames' DBC timeout,
  what the tablet frame says, whether the car has its own HVAC back;
- CAN fuzz (``canfuzz``): 100,000 random and mutated frames through the stack's link and
  decoder: exceptions (target 0), the frames counted by reason, each frame's outcome checked
  against the one it must get, and that the counts add up to the frames sent;
- V2I (``test_hardening_v2i`` helpers): garbage, datagrams sent and rejections by reason; with
  a key, the replayed, stale, held-back (400 s) and sequence-going-back datagrams refused (%),
  the signed datagrams accepted at 10/s under a junk flood of 5,000/s (%), and the kernel's
  drops counted against the datagrams sent into a small receive buffer;
- the churn benchmark (``test_hardening_churn.churn_benchmark``): 200 clients connecting and
  disconnecting, 2 that never read, one healthy tablet; with caps that admit every client (the
  loop's isolation) and at the default limits (how the per-address cap and the rate limit act);
- slow and greedy clients (``slow``; ``test_hardening_clients.slow_client_figures``) against
  ``ecoheat serve`` itself (a process of its own, default settings, a token): each slow
  scenario (headers or body stalled or trickled, on a fresh or a kept-alive connection, an
  idle kept-alive one) closed against its deadline; 1,000 slow bodies from one address (closed
  at once by the per-address cap or at the deadline; the server's descriptors); 300
  wrong-token POSTs (403 / 429 with Retry-After); websocket ping floods (frames, messages);
  the hand-made bad bodies of ``test_hardening_server.BAD_BODIES`` over real sockets, with and
  without the token: responses >= 500 (target 0).
- bad CLI input (``cli``, issue 29): each bad file or value given to ``ecoheat`` in a process of
  its own (a tick log that is ``/dev/zero``, random bytes, a gzip bomb, out of order or with a
  gap; a bad ``tick_hz`` to ``replay`` and ``serve --replay``; ``--tolerance nan``; a profile with
  negative times or of ``/dev/zero``; a grid of 10^9 seeds, binary, escaping its folder): the exit
  code (target 2), the lines on stderr (target 1), the wall time (target < 2 s; the command's
  start, ``ecoheat --help``, measured alongside: most of it on a loaded 2-core box) and the peak
  RSS (target < 500 MB); and a flipped byte in a gzip tick log (``--flips`` random positions,
  each in a copy of a 120 s trip's log): the drive lost (target <= 1.5 s), for the log in
  members as written now and in one gzip stream as written before.

Usage: ``.venv/bin/python scripts/bench_faults.py [--only kill,can,canfuzz,v2i,churn,slow,cli]
[--churn-seconds 60] [--v2i-flood-seconds 5] [--slow-flood 1000] [--flips 200] [--json]``. The machine's load average is printed with each part: on a
shared 2-core box it moves the timing figures.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import socket
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "server")]

PARTS = ("kill", "can", "canfuzz", "v2i", "churn", "slow", "cli")
TARGETS = {"kill_lost_s": 1.0, "jitter_p99_ms": 20.0, "healthy_gap_ms": 250.0,
           "healthy_skipped": 0, "can_ticks_after_timeout": 2, "canfuzz_exceptions": 0,
           "slow_closed_late": 0, "responses_5xx": 0,
           "v2i_replayed_stale_refused_pct": 100.0, "v2i_signed_under_flood_pct": 99.0,
           "cli_exit": 2, "cli_lines": 1, "cli_s": 2.0, "cli_rss_mb": 500.0,
           "flip_lost_s": 1.5}


def load() -> float:
    return round(os.getloadavg()[0], 2)


def kill_figures() -> dict:
    from tests.test_hardening_crash import kill_run

    runs = []
    for after_s in (0.35, 1.0, 2.1):
        with tempfile.TemporaryDirectory(prefix="ecoheat-kill-") as d:
            r = kill_run(Path(d), after_s=after_s, speedup=10.0)
        runs.append({"killed_after_s": after_s, "reached_s": r["reached_s"],
                     "lost_s": r["lost_s"], "ticklog_error": r["ticklog_error"],
                     "can_frames": r["can_frames"]})
    worst = {k: max(r["lost_s"][k] for r in runs) for k in ("ticklog", "can", "rerun")}
    return {"runs": runs, "worst_lost_s": worst, "load": load()}


def can_figures() -> dict:
    from ecoheat_server.can.codec import STATE_FRAMES, default_db
    from ecoheat_server.can.dbc import frame_specs
    from tests.test_server_live import fault_response

    specs = frame_specs(default_db())
    timeout_ticks = round(min(specs[n].timeout_s for n in STATE_FRAMES) / 0.1)
    out = {}
    for fault in ("silence", "stale_counter", "bad_crc"):
        r = fault_response(fault)
        r["ticks_after_timeout"] = None if r["ticks_to_fallback"] is None \
            else r["ticks_to_fallback"] - timeout_ticks
        out[fault] = r
    return {"faults": out, "frame_timeout_ticks": timeout_ticks, "load": load()}


def v2i_figures(flood_seconds: float = 5.0) -> dict:
    from ecoheat_server.v2i_feed import MAX_DATAGRAMS_PER_POLL, UdpV2IFeed, V2ISender
    from tests.test_hardening_v2i import (_bsm, _frame, _send_all, _spat, flood_run,
                                          kernel_drop_run, replay_stale_run)

    rng = random.Random(13)
    garbage = [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200))) for _ in range(40)]
    bad_values = [_frame([_spat(time_to_change_s=float("nan"))]),
                  _frame([_spat(plan_cycle_s=0.0)]), _frame([_spat(plan_green_s=-1.0)]),
                  _frame(bsms=[_bsm(1, speed_mps=-3.0)]),
                  b'{"t_s": 1e999, "spat": [], "bsms": [], "detectors": []}']
    schema = [b"[]", b"null", b'{"t_s": "x"}', b'{"t_s": 1.0, "spat": [{"x": 1}]}']
    flood = [_frame([_spat()])] * (MAX_DATAGRAMS_PER_POLL + 36)
    sent = {"random_bytes": len(garbage), "bad_values": len(bad_values), "schema": len(schema),
            "flood_in_one_tick": len(flood)}
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    feed = UdpV2IFeed("127.0.0.1:0", max_poll_s=1.0)  # each batch in one poll
    t0 = time.perf_counter()
    polls = []
    try:
        for batch in (garbage[:20], garbage[20:], bad_values + schema, flood):
            _send_all(tx, feed.addr, batch, settle_s=0.05)
            t = time.perf_counter()
            feed.poll(1.0)
            polls.append(round(1e3 * (time.perf_counter() - t), 2))
        plain = feed.stats()
    finally:
        feed.close()
    keyed = UdpV2IFeed("127.0.0.1:0", key="bench-shared-key")
    rsu = V2ISender(keyed.addr, "bench-shared-key")
    wrong = V2ISender(keyed.addr, "wrong")
    try:
        _send_all(tx, keyed.addr, [_frame([_spat()]), wrong.encode(_frame([_spat()]))])
        rsu.send(_frame([_spat()]))
        got = keyed.poll(1.0)
        auth = {"sent": {"unsigned": 1, "wrong_key": 1, "signed": 1},
                "rejected_auth": keyed.stats()["rejected"]["auth"], "accepted": got is not None}
    finally:
        wrong.close()
        rsu.close()
        keyed.close()
        tx.close()
    fresh = replay_stale_run(50)
    kinds = ("replayed", "stale", "held_400_s", "sequence_back")
    refused = sum(sum(fresh[k]["refused"].values()) for k in kinds)
    out = {"sent": sent, "received": plain["received"], "dropped": plain["dropped"],
           "rejected": {k: v for k, v in plain["rejected"].items() if v},
           "poll_ms": polls, "hmac": auth, "freshness": fresh,
           "replayed_stale_refused_pct": round(100.0 * refused
                                               / sum(fresh[k]["sent"] for k in kinds), 2),
           "load_before_flood": load()}
    out["flood"] = flood_run(seconds=flood_seconds)
    out["kernel"] = kernel_drop_run(20_000, rcvbuf=64 * 1024)
    out["wall_s"] = round(time.perf_counter() - t0, 2)
    out["load"] = load()
    return out


FUZZ_KINDS = {  # kind -> (weight, the outcome it must get; None: one of ok/counter/range)
    "random": (50, None), "valid": (20, "ok"), "bad_checksum": (6, "checksum"),
    "stale_counter": (6, "counter"), "counter_jump": (3, "counter"), "wrong_dlc": (8, "dlc"),
    "out_of_range": (7, "range")}


def _out_of_range_spans(cmsg) -> list[tuple[str, list[tuple[float, float]]]]:
    """Per signal of a frame with a stated range: the physical values its raw bits can carry
    beyond that range (what a faulty sender can put on the bus)."""
    out = []
    for sg in cmsg.signals:
        if sg.choices or sg.name in ("Counter", "Checksum"):
            continue
        bits = sg.length - sg.is_signed
        lo, hi = (sg.offset + sg.scale * r for r in (-(1 << bits) if sg.is_signed else 0,
                                                     (1 << bits) - 1))
        spans = [(x, y) for x, y in ((lo, sg.minimum - sg.scale), (sg.maximum + sg.scale, hi))
                 if x <= y]
        if spans:
            out.append((sg.name, spans))
    return out


def canfuzz_figures(frames: int = 100_000, seed: int = 13, per_poll: int = 100) -> dict:
    """``frames`` fuzzed frames through the live stack link (``CanStackLink.poll``: the bus
    drained, every frame in the BLF drive log, then the decoder): random ones (ids of the DBC
    and others, standard and extended, DLC 0-64, random data, some remote or error frames, half
    the 8-byte ones with a good checksum) and mutations of valid frames (one flipped bit, a
    repeated or jumping counter, a wrong DLC, a value outside its signal's range). Every
    frame's outcome is checked against the one it must get (for random frames the checksum is
    judged by the independent bitwise CRC of ``tests/test_can_fuzz``); the counts must add up to
    the frames sent. The bus is python-can's virtual bus echoing its own frames (the link reads
    what the fuzzer sends): what is measured is the stack's code."""
    import collections
    import dataclasses

    import can

    from ecoheat_server.can import CanStackLink
    from ecoheat_server.can.bus import open_bus
    from ecoheat_server.can.canlog import CanLogWriter, read_can_log
    from ecoheat_server.can.codec import (DROP_REASONS, STATE_FRAMES, VehicleStateDecoder,
                                          VehicleStateEncoder, default_db)
    from ecoheat_server.can.dbc import frame_checksum
    from tests.test_can_fuzz import BASE, _ref_crc8

    class Recording(VehicleStateDecoder):  # the link's decoder, with each frame's outcome kept
        outcomes: list[str]

        def feed(self, msg, t_s=None):
            out = super().feed(msg, t_s)
            self.outcomes.append(out)
            return out

    rng = random.Random(seed)
    db = default_db()
    msgs = {n: db.get_message_by_name(n) for n in STATE_FRAMES}
    state_ids = {m.frame_id: n for n, m in msgs.items()}
    ids = sorted(state_ids) + [db.get_message_by_name("EH_HvacCommand").frame_id,
                               0x000, 0x123, 0x555, 0x7FF]
    enc = VehicleStateEncoder(db)
    valid: dict[str, list[bytes]] = {n: [] for n in STATE_FRAMES}  # payloads, counter to set
    bad_value: dict[str, list[bytes]] = {n: [] for n in STATE_FRAMES}
    for _ in range(64):
        st = dataclasses.replace(BASE, speed_mps=rng.uniform(0, 70), cabin_c=rng.uniform(-50, 90),
                                 coolant_c=rng.uniform(-50, 160), soc=rng.uniform(0, 1),
                                 position_m=rng.uniform(0, 5e7), tsp_c=rng.uniform(10, 35))
        for m in enc.encode(st):  # values beyond a signal's range clipped to it: all valid
            name = state_ids[m.arbitration_id]
            valid[name].append(bytes(m.data))
            vals = msgs[name].decode(m.data, decode_choices=False)
            sig, spans = rng.choice(_out_of_range_spans(msgs[name]))
            vals[sig] = rng.uniform(*rng.choice(spans))
            bad_value[name].append(msgs[name].encode(vals, strict=False))
    last_counter: dict[int, int] = {}  # per id: the counter of its last frame past the checksum

    def frame(fid: int, data, **kw) -> can.Message:
        kw.setdefault("dlc", len(data))
        kw.setdefault("is_extended_id", False)
        return can.Message(arbitration_id=fid, data=data, is_fd=len(data) > 8, **kw)

    def random_frame() -> tuple[can.Message, str | None]:
        ext = rng.random() < 0.1
        fid = rng.randrange(1 << 29) if ext else rng.choice(ids + [rng.randrange(0x800)])
        n = 8 if rng.random() < 0.5 else rng.randrange(65)
        data = bytearray(rng.randbytes(n))
        if n == 8 and not ext and rng.random() < 0.5:
            data[7] = frame_checksum(fid, data)
        error, remote = rng.random() < 0.03, rng.random() < 0.05
        m = frame(fid, data, is_extended_id=ext, is_error_frame=error,
                  is_remote_frame=remote and not error)
        if error:
            return m, "not_data"
        if ext or fid not in state_ids:
            return m, "unknown_id"
        if remote:
            return m, "not_data"
        if n != 8:
            return m, "dlc"
        ref = _ref_crc8(bytes([fid & 0xFF, fid >> 8]) + bytes(data[:7]))
        return m, "checksum" if ref != data[7] else None

    def mutated(kind: str) -> tuple[can.Message, str | None, str]:
        name = rng.choice(STATE_FRAMES)
        fid = msgs[name].frame_id
        if kind in ("stale_counter", "counter_jump") and fid not in last_counter:
            kind = "valid"  # nothing to repeat yet
        data = bytearray(rng.choice(bad_value[name] if kind == "out_of_range" else valid[name]))
        step = {"stale_counter": 0, "counter_jump": rng.randrange(4, 16)}.get(kind, 1)
        data[6] = (data[6] & 0x0F) | ((last_counter.get(fid, -1) + step) % 16) << 4
        data[7] = frame_checksum(fid, data)
        if kind == "bad_checksum":
            bit = rng.randrange(64)  # a single-bit error, which a CRC-8 always catches
            data[bit // 8] ^= 1 << (bit % 8)
        elif kind == "wrong_dlc":
            if rng.random() < 0.2:  # eight bytes, and a DLC that says otherwise
                return frame(fid, data, dlc=rng.choice([k for k in range(16) if k != 8])), \
                    "dlc", kind
            n = rng.choice([k for k in range(65) if k != 8])
            data = (data + bytearray(rng.randbytes(64)))[:n]
        return frame(fid, data), FUZZ_KINDS[kind][1], kind

    kinds = list(FUZZ_KINDS)
    weights = [FUZZ_KINDS[k][0] for k in kinds]
    expected: list[tuple[str, str | None]] = []
    exceptions: list[str] = []
    bus = open_bus("virtual", f"canfuzz-{os.getpid()}", receive_own_messages=True)
    with tempfile.TemporaryDirectory(prefix="ecoheat-canfuzz-") as d:
        log_path = Path(d) / "fuzz.blf"
        dec = Recording(db)
        dec.outcomes = []
        link = CanStackLink(bus, log=CanLogWriter(log_path), decoder=dec, db=db, owns_bus=True)
        t0 = time.perf_counter()
        t = 0.0
        try:
            for i, kind in enumerate(rng.choices(kinds, weights, k=frames)):
                msg, want, kind = (*random_frame(), kind) if kind == "random" else mutated(kind)
                fid = msg.arbitration_id
                if want in (None, "ok", "counter", "range") and fid in state_ids \
                        and not msg.is_extended_id:
                    last_counter[fid] = msg.data[6] >> 4  # where the decoder resyncs
                expected.append((kind, want))
                bus.send(msg)
                if (i + 1) % per_poll == 0 or i + 1 == frames:
                    t += 0.01  # 10 ms a poll: every state frame well within its timeout
                    try:
                        link.poll(t)
                    except Exception as exc:  # the figure: must stay 0
                        exceptions.append(f"{type(exc).__name__}: {exc}")
            wall = time.perf_counter() - t0
        finally:
            link.close()
        logged = read_can_log(log_path, strict=False)
        log = {"frames": link.log.count, "errors": link.log.errors,
               "read_back": len(logged.messages), "complete": logged.complete}
    stats = dec.stats
    by_kind: dict = {}
    mismatches = abs(len(expected) - len(dec.outcomes))
    for (kind, want), got in zip(expected, dec.outcomes):
        by_kind.setdefault(kind, collections.Counter())[got] += 1
        mismatches += not (got == want or (want is None and got in ("ok", "counter", "range")))
    counted = stats.accepted + stats.unknown_id + sum(stats.dropped.values())
    return {"frames": frames, "exceptions": len(exceptions), "exception_samples": exceptions[:3],
            "fed": stats.fed, "received": link.link_stats.received, "accepted": stats.accepted,
            "unknown_id": stats.unknown_id,
            "dropped": {r: stats.dropped[r] for r in DROP_REASONS},
            "adds_up": stats.fed == frames == counted == len(dec.outcomes),
            "outcome_mismatches": mismatches, "by_kind": by_kind, "log": log,
            "wall_s": round(wall, 2), "frames_per_s": round(frames / wall), "load": load()}


def churn_figures(seconds: float) -> dict:
    from tests.test_hardening_churn import ADMIT_ALL, churn_benchmark

    out = {}
    for name, limits, dur in (("admit_all", ADMIT_ALL, seconds),
                              ("defaults", None, min(seconds, 20.0))):
        before = load()
        with tempfile.TemporaryDirectory(prefix="ecoheat-churn-") as d:
            r = churn_benchmark(Path(d), duration_s=dur, limits=limits)
        r["load_before"], r["load_after"] = before, load()
        out[name] = r
    return out


def slow_figures(flood: int) -> dict:
    import subprocess
    import urllib.request

    from ecoheat_server.settings import Settings
    from tests.test_hardening_clients import (
        _connect,
        _read_response,
        _request,
        _status,
        slow_client_figures,
    )
    from tests.test_hardening_server import BAD_BODIES

    defaults = Settings()
    token = "bench-token-0123456789abcdef"
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    env = {**os.environ, "ECOHEAT_TOKEN": token,
           "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "server")])}
    with tempfile.TemporaryDirectory(prefix="ecoheat-slow-") as d:
        srv = subprocess.Popen([sys.executable, "-m", "ecoheat_server.commands.serve", "--port",
                                str(port), "--no-start", "--scenario", "default", "--runs-dir", d,
                                "--no-rerun"], env=env, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
        try:
            for _ in range(600):
                try:
                    urllib.request.urlopen(f"http://127.0.0.1:{port}/api/health", timeout=1)
                    break
                except OSError:
                    time.sleep(0.1)
            t0 = time.perf_counter()
            res = slow_client_figures(port, deadline_s=defaults.request_timeout_s,
                                      keep_alive_s=defaults.keep_alive_timeout_s, flood=flood,
                                      server_pid=srv.pid)
            codes: dict = {}
            for i, (name, body) in enumerate(BAD_BODIES.items()):
                for j, auth in enumerate(({"Authorization": f"Bearer {token}"}, {})):
                    s = _connect(port, f"127.0.{1 + j}.{10 + i}")  # a fresh rate bucket each
                    try:
                        s.sendall(_request(port, "POST", "/api/session", body, auth))
                        code = _status(_read_response(s))
                    finally:
                        s.close()
                    codes[code] = codes.get(code, 0) + 1
            res["bad_bodies"] = {"sent": 2 * len(BAD_BODIES), "status": codes,
                                 "responses_5xx": sum(v for k, v in codes.items()
                                                      if k is None or k >= 500)}
            res["wall_s"] = round(time.perf_counter() - t0, 1)
        finally:
            srv.terminate()
            srv.wait(20)
    res["settings"] = {k: getattr(defaults, k) for k in (
        "request_timeout_s", "keep_alive_timeout_s", "max_connections_per_addr",
        "api_requests_per_s", "api_burst", "ws_control_per_s", "max_json_depth")}
    res["load"] = load()
    return res


def _ecoheat(argv: list[str], cwd: Path) -> dict:
    """``ecoheat ARGV`` in a process of its own: exit code, stderr lines, wall s, peak RSS (a
    command still running after 60 s is killed: it accepted what it should have refused)."""
    import subprocess
    import threading

    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "server")])}
    t0 = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-m", "ecoheat_server.cli", *argv], cwd=cwd, env=env,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    timer = threading.Timer(60.0, p.kill)
    timer.start()
    err = p.stderr.read()
    _, status, ru = os.wait4(p.pid, 0)
    timer.cancel()
    p.returncode = os.waitstatus_to_exitcode(status)
    return {"exit": p.returncode, "lines": err.decode(errors="replace").count("\n"),
            "s": round(time.perf_counter() - t0, 2), "rss_mb": round(ru.ru_maxrss / 1024, 1),
            "stderr": err.decode(errors="replace").strip()[:160]}


def _profile_log(d: Path, seconds: int = 120) -> Path:
    """A profile trip's gzip tick log (``simulate``), ``seconds`` long."""
    import contextlib
    import io
    import math

    from ecoheat_server.cli import main

    csv = d / "trip.csv"
    rows = [f"{t},{max(0.0, 12.0 * math.sin(math.pi * t / seconds)):.3f}"
            for t in range(seconds + 1)]
    csv.write_text("t_s,v_mps\n" + "\n".join(rows) + "\n")
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["simulate", "--profile", str(csv), "--out", str(d / "trip"), "--quiet",
                     "--json"]) == 0
    return d / "trip" / "ticks.jsonl.gz"


def _bad_inputs(d: Path, log: Path) -> dict[str, list[str]]:
    """Each bad input: the ``ecoheat`` command line that reads it."""
    import gzip
    import zlib

    lines = gzip.open(log, "rt").read().splitlines()

    def plain(name: str, edit) -> str:
        out = list(lines)
        edit(out)
        (d / name).write_text("\n".join(out) + "\n")
        return str(d / name)

    def header(key, value):
        def edit(out):
            h = json.loads(out[0])
            h[key] = value
            out[0] = json.dumps(h)
        return edit

    def tick(i, path, value):
        def edit(out):
            r = json.loads(out[1 + i])
            r["input"][path] = value
            out[1 + i] = json.dumps(r)
        return edit

    z = zlib.compressobj(9, zlib.DEFLATED, 31)
    (d / "bomb.jsonl.gz").write_bytes(b"".join(z.compress(b"\0" * (1 << 20)) for _ in range(1000))
                                      + z.flush())  # 1 GB of zeros in ~1 MB
    hdr = zlib.compress((lines[0] + "\n").encode(), 1, 31)
    z = zlib.compressobj(9, zlib.DEFLATED, 31)
    (d / "bomb2.jsonl.gz").write_bytes(hdr + b"".join(z.compress(b"\n" * (1 << 20))
                                                      for _ in range(1000)) + z.flush())
    (d / "random.jsonl.gz").write_bytes(b"\x1f\x8b\x08" + random.Random(29).randbytes(1 << 20))
    (d / "neg.csv").write_text("t_s,v_mps\n-5,0\n0,1\n5,0\n")
    (d / "g").mkdir()
    (d / "g" / "seeds.toml").write_text("[axes]\nseed = { start = 0, stop = 1000000000 }\n")
    (d / "g" / "binary.toml").write_bytes(random.Random(3).randbytes(4096))
    (d / "g" / "passwd.toml").write_text(
        '[sweep]\ntrip = "file:../../../../../../etc/passwd"\n[axes]\nseed = [0]\n')
    (d / "g" / "abs.toml").write_text('[sweep]\ntrip = "file:/etc/passwd"\n[axes]\nseed = [0]\n')
    serve = ["--no-rerun", "--no-start", "--runs-dir", str(d / "runs"), "--port", "18429"]
    return {
        "replay /dev/zero": ["replay", "/dev/zero"],
        "replay gzip bomb (1 GB of zeros in 1 MB)": ["replay", str(d / "bomb.jsonl.gz")],
        "replay gzip bomb after a header (1 GB of newlines)": ["replay", str(d / "bomb2.jsonl.gz")],
        "replay random bytes (gzip magic)": ["replay", str(d / "random.jsonl.gz")],
        "replay --tolerance nan": ["replay", str(log), "--tolerance", "nan"],
        "replay a gap in tick numbers": ["replay", plain("gap.jsonl", lambda o: o.__delitem__(
            slice(50, 53)))],
        "replay a negative time": ["replay", plain("neg.jsonl", tick(0, "t_s", -1.0))],
        "replay a time that does not increase": ["replay", plain("back.jsonl", tick(9, "t_s",
                                                                                     0.3))],
        "replay tick_hz 0": ["replay", plain("hz0.jsonl", header("tick_hz", 0))],
        "replay tick_hz abc": ["replay", plain("hzabc.jsonl", header("tick_hz", "abc"))],
        "serve --replay tick_hz 0": ["serve", "--replay", str(d / "hz0.jsonl"), *serve],
        "serve --replay tick_hz abc": ["serve", "--replay", str(d / "hzabc.jsonl"), *serve],
        "serve --replay a negative time": ["serve", "--replay", str(d / "neg.jsonl"), *serve],
        "simulate --profile with a negative time": ["simulate", "--profile", str(d / "neg.csv"),
                                                    "--out", str(d / "o1")],
        "simulate --profile /dev/zero": ["simulate", "--profile", "/dev/zero", "--out",
                                         str(d / "o2")],
        "sweep a grid of 10^9 seeds": ["sweep", str(d / "g" / "seeds.toml"), "--out",
                                       str(d / "o3")],
        "sweep a binary grid": ["sweep", str(d / "g" / "binary.toml"), "--out", str(d / "o4")],
        "sweep file:../../etc/passwd": ["sweep", str(d / "g" / "passwd.toml"), "--out",
                                        str(d / "o5")],
        "sweep file:/etc/passwd": ["sweep", str(d / "g" / "abs.toml"), "--out", str(d / "o6")],
    }


def _old_framing(log: Path, dest: Path) -> Path:
    """The same log as the writer wrote it before: one gzip stream, Z_SYNC_FLUSH every 10 ticks."""
    import gzip
    import io

    lines = gzip.open(log, "rb").read().splitlines(keepends=True)
    raw = io.BytesIO()
    gz = gzip.GzipFile(filename=dest.name, mode="wb", compresslevel=1, fileobj=raw)
    for i, line in enumerate(lines):
        gz.write(line)
        if i % 10 == 0:
            gz.flush()
    gz.close()
    dest.write_bytes(raw.getvalue())
    return dest


def _flip_figures(log: Path, flips: int, seed: int = 29) -> dict:
    """``flips`` random bytes, each flipped in a copy of ``log``: the drive lost (the ticks not
    read, at the log's rate), what the reader says."""
    from ecoheat_core.loop.ticklog import TickLogError, read_ticklog

    good = read_ticklog(log)
    n, hz = len(good.ticks), float(good.header["tick_hz"])
    data = log.read_bytes()
    rng = random.Random(seed)
    lost, refused, named = [], 0, 0
    copy = log.with_name("flipped" + "".join(log.suffixes))
    for _ in range(flips):
        b = bytearray(data)
        b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
        copy.write_bytes(bytes(b))
        try:
            got = read_ticklog(copy)
        except TickLogError:
            refused += 1  # the header's member: nothing to replay without it
            continue
        lost.append((n - len(got.ticks)) / hz)
        named += bool(got.lost or got.error) or len(got.ticks) == n
    lost.sort()
    return {"bytes": len(data), "ticks": n, "flips": flips, "refused_header_hit": refused,
            "lost_s_max": max(lost, default=None), "lost_s_mean": round(sum(lost) / len(lost), 3)
            if lost else None, "lost_s_p50": lost[len(lost) // 2] if lost else None,
            "losses_named": named, "read": len(lost)}


def cli_figures(flips: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="ecoheat-cli-") as td:
        d = Path(td)
        log = _profile_log(d)
        startup = _ecoheat(["--help"], d)
        startup.pop("stderr")
        table = {name: _ecoheat(argv, d) for name, argv in _bad_inputs(d, log).items()}
        flip = {"members": _flip_figures(log, flips),
                "one_stream_before": _flip_figures(_old_framing(log, d / "old.jsonl.gz"), flips)}
    for r in table.values():  # the time past the command's start (imports: most of it here)
        r["past_start_s"] = round(max(0.0, r["s"] - startup["s"]), 2)
    ok = all(r["exit"] == 2 and r["lines"] == 1 and r["s"] < TARGETS["cli_s"]
             and r["rss_mb"] < TARGETS["cli_rss_mb"] for r in table.values())
    return {"startup": startup, "bad_inputs": table, "all_within_targets": ok,
            "all_but_time": all(r["exit"] == 2 and r["lines"] == 1
                                and r["rss_mb"] < TARGETS["cli_rss_mb"] for r in table.values()),
            "worst_s": max(r["s"] for r in table.values()),
            "worst_past_start_s": max(r["past_start_s"] for r in table.values()),
            "worst_rss_mb": max(r["rss_mb"] for r in table.values()), "flip": flip,
            "load": load()}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default=",".join(PARTS),
                    help=f"comma-separated parts ({', '.join(PARTS)})")
    ap.add_argument("--churn-seconds", type=float, default=60.0,
                    help="churn duration with every client admitted (>= 60: the server's "
                         "jitter window then holds the churn only)")
    ap.add_argument("--v2i-flood-seconds", type=float, default=5.0,
                    help="how long the V2I junk flood lasts (1..120 s)")
    ap.add_argument("--slow-flood", type=int, default=1000,
                    help="slow: connections of the one-address flood of slow bodies")
    ap.add_argument("--flips", type=int, default=200,
                    help="cli: random bytes flipped, one at a time, in a gzip tick log")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    parts = [p.strip() for p in args.only.split(",") if p.strip()]
    bad = set(parts) - set(PARTS)
    if bad or not 5 <= args.churn_seconds <= 600:
        ap.error(f"unknown parts {sorted(bad)}" if bad else "--churn-seconds 5..600")
    if not 1 <= args.v2i_flood_seconds <= 120:
        ap.error("--v2i-flood-seconds 1..120")
    res: dict = {"targets": TARGETS}
    for part in parts:
        res[part] = {"kill": kill_figures, "can": can_figures, "canfuzz": canfuzz_figures,
                     "v2i": lambda: v2i_figures(args.v2i_flood_seconds),
                     "churn": lambda: churn_figures(args.churn_seconds),
                     "slow": lambda: slow_figures(args.slow_flood),
                     "cli": lambda: cli_figures(args.flips)}[part]()
        if not args.json:
            print(f"{part} (load {res[part].get('load', load())}):", flush=True)
            print("  " + json.dumps(res[part]), flush=True)
    if args.json:
        print(json.dumps(res))
        return 0
    print("\nsummary")
    if "kill" in res:
        w = res["kill"]["worst_lost_s"]
        print(f"  kill -9: drive lost at most tick log {w['ticklog']} s, CAN {w['can']} s, "
              f"Rerun {w['rerun']} s (target <= 1 s each); every record read by its own reader")
    if "can" in res:
        for f, r in res["can"]["faults"].items():
            print(f"  CAN {f}: flagged fallback {r['ticks_to_fallback']} ticks after the fault "
                  f"({r['ticks_after_timeout']} after the {res['can']['frame_timeout_ticks']}-tick"
                  f" frame timeout), tablet valid={r['tablet_valid']} {r['tablet_reasons']}, "
                  f"car's own HVAC back: {not r['car_override_at_end']}")
    if "canfuzz" in res:
        f = res["canfuzz"]
        print(f"  CAN fuzz: {f['frames']} frames in {f['wall_s']} s, exceptions {f['exceptions']} "
              f"(target 0); accepted {f['accepted']}, unknown id {f['unknown_id']}, dropped "
              f"{f['dropped']}; counts add up to the frames sent: {f['adds_up']}; frames not "
              f"counted under the reason they must get: {f['outcome_mismatches']}; drive log "
              f"{f['log']['read_back']} frames read back, complete: {f['log']['complete']}")
    if "v2i" in res:
        v = res["v2i"]
        print(f"  V2I: sent {v['sent']}, received {v['received']}, dropped {v['dropped']}, "
              f"rejected {v['rejected']}, poll ms {v['poll_ms']}; HMAC: {v['hmac']}")
        fr, fl, kd = v["freshness"], v["flood"], v["kernel"]
        print("  V2I replayed / stale refused: " + ", ".join(
            f"{k} {fr[k]['refused_pct']} % of {fr[k]['sent']}" for k in
            ("replayed", "stale", "held_400_s", "sequence_back"))
            + f"; together {v['replayed_stale_refused_pct']} % (target 100 %); the sender's "
              f"next datagram accepted: {fr['next_accepted']}")
        print(f"  V2I signed under a junk flood ({fl['junk_sent']} junk in {fl['seconds']} s, "
              f"{fl['junk_per_s']:g}/s): {fl['signed_accepted']} of {fl['signed_sent']} "
              f"accepted, {fl['signed_accepted_pct']} % (target >= 99 %); junk refused "
              f"{fl['rejected']}; kernel drops {fl['kernel_drops']} (receive buffer "
              f"{fl['rcvbuf_bytes']} B); poll p50/max {fl['poll_ms_p50']}/{fl['poll_ms_max']} ms, "
              f"{fl['polls_cut']} of {fl['polls']} polls cut by the time bound")
        print(f"  V2I kernel drops: {kd['sent']} datagrams into a {kd['rcvbuf_bytes']} B buffer: "
              f"{kd['read']} read, {kd['kernel_drops']} counted as dropped by the kernel, "
              f"{kd['counted']} of {kd['sent']} accounted for")
    if "cli" in res:
        c = res["cli"]
        st = c["startup"]
        print(f"  bad CLI input (targets: exit 2, 1 line, < {TARGETS['cli_s']} s, "
              f"< {TARGETS['cli_rss_mb']:.0f} MB; the command's start alone, ecoheat --help: "
              f"{st['s']} s, {st['rss_mb']} MB):")
        for name, r in c["bad_inputs"].items():
            print(f"    {name:52s} exit {r['exit']}  lines {r['lines']}  {r['s']:5.2f} s "
                  f"({r['past_start_s']:4.2f} past the start)  {r['rss_mb']:6.1f} MB  | "
                  f"{r['stderr'][16:100]}")
        print(f"    all within the targets: {c['all_within_targets']}; exit, lines and RSS: "
              f"{c['all_but_time']} (worst {c['worst_s']} s, {c['worst_past_start_s']} s past "
              f"the start, {c['worst_rss_mb']} MB)")
        for name, f in c["flip"].items():
            print(f"  flipped byte, {name} ({f['bytes']} bytes, {f['ticks']} ticks, {f['flips']} "
                  f"flips): drive lost max {f['lost_s_max']} s, mean {f['lost_s_mean']} s, "
                  f"median {f['lost_s_p50']} s (target <= {TARGETS['flip_lost_s']} s); "
                  f"refused (the header hit) {f['refused_header_hit']}; losses named "
                  f"{f['losses_named']} of {f['read']}")
    if "churn" in res:
        for name, r in res["churn"].items():
            print(f"  churn {name} ({r['duration_s']} s, load {r['load_before']}->"
                  f"{r['load_after']}): jitter p50/p99/max {r['jitter_ms_p50']}/"
                  f"{r['jitter_ms_p99']}/{r['jitter_ms_max']} ms, overruns {r['overruns']}; "
                  f"healthy tablet {r['healthy_frames']} frames, largest gap "
                  f"{r['healthy_max_gap_ms']} ms, skipped {r['healthy_skipped']}; clients "
                  f"{r['clients']}; refused {r['refused']}")
    if "slow" in res:
        r = res["slow"]
        late = [n for n, f in r["slow"].items() if not f["within"]]
        print("  slow clients (" + ", ".join(f"{k} {v}" for k, v in r["settings"].items()) + "):")
        for name, f in r["slow"].items():
            print(f"    {name}: closed after {f['closed_after_s']} s (deadline {f['deadline_s']} "
                  f"s), response {f['response']}")
        print(f"    closed late or never: {len(late)} {late} (target 0)")
        f = r["flood"]
        print(f"    {f['connections']} slow bodies from one address: {f['closed_at_once']} closed "
              f"at once ({f['of_which_429_seen']}"
              f" with their 429), {f['closed_at_deadline']} at the deadline, {f['closed_late']} "
              f"late, {f['still_open']} open; the last after {f['last_closed_after_s']} s; server "
              f"descriptors {f['server_fds_before']} before, at most {f['server_fds_max']} (for "
              f"an instant), {f['server_fds_after_1s']} held 1 s in")
        q = r["rate"]
        print(f"    {q['requests']} wrong-token POSTs in {q['wall_s']} s: {q['status']}; 429 with "
              f"Retry-After {q['429_with_retry_after']}, security headers "
              f"{q['with_security_headers']}")
        for k in ("ping_frames", "ping_messages"):
            p = r[k]
            print(f"    websocket ping {p['kind']} flood: closed {p['close_code']} "
                  f"({p['close_reason']}) after {p['sent']} sent, {p['closed_after_s']} s")
        b = r["bad_bodies"]
        print(f"    hand-made bad bodies: {b['sent']} sent, status {b['status']}, responses >= "
              f"500: {b['responses_5xx']} (target 0)")
        print(f"    refused counters: {r['refused']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
