"""Quasi-static energy model of the simulated Prius, for the DP benchmark of eco-driving.

This is the one place where an optimizer may use the plant's parameters: the optimal benchmark is
defined as the best plan *for this powertrain* (same vehicle, same trip time). It maps speed and
acceleration to a fuel-equivalent power, W: battery energy is valued at the fuel it costs to put
back by charging at a typical engine operating point (20 kW); regeneration earns that credit.
"""

from __future__ import annotations

import numpy as np

from ecoheat_core.vehicle import components as comp  # noqa: I001
from ecoheat_core.vehicle.params import VehicleParams, load_vehicle_params

_CACHE: dict[int, dict] = {}


def _constants(p: VehicleParams) -> dict:
    key = id(p)
    if key not in _CACHE:
        pt = p.powertrain
        # battery energy is valued at the fuel that charging costs at a typical operating point
        p_ref = 20e3
        w_ref = comp.engine_speed_for_power_radps(p_ref, pt)
        eta_engine_ref = p_ref / comp.engine_fuel_power_w(p_ref, w_ref, 85.0, pt)
        eta_batt = 0.97  # typical resistive loss share at city currents (I^2 R / V I)
        eta_charge = eta_engine_ref * comp.mg_efficiency(0.1 * pt.mg2_max_power_w, pt.mg2_max_power_w, pt)
        rho = pt.planetary_ring_sun_ratio
        eta_mg = comp.mg_efficiency(0.1 * pt.mg2_max_power_w, pt.mg2_max_power_w, pt)  # a city load
        share_mech = rho / (1.0 + rho)  # ring share of engine torque delivered mechanically
        eta_path = share_mech + (1 - share_mech) * eta_mg ** 2
        _CACHE[key] = {"eta_charge": eta_charge, "eta_path": eta_path, "eta_batt": eta_batt, "eta_mg": eta_mg}
    return _CACHE[key]


def fuel_power_w(v_mps: np.ndarray, a_mps2: np.ndarray, params: VehicleParams | None = None,
                 ambient_c: float = 0.0) -> np.ndarray:
    """Fuel-equivalent power (W) at speed ``v_mps`` and acceleration ``a_mps2`` (broadcast).
    Negative where regeneration earns more than the auxiliaries cost."""
    p = params or load_vehicle_params()
    pt, sp, body = p.powertrain, p.supervisor, p.body
    k = _constants(p)
    v = np.maximum(np.asarray(v_mps, float), 0.0)
    a = np.asarray(a_mps2, float)
    rho_air = comp.air_density_kgpm3(ambient_c, body.air_pressure_pa)
    f_road = comp.aero_coefficient_n_per_mps2(body, rho_air) * v * v \
        + np.where(v > 0, body.road_load_a_n + body.road_load_b_n_per_mps * v, 0.0)
    m_eff = body.mass_kg * body.rotating_mass_factor
    p_wheel = (m_eff * a + f_road) * v
    p_ring = np.where(p_wheel > 0, p_wheel / pt.driveline_efficiency, p_wheel * pt.driveline_efficiency)
    # traction: electric below the engine-on threshold, engine on its operating line above it
    ev = p_ring / (k["eta_mg"] * k["eta_batt"]) / k["eta_charge"]
    p_e = np.clip(p_ring / k["eta_path"], 0.0, pt.engine_max_power_w)
    w_e = np.clip(p_e / (pt.engine_ool_torque_fraction * pt.engine_max_torque_nm),
                  pt.engine_idle_speed_rpm * np.pi / 30, pt.engine_max_speed_rpm * np.pi / 30)
    t_fric = (pt.engine_friction_torque_nm + pt.engine_friction_torque_nm_per_radps * w_e)
    engine = (p_e + t_fric * w_e) / pt.engine_indicated_efficiency
    traction = np.where(p_ring > sp.engine_on_power_w, np.minimum(engine, ev), ev)
    # braking: regeneration (faded at low speed, capped) credited at the charging equivalence
    fade = np.clip(v / max(sp.regen_fade_speed_mps, 1e-6), 0.0, 1.0)
    p_regen = np.maximum(p_ring, -np.minimum(pt.mg2_max_power_w, pt.battery_power_limit_w) * fade)
    braking = p_regen * k["eta_mg"] * k["eta_batt"] / k["eta_charge"]
    aux = pt.aux_power_w / k["eta_charge"]
    return np.where(p_ring > 0, traction, braking) + aux
