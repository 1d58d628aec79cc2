"""Component physics of the plant, as pure functions (testable on their own)."""

from __future__ import annotations

import math

from ecoheat_core.lookup import interp_held
from ecoheat_core.units import RPM_TO_RADPS, c_to_k
from ecoheat_core.vehicle.params import BodyParams, PowertrainParams, ThermalParams

R_AIR_J_PER_KGK = 287.05
CP_AIR_J_PER_KGK = 1006.0


def air_density_kgpm3(ambient_c: float, pressure_pa: float) -> float:
    return pressure_pa / (R_AIR_J_PER_KGK * c_to_k(ambient_c))


def aero_coefficient_n_per_mps2(body: BodyParams, rho_kgpm3: float) -> float:
    """The road-load curve's C at air density ``rho_kgpm3``: the curve's C (at its reference
    density) scaled by the density ratio to the extent ``aero_density_scaling`` says (1: on the
    road, drag is proportional to the air's density; 0: a dynamometer's set curve)."""
    ratio = rho_kgpm3 / body.road_load_reference_air_density_kgpm3
    return body.road_load_c_n_per_mps2 * (1.0 + body.aero_density_scaling * (ratio - 1.0))


def road_load_force_n(v_mps: float, body: BodyParams, rho_kgpm3: float) -> float:
    """Road load on a level road, N: the EPA road-load curve A + B v + C v^2 (A + B v, the tires'
    and the driveline's part, zero at rest), C at the air's density."""
    return aero_coefficient_n_per_mps2(body, rho_kgpm3) * v_mps * v_mps + rolling_force_n(v_mps, body)


def engine_friction_torque_nm(w_radps: float, coolant_c: float, pt: PowertrainParams) -> float:
    cold = max(0.0, 90.0 - coolant_c) * pt.engine_cold_friction_per_k
    return (pt.engine_friction_torque_nm + pt.engine_friction_torque_nm_per_radps * w_radps) * (1.0 + cold)


def engine_speed_for_power_radps(p_e_w: float, pt: PowertrainParams) -> float:
    """Engine speed on the operating line for a brake power: torque at a fixed share of full load,
    never below idle, never above the speed limit."""
    w_idle = pt.engine_idle_speed_rpm * RPM_TO_RADPS
    w_max = pt.engine_max_speed_rpm * RPM_TO_RADPS
    t_ool = pt.engine_ool_torque_fraction * pt.engine_max_torque_nm
    return min(max(p_e_w / t_ool, w_idle), w_max)


def engine_fuel_power_w(p_e_w: float, w_radps: float, coolant_c: float, pt: PowertrainParams) -> float:
    """Willans-line fuel power of the engine at brake power ``p_e_w`` and speed ``w_radps``, W."""
    p_fric = engine_friction_torque_nm(w_radps, coolant_c, pt) * w_radps
    return (p_e_w + p_fric) / pt.engine_indicated_efficiency


def bsfc_g_per_kwh(speed_rpm: float, torque_nm: float, pt: PowertrainParams, coolant_c: float = 90.0) -> float:
    """The BSFC map implied by the Willans model (warm engine), g/kWh."""
    w = speed_rpm * RPM_TO_RADPS
    p_e = torque_nm * w
    if p_e <= 0:
        return math.inf
    fuel_gps = engine_fuel_power_w(p_e, w, coolant_c, pt) / pt.fuel_lhv_j_per_kg * 1e3
    return fuel_gps * 3.6e6 / p_e


def blower_flow_kgps(w_bl_pct: float, v_mps: float, th: ThermalParams) -> float:
    """True air mass flow of the blower in fresh-air mode (fan curve + intake ram effect)."""
    return interp_held(w_bl_pct, th.blower_pwm_pct, th.blower_flow_kgps) * (1.0 + th.blower_ram_gain_per_mps * v_mps)


def blend_target(tsp_c: float, th: ThermalParams) -> float:
    """Share of the air routed through the heater core that the HVAC ECU sets for a setpoint."""
    x = (tsp_c - 15.0) / (th.blend_full_hot_tsp_c - 15.0)
    x = min(max(x, 0.0), 1.0)
    return x ** th.blend_exponent


def heater_core_effectiveness(m_air_kgps: float, th: ThermalParams) -> float:
    """Air-side effectiveness of the heater core (coolant side well mixed): 1 - exp(-NTU)."""
    if m_air_kgps <= 1e-6:
        return 1.0
    return 1.0 - math.exp(-th.heater_core_ua_w_per_k / (m_air_kgps * CP_AIR_J_PER_KGK))


def exhaust_heat_recovered_w(p_exhaust_w: float, coolant_c: float, th: ThermalParams) -> float:
    """Heat the exhaust heat recirculator passes from the exhaust gas to the coolant, W: a share of
    the exhaust's heat while the coolant is below the valve's opening temperature, none above."""
    if coolant_c >= th.ehr_valve_open_coolant_c or p_exhaust_w <= 0.0:
        return 0.0
    return th.ehr_exhaust_share * p_exhaust_w


def thermostat_opening(coolant_c: float, th: ThermalParams) -> float:
    return min(max((coolant_c - th.thermostat_open_c) / (th.thermostat_full_c - th.thermostat_open_c), 0.0), 1.0)


def rolling_force_n(v_mps: float, body: BodyParams) -> float:
    """The speed-independent and linear part of ``road_load_force_n`` (A + B v: tires, bearings,
    driveline spin losses), N (zero at rest)."""
    return body.road_load_a_n + body.road_load_b_n_per_mps * v_mps if v_mps > 0 else 0.0


def mg_efficiency(p_mech_w: float, p_rated_w: float, pt: PowertrainParams) -> float:
    """Efficiency of a motor/generator with its inverter at mechanical power ``p_mech_w`` (either
    sign), from the map over the share of its rated power ``p_rated_w``: low at low load (the
    inverter's switching and the machine's iron losses do not shrink with the load)."""
    return interp_held(abs(p_mech_w) / p_rated_w, pt.mg_efficiency_load_fraction, pt.mg_efficiency_map)


def mg_electrical_power_w(p_mech_w: float, eta: float) -> float:
    """Electrical power of a motor/generator delivering mechanical power ``p_mech_w`` (W, >0:
    motoring). Motoring draws more than it delivers, generating returns less than it absorbs."""
    return p_mech_w / eta if p_mech_w >= 0.0 else p_mech_w * eta


def mg_mechanical_power_w(p_el_w: float, eta: float) -> float:
    """Inverse of ``mg_electrical_power_w``: the mechanical power for an electrical power."""
    return p_el_w * eta if p_el_w >= 0.0 else p_el_w / eta


def battery_stored_power_w(p_chem_w: float, charge_efficiency: float) -> float:
    """Power into (<0) or out of (>0) the cells' stored charge for an electrochemical power
    ``p_chem_w`` (OCV x current): while charging, a share ``1 - charge_efficiency`` goes into
    side reactions (NiMH: oxygen evolution at the nickel electrode) and ends as heat."""
    return p_chem_w * charge_efficiency if p_chem_w < 0.0 else p_chem_w


def battery_current_a(p_bus_w: float, voc_v: float, r_ohm: float) -> float:
    """Current of an open-circuit-voltage + internal-resistance battery delivering ``p_bus_w`` to
    the bus (>0: discharge): the smaller root of R I^2 - Voc I + P = 0 (clipped at the power peak)."""
    if r_ohm <= 0:
        return p_bus_w / voc_v
    disc = voc_v * voc_v - 4.0 * r_ohm * p_bus_w
    return (voc_v - math.sqrt(max(disc, 0.0))) / (2.0 * r_ohm)
