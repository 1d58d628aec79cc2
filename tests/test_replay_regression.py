"""Replay is the regression test: recorded reference runs (tests/replay_refs/, re-recorded on
purpose by scripts/update_replay_refs.py) go through today's stack headless, and its outputs and
trip summary must match the stored ones within explicit tolerances."""

import json
import math
from pathlib import Path

import pytest

from ecoheat_server.commands.replay import trip_summary
from ecoheat_server.runtime import replay_ticklog
from ecoheat_server.ticklog import read_ticklog

REFS = Path(__file__).resolve().parent / "replay_refs"
EXPECTED = json.loads((REFS / "expected.json").read_text())
OUTPUT_ABS_TOL = 1e-9  # outputs (advice, HVAC command) must be the recorded ones
SUMMARY_REL_TOL = 1e-6  # trip summary from the signals
IGNORED_SUMMARY_KEYS = ()  # none: every key is compared


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_reference_run_replays_to_its_stored_outputs(name):
    log = read_ticklog(REFS / f"{name}.jsonl")
    assert log.complete
    res = replay_ticklog(log)
    assert res.runtime.error is None
    assert res.ticks == len(log.ticks)
    assert res.max_diff <= OUTPUT_ABS_TOL, f"{name}: {res.where}"
    got = trip_summary(log, res)
    want = EXPECTED[name]["summary"]
    assert set(got) == set(want)
    for k, v in want.items():
        if k in IGNORED_SUMMARY_KEYS:
            continue
        if isinstance(v, float) and not (isinstance(got[k], float) and math.isnan(got[k]) and math.isnan(v)):
            assert got[k] == pytest.approx(v, rel=SUMMARY_REL_TOL, abs=1e-9), k
        else:
            assert got[k] == v or (v != v and got[k] != got[k]), k


def test_two_replays_are_identical():
    log = read_ticklog(REFS / "default_constant.jsonl")
    a, b = replay_ticklog(log), replay_ticklog(log)
    assert trip_summary(log, a) == trip_summary(log, b)
    assert a.max_diff == b.max_diff == 0.0
