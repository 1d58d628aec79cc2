"""Tick log: exact round trip of the boundary records; missing / truncated / corrupt logs are
reported clearly and the ticks before the fault are kept."""

from __future__ import annotations

import json
import math

import pytest

from ecoheat_core.types import (GreenWindow, HvacCommand, IntersectionPlan, SignalPlan, SpeedPreview,
                                TickInput, TickOutput)
from ecoheat_core.loop.ticklog import TickLogError, TickLogWriter, max_abs_diff, read_ticklog, to_jsonable
from tests.factories import spat, v2i_frame, vehicle_state


def record(k: int) -> tuple[TickInput, TickOutput]:
    t = 0.1 * k
    v = vehicle_state(t, speed_mps=3.0 + k, engine_speed_rpm=0.0, engine_on=k % 2 == 0,
                      maf_gps=math.nan if k == 2 else 2.5, coolant_c=70.0, cabin_c=15.0,
                      t_ain_c=30.0, ambient_c=-8.0, soc=0.55, position_m=1.5 * k)
    sig = spat(t, SignalPlan(cycle_s=90.0, green_s=40.0, yellow_s=4.0, offset_s=3.0), state="red",
               time_to_change_s=12.5)
    inp = TickInput(t_s=t, vehicle=v, v2i=v2i_frame(t, [sig]))
    win = GreenWindow(intersection_id="I1", position_m=300.0, start_s=20.0, end_s=50.0)
    prev = SpeedPreview(t0_s=t, dt_s=1.0, v_mps=(1.0, 2.0, 3.0), strategy="slow_down",
                        intersections=(IntersectionPlan(intersection_id="I1", position_m=300.0,
                                                        strategy="slow_down", window=win),))
    out = TickOutput(t_s=t, preview=prev, hvac=HvacCommand(t_s=t, tsp_c=21.0, w_bl_pct=35.0,
                                                          mode="eco"),
                     diagnostics={"replanned": True, "reasons": []})
    return inp, out


def write(path, n=5, close=True):
    w = TickLogWriter(path, mode="sim", tick_hz=10.0, params={"seed": 3})
    for k in range(n):
        w.tick(k, *record(k), extra={"fuel_energy_j": 10.0 * k})
    if close:
        w.close()
    else:
        w._f.close()
    return path


def test_round_trip_is_exact(tmp_path):
    log = read_ticklog(write(tmp_path / "a.jsonl"))
    assert log.complete and log.error is None
    assert log.header["mode"] == "sim" and log.header["params"] == {"seed": 3}
    assert len(log.ticks) == 5
    for k, rec in enumerate(log.ticks):
        inp, out = record(k)
        assert max_abs_diff(to_jsonable(rec.input), to_jsonable(inp)) == (0.0, "")
        assert rec.output.preview == out.preview and rec.output.hvac == out.hvac
        assert rec.input.v2i == inp.v2i
        assert rec.extra == {"fuel_energy_j": 10.0 * k}
    assert math.isnan(log.ticks[2].input.vehicle.maf_gps)  # NaN inputs are recorded as such


def test_missing_empty_and_foreign_files_are_refused(tmp_path):
    with pytest.raises(TickLogError, match="not found"):
        read_ticklog(tmp_path / "nope.jsonl")
    (tmp_path / "empty").write_text("")
    with pytest.raises(TickLogError, match="empty"):
        read_ticklog(tmp_path / "empty")
    (tmp_path / "csv").write_text("t,v\n0,1\n")
    with pytest.raises(TickLogError, match="not JSON"):
        read_ticklog(tmp_path / "csv")
    (tmp_path / "other").write_text('{"kind": "header", "format": "something"}\n')
    with pytest.raises(TickLogError, match="header"):
        read_ticklog(tmp_path / "other")


def test_killed_run_without_end_record_is_truncated_but_kept(tmp_path):
    log = read_ticklog(write(tmp_path / "a.jsonl", n=4, close=False))
    assert not log.complete and "truncated" in log.error and len(log.ticks) == 4


def test_half_written_last_line_is_truncated(tmp_path):
    p = write(tmp_path / "a.jsonl", n=4, close=False)
    text = p.read_text()
    p.write_text(text[: len(text) - 40])  # cut inside the last tick record
    log = read_ticklog(p)
    assert "truncated" in log.error and "line 5" in log.error and len(log.ticks) == 3


@pytest.mark.parametrize("mutate, word", [
    (lambda r: "{not json", "not JSON"),
    (lambda r: json.dumps({**r, "kind": "tock"}), "unknown record kind"),
    (lambda r: json.dumps({**r, "input": {**r["input"], "bogus": 1}}), "unknown field 'bogus'"),
    (lambda r: json.dumps({**r, "output": {**r["output"], "hvac": {**r["output"]["hvac"],
                                                                 "tsp_c": "warm"}}}),
     "output.hvac.tsp_c"),
    (lambda r: json.dumps({**r, "input": {k: v for k, v in r["input"].items() if k != "vehicle"}}),
     "missing field 'vehicle'"),
])
def test_corrupt_line_in_the_middle_is_named_and_earlier_ticks_kept(tmp_path, mutate, word):
    p = write(tmp_path / "a.jsonl", n=5)
    lines = p.read_text().splitlines()
    lines[3] = mutate(json.loads(lines[3]))  # line 4 = tick k=2
    p.write_text("\n".join(lines) + "\n")
    log = read_ticklog(p)
    assert "corrupt" in log.error and "line 4" in log.error and word in log.error
    assert len(log.ticks) == 2


@pytest.mark.parametrize("bad", ["x", True, None, [1.0]])
def test_a_preview_array_takes_numbers_only_and_names_the_bad_element(bad):
    from ecoheat_core.loop.ticklog import from_jsonable
    from ecoheat_core.types import SpeedPreview

    ok = from_jsonable(SpeedPreview, {"t0_s": 0.0, "dt_s": 1.0, "v_mps": [1.5, 2, 3.0]})
    assert ok.v_mps == (1.5, 2.0, 3.0) and all(type(x) is float for x in ok.v_mps)
    with pytest.raises(TickLogError, match=r"SpeedPreview\.v_mps\[1\]: expected a number"):
        from_jsonable(SpeedPreview, {"t0_s": 0.0, "dt_s": 1.0, "v_mps": [1.5, bad, 3.0]})


def test_max_abs_diff_of_equal_and_nan_trees():
    a = {"x": [1.0, float("nan"), 2.0], "y": {"z": 3}}
    b = {"x": [1.0, float("nan"), 2.0], "y": {"z": 3}}
    assert max_abs_diff(a, b) == (0.0, "")
    b["x"][2] = 2.5
    assert max_abs_diff(a, b) == (0.5, "x[2]")
    assert max_abs_diff({"x": [1.0]}, {"x": [1.0], "w": 0})[0] == math.inf
