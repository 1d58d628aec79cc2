"""Eco-driving experiment: N seeded corridor trips each way through the product's loop (normal =
a human car-following model, IDM at city parameters, no advice, in one pipeline with the eco arm;
eco = the queue-aware EAD planner advising live from SUMO's
V2I frames, the driver model following the advice), and two DP optima of each eco trip (perfect
signal and SUMO ground-truth queue knowledge, same window rule, the eco trip's time): the
*drivable* one (the planner's limits, no pulse-and-glide: ``experiments.dp.drivable_profile``) and
the *unconstrained* one (the plant-best of ``experiments.dp.optimal_profile``'s optimum and the
drivable one: ``trips.unconstrained_benchmark``), each driven by the same driver model and
plant as a profile trip; the drivable optimum at the normal trip's time and windows (the optimum
at equal arrival time, ``optimal_equal_time``); the A/A check (each arm's recorded brain driving the other arm's trip) and
the baseline's sensitivity rows (SUMO's human models at their defaults); per trip the EU RDE
dynamics indicators (``experiments.rde``), both trip times, and E_eq with the kinetic energy at the
corridor's end credited (docs/yardstick.md). The driving alone is measured: at 20 C (``AMBIENT_C``) with
``constant`` heating (there is no "off" mode in ``heating.registry``), whose heat then comes from
the coolant's waste heat and never keeps the engine on. Every trip is a ``loop.run.run_trip``;
with ``out_dir`` each writes its tick log (``ecoheat replay`` reproduces it).

The experiment is a grid (``sweep/grids/eco-driving.toml``), run by the sweep's machinery: per
seed the normal and the eco corridor trip, and the DP optima as tasks that depend on the eco
trip (its payload: the windows and its time; ``trips.dp_optimum``), the equal-time one on the
normal trip. ``EXPERIMENT`` is its spec:
each trip's record (``_row``/``_profile_row`` and its small traces for the figures) and
``aggregate``, the one function from the rows to the result, which ``run()`` and ``ecoheat
sweep`` both call."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from ecoheat_core import figures
from ecoheat_core.experiments import rde
from ecoheat_core.experiments.breakdown import BREAKDOWN_KEYS, plant_breakdown
from ecoheat_core.experiments.dp import drivability
from ecoheat_core.experiments.spec import ExperimentSpec
from ecoheat_core.experiments.tasks import FRONT_DRIVING, TRIPS
from ecoheat_core.experiments.trips import check_seed_range, end_state_credit, trace_1hz
from ecoheat_core.loop.corridor import count_stops, trip_intersections
from ecoheat_core.loop.run import TickLoop, make_sim_source, make_stack
from ecoheat_core.planner.ead import EadParams
from ecoheat_core.stats import mean_ci, pair_statistics
from ecoheat_core.sweep.grid import load_grid
from ecoheat_core.sweep.run import run_experiment
from ecoheat_core.sweep.tasks import record_of
from ecoheat_core.sweep.trips import corridor_params
from ecoheat_core.traffic.corridor import load_corridor

AMBIENT_C = 20.0   # the driving alone: no heating load (item 5 of issue 11)
HEATING = "constant"  # no "off" mode exists; at 20 C it never keeps the engine on for heat
GRID = "eco-driving"  # its grid (sweep/grids/eco-driving.toml)
DP_DRIVINGS = ("optimal", "optimal_unconstrained", "optimal_equal_time")  # the DP optima
FOLLOWED = ("eco_followed", "normal_followed")  # the paper's protocol (experiments.tasks.FOLLOWED_DRIVING)
AA = ("aa_eco_in_normal", "aa_normal_in_eco")  # each arm's recorded brain in the other arm
SENSITIVITY = ("normal_wiedemann", "normal_w99", "normal_krauss", "normal_idm")  # other humans
FRONT = tuple(FRONT_DRIVING)  # the eco arm at the other cruise-speed preferences
LIVE = ("normal", "eco", *FRONT, *AA, *SENSITIVITY)  # corridor trips of the live loop
DRIVINGS = ("normal", "eco", *DP_DRIVINGS, *FOLLOWED, *AA, *SENSITIVITY, *FRONT)  # a seed's trips
# The paper's measured eco-driving saving (SAE 2021-01-0435, the road tests: 14.5 %), the front
# figure's reference line; and the issue-30 targets the result is checked against
PAPER_SAVING_PCT = 14.5
ACCEPTED_TIME_OVER_HUMAN = 0.03   # a trip time a driver accepts: <= 3 % over the human's
SLOW_TIME_OVER_HUMAN = 0.12       # the front's slowest setting considered: <= 12 % over


def _trip_fields(driving: str, seed: int, s: dict, run) -> dict:
    """What every trip's row carries from its summary ``s``: E_eq, and E_eq with the kinetic
    energy the car ends with credited at the plant's identified battery rate
    (``trips.end_state_credit``: the saving is scored on it, so that a trip ending faster is not
    charged for energy it still has), the J1711 check, the trip time."""
    credit = end_state_credit(run)
    return {"driving": driving, "seed": seed, **credit,
            "fuel_g": float(s["fuel_g"]),
            "nec_pct_of_fuel": float(s["nec_pct_of_fuel"]),
            "within_j1711": bool(s["within_j1711"]),
            "distance_m": float(s["distance_m"]),
            "speed_error_mean_abs_mph": float(s["speed_error_mean_abs_mph"]),
            "speed_error_std_mph": float(s["speed_error_std_mph"]), "tick_log": s.get("tick_log")}


def _row(driving: str, seed: int, run) -> dict:
    s = run.summary
    v = np.asarray(run.trace["v_mps"], float) if run.trace is not None else np.zeros(1)
    row = {**_trip_fields(driving, seed, s, run), "travel_time_s": float(s["duration_s"]),
           "stops": int(s["stops"]), "completed": bool(getattr(run.source, "arrived", True)),
           "v_max_mps": float(v.max())}
    _, v1, _ = trace_1hz(run.trace)
    row["breakdown"] = plant_breakdown(
        run, stop_lines_m=tuple(float(it.position_m) for it in trip_intersections(run.source.traffic)))
    row["rde"] = rde.indicators(v1, v_limit_mps=float(run.source.traffic.corridor.speed_limit_mps),
                                e_eq_j=float(s["e_eq_mj"]) * 1e6)
    stats = getattr(run.source, "stats", None)
    if callable(stats):
        row["coupling"] = st = stats()
        # the speed error against the driver's own reference: the advice in force (eco), SUMO's
        # human-model car (normal; the trip meter's preview is then the held speed)
        if math.isfinite(st.get("tracking_mean_abs_mph", math.nan)):
            row["speed_error_mean_abs_mph"] = float(st["tracking_mean_abs_mph"])
            row["speed_error_std_mph"] = float(st["tracking_std_mph"])
    return row


def _profile_row(driving: str, seed: int, dp, note: str, opt, candidates=None) -> dict:
    row = {**_trip_fields(driving, seed, opt.summary, opt), "travel_time_s": dp.travel_time_s,
           "stops": count_stops(dp.v_mps), "windows": note, "dp_energy_mj": dp.energy_j * 1e-6,
           "v_max_mps": float(np.max(dp.v_mps)), "drivability": drivability(dp.t_s, dp.v_mps),
           "breakdown": plant_breakdown(opt)}
    if candidates is not None:  # the unconstrained benchmark's (trips.unconstrained_benchmark)
        row["candidates"] = candidates
    return row


def _followed_row(driving: str, seed: int, run) -> dict:
    s = run.summary
    return {**_trip_fields(driving, seed, s, run), "travel_time_s": float(s["duration_s"]),
            "stops": int(s["stops"])}


def _signals(run) -> list[dict]:
    return [{"id": it.id, "position_m": it.position_m, "cycle_s": it.plan.cycle_s,
             "green_s": it.plan.green_s, "yellow_s": it.plan.yellow_s, "offset_s": it.plan.offset_s}
            for it in trip_intersections(run.source.traffic)]


class _Experiment(ExperimentSpec):
    """The eco-driving experiment's spec (the eco trip's payload, the DP's windows and time, is
    the trip catalog's own)."""

    def record(self, task, run, info: dict, payload) -> dict:
        """One trip's record (in the worker): its row of ``runs`` and its traces for the
        figures (the plant's at 1 s; a DP optimum's own; the eco trip's signals)."""
        d, seed = task.get("driving"), int(task.get("seed"))
        if d in ("normal", "eco"):
            t, v, x = trace_1hz(run.trace)
            fig = {"t_s": t.tolist(), "v_mps": v.tolist(), "x_m": x.tolist()}
            if d == "eco":
                fig["signals"] = _signals(run)
                fig["length_m"] = float(run.source.traffic.corridor.length_m)
            return {"row": _row(d, seed, run), "figure": fig}
        if d in LIVE:
            return {"row": _row(d, seed, run), "figure": {}}
        if d in FOLLOWED:
            return {"row": _followed_row(d, seed, run), "figure": {}}
        dp = info["dp"]
        return {"row": _profile_row(d, seed, dp, info["dp_note"], run, info.get("candidates")),
                "figure": {"t_s": dp.t_s.tolist(), "v_mps": dp.v_mps.tolist()}}



def grid(*, runs: int | None = None, seed: int = 0, penetration: float | None = None,
         cold_start: bool = False, soak_min: float | None = None,
         ambient_c: float | None = None, heating: str | None = None,
         drivings: tuple | None = None):
    """The experiment's grid with the CLI's flags as axis overrides: ``runs`` seeds from
    ``seed`` (default: the grid's count), ``penetration``, the start, and (Python callers)
    the ambient and the heating mode."""
    g = load_grid(GRID, TRIPS)

    check_seed_range(runs, seed, penetration)
    n = runs if runs is not None else len(g.axes["seed"])
    over = {"seed": range(seed, seed + n), "cold_start": [bool(cold_start)]}
    if drivings is not None:  # a subset of the trips (Python callers: the normal and eco arms
        over["driving"] = list(drivings)  # are always needed)
    for axis, v in (("penetration", penetration), ("ambient_c", ambient_c), ("heating", heating),
                    ("soak_min", soak_min)):
        if v is not None:
            over[axis] = [v]
    return g.with_axes(**over)


def run(*, runs: int = 30, seed: int = 0, ambient_c: float = AMBIENT_C, progress: bool = False,
        penetration: float = 0.3, out_dir: str | Path | None = None,
        workers: int | None = None, heating: str = HEATING, cold_start: bool = False,
        soak_min: float | None = None, drivings: tuple | None = None) -> dict:
    """``runs`` seeded pairs (seeds ``seed .. seed + runs - 1``): the experiment's grid with
    these settings on the sweep's local executor (``workers`` processes, one per core by
    default); returns the JSON-ready result (``aggregate``). With ``out_dir`` the sweep's rows
    and every trip's tick log go there (a rerun resumes)."""
    g = grid(runs=runs, seed=seed, penetration=penetration, cold_start=cold_start,
             soak_min=soak_min, ambient_c=ambient_c, heating=heating, drivings=drivings)
    return run_experiment(g, EXPERIMENT, out_dir=out_dir, workers=workers, progress=progress)


def _seed_error(grid, got: dict) -> str | None:
    """Why a seed's trips cannot be counted (a failed or missing trip; an infeasible DP
    optimum only leaves its own row out), else ``None``."""
    for d in grid.axes.get("driving", DRIVINGS):
        r = got.get(d)
        if r is None:
            return f"the {d} trip did not run"
        if r["status"] != "ok" and not (r["error"] or "").startswith("DpInfeasible"):
            return r["error"]
    return None


def aggregate(grid, rows: list[dict], meta: dict) -> dict:
    """The result from the grid's rows (each with its record): per seed the normal and eco
    trips and the DP optima. A seed with a failed trip is listed under ``failed`` with the
    reason and left out of the means (an infeasible DP optimum only leaves its row out, as
    ``dp_windows`` says). ``figure_data`` holds the first seed's traces for ``write_figures``.

    ``optimal_saving_pct`` is the drivable optimum's (``share_of_optimal`` = mean eco saving /
    mean drivable-optimum saving over the same pairs), ``unconstrained_saving_pct`` the
    unconstrained benchmark's (pulse-and-glide allowed: the plant-best of the DP's candidates,
    never below the drivable one's), ``optimal_saving_equal_time_pct`` the drivable optimum's
    at the normal trip's time (``share_of_optimum_equal_time`` likewise)."""
    settings = {a: grid.single(a) for a in ("ambient_c", "heating", "penetration", "cold_start",
                                            "soak_min")}
    if not {"normal", "eco"} <= set(grid.axes.get("driving", ())):
        raise ValueError(f"{grid.name}: the eco-driving experiment needs driving normal and eco")
    seeds = sorted({int(s["seed"]) for s in grid.settings()})
    by_seed: dict = {}
    for r in rows:
        by_seed.setdefault(int(r["seed"]), {})[r["driving"]] = r
    good, failed = [], []
    for sd in seeds:
        got = by_seed.get(sd, {})
        err = _seed_error(grid, got)
        if err is not None:
            failed.append({"seed": sd, "error": err})
            continue
        recs = {d: record_of(got[d]) for d in DRIVINGS if d in got and got[d]["status"] == "ok"}
        notes = {d: recs[d]["row"]["windows"] if d in recs else
                 ("infeasible" if d in got else "not in the grid") for d in DP_DRIVINGS}
        good.append({"seed": sd, "recs": recs, "notes": notes})
    if not good:
        raise RuntimeError(f"every trip pair failed: {failed}")
    rows_out = [p["recs"][d]["row"] for p in good for d in DRIVINGS if d in p["recs"]]
    by = [{d: rec["row"] for d, rec in p["recs"].items()} for p in good]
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
    eq_mean, eq_std, share_eq = bound("optimal_equal_time")
    paper = _paper_protocol(by)
    dist = np.array([b[d]["distance_m"] for b in by for d in b])

    length = float(load_corridor().length_m)
    first = good[0] if good[0]["seed"] == seeds[0] else None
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
        **_equal_time(eq_mean, eq_std, share_eq, [p["notes"]["optimal_equal_time"] for p in good]),
        "speed_error_mph": {d: {"mean_abs": _mean_of(by, d, "speed_error_mean_abs_mph"),
                                "std": _mean_of(by, d, "speed_error_std_mph")}
                            for d in DRIVINGS},
        "paper_protocol": paper,
        "distance_m_range": [float(dist.min()), float(dist.max())],
        "corridor_length_m": length,
        "travel_time_s_mean": {d: _mean_of(by, d, "travel_time_s") for d in ("normal", "eco")},
        "trip_time_s": {d: {"mean": _mean_of(by, d, "travel_time_s"),
                            "std": _std_of(by, d, "travel_time_s")} for d in DRIVINGS},
        "e_eq_raw_mj_mean": {d: _mean_of(by, d, "e_eq_raw_mj") for d in DRIVINGS},
        "aa_check": _aa_check(by),
        "rde": _rde(by),
        "sensitivity": _sensitivity(by),
        **_front(by, share_equal_time=share_eq),
        "energy_breakdown": _breakdown(by),
        "j1711_outside": [{"seed": b[d]["seed"], "driving": d,
                           "nec_pct_of_fuel": b[d]["nec_pct_of_fuel"]}
                          for b in by for d in b if not b[d].get("within_j1711", True)],
        "stops_mean": {d: _mean_of(by, d, "stops") for d in DRIVINGS},
        "per_seed": _pair_table(by),
        "runs": rows_out,
        "ambient_c": settings["ambient_c"],
        "heating": settings["heating"],
        "dp_windows": [p["notes"]["optimal"] for p in good],
        "dp_windows_unconstrained": [p["notes"]["optimal_unconstrained"] for p in good],
        "penetration": settings["penetration"],
        "start": {"cold_start": settings["cold_start"], "soak_min": settings["soak_min"]},
        "failed": failed,
        "workers": meta.get("workers"),
        "wall_s": meta.get("wall_s"),
        "figure_data": _figure_data(first) if first is not None else None,
    }


def _front_point(by: list[dict], d: str, cruise_mps: float, default: bool) -> dict | None:
    """One setting of the energy-time front: the eco arm ``d``'s saving over the same seeds'
    normal trips (mean, CI, worst) and its trip time against theirs (means, the per-pair
    difference with its CI, and the ratio of the means - 1)."""
    both = [b for b in by if d in b]
    if not both:
        return None
    st = pair_statistics(np.array([_saving(b, d) for b in both]))
    t_e = np.array([b[d]["travel_time_s"] for b in both])
    t_n = np.array([b["normal"]["travel_time_s"] for b in both])
    dt = mean_ci(t_e - t_n)
    return {"setting": d, "eco_cruise_mps": cruise_mps, "default": default, "pairs": st["n"],
            "saving_pct_mean": st["mean"], "saving_pct_ci95": st["ci95"],
            "worst_pair_saving_pct": st["worst"], "pairs_worse_than_normal": st["worse_than_normal"],
            "trip_time_s_mean": float(t_e.mean()), "normal_trip_time_s_mean": float(t_n.mean()),
            "trip_time_diff_s_mean": dt["mean"], "trip_time_diff_s_ci95": list(dt["ci95"]),
            "time_over_human_pct": 100.0 * (float(t_e.mean()) / float(t_n.mean()) - 1.0),
            "stops_mean": float(np.mean([b[d]["stops"] for b in both]))}


def _front(by: list[dict], *, share_equal_time: float = math.nan) -> dict:
    """The energy-time front (issue 30): the eco arm at each cruise-speed preference of the
    grid (the default's own trips and ``FRONT``'s), slowest first, with the human's point
    (its trip time, no saving) and the paper's measured saving as the reference; ``targets``:
    the default's (with ``share_equal_time``, the eco arm's share of the drivable optimum at the
    human's arrival time) and the slowest accepted setting's figures against issue 30's
    targets."""
    v_default = min(float(EadParams().eco_speed_mps), float(load_corridor().speed_limit_mps))
    pts = [_front_point(by, "eco", v_default, True)]
    pts += [_front_point(by, d, float(FRONT_DRIVING[d][1]["eco_cruise_mps"]), False) for d in FRONT]
    pts = sorted((p for p in pts if p is not None), key=lambda p: p["eco_cruise_mps"])
    t_h = mean_ci([b["normal"]["travel_time_s"] for b in by])
    human = {"trip_time_s_mean": t_h["mean"], "trip_time_s_ci95": list(t_h["ci95"]),
             "saving_pct_mean": 0.0}
    accepted = [p for p in pts if p["time_over_human_pct"] <= 100 * ACCEPTED_TIME_OVER_HUMAN]
    slow = [p for p in pts if p["time_over_human_pct"] <= 100 * SLOW_TIME_OVER_HUMAN]
    d = next(p for p in pts if p["default"]) if any(p["default"] for p in pts) else None
    slowest = min(slow, key=lambda p: p["eco_cruise_mps"]) if slow else None
    targets = {
        "default_setting": d["setting"] if d else None,
        "default_time_over_human_pct": d["time_over_human_pct"] if d else math.nan,
        "default_within_time": bool(d and d in accepted),
        "default_saving_ge_12pct": bool(d and d["saving_pct_mean"] >= 12.0),
        "default_ci_low_ge_9pct": bool(d and d["saving_pct_ci95"][0] >= 9.0),
        "default_worst_pair_ge_0": bool(d and d["worst_pair_saving_pct"] >= 0.0),
        # the default's share of the drivable optimum at the human's arrival time
        "default_share_of_optimum_equal_time": share_equal_time,
        "default_share_ge_0_8": bool(share_equal_time >= 0.8),
        "settings_within_time": [p["setting"] for p in accepted],
        "slowest_setting_within_12pct": slowest["setting"] if slowest else None,
        "slowest_saving_pct": slowest["saving_pct_mean"] if slowest else math.nan,
        "slowest_saving_ge_18pct": bool(slowest and slowest["saving_pct_mean"] >= 18.0)}
    return {"front": pts, "front_human": human, "paper_saving_pct": PAPER_SAVING_PCT,
            "front_targets": targets}


def _breakdown(by: list[dict]) -> dict:
    """Where the energy goes (``experiments.breakdown``): per trip kind the mean of each part,
    and per seed the eco trip's parts less those of each optimum of the same seed and of the
    normal trip (positive: the eco trip spends more there)."""
    kinds = [d for d in ("normal", "eco", *DP_DRIVINGS) if any(d in b for b in by)]
    parts = {d: [b[d]["breakdown"] for b in by if d in b and b[d].get("breakdown")] for d in kinds}
    mean = {d: {k: float(np.mean([x[k] for x in xs])) for k in BREAKDOWN_KEYS}
            for d, xs in parts.items() if xs}
    per_seed = []
    for b in by:
        e = b["eco"].get("breakdown")
        if not e:
            continue
        row = {"seed": b["eco"]["seed"]}
        for d in kinds:
            if d != "eco" and d in b and b[d].get("breakdown"):
                row[f"eco_minus_{d}"] = {k: e[k] - b[d]["breakdown"][k] for k in BREAKDOWN_KEYS}
        per_seed.append(row)
    return {"mean": mean, "per_seed": per_seed}


def _equal_time(mean: float, std: float, share: float, notes: list) -> dict:
    """The drivable optimum at the human's arrival time (driving ``optimal_equal_time``: the
    normal trip's time, end speed and windows): its mean saving over normal, the eco trips'
    share of it over the same pairs, and the windows each used."""
    return {"optimal_saving_equal_time_pct": mean, "optimal_saving_equal_time_pct_std": std,
            "share_of_optimum_equal_time": share, "dp_windows_equal_time": notes}


def _paper_protocol(by: list[dict]) -> dict | None:
    """The paper's test protocol: each pair's eco and normal trips driven again as fixed
    profiles by the same advice-following person (the driver follows a recorded trajectory on
    the tablet, as in the paper's road tests): the saving of the followed eco trajectory over
    the followed normal one, and the person's speed error on each (against the paper's table:
    eco 1.1-1.4 / 1.9-2.2 mph, normal 1.5-1.9 / 2.4-3.3 mph, mean abs / std)."""
    both = [b for b in by if all(d in b for d in FOLLOWED)]
    if not both:
        return None
    sav = np.array([_saving(b, "eco_followed", base="normal_followed") for b in both])
    st = pair_statistics(sav)
    return {"pairs": st["n"], "saving_pct_mean": st["mean"], "saving_pct_std": st["std"],
            "saving_pct_ci95": st["ci95"], "worst_pair_saving_pct": st["worst"],
            "speed_error_mph": {d.split("_")[0]: {"mean_abs": _mean_of(both, d, "speed_error_mean_abs_mph"),
                                                  "std": _mean_of(both, d, "speed_error_std_mph")}
                                for d in FOLLOWED},
            "paper_speed_error_mph": {"eco": {"mean_abs": [1.1, 1.4], "std": [1.9, 2.2]},
                                      "normal": {"mean_abs": [1.5, 1.9], "std": [2.4, 3.3]}}}


def _figure_data(pair: dict) -> dict:
    """The first seed's traces for the figures: the trips' at 1 s, the DP optima's own."""
    recs = pair["recs"]
    eco = recs["eco"]["figure"]
    fd = {"seed": pair["seed"], "signals": eco["signals"], "length_m": eco["length_m"]}
    for d, rec in recs.items():
        fd[d] = {k: rec["figure"][k] for k in ("t_s", "v_mps", "x_m") if k in rec["figure"]}
    return fd


def _saving(b: dict, d: str, per_km: bool = False, base: str = "normal") -> float:
    """Saving of trip ``d`` over the pair's ``base`` trip (its normal one), % (per trip or per km)."""
    e, e_n = b[d]["e_eq_mj"], b[base]["e_eq_mj"]
    if per_km:
        e, e_n = e / b[d]["distance_m"], e_n / b[base]["distance_m"]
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
        for d in DP_DRIVINGS:
            if d in b:
                row[f"{d}_saving_pct"] = _saving(b, d)
                row[f"{d}_stops"] = b[d]["stops"]
                row[f"{d}_time_s"] = b[d]["travel_time_s"]
        if all(d in b for d in FOLLOWED):
            row["followed_saving_pct"] = _saving(b, "eco_followed", base="normal_followed")
            for d in FOLLOWED:
                row[f"{d}_speed_error_mean_abs_mph"] = b[d]["speed_error_mean_abs_mph"]
        out.append(row)
    return out


def _aa_check(by: list[dict]) -> dict:
    """The A/A check, per seed: each arm's brain, recorded in its own trip (the eco advice as
    the previews it gave, the human's intention at each SUMO step), drives the other arm's trip
    (the same seed's traffic, plant, person and coupling); the E_eq difference (%) against the
    arm the brain came from (target: within 1 %: the arms differ in nothing but the brain)."""
    rows = []
    for b in by:
        r = {"seed": b["normal"]["seed"]}
        for d, arm in (("aa_eco_in_normal", "eco"), ("aa_normal_in_eco", "normal")):
            if d in b:
                r[f"{d}_diff_pct"] = 100.0 * (b[d]["e_eq_mj"] / b[arm]["e_eq_mj"] - 1.0)
                r[f"{d}_time_diff_s"] = b[d]["travel_time_s"] - b[arm]["travel_time_s"]
        rows.append(r)
    worst = {d: max((abs(r[f"{d}_diff_pct"]) for r in rows if f"{d}_diff_pct" in r),
                    default=float("nan")) for d in AA}
    within = all(abs(r[k]) <= 1.0 for r in rows for k in r if k.endswith("_diff_pct"))
    return {"per_seed": rows, "worst_abs_diff_pct": worst, "within_1pct": within,
            "n": sum(1 for r in rows if len(r) > 1)}


def _rde(by: list[dict]) -> dict:
    """The EU RDE dynamics indicators per trip and arm (``experiments.rde``), and the share of
    each arm's trips inside the bounds."""
    per, share = [], {}
    for d in LIVE:
        xs = [b[d]["rde"] for b in by if d in b and "rde" in b[d]]
        if not xs:
            continue
        share[d] = {"inside": sum(x["inside"] for x in xs), "n": len(xs),
                    **{k: float(np.mean([x[k] for x in xs])) for k in
                       ("va_pos95_m2ps3", "va_pos95_bound", "rpa_mps2", "rpa_bound",
                        "stops_per_km", "braking_per_km", "over_limit_share", "v_max_mps",
                        "mpg_e") if all(k in x for x in xs)}}
        per += [{"seed": b[d]["seed"], "driving": d, **b[d]["rde"]} for b in by if d in b]
    return {"summary": share, "per_trip": per}


def _sensitivity(by: list[dict]) -> dict:
    """The planner's saving against other human brains (SUMO's models at their defaults), with
    their trip times."""
    out = {}
    for d in SENSITIVITY:
        both = [b for b in by if d in b]
        if not both:
            continue
        sav = np.array([_saving(b, "eco", base=d) for b in both])
        st = pair_statistics(sav)
        out[d] = {"saving_pct_mean": st["mean"], "saving_pct_ci95": st["ci95"],
                  "worst_pair_saving_pct": st["worst"], "pairs": st["n"],
                  "trip_time_s_mean": _mean_of(both, d, "travel_time_s"),
                  "eco_trip_time_s_mean": _mean_of(both, "eco", "travel_time_s"),
                  "e_eq_mj_mean": _mean_of(both, d, "e_eq_mj")}
    return out


def _std_of(by: list[dict], driving: str, key: str) -> float:
    xs = [b[driving][key] for b in by if driving in b and key in b[driving]]
    return float(np.std(xs, ddof=1)) if len(xs) > 1 else float("nan")


def _mean_of(by: list[dict], driving: str, key: str) -> float:
    xs = [b[driving][key] for b in by if driving in b and key in b[driving]]
    return float(np.mean(xs)) if xs else float("nan")


def write_figures(result: dict, out_dir: Path) -> list[Path]:
    """The figures of a result (``figures.eco_driving``), each as a 300 dpi PNG and
    an SVG: the speed profiles over time and over distance with the signal phases at the stop
    lines (``figure_data``), and E_eq per trip and the savings with 95 % CIs (``runs``).
    Returns every file written."""
    return figures.eco_driving(result, out_dir)


def bench(*, runs: int = 2) -> dict:
    """Planner replan latency over the eco trips of a small experiment (the planner's share of
    each replanning tick, timed by the stack's timer), and that experiment's wall time."""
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


EXPERIMENT = _Experiment(GRID, aggregate=aggregate, write_figures=write_figures)
