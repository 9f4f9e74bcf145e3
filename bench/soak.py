"""Soak of the whole service (not a test): steering clients, uploads and identification jobs for
a long time, with every process's memory sampled.

Starts a real server process (``python -m app``, 50 Hz physics, 20 Hz streams, the viser scene
on) on free ports, creates N sessions and connects one WebSocket client per session, each sending
a rudder or pitch command COMMANDS_PER_S times a second; meanwhile an identification job runs all
the time (EKF on three zig-zags, a new one when the last ended), a trial log is uploaded every
UPLOAD_PERIOD_S and the oldest extra one deleted, and wind scenarios are set now and then.
Every SAMPLE_S the resident memory (VmRSS) of every process of the server's tree is read from
/proc.  Long-lived processes (alive from the first to the last sample: the server, the physics
process, the trial parser, ...) must stay flat: the figure is the growth of their largest sample
after the warm-up over their sample at the end of the warm-up.  Short-lived ones (the job
workers) are summarised by their count and largest memory before and after the warm-up.
Bounded: it stops by itself after --minutes.

    python -m bench.soak [--minutes 30] [--warmup-min 5] [--clients 100] [--exercise ID] [--record-name NAME] [--no-record]

Telemetry phase (issue 22): ``--telemetry-minutes M`` runs it instead of the above -- one fast
telemetry stream after another for M minutes (a 950 s trial, 9,500 samples, sent as fast as the
protocol's limits allow: 150 rows a message, under 50 messages a second; ended; the next), while
--telemetry-pages clients poll as the identification page does (the list every 3 s, the newest
stream every 2 s with ?since=, an ended one no more once it is settled: a Python client, not a
browser) and --clients trainees steer (a command every 0.5 s, as bench/bench_load.py; command
to state latency).  Goals: the server's memory within +10 % of its value at the end of the
warm-up, command-to-state p99 under 60 ms in every minute.

    python -m bench.soak --telemetry-minutes 10 [--warmup-min 2] [--clients 20] [--telemetry-pages 5]

The clients run on the same 2-core machine as the server, so the figures include their CPU use.
"""
from __future__ import annotations

import argparse
import asyncio
import contextlib
import io
import json
import os
import random
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import websockets

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))

from servers import start_server  # noqa: E402

from bench.bench_load import IdentJobs  # noqa: E402

COMMANDS_PER_S = 5.0
UPLOAD_PERIOD_S = 20.0
SAMPLE_S = 10.0


# --- the server's processes, from /proc --------------------------------------------------------

def _children(pid: int) -> list[int]:
    out = []
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{tid}/children") as f:
                out += [int(x) for x in f.read().split()]
    except OSError:
        pass
    return out


def process_tree(root: int) -> list[int]:
    seen, stack = [], [root]
    while stack:
        p = stack.pop()
        if p not in seen:
            seen.append(p)
            stack += _children(p)
    return seen


def rss_mb(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def memory_snapshot(root: int, labels: dict) -> dict[int, float]:
    """RSS [MB] of every process of the server's tree now; names new ones in ``labels``."""
    snap = {}
    for p in process_tree(root):
        m = rss_mb(p)
        if m is not None:
            snap[p] = m
            labels.setdefault(p, label(p, root))
    return snap


def label(pid: int, root: int) -> str:
    if pid == root:
        return "server (uvicorn, FastAPI, viser)"
    try:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        cmd = "?"
    if "resource_tracker" in cmd:
        return "multiprocessing resource tracker"
    if "forkserver" in cmd:
        return "multiprocessing fork server"
    return f"child {pid}: " + (cmd[:60] or "?")


# --- load ----------------------------------------------------------------------------------------

async def steer(url: str, token: str, stop: asyncio.Event, counts: list, idx: int):
    rng = random.Random(idx)
    async with websockets.connect(url, max_size=2**20, open_timeout=60) as ws:
        await ws.send(json.dumps({"type": "auth", "token": token}))

        async def sender():
            seq = 0
            await asyncio.sleep(rng.random() / COMMANDS_PER_S)
            while not stop.is_set():
                seq += 1
                cmd = {"type": "command", "seq": seq}
                if rng.random() < 0.7:
                    cmd["rudder_deg"] = rng.uniform(-30, 30)
                else:
                    cmd["pitch_port"] = cmd["pitch_stbd"] = rng.uniform(-0.5, 1.0)
                await ws.send(json.dumps(cmd))
                counts[1] += 1
                await asyncio.sleep(1.0 / COMMANDS_PER_S)

        task = asyncio.create_task(sender())
        try:
            while not stop.is_set():
                try:
                    await asyncio.wait_for(ws.recv(), 0.5)
                    counts[0] += 1
                except asyncio.TimeoutError:
                    continue
        finally:
            task.cancel()


async def steering(srv, sessions, stop: asyncio.Event, counts: list, errors: list):
    async def one(i, s):
        while not stop.is_set():
            try:
                await steer(srv.ws_url(f"/ws/sessions/{s['id']}"), s["control_token"], stop, counts, i)
            except Exception as e:        # a dropped connection is counted and re-made
                errors.append(f"{type(e).__name__}: {e}")
                await asyncio.sleep(1.0)
    await asyncio.gather(*(one(i, s) for i, s in enumerate(sessions)))


class Uploads:
    """A trial log uploaded every UPLOAD_PERIOD_S (a fresh one each time, so that it is stored),
    the one before it deleted; and a wind scenario set on all sessions every other time."""

    def __init__(self, srv, logs_dir: Path):
        from sim.cli import main as acv_sim
        self.srv, self.stop_event, self.n, self.errors = srv, threading.Event(), 0, []
        self.logs = []
        for i in range(4):
            p = logs_dir / f"up{i}.csv"
            with contextlib.redirect_stdout(io.StringIO()):
                acv_sim(["zigzag", "10", "--duration-s", "30", "--seed", str(100 + i), "--out", str(p)])
            self.logs.append(p.read_text())
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        hdr, last = self.srv.headers(), None
        while not self.stop_event.wait(UPLOAD_PERIOD_S):
            try:
                text = self.logs[self.n % 4] + f"# soak upload {self.n}\n"
                r = httpx.post(self.srv.url("/api/trials"), headers=hdr, timeout=60,
                               files={"file": (f"soak{self.n}.csv", text.encode(), "text/csv")})
                if r.status_code != 201:
                    self.errors.append(f"upload {r.status_code}: {r.text[:200]}")
                else:
                    if last:
                        httpx.delete(self.srv.url(f"/api/trials/{last}"), headers=hdr, timeout=60)
                    last = r.json()["id"]
                if self.n % 2:
                    w = {"wind": {"speed_mps": random.uniform(0, 12), "from_deg": random.uniform(0, 359)}}
                    httpx.post(self.srv.url("/api/scenario"), headers=hdr, json=w, timeout=60)
                self.n += 1
            except httpx.HTTPError as e:
                self.errors.append(f"{type(e).__name__}: {e}")

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop_event.set()
        self.thread.join(60)


# --- the run ----------------------------------------------------------------------------------

def run(minutes: float, warmup_min: float, n_clients: int, exercise: str | None = None) -> dict:
    samples: list[tuple[float, dict[int, float]]] = []
    labels: dict[int, str] = {}
    with tempfile.TemporaryDirectory(prefix="acv-soak-") as d:
        srv = start_server(Path(d) / "data", viser=True,
                           extra_args=("--max-sessions", str(max(n_clients + 10, 20))))
        try:
            hdr = srv.headers("instructor")
            sessions = [httpx.post(srv.url("/api/sessions"), json={"name": f"soak{i}", **({"exercise": exercise} if exercise else {})}, headers=hdr,
                                   timeout=60).json() for i in range(n_clients)]
            counts, ws_errors = [0, 0], []
            stop = asyncio.Event()
            root = srv.proc.pid
            t_end = time.monotonic() + minutes * 60

            async def sampler():
                t0 = time.monotonic()
                while time.monotonic() < t_end:
                    samples.append((time.monotonic() - t0, memory_snapshot(root, labels)))
                    await asyncio.sleep(SAMPLE_S)
                stop.set()

            with IdentJobs(srv, Path(d)) as jobs, Uploads(srv, Path(d)) as ups:
                async def main():
                    await asyncio.gather(sampler(), steering(srv, sessions, stop, counts, ws_errors))
                asyncio.run(main())
            health = httpx.get(srv.url("/api/health"), timeout=30).json()
            alive = srv.proc.poll() is None
            recs = httpx.get(srv.url("/api/recordings"), params={"limit": 1000}, headers=hdr, timeout=60).json()
            disk = sum(f.stat().st_size for f in (Path(d) / "data").glob("acv.sqlite*"))
        finally:
            srv.stop()
    return {"samples": samples, "labels": labels, "states": counts[0], "commands": counts[1],
            "ws_errors": ws_errors, "jobs_started": len(jobs.jobs), "jobs_done": jobs.done,
            "job_errors": jobs.errors, "uploads": ups.n, "upload_errors": ups.errors,
            "health": health, "alive": alive, "minutes": minutes, "warmup_min": warmup_min,
            "clients": n_clients, "exercise": exercise, "recordings": len(recs), "rec_rows": sum(x["rows"] for x in recs),
            "rec_bytes": sum(x["bytes"] for x in recs),
            "rec_hours": sum(x["duration_s"] for x in recs) / 3600.0, "db_bytes": disk}


def summarise(r: dict) -> tuple[str, bool]:
    samples, labels = r["samples"], r["labels"]
    warm = r["warmup_min"] * 60
    first, last = set(samples[0][1]), set(samples[-1][1])
    long_lived = [p for p in first & last if all(p in s for _, s in samples)]
    rows = ["| process | RSS at start [MB] | at end of warm-up [MB] | max after warm-up [MB] | at end [MB] | growth |",
            "|---|---:|---:|---:|---:|---:|"]
    ok = True
    for p in sorted(long_lived, key=lambda p: (p != list(first)[0], p)):
        series = [(t, s[p]) for t, s in samples]
        at_w = [m for t, m in series if t <= warm][-1]
        after = [m for t, m in series if t > warm]
        growth = (max(after) - at_w) / at_w if after else float("nan")
        ok &= growth <= 0.10
        rows.append(f"| {labels[p]} | {series[0][1]:.1f} | {at_w:.1f} | {max(after):.1f} | {series[-1][1]:.1f} "
                    f"| {100 * growth:+.1f} % |")
    short = sorted({p for _, s in samples for p in s} - set(long_lived))
    before = [s[p] for t, s in samples for p in short if p in s and t <= warm]
    after = [s[p] for t, s in samples for p in short if p in s and t > warm]
    loop = r["health"]["loop"]
    text = "\n".join([
        f"{r['clients']} steering clients ({COMMANDS_PER_S:g} commands/s each"
        + (f", every session on the exercise {r['exercise']!r}, scored by the server" if r.get("exercise") else "")
        + f"), an EKF identification job "
        f"running all the time, a trial upload every {UPLOAD_PERIOD_S:g} s (and the one before deleted), "
        f"wind set on all sessions every {2 * UPLOAD_PERIOD_S:g} s; {r['minutes']:g} min, memory (VmRSS) of every "
        f"process of the server's tree every {SAMPLE_S:g} s; the warm-up is the first {r['warmup_min']:g} min.",
        "",
        f"Result: **{'every long-lived process within +10 %' if ok else 'a long-lived process grew more than 10 %'}** "
        f"after the warm-up; server {'up' if r['alive'] else 'DEAD'} at the end; "
        f"{r['commands']} commands sent, {r['states']} state messages received, "
        f"{len(r['ws_errors'])} WebSocket reconnects; jobs {r['jobs_started']} started, {r['jobs_done']} done, "
        f"{len(r['job_errors'])} failed; {r['uploads']} upload rounds, {len(r['upload_errors'])} errors; "
        f"tick lateness p99 {loop['lateness_ms']['p99']:.2f} ms (last window), overruns {loop['overruns']}.",
        "", *rows, "",
        f"Short-lived processes (identification workers, one a job): {len(short)} seen; largest RSS "
        f"{max(before, default=float('nan')):.1f} MB in the warm-up, {max(after, default=float('nan')):.1f} MB after.",
        "",
        f"Recordings (every session recorded into the store as it runs): {r['recordings']} recordings, "
        f"{r['rec_hours']:.2f} session-hours, {r['rec_rows']} rows, {r['rec_bytes'] / 2**20:.1f} MiB of rows and events; "
        f"the database files {r['db_bytes'] / 2**20:.1f} MiB in all "
        f"({r['db_bytes'] / 2**20 / max(r['rec_hours'], 1e-9):.2f} MiB per session-hour)."])
    if r["ws_errors"][:3] or r["job_errors"][:3] or r["upload_errors"][:3]:
        text += "\n\nFirst errors: " + "; ".join(map(str, (r["ws_errors"][:3] + r["job_errors"][:3]
                                                           + r["upload_errors"][:3])))
    return text, ok and r["alive"]


# --- the telemetry phase ------------------------------------------------------------------------

class Streamer:
    """One fast stream after another (a thread), until stopped."""

    def __init__(self, srv, rows: list, cols: list, delay_s: float = 0.0):
        self.srv, self.rows, self.cols, self.delay_s = srv, rows, cols, delay_s
        self.stop_event, self.n, self.samples, self.errors, self.estimates = threading.Event(), 0, 0, [], 0
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _one(self):
        from websockets.sync.client import connect
        from servers import INSTRUCTOR
        with connect(self.srv.ws_url(f"/ws/telemetry?token={INSTRUCTOR}"), max_size=2 ** 22) as ws:
            ws.send(json.dumps({"type": "start", "name": f"soak stream {self.n}", "columns": self.cols,
                                "options": {"free": ["Y_Hv", "N_Hv", "N_Hr", "C_R2", "C_R3", "X_Hu"],
                                            "control_delay_s": 0.01}}))
            m = json.loads(ws.recv(timeout=120))
            if m["type"] != "started":
                raise RuntimeError(f"not started: {m}")
            for i in range(0, len(self.rows), 150):
                if self.stop_event.is_set():
                    break
                ws.send(json.dumps({"type": "samples", "rows": self.rows[i:i + 150]}))
                time.sleep(0.025)
                self.samples += len(self.rows[i:i + 150])
            ws.send(json.dumps({"type": "end"}))
            while True:
                try:
                    m = json.loads(ws.recv(timeout=120))
                except Exception:  # noqa: BLE001 - closed after the last estimate
                    break
                self.estimates += m["type"] == "estimate"
                if m["type"] == "error":
                    self.errors.append(m["detail"])
        self.n += 1

    def _run(self):
        self.stop_event.wait(self.delay_s)      # the steering alone first: the baseline
        while not self.stop_event.is_set():
            try:
                self._one()
            except Exception as e:  # noqa: BLE001 - counted
                self.errors.append(f"{type(e).__name__}: {e}")
                time.sleep(1.0)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop_event.set()
        self.thread.join(180)


async def page_poller(srv, stop: asyncio.Event, stats: dict):
    """As static/identify.js: the list every 3 s (a page of 50), the followed stream every 2 s
    with ?since= the last estimate's time it has, not again once it is settled."""
    hdr = srv.headers("instructor")
    live_id, hist_t, done = None, None, False
    async with httpx.AsyncClient(timeout=30) as hc:
        k = 0
        while not stop.is_set():
            try:
                if k % 3 == 0:
                    r = await hc.get(srv.url("/api/telemetry"), params={"limit": 50}, headers=hdr)
                    stats["bytes"] += len(r.content)
                    stats["requests"] += 1
                    lst = r.json()
                    run = [x for x in lst if x["state"] == "running"]
                    if run and run[0]["stream_id"] != live_id:
                        live_id, hist_t, done = run[0]["stream_id"], None, False
                if k % 2 == 0 and live_id and not done:
                    r = await hc.get(srv.url(f"/api/telemetry/{live_id}"), headers=hdr,
                                     params={} if hist_t is None else {"since": hist_t})
                    stats["bytes"] += len(r.content)
                    stats["requests"] += 1
                    s = r.json()
                    if s.get("history"):
                        hist_t = s["history"][-1]["t_s"]
                    done = bool(s.get("settled"))
            except (httpx.HTTPError, ValueError) as e:
                stats["errors"].append(f"{type(e).__name__}: {e}")
            k += 1
            await asyncio.sleep(1.0)


def cpu_s(pid: int) -> float | None:
    """A process's CPU time so far (user + system) [s]."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            parts = f.read().rsplit(")", 1)[1].split()
        return (int(parts[11]) + int(parts[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def run_telemetry(minutes: float, warmup_min: float, n_clients: int, n_pages: int, baseline_s: float = 45.0) -> dict:
    from bench.bench_load import client as steer_client
    from bench.bench_telemetry import long_trial, rows_of
    cols, rows = rows_of(long_trial(950.0)[0])
    samples: list[tuple[float, dict[int, float]]] = []
    labels: dict[int, str] = {}
    lat: list[tuple[float, float]] = []                 # (time since start, latency s)
    fds: list[tuple[float, int]] = []
    cpu: list[tuple[float, float]] = []                 # (time, the server process's CPU seconds)
    with tempfile.TemporaryDirectory(prefix="acv-soak-tm-") as d:
        srv = start_server(Path(d) / "data", viser=False,
                           extra_args=("--max-sessions", str(max(n_clients + 10, 20))))
        try:
            hdr = srv.headers("instructor")
            sessions = [httpx.post(srv.url("/api/sessions"), json={"name": f"tm{i}"}, headers=hdr, timeout=60).json()
                        for i in range(n_clients)]
            root = srv.proc.pid
            stats = {"bytes": 0, "requests": 0, "errors": []}

            async def main():
                stop = asyncio.Event()
                raw: list[float] = []
                counts = [0] * n_clients
                t0 = time.monotonic()
                t_end = t0 + minutes * 60

                class Stamped(list):            # the latencies with the time they were measured
                    def append(self, v):
                        lat.append((time.monotonic() - t0, v))

                tasks = [asyncio.create_task(steer_client(srv.ws_url(f"/ws/sessions/{s['id']}"), s["control_token"],
                                                          stop, Stamped(), counts, i))
                         for i, s in enumerate(sessions)]
                tasks += [asyncio.create_task(page_poller(srv, stop, stats)) for _ in range(n_pages)]
                while time.monotonic() < t_end:
                    samples.append((time.monotonic() - t0, memory_snapshot(root, labels)))
                    try:
                        fds.append((time.monotonic() - t0, len(os.listdir(f"/proc/{root}/fd"))))
                    except OSError:
                        pass
                    c = cpu_s(root)
                    if c is not None:
                        cpu.append((time.monotonic() - t0, c))
                    await asyncio.sleep(SAMPLE_S)
                stop.set()
                await asyncio.gather(*tasks, return_exceptions=True)
                del raw

            with Streamer(srv, rows, cols, delay_s=baseline_s) as streamer:
                asyncio.run(main())
            health = httpx.get(srv.url("/api/health"), timeout=30).json()
            alive = srv.proc.poll() is None
            listed = int(httpx.get(srv.url("/api/telemetry"), params={"limit": 1}, headers=hdr,
                                   timeout=30).headers.get("X-Total-Count", "0"))
        finally:
            srv.stop()
    return {"samples": samples, "labels": labels, "lat": lat, "fds": fds, "cpu": cpu, "minutes": minutes,
            "warmup_min": warmup_min, "clients": n_clients, "pages": n_pages, "streams": streamer.n,
            "stream_samples": streamer.samples, "stream_errors": streamer.errors, "estimates": streamer.estimates,
            "poll": stats, "health": health, "alive": alive, "listed": listed, "trial_rows": len(rows),
            "baseline_s": baseline_s}


def summarise_telemetry(r: dict) -> tuple[str, bool]:
    import numpy as np
    samples, labels, warm = r["samples"], r["labels"], r["warmup_min"] * 60
    root = min(samples[0][1]) if samples else None
    root = next((p for p in samples[0][1] if labels.get(p, "").startswith("server")), root)
    first, last = set(samples[0][1]), set(samples[-1][1])
    long_lived = [p for p in first & last if all(p in s for _, s in samples)]
    rows = ["| process | RSS at start [MB] | at end of warm-up [MB] | max after warm-up [MB] | at end [MB] | growth |",
            "|---|---:|---:|---:|---:|---:|"]
    ok, server_growth = True, float("nan")
    for p in sorted(long_lived, key=lambda p: (p != root, p)):
        series = [(t, s[p]) for t, s in samples]
        at_w = [m for t, m in series if t <= warm][-1]
        after = [m for t, m in series if t > warm]
        growth = (max(after) - at_w) / at_w if after else float("nan")
        if p == root:
            ok &= growth <= 0.10
            server_growth = growth
        rows.append(f"| {labels[p]} | {series[0][1]:.1f} | {at_w:.1f} | {max(after):.1f} | {series[-1][1]:.1f} "
                    f"| {100 * growth:+.1f} % |")
    b = r["baseline_s"]
    base = np.array([v for t, v in r["lat"] if 5.0 <= t < b]) * 1e3
    lat = [(t - b, v) for t, v in r["lat"] if t >= b]            # with the streams
    minutes = []
    for k in range(int(np.ceil(r["minutes"] - b / 60))):
        L = np.array([v for t, v in lat if k * 60 <= t < (k + 1) * 60]) * 1e3
        if len(L):
            minutes.append((k, float(np.percentile(L, 50)), float(np.percentile(L, 99)), len(L)))
    all_l = np.array([v for _, v in lat]) * 1e3
    p99_ok = bool(minutes) and all(p99 < 60.0 for _, _, p99, _ in minutes)
    mem_ok = ok
    ok &= p99_ok
    def cpu_share(t_a, t_b):
        pts = [(t, c) for t, c in r["cpu"] if t_a <= t <= t_b]
        return (pts[-1][1] - pts[0][1]) / (pts[-1][0] - pts[0][0]) if len(pts) >= 2 else float("nan")
    cpu_base, cpu_streams = cpu_share(0.0, b), cpu_share(b, 1e9)
    fd_w = [n for t, n in r["fds"] if t <= warm][-1:] or [float("nan")]
    fd_max = max((n for t, n in r["fds"] if t > warm), default=float("nan"))
    text = "\n".join([
        f"Telemetry phase: one stream after another ({r['trial_rows']} samples each, a 950 s 15/15 zig-zag at "
        f"10 Hz sent as fast as the limits allow), {r['pages']} clients polling as the identification page does "
        f"(a Python client, not a browser), {r['clients']} trainees steering (a command every 0.5 s), the "
        f"first {b:g} s without streams (the baseline); "
        f"{r['minutes']:g} min, warm-up {r['warmup_min']:g} min, memory of every process of the server's "
        f"tree every {SAMPLE_S:g} s.",
        "",
        f"Result: server memory **{'within' if mem_ok else 'NOT within'} +10 %** after the warm-up "
        f"(its largest sample {100 * server_growth:+.1f} %); command-to-state p99 "
        f"**{'under' if p99_ok else 'NOT under'} 60 ms** in every minute of the streams (overall p50 "
        f"{np.percentile(all_l, 50):.1f} ms, p99 {np.percentile(all_l, 99):.1f} ms, {len(all_l)} commands; "
        f"the baseline without streams p50 {np.percentile(base, 50) if len(base) else float('nan'):.1f} ms, p99 "
        f"{np.percentile(base, 99) if len(base) else float('nan'):.1f} ms); "
        f"server {'up' if r['alive'] else 'DEAD'}; {r['streams']} streams ended ({r['stream_samples']} samples, "
        f"{r['estimates']} estimates received, {len(r['stream_errors'])} errors), {r['listed']} listed at the end; "
        f"the pollers made {r['poll']['requests']} requests, {r['poll']['bytes'] / 2**20:.1f} MiB in all "
        f"({r['poll']['bytes'] / max(r['poll']['requests'], 1) / 1024:.1f} KiB each), {len(r['poll']['errors'])} "
        f"errors; the server's open files {fd_w[0]} at the end of the warm-up, at most {fd_max} after; "
        f"tick lateness p99 {r['health']['loop']['lateness_ms']['p99']:.2f} ms (last window); the server "
        f"process's CPU {100 * cpu_base:.0f} % of a core without streams, {100 * cpu_streams:.0f} % with them.",
        "", *rows, "",
        "| minute of the streams | command to state p50 [ms] | p99 [ms] | commands |", "|---:|---:|---:|---:|",
        *[f"| {k + 1} | {p50:.1f} | {p99:.1f} | {n} |" for k, p50, p99, n in minutes]])
    errs = r["stream_errors"][:3] + r["poll"]["errors"][:3]
    if errs:
        text += "\n\nFirst errors: " + "; ".join(map(str, errs))
    return text, ok and r["alive"]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=30.0)
    p.add_argument("--warmup-min", type=float, default=5.0)
    p.add_argument("--clients", type=int, default=100)
    p.add_argument("--exercise", default=None, help="every session runs this exercise (e.g. lane)")
    p.add_argument("--record-name", default="soak", help="section of docs/benchmarks.md")
    p.add_argument("--no-record", action="store_true", help="do not write docs/benchmarks.md")
    p.add_argument("--telemetry-minutes", type=float, default=None,
                   help="run the telemetry phase for this long instead (issue 22; e.g. 10, or 2 for a quick check)")
    p.add_argument("--telemetry-pages", type=int, default=5, help="clients polling as the identification page")
    a = p.parse_args(argv)
    load0 = os.getloadavg()[0]
    if a.telemetry_minutes is not None:
        clients = a.clients if a.clients != 100 else 20
        warm = min(a.warmup_min, a.telemetry_minutes / 3)
        r = run_telemetry(a.telemetry_minutes, warm, clients, a.telemetry_pages)
        body, ok = summarise_telemetry(r)
        with open("/proc/loadavg") as f:
            load1 = f.read().split()[:3]
        busy = (f" The machine was loaded by others before the run (load {load0:.2f} on {os.cpu_count()} cores: "
                f"other developers' tests and benchmarks), so the latencies include their CPU use."
                if load0 > 1.0 else "")
        body = (f"Load average before: {load0:.2f}; after: {' '.join(load1)} (uptime's 1, 5, 15 min).{busy}\n\n"
                + body)
        print(body)
        if not a.no_record:
            from bench._record import record
            record(a.record_name if a.record_name != "soak" else "soak-telemetry", body,
                   f"python -m bench.soak --telemetry-minutes {a.telemetry_minutes:g} --warmup-min {warm:g} "
                   f"--clients {clients} --telemetry-pages {a.telemetry_pages}")
        return 0 if ok else 1
    r = run(a.minutes, a.warmup_min, a.clients, a.exercise)
    body, ok = summarise(r)
    body = f"Load average before: {load0:.2f}.\n\n" + body
    print(body)
    if not a.no_record:
        from bench._record import record
        record(a.record_name, body, f"python -m bench.soak --minutes {a.minutes:g} --warmup-min {a.warmup_min:g} "
                                    f"--clients {a.clients}" + (f" --exercise {a.exercise}" if a.exercise else "")
                                    + (f" --record-name {a.record_name}" if a.record_name != "soak" else ""))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
