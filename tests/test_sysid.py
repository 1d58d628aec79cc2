"""Identification of the paper's T_ain regression and the blower map."""

import numpy as np
import pytest

from ecoheat_core.heating.models import BlowerMap, TainModel, load_hvac_models, save_hvac_models
from ecoheat_core.params import ParamError
from ecoheat_core.identify.sysid import fit_tain, identify


def test_least_squares_recovers_a_known_regression():
    rng = np.random.default_rng(3)
    truth = TainModel(a1=0.7, a2=0.085, a3=-0.02, a4=-3.0)
    tsp = rng.uniform(18, 24, 400)
    tcl = rng.uniform(55, 85, 400)
    y = np.array([truth.t_ain_c(a, b) for a, b in zip(tsp, tcl)])
    a, rmse = fit_tain([{"tsp_c": tsp, "coolant_c": tcl, "t_ain_c": y}])
    assert a == pytest.approx([0.7, 0.085, -0.02, -3.0], abs=1e-8)
    assert rmse < 1e-8


@pytest.fixture(scope="module")
def identified():
    return identify()


@pytest.mark.slow
def test_identified_model_generalises_to_held_out_excitation(identified):
    models, report = identified
    # the paper's 4-term form cannot follow the blend door's nonlinearity nor the heater core's
    # effectiveness falling with the blower's flow (no flow term): a few C of error is its own.
    # The bound (7.0 C) has 7 % room over the 6.52 C measured on the recalibrated heater core
    # (125 W/K: effectiveness 0.64 at 0.12 kg/s, 0.98 at 0.03; 6.04 C with 140 W/K). Generalisation
    # is the second check: held out no worse than 1.3 x the fit.
    assert report["rmse_holdout_c"] < 7.0
    assert report["rmse_holdout_c"] < 1.3 * report["rmse_fit_c"]
    t = models.tain
    # physically sensible over the MPC's operating range: hotter with setpoint and with coolant
    for tsp in (18.0, 21.0, 24.0):
        assert t.t_ain_c(tsp, 80.0) > t.t_ain_c(tsp, 60.0)
    for tcl in (60.0, 80.0):
        assert t.t_ain_c(24.0, tcl) > t.t_ain_c(18.0, tcl)


def test_blower_map_is_monotonic_and_invertible(identified):
    bm = identified[0].blower
    assert bm.flow_kgps(10.0) == pytest.approx(0.030, abs=0.003) and bm.flow_kgps(70.0) > 0.1
    for w in (12.0, 33.3, 55.0, 69.0):
        assert bm.pwm_pct(bm.flow_kgps(w)) == pytest.approx(w)


def test_stored_model_round_trip_and_corrupt_file(identified, tmp_path):
    f = tmp_path / "m.json"
    save_hvac_models(identified[0], f)
    assert load_hvac_models(f).tain == identified[0].tain
    f.write_text("{not json")
    with pytest.raises(ParamError, match="malformed"):
        load_hvac_models(f)
    with pytest.raises(ParamError, match="strictly increasing"):
        BlowerMap(w_bl_pct=(10.0, 5.0), m_bl_kgps=(0.03, 0.05))


def test_shipped_model_file_is_loadable():
    m = load_hvac_models()
    assert np.isfinite(m.tain.rmse_holdout_c)


def test_tain_form_has_one_definition():
    """predict, the derivative and the MPC's T_sp polynomial all follow from ``features``."""
    rng = np.random.default_rng(5)
    m = TainModel(a1=0.7, a2=0.085, a3=-0.02, a4=-3.0)
    tsp, tcl = rng.uniform(18, 24, 50), rng.uniform(40, 95, 50)
    f = TainModel.features(tsp, tcl)
    assert f.shape == (50, 4)
    assert np.array_equal(f, np.column_stack([tsp, (tsp - 15.0) * tcl, tsp ** 2, np.ones(50)]))
    y = m.predict(tsp, tcl)
    assert np.allclose(y, f @ np.array(m.coeffs), rtol=1e-14)
    assert m.t_ain_c(float(tsp[0]), float(tcl[0])) == y[0]
    h = 1e-6
    fd = (m.predict(tsp + h, tcl) - m.predict(tsp - h, tcl)) / (2 * h)
    assert np.allclose(m.dt_ain_dtsp(tsp, tcl), fd, rtol=1e-7)
    assert np.allclose(TainModel.features_dtsp(tsp, tcl),
                       (TainModel.features(tsp + h, tcl) - TainModel.features(tsp - h, tcl)) / (2 * h),
                       rtol=1e-6, atol=1e-6)
    q2, q1, q0 = m.tsp_poly(tcl)
    assert np.allclose(q2 * tsp ** 2 + q1 * tsp + q0, y, rtol=1e-13)
    # same bits as the hand-written coefficients they replace (recorded runs replay exactly)
    assert m.tsp_poly(70.0) == (m.a3, m.a1 + m.a2 * 70.0, m.a4 - 15.0 * m.a2 * 70.0)
    assert m.t_ain_c(21.0, 70.0) == m.a1 * 21.0 + m.a2 * (21.0 - 15.0) * 70.0 + m.a3 * 21.0 * 21.0 + m.a4
