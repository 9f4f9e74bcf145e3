"""Telemetry benchmark (issue 15; not a test): how fast one stream's filter goes, and whether the
real-time loop keeps its timing while streams run.

1. Filter alone (this process, one core): ident.online.OnlineIdentifier.add over a long noisy trial
   (a 15/15 zig-zag of --trial-s seconds, 10 Hz, 6 free coefficients, compiled kernel): samples
   per second.
2. One stream through a real server (``python -m app``): the trial sent over /ws/telemetry as fast
   as the protocol's limits allow (1000 rows a message, under 50 messages a second), from the
   first message to the estimate of its last sample (read on the same socket): samples per second
   end to end (WebSocket, checks, trial file, pipe, filter process, estimates back).
3. Loop timing: a real server with N training sessions (one WebSocket client each, a command every
   0.5 s, as bench/bench_load.py), tick lateness p50/p99/max from /api/health over a window
   without streams, then over a window with S telemetry streams at real time (10 Hz each,
   ident.stream_client at --speed 1; their filters and the advisor in their own processes).

    python -m bench.bench_telemetry [--sessions 100] [--streams 4] [--window-s 30] [--no-record]

Goals (issue 15): at least 2000 samples/s (200 x real time at 10 Hz) for one stream; p99 tick
lateness under 5 ms with 100 sessions and 4 streams. The clients run on the same machine.
"""
from __future__ import annotations

import argparse
import asyncio
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))

from servers import INSTRUCTOR, start_server  # noqa: E402

FREE = ["Y_Hv", "N_Hv", "N_Hr", "C_R2", "C_R3", "X_Hu"]
OPTIONS = {"free": FREE, "control_delay_s": 0.01}


def long_trial(duration_s: float = 600.0):
    """A 15/15 zig-zag and a 25 deg turning circle in wind, each ``duration_s`` long (noisy, 10 Hz)."""
    from ident.trials import STEADY_WIND, turning_trial, zigzag_trial
    from sim.modelfile import default_model
    from sim.noise import NoiseModel
    m = default_model()
    a = NoiseModel(seed=1).apply(zigzag_trial(m, 15.0, duration_s=duration_s))
    b = NoiseModel(seed=2).apply(turning_trial(m, 25.0, wind=STEADY_WIND, duration_s=duration_s))
    return a, b


def rows_of(log, t_offset: float = 0.0) -> tuple[list, list]:
    from ident.stream_client import rows_of as r
    cols, rows = r(log)
    for x in rows:
        x["time_s"] += t_offset
    return cols, rows


def filter_alone(logs) -> dict:
    from ident.online import OnlineIdentifier, parse_sample
    from sim.modelfile import default_model
    cols, rows = rows_of(logs[0])
    oi = OnlineIdentifier(default_model(), OPTIONS, cols)
    parsed, last = [], None
    for r in rows:
        parsed.append(parse_sample(r, oi.columns, last))
        last = parsed[-1]["time_s"]
    for r in parsed[:50]:                      # the kernel compiled and the filter started
        oi.add(r)
    t0 = time.perf_counter()
    for r in parsed[50:]:
        oi.add(r)
    el = time.perf_counter() - t0
    t1 = time.perf_counter()
    est = oi.estimate()
    return {"samples": len(parsed) - 50, "s": el, "per_s": (len(parsed) - 50) / el,
            "estimate_ms": 1e3 * (time.perf_counter() - t1), "error": est["error"]}


def through_server(srv, logs) -> dict:
    import json
    from websockets.sync.client import connect
    cols, rows = rows_of(logs[0])
    with connect(srv.ws_url(f"/ws/telemetry?token={INSTRUCTOR}"), max_size=2 ** 22) as ws:
        ws.send(json.dumps({"type": "start", "name": "bench", "options": OPTIONS, "columns": cols}))
        started = json.loads(ws.recv(timeout=120))
        assert started["type"] == "started", started
        t0 = time.perf_counter()
        for i in range(0, len(rows), 150):      # under 64 KiB a message
            ws.send(json.dumps({"type": "samples", "rows": rows[i:i + 150]}))
            time.sleep(0.021)                   # under the 50 messages a second
        ws.send(json.dumps({"type": "end"}))
        t_last = rows[-1]["time_s"]
        while True:                             # until the estimate of the last sample
            m = json.loads(ws.recv(timeout=300))
            if m["type"] == "estimate" and m.get("t_s") == t_last:
                break
        el = time.perf_counter() - t0
    return {"samples": len(rows), "s": el, "per_s": len(rows) / el}


def loop_windows(n_sessions: int, n_streams: int, window_s: float, logs) -> dict:
    from bench.bench_load import phase
    from ident.stream_client import stream_log
    with tempfile.TemporaryDirectory(prefix="acv-bench-telemetry-") as d:
        srv = start_server(Path(d), viser=True, extra_args=("--max-sessions", str(max(n_sessions, 10))), timeout=180)
        try:
            hdr = srv.headers()
            sessions = [httpx.post(srv.url("/api/sessions"), json={"name": f"b{i}"}, headers=hdr, timeout=30).json()
                        for i in range(n_sessions)]
            quiet = asyncio.run(phase(srv, sessions, window_s))
            stop, errors = threading.Event(), []

            def one(k):
                try:
                    stream_log(srv.ws_url(""), INSTRUCTOR, logs[k % 2], speed=1.0, name=f"bench {k}",
                               options=OPTIONS, stop=stop)
                except Exception as e:  # noqa: BLE001 - reported
                    errors.append(f"{type(e).__name__}: {e}")

            threads = [threading.Thread(target=one, args=(k,), daemon=True) for k in range(n_streams)]
            for t in threads:
                t.start()
            t_end = time.monotonic() + 180
            while time.monotonic() < t_end:       # every stream's filter up and estimating
                lst = httpx.get(srv.url("/api/telemetry"), headers=hdr, timeout=30).json()
                if sum(1 for s in lst if s["state"] == "running" and s.get("estimate", {}).get("t_s")) == n_streams:
                    break
                time.sleep(0.5)
            streaming = asyncio.run(phase(srv, sessions, window_s))
            lst = httpx.get(srv.url("/api/telemetry"), headers=hdr, timeout=30).json()
            running = sum(s["state"] == "running" for s in lst)
            stop.set()                            # the senders end their streams
            for t in threads:
                t.join(60)
        finally:
            srv.stop()
    return {"quiet": quiet, "streaming": streaming, "running_at_end": running, "errors": errors}


def uptime() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sessions", type=int, default=100)
    p.add_argument("--streams", type=int, default=4)
    p.add_argument("--window-s", type=float, default=30.0)
    p.add_argument("--trial-s", type=float, default=600.0, help="length of the streamed trial [s]")
    p.add_argument("--no-record", action="store_true")
    a = p.parse_args(argv)
    load0 = uptime()
    print("load before:", load0, flush=True)
    logs = long_trial(a.trial_s)
    fa = filter_alone(logs)
    print(f"filter alone: {fa['samples']} samples in {fa['s']:.2f} s = {fa['per_s']:.0f} samples/s "
          f"({fa['per_s'] / 10:.0f} x real time at 10 Hz); estimate() {fa['estimate_ms']:.2f} ms; error {fa['error']}",
          flush=True)
    with tempfile.TemporaryDirectory(prefix="acv-bench-telemetry-") as d:
        srv = start_server(Path(d), viser=False, timeout=180)
        try:
            ts = through_server(srv, logs)
        finally:
            srv.stop()
    print(f"one stream through the server: {ts['samples']} samples in {ts['s']:.2f} s = {ts['per_s']:.0f} samples/s "
          f"({ts['per_s'] / 10:.0f} x real time at 10 Hz)", flush=True)
    lw = loop_windows(a.sessions, a.streams, a.window_s, logs)
    q, s = lw["quiet"], lw["streaming"]
    for name, r in (("no stream", q), (f"{a.streams} streams", s)):
        print(f"{a.sessions} sessions, {name}: tick lateness p50 {r['lateness_p50']:.3f} p99 {r['lateness_p99']:.3f} "
              f"max {r['lateness_max']:.2f} ms, overruns {r['overruns']}, skipped {r['skipped']}, "
              f"cmd->state p50 {r['lat_p50']:.1f} p99 {r['lat_p99']:.1f} ms", flush=True)
    print(f"streams running at the end of the window: {lw['running_at_end']}; errors: {lw['errors'][:3]}")
    load1 = uptime()
    print("load after:", load1, flush=True)
    if not a.no_record:
        from bench._record import record
        body = "\n".join([
            f"Load before: `{load0}`; after: `{load1}`.", "",
            "| measure | figure | goal |", "|---|---|---|",
            f"| filter alone (OnlineIdentifier.add, one core, {fa['samples']} samples, 6 free, compiled) | "
            f"{fa['per_s']:.0f} samples/s ({fa['per_s'] / 10:.0f} x real time at 10 Hz) | >= 2000 samples/s |",
            f"| one stream through the server (WebSocket to the estimate of its last sample, {ts['samples']} samples) | "
            f"{ts['per_s']:.0f} samples/s ({ts['per_s'] / 10:.0f} x real time) | >= 2000 samples/s |",
            f"| tick lateness p50 / p99 / max, {a.sessions} sessions, no stream | {q['lateness_p50']:.3f} / "
            f"{q['lateness_p99']:.3f} / {q['lateness_max']:.2f} ms (overruns {q['overruns']}, skipped {q['skipped']}) | |",
            f"| tick lateness p50 / p99 / max, {a.sessions} sessions, {a.streams} streams at 10 Hz | {s['lateness_p50']:.3f} / "
            f"{s['lateness_p99']:.3f} / {s['lateness_max']:.2f} ms (overruns {s['overruns']}, skipped {s['skipped']}) | "
            "p99 < 5 ms |",
            f"| command to state p50 / p99, no stream / {a.streams} streams | {q['lat_p50']:.1f} / {q['lat_p99']:.1f} ms; "
            f"{s['lat_p50']:.1f} / {s['lat_p99']:.1f} ms | |", "",
            f"Windows of {a.window_s:g} s; the {a.sessions} session clients, the stream senders and the server share "
            f"the machine's {__import__('os').cpu_count()} cores with whatever else runs (see the load)."
            + (f" Stream errors: {lw['errors'][:3]}." if lw["errors"] else "")])
        record("telemetry", body, "python -m bench.bench_telemetry " + " ".join(argv or sys.argv[1:]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
