"""The plant's calibration targets (physical observations of the paper and of Prius data)."""

import numpy as np
import pytest


def _forced_times(r):
    tr = r.trace
    hf = tr["heat_forced"].astype(bool) & tr["engine_on"].astype(bool)
    return tr["t_s"][hf]


@pytest.mark.slow
def test_warm_city_fuel_economy_is_prius_like_and_worse_when_cold(constant_runs):
    warm = constant_runs[20.0].summary["l_per_100km"]
    cold = constant_runs[-11.0].summary["l_per_100km"]
    assert 3.0 <= warm <= 5.0
    assert cold > 1.1 * warm


def test_minus_8_engine_forced_on_for_heat_during_the_long_stop(constant_runs, default_trip):
    r = constant_runs[-8.0]
    t, v = default_trip
    stop_starts = [t[i] for i in range(1, len(v)) if v[i] == 0 and v[i - 1] > 0]
    long_stop = stop_starts[2], stop_starts[2] + 100.0
    forced = _forced_times(r)
    assert np.any((forced > long_stop[0]) & (forced < long_stop[1] + 10))
    # the coolant fell during that stop before the engine came on
    tr = r.trace
    i0 = np.searchsorted(tr["t_s"], long_stop[0])
    assert tr["coolant_c"][i0] - tr["coolant_c"][i0:i0 + 1000].min() > 3.0


def test_minus_11_has_two_heat_forced_periods_and_plus_6_none(constant_runs):
    assert constant_runs[-11.0].summary["plant_truth"]["heat_forced_periods"] >= 2
    assert constant_runs[6.0].summary["plant_truth"]["heat_forced_engine_on_s"] == 0.0


def test_colder_means_more_fuel_and_more_heat_forced_time(constant_runs):
    ambients = [6.0, 0.0, -5.0, -8.0, -11.0]
    fuel = [constant_runs[a].summary["fuel_g"] for a in ambients]
    forced = [constant_runs[a].summary["plant_truth"]["heat_forced_engine_on_s"] for a in ambients]
    assert all(b >= a for a, b in zip(fuel, fuel[1:]))
    assert all(b >= a for a, b in zip(forced, forced[1:]))
    assert forced[-1] > forced[0]


def test_edahe_is_of_the_order_of_the_paper(constant_runs):
    for amb in (6.0, -8.0, -11.0):
        assert 1.4 <= constant_runs[amb].summary["e_dahe_mj"] <= 2.3


# ---------------------------------------------------------------- the recalibration (issue: validate)
def test_calibrated_thermal_values_stay_within_the_published_estimates():
    """The calibrated unpublished values, against the ranges the sources give
    (../shared/REFERENCE.md section 3): engine + coolant 50-90 kJ/K; engine forced on for heat at
    the paper's observed 63 C; heat into the coolant ~30-32 % of the fuel power while running
    (checked on a warm city trip's ledger, 25-38 % allowed for the trip's mix of loads)."""
    from ecoheat_core.loop.run import simulate_profile
    from ecoheat_core.profiles import city_family
    from ecoheat_core.vehicle.params import load_vehicle_params

    p = load_vehicle_params()
    assert 50e3 <= p.thermal.coolant_heat_capacity_j_per_k <= 90e3
    assert p.supervisor.heat_on_coolant_c == 63.0
    trip = city_family(3)
    r = simulate_profile(trip.t_s, trip.v_mps, ambient_c=20.0, heating="constant", seed=0)
    share = r.ledger["coolant_in_j"] / r.ledger["fuel_j"]
    assert 0.25 <= share <= 0.38
    # parked, the coolant cools with a time constant of the order of an hour (Newton cooling of
    # a 1.8 L engine block with its coolant), not minutes
    tau_min = p.thermal.coolant_heat_capacity_j_per_k / p.thermal.engine_loss_ua_w_per_k / 60.0
    assert 30.0 <= tau_min <= 120.0


@pytest.mark.slow
def test_paper_cases_hold_on_family_trips_outside_the_quick_subset():
    """The paper's cases (constant heating, warm start) on four family trips with driver seed 1,
    none of them in validate's quick subset: each case holds on each trip."""
    from ecoheat_core.experiments import validate as V

    for i in (4, 9, 13, 18):
        r = V.paper_trip(i, 1)
        assert r["-8"]["forced_in_long_stop_s"] > 0.0, i
        assert r["-11"]["heat_forced_periods"] >= 2, i
        assert r["+6"]["heat_forced_engine_on_s"] == 0.0, i
        for amb in ("-8", "-11"):
            assert 1.6 <= r[amb]["e_dahe_mj"] <= 2.1, (i, amb)
