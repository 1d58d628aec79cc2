"""Benchmark of the CAN path: decode frames/s (target >= 10,000/s), encode frames/s and a full
sim tick over the virtual bus (car publish -> stack poll -> command -> car poll).

    PYTHONPATH=$PWD:$PWD/server python scripts/bench_can.py [--ticks 6000] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import tempfile
import time
from pathlib import Path

from ecoheat_core.types import HvacCommand, VehicleState
from ecoheat_server.can.bus import CanSimBridge, CanStackLink, CanVehicleLink
from ecoheat_server.can.canlog import replay_can_log
from ecoheat_server.can.codec import VehicleStateDecoder, VehicleStateEncoder

DECODE_TARGET_FPS = 10_000


def _state(t: float) -> VehicleState:
    return VehicleState(t_s=t, speed_mps=10 + 5 * math.sin(0.05 * t), engine_speed_rpm=1200 + 300 * math.sin(t),
                        engine_on=int(t) % 20 < 12, maf_gps=6.0, lambda_ratio=1.0, coolant_c=70 + 0.01 * t,
                        cabin_c=15 + 0.01 * t, t_ain_c=45.0, ambient_c=-5.0, soc=0.6, tsp_c=22.0, w_bl_pct=40.0,
                        position_m=8.0 * t)


def bench(ticks: int, repeats: int = 3) -> dict:
    enc = VehicleStateEncoder()
    t0 = time.perf_counter()
    frames = [m for k in range(ticks) for m in enc.encode(_state(0.1 * k))]
    enc_s = time.perf_counter() - t0
    decode_fps = []
    for _ in range(repeats):
        dec = VehicleStateDecoder()
        t0 = time.perf_counter()
        for m in frames:
            dec.feed(m)
        decode_fps.append(len(frames) / (time.perf_counter() - t0))
        assert dec.stats.accepted == len(frames), dec.stats  # every frame really decoded
    snap_t0 = time.perf_counter()
    for k in range(ticks):
        dec.snapshot(0.1 * k)
    snap_us = (time.perf_counter() - snap_t0) / ticks * 1e6

    # full sim tick over a virtual bus
    car = CanVehicleLink.open("virtual", "bench")
    stack = CanStackLink.open("virtual", "bench")
    tick_us = []
    try:
        for k in range(min(ticks, 3000)):
            t = 0.1 * k
            t1 = time.perf_counter()
            ov = car.poll(t)
            car.publish(_state(t))
            snap = stack.poll(t)
            stack.send_command(HvacCommand(t_s=t, tsp_c=21.0, w_bl_pct=50.0), t)
            tick_us.append((time.perf_counter() - t1) * 1e6)
        assert snap.state.valid and ov.active
    finally:
        car.close()
        stack.close()
    tick_us.sort()
    best = max(decode_fps)
    replay = bench_replay(600.0)
    return {
        "frames": len(frames),
        "decode_frames_per_s": round(best),
        "decode_frames_per_s_median": round(statistics.median(decode_fps)),
        "decode_us_per_frame": round(1e6 / best, 2),
        "decode_target_frames_per_s": DECODE_TARGET_FPS,
        "decode_meets_target": best >= DECODE_TARGET_FPS,
        "encode_frames_per_s": round(len(frames) / enc_s),
        "snapshot_us": round(snap_us, 2),
        "sim_tick_over_virtual_bus_us_median": round(tick_us[len(tick_us) // 2], 1),
        "sim_tick_over_virtual_bus_us_p99": round(tick_us[int(0.99 * len(tick_us))], 1),
        **replay,
        "python": platform.python_version(),
    }


def bench_replay(drive_s: float) -> dict:
    """Record a drive over the sim bridge to BLF, then time replay_can_log (10 Hz ticks)."""
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "drive.blf"
        n = int(round(drive_s / 0.1))
        t0 = time.perf_counter()
        with CanSimBridge(log=path) as br:
            for k in range(n):
                t = 0.1 * k
                br.car_override(t)
                br.exchange(_state(t))
                br.send_command(HvacCommand(t_s=t, tsp_c=21.0, w_bl_pct=50.0), t)
        record_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        rep = replay_can_log(path, tick_s=0.1)
        replay_s = time.perf_counter() - t0
        assert rep.error is None and len(rep.states) == n
        return {"replay_drive_s": drive_s, "replay_log_frames": rep.state_stats["fed"] + rep.command_stats["fed"],
                "replay_log_bytes": path.stat().st_size, "record_drive_s_wall": round(record_s, 3),
                "replay_s_wall": round(replay_s, 3)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=6000, help="10 Hz ticks of frames to generate (6 frames each)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    r = bench(args.ticks)
    if args.json:
        print(json.dumps(r, indent=2))
    else:
        print(f"decode: {r['decode_frames_per_s']:,} frames/s ({r['decode_us_per_frame']} us/frame, "
              f"target {DECODE_TARGET_FPS:,}: {'met' if r['decode_meets_target'] else 'NOT met'}) over {r['frames']:,} frames")
        print(f"encode: {r['encode_frames_per_s']:,} frames/s; snapshot: {r['snapshot_us']} us")
        print(f"sim tick over the virtual bus (car poll+publish, stack poll+command): "
              f"median {r['sim_tick_over_virtual_bus_us_median']} us, p99 {r['sim_tick_over_virtual_bus_us_p99']} us")
        print(f"CAN log replay of a {r['replay_drive_s']:.0f} s drive ({r['replay_log_frames']:,} frames, "
              f"{r['replay_log_bytes'] / 1e3:.0f} kB BLF): {r['replay_s_wall']} s (recording it: {r['record_drive_s_wall']} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
