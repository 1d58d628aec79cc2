"""``ecoheat bench``: performance figures per component (a benchmark, not a test)."""

from __future__ import annotations

import argparse
import importlib
import json
import resource
import sys
import time

# (section, module, function): each returns a dict of figures. Later components add a line here.
SECTIONS = (
    ("plant", "ecoheat_server.commands.bench", "bench_plant"),
    ("planner", "ecoheat_core.experiments.eco_driving", "bench"),
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="print performance figures of each component")
    p.add_argument("--json", action="store_true")
    p.add_argument("--only", help="comma-separated sections")
    p.set_defaults(func=run)


def bench_plant(repeats: int = 3) -> dict:
    from ecoheat_core.heating.constant import ConstantHeating
    from ecoheat_core.sim import simulate_profile
    import numpy as np

    t = np.arange(0.0, 601.0, 1.0)
    v = 13.0 + 4.0 * np.sin(2 * np.pi * t / 120.0)
    v[:5] = np.linspace(0, v[5], 5)
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        simulate_profile(t, v, ambient_c=-8.0, heating=ConstantHeating(), seed=0)
        walls.append(time.perf_counter() - t0)
    rss_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"trip_600s_wall_s": round(min(walls), 4), "trip_600s_wall_s_median": round(sorted(walls)[len(walls) // 2], 4),
            "steps": 6000, "peak_rss_mb": round(rss_kb / 1024.0, 1)}


def run(args: argparse.Namespace) -> int:
    wanted = set(args.only.split(",")) if args.only else None
    out = {}
    for name, mod, fn in SECTIONS:
        if wanted and name not in wanted:
            continue
        out[name] = getattr(importlib.import_module(mod), fn)()
        if not args.json:
            print(f"{name}: " + ", ".join(f"{k}={v}" for k, v in out[name].items()), flush=True)
    if args.json:
        json.dump(out, sys.stdout)
        print()
    return 0
