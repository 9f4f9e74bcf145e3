"""Regression tests of issue 22's telemetry items (4-7), in process (the app's telemetry routes on
a TestClient; the filter and advisor processes are real):

4. ended streams leave memory (the store keeps what must last), the history kept is capped,
   ``GET /api/telemetry/{id}?since=`` sends only what is new, ``GET /api/telemetry`` is paged;
5. the estimates are capped in wall-clock time, and the message rate is measured so that the
   server's own stall does not close a logger that keeps to the limit;
6. a sample or start whose values overflow, have the wrong type or nest too deep gets an
   ``error`` naming the field and the stream goes on;
7. the advisor reads a bounded window of the trial.
"""
from __future__ import annotations

import json
import os
import time
from contextlib import asynccontextmanager
from pathlib import Path

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from app.core.auth import Tokens
from app.core.store import Store
from app.identification import api_telemetry
from app.identification import telemetry as tm
from app.identification.models_store import ModelStore
from app.identification.trials import TrialStore

INSTRUCTOR = "i" * 32
HDR = {"Authorization": f"Bearer {INSTRUCTOR}"}
COLUMNS = ["time_s", "heading_deg", "u_mps", "v_mps", "r_degps", "rudder_deg", "pitch_port", "pitch_stbd",
           "bow_thruster", "wind_speed_mps", "wind_from_deg"]
OPTIONS = {"free": ["N_Hr", "Y_Hv"], "control_delay_s": 0.01}


def make_app(data_dir: Path, **limits) -> FastAPI:
    @asynccontextmanager
    async def lifespan(app):
        store = Store(data_dir / "acv.sqlite")
        trials, models = TrialStore(store, data_dir), ModelStore(store, data_dir)
        app.state.store, app.state.trials, app.state.models = store, trials, models
        app.state.tokens = Tokens("t" * 32, INSTRUCTOR)
        app.state.sessions_models = models.resolver()
        app.state.telemetry = tm.TelemetryHub(store, trials, models, tm.TelemetryLimits(**limits))
        try:
            yield
        finally:
            app.state.telemetry.shutdown()
            store.close()

    app = FastAPI(lifespan=lifespan)
    app.include_router(api_telemetry.router)
    return app


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    """One app for the file (its streams' processes are the cost): the tests set its limits."""
    with TestClient(make_app(tmp_path_factory.mktemp("telemetry-hardening"), estimate_interval_s=0.0)) as c:
        yield c


def rows(n: int, t0: float = 0.0, dt: float = 0.1) -> list[dict]:
    """A straight run at 10 m/s with a slow rudder: valid samples of COLUMNS."""
    import math
    return [{"time_s": t0 + k * dt, "heading_deg": 0.0, "u_mps": 10.0, "v_mps": 0.0, "r_degps": 0.0,
             "rudder_deg": 5.0 * math.sin(0.05 * k), "pitch_port": 0.6, "pitch_stbd": 0.6, "bow_thruster": 0.0,
             "wind_speed_mps": 0.0, "wind_from_deg": 0.0} for k in range(n)]


def start(ws, name="s", columns=COLUMNS) -> dict:
    ws.send_text(json.dumps({"type": "start", "name": name, "options": OPTIONS, "columns": columns}))
    m = ws.receive_json()
    assert m["type"] == "started", m
    return m


def send_rows(ws, rs, batch=100, pause=0.0):
    for i in range(0, len(rs), batch):
        ws.send_text(json.dumps({"type": "samples", "rows": rs[i:i + batch]}))
        if pause:
            time.sleep(pause)


def finish(ws) -> list[dict]:
    """end; every message up to "ended" and the last estimate after it."""
    ws.send_text(json.dumps({"type": "end"}))
    msgs = []
    while True:
        try:
            m = ws.receive_json()
        except WebSocketDisconnect:
            return msgs
        msgs.append(m)


def wait(pred, timeout=60.0):
    t_end = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < t_end, "timed out"
        time.sleep(0.05)


def open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


# -- item 4 ---------------------------------------------------------------------------------------
def test_ended_streams_leave_memory_and_are_served_from_the_store(client):
    hub = client.app.state.telemetry
    ids, fds = [], []
    for k in range(3):
        with client.websocket_connect(f"/ws/telemetry?token={INSTRUCTOR}") as ws:
            st = start(ws, f"run {k}")
            send_rows(ws, rows(300))
            msgs = finish(ws)
        assert [m for m in msgs if m["type"] == "ended"]
        ids.append(st["stream_id"])
        # the filter's process, its pipe and the trial file are released once its last estimate is in
        wait(lambda: st["stream_id"] not in hub.streams and st["stream_id"] not in hub._procs)
        fds.append(open_fds())
    assert fds[2] <= fds[0], fds                  # no file kept open per ended stream
    listed = client.get("/api/telemetry", headers=HDR).json()
    assert [s["stream_id"] for s in listed] == ids[::-1]
    for s in listed:
        assert s["state"] == "ended" and s["samples"] == 300 and s["estimate"]["samples"] == 300
    one = client.get(f"/api/telemetry/{ids[0]}", headers=HDR)
    assert one.status_code == 200 and one.json()["history"] and one.json()["estimate"]["samples"] == 300
    # what the store keeps is enough to freeze the last estimate after the stream has gone
    _ = client.app.state.sessions_models("default")
    r = client.post(f"/api/telemetry/{ids[0]}/freeze", headers=HDR)
    assert r.status_code == 200, r.text
    assert client.get(f"/api/telemetry/{ids[0]}", headers=HDR).json()["frozen"][0]["model_id"] == r.json()["model_id"]
    assert client.get("/api/telemetry/s-000000000000", headers=HDR).status_code == 404


def test_the_list_is_paged(client):
    for k in range(3 - len(client.get("/api/telemetry", headers=HDR).json())):      # (the test above made 3)
        with client.websocket_connect(f"/ws/telemetry?token={INSTRUCTOR}") as ws:
            start(ws, f"p{k}")
            send_rows(ws, rows(20))
            finish(ws)
    every = [s["stream_id"] for s in client.get("/api/telemetry", headers=HDR).json()]
    n = len(every)
    r = client.get(f"/api/telemetry?limit={n - 1}", headers=HDR)
    assert r.status_code == 200 and r.headers["X-Total-Count"] == str(n)
    assert [s["stream_id"] for s in r.json()] == every[:n - 1]
    assert 'rel="next"' in r.headers["Link"] and f"offset={n - 1}" in r.headers["Link"]
    r2 = client.get(f"/api/telemetry?limit={n - 1}&offset={n - 1}", headers=HDR)
    assert [s["stream_id"] for s in r2.json()] == every[n - 1:] and "Link" not in r2.headers
    assert client.get("/api/telemetry?limit=0", headers=HDR).status_code == 422


def test_history_is_capped_and_since_sends_only_what_is_new(client, monkeypatch):
    monkeypatch.setattr(tm, "HISTORY", 25)
    hub = client.app.state.telemetry
    with client.websocket_connect(f"/ws/telemetry?token={INSTRUCTOR}") as ws:
        st = start(ws)
        sid = st["stream_id"]
        send_rows(ws, rows(600))                                  # 60 s: an estimate a second
        wait(lambda: ((hub.streams[sid].estimate or {}).get("t_s") or 0) >= 55.0)
        live = hub.streams[sid]
        assert len(live.history) == 25                            # the latest 25, no more
        assert all(set(h) == {"t_s", "coefficients"} for h in live.history)   # no covariance or theta kept
        full = client.get(f"/api/telemetry/{sid}", headers=HDR).json()
        assert len(full["history"]) == 25 and full["history"][-1]["t_s"] >= 55.0
        t_mid = full["history"][-6]["t_s"]
        new = client.get(f"/api/telemetry/{sid}?since={t_mid}", headers=HDR).json()
        assert [h["t_s"] for h in new["history"]] == [h["t_s"] for h in full["history"][-5:]]
        assert all(p[0] > t_mid for p in new["track"] or [])
        nothing = client.get(f"/api/telemetry/{sid}?since={full['t_s']}", headers=HDR)
        assert nothing.json()["history"] == [] and len(nothing.content) < len(
            client.get(f"/api/telemetry/{sid}", headers=HDR).content) / 2
        assert client.get(f"/api/telemetry/{sid}?since=nan", headers=HDR).status_code == 422
        finish(ws)


# -- item 5 ---------------------------------------------------------------------------------------
def test_estimates_are_capped_in_wall_clock_time(client, monkeypatch):
    """120 s of stream time sent as fast as the rate limit allows: an estimate every second of
    stream time would be 120 messages; at most one per estimate_interval_s of wall time (and the
    last one) reach the client."""
    monkeypatch.setattr(client.app.state.telemetry.limits, "estimate_interval_s", 0.5)
    with client.websocket_connect(f"/ws/telemetry?token={INSTRUCTOR}") as ws:
        start(ws)
        t0 = time.monotonic()
        send_rows(ws, rows(1200), batch=100)
        msgs = finish(ws)
        elapsed = time.monotonic() - t0
    est = [m for m in msgs if m["type"] == "estimate"]
    assert est and est[-1]["t_s"] == pytest.approx(119.9)         # the last one is always sent
    assert len(est) <= elapsed / 0.5 + 3, (len(est), elapsed)


def test_a_server_stall_does_not_close_a_logger_within_the_rate(client, monkeypatch):
    """A logger at 8 messages/s against a limit of 10/s (bursts of 20) that does not wait for
    "started": the server takes 3 s more than usual to start the stream (its filter process on a
    busy machine), so 24 samples wait at the socket.  Counted by when they came, the logger is
    within the rate and is not closed (it was, with 1008, when they were counted as the handler
    got to them)."""
    start_stream = api_telemetry._start

    async def slow_start(*a, **kw):
        import asyncio
        await asyncio.sleep(3.0)
        return await start_stream(*a, **kw)

    monkeypatch.setattr(api_telemetry, "_start", slow_start)
    monkeypatch.setattr(client.app.state.telemetry.limits, "max_messages_per_s", 10.0)
    monkeypatch.setattr(client.app.state.telemetry.limits, "estimate_interval_s", 0.5)
    with client.websocket_connect(f"/ws/telemetry?token={INSTRUCTOR}") as ws:
        ws.send_text(json.dumps({"type": "start", "name": "eager", "options": OPTIONS, "columns": COLUMNS}))
        send_rows(ws, rows(400), batch=8, pause=1 / 8)
        msgs = finish(ws)
    ended = [m for m in msgs if m["type"] == "ended"]
    assert ended and ended[0]["samples"] == 400, msgs[-3:]
    # and a logger far above the rate is still closed
    monkeypatch.setattr(api_telemetry, "_start", start_stream)
    with client.websocket_connect(f"/ws/telemetry?token={INSTRUCTOR}") as ws:
        start(ws)
        with pytest.raises(WebSocketDisconnect) as e:
            for k in range(200):
                ws.send_text(json.dumps({"type": "sample", **rows(1, t0=k)[0]}))
            while True:
                ws.receive_json()
        assert e.value.code == 1008


# -- item 6 ---------------------------------------------------------------------------------------
def test_overflow_wrong_types_and_deep_nesting_get_an_error_and_the_stream_goes_on(client):
    with client.websocket_connect(f"/ws/telemetry?token={INSTRUCTOR}") as ws:
        ws.send_text(json.dumps({"type": "start", "columns": 5}))
        m = ws.receive_json()
        assert m["type"] == "error" and m["field"] == "columns", m
        ws.send_text(json.dumps({"type": "start", "columns": [5, None]}))
        m = ws.receive_json()
        assert m["type"] == "error" and m["field"] == "columns", m
        st = start(ws)                                            # the socket waited for another start
        good = rows(4)
        text = json.dumps({"type": "sample", **good[0]}).replace('"u_mps": 10.0', '"u_mps": 1' + "0" * 400)
        ws.send_text(text)
        m = ws.receive_json()
        assert m["type"] == "error" and m["field"] == "u_mps" and "u_mps" in m["detail"], m
        ws.send_text("[" * 20000 + "]" * 20000)
        m = ws.receive_json()
        assert m["type"] == "error" and "nest" in m["detail"], m
        ws.send_text(json.dumps({"type": "samples", "rows": [{**good[0], "heading_deg": {"a": 1}}]}))
        m = ws.receive_json()
        assert m["type"] == "error" and m["field"] == "heading_deg", m
        ws.send_text(json.dumps({"type": "samples", "rows": good}))
        msgs = finish(ws)
    ended = [m for m in msgs if m["type"] == "ended"]
    assert ended and ended[0]["samples"] == 4, msgs
    trial = client.app.state.store.one("SELECT rows, meta_json FROM trials WHERE id = ?", (st["trial_id"],))
    assert trial["rows"] == 4 and json.loads(trial["meta_json"])["stream_state"] == "ended"


# -- item 7 ---------------------------------------------------------------------------------------
def test_the_advisor_reads_a_bounded_window_of_the_trial(tmp_path):
    import tracemalloc
    from sim.triallog import read_trial_log
    path = tmp_path / "stream-x.csv"
    n = 150_000
    with open(path, "w") as f:
        f.write("# format: acv-trial-log 1\n# name: long\n" + ",".join(COLUMNS) + "\n")
        for r in rows(n):
            f.write(",".join(repr(r[c]) for c in COLUMNS) + "\n")
        f.write("6000.0,1")                                       # a line being written
    size = path.stat().st_size
    tracemalloc.start()
    data = tm.advice_window(path, window_s=300.0, max_rows=5000)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < size / 4, (peak, size)                          # the file is not read whole
    log = read_trial_log(data, name="window")
    assert log.t[-1] == pytest.approx((n - 1) * 0.1)              # up to the last complete line
    assert 299.0 <= log.t[-1] - log.t[0] <= 300.0 and 2999 <= len(log.t) <= 3001     # the last 300 s
    small = tm.advice_window(path, window_s=600.0, max_rows=100)
    assert len(read_trial_log(small, name="w").t) == 100
