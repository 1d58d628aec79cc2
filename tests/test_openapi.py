"""Machine-readable interfaces: typed OpenAPI models with a description on every field, and the
websocket frame's JSON Schema (served) checked against real frames of a run by a JSON Schema
validator (not by the models that made it)."""

import warnings

import jsonschema
import pytest

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

from ecoheat_core.loop.params import RunParams
from ecoheat_core.loop.run import TickLoop, make_sim_source, make_stack
from ecoheat_server.advice import InstructionFilter
from ecoheat_server.app import create_app
from ecoheat_server.runtime import build_frame
from ecoheat_server.settings import Settings

BASE = "http://127.0.0.1:8000"


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    s = Settings(token=None, runs_dir=tmp_path_factory.mktemp("runs"))
    with TestClient(create_app(s, autostart=False), base_url=BASE) as c:
        yield c


def test_every_model_of_the_api_is_typed_and_describes_every_field(client):
    spec = client.get("/openapi.json").json()
    comps = spec["components"]["schemas"]
    ours = {n: c for n, c in comps.items() if n not in ("HTTPValidationError", "ValidationError")}
    assert {"Status", "RunStats", "BroadcastStats", "V2IStats", "Health", "SessionRequest",
            "SessionResponse", "RunParams"} <= set(ours)
    for name, comp in ours.items():
        for field, sch in comp["properties"].items():
            assert sch.get("description"), f"{name}.{field} has no description"
            # typed: an object field names its model (a free-form dict only for the counters)
            if sch.get("type") == "object" and "$ref" not in sch:
                assert "additionalProperties" in sch, f"{name}.{field} is an untyped object"
    for name in ("Status", "SessionResponse"):
        assert comps[name]["properties"]["params"]["$ref"].endswith("/RunParams")


class _Frames:
    """Every 5th tick's frame as the server builds it (with the run's instruction hold)."""

    def __init__(self):
        self.frames, self.seq, self.filter = [], 0, InstructionFilter()

    def tick(self, k, inp, out, extra):
        if k % 5 == 0:
            self.seq += 1
            self.frames.append(build_frame(seq=self.seq, mode="sim", inp=inp, out=out,
                                           extra=extra, tick_unix_s=0.0,
                                           instruction_filter=self.filter))

    def close(self, reason):
        pass


def _run_frames(params: RunParams, end_s: float) -> list[dict]:
    stack, scen = make_stack(params)
    sink = _Frames()
    TickLoop(params=params, stack=stack, source=make_sim_source(params, scen, end_s=end_s),
             sinks=(sink,)).run()
    return sink.frames


def _assert_valid(v: jsonschema.Draft202012Validator, frames: list[dict]) -> None:
    for f in frames:
        errors = sorted(v.iter_errors(f), key=str)
        assert not errors, (f["t_s"], errors[0])


def test_real_frames_validate_against_the_served_schema(client):
    schema = client.get("/api/schema/frame.json").json()
    jsonschema.Draft202012Validator.check_schema(schema)
    frames = _run_frames(RunParams(scenario="default", heating="eco", ambient_c=-8.0), 30.0)
    assert len(frames) > 50
    v = jsonschema.Draft202012Validator(schema)
    _assert_valid(v, frames)
    bad = dict(frames[-1], speed_mps="fast")
    assert list(v.iter_errors(bad))  # the schema can fail
    assert list(v.iter_errors({k: x for k, x in frames[-1].items() if k != "hvac"}))


@pytest.mark.slow
def test_corridor_frames_with_signals_and_windows_validate(client):
    """Frames of the signalized corridor (SUMO, the EAD planner: the drive the tablet's browser
    tests use), with signals ahead, their phases and the planner's windows."""
    v = jsonschema.Draft202012Validator(client.get("/api/schema/frame.json").json())
    frames = _run_frames(RunParams(scenario="corridor", driving="eco", heating="eco",
                                   ambient_c=-5.0, seed=2), 60.0)
    assert len(frames) > 100
    sigs = [s for f in frames for s in f["signals"]]
    assert sigs and all(f["signals"] for f in frames[5:]), [f["signals"] for f in frames[:8]]
    assert {s["state"] for s in sigs} >= {"green", "red"}
    assert any(s["green_window"] is not None for s in sigs)
    assert {f["instruction"]["kind"] for f in frames} >= {"speed_up"}
    _assert_valid(v, frames)
    f = next(f for f in frames if any(s["green_window"] for s in f["signals"]))
    s = next(s for s in f["signals"] if s["green_window"])
    for broken in ({**s, "state": "amber"}, {**s, "green_window": {"start_s": "soon", "end_s": 1}},
                   {k: x for k, x in s.items() if k != "time_to_change_s"}):
        assert list(v.iter_errors({**f, "signals": [broken]})), broken  # the signal part can fail
