"""Fuzz: schemathesis (its command line, every check: ``--checks all``) generates requests from
the app's own OpenAPI (every operation, bodies, path and query parameters, multipart uploads;
the coverage, fuzzing and stateful phases) against a real server process, with the instructor
token.  It must find nothing: no 5xx, no answer outside the documented status codes, no body
outside its documented schema, no valid request refused, no invalid one accepted; and the
server must stay up.  The exceptions, each with its reason, are in tests/schemathesis.toml.

Bounded: ACV_FUZZ_EXAMPLES examples per operation (default 12; bench/fuzz_api.py runs more and
records the result in docs/benchmarks.md); a fixed seed, so a failure reproduces.
ACV_FUZZ_HAR: a path for schemathesis' HAR record of every request and answer (bench/fuzz_api.py).
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import httpx

from servers import running_server

EXAMPLES = int(os.environ.get("ACV_FUZZ_EXAMPLES", "12"))
HAR = os.environ.get("ACV_FUZZ_HAR")
CONFIG = Path(__file__).with_name("schemathesis.toml")
ENV = {"ACV_MAX_UPLOAD_BYTES": "100000", "ACV_IDENT_QUEUE_SIZE": "2", "ACV_MAX_SESSIONS": "200"}


def schemathesis_command(base_url: str, token: str, examples: int, har: str | None = None) -> list[str]:
    cli = Path(sys.executable).with_name("schemathesis")
    cmd = [str(cli) if cli.exists() else "schemathesis", "--no-color", "--config-file", str(CONFIG),
           "run", f"{base_url}/openapi.json", "--checks", "all",
           "--header", f"Authorization: Bearer {token}",
           "--max-examples", str(examples), "--seed", "1", "--request-timeout", "30"]
    if har:
        cmd += ["--report", "har", "--report-har-path", har]
    return cmd


def test_schemathesis_all_checks(tmp_path):
    with running_server(tmp_path / "data", viser=False, env=ENV) as s:
        r = subprocess.run(schemathesis_command(s.base_url, s.instructor_token, EXAMPLES, HAR),
                           capture_output=True, text=True, timeout=1200, cwd=tmp_path)
        alive = s.proc.poll() is None
        health = httpx.get(s.url("/api/health"), timeout=10).status_code if alive else None
        log = s.log()
    out = r.stdout + r.stderr
    assert alive and health == 200, "the server died under the fuzz:\n" + log[-3000:]
    assert r.returncode == 0, "schemathesis --checks all found failures:\n" + out[-12000:]
    assert "failures" not in out.splitlines()[-1] or " 0 failures" in out.splitlines()[-1], out[-3000:]
