"""System identification of the HVAC, as the paper did on the car: excite the HVAC inputs
sinusoidally while driving, log the vent temperature, and fit the paper's regression
``T_ain = a1 T_sp + a2 (T_sp - 15) T_cl + a3 T_sp^2 + a4`` by least squares; measure the blower
airflow at standstill for each PWM step to calibrate the blower map.

Only logged signals are used (setpoint, coolant, vent temperature with thermocouple noise, vent
air flow at standstill): the fitted models know nothing of the plant's heater-core physics.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

import numpy as np

from ecoheat_core.heating.models import BlowerMap, HvacModels, TainModel
from ecoheat_core.profiles import ProfileTarget, default_profile
from ecoheat_core.rates import TICK_S as PLANT_DT_S
from ecoheat_core.types import HvacCommand
from ecoheat_core.vehicle.driver import DriverModel
from ecoheat_core.vehicle.params import VehicleParams, load_vehicle_params
from ecoheat_core.vehicle.plant import Prius

THERMOCOUPLE_NOISE_C = 0.3
BLOWER_BREAKPOINTS_PCT = (10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0)
FIT_AMBIENTS_C = (-11.0, -6.0, -1.0, 4.0, 7.0)
HOLDOUT_AMBIENTS_C = (-8.0, 2.0)


@dataclass(frozen=True)
class Excitation:
    tsp_mid_c: float = 21.0
    tsp_amp_c: float = 3.5  # 17.5..24.5 C
    tsp_period_s: float = 90.0
    w_mid_pct: float = 40.0
    w_amp_pct: float = 28.0  # 12..68 %
    w_period_s: float = 57.0


def log_excitation(ambient_c: float, exc: Excitation, seed: int, params: VehicleParams,
                   coolant0_c: float = 85.0) -> dict[str, np.ndarray]:
    """Drive the built-in city trip with sinusoidal HVAC inputs; sample at 1 Hz."""
    prof = default_profile()
    target = ProfileTarget(prof.t_s, prof.v_mps)
    car = Prius(ambient_c=ambient_c, coolant0_c=coolant0_c, params=params)
    driver = DriverModel(seed=seed)
    rng = random.Random(seed)
    phase = rng.uniform(0, 2 * math.pi)
    out = {k: [] for k in ("tsp_c", "coolant_c", "t_ain_c", "w_bl_pct")}
    n = int(prof.duration_s / PLANT_DT_S)
    for k in range(n):
        t = k * PLANT_DT_S
        cmd = HvacCommand(t_s=t, tsp_c=exc.tsp_mid_c + exc.tsp_amp_c * math.sin(2 * math.pi * t / exc.tsp_period_s + phase),
                          w_bl_pct=exc.w_mid_pct + exc.w_amp_pct * math.sin(2 * math.pi * t / exc.w_period_s))
        car.step(PLANT_DT_S, driver.accel_cmd(t, car.v_mps, target), cmd)
        if k % 10 == 9 and t > 20.0:
            s = car.sensors()
            out["tsp_c"].append(s.tsp_c)
            out["coolant_c"].append(s.coolant_c)
            out["t_ain_c"].append(s.t_ain_c + rng.gauss(0.0, THERMOCOUPLE_NOISE_C))
            out["w_bl_pct"].append(s.w_bl_pct)
    return {k: np.asarray(v) for k, v in out.items()}


def fit_tain(logs: list[dict[str, np.ndarray]]) -> tuple[np.ndarray, float]:
    """Least squares of ``TainModel.features`` on the logged vent temperature: (a1..a4, RMSE)."""
    tsp = np.concatenate([d["tsp_c"] for d in logs])
    tcl = np.concatenate([d["coolant_c"] for d in logs])
    y = np.concatenate([d["t_ain_c"] for d in logs])
    x = TainModel.features(tsp, tcl)
    a, *_ = np.linalg.lstsq(x, y, rcond=None)
    rmse = float(np.sqrt(np.mean((x @ a - y) ** 2)))
    return a, rmse


def tain_rmse(model: TainModel, logs: list[dict[str, np.ndarray]]) -> float:
    err = np.concatenate([model.predict(d["tsp_c"], d["coolant_c"]) - np.asarray(d["t_ain_c"], float)
                          for d in logs])
    return float(np.sqrt(np.mean(np.square(err))))


def measure_blower_map(params: VehicleParams, ambient_c: float = 0.0) -> BlowerMap:
    """Vent air flow at standstill for each PWM breakpoint (a flow hood on the vents)."""
    flows = []
    for w in BLOWER_BREAKPOINTS_PCT:
        car = Prius(ambient_c=ambient_c, params=params)
        for k in range(30):
            car.step(PLANT_DT_S, 0.0, HvacCommand(t_s=k * PLANT_DT_S, tsp_c=23.0, w_bl_pct=w))
        flows.append(round(car.m_bl_kgps, 5))  # the flow hood reading
    return BlowerMap(w_bl_pct=BLOWER_BREAKPOINTS_PCT, m_bl_kgps=tuple(flows))


def identify(params: VehicleParams | None = None, seed: int = 1) -> tuple[HvacModels, dict]:
    """Run the identification experiments and return the fitted models and a report."""
    params = params or load_vehicle_params()
    fit_logs = [log_excitation(a, Excitation(), seed + i, params) for i, a in enumerate(FIT_AMBIENTS_C)]
    hold_exc = Excitation(tsp_period_s=70.0, w_period_s=41.0, tsp_mid_c=21.5, tsp_amp_c=2.5)
    hold_logs = [log_excitation(a, hold_exc, seed + 100 + i, params) for i, a in enumerate(HOLDOUT_AMBIENTS_C)]
    a, rmse_fit = fit_tain(fit_logs)
    model = TainModel.from_coeffs(a, rmse_fit_c=rmse_fit)
    rmse_hold = tain_rmse(model, hold_logs)
    model = TainModel.from_coeffs(a, rmse_fit_c=rmse_fit, rmse_holdout_c=rmse_hold)
    blower = measure_blower_map(params)
    report = {"fit_ambients_c": list(FIT_AMBIENTS_C), "holdout_ambients_c": list(HOLDOUT_AMBIENTS_C),
              "samples_fit": int(sum(len(d["tsp_c"]) for d in fit_logs)),
              "samples_holdout": int(sum(len(d["tsp_c"]) for d in hold_logs)),
              "thermocouple_noise_c": THERMOCOUPLE_NOISE_C, "seed": seed,
              "rmse_fit_c": rmse_fit, "rmse_holdout_c": rmse_hold}
    return HvacModels(tain=model, blower=blower, source="ecoheat sysid"), report
