"""State that survives: SIGKILL the server while an identification job runs, start it again on the
same data directory: every trial and model is there, the running job shows as failed
("interrupted by a restart"), the queued one is queued again, and the killed server's worker
processes have exited.  A clean stop queues the running job again and the restart runs it."""
from __future__ import annotations

import os
import time
from pathlib import Path

import httpx

from servers import start_server
from sim.modelfile import model_from_dict
from test_app_ident_service import EKF_OPTIONS, events, make_logs, start_job, upload

ENV = {"ACV_IDENT_WORKERS": "1", "ACV_IDENT_QUEUE_SIZE": "4"}


def children_of(pid: int) -> set[int]:
    out = set()
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.add(int(d.name))
    return out


def alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def test_sigkill_during_a_job_loses_nothing_accepted(tmp_path):
    data = tmp_path / "data"
    logs = make_logs(tmp_path)
    srv = start_server(data, viser=False, env=ENV)
    try:
        ids = [upload(srv, p.name, p.read_bytes()).json()["id"] for p in logs]
        done = start_job(srv, ids)
        assert events(srv, done)[-1]["status"] == "done"
        model_id = httpx.get(srv.url(f"/api/identifications/{done}"), headers=srv.headers()).json()["model_id"]
        flown = httpx.post(srv.url("/api/sessions"), json={"model_id": model_id}, headers=srv.headers()).json()["id"]
        running = start_job(srv, ids, options={**EKF_OPTIONS, "passes": 20})
        ev = events(srv, running, until=lambda j: j["status"] == "running" and j["progress"] > 0)
        assert ev[-1]["status"] == "running"
        queued = start_job(srv, ids)
        workers = children_of(srv.proc.pid)
        assert workers, "the running job has a worker process"
    finally:
        srv.kill()                                     # SIGKILL: no shutdown code runs
    t_end = time.monotonic() + 15
    while any(alive(p) for p in workers) and time.monotonic() < t_end:
        time.sleep(0.2)
    assert not [p for p in workers if alive(p)], "the worker outlived the killed server"

    srv = start_server(data, viser=False, env=ENV)
    try:
        h = srv.headers("trainee")
        trials = httpx.get(srv.url("/api/trials"), headers=h).json()
        assert [t["id"] for t in trials] == ids
        for t, p in zip(trials, logs):
            assert httpx.get(srv.url(f"/api/trials/{t['id']}/file"), headers=h).content == p.read_bytes()
        models = [m["id"] for m in httpx.get(srv.url("/api/models"), headers=h).json()]
        assert models == ["default", model_id]
        model_from_dict(httpx.get(srv.url(f"/api/models/{model_id}"), headers=h).json())
        assert httpx.get(srv.url(f"/api/models/{model_id}/report"), headers=h).json()["coefficients"]
        restored = {x["id"]: x["model_id"] for x in httpx.get(srv.url("/api/sessions"), headers=h).json()}
        assert restored.get(flown) == model_id          # the session flying the stored model is back
        j = httpx.get(srv.url(f"/api/identifications/{running}"), headers=h).json()
        assert j["status"] == "failed" and "interrupted by a restart" in j["error"], j
        assert httpx.get(srv.url(f"/api/identifications/{done}"), headers=h).json()["status"] == "done"
        q = events(srv, queued, until=lambda j: j["status"] != "queued")[-1]
        assert q["status"] in ("running", "done"), q      # accepted before the kill, run after it
        httpx.post(srv.url(f"/api/identifications/{queued}/cancel"), headers=srv.headers())
        assert events(srv, queued)[-1]["status"] in ("cancelled", "done")
    finally:
        srv.stop()


def test_clean_stop_queues_the_running_job_again(tmp_path):
    data = tmp_path / "data"
    logs = make_logs(tmp_path)[:2]
    srv = start_server(data, viser=False, env=ENV)
    try:
        ids = [upload(srv, p.name, p.read_bytes()).json()["id"] for p in logs]
        jid = start_job(srv, ids, options={**EKF_OPTIONS, "passes": 6})
        assert events(srv, jid, until=lambda j: j["status"] == "running")[-1]["status"] == "running"
    finally:
        srv.stop()                                     # SIGINT: the lifespan's shutdown runs
    assert srv.proc.returncode is not None
    srv = start_server(data, viser=False, env=ENV)
    try:
        ev = events(srv, jid)
        assert ev[-1]["status"] == "done", ev[-1]
        assert ev[-1]["model_id"]
        assert not list((data / "models").glob(".tmp-*"))
        assert os.path.isfile(data / "models" / ev[-1]["model_id"] / "model.json")
    finally:
        srv.stop()
