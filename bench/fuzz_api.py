"""API fuzz: schemathesis (--checks all) against the running service's OpenAPI (tests/test_app_fuzz.py
with more examples per operation); prints and records the status codes per operation, any 5xx and
every failure the checks found.

    python -m bench.fuzz_api [--examples 60]
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import re
import subprocess
import sys
import tempfile
import time
import urllib.parse
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--examples", type=int, default=60, help="examples per operation (default 60)")
    p.add_argument("--no-record", action="store_true", help="do not write docs/benchmarks.md")
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        har = Path(d) / "fuzz.har"
        env = {**os.environ, "ACV_FUZZ_EXAMPLES": str(a.examples), "ACV_FUZZ_HAR": str(har)}
        t0 = time.monotonic()
        r = subprocess.run([sys.executable, "-m", "pytest", "tests/test_app_fuzz.py", "-q", "-p", "no:cacheprovider"],
                           cwd=ROOT, env=env, capture_output=True, text=True)
        wall = time.monotonic() - t0
        entries = json.loads(har.read_text())["log"]["entries"] if har.exists() else []
    per = collections.defaultdict(collections.Counter)
    for e in entries:
        path = urllib.parse.urlsplit(e["request"]["url"]).path
        per[f"{e['request']['method']} {path_template(path)}"][int(e["response"]["status"])] += 1
    n = sum(sum(c.values()) for c in per.values())
    n5 = sum(v for c in per.values() for k, v in c.items() if k >= 500)
    out = r.stdout + r.stderr
    failures = sorted(set(re.findall(r"(ST\d{3} [A-Za-z -]+?): (\d+)", out)))
    tail = r.stdout.strip().splitlines()[-1] if r.stdout.strip() else r.stderr[-500:]
    rows = ["| operation | requests | status codes |", "|---|---:|---|"]
    for op in sorted(per):
        c = per[op]
        rows.append(f"| `{op}` | {sum(c.values())} | " + ", ".join(f"{k}: {v}" for k, v in sorted(c.items())) + " |")
    found = "; ".join(f"{name}: {k}" for name, k in failures) or "none"
    body = "\n".join([
        f"schemathesis {__import__('schemathesis').__version__} (its command line, `--checks all`, phases "
        f"examples, coverage, fuzzing, stateful; exceptions in tests/schemathesis.toml) against a real server "
        f"process, instructor token, {a.examples} examples per operation, seed 1.", "",
        f"Result: **{n} requests over {len(per)} method and path pairs (the unsupported-method probes included), {n5} responses 5xx; failures found by the checks: "
        f"{found}**; pytest: `{tail}`; {wall:.0f} s wall.", "", *rows])
    print(body)
    if r.returncode != 0:
        print(out[-6000:], file=sys.stderr)
    if not a.no_record:
        from bench._record import record
        record("api-fuzz", body, f"python -m bench.fuzz_api --examples {a.examples}")
    return 0 if r.returncode == 0 and n5 == 0 and not failures else 1


def path_template(path: str) -> str:
    """/api/sessions/abc/wind -> /api/sessions/{id}/wind: group the requests by operation."""
    parts = path.split("/")
    known = {"api", "sessions", "trials", "identifications", "models", "wind", "scenario", "health", "config",
             "cancel", "events", "report", "figures", "file", "track.csv", "whoami", "score", "pause", "resume",
             "reset", "reposition", "recordings", "exercises", "telemetry", "freeze", ""}
    out = []
    for i, s in enumerate(parts):
        out.append(s if s in known or i < 2 else "{id}")
    return "/".join(out)


if __name__ == "__main__":
    sys.exit(main())
