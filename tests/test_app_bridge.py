"""The trainee's bridge (issue 12) without a browser: the start position x_m, y_m (REST and the
state's frame), course and speed over ground and the air-relative quantities of the state message
against a hand computation in a turn with drift and wind, the predictor (the server's look-ahead
with the session's own model), the session record's clients, idle sessions ending."""
from __future__ import annotations

import json
import math
import time

import httpx
import numpy as np
import pytest

from app.training.protocol import StateMessage, encode_state, state_dict
from app.training.sessions import SessionManager
from sim.units import DEG, KNOT
from sim.wind import WindScenario

from conftest import wait_for
from servers import running_server


def turning_session(wind=WindScenario(8.0, 250.0), rudder_deg=20.0, seconds=40.0, heading_deg=30.0):
    """A session in a steady starboard turn (rudder held), with a wind."""
    m = SessionManager(dt=0.02)
    s = m.create("turn", heading_deg=heading_deg, wind=wind, x_m=1500.0, y_m=-700.0)
    s.submit({"rudder": rudder_deg * DEG})
    for _ in range(int(round(seconds / 0.02))):
        m.step_all()
    return m, s


# -- 1. contracts: cog / sog and the air-relative quantities ------------------------------------
def test_cog_sog_in_a_turn_with_drift_match_a_hand_computation():
    m, s = turning_session()
    snap = s.snapshot()
    st = state_dict(snap)
    StateMessage(**st)                                    # the documented message model accepts it
    x, y, psi, u, v, r = s.x
    assert r > 0 and st["drift_deg"] > 5.0                # a starboard turn, with a visible drift
    # by hand: the velocity over the ground in the earth frame (docs/model.md section 2)
    vn = u * math.cos(psi) - v * math.sin(psi)
    ve = u * math.sin(psi) + v * math.cos(psi)
    cog = math.degrees(math.atan2(ve, vn)) % 360.0
    assert st["cog_deg"] == pytest.approx(cog, abs=1e-4)
    assert st["sog_kn"] == pytest.approx(math.hypot(vn, ve) / KNOT, abs=1e-4)
    # the drift angle is the heading minus the course; in a starboard turn the course lags the
    # heading (the bow is inside the turn)
    assert (st["heading_deg"] - st["cog_deg"]) % 360.0 == pytest.approx(st["drift_deg"] % 360.0, abs=1e-3)
    # the course is where the craft actually goes: one more tick moves it along cog
    x0, y0 = x, y
    m.step_all()
    dx, dy = s.x[0] - x0, s.x[1] - y0
    assert math.degrees(math.atan2(dy, dx)) % 360.0 == pytest.approx(cog, abs=0.05)
    assert math.hypot(dx, dy) / 0.02 / KNOT == pytest.approx(st["sog_kn"], rel=2e-3)


def test_air_relative_speed_and_winds_relative_to_the_bow():
    m, s = turning_session(wind=WindScenario(10.0, 90.0), rudder_deg=0.0, seconds=0.02, heading_deg=0.0)
    st = state_dict(s.snapshot())
    _, _, psi, u, v, _ = s.x
    # heading north with a wind from the east: the true wind comes from 90 deg to starboard;
    # u_a = u + V cos(psi_w - psi), v_a = v + V sin(psi_w - psi) (docs/model.md section 1)
    ua, va = u + 10.0 * math.cos(90 * DEG - psi), v + 10.0 * math.sin(90 * DEG - psi)
    assert st["wind_rel_deg"] == pytest.approx(90.0 - math.degrees(psi), abs=1e-4)
    assert st["air_speed_kn"] == pytest.approx(math.hypot(ua, va) / KNOT, abs=1e-4)
    assert st["apparent_wind_mps"] == pytest.approx(math.hypot(ua, va), abs=1e-4)
    assert st["apparent_wind_rel_deg"] == pytest.approx(math.degrees(math.atan2(va, ua)), abs=1e-4)
    assert 0 < st["apparent_wind_rel_deg"] < 90          # from ahead and starboard


def test_the_fast_encoder_gives_the_same_new_fields():
    m, s = turning_session()
    snap = s.snapshot()
    a, b = json.loads(encode_state(snap)), state_dict(snap)
    assert set(a) == set(b)
    for k in ("cog_deg", "sog_kn", "air_speed_kn", "apparent_wind_mps", "apparent_wind_rel_deg",
              "wind_rel_deg", "x_m", "y_m"):
        assert a[k] == pytest.approx(b[k], abs=2e-3), k


def test_state_position_is_from_the_origin():
    m = SessionManager(dt=0.02)
    s = m.create("far", x_m=20000.0, y_m=-3000.0, heading_deg=90.0)
    st = state_dict(s.snapshot())
    assert (st["x_m"], st["y_m"]) == (20000.0, -3000.0)
    m.step_all()
    st = state_dict(s.snapshot())
    assert st["x_m"] == pytest.approx(20000.0, abs=1e-6) and st["y_m"] > -3000.0     # heading east


# -- server ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("acv-bridge"), viser=False) as s:
        yield s


def test_rest_start_position(srv):
    h = srv.headers("trainee")
    r = httpx.post(srv.url("/api/sessions"), json={"name": "Far", "x_m": 20000, "y_m": -5000.5}, headers=h)
    assert r.status_code == 201, r.text
    s = r.json()
    assert (s["x_m"], s["y_m"]) == (20000.0, -5000.5)
    assert s["state"]["x_m"] == pytest.approx(20000.0, abs=50) and s["state"]["y_m"] == pytest.approx(-5000.5, abs=50)
    g = httpx.get(srv.url(f"/api/sessions/{s['id']}"), headers=h).json()
    assert (g["x_m"], g["y_m"]) == (20000.0, -5000.5)
    # defaults: the origin
    d = httpx.post(srv.url("/api/sessions"), json={}, headers=h).json()
    assert (d["x_m"], d["y_m"]) == (0.0, 0.0)
    # at most 100 km from the origin (each component within, and the distance too)
    for body in ({"x_m": 100001}, {"y_m": -100000.5}, {"x_m": 80000, "y_m": 80000},
                 {"x_m": float("nan")}):
        try:
            r = httpx.post(srv.url("/api/sessions"), content=json.dumps(body), headers={**h, "Content-Type": "application/json"})
        except ValueError:
            continue
        assert r.status_code == 422, (body, r.text)
    ok = httpx.post(srv.url("/api/sessions"), json={"x_m": 70000, "y_m": -70000}, headers=h)
    assert ok.status_code == 201


def test_the_store_keeps_the_start_position(tmp_path):
    from app.core.store import Store
    st = Store(tmp_path / "a.sqlite")
    base = {"name": "n", "model_id": "default", "control_token": "t", "speed_kn": 30.0, "heading_deg": 0.0,
            "wind": {}, "created_at": 1.0}
    st.insert_session({**base, "id": "a1", "x_m": 20000.0, "y_m": -4.5})
    st.insert_session({**base, "id": "b2"})
    recs = {r["id"]: r for r in st.list_sessions()}
    assert (recs["a1"]["x_m"], recs["a1"]["y_m"]) == (20000.0, -4.5)
    assert (recs["b2"]["x_m"], recs["b2"]["y_m"]) == (0.0, 0.0)
    assert st.delete_session("a1") and [r["id"] for r in st.list_sessions()] == ["b2"]


# -- 2. the predictor ------------------------------------------------------------------------
def test_the_predictor_bends_to_starboard_and_matches_a_fine_integration():
    from app.training.predictor import held_wind, predict_sessions
    from sim.integrate import simulate
    m, s = turning_session(wind=WindScenario(5.0, 120.0, 1.0, 5.0, seed=3), rudder_deg=15.0, seconds=30.0)
    assert s.x[5] > 0                                     # turning to starboard now
    msg = predict_sessions([s])[0]
    assert msg["type"] == "predictor" and msg["session_id"] == s.id and msg["t_s"] == pytest.approx(s.t)
    pts = np.array(msg["points"])
    assert len(pts) == 31 and pts[0] == pytest.approx(s.x[:2], abs=0.01)
    # bends to starboard (docs/model.md: x north, y east, bearings clockwise from north): the
    # bearing of each predicted leg is larger than the one before, and every point lies to the
    # right of the present course over ground
    d = np.diff(pts, axis=0)
    bearings = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    assert (np.diff(bearings) > 0).all() and bearings[-1] - bearings[0] > math.radians(45)
    cog = math.radians(state_dict(s.snapshot())["cog_deg"])
    right = np.array([-math.sin(cog), math.cos(cog)])
    assert ((pts[1:] - pts[0]) @ right > 0).all()
    assert (msg["at_60s"]["heading_deg"] - math.degrees(s.x[2])) % 360.0 > 45.0
    # the same model integrated separately at the physics' own step, from the same state, the same
    # held command (the actuators moving on at their rates) and the same held mean wind
    w = held_wind(s)
    from sim.wind import WindScenario as WS
    tr = simulate(s.model, s.x, lambda t, x, c: s.cmd, 60.0, dt=0.02, log_dt=0.02,
                  wind=WS(w[0], math.degrees(w[1])), u0=s.act)
    k30 = int(round(30.0 / 0.02))
    ref30 = tr.x[k30, :2]
    at30 = np.array([msg["at_30s"]["x_m"], msg["at_30s"]["y_m"]])
    assert msg["at_30s"]["t_ahead_s"] == 30.0
    assert np.linalg.norm(at30 - ref30) < 2.0, (at30, ref30)
    assert np.linalg.norm(np.array([msg["at_60s"]["x_m"], msg["at_60s"]["y_m"]]) - tr.x[-1, :2]) < 5.0


def stepped_sessions(n: int, heading_step_deg: float, wind_mps: float, wind_step_deg: float,
                     rudder_step_deg: float, ticks: int = 100):
    """n sessions on differing headings, winds and rudders (centred on 0), stepped ``ticks`` ticks."""
    m = SessionManager(dt=0.02)
    ss = [m.create(f"c{i}", heading_deg=heading_step_deg * i, wind=WindScenario(wind_mps, wind_step_deg * i))
          for i in range(n)]
    for i, s in enumerate(ss):
        s.submit({"rudder": (i - (n - 1) / 2) * rudder_step_deg * DEG})
    for _ in range(ticks):
        m.step_all()
    return m, ss


def test_the_predictor_batch_path_equals_the_scalar_one():
    from app.training import predictor as P
    m, ss = stepped_sessions(3, heading_step_deg=10.0, wind_mps=4.0, wind_step_deg=20.0, rudder_step_deg=8.0)
    scalar = P.predict_sessions(ss)
    old = P.BATCH_MIN
    P.BATCH_MIN = 1
    try:
        batch = P.predict_sessions(ss)
    finally:
        P.BATCH_MIN = old
    for a, b in zip(scalar, batch):
        assert np.allclose(a["points"], b["points"], atol=0.02)


def test_the_predictor_worker_process_gives_the_same_messages_and_starts_again_when_killed():
    """The predictor integrates in a worker process of its own (app/training/predictor.py): the
    same messages as in the server's thread, the models sent once, a killed worker replaced."""
    import os
    import signal
    from app.training import predictor as P
    m, ss = stepped_sessions(4, heading_step_deg=30.0, wind_mps=6.0, wind_step_deg=40.0, rudder_step_deg=6.0)
    here = {m_["session_id"]: m_ for m_ in P.predict_sessions(ss)}
    w = P.PredictorWorker(nice=0)
    try:
        got = dict(w.run(ss, m.actuators))
        assert set(got) == {s.id for s in ss}
        for sid, text in got.items():
            assert json.loads(text) == here[sid]              # the same model, numbers and rounding
        assert len(w._sent) == 1                              # one model, sent once
        pid = next(iter(w._pool._processes))
        os.kill(pid, signal.SIGKILL)
        wait_for(lambda: not os.path.exists(f"/proc/{pid}") or open(f"/proc/{pid}/stat").read().split()[2] == "Z",
                 timeout=20, what=f"the predictor's worker {pid} gone")
        assert w.run(ss, m.actuators) == [] and w.restarts == 1    # this run is lost, said in the log
        again = dict(w.run(ss, m.actuators))                       # a new worker, the model sent again
        assert json.loads(again[ss[0].id]) == here[ss[0].id]
        w.MAX_MODELS = 0                                           # bounded: beyond it, a fresh worker
        first = w._pool
        assert dict(w.run(ss, m.actuators)) == again and w._pool is not first and len(w._sent) == 1
    finally:
        w.close()


def test_the_websocket_is_not_compressed_by_default(srv):
    """permessage-deflate is not negotiated (setting ws_compression, off): compressing 20 small
    state messages a second a client cost the event loop more than it saved."""
    from websockets.sync.client import connect
    s = httpx.post(srv.url("/api/sessions"), json={"name": "Plain"}, headers=srv.headers("trainee")).json()
    with connect(srv.ws_url(f"/ws/sessions/{s['id']}"), open_timeout=10) as ws:     # offers deflate
        assert "permessage-deflate" in ws.request.headers.get("Sec-WebSocket-Extensions", "")
        assert ws.response.headers.get("Sec-WebSocket-Extensions") is None


def test_predictor_messages_on_the_websocket(srv):
    from websockets.sync.client import connect
    s = httpx.post(srv.url("/api/sessions"), json={"name": "Pred", "x_m": 20000, "heading_deg": 90},
                   headers=srv.headers("trainee")).json()
    with connect(srv.ws_url(f"/ws/sessions/{s['id']}"), open_timeout=10) as ws:
        ws.send(json.dumps({"type": "auth", "token": s["control_token"]}))
        ws.send(json.dumps({"type": "command", "seq": 1, "rudder_deg": 10}))
        got, states, t_end = [], 0, time.monotonic() + 20
        while len(got) < 2 and time.monotonic() < t_end:
            m = json.loads(ws.recv(timeout=10))
            if m["type"] == "predictor":
                got.append(m)
            elif m["type"] == "state":
                states += 1
        assert len(got) == 2 and states > 10               # the states keep flowing besides it
        p = got[-1]
        assert p["session_id"] == s["id"] and len(p["points"]) == 31
        assert p["points"][0][0] == pytest.approx(20000, abs=200)       # from the origin's frame
        assert p["at_30s"]["y_m"] > p["points"][0][1] + 300              # heading east at 30 kn
        assert got[1]["t_s"] - got[0]["t_s"] == pytest.approx(1.0, abs=0.5)   # about 1 Hz


# -- 5. session lifecycle: clients in the record, idle sessions end, their tracks stay ----------
def test_clients_and_idle_sessions_end_keeping_their_track(tmp_path):
    from websockets.sync.client import connect
    with running_server(tmp_path, viser=False, env={"ACV_SESSION_IDLE_S": "3"}) as srv:
        h = srv.headers("trainee")
        kept = httpx.post(srv.url("/api/sessions"), json={"name": "Kept"}, headers=h).json()
        gone = httpx.post(srv.url("/api/sessions"), json={"name": "Gone"}, headers=h).json()
        with connect(srv.ws_url(f"/ws/sessions/{kept['id']}?token={kept['control_token']}"), open_timeout=10) as ws:
            ws.recv(timeout=5)
            rec = {s["id"]: s for s in httpx.get(srv.url("/api/sessions"), headers=srv.headers()).json()}
            assert rec[kept["id"]]["clients"] == 1 and rec[kept["id"]]["controllers"] == 1
            assert rec[gone["id"]]["clients"] == 0
            t_end = time.monotonic() + 20
            while time.monotonic() < t_end:
                ws.recv(timeout=5)                     # keep reading: the client stays
                if httpx.get(srv.url(f"/api/sessions/{gone['id']}"), headers=h).status_code == 404:
                    break
            r = httpx.get(srv.url(f"/api/sessions/{gone['id']}"), headers=h)
            assert r.status_code == 404 and "ended" in r.json()["detail"]
            assert httpx.get(srv.url(f"/api/sessions/{kept['id']}"), headers=h).status_code == 200
        ended = httpx.get(srv.url("/api/sessions/ended"), headers=h).json()
        assert ended[0]["id"] == gone["id"] and "control_token" not in ended[0]
        assert "no client for 3 s" in ended[0]["reason"] and ended[0]["t_s"] > 2.0
        # the debrief: the ended session's track is still there, with its own control token too
        t = httpx.get(srv.url(f"/api/sessions/{gone['id']}/track.csv?control={gone['control_token']}"))
        assert t.status_code == 200 and "training session Gone" in t.text
        # the one that had a client ends too once it has been left alone long enough
        t_end = time.monotonic() + 20
        while httpx.get(srv.url(f"/api/sessions/{kept['id']}"), headers=h).status_code == 200:
            assert time.monotonic() < t_end
            time.sleep(0.5)
        # and a WebSocket to an ended session is told it is not there (the page makes a new one)
        with connect(srv.ws_url(f"/ws/sessions/{kept['id']}?token={kept['control_token']}"), open_timeout=10) as ws:
            with pytest.raises(Exception) as e:
                ws.recv(timeout=5)
            assert "4404" in str(e.value)


# -- 6. the overview frames every craft --------------------------------------------------------
@pytest.mark.parametrize("spread_m", [100.0, 4000.0, 20000.0, 50000.0, 100000.0])
def test_the_overview_camera_frames_every_craft(spread_m):
    from app.training.scene import overview_camera, world
    pos = np.array([world(0.0, 0.0), world(spread_m, 0.3 * spread_m), world(-0.2 * spread_m, -0.5 * spread_m)])
    fov, aspect = math.radians(75.0), 920 / 678
    look, cam, dist = overview_camera(pos, fov, aspect)
    fwd = (look - cam) / np.linalg.norm(look - cam)
    right = np.cross(fwd, [0.0, 0.0, 1.0]); right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    for p in pos:
        d = p - cam
        z = d @ fwd
        assert z > 0 and np.linalg.norm(d) < 12.0 * dist          # in front, nearer than the far plane
        assert abs(d @ up) / z < math.tan(fov / 2)                # inside the vertical field of view
        assert abs(d @ right) / z < math.tan(fov / 2) * aspect    # and the horizontal one


def test_the_server_asks_for_a_higher_priority_than_the_browsers_renderer(srv):
    """The server process at niceness -10 (settings.server_nice) when the kernel allows it (root or
    CAP_SYS_NICE): above Chromium's GPU process (-8), where software WebGL draws the 3D view."""
    import os
    h = httpx.get(srv.url("/api/health")).json()
    allowed = os.geteuid() == 0             # (without CAP_SYS_NICE the server keeps its priority)
    assert h["server_nice"] == (os.nice(0) - 10 if allowed else os.nice(0)), h["server_nice"]
