"""API fuzz: schemathesis against the running service's OpenAPI (tests/test_app_fuzz.py with more
examples per operation); prints and records the status codes per operation and any 5xx.

    python -m bench.fuzz_api [--examples 60]
"""
from __future__ import annotations

import argparse
import collections
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--examples", type=int, default=60, help="examples per operation (default 60)")
    p.add_argument("--no-record", action="store_true", help="do not write docs/benchmarks.md")
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        stats = Path(d) / "stats.txt"
        env = {**os.environ, "ACV_FUZZ_EXAMPLES": str(a.examples), "ACV_FUZZ_STATS": str(stats)}
        t0 = time.monotonic()
        r = subprocess.run([sys.executable, "-m", "pytest", "tests/test_app_fuzz.py", "-q", "-p", "no:cacheprovider"],
                           cwd=ROOT, env=env, capture_output=True, text=True)
        wall = time.monotonic() - t0
        lines = stats.read_text().split("\n") if stats.exists() else []
    per = collections.defaultdict(collections.Counter)
    for ln in filter(None, lines):
        m, path, code = ln.rsplit(" ", 2)
        per[f"{m} {path}"][int(code)] += 1
    n = sum(sum(c.values()) for c in per.values())
    n5 = sum(v for c in per.values() for k, v in c.items() if k >= 500)
    tail = r.stdout.strip().splitlines()[-1] if r.stdout.strip() else r.stderr[-500:]
    rows = ["| operation | requests | status codes |", "|---|---:|---|"]
    for op in sorted(per):
        c = per[op]
        rows.append(f"| `{op}` | {sum(c.values())} | " + ", ".join(f"{k}: {v}" for k, v in sorted(c.items())) + " |")
    body = "\n".join([
        f"schemathesis {__import__('schemathesis').__version__} against a real server process, instructor token, "
        f"{a.examples} examples per operation (derandomised), check `not_a_server_error`.", "",
        f"Result: **{n} requests over {len(per)} operations, {n5} responses 5xx**; pytest: `{tail}`; "
        f"{wall:.0f} s wall (noisy: other helpers share the 2 cores).", "", *rows])
    print(body)
    if not a.no_record:
        from bench._record import record
        record("api-fuzz", body, f"python -m bench.fuzz_api --examples {a.examples}")
    return 0 if r.returncode == 0 and n5 == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
