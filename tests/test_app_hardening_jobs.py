"""Issue 11, items 3, 4 and 13 (second half): identification job options are validated against
their schema (ident.api.IdentifyOptions) before anything is stored, so no crafted job can break
the job list; huge integers are a 422 naming the field, not a 500; jobs can be deleted; a job list
with bad records from an older version still lists; a job that fails on its data says which trial
and what was wrong with it."""
from __future__ import annotations

import json
import multiprocessing as mp
import os
import time
from pathlib import Path

import httpx
import pytest

from servers import running_server
from sim.manoeuvres import zigzag
from sim.modelfile import default_model
from sim.triallog import TrialLog, write_trial_log

HUGE = 10 ** 400                    # a 401-digit integer: float(HUGE) raises OverflowError
FAST = {"prior_std": {"N_Hbeta": 1e-3}}


def zigzag_log(path: Path, duration_s: float = 20.0) -> Path:
    write_trial_log(TrialLog.from_trajectory(zigzag(default_model(), 20, duration_s=duration_s)), path)
    return path


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    env = {"ACV_IDENT_WORKERS": "1", "ACV_IDENT_QUEUE_SIZE": "4"}
    with running_server(tmp_path_factory.mktemp("acv-jobs"), viser=False, env=env) as s:
        yield s


@pytest.fixture(scope="module")
def trial_id(srv, tmp_path_factory) -> str:
    p = zigzag_log(tmp_path_factory.mktemp("log") / "zz.csv")
    r = httpx.post(srv.url("/api/trials"), files={"file": ("zz.csv", p.read_bytes(), "text/csv")},
                   headers=srv.headers(), timeout=30)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def post_job(srv, body: dict | str) -> httpx.Response:
    if isinstance(body, str):        # raw JSON text (a lone surrogate escape, say)
        return httpx.post(srv.url("/api/identifications"), content=body.encode(),
                          headers={**srv.headers(), "Content-Type": "application/json"}, timeout=30)
    return httpx.post(srv.url("/api/identifications"), json=body, headers=srv.headers(), timeout=30)


def job_list(srv) -> list[dict]:
    r = httpx.get(srv.url("/api/identifications"), headers=srv.headers("trainee"), timeout=30)
    assert r.status_code == 200, r.text
    return r.json()


def wait_status(srv, jid: str, statuses, timeout: float = 120.0) -> dict:
    t_end = time.monotonic() + timeout
    while True:
        r = httpx.get(srv.url(f"/api/identifications/{jid}"), headers=srv.headers(), timeout=30)
        assert r.status_code == 200, r.text
        if r.json()["status"] in statuses:
            return r.json()
        assert time.monotonic() < t_end, f"job {jid} never reached {statuses}: {r.json()}"
        time.sleep(0.2)


# -- item 3: the options are validated before anything is stored ------------------------------
def test_crafted_options_are_refused_and_never_stored(srv, trial_id):
    before = [j["id"] for j in job_list(srv)]
    nested: list = ["X_Hu"]
    for _ in range(900):
        nested = [nested]
    cases = {
        "deep nesting": {"trial_ids": [trial_id], "options": {"free": nested}},
        "lone surrogate": '{"trial_ids": ["%s"], "options": {"free": ["\\ud800"]}}' % trial_id,
        "lone surrogate in a key": '{"trial_ids": ["%s"], "options": {"prior_std": {"\\udc00": 1.0}}}' % trial_id,
        "unknown coefficient": {"trial_ids": [trial_id], "options": {"free": ["X_nonexistent"]}},
        "unknown option": {"trial_ids": [trial_id], "options": {"magic": 1}},
        "boolean as a number": {"trial_ids": [trial_id], "options": {"prior_fraction": True}},
        "boolean as an integer": {"trial_ids": [trial_id], "options": {"passes": True}},
        "string as a number": {"trial_ids": [trial_id], "options": {"theta_q": "0.1"}},
        "number as a boolean": {"trial_ids": [trial_id], "options": {"smoother": 1}},
        "unknown channel": {"trial_ids": [trial_id], "options": {"meas_std": {"speed": 0.1}}},
        "too long a list": {"trial_ids": [trial_id], "options": {"free": ["X_Hu"] * 1000}},
        "a long base model id": {"trial_ids": [trial_id], "options": {"base_model_id": "m" * 10000}},
    }
    for what, body in cases.items():
        r = post_job(srv, body)
        assert r.status_code == 422, (what, r.status_code, r.text[:300])
        assert "options" in r.json()["detail"], (what, r.text[:300])
    assert [j["id"] for j in job_list(srv)] == before          # nothing was stored; the list still lists
    r = post_job(srv, {"trial_ids": [trial_id], "options": {"free": ["X_nonexistent"]}})
    assert "X_nonexistent" in r.text or "free" in r.json()["detail"]


def test_the_openapi_document_describes_the_options(srv):
    doc = httpx.get(srv.url("/openapi.json"), timeout=30).json()
    schemas = doc["components"]["schemas"]
    ref = schemas["IdentificationCreate"]["properties"]["options"]
    name = (ref.get("$ref") or ref["allOf"][0]["$ref"]).rsplit("/", 1)[1]
    opts = schemas[name]
    assert opts.get("additionalProperties") is False
    for field in ("free", "prior_fraction", "prior_std", "passes", "meas_std", "outlier_threshold",
                  "base_model_id"):
        assert field in opts["properties"], field
    assert opts["properties"]["passes"]["type"] == "integer"


# -- item 4: huge integers are a 422 naming the field --------------------------------------------
@pytest.mark.parametrize("options, field", [
    ({"prior_fraction": HUGE}, "prior_fraction"),
    ({"meas_std": {"u": HUGE}}, "meas_std.u"),
    ({"theta_q": HUGE}, "theta_q"),
    ({"prior_std": {"X_Hu": HUGE}}, "prior_std.X_Hu"),
    ({"outlier_threshold": HUGE}, "outlier_threshold"),
])
def test_huge_integers_are_422_naming_the_field(srv, trial_id, options, field):
    before = len(job_list(srv))
    r = post_job(srv, {"trial_ids": [trial_id], "options": options})
    assert r.status_code == 422, (r.status_code, r.text[:300])
    assert f"options.{field}" in r.json()["detail"], r.text[:300]
    assert len(job_list(srv)) == before


@pytest.mark.parametrize("options, field", [
    ({"prior_fraction": HUGE}, "prior_fraction"),
    ({"meas_std": {"u": HUGE}}, "meas_std.u"),
    ({"theta_q": HUGE}, "theta_q"),
    ({"prior_std": {"X_Hu": HUGE}}, "prior_std.X_Hu"),
    ({"outlier_threshold": HUGE}, "outlier_threshold"),
])
def test_huge_integers_at_the_ident_api_are_a_clear_error(options, field):
    from ident.api import IdentifyOptions
    from ident.errors import IdentificationError
    with pytest.raises(IdentificationError) as e:
        IdentifyOptions.from_any(options)
    assert field in str(e.value)


def test_ident_options_are_one_typed_schema():
    """ident.api.IdentifyOptions is the schema: the service's request options are it (plus the
    service's base_model_id and compare_online, which identify never gets), the report's
    options are its dump."""
    from app.identification.api_identifications import IdentificationCreate, JobOptions
    from ident.api import IdentifyOptions
    assert issubclass(JobOptions, IdentifyOptions)
    assert IdentificationCreate.model_fields["options"].annotation is JobOptions
    assert set(JobOptions.model_fields) - set(IdentifyOptions.model_fields) == {"base_model_id", "compare_online"}
    given = JobOptions.model_validate({"passes": 2, "base_model_id": "m-1", "compare_online": {
        "stream_id": "s-0123456789ab", "t_s": 1.0, "samples": 10, "coefficients": {"N_Hr": {"value": -1.0, "std": 0.1}}}})
    assert given.ident_options() == {"passes": 2}
    d = IdentifyOptions(passes=2).to_dict()
    assert d["passes"] == 2 and json.loads(json.dumps(d)) == d


# -- item 3: deleting a job ----------------------------------------------------------------------
def test_delete_a_job(srv, trial_id):
    r = post_job(srv, {"trial_ids": [trial_id], "options": {**FAST, "passes": 50}})
    assert r.status_code == 202, r.text
    jid = r.json()["id"]
    url = srv.url(f"/api/identifications/{jid}")
    assert httpx.delete(url, timeout=30).status_code == 401
    assert httpx.delete(url, headers=srv.headers("trainee"), timeout=30).status_code == 403
    assert httpx.delete(srv.url("/api/identifications/j-000000000000"), headers=srv.headers(),
                        timeout=30).status_code == 404
    wait_status(srv, jid, ("running",))
    busy = httpx.delete(url, headers=srv.headers(), timeout=30)
    assert busy.status_code == 409 and "cancel" in busy.json()["detail"], busy.text
    assert httpx.post(url + "/cancel", headers=srv.headers(), timeout=30).status_code == 200
    wait_status(srv, jid, ("cancelled",))
    gone = httpx.delete(url, headers=srv.headers(), timeout=30)
    assert gone.status_code == 204, gone.text
    assert httpx.get(url, headers=srv.headers(), timeout=30).status_code == 404
    assert jid not in [j["id"] for j in job_list(srv)]
    assert httpx.delete(url, headers=srv.headers(), timeout=30).status_code == 404


# -- item 3: bad records written by an older version ---------------------------------------------
def test_old_bad_records_do_not_break_the_list(tmp_path):
    from app.core.store import Store
    nested: list = ["X_Hu"]
    for _ in range(900):
        nested = [nested]
    store = Store(tmp_path / "acv.sqlite")
    rows = [("j-00000000000a", "failed", {"free": nested}), ("j-00000000000b", "done", {"free": ["\ud800"]}),
            ("j-00000000000c", "queued", {"free": ["\ud800"]}), ("j-00000000000d", "failed", {"passes": 2}),
            ("j-00000000000e", "failed", "not json {")]
    for i, (jid, status, options) in enumerate(rows):
        text = options if isinstance(options, str) else json.dumps(options)
        store.execute("INSERT INTO jobs (id, status, method, options_json, trial_ids_json, progress, created_at) "
                      "VALUES (?, ?, 'ekf', ?, ?, 0, ?)", (jid, status, text, json.dumps(["\udcff"]), 1000.0 + i))
    store.close()
    with running_server(tmp_path, viser=False) as srv:
        listed = {j["id"]: j for j in job_list(srv)}
        assert set(listed) == {jid for jid, _, _ in rows}
        assert listed["j-00000000000d"]["options"] == {"passes": 2}
        for jid in ("j-00000000000a", "j-00000000000b", "j-00000000000e"):
            assert listed[jid]["options"] is None and "options" in listed[jid]["options_error"], listed[jid]
        queued = wait_status(srv, "j-00000000000c", ("failed",), timeout=30)   # not run on options never validated
        assert "options" in queued["error"], queued
        for jid, _, _ in rows:
            r = httpx.get(srv.url(f"/api/identifications/{jid}"), headers=srv.headers(), timeout=30)
            assert r.status_code == 200, r.text
        assert httpx.delete(srv.url("/api/identifications/j-00000000000a"), headers=srv.headers(),
                            timeout=30).status_code == 204
        assert "j-00000000000a" not in [j["id"] for j in job_list(srv)]


# -- item 13: a job that fails on its data says which trial and what ----------------------------
def _start_worker(tmp_path: Path, log: Path, method: str, options: dict, jid: str = "j-0000000000ff"):
    """worker_main in a spawned process on one trial log: (process, the job's pipe, its cancel event)."""
    from app.identification.executors import worker_main
    spec = {"id": jid, "method": method, "options": options, "trials": [("t1", str(log), log.name)],
            "held_out": [], "models_dir": str(tmp_path / "models"), "function": "ident:identify",
            "base_model_path": None}
    ctx = mp.get_context("spawn")
    reader, writer = ctx.Pipe(duplex=False)
    cancel = ctx.Event()
    proc = ctx.Process(target=worker_main, args=(spec, writer, cancel, os.getpid()), daemon=True)
    proc.start()
    writer.close()
    return proc, reader, cancel


def _stop_worker(proc, cancel) -> None:
    cancel.set()
    proc.terminate()
    proc.join(5)


def _run_worker(tmp_path: Path, csv: bytes, method: str, options: dict, timeout: float = 120.0) -> tuple:
    p = tmp_path / "bad.csv"
    p.write_bytes(csv)
    proc, reader, cancel = _start_worker(tmp_path, p, method, options)
    t_end = time.monotonic() + timeout
    try:
        while time.monotonic() < t_end:
            if reader.poll(1.0):
                jid, kind, payload = reader.recv()
                if kind != "progress":
                    return kind, payload
        raise AssertionError(f"the worker gave no result in {timeout} s")
    finally:
        _stop_worker(proc, cancel)


def _edit_rows(path: Path, column: str, value) -> bytes:
    lines = path.read_text().splitlines()
    h = next(i for i, ln in enumerate(lines) if not ln.startswith("#"))
    k = lines[h].split(",").index(column)
    out = lines[:h + 1]
    for ln in lines[h + 1:]:
        cells = ln.split(",")
        cells[k] = value(cells[k])
        out.append(",".join(cells))
    return ("\n".join(out) + "\n").encode()


def test_a_job_failing_on_its_data_names_the_trial_and_the_cause(tmp_path):
    """u = 1e308 in every row passed the reader; least squares then met LinAlgError ('SVD did not
    converge') and the job said 'internal error in the identification worker'.  Now the reader's
    physical limits refuse it (a trial stored before them still reaches the worker): the job names
    the trial, the line and the limit."""
    csv = _edit_rows(zigzag_log(tmp_path / "zz.csv"), "u_mps", lambda c: "1e308")
    kind, payload = _run_worker(tmp_path, csv, "ls", {**FAST, "identifiability": False})
    assert kind == "failed", (kind, payload)
    err = payload["error"]
    assert "internal error" not in err and "bad.csv" in err and "u_mps" in err and "limit" in err, err


def test_a_job_on_huge_sample_gaps_fails_at_once_naming_the_trial(tmp_path):
    """Time stretched by 1e300 passed the reader (increasing, finite); the filter then needed about
    1e300 propagation sub-steps per sample and never ended.  The reader now bounds the span to 24 h;
    a gap of 22 h inside it still needs 8e5 sub-steps of 0.1 s."""
    csv = _edit_rows(zigzag_log(tmp_path / "zz.csv"), "time_s",
                     lambda c: repr(float(c) + (80000.0 if float(c) > 5.0 else 0.0)))
    kind, payload = _run_worker(tmp_path, csv, "ekf", {**FAST, "passes": 1, "identifiability": False,
                                                       "kernel": "numpy"}, timeout=60)
    assert kind == "failed", (kind, payload)
    err = payload["error"]
    assert "internal error" not in err and "bad.csv" in err and "t=" in err.replace(" ", "") and "sub-step" in err, err


def test_the_identification_worker_runs_at_idle_priority(tmp_path):
    """A job's worker takes the CPU only when nothing else wants it (SCHED_IDLE) and at niceness
    10: with 100 sessions on a 2-core machine a niceness of 10 alone doubled their
    command-to-state p99 (docs/benchmarks.md, service-load-exercises)."""
    proc, reader, cancel = _start_worker(tmp_path, zigzag_log(tmp_path / "zz.csv"), "ekf",
                                         {**FAST, "passes": 3}, jid="j-0000000000fe")
    try:
        assert reader.poll(120.0), "no message from the worker"
        jid, kind, payload = reader.recv()
        assert kind == "progress", (kind, payload)
        assert os.sched_getscheduler(proc.pid) == os.SCHED_IDLE
        assert os.getpriority(os.PRIO_PROCESS, proc.pid) >= 10
    finally:
        _stop_worker(proc, cancel)
