"""``ecoheat simulate``: one trip through the plant, with a summary, JSON and trace files."""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path

import numpy as np

from ecoheat_core.heating.registry import HEATING_MODES
from ecoheat_core.params import ParamError
from ecoheat_core.profiles import ProfileError, default_profile, read_profile, write_profile
from ecoheat_core.sim import TRACE_COLUMNS, SimResult, simulate_profile
from ecoheat_server.errors import CliError

SUMMARY_ORDER = ("fuel_g", "fuel_mj", "e_eq_mj", "soc_start", "soc_end", "e_dahe_mj", "engine_on_s",
                 "heat_forced_engine_on_s", "heat_forced_periods", "distance_m", "duration_s", "l_per_100km",
                 "speed_error_mean_abs_mph", "speed_error_std_mph", "stops", "coolant_c_min", "cabin_c_mean")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="simulate one trip (profile file, built-in trip or corridor drive)",
                       description="Simulate one trip of the Prius: a target profile followed by the driver model.")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--profile", type=Path, help="CSV with header t_s,v_mps (target speed)")
    src.add_argument("--driving", choices=("eco", "normal"), help="a SUMO corridor trip (eco planner or human driver)")
    p.add_argument("--heating", choices=HEATING_MODES, default="constant")
    p.add_argument("--ambient-c", type=float, default=-8.0, help="ambient temperature, C (default -8)")
    p.add_argument("--seed", type=int, default=0, help="driver (and traffic) seed")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--out", type=Path, help="write trace.csv, summary.json and profile.csv here")
    p.set_defaults(func=run)


def corridor_profile(driving: str, seed: int) -> tuple[np.ndarray, np.ndarray, dict]:
    try:
        from ecoheat_core.experiments.eco_driving import corridor_trip
    except ImportError as exc:
        raise CliError(f"--driving needs the SUMO corridor (ecoheat_core.traffic): {exc}") from None
    trip = corridor_trip(driving, seed)
    return np.asarray(trip.t_s, float), np.asarray(trip.v_mps, float), {
        "travel_time_s": float(trip.travel_time_s), "corridor_stops": int(trip.stops)}


def trace_states(trace: dict, ambient_c: float):
    """The ``VehicleState`` a car would have reported at each trace sample."""
    from ecoheat_core.types import VehicleState

    for i in range(len(trace["t_s"])):
        yield VehicleState(
            t_s=float(trace["t_s"][i]), speed_mps=float(trace["v_mps"][i]),
            engine_speed_rpm=float(trace["engine_speed_rpm"][i]), engine_on=bool(trace["engine_on"][i]),
            maf_gps=float(trace["maf_gps"][i]), lambda_ratio=float(trace["lambda_ratio"][i]),
            coolant_c=float(trace["coolant_c"][i]), cabin_c=float(trace["cabin_c"][i]),
            t_ain_c=float(trace["t_ain_c"][i]), ambient_c=ambient_c, soc=float(trace["soc"][i]),
            tsp_c=float(trace["tsp_c"][i]), w_bl_pct=float(trace["w_bl_pct"][i]),
            position_m=float(trace["position_m"][i]))


def write_can_log(path: Path, trace: dict, ambient_c: float) -> int:
    """The drive as the car's bus would have carried it (vehicle frames every 0.1 s, the HVAC
    command in force every 1 s), written with the project's DBC. Returns the frame count."""
    from ecoheat_core.types import HvacCommand
    from ecoheat_server.can import CanLogWriter, encode_hvac_command, encode_vehicle_state

    with CanLogWriter(path) as w:
        for k, state in enumerate(trace_states(trace, ambient_c)):
            for msg in encode_vehicle_state(state, counter=k):
                w.log(msg, state.t_s)
            if k % 10 == 0:
                cmd = HvacCommand(t_s=state.t_s, tsp_c=state.tsp_c, w_bl_pct=state.w_bl_pct)
                w.log(encode_hvac_command(cmd, counter=k // 10), state.t_s, is_rx=False)
        if w.errors:
            raise OSError(w.last_error)
        return w.count


def write_outputs(out: Path, result: SimResult, t_s: np.ndarray, v_mps: np.ndarray) -> None:
    from ecoheat_server.rerun_log import RerunError, log_trace

    try:
        out.mkdir(parents=True, exist_ok=True)
        with (out / "trace.csv").open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(TRACE_COLUMNS)
            cols = [result.trace[c] for c in TRACE_COLUMNS]
            for row in zip(*cols):
                w.writerow([f"{x:.6g}" if isinstance(x, (float, np.floating)) else int(x) for x in row])
        (out / "summary.json").write_text(json.dumps(result.summary, indent=2) + "\n")
        write_profile(out / "profile.csv", t_s, v_mps)
        write_can_log(out / "drive.blf", result.trace, result.summary["ambient_c"])
        log_trace(result.trace, out / "trace.rrd")
    except (OSError, RerunError) as exc:
        raise CliError(f"cannot write to {out}: {exc}") from None


def format_summary(s: dict) -> str:
    lines = [f"trip: {s['distance_m'] / 1000:.2f} km in {s['duration_s']:.0f} s at {s['ambient_c']:+.1f} C, "
             f"heating {s['heating']}"]
    lines.append(f"  fuel            {s['fuel_g']:8.1f} g   ({s['l_per_100km']:.2f} L/100 km, {s['fuel_mj']:.2f} MJ)")
    lines.append(f"  E_eq            {s['e_eq_mj']:8.2f} MJ  (SOC {s['soc_start']:.3f} -> {s['soc_end']:.3f})")
    lines.append(f"  E_DAHE          {s['e_dahe_mj']:8.2f} MJ")
    lines.append(f"  engine on       {s['engine_on_s']:8.1f} s   (forced on for heat {s['heat_forced_engine_on_s']:.1f} s, "
                 f"{s['heat_forced_periods']} period(s))")
    lines.append(f"  coolant min     {s['coolant_c_min']:8.1f} C   cabin mean {s['cabin_c_mean']:.1f} C")
    lines.append(f"  speed tracking  {s['speed_error_mean_abs_mph']:8.2f} mph mean abs, {s['speed_error_std_mph']:.2f} mph std")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    if not math.isfinite(args.ambient_c) or not -40 <= args.ambient_c <= 45:
        raise CliError(f"--ambient-c {args.ambient_c} outside -40..45 C")
    extra: dict = {}
    try:
        if args.profile is not None:
            prof = read_profile(args.profile)
            t_s, v_mps = prof.t_s, prof.v_mps
        elif args.driving is not None:
            t_s, v_mps, extra = corridor_profile(args.driving, args.seed)
        else:
            prof = default_profile()
            t_s, v_mps = prof.t_s, prof.v_mps
        result = simulate_profile(t_s, v_mps, ambient_c=args.ambient_c, heating=args.heating, seed=args.seed)
    except (ProfileError, ParamError, ValueError) as exc:
        raise CliError(str(exc)) from None
    result.summary.update(extra)
    result.summary["profile"] = str(args.profile) if args.profile else (f"corridor-{args.driving}" if args.driving else "default-city")
    if args.out is not None:
        write_outputs(args.out, result, t_s, v_mps)
    if args.json:
        print(json.dumps(result.summary))
    else:
        print(format_summary(result.summary))
        if args.out is not None:
            print(f"  wrote {args.out}/trace.csv, summary.json, profile.csv, drive.blf, trace.rrd")
    return 0
