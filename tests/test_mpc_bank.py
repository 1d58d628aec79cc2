"""The heat-banking MPC (``eco-bank``, heating/bank.py): the next long stop from the preview, the
predicted forced idle, the bank and hold levers judged by the plant's own heat-request rule, bad
previews ignored and counted, and a whole trip at parity (slow)."""

import math

import numpy as np
import pytest

from ecoheat_core.heating.bank import BankingMPC
from ecoheat_core.heating.registry import make_heating
from ecoheat_core.preview import BANK_LOOKAHEAD_S, MPC_HORIZON_N
from ecoheat_core.types import GreenWindow, IntersectionPlan, SpeedPreview
from ecoheat_core.vehicle.plant import Prius
from tests.factories import vehicle_state


def _preview(t0, segments, **kw):
    """A 1 Hz preview from (duration s, speed m/s) segments."""
    v = np.concatenate([np.full(int(d), float(s)) for d, s in segments])
    return SpeedPreview(t0_s=float(t0), dt_s=1.0, v_mps=tuple(v), **kw)


@pytest.fixture(scope="module")
def mpc():
    return BankingMPC()


def test_registry_builds_it_and_its_commands_carry_its_mode():
    ctl = make_heating("eco-bank")
    assert isinstance(ctl, BankingMPC)
    cmd = ctl.command(vehicle_state(0.0, speed_mps=10.0, coolant_c=80.0, cabin_c=20.0,
                                    ambient_c=-8.0), _preview(0.0, [(60, 10.0)]))
    assert cmd.valid and cmd.mode == "eco-bank"


def test_next_stop_beyond_the_qp_horizon_and_past_a_short_one(mpc):
    st = vehicle_state(100.0, speed_mps=12.0)
    # 40 s moving, a 10 s stop, 30 s moving, a 50 s stop (its start 80 s ahead: beyond the
    # QP's 30 steps, within the look-ahead), moving again
    pv = _preview(100.0, [(40, 12.0), (10, 0.0), (30, 12.0), (50, 0.0), (60, 12.0)])
    assert 80.0 > MPC_HORIZON_N and 80.0 + 50.0 < BANK_LOOKAHEAD_S
    assert mpc.next_stop(st, pv) == (180.0, 230.0)
    # the planner's departure window, where it has one, ends the stop
    w = GreenWindow(intersection_id="I3", position_m=900.0, start_s=236.0, end_s=260.0)
    pv_w = _preview(100.0, [(40, 12.0), (10, 0.0), (30, 12.0), (50, 0.0), (60, 12.0)],
                    intersections=(IntersectionPlan(intersection_id="I3", position_m=900.0,
                                                    strategy="stop", window=w),))
    assert mpc.next_stop(st, pv_w)[1] == 236.0
    # at a standstill the stop counts from now; nothing long ahead: None
    assert mpc.next_stop(vehicle_state(5.0, speed_mps=0.0), _preview(5.0, [(30, 0.0), (90, 9.0)])) \
        == (5.0, 35.0)
    assert mpc.next_stop(st, _preview(100.0, [(60, 12.0), (5, 0.0), (60, 12.0)])) is None


def test_non_finite_stop_times_are_ignored_and_counted_never_a_fallback():
    ctl = BankingMPC()
    st = vehicle_state(10.0, speed_mps=12.0, coolant_c=64.0, cabin_c=21.0, ambient_c=-8.0)
    v = [12.0] * 20 + [0.0] * 40 + [12.0] * 40
    v[45] = math.nan
    bad = SpeedPreview(t0_s=10.0, dt_s=1.0, v_mps=tuple(v))
    before = ctl.bad_preview_count
    cmd = ctl.command(st, bad)
    assert cmd.valid and cmd.mode == "eco-bank" and ctl.fallback_count == 0
    assert ctl.bad_preview_count > before
    w = GreenWindow(intersection_id="I1", position_m=300.0, start_s=math.inf, end_s=math.inf)
    pv = _preview(10.0, [(20, 12.0), (40, 0.0), (40, 12.0)],
                  intersections=(IntersectionPlan(intersection_id="I1", position_m=300.0,
                                                  strategy="stop", window=w),))
    n0 = ctl.bad_preview_count
    cmd = ctl.command(vehicle_state(11.0, speed_mps=12.0, coolant_c=64.0, cabin_c=21.0,
                                    ambient_c=-8.0), pv)
    assert cmd.valid and ctl.fallback_count == 0 and ctl.bad_preview_count > n0


def test_predicted_idle_fuel_physical_limits(mpc):
    """The forced engine cannot burn more than running through the whole stop at the idle rate;
    none where the coolant's heat above the engine-on threshold covers the stop's drain (the
    drain, at most that of the hottest coolant, times the stop's length below that heat); more
    for a longer stop."""
    cm = mpc.coolant_model
    st = vehicle_state(0.0, speed_mps=0.0, coolant_c=cm.engine_on_threshold_c + 0.2,
                       ambient_c=-8.0, cabin_c=20.0)
    mpc.coolant_forecast_c = None
    g60 = mpc.predict_idle_fuel_g(st, (0.0, 60.0))
    g120 = mpc.predict_idle_fuel_g(st, (0.0, 120.0))
    assert 0.0 < g60 < g120 <= 120.0 * mpc.idle_fuel_gps()
    warm = vehicle_state(0.0, speed_mps=0.0, coolant_c=85.0, ambient_c=-8.0, cabin_c=20.0)
    # 22 K above the threshold against a drain below 0.5 K/s at 85 C: a 30 s stop needs < 15 K
    drain_max = cm.heater_k_per_j * mpc.p_targ_w(85.0, -8.0) + cm.loss_per_s * 93.0
    assert drain_max * 30.0 < 85.0 - cm.engine_on_threshold_c
    assert mpc.predict_idle_fuel_g(warm, (0.0, 30.0)) == 0.0


def test_hold_turns_the_cars_heat_request_off_and_bank_raises_it():
    """At a long stop with the coolant at the engine-on threshold, the held command makes the
    plant's own heat-request rule (Prius._heater_demand: cabin below setpoint - deadband) ask
    for no heat, so the engine is not forced on; before the stop, moving, the banked command
    asks for more heat than the baseline's 23 C."""
    ctl = BankingMPC()
    cm = ctl.coolant_model
    t_on = cm.engine_on_threshold_c
    st = vehicle_state(50.0, speed_mps=0.0, coolant_c=t_on + 0.5, cabin_c=21.0, ambient_c=-8.0,
                       engine_on=False)
    cmd = ctl.command(st, _preview(50.0, [(90, 0.0), (60, 12.0)]))
    assert ctl.bank_state == "hold" and cmd.valid
    car = Prius(ambient_c=-8.0, coolant0_c=t_on - 0.5, cabin0_c=21.0)
    car.step(0.1, 0.0, cmd)
    assert not car.sup.heat_demand and not car.sup.heat_request and not car.heat_forced
    # the same stop with the constant baseline's command: the plant forces the engine on
    car2 = Prius(ambient_c=-8.0, coolant0_c=t_on - 0.5, cabin0_c=21.0)
    from ecoheat_core.heating.constant import baseline_command
    car2.step(0.1, 0.0, baseline_command(50.0, "test"))
    assert car2.sup.heat_request and car2.heat_forced
    # moving towards it, within the lead: bank (a higher heat request than the baseline's)
    ctl2 = BankingMPC()
    st2 = vehicle_state(10.0, speed_mps=12.0, coolant_c=t_on + 1.5, cabin_c=19.5, ambient_c=-8.0)
    cmd2 = ctl2.command(st2, _preview(10.0, [(30, 12.0), (120, 0.0), (30, 12.0)]))
    assert ctl2.bank_state == "bank" and cmd2.tsp_c > 23.0 and cmd2.w_bl_pct >= 40.0


def test_cold_cabin_is_never_held(mpc):
    """At the comfort floor the hold gives way (the engine may then be forced on)."""
    ctl = BankingMPC()
    t_on = ctl.coolant_model.engine_on_threshold_c
    st = vehicle_state(50.0, speed_mps=0.0, coolant_c=t_on + 0.5, cabin_c=ctl.cabin_floor_c() + 0.5,
                       ambient_c=-8.0)
    ctl.command(st, _preview(50.0, [(90, 0.0), (60, 12.0)]))
    assert ctl.bank_state != "hold"


@pytest.mark.slow
def test_whole_trips_bank_and_hold_with_less_forced_idle_than_constant():
    """city-family-0 and -2 at -8 C: eco-bank banks and holds, with less heat-forced idle fuel
    than constant heating and no fallback. On -2 it is at parity (the experiment's own rule); on
    -0 the heat held back at the stops takes the cabin below 18 C for longer than parity allows
    (the floor: half of the city family at -8 C fails so, docs/eco-heating.md), and that is the
    only failure. The saving's sign is not asserted."""
    from ecoheat_core.experiments.eco_heating import trip_metrics
    from ecoheat_core.heating.comfort import parity
    from ecoheat_core.loop.run import simulate_profile
    from ecoheat_core.profiles import city_family

    for k in (0, 2):
        prof = city_family(k)
        t, v = np.asarray(prof.t_s, float), np.asarray(prof.v_mps, float)
        c = trip_metrics(simulate_profile(t, v, ambient_c=-8.0).run, comfort_from_s=100.0)
        ctl = make_heating("eco-bank")
        e = trip_metrics(simulate_profile(t, v, ambient_c=-8.0, heating=ctl).run,
                         comfort_from_s=100.0)
        par = parity(e, c)
        if k == 2:
            assert par["parity_ok"], par["failed"]
        else:
            assert [f.split(":")[0] for f in par["failed"]] == ["floor"]
        assert e["heat_idle_fuel_g"] < c["heat_idle_fuel_g"]
        assert ctl.fallback_count == 0 and ctl.hold_count > 0 and ctl.bank_count > 0


def test_heat_given_ahead_is_held_back_later_predictive_mode_unchanged():
    """eco-bank books its overrides into the QP's heat debt (the trip-level E_DAHE parity): a
    surplus (heat given ahead by the pre-heat) makes the QP plan less heat than the baseline's
    over its horizon; the predictive mode ignores a surplus as before (only a deficit is
    repaid)."""
    from ecoheat_core.heating.mpc import EcoHeatingMPC

    st = vehicle_state(10.0, speed_mps=12.0, coolant_c=80.0, cabin_c=21.0, ambient_c=-8.0)
    pv = _preview(10.0, [(200, 12.0)])  # no stop: the layer leaves the QP alone
    plans = {}
    for name, ctl in (("bank", BankingMPC()), ("predictive", EcoHeatingMPC(mode="predictive"))):
        ctl._energy_debt_j = -300e3  # 300 kJ given ahead
        assert ctl.command(st, pv).valid
        plans[name] = float(np.sum(ctl.plan_p_w)) / (ctl.n * ctl.p_dahp_targ_w)
    assert plans["bank"] < 0.9 * plans["predictive"]
    assert plans["predictive"] == pytest.approx(1.0, abs=0.05)
    # and the bank override itself books its extra heat as a surplus
    ctl = BankingMPC()
    t_on = ctl.coolant_model.engine_on_threshold_c
    st2 = vehicle_state(10.0, speed_mps=12.0, coolant_c=t_on + 1.5, cabin_c=19.5, ambient_c=-8.0)
    ctl.command(st2, _preview(10.0, [(30, 12.0), (120, 0.0), (30, 12.0)]))
    assert ctl.bank_state == "bank" and ctl._energy_debt_j < 0.0


def test_a_cold_engine_is_left_to_the_qp():
    """Below the engine-on threshold by more than cold_below_on_k (a cold start's warm-up) the
    engine runs for heat whatever the HVAC does: the layer neither banks nor holds."""
    ctl = BankingMPC()
    st = vehicle_state(10.0, speed_mps=12.0, coolant_c=30.0, cabin_c=12.0, ambient_c=-8.0)
    cmd = ctl.command(st, _preview(10.0, [(30, 12.0), (120, 0.0), (30, 12.0)]))
    assert cmd.valid and ctl.bank_state == "" and ctl._energy_debt_j >= 0.0
