"""Identification jobs on a real Dask cluster (tests/dask_cluster.py: a scheduler and two worker
processes on 127.0.0.1, one for the module), the service started with ACV_DASK_SCHEDULER: a job
submitted over REST runs on a Dask worker (its record says "dask" and names the worker) and
reports progress; the cluster's two threads run two jobs at once and the others wait in the
service's queue; a running job is cancelled (the task sees it); a worker killed mid-job: the
scheduler runs the job again on a worker and the record says so (attempt 2), and when that worker
is killed too (the test scheduler allows one failure) the job fails saying its workers died:
never "running" for ever.  Without the setting the service never imports distributed."""
from __future__ import annotations

import os
import signal
import subprocess
import sys

import httpx
import pytest

pytest.importorskip("distributed")

from dask_cluster import dask_cluster  # noqa: E402
from servers import ROOT, running_server, start_server  # noqa: E402
from test_app_ident_service import EKF_OPTIONS, events, make_logs, start_job, upload  # noqa: E402

LONG = {**EKF_OPTIONS, "passes": 20}


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    with dask_cluster(tmp_path_factory.mktemp("dask"), workers=2, allowed_failures=1) as c:
        yield c


@pytest.fixture(scope="module")
def srv(tmp_path_factory, cluster):
    # a cancel grace long enough that, on a loaded machine, the task's own stop comes first (the
    # test tells it from the release after the grace by the final message)
    env = {"ACV_DASK_SCHEDULER": cluster.address, "ACV_IDENT_QUEUE_SIZE": "2", "ACV_IDENT_CANCEL_GRACE_S": "45"}
    with running_server(tmp_path_factory.mktemp("acv-dask"), viser=False, env=env) as s:
        yield s


@pytest.fixture(scope="module")
def trial_ids(srv, tmp_path_factory) -> list[str]:
    logs = make_logs(tmp_path_factory.mktemp("logs"))
    return [upload(srv, p.name, p.read_bytes()).json()["id"] for p in logs]


def cancel(srv, jid) -> httpx.Response:
    return httpx.post(srv.url(f"/api/identifications/{jid}/cancel"), headers=srv.headers(), timeout=30)


def test_a_job_runs_on_a_dask_worker_and_reports_progress(srv, cluster, trial_ids):
    workers = set(cluster.worker_pids())
    jid = start_job(srv, trial_ids[:2], method="ls", options={})
    ev = events(srv, jid, timeout=180)
    final = ev[-1]
    assert final["status"] == "done", (final, srv.log())
    assert final["executor"] == "dask" and final["progress"] == 1.0
    running = [e for e in ev if e["status"] == "running"]
    assert running and all(e["executor"] == "dask" for e in running)
    on = {e.get("dask_worker") for e in running} - {None}
    assert on and on <= workers, (on, workers)          # ran on one of the cluster's workers
    assert any(0 < e["progress"] < 1 for e in running), [e["progress"] for e in running]
    h = srv.headers("trainee")
    model = httpx.get(srv.url(f"/api/models/{final['model_id']}"), headers=h)
    assert model.status_code == 200 and model.json()["structure"]
    report = httpx.get(srv.url(f"/api/models/{final['model_id']}/report"), headers=h)
    assert report.status_code == 200 and report.json()["coefficients"]    # the files came back as data
    assert not list((srv.data_dir / "models").glob(".tmp-*"))


def test_two_jobs_at_once_the_rest_queued_and_cancelled_while_running(srv, trial_ids):
    first, second = start_job(srv, trial_ids, options=LONG), start_job(srv, trial_ids, options=LONG)
    for jid in (first, second):      # the cluster's two worker threads take one each
        ev = events(srv, jid, until=lambda j: j["status"] == "running" and j["progress"] > 0, timeout=120)
        assert ev[-1]["status"] == "running" and ev[-1]["dask_worker"], ev[-1]
    assert events(srv, first, until=lambda j: True)[-1]["dask_worker"] != \
        events(srv, second, until=lambda j: True)[-1]["dask_worker"]
    third = start_job(srv, trial_ids, options=LONG)
    j3 = events(srv, third, until=lambda j: True)[-1]
    assert j3["status"] == "queued" and j3["queue_position"] == 1, j3       # no free thread: it waits here
    for jid in (first, second):
        c = cancel(srv, jid)
        assert c.status_code == 200, c.text
    for jid in (first, second):
        final = events(srv, jid, timeout=60)[-1]
        # "cancelled", not "cancelled (the Dask task was released ...)": the task itself stopped
        assert final["status"] == "cancelled" and final["message"] == "cancelled", final
        assert final["model_id"] is None and 0 < final["progress"] < 1 and final["executor"] == "dask"
    ev = events(srv, third, until=lambda j: j["status"] == "running", timeout=60)     # a thread is free
    assert ev[-1]["status"] == "running"
    assert cancel(srv, third).status_code == 200
    assert events(srv, third, timeout=60)[-1]["status"] == "cancelled"
    assert cancel(srv, third).status_code == 409


def test_a_clean_stop_queues_the_running_job_again_and_the_restart_runs_it_on_dask(cluster, tmp_path):
    data, logs = tmp_path / "data", make_logs(tmp_path)[:2]
    env = {"ACV_DASK_SCHEDULER": cluster.address}
    srv = start_server(data, viser=False, env=env)
    try:
        ids = [upload(srv, p.name, p.read_bytes()).json()["id"] for p in logs]
        jid = start_job(srv, ids, options=LONG)
        ev = events(srv, jid, until=lambda j: j["status"] == "running" and j["progress"] > 0, timeout=120)
        assert ev[-1]["dask_worker"], ev[-1]
    finally:
        srv.stop()                                     # SIGINT: the lifespan's shutdown runs
    srv = start_server(data, viser=False, env=env)
    try:
        ev = events(srv, jid, until=lambda j: j["status"] == "running" and j.get("dask_worker"), timeout=120)
        assert ev[-1]["status"] == "running", ev[-1]          # queued again by the stop, run by the restart
        assert ev[-1]["executor"] == "dask" and ev[-1]["attempt"] == 1      # a new task, not a retry
        assert cancel(srv, jid).status_code == 200
        assert events(srv, jid, timeout=60)[-1]["status"] == "cancelled"
    finally:
        srv.stop()


def test_a_killed_worker_runs_the_job_again_then_it_fails_never_running_for_ever(srv, cluster, trial_ids):
    jid = start_job(srv, trial_ids, options=LONG)
    ev = events(srv, jid, until=lambda j: j["status"] == "running" and j["progress"] > 0.05, timeout=120)
    first = ev[-1]
    assert first["attempt"] == 1 and first["worker_pid"] in cluster.worker_pids().values(), first
    os.kill(first["worker_pid"], signal.SIGKILL)
    again = events(srv, jid, until=lambda j: j["status"] != "running" or j.get("attempt", 1) > 1,
                   timeout=120)[-1]
    assert again["status"] == "running" and again["attempt"] == 2, again
    assert again["worker_pid"] != first["worker_pid"], again
    assert again["progress"] < first["progress"]                          # it starts again
    ev = events(srv, jid, until=lambda j: j["status"] != "running" or j["progress"] > 0.05, timeout=120)
    assert ev[-1]["status"] == "running" and ev[-1]["attempt"] == 2, ev[-1]
    os.kill(ev[-1]["worker_pid"], signal.SIGKILL)                        # a second death: more than allowed
    final = events(srv, jid, timeout=120)[-1]
    assert final["status"] == "failed" and final["executor"] == "dask", final
    assert "the Dask workers running the job died (2 times" in final["error"], final
    assert not list((srv.data_dir / "models").glob(".tmp-*"))


def test_without_the_setting_distributed_is_never_imported():
    code = ("import sys\n"
            "from app.core.settings import load_settings\n"
            "from app.identification.executors import make_executor\n"
            "import app.main\n"
            "ex = make_executor(load_settings(env={}))\n"
            "assert ex.name == 'local', ex\n"
            "assert 'distributed' not in sys.modules and 'dask' not in sys.modules\n"
            "ex = make_executor(load_settings(env={'ACV_DASK_SCHEDULER': 'tcp://127.0.0.1:1'}))\n"
            "assert ex.name == 'dask' and 'distributed' in sys.modules\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    bad = subprocess.run([sys.executable, "-m", "app", "--dask-scheduler", "localhost:8786", "--no-viser"],
                         cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "dask_scheduler" in bad.stderr, bad.stderr
