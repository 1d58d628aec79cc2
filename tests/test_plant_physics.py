"""Component and closed-form checks of the plant physics."""

import math

import numpy as np
import pytest

from ecoheat_core.types import HvacCommand
from ecoheat_core.vehicle import components as comp
from ecoheat_core.vehicle.params import load_vehicle_params
from ecoheat_core.vehicle.plant import Prius

P = load_vehicle_params()
OFF = HvacCommand(t_s=0.0, tsp_c=15.0, w_bl_pct=0.0)


def _hold(car, seconds, accel=0.0, hvac=OFF, dt=0.1):
    for _ in range(int(round(seconds / dt))):
        row = car.step(dt, accel, hvac)
    return row


def test_bsfc_map_peak_is_about_forty_percent():
    best = min(comp.bsfc_g_per_kwh(n, tq, P.powertrain) for n in range(1000, 5201, 100) for tq in range(20, 143, 2))
    eff = 3.6e6 / (best * 1e-3 * P.powertrain.fuel_lhv_j_per_kg)
    assert 0.38 <= eff <= 0.41
    assert 200 <= best <= 225
    # part load is worse than the best point
    assert comp.bsfc_g_per_kwh(1500, 30, P.powertrain) > 1.3 * best


def test_coolant_cools_exponentially_with_engine_off_and_heater_off():
    """Standstill, engine off (warm, SOC at target), no air through the heater: Newton cooling."""
    car = Prius(ambient_c=0.0, coolant0_c=84.0, soc0=0.6, params=P)
    _hold(car, 300.0)
    assert not car.sup.engine_on
    th = P.thermal
    tau = th.coolant_heat_capacity_j_per_k / th.engine_loss_ua_w_per_k
    expected = 0.0 + 84.0 * math.exp(-300.0 / tau)
    assert car.coolant_c == pytest.approx(expected, abs=0.05)


@pytest.mark.slow
def test_cabin_reaches_analytic_steady_state_without_heating():
    car = Prius(ambient_c=-5.0, coolant0_c=84.0, cabin0_c=20.0, params=P)
    for _ in range(30000):  # 30000 s at 1 s steps: ten times the slowest time constant
        car.step(1.0, 0.0, OFF)
    th = P.thermal
    expected = -5.0 + th.occupant_heat_w / th.cabin_shell_ua_w_per_k
    assert car.cabin_air_c == pytest.approx(expected, abs=0.1)


def test_vent_temperature_is_heater_core_physics():
    car = Prius(ambient_c=-8.0, coolant0_c=75.0, params=P)
    cmd = HvacCommand(t_s=0.0, tsp_c=23.0, w_bl_pct=40.0)
    row = _hold(car, 30.0, hvac=cmd)
    m = comp.blower_flow_kgps(40.0, 0.0, P.thermal)
    eps = comp.heater_core_effectiveness(m, P.thermal)
    b = comp.blend_target(23.0, P.thermal)
    assert row["t_ain_c"] == pytest.approx(-8.0 + b * eps * (row["coolant_c"] - -8.0), abs=0.3)
    assert row["m_bl_kgps"] == pytest.approx(m)
    # hotter setpoint, hotter air; more blower, more heat power but cooler air (lower effectiveness)
    hot = _hold(Prius(ambient_c=-8.0, coolant0_c=75.0, params=P), 30.0, hvac=HvacCommand(t_s=0.0, tsp_c=24.0, w_bl_pct=40.0))
    assert hot["t_ain_c"] > row["t_ain_c"] + 1.0
    more = _hold(Prius(ambient_c=-8.0, coolant0_c=75.0, params=P), 30.0, hvac=HvacCommand(t_s=0.0, tsp_c=23.0, w_bl_pct=60.0))
    # (the flow 40 % higher, the effectiveness lower: the heat m cp eps(m) dT still rises, by the
    # closed form's ratio of m eps(m), the coolant's small differences aside)
    m60 = comp.blower_flow_kgps(60.0, 0.0, P.thermal)
    ratio = m60 * comp.heater_core_effectiveness(m60, P.thermal) / (m * eps)
    assert 1.1 < ratio < m60 / m
    assert more["p_dahp_w"] / row["p_dahp_w"] == pytest.approx(ratio, rel=0.03) and more["t_ain_c"] < row["t_ain_c"]


def test_engine_off_at_standstill_when_warm_and_forced_on_when_coolant_low():
    heat = HvacCommand(t_s=0, tsp_c=23.0, w_bl_pct=40.0)
    warm = Prius(ambient_c=-8.0, coolant0_c=80.0, params=P)
    row = _hold(warm, 20.0, hvac=heat)
    assert not row["engine_on"]
    # below the heat-on threshold with heat asked for: forced on, and at a standstill loaded with
    # the heat-idle load (supervisor.heat_idle_power_w, on the operating line, i.e. at idle
    # speed), the surplus charging the battery
    big = load_vehicle_params(overrides={"powertrain": {"battery_capacity_wh": 1310.0}})  # room to charge
    cold = Prius(ambient_c=5.0, coolant0_c=P.supervisor.heat_on_coolant_c - 1.0, soc0=0.58, params=big)
    row = _hold(cold, 5.0, hvac=heat)
    assert row["engine_on"] and row["heat_forced"]
    assert row["engine_speed_rpm"] == pytest.approx(P.powertrain.engine_idle_speed_rpm)
    assert row["engine_power_w"] == pytest.approx(P.supervisor.heat_idle_power_w)
    soc0 = cold.soc
    # it runs until the coolant has recovered, then stops
    t = 0.0
    while cold.sup.heat_request and t < 600:
        cold.step(0.1, 0.0, HvacCommand(t_s=t, tsp_c=23.0, w_bl_pct=40.0))
        t += 0.1
    assert t < 600 and cold.coolant_c >= P.supervisor.heat_off_coolant_c - 0.05
    assert cold.soc > soc0  # the heat's engine work went into the battery
    row = _hold(cold, P.supervisor.engine_min_on_time_s + 1.0, hvac=HvacCommand(t_s=t, tsp_c=23.0, w_bl_pct=40.0))
    assert not row["engine_on"]


def test_forced_on_for_heat_with_a_full_battery_the_engine_idles_unloaded():
    """With no room in the battery the engine forced on for heat idles without load: its fuel is
    its friction over the indicated efficiency, and the coolant gets the friction heat plus the
    coolant's share of the fuel (closed form at the idle point). At -8 C that does not cover the
    heater's draw, so a car idling at a stop does not warm its coolant back up, as owners report
    ("120F is basically the highest temp the coolant can reach from idling", about -1 C outside:
    https://priuschat.com/posts/2115829)."""
    pt, th = P.powertrain, P.thermal
    car = Prius(ambient_c=-8.0, coolant0_c=P.supervisor.heat_on_coolant_c - 1.0, soc0=0.76, params=P)
    row = _hold(car, 5.0, hvac=HvacCommand(t_s=0, tsp_c=23.0, w_bl_pct=40.0))
    assert row["engine_on"] and row["heat_forced"] and row["engine_power_w"] == 0.0
    w = pt.engine_idle_speed_rpm * math.pi / 30.0
    p_fric = comp.engine_friction_torque_nm(w, car.coolant_c, pt) * w
    fuel_w = p_fric / pt.engine_indicated_efficiency
    assert row["fuel_rate_gps"] == pytest.approx(fuel_w / pt.fuel_lhv_j_per_kg * 1e3, rel=0.01)
    assert row["q_coolant_in_w"] == pytest.approx(th.coolant_share_of_fuel * fuel_w + p_fric, rel=0.01)
    c0 = car.coolant_c
    _hold(car, 120.0, hvac=HvacCommand(t_s=5.0, tsp_c=23.0, w_bl_pct=40.0))
    assert car.sup.engine_on and car.coolant_c < c0


def _forced_standstill_row(params, ambient_c=5.0):
    car = Prius(ambient_c=ambient_c, coolant0_c=params.supervisor.heat_on_coolant_c - 1.0,
                soc0=0.58, params=params)
    return _hold(car, 5.0, hvac=HvacCommand(t_s=0, tsp_c=23.0, w_bl_pct=40.0))


def _driving_engine_powers(params):
    """Brake power of every engine-on step of a gentle, steady drive (warm coolant: no heat
    forcing, the SOC at its target: no charge request) above the EV speed limit, where the road
    load (~5-6 kW at 20 m/s at the ring; the engine's share varies) is below the 7 kW driving
    minimum, which then binds."""
    car = Prius(ambient_c=10.0, coolant0_c=85.0, soc0=params.supervisor.soc_target, params=params)
    for _ in range(200):
        car.step(0.1, 1.0, OFF)  # to 20 m/s
    rows = [car.step(0.1, 0.0, OFF) for _ in range(200)]
    return [r["engine_power_w"] for r in rows if r["engine_on"]]


def test_heat_idle_load_is_split_from_the_driving_minimum():
    """Sweeping the standstill forced-for-heat load leaves the driving minimum alone, and the
    other way round. At 0 kW the forced engine idles unloaded: its fuel is its friction over the
    indicated efficiency (the Willans closed form at idle speed), and the battery gets nothing
    (the MG1 generator sees zero torque)."""
    big = {"powertrain": {"battery_capacity_wh": 1310.0}}
    pt = P.powertrain
    for load in (0.0, 2000.0, 7000.0):
        v = load_vehicle_params(overrides={**big, "supervisor": {"heat_idle_power_w": load}})
        row = _forced_standstill_row(v)
        assert row["engine_on"] and row["heat_forced"]
        assert row["engine_power_w"] == pytest.approx(load)
        w = comp.engine_speed_for_power_radps(load, pt)
        p_fric = comp.engine_friction_torque_nm(w, v.supervisor.heat_on_coolant_c - 1.0, pt) * w
        # fuel power = (brake + friction) / indicated efficiency (the coolant a little warmer
        # after 5 s: its friction a little lower, hence the tolerance)
        fuel_w = (load + p_fric) / pt.engine_indicated_efficiency
        assert row["fuel_rate_gps"] == pytest.approx(fuel_w / pt.fuel_lhv_j_per_kg * 1e3, rel=0.02)
        if load == 0.0:
            assert row["p_batt_w"] > 0.0  # the auxiliaries drawn, nothing charged
        # the driving minimum binds exactly as on the default plant
        assert _driving_engine_powers(v) == pytest.approx(_driving_engine_powers(
            load_vehicle_params(overrides=big)))
    v = load_vehicle_params(overrides={**big, "supervisor": {"engine_min_run_power_w": 12000.0}})
    assert _forced_standstill_row(v)["engine_power_w"] == pytest.approx(P.supervisor.heat_idle_power_w)
    assert _driving_engine_powers(v) == pytest.approx([12000.0] * len(_driving_engine_powers(v)))
    assert min(_driving_engine_powers(load_vehicle_params(overrides=big))) == pytest.approx(
        P.supervisor.engine_min_run_power_w)  # (where the default's binds)


@pytest.mark.parametrize("section,key,value", [
    ("supervisor", "heat_idle_power_w", -1.0), ("supervisor", "heat_idle_power_w", 25e3),
    ("supervisor", "heat_off_coolant_c", 120.0), ("thermal", "coolant_heat_capacity_j_per_k", 1e3)])
def test_supervisory_setting_outside_its_physical_range_is_refused_naming_the_key(section, key, value):
    from ecoheat_core.params import ParamError
    with pytest.raises(ParamError, match=key):
        load_vehicle_params(overrides={section: {key: value}})


def test_planetary_kinematics_and_regeneration():
    car = Prius(ambient_c=10.0, params=P)
    rows = [car.step(0.1, 1.5, OFF) for _ in range(100)]  # hard acceleration: engine on
    on = [r for r in rows if r["engine_on"] and r["v_mps"] > 1]
    assert on
    rho = P.powertrain.planetary_ring_sun_ratio
    for r in on:
        w_ring = r["mg2_speed_rpm"] / P.powertrain.mg2_reduction_ratio
        assert r["mg1_speed_rpm"] == pytest.approx((1 + rho) * r["engine_speed_rpm"] - rho * w_ring, rel=1e-6, abs=1e-6)
    soc_before, ke_before, fric_before = car.soc, car.kinetic_energy_j(), car.ledger.friction_brake_j
    _hold(car, 6.0, accel=-1.5, hvac=OFF)  # moderate braking from ~15 m/s
    ke_drop = ke_before - car.kinetic_energy_j()
    stored = (car.soc - soc_before) * P.powertrain.battery_capacity_wh * 3600.0
    assert car.soc > soc_before  # regeneration charged the battery
    assert 0.4 * ke_drop < stored < ke_drop  # most of the kinetic energy comes back, never more
    assert car.ledger.friction_brake_j - fric_before < 0.2 * ke_drop  # friction brakes do little


def test_bad_hvac_command_is_rejected_and_counted():
    car = Prius(ambient_c=0.0, params=P)
    car.step(0.1, 0.0, HvacCommand(t_s=0.0, tsp_c=22.0, w_bl_pct=30.0))
    car.step(0.1, 0.0, HvacCommand(t_s=0.1, tsp_c=float("nan"), w_bl_pct=30.0))
    assert car.hvac_rejected == 1 and car.tsp_c == 22.0
    row = car.step(0.1, float("nan"), HvacCommand(t_s=0.2, tsp_c=99.0, w_bl_pct=-5.0))
    assert row["tsp_c"] == 32.0 and row["w_bl_pct"] == 0.0 and math.isfinite(row["v_mps"])


def test_colder_air_is_denser():
    assert comp.air_density_kgpm3(-10.0, 101325.0) > comp.air_density_kgpm3(20.0, 101325.0)


def test_quasistatic_model_is_physical():
    from ecoheat_core.vehicle.quasistatic import fuel_power_w

    v = np.array([5.0, 10.0, 15.0, 17.9])
    cruise = fuel_power_w(v, np.zeros(4), P)
    assert np.all(np.diff(cruise) > 0)  # faster costs more
    assert np.all(fuel_power_w(v, np.full(4, 1.0), P) > cruise)  # accelerating costs more
    # a speed-up and slow-down cycle never pays for itself (regeneration is lossy)
    up = fuel_power_w(np.array([15.0]), np.array([1.0]), P)[0]
    down = fuel_power_w(np.array([15.0]), np.array([-1.0]), P)[0]
    aux = fuel_power_w(np.array([0.0]), np.array([0.0]), P)[0]
    assert (up - aux) + (down - aux) > 0


def test_exhaust_heat_recirculation_warms_a_cold_engine_and_stops_once_warm():
    """With the recirculator on (a share of the exhaust's heat into the coolant below the valve's
    temperature): in one step from the same cold state, the same fuel, and the share of the
    exhaust heat moved from the exhaust to the coolant (nothing created); over 60 s a warmer
    coolant (and, with less cold friction, no more fuel); above the valve's temperature the two
    engines give the coolant the same heat."""
    def car(share, coolant0_c):
        vp = load_vehicle_params(overrides={"thermal": {"ehr_exhaust_share": share, "ehr_valve_open_coolant_c": 70.0}})
        return Prius(ambient_c=0.0, coolant0_c=coolant0_c, cabin0_c=0.0, soc0=0.5, params=vp)  # low SOC: it charges
    off, on = car(0.0, 20.0), car(0.4, 20.0)
    off.step(0.1, 0.0, OFF)
    on.step(0.1, 0.0, OFF)
    assert off.sup.engine_on and on.sup.engine_on
    assert on.ledger.fuel_j == pytest.approx(off.ledger.fuel_j, rel=1e-12)
    moved = on.ledger.coolant_in_j - off.ledger.coolant_in_j
    assert moved == pytest.approx(0.4 * off.ledger.exhaust_j, rel=1e-9)
    assert on.ledger.exhaust_j == pytest.approx(off.ledger.exhaust_j - moved, rel=1e-9)
    _hold(off, 60.0)
    _hold(on, 60.0)
    assert on.coolant_c > off.coolant_c + 1.0 and on.ledger.fuel_j <= off.ledger.fuel_j
    warm_off, warm_on = car(0.0, 80.0), car(0.4, 80.0)
    _hold(warm_off, 20.0)
    _hold(warm_on, 20.0)
    assert warm_on.ledger.coolant_in_j == pytest.approx(warm_off.ledger.coolant_in_j, rel=1e-12)
