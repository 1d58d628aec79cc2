"""``ecoheat validate`` and the plant's cold starts: the EPA test procedures as implemented
(weighting, bags, soak, SOC correction) against hand arithmetic and closed forms; cold starts
against hot starts; the heat request against the heater's demand; the energy balance with cold
starts; the quick validation against the EPA's figures of the car."""

import json
import math

import numpy as np
import pytest

from ecoheat_core.experiments import validate as V
from ecoheat_core.heating.constant import ConstantHeating
from ecoheat_core.loop.run import profile_params, run_trip
from ecoheat_core.profiles import FTP_BAG1_END_S, profile_by_name_or_path, validate
from ecoheat_core.types import HvacCommand
from ecoheat_core.units import mpg
from ecoheat_core.vehicle.params import load_vehicle_params
from ecoheat_core.vehicle.plant import Prius

P = load_vehicle_params()
REL_TOL = 0.01
HEAT = ConstantHeating()  # the paper's constant heating, 23 C / 40 %
OFF = V.HVAC_OFF


def _bag1():
    u = profile_by_name_or_path("udds")
    keep = u.t_s <= FTP_BAG1_END_S
    return validate(u.t_s[keep], u.v_mps[keep], source="udds-bag1")


BAG1 = _bag1()


def _drive(ambient_c, hvac=OFF, **start):
    rp = profile_params(BAG1.t_s, BAG1.v_mps, ambient_c=ambient_c, heating="constant", seed=0, **start)
    return run_trip(rp, heating=hvac, record_trace=True)


def _e_eq_mj(run):
    return run.summary["e_eq_mj"]


# ---------------------------------------------------------------- the procedures' arithmetic
def test_mpg_is_miles_per_us_gallon():
    # one US gallon of gasoline (3.785411784 L at 0.745 kg/L) over one mile is 1 mpg
    assert mpg(3.785411784 * 0.745, 1609.344, 0.745) == pytest.approx(1.0, rel=1e-12)
    assert mpg(1.0, 10_000.0, 0.745) == pytest.approx(10_000.0 / 1609.344 / (1.0 / 0.745 / 3.785411784))


def test_ftp_weighting_is_the_epa_formula():
    """0.43 (Yc + Ys) / (Dc + Ds) + 0.57 (Yh + Ys) / (Dh + Ds), by hand: bags of 150, 110, 130 g
    over 5.8, 6.2, 5.8 km."""
    rho = 0.745
    g_per_mi = (0.43 * (150 + 110) / (5.8 + 6.2) + 0.57 * (130 + 110) / (5.8 + 6.2)) * 1.609344  # g per mile
    expected = 1.0 / (g_per_mi / 1000.0 / rho / 3.785411784)
    got = V._weighted_mpg(150.0, 110.0, 130.0, 5800.0, 6200.0, 5800.0, rho)
    assert got == pytest.approx(expected, rel=1e-12)
    # the hot bag counts more than the cold one
    assert V._weighted_mpg(150.0, 110.0, 140.0, 5800.0, 6200.0, 5800.0, rho) < \
        V._weighted_mpg(160.0, 110.0, 130.0, 5800.0, 6200.0, 5800.0, rho)


def test_soc_correction_is_the_papers_e_eq():
    ph = V.Phase(fuel_g=100.0, distance_m=5000.0, soc_start=0.60, soc_end=0.66, duration_s=505.0)
    stored_j = 0.06 * 750.0 * 3600.0  # 0.75 kWh pack
    assert ph.corrected_fuel_g == pytest.approx(100.0 - stored_j / 0.30 / 43.0e6 * 1e3, rel=1e-12)
    assert ph.nec_share == pytest.approx(-stored_j / (100e-3 * 43.0e6), rel=1e-12)
    flat = V.Phase(fuel_g=100.0, distance_m=5000.0, soc_start=0.6, soc_end=0.6, duration_s=505.0)
    assert flat.corrected_fuel_g == pytest.approx(100.0) and flat.nec_share == 0.0


@pytest.fixture(scope="module")
def warm_ftp():
    return V.ftp(V.WARM_AMBIENT_C, OFF)


def test_ftp_bags_soak_and_hot_start_follow_the_procedure(warm_ftp):
    r = warm_ftp
    b = r["bags"]
    udds = profile_by_name_or_path("udds")
    # bags 1-2 are the UDDS, split at 505 s; bag 3 drives bag 1's schedule again
    assert b["1"]["duration_s"] == pytest.approx(FTP_BAG1_END_S) and b["3"]["duration_s"] == pytest.approx(FTP_BAG1_END_S)
    assert b["1"]["distance_m"] + b["2"]["distance_m"] == pytest.approx(udds.distance_m(), rel=0.02)
    assert b["3"]["distance_m"] == pytest.approx(b["1"]["distance_m"], rel=1e-3)
    # the SOC runs on from bag to bag (bag 3 starts where the UDDS ended)
    assert b["2"]["soc_start"] == pytest.approx(b["1"]["soc_end"], abs=1e-12)
    assert b["3"]["soc_start"] == pytest.approx(b["2"]["soc_end"], abs=1e-12)
    # the 10 min soak: Newton cooling of the coolant node through the block loss (closed form)
    s = r["soak"]
    tau = P.thermal.coolant_heat_capacity_j_per_k / P.thermal.engine_loss_ua_w_per_k
    amb = V.WARM_AMBIENT_C
    assert s["coolant_after_c"] == pytest.approx(amb + (s["coolant_before_c"] - amb) * math.exp(-600.0 / tau), rel=1e-9)
    # the hot start is hotter than the cold start and burns less
    assert s["coolant_after_c"] > amb + 20.0
    assert b["3"]["fuel_g"] < b["1"]["fuel_g"]
    # HVAC off: the engine never runs for heat
    assert r["heat_forced_engine_on_s"] == 0.0


# ---------------------------------------------------------------- cold starts
@pytest.fixture(scope="module")
def bag1_runs():
    """UDDS bag 1 (505 s), HVAC off: cold starts at three ambients and hot starts at two."""
    cold = {a: _drive(a, cold_start=True) for a in (-7.0, 10.0, 24.0)}
    hot = {a: _drive(a, cabin0_c=a) for a in (-7.0, 24.0)}
    return cold, hot


@pytest.mark.slow
def test_cold_start_burns_more_than_hot_start_and_more_the_colder(bag1_runs):
    cold, hot = bag1_runs
    for a in (-7.0, 24.0):
        assert cold[a].summary["fuel_g"] > 1.03 * hot[a].summary["fuel_g"], a
        assert _e_eq_mj(cold[a]) > 1.03 * _e_eq_mj(hot[a]), a
    # colder start, more fuel (SOC-corrected and not)
    assert _e_eq_mj(cold[-7.0]) > _e_eq_mj(cold[10.0]) > _e_eq_mj(cold[24.0])
    assert cold[-7.0].summary["fuel_g"] > cold[10.0].summary["fuel_g"] > cold[24.0].summary["fuel_g"]
    # a cold start really starts cold: coolant and cabin at ambient in the first row
    for a, r in cold.items():
        assert r.trace["coolant_c"][0] == pytest.approx(a, abs=0.5)
        assert r.trace["cabin_c"][0] == pytest.approx(a, abs=0.5)


@pytest.mark.slow
def test_no_heat_forced_engine_time_when_no_heat_is_asked_for(bag1_runs):
    cold, hot = bag1_runs
    # HVAC off (blower off, setpoint LO): never, however cold the engine
    for r in list(cold.values()) + list(hot.values()):
        assert r.summary["plant_truth"]["heat_forced_engine_on_s"] == 0.0
        assert not np.any(r.trace["heat_request"])
    # the paper's constant heating (23 C) with the cabin already above the setpoint (warm day)
    for amb in (24.0, 30.0):
        r = _drive(amb, hvac=HEAT, cold_start=True)
        assert r.summary["plant_truth"]["heat_forced_engine_on_s"] == 0.0, amb
    # ... and the same cold start at -7 C does run the engine for heat
    assert _drive(-7.0, hvac=HEAT, cold_start=True).summary["plant_truth"]["heat_forced_engine_on_s"] > 60.0


@pytest.mark.slow
def test_heat_forced_engine_time_is_monotonic_in_ambient():
    """Colder, at least as much engine time forced on for heat.

    Warm starts (the paper's setting), as the mean over four family trips: on one trip the on/off
    thresholds make the forced time a staircase in ambient with small steps back (a period that
    starts at a stop at one ambient starts while driving, or a stop later, at another), which the
    mean over trips smooths. Cold starts of UDDS bag 1: there the engine runs throughout whenever
    heat is asked for, and only the split of that time between running for heat and for power
    moves (the denser cold air's road load and the SOC path give power a second or two more),
    hence a 1 % tolerance on the heat-forced time and none on the engine's running time."""
    from ecoheat_core.profiles import city_family

    trips = [city_family(i) for i in range(4)]
    ambients = (-15.0, -10.0, -5.0, 0.0, 5.0, 24.0)
    forced = []
    for a in ambients:
        per_trip = [run_trip(profile_params(p.t_s, p.v_mps, ambient_c=a, heating="constant", seed=0),
                             record_trace=True).summary["plant_truth"]["heat_forced_engine_on_s"] for p in trips]
        forced.append(float(np.mean(per_trip)))
    assert all(x >= y for x, y in zip(forced, forced[1:])), dict(zip(ambients, forced))
    assert forced[0] > 100.0 and forced[-1] == 0.0
    cold_ambients = (-15.0, -7.0, 10.0, 18.0, 24.0)
    runs = [_drive(a, hvac=HEAT, cold_start=True) for a in cold_ambients]
    cold = [r.summary["plant_truth"]["heat_forced_engine_on_s"] for r in runs]
    assert all(x >= 0.99 * y for x, y in zip(cold, cold[1:])), dict(zip(cold_ambients, cold))
    on = [r.summary["engine_on_s"] for r in runs]
    assert all(x >= y for x, y in zip(on, on[1:])), dict(zip(cold_ambients, on))
    assert cold[0] > 300.0 and cold[-1] == 0.0


def test_heat_request_follows_the_heaters_demand():
    """The plant alone: a coolant below the engine-on threshold asks for the engine only while
    the HVAC asks for heat (blower on, setpoint above LO, cabin below the setpoint)."""
    cool = P.supervisor.heat_on_coolant_c - 10.0

    def requested(tsp, w_bl, cabin):
        car = Prius(ambient_c=-8.0, coolant0_c=cool, cabin0_c=cabin, soc0=0.6, params=P)
        rows = [car.step(0.1, 0.0, HvacCommand(t_s=0.0, tsp_c=tsp, w_bl_pct=w_bl)) for _ in range(20)]
        return any(r["heat_request"] for r in rows), any(r["heat_forced"] and r["engine_on"] for r in rows)

    assert requested(23.0, 40.0, 10.0) == (True, True)
    assert requested(23.0, 0.0, 10.0) == (False, False)  # blower off
    assert requested(15.0, 40.0, 10.0) == (False, False)  # setpoint LO: blend door shut
    assert requested(23.0, 40.0, 25.0) == (False, False)  # the cabin is warm enough
    assert requested(32.0, 100.0, 25.0) == (True, True)  # maximum heat asks for it


# ---------------------------------------------------------------- energy balance with a cold start
@pytest.mark.slow
@pytest.mark.parametrize("car", ["paper", "tested"])
def test_energy_balance_closes_with_a_cold_start(car):
    """Conservation over a cold-start UDDS bag 1 under the cold test's heat, for the default plant
    (Li-ion) and the tested car (NiMH, whose charge efficiency < 1 turns part of every charge
    into heat): fuel + battery = motion + losses + heat, the coolant's and the cabin's balances,
    the SOC change = the battery's ledger."""
    amb = -7.0
    vp = P if car == "paper" else V.tested_car(variant=V.NIMH_CAR)
    rp = profile_params(BAG1.t_s, BAG1.v_mps, ambient_c=amb, heating="constant", seed=0, cold_start=True)
    r = run_trip(rp, heating=V.COLD_TEST_HVAC, record_trace=True, vehicle_params=vp)
    assert r.summary["plant_truth"]["heat_forced_engine_on_s"] > 0.0
    L, fin = r.truth.ledger, r.truth.final
    sources = L["fuel_j"] + L["battery_chem_j"]
    sinks = (fin["kinetic_j"] + L["aero_j"] + L["rolling_j"] + L["friction_brake_j"] + L["driveline_loss_j"]
             + L["mg_loss_j"] + L["battery_loss_j"] + L["aux_j"] + L["start_j"] + L["exhaust_j"] + L["coolant_in_j"])
    assert abs(sources - sinks) < REL_TOL * L["fuel_j"]
    th = vp.thermal
    # coolant: from ambient (a cold start), not from the warm default
    d_cool = fin["coolant_j"] - th.coolant_heat_capacity_j_per_k * amb
    assert abs(L["coolant_in_j"] - d_cool - (L["heater_j"] + L["radiator_j"] + L["block_loss_j"])) \
        < REL_TOL * L["coolant_in_j"]
    e0 = (th.cabin_air_heat_capacity_j_per_k + th.cabin_interior_heat_capacity_j_per_k) * amb
    d_cab = fin["cabin_j"] - e0
    assert abs(L["cabin_vent_in_j"] + L["occupant_j"] - L["cabin_shell_loss_j"] - d_cab) < REL_TOL * L["cabin_vent_in_j"]
    # the battery's ledger is the SOC change
    e_batt = vp.powertrain.battery_capacity_wh * 3600.0
    assert L["battery_chem_j"] == pytest.approx((r.summary["soc_start"] - r.summary["soc_end"]) * e_batt,
                                                rel=1e-6, abs=1.0)


def test_a_lossy_charge_stores_less_and_loses_the_rest_as_heat():
    """A car at standstill near its target SOC with the engine forced on for heat charges at the heat mode's fixed
    load. With a charge efficiency of 0.85 the SOC gains 0.85 of what the same charge gives a
    lossless pack of the same capacity and voltage, and the missing 0.15/0.85 of the stored
    energy shows up as battery loss (so the balance above still closes: nothing is created)."""
    base = {"battery_capacity_wh": 1310.0, "battery_ocv_v": 201.6, "battery_resistance_ohm": 0.24}
    out = {}
    for eta in (1.0, 0.85):
        car = Prius(ambient_c=-8.0, soc0=0.59, coolant0_c=40.0, cabin0_c=0.0,
                    params=load_vehicle_params(overrides={"powertrain": {**base, "battery_charge_efficiency": eta}}))
        cmd = HvacCommand(t_s=0.0, tsp_c=23.0, w_bl_pct=40.0)
        for _ in range(20):  # the engine starts (its start energy is drawn at once)
            car.step(0.1, 0.0, cmd)
        soc0, loss0, chem0 = car.soc, car.ledger.battery_loss_j, car.ledger.battery_chem_j
        for _ in range(100):
            car.step(0.1, 0.0, cmd)
        assert car.heat_forced and car.v_mps == 0.0
        out[eta] = (car.soc - soc0, car.ledger.battery_loss_j - loss0, car.ledger.battery_chem_j - chem0)
    (d1, loss1, _), (d85, loss85, chem85) = out[1.0], out[0.85]
    assert d1 > 0.0  # it charged
    assert d85 == pytest.approx(0.85 * d1, rel=1e-6)
    assert loss85 - loss1 == pytest.approx(0.15 / 0.85 * -chem85, rel=1e-6)


# ---------------------------------------------------------------- the paper's cases, one trip
def test_long_stop_and_forced_time_in_it():
    from ecoheat_core.profiles import city_family

    for i in range(5):
        a, b = V.long_stop(city_family(i))
        assert 250.0 <= a <= 350.0 and 80.0 <= b - a <= 120.0
    tr = {"t_s": np.arange(1, 11) * 0.1, "heat_forced": [0, 1, 1, 1, 0, 0, 1, 1, 0, 0],
          "engine_on": [1, 1, 1, 0, 0, 0, 1, 1, 1, 1], "v_mps": [0.0] * 6 + [5.0, 0.0, 0.0, 0.0]}
    # standstill, forced, engine on: rows 2, 3 (row 4: engine off; row 7: moving) and row 8
    assert V.forced_in_window(tr, 0.0, 1.0) == pytest.approx(0.3)
    assert V.forced_in_window(tr, 0.0, 0.5) == pytest.approx(0.2)


# ---------------------------------------------------------------- the quick validation
@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    return V.run(quick=True, out_dir=tmp_path_factory.mktemp("validate"))


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="known gap (issue 27, docs/calibration.md 'The city gap'): the paper's car "
                   "on the label group's road load gives FTP 84.8 mpg, +9.7 % against 77.3")
def test_quick_validation_meets_the_ftp_target(quick):
    # the EPA's figure of the label group's tested car (2016 Prius Two), not the module's constant
    assert quick["ftp_mpg"] == pytest.approx(77.3, rel=0.05)


@pytest.mark.slow
def test_quick_validation_meets_the_hwfet_and_road_load_targets(quick):
    r = quick
    assert set(r) >= {"ftp_mpg", "hwfet_mpg", "cold_ftp_mpg", "cold_warm_fuel_ratio", "paper_cases",
                      "targets_met", "epa", "road_load", "j1711"}
    assert r["tested_car"] == "prius2017_dyno"
    # the EPA's figures of the car (EPA test car list, 2016 Prius Two), not the module's constants
    assert r["hwfet_mpg"] == pytest.approx(76.1, rel=0.05)
    assert r["targets_met"]["hwfet_mpg"] is True
    assert r["road_load"]["max_abs_error"] <= 0.03 and r["targets_met"]["road_load"] is True
    # J1711: a test inside the 1 % band is taken uncorrected, one outside it is flagged
    for k in ("ftp", "hwfet", "cold_ftp"):
        t = r["tests"][k]
        assert t["j1711"]["within_j1711"] == (abs(t["nec_share"]) <= 0.01), k
        assert t["mpg"] == (t["mpg_uncorrected"] if t["j1711"]["within_j1711"] else t["mpg_corrected"]), k
        assert (k in r["outside_j1711"]) != t["j1711"]["within_j1711"], k
    # the cold test costs fuel: heater and defroster on from a cold start, engine forced on for heat
    assert r["tests"]["cold_ftp"]["heat_forced_engine_on_s"] > 300.0
    assert r["cold_ftp_mpg"] < 0.8 * r["ftp_mpg"]
    assert r["tests"]["ftp"]["heat_forced_engine_on_s"] == 0.0
    assert r["tests"]["hwfet"]["heat_forced_engine_on_s"] == 0.0
    # charge-sustaining: each test's net battery energy is a few % of its fuel energy at most
    for k in ("ftp", "hwfet", "cold_ftp"):
        assert abs(r["tests"][k]["nec_share"]) < 0.03, k
    assert V.exit_code(r) == (0 if r["all_targets_met"] else 1)
    assert "FTP-75" in V.report(r)
    assert json.loads(json.dumps(r, allow_nan=False)) == r  # plain JSON for `ecoheat validate --json`


@pytest.mark.slow
def test_quick_validation_meets_the_paper_cases(quick):
    """The paper's cases on the quick subset (3 family trips x 1 seed), case by case."""
    assert set(quick["paper_cases"]) == set(V.PAPER_CASES)
    for case, share in quick["paper_cases"].items():
        assert share == 1.0, case
    for run in quick["paper_runs"]:
        assert 1.6 <= run["-8"]["e_dahe_mj"] <= 2.1 and 1.6 <= run["-11"]["e_dahe_mj"] <= 2.1
        assert run["-11"]["heat_forced_periods"] >= 2 and run["+6"]["heat_forced_engine_on_s"] == 0.0


@pytest.mark.slow
def test_quick_validation_meets_the_cold_ftp_target_and_the_cold_test_charges(quick):
    """The EPA's cold FTP of the car (55.4 mpg) within 5 %; the cold test charges the battery
    (the engine running for heat): a net energy change outside J1711's 1 % band, so it is taken
    E_eq-corrected, at the rate identified on this variant at the test's ambient."""
    assert quick["cold_ftp_mpg"] == pytest.approx(55.4, rel=0.05)
    assert quick["targets_met"]["cold_ftp_mpg"] is True
    assert quick["uncorrected"]["cold_ftp_mpg"] < quick["corrected"]["cold_ftp_mpg"] == quick["cold_ftp_mpg"]
    cold = quick["tests"]["cold_ftp"]
    assert cold["nec_share"] < -0.01 and "cold_ftp" in quick["outside_j1711"]
    from ecoheat_core import energy
    assert cold["eta_batt"] == pytest.approx(energy.eta_batt(V.TESTED_CAR, V.COLD_AMBIENT_C), rel=1e-12)


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="known gap (issue 27): the cold/warm fuel ratio 1.48 against 1.40 +- 0.07, "
                   "from the FTP's +9.7 %")
def test_quick_validation_meets_the_ratio_target(quick):
    assert quick["cold_warm_fuel_ratio"] == pytest.approx(77.3 / 55.4, abs=0.07)


@pytest.mark.slow
def test_validation_trips_replay_from_their_own_logs(quick):
    """Every test phase is defined by its run parameters (the tested car, the dynamometer driver,
    the test's HVAC settings as constant heating), so its tick log replays to the same outputs
    and E_eq; so do the paper's trips."""
    from ecoheat_core.loop.run import replay_ticklog
    from ecoheat_core.loop.ticklog import read_ticklog

    cold = quick["tests"]["cold_ftp"]
    assert len(cold["tick_logs"]) == 2 and len(quick["tests"]["hwfet"]["tick_logs"]) == 2
    log = read_ticklog(cold["tick_logs"][0])
    p = log.header["params"]
    assert (p["vehicle"], p["driver"], p["constant_tsp_c"], p["constant_w_bl_pct"], p["cold_start"]) == \
        (V.TESTED_CAR, "dyno", 32.0, 100.0, True)
    assert {t.output.hvac.tsp_c for t in log.ticks} == {32.0}
    paper = quick["paper_runs"][0]["-8"]["tick_log"]
    for path in (cold["tick_logs"][0], paper):
        res = replay_ticklog(read_ticklog(path))
        assert res.max_diff == 0.0 and res.log_error is None


def test_run_parameters_of_a_test_are_checked():
    from ecoheat_core.loop.params import SourceUnavailable

    u = profile_by_name_or_path("udds")
    for kw, needle in (({"driver": "racer"}, "unknown driver 'racer'"),
                       ({"vehicle": "moon-buggy"}, "unknown vehicle variant 'moon-buggy'"),
                       ({"vehicle": "../params/prius2017"}, "unknown vehicle variant"),
                       ({"heating": "eco", "constant_tsp_c": 20.0}, "apply to heating 'constant'")):
        args = {"heating": "constant", **kw}
        rp = profile_params(u.t_s[:30], u.v_mps[:30], ambient_c=0.0, **args)
        with pytest.raises(SourceUnavailable, match=needle):
            run_trip(rp)
    # the HVAC's accepted inputs are the configuration's ranges: refused when the key is made
    for kw, needle in (({"constant_tsp_c": 40.0}, "(?s)constant_tsp_c.*less than or equal to 32"),
                       ({"constant_w_bl_pct": math.nan}, "(?s)constant_w_bl_pct.*finite number")):
        with pytest.raises(ValueError, match=needle):
            profile_params(u.t_s[:30], u.v_mps[:30], ambient_c=0.0, heating="constant", **kw)


# ---------------------------------------------------------------- the dynamometer driver
def _ramp_schedule():
    t = np.arange(0.0, 61.0)
    return validate(t, np.minimum(t * 0.5, 20.0), source="ramp")


@pytest.mark.parametrize("excursion_s, within", [(1.5, True), (2.5, False)])
def test_speed_tolerance_allows_excursions_shorter_than_2_s(excursion_s, within):
    """40 CFR 86.115: 2 mph beyond the schedule's extremes within 1 s; excursions of less than
    2 s allowed. A trace 1 m/s (2.24 mph) above a 20 m/s cruise is outside the band, so it is
    within tolerance only when it lasts less than 2 s."""
    sched = _ramp_schedule()
    t = np.arange(0.1, 60.0 + 1e-9, 0.1)
    v = np.interp(t, sched.t_s, sched.v_mps)
    bump = (t > 50.0) & (t <= 50.0 + excursion_s + 1e-9)
    v = np.where(bump, v + 1.0, v)
    r = V.trace_tolerance({"t_s": t, "v_mps": v}, sched)
    assert r["longest_excursion_s"] == pytest.approx(excursion_s, abs=0.11)
    assert r["within"] is within
    assert r["max_abs_error_mph"] == pytest.approx(1.0 / 0.44704, rel=1e-6)
    # 1.5 mph above the schedule is inside the band however long it lasts
    r2 = V.trace_tolerance({"t_s": t, "v_mps": np.interp(t, sched.t_s, sched.v_mps) + 1.5 * 0.44704}, sched)
    assert r2["share_outside"] == 0.0 and r2["within"] is True


@pytest.mark.slow
def test_epa_tests_are_driven_within_the_speed_tolerance_and_the_advice_driver_is_not():
    """The EPA tests' dynamometer driver stays inside the procedure's band on the UDDS; the
    loop's default driver (the paper's advice follower, with its personal wander) leaves it for
    seconds at a time, which would void a dynamometer test."""
    udds = profile_by_name_or_path("udds")
    dyno = V._trip(udds, 24.0, OFF, seed=0, cold_start=True)
    tol = V.trace_tolerance(dyno.trace, udds)
    assert tol["within"] and tol["mean_abs_error_mph"] < 0.5
    assert dyno.trace["position_m"][-1] == pytest.approx(udds.distance_m(), rel=0.005)
    rp = profile_params(udds.t_s, udds.v_mps, ambient_c=24.0, heating="constant", seed=0, cold_start=True)
    advice = run_trip(rp, heating=OFF, record_trace=True)
    tol_advice = V.trace_tolerance(advice.trace, udds)
    # seconds at a time: 14 s in one excursion (seed 0), outside the band 10 % of the drive
    assert not tol_advice["within"] and tol_advice["longest_excursion_s"] > 5.0
    assert tol_advice["share_outside"] > 0.05
