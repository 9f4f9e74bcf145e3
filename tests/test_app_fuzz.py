"""Fuzz: schemathesis generates requests from the app's own OpenAPI (every operation, bodies,
path and query parameters, multipart uploads) against a real server process, with the
instructor token; no response may be a 5xx and the server must stay up.

Bounded: ACV_FUZZ_EXAMPLES examples per operation (default 12; bench/fuzz_api.py runs more and
records the result in docs/benchmarks.md).  Derandomised, so a failure reproduces.
"""
from __future__ import annotations

import os

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, Phase, settings
from schemathesis.checks import not_a_server_error

from servers import running_server

EXAMPLES = int(os.environ.get("ACV_FUZZ_EXAMPLES", "12"))
STATS = os.environ.get("ACV_FUZZ_STATS")       # a file to append "METHOD path status" lines to


@pytest.fixture(scope="module")
def fuzz_server(tmp_path_factory):
    env = {"ACV_MAX_UPLOAD_BYTES": "100000", "ACV_IDENT_QUEUE_SIZE": "2", "ACV_MAX_SESSIONS": "200"}
    with running_server(tmp_path_factory.mktemp("acv-fuzz"), viser=False, env=env) as s:
        yield s
        assert s.proc.poll() is None, "the server died under the fuzz:\n" + s.log()[-3000:]
        assert httpx.get(s.url("/api/health"), timeout=10).status_code == 200


@pytest.fixture(scope="module")
def api_schema(fuzz_server):
    return schemathesis.openapi.from_url(fuzz_server.url("/openapi.json"), timeout=30)


schema = schemathesis.pytest.from_fixture("api_schema")


@schema.parametrize()
@settings(max_examples=EXAMPLES, deadline=None, derandomize=True, phases=[Phase.explicit, Phase.generate],
          suppress_health_check=list(HealthCheck))
def test_no_server_errors(case, fuzz_server):
    r = case.call_and_validate(base_url=fuzz_server.base_url, headers=fuzz_server.headers("instructor"),
                               checks=[not_a_server_error], timeout=30)
    if STATS:
        with open(STATS, "a") as f:
            f.write(f"{case.operation.method.upper()} {case.operation.path} {r.status_code}\n")
