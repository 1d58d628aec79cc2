"""The predictive MPC's absolute cabin floor, its heat debt, and the stop's expected length from the
planner's preview (its green windows); a preview with non-finite stop times is ignored and
counted, never a fallback."""

import math
import numpy as np
import pytest

from ecoheat_core.heating.comfort import default_params
from ecoheat_core.heating.mpc import EcoHeatingMPC, MpcSettings
from ecoheat_core.types import GreenWindow, IntersectionPlan, SpeedPreview
from tests.factories import parked_state


def state(t=0.0, *, cabin=20.0, coolant=75.0, v=0.0, amb=-8.0):
    return parked_state(t, speed_mps=v, coolant_c=coolant, cabin_c=cabin, t_ain_c=30.0,
                        ambient_c=amb)


def stopped_preview(t0, n=41, window_start=None, strategy="stop"):
    plans = ()
    if window_start is not None:
        plans = (IntersectionPlan(intersection_id="I1", position_m=100.0, strategy=strategy,
                                  window=GreenWindow(intersection_id="I1", position_m=100.0,
                                                     start_s=window_start,
                                                     end_s=window_start + 20.0)),)
    return SpeedPreview(t0_s=t0, dt_s=1.0, v_mps=(0.0,) * n, strategy=strategy,
                        intersections=plans)


def test_floor_is_absolute_and_comes_from_the_comfort_file():
    mpc = EcoHeatingMPC(mode="predictive")
    assert mpc.cabin_floor_c() == default_params().floor_c == 18.0
    assert EcoHeatingMPC(mode="predictive",
                         settings=MpcSettings(cabin_floor_c=19.5)).cabin_floor_c() == 19.5


@pytest.mark.parametrize("cabin", [18.3, 19.0, 21.0])
def test_cabin_forecast_never_plans_below_the_floor(cabin):
    """A long stop ahead and a cabin near the floor: whatever the coolant, the plan keeps the
    cabin model at or above the floor (it does not follow the cabin down)."""
    mpc = EcoHeatingMPC(mode="predictive")
    for k in range(40):
        cmd = mpc.command(state(float(k), cabin=cabin, coolant=64.5), stopped_preview(float(k)))
        assert cmd.valid, mpc.reason
        assert np.min(mpc.cabin_forecast_c[1:]) >= mpc.cabin_floor_c() - 1e-3


def test_cold_cabin_below_the_floor_is_heated_hard_and_stays_feasible():
    """A cabin far below the floor (a cold start): the floor is capped by what the most heat can
    reach, so the QP stays feasible, and the plan heats at the top of the setpoint range."""
    mpc = EcoHeatingMPC(mode="predictive")
    for k in range(10):
        cmd = mpc.command(state(float(k), cabin=8.0, coolant=70.0), stopped_preview(float(k)))
        assert cmd.valid and mpc.fallback_count == 0
    assert cmd.tsp_c == pytest.approx(mpc.inv.hi, abs=0.01)
    assert mpc.cabin_forecast_c[-1] > 8.5  # heats


def test_a_cold_start_stays_feasible_with_the_floor_out_of_reach():
    """The first 240 s of a cold-start city trip at -2 C in closed loop (the cabin from -2 C, the
    coolant from ambient, where the identified T_ain regression is nearly flat in the setpoint):
    the floor is out of reach, capped by what the most heat reaches with the wider back-off, and
    every solve converges: no iteration-cap fallback (with the narrow back-off alone there were
    ~20 s of them from t ~ 198 s), and the cabin never below the outside air."""
    from ecoheat_core.loop.run import profile_params, run_trip
    from ecoheat_core.profiles import city_family

    prof = city_family(0)
    rp = profile_params(prof.t_s, prof.v_mps, ambient_c=-2.0, heating="eco-predictive", seed=0,
                        cold_start=True)
    r = run_trip(rp, end_s=240.0, record_trace=True)
    assert r.summary["hvac_invalid_s"] == 0.0
    assert min(r.trace["cabin_c"]) >= -2.0 - 0.05


def test_debt_is_repaid_not_dropped():
    """Heat held back during a stop is owed: once driving, more than the baseline is asked for."""
    mpc = EcoHeatingMPC(mode="predictive")
    for k in range(60):  # at a stop with the coolant near the engine-on threshold
        mpc.command(state(float(k), cabin=21.0, coolant=65.5), stopped_preview(float(k)))
    owed = mpc._energy_debt_j
    assert owed > 0
    drive = SpeedPreview(t0_s=60.0, dt_s=1.0, v_mps=(14.0,) * 41)
    for k in range(60, 120):
        mpc.command(state(float(k), cabin=21.0, coolant=80.0, v=14.0), drive)
    assert mpc._energy_debt_j < 0.3 * owed


def test_stop_length_from_the_planners_green_window():
    mpc = EcoHeatingMPC(mode="predictive")
    st = state(0.0)
    t_end = 30.0
    assert mpc.stop_end_s(st, stopped_preview(0.0, window_start=95.0), t_end) == 95.0
    mpc.command(st, stopped_preview(0.0, window_start=95.0))
    assert mpc.stop_reserve_used_s == pytest.approx(65.0)
    # a longer preview (the planner's reaches the trip's end) that moves again at 50 s
    long_pv = SpeedPreview(t0_s=0.0, dt_s=1.0, v_mps=(0.0,) * 50 + (3.0,) * 30)
    assert mpc.stop_end_s(st, long_pv, t_end) == 50.0
    # nothing known: the default reserve
    mpc2 = EcoHeatingMPC(mode="predictive")
    mpc2.command(st, stopped_preview(0.0))
    assert mpc2.stop_reserve_used_s == mpc2.s.stop_reserve_s


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_stop_time_is_ignored_and_counted_not_a_fallback(bad):
    mpc = EcoHeatingMPC(mode="predictive")
    cmd = mpc.command(state(0.0), stopped_preview(0.0, window_start=bad))
    assert cmd.valid and cmd.mode == "eco-predictive" and mpc.fallback_count == 0
    assert mpc.bad_preview_count == 1
    assert mpc.stop_reserve_used_s == mpc.s.stop_reserve_s  # as if no window were known


def test_non_finite_preview_speed_is_counted():
    mpc = EcoHeatingMPC(mode="paper")
    pv = SpeedPreview(t0_s=0.0, dt_s=1.0, v_mps=(5.0, math.nan) + (5.0,) * 39)
    cmd = mpc.command(state(0.0, v=5.0), pv)
    assert cmd.valid and mpc.bad_preview_count == 1 and mpc.fallback_count == 0


def test_paper_mode_has_no_cabin_rows():
    """The paper mode stays the paper's: no cabin state, no floor, beta(v) tracking."""
    mpc = EcoHeatingMPC(mode="paper")
    assert set(mpc.ix) == {"m", "p"} and mpc.nx == 2 * mpc.n
    cmd = mpc.command(state(0.0, cabin=10.0), stopped_preview(0.0))
    assert cmd.valid and mpc.beta == pytest.approx(mpc.beta_table.beta_at(0.0))
    assert mpc.cabin_forecast_c is None
