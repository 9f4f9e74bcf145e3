"""Hardening of trial uploads against a real server (issue 11, items 1, 2, 8, 12, 13): what is
validated is what is stored (uploads in two chunks with a pause between them), a long cell or
metadata line gets 422 naming the line (not 500, not stored), physically impossible logs are
refused, a body that stops arriving gets 408 and leaves no temporary file."""
from __future__ import annotations

import json
import socket
import time

import httpx
import numpy as np
import pytest

from servers import running_server
from sim.triallog import TrialLog, read_trial_log, trial_log_to_csv

BOUNDARY = "acvhardeningboundary"
MULTIPART = f"multipart/form-data; boundary={BOUNDARY}"
MAX_META_CHARS = 16384               # the documented cap of all metadata lines (docs/trial-log-format.md)


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("acv-uploads"), viser=False) as s:
        yield s


def make_log(n: int, t0: float = 0.0, meta: dict | None = None) -> bytes:
    """A valid log of ``n`` rows at 10 Hz starting at ``t0`` (different t0: different bytes)."""
    t = t0 + 0.1 * np.arange(n)
    z = np.zeros(n)
    log = TrialLog(t=t, x=15.0 * (t - t0), y=z, psi=0.01 * (t - t0), u=z + 15.0, v=z, r=z + 0.01,
                   rudder=z, pitch_p=z + 0.8, pitch_s=z + 0.8, meta={"manoeuvre": "hardening", **(meta or {})})
    return trial_log_to_csv(log).encode()


def split_rows(data: bytes, n_first: int) -> tuple[bytes, bytes, int]:
    """(the bytes up to and with the first ``n_first`` data rows, the rest, the file line of the
    first row of the rest)."""
    lines = data.split(b"\n")
    header = next(k for k, ln in enumerate(lines) if ln and not ln.startswith(b"#"))
    cut = header + 1 + n_first
    return b"\n".join(lines[:cut]) + b"\n", b"\n".join(lines[cut:]), cut + 1


def spoil_rows(rows: bytes, first_time: float) -> bytes:
    """Rows with u_mps = nan and time going backwards from ``first_time``."""
    out = []
    for k, ln in enumerate(rows.split(b"\n")):
        if not ln:
            continue
        c = ln.split(b",")
        c[0] = f"{first_time - 0.1 * k:.3f}".encode()
        c[4] = b"nan"                  # time_s, x_m, y_m, heading_deg, u_mps, ...
        out.append(b",".join(c))
    return b"\n".join(out) + b"\n"


def head(filename: str = "trial.csv") -> bytes:
    return (f"--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"file\"; filename=\"{filename}\"\r\n"
            "Content-Type: text/csv\r\n\r\n").encode()


TAIL = f"\r\n--{BOUNDARY}--\r\n".encode()


def upload_in_chunks(srv, chunks: list[bytes], pause_s: float = 0.5) -> httpx.Response:
    """POST /api/trials with a body sent in ``chunks`` (chunked transfer), pausing between them."""
    def body():
        for k, c in enumerate(chunks):
            if k:
                time.sleep(pause_s)
            yield c

    return httpx.post(srv.url("/api/trials"), content=body(), timeout=120,
                      headers={**srv.headers(), "Content-Type": MULTIPART})


def upload(srv, name: str, data: bytes) -> httpx.Response:
    return httpx.post(srv.url("/api/trials"), files={"file": (name, data, "text/csv")},
                      headers=srv.headers(), timeout=120)


def stored(srv) -> tuple[list, list]:
    """(the trial list, the names of the files in the trials directory)."""
    trials = httpx.get(srv.url("/api/trials"), headers=srv.headers(), timeout=30).json()
    return trials, sorted(p.name for p in (srv.data_dir / "trials").iterdir())


def stored_rows(srv, trial_id: str) -> tuple[bytes, int]:
    r = httpx.get(srv.url(f"/api/trials/{trial_id}/file"), headers=srv.headers(), timeout=30)
    assert r.status_code == 200
    return r.content, len(read_trial_log(r.content))


def assert_refused(srv, r: httpx.Response, row: int | None, column: str | None, *words: str):
    assert r.status_code == 422, (r.status_code, r.text[:500])
    body = r.json()
    assert (body["row"], body["column"]) == (row, column), body
    if row is not None:
        assert f"line {row}" in body["detail"], body
    for w in words:
        assert w in body["detail"], body


# -- item 1: what is validated is what is stored -------------------------------------------------
def test_a_small_valid_log_is_accepted(srv):
    data = make_log(20, t0=1.0)
    assert len(data) < 4096
    r = upload(srv, "small.csv", data)
    assert r.status_code == 201, r.text
    assert r.json()["rows"] == 20
    assert stored_rows(srv, r.json()["id"]) == (data, 20)


def test_bad_rows_in_a_second_chunk_are_refused_and_nothing_is_stored(srv):
    before = stored(srv)
    data = make_log(631, t0=2.0)
    first, rest, line = split_rows(data, 601)
    bad = spoil_rows(rest, first_time=2.0 + 50.0)
    r = upload_in_chunks(srv, [head("two-chunks-bad.csv") + first, bad + TAIL])
    assert_refused(srv, r, line, "u_mps", "not a finite number")
    assert stored(srv) == before


def test_a_valid_log_in_two_chunks_is_stored_as_validated(srv):
    data = make_log(631, t0=3.0)
    first, rest, _ = split_rows(data, 601)
    r = upload_in_chunks(srv, [head("two-chunks.csv") + first, rest + TAIL])
    assert r.status_code == 201, r.text
    assert r.json()["rows"] == 631
    assert stored_rows(srv, r.json()["id"]) == (data, 631)


def test_a_chunk_that_ends_inside_a_row_is_stored_as_validated(srv):
    data = make_log(300, t0=4.0)
    k = len(data) // 2 + 7                         # not at a line end
    assert data[k - 1:k] != b"\n"
    r = upload_in_chunks(srv, [head("mid-row.csv") + data[:k], data[k:] + TAIL], pause_s=0.3)
    assert r.status_code == 201, r.text
    assert r.json()["rows"] == 300 and r.json()["size_bytes"] == len(data)
    assert stored_rows(srv, r.json()["id"]) == (data, 300)


def test_the_validated_bytes_must_be_the_uploads(tmp_path):
    """In-process: bytes in the temporary file that did not come through the upload (another writer)
    are refused before anything is stored; nothing can be written after validation."""
    import asyncio

    from app.core.store import Store
    from app.identification.trials import TrialStore

    store = Store(tmp_path / "db.sqlite")
    ts = TrialStore(store, tmp_path)
    try:
        data = make_log(20, t0=10.0)
        up = ts.new_upload(10**7)
        up.write(data)
        with open(up.path, "ab") as other:
            other.write(data + data)
        with pytest.raises(RuntimeError, match="bytes"):
            asyncio.run(ts.validate(up, "x.csv"))
        up.discard()
        up = ts.new_upload(10**7)
        up.write(data)
        s = asyncio.run(ts.validate(up, "x.csv"))
        with pytest.raises(RuntimeError, match="finished"):
            up.write(b"0,0,0\n")
        rec = ts.commit(up, "x.csv", s)
        assert ts.file_path(rec).read_bytes() == data and rec["rows"] == 20
    finally:
        ts.close()
        store.close()


# -- item 2: a long cell ----------------------------------------------------------------------------
def test_a_10_mib_cell_gets_422_naming_line_and_column(srv):
    before = stored(srv)
    data = make_log(2000, t0=5.0)
    lines = data.split(b"\n")
    c = lines[-2].split(b",")
    c[4] = b"x" * (10 * 1024 * 1024)
    lines[-2] = b",".join(c)
    r = upload(srv, "long-cell.csv", b"\n".join(lines))
    assert_refused(srv, r, len(lines) - 1, "u_mps", "characters")
    assert len(r.content) < 2000
    assert stored(srv) == before
    assert httpx.get(srv.url("/api/health"), timeout=10).status_code == 200


# -- item 12: metadata has a size cap; a trial's record in the list stays small --------------------
def test_a_5_mb_metadata_line_gets_422_and_is_not_stored(srv):
    before = stored(srv)
    data = b"# note: " + b"y" * (5 * 1000 * 1000) + b"\n" + make_log(20, t0=6.0)
    r = upload(srv, "big-meta.csv", data)
    assert_refused(srv, r, 1, None, "metadata", "1024")
    assert len(r.content) < 2000
    assert stored(srv) == before


def test_metadata_over_the_total_cap_gets_422(srv):
    before = stored(srv)
    meta = {f"k{k}": "z" * 900 for k in range(MAX_META_CHARS // 900 + 2)}
    r = upload(srv, "much-meta.csv", make_log(20, t0=7.0, meta=meta))
    assert r.status_code == 422, r.text
    assert "metadata" in r.json()["detail"] and str(MAX_META_CHARS) in r.json()["detail"]
    assert r.json()["row"] is not None
    assert stored(srv) == before


def test_a_trial_at_the_caps_keeps_its_list_entry_small(srv):
    meta = {f"k{k}": "z" * 900 for k in range(MAX_META_CHARS // 910)}
    data = make_log(20, t0=8.0, meta=meta)
    lines = data.split(b"\n")                 # and 50 unknown columns of 100-character names
    h = next(k for k, ln in enumerate(lines) if ln and not ln.startswith(b"#"))
    lines[h] += b"".join(b",%s" % (b"c%02d" % k + b"_" * 97) for k in range(50))
    lines[h + 1:] = [ln + b",0" * 50 if ln else ln for ln in lines[h + 1:]]
    r = upload(srv, "at-the-caps.csv", b"\n".join(lines))
    assert r.status_code == 201, r.text
    tid = r.json()["id"]
    entry = next(t for t in stored(srv)[0] if t["id"] == tid)
    assert len(entry["meta"]) >= len(meta) and len(entry["warnings"]) == 50
    assert len(json.dumps(entry)) < 32 * 1024, len(json.dumps(entry))


def test_a_trial_stored_before_the_caps_has_a_small_record(tmp_path):
    """In-process: a row stored before the caps (a 5 MB metadata value, 5,000 keys, 10,000
    warnings) is listed within the caps, saying so; its file keeps every byte."""
    from app.core.store import Store
    from app.identification.trials import TrialStore

    store = Store(tmp_path / "db.sqlite")
    ts = TrialStore(store, tmp_path)
    data = make_log(20, t0=9.0)
    up = ts.new_upload(10**7)
    up.write(data)
    meta = {"note": "y" * 5_000_000, **{f"k{k}": "z" * 10 for k in range(5000)}}
    warnings = [f"upload.csv: column 'c{k}' is not part of the trial-log format; ignored" for k in range(10_000)]
    s = {"rows": 20, "duration_s": 1.9, "channels": ["u"], "samples": {"u": 20}, "warnings": warnings, "meta": meta}
    rec = ts.commit(up, "legacy.csv", s)
    try:
        for r in (rec, ts.list()[0], ts.get(rec["id"])):
            assert len(json.dumps(r)) < 32 * 1024, len(json.dumps(r))
            assert r["meta"]["note"].startswith("yyy") and len(r["meta"]) > 10
            assert any("shortened" in w for w in r["warnings"]), r["warnings"][-3:]
        assert ts.file_path(rec).read_bytes() == data
    finally:
        store.close()


# -- item 13: physically impossible logs ------------------------------------------------------------
def _with_column(data: bytes, col: int, values) -> bytes:
    lines = data.split(b"\n")
    h = next(k for k, ln in enumerate(lines) if ln and not ln.startswith(b"#"))
    for i, v in zip(range(h + 1, len(lines)), values):
        if lines[i]:
            c = lines[i].split(b",")
            c[col] = v.encode()
            lines[i] = b",".join(c)
    return b"\n".join(lines)


@pytest.mark.parametrize("what,col,values,at,column,words", [
    ("u 1e308 in every row", 4, ["1e308"] * 20, 0, "u_mps", ["60 m/s"]),
    ("a time span of 1e308 s", 0, [f"{0.1 * k:.1f}" for k in range(19)] + ["1e308"], 19, "time_s",
     ["1e+10 s"]),
    ("steps of 1e-300 s", 0, [f"{k}e-300" for k in range(20)], 1, "time_s", ["time step", "0.0001 s"]),
    ("yaw rate 1e5 deg/s", 6, ["1e5"] * 20, 0, "r_degps", ["120 deg/s"]),
    ("a position 1e12 m", 1, ["1e12"] * 20, 0, "x_m", ["2e+07 m"]),
])
def test_physically_impossible_logs_get_422(srv, what, col, values, at, column, words):
    before = stored(srv)
    data = _with_column(make_log(20, t0=0.0), col, values)
    lines = data.split(b"\n")
    h = next(k for k, ln in enumerate(lines) if ln and not ln.startswith(b"#"))
    r = upload(srv, f"{what}.csv", data)
    assert_refused(srv, r, h + 2 + at, column, *words)
    assert stored(srv) == before


# -- item 8: a body that stops arriving ---------------------------------------------------------------
def _request_head(srv, content_length: int) -> bytes:
    return (f"POST /api/trials HTTP/1.1\r\nHost: 127.0.0.1:{srv.port}\r\n"
            f"Authorization: Bearer {srv.instructor_token}\r\nContent-Type: {MULTIPART}\r\n"
            f"Content-Length: {content_length}\r\n\r\n").encode()


def _read_response(s: socket.socket) -> bytes:
    out = b""
    while True:
        try:
            chunk = s.recv(65536)
        except ConnectionResetError:
            break
        if not chunk:
            break
        out += chunk
    return out


def _temporary_files(srv) -> list[str]:
    return [p.name for p in (srv.data_dir / "trials").iterdir() if p.name.startswith(".upload-")]


def _wait_for(pred, timeout: float = 10.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return False


def test_a_silent_upload_body_gets_408_and_leaves_no_temporary_file(tmp_path):
    env = {"ACV_UPLOAD_TIMEOUT_S": "2"}
    with running_server(tmp_path / "srv", viser=False, env=env) as srv:
        with socket.create_connection(("127.0.0.1", srv.port), timeout=20) as s:
            t0 = time.monotonic()
            s.sendall(_request_head(srv, 1_000_000) + head("silent.csv") + make_log(20)[:1024])
            assert _wait_for(lambda: _temporary_files(srv)), "the upload's temporary file never appeared"
            resp = _read_response(s)           # the client says nothing more
            waited = time.monotonic() - t0
        assert resp.startswith(b"HTTP/1.1 408"), resp[:300]
        assert 1.5 < waited < 15, waited
        assert b"2 s" in resp
        assert _wait_for(lambda: not _temporary_files(srv), 5), _temporary_files(srv)
        assert stored(srv) == ([], [])


def test_a_trickling_upload_body_gets_408_after_the_whole_body_limit(tmp_path):
    """A byte every 0.25 s (never 2 s of silence) for at most 10 s: 408 after the 3 s limit."""
    env = {"ACV_UPLOAD_TIMEOUT_S": "2", "ACV_UPLOAD_MAX_S": "3"}
    with running_server(tmp_path / "srv", viser=False, env=env) as srv:
        data = head("trickle.csv") + make_log(100)
        with socket.create_connection(("127.0.0.1", srv.port), timeout=20) as s:
            t0 = time.monotonic()
            s.sendall(_request_head(srv, len(data) + len(TAIL)) + data[:500])
            resp = b""
            for k in range(500, 540):
                try:
                    s.sendall(data[k:k + 1])
                except (BrokenPipeError, ConnectionResetError):
                    break
                s.settimeout(0.25)
                try:
                    resp = s.recv(65536)
                    break
                except (TimeoutError, socket.timeout):
                    continue
            s.settimeout(20)
            resp += _read_response(s)
            waited = time.monotonic() - t0
        assert resp.startswith(b"HTTP/1.1 408"), resp[:300]
        assert 2.5 < waited < 9, waited
        assert _wait_for(lambda: not _temporary_files(srv), 5), _temporary_files(srv)
        assert stored(srv) == ([], [])
