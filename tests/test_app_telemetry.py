"""Telemetry streams (issue 15): /ws/telemetry stores the stream as a trial as it arrives, runs the
augmented EKF on it in a worker process and sends estimates; freeze stores a model that flies."""
from __future__ import annotations

import json
import time

import httpx
import numpy as np
import pytest

websockets_sync = pytest.importorskip("websockets.sync.client")

from ident import identify  # noqa: E402
from ident.trials import STEADY_WIND, turning_trial, zigzag_trial  # noqa: E402
from sim.modelfile import default_model  # noqa: E402
from sim.noise import NoiseModel  # noqa: E402
from sim.triallog import read_trial_log  # noqa: E402

from servers import INSTRUCTOR, running_server  # noqa: E402

FREE = ["Y_Hv", "N_Hv", "N_Hr", "C_R2", "C_R3", "X_Hu"]
DELAY = 0.01          # half the simulator's 0.02 s step (ident.ekf.trial_delay): a stream has no meta
OPTIONS = {"free": FREE, "control_delay_s": DELAY}


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("telemetry"), viser=False) as srv:
        yield srv


@pytest.fixture(scope="module")
def hidden():
    """The craft: the default model with the free coefficients 15-25 % off (not the default's)."""
    base = default_model()
    th = np.array(base.theta, dtype=float)
    names = list(base.coefficient_names)
    for k, n in enumerate(FREE):
        th[names.index(n)] *= 1.15 + 0.02 * k
    return base.with_coefficients(th, name="hidden craft")


def rows_of(log) -> list[dict]:
    """A trial log as stream samples (trial-log columns; empty cells None)."""
    from sim.triallog import trial_log_to_csv
    lines = [ln for ln in trial_log_to_csv(log).splitlines() if ln and not ln.startswith("#")]
    cols = lines[0].split(",")
    return [{c: (float(v) if v != "" else None) for c, v in zip(cols, ln.split(","))} for ln in lines[1:]]


def stream(srv, name, rows, speed=20.0, batch=20, break_after=None):
    """Send rows at ``speed`` x real time; returns (started, estimates received while streaming,
    all messages)."""
    url = srv.ws_url(f"/ws/telemetry?token={INSTRUCTOR}")
    msgs, during = [], 0
    with websockets_sync.connect(url, max_size=2 ** 22) as ws:
        ws.send(json.dumps({"type": "start", "name": name, "options": OPTIONS,
                            "columns": list(rows[0].keys())}))
        started = json.loads(ws.recv(timeout=30))
        assert started["type"] == "started", started
        t0, s0 = time.monotonic(), rows[0]["time_s"]
        for i in range(0, len(rows), batch):
            if break_after is not None and i >= break_after:
                ws.close_socket()               # the connection breaks: no end message
                return started, during, msgs
            chunk = rows[i:i + batch]
            ws.send(json.dumps({"type": "samples", "rows": chunk}))
            wait = (chunk[-1]["time_s"] - s0) / speed - (time.monotonic() - t0)
            deadline = time.monotonic() + max(wait, 0.0)
            while True:
                try:
                    m = json.loads(ws.recv(timeout=max(0.0, deadline - time.monotonic())))
                except TimeoutError:
                    break
                msgs.append(m)
                during += m["type"] == "estimate"
        ws.send(json.dumps({"type": "end"}))
        while True:
            m = json.loads(ws.recv(timeout=60))
            msgs.append(m)
            if m["type"] == "ended":
                break
        try:                                    # the last estimate may follow "ended"
            while True:
                msgs.append(json.loads(ws.recv(timeout=5)))
        except Exception:  # noqa: BLE001 - the server closes after its last message
            pass
    return started, during, msgs


@pytest.mark.parametrize("manoeuvre", ["zigzag 15/15", "turning circle 25 in wind"])
def test_stream_estimates_converge_agree_with_batch_and_fly(server, hidden, manoeuvre):
    log = (zigzag_trial(hidden, 15.0, duration_s=90.0) if manoeuvre.startswith("zigzag")
           else turning_trial(hidden, 25.0, wind=STEADY_WIND, duration_s=120.0))
    log = NoiseModel(seed=11).apply(log)
    rows = rows_of(log)
    started, during, msgs = stream(server, manoeuvre, rows)
    estimates = [m for m in msgs if m["type"] == "estimate"]
    assert during >= 3, f"only {during} estimates arrived while streaming"
    assert not [m for m in msgs if m["type"] == "error"]
    last = estimates[-1]["coefficients"]
    assert set(last) == set(FREE)
    names = list(hidden.coefficient_names)
    truth = {n: float(hidden.theta[names.index(n)]) for n in FREE}
    identified = [n for n in FREE if last[n]["status"] == "identified"]
    assert len(identified) >= 3, last
    for n in identified:
        assert abs(last[n]["value"] - truth[n]) <= 3 * last[n]["std"], (n, last[n], truth[n])
    # the stored trial: every sample, read by the batch path; the batch EKF on it agrees
    tid = started["trial_id"]
    rec = httpx.get(server.url(f"/api/trials/{tid}"), headers={"Authorization": f"Bearer {INSTRUCTOR}"}).json()
    assert rec["rows"] == len(rows)
    stored = read_trial_log((server.data_dir / "trials" / f"stream-{tid}.csv").read_bytes(), name="stored")
    assert len(stored.t) == len(rows)
    res = identify([stored], method="ekf", base_model=default_model(),
                   options={**OPTIONS, "passes": 1, "outliers": "keep", "identifiability": False})
    for n in FREE:
        sd = res.std[names.index(n)] if len(res.std) == len(names) else res.std[list(res.free).index(n)]
        assert abs(res.theta[names.index(n)] - last[n]["value"]) <= sd, (n, res.theta[names.index(n)], sd, last[n])
    # freeze: a model with covariance and provenance, flown by a session at once
    hdr = {"Authorization": f"Bearer {INSTRUCTOR}"}
    r = httpx.post(server.url(f"/api/telemetry/{started['stream_id']}/freeze"), headers=hdr)
    assert r.status_code == 200, r.text
    mid = r.json()["model_id"]
    mf = httpx.get(server.url(f"/api/models/{mid}"), headers=hdr).json()
    assert mf["provenance"]["stream_id"] == started["stream_id"] and len(mf["provenance"]["covariance"]) == len(FREE)
    r = httpx.post(server.url("/api/sessions"), headers=hdr, json={"model_id": mid, "name": "frozen"})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    time.sleep(1.0)
    s = httpx.get(server.url(f"/api/sessions/{sid}"), headers=hdr).json()
    assert s["model_id"] == mid and s["t_s"] > 0.2
    httpx.delete(server.url(f"/api/sessions/{sid}"), headers=hdr)
    listed = httpx.get(server.url("/api/telemetry"), headers=hdr).json()
    assert any(x["stream_id"] == started["stream_id"] and x["state"] == "ended" for x in listed)


def test_broken_connection_leaves_a_trial_with_every_sample(server, hidden):
    rows = rows_of(NoiseModel(seed=12).apply(zigzag_trial(hidden, 15.0, duration_s=40.0)))
    started, _, _ = stream(server, "broken", rows, speed=200.0, break_after=200)
    hdr = {"Authorization": f"Bearer {INSTRUCTOR}"}
    for _ in range(100):
        st = [x for x in httpx.get(server.url("/api/telemetry"), headers=hdr).json()
              if x["stream_id"] == started["stream_id"]][0]
        if st["state"] != "running":
            break
        time.sleep(0.1)
    assert st["state"] == "broken" and st["samples"] == 200
    tid = started["trial_id"]
    stored = read_trial_log((server.data_dir / "trials" / f"stream-{tid}.csv").read_bytes(), name="stored")
    np.testing.assert_array_equal(stored.t, [r["time_s"] for r in rows[:200]])
    rec = httpx.get(server.url(f"/api/trials/{tid}"), headers=hdr).json()
    assert rec["rows"] == 200


def test_bad_samples_are_refused_by_name_and_the_stream_goes_on(server, hidden):
    rows = rows_of(zigzag_trial(hidden, 15.0, duration_s=12.0))
    url = server.ws_url(f"/ws/telemetry?token={INSTRUCTOR}")
    with websockets_sync.connect(url) as ws:
        ws.send(json.dumps({"type": "start", "name": "bad", "options": OPTIONS, "columns": list(rows[0])}))
        started = json.loads(ws.recv(timeout=30))
        bad = [rows[0], rows[1], rows[1], {**rows[2], "rudder_deg": "x"}, {**rows[3], "time_s": rows[0]["time_s"]},
               rows[2], {**rows[4], "u_mps": None}]
        ws.send(json.dumps({"type": "samples", "rows": bad}))
        errs = []
        while len(errs) < 4:
            m = json.loads(ws.recv(timeout=30))
            if m["type"] == "error":
                errs.append(m)
        assert [e["index"] for e in errs] == [2, 3, 4, 6]
        assert errs[0]["field"] == "time_s" and "duplicate" in errs[0]["detail"]
        assert errs[1]["field"] == "rudder_deg" and errs[3]["field"] == "u_mps"
        ws.send(json.dumps({"type": "samples", "rows": rows[4:]}))
        ws.send(json.dumps({"type": "end"}))
        while json.loads(ws.recv(timeout=60))["type"] != "ended":
            pass
    stored = read_trial_log((server.data_dir / "trials" / f"stream-{started['trial_id']}.csv").read_bytes())
    assert len(stored.t) == 3 + len(rows) - 4
    with websockets_sync.connect(server.ws_url("/ws/telemetry?token=wrong")) as ws:
        with pytest.raises(Exception):
            ws.send(json.dumps({"type": "start"}))
            ws.recv(timeout=10)


def test_acv_sim_stream_sends_a_simulated_trial(server):
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "sim.cli", "stream", "--url", server.url(""), "--token", INSTRUCTOR,
                        "--speed", "50", "zigzag", "10", "--duration-s", "20", "--model", "mmg"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("stream ")][-1]
    tid = line.split("trial ")[1].split(",")[0]
    stored = read_trial_log((server.data_dir / "trials" / f"stream-{tid}.csv").read_bytes())
    assert len(stored.t) == 201 and int(line.split(" samples")[0].rsplit(" ", 1)[1]) == 201
    assert "estimates, 0 errors" in line and "coefficients identified" in r.stdout


def hdr():
    return {"Authorization": f"Bearer {INSTRUCTOR}"}


def wait_stream(server, sid, pred, timeout=60.0):
    t_end = time.monotonic() + timeout
    while True:
        st = httpx.get(server.url(f"/api/telemetry/{sid}"), headers=hdr()).json()
        if pred(st) or time.monotonic() > t_end:
            return st
        time.sleep(0.25)


def test_a_training_session_streams_into_an_identification(server):
    r = httpx.post(server.url("/api/sessions"), headers=hdr(), json={"name": "trainee run", "speed_kn": 20.0})
    assert r.status_code == 201, r.text
    sess = r.json()["id"]
    opts = {"free": ["N_Hr", "Y_Hv"]}
    assert httpx.post(server.url("/api/telemetry"), headers=hdr(),
                      json={"session_id": "nope"}).status_code == 404
    bad = httpx.post(server.url("/api/telemetry"), headers=hdr(), json={"session_id": sess, "options": {"free": ["Bogus"]}})
    assert bad.status_code == 422 and "Bogus" in bad.text, bad.text
    r = httpx.post(server.url("/api/telemetry"), headers=hdr(), json={"session_id": sess, "options": opts})
    assert r.status_code == 201, r.text
    st = r.json()
    assert st["source"] == f"session {sess}" and st["session_id"] == sess
    again = httpx.post(server.url("/api/telemetry"), headers=hdr(), json={"session_id": sess})
    assert again.status_code == 409 and "already" in again.text
    # the session's states at the trial-log rate feed the same path: trial file, filter, estimates
    got = wait_stream(server, st["stream_id"], lambda s: (s.get("estimate") or {}).get("samples", 0) >= 60)
    assert got["estimate"]["samples"] >= 60, got
    assert set(got["estimate"]["coefficients"]) == {"N_Hr", "Y_Hv"}
    assert got["history"] and got["track"]
    # the session ending ends the stream; the trial holds its rows at 10 Hz
    assert httpx.delete(server.url(f"/api/sessions/{sess}"), headers=hdr()).status_code in (200, 204)
    done = wait_stream(server, st["stream_id"], lambda s: s["state"] != "running", timeout=30)
    assert done["state"] == "ended", done
    stored = read_trial_log((server.data_dir / "trials" / f"stream-{st['trial_id']}.csv").read_bytes())
    assert len(stored.t) == done["samples"] >= 60
    dt = np.diff(stored.t)
    assert 0.07 < np.median(dt) < 0.13 and (dt > 0).all()
    assert np.nanmax(np.hypot(stored.u, stored.v)) > 5.0            # 20 kn: a moving craft, in m/s
    rec = httpx.get(server.url(f"/api/trials/{st['trial_id']}"), headers=hdr()).json()
    assert rec["rows"] == len(stored.t)
    # which manoeuvre next: computed in the advisor process, on the trial so far
    adv = wait_stream(server, st["stream_id"], lambda s: s.get("advice") is not None, timeout=180)["advice"]
    assert adv is not None and "summary" in adv and "most informative" in adv["summary"], adv


def test_batch_identification_of_a_stream_compares_the_online_estimate(server, hidden):
    rows = rows_of(NoiseModel(seed=13).apply(zigzag_trial(hidden, 15.0, duration_s=60.0)))
    started, _, msgs = stream(server, "to batch", rows, speed=100.0)
    sid = started["stream_id"]
    last = [m for m in msgs if m["type"] == "estimate"][-1]["coefficients"]
    r = httpx.post(server.url(f"/api/telemetry/{sid}/identify"), headers=hdr())
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["trial_ids"] == [started["trial_id"]] and job["method"] == "ekf"
    t_end = time.monotonic() + 240
    while job["status"] not in ("done", "failed", "cancelled") and time.monotonic() < t_end:
        time.sleep(0.5)
        job = httpx.get(server.url(f"/api/identifications/{job['id']}"), headers=hdr()).json()
    assert job["status"] == "done", job
    rep = httpx.get(server.url(f"/api/models/{job['model_id']}/report"), headers=hdr()).json()
    rows_cmp = {r["name"]: r for r in rep["online"]}
    assert set(rows_cmp) == set(FREE)
    for n, c in rows_cmp.items():
        assert c["online"] == pytest.approx(last[n]["value"]) and c["online_std"] == pytest.approx(last[n]["std"])
        if c["batch"] is not None:
            assert c["difference_in_std"] == pytest.approx((c["online"] - c["batch"]) / c["batch_std"])
    md = httpx.get(server.url(f"/api/models/{job['model_id']}/report?format=md"), headers=hdr())
    if md.status_code == 200 and "text" in md.headers.get("content-type", ""):
        assert "Online estimate against this one" in md.text
    assert httpx.post(server.url("/api/telemetry/s-000000000000/identify"), headers=hdr()).status_code == 404


def test_a_server_crash_mid_stream_leaves_a_trial_completed_at_the_next_start(tmp_path, hidden):
    """SIGKILL in the middle of a stream: the trial row said rows=0 (only a clean end or a
    disconnect completed it); the next start completes it from the file, a partial last line cut."""
    from servers import start_server
    rows = rows_of(NoiseModel(seed=14).apply(zigzag_trial(hidden, 15.0, duration_s=30.0)))[:250]
    srv = start_server(tmp_path / "data", viser=False)
    try:
        ws = websockets_sync.connect(srv.ws_url(f"/ws/telemetry?token={INSTRUCTOR}"), max_size=2 ** 22)
        ws.send(json.dumps({"type": "start", "name": "crash", "options": OPTIONS, "columns": list(rows[0])}))
        started = json.loads(ws.recv(timeout=60))
        for i in range(0, len(rows), 50):
            ws.send(json.dumps({"type": "samples", "rows": rows[i:i + 50]}))
        wait_stream(srv, started["stream_id"], lambda s: s["samples"] == len(rows), timeout=30)
        srv.kill()                                        # SIGKILL: no shutdown code runs
        ws.close_socket()
    finally:
        srv.kill()
    path = srv.data_dir / "trials" / f"stream-{started['trial_id']}.csv"
    with open(path, "a") as f:
        f.write("123.4,5")                                # a line the crash cut in the middle
    srv = start_server(tmp_path / "data", viser=False)
    try:
        rec = httpx.get(srv.url(f"/api/trials/{started['trial_id']}"), headers=srv.headers()).json()
        assert rec["rows"] == len(rows), rec
        assert rec["duration_s"] == pytest.approx(rows[-1]["time_s"] - rows[0]["time_s"])
        assert set(rec["channels"]) >= {"x", "y", "psi", "u", "v", "r"}
        stored = read_trial_log(path.read_bytes())
        np.testing.assert_array_equal(stored.t, [r["time_s"] for r in rows])
    finally:
        srv.stop()
