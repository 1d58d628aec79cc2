"""Calibrations for eco-heating, each with a stated target (never a fuel saving):

- ``calibrate_beta``: the high-speed value of the beta table such that the mean E_DAHE of the
  eco MPC over the corridor trips equals that of constant heating (the paper's E_DAHE parity).
- ``fit_coolant_model_from_sim``: identification drives (pseudo-random HVAC steps and constant
  heating, several ambients and stop patterns) logged at the car's signal level, then the
  least-squares fit of ``coolant_model.CoolantModel``.
- ``stopgap_hvac_models``: only if the lead's ``ecoheat sysid`` file is absent: a T_ain regression
  and blower map fitted from the same kind of logs, so that experiments can run.

All drive trips through the product loop (``ecoheat_core.loop.run``) exactly like a test car would be
driven; controllers and fitted models only ever see VehicleState-level signals.
"""

from __future__ import annotations

from typing import Callable, Sequence

import numpy as np

from ecoheat_core.heating.beta import BETA_STOP_DEFAULT, BetaTable, save_beta_table
from ecoheat_core.heating.constant import ConstantHeating
from ecoheat_core.heating.coolant_model import (
    CoolantModel,
    fit_coolant_model,
    save_coolant_model,
)
from ecoheat_core.heating.models import (
    BlowerMap,
    HvacModels,
    TainModel,
    load_hvac_models,
)
from ecoheat_core.heating.mpc import EcoHeatingMPC
from ecoheat_core.loop.run import simulate_profile
from ecoheat_core.params import ParamError
from ecoheat_core.profiles import city_family, city_profile
from ecoheat_core.types import HvacCommand

# corridor ambients used for the parity (the paper's test range, -11..+7 C)
CALIBRATION_AMBIENTS_C = (-11.0, -8.0, -5.0, -2.0, 1.0, 4.0, 7.0)
# identification drives: (cruise m/s, cruise s, stop s) legs, different from the test trips
IDENT_LEGS = (
    [(14.0, 40.0, 30.0), (17.0, 30.0, 120.0), (12.0, 50.0, 60.0), (18.0, 40.0, 10.0)],
    [(16.0, 60.0, 80.0), (10.0, 30.0, 20.0), (19.0, 45.0, 150.0), (15.0, 30.0, 5.0)],
    [(13.0, 25.0, 15.0), (15.0, 25.0, 45.0), (17.0, 35.0, 90.0), (14.0, 30.0, 40.0),
     (16.0, 30.0, 5.0)],
)
IDENT_AMBIENTS_C = (-12.0, -6.0, 0.0, 6.0)
BETA_HIGH_DEFAULT = 1.5  # pre-heat at >= 20 mph: half again the baseline power (actuators allow ~1.65)
LOG_STRIDE = 10  # the trace is at 10 Hz; the car's signals are logged at 1 Hz


class ExcitationHeating:
    """Pseudo-random HVAC steps within the paper's limits (identification excitation)."""

    name = "excitation"

    def __init__(self, seed: int = 0, hold_s: float = 20.0) -> None:
        self.rng = np.random.default_rng(seed)
        self.hold_s, self.next_s = hold_s, -1.0
        self.tsp_c, self.w_bl_pct = 23.0, 40.0

    def command(self, state, preview=None) -> HvacCommand:
        if state.t_s >= self.next_s:
            self.tsp_c = float(self.rng.uniform(18.0, 24.0))
            self.w_bl_pct = float(self.rng.uniform(10.0, 70.0))
            self.next_s = state.t_s + self.hold_s * float(self.rng.uniform(0.5, 1.5))
        return HvacCommand(t_s=state.t_s, tsp_c=self.tsp_c, w_bl_pct=self.w_bl_pct, mode="constant")


def vehicle_log(res, ambient_c: float) -> dict:
    """The VehicleState-level signals of a simulated drive at 1 Hz (what a CAN logger records)."""
    tr = res.trace
    sl = slice(0, None, LOG_STRIDE)
    return {"t_s": tr["t_s"][sl], "speed_mps": tr["v_mps"][sl], "engine_on": tr["engine_on"][sl],
            "coolant_c": tr["coolant_c"][sl], "cabin_c": tr["cabin_c"][sl],
            "t_ain_c": tr["t_ain_c"][sl], "w_bl_pct": tr["w_bl_pct"][sl],
            "tsp_c": tr["tsp_c"][sl], "soc": tr["soc"][sl], "ambient_c": ambient_c}


def identification_logs(*, seed: int = 0, progress: bool = False) -> tuple[list[dict], list]:
    """Run the identification drives; returns (1 Hz logs, raw SimResults)."""
    logs, raw = [], []
    k = 0
    for legs in IDENT_LEGS:
        prof = city_profile(list(legs), name="ident")
        for amb in IDENT_AMBIENTS_C:
            for heating in (ExcitationHeating(seed + k), ConstantHeating()):
                k += 1
                res = simulate_profile(prof.t_s, prof.v_mps, ambient_c=amb, heating=heating,
                                       seed=seed + k, coolant0_c=float(70.0 + 5.0 * (k % 4)))
                logs.append(vehicle_log(res, amb))
                raw.append(res)
                if progress:
                    print(f"ident drive {k}: ambient {amb:+.0f} C, {getattr(heating, 'name', '')}")
    return logs, raw


def stopgap_hvac_models(raw: Sequence) -> HvacModels:
    """T_ain regression (the paper's form) and blower map from bench-measured flow, fitted by
    least squares. Stop-gap only: the lead's ``ecoheat sysid`` file is preferred."""
    X, y, w, m = [], [], [], []
    for res in raw:
        tr = res.trace
        sl = slice(0, None, LOG_STRIDE)
        tsp, tcl, tain = tr["tsp_c"][sl], tr["coolant_c"][sl], tr["t_ain_c"][sl]
        X.append(TainModel.features(tsp, tcl))
        y.append(tain)
        w.append(tr["w_bl_pct"][sl])
        m.append(tr["m_bl_kgps"][sl])
    th, *_ = np.linalg.lstsq(np.vstack(X), np.concatenate(y), rcond=None)
    resid = np.vstack(X) @ th - np.concatenate(y)
    w, m = np.concatenate(w), np.concatenate(m)
    knots = np.arange(10.0, 70.1, 10.0)
    flows = [float(np.mean(m[np.abs(w - kk) < 5.0])) if np.any(np.abs(w - kk) < 5.0) else np.nan
             for kk in knots]
    ok = np.isfinite(flows)
    flows = np.interp(knots, knots[ok], np.asarray(flows)[ok])
    flows = np.maximum.accumulate(flows + np.arange(len(flows)) * 1e-6)
    return HvacModels(tain=TainModel.from_coeffs(th, rmse_fit_c=float(np.sqrt(np.mean(resid ** 2)))),
                      blower=BlowerMap(w_bl_pct=tuple(knots), m_bl_kgps=tuple(float(f) for f in flows)),
                      source="stop-gap fit in identify/calibrate.py (ecoheat sysid file absent)")


def hvac_models_or_stopgap(*, progress: bool = False) -> HvacModels:
    """The identified models from ``ecoheat sysid``; a stop-gap fit if that file is absent."""
    try:
        return load_hvac_models()
    except ParamError:
        _, raw = identification_logs(progress=progress)
        return stopgap_hvac_models(raw)


def fit_coolant_model_from_sim(models: HvacModels | None = None, *, seed: int = 0,
                               progress: bool = False, save: bool = False) -> CoolantModel:
    """Identify the predictive model from identification-drive logs (1 Hz signals only)."""
    logs, raw = identification_logs(seed=seed, progress=progress)
    if models is None:
        try:
            models = load_hvac_models()
        except ParamError:
            models = stopgap_hvac_models(raw)
    cm = fit_coolant_model(logs, models.blower, source=f"identification drives seed {seed}: "
                           f"{len(IDENT_LEGS)} trips x {len(IDENT_AMBIENTS_C)} ambients x 2 HVAC")
    if save:
        save_coolant_model(cm)
    return cm


def e_dahe_mean_mj(profile, ambients: Sequence[float], make_heating: Callable[[], object], *,
                   seed: int = 0) -> float:
    """Mean E_DAHE over the trips (one per ambient and profile; ``profile``: one ``(t, v)``
    or a list of them)."""
    profiles = profile if isinstance(profile, list) else [profile]
    return float(np.mean([simulate_profile(t, v, ambient_c=a, heating=make_heating(),
                                           seed=seed).summary["e_dahe_mj"]
                          for t, v in profiles for a in ambients]))


def city_family_profiles(n: int = 3) -> list:
    """The first ``n`` trips of the city family, for the beta calibration (E_DAHE parity over
    the family's mean, the trips the paper's comparison targets)."""
    return [(p.t_s, p.v_mps) for p in (city_family(i) for i in range(n))]


def calibrate_beta(profile, *, profile_source: str = "given", ambients: Sequence[float] = CALIBRATION_AMBIENTS_C,
                   models: HvacModels | None = None, beta_high: float = BETA_HIGH_DEFAULT,
                   seed: int = 0, tol_pct: float = 0.1, max_iter: int = 25,
                   progress: bool = False, save: bool = False,
                   stop_bracket: tuple[float, float] = (0.02, 1.0 - 1e-6)) -> BetaTable:
    """Calibrate the table so that the eco MPC's mean E_DAHE over ``profile`` at ``ambients``
    equals constant heating's (the paper's parity). Stage 1: bisect the stop value on [0.02, 1]
    with ``beta_high`` fixed. If even a near-zero stop value gives too much heat (a trip with
    few stops), stage 2: bisect ``beta_high`` on (1, beta_high] with the default stop value 0.5.
    E_DAHE grows with both.

    ``beta_high`` is a design choice (how hard to pre-heat at speed), bounded by what the
    actuators can deliver (24 C / 70 % is about 1.6-1.7 x the baseline power). Raises ValueError
    if parity is not reachable with a stop value below 1 (the paper's shape then fails)."""
    src = profile_source
    models = models if models is not None else hvac_models_or_stopgap()
    target = e_dahe_mean_mj(profile, ambients, ConstantHeating, seed=seed)

    def gap(b_high: float, b_stop: float) -> float:
        tab = BetaTable.shaped(b_high, b_stop)
        e = e_dahe_mean_mj(profile, ambients, lambda: EcoHeatingMPC(models=models, beta=tab),
                           seed=seed)
        if progress:
            print(f"beta_high {b_high:.4f}, beta_stop {b_stop:.4f}: E_DAHE {e:.4f} MJ vs "
                  f"constant {target:.4f} MJ")
        return (e - target) / target * 100.0

    def bisect(f, lo, hi, g_lo):
        mid, g_mid = lo, g_lo
        for _ in range(max_iter):
            mid = 0.5 * (lo + hi)
            g_mid = f(mid)
            if abs(g_mid) <= tol_pct:
                break
            lo, hi = (mid, hi) if g_mid < 0 else (lo, mid)
        return mid, g_mid

    # stage 1: the stop value, beta_high fixed (trips with long stops); ``stop_bracket``
    # narrows the search where earlier runs bracketed the parity point
    lo, hi = stop_bracket
    g_lo = gap(beta_high, lo)
    if g_lo <= 0:
        g_hi = gap(beta_high, hi)
        if g_hi < 0:
            raise ValueError(f"beta calibration: parity not reachable (gap {g_hi:+.2f} % with "
                             f"beta_high {beta_high} and stop value 1)")
        b_stop, g_mid = bisect(lambda b: gap(beta_high, b), lo, hi, g_lo)
        b_high, which = beta_high, "beta at standstill (beta_high fixed)"
    else:
        # stage 2: too much heat even with a near-zero stop value (few stops, mostly driving):
        # calibrate beta_high in (1, beta_high] with the default stop value
        b_stop = BETA_STOP_DEFAULT
        g1 = gap(1.0 + 1e-6, b_stop)
        if g1 > 0:
            raise ValueError(f"beta calibration: parity not reachable (gap {g1:+.2f} % with "
                             f"beta_high 1 and stop value {b_stop})")
        b_high, g_mid = bisect(lambda b: gap(b, b_stop), 1.0 + 1e-6, beta_high, g1)
        which = f"beta at >= 20 mph (stop value fixed at {b_stop})"
    table = BetaTable.shaped(b_high, b_stop, calibration={
        "target": "mean E_DAHE of eco == constant heating over the corridor (paper's parity)",
        "calibrated_value": which, "beta_high": b_high, "beta_stop": b_stop,
        "profile": src, "ambients_c": list(ambients),
        "profile_s": [float(p[0][-1]) for p in (profile if isinstance(profile, list) else [profile])],
        "seed": seed,
        "e_dahe_constant_mj": target, "parity_gap_pct": g_mid, "hvac_models": models.source})
    table.check_paper_shape()
    if save:
        save_beta_table(table)
    return table


def calibrate_all(profile, *, profile_source: str, progress: bool = False,
                  save: bool = True) -> dict:
    """What ``ecoheat sysid --calibrate`` runs after the identification: identify the coolant
    model, then calibrate beta for E_DAHE parity on ``profile`` (the corridor eco-trajectory,
    ``experiments.trips.eco_trajectory_profile``, unextended), both saved as data when
    ``save``. Returns a summary."""
    models = load_hvac_models()
    cm = fit_coolant_model_from_sim(models, progress=progress, save=save)
    table = calibrate_beta(profile, profile_source=profile_source, models=models,
                           progress=progress, save=save)
    return {"coolant_model": {"engine_on_threshold_c": cm.engine_on_threshold_c,
                              "engine_off_threshold_c": cm.engine_off_threshold_c, **cm.fit},
            "beta_table": {"v_mph": list(table.v_mph), "beta": list(table.beta),
                           **table.calibration}}
