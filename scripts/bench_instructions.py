"""Machine-independent figures of the plant's 600 s trip: instructions counted by valgrind's
callgrind (deterministic), not wall time (which on a shared virtual machine varies by 2x from one
minute to the next). Each workload runs once in a fresh interpreter, and the same interpreter's
start-up and imports (run with zero trips) are subtracted.

    python scripts/bench_instructions.py                       # this checkout
    python scripts/bench_instructions.py --baseline 519785d --baseline-wall-s 0.10

Workloads (those of ``ecoheat bench --only plant``): ``plant`` (the plant alone on the trip's
recorded inputs), ``plant_driver_controller`` (the driver model and the heating controller
computing them), ``shared_loop`` (``simulate_profile`` through the product's loop). A baseline
revision is checked out in a temporary git worktree and runs its own ``simulate_profile`` (the
bare loop before the shared loop existed, ``ecoheat_core.sim``); with ``--baseline-wall-s`` (the
wall time measured on that revision when a target was set) each workload's count is also given as
the wall time it would have taken on that machine, at the baseline's instructions per second.
Needs valgrind (Debian: ``apt-get install valgrind``); ~1 min per workload.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# one workload, run N times (N = 0 measures start-up and imports only)
WORKER = r"""
import sys
n, what = int(sys.argv[1]), sys.argv[2]
import numpy as np
t = np.arange(0.0, 601.0, 1.0)
v = 13.0 + 4.0 * np.sin(2 * np.pi * t / 120.0)
v[:5] = np.linspace(0, v[5], 5)
if what == "baseline":
    try:
        from ecoheat_core.loop.run import simulate_profile
    except ImportError:
        from ecoheat_core.sim import simulate_profile
    from ecoheat_core.heating.constant import ConstantHeating
    run = lambda: simulate_profile(t, v, ambient_c=-8.0, heating=ConstantHeating(), seed=0)
else:
    from ecoheat_server.commands.bench import _bare_trip
    from ecoheat_core.loop.run import simulate_profile
    from ecoheat_core.vehicle.plant import Prius
    inputs = []
    _bare_trip(t, v, inputs)  # recorded before the count starts for every n, so it cancels
    def plant():
        car = Prius(ambient_c=-8.0)
        for a, cmd in inputs:
            car.step(0.1, a, cmd, row=False)
    run = {"plant": plant, "plant_driver_controller": lambda: _bare_trip(t, v),
           "shared_loop": lambda: simulate_profile(t, v, ambient_c=-8.0, heating="constant", seed=0)}[what]
for _ in range(n):
    run()
"""

WORKLOADS = ("plant", "plant_driver_controller", "shared_loop")


def instructions(tree: Path, what: str, n: int) -> int:
    """Instructions executed by ``n`` runs of workload ``what`` in source tree ``tree``."""
    env = dict(os.environ, PYTHONPATH=f"{tree}{os.pathsep}{tree / 'server'}", PYTHONHASHSEED="0")
    with tempfile.NamedTemporaryFile("w", suffix=".py", delete=False) as f:
        f.write(WORKER)
    try:
        out = subprocess.run(["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null",
                              sys.executable, f.name, str(n), what],
                             cwd=tree, env=env, capture_output=True, text=True, check=False)
    finally:
        os.unlink(f.name)
    m = re.search(r"Collected\s*:\s*(\d+)", out.stderr)
    if out.returncode != 0 or m is None:
        raise RuntimeError(f"{what} in {tree}: valgrind exit {out.returncode}\n{out.stderr[-2000:]}")
    return int(m.group(1))


def count(tree: Path, what: str) -> int:
    """Instructions of one trip (one run minus the start-up-only run)."""
    return instructions(tree, what, 1) - instructions(tree, what, 0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--baseline", metavar="REV", help="a git revision to compare with")
    ap.add_argument("--baseline-wall-s", type=float, metavar="S",
                    help="the wall time measured on the baseline revision (for the equivalents)")
    ap.add_argument("--only", metavar="W,...", help="workloads, of " + ",".join(WORKLOADS))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if shutil.which("valgrind") is None:
        print("valgrind not found (Debian: apt-get install valgrind)", file=sys.stderr)
        return 2
    todo = args.only.split(",") if args.only else list(WORKLOADS)
    bad = sorted(set(todo) - set(WORKLOADS))
    if bad:
        print(f"--only: unknown workload(s) {', '.join(bad)} (of {', '.join(WORKLOADS)})", file=sys.stderr)
        return 2
    res: dict = {"workloads_minstr": {w: round(count(ROOT, w) / 1e6, 1) for w in todo}}
    if args.baseline:
        with tempfile.TemporaryDirectory() as d:
            wt = Path(d) / "baseline"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(wt), args.baseline],
                           check=True)
            try:
                base = count(wt, "baseline") / 1e6
            finally:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt)], check=False)
        res["baseline"] = {"rev": args.baseline, "minstr": round(base, 1)}
        res["ratio_to_baseline"] = {w: round(m / base, 3) for w, m in res["workloads_minstr"].items()}
        if args.baseline_wall_s:
            res["equivalent_wall_s"] = {w: round(r * args.baseline_wall_s, 3)
                                        for w, r in res["ratio_to_baseline"].items()}
    if args.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
