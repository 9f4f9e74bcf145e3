"""Load benchmark of the real-time service (not a test): N concurrent WebSocket clients.

Starts a real server process (``python -m app``, 50 Hz physics, 20 Hz streams, the viser scene
on) on free ports, creates N sessions, connects one WebSocket client per session (all in this
process, asyncio), each sending a command with a sequence number every COMMAND_PERIOD_S, and
measures for each phase:
- tick lateness (start of tick - its deadline) p50/p99/max over the phase, from /api/health;
- command-to-state latency: from sending a command (seq) to receiving the first state whose
  ack_seq is that seq (the command's effect is in that state), p50/p99;
- state messages received per second, overruns and skipped ticks in the phase.
Phases: N = 10, 50, 100, 200, then N = 100 and 200 while a CPU-bound process runs (a busy
loop standing in for an identification job in its worker process).  Bounded: every phase lasts
PHASE_S seconds and the script stops by itself.

    python bench/bench_load.py [--phase-s 15] [--sizes 10,50,100,200] [--job-sizes 100,200] [--track-s S]

The clients run on the same 2-core machine as the server (and any other work), so the figures
include their CPU use.
"""
from __future__ import annotations

import argparse
import os
import asyncio
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
import websockets

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))

from servers import start_server  # noqa: E402

COMMAND_PERIOD_S = 0.5
OBJECTIVE_MSGS = [0]                # exercise "objective" messages received (--exercise)
PHYSICS_NICE_SEEN: set = set()      # niceness of the physics process, as /api/health reports it


async def client(url: str, token: str, stop: asyncio.Event, lat: list, counts: list, idx: int):
    seq = 0
    sent: dict[int, float] = {}
    rudder = 5.0 if idx % 2 else -5.0
    async with websockets.connect(url, max_size=2**20, open_timeout=30) as ws:
        await ws.send(json.dumps({"type": "auth", "token": token}))

        async def sender():
            nonlocal seq, rudder
            await asyncio.sleep((idx % 50) * COMMAND_PERIOD_S / 50)    # spread the commands
            while not stop.is_set():
                seq += 1
                rudder = -rudder
                sent[seq] = time.perf_counter()
                await ws.send(json.dumps({"type": "command", "seq": seq, "rudder_deg": rudder}))
                await asyncio.sleep(COMMAND_PERIOD_S)

        async def closer():
            await stop.wait()
            await ws.close()

        task, stopper = asyncio.create_task(sender()), asyncio.create_task(closer())
        try:
            # The clients stand in for 100 browsers but share one process and the server's 2 cores:
            # only the state messages (the measured ones) are parsed; the others (objective,
            # predictor) are told apart by their type, at the start of the text.
            async for raw in ws:
                now = time.perf_counter()
                head = raw[:24]
                if '"state"' not in head:
                    if '"objective"' in head:
                        OBJECTIVE_MSGS[0] += 1
                    continue
                m = json.loads(raw)
                counts[idx] += 1
                a = m.get("ack_seq")
                if a is not None and a in sent:
                    lat.append(now - sent.pop(a))
                    for k in [k for k in sent if k < a]:     # superseded before being seen
                        sent.pop(k)
        except websockets.ConnectionClosed:
            pass
        finally:
            task.cancel()
            stopper.cancel()


async def phase(srv, sessions: list[dict], seconds: float) -> dict:
    stop = asyncio.Event()
    lat: list[float] = []
    counts = [0] * len(sessions)
    tasks = [asyncio.create_task(client(srv.ws_url(f"/ws/sessions/{s['id']}"), s["control_token"], stop,
                                        lat, counts, i)) for i, s in enumerate(sessions)]
    await asyncio.sleep(2.0)                                   # connect and settle
    async with httpx.AsyncClient() as hc:
        h0 = (await hc.get(srv.url("/api/health"))).json()["loop"]
        lat.clear()
        c0 = sum(counts)
        o0 = OBJECTIVE_MSGS[0]
        t0 = time.perf_counter()
        await asyncio.sleep(seconds)
        elapsed = time.perf_counter() - t0
        h1 = (await hc.get(srv.url("/api/health"), params={"last_s": seconds})).json()
        PHYSICS_NICE_SEEN.add(f'{h1["loop"].get("process_nice")}, scheduling {h1["loop"].get("process_policy")}')
    c1 = sum(counts)
    o1 = OBJECTIVE_MSGS[0]
    stop.set()
    await asyncio.gather(*tasks, return_exceptions=True)
    loop = h1["loop"]
    L = np.array(lat) * 1e3
    return {"lateness_p50": loop["lateness_ms"]["p50"], "lateness_p99": loop["lateness_ms"]["p99"],
            "lateness_max": loop["lateness_ms"]["max"], "overruns": loop["overruns"] - h0["overruns"],
            "skipped": loop["skipped"] - h0["skipped"], "tick_p99": loop["tick_duration_ms"]["p99"],
            "lat_p50": float(np.percentile(L, 50)) if len(L) else float("nan"),
            "lat_p99": float(np.percentile(L, 99)) if len(L) else float("nan"),
            "n_lat": len(L), "states_per_s": (c1 - c0) / elapsed,
            "scene_ms": (h1.get("viser") or {}).get("update_ms_mean"),
            "exercises": h1.get("exercises"), "objective_per_s": (o1 - o0) / elapsed}


JOB_NICE = 10


def busy_job(nice: int) -> subprocess.Popen:
    """A CPU-bound process standing in for an identification worker (at the worker's niceness:
    CPU-heavy workers run below the real-time loop's priority)."""
    return subprocess.Popen([sys.executable, "-c", "import time\nt=time.time()+600\nwhile time.time()<t: pass"],
                            preexec_fn=(lambda: os.nice(nice)) if nice else None)


class IdentJobs:
    """Keeps an EKF identification running in the server's worker process during a phase: three
    60 s acv-sim zig-zag logs uploaded once, a new job started whenever the last one ended."""

    ZIGZAGS = (("10",), ("20",), ("15", "5"))

    def __init__(self, srv, logs_dir: Path):
        import contextlib
        import io
        import threading
        from sim.cli import main as acv_sim
        self.srv, self.stop_event, self.jobs, self.done = srv, threading.Event(), [], 0
        self.ids, self.errors = [], []
        for i, args in enumerate(self.ZIGZAGS):
            p = logs_dir / f"zigzag_{'_'.join(args)}.csv"
            if not p.exists():
                with contextlib.redirect_stdout(io.StringIO()):
                    acv_sim(["zigzag", *args, "--duration-s", "60", "--seed", str(i), "--out", str(p)])
            r = httpx.post(srv.url("/api/trials"), files={"file": (p.name, p.read_bytes(), "text/csv")},
                           headers=srv.headers(), timeout=60)
            r.raise_for_status()
            self.ids.append(r.json()["id"])
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        while not self.stop_event.is_set():
            try:
                self._one()
            except httpx.HTTPError as e:      # a slow answer is a finding, not the end of the run
                self.errors.append(f"{type(e).__name__} at {time.strftime('%H:%M:%S')}: {e}")
                self.stop_event.wait(2.0)

    def _one(self):
        hdr = self.srv.headers()
        if not self.stop_event.is_set():
            r = httpx.post(self.srv.url("/api/identifications"), headers=hdr, timeout=30,
                           json={"trial_ids": self.ids, "method": "ekf",
                                 "options": {"prior_std": {"N_Hbeta": 1e-3}}})
            r.raise_for_status()
            jid = r.json()["id"]
            self.jobs.append(jid)
            while not self.stop_event.wait(0.5):
                st = httpx.get(self.srv.url(f"/api/identifications/{jid}"), headers=hdr, timeout=30).json()
                if st["status"] in ("done", "failed", "cancelled"):
                    self.done += st["status"] == "done"
                    if st["status"] == "failed":
                        self.errors.append(st.get("error"))
                    break
            else:
                httpx.post(self.srv.url(f"/api/identifications/{jid}/cancel"), headers=hdr, timeout=30)

    def __enter__(self):
        self.thread.start()
        time.sleep(1.0)          # the worker process is up and computing
        return self

    def __exit__(self, *exc):
        self.stop_event.set()
        self.thread.join(30)


def run(sizes, job_sizes, phase_s: float, job_nice: int = JOB_NICE, server_nice: int = 0,
        job_kind: str = "ident", physics_nice: int | None = None, track_s: float | None = None,
        exercise: str | None = None, env: dict | None = None) -> list[tuple]:
    rows = []
    with tempfile.TemporaryDirectory(prefix="acv-bench-") as d:
        for with_job, ns in ((False, sizes), (True, job_sizes)):
            for n in ns:
                srv = start_server(Path(d) / f"n{n}{'j' if with_job else ''}", viser=True,
                                   extra_args=("--max-sessions", str(max(n, 10)),
                                               *(("--physics-nice", str(physics_nice))
                                                 if physics_nice is not None else ()),
                                               *(("--track-s", str(track_s)) if track_s is not None else ())),
                                   prefix=("nice", "-n", str(server_nice)) if server_nice else (),
                                   timeout=180.0, env=env)
                job = ident = None
                try:
                    hdr = srv.headers("instructor")
                    body = (lambda i: {"name": f"b{i}", **({"exercise": exercise} if exercise else {})})
                    sessions = [httpx.post(srv.url("/api/sessions"), json=body(i), headers=hdr,
                                           timeout=30).json() for i in range(n)]
                    if with_job and job_kind == "busy":
                        job = busy_job(job_nice)
                    if with_job and job_kind == "ident":
                        ident = IdentJobs(srv, Path(d))
                        with ident:
                            r = asyncio.run(phase(srv, sessions, phase_s))
                        r["jobs"] = f"{len(ident.jobs)} started, {ident.done} done"
                        if ident.errors:
                            print("identification errors:", ident.errors[:3], flush=True)
                    else:
                        r = asyncio.run(phase(srv, sessions, phase_s))
                finally:
                    if job is not None:
                        job.kill()
                        job.wait()
                    srv.stop()
                rows.append((n, with_job, r))
                print(f"N={n:4d} job={'yes' if with_job else 'no ':3s} tick lateness p50 {r['lateness_p50']:.3f} "
                      f"p99 {r['lateness_p99']:.3f} max {r['lateness_max']:.2f} ms, overruns {r['overruns']}, "
                      f"skipped {r['skipped']}, tick p99 {r['tick_p99']:.2f} ms | cmd->state p50 "
                      f"{r['lat_p50']:.1f} p99 {r['lat_p99']:.1f} ms (n={r['n_lat']}) | "
                      f"{r['states_per_s']:.0f} states/s | scene update {r['scene_ms']} ms"
                      + (f" | ident jobs: {r['jobs']}" if "jobs" in r else ""), flush=True)
    return rows


def step_cost(n: int, batch: bool, ticks: int = 200) -> float:
    """Mean time of one SessionManager.step_all() for n default-model sessions [ms]."""
    from app.training.sessions import SessionManager
    m = SessionManager(batch=batch, max_sessions=n)
    for i in range(n):
        m.create(f"s{i}", heading_deg=(7.0 * i) % 360.0).submit({"rudder": 0.1 * ((-1) ** i)})
    for _ in range(10):
        m.step_all()
    t0 = time.perf_counter()
    for _ in range(ticks):
        m.step_all()
    return (time.perf_counter() - t0) / ticks * 1e3


def step_table(sizes) -> str:
    lines = ["", "Physics step of all sessions (SessionManager.step_all, no server), mean over 200 ticks:", "",
             "| N | one vectorised RK4 step per model [ms] | session by session [ms] |", "|---|---|---|"]
    for n in sizes:
        b, u = step_cost(n, True), step_cost(n, False)
        print(f"step_all N={n}: batched {b:.3f} ms, one by one {u:.3f} ms", flush=True)
        lines.append(f"| {n} | {b:.3f} | {u:.3f} |")
    return "\n".join(lines)


def markdown(rows, phase_s, job_nice, server_nice=0, job_kind="ident", load0=float("nan"),
             physics_nice=0) -> str:
    lines = ["N WebSocket clients (one session each), 50 Hz physics, 20 Hz streams, a command per client "
             f"every {COMMAND_PERIOD_S} s, viser scene on (no viewer connected), {phase_s:g} s per phase; "
             "the clients run in one process on the same machine. Goals: >= 100 sessions with p99 tick "
             "lateness < 5 ms and p99 command-to-state latency < 60 ms, also while an identification runs: "
             + ("EKF identifications of three 60 s zig-zag logs, one after the other, in the server's "
                "worker process (POST /api/identifications). " if job_kind == "ident" else
                f"a busy-loop process at nice {job_nice}, standing in for an identification worker. ")
             + 
             f"Server niceness {server_nice}, physics process niceness "
             f"{', '.join(str(v) for v in sorted(PHYSICS_NICE_SEEN, key=str))} (from /api/health). Load average before the run: {load0:.2f} (other work on the machine adds noise).",
             "",
             "| N | identification running | tick lateness p50 / p99 / max [ms] | overruns | skipped | tick duration p99 [ms] "
             "| command-to-state p50 / p99 [ms] | states/s received |",
             "|---|---|---|---|---|---|---|---|"]
    for n, job, r in rows:
        lines.append(f"| {n} | {r.get('jobs', 'yes') if job else 'no'} | {r['lateness_p50']:.3f} / {r['lateness_p99']:.3f} / "
                     f"{r['lateness_max']:.2f} | {r['overruns']} | {r['skipped']} | {r['tick_p99']:.2f} | "
                     f"{r['lat_p50']:.1f} / {r['lat_p99']:.1f} | {r['states_per_s']:.0f} |")
    ex = [(n, job, r) for n, job, r in rows if (r.get("exercises") or {}).get("running")]
    if ex:
        lines += ["", "Exercise scoring (every session runs the exercise; the server's scoring thread, 10 Hz, "
                      "from /api/health at the end of the phase; objective messages received by the clients):", "",
                  "| N | identification running | sessions scored | scoring round mean / max [ms] | objective messages/s |",
                  "|---|---|---|---|---|"]
        for n, job, r in ex:
            e = r["exercises"]
            lines.append(f"| {n} | {r.get('jobs', 'yes') if job else 'no'} | {e['running']} | "
                         f"{e['round_ms_mean']} / {e['round_ms_max']} | {r['objective_per_s']:.0f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--phase-s", type=float, default=15.0)
    p.add_argument("--sizes", default="10,50,100,200")
    p.add_argument("--job-sizes", default="100,200")
    p.add_argument("--job", choices=("ident", "busy"), default="ident",
                   help="the CPU-heavy work of the job phases: EKF identifications through the server's "
                        "job API (default) or a busy-loop process")
    p.add_argument("--job-nice", type=int, default=JOB_NICE, help="niceness of the busy-loop job (default 10)")
    p.add_argument("--server-nice", type=int, default=0, help="niceness of the server (negative needs CAP_SYS_NICE)")
    p.add_argument("--physics-nice", type=int, default=None,
                   help="the server's --physics-nice (default: the server's default, -10 when allowed)")
    p.add_argument("--track-s", type=float, default=None,
                   help="the server's --track-s (session-track recording; default: the server's, 1800; 0: off)")
    p.add_argument("--exercise", default=None,
                   help="every session runs this exercise (e.g. lane): scored in the server at 10 Hz, "
                        "objective messages to every client at 2 Hz")
    p.add_argument("--env", action="append", default=[], metavar="ACV_NAME=VALUE",
                   help="a setting of the server as its environment variable (repeatable), e.g. ACV_PREDICTOR_HZ=0")
    p.add_argument("--record-name", default="service-load", help="section of docs/benchmarks.md")
    p.add_argument("--no-record", action="store_true")
    a = p.parse_args(argv)
    if not (1.0 <= a.phase_s <= 120.0):
        p.error("--phase-s must be within 1..120")
    parse = lambda s: [int(x) for x in s.split(",") if x.strip()]  # noqa: E731
    sizes, job_sizes = parse(a.sizes), parse(a.job_sizes)
    if any(not 1 <= n <= 500 for n in sizes + job_sizes):
        p.error("sizes must be within 1..500")
    load0 = os.getloadavg()[0]
    steps = step_table(sorted(set(sizes + job_sizes)))
    env = {}
    for kv in a.env:
        k, sep, v = kv.partition("=")
        if not sep or not k.startswith("ACV_"):
            p.error(f"--env {kv!r}: give ACV_NAME=VALUE")
        env[k] = v
    rows = run(sizes, job_sizes, a.phase_s, a.job_nice, a.server_nice, a.job, a.physics_nice, a.track_s, a.exercise,
               env or None)
    if not a.no_record:
        from bench._record import record
        record(a.record_name, markdown(rows, a.phase_s, a.job_nice, a.server_nice, a.job, load0, a.physics_nice) + "\n" + steps, "python bench/bench_load.py " + " ".join(argv or sys.argv[1:]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
