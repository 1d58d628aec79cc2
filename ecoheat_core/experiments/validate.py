"""``ecoheat validate``: the plant's fidelity, checkable by anyone.

1. The EPA tests of the paper's car's label group (the 2016-17 Prius Two, Three, Four and
   Touring trims share the label 54/50/52 mpg; the tested car of the group: the 2016 Prius Two,
   EPA test car list, unadjusted mpg; ``../shared/REFERENCE.md`` sections 3 and 6), on the
   paper's car on a chassis dynamometer (``TESTED_CAR`` = ``prius2017_dyno``: the default plant,
   the Li-ion Four Touring, at the tested car's road-load curve and test weight, the curve not
   following the cell's air), with the tested car's own NiMH pack beside it as a cross-check
   (``NIMH_CAR``): FTP-75 at 24 C (75 F) and HWFET at 24 C with the HVAC off, and the cold FTP-75 at
   -6.7 C (20 F) with the cold test's heater and defroster settings, each run defined by its run
   parameters (the variant, the ``dyno`` driver, constant heating at the test's settings), so
   its tick log replays. Each test is driven as its procedure drives it:

   - FTP-75 (40 CFR 86.144, 600.113; cited from memory): bags 1-2 (the whole UDDS) from a cold
     start (a car soaked at the test temperature: coolant, engine, cabin at ambient), then parked
     for 10 minutes (``vehicle.plant.parked_soak`` from the state the UDDS left), bag 3 (the
     UDDS's first 505 s) hot from that state and the SOC the UDDS left. Fuel per mile is
     weighted ``0.43 x (bags 1+2) + 0.57 x (bags 3+2)``, bag 2 being the stabilised phase of the
     cold-start run.
   - HWFET (40 CFR 600.111, cited from memory): a preconditioning HWFET from the warm car, then
     the test HWFET from the state it left (the procedure runs the two back to back).

2. The paper's cold-weather cases (SAE 2021-01-0435) on the seeded family of city trips
   (``profiles.city_family``) x 3 driver seeds, constant heating (23 C / 40 %), warm start (the
   paper's car had driven to the test road): at -8 C the engine is forced on for heat during the
   long stop; at -11 C at least two separate heat-forced periods; at +6 C none; E_DAHE 1.6-2.1 MJ
   per trip at -8 and -11 C. The share of trips on which each case holds is reported, case by
   case.

The battery's SOC change (``SOC_CORRECTION``): each test's net energy change (NEC) against its
fuel energy is checked against SAE J1711's charge-sustaining band (``energy.j1711``: within 1 %),
and every test outside it is flagged. A test inside the band is taken uncorrected (J1711); a test
outside it is taken with every phase's fuel corrected by the E_eq (``energy.e_eq_j``: the fuel
that would put the battery's net energy change back, at the plant's identified marginal rate
``energy.eta_batt(variant, ambient)``), bag by bag. Both figures are reported for every test.

3. The road load: the plant's coastdown from 70 mph against the tested car's EPA road-load
   curve at 20, 40 and 60 mph (``road_load_check``; ``vehicle.coastdown``).

The cold test's climate settings (``COLD_TEST_HVAC``): see ``COLD_TEST_CLIMATE_NOTE``.

Nothing here tunes anything: ``scripts/calibrate_thermal.py`` sweeps the unpublished thermal
parameters and ``scripts/calibrate_nimh.py`` the NiMH charge efficiency against these targets;
neither writes anything.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ecoheat_core import energy
from ecoheat_core.heating.constant import ConstantHeating
from ecoheat_core.loop.run import profile_params, run_trip
from ecoheat_core.profiles import (
    CITY_FAMILY_SIZE,
    FTP_BAG1_END_S,
    FTP_SOAK_S,
    Profile,
    city_family,
    profile_by_name_or_path,
    standstills,
    validate,
)
from ecoheat_core.rates import TICK_S
from ecoheat_core.sweep.trips import TICK_LOG_SUFFIX
from ecoheat_core.units import MILE_M, mpg
from ecoheat_core.vehicle import coastdown
from ecoheat_core.vehicle.params import load_vehicle_params, load_vehicle_variant
from ecoheat_core.vehicle.plant import parked_soak

# ---------------------------------------------------------------- the EPA's figures and the targets
# EPA test car list, 2016 Toyota Prius Two (NiMH, 15-inch all-season tires), unadjusted (test) mpg:
# the tested car of the label group the paper's 2017 Prius Four Touring belongs to (54/50/52)
EPA_FTP_MPG = 77.3
EPA_HWFET_MPG = 76.1
EPA_COLD_FTP_MPG = 55.4
EPA_COLD_WARM_FUEL_RATIO = EPA_FTP_MPG / EPA_COLD_FTP_MPG  # fuel per mile, cold / warm: 1.40
# The plant of those tests: the paper's car (the default plant, Li-ion) on the dynamometer
# (params/prius2017_dyno.toml). The paper's cases run the default plant on the road.
TESTED_CAR = "prius2017_dyno"
# A cross-check, not a target: the same plant with the tested car's own NiMH pack
# (params/prius2016_two_nimh.toml), against the same figures.
NIMH_CAR = "prius2016_two_nimh"
# The tested car's EPA road-load curve (docs/calibration.md, "Road load"): the record's target
# curve as refitted by NREL FASTSim (2016_TOYOTA_Prius_Two), in the list's units.
EPA_ROAD_LOAD_LBF = (23.08, 0.0, 0.01831)  # A lbf, B lbf/mph, C lbf/mph^2
ROAD_LOAD_TOLERANCE = 0.03  # the plant's coastdown within 3 % of the curve at 20, 40, 60 mph
ROAD_LOAD_SPEEDS_MPH = (20.0, 40.0, 60.0)
MPG_TOLERANCE = 0.05  # FTP, HWFET, cold FTP within +-5 % of the car's
RATIO_TOLERANCE = 0.07  # cold/warm fuel ratio 1.40 +- 0.07
PAPER_CASE_SHARE = 0.90  # each paper case on at least 90 % of the family trips x seeds
EDAHE_RANGE_MJ = (1.6, 2.1)

WARM_AMBIENT_C = 24.0  # 75 F: the FTP's and HWFET's nominal test temperature (20-30 C allowed)
COLD_AMBIENT_C = -6.7  # 20 F
FTP_BAG_WEIGHTS = (0.43, 0.57)  # cold-start (bags 1+2), hot-start (bags 3+2)
FUEL_ECONOMY_SEED = 0  # driver seed of the EPA tests (a dynamometer driver follows the trace)
# The EPA tests' driver: the dynamometer driver preset ``vehicle.driver.DYNO`` (RunParams
# driver "dyno"), who follows the schedule within the procedure's speed tolerance (40 CFR 86.115,
# cited from memory: within 2 mph of the highest / lowest point of the trace within 1 s of the
# given time; excursions beyond it allowed for less than 2 s each; ``trace_tolerance``).
SPEED_TOLERANCE_MPH = 2.0
SPEED_TOLERANCE_WINDOW_S = 1.0
SPEED_EXCURSION_MAX_S = 2.0
DYNO_DRIVER = "dyno"

# HVAC off (the FTP's and HWFET's condition): blower off, setpoint at LO. The tests' settings run
# as constant heating at those values (RunParams constant_tsp_c / constant_w_bl_pct), so that each
# test phase replays from its tick log's parameters.
HVAC_OFF = ConstantHeating(tsp_c=15.0, w_bl_pct=0.0, name="hvac-off")
# The cold test's heater and defroster: maximum heat (HI = 32 C: the blend door fully hot) and the
# blower at full speed, fresh air (the plant's only intake mode). See COLD_TEST_CLIMATE_NOTE.
COLD_TEST_HVAC = ConstantHeating(tsp_c=32.0, w_bl_pct=100.0, name="cold-test-heat")
COLD_TEST_CLIMATE_NOTE = (
    "40 CFR 1066.710(c) puts the heater and defroster in operation for the whole cold test. The "
    "text could not be read here (no web access); assumed, from memory of the procedure and the "
    "manual-control reading of it: temperature at maximum heat, fan at its highest speed, air to "
    "the windshield (defrost), outside air. Expressed as T_sp = 32 C (HI, the blend door fully "
    "hot), W_bl = 100 %, fresh air; the air's direction does not enter the plant. The automatic-"
    "control reading (AUTO at 72 F / 22 C) would give less heat once the cabin warms; it is "
    "reported as a sensitivity (cold_ftp_auto_22c_mpg: T_sp 22 C, W_bl 40 %), not as a target.")
COLD_TEST_AUTO_HVAC = ConstantHeating(tsp_c=22.0, w_bl_pct=40.0, name="cold-test-auto-22c")
SOC_CORRECTION = (
    "SAE J1711: a test whose net battery energy change is within 1 % of its fuel energy "
    "(energy.j1711) is taken uncorrected; one outside it is flagged and taken with the E_eq per "
    "test phase (energy.e_eq_j: fuel + E_batt x (SOC_start - SOC_end) / eta, eta the plant's "
    "identified marginal rate energy.eta_batt(variant, ambient), E_batt the pack's capacity, "
    "over LHV 43 MJ/kg), bag by bag; both figures are reported")


# ---------------------------------------------------------------- the paper's cases
PAPER_SEEDS = (0, 1, 2)
PAPER_AMBIENTS_C = (-8.0, -11.0, 6.0)
QUICK_TRIPS = (0, 1, 2)
QUICK_SEEDS = (0,)
LONG_STOP_S = 80.0  # the family's long stop is 80-120 s; every other stop is shorter
STOP_MARGIN_S = 10.0  # the driver model reaches a stop a few seconds after the profile does
STANDSTILL_MPS = 0.3
PAPER_CASES = {
    "m8_forced_in_long_stop": "-8 C: heat-forced engine time > 0 within the long stop",
    "m11_two_periods": "-11 C: at least two separate heat-forced periods",
    "p6_none": "+6 C: no heat-forced engine time",
    "edahe_m8": "-8 C: E_DAHE 1.6-2.1 MJ",
    "edahe_m11": "-11 C: E_DAHE 1.6-2.1 MJ",
}


# ---------------------------------------------------------------- one phase of a test
@dataclass(frozen=True)
class Phase:
    """A stretch of a test: fuel (plant truth, g), distance (m), SOC at its ends, duration."""

    fuel_g: float
    distance_m: float
    soc_start: float
    soc_end: float
    duration_s: float
    e_batt_j: float = energy.E_BATT_J  # the pack's capacity (the SOC's scale)
    eta: float = 0.30  # the E_eq's marginal fuel-to-battery rate (eta_batt of the plant)

    @property
    def corrected_fuel_g(self) -> float:
        """The fuel with the battery's net energy change charged (or credited) as E_eq."""
        fuel_j = self.fuel_g * 1e-3 * energy.LHV_J_PER_KG
        return energy.e_eq_j(fuel_j, self.soc_start, self.soc_end, self.e_batt_j,
                             eta=self.eta) / energy.LHV_J_PER_KG * 1e3

    @property
    def nec_share(self) -> float:
        """Net energy drawn from the battery over the fuel energy (J1711's NEC, sign: discharge)."""
        fuel_j = self.fuel_g * 1e-3 * energy.LHV_J_PER_KG
        return self.e_batt_j * (self.soc_start - self.soc_end) / fuel_j if fuel_j > 0 else math.nan

    def as_dict(self) -> dict:
        return {"fuel_g": self.fuel_g, "corrected_fuel_g": self.corrected_fuel_g,
                "distance_m": self.distance_m, "soc_start": self.soc_start, "soc_end": self.soc_end,
                "duration_s": self.duration_s}


def _phase(trace: dict, t0_s: float, t1_s: float, *, soc0: float, e_batt_j: float = energy.E_BATT_J,
           eta: float = 0.30) -> Phase:
    """The phase of a plant trace whose steps end in (t0, t1] (``soc0``: the SOC at t0 when the
    phase starts the trace)."""
    t = np.asarray(trace["t_s"], float)
    sel = (t > t0_s + 1e-9) & (t <= t1_s + 1e-9)
    idx = np.nonzero(sel)[0]
    fuel = float(np.sum(np.asarray(trace["fuel_rate_gps"], float)[sel]) * TICK_S)
    pos = np.asarray(trace["position_m"], float)
    soc = np.asarray(trace["soc"], float)
    x0 = pos[idx[0] - 1] if idx[0] > 0 else 0.0
    s0 = soc[idx[0] - 1] if idx[0] > 0 else soc0
    return Phase(fuel_g=fuel, distance_m=float(pos[idx[-1]] - x0), soc_start=float(s0), e_batt_j=e_batt_j, eta=eta,
                 soc_end=float(soc[idx[-1]]), duration_s=float(t[idx[-1]] - (t[idx[0]] - TICK_S)))


def _whole(trace: dict, soc0: float, e_batt_j: float = energy.E_BATT_J, eta: float = 0.30) -> Phase:
    t = np.asarray(trace["t_s"], float)
    return _phase(trace, t[0] - TICK_S, t[-1], soc0=soc0, e_batt_j=e_batt_j, eta=eta)


def _mpg(fuel_g: float, distance_m: float, density_kg_per_l: float) -> float:
    return mpg(fuel_g * 1e-3, distance_m, density_kg_per_l)


def _density(plant) -> float:
    return plant.powertrain.fuel_density_kg_per_l


def _e_batt_j(plant) -> float:
    return plant.powertrain.battery_capacity_wh * 3600.0


def tested_car(overrides: dict | None = None, variant: str = TESTED_CAR):
    """The plant of the EPA tests: the paper's car on the dynamometer (``TESTED_CAR``; or
    ``variant``, e.g. ``NIMH_CAR``), and ``overrides`` ({section: {key: value}}) over it."""
    return load_vehicle_variant(variant, overrides)


@dataclass
class _TestRun:
    """A dynamometer test phase: its summary (with the plant's truth) and the plant's trace."""

    summary: dict
    trace: dict


def _trip(profile: Profile, ambient_c: float, hvac, *, seed: int, vehicle: str | None = None,
          vehicle_params=None, log_path=None, **start):
    """One phase of a test through the product loop (``run_trip``: the stack, the simulated car,
    the tick loop), driven by the dynamometer driver, at constant heating with ``hvac``'s
    settings; with the plant's trace. The plant: ``vehicle_params`` if given (calibration
    sweeps), else the variant ``vehicle`` names (recorded in the run's parameters). With
    ``log_path`` its tick log, which replays from its own header."""
    rp = profile_params(profile.t_s, profile.v_mps, ambient_c=ambient_c, heating="constant",
                        seed=seed, label=profile.name, constant_tsp_c=float(hvac.tsp_c),
                        constant_w_bl_pct=float(hvac.w_bl_pct), driver=DYNO_DRIVER, vehicle=vehicle,
                        **start)
    r = run_trip(rp, vehicle_params=vehicle_params, record_trace=True, log_path=log_path)
    return _TestRun(summary=r.summary, trace=r.trace)


def _log(log_dir, name: str):
    if log_dir is None:
        return None

    Path(log_dir).mkdir(parents=True, exist_ok=True)
    return Path(log_dir) / f"{name}{TICK_LOG_SUFFIX}"


def _plant(vehicle: str | None, vehicle_params):
    """The plant parameters a test runs (for its fuel density and pack capacity)."""
    if vehicle_params is not None:
        return vehicle_params
    return load_vehicle_variant(vehicle) if vehicle else load_vehicle_params()


def trace_tolerance(trace: dict, profile: Profile) -> dict:
    """The driven speed against the schedule's tolerance band (40 CFR 86.115, cited from memory:
    2 mph above the highest and below the lowest point of the schedule within 1 s of the given
    time). Returns the mean absolute and the worst speed error against the schedule (mph), the
    share of time outside the band and the longest excursion beyond it (s; the procedure allows
    excursions of less than 2 s)."""
    t = np.asarray(trace["t_s"], float)
    v = np.asarray(trace["v_mps"], float)
    tt = np.arange(0.0, float(profile.t_s[-1]) + 1e-9, TICK_S)
    vv = np.interp(tt, profile.t_s, profile.v_mps)
    k = int(round(SPEED_TOLERANCE_WINDOW_S / TICK_S))
    pad = np.pad(vv, k, mode="edge")
    win = np.lib.stride_tricks.sliding_window_view(pad, 2 * k + 1)
    tol = SPEED_TOLERANCE_MPH * MILE_M / 3600.0
    hi = np.interp(t, tt, win.max(axis=1)) + tol
    lo = np.interp(t, tt, win.min(axis=1)) - tol
    out = (v > hi + 1e-9) | (v < lo - 1e-9)
    longest = run = 0
    for o in out:
        run = run + 1 if o else 0
        longest = max(longest, run)
    err = (v - np.interp(t, profile.t_s, profile.v_mps)) * 3600.0 / MILE_M
    return {"mean_abs_error_mph": float(np.mean(np.abs(err))), "max_abs_error_mph": float(np.max(np.abs(err))),
            "share_outside": float(np.mean(out)), "longest_excursion_s": longest * TICK_S,
            "within": bool(longest * TICK_S < SPEED_EXCURSION_MAX_S)}


def _last(trace: dict, col: str) -> float:
    return float(trace[col][-1])


# ---------------------------------------------------------------- the EPA tests
def _weighted_mpg(b1: float, b2: float, b3: float, d1: float, d2: float, d3: float,
                  density: float) -> float:
    """FTP fuel economy from bag fuels (g) and distances (m): fuel per distance weighted
    0.43 x (bags 1+2) + 0.57 x (bags 3+2) (40 CFR 86.144 / 600.113)."""
    w_cold, w_hot = FTP_BAG_WEIGHTS
    g_per_m = w_cold * (b1 + b2) / (d1 + d2) + w_hot * (b3 + b2) / (d3 + d2)
    return _mpg(g_per_m * MILE_M, MILE_M, density)


def ftp(ambient_c: float, hvac, *, seed: int = FUEL_ECONOMY_SEED, vehicle: str | None = None,
        vehicle_params=None, soc0: float | None = None, log_dir=None, name: str = "ftp") -> dict:
    """The FTP-75 as its procedure drives it: the cold-start UDDS (bags 1-2), 10 min parked
    (``parked_soak`` from the state the UDDS left), the hot-start bag 3 from that state and the
    SOC the UDDS left. Returns the weighted mpg (SOC-corrected and uncorrected), the bags, the
    soak, the plant's heat-forced engine time per run; with ``log_dir`` each run's tick log
    (``NAME-bags-1-2``, ``NAME-bag-3``), listed under ``tick_logs``."""
    plant = _plant(vehicle, vehicle_params)
    car = {"vehicle": vehicle, "vehicle_params": vehicle_params}
    udds = profile_by_name_or_path("udds")
    start = {"cold_start": True} if soc0 is None else {"cold_start": True, "soc0": soc0}
    logs = [_log(log_dir, f"{name}-bags-1-2"), _log(log_dir, f"{name}-bag-3")]
    cold = _trip(udds, ambient_c, hvac, seed=seed, log_path=logs[0], **car, **start)
    tr = cold.trace
    s_start = cold.summary["soc_start"]
    e_batt = _e_batt_j(plant)
    eta = energy.eta_batt(vehicle, ambient_c)
    bag1 = _phase(tr, -1.0, FTP_BAG1_END_S, soc0=s_start, e_batt_j=e_batt, eta=eta)
    bag2 = _phase(tr, FTP_BAG1_END_S, float(udds.t_s[-1]), soc0=s_start, e_batt_j=e_batt, eta=eta)
    coolant_soak, cabin_soak = parked_soak(ambient_c, FTP_SOAK_S / 60.0, coolant_c=_last(tr, "coolant_c"),
                                           cabin_c=_last(tr, "cabin_c"), params=plant)
    keep = udds.t_s <= FTP_BAG1_END_S + 1e-9
    bag3_profile = validate(udds.t_s[keep], udds.v_mps[keep], source="ftp-bag3")
    hot = _trip(bag3_profile, ambient_c, hvac, seed=seed, log_path=logs[1], **car,
                coolant0_c=coolant_soak, cabin0_c=cabin_soak, soc0=_last(tr, "soc"))
    bag3 = _whole(hot.trace, hot.summary["soc_start"], e_batt, eta)
    tolerance = {"bags_1_2": trace_tolerance(tr, udds), "bag_3": trace_tolerance(hot.trace, bag3_profile)}
    rho = _density(plant)
    d = (bag1.distance_m, bag2.distance_m, bag3.distance_m)
    raw = _weighted_mpg(bag1.fuel_g, bag2.fuel_g, bag3.fuel_g, *d, rho)
    corr = _weighted_mpg(bag1.corrected_fuel_g, bag2.corrected_fuel_g, bag3.corrected_fuel_g, *d, rho)
    test_fuel_j = (bag1.fuel_g + bag2.fuel_g + bag3.fuel_g) * 1e-3 * energy.LHV_J_PER_KG
    d_soc = (bag1.soc_start - bag2.soc_end) + (bag3.soc_start - bag3.soc_end)
    nec = e_batt * d_soc / test_fuel_j
    band = energy.j1711(test_fuel_j, d_soc, 0.0, e_batt)
    pt_c, pt_h = cold.summary["plant_truth"], hot.summary["plant_truth"]
    return {
        "mpg": raw if band["within_j1711"] else corr, "mpg_uncorrected": raw, "mpg_corrected": corr,
        "nec_share": nec, "j1711": band, "eta_batt": eta,
        "ambient_c": ambient_c, "hvac": {"tsp_c": hvac.tsp_c, "w_bl_pct": hvac.w_bl_pct},
        "bags": {"1": bag1.as_dict(), "2": bag2.as_dict(), "3": bag3.as_dict()},
        "soak": {"minutes": FTP_SOAK_S / 60.0, "coolant_before_c": _last(tr, "coolant_c"),
                 "coolant_after_c": coolant_soak, "cabin_before_c": _last(tr, "cabin_c"),
                 "cabin_after_c": cabin_soak},
        "heat_forced_engine_on_s": pt_c["heat_forced_engine_on_s"] + pt_h["heat_forced_engine_on_s"],
        "engine_on_s": cold.summary["engine_on_s"] + hot.summary["engine_on_s"],
        "speed_tolerance": tolerance,
        "tick_logs": [str(x) for x in logs if x is not None],
    }


def hwfet(ambient_c: float, hvac, *, seed: int = FUEL_ECONOMY_SEED, vehicle: str | None = None,
          vehicle_params=None, log_dir=None, name: str = "hwfet") -> dict:
    """The HWFET as its procedure drives it: a preconditioning run from the warm car (the
    plant's warm initial state, the cabin at ambient), then the test run from the state that run
    left (coolant, cabin, SOC); with ``log_dir`` both runs' tick logs."""
    plant = _plant(vehicle, vehicle_params)
    car = {"vehicle": vehicle, "vehicle_params": vehicle_params}
    cycle = profile_by_name_or_path("hwfet")
    logs = [_log(log_dir, f"{name}-preconditioning"), _log(log_dir, f"{name}-test")]
    pre = _trip(cycle, ambient_c, hvac, seed=seed, log_path=logs[0], **car, cabin0_c=ambient_c)
    tr = pre.trace
    test = _trip(cycle, ambient_c, hvac, seed=seed, log_path=logs[1], **car,
                 coolant0_c=_last(tr, "coolant_c"), cabin0_c=_last(tr, "cabin_c"), soc0=_last(tr, "soc"))
    eta = energy.eta_batt(vehicle, ambient_c)
    ph = _whole(test.trace, test.summary["soc_start"], _e_batt_j(plant), eta)
    rho = _density(plant)
    band = energy.j1711(ph.fuel_g * 1e-3 * energy.LHV_J_PER_KG, ph.soc_start, ph.soc_end, ph.e_batt_j)
    raw, corr = _mpg(ph.fuel_g, ph.distance_m, rho), _mpg(ph.corrected_fuel_g, ph.distance_m, rho)
    return {"mpg": raw if band["within_j1711"] else corr, "mpg_uncorrected": raw, "mpg_corrected": corr,
            "nec_share": ph.nec_share, "j1711": band, "eta_batt": eta,
            "ambient_c": ambient_c, "hvac": {"tsp_c": hvac.tsp_c, "w_bl_pct": hvac.w_bl_pct},
            "test": ph.as_dict(), "speed_tolerance": trace_tolerance(test.trace, cycle),
            "heat_forced_engine_on_s": test.summary["plant_truth"]["heat_forced_engine_on_s"],
            "tick_logs": [str(x) for x in logs if x is not None]}


def epa_tests(*, vehicle_overrides: dict | None = None, vehicle_params=None, progress: bool = False,
              log_dir=None, variant: str = TESTED_CAR) -> dict:
    """The three EPA tests and their targets, on the paper's car on the dynamometer
    (``TESTED_CAR``; ``variant``: another, e.g. ``NIMH_CAR``), with ``vehicle_overrides`` over it,
    unless ``vehicle_params`` gives another plant (calibration sweeps). ``log_dir``: every test
    run's tick log there."""
    car = {"vehicle": None, "vehicle_params": vehicle_params}
    if vehicle_params is None:
        car = {"vehicle": variant,
               "vehicle_params": tested_car(vehicle_overrides, variant) if vehicle_overrides else None}
    logs = {"log_dir": log_dir}
    _say(progress, "validate: FTP-75 at 24 C, HVAC off")
    warm = ftp(WARM_AMBIENT_C, HVAC_OFF, name="ftp", **car, **logs)
    _say(progress, "validate: HWFET at 24 C, HVAC off")
    hw = hwfet(WARM_AMBIENT_C, HVAC_OFF, name="hwfet", **car, **logs)
    _say(progress, "validate: cold FTP-75 at -6.7 C, heater and defroster")
    cold = ftp(COLD_AMBIENT_C, COLD_TEST_HVAC, name="cold-ftp", **car, **logs)
    auto = ftp(COLD_AMBIENT_C, COLD_TEST_AUTO_HVAC, name="cold-ftp-auto-22c", **car, **logs)
    ratio = warm["mpg"] / cold["mpg"]
    out = {"ftp_mpg": warm["mpg"], "hwfet_mpg": hw["mpg"], "cold_ftp_mpg": cold["mpg"],
           "cold_warm_fuel_ratio": ratio,
           "uncorrected": {"ftp_mpg": warm["mpg_uncorrected"], "hwfet_mpg": hw["mpg_uncorrected"],
                           "cold_ftp_mpg": cold["mpg_uncorrected"],
                           "cold_warm_fuel_ratio": warm["mpg_uncorrected"] / cold["mpg_uncorrected"]},
           "corrected": {"ftp_mpg": warm["mpg_corrected"], "hwfet_mpg": hw["mpg_corrected"],
                         "cold_ftp_mpg": cold["mpg_corrected"],
                         "cold_warm_fuel_ratio": warm["mpg_corrected"] / cold["mpg_corrected"]},
           "j1711": {"ftp": warm["j1711"], "hwfet": hw["j1711"], "cold_ftp": cold["j1711"]},
           "outside_j1711": [k for k, t in (("ftp", warm), ("hwfet", hw), ("cold_ftp", cold))
                             if not t["j1711"]["within_j1711"]],
           "cold_ftp_auto_22c_mpg": auto["mpg"],
           "tests": {"ftp": warm, "hwfet": hw, "cold_ftp": cold, "cold_ftp_auto_22c": auto}}
    out["targets_met"] = epa_targets_met(out)
    return out


def _within(x: float, ref: float, rel: float) -> bool:
    return math.isfinite(x) and abs(x / ref - 1.0) <= rel


def epa_targets_met(fig: dict) -> dict:
    return {"ftp_mpg": _within(fig["ftp_mpg"], EPA_FTP_MPG, MPG_TOLERANCE),
            "hwfet_mpg": _within(fig["hwfet_mpg"], EPA_HWFET_MPG, MPG_TOLERANCE),
            "cold_ftp_mpg": _within(fig["cold_ftp_mpg"], EPA_COLD_FTP_MPG, MPG_TOLERANCE),
            "cold_warm_fuel_ratio": math.isfinite(fig["cold_warm_fuel_ratio"])
            and abs(fig["cold_warm_fuel_ratio"] - EPA_COLD_WARM_FUEL_RATIO) <= RATIO_TOLERANCE}


# ---------------------------------------------------------------- the paper's cases
def long_stop(profile: Profile) -> tuple[float, float]:
    """(start, end) of the profile's one stop of 80 s or more."""
    stops = [(a, b) for a, b in standstills(profile.t_s, profile.v_mps) if b - a >= LONG_STOP_S]
    if len(stops) != 1:
        raise ValueError(f"{profile.name}: {len(stops)} stops of {LONG_STOP_S:.0f} s or more, need one")
    return stops[0]


def forced_in_window(trace: dict, t0_s: float, t1_s: float) -> float:
    """Heat-forced engine time (s) at standstill with the step ending in [t0, t1]."""
    t = np.asarray(trace["t_s"], float)
    sel = (np.asarray(trace["heat_forced"], bool) & np.asarray(trace["engine_on"], bool)
           & (np.asarray(trace["v_mps"], float) < STANDSTILL_MPS) & (t >= t0_s) & (t <= t1_s))
    return float(np.sum(sel) * TICK_S)


def paper_trip(index: int, seed: int, *, vehicle_params=None, log_dir=None) -> dict:
    """The paper's three ambients on one family trip with one driver seed (constant heating,
    warm start); the case outcomes and the figures behind them (with ``log_dir``, each run's
    tick log path under ``tick_log``)."""
    prof = city_family(index)
    a, b = long_stop(prof)
    out = {"trip": index, "seed": seed, "long_stop_s": [a, b]}
    for amb in PAPER_AMBIENTS_C:
        rp = profile_params(prof.t_s, prof.v_mps, ambient_c=amb, heating="constant", seed=seed,
                            label=prof.name)
        log = _log(log_dir, f"paper-{prof.name}-seed{seed}-{amb:+g}C")
        r = run_trip(rp, vehicle_params=vehicle_params, record_trace=True, log_path=log)
        pt = r.summary["plant_truth"]
        out[f"{amb:+g}"] = {"e_dahe_mj": r.summary["e_dahe_mj"], "fuel_g": r.summary["fuel_g"],
                            "tick_log": None if log is None else str(log),
                            "heat_forced_engine_on_s": pt["heat_forced_engine_on_s"],
                            "heat_forced_periods": pt["heat_forced_periods"],
                            "forced_in_long_stop_s": forced_in_window(r.trace, a, b + STOP_MARGIN_S),
                            "coolant_c_min": r.summary["coolant_c_min"],
                            "cabin_c_mean": r.summary["cabin_c_mean"]}
    m8, m11, p6 = out["-8"], out["-11"], out["+6"]
    lo, hi = EDAHE_RANGE_MJ
    out["cases"] = {"m8_forced_in_long_stop": m8["forced_in_long_stop_s"] > 0.0,
                    "m11_two_periods": m11["heat_forced_periods"] >= 2,
                    "p6_none": p6["heat_forced_engine_on_s"] == 0.0,
                    "edahe_m8": lo <= m8["e_dahe_mj"] <= hi,
                    "edahe_m11": lo <= m11["e_dahe_mj"] <= hi}
    return out


def paper_cases(trips: Sequence[int] = tuple(range(CITY_FAMILY_SIZE)),
                seeds: Sequence[int] = PAPER_SEEDS, *, vehicle_params=None,
                progress: bool = False, log_dir=None) -> dict:
    """Each paper case's share over the family trips x driver seeds, and every trip's figures."""
    runs = []
    for i in trips:
        for s in seeds:
            runs.append(paper_trip(i, s, vehicle_params=vehicle_params, log_dir=log_dir))
            _say(progress, f"validate: city-family-{i} seed {s}: "
                           + " ".join(f"{k}={'y' if v else 'n'}" for k, v in runs[-1]["cases"].items()))
    shares = {k: sum(r["cases"][k] for r in runs) / len(runs) for k in PAPER_CASES}
    return {"shares": shares, "targets_met": {k: v >= PAPER_CASE_SHARE for k, v in shares.items()},
            "trips": list(trips), "seeds": list(seeds), "runs": runs}


# ---------------------------------------------------------------- the whole check
def _say(progress: bool, msg: str) -> None:
    if progress:
        print(msg, file=sys.stderr, flush=True)


def road_load_check(variant: str = TESTED_CAR) -> dict:
    """The plant's coastdown from 70 mph (on the dynamometer variant, at the warm and the cold
    test's temperatures) against the tested car's EPA road-load curve (``EPA_ROAD_LOAD_LBF``) at
    20, 40 and 60 mph: each speed's relative error, and whether all are within 3 %."""
    curve = coastdown.curve_lbf_to_si(*EPA_ROAD_LOAD_LBF)
    runs = {f"{amb:+g}": coastdown.road_load_errors(tested_car(variant=variant), curve, ambient_c=amb,
                                                     speeds_mph=ROAD_LOAD_SPEEDS_MPH)
            for amb in (WARM_AMBIENT_C, COLD_AMBIENT_C)}
    worst = max(r["max_abs_error"] for r in runs.values())
    return {"epa_curve_lbf": list(EPA_ROAD_LOAD_LBF), "epa_curve_si": list(curve), "by_ambient_c": runs,
            "max_abs_error": worst, "within": bool(worst <= ROAD_LOAD_TOLERANCE)}


def nimh_cross_check(*, vehicle_overrides: dict | None = None) -> dict:
    """The paper's car with the tested car's own NiMH pack (``NIMH_CAR``) through the same tests,
    against the same figures: not a target (the pack's share of the figures)."""
    fig = epa_tests(vehicle_overrides=vehicle_overrides, variant=NIMH_CAR)
    keys = ("ftp_mpg", "hwfet_mpg", "cold_ftp_mpg")
    ref = {"ftp_mpg": EPA_FTP_MPG, "hwfet_mpg": EPA_HWFET_MPG, "cold_ftp_mpg": EPA_COLD_FTP_MPG}
    return {"plant": {k: fig[k] for k in keys}, "uncorrected": fig["uncorrected"],
            "cold_warm_fuel_ratio": fig["cold_warm_fuel_ratio"], "outside_j1711": fig["outside_j1711"],
            "difference_pct": {k: 100.0 * (fig[k] / ref[k] - 1.0) for k in keys}}


def run(*, quick: bool = False, progress: bool = False, vehicle_overrides: dict | None = None,
        out_dir=None) -> dict:
    """The EPA tests and the paper's cases (``quick``: the EPA tests and 3 family trips x 1 seed,
    for the test suite). Keys: ``ftp_mpg``, ``hwfet_mpg``, ``cold_ftp_mpg``,
    ``cold_warm_fuel_ratio``, ``paper_cases`` (share per case), ``targets_met`` (per target),
    ``epa`` (the car's figures beside), ``all_targets_met``, and the details (``tests``,
    ``uncorrected``, ``corrected``, ``j1711`` (per test, and ``outside_j1711``), ``road_load``,
    ``paper_runs``, ``nimh_cross_check`` (not in ``quick``), ``notes``).
    ``vehicle_overrides``: plant parameters over the calibrated files, {section: {key: value}}
    (calibration sweeps only). The EPA tests run the paper's car on the dynamometer
    (``TESTED_CAR``), the paper's cases the default plant (the paper's car on the road). ``out_dir``: every trip's tick log under
    ``OUT/ticks/`` (each replays: ``ecoheat replay``), its path in the result."""
    log_dir = None
    if out_dir is not None:
        log_dir = Path(out_dir) / "ticks"
    epa = epa_tests(vehicle_overrides=vehicle_overrides, progress=progress, log_dir=log_dir)
    trips, seeds = (QUICK_TRIPS, QUICK_SEEDS) if quick else (tuple(range(CITY_FAMILY_SIZE)), PAPER_SEEDS)
    paper_car = load_vehicle_params(overrides=vehicle_overrides) if vehicle_overrides else None
    cases = paper_cases(trips, seeds, vehicle_params=paper_car, progress=progress, log_dir=log_dir)
    cross = None if quick else nimh_cross_check(vehicle_overrides=vehicle_overrides)
    road = road_load_check()
    targets = {**epa["targets_met"], "road_load": road["within"],
               **{f"paper_{k}": v for k, v in cases["targets_met"].items()}}
    return _plain({
        "ftp_mpg": epa["ftp_mpg"], "hwfet_mpg": epa["hwfet_mpg"], "cold_ftp_mpg": epa["cold_ftp_mpg"],
        "cold_warm_fuel_ratio": epa["cold_warm_fuel_ratio"],
        "paper_cases": cases["shares"],
        "targets_met": targets,
        "all_targets_met": all(targets.values()),
        "epa": {"ftp_mpg": EPA_FTP_MPG, "hwfet_mpg": EPA_HWFET_MPG, "cold_ftp_mpg": EPA_COLD_FTP_MPG,
                "cold_warm_fuel_ratio": EPA_COLD_WARM_FUEL_RATIO},
        "tolerances": {"mpg_rel": MPG_TOLERANCE, "cold_warm_fuel_ratio_abs": RATIO_TOLERANCE,
                       "paper_case_share": PAPER_CASE_SHARE, "edahe_mj": list(EDAHE_RANGE_MJ)},
        "uncorrected": epa["uncorrected"],
        "corrected": epa["corrected"],
        "j1711": epa["j1711"],
        "outside_j1711": epa["outside_j1711"],
        "road_load": road,
        "cold_ftp_auto_22c_mpg": epa["cold_ftp_auto_22c_mpg"],
        "tests": epa["tests"],
        "paper_trips": {"trips": cases["trips"], "seeds": cases["seeds"], "ambients_c": list(PAPER_AMBIENTS_C),
                        "heating": "constant (23 C / 40 %)", "start": "warm"},
        "paper_runs": cases["runs"],
        "tested_car": TESTED_CAR,
        "nimh_cross_check": cross,
        "quick": quick,
        "notes": {"soc_correction": SOC_CORRECTION, "cold_test_climate": COLD_TEST_CLIMATE_NOTE,
                  "paper_cases": PAPER_CASES,
                  "hvac_off": "T_sp 15 C (LO), W_bl 0 % (blower off)"},
    })


def _plain(x):
    """The result as plain JSON types (numpy scalars to Python ones), for ``json.dumps``."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x)
    return x


def exit_code(result: dict) -> int:
    """0 when every target holds, 1 when one does not (``ecoheat validate``'s exit status)."""
    return 0 if result["all_targets_met"] else 1


def report(result: dict) -> str:
    """The plant's figures beside the EPA's and the paper cases' shares, as text."""
    ok = result["targets_met"]
    unc = result["uncorrected"]
    tests = result["tests"]

    def mark(key):
        return "yes" if ok[key] else "NO"

    def rel(x, ref):
        return f"{100.0 * (x / ref - 1.0):+.1f} %"

    lines = [f"the EPA tests on the paper's car on the dynamometer ({result['tested_car']}), against the label "
             "group's tested car (2016 Prius Two)",
             "test                     plant    car     diff     uncorrected  E_eq-corr.  NEC      J1711  target met",
             "-----------------------  -------  ------  -------  -----------  ----------  -------  -----  ----------"]
    corr = result.get("corrected", unc)
    for key, label, test in (("ftp_mpg", "FTP-75 24 C, HVAC off", "ftp"),
                             ("hwfet_mpg", "HWFET 24 C, HVAC off", "hwfet"),
                             ("cold_ftp_mpg", "cold FTP-75 -6.7 C", "cold_ftp")):
        x, ref = result[key], result["epa"][key]
        band = tests[test]["j1711"]
        lines.append(f"{label:<23}  {x:5.1f}    {ref:5.1f}   {rel(x, ref):>7}  {unc[key]:5.1f}        "
                     f"{corr[key]:5.1f}       {band['nec_pct_of_fuel']:+5.1f} %  "
                     f"{'in' if band['within_j1711'] else 'OUT'}    {mark(key)}")
    r, rr = result["cold_warm_fuel_ratio"], result["epa"]["cold_warm_fuel_ratio"]
    lines.append(f"{'cold/warm fuel ratio':<23}  {r:5.2f}    {rr:5.2f}   {r - rr:+7.2f}  "
                 f"{unc['cold_warm_fuel_ratio']:5.2f}        {corr['cold_warm_fuel_ratio']:5.2f}"
                 f"                      {mark('cold_warm_fuel_ratio')}")
    lines.append(f"(mpg unadjusted: {result['notes']['soc_correction']})")
    lines.append(f"(cold test climate: T_sp {tests['cold_ftp']['hvac']['tsp_c']:g} C, W_bl "
                 f"{tests['cold_ftp']['hvac']['w_bl_pct']:g} %; AUTO 22 C reading: "
                 f"{result['cold_ftp_auto_22c_mpg']:.1f} mpg)")
    road = result.get("road_load")
    if road:
        errs = "  ".join(f"{mph} mph {100 * v['error']:+.2f} %" for mph, v in road["by_ambient_c"]["+24"]["at"].items())
        lines.append(f"road load (coastdown from 70 mph against the EPA curve A {road['epa_curve_lbf'][0]:g} lbf, "
                     f"B {road['epa_curve_lbf'][1]:g} lbf/mph, C {road['epa_curve_lbf'][2]:g} lbf/mph^2): {errs}; "
                     f"worst {100 * road['max_abs_error']:.2f} % (target 3 %) {mark('road_load')}")
    cross = result.get("nimh_cross_check")
    if cross:
        lines += ["", "cross-check, not a target: the same plant with the tested car's NiMH pack"]
        for key, label in (("ftp_mpg", "FTP-75"), ("hwfet_mpg", "HWFET"), ("cold_ftp_mpg", "cold FTP-75")):
            lines.append(f"  {label:<21}  {cross['plant'][key]:5.1f}    {result['epa'][key]:5.1f}   "
                         f"{cross['difference_pct'][key]:+6.1f} %")
    pt = result["paper_trips"]
    n = len(pt["trips"]) * len(pt["seeds"])
    lines += ["", f"paper case (city family: {len(pt['trips'])} trips x {len(pt['seeds'])} seeds = {n}, "
                  "constant heating, warm start)    share   target met (>= 90 %)"]
    for k, desc in PAPER_CASES.items():
        lines.append(f"  {desc:<58}  {100 * result['paper_cases'][k]:5.1f} %  {mark('paper_' + k)}")
    lines += ["", "all targets met" if result["all_targets_met"] else
              "NOT all targets met: " + ", ".join(k for k, v in ok.items() if not v)]
    return "\n".join(lines)
