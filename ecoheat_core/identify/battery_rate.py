"""Identify the plant's marginal fuel cost of battery energy (SAE J1711's SOC correction).

For one plant variant and one ambient, the built-in city trip (``profiles.BUILTIN_PROFILES``,
constant heating, the advice-following driver) is driven from several start SOCs. Each trip's
fuel energy ``F`` and net battery energy change ``NEC = E_batt (SOC_end - SOC_start)`` are
regressed, ``F = F_0 + NEC / eta``: the slope is the fuel the plant spends per J of charge it
stores, at the margin, under that trip's conditions (the engine forced on for heat included).
``eta`` is what E_eq credits a trip's SOC change with (``energy.e_eq_j``). ``soc_cs``, the start
SOC whose NEC is zero (a second regression, NEC on the start SOC), is where the supervisor holds
the charge on that trip: the experiments start there.

Written by ``scripts/identify_battery_rate.py --out FILE`` (the package's file is
``params/battery_rate.json``); nothing writes into the package by default.
"""

from __future__ import annotations

import math

import numpy as np

from ecoheat_core import energy
from ecoheat_core.loop.run import profile_params, run_trip
from ecoheat_core.profiles import BUILTIN_PROFILES
from ecoheat_core.vehicle.params import load_vehicle_params, load_vehicle_variant

SOC_STARTS = (0.50, 0.55, 0.60, 0.65, 0.70)
AMBIENTS_C = (-11.0, -8.0, 7.0, 20.0, 24.0)  # the paper's cases, the eco-driving runs, the EPA
VARIANTS = (None, "prius2017_dyno", "prius2016_two_nimh")  # the paper's car (default; on the
# dynamometer of the EPA tests), the EPA-tested NiMH car (a cross-check)


def city_trips(vehicle: str | None, ambient_c: float, soc_starts=SOC_STARTS) -> list[dict]:
    """The built-in city trip from each start SOC: fuel (J), NEC (J), start and end SOC."""
    vp = load_vehicle_variant(vehicle) if vehicle else load_vehicle_params()
    e_batt_j = battery_capacity_j(vp)
    prof = BUILTIN_PROFILES["city"][0]()
    out = []
    for soc in soc_starts:
        rp = profile_params(prof.t_s, prof.v_mps, ambient_c=ambient_c, label="city",
                            soc0=float(soc), vehicle=vehicle)
        s = run_trip(rp, eta=math.nan).summary
        out.append({"soc_start": float(s["soc_start"]), "soc_end": float(s["soc_end"]),
                    "fuel_j": float(s["fuel_mj"]) * 1e6,
                    "nec_j": energy.nec_j(s["soc_start"], s["soc_end"], e_batt_j)})
    return out


def battery_capacity_j(vp) -> float:
    """The pack's energy the SOC refers to, J (the plant's own parameter)."""
    return float(vp.powertrain.battery_capacity_wh) * 3600.0


def fit(trips: list[dict]) -> dict:
    """``eta`` = 1 / slope of fuel on NEC (least squares), ``soc_cs`` = the start SOC of zero NEC,
    and the fit's quality (R^2, the largest residual as a % of the mean fuel)."""
    f = np.array([t["fuel_j"] for t in trips])
    n = np.array([t["nec_j"] for t in trips])
    s0 = np.array([t["soc_start"] for t in trips])
    slope, icpt = np.polyfit(n, f, 1)
    res = f - (icpt + slope * n)
    r2 = 1.0 - float(np.sum(res ** 2) / np.sum((f - f.mean()) ** 2))
    b, a = np.polyfit(s0, n, 1)  # NEC = a + b SOC_start
    return {"eta_batt": float(1.0 / slope), "soc_cs": float(-a / b), "r2": r2,
            "max_residual_pct": float(100.0 * np.max(np.abs(res)) / f.mean()),
            "trips": [{k: round(v, 6) if k.startswith("soc") else round(v, 1)
                       for k, v in t.items()} for t in trips]}


def identify(variants=VARIANTS, ambients_c=AMBIENTS_C, progress=None) -> dict:
    """The rate file's content (``energy.parse_battery_rates`` reads it back)."""
    out = {"method": "SAE J1711 SOC correction: the built-in city trip (constant heating) from "
                     f"start SOC {', '.join(f'{s:.2f}' for s in SOC_STARTS)}; fuel energy "
                     "regressed on the net battery energy change, eta_batt = 1 / slope; soc_cs = "
                     "the start SOC of zero net change (ecoheat_core.identify.battery_rate)",
           "variants": {}}
    for v in variants:
        vp = load_vehicle_variant(v) if v else load_vehicle_params()
        pts = []
        for a in ambients_c:
            r = fit(city_trips(v, a))
            pts.append({"ambient_c": a, **r})
            if progress:
                progress(f"{v or 'default'} {a:+g} C: eta_batt {r['eta_batt']:.4f}, soc_cs "
                         f"{r['soc_cs']:.4f}, R^2 {r['r2']:.5f}")
        out["variants"][v or "default"] = {"e_batt_j": battery_capacity_j(vp), "points": pts}
    energy.parse_battery_rates(out, "identified")  # refuse a rate outside its physical range
    return out
