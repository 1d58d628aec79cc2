"""Eco-heating against the project's plant (closed loop through the product loop, ecoheat_core.loop)."""

import numpy as np
import pytest

from ecoheat_core.experiments import eco_heating as eh
from ecoheat_core.identify.calibrate import calibrate_beta, e_dahe_mean_mj, vehicle_log
from ecoheat_core.heating.coolant_model import _prepare
from ecoheat_core.heating.mpc import EcoHeatingMPC
from ecoheat_core import profiles
from ecoheat_core.loop.run import simulate_profile
from ecoheat_core.profiles import default_profile_arrays as default_profile


@pytest.fixture(scope="module")
def setup():
    models, beta, cm, notes = eh.resolve_models()
    prof = profiles.extend_third_stop(*default_profile())
    return models, beta, cm, prof


def test_extend_third_stop():
    t, v = default_profile()
    t2, v2 = profiles.extend_third_stop(t, v, extra_s=60.0)
    s1, s2 = profiles.find_stops(t, v), profiles.find_stops(t2, v2)
    assert len(s1) == len(s2) >= 3
    dur = lambda s: s[1] - s[0]  # noqa: E731
    assert dur(s2[2]) - dur(s1[2]) == 60
    assert [dur(a) for i, a in enumerate(s1) if i != 2] == [dur(a) for i, a in enumerate(s2) if i != 2]
    assert t2[-1] - t[-1] == pytest.approx(60.0)
    with pytest.raises(ValueError):
        profiles.extend_third_stop(np.arange(10.0), np.r_[0, 5, 5, 0, 0, 5, 5, 0, 0, 0])


def test_coolant_forecast_error_vs_plant(setup):
    """30 s coolant forecast of the identified model (given the applied heater power and the
    speed preview) against the plant, on a trip the model was not fitted on."""
    models, _, cm, (t, v) = setup
    errs = []
    for amb in (-8.0, 3.0):
        res = simulate_profile(t, v, ambient_c=amb, heating="constant", seed=3)
        lg = _prepare(vehicle_log(res, amb), models.blower)
        for k in range(0, len(lg["t_s"]) - 31, 5):
            f = cm.predict_coolant(lg["coolant_c"][k], lg["v"][k:k + 31], lg["p_w"][k:k + 30], amb,
                                   soc=lg["soc"][k], on0=bool(lg["engine_on"][k]))
            errs.append(f[-1] - lg["coolant_c"][k + 30])
    e = np.abs(errs)
    print(f"plant 30 s coolant forecast error: mean {e.mean():.2f} K, p95 "
          f"{np.percentile(e, 95):.2f} K, max {e.max():.2f} K, bias {np.mean(errs):+.2f} K")
    assert e.mean() < 1.5 and np.percentile(e, 95) < 4.0


@pytest.mark.slow
@pytest.mark.parametrize("ambient", [-11.0, -6.0, 2.0, 6.0])
def test_predictive_keeps_heat_parity_without_much_more_heat_forced_time(setup, ambient):
    models, beta, cm, (t, v) = setup
    base = simulate_profile(t, v, ambient_c=ambient, heating="constant").summary
    ctl = EcoHeatingMPC(mode="predictive", models=models, beta=beta, coolant_model=cm)
    res = simulate_profile(t, v, ambient_c=ambient, heating=ctl)
    s = res.summary
    # heat parity comes first (docs/eco-heating.md): the debt held back at stops is repaid, so
    # the predictive mode may run the engine for heat somewhat more than constant heating, and
    # it no longer gets a "saving" by delivering much less heat (it did: E_DAHE -24 %). Parity
    # per pair (+-3 %) is what the experiment reports, pair by pair; here the bounds are loose.
    assert s["heat_forced_engine_on_s"] <= base["heat_forced_engine_on_s"] + 30.0
    assert s["e_dahe_mj"] >= 0.92 * base["e_dahe_mj"]
    assert ctl.fallback_count == 0 and s["hvac_invalid_s"] == 0.0
    tr = res.trace
    assert np.all((tr["tsp_c"] >= 18.0 - 1e-9) & (tr["tsp_c"] <= 24.0 + 1e-9))
    assert np.all((tr["w_bl_pct"] >= 10.0 - 1e-9) & (tr["w_bl_pct"] <= 70.0 + 1e-9))


@pytest.mark.slow
@pytest.mark.parametrize("ambient", [-11.0, -8.0])
def test_paper_mode_cold_cases(setup, ambient):
    """In the cold cases the paper's MPC does not raise heat-forced time (it does at mild
    ambients in this plant: see docs/eco-heating.md)."""
    models, beta, cm, (t, v) = setup
    base = simulate_profile(t, v, ambient_c=ambient, heating="constant").summary
    ctl = EcoHeatingMPC(models=models, beta=beta)
    s = simulate_profile(t, v, ambient_c=ambient, heating=ctl).summary
    assert s["heat_forced_engine_on_s"] <= base["heat_forced_engine_on_s"]
    assert ctl.fallback_count == 0


@pytest.mark.slow
def test_e_dahe_parity_after_calibration(setup):
    models, _, _, _ = setup
    prof = default_profile()
    amb = (-8.0, 2.0)
    tab = calibrate_beta(prof, ambients=amb, models=models, tol_pct=0.3)
    tab.check_paper_shape()
    e_eco = e_dahe_mean_mj(prof, amb, lambda: EcoHeatingMPC(models=models, beta=tab))
    e_const = tab.calibration["e_dahe_constant_mj"]
    assert e_eco == pytest.approx(e_const, rel=0.003)
    assert tab.beta_at(0.0) < 1.0 < tab.beta_at(9.0)  # 9 m/s ~ 20 mph


def test_stop_extension_with_few_stops():
    t = np.arange(60.0)
    v = np.r_[np.linspace(0, 10, 10), np.full(20, 10.0), np.linspace(10, 0, 10), np.zeros(20)]
    (t2, v2), note = eh.eco_heating_profile(t, v, extra_s=30.0)
    assert "last one" in note and len(v2) == len(v) + 30
    (t3, v3), note = eh.eco_heating_profile(t, np.full(60, 5.0))
    assert "unchanged" in note and len(v3) == 60


@pytest.mark.slow
def test_parity_calibration_on_a_trip_with_few_stops(setup):
    """Mostly driving: even a near-zero stop value over-delivers, so beta_high is calibrated."""
    from ecoheat_core.profiles import city_profile
    models = setup[0]
    prof = city_profile([(16.0, 120.0, 8.0), (17.0, 120.0, 8.0)])
    tab = calibrate_beta((prof.t_s, prof.v_mps), ambients=(-8.0,), models=models, tol_pct=0.3)
    assert "beta at >= 20 mph" in tab.calibration["calibrated_value"]
    assert 1.0 < tab.beta_at(9.0) <= 1.5 and tab.beta_at(0.0) == pytest.approx(0.5)
    assert abs(tab.calibration["parity_gap_pct"]) <= 0.3
