"""Eco-heating experiment (the paper's Phase II), counted at heat and comfort parity, and the MPC
bench.

A *pair* is one trip at one ambient, driven once per heating mode (constant 23 C / 40 %, the
paper-mode MPC, the coolant-predictive MPC) with the same seed (same driver noise). Savings are on
the SOC-corrected fuel energy E_eq, as the paper does. An eco trip counts only at parity with
constant heating on the same trip (``heating.comfort.parity``: E_DAHE within +-3 %, time-mean PMV
within 0.1 or cabin air within 0.5 C, no more minutes below 18 C); each pair reports
``parity_ok`` and its failed conditions, and the means are over the pairs at parity only.

Where it is measured (``run()`` without a profile, the issue's suite): the corridor
eco-trajectories of 10 seeds (the paper's eco-heating profile: a stop extended by 60 s), the
seeded city family, UDDS, and cold starts (city family and UDDS), each at ``SUITE_AMBIENTS_C``
(-11..+7 C), grouped <= -5, -5..0, > 0 C. ``run(profile=...)`` runs one given trip instead.

Comfort is evaluated after the trip (``heating.comfort.trip_comfort``), with the mean radiant
temperature of the plant's interior node (``plant_mrt_c``: evaluation only). Nothing here is
tuned to a result; every trip goes through ``loop.run.run_trip`` and, with ``out_dir``, writes
its tick log (``ecoheat replay`` reproduces it).

The experiment is a grid (``sweep/grids/eco-heating.toml``: the suite's trips as ``cases`` x
ambients x heating modes), run by the sweep's machinery: the eco modes' trips depend on constant
heating's (its comfort warm-up end), the corridor eco-trajectories on their eco corridor trip.
``EXPERIMENT`` is its spec (each trip's record: ``trip_metrics``; ``aggregate`` from the rows to
the result), which ``run()`` and ``ecoheat sweep`` both use.
"""

from __future__ import annotations

import dataclasses
import dataclasses as dc
import math
import os
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Sequence

import numpy as np

from ecoheat_core import figures
from ecoheat_core.experiments.spec import ComfortReferenced
from ecoheat_core.experiments.tasks import TRIPS
from ecoheat_core.experiments.trips import eco_trajectory_profile
from ecoheat_core.heating.beta import BetaTable, load_beta_table
from ecoheat_core.heating.comfort import (
    default_params,
    parity,
    trip_comfort,
)
from ecoheat_core.heating.constant import ConstantHeating
from ecoheat_core.heating.coolant_model import CoolantModel, load_coolant_model
from ecoheat_core.heating.models import HvacModels
from ecoheat_core.heating.bank import BankingMPC
from ecoheat_core.heating.mpc import EcoHeatingMPC, reference_solve
from ecoheat_core.heating.registry import HEATING_MODES
from ecoheat_core.identify.calibrate import (
    fit_coolant_model_from_sim,
    hvac_models_or_stopgap,
)
from ecoheat_core.energy import LHV_J_PER_KG
from ecoheat_core.loop.run import profile_params, simulate_profile
from ecoheat_core.params import ParamError

# the eco-heating profile (a stop extended) is a trip definition the sweep's tasks share
from ecoheat_core.profiles import (
    THIRD_STOP_EXTRA_S,
    city_family,
    eco_heating_profile,
    find_stops,
    profile_by_name_or_path,
)
from ecoheat_core.sweep.grid import DEFAULTS, load_grid
from ecoheat_core.sweep.run import run_experiment
from ecoheat_core.sweep.tasks import record_of
from ecoheat_core.sweep.trips import run_keyed
from ecoheat_core.types import HvacCommand
from ecoheat_core.vehicle.params import load_vehicle_params, load_vehicle_variant

# 11 pairs spanning the paper's -11..+7 C (the paper had 8 pairs / 16 tests): a single profile
AMBIENTS_C = (-11.0, -9.0, -8.0, -6.0, -4.0, -2.0, 0.0, 2.0, 4.0, 6.0, 7.0)
# the suite's ambients: 3 / 1 / 2 per group (<= -5, -5..0, > 0 C); the target group first
SUITE_AMBIENTS_C = (-11.0, -8.0, -5.0, -2.0, 2.0, 7.0)
CORRIDOR_SEEDS = 10
CITY_FAMILY_TRIPS = 10
COLD_CITY_TRIPS = 4
STANDSTILL_MPS = 0.3  # "at standstill" for heat-forced idle fuel (the trip meter's threshold)
# every selectable heating mode gets its trip in each pair (heating.registry); the savings are
# the paper's comparisons (eco and eco-predictive against constant)
MODES = HEATING_MODES
ECO_MODES = {"eco": "", "eco-predictive": "predictive_", "eco-bank": "bank_"}  # mode -> key
# prefix of its figures
COST_FLOOR = 1e-3  # bench: cost-gap floor in the QP's normalized units ((P / 1 kW)^2 summed)
TARGETS = {"saving_city_family_le_m5_pct": 4.7, "heat_idle_fuel_avoided_pct": 80.0}

GROUP_LABELS = {"le_m5": "T <= -5 C", "m5_0": "-5 < T <= 0 C", "gt_0": "T > 0 C"}


def group_of(ambient_c: float) -> str:
    """The paper's grouping: very cold <= -5 C < cold <= 0 C < mild."""
    if ambient_c <= -5.0:
        return "le_m5"
    if ambient_c <= 0.0:
        return "m5_0"
    return "gt_0"


def resolve_models(models=None, beta=None, coolant_model=None, *, progress: bool = False):
    """Identified HVAC models, beta table and coolant model (from their data files; fitted on
    the fly from identification drives only if a file is absent). Returns them plus notes."""
    notes = {}
    if models is None:
        models = hvac_models_or_stopgap(progress=progress)
    notes["hvac_models"] = models.source or "params/tain_model.json"
    if beta is None:
        beta = load_beta_table()
    notes["beta_table"] = {"v_mph": list(beta.v_mph), "beta": list(beta.beta),
                           "calibrated": "parity_gap_pct" in beta.calibration,
                           "calibration": beta.calibration}
    if coolant_model is None:
        try:
            coolant_model = load_coolant_model()
            notes["coolant_model"] = "params/coolant_model.json"
        except ParamError:
            coolant_model = fit_coolant_model_from_sim(models, progress=progress)
            notes["coolant_model"] = "fitted on the fly from identification drives"
    return models, beta, coolant_model, notes


def model_notes(beta: BetaTable | None = None) -> dict:
    """Which identified models the trips' controllers load (their data files) and the beta
    table in force (``beta``: one carried in the trips' parameters)."""
    b = beta if beta is not None else load_beta_table()
    return {"hvac_models": "params/tain_model.json", "coolant_model": "params/coolant_model.json",
            "comfort": "params/comfort.json",
            "beta_table": {"v_mph": list(b.v_mph), "beta": list(b.beta),
                           "calibrated": "parity_gap_pct" in b.calibration,
                           "calibration": b.calibration,
                           "source": "params/beta_table.json" if beta is None else "given"}}


def make_controller(mode: str, models: HvacModels, beta: BetaTable, cm: CoolantModel):
    if mode == "constant":
        return ConstantHeating()
    if mode == "eco-bank":
        return BankingMPC(models=models, beta=beta, coolant_model=cm)
    mpc_mode = {"eco": "paper", "eco-predictive": "predictive"}.get(mode)
    if mpc_mode is None:
        raise ValueError(f"make_controller: {mode!r} is not an MPC mode "
                         f"({' | '.join(ECO_MODES)})")
    return EcoHeatingMPC(mode=mpc_mode, models=models, beta=beta, coolant_model=cm)


# ---------------------------------------------------------------------- the trips
@dataclasses.dataclass(frozen=True)
class TripSpec:
    """One trip of the suite: its speed profile, its start, the set it belongs to."""

    set: str  # corridor | city-family | udds | cold-start | given
    label: str  # the tick log's profile label (a trip's key part)
    t_s: np.ndarray
    v_mps: np.ndarray
    cold_start: bool = False
    note: str = ""


def suite_cases(sets=None, *, seed: int = 0, corridor_seeds: int = CORRIDOR_SEEDS,
                city_trips: int = CITY_FAMILY_TRIPS, cold_trips: int = COLD_CITY_TRIPS,
                extra_s: float = THIRD_STOP_EXTRA_S) -> list[dict]:
    """The suite's trips as the grid's ``cases`` (its sets, in order): the corridor
    eco-trajectories of seeds ``seed ..`` (a stop extended by ``extra_s``), the city family,
    UDDS, and the cold starts (city family and UDDS)."""
    out = []
    for name in (SUITE_SETS if sets is None else sets):
        if name == "corridor":
            out += [{"trip": "eco-trajectory", "trip_seed": s, "extend_stop_s": float(extra_s)}
                    for s in range(seed, seed + corridor_seeds)]
        elif name == "city-family":
            out += [{"profile": f"city-family-{i}"} for i in range(city_trips)]
        elif name == "udds":
            out += [{"profile": "udds"}]
        elif name == "cold-start":
            out += [{"profile": f"city-family-{i}", "cold_start": True} for i in range(cold_trips)]
            out += [{"profile": "udds", "cold_start": True}]
        else:
            raise ValueError(f"unknown trip set {name!r} (corridor | city-family | udds | "
                             "cold-start)")
    return out


def trip_of(s: dict, given: int = 1) -> tuple[str, str]:
    """(set, label) of a trip of the grid from its settings (the names the result uses)."""
    cold = bool(s.get("cold_start"))
    prof = s.get("profile")
    if s.get("trip") == "eco-trajectory":
        ts = s.get("trip_seed") if s.get("trip_seed") is not None else s.get("seed", 0)
        return "corridor", f"eh-eco-trajectory-seed{ts}"
    if prof == "udds" or (isinstance(prof, str) and prof.startswith("city-family-")):
        return ("cold-start", f"eh-{prof}-cold") if cold else \
            ("udds" if prof == "udds" else "city-family", f"eh-{prof}")
    return "given", "eco-heating" if given == 1 else f"eh-{Path(str(prof)).stem}"


SUITE_SETS = ("corridor", "city-family", "udds", "cold-start")


def _tv(p):
    return np.asarray(p.t_s, float), np.asarray(p.v_mps, float)


def _trip(spec: TripSpec, ambient_c: float, mode: str, *, beta=None, seed: int = 0,
          out_dir=None):
    """One trip through the loop (its tick log under ``out_dir/ticks``), with the plant trace."""
    params = profile_params(spec.t_s, spec.v_mps, ambient_c=ambient_c, heating=mode, seed=seed,
                            label=spec.label, beta=beta, cold_start=spec.cold_start)
    return run_keyed(params, out_dir=out_dir, record_trace=True)


def simulate_mode(profile, ambient_c: float, mode: str, *, beta=None, seed: int = 0,
                  out_dir=None, label: str = "eco-heating", cold_start: bool = False):
    """One trip of a profile in heating ``mode`` through the loop (a ``TripRun`` with its
    trace; the tick log under ``out_dir/ticks`` when given)."""
    spec = TripSpec("given", label, np.asarray(profile[0], float), np.asarray(profile[1], float),
                    cold_start=cold_start)
    return _trip(spec, ambient_c, mode, beta=beta, seed=seed, out_dir=out_dir)


def plant_mrt_c(run, trace: dict) -> np.ndarray:
    """Mean radiant temperature for evaluation: the plant's interior node (seats, trim) per
    trace row. Taken from the trace's ``cabin_interior_c`` where the plant records it; else
    rebuilt from the cabin air trace with the plant's own parameters (the interior node's Euler
    step, exact), and checked against the plant's final interior temperature."""
    if "cabin_interior_c" in trace:
        return np.asarray(trace["cabin_interior_c"], float)
    plant = run.source.plant
    th = plant.p.thermal
    air = np.asarray(trace["cabin_c"], float)
    dt = float(np.median(np.diff(np.asarray(trace["t_s"], float)))) if air.size > 1 else 0.1
    k = th.cabin_air_interior_ua_w_per_k * dt / th.cabin_interior_heat_capacity_j_per_k
    prev = interior = float(run.source.initial_state()["cabin_c"])
    out = np.empty(air.size)
    for i, a in enumerate(air):
        interior += k * (prev - interior)
        out[i] = interior
        prev = a
    err = abs(out[-1] - plant.cabin_interior_c) if air.size else 0.0
    if not err < 0.05:
        raise RuntimeError(f"the interior node rebuilt from the trace is {err:.3f} K off the "
                           "plant's: its cabin model changed (record cabin_interior_c in the trace)")
    return out


def trip_metrics(run, *, comfort_from_s: float | None) -> dict:
    """Per-trip figures: the loop's summary (from the car's signals), the plant's ground truth
    (heat-forced time and fuel, at standstill too; the heat balance of the coolant), comfort
    after the warm-up (``heating.comfort.trip_comfort``), the controller's own counters."""
    s = run.summary
    tr = {c: np.asarray(v) for c, v in run.trace.items()}
    truth = s["plant_truth"]
    out = {k: float(s[k]) for k in ("e_eq_mj", "fuel_g", "e_dahe_mj", "engine_on_s",
                                    "cabin_c_mean", "coolant_c_min", "soc_end", "duration_s",
                                    "distance_m")}
    dt = float(np.median(np.diff(tr["t_s"])))
    forced = tr["heat_forced"].astype(bool) & tr["engine_on"].astype(bool)
    still = forced & (tr["v_mps"] < STANDSTILL_MPS)
    out["heat_forced_engine_on_s"] = float(truth["heat_forced_engine_on_s"])
    out["heat_forced_periods"] = int(truth["heat_forced_periods"])
    out["heat_forced_fuel_g"] = float(truth["heat_forced_fuel_g"])
    out["heat_idle_s"] = float(np.count_nonzero(still) * dt)
    out["heat_idle_fuel_g"] = float(np.sum(tr["fuel_rate_gps"][still]) * dt)
    # the bus energy the heat-forced idling put into the battery (p_batt_w < 0: charging), J;
    # with the fuel it is what the free-heat ceiling removes (free_heat_ceiling_pct)
    out["heat_idle_charge_j"] = float(-np.sum(tr["p_batt_w"][still]) * dt)
    out["eta_batt"] = float(s.get("eta_batt", math.nan))
    led = run.truth.ledger
    th = run.source.plant.p.thermal
    c0 = float(run.source.initial_state()["coolant_c"])
    out["heat_balance"] = {
        "engine_to_coolant_mj": led.get("coolant_in_j", math.nan) * 1e-6,
        "engine_to_coolant_forced_mj": float(np.sum(tr["q_coolant_in_w"][forced]) * dt * 1e-6),
        "heater_mj": led.get("heater_j", math.nan) * 1e-6,
        "losses_mj": (led.get("radiator_j", 0.0) + led.get("block_loss_j", 0.0)) * 1e-6,
        "coolant_start_c": c0, "coolant_end_c": float(tr["coolant_c"][-1]),
        "coolant_stored_change_mj": th.coolant_heat_capacity_j_per_k
        * (float(tr["coolant_c"][-1]) - c0) * 1e-6,
    }
    mrt = plant_mrt_c(run, tr)
    out["comfort"] = trip_comfort(tr["t_s"], tr["cabin_c"], mrt, tr["m_bl_kgps"],
                                  t_from_s=comfort_from_s)
    after = tr["t_s"] >= (comfort_from_s if comfort_from_s is not None else math.inf)
    out["cabin_c_min_after_warmup"] = float(np.min(tr["cabin_c"][after])) if after.any() else None
    out["tick_log"] = s.get("tick_log")
    ctl = run.loop.stack.heating
    if hasattr(ctl, "fallback_count"):
        ms = np.asarray(ctl.solve_ms_log) if ctl.solve_ms_log else np.array([math.nan])
        out["fallback_count"] = int(ctl.fallback_count)
        out["fallback_reasons"] = dict(ctl.fallback_reasons)
        out["solve_ms_p50"] = float(np.median(ms))
        out["solve_ms_p99"] = float(np.percentile(ms, 99))
        if getattr(ctl, "bad_preview_count", 0):
            out["bad_preview_count"] = int(ctl.bad_preview_count)
    return out


def _pct(a: float, b: float) -> float:
    """Change of a relative to b, %."""
    return (a - b) / b * 100.0 if b else math.nan


class _Experiment(ComfortReferenced):
    """The eco-heating experiment's spec. The eco modes' trips depend on constant heating's of
    the same trip and ambient (the grid's ``depends_on``), the comfort reference."""

    reference = "constant heating"

    def is_reference(self, task) -> bool:
        return task.get("heating") == "constant"

    def cold(self, task) -> bool:
        return bool(task.get("cold_start"))

    def record(self, task, run, info: dict, payload) -> dict:
        rec = {"note": info.get("profile_note", "")}
        if self.is_reference(task):
            t, v = info["profile"]
            rec["profile"] = {"t_s": [round(float(x), 3) for x in t],
                              "v_mps": [round(float(x), 4) for x in v]}
        rec["comfort_from_s"] = t_from = self.comfort_from_s(task, run, payload)
        rec["metrics"] = trip_metrics(run, comfort_from_s=t_from)
        return rec


def _profile_file(profile, folder: Path) -> str:
    """A given profile as the grid's data: a built-in name or a file as is, arrays written to a
    CSV at full precision (``repr``: the floats read back exactly)."""
    if isinstance(profile, (str, Path)):
        p = Path(profile)
        return str(p.resolve()) if p.is_file() else str(profile)
    if folder is None:
        raise ValueError("a given profile's arrays need a folder for their file")
    t, v = (np.asarray(x, float) for x in profile)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "given-profile.csv"
    path.write_text("t_s,v_mps\n" + "".join(f"{a!r},{b!r}\n" for a, b in zip(t.tolist(),
                                                                         v.tolist())))
    return str(path)


def grid(*, profile=None, ambients: Sequence[float] | None = None, beta=None, seed: int = 0,
         third_stop_extra_s: float = THIRD_STOP_EXTRA_S, sets: Sequence[str] = SUITE_SETS,
         corridor_seeds: int = CORRIDOR_SEEDS, city_trips: int = CITY_FAMILY_TRIPS,
         cold_trips: int = COLD_CITY_TRIPS, cold_start: bool = False, folder=None):
    """The experiment's grid (``sweep/grids/eco-heating.toml``: the suite) with the options as
    overrides: its trip sets, ``seed`` (the driver's, and the first corridor seed), the
    ambients; ``profile`` (a name, a file, or ``(t_s, v_mps)`` written under ``folder``): one
    given trip, its third stop extended, at ``ambients`` (default ``AMBIENTS_C``), with
    ``beta`` (a ``BetaTable``) carried in its trips' parameters."""
    if seed < 0:
        raise ValueError("seed must be >= 0")
    g = load_grid("eco-heating", TRIPS)
    if profile is not None:
        cases = [{"profile": _profile_file(profile, folder),
                  "extend_stop_s": float(third_stop_extra_s), "cold_start": bool(cold_start)}]
        ambients = AMBIENTS_C if ambients is None else ambients
    else:
        cases = suite_cases(sets, seed=seed, corridor_seeds=corridor_seeds,
                            city_trips=city_trips, cold_trips=cold_trips,
                            extra_s=third_stop_extra_s)
    over = {"cases": cases, "seed": [seed]}
    if ambients is not None:
        over["ambient_c"] = [float(a) for a in ambients]
    g = g.with_axes(**over)
    if beta is not None:
        g = dc.replace(g, beta={"v_mph": [float(x) for x in beta.v_mph],
                                "beta": [float(x) for x in beta.beta],
                                "calibration": dict(beta.calibration)})
    return g


def run(*, progress: bool = False, profile=None, ambients: Sequence[float] | None = None,
        beta=None, seed: int = 0, third_stop_extra_s: float = THIRD_STOP_EXTRA_S,
        out_dir=None, sets: Sequence[str] = SUITE_SETS, corridor_seeds: int = CORRIDOR_SEEDS,
        city_trips: int = CITY_FAMILY_TRIPS, cold_trips: int = COLD_CITY_TRIPS,
        workers: int | None = None, cold_start: bool = False) -> dict:
    """The eco-heating experiment; JSON-serializable result (see the module docstring): its
    grid (``grid``) on the sweep's local executor (two workers by default), ``aggregate``.

    ``profile``: one given trip (its third stop extended) at ``ambients`` (default
    ``AMBIENTS_C``), instead of the suite of ``sets`` at ``SUITE_AMBIENTS_C``."""
    workers = workers or max(1, min(os.cpu_count() or 1, 2))
    with tempfile.TemporaryDirectory(prefix="ecoheat-eh-") as tmp:
        g = grid(profile=profile, ambients=ambients, beta=beta, seed=seed,
                 third_stop_extra_s=third_stop_extra_s, sets=sets,
                 corridor_seeds=corridor_seeds, city_trips=city_trips, cold_trips=cold_trips,
                 cold_start=cold_start, folder=Path(out_dir) if out_dir is not None else tmp)
        return run_experiment(g, EXPERIMENT, out_dir=out_dir, workers=workers,
                              progress=progress)


def _pair(s: dict, set_: str, label: str, recs: dict) -> dict:
    """One pair: the trip in every heating mode; each eco mode's saving and parity against
    constant heating."""
    amb = float(s["ambient_c"])
    pair = {"set": set_, "trip": label, "cold_start": bool(s.get("cold_start", False)),
            "ambient_c": amb, "group": group_of(amb), "seed": int(s.get("seed", 0))}
    pair["comfort_from_s"] = recs["constant"]["comfort_from_s"]
    for mode in MODES:
        pair[mode] = recs[mode]["metrics"]
    c = pair["constant"]
    pair["free_heat_ceiling_pct"] = free_heat_ceiling_pct(c)
    for mode, key in ECO_MODES.items():
        m = pair[mode]
        pair[f"{key}saving_pct"] = -_pct(m["e_eq_mj"], c["e_eq_mj"])
        pair[f"{key}fuel_saving_pct"] = -_pct(m["fuel_g"], c["fuel_g"])
        pair[f"{key}e_dahe_change_pct"] = _pct(m["e_dahe_mj"], c["e_dahe_mj"])
        pair[f"{key}heat_idle_fuel_avoided_pct"] = (
            (c["heat_idle_fuel_g"] - m["heat_idle_fuel_g"]) / c["heat_idle_fuel_g"] * 100.0
            if c["heat_idle_fuel_g"] > 0 else None)
        par = parity(m, c)
        pair[f"{key}parity_ok"] = par["parity_ok"]
        pair[f"{key}parity_failed"] = par["failed"]
        pair[f"{key}parity"] = par
    return pair


def free_heat_ceiling_pct(c: dict, lhv_j_per_kg: float = LHV_J_PER_KG) -> float | None:
    """The free-heat ceiling of a constant-heating trip, % of its E_eq: what the trip would save
    if the engine forced on for heat at a standstill cost nothing, with the same HVAC commands
    and the same heat delivered. That running costs its fuel less the E_eq credit of the charge
    it put into the battery (at the trip's marginal rate: E_eq's own battery term)."""
    eta = c.get("eta_batt")
    if not (c.get("e_eq_mj") and eta and math.isfinite(eta)):
        return None
    cost_j = c["heat_idle_fuel_g"] * 1e-3 * lhv_j_per_kg - c.get("heat_idle_charge_j", 0.0) / eta
    return cost_j / (c["e_eq_mj"] * 1e6) * 100.0


PAIR_AXES = ("trip", "trip_seed", "profile", "cold_start", "extend_stop_s", "ambient_c", "seed",
             "penetration", "soak_min")  # a pair: every setting but the heating mode


def aggregate(grid, rows: list[dict], meta: dict) -> dict:
    """The result from the grid's rows: a pair per trip and ambient (its three heating modes;
    a pair with a failed trip is listed under ``pairs_failed_to_run``), ``summarize``d."""
    if set(grid.axes.get("heating", ())) != set(MODES):
        raise ValueError(f"{grid.name}: the eco-heating experiment needs heating = "
                         f"{list(MODES)}")

    def ident(s: dict) -> tuple:
        return tuple(s.get(a, grid.trip if a == "trip" else DEFAULTS.get(a)) for a in PAIR_AXES)

    pairs_s: dict = {}  # identity -> settings, in the grid's order (cases, then ambients)
    for s in grid.settings():
        s = {**s, "trip": s.get("trip", grid.trip)}
        pairs_s.setdefault(ident(s), s)
    by: dict = {}
    for r in rows:
        by.setdefault(ident(r), {})[r["heating"]] = r
    given = len({s.get("profile") for s in pairs_s.values() if trip_of(s)[0] == "given"})
    pairs, failed, specs = [], [], {}
    for k, s in pairs_s.items():
        set_, label = trip_of(s, given)
        got = by.get(k, {})
        err = next((got[m]["error"] if m in got else f"the {m} trip did not run"
                    for m in MODES if m not in got or got[m]["status"] != "ok"), None)
        recs = {m: record_of(got[m]) for m in MODES if m in got and got[m]["status"] == "ok"}
        if "constant" in recs:
            specs.setdefault((set_, label), (recs["constant"]["note"], recs["constant"]["profile"],
                                             bool(s.get("cold_start", False))))
        if err is not None:
            failed.append({"set": set_, "trip": label, "ambient_c": float(s["ambient_c"]),
                           "error": err})
            continue
        pairs.append(_pair(s, set_, label, recs))
    if not pairs:
        raise RuntimeError(f"every pair failed: {failed}")
    ambients = list(dict.fromkeys(float(s["ambient_c"]) for s in pairs_s.values()))
    exts = [s.get("extend_stop_s") for s in pairs_s.values() if s.get("extend_stop_s") is not None]
    sets = list(dict.fromkeys(trip_of(s, given)[0] for s in pairs_s.values()))
    f_set, f_label = trip_of(next(iter(pairs_s.values())), given)
    f_note, f_prof, f_cold = specs.get((f_set, f_label), ("", {"t_s": [], "v_mps": []}, False))
    b = grid.beta
    beta = None if b is None else BetaTable(v_mph=tuple(b["v_mph"]), beta=tuple(b["beta"]),
                                            calibration=dict(b.get("calibration") or {}))
    return summarize(pairs, failed=failed, notes=model_notes(beta), config={
        "sets": sets,
        "trips": sorted({(st, lb, nt) for (st, lb), (nt, _, _) in specs.items()}),
        "third_stop_extra_s": exts[0] if exts else THIRD_STOP_EXTRA_S,
        "ambients_c": ambients, "seed": int(grid.single("seed")), "workers": meta.get("workers"),
        "runtime_s": meta.get("wall_s"),
        "beta": None if b is None else {"v_mph": list(b["v_mph"]), "beta": list(b["beta"])},
        "figure_trip": {"label": f_label, "cold_start": f_cold, **f_prof}})


# ---------------------------------------------------------------------- the figures of a result
def _mean(vals) -> float | None:
    vals = [v for v in vals if v is not None and math.isfinite(v)]
    return float(np.mean(vals)) if vals else None


def _mode_stats(pairs: list[dict], mode: str) -> dict:
    """One eco mode over some pairs: counts, means at parity only, all-pairs means beside."""
    key = ECO_MODES[mode]
    at = [p for p in pairs if p[f"{key}parity_ok"]]
    bound = sum(p["constant"]["heat_idle_fuel_g"] for p in at)
    left = sum(p[mode]["heat_idle_fuel_g"] for p in at)
    sav = _mean([p[f"{key}saving_pct"] for p in at])
    ceil = _mean([p.get("free_heat_ceiling_pct") for p in at])
    return {
        "n": len(pairs), "n_at_parity": len(at), "n_not_at_parity": len(pairs) - len(at),
        "saving_pct_mean_at_parity": _mean([p[f"{key}saving_pct"] for p in at]),
        "e_dahe_change_pct_mean_at_parity": _mean([p[f"{key}e_dahe_change_pct"] for p in at]),
        "pmv_gap_mean_at_parity": _mean([p[f"{key}parity"]["pmv_gap"] for p in at]),
        "saving_pct_mean_all_pairs": _mean([p[f"{key}saving_pct"] for p in pairs]),
        "e_dahe_change_pct_mean_all_pairs": _mean([p[f"{key}e_dahe_change_pct"] for p in pairs]),
        "heat_idle_fuel_constant_g_at_parity": bound,
        "heat_idle_fuel_avoided_pct_at_parity": (bound - left) / bound * 100.0 if bound > 0 else None,
        # the free-heat ceiling over the same pairs (the bound beside the MPC) and its share
        "free_heat_ceiling_pct_mean_at_parity": ceil,
        "share_of_ceiling_at_parity": sav / ceil if sav is not None and ceil else None,
        "free_heat_ceiling_pct_mean_all_pairs": _mean([p.get("free_heat_ceiling_pct") for p in pairs]),
    }


def _failures(pairs: list[dict], mode: str) -> list[dict]:
    key = ECO_MODES[mode]
    return [{"set": p["set"], "trip": p["trip"], "ambient_c": p["ambient_c"],
             "failed": p[f"{key}parity_failed"]} for p in pairs if not p[f"{key}parity_ok"]]


def summarize(pairs: list[dict], *, notes: dict, config: dict, failed: list | None = None) -> dict:
    """Means over the pairs at parity only, per mode, by group and by trip set; the failures by
    name; the issue's targets for the better eco mode."""
    sets = sorted({p["set"] for p in pairs})
    by_mode = {}
    for mode, key in ECO_MODES.items():
        groups = {g: {"label": GROUP_LABELS[g], **_mode_stats([p for p in pairs if p["group"] == g], mode)}
                  for g in GROUP_LABELS}
        by_set = {}
        for s in sets:
            sp = [p for p in pairs if p["set"] == s]
            by_set[s] = {"all": _mode_stats(sp, mode),
                         "groups": {g: _mode_stats([p for p in sp if p["group"] == g], mode)
                                    for g in GROUP_LABELS}}
        by_mode[mode] = {"all": _mode_stats(pairs, mode), "groups": groups, "sets": by_set,
                         "not_at_parity": _failures(pairs, mode)}

    def target_figures(mode):
        st = by_mode[mode]
        fam = st["sets"].get("city-family", {}).get("groups", {}).get("le_m5", {})
        sav = fam.get("saving_pct_mean_at_parity")
        avoided = st["all"]["heat_idle_fuel_avoided_pct_at_parity"]
        return {"saving_city_family_le_m5_pct": sav, "heat_idle_fuel_avoided_pct": avoided,
                "pairs_not_at_parity": st["all"]["n_not_at_parity"]}

    tf = {m: target_figures(m) for m in ECO_MODES}
    score = lambda m: tf[m]["saving_city_family_le_m5_pct"] if tf[m]["saving_city_family_le_m5_pct"] \
        is not None else -math.inf  # noqa: E731
    better = max(ECO_MODES, key=score)
    targets = {k: {"target": v, "value": tf[better][k],
                   "met": tf[better][k] is not None and tf[better][k] >= v}
               for k, v in TARGETS.items()}
    clean = [{k: v for k, v in p.items() if not k.startswith("_")} for p in pairs]
    # the legacy flat keys (the CLI's summary lines): means over the pairs at parity
    return {
        "pairs": clean,
        "pairs_failed_to_run": failed or [],
        "modes": by_mode,
        "targets": {"better_mode": better, "by_mode": tf, **targets},
        "saving_pct_mean": by_mode["eco"]["all"]["saving_pct_mean_at_parity"],
        "predictive_saving_pct_mean": by_mode["eco-predictive"]["all"]["saving_pct_mean_at_parity"],
        "saving_pct_mean_all_pairs": by_mode["eco"]["all"]["saving_pct_mean_all_pairs"],
        "predictive_saving_pct_mean_all_pairs":
            by_mode["eco-predictive"]["all"]["saving_pct_mean_all_pairs"],
        "bank_saving_pct_mean": by_mode["eco-bank"]["all"]["saving_pct_mean_at_parity"],
        "per_mode": {m: {k: by_mode[m]["all"][k] for k in (
            "n_at_parity", "n", "saving_pct_mean_at_parity", "heat_idle_fuel_avoided_pct_at_parity",
            "free_heat_ceiling_pct_mean_at_parity", "share_of_ceiling_at_parity")}
            | {"city_family_le_m5": {k: by_mode[m]["sets"].get("city-family", {}).get(
                "groups", {}).get("le_m5", {}).get(k) for k in (
                "n_at_parity", "n", "saving_pct_mean_at_parity",
                "heat_idle_fuel_avoided_pct_at_parity", "free_heat_ceiling_pct_mean_at_parity",
                "share_of_ceiling_at_parity")}} for m in ECO_MODES},
        "n_pairs": len(pairs),
        "n_not_at_parity": {m: by_mode[m]["all"]["n_not_at_parity"] for m in ECO_MODES},
        "groups": {g: {"label": GROUP_LABELS[g], "n": sum(p["group"] == g for p in pairs),
                       "saving_pct_mean": by_mode["eco"]["groups"][g]["saving_pct_mean_at_parity"],
                       "predictive_saving_pct_mean":
                           by_mode["eco-predictive"]["groups"][g]["saving_pct_mean_at_parity"],
                       "e_dahe_change_pct_mean":
                           by_mode["eco"]["groups"][g]["e_dahe_change_pct_mean_at_parity"],
                       "predictive_e_dahe_change_pct_mean":
                           by_mode["eco-predictive"]["groups"][g]["e_dahe_change_pct_mean_at_parity"]}
                   for g in GROUP_LABELS},
        "heat_idle_fuel_avoided_pct": {m: by_mode[m]["all"]["heat_idle_fuel_avoided_pct_at_parity"]
                                       for m in ECO_MODES},
        "heat_idle_fuel_g_constant_total": sum(p["constant"]["heat_idle_fuel_g"] for p in pairs),
        "fallback_count_total": sum(p[m].get("fallback_count", 0) for p in pairs for m in ECO_MODES),
        "models": notes,
        "config": config,
    }


# ---------------------------------------------------------------------- bench
def bench(*, ambient_c: float = -8.0, reference_every: int = 40, seed: int = 0,
          profile: str | None = None) -> dict:
    """MPC solve time (OSQP update + solve, closed loop on the eco-heating trip) and agreement
    with a reference nonlinear solve (scipy L-BFGS-B over (m_bl, T_sp)) of the same problems.
    ``profile``: a built-in profile name instead of the corridor eco-trajectory."""
    if profile is None:
        base, src = eco_trajectory_profile()
    else:
        base, src = _tv(profile_by_name_or_path(profile)), profile
    (t, v), _ = eco_heating_profile(*base)
    models, beta, cm, _ = resolve_models()
    out = {}
    for mode in ECO_MODES:
        ctl = make_controller(mode, models, beta, cm)
        snaps = []

        def hook(state, preview, cmd, ctl=ctl, snaps=snaps, mode=mode):
            k = len(ctl.solve_ms_log)
            if mode == "eco" and cmd.valid and k % reference_every == 1:
                snaps.append((dict(ctl._problem), ctl._last_x.copy()))

        # timing pass first; the reference solves run afterwards (scipy's BLAS threads would
        # otherwise compete with OSQP for the 2 cores and spoil the wall-clock figures)
        simulate_profile(t, v, ambient_c=ambient_c, heating=ctl, seed=seed, on_control=hook)
        refs = [reference_solve(ctl, snap) for snap in snaps]
        ms, it = np.asarray(ctl.solve_ms_log), np.asarray(ctl.iterations_log)
        key = ECO_MODES[mode]
        out[f"{key}solve_ms_p50"] = float(np.median(ms))
        out[f"{key}solve_ms_p99"] = float(np.percentile(ms, 99))
        out[f"{key}solve_ms_max"] = float(np.max(ms))
        cpu = np.asarray(ctl.solve_cpu_ms_log)
        out[f"{key}solve_cpu_ms_p50"] = float(np.median(cpu))
        out[f"{key}solve_cpu_ms_p99"] = float(np.percentile(cpu, 99))
        out[f"{key}iterations_mean"] = float(np.mean(it))
        if getattr(ctl, "layer_cpu_ms_log", None):  # eco-bank's coarse layer, after the solve
            lay = np.asarray(ctl.layer_cpu_ms_log)
            out[f"{key}layer_cpu_ms_p99"] = float(np.percentile(lay, 99))
            out[f"{key}solve_plus_layer_cpu_ms_p99"] = float(np.percentile(cpu, 99)
                                                            + np.percentile(lay, 99))
        out[f"{key}n_solves"] = int(len(ms))
        out[f"{key}fallback_count"] = int(ctl.fallback_count)
        if refs:
            # relative to the optimum plus a floor (1e-3 normalized = ~30 W rms per step), since
            # many optima are ~0 (target met exactly) where a pure ratio means nothing
            gaps = [(r["j_qp"] - r["j_ref"]) / (max(r["j_ref"], 0.0) + COST_FLOOR) * 100.0
                    for r in refs]
            out["reference_solve_ms_p50"] = float(np.median([r["ref_ms"] for r in refs]))
            out["cost_gap_pct"] = float(np.mean(gaps))
            out["cost_gap_pct_max"] = float(np.max(gaps))
            out["n_reference"] = len(refs)
    out["targets_ms"] = {"solve_ms_p99": 0.5, "predictive_solve_ms_p99": 1.0,
                         "bank_solve_ms_p99": 2.0}
    out["profile_source"] = src
    out["ambient_c"] = ambient_c
    return out


# ---------------------------------------------------------------------- figures
FIGURE_CASES_C = (-8.0, -11.0, 6.0)  # the paper's three highlighted pairs


def write_figures(result: dict, out_dir) -> list[Path]:
    """Figures like the paper's (``figures``), each as a 300 dpi PNG and an SVG:
    the result's first trip re-simulated (same models, seed) at ``FIGURE_CASES_C`` in every
    mode for T_sp, W_bl, coolant and cabin at -8 C, engine speed + coolant at -8 C, SOC +
    engine speed at -11 C, the +6 C case; the savings at parity by group with 95 % CIs.
    Returns every file written."""
    cfg = result["config"]
    ft = cfg["figure_trip"]
    spec = TripSpec("figure", ft["label"], np.asarray(ft["t_s"], float),
                    np.asarray(ft["v_mps"], float), cold_start=bool(ft["cold_start"]))
    beta = None
    if cfg.get("beta"):
        beta = BetaTable(v_mph=tuple(cfg["beta"]["v_mph"]), beta=tuple(cfg["beta"]["beta"]))
    traces = {a: {m: _trip(spec, a, m, beta=beta, seed=cfg["seed"]).trace for m in MODES}
              for a in FIGURE_CASES_C}
    floor = default_params().floor_c
    return (figures.eco_heating_traces(traces, out_dir, label=ft["label"], floor_c=floor)
            + figures.eco_heating_savings(result, out_dir))


EXPERIMENT = _Experiment("eco-heating", aggregate=aggregate, write_figures=write_figures)


# ---------------------------------------------------------------------- the bound (issue 31)
# Each unsourced supervisory/thermal choice of the plant moved alone (params/<variant>.toml, the
# default plant's values elsewhere): the standstill forced-for-heat load, the heat-forced run's
# release, the coolant's effective heat capacity. The default first.
BOUND_SETTINGS = (
    ("default", None, "heat_idle_power_w 7 kW, heat_off_coolant_c 65 C, coolant 50 kJ/K"),
    ("heat_idle_2kw", "heat_idle_2kw", "heat_idle_power_w 2 kW"),
    ("heat_idle_0kw", "heat_idle_0kw", "heat_idle_power_w 0 kW (the forced engine idles unloaded)"),
    ("heat_release_70c", "heat_release_70c", "heat_off_coolant_c 70 C"),
    ("heat_release_75c", "heat_release_75c", "heat_off_coolant_c 75 C"),
    ("coolant_70kj", "coolant_70kj", "coolant_heat_capacity_j_per_k 70 kJ/K"),
    ("coolant_90kj", "coolant_90kj", "coolant_heat_capacity_j_per_k 90 kJ/K"),
)
BOUND_AMBIENTS_C = (-8.0, -11.0)
# city family 0-2 (the bound's 7 settings x 6 pairs x 5 trips = 210 trips: ~8 min of one idle
# core; the suite's city family has 10)
BOUND_TRIPS = tuple(range(3))
BOUND_MODES = ("eco-predictive", "eco-bank")
# the oracle's schedules (pre-heat s, hold's cabin margin above the floor K); the best at parity
# counts, constant heating itself (saving 0) always among them
ORACLE_SCHEDULES = ((0.0, 0.3), (60.0, 0.3))
ORACLE_MIN_STOP_S = 20.0


class StopOracle:
    """An HVAC schedule with perfect knowledge of the trip's stops and of the plant's true
    engine-on threshold (evaluation only; no controller has either): the same two levers as
    ``eco-bank``, without its prediction error. For ``pre_s`` before each stop of at least
    ``ORACLE_MIN_STOP_S`` it raises the heat request (24 C, 40 %); at the stop, once the
    coolant is within 1 K of the plant's ``heat_on_coolant_c`` and while the cabin air is above
    the floor + ``hold_margin_c``, it holds the request off (setpoint 0.2 K below the cabin air, blower 10 %);
    elsewhere constant heating (23 C, 40 %)."""

    name = "oracle"

    def __init__(self, stops, *, pre_s: float, heat_on_c: float, floor_c: float,
                 hold_margin_c: float = 1.0) -> None:
        self.stops = [(a, b) for a, b in stops if b - a >= ORACLE_MIN_STOP_S]
        self.pre_s, self.heat_on_c, self.floor_c = pre_s, heat_on_c, floor_c
        self.hold_margin_c = hold_margin_c

    def command(self, state, preview=None):
        t = state.t_s
        for a, b in self.stops:
            if a - 3.0 <= t < b and state.speed_mps < 0.5:
                if state.coolant_c <= self.heat_on_c + 1.0 and state.cabin_c > self.floor_c + self.hold_margin_c:
                    return HvacCommand(t_s=t, tsp_c=max(18.1, state.cabin_c - 0.2),
                                       w_bl_pct=10.0, mode="constant")
                break
            if a - self.pre_s <= t < a:
                return HvacCommand(t_s=t, tsp_c=24.0, w_bl_pct=40.0, mode="constant")
        return HvacCommand(t_s=t, tsp_c=23.0, w_bl_pct=40.0, mode="constant")


def _bound_pair(task) -> dict:
    """One pair of the bound table: constant heating, the oracle's schedules and the MPC modes
    on one plant setting, trip and ambient (one process: a worker's task)."""
    setting, variant, trip, amb = task
    vp = load_vehicle_variant(variant) if variant else load_vehicle_params()
    prof = city_family(trip)
    t, v = np.asarray(prof.t_s, float), np.asarray(prof.v_mps, float)
    stops = [(t[i], t[j]) for i, j in find_stops(t, v)]

    def metrics(heating):
        return trip_metrics(simulate_profile(t, v, ambient_c=amb, heating=heating, params=vp).run,
                            comfort_from_s=100.0)

    c = metrics("constant")
    out = {"setting": setting, "trip": f"city-family-{trip}", "ambient_c": amb,
           "constant_idle_fuel_g": c["heat_idle_fuel_g"], "constant_e_eq_mj": c["e_eq_mj"],
           "free_heat_ceiling_pct": free_heat_ceiling_pct(c)}

    def judged(e):
        par = parity(e, c)
        return {"saving_pct": -_pct(e["e_eq_mj"], c["e_eq_mj"]), "parity_ok": par["parity_ok"],
                "failed": par["failed"], "idle_fuel_g": e["heat_idle_fuel_g"],
                "e_dahe_change_pct": _pct(e["e_dahe_mj"], c["e_dahe_mj"])}

    floor = default_params().floor_c
    heat_on = vp.supervisor.heat_on_coolant_c
    oracle = [dict(judged(metrics(StopOracle(stops, pre_s=pre, heat_on_c=heat_on, floor_c=floor,
                                             hold_margin_c=hm))), pre_s=pre, hold_margin_c=hm)
              for pre, hm in ORACLE_SCHEDULES]
    ok = [o for o in oracle if o["parity_ok"] and o["saving_pct"] > 0.0]
    # the oracle may always choose constant heating itself (saving 0, at parity)
    best = max(ok, key=lambda o: o["saving_pct"]) if ok else {
        "saving_pct": 0.0, "parity_ok": True, "failed": [], "idle_fuel_g": c["heat_idle_fuel_g"],
        "pre_s": None, "hold_margin_c": None, "e_dahe_change_pct": 0.0}
    out["oracle"] = best
    out["oracle_schedules"] = oracle
    for mode in BOUND_MODES:
        out[mode] = judged(metrics(mode))
    return out


def _bound_stats(pairs: list[dict]) -> dict:
    """One setting over its pairs: the ceiling, the oracle, each MPC mode at parity (a pair off
    parity counts 0 toward its share of the oracle: the oracle never does worse than constant
    heating), the heat-forced idle fuel avoided (1 - sum mode / sum constant over the pairs at
    parity)."""
    def avoided(rows, key):
        at = [(p, p[key]) for p in rows if p[key]["parity_ok"]]
        base = sum(p["constant_idle_fuel_g"] for p, _ in at)
        return (1.0 - sum(r["idle_fuel_g"] for _, r in at) / base) * 100.0 if base > 0 else None

    oracle_sum = sum(p["oracle"]["saving_pct"] for p in pairs)
    out = {"n": len(pairs),
           "free_heat_ceiling_pct_mean": _mean([p["free_heat_ceiling_pct"] for p in pairs]),
           "constant_idle_fuel_g_mean": _mean([p["constant_idle_fuel_g"] for p in pairs]),
           "oracle": {"saving_pct_mean": oracle_sum / len(pairs) if pairs else None,
                      "n_saving": sum(p["oracle"]["saving_pct"] > 0 for p in pairs),
                      "idle_fuel_avoided_pct": avoided(pairs, "oracle")}}
    for mode in BOUND_MODES:
        at = [p for p in pairs if p[mode]["parity_ok"]]
        counted = sum(p[mode]["saving_pct"] for p in at)
        out[mode] = {"n_at_parity": len(at),
                     "saving_pct_mean_at_parity": _mean([p[mode]["saving_pct"] for p in at]),
                     "saving_pct_mean_all_pairs": _mean([p[mode]["saving_pct"] for p in pairs]),
                     "share_of_oracle": counted / oracle_sum if oracle_sum > 0 else None,
                     "idle_fuel_avoided_pct": avoided(pairs, mode)}
    return out


def bound(*, settings=BOUND_SETTINGS, trips: Sequence[int] = BOUND_TRIPS,
          ambients: Sequence[float] = BOUND_AMBIENTS_C, workers: int = 1,
          progress: bool = False) -> dict:
    """The bound table (issue 31): per plant setting, on the city family at ``ambients``, the
    free-heat ceiling, the oracle's saving at parity and the MPC modes' (``BOUND_MODES``), with
    the heat-forced idle fuel each avoids. E_eq at the default plant's identified rate and start
    SOC on every setting (a variant's own rate is not identified; the pairs of one setting share
    it, so the comparison within a setting is exact). The controllers keep the default plant's
    identified models (not re-identified per variant)."""
    tasks = [(name, variant, i, float(a)) for name, variant, _ in settings for i in trips
             for a in ambients]
    if workers > 1:
        with ProcessPoolExecutor(max_workers=workers) as ex:
            rows = list(ex.map(_bound_pair, tasks))
    else:
        rows = []
        for k, task in enumerate(tasks):
            rows.append(_bound_pair(task))
            if progress:
                print(f"bound {k + 1}/{len(tasks)} {task[0]} city-family-{task[2]} {task[3]:+g} C",
                      flush=True)
    table = {}
    for name, variant, label in settings:
        pairs = [r for r in rows if r["setting"] == name]
        table[name] = {"variant": variant, "setting": label, **_bound_stats(pairs),
                       "by_ambient": {f"{a:+g}": _bound_stats([p for p in pairs if p["ambient_c"] == a])
                                      for a in ambients}}
    return {"bound": table, "pairs": rows,
            "config": {"trips": [f"city-family-{i}" for i in trips], "ambients_c": list(ambients),
                       "oracle_schedules": [list(x) for x in ORACLE_SCHEDULES],
                       "modes": list(BOUND_MODES)}}
