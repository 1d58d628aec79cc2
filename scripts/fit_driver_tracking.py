#!/usr/bin/env python3
"""Re-fit the advice-following driver's wander to the paper's tracking table, as it was fitted.

The paper's table (mean absolute / std of the speed error, mph: following the eco trajectory
1.1-1.4 / 1.9-2.2, the normal one 1.5-1.9 / 2.4-3.3) is for one person following the recorded
eco and normal profiles, the paper's protocol. This script drives the 1 s speed traces of an
eco-driving experiment's eco and normal trips (its ``--out DIR``: the rows and payloads the
sweep wrote) again through the loop, as the grid's ``eco_followed`` / ``normal_followed``
tasks do (each seeded like its pair), for each wander given, and prints the four figures beside
the paper's ranges and how far outside them they are in all.

    .venv/bin/ecoheat experiment eco-driving --out DIR -q
    .venv/bin/python scripts/fit_driver_tracking.py DIR [--wander 0.9,1.0,1.1,1.25]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

PAPER = {"eco": ((1.1, 1.4), (1.9, 2.2)), "normal": ((1.5, 1.9), (2.4, 3.3))}


def _traces(out_dir: Path) -> list[tuple[str, int, list, list]]:
    """The eco and normal trips' 1 s traces, by the sweep's own readers of its output."""
    from ecoheat_core.sweep.run import read_rows
    from ecoheat_core.sweep.tasks import load_payload

    out = []
    for r in sorted(read_rows(out_dir), key=lambda r: r["key"]):
        p = load_payload(out_dir, r["key"]) if r.get("driving") in PAPER else None
        if p and "t_s" in p:
            out.append((r["driving"], int(r["seed"]), p["t_s"], p["v_mps"]))
    return out


def _follow(job) -> tuple[str, float, float]:
    wander, (driving, seed, t, v) = job
    import ecoheat_core.vehicle.driver as drv
    from ecoheat_core.loop.run import simulate_profile

    drv.DRIVER_PRESETS["advice"] = dataclasses.replace(drv.ADVICE, wander_std_mps=wander)
    s = simulate_profile(t, v, ambient_c=20.0, seed=seed).summary
    return driving, s["speed_error_mean_abs_mph"], s["speed_error_std_mph"]


def _outside(x: float, lo: float, hi: float) -> float:
    return max(lo - x, 0.0, x - hi)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir", type=Path, help="an `experiment eco-driving --out` directory")
    ap.add_argument("--wander", default="0.9,1.0,1.1,1.25", help="wander std values (m/s)")
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    traces = _traces(a.out_dir)
    if not traces:
        print(f"no eco / normal trip traces under {a.out_dir}", file=sys.stderr)
        return 2
    print("wander   eco mean abs / std   normal mean abs / std   outside the paper's ranges (mph)")
    with ProcessPoolExecutor(a.workers, mp_context=get_context("spawn")) as ex:
        for w in (float(x) for x in a.wander.split(",")):
            res = list(ex.map(_follow, [(w, tr) for tr in traces]))
            fig, off = {}, 0.0
            for d, ((m_lo, m_hi), (s_lo, s_hi)) in PAPER.items():
                m = float(np.mean([r[1] for r in res if r[0] == d]))
                s = float(np.mean([r[2] for r in res if r[0] == d]))
                fig[d] = (m, s)
                off += _outside(m, m_lo, m_hi) + _outside(s, s_lo, s_hi)
            print(f"{w:6.2f}   {fig['eco'][0]:.2f} / {fig['eco'][1]:.2f}          "
                  f"{fig['normal'][0]:.2f} / {fig['normal'][1]:.2f}             {off:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
