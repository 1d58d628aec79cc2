"""Schemathesis against the server's own ``/openapi.json``, with the session token: every
operation, bodies generated from the schema and beyond it (negative data), and no response of
500 or above (issue 13's target). The app is the real one (a simulated run behind it)."""

from __future__ import annotations

import warnings

import pytest

import schemathesis  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient  # noqa: E402

from ecoheat_server.app import create_app  # noqa: E402
from ecoheat_server.settings import Settings  # noqa: E402

TOKEN = "t0ken-for-fuzzing-0123456789"
HEADERS = {"Authorization": f"Bearer {TOKEN}", "Host": "127.0.0.1:8000"}

pytestmark = pytest.mark.slow


RUNS_DIR = None


def _app():
    import tempfile

    global RUNS_DIR
    RUNS_DIR = tempfile.TemporaryDirectory(prefix="ecoheat-fuzz-")
    return create_app(Settings(token=TOKEN, runs_dir=RUNS_DIR.name), autostart=False)


APP = _app()
schema = schemathesis.openapi.from_asgi("/openapi.json", APP, headers={"Host": "127.0.0.1:8000"})


@pytest.fixture(scope="module", autouse=True)
def lifespan():
    with TestClient(APP):  # start-up and shutdown of the app around the cases
        yield


@schema.parametrize()
@settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
def test_no_server_errors(case):
    # the first start spawns the loop's process (imports, a SUMO-free sim): seconds on a loaded
    # machine, so the read timeout is generous; a hang would still fail
    response = case.call(headers=HEADERS, timeout=60)
    assert response.status_code < 500, (case.method, case.path, case.body, response.text[:300])
