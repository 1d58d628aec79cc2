"""Rerun record: what is logged is what Rerun's own reader finds in the .rrd."""

from __future__ import annotations

import numpy as np
import pytest
from rerun.chunk import RrdReader

from ecoheat_core.types import SpeedPreview
from ecoheat_server.rerun_log import (
    ENTITIES,
    PREVIEW_AHEAD_PATH,
    PREVIEW_AHEAD_S,
    PREVIEW_PATH,
    RerunError,
    RerunRecorder,
    blueprint,
    log_trace,
)
from tests.factories import parked_state

TRACE_COLUMNS = ("t_s", "v_mps", "v_target_mps", "engine_on", "heat_forced", "engine_speed_rpm", "fuel_rate_gps",
                 "soc", "coolant_c", "cabin_c", "t_ain_c", "tsp_c", "w_bl_pct", "m_bl_kgps", "p_dahp_w")
MPC_COLUMNS = ("beta", "p_dahp_targ_w", "p_dahp_pred_w", "solve_ms", "fallback")


def read_rrd(path) -> dict[str, dict[str, list]]:
    """entity path -> {"t": [s], "v": [values]} of the temporal rows (static rows skipped)."""
    out: dict[str, dict[str, list]] = {}
    for chunk in RrdReader(str(path)).stream():
        rb = chunk.to_record_batch()
        if "sim_time" not in rb.schema.names:
            continue
        col = next(n for n in rb.schema.names if n.endswith((":scalars", ":text", ":values")))
        d = out.setdefault(chunk.entity_path, {"t": [], "v": []})
        d["t"] += [x / 1e9 for x in rb.column("sim_time").cast("int64").to_pylist()]
        d["v"] += rb.column(col).to_pylist()
    for d in out.values():  # chunks may come in any order
        order = np.argsort(d["t"], kind="stable")
        d["t"] = [d["t"][i] for i in order]
        d["v"] = [d["v"][i] for i in order]
    return out


def test_every_trace_and_mpc_column_has_an_entity():
    for col in TRACE_COLUMNS[1:] + MPC_COLUMNS + ("strategy",):
        assert col in ENTITIES, col
    paths = [e.path for e in ENTITIES.values()]
    assert len(paths) == len(set(paths))


def test_rows_round_trip(tmp_path):
    path = tmp_path / "drive.rrd"
    n = 253  # not a multiple of flush_every: the remainder is flushed at close
    with RerunRecorder(path, flush_every=20, recording_id="t1") as rec:
        for k in range(n):
            t = 0.1 * k
            row = {"t_s": t, "v_mps": 0.05 * k, "engine_on": k % 3 == 0, "coolant_c": 80.0 - 0.01 * k,
                   "p_dahp_w": float("nan") if k == 5 else 1000.0 + k, "not_a_column": 1.0}
            if k % 10 == 0:  # MPC at 1 Hz
                row.update(beta=0.2 + 0.001 * k, solve_ms=1.5, fallback=k == 50)
            rec.log_row(t, row)
            if k % 10 == 0:
                rec.log_preview(t, SpeedPreview(t0_s=t, dt_s=1.0, v_mps=(10.0, 11.0, 12.0 + k), strategy="slow_down"))
        assert rec.previews == 26
    assert rec.ignored_keys == {"not_a_column": n}
    got = read_rrd(path)
    v = got[ENTITIES["v_mps"].path]
    assert len(v["v"]) == n
    assert np.allclose(v["t"], [0.1 * k for k in range(n)], atol=1e-9)
    assert np.allclose(np.ravel(v["v"]), [0.05 * k for k in range(n)])
    assert np.ravel(got[ENTITIES["engine_on"].path]["v"]).tolist() == [float(k % 3 == 0) for k in range(n)]
    p = got[ENTITIES["p_dahp_w"].path]
    assert len(p["v"]) == n - 1 and 5 * 0.1 not in p["t"]  # the NaN sample is skipped
    beta = got[ENTITIES["beta"].path]
    assert len(beta["v"]) == 26 and np.allclose(np.ravel(beta["v"]), [0.2 + 0.001 * k for k in range(0, n, 10)])
    fb = np.ravel(got[ENTITIES["fallback"].path]["v"])
    assert fb.sum() == 1.0
    prev = got[PREVIEW_PATH]  # full-shape bar chart of every 10th preview
    assert prev["t"] == pytest.approx([0.0, 10.0, 20.0])
    assert prev["v"][-1][0]["buffer"] == [10.0, 11.0, 12.0 + 200]
    ahead = got[PREVIEW_AHEAD_PATH]  # every preview, at the fixed look-aheads (held past its end)
    assert len(ahead["v"]) == 26 and ahead["v"][-1] == [12.0 + 250] * len(PREVIEW_AHEAD_S)
    strat = got[ENTITIES["strategy"].path]
    assert strat["v"] == [["slow_down"]] * 26
    assert np.ravel(got[ENTITIES["strategy_code"].path]["v"]).tolist() == [3.0] * 26
    # the blueprint travels in the same file
    assert any(s.kind == "blueprint" for s in RrdReader(str(path)).blueprints())


def test_log_trace_whole_run(tmp_path):
    n = 600
    t = np.arange(n) * 0.1
    trace = {"t_s": t, "v_mps": np.sin(t) + 5, "soc": np.linspace(0.6, 0.55, n), "beta": np.full(n, np.nan),
             "strategy": ["cruise" if k < 300 else "stop" for k in range(n)]}
    trace["beta"][::10] = 0.7
    counts = log_trace(trace, tmp_path / "trace.rrd")
    assert counts == {"v_mps": n, "soc": n, "beta": 60, "strategy": n}
    got = read_rrd(tmp_path / "trace.rrd")
    assert np.allclose(np.ravel(got[ENTITIES["v_mps"].path]["v"]), np.sin(t) + 5)
    assert np.allclose(got[ENTITIES["beta"].path]["t"], t[::10])
    codes = np.ravel(got[ENTITIES["strategy_code"].path]["v"])
    assert (codes[:300] == 1).all() and (codes[300:] == 4).all()
    with pytest.raises(ValueError, match="t_s"):
        log_trace({"v_mps": np.zeros(3)}, tmp_path / "x.rrd")
    with pytest.raises(ValueError, match="soc"):
        log_trace({"t_s": np.zeros(3), "soc": np.zeros(2)}, tmp_path / "y.rrd")


def test_bad_sinks_are_clear_errors(tmp_path):
    with pytest.raises(RerunError, match="does not exist"):
        RerunRecorder(tmp_path / "no" / "such" / "dir.rrd")
    with pytest.raises(RerunError, match=r"\.rrd"):
        RerunRecorder(tmp_path / "drive.txt")
    (tmp_path / "d.rrd").mkdir()
    with pytest.raises(RerunError, match="directory"):
        RerunRecorder(tmp_path / "d.rrd")
    with pytest.raises(RerunError, match="address"):
        RerunRecorder(connect_addr="not an address")
    with pytest.raises(RerunError):
        log_trace({"t_s": np.zeros(2)}, tmp_path / "missing" / "t.rrd")


def test_blueprint_has_the_panels():
    bp = blueprint()
    names = []

    def walk(c):
        if getattr(c, "name", None):
            names.append(str(c.name))
        for ch in getattr(c, "contents", []) or []:
            walk(ch)

    walk(bp.root_container)
    text = " ".join(names)
    for panel in ("Speed", "preview", "Powertrain", "Thermal", "HVAC", "Solver"):
        assert panel in text, panel


def test_in_memory_recorder_and_closed_is_noop():
    rec = RerunRecorder()
    rec.log_row(0.0, {"v_mps": 1.0})
    rec.close()
    rec.log_row(0.1, {"v_mps": 2.0})  # after close: ignored, never raises
    rec.close()
    assert rec.rows == 1


def test_preview_ahead_interpolates(tmp_path):
    path = tmp_path / "p.rrd"
    with RerunRecorder(path, preview_bar_every=1) as rec:
        rec.log_preview(3.0, SpeedPreview(t0_s=3.0, dt_s=2.0, v_mps=tuple(float(i) for i in range(40))))
    got = read_rrd(path)
    # speed i at t0 + 2 i s: the planned speed a seconds ahead is a / 2
    assert got[PREVIEW_AHEAD_PATH]["v"][0] == pytest.approx([a / 2 for a in PREVIEW_AHEAD_S])
    assert len(got[PREVIEW_PATH]["v"]) == 1


def test_can_log_replay_into_rerun(tmp_path):
    """A decoded CAN drive log reviewed in Rerun: speed and the stale flag come through."""
    from ecoheat_server.can import CanSimBridge, replay_can_log
    from ecoheat_server.rerun_log import vehicle_state_row

    with CanSimBridge(log=tmp_path / "d.blf") as br:
        for k in range(20):
            t = 0.1 * k
            st = parked_state(t, speed_mps=float(k), coolant_c=60.0, cabin_c=15.0, t_ain_c=30.0,
                              ambient_c=0.0, soc=0.5)
            if k < 10:  # the car goes silent after 0.9 s; the stack keeps ticking
                br.exchange(st)
            else:
                br.stack.poll(t)
    rep = replay_can_log(tmp_path / "d.blf", t_end_s=1.9)
    assert len(rep.states) == 20
    with RerunRecorder(tmp_path / "d.rrd") as rec:
        for s in rep.states:
            rec.log_row(s.state.t_s, vehicle_state_row(s.state))
    got = read_rrd(tmp_path / "d.rrd")
    assert np.ravel(got[ENTITIES["v_mps"].path]["v"])[:10] == pytest.approx(range(10), abs=0.01)
    valid = np.ravel(got[ENTITIES["vehicle_valid"].path]["v"])
    assert valid[0] == 1.0 and valid[-1] == 0.0  # stale at the end -> invalid
