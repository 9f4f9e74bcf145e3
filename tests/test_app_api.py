"""Headless tests of the service against a real server process (uvicorn on free ports, see
tests/servers.py) with real HTTP and WebSocket clients: sessions, steering, the auth matrix,
wind and scenarios, malformed / oversize / flooding messages, reconnection, restart."""
from __future__ import annotations

import json
import time

import httpx
import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from servers import running_server, start_server


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("acv-api"), viser=False) as s:
        yield s


def create(srv, role="trainee", **body) -> dict:
    r = httpx.post(srv.url("/api/sessions"), json=body, headers=srv.headers(role))
    assert r.status_code == 201, r.text
    return r.json()


def ws_connect(srv, sid, token=None, first=None):
    url = srv.ws_url(f"/ws/sessions/{sid}") + (f"?token={token}" if token else "")
    ws = connect(url, open_timeout=10, close_timeout=5)
    if first is not None:
        ws.send(json.dumps(first))
    return ws


def recv(ws, timeout=5.0) -> dict:
    return json.loads(ws.recv(timeout=timeout))


def until(ws, pred, timeout=10.0) -> dict:
    """The first message with pred(msg) true (other messages are skipped)."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        m = recv(ws, timeout=max(0.1, t_end - time.monotonic()))
        if pred(m):
            return m
    raise AssertionError("no such message in time")


def states_for(ws, seconds: float) -> list[dict]:
    """Simulation-time based: the state messages until t_s advanced by ``seconds``."""
    first = until(ws, lambda m: m["type"] == "state")
    out = [first]
    while out[-1]["t_s"] < first["t_s"] + seconds:
        m = recv(ws)
        if m["type"] == "state":
            out.append(m)
    return out


def closed_code(ws, timeout=5.0) -> int:
    try:
        while True:
            ws.recv(timeout=timeout)
    except ConnectionClosed as e:
        return e.rcvd.code if e.rcvd else -1


def dheading(a, b):
    return (b - a + 180.0) % 360.0 - 180.0


def test_health_reports_loop_timing(srv):
    h = httpx.get(srv.url("/api/health")).json()
    assert h["status"] == "ok" and h["loop"]["running"] and h["loop"]["ticks"] > 0
    assert set(h["loop"]["lateness_ms"]) >= {"p50", "p99", "max"}
    assert h["physics_hz"] == 50 and h["stream_hz"] == 20
    assert httpx.get(srv.url("/docs")).status_code == 200
    paths = httpx.get(srv.url("/openapi.json")).json()["paths"]
    assert {"/api/sessions", "/api/sessions/{session_id}/wind", "/api/wind"} <= set(paths)


def test_create_list_get_session(srv):
    s = create(srv, name="alpha", speed_kn=25, heading_deg=90)
    assert set(s) >= {"id", "control_token", "name", "state", "wind"}
    assert s["state"]["heading_deg"] == pytest.approx(90.0) and s["state"]["speed_kn"] == pytest.approx(25.0)
    lst = httpx.get(srv.url("/api/sessions"), headers=srv.headers("trainee")).json()
    mine = [x for x in lst if x["id"] == s["id"]]
    assert mine and "control_token" not in mine[0]          # trainees do not see others' tokens
    one = httpx.get(srv.url(f"/api/sessions/{s['id']}"), headers=srv.headers("instructor")).json()
    assert one["control_token"] == s["control_token"] and one["name"] == "alpha"
    assert httpx.get(srv.url("/api/sessions/nope"), headers=srv.headers()).status_code == 404


def test_steering_positive_rudder_increases_heading(srv):
    s = create(srv)
    with ws_connect(srv, s["id"], s["control_token"]) as ws:
        hello = recv(ws)
        assert hello == {**hello, "type": "hello", "protocol": 1, "role": "control", "session_id": s["id"]}
        h0 = until(ws, lambda m: m["type"] == "state")["heading_deg"]
        ws.send(json.dumps({"type": "command", "seq": 1, "rudder_deg": 20}))
        st = states_for(ws, 6.0)
        assert any(m["ack_seq"] == 1 for m in st)
        assert st[-1]["rudder_deg"] == pytest.approx(20.0) and st[-1]["rudder_cmd_deg"] == pytest.approx(20.0)
        turned = dheading(h0, st[-1]["heading_deg"])
        assert turned > 1.0 and st[-1]["r_degps"] > 0
        ws.send(json.dumps({"type": "command", "seq": 2, "rudder_deg": -25}))
        st = states_for(ws, 8.0)
        assert st[-1]["r_degps"] < 0                         # now turning to port


def test_session_track_is_a_trial_log(srv):
    """GET /api/sessions/{id}/track.csv: the steered session's 10 Hz track in the trial-log format,
    for a role token or the session's own control token; the service accepts it as a trial."""
    from sim.triallog import read_trial_log
    s = create(srv, name="debrief", heading_deg=10)
    with ws_connect(srv, s["id"], s["control_token"]) as ws:
        until(ws, lambda m: m["type"] == "state")
        ws.send(json.dumps({"type": "command", "seq": 1, "rudder_deg": 20}))
        st = states_for(ws, 8.0)
    url = srv.url(f"/api/sessions/{s['id']}/track.csv")
    r = httpx.get(url, headers=srv.headers("trainee"))
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("text/csv") and "attachment" in r.headers["content-disposition"]
    log = read_trial_log(r.content, name="track.csv")
    assert log.meta["session_id"] == s["id"] and log.meta["manoeuvre"] == "training session debrief"
    dt = np.diff(log.t)
    assert log.t[-1] >= st[-1]["t_s"] - 1.0 and 0.07 < dt.min() and dt.max() < 1.0
    assert len(log.t) == pytest.approx((log.t[-1] - log.t[0]) / 0.1 + 1, rel=0.05)
    assert np.degrees(log.rudder).max() == pytest.approx(20.0, abs=1e-3)
    turned = np.degrees(np.unwrap(log.psi))
    assert turned[0] == pytest.approx(10.0, abs=0.5) and turned[-1] - turned[0] > 2.0   # positive rudder: to starboard
    own = httpx.get(url, params={"control": s["control_token"]})           # the trainee page's link
    assert own.status_code == 200 and own.content.count(b"\n") > 10
    assert httpx.get(url, params={"control": "wrong-token-xyz"}).status_code == 401
    assert httpx.get(url).status_code == 401
    short = read_trial_log(httpx.get(url, params={"last_s": 2, "token": srv.trainee_token}).content, name="t.csv")
    assert short.t[-1] - short.t[0] <= 2.0 + 1e-6 and len(short.t) >= 15
    assert httpx.get(url, params={"last_s": -1}, headers=srv.headers()).status_code == 422
    assert httpx.get(srv.url("/api/sessions/nope/track.csv"), headers=srv.headers()).status_code == 404
    up = httpx.post(srv.url("/api/trials"), files={"file": ("track.csv", r.content, "text/csv")},
                    headers=srv.headers("instructor"), timeout=60)
    assert up.status_code == 201, up.text
    assert httpx.delete(srv.url(f"/api/sessions/{s['id']}"), headers=srv.headers("instructor")).status_code == 204
    # a deleted session is ended as an idle one is: gone from the list, its track kept for the debrief
    assert httpx.get(srv.url(f"/api/sessions/{s['id']}"), headers=srv.headers()).status_code == 404
    assert httpx.get(url, params={"control": s["control_token"]}).status_code == 200
    ended = httpx.get(srv.url("/api/sessions/ended"), headers=srv.headers()).json()
    assert any(e["id"] == s["id"] and "deleted" in e["reason"] for e in ended), ended


def test_rest_auth_matrix(srv):
    s = create(srv)
    sid = s["id"]
    wind = {"speed_mps": 1.0, "from_deg": 10.0}
    cases = [("POST", "/api/sessions", {}, False), ("GET", "/api/sessions", None, False),
             ("GET", f"/api/sessions/{sid}", None, False),
             ("PUT", f"/api/sessions/{sid}/wind", wind, True), ("PUT", "/api/wind", wind, True),
             ("POST", f"/api/sessions/{sid}/scenario", {"events": []}, True),
             ("POST", "/api/scenario", {"events": []}, True),
             ("DELETE", f"/api/sessions/{sid}", None, True)]
    for method, path, body, instructor_only in cases:
        kw = {"json": body} if body is not None else {}
        assert httpx.request(method, srv.url(path), **kw).status_code == 401, path
        bad = {"Authorization": "Bearer not-a-token"}
        assert httpx.request(method, srv.url(path), headers=bad, **kw).status_code == 401, path
        ctl = {"Authorization": f"Bearer {s['control_token']}"}   # a control token is no role token
        assert httpx.request(method, srv.url(path), headers=ctl, **kw).status_code == 401, path
        r = httpx.request(method, srv.url(path), headers=srv.headers("trainee"), **kw)
        assert r.status_code == (403 if instructor_only else (201 if method == "POST" else 200)), (path, r.text)
        r = httpx.request(method, srv.url(path), headers=srv.headers("instructor"), **kw)
        assert r.status_code in (200, 201, 204), (path, r.text)
    r = httpx.get(srv.url("/api/sessions"))
    assert r.headers["www-authenticate"] == "Bearer" and "token" in r.json()["detail"]


def test_ws_auth_matrix(srv):
    s = create(srv)
    sid = s["id"]
    for tok in (s["control_token"], srv.instructor_token):         # query parameter
        with ws_connect(srv, sid, tok) as ws:
            assert recv(ws)["role"] == "control"
    with ws_connect(srv, sid, first={"type": "auth", "token": s["control_token"]}) as ws:   # first message
        assert recv(ws)["role"] == "control"
    with ws_connect(srv, sid, srv.trainee_token) as ws:            # the trainee token only watches
        assert recv(ws)["role"] == "watch"
        ws.send(json.dumps({"type": "command", "rudder_deg": 5}))
        e = until(ws, lambda m: m["type"] == "error")
        assert e["code"] == 403 and "read-only" in e["detail"]
        assert until(ws, lambda m: m["type"] == "state")["rudder_cmd_deg"] == 0.0
    other = create(srv)
    for ws in (ws_connect(srv, sid, "wrong-token"), ws_connect(srv, sid, other["control_token"]),
               ws_connect(srv, sid, first={"type": "command", "rudder_deg": 1}),
               ws_connect(srv, sid, first={"type": "auth", "token": "nope"})):
        with ws:
            assert closed_code(ws) == 4401
    with ws_connect(srv, "no-such-session", srv.instructor_token) as ws:
        assert closed_code(ws) == 4404


def test_wind_changes_the_drift(srv):
    s = create(srv)
    hdr = srv.headers("instructor")
    with ws_connect(srv, s["id"], s["control_token"]) as ws:
        calm = states_for(ws, 3.0)[-1]
        assert abs(calm["drift_deg"]) < 0.5 and calm["wind_speed_mps"] == 0.0
        r = httpx.put(srv.url(f"/api/sessions/{s['id']}/wind"), headers=hdr,
                      json={"speed_mps": 15.0, "from_deg": 90.0})       # a beam wind from starboard
        assert r.status_code == 200, r.text
        windy = states_for(ws, 4.0)[-1]
        assert windy["wind_speed_mps"] == pytest.approx(15.0) and windy["wind_from_deg"] == pytest.approx(90.0)
        assert abs(windy["drift_deg"]) > abs(calm["drift_deg"]) + 1.0
    rec = httpx.get(srv.url(f"/api/sessions/{s['id']}"), headers=hdr).json()
    assert rec["wind"]["speed_mps"] == 15.0


def test_scenario_with_timed_events(srv):
    s = create(srv)
    body = {"wind": {"speed_mps": 1.0, "from_deg": 0.0},
            "events": [{"after_s": 1.0, "kind": "step", "speed_mps": 6.0, "from_deg": 45.0},
                       {"after_s": 2.0, "kind": "ramp", "ramp_s": 2.0, "speed_mps": 2.0, "from_deg": 45.0}]}
    r = httpx.post(srv.url(f"/api/sessions/{s['id']}/scenario"), json=body, headers=srv.headers())
    assert r.status_code == 200, r.text
    with ws_connect(srv, s["id"], s["control_token"]) as ws:
        seen = [m["wind_speed_mps"] for m in states_for(ws, 5.0)]
    assert 6.0 in seen and any(2.0 < v < 6.0 for v in seen) and seen[-1] == pytest.approx(2.0)
    r = httpx.put(srv.url("/api/wind"), json={"speed_mps": 2.0, "from_deg": 135.0, "gust_speed_mps": 1.0,
                                              "gust_dir_deg": 5.0}, headers=srv.headers())
    assert r.status_code == 200 and r.json()["sessions"] >= 1
    with ws_connect(srv, s["id"], s["control_token"]) as ws:
        st = states_for(ws, 3.0)
    dirs = [m["wind_from_deg"] for m in st[1:]]     # st[0] may predate the next tick (the change)
    assert all(129.9 <= d <= 140.1 for d in dirs) and len(set(dirs)) > 1, dirs    # gusts within +-5 deg


def test_bad_rest_input_gets_4xx_never_500(srv):
    hdr = srv.headers("instructor")
    sid = create(srv)["id"]
    for body in ({"speed_kn": -1}, {"speed_kn": "fast"}, {"heading_deg": 400}, {"name": ""},
                 {"name": "x" * 100}, {"unknown": 1}, [1, 2], {"speed_kn": None}):
        r = httpx.post(srv.url("/api/sessions"), json=body, headers=hdr)
        assert r.status_code == 422, (body, r.text)
        assert "detail" in r.json()
    r = httpx.post(srv.url("/api/sessions"), content=b"{not json", headers={**hdr, "Content-Type": "application/json"})
    assert r.status_code == 422
    r = httpx.post(srv.url("/api/sessions"), content=b'{"speed_kn": NaN}', headers={**hdr, "Content-Type": "application/json"})
    assert r.status_code == 422 and "speed_kn" in r.text
    r = httpx.post(srv.url("/api/sessions"), json={"model_id": "nope"}, headers=hdr)
    assert r.status_code == 404 and "nope" in r.json()["detail"]
    for body in ({"speed_mps": -1, "from_deg": 0}, {"speed_mps": 1, "from_deg": 361}, {"speed_mps": 1},
                 {"speed_mps": 1, "from_deg": 0, "gust_dir_deg": 400}):
        r = httpx.put(srv.url(f"/api/sessions/{sid}/wind"), json=body, headers=hdr)
        assert r.status_code == 422, (body, r.text)
    r = httpx.post(srv.url(f"/api/sessions/{sid}/scenario"), headers=hdr,
                   json={"events": [{"after_s": 1, "kind": "jump", "speed_mps": 1, "from_deg": 0}]})
    assert r.status_code == 422 and "kind" in r.text
    r = httpx.put(srv.url("/api/sessions/nope/wind"), json={"speed_mps": 1, "from_deg": 0}, headers=hdr)
    assert r.status_code == 404


def test_malformed_messages_get_errors_and_the_connection_stays(srv):
    s = create(srv)
    bad = ["not json", "[1, 2]", "42", '{"no_type": 1}', '{"type": "teleport"}',
           '{"type": "command", "rudder_deg": "5"}', '{"type": "command", "rudder_deg": NaN}',
           '{"type": "command", "rudder_deg": Infinity}', '{"type": "command", "rudder_deg": 45}',
           '{"type": "command", "pitch_port": 1.5}', '{"type": "command", "bow_thruster": true}',
           '{"type": "command", "rudder": 5}', '{"type": "hello", "protocol": 99}', '{"type": "auth", "token": "x"}']
    with ws_connect(srv, s["id"], s["control_token"]) as ws:
        for text in bad:
            ws.send(text)
            e = until(ws, lambda m: m["type"] == "error")
            assert e["detail"], text
        ws.send(b"\x00\x01binary")
        assert "binary" in until(ws, lambda m: m["type"] == "error")["detail"]
        ws.send(json.dumps({"type": "ping", "seq": 5}))
        assert until(ws, lambda m: m["type"] == "pong")["seq"] == 5
        st = until(ws, lambda m: m["type"] == "state")
        assert st["rudder_cmd_deg"] == 0.0 and st["pitch_port_cmd"] <= 1.0    # nothing bad was applied


def test_oversize_message_closes_1009(srv):
    s = create(srv)
    with ws_connect(srv, s["id"], s["control_token"]) as ws:
        recv(ws)
        ws.send(json.dumps({"type": "command", "rudder_deg": 1, "pad": "x" * 5000}))
        assert closed_code(ws) == 1009
    with ws_connect(srv, s["id"], s["control_token"]) as ws:        # above the protocol limit too
        recv(ws)
        try:
            ws.send("x" * 200_000)
        except ConnectionClosed:
            pass
        assert closed_code(ws) == 1009


def test_flooding_client_closes_1008(srv):
    s = create(srv)
    with ws_connect(srv, s["id"], s["control_token"]) as ws:
        recv(ws)
        msg = json.dumps({"type": "ping"})
        try:
            for _ in range(1000):
                ws.send(msg)
        except ConnectionClosed:
            pass
        assert closed_code(ws) == 1008
    with ws_connect(srv, s["id"], s["control_token"]) as ws:        # a new connection is fine
        assert recv(ws)["type"] == "hello"


def test_reconnection_continues_the_session(srv):
    s = create(srv)
    with ws_connect(srv, s["id"], s["control_token"]) as ws:
        ws.send(json.dumps({"type": "command", "seq": 9, "rudder_deg": 15, "pitch_port": 0.8}))
        before = until(ws, lambda m: m["type"] == "state" and m["ack_seq"] == 9)
    time.sleep(0.5)
    with ws_connect(srv, s["id"], first={"type": "auth", "token": s["control_token"]}) as ws:
        assert recv(ws)["type"] == "hello"
        after = until(ws, lambda m: m["type"] == "state")
    assert after["tick"] > before["tick"] and after["t_s"] > before["t_s"]
    assert after["rudder_cmd_deg"] == pytest.approx(15.0) and after["pitch_port_cmd"] == pytest.approx(0.8)
    assert after["ack_seq"] == 9 and abs(after["x_m"]) + abs(after["y_m"]) > abs(before["x_m"]) + abs(before["y_m"])


def test_delete_ends_the_session_for_its_clients(srv):
    s = create(srv)
    with ws_connect(srv, s["id"], s["control_token"]) as ws:
        recv(ws)
        r = httpx.delete(srv.url(f"/api/sessions/{s['id']}"), headers=srv.headers("instructor"))
        assert r.status_code == 204
        assert until(ws, lambda m: m["type"] == "ended")["detail"]
        assert closed_code(ws) == 4410
    assert httpx.get(srv.url(f"/api/sessions/{s['id']}"), headers=srv.headers()).status_code == 404
    assert httpx.delete(srv.url(f"/api/sessions/{s['id']}"), headers=srv.headers()).status_code == 404


def test_generated_tokens_links_and_restart(tmp_path):
    """No token variables: the server makes tokens, prints links with them, and keeps them and
    the accepted sessions across a restart (even after SIGKILL)."""
    srv = start_server(tmp_path, viser=False, tokens=None)
    try:
        log = srv.log()
        assert f"/trainee?token={srv.trainee_token}" in log and f"/instructor?token={srv.instructor_token}" in log
        s = create(srv, name="kept")
        httpx.put(srv.url(f"/api/sessions/{s['id']}/wind"), json={"speed_mps": 3.0, "from_deg": 45.0},
                  headers=srv.headers()).raise_for_status()
    finally:
        srv.kill()
    srv2 = start_server(tmp_path, viser=False, tokens=None)
    try:
        assert (srv2.trainee_token, srv2.instructor_token) == (srv.trainee_token, srv.instructor_token)
        lst = httpx.get(srv2.url("/api/sessions"), headers=srv2.headers()).json()
        kept = [x for x in lst if x["id"] == s["id"]]
        assert kept and kept[0]["name"] == "kept" and kept[0]["control_token"] == s["control_token"]
        assert kept[0]["wind"]["speed_mps"] == 3.0
        with ws_connect(srv2, s["id"], s["control_token"]) as ws:
            assert recv(ws)["role"] == "control"
    finally:
        srv2.stop()


def test_busy_viser_port_fails_clearly(tmp_path):
    import socket
    import subprocess
    import sys

    from servers import ROOT
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "app", "--port", "0", "--viser-port", str(port),
                            "--data-dir", str(tmp_path)], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 1
    assert f"viser port {port} on 127.0.0.1 is busy" in r.stderr


def test_track_recording_can_be_turned_off(tmp_path):
    """--track-s 0 (ACV_TRACK_S=0): no recording; the track endpoint says so (409)."""
    with running_server(tmp_path, viser=False, extra_args=("--track-s", "0")) as srv:
        s = create(srv)
        time.sleep(1.0)
        r = httpx.get(srv.url(f"/api/sessions/{s['id']}/track.csv"), headers=srv.headers())
        assert r.status_code == 409 and "recording is off" in r.json()["detail"], r.text


def test_thread_mode_steers_too(tmp_path):
    """--physics-thread: the real-time loop in a thread of the server instead of its own process."""
    with running_server(tmp_path, viser=False, extra_args=("--physics-thread",)) as srv:
        h = httpx.get(srv.url("/api/health")).json()
        assert h["loop"]["running"]
        s = create(srv)
        with ws_connect(srv, s["id"], s["control_token"]) as ws:
            h0 = until(ws, lambda m: m["type"] == "state")["heading_deg"]
            ws.send(json.dumps({"type": "command", "seq": 1, "rudder_deg": 20}))
            st = states_for(ws, 6.0)
        assert any(m["ack_seq"] == 1 for m in st) and dheading(h0, st[-1]["heading_deg"]) > 1.0
        tr = httpx.get(srv.url(f"/api/sessions/{s['id']}/track.csv"), headers=srv.headers())
        assert tr.status_code == 200 and tr.text.count("\n") > 40          # recorded from the ticks too
