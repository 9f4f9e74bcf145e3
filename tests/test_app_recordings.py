"""Recordings against a real server: every session recorded into the store as it runs, complete
after SIGKILL (at most the last second missing) and after the session is deleted; listed and
growing while it runs; deleted only on purpose, by the instructor, once its session has ended."""
from __future__ import annotations

import json
import time

import httpx

from conftest import wait_for
from servers import start_server
from sim.triallog import read_trial_log
from test_app_api import create, recv, until, ws_connect


def _recordings(srv, **q):
    r = httpx.get(srv.url("/api/recordings"), params=q, headers=srv.headers("trainee"))
    r.raise_for_status()
    return r.json()


def test_recording_survives_sigkill_and_session_deletion(tmp_path):
    srv = start_server(tmp_path, viser=False)
    try:
        s = create(srv, name="rec", exercise="lane")
        with ws_connect(srv, s["id"], s["control_token"]) as ws:
            until(ws, lambda m: m["type"] == "state")
            ws.send(json.dumps({"type": "command", "seq": 1, "rudder_deg": 15}))
            until(ws, lambda m: m["type"] == "state" and m.get("ack_seq") == 1)
        (r0,) = _recordings(srv, session_id=s["id"])
        assert r0["running"] and r0["exercise"] == "lane"
        grown = wait_for(lambda: (g := _recordings(srv, session_id=s["id"])[0])["rows"] > r0["rows"]
                         and g["duration_s"] > 1.5 and g, timeout=30, what="the recording growing past 1.5 s",
                         seen=lambda: _recordings(srv, session_id=s["id"]))      # it grows while it runs
        w0 = time.monotonic()
        t_s = httpx.get(srv.url(f"/api/sessions/{s['id']}"), headers=srv.headers()).json()["t_s"]
        srv.kill()                                      # SIGKILL: no shutdown code runs
        t_kill = t_s + (time.monotonic() - w0)          # the session's time when it died (at least)
    finally:
        srv.kill()
    srv2 = start_server(tmp_path, viser=False)
    try:
        old, new = _recordings(srv2, session_id=s["id"])    # the old one closed, the restored session's new one
        assert not old["running"] and old["end_reason"] == "the server stopped" and new["running"]
        assert old["id"] == r0["id"] and new["meta"]["restored"] is True
        assert new["exercise"] == "lane"                # the restored session is still on its exercise
        tr = httpx.get(srv2.url(f"/api/recordings/{old['id']}/track.csv"), headers=srv2.headers("trainee"))
        log = read_trial_log(tr.content, name="rec.csv")
        assert log.t[-1] >= t_kill - 1.0, (log.t[-1], t_kill)             # at most the last second lost
        assert abs(log.t[-1] - old["duration_s"] - log.t[0]) < 1e-6 and log.meta["recording_id"] == old["id"]
        ev = httpx.get(srv2.url(f"/api/recordings/{old['id']}/events"), headers=srv2.headers()).json()
        assert [e["kind"] for e in ev] == ["command"] and ev[0]["data"]["seq"] == 1
        assert abs(ev[0]["data"]["rudder"] - 15 * 3.141592653589793 / 180) < 1e-9          # SI inside
        # deleting the session: its recording stays, closed, readable; its track.csv still answers
        time.sleep(1.0)
        t_del = httpx.get(srv2.url(f"/api/sessions/{s['id']}"), headers=srv2.headers()).json()["t_s"]
        assert httpx.delete(srv2.url(f"/api/sessions/{s['id']}"), headers=srv2.headers()).status_code == 204
        after = httpx.get(srv2.url(f"/api/recordings/{new['id']}"), headers=srv2.headers()).json()
        assert not after["running"] and "deleted" in after["end_reason"]
        j = httpx.get(srv2.url(f"/api/recordings/{new['id']}/track.json"), headers=srv2.headers()).json()
        assert j["rows"] == after["rows"] and j["t"][-1] >= t_del - 0.2 and len(j["x"]) == j["rows"]
        # deleting a recording: instructor only, on purpose; 404 afterwards
        assert httpx.delete(srv2.url(f"/api/recordings/{old['id']}"), headers=srv2.headers("trainee")).status_code == 403
        assert httpx.delete(srv2.url(f"/api/recordings/{old['id']}"), headers=srv2.headers()).status_code == 204
        assert httpx.get(srv2.url(f"/api/recordings/{old['id']}"), headers=srv2.headers()).status_code == 404
        assert [r["id"] for r in _recordings(srv2, session_id=s["id"])] == [new["id"]]
        # a running session's recording cannot be deleted
        s2 = create(srv2)
        (run,) = _recordings(srv2, session_id=s2["id"])
        r = httpx.delete(srv2.url(f"/api/recordings/{run['id']}"), headers=srv2.headers())
        assert r.status_code == 409 and "end its session" in r.json()["detail"]
    finally:
        srv2.stop()
