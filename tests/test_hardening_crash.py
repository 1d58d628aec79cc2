"""Crash-safe records: a run killed with SIGKILL at any moment leaves a tick log, a CAN log and a
Rerun recording that their own readers read, each missing at most 1 s of drive.

The killed run is a real subprocess running the server's paced loop (``Runtime`` with the CAN
codec on a virtual bus, the CAN log and the Rerun sink, as a session builds it); it prints the
drive time of every tick it finished, so the test knows how far it got."""

from __future__ import annotations

import gzip
import os
import signal
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import can
import pytest
from rerun.chunk import RrdReader

from ecoheat_core.loop.ticklog import TickLogWriter, read_ticklog, recover_ticklog, sidecar
from ecoheat_server.can.canlog import CanLogWriter, read_can_log, recover_can_log
from ecoheat_server.rerun_log import ENTITIES, RerunRecorder

ROOT = Path(__file__).resolve().parents[1]
MAX_LOST_S = 1.0  # the target: at most 1 s of drive lost per record
TICK_S = 0.1

CHILD = textwrap.dedent("""
    import sys
    from pathlib import Path
    sys.path[:0] = [{root!r}, {server!r}]
    from ecoheat_server.runtime import PacedClock, Runtime, make_source, make_stack
    from ecoheat_server.sinks import RerunSink
    from ecoheat_server.sources import RunParams

    out, speedup, log_name, can_name = Path(sys.argv[1]), float(sys.argv[2]), sys.argv[3], sys.argv[4]
    params = RunParams(scenario="default", can_sim=True, heating="constant")
    stack, scenario = make_stack(params)
    source = make_source(params, scenario=scenario)
    source.attach_can_log(out / can_name)

    class Progress:
        error = None
        def tick(self, k, inp, out, extra):
            print(f"{{k}} {{inp.t_s:.3f}}", flush=True)
        def close(self, reason):
            pass

    rt = Runtime(params=params, stack=stack, source=source, clock=PacedClock(speedup),
                 log_path=out / log_name, sinks=(RerunSink(out / "run.rrd"), Progress()))
    rt.run()
""")


def _rrd_rows(path: Path, entity: str = ENTITIES["v_mps"].path) -> list[float]:
    """Times [s] of one entity's rows, read by Rerun's own reader."""
    ts: list[float] = []
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path != entity:
            continue
        rb = chunk.to_record_batch()
        if "sim_time" in rb.schema.names:
            ts += [x / 1e9 for x in rb.column("sim_time").cast("int64").to_pylist()]
    return sorted(ts)


def kill_run(out: Path, *, after_s: float, speedup: float = 10.0, log_name="run.jsonl.gz",
             can_name="run.blf") -> dict:
    """Run the loop in a subprocess, SIGKILL it ``after_s`` wall seconds after its first tick,
    read every record with its own reader; returns the drive time reached and lost per record."""
    script = out / "child.py"
    script.write_text(CHILD.format(root=str(ROOT), server=str(ROOT / "server")))
    proc = subprocess.Popen([sys.executable, str(script), str(out), str(speedup), log_name,
                             can_name], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    first = proc.stdout.readline()  # the first tick: imports and set-up are done
    assert first, proc.stderr.read()
    time.sleep(after_s)
    proc.send_signal(signal.SIGKILL)
    rest, err = proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGKILL, err
    lines = [first] + rest.splitlines()
    reached_s = float(lines[-1].split()[1])  # the last tick the child finished (and logged)

    log = read_ticklog(out / log_name)  # the project's strict reader
    assert log.ticks and log.end is None and "truncated" in log.error
    assert [r.k for r in log.ticks] == list(range(len(log.ticks)))
    tick_s = log.ticks[-1].input.t_s

    bus = list(can.LogReader(str(out / can_name)))  # python-can's own reader, no exception
    assert bus, "CAN log empty"
    own = read_can_log(out / can_name, strict=False)
    assert len(own.messages) == len(bus)
    can_s = max(m.timestamp for m in bus)

    rrd_t = _rrd_rows(out / "run.rrd")  # Rerun's own reader
    rrd_s = rrd_t[-1] if rrd_t else -1.0
    assert rrd_t == pytest.approx([TICK_S * k for k in range(len(rrd_t))], abs=1e-6)
    return {"reached_s": reached_s, "ticks": len(log.ticks),
            "lost_s": {"ticklog": round(max(0.0, reached_s - tick_s), 3),
                       "can": round(max(0.0, reached_s - can_s), 3),
                       "rerun": round(max(0.0, reached_s - rrd_s), 3)},
            "can_frames": len(bus), "can_error": own.error, "ticklog_error": log.error}


@pytest.mark.slow
@pytest.mark.parametrize("after_s", [0.35, 1.0, 2.1])
def test_sigkill_mid_drive_loses_at_most_1_s_of_each_record(tmp_path, after_s):
    res = kill_run(tmp_path, after_s=after_s, speedup=10.0)
    print(res)
    assert res["reached_s"] > 2.0
    for record, lost in res["lost_s"].items():
        # + one tick: the child may be killed between its last record and its progress line
        assert lost <= MAX_LOST_S + TICK_S + 1e-9, (record, res)


@pytest.mark.slow
def test_sigkill_records_are_repaired_by_recovery(tmp_path):
    res = kill_run(tmp_path, after_s=1.0, speedup=10.0, log_name="run.jsonl",
                   can_name="run.asc")
    assert res["lost_s"]["ticklog"] <= MAX_LOST_S + TICK_S and res["lost_s"]["can"] <= MAX_LOST_S + TICK_S
    rep = recover_ticklog(tmp_path / "run.jsonl")
    assert rep["repaired"] and rep["ticks"] == res["ticks"]
    log = read_ticklog(tmp_path / "run.jsonl")
    assert log.complete and log.end["reason"].startswith("recovered: truncated")
    crep = recover_can_log(tmp_path / "run.asc")
    assert crep["repaired"] and read_can_log(tmp_path / "run.asc").complete
    assert len(read_can_log(tmp_path / "run.asc").messages) == res["can_frames"]


# ------------------------------------------------------------------ the writers' flush rules, fast
def _frame(i: int) -> can.Message:
    return can.Message(arbitration_id=0x1A0, data=bytes([i % 256] * 8), is_extended_id=False)


@pytest.mark.parametrize("suffix", [".blf", ".asc"])
def test_can_log_is_on_disk_and_readable_within_1_s_of_drive_without_close(tmp_path, suffix):
    """What a kill leaves: the file as it is before close(). Python-can reads it, and it holds
    every frame older than 1 s of drive. (Before: a BLF was 0 bytes until closed.)"""
    path = tmp_path / f"drive{suffix}"
    w = CanLogWriter(path)
    n = 253  # 25.3 s at 10 Hz
    for i in range(n):
        w.log(_frame(i), 0.1 * i)
    on_disk = path.read_bytes()  # copy now: what survives a SIGKILL (the page cache)
    cut = tmp_path / f"cut{suffix}"
    cut.write_bytes(on_disk)
    got = list(can.LogReader(str(cut)))
    assert got, "nothing on disk before close"
    assert 0.1 * (n - 1) - got[-1].timestamp <= 1.0 + 1e-6
    assert [m.data[0] for m in got] == [i % 256 for i in range(len(got))]
    if suffix == ".blf":  # the header is rewritten at each flush: a complete BLF
        assert read_can_log(cut).complete
    w.close()
    assert len(read_can_log(path).messages) == n


def test_ticklog_is_readable_within_10_ticks_without_close(tmp_path):
    from tests.test_server_ticklog import record

    for name in ("t.jsonl.gz", "t.jsonl"):
        path = tmp_path / name
        w = TickLogWriter(path, mode="sim", tick_hz=10.0, params={})
        for k in range(57):
            w.tick(k, *record(k))
        cut = tmp_path / ("cut-" + name)
        cut.write_bytes(path.read_bytes())
        log = read_ticklog(cut)
        assert len(log.ticks) == 50 and "truncated" in log.error  # flushed at 10, 20, ... ticks
        if name.endswith(".gz"):
            assert gzip.open(cut).readline().startswith(b'{"kind":"header"')
        w.close()
        assert read_ticklog(path).complete


def test_rerun_batches_every_second_of_drive_at_real_time(tmp_path):
    """At 10 Hz in real time a batch goes out every 1 s of drive (was: every 500 rows)."""
    rec = RerunRecorder(tmp_path / "r.rrd")
    clock = [0.0]
    rec._clock = lambda: clock[0]
    rec._last_flush_wall = 0.0
    for k in range(35):
        clock[0] = 0.1 * k  # wall = drive
        rec.log_row(0.1 * k, {"v_mps": 1.0})
    assert rec.batches == 3 and rec._pending <= 10
    # accelerated far beyond the wall clock: a batch per 10 s of drive, not per second
    fast = RerunRecorder(tmp_path / "f.rrd")
    fast._clock = lambda: 0.0
    for k in range(1000):
        fast.log_row(0.1 * k, {"v_mps": 1.0})
    assert fast.batches == 9  # 100 s of drive
    rec.close()
    fast.close()


def test_the_next_start_repairs_and_reports_what_a_crash_cut(tmp_path):
    from tests.factories import app_client
    from tests.test_server_ticklog import record

    def cut_run(name: str, age_s: float) -> Path:
        log = tmp_path / f"{name}.jsonl.gz"
        w = TickLogWriter(log, mode="sim", tick_hz=10.0, params={})
        c = CanLogWriter(tmp_path / f"{name}.asc")
        for k in range(35):
            w.tick(k, *record(k))
            c.log(_frame(k), 0.1 * k)
        for path in (log, c.path):  # what a kill leaves: the bytes on disk now
            (tmp_path / "cut").write_bytes(path.read_bytes())
            w.close() if path == log else c.close()
            (tmp_path / "cut").replace(path)
            os.utime(path, (time.time() - age_s,) * 2)
        return log

    old = cut_run("crashed", age_s=60.0)
    fresh = cut_run("running", age_s=0.0)  # maybe another server's live run: left alone
    with app_client(tmp_path) as client:
        rec = client.get("/api/status").json()["recovered"]
    assert len(rec) == 1 and rec[0]["tick_log"]["path"] == str(old)
    assert rec[0]["tick_log"]["repaired"] and rec[0]["tick_log"]["ticks"] == 30
    assert rec[0]["can_log"]["repaired"] and "truncated" in rec[0]["can_log"]["error"]
    assert read_ticklog(old).complete and read_can_log(sidecar(old, ".asc")).complete
    assert not read_ticklog(fresh).complete


@pytest.mark.parametrize("where", ["container_header", "container_data"])
def test_the_next_start_repairs_a_blf_cut_mid_container(tmp_path, where):
    """A BLF whose last container the disk got only part of (a power loss, a full disk: a kill
    cannot cut the durable writer's one-write containers): cut in the container's 16-byte
    header python-can's reader fails with ``struct.error``, cut in its data it reads what
    decompresses and its header's size disagrees. The start-up recovery keeps the frames that
    were read, in order, and rewrites a BLF that python-can's ``BLFReader`` reads whole."""
    from ecoheat_server.app import recover_runs
    from tests.test_server_ticklog import record

    log = tmp_path / "crashed.jsonl.gz"
    w = TickLogWriter(log, mode="sim", tick_hz=10.0, params={})
    c = CanLogWriter(sidecar(log, ".blf"))
    ends: list[tuple[int, int]] = []  # (file size, frames on disk) after each container written
    for k in range(35):
        w.tick(k, *record(k))
        c.log(_frame(k), 0.1 * k)
        if not ends or c.path.stat().st_size != ends[-1][0]:
            ends.append((c.path.stat().st_size, c.flushed))
    assert len(ends) >= 3
    (start, before), (end, after) = ends[-2], ends[-1]  # the last container: [start, end)
    cut_at = start + 12 if where == "container_header" else (start + end) // 2
    on_disk = {p: p.read_bytes() for p in (log, c.path)}
    w.close()
    c.close()
    for p, data in on_disk.items():
        p.write_bytes(data[:cut_at] if p == c.path else data)
        os.utime(p, (time.time() - 60.0,) * 2)
    cut = read_can_log(c.path, strict=False)
    assert not cut.complete
    if where == "container_header":
        assert "corrupt at frame" in cut.error and "error: unpack requires" in cut.error
        with pytest.raises(struct.error):
            list(can.BLFReader(str(c.path)))

    rec = recover_runs(tmp_path)
    assert len(rec) == 1 and rec[0]["tick_log"]["repaired"]
    rep = rec[0]["can_log"]
    assert rep["path"] == str(c.path) and rep["repaired"] and rep["error"] == cut.error
    kept = rep["frames"]
    assert (kept == before) if where == "container_header" else (before <= kept < after)
    reader = can.BLFReader(str(c.path))  # python-can's own reader, on the repaired file
    got = list(reader)
    assert reader.object_count == len(got) == kept and reader.file_size == c.path.stat().st_size
    assert [m.data[0] for m in got] == list(range(kept))  # the first frames, in order
    assert [m.timestamp for m in got] == pytest.approx([0.1 * k for k in range(kept)])
    assert read_can_log(c.path).complete
    assert recover_runs(tmp_path) == []  # repaired once: the next start finds nothing to do
