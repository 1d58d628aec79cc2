"""The plant's coastdown, analysed as a coastdown test is (SAE J2263, cited from memory): the car
let roll in neutral from a high speed on a level road, the road load read from its deceleration,
F(v) = -m_eff dv/dt, and fitted with F = A + B v + C v^2. ``ecoheat validate`` compares the fit
with the EPA road-load curve of the label group's tested car (``road_load_check``)."""

from __future__ import annotations

import numpy as np

from ecoheat_core.units import MILE_M
from ecoheat_core.vehicle.params import VehicleParams
from ecoheat_core.vehicle.plant import Prius

LBF_N = 4.4482216152605  # newtons per pound-force
MPH_MPS = MILE_M / 3600.0  # metres per second per mile per hour


def curve_lbf_to_si(a_lbf: float, b_lbf_per_mph: float, c_lbf_per_mph2: float) -> tuple[float, float, float]:
    """An EPA road-load curve in the test car list's units (lbf, lbf/mph, lbf/mph^2) in SI (N,
    N/(m/s), N/(m/s)^2)."""
    return a_lbf * LBF_N, b_lbf_per_mph * LBF_N / MPH_MPS, c_lbf_per_mph2 * LBF_N / MPH_MPS ** 2


def simulate(params: VehicleParams, *, ambient_c: float, v0_mps: float = 70.0 * MPH_MPS,
             v_end_mps: float = 10.0 * MPH_MPS, dt_s: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """The plant let roll from ``v0_mps`` (warm, HVAC off) until it is slower than ``v_end_mps``:
    the times and speeds of its steps."""
    car = Prius(ambient_c=ambient_c, params=params)
    car.v_mps = float(v0_mps)
    t, v = [0.0], [car.v_mps]
    while car.v_mps > v_end_mps and car.t_s < 3600.0:
        car.step(dt_s, car.coast_accel_mps2(), None, row=False)
        t.append(car.t_s)
        v.append(car.v_mps)
    return np.asarray(t), np.asarray(v)


def fitted_curve(t_s: np.ndarray, v_mps: np.ndarray, m_eff_kg: float) -> tuple[float, float, float]:
    """A, B, C (SI) least-squares fitted to F = -m_eff dv/dt over a coastdown's speed trace
    (central differences)."""
    a = np.gradient(v_mps, t_s)
    f = -m_eff_kg * a
    x = np.vstack([np.ones_like(v_mps), v_mps, v_mps * v_mps]).T
    coef, *_ = np.linalg.lstsq(x[1:-1], f[1:-1], rcond=None)
    return float(coef[0]), float(coef[1]), float(coef[2])


def road_load_errors(params: VehicleParams, curve_si: tuple[float, float, float], *, ambient_c: float,
                     speeds_mph: tuple[float, ...] = (20.0, 40.0, 60.0)) -> dict:
    """The plant's coastdown from 70 mph against a road-load curve: the relative error of the
    fitted force at each speed."""
    t, v = simulate(params, ambient_c=ambient_c)
    m_eff = params.body.mass_kg * params.body.rotating_mass_factor
    fit = fitted_curve(t, v, m_eff)
    out = {}
    for mph in speeds_mph:
        s = mph * MPH_MPS
        ref = curve_si[0] + curve_si[1] * s + curve_si[2] * s * s
        got = fit[0] + fit[1] * s + fit[2] * s * s
        out[f"{mph:g}"] = {"plant_n": got, "epa_n": ref, "error": got / ref - 1.0}
    return {"speeds_mph": list(speeds_mph), "at": out, "coastdown_s": float(t[-1]),
            "fitted_si": list(fit), "max_abs_error": max(abs(x["error"]) for x in out.values())}
