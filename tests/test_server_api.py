"""REST and websocket behaviour of the app (Starlette TestClient, real sim runtime behind it):
token rules, strict bodies, size limit, read-only tablets, and the server keeps serving."""

from __future__ import annotations

import re
import warnings

import pytest
from starlette.testclient import WebSocketDenialResponse
from starlette.websockets import WebSocketDisconnect

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

from ecoheat_server.app import create_app
from ecoheat_server.settings import Settings

TOKEN = "t0ken-for-tests-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
BASE = "http://127.0.0.1:8000"  # an allowed Host at the configured port (the host guard)
WS_URL = "ws://127.0.0.1:8000/ws/advisory"  # (the test client's default Host is "testserver")
FRAME_KEYS = {"seq", "t_s", "speed_mps", "advised_mps", "preview", "strategy", "signals", "hvac",
              "coolant_c", "cabin_c", "engine_on", "trip", "valid"}


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    settings = Settings(token=TOKEN, runs_dir=tmp_path_factory.mktemp("runs"))
    with TestClient(create_app(settings), base_url=BASE) as c:
        yield c


@pytest.mark.slow
def test_health_and_docs(client):
    assert client.get("/api/health").json()["ok"] is True
    import importlib.util

    has_assets = importlib.util.find_spec("fastapi_offline") is not None  # local Swagger UI
    assert client.get("/docs").status_code == (200 if has_assets else 404)
    spec = client.get("/openapi.json").json()
    assert {"/api/health", "/api/status", "/api/session"} <= set(spec["paths"])


def test_ws_frames_carry_the_advisory(client):
    with client.websocket_connect(WS_URL) as ws:
        frames = [ws.receive_json() for _ in range(3)]
        assert client.get("/api/status").json()["clients"] == 1
    seqs = [f["seq"] for f in frames]
    assert seqs == sorted(seqs) and len(set(seqs)) == 3
    for f in frames:
        assert FRAME_KEYS <= set(f)
        assert f["preview"][-1]["t_s"] - f["t_s"] >= 30.0
        assert set(f["preview"][0]) == {"t_s", "v_mps"}
        assert {"tsp_c", "w_bl_pct", "mode", "valid"} <= set(f["hvac"])
        assert f["signals"] == []  # no V2I source in plain sim yet


def test_status_reports_mode_rate_and_timings(client):
    s = client.get("/api/status").json()
    assert s["mode"] == "sim" and s["tick_hz"] == 10.0 and s["session_control"] is True
    assert s["run"]["state"] == "running" and s["run"]["ticks"] > 0
    assert s["run"]["last_solve_ms"] is not None


@pytest.mark.parametrize("headers, code", [
    ({}, 401),
    ({"Authorization": "Basic abc"}, 401),
    ({"Authorization": "Bearer wrong-token-wrong-token"}, 403),
])
def test_session_needs_the_bearer_token(client, headers, code):
    r = client.post("/api/session", json={"action": "stop"}, headers=headers)
    assert r.status_code == code
    if code == 401:
        assert r.headers["www-authenticate"] == "Bearer"
    assert client.get("/api/status").json()["run"]["state"] == "running"


def test_unauthenticated_bad_body_gets_401_not_schema_details(client):
    assert client.post("/api/session", json={"bogus": 1}).status_code == 401


@pytest.mark.parametrize("body", [
    {"action": "explode"},
    {"action": "reset", "bogus": 1},
    {"action": "reset", "ambient_c": "5"},
    {"action": "reset", "ambient_c": 500.0},
    {"action": "reset", "seed": 1.5},
    {"action": "stop", "ambient_c": 1.0},
    {"action": "reset", "soak_min": -1.0},
    {"action": "reset", "soak_min": 1e9},
    {"action": "reset", "cold_start": True, "soak_min": 30.0},
    {"action": "reset", "cold_start": "yes"},
    [1, 2, 3],
])
def test_bad_bodies_are_422(client, body):
    r = client.post("/api/session", json=body, headers=AUTH)
    assert r.status_code == 422, r.text


def test_oversized_body_is_413_and_server_keeps_serving(client):
    r = client.post("/api/session", content=b'{"action":"stop","x":"' + b"a" * 20000 + b'"}',
                    headers={**AUTH, "content-type": "application/json"})
    assert r.status_code == 413
    assert client.get("/api/health").status_code == 200


def test_oversized_streamed_body_without_length_is_413(client):
    def chunks():
        yield b'{"action":"stop","x":"'
        for _ in range(40):
            yield b"a" * 1000
        yield b'"}'

    r = client.post("/api/session", content=chunks(),
                    headers={**AUTH, "content-type": "application/json"})
    assert r.status_code == 413


def test_start_stop_reset_cycle(client):
    assert client.post("/api/session", json={"action": "start"}, headers=AUTH).status_code == 409
    r = client.post("/api/session", json={"action": "stop"}, headers=AUTH)
    assert r.status_code == 200 and r.json()["run"]["state"] == "stopped"
    r = client.post("/api/session", json={"action": "start", "ambient_c": 2.0, "seed": 4},
                    headers=AUTH)
    assert r.status_code == 200
    assert r.json()["params"]["ambient_c"] == 2.0 and r.json()["params"]["seed"] == 4
    r = client.post("/api/session", json={"action": "reset", "speedup": 2.0}, headers=AUTH)
    assert r.status_code == 200 and r.json()["run"]["state"] == "running"
    # the pacing is the session's live settings, not the trip's key
    assert r.json()["live"]["speedup"] == 2.0 and "speedup" not in r.json()["params"]
    with client.websocket_connect(WS_URL) as ws:
        assert ws.receive_json()["ambient_c"] == 2.0
    # a start condition replaces the other one
    r = client.post("/api/session", json={"action": "reset", "soak_min": 30.0}, headers=AUTH)
    assert r.status_code == 200
    assert r.json()["params"]["soak_min"] == 30.0 and r.json()["params"]["cold_start"] is False
    r = client.post("/api/session", json={"action": "reset", "cold_start": True}, headers=AUTH)
    assert r.status_code == 200
    assert r.json()["params"]["cold_start"] is True and r.json()["params"]["soak_min"] is None


@pytest.mark.parametrize("send, code, word", [
    (lambda ws: ws.send_text("hello"), 1008, "not JSON"),
    (lambda ws: ws.send_text('{"type": "set_speed", "v": 30}'), 1008, "read-only"),
    (lambda ws: ws.send_bytes(b"\x00\x01"), 1003, "binary"),
    (lambda ws: ws.send_text('{"type":"ping","pad":"' + "x" * 2000 + '"}'), 1009, "larger"),
])
def test_malformed_ws_messages_close_with_a_reason(client, send, code, word):
    with client.websocket_connect(WS_URL) as ws:
        ws.receive_json()
        send(ws)
        with pytest.raises(WebSocketDisconnect) as exc:
            for _ in range(100):
                ws.receive_json()
    assert exc.value.code == code and word in exc.value.reason
    assert client.get("/api/health").status_code == 200


def test_cross_origin_pages_cannot_read_the_stream(client):
    with pytest.raises(WebSocketDenialResponse) as exc:  # refused before the handshake
        with client.websocket_connect(WS_URL, headers={"origin": "http://evil.example"}):
            pass
    assert exc.value.status_code == 403 and "cross-origin" in exc.value.json()["detail"]
    with client.websocket_connect(WS_URL, headers={"origin": BASE}) as ws:
        assert ws.receive_json()["type"] == "advisory"


def test_ping_is_accepted_and_the_stream_continues(client):
    with client.websocket_connect(WS_URL) as ws:
        a = ws.receive_json()["seq"]
        ws.send_text('{"type": "ping"}')
        assert ws.receive_json()["seq"] > a


def test_without_a_server_token_session_control_is_refused(tmp_path):
    with TestClient(create_app(Settings(token=None, runs_dir=tmp_path), autostart=False),
                    base_url=BASE) as c:
        r = c.post("/api/session", json={"action": "start"}, headers=AUTH)
        assert r.status_code == 403 and "ECOHEAT_TOKEN" in r.json()["detail"]
        assert c.get("/api/status").json()["session_control"] is False


def test_tablet_page_is_served_without_external_resources(client):
    html = client.get("/").text
    assert "<canvas" in html and 'id="stale"' in html
    for asset in ("/app.js", "/style.css"):
        body = client.get(asset).text
        assert client.get(asset).status_code == 200
        assert not re.search(r"https?://", body), asset
    assert not re.search(r"(src|href)=\"(https?:)?//", html)
