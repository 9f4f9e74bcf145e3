"""The event loop while recordings' tracks are fetched (issue 22, item 3): a real server with a 4 h
recording (144,000 rows, written into its store before it starts); two clients loop on
``GET /api/recordings/{id}/track.json`` (or ``track.csv``) while a trainee's WebSocket sends a
command every 0.2 s and times its acknowledgement (the first state with its ``ack_seq``), and a
third client times ``GET /api/health``.  Phases: nothing fetched (baseline), track.json by
default (decimated to 20,000 rows), track.json whole (``?max_rows=200000``: all 144,000 rows, the
size the issue measured), track.csv (streamed).

    python bench/bench_track_loop.py [--phase-s 15] [--no-record]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np
from websockets.sync.client import connect

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))

from servers import start_server  # noqa: E402


def write_recording(data_dir: Path, hours: float = 4.0) -> str:
    from app.core.store import Store
    from app.training.recordings import CHUNK_DTYPE
    store = Store(data_dir / "acv.sqlite")
    n = int(hours * 36000)
    t = 0.1 * np.arange(n)
    rows = np.zeros(n, dtype=CHUNK_DTYPE)
    rows["t"], rows["x"], rows["y"] = t, 15.0 * t, 500.0 * np.sin(t / 300.0)
    rows["psi"], rows["u"], rows["v"] = 0.001 * t, 15.0 + 3.0 * np.sin(t / 60.0), 0.5 * np.sin(t / 10.0)
    rows["pitch_p"] = rows["pitch_s"] = 0.8
    rows["wind_speed"] = 8.0
    rid = "b" * 16
    with store.transaction() as db:
        db.execute("INSERT INTO recordings (id, session_id, name, exercise, model_id, meta_json, started_at, "
                   "ended_at, end_reason, rows, t_start, t_end, bytes) VALUES (?, 'bench', 'bench', NULL, "
                   "'default', '{}', ?, ?, 'bench', ?, 0, ?, ?)",
                   (rid, time.time() - t[-1], time.time(), n, float(t[-1]), rows.nbytes))
        for k, lo in enumerate(range(0, n, 5000)):
            part = rows[lo:lo + 5000]
            db.execute("INSERT INTO recording_chunks (recording_id, seq, t0, rows, data) VALUES (?, ?, ?, ?, ?)",
                       (rid, k, float(part["t"][0]), len(part), part.tobytes()))
    store.close()
    return rid


def stats(xs: list[float]) -> str:
    if not xs:
        return "–"
    a = np.sort(np.asarray(xs)) * 1e3
    return f"{np.median(a):.1f} / {np.percentile(a, 99):.1f} / {a[-1]:.1f}"


def phase(srv, sid: str, token: str, path: str | None, seconds: float) -> dict:
    stop = threading.Event()
    fetched, sizes = [0], []

    def fetcher():
        with httpx.Client(timeout=120, headers=srv.headers("trainee")) as c:
            while not stop.is_set():
                r = c.get(srv.url(path))
                r.raise_for_status()
                fetched[0] += 1
                sizes.append(len(r.content))

    health = []

    def prober():
        with httpx.Client(timeout=60) as c:
            while not stop.is_set():
                t0 = time.perf_counter()
                c.get(srv.url("/api/health")).raise_for_status()
                health.append(time.perf_counter() - t0)
                time.sleep(0.1)

    threads = [threading.Thread(target=prober)] + ([threading.Thread(target=fetcher) for _ in range(2)] if path else [])
    for th in threads:
        th.start()
    acks = []
    with connect(srv.ws_url(f"/ws/sessions/{sid}?token={token}"), open_timeout=10) as ws:
        seq, t_end = 0, time.monotonic() + seconds
        while time.monotonic() < t_end:
            seq += 1
            t0 = time.perf_counter()
            ws.send(json.dumps({"type": "command", "seq": seq, "rudder_deg": 5.0 * (seq % 3)}))
            while True:
                m = json.loads(ws.recv(timeout=30))
                if m.get("type") == "state" and (m.get("ack_seq") or -1) >= seq:
                    acks.append(time.perf_counter() - t0)
                    break
            time.sleep(0.2)
    stop.set()
    for th in threads:
        th.join()
    return {"ack": acks, "health": health, "fetched": fetched[0],
            "size": (sum(sizes) / len(sizes)) if sizes else 0}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--phase-s", type=float, default=15.0)
    p.add_argument("--no-record", action="store_true")
    p.add_argument("--record-name", default="track-loop", help="section of docs/benchmarks.md")
    a = p.parse_args(argv)
    load0 = os.getloadavg()
    rows = []
    with tempfile.TemporaryDirectory() as d:
        data = Path(d) / "data"
        data.mkdir()
        rid = write_recording(data)
        srv = start_server(data, viser=False)
        try:
            s = httpx.post(srv.url("/api/sessions"), json={"name": "bench"}, headers=srv.headers("trainee"),
                           timeout=30).json()
            for label, path in (("nothing fetched", None),
                                ("track.json (default: 18,000 of 144,000 rows)", f"/api/recordings/{rid}/track.json"),
                                ("track.json whole (?max_rows=200000: 144,000 rows)",
                                 f"/api/recordings/{rid}/track.json?max_rows=200000"),
                                ("track.csv (streamed, 144,000 rows)", f"/api/recordings/{rid}/track.csv")):
                r = phase(srv, s["id"], s["control_token"], path, a.phase_s)
                rows.append((label, r))
                print(f"{label}: ack p50/p99/max {stats(r['ack'])} ms, health {stats(r['health'])} ms, "
                      f"{r['fetched']} fetched, {r['size'] / 2**20:.2f} MiB each", flush=True)
        finally:
            srv.stop()
    load1 = os.getloadavg()
    body = "\n".join([
        "A real server (`--no-viser`), a 4 h recording (144,000 rows) in its store; per phase "
        f"{a.phase_s:g} s: two clients loop on the route, a trainee's WebSocket sends a command every "
        "0.2 s and times its acknowledgement, a third client times `GET /api/health` every 0.1 s. "
        f"Load average before {load0[0]:.2f}, after {load1[0]:.2f} (2 cores shared with other work).", "",
        "| fetched in a loop by 2 clients | command ack p50 / p99 / max [ms] | /api/health p50 / p99 / max [ms] | answers | size [MiB] |",
        "|---|---|---|---:|---:|",
        *[f"| {label} | {stats(r['ack'])} | {stats(r['health'])} | {r['fetched']} | {r['size'] / 2**20:.2f} |"
          for label, r in rows], "",
        "Before (issue 22): the 4 h track.json was made on the event loop, 9.3 MiB in 1.9 s; with two "
        "clients looping on it for 15 s a command waited up to 4.9 s for its acknowledgement."])
    print(body)
    if not a.no_record:
        from bench._record import record
        record(a.record_name, body, "python bench/bench_track_loop.py " + " ".join(argv or sys.argv[1:]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
