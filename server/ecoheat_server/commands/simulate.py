"""``ecoheat simulate``: one trip through the product's loop, headless, with its tick log.

The trip is the same loop the server runs (``ecoheat_core.loop.run``): a profile (a file or a
built-in trip) followed by the driver model, or the SUMO corridor (``--driving eco|normal``).
It always writes a compressed tick log, so ``ecoheat replay`` can reproduce it; ``--out DIR`` puts
it there with ``summary.json``, the plant's ``trace.csv`` and ``profile.csv`` (and ``drive.blf``
with ``--can``, ``trace.rrd`` with ``--rerun``).
"""

from __future__ import annotations

import csv
import json
import time
from pathlib import Path
from typing import Annotated, Literal

import typer

from ecoheat_core.heating.registry import HEATING_MODES, STRATEGIES
from ecoheat_core.loop.params import RunParams, SourceUnavailable
from ecoheat_core.loop.run import TripFailed, profile_params, run_trip
from ecoheat_core.loop.scenarios import DRIVING_MODES
from ecoheat_core.loop.sources import TRACE_COLUMNS
from ecoheat_core.loop.summary import SUMMARY_ORDER  # noqa: F401 - replay prints the same keys
from ecoheat_core.params import ParamError
from ecoheat_core.profiles import write_profile
from ecoheat_core.rates import TICK_HZ
from ecoheat_server.can import CanSimBridge
from ecoheat_server.can.source import CanSimSource
from ecoheat_server.commands import common
from ecoheat_server.errors import CliError
from ecoheat_server.sinks import RerunSink, SinkUnavailable

TICK_LOG_NAME = "ticks.jsonl.gz"
NAME = "simulate"
SHORT_HELP = "simulate one trip through the product's loop (profile or corridor)"
HELP = ("Simulate one trip of the Prius through the product's tick loop: a target profile "
        "followed by the driver model, or a SUMO corridor trip (--driving). Writes a tick log "
        "that `ecoheat replay` reproduces.")

Heating = Literal[HEATING_MODES]
Driving = Literal[tuple(DRIVING_MODES)]


def command(
    profile: Annotated[str | None, typer.Option(
        "--profile", metavar=common.PROFILE_METAVAR, show_default=False,
        help="target profile: " + common.PROFILE_HELP + " [default: city]")] = None,
    driving: Annotated[Driving | None, typer.Option(
        "--driving", show_default=False,
        help="a SUMO corridor trip instead of a profile (eco: the EAD planner advises; normal: "
             "SUMO's human driver)")] = None,
    heating: Annotated[Heating, typer.Option(
        "--heating", help="cabin heating: " + "; ".join(
            f"{n}: {STRATEGIES[n].description}" for n in HEATING_MODES))] = "constant",
    ambient_c: common.config_option(RunParams, "ambient_c") = -8.0,
    seed: common.config_option(RunParams, "seed") = 0,
    eco_cruise_mps: common.config_option(
        RunParams, "eco_cruise_mps", optional=True, show_default=False) = None,
    cold_start: common.ColdStart = False,
    soak_min: common.SoakMin = None,
    json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
    out: Annotated[Path | None, typer.Option(
        "--out", metavar="DIR", show_default=False,
        help="write the tick log, summary.json, trace.csv and profile.csv here "
             "[default: the tick log only, under runs/]")] = None,
    can: Annotated[bool, typer.Option(
        "--can", help="the stack sees the car through the CAN codec on a virtual bus (as serve "
                      "does); writes drive.blf")] = False,
    rerun: Annotated[bool, typer.Option("--rerun", help="write a Rerun recording trace.rrd")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help=common.QUIET_HELP)] = False,
) -> int:
    return common.invoke(run, dict(locals()))


def _profile_params(args, prof, label, start):
    return profile_params(prof.t_s, prof.v_mps, ambient_c=args.ambient_c, heating=args.heating,
                          seed=args.seed, label=label, can_sim=args.can, **start)


def build_params(args):
    """The run's parameters (its key) from the options; ``CliError`` on bad input."""
    common.check_option(RunParams, "ambient_c", args.ambient_c, "--ambient-c")
    common.check_option(RunParams, "seed", args.seed, "--seed")
    common.check_option(RunParams, "eco_cruise_mps", args.eco_cruise_mps, "--eco-cruise-mps")
    if args.eco_cruise_mps is not None and args.driving != "eco":
        raise CliError("--eco-cruise-mps is the planner's: it applies to --driving eco")
    start = common.start_conditions(getattr(args, "cold_start", False),
                                    getattr(args, "soak_min", None))
    if args.driving is not None and args.profile is not None:
        raise CliError("--profile and --driving cannot be used together (--driving is a corridor "
                       "trip)")
    if args.driving is not None:
        return RunParams(scenario="corridor", driving=args.driving, ambient_c=args.ambient_c,
                         heating=args.heating, seed=args.seed, can_sim=args.can,
                         eco_cruise_mps=args.eco_cruise_mps, **start), None
    spec = args.profile or "city"
    prof = common.load_profile(spec)
    return _profile_params(args, prof, str(spec), start), prof


def write_trace_csv(path: Path, trace: dict) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(TRACE_COLUMNS)
        for row in zip(*(trace[c] for c in TRACE_COLUMNS)):
            w.writerow([int(x) if isinstance(x, bool) else f"{x:.6g}" for x in row])


def format_summary(s: dict) -> str:
    truth = s.get("plant_truth") or {}
    lines = [f"trip: {s['distance_m'] / 1000:.2f} km in {s['duration_s']:.0f} s at {s['ambient_c']:+.1f} C, "
             f"heating {s['heating']}"]
    init = s.get("initial_state")
    if init:
        lines.append(f"  start           {init['start']:>8}   (coolant {init['coolant_c']:.1f} C, "
                     f"cabin {init['cabin_c']:.1f} C, SOC {init['soc']:.3f})")
    lines.append(f"  fuel            {s['fuel_g']:8.1f} g   ({s['l_per_100km']:.2f} L/100 km, {s['fuel_mj']:.2f} MJ)")
    lines.append(f"  E_eq            {s['e_eq_mj']:8.2f} MJ  (SOC {s['soc_start']:.3f} -> {s['soc_end']:.3f})")
    lines.append(f"  E_DAHE          {s['e_dahe_mj']:8.2f} MJ")
    forced = (f"plant: forced on for heat {truth['heat_forced_engine_on_s']:.1f} s, "
              f"{truth['heat_forced_periods']} period(s)") if truth else \
        f"idling cold {s['heat_forced_engine_on_s']:.1f} s"
    lines.append(f"  engine on       {s['engine_on_s']:8.1f} s   ({forced})")
    lines.append(f"  coolant min     {s['coolant_c_min']:8.1f} C   cabin mean {s['cabin_c_mean']:.1f} C")
    lines.append(f"  speed tracking  {s['speed_error_mean_abs_mph']:8.2f} mph mean abs, {s['speed_error_std_mph']:.2f} mph std")
    return "\n".join(lines)


def run(args) -> int:
    params, prof = build_params(args)
    if args.out is not None:
        out = args.out
        log_path = out / TICK_LOG_NAME
    else:
        out = None
        stamp = time.strftime("%Y%m%dT%H%M%S", time.gmtime())
        log_path = Path("runs") / f"simulate-{stamp}-{time.time_ns() % 1_000_000:06d}.jsonl.gz"
    try:
        log_path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CliError(f"cannot write to {log_path.parent}: {exc}") from None
    wrap, sinks = None, []
    if args.can:
        blf = (out or log_path.parent) / "drive.blf"
        wrap = lambda inner: CanSimSource(inner, CanSimBridge(log=blf))  # noqa: E731
    if args.rerun:
        try:
            sinks.append(RerunSink((out or log_path.parent) / "trace.rrd"))
        except SinkUnavailable as exc:
            raise CliError(f"--rerun: {exc}") from None
    # the bar counts simulated seconds (the trip's length when a profile gives it)
    total_s = int(prof.t_s[-1]) if prof is not None else None
    with common.progress_bar(common.progress_on(getattr(args, "quiet", False)), total=total_s,
                             unit="s", desc="simulate") as bar:
        if bar is not None:
            sinks.append(common.ProgressSink(bar, ticks_per_unit=round(TICK_HZ)))
        try:
            trip = run_trip(params, wrap=wrap, log_path=log_path, sinks=tuple(sinks),
                            record_trace=True)
        except (SourceUnavailable, TripFailed, ParamError, ValueError) as exc:
            raise CliError(str(exc)) from None
    s = trip.summary
    s["profile"] = params.profile if params.scenario == "profile" else f"corridor-{params.driving}"
    initial = trip.source.initial_state()
    if initial is not None:  # as in the tick log's header
        s["initial_state"] = initial
    if out is not None:
        try:
            (out / "summary.json").write_text(json.dumps(s, indent=2) + "\n")
            if trip.trace is not None:
                write_trace_csv(out / "trace.csv", trip.trace)
            if prof is not None:
                write_profile(out / "profile.csv", prof.t_s, prof.v_mps)
        except OSError as exc:
            raise CliError(f"cannot write to {out}: {exc}") from None
    if args.json:
        print(json.dumps(s))
    else:
        print(format_summary(s))
        print(f"  tick log {log_path} (replay: ecoheat replay {log_path})")
    return 0
