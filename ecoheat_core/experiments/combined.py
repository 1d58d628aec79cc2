"""Combined experiment: normal driving + constant heating vs eco-driving + eco-heating, in closed
loop through the shared loop.

Each run is one seed: four trips through the product's loop on the SUMO corridor with the same
traffic (same seed): normal + constant, eco + constant, eco + eco (the paper's MPC), eco +
eco-predictive. On the eco trips the heating MPC runs on the eco planner's own preview (its
speed plan and its green windows: ``IntersectionPlan.window``, from which the predictive MPC
takes the stop's expected length). Savings on the SOC-corrected fuel energy E_eq (the paper:
> 19 %); the decomposition (eco-driving alone, eco-heating alone on the eco trip) beside it.

Eco-heating counts at parity only (``heating.comfort.parity`` with ``unequal_length``: the trips
differ in length, so the mean delivered power E_DAHE / trip time is compared), eco + eco heating
against eco + constant heating of the same seed. The combined saving is reported over all runs
and over the runs at parity. ``trips`` replaces the corridor by given profiles (tests).
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

AMBIENT_C = -8.0  # the combined case: all seeds at -8 C
CASES = {"normal_constant": ("normal", "constant"), "eco_constant": ("eco", "constant"),
         "eco_eco": ("eco", "eco"), "eco_predictive": ("eco", "eco-predictive")}
KEPT = ("e_eq_mj", "fuel_g", "e_dahe_mj", "heat_forced_engine_on_s", "cabin_c_mean", "distance_m",
        "duration_s")
HEATING_OF = {"eco_eco": "", "eco_predictive": "predictive_"}  # case -> key prefix


def _trip(driving: str, heating: str, seed: int, ambient_c: float, trips, out_dir, *,
          penetration: float = 0.3, start: dict | None = None):
    from ecoheat_core.experiments.trips import corridor_params, run_keyed
    from ecoheat_core.loop.run import profile_params

    start = start or {}
    if trips is None:
        params = corridor_params(driving, seed, ambient_c=ambient_c, heating=heating,
                                 penetration=penetration, **start)
    else:
        t, v = trips(driving, seed)
        params = profile_params(t, v, ambient_c=ambient_c, heating=heating, seed=seed,
                                label=f"given-{driving}", **start)
    return run_keyed(params, out_dir=out_dir, record_trace=True)


def _case_figures(run, comfort_from_s: float | None) -> dict:
    """The kept summary figures, comfort after the warm-up (``comfort_from_s``) with the plant's
    interior node as MRT, standstill heat-forced fuel."""
    from ecoheat_core.experiments.eco_heating import trip_metrics

    m = trip_metrics(run, comfort_from_s=comfort_from_s)
    out = {k: float(run.summary[k]) for k in KEPT}
    out.update({k: m[k] for k in ("heat_idle_fuel_g", "heat_idle_s", "comfort", "heat_balance")})
    out["tick_log"] = run.summary.get("tick_log")
    for k in ("fallback_count", "bad_preview_count"):
        if k in m:
            out[k] = m[k]
    return out


def run_case_set(seed: int, ambient_c: float, trips=None, out_dir=None, *,
                 penetration: float = 0.3, start: dict | None = None) -> dict:
    """The four cases of one seed and ambient (one row; ``error`` instead if a trip fails).
    Comfort counts after the warm-up: 100 s from a warm start; from a cold start or a partial
    soak, once eco + constant heating's cabin first reaches the floor
    (``heating.comfort.warmup_end_s``)."""
    from ecoheat_core.heating.comfort import parity, warmup_end_s

    start = start or {}
    try:
        runs = {key: _trip(driving, heating, seed, ambient_c, trips, out_dir,
                           penetration=penetration, start=start)
                for key, (driving, heating) in CASES.items()}
        ref = runs["eco_constant"].trace
        t_from = warmup_end_s(bool(start.get("cold_start")) or start.get("soak_min") is not None,
                              ref["t_s"], ref["cabin_c"])
        e = {key: _case_figures(r, t_from) for key, r in runs.items()}
    except Exception as exc:  # one broken seed must not lose the experiment
        return {"seed": seed, "ambient_c": ambient_c, "error": f"{type(exc).__name__}: {exc}"}

    def pct(a, b, per_km=False):
        ea, eb = e[a]["e_eq_mj"], e[b]["e_eq_mj"]
        if per_km:
            ea, eb = ea / e[a]["distance_m"], eb / e[b]["distance_m"]
        return (eb - ea) / eb * 100.0

    row = {"seed": seed, "ambient_c": ambient_c, **e,
           "saving_pct": pct("eco_eco", "normal_constant"),
           "saving_per_km_pct": pct("eco_eco", "normal_constant", per_km=True),
           "predictive_saving_pct": pct("eco_predictive", "normal_constant"),
           "eco_driving_saving_pct": pct("eco_constant", "normal_constant"),
           "eco_heating_saving_pct": pct("eco_eco", "eco_constant"),
           "predictive_eco_heating_saving_pct": pct("eco_predictive", "eco_constant")}
    for case, key in HEATING_OF.items():
        par = parity(e[case], e["eco_constant"], unequal_length=True)
        row[f"{key}parity_ok"] = par["parity_ok"]
        row[f"{key}parity_failed"] = par["failed"]
        row[f"{key}parity"] = par
    return row


class _Case:
    def __init__(self, trips, out_dir, **kw) -> None:
        self.trips, self.out_dir, self.kw = trips, out_dir, kw

    def __call__(self, item) -> dict:
        return run_case_set(item[0], item[1], self.trips, self.out_dir, **self.kw)


def run(*, runs: int = 10, seed: int = 0, progress: bool = False,
        trips: Callable[[str, int], tuple] | None = None, out_dir=None,
        workers: int | None = None, ambient_c: float = AMBIENT_C,
        ambient_span_c: tuple[float, float] | None = None, penetration: float = 0.3,
        cold_start: bool = False, soak_min: float | None = None) -> dict:
    """``runs`` seeds at ``ambient_c`` (or spread over ``ambient_span_c``). ``trips(driving,
    seed) -> (t_s, v_mps)``: profiles instead of the corridor (then serial: a function is not
    sent to worker processes)."""
    import os

    from ecoheat_core.experiments.eco_driving import pair_statistics
    from ecoheat_core.experiments.trips import pool_map

    if runs < 1:
        raise ValueError("runs must be >= 1")
    if ambient_span_c is not None:
        ambients = np.linspace(*ambient_span_c, runs) if runs > 1 else np.array([ambient_c])
    else:
        ambients = np.full(runs, float(ambient_c))
    items = [(seed + i, float(ambients[i])) for i in range(runs)]
    workers = 1 if trips is not None else (workers or min(os.cpu_count() or 1, runs))
    start = {"cold_start": cold_start, "soak_min": soak_min}
    results = pool_map(_Case(trips, None if out_dir is None else str(out_dir),
                             penetration=penetration, start=start), items, workers,
                       progress=progress, desc="combined", unit="run")
    rows = [r for r in results if "error" not in r]
    failed = [r for r in results if "error" in r]
    if not rows:
        raise RuntimeError(f"every run failed: {failed}")

    def mean(k, sel=None):
        vals = [r[k] for r in (sel if sel is not None else rows)
                if r[k] is not None and math.isfinite(r[k])]
        return float(np.mean(vals)) if vals else None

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
                "eco_heating_saving_pct_mean": mean(
                    "eco_heating_saving_pct" if key == "" else "predictive_eco_heating_saving_pct",
                    sel)}

    return {"runs": rows, "failed": failed, "saving_pct": st["mean"], "saving_pct_std": st["std"],
            "saving_pct_ci95": st["ci95"], "saving_per_km_pct_mean": st_km["mean"],
            "saving_per_km_pct_ci95": st_km["ci95"],
            "predictive_saving_pct": mean("predictive_saving_pct"),
            "eco_driving_saving_pct": mean("eco_driving_saving_pct"),
            "eco_heating_saving_pct": mean("eco_heating_saving_pct"),
            "predictive_eco_heating_saving_pct": mean("predictive_eco_heating_saving_pct"),
            "at_parity": {"eco": at_parity("", "saving_pct"),
                          "eco-predictive": at_parity("predictive_", "predictive_saving_pct")},
            "not_at_parity": {m: [{"seed": r["seed"], "failed": r[f"{k}parity_failed"]}
                                  for r in rows if not r[f"{k}parity_ok"]]
                              for m, k in (("eco", ""), ("eco-predictive", "predictive_"))},
            "target_pct": 19.0,
            "config": {"runs": runs, "seed": seed, "scenario": "given" if trips else "corridor",
                       "ambients_c": [float(a) for a in ambients], "workers": workers,
                       "penetration": penetration, "start": start}}
