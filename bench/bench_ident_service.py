"""An identification job in the service, from POST to done (issue 14's service goal).

A real server process (tests/servers.py, no viser); the four trials of ident.trials.fit_set
(5/5, 15/15, 25/25 zig-zags and a 25 deg turning circle in 10 m/s from 45 deg; default model,
default noise, seeds 0..3) uploaded; an EKF job with default options on three of them, the 15/15
zig-zag held out (so the worker validates on it), experiment advice (the worker always runs it)
and the report.  Timed from the POST to the status "done" (polled every 50 ms), with the
progress reported on the way (fraction, message, time) to show how the bar follows the time.

    python -m bench.bench_ident_service [--repeat 2] [--no-record]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from servers import start_server  # noqa: E402


def make_logs(d: Path) -> list[Path]:
    from ident.trials import fit_set
    from sim.modelfile import default_model
    from sim.noise import NoiseModel
    from sim.triallog import write_trial_log
    out = []
    for lg, name in zip(fit_set(default_model(), noise=NoiseModel(), seed=0), ("zz5", "zz15", "zz25", "turn25wind")):
        p = d / f"{name}.csv"
        write_trial_log(lg, p)
        out.append(p)
    return out


def run_job(srv, fit_ids, held_ids) -> dict:
    H = srv.headers()
    t0 = time.perf_counter()
    r = httpx.post(srv.url("/api/identifications"), headers=H, timeout=30,
                   json={"trial_ids": fit_ids, "method": "ekf", "options": {}, "held_out_trial_ids": held_ids})
    r.raise_for_status()
    jid = r.json()["id"]
    trace, last = [], None
    while True:
        j = httpx.get(srv.url(f"/api/identifications/{jid}"), headers=H, timeout=30).json()
        now = time.perf_counter() - t0
        key = (round(j.get("progress") or 0.0, 2), j.get("message"))
        if key != last:
            trace.append((now, j.get("progress") or 0.0, j.get("message") or ""))
            last = key
        if j["status"] in ("done", "failed", "cancelled"):
            break
        time.sleep(0.05)
    return {"status": j["status"], "s": time.perf_counter() - t0, "trace": trace, "error": j.get("error"),
            "elapsed_ident_s": ((j.get("summary") or {}).get("elapsed_s"))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeat", type=int, default=2)
    p.add_argument("--no-record", action="store_true")
    p.add_argument("--env", action="append", default=[], metavar="NAME=VALUE",
                   help="environment of the server (e.g. OPENBLAS_NUM_THREADS=1)")
    a = p.parse_args(argv)
    env = {"ACV_MAX_UPLOAD_BYTES": str(50 * 1024 * 1024), "ACV_IDENT_WORKERS": "1"}
    env.update(dict(e.split("=", 1) for e in a.env))
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        logs = make_logs(d)
        srv = start_server(d / "data", viser=False, env=env)
        try:
            ids = []
            for pth in logs:
                r = httpx.post(srv.url("/api/trials"), files={"file": (pth.name, pth.read_bytes(), "text/csv")},
                               headers=srv.headers(), timeout=60)
                r.raise_for_status()
                ids.append(r.json()["id"])
            fit, held = [ids[0], ids[2], ids[3]], [ids[1]]
            runs = [run_job(srv, fit, held) for _ in range(a.repeat)]
        finally:
            srv.stop()
    load1 = os.getloadavg()
    best = min(runs, key=lambda r: r["s"])
    lines = [f"Service: EKF job (default options) on 3 of ident.trials.fit_set's four trials (default model and "
             f"noise), the 15/15 zig-zag held out (validation), experiment advice and the report, from POST "
             f"to done: " + ", ".join(f"{r['s']:.1f} s ({r['status']})" for r in runs)
             + f"; best {best['s']:.1f} s, of which identify() {best['elapsed_ident_s'] or 0:.1f} s.  Load average "
             f"{load0[0]:.2f} before, {load1[0]:.2f} after (2 cores).  Server environment: "
             + (", ".join(a.env) if a.env else "as inherited (BLAS threads unset)") + ".", "",
             "Progress on the way (best run): time [s], fraction, message:", ""]
    lines += [f"    {t:6.2f}  {f:5.3f}  {m}" for t, f, m in best["trace"]]
    body = "\n".join(lines)
    print(body)
    if not a.no_record:
        from bench._record import record
        record("ident-service", body, "python -m bench.bench_ident_service")
    return 0 if all(r["status"] == "done" for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
