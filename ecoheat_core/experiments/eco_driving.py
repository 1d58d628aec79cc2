"""Eco-driving experiment: N seeded corridor trips each way through the product's loop (normal =
SUMO's human driver model, no advice; eco = the queue-aware EAD planner advising live from SUMO's
V2I frames, the driver model following the advice), and two DP optima of each eco trip (perfect
signal and SUMO ground-truth queue knowledge, same window rule, the eco trip's time): the
*drivable* one (the planner's limits, no pulse-and-glide: ``planner.dp.drivable_profile``) and
the *unconstrained* one (``planner.dp.optimal_profile``), each driven by the same driver model and
plant as a profile trip. The driving alone is measured: at 20 C (``AMBIENT_C``) with
``constant`` heating (there is no "off" mode in ``heating.registry``), whose heat then comes from
the coolant's waste heat and never keeps the engine on. Every trip is a ``loop.run.run_trip``;
with ``out_dir`` each writes its tick log (``ecoheat replay`` reproduces it)."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from ecoheat_core.experiments.trips import (corridor_params, pool_map, profile_params, run_keyed,
                                            trace_1hz, truth_queue_of)
from ecoheat_core.loop.corridor import count_stops, trip_intersections
from ecoheat_core.planner.dp import drivability, drivable_profile, optimal_profile

AMBIENT_C = 20.0   # the driving alone: no heating load (item 5 of issue 11)
HEATING = "constant"  # no "off" mode exists; at 20 C it never keeps the engine on for heat
DP_DS_M = 20.0     # DP distance step (m)
DP_DV_MPS = 0.5    # DP speed step (m/s)
DP_BIN_S = 1.0     # DP time bin (s); 0.5 s changed the optimum by < 1 % (seed 4) at 2x the cost


def trip_windows(run, *, truth: bool = True, queues: bool = True):
    """The queue-aware green windows of a corridor trip (trip clock), per intersection, by the
    planner's window rule from the signal plans and SUMO's ground-truth queue at each green
    start (the DP benchmark's perfect knowledge); ``queues=False``: the plain signal windows."""
    from ecoheat_core.planner.windows import green_windows
    from ecoheat_core.loop.corridor import MAX_TRIP_S
    from ecoheat_core.traffic.queue import QueueParams

    src = run.source
    corr = src.traffic.corridor
    qp = QueueParams(lanes=corr.params.main_lanes, free_speed_mps=corr.speed_limit_mps)
    out = []
    for k, it in enumerate(trip_intersections(src.traffic)):
        q_of = truth_queue_of(src, it.plan, k, qp) if (queues and truth) else None
        ws = green_windows(it.id, it.position_m, it.plan, 0.0, MAX_TRIP_S, q_of)
        out.append((it.position_m, [(w.start_s, w.end_s) for w in ws]))
    return out


def _dp_trace(eco_run, travel_time_s: float, *, drivable: bool = True):
    """DP optimum for the eco trip (``drivable``: the planner's limits, no pulse-and-glide;
    else unconstrained): truth-queue windows at the eco trip time first. The window
    rule counts the whole standing queue, and a car that is itself in that queue can leave
    earlier, so the rule may leave no trajectory within the eco trip's time; then the plain
    signal windows are used, and if SUMO let the ego through a yellow that the grid cannot
    match, the time is relaxed by 5 % steps. The note says which was used."""
    corr = eco_run.source.traffic.corridor
    tries = [(True, 1.0), (False, 1.0), (False, 1.05), (False, 1.10)]
    solve = drivable_profile if drivable else optimal_profile
    res = None
    for queues, slack in tries:
        wins = trip_windows(eco_run, queues=queues)
        res = solve(corr.length_m, 0.0, wins, travel_time_s * slack,
                    v_lim_mps=corr.speed_limit_mps, ds_m=DP_DS_M, dv_mps=DP_DV_MPS,
                    dt_bin_s=DP_BIN_S)
        if res.feasible:
            note = ("truth-queue windows" if queues else "signal-only windows") + \
                (f", trip time +{round(100 * (slack - 1))} %" if slack > 1 else "")
            return res, note
    return res, "infeasible"


def _row(driving: str, seed: int, run) -> dict:
    s = run.summary
    v = np.asarray(run.trace["v_mps"], float) if run.trace is not None else np.zeros(1)
    row = {"driving": driving, "seed": seed, "e_eq_mj": float(s["e_eq_mj"]),
           "travel_time_s": float(s["duration_s"]), "distance_m": float(s["distance_m"]),
           "stops": int(s["stops"]), "completed": bool(getattr(run.source, "arrived", True)),
           "v_max_mps": float(v.max()), "tick_log": s.get("tick_log"),
           "speed_error_mean_abs_mph": float(s["speed_error_mean_abs_mph"]),
           "speed_error_std_mph": float(s["speed_error_std_mph"])}
    stats = getattr(run.source, "stats", None)
    if callable(stats):
        row["coupling"] = st = stats()
        # the speed error against the driver's own reference: the advice in force (eco), SUMO's
        # human-model car (normal; the trip meter's preview is then the held speed)
        if math.isfinite(st.get("tracking_mean_abs_mph", math.nan)):
            row["speed_error_mean_abs_mph"] = float(st["tracking_mean_abs_mph"])
            row["speed_error_std_mph"] = float(st["tracking_std_mph"])
    return row


def _profile_row(driving: str, seed: int, dp, note: str, opt) -> dict:
    s = opt.summary
    return {"driving": driving, "seed": seed, "e_eq_mj": float(s["e_eq_mj"]),
            "travel_time_s": dp.travel_time_s, "distance_m": float(s["distance_m"]),
            "stops": count_stops(dp.v_mps), "windows": note, "dp_energy_mj": dp.energy_j * 1e-6,
            "v_max_mps": float(np.max(dp.v_mps)), "drivability": drivability(dp.t_s, dp.v_mps),
            "speed_error_mean_abs_mph": float(s["speed_error_mean_abs_mph"]),
            "speed_error_std_mph": float(s["speed_error_std_mph"]),
            "tick_log": s.get("tick_log")}


def _figure_data(seed: int, trips: dict, dps: dict) -> dict:
    sigs = [{"id": it.id, "position_m": it.position_m, "cycle_s": it.plan.cycle_s,
             "green_s": it.plan.green_s, "yellow_s": it.plan.yellow_s, "offset_s": it.plan.offset_s}
            for it in trip_intersections(trips["eco"].source.traffic)]
    fd = {"seed": seed, "signals": sigs,
          "length_m": float(trips["eco"].source.traffic.corridor.length_m)}
    for d, tr in trips.items():
        t, v, x = trace_1hz(tr.trace)
        fd[d] = {"t_s": t.tolist(), "v_mps": v.tolist(), "x_m": x.tolist()}
    for name, dp in (dps or {}).items():
        if dp is not None and dp.feasible:
            fd[name] = {"t_s": dp.t_s.tolist(), "v_mps": dp.v_mps.tolist()}
    return fd


def run_pair(seed: int, *, ambient_c: float, penetration: float, out_dir=None,
             figure: bool = False, heating: str = HEATING, cold_start: bool = False,
             soak_min: float | None = None) -> dict:
    """One seed: the normal and the eco corridor trip through the loop, then the drivable and
    the unconstrained DP optimum of the eco trip, each driven as a profile. Returns its rows
    (or ``error``), never raises."""
    start = {"cold_start": cold_start, "soak_min": soak_min}  # every trip of the pair alike
    try:
        trips, rows = {}, []
        for driving in ("normal", "eco"):
            tr = run_keyed(corridor_params(driving, seed, ambient_c=ambient_c, heating=heating,
                                           penetration=penetration, **start),
                           out_dir=out_dir, record_trace=True)
            trips[driving] = tr
            rows.append(_row(driving, seed, tr))
        notes, dps = {}, {}
        for name, drivable in (("optimal", True), ("optimal_unconstrained", False)):
            dp, note = _dp_trace(trips["eco"], rows[1]["travel_time_s"], drivable=drivable)
            notes[name], dps[name] = note, dp
            if dp.feasible and dp.t_s.size >= 2:
                opt = run_keyed(profile_params(dp.t_s, dp.v_mps, ambient_c=ambient_c,
                                               heating=heating, seed=seed,
                                               label=f"dp-{name.replace('_', '-')}-seed{seed}",
                                               **start),
                                out_dir=out_dir, key=f"{name}-seed{seed}")
                rows.append(_profile_row(name, seed, dp, note, opt))
        return {"seed": seed, "rows": rows, "note": notes["optimal"],
                "note_unconstrained": notes["optimal_unconstrained"],
                "figure_data": _figure_data(seed, trips, dps) if figure else None}
    except Exception as exc:  # one broken seed must not lose the whole experiment
        return {"seed": seed, "error": f"{type(exc).__name__}: {exc}"}


def pair_statistics(savings, *, n_boot: int = 10_000, seed: int = 0) -> dict:
    """Mean, spread, 95 % bootstrap confidence interval (percentile, ``n_boot`` resamples of the
    pairs, seeded), median, worst pair and the count of pairs worse than normal."""
    s = np.asarray(savings, float)
    rng = np.random.default_rng(seed)
    boot = s[rng.integers(0, s.size, size=(n_boot, s.size))].mean(axis=1) if s.size > 1 else s
    return {"mean": float(s.mean()), "std": float(s.std(ddof=1)) if s.size > 1 else 0.0,
            "ci95": [float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))],
            "median": float(np.median(s)), "worst": float(s.min()),
            "worse_than_normal": int(np.sum(s < 0.0)), "n": int(s.size)}


class _Pair:
    """A picklable ``run_pair`` with the experiment's settings (for the worker processes)."""

    def __init__(self, first: int, **kw) -> None:
        self.first, self.kw = first, kw

    def __call__(self, seed: int) -> dict:
        return run_pair(seed, figure=seed == self.first, **self.kw)


def _saving(b: dict, d: str, per_km: bool = False) -> float:
    """Saving of trip ``d`` over the pair's normal trip, % (per trip or per km)."""
    e, e_n = b[d]["e_eq_mj"], b["normal"]["e_eq_mj"]
    if per_km:
        e, e_n = e / b[d]["distance_m"], e_n / b["normal"]["distance_m"]
    return 100.0 * (1.0 - e / e_n)


def _pair_table(by: list[dict]) -> list[dict]:
    """One row per pair: the figures the per-seed diagnosis reads (docs/eco-driving.md)."""
    out = []
    for b in by:
        n, e = b["normal"], b["eco"]
        row = {"seed": n["seed"], "saving_pct": _saving(b, "eco"),
               "saving_per_km_pct": _saving(b, "eco", per_km=True),
               "normal_e_eq_mj": n["e_eq_mj"], "eco_e_eq_mj": e["e_eq_mj"],
               "normal_time_s": n["travel_time_s"], "eco_time_s": e["travel_time_s"],
               "normal_stops": n["stops"], "eco_stops": e["stops"],
               "normal_v_max_mps": n["v_max_mps"], "eco_v_max_mps": e["v_max_mps"]}
        for d in ("optimal", "optimal_unconstrained"):
            if d in b:
                row[f"{d}_saving_pct"] = _saving(b, d)
                row[f"{d}_stops"] = b[d]["stops"]
        out.append(row)
    return out


def _mean_of(by: list[dict], driving: str, key: str) -> float:
    xs = [b[driving][key] for b in by if driving in b and key in b[driving]]
    return float(np.mean(xs)) if xs else float("nan")


def run(*, runs: int = 30, seed: int = 0, ambient_c: float = AMBIENT_C, progress: bool = False,
        penetration: float = 0.3, out_dir: str | Path | None = None,
        workers: int | None = None, heating: str = HEATING, cold_start: bool = False,
        soak_min: float | None = None) -> dict:
    """``runs`` seeded pairs (seeds ``seed .. seed + runs - 1``), in ``workers`` processes (one
    per core by default); returns the JSON-ready result. ``figure_data`` holds the first pair's
    traces for ``write_figures``. A pair whose simulation fails is listed under ``failed`` with
    its reason and left out of the means.

    ``optimal_saving_pct`` is the drivable optimum's (``share_of_optimal`` = mean eco saving /
    mean drivable-optimum saving over the same pairs), ``unconstrained_saving_pct`` the
    unconstrained DP's (pulse-and-glide allowed)."""
    import os

    if runs < 1:
        raise ValueError("runs must be >= 1")
    if seed < 0:
        raise ValueError("seed must be >= 0")
    if not 0.0 < penetration <= 1.0:
        raise ValueError("penetration must be in (0, 1]")
    workers = workers or min(os.cpu_count() or 1, runs)
    t_wall = time.perf_counter()
    seeds = [seed + i for i in range(runs)]
    fn = _Pair(seeds[0], ambient_c=ambient_c, penetration=penetration, heating=heating,
               out_dir=str(out_dir) if out_dir is not None else None, cold_start=cold_start,
               soak_min=soak_min)
    pairs = pool_map(fn, seeds, workers, progress=progress, desc="eco-driving", unit="pair")
    failed = [{"seed": p["seed"], "error": p["error"]} for p in pairs if "error" in p]
    good = [p for p in pairs if "error" not in p]
    if not good:
        raise RuntimeError(f"every trip pair failed: {failed}")
    rows = [r for p in good for r in p["rows"]]
    by = [{r["driving"]: r for r in p["rows"]} for p in good]
    e_n = np.array([b["normal"]["e_eq_mj"] for b in by])
    e_e = np.array([b["eco"]["e_eq_mj"] for b in by])
    sav = np.array([_saving(b, "eco") for b in by])
    sav_km = np.array([_saving(b, "eco", per_km=True) for b in by])
    st, st_km = pair_statistics(sav), pair_statistics(sav_km)

    def bound(d: str) -> tuple[float, float, float]:
        """(mean saving of ``d``, its std, the eco share of it over the same pairs)."""
        o = np.array([_saving(b, d) for b in by if d in b])
        if not o.size:
            return float("nan"), float("nan"), float("nan")
        eco = np.array([x for x, b in zip(sav, by) if d in b])
        share = float(eco.mean() / o.mean()) if abs(o.mean()) > 1e-9 else float("nan")
        return float(o.mean()), float(o.std(ddof=1)) if o.size > 1 else 0.0, share

    opt_mean, opt_std, share = bound("optimal")
    unc_mean, unc_std, share_unc = bound("optimal_unconstrained")
    dist = np.array([b[d]["distance_m"] for b in by for d in b])
    from ecoheat_core.traffic.corridor import load_corridor

    length = float(load_corridor().length_m)
    return {
        "normal_e_eq_mj_mean": float(e_n.mean()),
        "eco_e_eq_mj_mean": float(e_e.mean()),
        "saving_pct_mean": st["mean"],
        "saving_pct_std": st["std"],
        "saving_pct_ci95": st["ci95"],
        "saving_pct_median": st["median"],
        "worst_pair_saving_pct": st["worst"],
        "pairs_worse_than_normal": st["worse_than_normal"],
        "saving_per_km_pct_mean": st_km["mean"],
        "saving_per_km_pct_ci95": st_km["ci95"],
        "pairs": st["n"],
        "optimal_saving_pct": opt_mean,
        "optimal_saving_pct_std": opt_std,
        "share_of_optimal": share,
        "unconstrained_saving_pct": unc_mean,
        "unconstrained_saving_pct_std": unc_std,
        "share_of_unconstrained": share_unc,
        "speed_error_mph": {d: {"mean_abs": _mean_of(by, d, "speed_error_mean_abs_mph"),
                                "std": _mean_of(by, d, "speed_error_std_mph")}
                            for d in ("normal", "eco", "optimal", "optimal_unconstrained")},
        "distance_m_range": [float(dist.min()), float(dist.max())],
        "corridor_length_m": length,
        "travel_time_s_mean": {d: _mean_of(by, d, "travel_time_s") for d in ("normal", "eco")},
        "stops_mean": {d: _mean_of(by, d, "stops")
                       for d in ("normal", "eco", "optimal", "optimal_unconstrained")},
        "per_seed": _pair_table(by),
        "runs": rows,
        "ambient_c": ambient_c,
        "heating": heating,
        "dp_windows": [p["note"] for p in good],
        "dp_windows_unconstrained": [p["note_unconstrained"] for p in good],
        "penetration": penetration,
        "start": {"cold_start": cold_start, "soak_min": soak_min},
        "failed": failed,
        "workers": workers,
        "wall_s": time.perf_counter() - t_wall,
        "figure_data": next((p["figure_data"] for p in good if p.get("figure_data")), None),
    }


def write_figures(result: dict, out_dir: Path) -> list[Path]:
    """The figures of a result (``experiments.figures.eco_driving``), each as a 300 dpi PNG and
    an SVG: the speed profiles over time and over distance with the signal phases at the stop
    lines (``figure_data``), and E_eq per trip and the savings with 95 % CIs (``runs``).
    Returns every file written."""
    from ecoheat_core.experiments import figures

    return figures.eco_driving(result, out_dir)


def bench(*, runs: int = 2) -> dict:
    """Planner replan latency over the eco trips of a small experiment (the planner's share of
    each replanning tick, timed by the stack's timer), and that experiment's wall time."""
    from ecoheat_core.loop.run import TickLoop, make_sim_source, make_stack

    ms = []
    t0 = time.perf_counter()
    for s in range(runs):
        params = corridor_params("eco", s, ambient_c=AMBIENT_C, heating=HEATING)
        stack, scen = make_stack(params, timer=time.perf_counter)
        loop = TickLoop(params=params, stack=stack, source=make_sim_source(params, scen))
        loop.run(collect=True)
        ms += [1e3 * o.diagnostics["timing_s"]["preview"] for o in loop.outputs
               if o.diagnostics.get("timing_s")]
    t_trips = time.perf_counter() - t0
    t1 = time.perf_counter()
    run(runs=runs, seed=0)
    wall = time.perf_counter() - t1
    a = np.asarray(ms)
    return {"replan_ms_p50": float(np.percentile(a, 50)), "replan_ms_p99": float(np.percentile(a, 99)),
            "experiment_wall_s": wall, "experiment_runs": runs,
            "experiment_wall_per_pair_s": wall / runs, "eco_trip_wall_s": t_trips / runs,
            "replans": int(a.size)}
