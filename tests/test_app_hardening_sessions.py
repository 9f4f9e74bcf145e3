"""Regression tests of issue 11's session, WebSocket and logging items (5, 6, 7, 9, 10):
bounded command history, the trainee token's session limits and the instructor's reserve,
rate-limited WebSocket frames (protocol pings included, before authentication too) and a
bounded time to authenticate, tokens kept out of the logs and the banner, and a WebSocket that
authenticates before it says whether a session exists."""
from __future__ import annotations

import json
import secrets
import socket
import struct
import threading
import time
from types import SimpleNamespace

import httpx
import pytest
from websockets.client import ClientProtocol
from websockets.exceptions import ConnectionClosed
from websockets.frames import Opcode
from websockets.http11 import Response
from websockets.sync.client import connect
from websockets.uri import parse_uri

from conftest import wait_for
from servers import running_server, start_server


def create(srv, role="trainee", **body) -> httpx.Response:
    return httpx.post(srv.url("/api/sessions"), json=body, headers=srv.headers(role), timeout=30)


def closed_code(ws, timeout=10.0) -> int:
    try:
        while True:
            ws.recv(timeout=timeout)
    except ConnectionClosed as e:
        return e.rcvd.code if e.rcvd else -1


# -- item 5: bounded memory per session -------------------------------------------------------
def test_command_history_is_bounded_per_session():
    """Every tick applying a command used to append to Session.command_log, for ever."""
    from app.training.sessions import SessionManager
    m = SessionManager(dt=0.02)
    s = m.create("a")
    n = 2000                                         # far beyond the bound (256)
    for k in range(n):
        s.submit({"rudder": 0.01 * (k % 7)}, seq=k)
        m.step_all()
    assert s.ack_seq == n - 1                        # every command was applied
    assert len(s.command_log) <= 256, len(s.command_log)
    tick, cmd, seq = s.command_log[-1]               # the latest ones are the ones kept
    assert (tick, seq) == (n - 1, n - 1)


# -- item 10: constant-time control-token check; authenticate before "no such session" -------
def test_ws_control_token_is_compared_in_constant_time(monkeypatch):
    from app.core.auth import Tokens
    from app.core.settings import load_settings
    from app.training import ws as ws_mod
    calls = []
    real = secrets.compare_digest

    def spy(a, b):
        calls.append((a, b))
        return real(a, b)

    monkeypatch.setattr(secrets, "compare_digest", spy)
    st = SimpleNamespace(settings=load_settings(env={}),
                         tokens=Tokens("trainee-token-xyz", "instructor-token-xyz"))
    conn = ws_mod.Connection(SimpleNamespace(scope={}), st, "s1")
    session = SimpleNamespace(control_token="the-control-token")
    assert conn.authorise("the-control-token", session) == "control"
    assert any(b"the-control-token" in (a, b) or "the-control-token" in (a, b) for a, b in calls), calls
    assert conn.authorise("the-control-tokeN", session) is None
    assert conn.authorise("sans-\u00e9-ascii", session) is None      # no TypeError on non-ASCII
    assert conn.authorise("instructor-token-xyz", session) == "control"
    assert conn.authorise("trainee-token-xyz", session) == "watch"


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    env = {"ACV_WS_MAX_RATE_HZ": "50", "ACV_WS_BURST": "100", "ACV_WS_AUTH_TIMEOUT_S": "1",
           "ACV_WS_MAX_PER_CLIENT": "6", "ACV_WS_MAX_PER_SESSION": "3"}
    with running_server(tmp_path_factory.mktemp("acv-hardening"), viser=False, env=env) as s:
        yield s


def test_ws_unauthenticated_cannot_tell_which_sessions_exist(srv):
    sid = create(srv).json()["id"]
    codes = {}
    for name, target in (("existing", sid), ("unknown", "0123456789ab")):
        url = srv.ws_url(f"/ws/sessions/{target}")
        with connect(url + "?token=wrong-token-123", open_timeout=10) as ws:
            codes[name, "query"] = closed_code(ws)
        with connect(url, open_timeout=10) as ws:
            ws.send(json.dumps({"type": "auth", "token": "wrong-token-123"}))
            codes[name, "message"] = closed_code(ws)
        with connect(url, open_timeout=10) as ws:
            ws.send(json.dumps({"type": "ping"}))
            codes[name, "no auth"] = closed_code(ws)
    assert set(codes.values()) == {4401}, codes
    # with a valid token the client may learn that the session does not exist
    with connect(srv.ws_url("/ws/sessions/0123456789ab") + f"?token={srv.trainee_token}") as ws:
        assert closed_code(ws) == 4404


# -- item 7: every client frame rate-limited, before and after authentication ----------------
def test_token_bucket_drops_then_closes():
    from app.training.ratelimit import CLOSE, DROP, OK, TokenBucket
    t = [0.0]
    b = TokenBucket(10.0, 5, clock=lambda: t[0])
    assert [b.check() for _ in range(5)] == [OK] * 5
    assert [b.check() for _ in range(4)] == [DROP] * 4     # over the limit: dropped ...
    assert b.check() == CLOSE                               # ... and closed a burst later
    t[0] += 2.0                                             # a client that stops recovers
    assert b.check() == OK


def test_redact_replaces_token_values():
    from app.core.redact import redact
    line = '127.0.0.1:5 - "GET /api/sessions/a/track.csv?token=abc-D_1&last_s=5&control=x.y HTTP/1.1" 200'
    assert redact(line) == '127.0.0.1:5 - "GET /api/sessions/a/track.csv?token=***&last_s=5&control=*** HTTP/1.1" 200'
    assert redact('"WebSocket /ws/sessions/ab?token=Zz9" [accepted]') == '"WebSocket /ws/sessions/ab?token=***" [accepted]'
    assert redact("/trainee?session=ab&name=x") == "/trainee?session=ab&name=x"


class RawClient:
    """A WebSocket client on a plain socket (websockets' sans-I/O protocol), so that it can send
    protocol-level ping frames as fast as it likes and count the pongs."""

    def __init__(self, url: str):
        self.proto = ClientProtocol(parse_uri(url))
        u = parse_uri(url)
        self.sock = socket.create_connection((u.host, u.port), timeout=10)
        self.proto.send_request(self.proto.connect())
        self.flush()
        while not any(isinstance(e, Response) for e in self.read()):
            pass
        self.pongs = 0
        self.close_code = None

    def flush(self):
        data = b"".join(self.proto.data_to_send())
        if data:
            try:
                self.sock.sendall(data)
            except OSError:
                pass

    def read(self, timeout=10.0) -> list:
        self.sock.settimeout(timeout)
        try:
            data = self.sock.recv(65536)
        except socket.timeout:
            return []
        except OSError:
            data = b""
        if data:
            self.proto.receive_data(data)
        else:
            self.proto.receive_eof()
        events = self.proto.events_received()
        self.flush()
        for e in events:
            if getattr(e, "opcode", None) is Opcode.PONG:
                self.pongs += 1
            elif getattr(e, "opcode", None) is Opcode.CLOSE and self.proto.close_rcvd is not None:
                self.close_code = self.proto.close_rcvd.code
        if not data:
            raise EOFError
        return events

    def ping(self, i: int):
        self.proto.send_ping(struct.pack("!I", i))

    def drain(self, seconds: float):
        t_end = time.monotonic() + seconds
        try:
            while time.monotonic() < t_end:
                self.read(timeout=max(0.05, t_end - time.monotonic()))
        except EOFError:
            return True
        return False

    def close(self):
        self.sock.close()


def test_protocol_pings_are_rate_limited_before_auth(srv):
    ping_flood(srv, rate=50.0, burst=100)


def test_protocol_pings_are_rate_limited_with_the_legacy_websockets_implementation(tmp_path):
    env = {"ACV_WS_IMPL": "websockets", "ACV_WS_MAX_RATE_HZ": "50", "ACV_WS_BURST": "100"}
    with running_server(tmp_path, viser=False, env=env) as srv:
        ping_flood(srv, rate=50.0, burst=100)


def ping_flood(srv, rate: float, burst: int):
    victim = create(srv).json()
    target = create(srv).json()["id"]
    with connect(srv.ws_url(f"/ws/sessions/{victim['id']}") + f"?token={victim['control_token']}") as good:
        assert json.loads(good.recv(timeout=10))["type"] == "hello"
        c = RawClient(srv.ws_url(f"/ws/sessions/{target}"))     # never authenticates
        t0 = time.monotonic()
        for i in range(2000):                                     # as fast as possible
            c.ping(i)
        c.flush()
        closed = c.drain(3.0)
        elapsed = time.monotonic() - t0
        c.close()
        assert c.pongs <= burst + rate * elapsed + 5, (c.pongs, elapsed)
        assert closed and c.close_code == 1008, (closed, c.close_code)
        # the well-behaved client on another session keeps getting its states
        t_before = None
        for _ in range(200):
            m = json.loads(good.recv(timeout=5))
            if m["type"] == "state":
                if t_before is None:
                    t_before = m["t_s"]
                elif m["t_s"] > t_before + 0.5:
                    break
        else:
            raise AssertionError("the other client stopped getting states")


def test_json_flood_is_dropped_with_an_error_then_closed(srv):
    s = create(srv).json()
    rate, burst = 50.0, 100
    with connect(srv.ws_url(f"/ws/sessions/{s['id']}") + f"?token={s['control_token']}") as ws:
        assert json.loads(ws.recv(timeout=10))["type"] == "hello"
        t0 = time.monotonic()
        try:
            for i in range(1000):
                ws.send(json.dumps({"type": "ping", "seq": i}))
        except ConnectionClosed:
            pass
        pongs, errors = 0, []
        try:
            while True:
                m = json.loads(ws.recv(timeout=10))
                pongs += m["type"] == "pong"
                if m["type"] == "error":
                    errors.append(m)
        except ConnectionClosed as e:
            code = e.rcvd.code if e.rcvd else -1
        elapsed = time.monotonic() - t0
    assert code == 1008
    assert pongs <= burst + rate * elapsed + 5, (pongs, elapsed)
    assert len(errors) == 1 and errors[0]["code"] == 429 and "messages/s" in errors[0]["detail"], errors


def test_time_to_authenticate_is_bounded(srv):
    sid = create(srv).json()["id"]
    c = RawClient(srv.ws_url(f"/ws/sessions/{sid}"))
    t0 = time.monotonic()
    for i in range(20):                  # slow pings (within the rate) do not keep it open
        c.ping(i)
        c.flush()
        if c.drain(0.2):
            break
    else:
        c.drain(3.0)
    elapsed = time.monotonic() - t0
    c.close()
    assert c.close_code == 4401 and elapsed < 4.5, (c.close_code, elapsed)   # ACV_WS_AUTH_TIMEOUT_S=1


def test_connections_per_client_address_and_per_session_are_bounded(srv):
    """At most ACV_WS_MAX_PER_SESSION clients on one session and ACV_WS_MAX_PER_CLIENT WebSocket
    connections from one address (counted from the moment they connect): the next one is closed
    with 4429 and a reason that names the limit; a place freed is taken again."""
    hdr = srv.headers("instructor")
    a, b = (create(srv, "instructor").json() for _ in range(2))
    url = lambda s: srv.ws_url(f"/ws/sessions/{s['id']}") + f"?token={s['control_token']}"
    on_a = [connect(url(a), open_timeout=10) for _ in range(3)]
    for ws in on_a:
        assert json.loads(ws.recv(timeout=10))["type"] == "hello"
    extra = connect(url(a), open_timeout=10)
    try:
        extra.recv(timeout=10)
        pytest.fail("a fourth client on one session was let in")
    except ConnectionClosed as e:
        assert e.rcvd.code == 4429 and "3 clients" in e.rcvd.reason, e.rcvd
    on_b = [connect(url(b), open_timeout=10) for _ in range(3)]
    for ws in on_b:
        assert json.loads(ws.recv(timeout=10))["type"] == "hello"
    c = create(srv, "instructor").json()
    over = connect(url(c), open_timeout=10)         # a session with room, but the address has 6
    try:
        over.recv(timeout=10)
        pytest.fail("a seventh connection from one address was let in")
    except ConnectionClosed as e:
        assert e.rcvd.code == 4429 and "6 WebSocket connections" in e.rcvd.reason, e.rcvd
    for ws in on_b:
        ws.close()
    on_a.pop().close()

    def take_the_freed_place():                     # once the server has seen the close
        ws = connect(url(a), open_timeout=10)
        try:
            if json.loads(ws.recv(timeout=10))["type"] == "hello":
                return ws
        except ConnectionClosed:
            pass
        ws.close()
        return None
    again = wait_for(take_the_freed_place, timeout=20, what="a connection in the freed place getting its hello")
    for ws in (*on_a, again):
        ws.close()
    for s in (a, b, c):
        httpx.delete(srv.url(f"/api/sessions/{s['id']}"), headers=hdr)


# -- item 6: the trainee token's session limit; the instructor's reserve ---------------------
def test_trainee_session_limit_and_instructor_reserve(tmp_path):
    env = {"ACV_MAX_SESSIONS": "8", "ACV_MAX_SESSIONS_PER_TRAINEE_TOKEN": "3",
           "ACV_INSTRUCTOR_RESERVED_SESSIONS": "2"}
    instructor_ids = []

    def by_instructor():
        r = create(srv, "instructor")
        if r.status_code == 201:
            instructor_ids.append(r.json()["id"])
        return r.status_code

    with running_server(tmp_path, viser=False, env=env) as srv:
        hdr = srv.headers("instructor")
        results = []
        threads = [threading.Thread(target=lambda: results.append(create(srv, "trainee"))) for _ in range(6)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        codes = sorted(r.status_code for r in results)
        assert codes == [201] * 3 + [429] * 3, [(r.status_code, r.text) for r in results]
        refused = next(r for r in results if r.status_code == 429).json()["detail"]
        assert "trainee" in refused and "3" in refused, refused
        trainee_ids = [r.json()["id"] for r in results if r.status_code == 201]
        assert by_instructor() == 201                                   # trainee 3, total 4
        # the instructor deletes one of them: the trainee may create one again
        assert httpx.delete(srv.url(f"/api/sessions/{trainee_ids[0]}"), headers=hdr).status_code == 204
        assert create(srv, "trainee").status_code == 201               # trainee 3, total 4
        assert create(srv, "trainee").status_code == 429
        assert httpx.delete(srv.url(f"/api/sessions/{trainee_ids[1]}"), headers=hdr).status_code == 204
        assert [by_instructor() for _ in range(3)] == [201] * 3        # total 6 = 8 - reserve
        r = create(srv, "trainee")                                      # trainee 2 < 3, but no room left
        assert r.status_code == 429 and "reserved" in r.json()["detail"], r.text
        assert [by_instructor() for _ in range(2)] == [201] * 2        # the reserve: total 8
        r = create(srv, "instructor")
        assert r.status_code == 409 and "8" in r.json()["detail"], r.text
    # after a restart the restored sessions still count as the trainee's (2 of 3)
    with running_server(tmp_path, viser=False, env=env) as srv:
        hdr = srv.headers("instructor")
        assert len(httpx.get(srv.url("/api/sessions"), headers=hdr).json()) == 8
        for sid in instructor_ids[:4]:
            assert httpx.delete(srv.url(f"/api/sessions/{sid}"), headers=hdr).status_code == 204
        assert create(srv, "trainee").status_code == 201                 # trainee 3, total 5
        r = create(srv, "trainee")
        assert r.status_code == 429 and "3" in r.json()["detail"], r.text


# -- item 9: tokens in logs and the banner ---------------------------------------------------
def test_tokens_are_redacted_from_the_logs(tmp_path):
    with running_server(tmp_path, viser=False, extra_args=("--log-level", "info")) as srv:
        s = create(srv).json()
        ctl = s["control_token"]
        httpx.get(srv.url(f"/api/sessions?token={srv.trainee_token}"))
        httpx.get(srv.url(f"/api/sessions/{s['id']}/track.csv?token={srv.instructor_token}&last_s=5"))
        httpx.get(srv.url(f"/api/sessions/{s['id']}/track.csv?last_s=5&control={ctl}"))
        httpx.get(srv.url(f"/trainee?session={s['id']}&control={ctl}"))
        for tok in (ctl, srv.instructor_token):
            with connect(srv.ws_url(f"/ws/sessions/{s['id']}") + f"?token={tok}") as ws:
                assert json.loads(ws.recv(timeout=10))["type"] == "hello"
        with connect(srv.ws_url(f"/ws/sessions/{s['id']}") + "?token=bad-token-xyz") as ws:
            closed_code(ws)
        log = wait_for(lambda: (t := srv.log()) and "token=***" in t and "control=***" in t
                       and "WebSocket /ws/sessions/" in t and t, timeout=20, what="the access log lines",
                       seen=lambda: srv.log()[-2000:])
    assert "track.csv" in log and "WebSocket /ws/sessions/" in log, log[-2000:]   # the requests were logged
    assert "token=***" in log and "control=***" in log, log[-2000:]
    for secret in (srv.trainee_token, srv.instructor_token, ctl, "bad-token-xyz"):
        assert secret not in log, (secret, log)


def test_banner_prints_the_tokens_only_when_just_made(tmp_path):
    srv = start_server(tmp_path, viser=False, tokens=None)
    try:
        first = srv.log()
    finally:
        srv.stop()
    assert f"/trainee?token={srv.trainee_token}" in first and srv.instructor_token in first
    srv2 = start_server(tmp_path, viser=False, tokens=None)
    try:
        second = srv2.log()
    finally:
        srv2.stop()
    assert srv2.trainee_token == srv.trainee_token
    assert srv.trainee_token not in second and srv.instructor_token not in second, second
    assert "/trainee" in second and "tokens.json" in second and "--print-tokens" in second, second
    srv3 = start_server(tmp_path, viser=False, tokens=None, extra_args=("--print-tokens",))
    try:
        third = srv3.log()
    finally:
        srv3.stop()
    assert f"/instructor?token={srv.instructor_token}" in third, third
    with running_server(tmp_path / "env", viser=False) as srv4:        # tokens from the environment
        fourth = srv4.log()
    assert srv4.trainee_token not in fourth and srv4.instructor_token not in fourth, fourth
    assert "ACV_TRAINEE_TOKEN" in fourth, fourth
