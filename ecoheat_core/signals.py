"""Trip summary from what a car reports (``VehicleState`` samples) and the advice in force: the
same keys as ``ecoheat simulate``, computable in live and replay mode where no plant exists.

Differences from the plant-side summary, by construction: the blower air flow comes from the
identified blower map (not the true fan curve); the engine time forced on for heat is *estimated*
as engine-on time at standstill with the coolant below ``HEAT_IDLE_COOLANT_C`` (a real car does
not report why its engine runs).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from ecoheat_core import energy
from ecoheat_core.heating.dahp import p_dahp_w
from ecoheat_core.heating.models import BlowerMap
from ecoheat_core.types import VehicleState
from ecoheat_core.units import mps_to_mph

HEAT_IDLE_COOLANT_C = 70.0  # engine idling at a stop below this counts as heat-forced
STANDSTILL_MPS = 0.3


def summarize_states(states: Sequence[VehicleState], targets_mps: Sequence[float], *, dt_s: float,
                     blower: BlowerMap) -> dict:
    """Summary of a drive sampled every ``dt_s`` (each sample describes the step that ended at
    it). Invalid or non-finite samples are skipped and counted in ``invalid_samples``."""
    ok = [s.valid and all(math.isfinite(x) for x in (s.maf_gps, s.lambda_ratio, s.soc, s.t_ain_c,
                                                     s.speed_mps, s.coolant_c, s.w_bl_pct))
          and s.lambda_ratio > 0 for s in states]
    good = [s for s, g in zip(states, ok) if g]
    tgt = np.asarray([t for t, g in zip(targets_mps, ok) if g], float)
    if len(good) < 2:
        raise ValueError(f"need at least two valid samples, got {len(good)}")
    maf = np.array([s.maf_gps for s in good])
    lam = np.array([s.lambda_ratio for s in good])
    fuel_g = float(np.sum(energy.fuel_rate_gps(maf, lam)[1:]) * dt_s)
    fuel_j = fuel_g * 1e-3 * energy.LHV_J_PER_KG
    soc0, soc1 = good[0].soc, good[-1].soc
    v = np.array([s.speed_mps for s in good])
    on = np.array([s.engine_on for s in good], bool)
    cool = np.array([s.coolant_c for s in good])
    p = np.array([p_dahp_w(s.t_ain_c, s.ambient_c, blower.flow_kgps(s.w_bl_pct)) for s in good])
    err_mph = mps_to_mph(v - tgt) if tgt.size == v.size else np.full(v.size, math.nan)
    stopped = v < 0.1
    distance = good[-1].position_m - good[0].position_m
    return {
        "fuel_g": fuel_g,
        "fuel_mj": fuel_j * 1e-6,
        "e_eq_mj": energy.e_eq_j(fuel_j, soc0, soc1) * 1e-6,
        "soc_start": soc0,
        "soc_end": soc1,
        "e_dahe_mj": float(np.sum(p[1:]) * dt_s) * 1e-6,
        "engine_on_s": float(np.sum(on[1:]) * dt_s),
        "heat_forced_engine_on_s": float(np.sum((on & (v < STANDSTILL_MPS) & (cool < HEAT_IDLE_COOLANT_C))[1:]) * dt_s),
        "distance_m": distance,
        "duration_s": round(good[-1].t_s - good[0].t_s, 6),
        "l_per_100km": fuel_g * 1e-3 / 0.745 / (distance / 1e5) if distance > 0 else math.nan,
        "speed_error_mean_abs_mph": float(np.mean(np.abs(err_mph))),
        "speed_error_std_mph": float(np.std(err_mph)),
        "stops": int(np.sum(stopped[1:] & ~stopped[:-1])),
        "coolant_c_min": float(cool.min()),
        "cabin_c_mean": float(np.mean([s.cabin_c for s in good])),
        "invalid_samples": int(len(states) - len(good)),
    }
