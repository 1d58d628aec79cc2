"""The loop's contracts (``loop.contracts``), tested once for every source and sink: each
declares the protocol it implements, and each honours it in a real loop (the same checks for
all, as python-can's tests hold every bus to ``BusABC``)."""

from __future__ import annotations

import ast
import math
import uuid
from pathlib import Path

import pytest

from ecoheat_core.rates import TICK_S
from ecoheat_core.loop.contracts import GroundTruth, Sink, Source
from ecoheat_core.loop.params import LiveSettings, RunParams
from ecoheat_core.loop.run import TickLoop, make_sim_source, make_stack
from ecoheat_core.loop.sources import ReplaySource
from ecoheat_core.loop.ticklog import read_ticklog
from ecoheat_core.types import TickInput

ROOT = Path(__file__).resolve().parents[1]
TICKS = 25


def _sim(params=None):
    params = params or RunParams(scenario="default", heating="eco", ambient_c=-5.0)
    stack, scenario = make_stack(params)
    return params, stack, make_sim_source(params, scenario)


def _can_sim():
    from ecoheat_server.can.source import CanSimSource

    params, stack, src = _sim()
    return params, stack, CanSimSource(src)


def _replay(tmp_path):
    params, stack, src = _sim()
    TickLoop(params=params, stack=stack, source=src, log_path=tmp_path / "a.jsonl",
             max_ticks=TICKS + 5).run()
    log = read_ticklog(tmp_path / "a.jsonl")
    stack2, _ = make_stack(params)
    return params, stack2, ReplaySource(log)


def _live():
    from ecoheat_server.sources import LiveSource

    params = RunParams(mode="live")
    live = LiveSettings(can_interface="virtual", can_channel=f"contract-{uuid.uuid4().hex[:8]}")
    stack, _ = make_stack(params)
    return params, stack, LiveSource(params, live)


def _corridor():
    params = RunParams(scenario="corridor", driving="eco", seed=0)
    stack, scenario = make_stack(params)
    return params, stack, make_sim_source(params, scenario)


SOURCES = {"sim": lambda tmp: _sim(), "can-sim": lambda tmp: _can_sim(), "replay": _replay,
           "live": lambda tmp: _live(),
           "corridor": pytest.param(lambda tmp: _corridor(), marks=pytest.mark.slow)}


class _Recorder(Sink):
    def __init__(self) -> None:
        self.ticks: list[int] = []
        self.closed: list[str] = []

    def tick(self, k, inp, out, extra) -> None:
        self.ticks.append(k)

    def close(self, reason) -> None:
        self.closed.append(reason)


@pytest.mark.parametrize("make", list(SOURCES.values()), ids=list(SOURCES))
def test_every_source_honours_the_contract(make, tmp_path):
    params, stack, src = make(tmp_path)
    assert isinstance(src, Source)
    init = src.initial_state()
    assert init is None or isinstance(init, dict)
    rec = _Recorder()
    loop = TickLoop(params=params, stack=stack, source=src, max_ticks=TICKS, sinks=(rec,),
                    log_path=tmp_path / "b.jsonl")
    loop.run(collect=True)
    assert loop.state == "finished", loop.error
    # one read per tick, on the tick clock: t_s = k * dt
    ticks = read_ticklog(tmp_path / "b.jsonl").ticks
    assert [t.k for t in ticks] == list(range(TICKS)) == rec.ticks
    assert all(isinstance(t.input, TickInput) for t in ticks)
    assert all(math.isclose(t.input.t_s, t.k * TICK_S, abs_tol=1e-9) for t in ticks)
    assert rec.closed == ["finished"]  # every sink closed once, with the reason
    truth = src.truth()
    assert truth is None or isinstance(truth, GroundTruth)
    if truth is not None:  # a simulation: the plant's energies are physical
        assert truth.ledger["fuel_j"] >= 0.0 and truth.final["kinetic_j"] >= 0.0


def test_a_source_that_raises_ends_the_run_not_the_caller(tmp_path):
    params, stack, src = _sim()

    class Broken(Source):
        def read(self, k, t_s, last):
            if k == 3:
                raise RuntimeError("sensor bus gone")
            return src.read(k, t_s, last)

    rec = _Recorder()
    loop = TickLoop(params=params, stack=stack, source=Broken(), sinks=(rec,), max_ticks=10)
    loop.run()
    assert loop.state == "failed" and "sensor bus gone" in loop.error
    assert rec.ticks == [0, 1, 2] and rec.closed == ["failed"]


def _classes(path: Path):
    """(name, {method: its argument names}, base names) of every class in ``path``."""
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ClassDef):
            methods = {n.name: [a.arg for a in n.args.args] for n in node.body
                       if isinstance(n, ast.FunctionDef)}
            bases = {b.id if isinstance(b, ast.Name) else getattr(b, "attr", "") for b in node.bases}
            yield node.name, methods, bases


def test_every_source_and_sink_declares_its_protocol():
    """A class with the source's ``read(k, t_s, last)`` or the sink's ``tick(k, inp, out,
    extra)`` anywhere in the core or the server subclasses ``Source`` / ``Sink`` (directly or
    through a source that does)."""
    declared = {"Source", "Sink", "SimSource"}
    found, missing = [], []
    files = sorted([*ROOT.glob("ecoheat_core/**/*.py"), *ROOT.glob("server/ecoheat_server/**/*.py")])
    for f in files:
        for name, methods, bases in _classes(f):
            if name in ("Source", "Sink"):
                continue
            if methods.get("read") == ["self", "k", "t_s", "last"]:
                kind = "source"
            elif methods.get("tick") == ["self", "k", "inp", "out", "extra"]:
                kind = "sink"
            else:
                continue
            found.append(name)
            if not bases & declared:
                missing.append(f"{f.relative_to(ROOT)}: {name} ({kind})")
    assert not missing, missing
    # every source runs through the contract test above, every sink through the one below: a
    # new one fails here until it is added there
    assert set(found) == {*SOURCE_CLASSES, *SINK_CLASSES, "TickLogWriter"}, sorted(found)


SOURCE_CLASSES = {"SimSource", "CanSimSource", "ReplaySource", "LiveSource", "CorridorSource"}
SINK_CLASSES = {"RerunSink", "ProgressSink", "_FirstTick", "_OnControl"}  # + the tick log's writer


class _Bar:
    def __init__(self) -> None:
        self.n, self.refreshed = 0, 0

    def update(self, n) -> None:
        self.n += n

    def refresh(self) -> None:
        self.refreshed += 1


def test_every_sink_honours_the_contract(tmp_path):
    """Each sink sees every tick of a real loop and is closed once; a sink that raises ends the
    run as failed, never the caller."""
    from ecoheat_core.loop.run import _OnControl
    from ecoheat_server.commands.bench import _FirstTick
    from ecoheat_server.commands.common import ProgressSink
    from ecoheat_server.sinks import RerunSink

    controls = []
    bar = _Bar()
    first = _FirstTick()
    sinks = (RerunSink(tmp_path / "r.rrd"), ProgressSink(bar, ticks_per_unit=5), first,
             _OnControl(lambda state, preview, hvac: controls.append(preview.t0_s)))
    assert {type(x).__name__ for x in sinks} == SINK_CLASSES
    assert all(isinstance(x, Sink) for x in sinks)
    params, stack, src = _sim()
    loop = TickLoop(params=params, stack=stack, source=src, max_ticks=TICKS, sinks=sinks,
                    log_path=tmp_path / "c.jsonl")
    loop.run()
    assert loop.state == "finished", loop.error
    assert sinks[0].errors == 0 and (tmp_path / "r.rrd").stat().st_size > 0
    assert bar.n == TICKS // 5 and bar.refreshed == 1  # one unit per 5 ticks, closed once
    assert first.t is not None
    assert controls == [float(t) for t in range(0, TICKS // 10 + 1)]  # a plan each second

    class Broken(Sink):
        def tick(self, k, inp, out, extra):
            raise OSError("disk full")

    params, stack, src = _sim()
    loop = TickLoop(params=params, stack=stack, source=src, max_ticks=5, sinks=(Broken(),))
    loop.run()
    assert loop.state == "failed" and "disk full" in loop.error
