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
- V2I garbage (``test_hardening_v2i`` helpers): datagrams sent, rejections by reason;
- the churn benchmark (``test_hardening_churn.churn_benchmark``): 200 clients connecting and
  disconnecting, 2 that never read, one healthy tablet; with caps that admit every client (the
  loop's isolation) and at the default limits (how the per-address cap and the rate limit act).

Usage: ``.venv/bin/python scripts/bench_faults.py [--only kill,can,v2i,churn]
[--churn-seconds 60] [--json]``. The machine's load average is printed with each part: on a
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

PARTS = ("kill", "can", "v2i", "churn")
TARGETS = {"kill_lost_s": 1.0, "jitter_p99_ms": 20.0, "healthy_gap_ms": 250.0,
           "healthy_skipped": 0, "can_ticks_after_timeout": 2}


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


def v2i_figures() -> dict:
    from ecoheat_server.v2i_feed import MAX_DATAGRAMS_PER_POLL, UdpV2IFeed, sign
    from tests.test_hardening_v2i import _bsm, _frame, _send_all, _spat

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
    feed = UdpV2IFeed("127.0.0.1:0")
    feed.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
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
    try:
        good = sign(_frame([_spat()]), b"bench-shared-key")
        _send_all(tx, keyed.addr, [_frame([_spat()]), sign(_frame([_spat()]), b"wrong"), good])
        got = keyed.poll(1.0)
        auth = {"sent": {"unsigned": 1, "wrong_key": 1, "signed": 1},
                "rejected_auth": keyed.stats()["rejected"]["auth"], "accepted": got is not None}
    finally:
        keyed.close()
        tx.close()
    return {"sent": sent, "received": plain["received"], "dropped": plain["dropped"],
            "rejected": {k: v for k, v in plain["rejected"].items() if v},
            "poll_ms": polls, "hmac": auth, "wall_s": round(time.perf_counter() - t0, 2),
            "load": load()}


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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default=",".join(PARTS),
                    help=f"comma-separated parts ({', '.join(PARTS)})")
    ap.add_argument("--churn-seconds", type=float, default=60.0,
                    help="churn duration with every client admitted (>= 60: the server's "
                         "jitter window then holds the churn only)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    parts = [p.strip() for p in args.only.split(",") if p.strip()]
    bad = set(parts) - set(PARTS)
    if bad or not 5 <= args.churn_seconds <= 600:
        ap.error(f"unknown parts {sorted(bad)}" if bad else "--churn-seconds 5..600")
    res: dict = {"targets": TARGETS}
    for part in parts:
        res[part] = {"kill": kill_figures, "can": can_figures, "v2i": v2i_figures,
                     "churn": lambda: churn_figures(args.churn_seconds)}[part]()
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
    if "v2i" in res:
        v = res["v2i"]
        print(f"  V2I: sent {v['sent']}, received {v['received']}, dropped {v['dropped']}, "
              f"rejected {v['rejected']}, poll ms {v['poll_ms']}; HMAC: {v['hmac']}")
    if "churn" in res:
        for name, r in res["churn"].items():
            print(f"  churn {name} ({r['duration_s']} s, load {r['load_before']}->"
                  f"{r['load_after']}): jitter p50/p99/max {r['jitter_ms_p50']}/"
                  f"{r['jitter_ms_p99']}/{r['jitter_ms_max']} ms, overruns {r['overruns']}; "
                  f"healthy tablet {r['healthy_frames']} frames, largest gap "
                  f"{r['healthy_max_gap_ms']} ms, skipped {r['healthy_skipped']}; clients "
                  f"{r['clients']}; refused {r['refused']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
