"""The paper's energy accounting (SAE 2021-01-0435, Eqs. 5-7), with the battery term at the
plant's own marginal rate.

``E_eq = integral(m_air / AFR * LHV) dt + E_batt * dSOC / eta_batt`` with ``AFR = lambda
AFR_stoich`` and ``dSOC = SOC(0) - SOC(t_f)``: a trip that ends with less charge is charged the
fuel it would take to put that energy back.

``eta_batt`` (J of battery energy per J of fuel, at the margin) is *identified from the plant*, not
estimated: the method of SAE J1711 and the EPA's SOC correction. The same trip is driven from
several start SOCs, and fuel is regressed on the net battery energy change (NEC); the slope is the
marginal fuel cost of battery energy, ``1 / eta_batt``. It is identified per plant variant and per
ambient (the engine forced on for heat charges at other operating points), by
``scripts/identify_battery_rate.py``, into ``params/battery_rate.json``; ``battery_rate``
interpolates it in ambient. A charge-sustaining trip (J1711: |NEC| within 1 % of the fuel energy)
barely depends on the rate; a trip from another start SOC depends on it exactly as the plant does.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

AFR_STOICH = 14.7
LHV_J_PER_KG = 43.0e6
E_BATT_J = 750.0 * 3600.0  # 0.75 kWh Li-ion pack of the Prius Four Touring
CP_AIR_J_PER_KGK = 1006.0  # specific heat of dry air near 0-40 C, J/(kg K)
J1711_BAND = 0.01  # SAE J1711: charge-sustaining when |NEC| <= 1 % of the fuel energy
ETA_BATT_RANGE = (0.2, 0.6)  # physical range of a fuel -> battery marginal rate (a rate file
#                              outside it is refused)
BATTERY_RATE_FILE = Path(__file__).resolve().parent / "params" / "battery_rate.json"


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


# -- the identified marginal rate ---------------------------------------------------------------
@dataclass(frozen=True)
class BatteryRate:
    """The identified rate of one plant variant: ``eta`` at each identified ambient (sorted), the
    SOC the supervisor converges to there (``soc_cs``), and how it was identified."""

    variant: str
    ambient_c: tuple[float, ...]
    eta: tuple[float, ...]
    soc_cs: tuple[float, ...]
    e_batt_j: float = E_BATT_J  # the pack energy its SOC refers to
    method: str = ""

    def eta_at(self, ambient_c: float) -> float:
        """Linear in ambient between identified points, held beyond them."""
        return float(np.interp(ambient_c, self.ambient_c, self.eta))

    def soc_cs_at(self, ambient_c: float) -> float:
        return float(np.interp(ambient_c, self.ambient_c, self.soc_cs))


class RateError(ValueError):
    """The battery-rate file is missing, malformed, or holds a value outside its physical range
    (the message names the file and the entry)."""


def parse_battery_rates(data, source: str) -> dict[str, BatteryRate]:
    """``{variant: BatteryRate}`` from the rate file's JSON, strictly (``RateError`` naming
    ``source`` and the entry)."""
    if not isinstance(data, dict) or not isinstance(data.get("variants"), dict):
        raise RateError(f"{source}: expected an object with 'variants'")
    lo, hi = ETA_BATT_RANGE
    out = {}
    for name, v in data["variants"].items():
        pts = v.get("points") if isinstance(v, dict) else None
        if not isinstance(pts, list) or not pts:
            raise RateError(f"{source}: variant {name!r}: expected a non-empty list 'points'")
        rows = []
        for i, p in enumerate(pts):
            where = f"{source}: variant {name!r} point {i}"
            try:
                a, eta, soc = (float(p[k]) for k in ("ambient_c", "eta_batt", "soc_cs"))
            except (KeyError, TypeError, ValueError):
                raise RateError(f"{where}: needs numbers ambient_c, eta_batt, soc_cs") from None
            if not all(map(math.isfinite, (a, eta, soc))):
                raise RateError(f"{where}: a value is not finite")
            if not lo <= eta <= hi:
                raise RateError(f"{where}: eta_batt {eta} outside the physical range {lo}-{hi}")
            if not 0.2 <= soc <= 0.9:
                raise RateError(f"{where}: soc_cs {soc} outside 0.2-0.9")
            rows.append((a, eta, soc))
        try:
            e_batt = float(v.get("e_batt_j", E_BATT_J))
        except (TypeError, ValueError):
            e_batt = math.nan
        if not (math.isfinite(e_batt) and 0.1e6 <= e_batt <= 400e6):
            raise RateError(f"{source}: variant {name!r}: e_batt_j must be a pack energy in J")
        rows.sort()
        if len({r[0] for r in rows}) != len(rows):
            raise RateError(f"{source}: variant {name!r}: an ambient is identified twice")
        out[name] = BatteryRate(name, tuple(r[0] for r in rows), tuple(r[1] for r in rows),
                                tuple(r[2] for r in rows), e_batt, str(data.get("method", "")))
    return out


@functools.lru_cache(maxsize=4)
def load_battery_rates(path: str | Path = BATTERY_RATE_FILE) -> dict[str, BatteryRate]:
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise RateError(f"{path}: battery rate not found (make it with "
                        "scripts/identify_battery_rate.py)") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise RateError(f"{path}: not valid JSON ({exc})") from None
    return parse_battery_rates(data, str(path))


def battery_rate(vehicle: str | None = None) -> BatteryRate:
    """The identified rate of a plant variant (``None``: the default plant, the paper's car)."""
    rates = load_battery_rates()
    name = vehicle or "default"
    if name not in rates:
        raise RateError(f"{BATTERY_RATE_FILE}: no identified rate for vehicle {name!r} "
                        f"(identified: {', '.join(sorted(rates))})")
    return rates[name]


def eta_batt(vehicle: str | None = None, ambient_c: float = 20.0) -> float:
    return battery_rate(vehicle).eta_at(ambient_c)


# -- accounting ---------------------------------------------------------------------------------
def e_eq_j(fuel_j: float, soc_start: float, soc_end: float, e_batt_j: float = E_BATT_J, *,
           eta: float) -> float:
    """SOC-corrected equivalent energy, J (``eta``: J of battery energy per J of fuel at the
    margin, ``eta_batt``)."""
    return fuel_j + e_batt_j * (soc_start - soc_end) / eta


def nec_j(soc_start: float, soc_end: float, e_batt_j: float = E_BATT_J) -> float:
    """Net battery energy change (J1711's NEC), J: > 0 when the trip ends with more charge."""
    return e_batt_j * (soc_end - soc_start)


def j1711(fuel_j: float, soc_start: float, soc_end: float, e_batt_j: float = E_BATT_J) -> dict:
    """J1711's charge-sustaining check of one test or trip: NEC as a % of the fuel energy, and
    whether it lies within the 1 % band (``flag`` names a test outside it; never corrected)."""
    nec = nec_j(soc_start, soc_end, e_batt_j)
    pct = 100.0 * nec / fuel_j if fuel_j > 0 else math.nan
    ok = bool(math.isfinite(pct) and abs(pct) <= 100.0 * J1711_BAND)
    return {"nec_mj": nec * 1e-6, "nec_pct_of_fuel": pct, "within_j1711": ok}


def kinetic_credit_j(mass_kg: float, v_end_mps: float, v_ref_mps: float, *, eta: float) -> float:
    """The fuel a car ending at ``v_end_mps`` would be credited against one ending at
    ``v_ref_mps``: the kinetic-energy difference at the plant's marginal rate (regenerated into
    the battery, or not bought from the engine: J of fuel per J of battery energy, 1/eta)."""
    return 0.5 * mass_kg * (v_end_mps ** 2 - v_ref_mps ** 2) / eta


def p_dahp_w(t_ain_c, ambient_c, m_bl_kgps):
    """Discharge air heating power in fresh-air mode, ``P_DAHP = c_p (T_ain - T_amb) m_bl``, W
    (positive = heating): the paper's measure of the heat delivered to the cabin, for the
    controllers (``heating/``) and the accounting alike. Floats give a float, arrays an array."""
    if isinstance(t_ain_c, (int, float)) and isinstance(m_bl_kgps, (int, float)):
        return CP_AIR_J_PER_KGK * (t_ain_c - ambient_c) * m_bl_kgps
    return CP_AIR_J_PER_KGK * (np.asarray(t_ain_c, float) - ambient_c) * np.asarray(m_bl_kgps, float)
