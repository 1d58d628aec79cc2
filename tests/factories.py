"""Builders the tests share: a car's state, V2I frames, the server's settings and a test client.

Each builder has plausible defaults and takes any field by name, so a test states only what it
is about."""

from __future__ import annotations

import contextlib
import threading
import time
import warnings
from collections.abc import Iterator
from pathlib import Path

import uvicorn

from ecoheat_core.types import Bsm, DetectorEvent, SignalPlan, Spat, V2IFrame, VehicleState
from ecoheat_server.app import create_app
from ecoheat_server.commands import serve
from ecoheat_server.settings import Settings
from ecoheat_server.v2i_feed import frame_json

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

# ---------------------------------------------------------------- the car
VEHICLE_DEFAULTS = dict(
    speed_mps=10.0, engine_speed_rpm=1200.0, engine_on=True, maf_gps=5.0, lambda_ratio=1.0,
    coolant_c=80.0, cabin_c=18.0, t_ain_c=40.0, ambient_c=-5.0, soc=0.6, tsp_c=23.0,
    w_bl_pct=40.0, position_m=0.0)


def vehicle_state(t: float = 0.0, /, **fields) -> VehicleState:
    """What the car reports at ``t`` (s): a warm car at 10 m/s, engine on, -5 C outside, the
    HVAC at its own 23 C / 40 %; ``fields`` replace any of ``VEHICLE_DEFAULTS`` (``t_s`` too)."""
    return VehicleState(**{"t_s": t, **VEHICLE_DEFAULTS, **fields})


def parked_state(t: float = 0.0, /, **fields) -> VehicleState:
    """A car standing with the engine off (the heating tests' idle)."""
    return vehicle_state(t, **{"speed_mps": 0.0, "engine_speed_rpm": 0.0, "engine_on": False,
                               "maf_gps": 0.0, **fields})


# ---------------------------------------------------------------- V2I
PLAN = SignalPlan(cycle_s=90.0, green_s=40.0, yellow_s=4.0, offset_s=0.0)


def spat(t_s: float, plan: SignalPlan | None = PLAN, *, intersection_id: str = "I1",
         position_m: float = 300.0, age_s: float = 0.0, state: str | None = None,
         time_to_change_s: float | None = None) -> Spat:
    """The SPaT that ``plan`` gives at ``t_s - age_s`` (stamped then: ``age_s`` old at ``t_s``);
    ``state`` / ``time_to_change_s`` override what the plan says (``plan=None``: a SPaT without
    its plan, both given)."""
    st, ttc = plan.state_at(t_s - age_s) if plan is not None else (None, None)
    return Spat(t_s=t_s - age_s, intersection_id=intersection_id, position_m=position_m,
                state=state or st, time_to_change_s=ttc if time_to_change_s is None else time_to_change_s,
                plan=plan)


def v2i_frame(t_s: float, spats: tuple[Spat, ...] | list[Spat] = (), *,
              bsms: tuple[Bsm, ...] = (), detectors: tuple[DetectorEvent, ...] = ()) -> V2IFrame:
    return V2IFrame(t_s=t_s, spat=tuple(spats), bsms=tuple(bsms), detectors=tuple(detectors))


def v2i_datagram(frame: V2IFrame) -> bytes:
    """``frame`` as an unsigned live V2I feed receives it (the tick log's JSON form; a signed
    one: ``ecoheat_server.v2i_feed.V2ISender``)."""
    return frame_json(frame)


# ---------------------------------------------------------------- the server
TOKEN = "t0ken-for-tests-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
BASE = "http://127.0.0.1:8000"  # an allowed Host at the configured port (the host guard)
WS_URL = "ws://127.0.0.1:8000/ws/advisory"  # (the test client's default Host is "testserver")


def server_settings(runs_dir: str | Path | None = None, **fields) -> Settings:
    """The server's settings with the tick logs under ``runs_dir`` (the default ``runs`` when
    none: for tests that start no run)."""
    if runs_dir is not None:
        fields["runs_dir"] = runs_dir
    return Settings(**fields)


@contextlib.contextmanager
def client_of(app) -> Iterator[TestClient]:
    """A test client of ``app`` from an allowed Host, the app's start-up and shutdown around it."""
    with TestClient(app, base_url=BASE) as c:
        yield c


@contextlib.contextmanager
def app_client(runs_dir: str | Path, *, autostart: bool = False, isolate: bool | None = None,
               **settings_fields) -> Iterator[TestClient]:
    """``client_of`` a fresh app on ``server_settings(runs_dir, **settings_fields)``; no run started
    unless ``autostart``."""
    app = create_app(server_settings(runs_dir, **settings_fields), autostart=autostart,
                     isolate=isolate)
    with client_of(app) as c:
        yield c


@contextlib.contextmanager
def real_server(tmp_path, *, routes=None, **settings_kw):
    """The app behind a real uvicorn (``serve``'s own socket and configuration) on a free
    loopback port, in a thread: yields ``(app, port)``; stopped on exit. ``routes(app)`` may add
    routes first (a test's own endpoint)."""
    sock = serve.listen_socket("127.0.0.1", 0)
    port = sock.getsockname()[1]
    settings = server_settings(tmp_path, port=port, **settings_kw)
    app = create_app(settings, autostart=False)
    if routes is not None:
        routes(app)
    server = uvicorn.Server(serve.uvicorn_config(app, settings, level="error"))
    th = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    th.start()
    try:
        for _ in range(100):
            if server.started:
                break
            time.sleep(0.1)
        yield app, port
    finally:
        server.should_exit = True
        th.join(10)
        sock.close()
