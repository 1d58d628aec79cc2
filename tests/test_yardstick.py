"""The yardstick (issue 26): E_eq at the plant's identified battery rate.

Independent answers: the plant itself (the same trip from three start SOCs must cost the same
equivalent energy, the plant's own marginal behaviour), a closed form for the J1711 share, and
the rate file's physical range."""

import json
import numpy as np
import math

import pytest

from ecoheat_core import energy
from ecoheat_core.loop.run import profile_params, run_trip
from ecoheat_core.profiles import BUILTIN_PROFILES


def _city_e_eq(ambient_c: float, soc0: float) -> dict:
    p = BUILTIN_PROFILES["city"][0]()
    return run_trip(profile_params(p.t_s, p.v_mps, ambient_c=ambient_c, soc0=soc0,
                                   label="city")).summary


@pytest.mark.parametrize("ambient_c", [7.0, -8.0])
def test_e_eq_is_neutral_to_the_start_soc(ambient_c):
    """The built-in city trip from SOC 0.55, 0.60, 0.65: E_eq within 0.5 % (issue 26's target;
    with eta_sys = 0.30 it moved 4.5 % warm and 5.6 % at -8 C), while the fuel itself moves
    by > 10 % (so the test can fail: a wrong rate does not cancel the SOC term)."""
    s = [_city_e_eq(ambient_c, soc) for soc in (0.55, 0.60, 0.65)]
    e = [x["e_eq_mj"] for x in s]
    fuel = [x["fuel_mj"] for x in s]
    assert (max(fuel) - min(fuel)) / min(fuel) > 0.10
    assert (max(e) - min(e)) / min(e) < 0.005, e
    # the old hand-estimated rate would not pass: recomputed at 0.30
    old = [energy.e_eq_j(x["fuel_mj"] * 1e6, x["soc_start"], x["soc_end"], eta=0.30) for x in s]
    assert (max(old) - min(old)) / min(old) > 0.02


def test_a_trip_from_the_converged_soc_is_charge_sustaining():
    """Started at the identified soc_cs, the city trip's NEC is within J1711's 1 % band."""
    rate = energy.battery_rate(None)
    s = _city_e_eq(7.0, rate.soc_cs_at(7.0))
    assert s["within_j1711"], s["nec_pct_of_fuel"]
    assert abs(s["soc_end"] - s["soc_start"]) < 0.01


def test_j1711_share_closed_form():
    # 0.01 of a 0.75 kWh pack = 27 kJ; over 2.7 MJ of fuel: +1.0 %
    r = energy.j1711(2.7e6, 0.60, 0.61)
    assert r["nec_mj"] == pytest.approx(0.027)
    assert r["nec_pct_of_fuel"] == pytest.approx(1.0)
    assert energy.j1711(2.7e6, 0.60, 0.611)["within_j1711"] is False
    assert energy.j1711(2.7e6, 0.60, 0.595)["within_j1711"] is True


def test_identified_rates_are_physical_and_heat_forcing_raises_them():
    """Every identified rate lies in 0.2-0.6 (load refuses others). At -8 C the engine runs for
    heat anyway, and the charge made on top of that running costs only the marginal fuel of the
    extra load (no start, no idle losses of its own), so eta must be higher than warm."""
    r = energy.battery_rate(None)
    for eta in r.eta:
        assert 0.2 <= eta <= 0.6
    assert r.eta_at(-8.0) > r.eta_at(20.0)


def test_a_rate_outside_its_range_is_refused_with_the_file_named(tmp_path):
    data = json.loads(energy.BATTERY_RATE_FILE.read_text())
    data["variants"]["default"]["points"][0]["eta_batt"] = 0.9
    bad = tmp_path / "rate.json"
    bad.write_text(json.dumps(data))
    with pytest.raises(energy.RateError, match=r"rate\.json.*eta_batt 0\.9 outside"):
        energy.load_battery_rates(bad)
    data["variants"]["default"]["points"][0]["eta_batt"] = math.nan
    bad.write_text(json.dumps(data))
    with pytest.raises(energy.RateError, match="not finite"):
        energy.load_battery_rates(bad)
    with pytest.raises(energy.RateError, match="not found"):
        energy.load_battery_rates(tmp_path / "missing.json")
    with pytest.raises(energy.RateError, match="no identified rate"):
        energy.battery_rate("no_such_car")


def test_kinetic_credit_closed_form():
    # 1,500 kg from 15 to 18 m/s: 0.5 * 1500 * (324 - 225) = 74.25 kJ, at eta 0.37
    assert energy.kinetic_credit_j(1500.0, 18.0, 15.0, eta=0.37) == pytest.approx(74250 / 0.37)


# -------------------------------------------------------------- the baseline human (RDE)
def test_rde_indicators_closed_form():
    """A steady 1 m/s^2 launch from 0 to 15 m/s, then 60 s at 15 m/s: on the launch v*a =
    v (m^2/s^3), so its 95th percentile is that of 1..14 (central differences: the last launch
    sample sees half the step); RPA = sum(v*a dt) / distance."""
    from ecoheat_core.experiments import rde

    v = np.r_[np.arange(0.0, 15.0, 1.0), np.full(60, 15.0)]
    out = rde.indicators(v, v_limit_mps=17.88)
    va = v[1:-1] * (v[2:] - v[:-2]) / 2.0
    pos = va[(v[2:] - v[:-2]) / 2.0 > 0.1]
    assert out["va_pos95_m2ps3"] == pytest.approx(np.percentile(pos, 95))
    assert out["rpa_mps2"] == pytest.approx(pos.sum() / v.sum())
    assert out["v_mean_kmh"] == pytest.approx(3.6 * v.mean())
    # the regulation's bounds at this mean speed (Reg. (EU) 2017/1151 Annex IIIa App. 7a)
    vm = 3.6 * v.mean()
    assert out["va_pos95_bound"] == pytest.approx(0.136 * vm + 14.44)
    assert out["rpa_bound"] == pytest.approx(-0.0016 * vm + 0.1755)
    assert out["inside"] and out["stops_per_km"] == 0.0 and out["over_limit_share"] == 0.0


def test_rde_flags_a_too_dynamic_and_a_too_timid_trip():
    from ecoheat_core.experiments import rde

    # stop-and-go at 3 m/s^2 up to 15 m/s: v*a up to 45 m^2/s^3
    hard = np.tile(np.r_[np.arange(0.0, 15.0, 3.0), np.full(5, 15.0), np.arange(15.0, 0.0, -3.0),
                         np.zeros(3)], 6)
    out = rde.indicators(hard, v_limit_mps=17.88)
    assert out["too_dynamic"] and not out["inside"] and out["stops_per_km"] > 0
    # a long cruise with one gentle launch: RPA far below the bound
    timid = np.r_[np.linspace(0.0, 15.0, 60), np.full(600, 15.0)]
    out = rde.indicators(timid, v_limit_mps=17.88)
    assert out["too_timid"] and not out["too_dynamic"]


def test_the_packaged_rate_is_the_plants_own():
    """The rate file is identified from the plant: re-identified now at +20 C on the paper's car
    (five city trips), it must agree with the packaged point (a plant change that was not
    followed by ``scripts/identify_battery_rate.py --out`` fails here)."""
    from ecoheat_core.identify.battery_rate import city_trips, fit

    now = fit(city_trips(None, 20.0))
    packaged = energy.battery_rate(None)
    assert now["eta_batt"] == pytest.approx(packaged.eta_at(20.0), abs=1e-6)
    assert now["soc_cs"] == pytest.approx(packaged.soc_cs_at(20.0), abs=1e-6)
    assert now["r2"] > 0.99


# -------------------------------------------------------------- bad input to the corridor's brain
def test_an_unknown_human_model_or_a_malformed_recorded_brain_is_refused_by_name():
    import dataclasses

    from ecoheat_core.sweep.trips import corridor_params
    from ecoheat_core.loop.corridor import decode_brain
    from ecoheat_core.loop.params import SourceUnavailable
    from ecoheat_core.loop.run import make_sim_source
    from ecoheat_core.loop.scenarios import load_scenario

    p = dataclasses.replace(corridor_params("normal", 0, ambient_c=20.0), human_model="nope")
    with pytest.raises(SourceUnavailable, match="unknown human model 'nope'"):
        make_sim_source(p, load_scenario(p))
    base = corridor_params("eco", 0, ambient_c=20.0)
    good = dict(profile="previews:eco-seed0", profile_t_s=(0.0, 0.0, 0.0, 0.0),
                profile_v_mps=(0.0, 1.0, 15.0, 15.0))
    t_force, previews = decode_brain(dataclasses.replace(base, **good))
    assert list(t_force) == [0.0] and previews[0].speed_at(0.5) == 15.0
    for bad, needle in [
        (dict(good, profile="intention"), "needs profile 'previews'"),
        (dict(good, profile_v_mps=(0.0, 1.0, float("nan"), 15.0)), "finite"),
        (dict(good, profile_t_s=(1.0, 1.0, 0.0, 0.0)), "in order"),
        (dict(good, profile_v_mps=(0.0, 0.0, 15.0, 15.0)), "dt > 0"),
        (dict(good, profile_v_mps=(0.0, 1.0, -1.0, 15.0)), "speeds >= 0"),
        (dict(good, profile_v_mps=(0.0, 1.0, 15.0)), "one length"),
    ]:
        with pytest.raises(SourceUnavailable, match=needle):
            decode_brain(dataclasses.replace(base, **bad))
