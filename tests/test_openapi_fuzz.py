"""Schemathesis against the server's own ``/openapi.json``, with the session token: every
operation, its phases examples, coverage (every JSON Schema edge case: each bound, each enum
value, the types a field must refuse, missing and extra fields) and fuzzing, bodies from the
schema and beyond it (negative data), and no response of 500 or above (issues 13 and 29). The
app is the real one (a simulated run behind it), with a REST rate limit that never refuses (its
429 would hide what the cases reach; tests/test_hardening_clients.py tests the limit)."""

from __future__ import annotations

import collections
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
    return create_app(Settings(token=TOKEN, runs_dir=RUNS_DIR.name, api_requests_per_s=1e6,
                               api_burst=10**6), autostart=False)


APP = _app()
PHASES = ["examples", "coverage", "fuzzing"]  # the CLI's --phases examples,coverage,fuzzing
schema = schemathesis.openapi.from_asgi("/openapi.json", APP, headers={"Host": "127.0.0.1:8000"})
schema.config.phases.update(phases=PHASES)
CODES: collections.Counter = collections.Counter()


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
    CODES[response.status_code] += 1
    assert response.status_code < 500, (case.method, case.path, case.body, response.text[:300])
    assert response.headers.get("x-content-type-options") == ["nosniff"]  # errors included


def test_every_phase_ran_and_no_response_was_a_server_error():
    phases = schema.config.phases
    assert phases.examples.enabled and phases.coverage.enabled and phases.fuzzing.enabled
    print("\nschemathesis responses by status:", dict(sorted(CODES.items())))
    assert sum(CODES.values()) > 0 and not any(code >= 500 for code in CODES)
