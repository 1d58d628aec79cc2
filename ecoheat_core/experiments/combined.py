"""Combined experiment: normal driving + constant heating vs eco-driving + eco-heating.

Each run is one seed: the corridor trip driven normally (human driver model, no V2I) and with the
eco planner, both from ``experiments.eco_driving.corridor_trip(driving, seed)``, at one ambient of
a fixed spread over -11..+7 C. Savings on the SOC-corrected fuel energy E_eq (the paper: > 19 %).
The decomposition (eco-driving alone, eco-heating alone on the eco trip) is reported beside it.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from ecoheat_core.experiments.eco_heating import make_controller, resolve_models

AMBIENT_SPAN_C = (-11.0, 7.0)


def _corridor_trips(driving: str, seed: int):
    from ecoheat_core.experiments.eco_driving import corridor_trip
    trip = corridor_trip(driving, seed)
    return np.asarray(trip.t_s, float), np.asarray(trip.v_mps, float)


def run(*, runs: int = 5, seed: int = 0, progress: bool = False,
        trips: Callable[[str, int], tuple] | None = None, models=None, beta=None,
        coolant_model=None) -> dict:
    """``trips(driving, seed) -> (t_s, v_mps)`` with driving "normal" | "eco" (default: the
    SUMO corridor of the eco-driving part; ValueError if that is unavailable)."""
    from ecoheat_core.sim import simulate_profile

    if runs < 1:
        raise ValueError("runs must be >= 1")
    if trips is None:
        try:
            from ecoheat_core.experiments import eco_driving  # noqa: F401
        except ImportError as exc:
            raise ValueError(f"combined experiment needs the corridor trips "
                             f"(ecoheat_core.experiments.eco_driving): {exc}") from None
        trips = _corridor_trips
    models, beta, cm, notes = resolve_models(models, beta, coolant_model)
    ambients = np.linspace(*AMBIENT_SPAN_C, runs) if runs > 1 else np.array([-4.0])
    rows = []
    for i in range(runs):
        s, amb = seed + i, float(ambients[i])
        tn, vn = trips("normal", s)
        te, ve = trips("eco", s)
        e = {}
        for key, (t, v, mode) in {"normal_constant": (tn, vn, "constant"),
                                  "eco_constant": (te, ve, "constant"),
                                  "eco_eco": (te, ve, "eco"),
                                  "eco_predictive": (te, ve, "eco-predictive")}.items():
            res = simulate_profile(t, v, ambient_c=amb, heating=make_controller(mode, models, beta, cm),
                                   seed=s)
            e[key] = {k: float(res.summary[k]) for k in ("e_eq_mj", "fuel_g", "e_dahe_mj",
                                                         "heat_forced_engine_on_s", "cabin_c_mean")}
        base = e["normal_constant"]["e_eq_mj"]
        row = {"seed": s, "ambient_c": amb, **e,
               "saving_pct": (base - e["eco_eco"]["e_eq_mj"]) / base * 100.0,
               "predictive_saving_pct": (base - e["eco_predictive"]["e_eq_mj"]) / base * 100.0,
               "eco_driving_saving_pct": (base - e["eco_constant"]["e_eq_mj"]) / base * 100.0,
               "eco_heating_saving_pct": (e["eco_constant"]["e_eq_mj"] - e["eco_eco"]["e_eq_mj"])
               / e["eco_constant"]["e_eq_mj"] * 100.0}
        rows.append(row)
        if progress:
            print(f"run {i} (seed {s}, {amb:+.1f} C): combined {row['saving_pct']:+.2f} % "
                  f"(eco-driving {row['eco_driving_saving_pct']:+.2f} %, eco-heating "
                  f"{row['eco_heating_saving_pct']:+.2f} %)")

    def mean(k):
        vals = [r[k] for r in rows if r[k] is not None and math.isfinite(r[k])]
        return float(np.mean(vals)) if vals else None

    return {"runs": rows, "saving_pct": mean("saving_pct"),
            "predictive_saving_pct": mean("predictive_saving_pct"),
            "eco_driving_saving_pct": mean("eco_driving_saving_pct"),
            "eco_heating_saving_pct": mean("eco_heating_saving_pct"),
            "models": notes, "config": {"runs": runs, "seed": seed,
                                        "ambients_c": [float(a) for a in ambients]}}
