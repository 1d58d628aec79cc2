"""Benchmark of the Rerun record: logging cost per 10 Hz tick (all trace columns every tick,
MPC internals and the preview at 1 Hz) to an .rrd, against a typical tick of 100 us - 1 ms.
Target: logging < 10 % of a tick. Also times the unbatched per-call ``rr.log`` path for context.

    PYTHONPATH=$PWD:$PWD/server python scripts/bench_rerun.py [--seconds 600] [--flush-every 100] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from pathlib import Path

import numpy as np
import rerun as rr

from ecoheat_core.types import SpeedPreview
from ecoheat_server.rerun_log import ENTITIES, TIMELINE, RerunRecorder

TICK_S = 0.1
TYPICAL_TICK_US = (100.0, 1000.0)
TARGET_FRACTION = 0.10


def _row(k: int) -> dict:
    t = k * TICK_S
    row = {"t_s": t, "v_mps": 10 + 3 * math.sin(0.05 * t), "v_target_mps": 11.0, "engine_on": k % 50 < 30,
           "heat_forced": False, "engine_speed_rpm": 1500.0, "fuel_rate_gps": 0.8, "soc": 0.6, "coolant_c": 80.0,
           "cabin_c": 18.0, "t_ain_c": 45.0, "tsp_c": 22.0, "w_bl_pct": 40.0, "m_bl_kgps": 0.06,
           "p_dahp_w": 2500.0, "ambient_c": -5.0}
    if k % 10 == 0:
        row.update(beta=0.4, p_dahp_targ_w=2400.0, p_dahp_pred_w=2450.0, solve_ms=2.1, fallback=False)
    return row


def bench_recorder(ticks: int, flush_every: int | None, out: Path, preview_bar_every: int | None = None) -> dict:
    preview = SpeedPreview(t0_s=0.0, dt_s=1.0, v_mps=tuple(float(v) for v in np.linspace(10, 0, 30)), strategy="stop")
    per_call = []
    t_all = time.perf_counter()
    kw = {} if preview_bar_every is None else {"preview_bar_every": preview_bar_every}
    rec = RerunRecorder(out, flush_every=flush_every, **kw)
    t_open = time.perf_counter() - t_all
    rows = [_row(k) for k in range(ticks)]  # built outside the timed loop
    cpu0 = time.process_time()
    t_loop = time.perf_counter()
    for k, row in enumerate(rows):
        t1 = time.perf_counter()
        rec.log_row(row["t_s"], row)
        if k % 10 == 0:
            rec.log_preview(row["t_s"], preview)
        per_call.append((time.perf_counter() - t1) * 1e6)
    loop_s = time.perf_counter() - t_loop
    t_close = time.perf_counter()
    rec.close()
    close_s = time.perf_counter() - t_close
    cpu_s = time.process_time() - cpu0  # all threads of this process, incl. rerun's encoder
    per_call.sort()
    mean_us = (loop_s + close_s) / ticks * 1e6  # amortised: includes every flush and the close
    return {
        "ticks": ticks,
        "flush_every": rec.flush_every,
        "preview_bar_every": rec.preview_bar_every,
        "open_ms": round(t_open * 1e3, 2),
        "mean_us_per_tick": round(mean_us, 2),
        "cpu_us_per_tick": round(cpu_s / ticks * 1e6, 2),
        "median_us_log_call": round(per_call[len(per_call) // 2], 2),
        "p99_us_log_call": round(per_call[int(0.99 * len(per_call))], 2),
        "max_us_log_call": round(per_call[-1], 1),
        "close_ms": round(close_s * 1e3, 2),
        "rrd_bytes": out.stat().st_size,
        "fraction_of_tick": {f"{int(t)}us": round(mean_us / t, 4) for t in TYPICAL_TICK_US},
        "meets_target_at_1ms_tick": mean_us / 1000.0 < TARGET_FRACTION,
        "meets_target_at_100us_tick": mean_us / 100.0 < TARGET_FRACTION,
    }


def bench_unbatched(ticks: int, out: Path) -> float:
    """Per-value rr.log with set_time each tick (what batching avoids), us per tick."""
    rec = rr.RecordingStream("ecoheat-bench")
    rec.save(str(out))
    t0 = time.perf_counter()
    for k in range(ticks):
        row = _row(k)
        rec.set_time(TIMELINE, duration=row["t_s"])
        for key, v in row.items():
            if key in ENTITIES:
                rec.log(ENTITIES[key].path, rr.Scalars(float(v)))
    rec.flush()
    rec.disconnect()
    return (time.perf_counter() - t0) / ticks * 1e6


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0, help="drive length in simulated seconds (10 Hz)")
    ap.add_argument("--flush-every", type=int, default=None, help="rows per batch (default: the recorder's file default)")
    ap.add_argument("--preview-bar-every", type=int, default=None, help="bar-chart snapshot every n previews (default: the recorder's)")
    ap.add_argument("--repeats", type=int, default=3, help="runs; the median run is reported (the machine is shared)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    ticks = int(round(args.seconds / TICK_S))
    with tempfile.TemporaryDirectory() as d:
        runs = [bench_recorder(ticks, args.flush_every, Path(d) / f"bench{i}.rrd", args.preview_bar_every)
                for i in range(args.repeats)]
        runs.sort(key=lambda x: x["mean_us_per_tick"])
        r = runs[len(runs) // 2]
        r["mean_us_per_tick_all_runs"] = [x["mean_us_per_tick"] for x in runs]
        r["unbatched_rr_log_us_per_tick"] = round(bench_unbatched(min(ticks, 2000), Path(d) / "unbatched.rrd"), 1)
    if args.json:
        print(json.dumps(r, indent=2))
    else:
        print(f"Rerun recorder, {ticks} ticks ({args.seconds:.0f} s at 10 Hz), flush every {r['flush_every']}, "
              f"preview (1 Hz) bar chart every {r['preview_bar_every']}; median of {args.repeats} runs {r['mean_us_per_tick_all_runs']}:")
        print(f"  mean {r['mean_us_per_tick']} us/tick (amortised incl. flushes and close); "
              f"log call median {r['median_us_log_call']} us, p99 {r['p99_us_log_call']} us, max {r['max_us_log_call']} us")
        fr = r["fraction_of_tick"]
        print(f"  = {100 * fr['100us']:.1f} % of a 100 us tick, {100 * fr['1000us']:.2f} % of a 1 ms tick "
              f"(target < {100 * TARGET_FRACTION:.0f} %)")
        print(f"  process CPU (all threads, incl. rerun's background encoding): {r['cpu_us_per_tick']} us/tick")
        print(f"  close {r['close_ms']} ms, .rrd {r['rrd_bytes'] / 1e6:.2f} MB; "
              f"unbatched rr.log: {r['unbatched_rr_log_us_per_tick']} us/tick")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
