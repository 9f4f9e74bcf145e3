"""The identification service against a real server process (tests/servers.py): trial uploads and
their validation, an EKF identification of three acv-sim zig-zags followed to done over
server-sent events, the model and its report, a session flying the model and steered over the
WebSocket; cancelling, the bounded queue, failing jobs that say why, every bad-file case."""
from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import time
from pathlib import Path

import httpx
import pytest
from websockets.sync.client import connect

from servers import running_server
from sim.cli import main as acv_sim
from sim.modelfile import default_model, model_from_dict

CAP = 300_000                      # upload cap of the test server [bytes]; a 60 s log is about 56 kB
ZIGZAGS = (("10",), ("20",), ("15", "5"))
EKF_OPTIONS = {"prior_std": {"N_Hbeta": 1e-3}}     # the default model's N_Hbeta guess is 0


def make_logs(d: Path) -> list[Path]:
    out = []
    for i, args in enumerate(ZIGZAGS):
        p = d / f"zigzag_{'_'.join(args)}.csv"
        with contextlib.redirect_stdout(io.StringIO()):
            assert acv_sim(["zigzag", *args, "--duration-s", "60", "--seed", str(i), "--out", str(p)]) == 0
        out.append(p)
    return out


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> list[Path]:
    return make_logs(tmp_path_factory.mktemp("logs"))


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    env = {"ACV_MAX_UPLOAD_BYTES": str(CAP), "ACV_IDENT_WORKERS": "1", "ACV_IDENT_QUEUE_SIZE": "2"}
    with running_server(tmp_path_factory.mktemp("acv-ident"), viser=False, env=env) as s:
        yield s


def upload(srv, name: str, data: bytes, role: str = "instructor") -> httpx.Response:
    return httpx.post(srv.url("/api/trials"), files={"file": (name, data, "text/csv")},
                      headers=srv.headers(role), timeout=30)


@pytest.fixture(scope="module")
def trial_ids(srv, logs) -> list[str]:
    ids = []
    for p in logs:
        r = upload(srv, p.name, p.read_bytes())
        assert r.status_code == 201, r.text
        ids.append(r.json()["id"])
    return ids


def start_job(srv, trial_ids, method="ekf", options=None) -> str:
    r = httpx.post(srv.url("/api/identifications"), headers=srv.headers(),
                   json={"trial_ids": trial_ids, "method": method,
                         "options": EKF_OPTIONS if options is None else options})
    assert r.status_code == 202, r.text
    assert r.json()["status"] == "queued"
    return r.json()["id"]


def events(srv, job_id: str, until=lambda j: False, timeout: float = 300.0) -> list[dict]:
    """The job's server-sent 'status' events until the stream ends or until(job) is true."""
    out = []
    with httpx.stream("GET", srv.url(f"/api/identifications/{job_id}/events"),
                      params={"token": srv.trainee_token}, timeout=timeout) as r:
        assert r.status_code == 200
        assert r.headers["content-type"].startswith("text/event-stream")
        for line in r.iter_lines():
            if line.startswith("data:"):
                out.append(json.loads(line[5:]))
                if until(out[-1]):
                    break
    return out


def job(srv, job_id: str) -> dict:
    r = httpx.get(srv.url(f"/api/identifications/{job_id}"), headers=srv.headers("trainee"))
    assert r.status_code == 200, r.text
    return r.json()


def wait_status(srv, job_id: str, statuses, timeout: float = 120.0) -> dict:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        j = job(srv, job_id)
        if j["status"] in statuses:
            return j
        time.sleep(0.2)
    raise AssertionError(f"job {job_id} never reached {statuses}: {j}")


# -- trials -------------------------------------------------------------------------------------
def test_upload_returns_summary_and_keeps_original_bytes(srv, logs, trial_ids):
    r = upload(srv, logs[0].name, logs[0].read_bytes())          # the same bytes again: the same trial
    assert r.status_code == 201
    t = r.json()
    assert t["id"] == trial_ids[0] and t["duplicate"] is True
    assert t["rows"] == 601 and t["duration_s"] == pytest.approx(60.0)
    assert {"psi", "u", "v", "r"} <= set(t["channels"])
    assert isinstance(t["warnings"], list)
    listed = httpx.get(srv.url("/api/trials"), headers=srv.headers("trainee")).json()
    assert [x["id"] for x in listed] == trial_ids
    one = httpx.get(srv.url(f"/api/trials/{trial_ids[1]}"), headers=srv.headers("trainee")).json()
    assert one["filename"] == logs[1].name
    f = httpx.get(srv.url(f"/api/trials/{trial_ids[2]}/file"), headers=srv.headers("trainee"))
    assert f.status_code == 200 and f.content == logs[2].read_bytes()
    # stored by content hash, never under the uploaded name
    names = {p.name for p in (srv.data_dir / "trials").iterdir()}
    assert names == {f"{x['sha256']}.csv" for x in listed}


def test_delete_trial(srv, logs, trial_ids):
    data = b"# note: a copy to delete\n" + logs[0].read_bytes()
    r = upload(srv, "copy.csv", data)
    assert r.status_code == 201 and r.json()["id"] not in trial_ids
    tid, sha = r.json()["id"], r.json()["sha256"]
    assert (srv.data_dir / "trials" / f"{sha}.csv").is_file()
    assert httpx.delete(srv.url(f"/api/trials/{tid}"), headers=srv.headers()).status_code == 204
    assert httpx.get(srv.url(f"/api/trials/{tid}"), headers=srv.headers()).status_code == 404
    assert not (srv.data_dir / "trials" / f"{sha}.csv").exists()
    assert httpx.delete(srv.url(f"/api/trials/{tid}"), headers=srv.headers()).status_code == 404


def test_roles(srv, logs, trial_ids):
    data = logs[0].read_bytes()
    assert httpx.post(srv.url("/api/trials"), files={"file": ("a.csv", data)}).status_code == 401
    assert upload(srv, "a.csv", data, role="trainee").status_code == 403
    body = {"trial_ids": trial_ids, "method": "ekf"}
    assert httpx.post(srv.url("/api/identifications"), json=body,
                      headers=srv.headers("trainee")).status_code == 403
    assert httpx.delete(srv.url(f"/api/trials/{trial_ids[0]}"), headers=srv.headers("trainee")).status_code == 403
    assert httpx.get(srv.url("/api/trials")).status_code == 401
    assert httpx.get(srv.url("/api/models"), headers=srv.headers("trainee")).status_code == 200
    assert httpx.get(srv.url("/api/identifications/j-000000000000/events")).status_code == 401


def _csv_lines(p: Path) -> list[str]:
    return p.read_text().splitlines(keepends=True)


def _header_index(lines: list[str]) -> int:
    return next(i for i, l in enumerate(lines) if l.strip() and not l.startswith("#"))


def drop_column(p: Path, col: str) -> bytes:
    lines = _csv_lines(p)
    h = _header_index(lines)
    k = lines[h].strip().split(",").index(col)
    out = lines[:h] + [",".join(c for j, c in enumerate(l.rstrip("\r\n").split(",")) if j != k) + "\n"
                       for l in lines[h:]]
    return "".join(out).encode()


def set_cell(p: Path, data_row: int, col: str, value: str) -> tuple[bytes, int]:
    """The file with one cell replaced; returns (bytes, 1-based line number of that row)."""
    lines = _csv_lines(p)
    h = _header_index(lines)
    k = lines[h].strip().split(",").index(col)
    i = h + 1 + data_row
    cells = lines[i].rstrip("\r\n").split(",")
    cells[k] = value
    lines[i] = ",".join(cells) + "\n"
    return "".join(lines).encode(), i + 1


def test_bad_files_get_4xx_naming_row_and_column(srv, logs, trial_ids):
    p = logs[0]
    before = httpx.get(srv.url("/api/trials"), headers=srv.headers()).json()
    nan, nan_line = set_cell(p, 40, "u_mps", "nan")
    back, back_line = set_cell(p, 100, "time_s", "1.0")
    blank, blank_line = set_cell(p, 70, "rudder_deg", "")       # an input may not be empty
    cases = {
        "empty rudder cell": (blank, 422, blank_line, "rudder_deg"),
        "not csv": (b'{"this": "is json, not a trial log"}\n', 422, None, None),
        "html": (b"<html><body>hello</body></html>\n", 422, None, None),
        "binary": (bytes(range(256)) * 40, 422, None, None),
        "missing column": (drop_column(p, "rudder_deg"), 422, None, "rudder_deg"),
        "nan": (nan, 422, nan_line, "u_mps"),
        "time backwards": (back, 422, back_line, "time_s"),
        "empty": (b"", 422, None, None),
        "header only": (_csv_lines(p)[_header_index(_csv_lines(p))].encode(), 422, None, None),
        "over the cap": (p.read_bytes() * 7, 413, None, None),
    }
    for what, (data, code, line, column) in cases.items():
        r = upload(srv, f"{what}.csv", data)
        assert r.status_code == code, (what, r.status_code, r.text)
        body = r.json()
        assert isinstance(body["detail"], str) and body["detail"], what
        if line is not None:
            assert body["row"] == line, (what, body)
            assert f"line {line}" in body["detail"], (what, body)
        if column is not None:
            assert body["column"] == column, (what, body)
            assert column in body["detail"], (what, body)
    after = httpx.get(srv.url("/api/trials"), headers=srv.headers()).json()
    assert after == before
    assert sorted(q.name for q in (srv.data_dir / "trials").iterdir()) == sorted(f"{t['sha256']}.csv" for t in before)


def test_upload_size_is_counted_while_streaming(srv, logs):
    """No Content-Length (chunked): the server counts while it streams and stops at the cap."""
    boundary = "acvtestboundary"
    head = (f"--{boundary}\r\nContent-Disposition: form-data; name=\"file\"; filename=\"big.csv\"\r\n"
            "Content-Type: text/csv\r\n\r\n").encode()
    chunk = logs[0].read_bytes()

    def body():
        yield head
        for _ in range(8):
            yield chunk
        yield f"\r\n--{boundary}--\r\n".encode()

    r = httpx.post(srv.url("/api/trials"), content=body(), timeout=30,
                   headers={**srv.headers(), "Content-Type": f"multipart/form-data; boundary={boundary}"})
    assert r.status_code == 413, r.text
    assert str(CAP) in r.json()["detail"]
    assert not [q for q in (srv.data_dir / "trials").iterdir() if q.name.startswith(".upload-")]


def test_malformed_requests(srv, logs):
    r = httpx.post(srv.url("/api/trials"), json={"file": "x"}, headers=srv.headers())
    assert r.status_code == 415
    r = httpx.post(srv.url("/api/trials"), files={"other": ("a.csv", b"x")}, headers=srv.headers())
    assert r.status_code == 422 and "'file'" in r.json()["detail"]
    r = httpx.post(srv.url("/api/trials"), content=b"--x\r\nbroken", headers={
        **srv.headers(), "Content-Type": "multipart/form-data; boundary=x"})
    assert 400 <= r.status_code < 500
    assert httpx.get(srv.url("/api/trials/0123456789abcdef"), headers=srv.headers()).status_code == 404
    assert httpx.get(srv.url("/api/trials/..%2F..%2Fetc"), headers=srv.headers()).status_code == 404


# -- identification, model, report, session -------------------------------------------------------
def test_a_multirate_log_uploads_and_identifies(srv, tmp_path):
    """Positions at 1 Hz and velocities at 2 Hz in a 10 Hz log (empty cells): accepted with a
    note, identified from the samples there are, and the report counts each channel's samples."""
    p = tmp_path / "zigzag_mr.csv"
    with contextlib.redirect_stdout(io.StringIO()):
        assert acv_sim(["zigzag", "20", "--duration-s", "60", "--seed", "7", "--channel-hz", "x=1,u=2",
                        "--out", str(p)]) == 0
    r = upload(srv, p.name, p.read_bytes())
    assert r.status_code == 201, r.text
    t = r.json()
    assert t["rows"] == 601 and any("have a value in 61 of 601 rows" in w for w in t["warnings"]), t["warnings"]
    assert t["samples"] == {"x": 61, "y": 61, "psi": 601, "u": 121, "v": 121, "r": 601}
    listed = httpx.get(srv.url(f"/api/trials/{t['id']}"), headers=srv.headers("trainee")).json()
    assert listed["samples"] == t["samples"]
    jid = start_job(srv, [t["id"]], method="ls", options={})
    j = wait_status(srv, jid, ("done", "failed"), timeout=240)
    assert j["status"] == "done", j
    rep = httpx.get(srv.url(f"/api/models/{j['model_id']}/report"), headers=srv.headers()).json()
    tr = rep["trials"][0]
    assert tr["samples"] == 601 and tr["channel_samples"]["x"] == 61 and tr["channel_samples"]["u"] == 121
    assert "x (61 samples, about 1 Hz)" in rep["markdown"]
    assert "are interpolated linearly between their samples" in rep["markdown"]     # the validation says so


def test_ekf_identification_to_a_flown_model(srv, trial_ids):
    jid = start_job(srv, trial_ids)
    ev = events(srv, jid)
    statuses = [e["status"] for e in ev]
    assert statuses[-1] == "done", ev[-1]
    assert "running" in statuses
    prog = [e["progress"] for e in ev]
    assert prog == sorted(prog) and prog[-1] == 1.0
    assert len({p for p in prog if 0 < p < 1}) >= 3          # the bar moves between start and end
    j = job(srv, jid)
    assert j["status"] == "done" and j["error"] is None and j["progress"] == 1.0
    mid = j["model_id"]

    listed = httpx.get(srv.url("/api/models"), headers=srv.headers("trainee")).json()
    assert [m["id"] for m in listed][:1] == ["default"] and mid in [m["id"] for m in listed]
    mf = httpx.get(srv.url(f"/api/models/{mid}"), headers=srv.headers("trainee")).json()
    model = model_from_dict(mf)                      # the model file sim loads
    base = default_model()
    assert model.structure == base.structure
    assert any(abs(model.coefficients[k] - base.coefficients[k]) > 1e-9 * (1 + abs(base.coefficients[k]))
               for k in base.coefficients)
    assert mf["provenance"]["method"] == "ekf"

    rep = httpx.get(srv.url(f"/api/models/{mid}/report"), headers=srv.headers("trainee")).json()
    rows = {r["name"]: r for r in rep["coefficients"]}
    assert set(rows) == set(base.coefficients)
    assert all(isinstance(r["estimate"], float) and r["std"] >= 0 for r in rows.values())
    assert sum(r["identified"] for r in rows.values()) == rep["counts"]["identified"]
    assert rep["figures"] and "<table>" in rep["html"] and "| coefficient |" in rep["markdown"]
    fig = httpx.get(srv.url(rep["figures"][0]["url"]), headers=srv.headers("trainee"))
    assert fig.status_code == 200 and fig.content[:8] == b"\x89PNG\r\n\x1a\n"
    md = httpx.get(srv.url(f"/api/models/{mid}/report"), params={"format": "md"}, headers=srv.headers())
    assert md.status_code == 200 and md.text.startswith("# ")
    assert httpx.get(srv.url("/api/models/default/report"), headers=srv.headers()).status_code == 404
    assert j["held_out_trial_ids"] == []          # nothing held out: the report says it validates the fit
    assert rep["validation"]["held_out"] is False and len(rep["validation"]["trials"]) == len(trial_ids)
    assert "Validation on the fitted trials (none held out)" in md.text and "| fitted trial |" in md.text
    adv = rep["advice"]                           # which trial next, for these trials and this estimate
    assert adv["candidates"] and adv["candidates"][0]["name"] in adv["summary"]
    assert "## Experiment advice" in md.text and f"adding **{adv['candidates'][0]['name']}**" in md.text

    s = httpx.post(srv.url("/api/sessions"), json={"model_id": mid}, headers=srv.headers("trainee"))
    assert s.status_code == 201, s.text
    s = s.json()
    assert s["model_id"] == mid
    with connect(srv.ws_url(f"/ws/sessions/{s['id']}?token={s['control_token']}"), open_timeout=10) as ws:
        ws.send(json.dumps({"type": "command", "rudder_deg": 20}))
        first = None
        t_end = time.monotonic() + 30
        while time.monotonic() < t_end:
            m = json.loads(ws.recv(timeout=5))
            if m.get("type") != "state":
                continue
            if first is None and m["rudder_deg"] > 5:
                first = m
            if first is not None and m["t_s"] > first["t_s"] + 5:
                break
        assert first is not None, "the rudder command was not applied"
        turned = (m["heading_deg"] - first["heading_deg"] + 180) % 360 - 180
        assert turned > 2.0, (first, m)               # positive rudder: the heading increases
    assert httpx.post(srv.url("/api/sessions"), json={"model_id": "m-000000000000"},
                      headers=srv.headers()).status_code == 404


def test_held_out_trials_are_validated_on_not_fitted(srv, trial_ids):
    fit, held = trial_ids[:2], trial_ids[2:]
    post = lambda body: httpx.post(srv.url("/api/identifications"), headers=srv.headers(),   # noqa: E731
                                   json={"method": "ls", **body})
    r = post({"trial_ids": fit, "held_out_trial_ids": [fit[0]]})
    assert r.status_code == 422 and fit[0] in r.json()["detail"] and "both" in r.json()["detail"]
    r = post({"trial_ids": fit, "held_out_trial_ids": ["0123456789abcdef"]})
    assert r.status_code == 404 and "held_out_trial_ids" in r.json()["detail"]
    r = post({"trial_ids": fit, "held_out_trial_ids": held + held})
    assert r.status_code == 422 and "twice" in r.json()["detail"]
    r = post({"trial_ids": fit, "held_out_trial_ids": held})
    assert r.status_code == 202, r.text
    jid = r.json()["id"]
    assert r.json()["held_out_trial_ids"] == held and r.json()["trial_ids"] == fit
    final = events(srv, jid)[-1]
    assert final["status"] == "done", final
    assert final["held_out_trial_ids"] == held
    mid = final["model_id"]
    mf = httpx.get(srv.url(f"/api/models/{mid}"), headers=srv.headers()).json()
    assert len(mf["provenance"]["trials"]) == len(fit)                  # the held-out one was not fitted
    rep = httpx.get(srv.url(f"/api/models/{mid}/report"), headers=srv.headers()).json()
    held_name = httpx.get(srv.url(f"/api/trials/{held[0]}"), headers=srv.headers()).json()["meta"]["manoeuvre"]
    assert rep["validation"] == {"held_out": True, "trials": [held_name]}
    assert len(rep["figures"]) == 1
    assert "## Validation on held-out manoeuvres" in rep["markdown"] and "| held-out trial |" in rep["markdown"]
    assert "none held out" not in rep["markdown"]
    listed = {m["id"]: m for m in httpx.get(srv.url("/api/models"), headers=srv.headers()).json()}
    assert listed[mid]["summary"]["held_out_trial_ids"] == held


def test_a_held_out_trial_deleted_while_queued_fails_the_job_saying_so(srv, logs, trial_ids):
    copy, _ = set_cell(logs[2], 40, "v_mps", "0.0123")            # other bytes: a trial of its own
    r = upload(srv, "copy.csv", copy)
    assert r.status_code == 201 and not r.json()["duplicate"], r.text
    extra = r.json()["id"]
    busy = start_job(srv, trial_ids, options={**EKF_OPTIONS, "passes": 20})
    events(srv, busy, until=lambda j: j["status"] == "running")
    r = httpx.post(srv.url("/api/identifications"), headers=srv.headers(),
                   json={"trial_ids": trial_ids[:1], "method": "ls", "held_out_trial_ids": [extra]})
    assert r.status_code == 202 and r.json()["status"] == "queued", r.text
    queued = r.json()["id"]
    assert httpx.delete(srv.url(f"/api/trials/{extra}"), headers=srv.headers()).status_code == 204
    assert httpx.post(srv.url(f"/api/identifications/{busy}/cancel"), headers=srv.headers()).status_code == 200
    final = events(srv, queued)[-1]
    assert final["status"] == "failed" and f"held-out trial {extra} is no longer stored" in final["error"], final


def test_cancel_running_job_and_bounded_queue(srv, trial_ids):
    long = {**EKF_OPTIONS, "passes": 20}
    jid = start_job(srv, trial_ids, options=long)
    ev = events(srv, jid, until=lambda j: j["status"] == "running" and j["progress"] > 0)
    assert ev[-1]["status"] == "running"
    waiting = [start_job(srv, trial_ids, options=long) for _ in range(2)]    # the queue holds 2
    r = httpx.post(srv.url("/api/identifications"), headers=srv.headers(),
                   json={"trial_ids": trial_ids, "method": "ekf", "options": long})
    assert r.status_code == 429, r.text
    for w in waiting:
        c = httpx.post(srv.url(f"/api/identifications/{w}/cancel"), headers=srv.headers())
        assert c.status_code == 200 and c.json()["status"] == "cancelled"
    c = httpx.post(srv.url(f"/api/identifications/{jid}/cancel"), headers=srv.headers())
    assert c.status_code == 200, c.text
    final = events(srv, jid)[-1]
    assert final["status"] == "cancelled" and final["model_id"] is None
    assert 0 < final["progress"] < 1
    again = httpx.post(srv.url(f"/api/identifications/{jid}/cancel"), headers=srv.headers())
    assert again.status_code == 409
    assert not list((srv.data_dir / "models").glob(".tmp-*"))


def test_a_worker_that_dies_fails_its_job(srv, trial_ids):
    jid = start_job(srv, trial_ids, options={**EKF_OPTIONS, "passes": 20})
    ev = events(srv, jid, until=lambda j: j["status"] == "running" and j["progress"] > 0)
    pid = ev[-1]["worker_pid"]
    os.kill(pid, signal.SIGKILL)
    final = events(srv, jid)[-1]
    assert final["status"] == "failed", final
    assert "exit code -9" in final["error"], final
    assert not list((srv.data_dir / "models").glob(".tmp-*"))


def test_failing_jobs_say_why(srv, trial_ids):
    bad = httpx.post(srv.url("/api/identifications"), headers=srv.headers(),
                     json={"trial_ids": trial_ids, "method": "ekf", "options": {"passes": 0}})
    assert bad.status_code == 422 and "passes" in bad.json()["detail"]
    bad = httpx.post(srv.url("/api/identifications"), headers=srv.headers(),
                     json={"trial_ids": ["0123456789abcdef"], "method": "ekf"})
    assert bad.status_code == 404 and "0123456789abcdef" in bad.json()["detail"]    # names nothing stored
    bad = httpx.post(srv.url("/api/identifications"), headers=srv.headers(),
                     json={"trial_ids": trial_ids, "method": "magic"})
    assert bad.status_code == 422
    bad = httpx.post(srv.url("/api/identifications"), headers=srv.headers(),      # an option of another method
                     json={"trial_ids": trial_ids, "method": "ekf", "options": {"calibrate": ["gnss_offset"]}})
    assert bad.status_code == 422 and "calibrate" in bad.json()["detail"] and "'oe'" in bad.json()["detail"]
    bad = httpx.post(srv.url("/api/identifications"), headers=srv.headers(),   # not a coefficient: refused at once
                     json={"trial_ids": trial_ids, "method": "ekf", "options": {"free": ["X_nonexistent"]}})
    assert bad.status_code == 422 and "options.free" in bad.json()["detail"], bad.text
    diverging = {**EKF_OPTIONS, "nis_factor": 1e-6, "nis_steps": 1}     # the filter's divergence test trips
    final = events(srv, start_job(srv, trial_ids, options=diverging))[-1]
    assert final["status"] == "failed" and "NIS" in final["error"], final
    assert httpx.get(srv.url("/api/identifications/j-000000000000"), headers=srv.headers()).status_code == 404


def test_a_failed_insert_leaves_no_file(tmp_path, logs):
    """In-process: the database refuses the row (a trigger stands in for a full disk): no file stays."""
    import sqlite3

    from app.core.store import Store
    from app.identification.trials import TrialStore, summary
    from sim.triallog import read_trial_log

    store = Store(tmp_path / "db.sqlite")
    ts = TrialStore(store, tmp_path)
    store.execute("CREATE TRIGGER refuse BEFORE INSERT ON trials BEGIN SELECT RAISE(ABORT, 'disk full'); END")
    data = logs[0].read_bytes()
    up = ts.new_upload(10**7)
    up.write(data)
    with pytest.raises(sqlite3.IntegrityError):
        ts.commit(up, "x.csv", summary(read_trial_log(data)))
    assert list(ts.dir.iterdir()) == [] and ts.list() == []
    store.execute("DROP TRIGGER refuse")
    up = ts.new_upload(10**7)
    up.write(data)
    rec = ts.commit(up, "x.csv", summary(read_trial_log(data)))
    assert [p.name for p in ts.dir.iterdir()] == [f"{rec['sha256']}.csv"] and ts.list()[0]["id"] == rec["id"]
    store.close()
