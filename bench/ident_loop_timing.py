"""Does the real-time loop keep its timing while identification work runs?  A real server process
with N sessions at 50 Hz: tick lateness (from /api/health) over a quiet window, a window in which
an EKF job runs in its worker process, and a window in which a large trial log is uploaded back to
back (streamed by the server, parsed in its parser process).

    python -m bench.ident_loop_timing [--sessions 20] [--window-s 10] [--big-duration-s 3000]
"""
from __future__ import annotations

import argparse
import contextlib
import io
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from servers import start_server  # noqa: E402

from sim.cli import main as acv_sim  # noqa: E402


def make_log(path: Path, args: list[str]) -> Path:
    with contextlib.redirect_stdout(io.StringIO()):
        assert acv_sim(["zigzag", *args, "--out", str(path)]) == 0
    return path


def loop_window(srv, seconds: float) -> dict:
    h0 = httpx.get(srv.url("/api/health"), timeout=10).json()["loop"]
    time.sleep(seconds)
    h = httpx.get(srv.url("/api/health"), params={"last_s": seconds}, timeout=10).json()["loop"]
    return {"p50": h["lateness_ms"]["p50"], "p99": h["lateness_ms"]["p99"], "max": h["lateness_ms"]["max"],
            "overruns": h["overruns"] - h0["overruns"], "skipped": h["skipped"] - h0["skipped"],
            "ticks": h["ticks"] - h0["ticks"]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sessions", type=int, default=20)
    p.add_argument("--window-s", type=float, default=10.0)
    p.add_argument("--big-duration-s", type=float, default=3000.0, help="length of the large log [s] at 25 Hz")
    p.add_argument("--no-record", action="store_true")
    a = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        logs = [make_log(d / f"z{i}.csv", [m, "--duration-s", "60", "--seed", str(i)])
                for i, m in enumerate(("10", "20", "15"))]
        big = make_log(d / "big.csv", ["10", "--duration-s", str(a.big_duration_s), "--log-hz", "25"])
        srv = start_server(d / "data", viser=False, env={"ACV_MAX_UPLOAD_BYTES": str(200 * 1024 * 1024)})
        try:
            H = srv.headers()
            for _ in range(a.sessions):
                httpx.post(srv.url("/api/sessions"), json={}, headers=H).raise_for_status()
            ids = [httpx.post(srv.url("/api/trials"), files={"file": (q.name, q.read_bytes())}, headers=H,
                              timeout=60).json()["id"] for q in logs]
            time.sleep(2.0)
            quiet = loop_window(srv, a.window_s)
            job = httpx.post(srv.url("/api/identifications"), headers=H, json={
                "trial_ids": ids, "method": "ekf", "options": {"prior_std": {"N_Hbeta": 1e-3}, "passes": 6}}).json()
            while httpx.get(srv.url(f"/api/identifications/{job['id']}"), headers=H).json()["status"] == "queued":
                time.sleep(0.1)
            busy_job = loop_window(srv, a.window_s)
            final = httpx.get(srv.url(f"/api/identifications/{job['id']}"), headers=H).json()
            job_state = f"{final['status']} at {final['progress']:.2f} when its window ended"
            while final["status"] in ("queued", "running"):
                time.sleep(0.5)
                final = httpx.get(srv.url(f"/api/identifications/{job['id']}"), headers=H).json()
            up = []
            data = big.read_bytes()
            size_mb = len(data) / 1e6

            def upload_big():
                t_end = time.monotonic() + a.window_s
                k = 0
                while time.monotonic() < t_end:
                    k += 1
                    t0 = time.monotonic()
                    body = f"# copy: {k}\n".encode() + data         # distinct bytes: parsed every time
                    r = httpx.post(srv.url("/api/trials"), files={"file": (big.name, body)}, headers=H, timeout=300)
                    up.append((r.status_code, r.json().get("rows"), time.monotonic() - t0))

            th = threading.Thread(target=upload_big)
            th.start()
            busy_upload = loop_window(srv, a.window_s)
            th.join()
        finally:
            srv.stop()
    rows = ["| window | ticks | lateness p50 [ms] | p99 [ms] | max [ms] | overruns | skipped |",
            "|---|---:|---:|---:|---:|---:|---:|"]
    for name, w in (("quiet", quiet), ("EKF job running (worker process)", busy_job),
                    ("large uploads back to back (parser process)", busy_upload)):
        rows.append(f"| {name} | {w['ticks']} | {w['p50']:.3f} | {w['p99']:.3f} | {w['max']:.2f} | {w['overruns']} | {w['skipped']} |")
    codes = sorted({c for c, _, _ in up})
    mean_s = sum(t for _, _, t in up) / max(1, len(up))
    body = "\n".join([
        f"Real server process, {a.sessions} sessions at 50 Hz, windows of {a.window_s:.0f} s (tick lateness from "
        f"/api/health).  EKF job: 3 zig-zags of 60 s, 6 passes, in its worker process; the job was {job_state}.  "
        f"Uploads: {len(up)} uploads of a {size_mb:.1f} MB trial log ({up[0][1] if up else '?'} rows, HTTP {codes}, "
        f"{mean_s:.2f} s each to stream, parse and store), parsed with sim.triallog in the server's parser process.  "
        "Noisy: other helpers share the 2 cores.",
        "", *rows])
    print(body)
    if not a.no_record:
        from bench._record import record
        record("ident-loop-timing", body, "python -m bench.ident_loop_timing " + " ".join(argv or sys.argv[1:]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
