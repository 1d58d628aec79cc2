"""Energy balances of the plant close over a whole trip (fuel, wheels, losses, battery, heat), and
the plant's energy flows against independent answers: closed forms, physical limits, a second
method."""

import math

import numpy as np
import pytest

from ecoheat_core import energy
from ecoheat_core.types import HvacCommand
from ecoheat_core.vehicle.params import load_vehicle_params
from ecoheat_core.vehicle.plant import Prius

REL_TOL = 0.01


@pytest.mark.parametrize("ambient", [-11.0, 6.0])
def test_powertrain_energy_balance_closes(constant_runs, ambient):
    r = constant_runs[ambient]
    L = r.ledger
    sources = L["fuel_j"] + L["battery_chem_j"]
    sinks = (r.final["kinetic_j"] + L["aero_j"] + L["rolling_j"] + L["friction_brake_j"] + L["driveline_loss_j"]
             + L["mg_loss_j"] + L["battery_loss_j"] + L["aux_j"] + L["start_j"] + L["exhaust_j"] + L["coolant_in_j"])
    assert abs(sources - sinks) < REL_TOL * L["fuel_j"]
    # every loss is a loss
    for k in ("aero_j", "rolling_j", "friction_brake_j", "driveline_loss_j", "mg_loss_j", "battery_loss_j", "exhaust_j"):
        assert L[k] >= 0.0, k


def test_battery_energy_matches_soc(constant_runs):
    r = constant_runs[-8.0]
    p = load_vehicle_params()
    e_batt = p.powertrain.battery_capacity_wh * 3600.0
    drawn = (r.summary["soc_start"] - r.summary["soc_end"]) * e_batt
    assert r.ledger["battery_chem_j"] == pytest.approx(drawn, rel=1e-6, abs=1.0)


@pytest.mark.parametrize("ambient", [-8.0, 20.0])
def test_coolant_and_cabin_heat_balances_close(constant_runs, ambient):
    r = constant_runs[ambient]
    L = r.ledger
    p = load_vehicle_params()
    c_cool = p.thermal.coolant_heat_capacity_j_per_k
    d_cool = r.final["coolant_j"] - c_cool * p.initial.coolant_c
    out = L["heater_j"] + L["radiator_j"] + L["block_loss_j"]
    assert abs(L["coolant_in_j"] - d_cool - out) < REL_TOL * L["coolant_in_j"]
    th = p.thermal
    e0 = (th.cabin_air_heat_capacity_j_per_k + th.cabin_interior_heat_capacity_j_per_k) * p.initial.cabin_c
    d_cab = r.final["cabin_j"] - e0
    assert abs(L["cabin_vent_in_j"] + L["occupant_j"] - L["cabin_shell_loss_j"] - d_cab) < REL_TOL * L["cabin_vent_in_j"]


def test_soc_stays_in_window(constant_runs):
    p = load_vehicle_params().supervisor
    for r in constant_runs.values():
        soc = r.trace["soc"]
        assert soc.min() > p.soc_min - 0.05 and soc.max() < p.soc_max + 0.05


# ---------------------------------------------------------------- independent answers
# Closed forms and physical limits, from the parameter file and textbook physics only: nothing
# below calls the plant's component functions.
P = load_vehicle_params()
B, TH, PT = P.body, P.thermal, P.powertrain
CP_AIR = 1006.0  # J/(kg K)
M_EFF = B.mass_kg * B.rotating_mass_factor
OFF = HvacCommand(t_s=0.0, tsp_c=15.0, w_bl_pct=0.0)
ETA_PEAK_BRAKE = 0.41  # the 2ZR-FXE's published peak brake thermal efficiency is 40 %


def _rho(ambient_c):
    return B.air_pressure_pa / (287.05 * (ambient_c + 273.15))  # ideal gas, dry air


def _c_aero(ambient_c):
    """The road-load curve's C on the road: proportional to the air's density over the curve's
    reference density (drag is 1/2 rho Cd A v^2)."""
    return B.road_load_c_n_per_mps2 * _rho(ambient_c) / B.road_load_reference_air_density_kgpm3


def _f_aero(v, ambient_c):
    return _c_aero(ambient_c) * v * v


def _f_roll(v):
    return B.road_load_a_n + B.road_load_b_n_per_mps * v


def _drive(car, seconds, accel, hvac=OFF, dt=0.1):
    return [car.step(dt, accel, hvac) for _ in range(int(round(seconds / dt)))]


def test_cruise_wheel_work_is_road_load_times_distance():
    amb = -10.0
    car = Prius(ambient_c=amb, params=P)
    _drive(car, 10.0, 1.5)  # up to 15 m/s
    v = car.v_mps
    assert v == pytest.approx(15.0)
    led, x0 = car.ledger, car.position_m
    w0, a0, r0 = led.wheel_traction_j, led.aero_j, led.rolling_j
    _drive(car, 60.0, 0.0)
    dist = car.position_m - x0
    assert dist == pytest.approx(v * 60.0, rel=1e-9)
    assert led.aero_j - a0 == pytest.approx(_f_aero(v, amb) * v * 60.0, rel=1e-9)
    assert led.rolling_j - r0 == pytest.approx(_f_roll(v) * v * 60.0, rel=1e-9)
    assert led.wheel_traction_j - w0 == pytest.approx((_f_roll(v) + _f_aero(v, amb)) * v * 60.0, rel=1e-9)


def test_acceleration_wheel_work_is_kinetic_energy_plus_road_load():
    """From rest at 1 m/s^2 for 10 s: v = 10 m/s, x = 50 m, wheel work = 1/2 m_eff v^2 +
    A x + B integral(v^2 dt) (= a^2 t^3 / 3) + C(rho) integral(v^3 dt) (= a^3 t^4 / 4)."""
    amb, a, t = 20.0, 1.0, 10.0
    car = Prius(ambient_c=amb, params=P)
    _drive(car, t, a)
    v, x = a * t, 0.5 * a * t * t
    assert car.v_mps == pytest.approx(v, rel=1e-12) and car.position_m == pytest.approx(x, rel=1e-12)
    ke = 0.5 * M_EFF * v * v
    aero = _c_aero(amb) * a ** 3 * t ** 4 / 4.0
    roll = B.road_load_a_n * x + B.road_load_b_n_per_mps * a * a * t ** 3 / 3.0
    assert car.kinetic_energy_j() == pytest.approx(ke, rel=1e-12)
    assert car.ledger.rolling_j == pytest.approx(roll, rel=1e-3)
    assert car.ledger.aero_j == pytest.approx(aero, rel=1e-3)  # midpoint rule of the 10 Hz steps
    assert car.ledger.wheel_traction_j == pytest.approx(ke + roll + aero, rel=1e-4)


def test_zero_traction_deceleration_is_road_load_over_effective_mass():
    """Asked for the coast-down deceleration -F(v) / m_eff, the plant neither drives nor brakes:
    the kinetic energy goes into the road load alone."""
    amb = -5.0
    car = Prius(ambient_c=amb, params=P)
    _drive(car, 10.0, 1.7)  # 17 m/s
    led = car.ledger
    w0, b0, rl0, ke0 = led.wheel_traction_j, led.friction_brake_j, led.aero_j + led.rolling_j, car.kinetic_energy_j()
    n = 0
    while car.v_mps > 5.0:
        car.step(0.1, -(_f_roll(car.v_mps) + _f_aero(car.v_mps, amb)) / M_EFF, OFF)
        n += 1
    assert 100 < n < 2000
    road = led.aero_j + led.rolling_j - rl0
    ke_drop = ke0 - 0.5 * M_EFF * car.v_mps ** 2
    assert road == pytest.approx(ke_drop, rel=1e-3)
    assert abs(led.wheel_traction_j - w0) < 1e-3 * road
    assert led.friction_brake_j - b0 == pytest.approx(0.0, abs=1e-6)


def test_heater_energy_is_newton_cooling_closed_form():
    """Standstill, engine off, thermostat shut, blend door fixed: the coolant cools through the
    block and the heater core, T(t) = Ta + (T0 - Ta) exp(-t / tau), tau = C / (UA + k), with the
    heater conductance k = blend x m cp x (1 - exp(-UA_hc / (m cp))). The vent air gets
    k (T0 - Ta) tau (1 - exp(-t / tau)): the plant's E_DAHE, and the paper's formula on the vent
    temperature and air flow the plant reports, must both be that."""
    amb, t0_c, tsp, w_bl, dur = -8.0, 84.0, 23.0, 40.0, 180.0
    car = Prius(ambient_c=amb, coolant0_c=t0_c, soc0=0.6, params=P)
    cmd = HvacCommand(t_s=0.0, tsp_c=tsp, w_bl_pct=w_bl)
    rows = _drive(car, dur, 0.0, hvac=cmd)
    assert not any(r["engine_on"] for r in rows)
    m = float(np.interp(w_bl, TH.blower_pwm_pct, TH.blower_flow_kgps))
    blend = ((tsp - 15.0) / (TH.blend_full_hot_tsp_c - 15.0)) ** TH.blend_exponent
    k = blend * m * CP_AIR * (1.0 - math.exp(-TH.heater_core_ua_w_per_k / (m * CP_AIR)))
    tau = TH.coolant_heat_capacity_j_per_k / (TH.engine_loss_ua_w_per_k + k)
    decay = math.exp(-dur / tau)
    assert car.coolant_c == pytest.approx(amb + (t0_c - amb) * decay, rel=1e-4)
    e_vent = k * (t0_c - amb) * tau * (1.0 - decay)
    assert car.ledger.heater_j == pytest.approx(e_vent, rel=2e-4)
    assert car.ledger.p_dahp_j == pytest.approx(e_vent, rel=2e-4)
    t_ain = np.array([r["t_ain_c"] for r in rows])
    m_bl = np.array([r["m_bl_kgps"] for r in rows])
    assert np.sum(energy.p_dahp_w(t_ain, amb, m_bl)) * 0.1 == pytest.approx(e_vent, rel=2e-4)


def _cold_mixed_drive():
    """Cold start at -11 C with the heater on: heat-mode idle, full-throttle accelerations
    (enrichment), cruising, hard braking (regeneration at the charge limit and friction)."""
    car = Prius(ambient_c=-11.0, coolant0_c=20.0, cabin0_c=-11.0, soc0=0.55, params=P)
    hvac = HvacCommand(t_s=0.0, tsp_c=26.0, w_bl_pct=60.0)
    rows = []
    for _ in range(3):
        rows += _drive(car, 20.0, 0.0, hvac)
        rows += _drive(car, 12.0, 3.5, hvac)
        rows += _drive(car, 15.0, 0.0, hvac)
        rows += _drive(car, 8.0, -6.0, hvac)
        rows += _drive(car, 10.0, 1.0, hvac)
        rows += _drive(car, 20.0, -0.5, hvac)
        rows += _drive(car, 10.0, -3.0, hvac)
    return car, rows


def test_physical_limits_hold_on_a_cold_mixed_drive():
    car, rows = _cold_mixed_drive()
    led, dt, amb = car.ledger, 0.1, car.ambient_c
    col = {k: np.array([r[k] for r in rows], float) for k in rows[0]}
    # the drive reaches what the limits are about
    assert col["heat_forced"].any() and (col["lambda_ratio"] < 1.0).any()
    assert col["p_batt_w"].min() == pytest.approx(-PT.battery_power_limit_w)
    # the engine's work is at most the peak brake efficiency of its fuel
    assert led.fuel_j * ETA_PEAK_BRAKE >= led.engine_brake_j > 0.0
    # the wheels' net work (road load from the speed trace + kinetic energy left) comes from
    # fuel through the engine and from the battery's net discharge, never more
    v = np.concatenate([[0.0], col["v_mps"]])
    v_avg = 0.5 * (v[1:] + v[:-1])
    road = np.sum((np.where(v_avg > 0, _f_roll(v_avg), 0.0) + _f_aero(v_avg, amb)) * v_avg) * dt
    e_batt = PT.battery_capacity_wh * 3600.0
    assert road + 0.5 * M_EFF * v[-1] ** 2 <= ETA_PEAK_BRAKE * led.fuel_j + (0.55 - car.soc) * e_batt
    # heat: the heater gives the air no more than the fuel's heat not turned into work plus what
    # the coolant lost; the air never gets hotter than the coolant, nor takes more than a
    # perfect heat exchanger could
    c_cool = TH.coolant_heat_capacity_j_per_k
    assert led.heater_j <= (led.fuel_j - led.engine_brake_j) + c_cool * (20.0 - car.coolant_c)
    t_cool = np.concatenate([[20.0], col["coolant_c"][:-1]])  # coolant at each step's start
    assert np.all(col["t_ain_c"] <= t_cool + 1e-9)
    assert np.all(col["q_heater_w"] <= col["m_bl_kgps"] * CP_AIR * (t_cool - amb) + 1e-9)
    # the battery: charged within its power limit, within its capacity
    assert col["p_batt_w"].min() >= -PT.battery_power_limit_w * (1 + 1e-12)
    assert 0.0 < col["soc"].min() and col["soc"].max() < 1.0
    assert abs(led.battery_chem_j) <= e_batt


@pytest.mark.xfail(strict=True, reason="known gap: the plant caps battery charging but not discharging; its "
                   "propulsion limit counts the engine at the machines' peak efficiency to the ring, while at low speed nearly "
                   "all of it takes the electric path (efficiency squared), and MG2 draws the rest from the "
                   "battery: ~29 kW at full throttle around 15 m/s")
def test_battery_discharge_stays_within_its_power_limit():
    _, rows = _cold_mixed_drive()
    assert max(r["p_batt_w"] for r in rows) <= PT.battery_power_limit_w * (1 + 1e-12)
