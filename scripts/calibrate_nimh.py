#!/usr/bin/env python3
"""Sensitivity of the NiMH cross-check (``validate.NIMH_CAR``: the paper's car with the tested
car's NiMH pack) to the pack's charge efficiency - never a saving, and no longer a calibration:
the value in use is taken from a published range (params/prius2016_two_nimh.toml; before issue 27
it was this sweep's floor, fitted to the warm FTP).

The pack's charge (coulombic) efficiency is not published for it; this script sweeps it, runs
``validate.epa_tests`` on the NiMH variant at each value and prints the four EPA figures, marking
the value whose warm FTP is nearest the car's. What it is *not* fitted to,
and so checks it: the HWFET (the pack's share of the highway's fuel is a third of the city's) and
the cold FTP / cold-warm ratio (docs/calibration.md, "How the targets came to be met").

    .venv/bin/python scripts/calibrate_nimh.py [--jobs 2]
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path[:0] = [str(Path(__file__).resolve().parents[1])]

CHARGE_EFFICIENCY = (1.0, 0.95, 0.92, 0.90, 0.88, 0.85)


def figures(eta: float) -> dict:
    from ecoheat_core.experiments import validate as V

    fig = V.epa_tests(vehicle_overrides={"powertrain": {"battery_charge_efficiency": eta}}, variant=V.NIMH_CAR)
    return {"eta": eta, **{k: fig[k] for k in ("ftp_mpg", "hwfet_mpg", "cold_ftp_mpg", "cold_warm_fuel_ratio")},
            "met": fig["targets_met"]}


def main() -> int:
    from ecoheat_core.experiments import validate as V

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    with ProcessPoolExecutor(args.jobs) as ex:
        rows = list(ex.map(figures, CHARGE_EFFICIENCY))
    best = min(rows, key=lambda r: abs(r["ftp_mpg"] - V.EPA_FTP_MPG))
    print(f"car: FTP {V.EPA_FTP_MPG} HWFET {V.EPA_HWFET_MPG} cold {V.EPA_COLD_FTP_MPG} "
          f"ratio {V.EPA_COLD_WARM_FUEL_RATIO:.2f}")
    for r in rows:
        print(f"{'nearest' if r is best else '       '}  charge efficiency {r['eta']:.2f}: FTP {r['ftp_mpg']:.1f} "
              f"HWFET {r['hwfet_mpg']:.1f} cold {r['cold_ftp_mpg']:.1f} ratio {r['cold_warm_fuel_ratio']:.3f}  "
              "missed: " + (",".join(k for k, v in r["met"].items() if not v) or "none"), flush=True)
    print(f"in use: {V.tested_car(variant=V.NIMH_CAR).powertrain.battery_charge_efficiency:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
