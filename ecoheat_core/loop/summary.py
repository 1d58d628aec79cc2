"""The one trip summary, computed from what a car reports (each tick's ``VehicleState``) and the
advice in force (each tick's ``TickOutput``): the same keys in simulate, the experiments, replay,
live and on the tablet (the running figures of ``TripMeter.figures``).

Accounting (the paper's, ``energy.py``): fuel from MAF and lambda, rate held over each tick (the
tick-k signals describe the step that just ended), the SOC-corrected ``E_eq``; ``E_DAHE`` from the
vent temperature and the blower flow of the *identified* blower map (a car reports the blower
PWM, not its air flow). Engine time forced on for heat is *estimated* as engine-on time at
standstill with the coolant below ``HEAT_IDLE_COOLANT_C`` (a car does not report why its engine
runs); a simulated run adds the plant's ground truth beside it (``plant_truth``).
Invalid or non-finite samples are skipped and counted (``invalid_samples``).
"""

from __future__ import annotations

import math

from ecoheat_core import energy
from ecoheat_core.checks import finite
from ecoheat_core.energy import p_dahp_w
from ecoheat_core.heating.models import load_hvac_models
from ecoheat_core.types import TickInput, TickOutput
from ecoheat_core.units import mps_to_mph

HEAT_IDLE_COOLANT_C = 70.0  # engine idling at a stop below this counts as heat-forced
STANDSTILL_MPS = 0.3
STOPPED_MPS = 0.1
FUEL_DENSITY_KG_PER_L = 0.745  # gasoline (params/prius2017.toml: fuel_density_kg_per_l)

SUMMARY_ORDER = ("fuel_g", "fuel_mj", "e_eq_mj", "soc_start", "soc_end", "e_dahe_mj",
                 "engine_on_s", "heat_forced_engine_on_s", "distance_m", "duration_s",
                 "l_per_100km", "speed_error_mean_abs_mph", "speed_error_std_mph", "stops",
                 "coolant_c_min", "cabin_c_mean", "cabin_c_end", "hvac_invalid_s", "eta_batt",
                 "nec_pct_of_fuel", "within_j1711", "v_end_mps")


class TripMeter:
    """Running trip totals, updated once per tick (``update(k, inp, out)``)."""

    def __init__(self, dt_s: float, blower=None, *, vehicle: str | None = None,
                 eta: float | None = None) -> None:
        """``vehicle``: the plant variant whose identified battery rate E_eq uses (``None``: the
        paper's car); ``eta``: that rate given (identification drives), else looked up at the
        first valid sample's ambient (``energy.eta_batt``)."""
        if blower is None:
            blower = load_hvac_models().blower
        self.dt_s = dt_s
        self.blower = blower
        self.vehicle = vehicle
        self.eta = eta
        self.e_batt_j = energy.E_BATT_J
        self.v_end_mps = math.nan
        self.samples = 0
        self.bad_samples = 0
        self.fuel_g = 0.0
        self.e_dahe_j = 0.0
        self.engine_on_s = 0.0
        self.heat_idle_s = 0.0
        self.hvac_invalid_s = 0.0
        self.soc0: float | None = None
        self.soc1: float | None = None
        self.x0_m: float | None = None
        self.distance_m = 0.0
        self.t0_s: float | None = None
        self.t1_s: float | None = None
        self.coolant_min_c = math.inf
        self.cabin_sum_c = 0.0
        self.cabin_end_c = math.nan
        self.err_sum = 0.0
        self.err_abs_sum = 0.0
        self.err_sq_sum = 0.0
        self.stops = 0
        self._stopped = None

    def update(self, k: int, inp: TickInput, out: TickOutput) -> dict:
        v = inp.vehicle
        ok = v.valid and finite(v.maf_gps, v.lambda_ratio, v.soc, v.position_m, v.speed_mps,
                                 v.coolant_c, v.cabin_c, v.t_ain_c, v.w_bl_pct, v.ambient_c) \
            and v.lambda_ratio > 0
        if not ok:
            self.bad_samples += 1
            return self.figures()
        dt = self.dt_s
        if self.soc0 is None:
            self.soc0, self.x0_m, self.t0_s = v.soc, v.position_m, inp.t_s
            if self.eta is None:
                rate = energy.battery_rate(self.vehicle)
                self.eta, self.e_batt_j = rate.eta_at(v.ambient_c), rate.e_batt_j
        elif k > 0:  # the tick-k signals describe the step that just ended
            self.fuel_g += float(energy.fuel_rate_gps(v.maf_gps, v.lambda_ratio)) * dt
            self.e_dahe_j += p_dahp_w(v.t_ain_c, v.ambient_c, self.blower.flow_kgps(v.w_bl_pct)) * dt
            if v.engine_on:
                self.engine_on_s += dt
                if v.speed_mps < STANDSTILL_MPS and v.coolant_c < HEAT_IDLE_COOLANT_C:
                    self.heat_idle_s += dt
            if not out.hvac.valid:
                self.hvac_invalid_s += dt
        self.samples += 1
        self.soc1, self.t1_s = v.soc, inp.t_s
        self.distance_m = v.position_m - self.x0_m
        self.coolant_min_c = min(self.coolant_min_c, v.coolant_c)
        self.cabin_sum_c += v.cabin_c
        self.cabin_end_c = v.cabin_c
        self.v_end_mps = v.speed_mps
        err = mps_to_mph(v.speed_mps - out.preview.speed_at(inp.t_s))
        if finite(err):
            self.err_sum += err
            self.err_abs_sum += abs(err)
            self.err_sq_sum += err * err
        stopped = v.speed_mps < STOPPED_MPS
        if stopped and self._stopped is False:
            self.stops += 1
        self._stopped = stopped
        return self.figures()

    @property
    def fuel_j(self) -> float:
        return self.fuel_g * 1e-3 * energy.LHV_J_PER_KG

    @property
    def e_eq_j(self) -> float:
        if self.soc0 is None:
            return 0.0
        return energy.e_eq_j(self.fuel_j, self.soc0, self.soc1, self.e_batt_j, eta=self.eta)

    def figures(self) -> dict:
        """The running figures a tick log and the tablet carry."""
        return {"fuel_j": self.fuel_j, "e_eq_j": self.e_eq_j, "distance_m": self.distance_m,
                "bad_samples": self.bad_samples}

    def summary(self) -> dict:
        """The trip summary (``SUMMARY_ORDER`` keys and ``invalid_samples``); ``ValueError``
        with fewer than two valid samples."""
        n = self.samples
        if n < 2:
            raise ValueError(f"need at least two valid samples, got {n}")
        mean_err = self.err_sum / n
        d = self.distance_m
        return {
            "fuel_g": self.fuel_g,
            "fuel_mj": self.fuel_j * 1e-6,
            "e_eq_mj": self.e_eq_j * 1e-6,
            "soc_start": self.soc0,
            "soc_end": self.soc1,
            "e_dahe_mj": self.e_dahe_j * 1e-6,
            "engine_on_s": self.engine_on_s,
            "heat_forced_engine_on_s": self.heat_idle_s,
            "distance_m": d,
            "duration_s": round(self.t1_s - self.t0_s, 6),
            "l_per_100km": self.fuel_g * 1e-3 / FUEL_DENSITY_KG_PER_L / (d / 1e5) if d > 0
            else math.nan,
            "speed_error_mean_abs_mph": self.err_abs_sum / n,
            "speed_error_std_mph": math.sqrt(max(self.err_sq_sum / n - mean_err ** 2, 0.0)),
            "stops": self.stops,
            "coolant_c_min": self.coolant_min_c,
            "cabin_c_mean": self.cabin_sum_c / n,
            "cabin_c_end": self.cabin_end_c,
            "hvac_invalid_s": self.hvac_invalid_s,
            "invalid_samples": self.bad_samples,
            "eta_batt": self.eta,
            "v_end_mps": self.v_end_mps,
            **energy.j1711(self.fuel_j, self.soc0, self.soc1, self.e_batt_j),
        }


def heat_forced_periods(heat_request, heat_forced, engine_on) -> int:
    """Plant truth: heat-request intervals (coolant below the engine-on threshold until
    recovered) in which the engine actually ran for heat."""
    n, inside, used = 0, False, False
    for r, f, on in zip(heat_request, heat_forced, engine_on):
        f = bool(f) and bool(on)
        if r and not inside:
            inside, used = True, False
        if inside and f:
            used = True
        if inside and not r:
            n += used
            inside = False
    return n + (inside and used)


def plant_truth(trace: dict, dt_s: float) -> dict:
    """Ground-truth figures of a simulated trip from the plant's trace (evaluation only)."""
    on = trace["engine_on"]
    forced = [bool(f) and bool(o) for f, o in zip(trace["heat_forced"], on)]
    fuel = trace["fuel_rate_gps"]
    return {
        "heat_forced_engine_on_s": sum(forced) * dt_s,
        "heat_forced_periods": heat_forced_periods(trace["heat_request"], trace["heat_forced"], on),
        "heat_forced_fuel_g": sum(f for f, x in zip(fuel, forced) if x) * dt_s,
        "fuel_g": sum(fuel) * dt_s,
    }
