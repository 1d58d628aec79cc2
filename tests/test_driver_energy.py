"""Driver model and the paper's energy accounting."""

import numpy as np
import pytest

from ecoheat_core import energy
from ecoheat_core.loop.run import simulate_profile
from ecoheat_core.types import HvacCommand
from ecoheat_core.vehicle.plant import Prius


@pytest.mark.slow
def test_driver_tracking_errors_like_the_papers_table(default_trip):
    t, v = default_trip
    stats = [simulate_profile(t, v, ambient_c=0.0, seed=s).summary for s in range(4)]
    mean_abs = np.mean([s["speed_error_mean_abs_mph"] for s in stats])
    std = np.mean([s["speed_error_std_mph"] for s in stats])
    # the paper's table (1.1-1.9 / 1.9-3.3 mph over its eco and normal corridor drives) is fitted
    # on the corridor's trajectories (tests/test_driver_tracking.py); the built-in trip, smoother
    # (long steady cruises, five plain stops), sits a little below it
    assert 0.8 <= mean_abs <= 2.0, mean_abs
    assert 1.4 <= std <= 3.4, std
    # seeded: same seed, same trip; another seed, another trip
    a = simulate_profile(t, v, ambient_c=0.0, seed=1).trace["v_mps"]
    b = simulate_profile(t, v, ambient_c=0.0, seed=1).trace["v_mps"]
    c = simulate_profile(t, v, ambient_c=0.0, seed=2).trace["v_mps"]
    assert np.array_equal(a, b) and not np.array_equal(a, c)


def test_driver_really_stops_and_never_reverses(constant_runs, default_trip):
    tr = constant_runs[0.0].trace
    assert tr["v_mps"].min() >= 0.0
    assert constant_runs[0.0].summary["stops"] == 5  # the five stops of the built-in trip
    assert abs(tr["position_m"][-1] - np.trapezoid(default_trip[1], default_trip[0])) < 0.05 * tr["position_m"][-1]


def test_fuel_from_maf_and_lambda():
    maf = np.array([14.7, 29.4, 0.0])
    lam = np.array([1.0, 0.8, 1.0])
    assert energy.fuel_rate_gps(maf, lam) == pytest.approx([1.0, 2.5, 0.0])


def test_e_eq_charges_a_depleted_battery_and_credits_a_charged_one():
    # 0.1 of a 0.75 kWh pack (270 kJ) at 0.4 J of charge per J of fuel: 675 kJ of fuel
    assert energy.e_eq_j(10e6, 0.6, 0.5, eta=0.4) == pytest.approx(10e6 + 675e3)
    assert energy.e_eq_j(10e6, 0.6, 0.7, eta=0.4) == pytest.approx(10e6 - 675e3)
    assert energy.e_eq_j(10e6, 0.6, 0.6, eta=0.4) == 10e6


def test_fuel_from_maf_and_lambda_signals_matches_plant_fuel():
    """Second method: the fuel the paper's accounting gets from the MAF and lambda signals the car
    reports (``sensors``) is the plant's own fuel flow, rich full-load operation included."""
    car = Prius(ambient_c=-8.0, coolant0_c=40.0, soc0=0.5)
    hvac = HvacCommand(t_s=0.0, tsp_c=24.0, w_bl_pct=50.0)
    maf, lam = [], []
    for accel in [0.0] * 150 + [3.5] * 120 + [0.0] * 100 + [-3.0] * 60 + [1.0] * 100:
        car.step(0.1, accel, hvac)
        s = car.sensors()
        maf.append(s.maf_gps)
        lam.append(s.lambda_ratio)
    lam = np.asarray(lam)
    assert (lam < 1.0).any() and (lam == 1.0).any() and max(maf) > 0.0
    fuel_kg = float(np.sum(energy.fuel_rate_gps(np.asarray(maf), lam))) * 0.1 * 1e-3
    assert fuel_kg * energy.LHV_J_PER_KG == pytest.approx(car.ledger.fuel_j, rel=1e-9)


def test_dahp_and_integral():
    assert energy.p_dahp_w(np.array([40.0]), -10.0, np.array([0.1]))[0] == pytest.approx(1006.0 * 50 * 0.1)
    assert energy.integrate([0.0, 1.0, 2.0], [0.0, 2.0, 2.0]) == pytest.approx(3.0)
