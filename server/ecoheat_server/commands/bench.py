"""``ecoheat bench``: performance figures per component (a benchmark, not a test)."""

from __future__ import annotations

import importlib
import importlib.util
import json
import resource
import sys
import tempfile
import time
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from ecoheat_core.heating.constant import ConstantHeating
from ecoheat_core.loop.contracts import Sink
from ecoheat_core.loop.params import RunParams
from ecoheat_core.loop.run import TickLoop, replay_ticklog, run_trip, simulate_profile
from ecoheat_core.loop.ticklog import read_ticklog
from ecoheat_core.profiles import ProfileTarget, preview_from_profile
from ecoheat_core.vehicle.driver import DriverModel
from ecoheat_core.vehicle.plant import Prius
from ecoheat_server.commands import common
from ecoheat_server.errors import CliError
from ecoheat_server.runtime import make_source, make_stack

# (section, module, function): each returns a dict of figures. Later components add a line here.
SECTIONS = (
    ("plant", "ecoheat_server.commands.bench", "bench_plant"),
    ("loop", "ecoheat_server.commands.bench", "bench_loop"),
    ("planner", "ecoheat_core.experiments.eco_driving", "bench"),
    ("mpc", "ecoheat_core.experiments.eco_heating", "bench"),
    ("can", "ecoheat_server.commands.bench", "bench_can"),
    ("rerun", "ecoheat_server.commands.bench", "bench_rerun"),
    ("replay", "ecoheat_server.commands.bench", "bench_replay"),
    ("sweep", "ecoheat_core.sweep.run", "bench"),
)
SCRIPTS_DIR = Path(__file__).resolve().parents[3] / "scripts"
SECTION_NAMES = tuple(name for name, _, _ in SECTIONS)

NAME = "bench"
SHORT_HELP = "print performance figures of each component"
HELP = ("Performance figures of each component (a benchmark, not a test): "
        + ", ".join(SECTION_NAMES) + ".")


def command(
    json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
    only: Annotated[str | None, typer.Option(
        "--only", metavar="SECTION,...", show_default=False,
        help="comma-separated sections, of " + ",".join(SECTION_NAMES) + " [default: all]")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help=common.QUIET_HELP)] = False,
) -> int:
    return common.invoke(run, dict(locals()))


def _profile_600s():
    """The benchmarks' 600 s profile: 13 +- 4 m/s, a 120 s period, from standstill."""
    t = np.arange(0.0, 601.0, 1.0)
    v = 13.0 + 4.0 * np.sin(2 * np.pi * t / 120.0)
    v[:5] = np.linspace(0, v[5], 5)
    return t, v


def _bare_trip(t, v, inputs: list | None = None) -> None:
    """Driver + plant + heating controller on a profile, nothing else (the loop ``simulate``
    ran before the shared loop); ``inputs`` collects the plant's (pedal, HVAC command) per step."""
    car, drv, ctl, f = Prius(ambient_c=-8.0), DriverModel(seed=0), ConstantHeating(), ProfileTarget(t, v)
    cmd = None
    for k in range(6000):
        if k % 10 == 0:
            cmd = ctl.command(car.sensors(), preview_from_profile(t, v, k * 0.1, 40.0, target=f))
        a = drv.accel_cmd(k * 0.1, car.v_mps, f)
        if inputs is not None:
            inputs.append((a, cmd))
        car.step(0.1, a, cmd, row=False)


def bench_plant(repeats: int = 5) -> dict:
    """The plant's 600 s trip (-8 C, constant heating, 6000 steps of 0.1 s), three ways, each
    the best of ``repeats`` wall times and their median (``..._median``; this machine's speed
    varies: see docs/performance.md): ``plant_600s_wall_s``, the plant alone stepping the
    recorded pedal and HVAC inputs of the trip; ``plant_driver_controller_600s_wall_s``, with
    the driver model and the heating controller computing them (the loop ``simulate`` ran
    before the shared loop, on which issue 10's 0.15 s target was set);
    ``shared_loop_600s_wall_s``, the product's loop (``simulate_profile``: sources, stack, trip
    meter, plant trace)."""
    t, v = _profile_600s()
    inputs: list = []
    _bare_trip(t, v, inputs)

    def plant_only():
        car = Prius(ambient_c=-8.0)
        for a, cmd in inputs:
            car.step(0.1, a, cmd, row=False)

    def best(fn):
        walls = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            walls.append(time.perf_counter() - t0)
        return round(min(walls), 4), round(sorted(walls)[len(walls) // 2], 4)

    w_plant, m_plant = best(plant_only)
    w_bare, m_bare = best(lambda: _bare_trip(t, v))
    w_loop, m_loop = best(lambda: simulate_profile(t, v, ambient_c=-8.0, heating="constant", seed=0))
    rss_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"plant_600s_wall_s": w_plant, "plant_600s_wall_s_median": m_plant,
            "plant_driver_controller_600s_wall_s": w_bare,
            "plant_driver_controller_600s_wall_s_median": m_bare,
            "shared_loop_600s_wall_s": w_loop, "shared_loop_600s_wall_s_median": m_loop,
            "shared_loop_over_plant_driver_controller": round(w_loop / w_bare, 3),
            "steps": 6000, "peak_rss_mb": round(rss_kb / 1024.0, 1)}


def _script(name: str):
    """A benchmark script of the repository's scripts/ folder, as a module."""
    path = SCRIPTS_DIR / f"{name}.py"
    if not path.exists():
        raise FileNotFoundError(f"{path} (benchmarks run from a source checkout)")
    spec = importlib.util.spec_from_file_location(f"ecoheat_bench_{name}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def bench_can() -> dict:
    r = _script("bench_can").bench(6000)
    keep = ("decode_frames_per_s", "decode_us_per_frame", "encode_frames_per_s", "sim_tick_over_virtual_bus_us_median",
            "replay_drive_s", "replay_s_wall")
    return {k: r[k] for k in keep if k in r}


def bench_rerun() -> dict:
    with tempfile.TemporaryDirectory() as d:
        r = _script("bench_rerun").bench_recorder(6000, None, Path(d) / "b.rrd")
    tick = bench_tick_ms()
    return {"mean_us_per_tick": r["mean_us_per_tick"], "cpu_us_per_tick": r["cpu_us_per_tick"],
            "product_tick_ms_mean": tick, "fraction_of_product_tick": round(r["mean_us_per_tick"] / (tick * 1e3), 4)}


def bench_tick_ms(scenario: str = "corridor", heating: str = "eco") -> float:
    """Mean wall time of one tick of the product's sim loop (SUMO corridor, plant, CAN codec,
    EAD planner, eco-heating MPC, tick log), ms, after the first tick (SUMO start + warm-up)."""
    return round(_corridor_trip(heating=heating, can=True, max_ticks=2001)["tick_ms_mean"], 4)


class _FirstTick(Sink):
    """Sink marking the wall time of the first tick's end (SUMO's start and warm-up)."""

    def __init__(self) -> None:
        self.t = None

    def tick(self, k, inp, out, extra) -> None:
        if self.t is None:
            self.t = time.perf_counter()

    def close(self, reason) -> None:
        pass


def _corridor_trip(*, heating: str = "eco", can: bool = False, max_ticks: int | None = None,
                   seed: int = 0) -> dict:
    """One headless corridor trip through the shared loop (``TickLoop``, as the experiments run
    it) with a compressed tick log, no frames, no Rerun; the CAN codec on a virtual bus with
    ``can``. SUMO's start and warm-up (the first tick) timed apart from the trip's ticks, and
    SUMO's own simulation steps timed within them (libsumo's ``simulationStep``): the part of a
    tick no change to the product can remove."""
    import libsumo  # lazy: SUMO's libsumo, an optional dependency, for this section only


    params = RunParams(mode="sim", scenario="corridor", driving="eco", heating=heating,
                       can_sim=can, seed=seed)
    stack, scen = make_stack(params)
    first = _FirstTick()
    sumo = {"s": 0.0, "steps": 0}
    step = libsumo.simulationStep

    def timed_step(*a):
        t = time.perf_counter()
        try:
            return step(*a)
        finally:
            if first.t is not None:
                sumo["s"] += time.perf_counter() - t
                sumo["steps"] += 1

    with tempfile.TemporaryDirectory() as d:
        log = Path(d) / "t.jsonl.gz"
        loop = TickLoop(params=params, stack=stack, source=make_source(params, scenario=scen),
                        log_path=log, max_ticks=max_ticks, sinks=(first,))
        libsumo.simulationStep = timed_step
        try:
            t0 = time.perf_counter()
            loop.run()
            t_end = time.perf_counter()
        finally:
            libsumo.simulationStep = step
        log_mb = log.stat().st_size / 1e6
    start = first.t if first.t is not None else t0
    ticks = max(loop.ticks - 1, 1)
    trip_s = ticks / 10.0
    wall = t_end - start
    return {"state": loop.state, "trip_s": round(trip_s, 1), "warmup_wall_s": round(start - t0, 3),
            "trip_wall_s": round(wall, 3), "x_real_time": round(trip_s / wall, 1),
            "tick_ms_mean": wall / ticks * 1e3, "tick_log_mb": round(log_mb, 2),
            "sumo_steps": sumo["steps"], "sumo_wall_s": round(sumo["s"], 3),
            "sumo_share": round(sumo["s"] / wall, 3),
            "x_real_time_bound_by_sumo": round(trip_s / sumo["s"], 1) if sumo["s"] else None}


def bench_loop() -> dict:
    """The shared loop on the corridor: a headless trip (SUMO, EAD planner, eco MPC, plant,
    compressed tick log; no CAN, no Rerun), and the same with the CAN codec on. (Its cost on a
    profile against the bare plant: the ``plant`` section.)"""
    return {"corridor": _corridor_trip(), "corridor_can": _corridor_trip(can=True)}


def bench_replay() -> dict:
    """Record a 600 s sim drive (headless), then replay its tick log through the stack."""
    params = RunParams(mode="sim", scenario="default", heating="constant")
    with tempfile.TemporaryDirectory() as d:
        log = Path(d) / "drive.jsonl.gz"
        t0 = time.perf_counter()
        run_trip(params, log_path=log, end_s=600.0)  # the built-in trip is ~524 s: then it waits
        record_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        res = replay_ticklog(read_ticklog(log))
        replay_s = time.perf_counter() - t0
        return {"drive_s": 600.0, "ticks": res.ticks, "record_wall_s": round(record_s, 3),
                "replay_wall_s": round(replay_s, 3), "max_abs_diff": res.max_diff,
                "log_mb": round(log.stat().st_size / 1e6, 2)}


def run(args) -> int:
    wanted = {w.strip() for w in args.only.split(",") if w.strip()} if args.only else None
    unknown = sorted((wanted or set()) - set(SECTION_NAMES))
    if unknown:
        raise CliError(f"--only: unknown section(s) {', '.join(unknown)} "
                       f"(of {', '.join(SECTION_NAMES)})")
    todo = [s for s in SECTIONS if not wanted or s[0] in wanted]
    out = {}
    progress = common.progress_on(getattr(args, "quiet", False))
    with common.progress_bar(progress, total=len(todo), unit="section", desc="bench") as bar:
        for name, mod, fn in todo:
            if bar is not None:
                bar.set_description(f"bench: {name}")
            with common.chatter_to_stderr(progress):
                out[name] = getattr(importlib.import_module(mod), fn)()
            if bar is not None:
                bar.update(1)
            if not args.json:
                line = f"{name}: " + ", ".join(f"{k}={v}" for k, v in out[name].items())
                if bar is not None:
                    bar.write(line, file=sys.stdout)
                else:
                    print(line, flush=True)
    if args.json:
        json.dump(out, sys.stdout)
        print()
    return 0
