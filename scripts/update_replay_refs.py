#!/usr/bin/env python3
"""Re-record the replay regression references in tests/replay_refs/ ON PURPOSE.

Run this only when a change of the stack's behaviour is intended (planner, MPC, stack logic),
then review `git diff tests/replay_refs/expected.json` and commit the new references with the
change that explains them. The test (tests/test_replay_regression.py) replays every reference
log through the current stack and compares against these files under explicit tolerances.

    .venv/bin/python scripts/update_replay_refs.py [NAME ...]   # default: all of them
"""

import dataclasses
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "server")]

from ecoheat_core.loop.params import RunParams  # noqa: E402
from ecoheat_core.loop.run import replay_ticklog, run_trip  # noqa: E402
from ecoheat_core.loop.ticklog import read_ticklog  # noqa: E402

REFS_DIR = ROOT / "tests" / "replay_refs"
# name -> (run parameters, simulated seconds)
REFERENCES = {
    "default_constant": (RunParams(mode="sim", scenario="default", heating="constant", ambient_c=-8.0, seed=0), 30.0),
    "default_eco": (RunParams(mode="sim", scenario="default", heating="eco", ambient_c=-8.0, seed=1), 30.0),
    "corridor_ead": (RunParams(mode="sim", scenario="corridor", driving="eco", heating="constant", ambient_c=-5.0,
                               seed=0), 12.0),
}


def record(name: str, params: RunParams, seconds: float) -> dict:
    """One reference trip through the loop, cut after ``seconds``; checked to replay exactly."""
    log = REFS_DIR / f"{name}.jsonl.gz"
    for old in REFS_DIR.glob(f"{name}.jsonl*"):
        old.unlink()
    trip = run_trip(params, log_path=log, end_s=seconds)
    res = replay_ticklog(read_ticklog(log))
    if res.max_diff != 0.0:
        raise SystemExit(f"{name}: not deterministic ({res.max_diff} at {res.where})")
    return {"file": log.name, "e_eq_mj": trip.summary["e_eq_mj"]}


def main(names: list[str]) -> int:
    """Re-record ``names`` (default: every reference); the others and their expected entries
    are kept as they are (an old reference is also the fixture of an old header's format,
    tests/test_cli_config.py)."""
    REFS_DIR.mkdir(parents=True, exist_ok=True)
    unknown = set(names) - set(REFERENCES)
    if unknown:
        raise SystemExit(f"unknown reference(s) {sorted(unknown)}; known: {', '.join(REFERENCES)}")
    exp_file = REFS_DIR / "expected.json"
    expected = json.loads(exp_file.read_text()) if names and exp_file.exists() else {}
    for name, (params, seconds) in REFERENCES.items():
        if names and name not in names:
            continue
        try:
            expected[name] = {"params": dataclasses.asdict(params), **record(name, params, seconds)}
        except Exception as exc:  # e.g. a part not in this build
            print(f"{name}: skipped ({exc})", file=sys.stderr)
            continue
        print(f"{name}: {expected[name]['e_eq_mj']:.4f} MJ over {seconds:.0f} s")
    (REFS_DIR / "expected.json").write_text(json.dumps(expected, indent=2, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
