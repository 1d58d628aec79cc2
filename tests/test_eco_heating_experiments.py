"""Experiments through the loop: JSON shape, grouping, figures, every trip replayable, and the
savings checked against a second computation from the trips' own tick logs."""

import copy
import json
from pathlib import Path

import numpy as np
import pytest

from ecoheat_core.experiments import combined, eco_heating as eh
from ecoheat_core.loop.run import replay_ticklog
from ecoheat_core.loop.ticklog import read_ticklog
from ecoheat_core.profiles import city_profile, write_profile
from ecoheat_core.profiles import default_profile_arrays as default_profile

LHV_J_PER_KG = 43.0e6  # gasoline (the paper's E_eq)
E_BATT_J = 750.0 * 3600.0  # 0.75 kWh pack
# the identified rate, read from its file by hand (the rate's data, not energy.py's lookup)
RATE_FILE = Path(__file__).resolve().parents[1] / "ecoheat_core" / "params" / "battery_rate.json"


def e_eq_from_log(path) -> float:
    """E_eq recomputed from a tick log's recorded MAF, lambda and SOC (the paper's Eq. 5-7),
    with the log's raw records and none of the loop's meter."""
    ticks = read_ticklog(path).ticks
    fuel_g = sum(t.input.vehicle.maf_gps / (t.input.vehicle.lambda_ratio * 14.7)
                 for t in ticks[1:]) * 0.1
    d_soc = ticks[0].input.vehicle.soc - ticks[-1].input.vehicle.soc
    amb = ticks[0].input.vehicle.ambient_c
    eta = json.loads(RATE_FILE.read_text())["variants"]["default"]["points"]
    eta = np.interp(amb, [p["ambient_c"] for p in eta], [p["eta_batt"] for p in eta])
    return (fuel_g * 1e-3 * LHV_J_PER_KG + E_BATT_J * d_soc / eta) * 1e-6


def test_group_of():
    assert [eh.group_of(a) for a in (-11, -5, -4.9, 0, 0.1, 7)] == \
        ["le_m5", "le_m5", "m5_0", "m5_0", "gt_0", "gt_0"]


@pytest.mark.slow
def test_eco_heating_run_shape_figures_and_replay(tmp_path):
    r = eh.run(profile=default_profile(), ambients=(-8.0, 6.0), out_dir=tmp_path)
    json.dumps(r)  # serializable
    assert len(r["pairs"]) == 2
    p = r["pairs"][0]
    for mode in eh.MODES:
        for k in ("e_eq_mj", "e_dahe_mj", "heat_forced_engine_on_s", "cabin_c_mean"):
            assert np.isfinite(p[mode][k])
    # the saving, from E_eq recomputed out of each trip's own tick log (a second method), and
    # each log replays to identical outputs
    e = {}
    for mode in eh.MODES:
        log = p[mode]["tick_log"]
        res = replay_ticklog(read_ticklog(log))
        assert res.max_diff == 0.0 and res.summary["e_eq_mj"] == p[mode]["e_eq_mj"]
        e[mode] = e_eq_from_log(log)
        assert e[mode] == pytest.approx(p[mode]["e_eq_mj"], rel=1e-6)
    assert p["saving_pct"] == pytest.approx((e["constant"] - e["eco"]) / e["constant"] * 100, abs=1e-4)
    # at -8 C constant heating's engine is forced on for heat (the paper's observation), and the
    # MPC cannot draw more heat than the coolant has: its E_DAHE stays within 25 % of constant's
    assert p["constant"]["heat_forced_engine_on_s"] > 0
    assert abs(p["e_dahe_change_pct"]) < 25.0
    assert r["groups"]["le_m5"]["n"] == 1 and r["groups"]["gt_0"]["n"] == 1
    assert r["fallback_count_total"] == 0
    # parity per pair, with the failed conditions named, and the means over pairs at parity
    for q in r["pairs"]:
        for key in ("", "predictive_"):
            assert isinstance(q[f"{key}parity_ok"], bool)
            assert q[f"{key}parity_ok"] == (q[f"{key}parity_failed"] == [])
        for mode in eh.MODES:
            c = q[mode]["comfort"]
            assert c["from_s"] == 100.0 and np.isfinite(c["pmv_mean"])
            assert c["minutes_below_floor"] >= 0.0
    for mode in ("eco", "eco-predictive"):
        st = r["modes"][mode]["all"]
        assert st["n_at_parity"] + st["n_not_at_parity"] == 2
        assert len(r["modes"][mode]["not_at_parity"]) == st["n_not_at_parity"]
    assert set(r["targets"]) >= {"better_mode", "saving_city_family_le_m5_pct",
                                 "heat_idle_fuel_avoided_pct"}
    # the figures re-simulate the result's first trip in every mode at three ambients: on its
    # first 150 s here (the whole trip takes 12 s more; test_figures.py checks the drawing)
    short = copy.deepcopy(r)
    ft = short["config"]["figure_trip"]
    n = int(np.searchsorted(np.asarray(ft["t_s"]), 150.0, side="right"))
    ft["t_s"], ft["v_mps"] = ft["t_s"][:n], ft["v_mps"][:n]
    paths = eh.write_figures(short, tmp_path)
    # five figures, each as a PNG and an SVG (figures), none empty
    pngs = sorted(q.stem for q in paths if q.suffix == ".png")
    assert len(pngs) == 5 and pngs == sorted(q.stem for q in paths if q.suffix == ".svg")
    assert all(q.stat().st_size > 1000 for q in paths)


def _pair(group, saving, ok, idle_c, idle_e):
    par = {"parity_ok": ok, "failed": [] if ok else ["heat: E_DAHE -9.0 % (limit +-3 %)"],
           "pmv_gap": 0.0}
    trip = lambda idle: {"heat_idle_fuel_g": idle, "fallback_count": 0}  # noqa: E731
    return {"set": "city-family", "trip": "t", "ambient_c": -8.0, "group": group,
            "constant": trip(idle_c), "eco": trip(idle_e), "eco-predictive": trip(idle_e),
            "eco-bank": trip(idle_e), "free_heat_ceiling_pct": 4.0,
            **{f"{k}{x}": v for k in ("", "predictive_", "bank_") for x, v in (
                ("saving_pct", saving), ("e_dahe_change_pct", -1.0), ("parity_ok", ok),
                ("parity_failed", par["failed"]), ("parity", par))}}


def test_means_are_over_pairs_at_parity_only():
    pairs = [_pair("le_m5", 2.0, True, 10.0, 2.0), _pair("le_m5", 9.0, False, 10.0, 0.0),
             _pair("gt_0", 1.0, True, 0.0, 0.0)]
    r = eh.summarize(pairs, notes={}, config={})
    st = r["modes"]["eco"]
    assert st["all"]["n_at_parity"] == 2 and st["all"]["n_not_at_parity"] == 1
    assert st["all"]["saving_pct_mean_at_parity"] == pytest.approx(1.5)
    assert st["all"]["saving_pct_mean_all_pairs"] == pytest.approx(4.0)
    assert st["groups"]["le_m5"]["saving_pct_mean_at_parity"] == pytest.approx(2.0)
    # heat-forced idle fuel avoided, summed over the pairs at parity: 1 - 2 / 10
    assert st["all"]["heat_idle_fuel_avoided_pct_at_parity"] == pytest.approx(80.0)
    assert st["not_at_parity"][0]["failed"] == ["heat: E_DAHE -9.0 % (limit +-3 %)"]
    assert r["targets"]["saving_city_family_le_m5_pct"]["value"] == pytest.approx(2.0)
    assert r["targets"]["heat_idle_fuel_avoided_pct"]["met"] is True
    # the free-heat ceiling beside each mode, over the same pairs, and the share of it
    b = r["per_mode"]["eco-bank"]
    assert b["free_heat_ceiling_pct_mean_at_parity"] == pytest.approx(4.0)
    assert b["share_of_ceiling_at_parity"] == pytest.approx(1.5 / 4.0)
    assert b["city_family_le_m5"]["n_at_parity"] == 1


def test_free_heat_ceiling_energy_limits():
    """The ceiling is at most the idle's fuel energy over E_eq (the charge credit only lowers
    it), zero with no idling, and zero where the charge's E_eq credit equals the fuel (all of
    it came back at the marginal rate)."""
    c = {"e_eq_mj": 10.0, "heat_idle_fuel_g": 10.0, "heat_idle_charge_j": 0.0, "eta_batt": 0.43}
    fuel_pct = 10e-3 * 43e6 / 10e6 * 100.0
    assert eh.free_heat_ceiling_pct(c) == pytest.approx(fuel_pct)
    c2 = {**c, "heat_idle_charge_j": 0.1e6}
    assert 0.0 < eh.free_heat_ceiling_pct(c2) < fuel_pct
    assert eh.free_heat_ceiling_pct({**c, "heat_idle_charge_j": 10e-3 * 43e6 * 0.43}) == \
        pytest.approx(0.0, abs=1e-12)
    assert eh.free_heat_ceiling_pct({**c, "heat_idle_fuel_g": 0.0}) == 0.0


@pytest.mark.slow
def test_combined_with_injected_trips(tmp_path):
    normal = city_profile([(16.0, 30.0, 40.0), (17.0, 20.0, 60.0), (15.0, 30.0, 90.0),
                           (16.0, 30.0, 5.0)])
    eco = city_profile([(14.0, 40.0, 20.0), (14.0, 30.0, 40.0), (14.0, 40.0, 70.0),
                        (14.0, 30.0, 5.0)], accel_mps2=0.8, decel_mps2=0.8)
    trips = {}
    for d, prof in (("normal", normal), ("eco", eco)):  # the grid's trips are data: files
        trips[d] = tmp_path / f"{d}.csv"
        write_profile(trips[d], prof.t_s, prof.v_mps)
    r = combined.run(runs=1, trips=trips, out_dir=tmp_path)
    row = r["runs"][0]
    json.dumps(r)
    e = {k: e_eq_from_log(row[k]["tick_log"]) for k in combined.CASES}
    assert row["saving_pct"] == pytest.approx(
        (e["normal_constant"] - e["eco_eco"]) / e["normal_constant"] * 100, abs=1e-4)
    # the gentler profile with shorter stops needs less energy at the same heating
    assert e["eco_constant"] < e["normal_constant"]
    # both trips' times beside the saving; these profiles end standing: nothing to credit
    for case in combined.CASES:
        assert r["trip_time_s"][case] == row[case]["duration_s"] > 100.0
        assert row[case]["kinetic_credit_mj"] == 0.0
    # heating parity by mean delivered power (the trips differ in length), failures named
    for key in ("", "predictive_", "bank_"):
        assert row[f"{key}parity"]["heat_basis"] == "mean delivered power"
        assert row[f"{key}parity_ok"] == (row[f"{key}parity_failed"] == [])
    assert set(r["at_parity"]) == {"eco", "eco-predictive", "eco-bank"}
    assert row["bank_saving_pct"] == pytest.approx(
        (e["normal_constant"] - e["eco_bank"]) / e["normal_constant"] * 100, abs=1e-4)
