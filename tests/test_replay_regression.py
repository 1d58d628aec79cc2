"""Replay is the regression test: recorded reference runs (tests/replay_refs/, re-recorded on
purpose by scripts/update_replay_refs.py) go through today's stack headless, and every output
(advice, HVAC command) must be the recorded one. The replayed trip summary is checked against a
second computation straight from the log's raw JSON lines (not the project's reader or meter)."""

import gzip
import json
from pathlib import Path

import pytest

from ecoheat_core.loop.run import replay_ticklog
from ecoheat_core.loop.ticklog import read_ticklog

REFS = Path(__file__).resolve().parent / "replay_refs"
EXPECTED = json.loads((REFS / "expected.json").read_text())
OUTPUT_ABS_TOL = 0.0  # outputs (advice, HVAC command) must be the recorded ones, exactly
LHV_J_PER_KG = 43.0e6  # gasoline lower heating value (the paper's E_eq, Eq. 5)
AFR_STOICH = 14.7


def _raw_ticks(path: Path) -> list[dict]:
    opener = gzip.open if path.read_bytes()[:2] == b"\x1f\x8b" else open
    with opener(path, "rt") as fh:
        return [r for r in map(json.loads, fh) if r.get("kind") == "tick"]


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_reference_run_replays_to_its_stored_outputs(name):
    log = read_ticklog(REFS / EXPECTED[name]["file"])
    assert log.complete
    res = replay_ticklog(log)
    assert res.runtime.error is None
    assert res.ticks == len(log.ticks)
    assert res.max_diff <= OUTPUT_ABS_TOL, f"{name}: {res.where}"


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_replayed_fuel_matches_the_raw_signals(name):
    """Fuel from MAF and lambda, summed over the recorded ticks by hand (each tick's signals
    describe the step that just ended, so the first tick carries no fuel)."""
    path = REFS / EXPECTED[name]["file"]
    res = replay_ticklog(read_ticklog(path))
    ticks = _raw_ticks(path)
    dt = 1.0 / 10.0
    fuel_g = sum(t["input"]["vehicle"]["maf_gps"] / (t["input"]["vehicle"]["lambda_ratio"] * AFR_STOICH)
                 for t in ticks[1:]) * dt
    assert res.summary["fuel_g"] == pytest.approx(fuel_g, rel=1e-9)
    assert res.summary["fuel_mj"] == pytest.approx(fuel_g * 1e-3 * LHV_J_PER_KG * 1e-6, rel=1e-9)
    x = [t["input"]["vehicle"]["position_m"] for t in ticks]
    assert res.summary["distance_m"] == pytest.approx(x[-1] - x[0], abs=1e-9)


def test_a_changed_output_is_detected(tmp_path):
    """The comparison can fail: one recorded blower command nudged by 0.1 % is found at its tick."""
    src = REFS / EXPECTED["default_constant"]["file"]
    lines = gzip.open(src, "rt").read().splitlines() if src.suffix == ".gz" else src.read_text().splitlines()
    k = 57
    rec = json.loads(lines[1 + k])
    rec["output"]["hvac"]["w_bl_pct"] += 0.1
    lines[1 + k] = json.dumps(rec, separators=(",", ":"))
    bad = tmp_path / "bad.jsonl"
    bad.write_text("\n".join(lines) + "\n")
    res = replay_ticklog(read_ticklog(bad))
    assert res.max_diff == pytest.approx(0.1, rel=1e-6)
    assert res.where.startswith(f"tick {k}:") and "w_bl_pct" in res.where
