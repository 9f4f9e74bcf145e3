"""Exercises, scores and the instructor's control of a running session against a real server
(issue 13, items 1-3): the routes' contracts, 401/403, strict 422s; scripted helmsmen steering
over WebSockets in real time on the shipped `lane` and `stop`, all run at once; pause, resume, reposition and reset in both
loop modes (the physics process and --physics-thread)."""
from __future__ import annotations

import json
import math
import threading
import time

import httpx
import pytest
from websockets.sync.client import connect

from conftest import wait_for
from servers import running_server

LANE_SHORT = {
    "id": "lane-short", "name": "Two gates in a crosswind", "briefing": "Two gates of the lane, for the tests.",
    "start": {"x_m": 0, "y_m": 0, "heading_deg": 0, "speed_kn": 30},
    "wind": {"speed_mps": 10, "from_deg": 90}, "time_limit_s": 40,
    "scenery": {"lane": {"centerline": [[0, 0], [550, 0]], "width_m": 150}},
    "objectives": [{"id": "g1", "type": "gate", "a": [300, -75], "b": [300, 75], "min_kn": 25},
                   {"id": "g2", "type": "gate", "a": [500, -75], "b": [500, 75], "min_kn": 25}]}

@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("acv-ex"), viser=False) as s:
        yield s


@pytest.fixture(scope="module", params=["process", "thread"])
def any_srv(request, srv, tmp_path_factory):
    if request.param == "process":
        yield srv
    else:
        with running_server(tmp_path_factory.mktemp("acv-ex-thread"), viser=False,
                            extra_args=("--physics-thread",)) as s:
            yield s


def api(srv, method, path, role="instructor", **kw):
    return httpx.request(method, srv.url(path), headers=srv.headers(role) if role else {}, timeout=30, **kw)


def new_session(srv, **body):
    r = api(srv, "POST", "/api/sessions", json=body)
    assert r.status_code == 201, r.text
    return r.json()


def state(srv, sid):
    return api(srv, "GET", f"/api/sessions/{sid}").json()["state"]


# -- contracts -------------------------------------------------------------------------------
def test_exercise_list_and_definitions(srv):
    r = api(srv, "GET", "/api/exercises", role="trainee")
    assert r.status_code == 200
    ids = {e["id"]: e for e in r.json()}
    assert {"hump", "stop", "lane", "beach", "welldeck"} <= set(ids)
    assert all(set(e) >= {"id", "name", "briefing"} and e["briefing"] for e in r.json())
    lane = api(srv, "GET", "/api/exercises/lane", role="trainee").json()
    assert set(lane["start"]) == {"x_m", "y_m", "heading_deg", "speed_kn"}
    gates = [o for o in lane["objectives"] if o["type"] == "gate"]
    assert gates and all(len(g["a"]) == 2 and len(g["b"]) == 2 and g["id"] for g in gates)
    assert api(srv, "GET", "/api/exercises/nope").status_code == 404
    assert api(srv, "GET", "/api/exercises", role=None).status_code == 401


def test_session_with_an_exercise_starts_at_its_start(srv):
    s = new_session(srv, exercise="welldeck", name="wd")
    ex = api(srv, "GET", "/api/exercises/welldeck").json()
    assert s["exercise"] == "welldeck" and s["initial"]["speed_kn"] == ex["start"]["speed_kn"]
    assert s["wind"]["speed_mps"] == ex["wind"]["speed_mps"] and s["wind"]["from_deg"] == ex["wind"]["from_deg"]
    sc = api(srv, "GET", f"/api/sessions/{s['id']}/score", role="trainee").json()
    assert sc["finished"] is False and 0 <= sc["total"] <= 100
    assert [o["id"] for o in sc["objectives"]] == [o["id"] for o in ex["objectives"]]
    assert all(set(o) >= {"id", "status", "score", "detail"} and o["status"] == "pending" for o in sc["objectives"])
    own = httpx.get(srv.url(f"/api/sessions/{s['id']}/score"), params={"control": s["control_token"]})
    assert own.status_code == 200
    assert httpx.get(srv.url(f"/api/sessions/{s['id']}/score")).status_code == 401
    plain = new_session(srv)
    assert plain["exercise"] is None
    r = api(srv, "GET", f"/api/sessions/{plain['id']}/score")
    assert r.status_code == 404 and "no exercise" in r.json()["detail"]
    r = api(srv, "POST", "/api/sessions", json={"exercise": "nope"})
    assert r.status_code == 404 and "nope" in r.json()["detail"]
    r = api(srv, "POST", "/api/sessions", json={"exercise": "lane", "speed_kn": 10})
    assert r.status_code == 422 and "speed_kn" in r.json()["detail"]
    for sid in (s["id"], plain["id"]):
        api(srv, "DELETE", f"/api/sessions/{sid}")


INSTRUCTOR_ONLY = [("POST", "/api/sessions/{sid}/pause", None), ("POST", "/api/sessions/{sid}/resume", None),
                   ("POST", "/api/sessions/{sid}/reset", None),
                   ("POST", "/api/sessions/{sid}/reposition", {"x_m": 0, "y_m": 0, "heading_deg": 0, "speed_kn": 0}),
                   ("POST", "/api/exercises", LANE_SHORT), ("DELETE", "/api/exercises/lane-short", None)]


def test_instructor_routes_are_401_and_403(srv):
    sid = new_session(srv)["id"]
    for method, path, body in INSTRUCTOR_ONLY:
        p = path.format(sid=sid)
        assert api(srv, method, p, role=None, json=body).status_code == 401, p
        r = api(srv, method, p, role="trainee", json=body)
        assert r.status_code == 403, (p, r.text)
    assert not state(srv, sid)["paused"]
    api(srv, "DELETE", f"/api/sessions/{sid}")


@pytest.mark.parametrize("body, where", [
    ({"x_m": True, "y_m": 0, "heading_deg": 0, "speed_kn": 0}, "body.x_m"),
    ({"x_m": "1", "y_m": 0, "heading_deg": 0, "speed_kn": 0}, "body.x_m"),
    ({"x_m": 0, "y_m": 0, "heading_deg": 0}, "body.speed_kn"),
    ({"x_m": 0, "y_m": 0, "heading_deg": 361, "speed_kn": 0}, "body.heading_deg"),
    ({"x_m": 0, "y_m": 0, "heading_deg": 0, "speed_kn": 0, "psi": 1}, "body.psi"),
])
def test_reposition_strict_422(srv, body, where):
    sid = new_session(srv)["id"]
    r = api(srv, "POST", f"/api/sessions/{sid}/reposition", json=body)
    assert r.status_code == 422 and where in r.json()["detail"], r.text
    api(srv, "DELETE", f"/api/sessions/{sid}")


@pytest.mark.parametrize("change, where", [
    ({"objectives": [{"id": "g", "type": "gate", "a": [1, 2], "b": [100, 2], "wide": 1}]}, "body.objectives.0.gate.wide"),
    ({"objectives": [{"id": "g", "type": "gate", "a": [1, 2], "b": [100, False]}]}, "body.objectives.0.gate.b.1"),
    ({"start": {"x_m": 0, "y_m": 0, "heading_deg": 0, "speed_kn": "fast"}}, "body.start.speed_kn"),
    ({"wind": {"speed_mps": 50}}, "body.wind.speed_mps"),
    ({"model_id": "no-such-model"}, "body.model_id"),
    ({"id": "Bad Id"}, "body.id"),
])
def test_upload_strict_422(srv, change, where):
    r = api(srv, "POST", "/api/exercises", json={**LANE_SHORT, "id": "bad", **change})
    assert r.status_code == 422 and where in r.json()["detail"], r.text


def test_upload_get_delete(srv):
    body = {**LANE_SHORT, "id": "upload-test"}
    r = api(srv, "POST", "/api/exercises", json=body)
    assert r.status_code == 201, r.text
    assert api(srv, "POST", "/api/exercises", json=body).status_code == 409
    assert api(srv, "POST", "/api/exercises", json={**body, "id": "lane"}).status_code == 409
    got = api(srv, "GET", "/api/exercises/upload-test", role="trainee").json()
    assert got["objectives"][0]["a"] == [300.0, -75.0] and got["source"] == "uploaded"
    assert "upload-test" in {e["id"] for e in api(srv, "GET", "/api/exercises").json()}
    assert api(srv, "DELETE", "/api/exercises/lane").status_code == 409
    assert api(srv, "DELETE", "/api/exercises/upload-test").status_code == 204
    assert api(srv, "GET", "/api/exercises/upload-test").status_code == 404


# -- scripted helmsmen in real time -----------------------------------------------------------
class Helmsman(threading.Thread):
    """Steers a session over its WebSocket: ``helm(state, objective message) -> command or None``
    on each state (commands at most every 0.1 s) until the score says finished."""

    def __init__(self, srv, session, helm):
        super().__init__(daemon=True)
        self.srv, self.s, self.helm = srv, session, helm
        self.objective = None
        self.notices: list[dict] = []
        self.states = 0
        self.error = None
        self.stop = threading.Event()

    def run(self):
        try:
            with connect(self.srv.ws_url(f"/ws/sessions/{self.s['id']}"), open_timeout=20) as ws:
                ws.send(json.dumps({"type": "auth", "token": self.s["control_token"]}))
                last, seq = 0.0, 0
                while not self.stop.is_set():
                    try:
                        m = json.loads(ws.recv(timeout=5))
                    except TimeoutError:
                        continue
                    if m["type"] == "objective":
                        self.objective = m
                        if m["finished"]:
                            return
                    elif m["type"] == "notice":
                        self.notices.append(m)
                    elif m["type"] == "state":
                        self.states += 1
                        if time.monotonic() - last >= 0.1:
                            cmd = self.helm(m, self.objective)
                            if cmd:
                                seq += 1
                                ws.send(json.dumps({"type": "command", "seq": seq, **cmd}))
                                last = time.monotonic()
        except Exception as e:      # noqa: BLE001 -- reported by the test
            self.error = e


def lane_helm():
    """The lane helmsman of tests/test_app_exercises_evaluator.py on the states: a heading set from
    the cross-track error (the legs run due north on y = 0; with an integral for the crab angle),
    held with rudder and bow thruster together."""
    st = {"i": 0.0, "t": None}

    def helm(s, obj):
        xte = s["y_m"]
        dt = 0.0 if st["t"] is None else s["t_s"] - st["t"]
        st["t"] = s["t_s"]
        st["i"] = max(-0.5, min(0.5, st["i"] - 0.0002 * xte * dt))
        want = max(-0.5, min(0.5, -0.005 * xte + st["i"]))
        err = math.remainder(want - math.radians(s["heading_deg"]), 2 * math.pi)
        c = max(-1.0, min(1.0, 6.0 * err - 30.0 * math.radians(s["r_degps"])))
        return {"rudder_deg": 30.0 * c, "bow_thruster": c, "pitch_port": 1.0, "pitch_stbd": 1.0}
    return helm


def stop_helm(astern_at_x: float):
    """Full ahead, rudder amidships, until x_m reaches ``astern_at_x``; then full astern."""
    def helm(s, obj):
        p = -1.0 if s["x_m"] >= astern_at_x else 1.0
        return {"pitch_port": p, "pitch_stbd": p, "rudder_deg": 0.0}
    return helm


def test_helmsmen_scored_in_real_time(srv):
    """The shipped `lane` (five gates, 2.2 km, 10 m/s crosswind) and `stop` (from 35 kn, the box
    500 yd past the marker), steered over WebSockets in real time (about 2.5 min, the four runs at
    once): the lane helmsman passes every gate and beats the one holding the rudder hard over; full
    astern at the marker stops in the box, 150 m later overruns it."""
    lane = api(srv, "GET", "/api/exercises/lane", role="trainee").json()
    marker = api(srv, "GET", "/api/exercises/stop", role="trainee").json()["objectives"][0]["a"][0]
    runs = {"lane-good": ("lane", lane_helm()),
            "lane-hard-over": ("lane", lambda s, o: {"rudder_deg": 30.0}),
            "stop-good": ("stop", stop_helm(marker)),
            "stop-late": ("stop", stop_helm(marker + 150.0))}
    helmsmen = {}
    for name, (ex, helm) in runs.items():
        s = new_session(srv, exercise=ex, name=name)
        helmsmen[name] = Helmsman(srv, s, helm)
    for h in helmsmen.values():
        h.start()

    def score(name):
        return api(srv, "GET", f"/api/sessions/{helmsmen[name].s['id']}/score", role="trainee").json()

    scores = {}
    for name in ("stop-good", "stop-late", "lane-good"):
        scores[name] = wait_for(lambda: (lambda sc: sc if sc["finished"] else None)(score(name)),
                                timeout=lane["time_limit_s"] + 30, step=0.5)
        helmsmen[name].stop.set()
    bad = score("lane-hard-over")          # a running total: its later gates wait for the time-out
    helmsmen["lane-hard-over"].stop.set()
    for h in helmsmen.values():
        h.join(10)
        assert h.error is None, h.error
        assert h.states > 50
    good = scores["lane-good"]
    gates = [o["id"] for o in lane["objectives"] if o["type"] == "gate"]
    assert len(gates) == 5 and [o["id"] for o in good["objectives"]] == [o["id"] for o in lane["objectives"]]
    assert all(o["status"] == "passed" for o in good["objectives"]), good
    # hard over, the craft circles short of gate 1: nothing passed (the gates fail at the time-out)
    assert not bad["finished"] and not any(o["status"] == "passed" for o in bad["objectives"]), bad
    assert good["total"] > 60 > bad["total"] and good["total"] > bad["total"]
    ok, late = scores["stop-good"], scores["stop-late"]
    assert [o["status"] for o in ok["objectives"]] == ["passed", "passed"], ok
    assert late["objectives"][1]["status"] == "failed" and "past the box" in late["objectives"][1]["detail"], late
    assert ok["total"] > late["total"]
    # the trainee's live numbers came over the WebSocket as objective messages
    assert helmsmen["lane-good"].objective is not None
    for h in helmsmen.values():
        api(srv, "DELETE", f"/api/sessions/{h.s['id']}")


# -- pause, resume, reposition, reset -------------------------------------------------------
def test_pause_resume_reposition_reset(any_srv):
    srv = any_srv
    s = new_session(srv, speed_kn=20, heading_deg=90, x_m=100, y_m=-50)
    sid = s["id"]
    watcher = Helmsman(srv, s, lambda st, o: None)
    watcher.start()
    wait_for(lambda: state(srv, sid)["t_s"] > 1.0, timeout=20)
    r = api(srv, "POST", f"/api/sessions/{sid}/pause")
    assert r.status_code == 200 and r.json()["paused"] is True
    # the frames in flight arrive: two states half a second apart that agree
    prev = [state(srv, sid)]

    def settled():
        time.sleep(0.5)
        cur = state(srv, sid)
        same = cur["paused"] and (cur["t_s"], cur["x_m"], cur["y_m"]) == (prev[0]["t_s"], prev[0]["x_m"], prev[0]["y_m"])
        prev[0] = cur
        return cur if same else None
    a = wait_for(settled, timeout=20, step=0, what="the paused craft standing still", seen=lambda: prev[0])
    held = []
    for _ in range(5):                                # 5 s paused: clock and place do not move
        time.sleep(1.0)
        held.append(state(srv, sid))
    b = held[-1]
    assert a["paused"] and b["paused"] and api(srv, "GET", f"/api/sessions/{sid}").json()["paused"]
    for h in held:
        assert (h["t_s"], h["x_m"], h["y_m"], h["heading_deg"]) == (a["t_s"], a["x_m"], a["y_m"], a["heading_deg"])
    assert api(srv, "POST", f"/api/sessions/{sid}/resume").json()["paused"] is False
    c = wait_for(lambda: (lambda st: st if st["t_s"] > a["t_s"] + 1.0 else None)(state(srv, sid)), timeout=20)
    assert not c["paused"]
    # it went on from where it stood: about 1 s at 20 kn east of the paused position
    assert 0 < c["y_m"] - a["y_m"] < 10.29 * (c["t_s"] - a["t_s"]) * 1.2 and abs(c["x_m"] - a["x_m"]) < 20
    r = api(srv, "POST", f"/api/sessions/{sid}/reposition",
            json={"x_m": 2000.0, "y_m": 3000.0, "heading_deg": 180.0, "speed_kn": 10.0})
    assert r.status_code == 200
    d = wait_for(lambda: (lambda st: st if abs(st["x_m"] - 2000) < 30 else None)(state(srv, sid)), timeout=10)
    assert abs(d["y_m"] - 3000) < 30 and abs(d["heading_deg"] - 180) < 5 and abs(d["speed_kn"] - 10) < 2
    r = api(srv, "POST", f"/api/sessions/{sid}/reset")
    assert r.status_code == 200 and r.json()["start"] == {"x_m": 100.0, "y_m": -50.0, "heading_deg": 90.0, "speed_kn": 20.0}
    e = wait_for(lambda: (lambda st: st if abs(st["x_m"] - 100) < 30 else None)(state(srv, sid)), timeout=10)
    assert abs(e["y_m"] + 50) < 30 and abs(e["speed_kn"] - 20) < 2 and e["t_s"] > d["t_s"]   # the clock goes on
    wait_for(lambda: {n["kind"] for n in watcher.notices} >= {"pause", "resume", "reposition", "reset"}, timeout=10)
    watcher.stop.set()
    watcher.join(10)
    api(srv, "DELETE", f"/api/sessions/{sid}")


def test_reset_restarts_the_exercise(any_srv):
    srv = any_srv
    s = new_session(srv, exercise="lane")
    sid = s["id"]
    wait_for(lambda: api(srv, "GET", f"/api/sessions/{sid}/score").json()["t_s"] > 2.0, timeout=20)
    api(srv, "POST", f"/api/sessions/{sid}/reposition", json={"x_m": 380.0, "y_m": 0.0, "heading_deg": 0.0, "speed_kn": 30.0})
    sc = wait_for(lambda: (lambda sc: sc if sc["objectives"][0]["status"] != "pending" else None)(
        api(srv, "GET", f"/api/sessions/{sid}/score").json()), timeout=20)
    # moved just short of gate 1 (the jump itself is no crossing), then through it
    assert sc["objectives"][0]["status"] == "passed", sc
    assert api(srv, "POST", f"/api/sessions/{sid}/reset").status_code == 200
    sc = wait_for(lambda: (lambda sc: sc if sc["objectives"][0]["status"] == "pending" else None)(
        api(srv, "GET", f"/api/sessions/{sid}/score").json()), timeout=10)
    assert sc["t_s"] < 3.0 and sc["total"] == 0.0
    api(srv, "DELETE", f"/api/sessions/{sid}")
