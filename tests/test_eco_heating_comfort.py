"""Comfort, defined once (heating/comfort.py): the ISO 7730 index, its parameters refused when out
of range, per-trip figures after the warm-up, parity, the controller-side meter at a low rate, and
the evaluation's MRT from the plant's interior node."""

import json
import math

import numpy as np
import pytest

from ecoheat_core.heating import comfort as cf
from ecoheat_core.params import ParamError


def test_pmv_is_iso7730_and_reacts_to_air_radiant_and_air_speed():
    from pythermalcomfort.models import pmv_ppd_iso

    p = cf.ComfortParams()
    pmv, ppd = cf.pmv_ppd(20.0, 19.0, 0.074, p)
    # the same numbers straight from pythermalcomfort with the documented inputs
    from pythermalcomfort.environment import v_relative

    vr = v_relative(float(cf.air_speed_mps(0.074, p)), p.met)
    ref = pmv_ppd_iso(tdb=20.0, tr=19.0, vr=vr, rh=p.rh_pct, met=p.met, clo=p.clo,
                      limit_inputs=False, round_output=False)
    assert float(pmv) == pytest.approx(float(ref.pmv)) and float(ppd) == pytest.approx(float(ref.ppd))
    warmer, _ = cf.pmv_ppd(22.0, 19.0, 0.074, p)
    radiant, _ = cf.pmv_ppd(20.0, 21.0, 0.074, p)
    draught, _ = cf.pmv_ppd(20.0, 19.0, 0.118, p)
    assert warmer > pmv and radiant > pmv and draught < pmv
    # 18 C cabin air in winter clothing is about PMV -1 (the floor's rationale)
    at_floor, _ = cf.pmv_ppd(18.0, 18.0, 0.074, p)
    assert -1.5 < float(at_floor) < -0.8


@pytest.mark.parametrize("key,value", [("clo", 5.0), ("met", 0.1), ("floor_c", 30.0),
                                       ("floor_c", float("nan")), ("rh_pct", -1.0)])
def test_out_of_range_comfort_parameter_refused_at_load_with_the_key_named(tmp_path, key, value):
    doc = json.loads(cf.COMFORT_PATH.read_text())
    doc[key] = value
    path = tmp_path / "comfort.json"
    path.write_text(json.dumps(doc).replace("NaN", "NaN"))
    with pytest.raises(ParamError, match=key):
        cf.load_comfort_params(path)
    with pytest.raises(ParamError, match=key):
        cf.ComfortParams(**{key: value})


def test_unknown_comfort_key_refused(tmp_path):
    doc = json.loads(cf.COMFORT_PATH.read_text())
    doc["clo_typo"] = 1.0
    path = tmp_path / "comfort.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(ParamError, match="clo_typo"):
        cf.load_comfort_params(path)


def test_the_shipped_parameters_load():
    p = cf.load_comfort_params()
    assert p.clo == 1.0 and p.met == 1.2 and p.floor_c == 18.0


def test_trip_comfort_after_the_warmup_and_minutes_below_the_floor():
    t = np.arange(0.0, 600.0, 0.1)
    air = np.where(t < 300.0, 17.0, 21.0)  # 5 min below 18 C, of which 100 s in the warm-up
    c = cf.trip_comfort(t, air, air - 1.0, np.full(t.size, 0.074), t_from_s=100.0)
    assert c["minutes_below_floor"] == pytest.approx(200.0 / 60.0, abs=0.01)
    assert c["kmin_below_floor"] == pytest.approx(1.0 * 200.0 / 60.0, abs=0.01)  # 1 K for 200 s
    assert c["cabin_c_mean"] == pytest.approx((200 * 17 + 300 * 21) / 500, abs=0.01)
    assert -1.5 < c["pmv_mean"] < 0.0 and c["samples"] == 500
    assert cf.trip_comfort(t, air, air, np.full(t.size, 0.074), t_from_s=None)["pmv_mean"] is None


def test_warmup_end():
    assert cf.warmup_end_s(False) == 100.0
    t = np.arange(0.0, 100.0, 1.0)
    assert cf.warmup_end_s(True, t, np.linspace(-5.0, 25.0, t.size)) == pytest.approx(76.0)
    assert cf.warmup_end_s(True, t, np.full(t.size, 10.0)) is None


def _trip(e_dahe, duration, pmv, cabin, below):
    return {"e_dahe_mj": e_dahe, "duration_s": duration,
            "comfort": {"pmv_mean": pmv, "cabin_c_mean": cabin, "kmin_below_floor": below}}


def test_parity_conditions_named():
    c = _trip(2.0, 600.0, -0.5, 21.0, 0.0)
    ok = cf.parity(_trip(2.05, 600.0, -0.45, 20.7, 0.0), c)
    assert ok["parity_ok"] and ok["failed"] == []
    bad = cf.parity(_trip(1.8, 600.0, -0.8, 19.9, 1.5), c)
    assert not bad["parity_ok"]
    assert [f.split(":")[0] for f in bad["failed"]] == ["heat", "comfort", "floor"]
    # PMV off by more than 0.1 but the cabin within 0.5 C: comfort holds
    assert cf.parity(_trip(2.0, 600.0, -0.7, 20.6, 0.0), c)["parity_ok"]
    # one-sided: a cabin warmer by 0.7 C and PMV +0.3 passes (it failed before issue 26)
    assert cf.parity(_trip(2.0, 600.0, -0.2, 21.7, 0.0), c)["parity_ok"]
    # the floor allows 0.5 K min per 10 min beyond the baseline's own: 0.45 passes, 0.55 not
    assert cf.parity(_trip(2.0, 600.0, -0.5, 21.0, 0.45), c)["parity_ok"]
    assert not cf.parity(_trip(2.0, 600.0, -0.5, 21.0, 0.55), c)["parity_ok"]
    assert cf.parity(_trip(2.0, 1200.0, -0.5, 21.0, 0.95), _trip(2.0, 1200.0, -0.5, 21.0, 0.0))["parity_ok"]
    # unequal trips: the mean delivered power, not E_DAHE
    longer = _trip(2.2, 660.0, -0.5, 21.0, 0.0)
    assert not cf.parity(longer, c)["parity_ok"]
    assert cf.parity(longer, c, unequal_length=True)["parity_ok"]
    assert "no comfort figures" in cf.parity(_trip(2.0, 600.0, None, None, None), c)["failed"][0]


def test_mrt_estimate_lags_the_air():
    m = cf.MrtEstimate(100.0)
    assert m.update(0.0, 20.0) == 20.0
    assert m.update(100.0, 30.0) == pytest.approx(20.0 + 10.0 * (1 - math.exp(-1.0)))
    assert m.update(float("nan"), 30.0) == pytest.approx(20.0 + 10.0 * (1 - math.exp(-1.0)))
    assert m.update(50.0, 10.0) == 10.0  # time went backwards: a new run


def test_comfort_meter_is_low_rate_and_never_raises():
    meter = cf.ComfortMeter(background=False)
    c0 = meter.update(0.0, 20.0, 40.0)
    assert c0["status"] == "ok" and c0["pmv"] is not None
    assert meter.update(1.0, 25.0, 40.0) is c0  # not due yet: the held figures
    c5 = meter.update(5.0, 25.0, 40.0)
    assert c5 is not c0 and c5["pmv"] > c0["pmv"]
    bad = meter.update(10.0, float("nan"), 40.0)
    assert bad["pmv"] is None


@pytest.mark.slow
def test_plant_mrt_is_the_plant_interior_node():
    from ecoheat_core.experiments import eco_heating as eh
    from ecoheat_core.profiles import city_profile

    prof = city_profile([(12.0, 20.0, 30.0)])
    r = eh.simulate_mode((prof.t_s, prof.v_mps), -8.0, "constant")
    mrt = eh.plant_mrt_c(r, {k: np.asarray(v) for k, v in r.trace.items()})
    assert mrt[-1] == pytest.approx(r.source.plant.cabin_interior_c, abs=1e-9)
    assert np.all(np.abs(np.diff(mrt)) < 0.01)  # the slow node
