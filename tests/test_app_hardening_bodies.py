"""Regression tests of issue 22, items 2, 3, 9 and 10, in-process (the app driven as an ASGI
callable, no lifespan: the state a route needs is put in ``app.state`` by hand) except where the
real event loop and sockets matter (slow partial bodies on real connections).

2. request bodies: the token is checked before a body is read; JSON bodies are capped (413) and
   must arrive in time (408); the bodies arriving at once from one client are capped (429).
3. track.json is decimated by default and built off the event loop; track.csv is streamed.
9. GET /api/exercises is paged, uploaded exercises and stored trials are bounded in number, the
   debrief of a 4 h recording stays small.
10. names refuse control, format (bidi, zero-width) and separator characters, with one validator;
    objectives have sensible lower bounds on their tolerances and times.
"""
from __future__ import annotations

import asyncio
import json
import math
import socket
import time
from types import SimpleNamespace

import httpx
import numpy as np
import pytest

from servers import INSTRUCTOR, TRAINEE, running_server

MiB = 1 << 20
CLIENT_A, CLIENT_B = ("10.0.0.1", 40000), ("10.0.0.2", 40000)


# -- the in-process harness ------------------------------------------------------------------------
def make_app(tmp_path, **settings):
    from app.core.auth import Tokens
    from app.core.settings import load_settings
    from app.main import create_app
    cfg = load_settings({"data_dir": tmp_path / "data", "viser": False, **settings}, env={})
    app = create_app(cfg)
    app.state.tokens = Tokens(TRAINEE, INSTRUCTOR)
    return app


def auth(role: str | None) -> list[tuple[bytes, bytes]]:
    if role is None:
        return []
    return [(b"authorization", f"Bearer {TRAINEE if role == 'trainee' else INSTRUCTOR}".encode())]


async def call(app, method: str, path: str, headers=(), chunks=(), content_length: int | None = None,
               hang: bool = False, client=CLIENT_A, query: str = "", disconnect: asyncio.Event | None = None,
               pause: bool = True):
    """One request through the ASGI app.  ``chunks``: the body's pieces (an iterable, read lazily);
    ``hang``: after them the body never ends (a slow client).  Returns status, headers, body, the
    number of body messages of the answer and how many body bytes the app took from the client."""
    out = SimpleNamespace(status=None, headers={}, body=b"", body_messages=0, bytes_read=0)
    it = iter(chunks)
    pending = [next(it, None)]
    gone = disconnect or asyncio.Event()
    done_body = False

    async def receive():
        nonlocal done_body
        if not done_body:
            cur = pending[0]
            if cur is not None:
                nxt = next(it, None)
                pending[0] = nxt
                out.bytes_read += len(cur)
                more = nxt is not None or hang
                done_body = not more
                if pause:                 # the piece comes later (else: it was there already, as
                    await asyncio.sleep(0)    # a small body is when the request starts)
                return {"type": "http.request", "body": cur, "more_body": more}
            if not hang:
                done_body = True
                return {"type": "http.request", "body": b"", "more_body": False}
        await gone.wait()
        return {"type": "http.disconnect"}

    async def send(msg):
        if msg["type"] == "http.response.start":
            out.status = msg["status"]
            out.headers = {k.decode().lower(): v.decode() for k, v in msg.get("headers", [])}
        elif msg["type"] == "http.response.body":
            out.body += msg.get("body", b"")
            out.body_messages += 1

    hdrs = [(b"host", b"test"), *headers]
    if content_length is not None:
        hdrs.append((b"content-length", str(content_length).encode()))
    elif chunks:
        hdrs.append((b"transfer-encoding", b"chunked"))
    scope = {"type": "http", "asgi": {"version": "3.0", "spec_version": "2.4"}, "http_version": "1.1",
             "method": method, "scheme": "http", "path": path, "raw_path": path.encode(),
             "query_string": query.encode(), "root_path": "", "headers": hdrs, "client": client,
             "server": ("test", 80), "state": {}}
    try:
        await app(scope, receive, send)
    finally:
        gone.set()
    return out


def run(coro, timeout: float = 60.0):
    async def guarded():
        return await asyncio.wait_for(coro, timeout)
    return asyncio.run(guarded())


def json_body(obj) -> list[bytes]:
    return [json.dumps(obj).encode()]


def megabytes(n: int) -> list[bytes]:
    piece = b"[" + b"1," * (MiB // 2 - 1) + b"1"
    return [piece] * n


def exercise(ex_id: str = "drill", **over) -> dict:
    ex = {"id": ex_id, "name": "Drill", "briefing": "Fly the gate.",
          "start": {"x_m": 0, "y_m": 0, "heading_deg": 0, "speed_kn": 20}, "time_limit_s": 100,
          "objectives": [{"id": "g1", "type": "gate", "a": [100, -10], "b": [100, 10]}]}
    ex.update(over)
    return ex


def with_exercises(app, tmp_path):
    from app.core.store import Store
    from app.training.exercises.service import ExerciseService
    app.state.store = Store(tmp_path / "ex.sqlite")
    app.state.exercises = ExerciseService(SimpleNamespace(store=app.state.store, sessions=None))
    return app


# -- item 2: request bodies ----------------------------------------------------------------------
@pytest.mark.parametrize("path,role,status", [("/api/exercises", None, 401), ("/api/exercises", "trainee", 403),
                                              ("/api/sessions", None, 401), ("/api/wind", "trainee", 403)])
def test_the_token_is_checked_before_the_body_is_read(tmp_path, path, role, status):
    """An 80 MiB body without a token used to be read whole (12.9 s, +1 GB) before the 401."""
    app = make_app(tmp_path)
    method = "PUT" if path == "/api/wind" else "POST"
    r = run(call(app, method, path, auth(role) + [(b"content-type", b"application/json")],
                 megabytes(16), content_length=16 * MiB))
    assert r.status == status, r.body
    assert r.bytes_read == 0, f"{r.bytes_read} body bytes were read before the {status}"
    assert r.headers.get("connection") == "close"          # the rest of the body is not read
    assert "token" in json.loads(r.body)["detail"]


def test_a_json_body_over_the_cap_gets_413(tmp_path):
    from app.core.settings import Settings
    cap = Settings().max_json_bytes
    app = make_app(tmp_path)
    h = auth("instructor") + [(b"content-type", b"application/json")]
    r = run(call(app, "POST", "/api/exercises", h, megabytes(16), content_length=16 * MiB))
    assert r.status == 413 and r.bytes_read == 0
    detail = json.loads(r.body)["detail"]
    assert str(cap) in detail and "ACV_MAX_JSON_BYTES" in detail, detail
    r = run(call(app, "POST", "/api/exercises", h, megabytes(16)))      # chunked: counted as it arrives
    assert r.status == 413 and r.bytes_read <= cap + MiB, r.bytes_read
    assert r.headers.get("connection") == "close"


def largest_exercise() -> dict:
    """A valid definition with every list at its longest and every string at its longest (the
    size the default cap must let through)."""
    name = "N" * 80
    pt = [-99999.123456789, -99999.123456789]
    objectives = [{"id": f"o{k:02d}" + "x" * 37, "type": "heading_hold", "label": name, "weight": 99.123456789,
                   "within_s": 86399.123456789, "heading_deg": 359.123456789, "tol_deg": 89.123456789,
                   "hold_s": 86399.123456789, "min_kn": 59.123456789} for k in range(50)]
    wind_events = [{"t_s": 86399.123456789, "speed_mps": 39.123456789, "from_deg": 359.123456789,
                    "kind": "ramp", "ramp_s": 3599.123456789, "gust_speed_mps": 19.123456789,
                    "gust_dir_deg": 89.123456789} for _ in range(100)]
    line = [[-70000.123456789 + k, 70000.123456789] for k in range(100)]
    return {"id": "x" * 40, "name": name, "briefing": "B" * 4000, "model_id": "m" * 64,
            "start": {"x_m": -99999.123456789, "y_m": 1.123456789, "heading_deg": 359.123456789, "speed_kn": 59.1234567},
            "wind": {"speed_mps": 39.123456789, "from_deg": 359.123456789, "gust_speed_mps": 19.123456789,
                     "gust_dir_deg": 89.123456789, "gust_tau_s": 599.123456789, "seed": 2147483647,
                     "events": wind_events},
            "time_limit_s": 86399.123456789,
            "scenery": {"lane": {"centerline": line, "width_m": 4999.123456789},
                        "beach": {"line": line, "land": "right"},
                        "ship": {"name": name, "start": pt, "heading_deg": 359.123456789, "speed_kn": 29.123456789,
                                 "length_m": 399.123456789, "beam_m": 79.123456789,
                                 "well_deck": {"width_m": 59.123456789, "length_m": 300.123456789}},
                        "markers": [{"name": name, "at": pt} for _ in range(100)]},
            "objectives": objectives}


def test_the_largest_valid_exercise_fits_the_default_cap(tmp_path):
    from app.core.settings import Settings
    from app.training.exercises.schema import Exercise
    big = largest_exercise()
    Exercise.model_validate(big)                     # valid
    text = json.dumps(big, indent=4).encode()        # pretty-printed, as a person may send it
    assert len(text) < Settings().max_json_bytes, len(text)
    app = with_exercises(make_app(tmp_path), tmp_path)
    big.pop("model_id")
    r = run(call(app, "POST", "/api/exercises", auth("instructor") + [(b"content-type", b"application/json")],
                 [json.dumps(big, indent=4).encode()]))
    assert r.status == 201, r.body[:500]


def test_a_body_that_stops_arriving_gets_408(tmp_path):
    app = make_app(tmp_path, json_body_timeout_s=0.3)
    h = auth("instructor") + [(b"content-type", b"application/json")]
    r = run(call(app, "POST", "/api/exercises", h, [b'{"id": "slow", '], content_length=1000, hang=True),
            timeout=20)
    assert r.status == 408, r.body
    assert "ACV_JSON_BODY_TIMEOUT_S" in json.loads(r.body)["detail"]
    assert r.headers.get("connection") == "close"


def test_slow_bodies_at_once_from_one_client_are_capped(tmp_path):
    app = with_exercises(make_app(tmp_path, max_bodies_per_client=2, json_body_timeout_s=30), tmp_path)
    h = auth("instructor") + [(b"content-type", b"application/json")]

    async def scenario():
        gone = asyncio.Event()
        slow = [asyncio.create_task(call(app, "POST", "/api/exercises", h, [b"{"], content_length=100, hang=True,
                                         disconnect=gone)) for _ in range(2)]
        for _ in range(20):
            await asyncio.sleep(0)
        third = await call(app, "POST", "/api/exercises", h, [b"{"], content_length=100, hang=True)
        other = await call(app, "POST", "/api/exercises", h, json_body(exercise("other")), client=CLIENT_B)
        gone.set()                                        # the slow clients go away
        await asyncio.gather(*slow)
        again = await call(app, "POST", "/api/exercises", h, json_body(exercise("again")))
        return third, other, again

    third, other, again = run(scenario(), timeout=20)
    assert third.status == 429, third.body
    assert "ACV_MAX_BODIES_PER_CLIENT" in json.loads(third.body)["detail"]
    assert third.bytes_read == 0 and third.headers.get("connection") == "close"
    assert other.status == 201, other.body               # another client is not held up
    assert again.status == 201, again.body               # the slots are given back


def test_a_burst_of_quick_bodies_from_one_client_is_not_refused(tmp_path):
    """The cap is of bodies still arriving: 40 small requests at once, each body there when its
    request starts (as uvicorn has it), are all taken with a cap of 2."""
    app = with_exercises(make_app(tmp_path, max_bodies_per_client=2), tmp_path)
    h = auth("instructor") + [(b"content-type", b"application/json")]

    async def burst():
        return await asyncio.gather(*[call(app, "POST", "/api/exercises", h, json_body(exercise(f"b{k}")),
                                           pause=False) for k in range(40)])

    got = run(burst())
    assert [r.status for r in got] == [201] * 40, [r.status for r in got]


def test_a_small_body_with_the_token_still_works(tmp_path):
    app = with_exercises(make_app(tmp_path), tmp_path)
    h = auth("instructor") + [(b"content-type", b"application/json")]
    r = run(call(app, "POST", "/api/exercises", h, [b'{"id": "x", ', b'"name": 3}']))       # in two pieces
    assert r.status == 422 and "name" in json.loads(r.body)["detail"]
    r = run(call(app, "POST", "/api/exercises", h, [b"{not json"]))
    assert r.status == 422, r.body


def test_partial_bodies_on_real_connections_are_answered_and_closed(tmp_path):
    """1,000 connections holding partial bodies were all still open after 20 s: now those without
    a token get 401 at once, those over the per-client cap 429 at once, the rest 408 when the body
    timeout runs out, and the server closes each of them; the server keeps answering."""
    env = {"ACV_JSON_BODY_TIMEOUT_S": "1", "ACV_MAX_BODIES_PER_CLIENT": "4"}
    with running_server(tmp_path, viser=False, env=env) as srv:
        def open_partial(token: str | None) -> socket.socket:
            s = socket.create_connection(("127.0.0.1", srv.port), timeout=30)
            head = (f"POST /api/exercises HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                    f"Content-Length: 100000\r\n" + (f"Authorization: Bearer {token}\r\n" if token else "")
                    + "\r\n").encode()
            s.sendall(head + b'{"id": "partial", ')
            return s

        deadline = time.monotonic() + 30.0               # for all of them together

        def answer(s: socket.socket) -> tuple[int, bool]:
            data = b""
            while True:
                s.settimeout(max(0.1, deadline - time.monotonic()))
                try:
                    piece = s.recv(65536)
                except socket.timeout:
                    return -1, False
                if not piece:
                    return int(data.split(b" ", 2)[1]) if data else -1, True
                data += piece

        anonymous = [open_partial(None) for _ in range(20)]
        holders = [open_partial(INSTRUCTOR) for _ in range(12)]
        assert httpx.get(srv.url("/api/health"), timeout=10).status_code == 200
        got_anon = [answer(s) for s in anonymous]
        got_held = [answer(s) for s in holders]
        assert httpx.get(srv.url("/api/health"), timeout=10).status_code == 200
        for s in anonymous + holders:
            s.close()
    assert got_anon == [(401, True)] * 20, got_anon
    codes = sorted(c for c, closed in got_held if closed)
    assert len(codes) == 12, got_held                    # every one answered and closed by the server
    assert codes.count(408) == 4 and codes.count(429) == 8, codes


# -- item 3: track.json and track.csv off the event loop ------------------------------------------
def fake_recording(tmp_path, hours: float = 4.0, events: int = 0):
    """A Recordings over a store holding one ended recording of ``hours`` at 10 Hz."""
    from app.core.store import Store
    from app.training.recordings import CHUNK_DTYPE, Recordings
    from app.training.recorder import COLUMNS
    store = Store(tmp_path / "rec.sqlite")
    n = int(hours * 36000)
    t = 0.1 * np.arange(n)
    rows = np.zeros(n, dtype=CHUNK_DTYPE)
    rows["t"] = t
    rows["x"], rows["y"] = 15.0 * t, 500.0 * np.sin(t / 300.0)
    rows["psi"] = 0.001 * t
    rows["u"] = 15.0 + 3.0 * np.sin(t / 60.0)
    rows["v"] = 0.5 * np.sin(t / 10.0)
    rows["r"] = 0.01 * np.cos(t / 10.0)
    rows["rudder"] = 0.2 * np.sin(t / 20.0)
    rows["pitch_p"] = rows["pitch_s"] = 0.8
    rows["wind_speed"], rows["wind_from"] = 8.0, 1.0
    rows["u"][n // 3] = 30.0                             # one spike: the debrief's plot must keep it
    rid = "r" * 16
    with store.transaction() as db:
        db.execute("INSERT INTO recordings (id, session_id, name, exercise, model_id, meta_json, started_at, "
                   "ended_at, end_reason, rows, t_start, t_end, bytes) VALUES (?, ?, ?, NULL, 'default', ?, ?, ?, "
                   "'test', ?, ?, ?, ?)", (rid, "s1", "long run", json.dumps({}), 1e9, 1e9 + t[-1], n,
                                           float(t[0]), float(t[-1]), rows.nbytes))
        for k, lo in enumerate(range(0, n, 5000)):
            part = rows[lo:lo + 5000]
            db.execute("INSERT INTO recording_chunks (recording_id, seq, t0, rows, data) VALUES (?, ?, ?, ?, ?)",
                       (rid, k, float(part["t"][0]), len(part), part.tobytes()))
        for k in range(events):
            db.execute("INSERT INTO recording_events (recording_id, seq, t_s, wall, kind, data_json) "
                       "VALUES (?, ?, ?, ?, ?, ?)", (rid, k, 1.0 * k, 1e9 + k, "wind" if k % 2 else "command",
                                                     json.dumps({"speed_mps": 10.0, "n": 1})))
    assert len(COLUMNS) == len(CHUNK_DTYPE.names)
    return Recordings(store), rid, n


def test_track_json_is_decimated_by_default(tmp_path):
    app = make_app(tmp_path)
    app.state.recordings, rid, n = fake_recording(tmp_path)
    r = run(call(app, "GET", f"/api/recordings/{rid}/track.json", auth("trainee")))
    assert r.status == 200
    j = json.loads(r.body)
    assert j["rows_total"] == n and 1000 <= j["rows"] <= 20000, (j["rows"], j.get("rows_total"))
    assert j["step"] == math.ceil(n / 20000) and len(j["t"]) == j["rows"]
    assert j["t"][0] == 0.0 and abs(j["t"][-1] - 0.1 * (n - 1)) < 1e-3       # the last row is kept
    # a window, whole: every row of the last 60 s
    w = json.loads(run(call(app, "GET", f"/api/recordings/{rid}/track.json", auth("trainee"),
                            query=f"from_s={0.1 * n - 60}")).body)
    assert w["step"] == 1 and 599 <= w["rows"] <= 601 and w["t"][0] >= 0.1 * n - 60 - 1e-6
    bad = run(call(app, "GET", f"/api/recordings/{rid}/track.json", auth("trainee"), query="max_rows=1"))
    assert bad.status == 422 and "max_rows" in json.loads(bad.body)["detail"]


def test_track_json_is_built_off_the_event_loop(tmp_path):
    """A 4 h recording's track.json took 1.9 s on the loop.  While the answer is made, other work on
    the loop must go on: a ticker counts the loop's turns between the store's rows coming back and
    the answer starting (on the loop: none)."""
    app = make_app(tmp_path)
    rec, rid, n = fake_recording(tmp_path)
    app.state.recordings = rec
    mark = {}
    real_array = rec.array

    def array(*a, **k):
        out = real_array(*a, **k)
        mark["ticks_at_rows"] = ticks[0]
        return out
    rec.array = array
    ticks = [0]

    async def scenario():
        stop = asyncio.Event()

        async def ticker():
            while not stop.is_set():
                ticks[0] += 1
                await asyncio.sleep(0)
        tk = asyncio.create_task(ticker())
        r = await call(app, "GET", f"/api/recordings/{rid}/track.json", auth("trainee"), query="max_rows=200000")
        stop.set()
        await tk
        return r

    r = run(scenario())
    assert r.status == 200 and json.loads(r.body)["rows"] == n
    turns = ticks[0] - mark["ticks_at_rows"]
    print(f"loop turns while track.json was made: {turns}")
    assert turns >= 20, f"the loop turned {turns} times while track.json of {n} rows was made"


def test_track_csv_is_streamed(tmp_path):
    from app.training.api_recordings import _meta
    from sim.triallog import trial_log_to_csv
    app = make_app(tmp_path)
    rec, rid, n = fake_recording(tmp_path, hours=1.0)
    app.state.recordings = rec
    r = run(call(app, "GET", f"/api/recordings/{rid}/track.csv", auth("trainee")))
    assert r.status == 200 and r.headers["content-type"].startswith("text/csv")
    assert r.body_messages > 5, r.body_messages           # in pieces, not one string
    whole = trial_log_to_csv(rec.to_trial_log(rid, _meta(rec.get(rid))))
    assert r.body.decode() == whole                       # the same bytes as before


def test_a_real_server_answers_while_tracks_are_fetched(tmp_path):
    """Two clients loop on a 4 h recording's whole track.json while a trainee steers: the commands
    are acknowledged and /api/health answers (the figures: python bench/bench_track_loop.py)."""
    import threading
    from websockets.sync.client import connect
    from bench.bench_track_loop import write_recording
    data = tmp_path / "data"
    data.mkdir()
    rid = write_recording(data)
    with running_server(data, viser=False) as srv:
        s = httpx.post(srv.url("/api/sessions"), json={"name": "steer"}, headers=srv.headers("trainee"),
                       timeout=30).json()
        stop, fetched, errors = threading.Event(), [0], []

        def fetch():
            try:
                with httpx.Client(timeout=120, headers=srv.headers("trainee")) as c:
                    while not stop.is_set():
                        r = c.get(srv.url(f"/api/recordings/{rid}/track.json?max_rows=200000"))
                        assert r.status_code == 200 and r.json()["rows"] == 144000
                        fetched[0] += 1
            except Exception as e:      # noqa: BLE001 -- reported below
                errors.append(e)

        threads = [threading.Thread(target=fetch) for _ in range(2)]
        for th in threads:
            th.start()
        acked = 0
        try:
            with connect(srv.ws_url(f"/ws/sessions/{s['id']}?token={s['control_token']}"), open_timeout=10) as ws:
                for seq in range(1, 11):
                    ws.send(json.dumps({"type": "command", "seq": seq, "rudder_deg": seq % 3}))
                    while True:
                        m = json.loads(ws.recv(timeout=60))
                        if m.get("type") == "state" and (m.get("ack_seq") or -1) >= seq:
                            acked += 1
                            break
                    assert httpx.get(srv.url("/api/health"), timeout=60).status_code == 200
                    time.sleep(0.3)
        finally:
            stop.set()
            for th in threads:
                th.join()
    assert not errors, errors
    assert acked == 10 and fetched[0] >= 2, (acked, fetched[0])


def test_iter_trial_log_csv_gives_the_same_text():
    from sim.triallog import TrialLog, iter_trial_log_csv, trial_log_to_csv
    t = 0.1 * np.arange(12345)
    z = np.zeros_like(t)
    x = np.where(t > 5, np.nan, t)                        # a gap: empty cells
    log = TrialLog(t=t, x=x, y=z, psi=z - 0.0, u=z + 3, v=z, r=z, rudder=z, pitch_p=z, pitch_s=z,
                   meta={"manoeuvre": "pieces"})
    pieces = list(iter_trial_log_csv(log, rows_per_piece=1000))
    assert len(pieces) > 10 and "".join(pieces) == trial_log_to_csv(log)


# -- item 9: lists and sizes ---------------------------------------------------------------------
def test_exercises_are_paged(tmp_path):
    app = with_exercises(make_app(tmp_path), tmp_path)
    h = auth("instructor") + [(b"content-type", b"application/json")]
    for k in range(5):
        assert run(call(app, "POST", "/api/exercises", h, json_body(exercise(f"up{k}")))).status == 201
    every = json.loads(run(call(app, "GET", "/api/exercises", auth("trainee"))).body)
    shipped = len(app.state.exercises.library)
    assert len(every) == shipped + 5
    r = run(call(app, "GET", "/api/exercises", auth("trainee"), query="limit=2&offset=1"))
    assert r.status == 200 and json.loads(r.body) == every[1:3]
    assert r.headers["x-total-count"] == str(shipped + 5)
    assert r.headers["link"] == '</api/exercises?limit=2&offset=3>; rel="next"'
    assert run(call(app, "GET", "/api/exercises", auth("trainee"), query="limit=0")).status == 422


def test_uploaded_exercises_are_bounded_in_number(tmp_path):
    app = with_exercises(make_app(tmp_path, max_exercises=3), tmp_path)
    h = auth("instructor") + [(b"content-type", b"application/json")]
    for k in range(3):
        assert run(call(app, "POST", "/api/exercises", h, json_body(exercise(f"up{k}")))).status == 201
    r = run(call(app, "POST", "/api/exercises", h, json_body(exercise("one-too-many"))))
    assert r.status == 409, r.body
    assert "ACV_MAX_EXERCISES" in json.loads(r.body)["detail"]
    assert run(call(app, "DELETE", "/api/exercises/up0", auth("instructor"))).status == 204
    assert run(call(app, "POST", "/api/exercises", h, json_body(exercise("one-too-many")))).status == 201


def test_stored_trials_are_bounded_in_number(tmp_path):
    app = make_app(tmp_path, max_trials=7)
    app.state.trials = SimpleNamespace(count=lambda: 7)
    body = b"--b\r\nContent-Disposition: form-data; name=\"file\"; filename=\"t.csv\"\r\n\r\nx\r\n--b--\r\n"
    r = run(call(app, "POST", "/api/trials", auth("instructor") + [(b"content-type", b"multipart/form-data; boundary=b")],
                 [body], content_length=len(body)))
    assert r.status == 409, r.body
    assert "ACV_MAX_TRIALS" in json.loads(r.body)["detail"]


def test_the_debrief_of_a_4_h_recording_is_bounded(tmp_path):
    """A 4 h debrief was a 15.2 MiB HTML file: the plots are decimated (each plot keeps the
    extremes of every pixel column), the summary is of every row."""
    from app.training.debrief import debrief_html
    rec, rid, n = fake_recording(tmp_path, events=5000)
    a = rec.array(rid)
    events, _ = rec.events(rid, 5000, 0, None, "command")
    html = debrief_html(rec.get(rid), a, events, None, 2500)
    assert len(html.encode()) < 2 * MiB, len(html.encode()) / MiB
    top = float(np.hypot(a[:, 4], a[:, 5]).max() / 0.514444)
    assert f"top speed {top:.1f} kn" in html               # the spike is in the summary
    assert html.count("<polyline") >= 7


# -- item 10: names and tolerances -----------------------------------------------------------------
BAD_CHARS = ["\u202e", "\u202d", "\u2066", "\u200b", "\u200d", "\ufeff", "\x7f", "\x85", "\x1b",
             "\u2028", "\U000e0041"]


@pytest.mark.parametrize("ch", BAD_CHARS)
def test_a_session_name_refuses_control_and_bidi_characters(tmp_path, ch):
    app = make_app(tmp_path)
    r = run(call(app, "POST", "/api/sessions", auth("trainee") + [(b"content-type", b"application/json")],
                 json_body({"name": f"ab{ch}cd"})))
    assert r.status == 422, r.body
    detail = json.loads(r.body)["detail"]
    assert "name" in detail and f"U+{ord(ch):04X}" in detail and "position 2" in detail, detail


@pytest.mark.parametrize("where", ["name", "ship", "marker", "label"])
def test_exercise_names_refuse_control_and_bidi_characters(tmp_path, where):
    from pydantic import ValidationError
    from app.training.exercises.schema import Exercise
    bad = "drill\u202eevil"
    ex = exercise()
    if where == "name":
        ex["name"] = bad
    elif where == "ship":
        ex["scenery"] = {"ship": {"name": bad, "start": [0, 0], "heading_deg": 0, "speed_kn": 0,
                                  "length_m": 100, "beam_m": 20}}
    elif where == "marker":
        ex["scenery"] = {"markers": [{"name": bad, "at": [0, 0]}]}
    else:
        ex["objectives"][0]["label"] = bad
    with pytest.raises(ValidationError, match="U\\+202E"):
        Exercise.model_validate(ex)


def test_good_names_pass(tmp_path):
    from app.core.names import check_name
    for ok in ("Ærø 港 ferry", "Zulu-1 (night)", "Ünïcödé 🚤", "a b"):
        assert check_name(ok) == ok


def test_the_refused_ranges_are_those_of_the_unicode_database():
    from app.core import names
    import unicodedata
    if unicodedata.unidata_version != "14.0.0":
        pytest.skip(f"the ranges are written for Unicode 14.0, this Python has {unicodedata.unidata_version}")
    assert names.refused_ranges() == names.REFUSED


def test_every_name_field_uses_the_one_validator(tmp_path):
    """Every ``name`` and ``label`` property of every request body in the OpenAPI document carries the
    one pattern (app/core/names.py), which the one validator checks."""
    from app.core.names import NAME_PATTERN
    app = make_app(tmp_path)
    schemas = app.openapi()["components"]["schemas"]
    seen = []

    def walk(node, where):
        if isinstance(node, dict):
            for key, sub in (node.get("properties") or {}).items():
                if key in ("name", "label"):
                    options = sub.get("anyOf", [sub])
                    strings = [o for o in options if o.get("type") == "string"]
                    assert strings and all(o.get("pattern") == NAME_PATTERN for o in strings), (where, key, sub)
                    seen.append(f"{where}.{key}")
            for k, v in node.items():
                walk(v, where)
        elif isinstance(node, list):
            for v in node:
                walk(v, where)

    for name, sch in schemas.items():
        if name.endswith("Out") or name in ("ErrorResponse", "HTTPValidationError", "ValidationError"):
            continue
        walk(sch, name)
    for expected in ("SessionCreate.name", "Exercise.name", "Marker.name", "Ship.name", "SessionStream.name"):
        assert expected in seen, (expected, seen)
    assert any(s.endswith(".label") for s in seen), seen


@pytest.mark.parametrize("objective,field", [
    ({"id": "h", "type": "heading_hold", "heading_deg": 0, "tol_deg": 1e-12, "hold_s": 20}, "tol_deg"),
    ({"id": "h", "type": "heading_hold", "heading_deg": 0, "tol_deg": 5, "hold_s": 1e-12}, "hold_s"),
    ({"id": "b", "type": "beach_landing", "a": [0, 0], "b": [0, 50], "heading_deg": 0, "tol_deg": 1e-12,
      "max_kn": 10}, "tol_deg"),
    ({"id": "s", "type": "stop_in_box", "center": [0, 0], "heading_deg": 0, "length_m": 100, "width_m": 50,
      "stop_kn": 1e-12}, "stop_kn"),
    ({"id": "g", "type": "gate", "a": [100, -10], "b": [100, 10], "within_s": 1e-12}, "within_s"),
])
def test_objectives_have_sensible_lower_bounds(objective, field):
    """A heading hold with a 1e-12 deg tolerance held for 1e-12 s passed at once."""
    from pydantic import ValidationError
    from app.training.exercises.schema import Exercise
    with pytest.raises(ValidationError) as e:
        Exercise.model_validate(exercise(objectives=[objective]))
    assert any(err["loc"][-1] == field and "greater than or equal" in err["msg"] for err in e.value.errors()), \
        e.value.errors()
    with pytest.raises(ValidationError, match="time_limit_s"):
        Exercise.model_validate(exercise(time_limit_s=1e-12))


def test_the_lower_bounds_are_documented():
    from pathlib import Path
    from app.training.exercises import schema
    doc = (Path(__file__).resolve().parent.parent / "docs" / "exercises.md").read_text()
    for name, value in (("tol_deg", schema.MIN_TOL_DEG), ("hold_s", schema.MIN_S), ("stop_kn", schema.MIN_STOP_KN)):
        assert f"`{name}` ≥ {value:g}" in doc, name
