"""Combined experiment: normal driving + constant heating vs eco-driving + eco-heating, in closed
loop through the shared loop.

Each run is one seed: five trips through the product's loop on the SUMO corridor with the same
traffic (same seed): normal + constant, eco + constant, eco + eco (the paper's MPC), eco +
eco-predictive, eco + eco-bank. On the eco trips the heating MPC runs on the eco planner's own preview (its
speed plan and its green windows: ``IntersectionPlan.window``, from which the predictive MPC
takes the stop's expected length). Savings on the SOC-corrected fuel energy E_eq at the plant's
identified battery rate, with the kinetic energy at the corridor's end credited
(``trips.end_state_credit``; the paper: > 19 %), each case's trip time beside; the decomposition (eco-driving alone, eco-heating alone on the eco trip) beside it.

Eco-heating counts at parity only (``heating.comfort.parity`` with ``unequal_length``: the trips
differ in length, so the mean delivered power E_DAHE / trip time is compared), eco + eco heating
against eco + constant heating of the same seed. The combined saving is reported over all runs
and over the runs at parity. ``trips`` replaces the corridor by given profiles (tests).

The experiment is a grid (``sweep/grids/combined.toml``: the four cases x seeds), run by the
sweep's machinery; ``EXPERIMENT`` is its spec (each trip's record, ``aggregate`` from the rows to
the result), which ``run()`` and ``ecoheat sweep`` both use.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ecoheat_core import figures
from ecoheat_core.experiments.eco_heating import trip_metrics
from ecoheat_core.experiments.spec import ComfortReferenced
from ecoheat_core.experiments.tasks import TRIPS
from ecoheat_core.experiments.trips import check_seed_range, end_state_credit
from ecoheat_core.heating.comfort import parity
from ecoheat_core.stats import pair_statistics
from ecoheat_core.sweep.grid import load_grid
from ecoheat_core.sweep.run import run_experiment
from ecoheat_core.sweep.tasks import record_of

AMBIENT_C = -8.0  # the combined case: all seeds at -8 C
CASES = {"normal_constant": ("normal", "constant"), "eco_constant": ("eco", "constant"),
         "eco_eco": ("eco", "eco"), "eco_predictive": ("eco", "eco-predictive"),
         "eco_bank": ("eco", "eco-bank")}
KEPT = ("e_eq_mj", "fuel_g", "e_dahe_mj", "heat_forced_engine_on_s", "cabin_c_mean", "distance_m",
        "duration_s")
# case -> key prefix of its figures (the paper's MPC's are unprefixed: saving_pct, ...)
HEATING_OF = {"eco_eco": "", "eco_predictive": "predictive_", "eco_bank": "bank_"}


def _case_figures(run, comfort_from_s: float | None) -> dict:
    """The kept summary figures, comfort after the warm-up (``comfort_from_s``) with the plant's
    interior node as MRT, standstill heat-forced fuel."""
    m = trip_metrics(run, comfort_from_s=comfort_from_s)
    out = {k: float(run.summary[k]) for k in KEPT}
    out.update(end_state_credit(run))  # E_eq with the end's kinetic energy credited
    out.update(nec_pct_of_fuel=float(run.summary["nec_pct_of_fuel"]),
               within_j1711=bool(run.summary["within_j1711"]))
    out.update({k: m[k] for k in ("heat_idle_fuel_g", "heat_idle_s", "comfort", "heat_balance")})
    out["tick_log"] = run.summary.get("tick_log")
    for k in ("fallback_count", "bad_preview_count"):
        if k in m:
            out[k] = m[k]
    return out


def _case_of(task) -> str:
    key = (task.get("driving"), task.get("heating"))
    for case, dh in CASES.items():
        if dh == key:
            return case
    raise ValueError(f"combined: no case is driving {key[0]} with heating {key[1]}")


def _warm_start(task) -> bool:
    return not (bool(task.get("cold_start")) or task.get("soak_min") is not None)


class _Experiment(ComfortReferenced):
    """The combined experiment's spec. Every case depends on eco + constant heating of its seed,
    the comfort reference (a cold start or a partial soak counts as cold)."""

    reference = "eco + constant heating"

    def is_reference(self, task) -> bool:
        return _case_of(task) == "eco_constant"

    def cold(self, task) -> bool:
        return not _warm_start(task)

    def record(self, task, run, info: dict, payload) -> dict:
        t_from = self.comfort_from_s(task, run, payload)
        return {"case": _case_of(task), "comfort_from_s": t_from,
                "figures": _case_figures(run, t_from)}



def grid(*, runs: int | None = None, seed: int = 0, ambient_c: float | None = None,
         penetration: float | None = None, cold_start: bool = False,
         soak_min: float | None = None, trips: dict | None = None):
    """The experiment's grid (``sweep/grids/combined.toml``) with the CLI's flags as axis
    overrides. ``trips``: ``{"normal": PROFILE, "eco": PROFILE}`` (built-in names or CSV files)
    driven instead of the corridor (tests)."""
    check_seed_range(runs, seed, penetration)
    g = load_grid("combined", TRIPS)
    n = runs if runs is not None else len(g.axes["seed"])
    over = {"seed": range(seed, seed + n), "cold_start": [bool(cold_start)]}
    for axis, v in (("penetration", penetration), ("ambient_c", ambient_c), ("soak_min", soak_min)):
        if v is not None:
            over[axis] = [v]
    g = g.with_axes(**over)
    if trips is not None:
        cases = [{"driving": d, "heating": h, "profile": str(trips[d])} for d, h in CASES.values()]
        g = dataclasses.replace(g, trip="profile:", depends_on={
            "driving": "eco", "heating": "constant", "profile": str(trips["eco"])})
        g = g.with_axes(cases=cases)
    return g


def run(*, runs: int = 10, seed: int = 0, progress: bool = False, trips: dict | None = None,
        out_dir=None, workers: int | None = None, ambient_c: float = AMBIENT_C,
        penetration: float = 0.3, cold_start: bool = False, soak_min: float | None = None) -> dict:
    """``runs`` seeds at ``ambient_c``: the experiment's grid with these settings on the sweep's
    local executor; the result (``aggregate``). ``trips``: profiles instead of the corridor
    (``grid``). With ``out_dir`` the sweep's rows and every trip's tick log go there."""
    g = grid(runs=runs, seed=seed, ambient_c=ambient_c, penetration=penetration,
             cold_start=cold_start, soak_min=soak_min, trips=trips)
    return run_experiment(g, EXPERIMENT, out_dir=out_dir, workers=workers, progress=progress)


def _case_row(seed: int, ambient_c: float, e: dict) -> dict:
    """One seed's row from its cases' figures: the savings and heating parity."""
    def pct(a, b, per_km=False):
        ea, eb = e[a]["e_eq_mj"], e[b]["e_eq_mj"]
        if per_km:
            ea, eb = ea / e[a]["distance_m"], eb / e[b]["distance_m"]
        return (eb - ea) / eb * 100.0

    row = {"seed": seed, "ambient_c": ambient_c, **e,
           "saving_per_km_pct": pct("eco_eco", "normal_constant", per_km=True),
           "eco_driving_saving_pct": pct("eco_constant", "normal_constant")}
    for case, key in HEATING_OF.items():
        row[f"{key}saving_pct"] = pct(case, "normal_constant")
        row[f"{key}eco_heating_saving_pct"] = pct(case, "eco_constant")
        par = parity(e[case], e["eco_constant"], unequal_length=True)
        row[f"{key}parity_ok"] = par["parity_ok"]
        row[f"{key}parity_failed"] = par["failed"]
        row[f"{key}parity"] = par
    return row


def aggregate(grid, rows: list[dict], meta: dict) -> dict:
    """The result from the grid's rows: per seed its four cases (a seed with a failed trip is
    listed under ``failed`` with the reason), the savings over the seeds, at parity and not."""
    ambient = float(grid.single("ambient_c"))
    start = {"cold_start": grid.single("cold_start"), "soak_min": grid.single("soak_min")}
    seeds = sorted({int(s["seed"]) for s in grid.settings()})
    by_seed: dict = {}
    for r in rows:
        by_seed.setdefault(int(r["seed"]), {})[(r["driving"], r["heating"])] = r
    results = []
    for sd in seeds:
        got = by_seed.get(sd, {})
        err = next((got[dh]["error"] if dh in got else f"case {case} did not run"
                    for case, dh in CASES.items() if dh not in got or got[dh]["status"] != "ok"),
                   None)
        if err is not None:
            results.append({"seed": sd, "ambient_c": ambient, "error": err})
            continue
        e = {case: record_of(got[dh])["figures"] for case, dh in CASES.items()}
        results.append(_case_row(sd, ambient, e))
    rows = [r for r in results if "error" not in r]
    failed = [r for r in results if "error" in r]
    if not rows:
        raise RuntimeError(f"every run failed: {failed}")

    def mean(k, sel=None):
        vals = [r[k] for r in (sel if sel is not None else rows)
                if r[k] is not None and math.isfinite(r[k])]
        return float(np.mean(vals)) if vals else None

    def mean_of_case(case, k):
        return float(np.mean([r[case][k] for r in rows]))

    st = pair_statistics([r["saving_pct"] for r in rows])
    st_km = pair_statistics([r["saving_per_km_pct"] for r in rows])
    at = {key: [r for r in rows if r[f"{key}parity_ok"]] for key in HEATING_OF.values()}

    def at_parity(key, saving):
        sel = at[key]
        if not sel:
            return {"n_at_parity": 0, "n_not_at_parity": len(rows), "saving_pct_mean": None,
                    "ci95": None}
        s = pair_statistics([r[saving] for r in sel])
        return {"n_at_parity": len(sel), "n_not_at_parity": len(rows) - len(sel),
                "saving_pct_mean": s["mean"], "ci95": s["ci95"],
                "eco_heating_saving_pct_mean": mean(f"{key}eco_heating_saving_pct", sel)}

    modes = {CASES[case][1]: key for case, key in HEATING_OF.items()}  # mode -> key prefix

    return {"runs": rows, "failed": failed, "saving_pct": st["mean"], "saving_pct_std": st["std"],
            "saving_pct_ci95": st["ci95"], "saving_per_km_pct_mean": st_km["mean"],
            "saving_per_km_pct_ci95": st_km["ci95"],
            "eco_driving_saving_pct": mean("eco_driving_saving_pct"),
            **{f"{k}saving_pct": mean(f"{k}saving_pct") for k in HEATING_OF.values() if k},
            **{f"{k}eco_heating_saving_pct": mean(f"{k}eco_heating_saving_pct")
               for k in HEATING_OF.values()},
            "at_parity": {m: at_parity(k, f"{k}saving_pct") for m, k in modes.items()},
            "not_at_parity": {m: [{"seed": r["seed"], "failed": r[f"{k}parity_failed"]}
                                  for r in rows if not r[f"{k}parity_ok"]]
                              for m, k in modes.items()},
            "trip_time_s": {c: mean_of_case(c, "duration_s") for c in CASES},
            "e_eq_raw_mj_mean": {c: mean_of_case(c, "e_eq_raw_mj") for c in CASES},
            "target_pct": 19.0,
            "config": {"runs": len(seeds), "seed": seeds[0],
                       "scenario": "given" if grid.trip.startswith("profile") else "corridor",
                       "ambients_c": [ambient] * len(seeds), "workers": meta.get("workers"),
                       "penetration": grid.single("penetration"), "start": start}}


def write_figures(result: dict, out_dir) -> list:
    """The combined saving and its decomposition (eco-driving alone, eco-heating alone), means
    with 95 % CIs over the runs, the paper's target beside (``figures``), as a
    300 dpi PNG and an SVG. Returns the files written."""
    return figures.combined_savings(result, out_dir)


EXPERIMENT = _Experiment("combined", aggregate=aggregate, write_figures=write_figures)
