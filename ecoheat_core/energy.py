"""The paper's energy accounting (SAE 2021-01-0435, Eqs. 5-7).

``E_eq = integral(m_air / AFR * LHV) dt + E_batt * dSOC / eta_sys`` with ``AFR = lambda AFR_stoich``
and ``dSOC = SOC(0) - SOC(t_f)``: a trip that ends with less charge is charged the fuel it would
take to put that energy back. ``eta_sys`` (fuel -> battery energy) = engine at its city operating
points (~0.36) x MG1 and inverter (0.90) x battery charging (0.93) ~= 0.30.
"""

from __future__ import annotations

import numpy as np

from ecoheat_core.heating.dahp import CP_AIR_J_PER_KGK

AFR_STOICH = 14.7
LHV_J_PER_KG = 43.0e6
ETA_SYS = 0.30
E_BATT_J = 750.0 * 3600.0  # 0.75 kWh Li-ion pack of the Prius Four Touring


def fuel_rate_gps(maf_gps: np.ndarray, lambda_ratio: np.ndarray, afr_stoich: float = AFR_STOICH) -> np.ndarray:
    """Fuel mass flow from the MAF sensor and the measured lambda, g/s (a float for floats: the
    trip meter's per-tick path; the same IEEE arithmetic as the array path)."""
    if type(maf_gps) is float and type(lambda_ratio) is float:
        return maf_gps / (lambda_ratio * afr_stoich)
    return np.asarray(maf_gps, float) / (np.asarray(lambda_ratio, float) * afr_stoich)


def integrate(t_s: np.ndarray, y: np.ndarray) -> float:
    """Trapezoidal integral of samples ``y`` over times ``t_s``."""
    t = np.asarray(t_s, float)
    y = np.asarray(y, float)
    if t.size < 2:
        return 0.0
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def integrate_steps(dt_s: float, y: np.ndarray) -> float:
    """Integral of per-step rates held over each step (the plant's own convention)."""
    return float(np.sum(np.asarray(y, float)) * dt_s)


def e_eq_j(fuel_j: float, soc_start: float, soc_end: float, e_batt_j: float = E_BATT_J,
           eta_sys: float = ETA_SYS) -> float:
    """SOC-corrected equivalent energy, J."""
    return fuel_j + e_batt_j * (soc_start - soc_end) / eta_sys


def p_dahp_w(t_ain_c: np.ndarray, ambient_c: float | np.ndarray, m_bl_kgps: np.ndarray) -> np.ndarray:
    """Discharge air heating power, fresh-air mode, W."""
    return CP_AIR_J_PER_KGK * (np.asarray(t_ain_c, float) - ambient_c) * np.asarray(m_bl_kgps, float)
