#!/usr/bin/env python3
"""Identify the EAD planner's energy estimate of cruising on the car and print it
(``ecoheat_core.identify.planner_energy`` says how; the planner's defaults are these figures).

    .venv/bin/python scripts/identify_planner_energy.py [--seeds 3]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ecoheat_core.identify.planner_energy import identify  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3, help="driver seeds averaged per speed")
    f = identify(seeds=ap.parse_args().seeds)
    print("v (m/s)   E_eq per metre (J/m)   fit (J/m)")
    worst = 0.0
    for v, e in zip(f.speeds_mps, f.measured_jpm):
        worst = max(worst, abs(f.jpm(v) - e) / e)
        print(f"{v:7.1f}   {e:10.0f}             {f.jpm(v):7.0f}")
    print(f"standing: {f.time_w:.0f} W (EadParams.time_w)")
    print(f"fit: energy_c0_jpm = {f.energy_c0_jpm:.0f}, energy_c2_jpm = {f.energy_c2_jpm:.3f} "
          f"(J/m per (m/s)^2), with time_w / v; worst misfit {100 * worst:.1f} %")
    print(f"a stop costs {f.stop_cost_ratio:.2f} x its kinetic energy: regen_credit = "
          f"accel_cost - that = {f.regen_credit:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
