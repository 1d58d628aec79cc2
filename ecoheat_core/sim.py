"""Closed-loop trip simulation: target profile -> driver model -> plant, with the heating
controller at 1 Hz seeing only the car's signals and the speed preview."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ecoheat_core import energy
from ecoheat_core.heating.constant import ConstantHeating
from ecoheat_core.heating.registry import make_heating
from ecoheat_core.lookup import interp_held
from ecoheat_core.profiles import Profile, default_profile as _default_profile, validate
from ecoheat_core.types import HvacCommand, SpeedPreview, VehicleState
from ecoheat_core.units import mps_to_mph
from ecoheat_core.vehicle.driver import DriverModel
from ecoheat_core.vehicle.params import VehicleParams, load_vehicle_params
from ecoheat_core.vehicle.plant import Prius

PLANT_DT_S = 0.1
CONTROL_PERIOD_STEPS = 10  # heating controller at 1 Hz
PREVIEW_HORIZON_S = 30.0

# trace columns, in file order
TRACE_COLUMNS = ("t_s", "v_mps", "v_target_mps", "accel_mps2", "position_m", "engine_on", "heat_forced", "heat_request",
                 "engine_speed_rpm", "engine_power_w", "mg1_speed_rpm", "mg2_speed_rpm", "fuel_rate_gps",
                 "maf_gps", "lambda_ratio", "soc", "p_batt_w", "coolant_c", "cabin_c", "t_ain_c", "tsp_c",
                 "w_bl_pct", "m_bl_kgps", "p_dahp_w", "q_coolant_in_w", "q_heater_w", "hvac_valid")


def default_profile() -> tuple[np.ndarray, np.ndarray]:
    p = _default_profile()
    return p.t_s, p.v_mps


class ProfileTarget:
    """Fast scalar interpolation of a target profile (held at its ends)."""

    def __init__(self, t_s: np.ndarray, v_mps: np.ndarray) -> None:
        self.t = [float(x) for x in t_s]
        self.v = [float(x) for x in v_mps]

    def __call__(self, t_s: float) -> float:
        return interp_held(t_s, self.t, self.v)


def preview_from_profile(t_s, v_mps, t_now_s: float, horizon_s: float = PREVIEW_HORIZON_S,
                         dt_s: float = 1.0, target: ProfileTarget | None = None) -> SpeedPreview:
    """The planned speed from ``t_now_s`` on, as a known-a-priori profile gives it (the paper's
    eco-heating experiments)."""
    f = target or ProfileTarget(t_s, v_mps)
    n = int(round(horizon_s / dt_s)) + 1
    return SpeedPreview(t0_s=t_now_s, dt_s=dt_s, v_mps=tuple(f(t_now_s + k * dt_s) for k in range(n)))


@dataclass
class SimResult:
    summary: dict
    trace: dict[str, np.ndarray]
    ledger: dict = field(default_factory=dict)
    final: dict = field(default_factory=dict)


def summarize(trace: dict[str, np.ndarray], *, ambient_c: float, params: VehicleParams,
              dt_s: float = PLANT_DT_S, soc_start: float) -> dict:
    """The trip summary from the recorded signals alone (the paper's accounting)."""
    pt = params.powertrain
    fuel_gps = energy.fuel_rate_gps(trace["maf_gps"], trace["lambda_ratio"], pt.afr_stoich)
    fuel_g = energy.integrate_steps(dt_s, fuel_gps)
    fuel_j = fuel_g * 1e-3 * pt.fuel_lhv_j_per_kg
    soc_end = float(trace["soc"][-1])
    e_eq = energy.e_eq_j(fuel_j, soc_start, soc_end, e_batt_j=pt.battery_capacity_wh * 3600.0)
    p_dahp = energy.p_dahp_w(trace["t_ain_c"], ambient_c, trace["m_bl_kgps"])
    err_mph = mps_to_mph(trace["v_mps"] - trace["v_target_mps"])
    distance = float(trace["position_m"][-1])
    engine_on = trace["engine_on"].astype(bool)
    heat_forced = trace["heat_forced"].astype(bool)
    v = trace["v_mps"]
    stopped = v < 0.1
    stops = int(np.sum(stopped[1:] & ~stopped[:-1]))
    return {
        "ambient_c": ambient_c,
        "heat_forced_periods": heat_forced_periods(trace),
        "fuel_g": fuel_g,
        "fuel_mj": fuel_j * 1e-6,
        "e_eq_mj": e_eq * 1e-6,
        "soc_start": soc_start,
        "soc_end": soc_end,
        "e_dahe_mj": energy.integrate_steps(dt_s, p_dahp) * 1e-6,
        "engine_on_s": float(np.sum(engine_on) * dt_s),
        "heat_forced_engine_on_s": float(np.sum(engine_on & heat_forced) * dt_s),
        "distance_m": distance,
        "duration_s": round(float(trace["t_s"][-1]), 6),
        "l_per_100km": fuel_g * 1e-3 / pt.fuel_density_kg_per_l / (distance / 1e5) if distance > 0 else math.nan,
        "speed_error_mean_abs_mph": float(np.mean(np.abs(err_mph))),
        "speed_error_std_mph": float(np.std(err_mph)),
        "stops": stops,
        "coolant_c_min": float(np.min(trace["coolant_c"])),
        "coolant_c_end": float(trace["coolant_c"][-1]),
        "cabin_c_mean": float(np.mean(trace["cabin_c"])),
        "cabin_c_end": float(trace["cabin_c"][-1]),
        "hvac_invalid_s": float(np.sum(~trace["hvac_valid"].astype(bool)) * dt_s),
    }


def heat_forced_periods(trace: dict[str, np.ndarray]) -> int:
    """Number of heat-request intervals (coolant below the engine-on threshold until recovered)
    in which the engine actually ran for heat."""
    req = trace["heat_request"].astype(bool)
    forced = trace["heat_forced"].astype(bool) & trace["engine_on"].astype(bool)
    n, inside, used = 0, False, False
    for r, f in zip(req, forced):
        if r and not inside:
            inside, used = True, False
        if inside and f:
            used = True
        if inside and not r:
            n += used
            inside = False
    return n + (inside and used)


def _safe_command(controller, state: VehicleState, preview: SpeedPreview | None,
                  fallback: ConstantHeating) -> HvacCommand:
    """A controller must never stop the car: an exception becomes the baseline, flagged."""
    try:
        cmd = controller.command(state, preview)
        if not (math.isfinite(cmd.tsp_c) and math.isfinite(cmd.w_bl_pct)):
            raise ValueError("non-finite command")
        return cmd
    except Exception as exc:  # noqa: BLE001 - the loop must survive any controller fault
        base = fallback.command(state, preview)
        return HvacCommand(t_s=state.t_s, tsp_c=base.tsp_c, w_bl_pct=base.w_bl_pct, mode="fallback",
                           valid=False, reason=f"controller error: {exc}")


def simulate_profile(t_s, v_mps, *, ambient_c: float, heating="constant", seed: int = 0,
                     coolant0_c: float | None = None, cabin0_c: float | None = None,
                     soc0: float | None = None, params: VehicleParams | None = None,
                     duration_s: float | None = None,
                     on_control: Callable[[VehicleState, SpeedPreview, HvacCommand], None] | None = None) -> SimResult:
    """Drive a target profile with the driver model and the plant at 10 Hz.

    ``heating`` is a mode name (see ``heating.registry``) or a controller object with
    ``command(state, preview) -> HvacCommand``; it runs at 1 Hz with a 30 s preview of the profile.
    """
    prof: Profile = validate(t_s, v_mps, source="profile")
    params = params or load_vehicle_params()
    controller = make_heating(heating) if isinstance(heating, str) else heating
    baseline = ConstantHeating()
    car = Prius(ambient_c=ambient_c, soc0=soc0, coolant0_c=coolant0_c, cabin0_c=cabin0_c, params=params)
    driver = DriverModel(seed=seed)
    target = ProfileTarget(prof.t_s, prof.v_mps)
    t_end = prof.duration_s if duration_s is None else duration_s
    n = int(round(t_end / PLANT_DT_S))
    soc_start = car.soc
    rows: dict[str, list] = {c: [] for c in TRACE_COLUMNS}
    cmd: HvacCommand | None = None
    for k in range(n):
        t = k * PLANT_DT_S
        if k % CONTROL_PERIOD_STEPS == 0:
            state = car.sensors()
            preview = preview_from_profile(prof.t_s, prof.v_mps, t, target=target)
            cmd = _safe_command(controller, state, preview, baseline)
            if on_control is not None:
                on_control(state, preview, cmd)
        a = driver.accel_cmd(t, car.v_mps, target)
        row = car.step(PLANT_DT_S, a, cmd)
        row["v_target_mps"] = target(row["t_s"])
        row["hvac_valid"] = cmd.valid
        for c in TRACE_COLUMNS:
            rows[c].append(row[c])
    trace = {c: np.asarray(rows[c]) for c in TRACE_COLUMNS}
    summary = summarize(trace, ambient_c=ambient_c, params=params, soc_start=soc_start)
    summary["heating"] = getattr(controller, "name", type(controller).__name__)
    summary["seed"] = seed
    summary["hvac_rejected_commands"] = car.hvac_rejected
    final = {"kinetic_j": car.kinetic_energy_j(), "coolant_j": car.coolant_energy_j(),
             "cabin_j": car.cabin_energy_j()}
    return SimResult(summary=summary, trace=trace, ledger=vars(car.ledger).copy(), final=final)
