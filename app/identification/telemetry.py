"""Telemetry streams: a data logger's samples in, stored as a trial as they arrive, the EKF on them
in a worker process, estimates out.

``TelemetryHub(store, trials, models, settings)``: ``open(name, base_model_id, options, columns)``
makes a stream (its trial row and file first), ``add(stream, rows)`` appends checked rows to the
file and hands them to the stream's filter process, ``end(stream, reason)`` closes the file,
completes the trial's row and stops the filter after its last estimate, ``freeze(stream_id)``
stores the current estimate as a model, ``page()`` / ``get()`` the streams with their state.

What lasts is in the store (table ``telemetry_streams``: each stream's record, written at its
start, end and last estimate): once a stream's filter is done its record (last estimate whole,
STORED_HISTORY estimates and STORED_TRACK track points, thinned) is saved and the stream leaves
memory with its process, pipe and threads; ``get()`` and ``page()`` answer ended streams from the
store.  In memory a running stream keeps the latest HISTORY estimates, compact (t, each
coefficient's value and std: no covariance, no theta; the last estimate whole) and TRACK points.

The trial: ``<data_dir>/trials/stream-<trial_id>.csv``, a trial log (docs/trial-log-format.md)
whose header is written at the start and each accepted sample appended (flushed) as it arrives,
so a closed or broken connection leaves a complete trial up to its last sample; its row (id 16
hex digits, ``sha256`` column ``stream-<trial_id>``: the file's stem, the file grows) gets its
rows, duration and channels at the end.  The batch path (jobs, GET /api/trials) reads it as any.

The filter: one ``multiprocessing`` process ('spawn') per stream, ``filter_worker``, running
ident.online.OnlineIdentifier (ident.ekf.TrialFilter with the compiled kernel): rows go to it
through a pipe from a sender thread (never blocking the event loop), estimates come back through
the pipe, unpickled by a reader thread that also makes their JSON text for the clients (the event
loop only files them) -- one a second of stream time at most, and at most one per
``estimate_interval_s`` of wall time (0.5 s; the last one always), so that a stream sent at 100x
real time costs two messages a second, not a hundred.  The filter runs at niceness 10 (below the
server and the physics loop).  Nothing of the filter runs on the event loop or the physics loop.
Bounds: TelemetryLimits (streams, samples per stream, rows per message, message size and rate,
estimate interval).

Which manoeuvre next: one advisor process for all streams (``advice_worker``, niceness 15)
runs ident.online_advice.stream_advice on a stream's trial so far with its current estimate, at
most every ADVICE_EVERY_S of wall time per stream and once more at its end, one stream at a time
(a request is sent only when the advisor is idle, so the event loop never waits).  It reads the
last ADVICE_WINDOW_S (30 min) of stream time of the trial, at most ADVICE_MAX_ROWS rows, from the
end of the file (``advice_window``): its memory does not grow with the stream (the whole trial
of 131,000 samples took it to 807 MB).

A training session as the source (``open_session``): the session's recording rows (10 Hz,
app.training.recordings, sampled from the frames the clients get: nothing added to the physics
loop) are handed over by the recordings' writer thread at each flush (``Recordings.tap``) and go
the same way as a logger's samples (parse_sample, the trial file, the filter).

A crash leaves a stream's trial row open (``stream_state`` "open" in its meta): ``close_unfinished``
at the next start completes it from the file (its complete lines), as the recordings do.
"""
from __future__ import annotations

import asyncio
import json
import logging
import math
import multiprocessing as mp
import os
import queue
import secrets
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

log = logging.getLogger("acv.telemetry")

ESTIMATE_EVERY_S = 1.0           # stream time between estimates (at most; see estimate_interval_s)
ADVICE_EVERY_S = 5.0             # wall time between two advices of one stream
ADVICE_MIN_SAMPLES = 50          # no advice on fewer samples
ADVICE_WINDOW_S = 1800.0         # the advisor reads the last 30 min of stream time of a trial ...
ADVICE_MAX_ROWS = 18_000         # ... and at most this many rows of it (30 min at 10 Hz): its memory bound
HISTORY = 900                    # estimates kept per stream for the live view (the latest; compact)
TRACK = 3000                     # track points kept per stream (decimated to one a second)
STORED_HISTORY = 300             # estimates kept in an ended stream's stored record (evenly thinned)
STORED_TRACK = 1000              # track points kept in it (evenly thinned)


@dataclass
class TelemetryLimits:
    max_streams: int = 4                 # running at once (one instructor token)
    max_samples: int = 360_000           # per stream: 10 h at 10 Hz
    max_rows_per_message: int = 1000
    max_message_bytes: int = 64 * 1024     # the server's WebSocket frame cap (app/__main__.py ws_max_size)
    max_messages_per_s: float = 50.0     # sustained; bursts of twice that
    auth_timeout_s: float = 10.0
    estimate_interval_s: float = 0.5     # wall time between two estimates sent (the last one always is):
                                         # a stream sent at 100x real time costs 2 messages a second, not 100


def check_rows(rows_in: list, columns: tuple, last: float | None, room: int):
    """Each row checked (ident.online.parse_sample) and the good ones as trial-file lines.
    Returns (good rows, their lines, refusals [(index, detail, time_s, field)], full: the
    samples' limit was reached in this message)."""
    from ident.online import SampleError, parse_sample
    good, errs, full = [], [], False
    for i, r in enumerate(rows_in):
        if len(good) >= room:
            full = True
            break
        try:
            row = parse_sample({k: v for k, v in r.items() if k != "type"} if isinstance(r, dict) else r,
                               columns, last)
        except SampleError as e:
            t = r.get("time_s") if isinstance(r, dict) else None
            try:
                t = float(t) if isinstance(t, (int, float)) and not isinstance(t, bool) else None
            except OverflowError:
                t = None
            errs.append((i, f"sample refused: {e}", t if t is not None and math.isfinite(t) else None, e.field))
            continue
        good.append(row)
        last = row["time_s"]
    lines = "".join(",".join("" if r[c] is None else repr(r[c]) for c in columns) + "\n" for r in good)
    return good, lines, errs, full


def filter_worker(conn, model_dict: dict, options: dict, columns: list, name: str,
                  interval_s: float = 0.0, max_samples: int = 10**9) -> None:
    """The stream's process: the samples as they came in (("rows", rows)), checked here (about
    20-100 us a row: not on the server's event loop), ("accepted", lines, n, first_t, last_t,
    track points) and ("refused", [(index, detail, time_s, field)]) back -- the server writes
    the lines to the trial file -- then the filter on the good ones, estimates out; ("end",) ->
    ("flushed",) (every accepted row has been said), the last estimate, ("done",).  An estimate
    is due every ESTIMATE_EVERY_S of stream time and sent at most every ``interval_s`` of wall
    time: one that is due waits for the interval (and goes with the next rows, or when no rows
    come in it).  A filter that cannot start: said once, the samples are still checked."""
    try:
        os.nice(10)                       # below the server and the physics loop: a stream sent at 100x
    except OSError:                       # real time takes a core, the training sessions come first
        pass
    from sim.modelfile import model_from_dict
    from ident.online import OnlineIdentifier
    columns = tuple(columns)
    try:
        oi = OnlineIdentifier(model_from_dict(model_dict), options, columns, name=name)
    except Exception as e:  # noqa: BLE001 - said to the client, the stream goes on without a filter
        oi = None
        conn.send(("error", f"the filter cannot start: {e}"))
        conn.send(("estimate", {"t_s": None, "samples": 0, "coefficients": {}, "innovation": {},
                                "error": str(e)}))
    else:
        conn.send(("estimate", oi.estimate()))
    last, sent_at, due = None, time.monotonic(), False
    n, t_last, t_track = 0, None, None

    def send_due():
        nonlocal sent_at, due
        conn.send(("estimate", oi.estimate()))
        sent_at, due = time.monotonic(), False

    while True:
        try:
            if due and not conn.poll(max(0.0, sent_at + interval_s - time.monotonic())):
                send_due()                       # nothing came in the interval: the due one goes now
                continue
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg[0] == "rows":
            good, lines, errs, full = check_rows(msg[1], columns, t_last, max_samples - n)
            if errs:
                conn.send(("refused", errs))
            if full:
                conn.send(("full", max_samples))
            if not good:
                continue
            track = []
            if "x_m" in columns:
                for r in good:
                    if r["x_m"] is not None and (t_track is None or r["time_s"] - t_track >= 1.0):
                        t_track = r["time_s"]
                        track.append((r["time_s"], r["x_m"], r["y_m"]))
            n += len(good)
            t_last = good[-1]["time_s"]
            conn.send(("accepted", lines, len(good), good[0]["time_s"], t_last, track))
            if oi is None:
                continue
            had_error = oi.error
            for row in good:
                oi.add(row)
                if oi.t is not None and (last is None or oi.t - last >= ESTIMATE_EVERY_S):
                    last, due = oi.t, True
                    if time.monotonic() - sent_at >= interval_s:
                        send_due()
            if oi.error and not had_error:
                conn.send(("error", oi.error))
        elif msg[0] == "end":
            conn.send(("flushed",))
            if oi is not None:
                oi.finish()
                conn.send(("estimate", oi.estimate()))
            conn.send(("done",))
            return


def advice_worker(conn) -> None:
    """The advisor process: ("advise", stream_id, model_dict, theta, free, prior_std, meas_std,
    path) in, ("advice", stream_id, result) out, until ("stop",) or the pipe closes."""
    try:
        os.nice(15)                       # below the filters (10), the server and the physics loop
    except OSError:
        pass
    from sim.modelfile import model_from_dict
    from ident.online_advice import stream_advice
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg[0] != "advise":
            return
        _, sid, model_dict, theta, free, prior, meas, path = msg
        try:
            out = stream_advice(model_from_dict(model_dict), theta, free, prior, meas,
                                advice_window(Path(path), ADVICE_WINDOW_S, ADVICE_MAX_ROWS))
        except Exception as e:  # noqa: BLE001 - said on the page; the stream goes on
            out = {"error": f"{type(e).__name__}: {e}"}
        try:
            conn.send(("advice", sid, out))
        except (OSError, BrokenPipeError):
            return


def advice_window(path: Path, window_s: float, max_rows: int) -> bytes:
    """A trial file's header lines and its last complete rows, at most ``max_rows`` of them and
    at most ``window_s`` of stream time: what the advisor reads.  Read from the end in blocks, so
    that neither the bytes read nor the advice's memory grows with the stream (a stream may reach
    360,000 samples: the advice on 131,000 took 807 MB)."""
    head = []
    with open(path, "rb") as f:
        while True:                              # the metadata lines and the column names
            line = f.readline()
            if not line.endswith(b"\n"):
                return b"".join(head)          # no complete row yet
            head.append(line)
            if not line.startswith(b"#"):
                break
        start = f.tell()
        end = f.seek(0, os.SEEK_END)
        block, pos, tail = 64 * 1024, end, b""
        while pos > start and tail.count(b"\n") <= max_rows + 1:
            step = min(block, pos - start)
            pos -= step
            f.seek(pos)
            tail = f.read(step) + tail
    k = tail.rfind(b"\n")
    tail = tail[:k + 1] if k >= 0 else b""      # a line being written is left out
    lines = tail.split(b"\n")[:-1]
    if pos > start:
        lines = lines[1:]                        # the first may be cut by the block's start
    lines = lines[-max_rows:] if max_rows > 0 else []
    if lines:
        try:
            t_end = float(lines[-1].split(b",", 1)[0])
            k = 0
            while k < len(lines) - 1 and float(lines[k].split(b",", 1)[0]) < t_end - window_s:
                k += 1
            lines = lines[k:]
        except ValueError:
            pass                                 # the trial reader says what is wrong
    return b"".join(head) + b"".join(ln + b"\n" for ln in lines)


def _thin(items: list, n: int) -> list:
    """At most ``n`` of ``items``, evenly spread, the last one kept."""
    if len(items) <= n:
        return list(items)
    step = len(items) / n
    return [items[min(len(items) - 1, int(round((k + 1) * step)) - 1)] for k in range(n)]


def compact(est: dict) -> dict:
    """A history entry: stream time and each coefficient's [value, std] (no covariance, no theta)."""
    return {"t_s": est["t_s"], "coefficients": {n: [c["value"], c["std"]] for n, c in est["coefficients"].items()}}


# the recordings' rows (app.training.recorder.COLUMNS, SI) as trial-log columns
SESSION_COLUMNS = ("time_s", "x_m", "y_m", "heading_deg", "u_mps", "v_mps", "r_degps", "rudder_deg",
                   "pitch_port", "pitch_stbd", "bow_thruster", "wind_speed_mps", "wind_from_deg")


def session_row(r) -> dict:
    """A recording row (t, x, y, psi, u, v, r, rudder, pitch_p, pitch_s, bow, wind_speed,
    wind_from; SI, heading continuous) as a stream sample (degrees; heading and wind direction
    in [0, 360): the filter unwraps the heading)."""
    deg = 180.0 / math.pi
    return {"time_s": float(r[0]), "x_m": float(r[1]), "y_m": float(r[2]), "heading_deg": (r[3] * deg) % 360.0,
            "u_mps": float(r[4]), "v_mps": float(r[5]), "r_degps": r[6] * deg, "rudder_deg": r[7] * deg,
            "pitch_port": float(r[8]), "pitch_stbd": float(r[9]), "bow_thruster": float(r[10]),
            "wind_speed_mps": float(r[11]), "wind_from_deg": (r[12] * deg) % 360.0}


@dataclass
class Stream:
    id: str
    trial_id: str
    name: str
    base_model_id: str
    options: dict
    columns: tuple
    path: Path
    created_at: float = field(default_factory=time.time)
    state: str = "running"               # running, ended, broken
    samples: int = 0
    last_t: float | None = None
    first_t: float | None = None
    estimate: dict | None = None
    history: list = field(default_factory=list)
    track: list = field(default_factory=list)
    errors: list = field(default_factory=list)
    filter_error: str | None = None
    frozen: list = field(default_factory=list)
    listeners: list = field(default_factory=list)
    ended_at: float | None = None
    source: str = "websocket"            # or "session <id>"
    session_id: str | None = None
    model_dict: dict | None = None       # the base model (the advisor flies the estimate on it)
    advice: dict | None = None           # {"summary", "best", "t_s", "samples"} or {"error"}
    advice_due: float | None = 0.0       # monotonic time of the next advice (None: not now)
    settled: bool = False                # ended, its last estimate and last advice in: nothing more will change
    ending: bool = False                 # end() asked: no more samples; the trial closes when flushed
    end_state: str | None = None
    closed: threading.Event = field(default_factory=threading.Event)   # the trial is complete

    def public(self, full: bool = False, since: float | None = None) -> dict:
        """The stream as the API answers it; ``full``: with its history and track (those after
        stream time ``since`` only, when given: what a poller has not had yet)."""
        d = {"stream_id": self.id, "trial_id": self.trial_id, "name": self.name, "state": self.state,
             "base_model_id": self.base_model_id, "samples": self.samples, "t_s": self.last_t,
             "created_at": self.created_at, "ended_at": self.ended_at, "frozen": list(self.frozen),
             "filter_error": self.filter_error, "source": self.source, "session_id": self.session_id,
             "advice": self.advice, "settled": self.settled}
        if self.estimate:
            d["estimate"] = {k: self.estimate[k] for k in ("t_s", "samples", "coefficients", "innovation")}
        if full:
            d["history"] = [h for h in self.history if since is None or h["t_s"] > since]
            d["track"] = [p for p in self.track if since is None or p[0] > since]
            d["options"] = self.options
            d["errors"] = self.errors[-20:]
        return d

    def record(self) -> dict:
        """What the store keeps of a stream (telemetry_streams.record_json): its public fields,
        the last estimate whole (theta, covariance: freeze and identify need them), a thinned
        history and track, and its options."""
        d = self.public()
        d.pop("estimate", None)
        est = self.estimate
        if est and est.get("t_s") is not None:
            d["estimate"] = {k: est.get(k) for k in ("t_s", "samples", "coefficients", "innovation", "theta",
                                                     "free", "cov", "error")}
        d.update(history=_thin(self.history, STORED_HISTORY), track=_thin(self.track, STORED_TRACK),
                 options=self.options, errors=self.errors[-20:], columns=list(self.columns),
                 first_t=self.first_t, path=str(self.path))
        return d

    @classmethod
    def from_record(cls, d: dict) -> "Stream":
        return cls(id=d["stream_id"], trial_id=d["trial_id"], name=d["name"], base_model_id=d["base_model_id"],
                   options=d.get("options") or {}, columns=tuple(d.get("columns") or ()), path=Path(d["path"]),
                   created_at=d["created_at"], state=d["state"], samples=d["samples"], last_t=d["t_s"],
                   first_t=d.get("first_t"), estimate=d.get("estimate"), history=d.get("history") or [],
                   track=d.get("track") or [], errors=d.get("errors") or [], filter_error=d.get("filter_error"),
                   frozen=d.get("frozen") or [], ended_at=d.get("ended_at"), source=d.get("source") or "websocket",
                   session_id=d.get("session_id"), advice=d.get("advice"), advice_due=None,
                   settled=bool(d.get("settled", d.get("state") != "running")))


class TelemetryHub:
    def __init__(self, store, trials, models, limits: TelemetryLimits | None = None):
        self.store, self.trials, self.models = store, trials, models
        self.limits = limits or TelemetryLimits()
        self.streams: dict[str, Stream] = {}
        self._procs: dict[str, tuple] = {}
        self._lock = threading.Lock()
        self._advisor = None             # (process, connection), started with the first stream
        self._advising: str | None = None
        self._final_advice: list = []    # advice requests of ended streams (gone from memory), in order
        self._closed = False
        self._gone = False               # shut down: the store may be closed
        self.recordings = None           # app.training.recordings.Recordings: sessions as sources

    # -- what lasts: the store's telemetry_streams ------------------------------------------------
    def _save(self, st: Stream, insert: bool = False) -> None:
        rec, pub = json.dumps(st.record()), json.dumps(st.public())
        with self.store.transaction() as db:
            if insert:
                db.execute("INSERT INTO telemetry_streams (id, trial_id, created_at, state, public_json, record_json) "
                           "VALUES (?,?,?,?,?,?)", (st.id, st.trial_id, st.created_at, st.state, pub, rec))
            else:
                db.execute("UPDATE telemetry_streams SET state = ?, public_json = ?, record_json = ? WHERE id = ?",
                           (st.state, pub, rec, st.id))

    def get(self, stream_id: str) -> Stream | None:
        """A stream: the running ones (and those ending) from memory, the others from the store."""
        st = self.streams.get(stream_id)
        if st is not None:
            return st
        r = self.store.one("SELECT record_json FROM telemetry_streams WHERE id = ?", (stream_id,))
        return Stream.from_record(json.loads(r["record_json"])) if r else None

    def count(self) -> int:
        return int(self.store.one("SELECT COUNT(*) AS n FROM telemetry_streams")["n"])

    def page(self, limit: int, offset: int) -> list[dict]:
        """Newest first: the streams' public fields (live ones from memory)."""
        out = []
        for r in self.store.query("SELECT id, public_json FROM telemetry_streams ORDER BY created_at DESC, id "
                                  "LIMIT ? OFFSET ?", (limit, offset)):
            st = self.streams.get(r["id"])
            out.append(st.public() if st is not None else json.loads(r["public_json"]))
        return out

    def running(self) -> int:
        return sum(s.state == "running" for s in self.streams.values())

    # -- a stream's life --------------------------------------------------------------------
    def open(self, name: str, base_model_id: str, options: dict, columns: tuple, model_dict: dict,
             source: str = "websocket") -> Stream:
        sid = "s-" + secrets.token_hex(6)
        tid = secrets.token_hex(8)
        path = self.trials.dir / f"stream-{tid}.csv"
        with open(path, "x", encoding="utf-8") as f:
            f.write("# format: acv-trial-log 1\n")
            f.write(f"# source: telemetry stream {sid} ({source})\n")
            f.write(f"# name: {name}\n")
            f.write(f"# base_model: {base_model_id}\n")
            f.write(",".join(columns) + "\n")
        with self.store.transaction() as db:
            db.execute("INSERT INTO trials (id, sha256, filename, size_bytes, rows, duration_s, channels_json, "
                       "samples_json, warnings_json, meta_json, created_at) VALUES (?,?,?,?,?,?,?,?,?,?,?)",
                       (tid, f"stream-{tid}", f"{name}.csv", path.stat().st_size, 0, 0.0, json.dumps([]),
                        json.dumps({}), json.dumps([]), json.dumps(self._meta(sid, source, "open")), time.time()))
        st = Stream(id=sid, trial_id=tid, name=name, base_model_id=base_model_id, options=options,
                    columns=tuple(columns), path=path, source=source, model_dict=model_dict)
        st._file = open(path, "a", encoding="utf-8")
        self._save(st, insert=True)
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=filter_worker, daemon=True,
                           args=(child, model_dict, options, list(columns), name, self.limits.estimate_interval_s,
                                 self.limits.max_samples))
        proc.start()
        child.close()
        q: queue.Queue = queue.Queue()
        loop = asyncio.get_running_loop()
        sender = threading.Thread(target=self._sender, args=(parent, q), daemon=True, name=f"telemetry-{sid}")
        reader = threading.Thread(target=self._reader, args=(st, parent, proc, loop), daemon=True,
                                  name=f"telemetry-{sid}-in")
        self._procs[sid] = (proc, parent, q, sender)
        self.streams[sid] = st
        sender.start()
        reader.start()
        self._start_advisor(loop)
        return st

    @staticmethod
    def _meta(sid: str, source: str, state: str) -> dict:
        return {"source": f"telemetry stream {sid} ({source})", "stream_state": state}

    @staticmethod
    def _sender(conn, q) -> None:
        while True:
            msg = q.get()
            try:
                conn.send(msg)
            except (OSError, EOFError, BrokenPipeError):
                return
            if msg[0] == "end":
                return

    def add(self, st: Stream, rows: list) -> None:
        """Samples as they came (dicts of trial-log columns, unchecked) to the stream's process,
        which checks them: the accepted ones come back as the trial file's lines (``_filed``),
        the refused ones as errors naming them (to the stream's listeners and ``errors``)."""
        if st.ending or st.id not in self._procs:
            return
        self._procs[st.id][2].put(("rows", rows))

    def end(self, st: Stream, state: str = "ended") -> None:
        """No more samples; the process says when every accepted one is in the trial file
        (``flushed``), then the trial is closed (fsynced; its row completed: ``_close``) and the
        filter gives its last estimate.  ``st.closed`` is set once the trial is complete."""
        if st.state != "running" or st.ending:
            return
        st.ending, st.end_state = True, state
        if st.session_id is not None and self.recordings is not None:
            self.recordings.untap(st.session_id, st.id)
        if st.id in self._procs:
            self._procs[st.id][2].put(("end",))
        else:
            self._close(st)

    def _close(self, st: Stream) -> None:
        if st.state != "running":
            return
        st.state, st.ended_at = st.end_state or "broken", time.time()
        try:
            st._file.flush()
            os.fsync(st._file.fileno())
        finally:
            st._file.close()
        channels = [c for c in ("x", "y", "psi", "u", "v", "r")
                    if any(k in st.columns for k, ch in (("x_m", "x"), ("y_m", "y"), ("heading_deg", "psi"),
                                                          ("u_mps", "u"), ("v_mps", "v"), ("r_degps", "r"))
                           if ch == c)]
        with self.store.transaction() as db:
            db.execute("UPDATE trials SET rows = ?, duration_s = ?, size_bytes = ?, channels_json = ?, "
                       "meta_json = ? WHERE id = ?",
                       (st.samples, (st.last_t - st.first_t) if st.samples else 0.0, st.path.stat().st_size,
                        json.dumps(channels), json.dumps(self._meta(st.id, st.source, st.state)), st.trial_id))
        self._save(st)
        st.closed.set()

    def _reader(self, st: Stream, conn, proc, loop) -> None:
        """The stream's thread reading its process's pipe: the messages are unpickled and the
        estimates' JSON text for the clients made here, off the event loop, which only files
        them (``_filed``; directly, under the lock, while the hub shuts down)."""
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                msg = ("done",)                  # the process died: the stream ends without it
            if msg[0] == "estimate":
                est = msg[1]
                text = json.dumps({"type": "estimate", **{k: est[k] for k in ("t_s", "coefficients", "innovation")}})
                msg = ("estimate", est, compact(est) if est.get("t_s") is not None else None, text)
            elif msg[0] == "done":
                proc.join(timeout=10.0)
                if proc.is_alive():
                    proc.terminate()
                    proc.join(timeout=2.0)
                conn.close()
            if self._closed:
                with self._lock:
                    self._filed(st, msg, sync=True)
            else:
                try:
                    loop.call_soon_threadsafe(self._filed, st, msg)
                except RuntimeError:             # the loop has closed
                    with self._lock:
                        self._filed(st, msg, sync=True)
            if msg[0] == "done":
                return

    def _filed(self, st: Stream, msg, sync: bool = False) -> None:
        """A message of a stream's process (made by _reader), on the event loop."""
        if (self._closed and not sync) or self._gone:
            return                               # shutdown: the readers file directly; after it, nothing
        kind = msg[0]
        if kind == "accepted":
            _, lines, n, t0, t1, track = msg
            if st._file.closed:
                return
            st._file.write(lines)
            st._file.flush()
            if st.first_t is None:
                st.first_t = t0
            st.samples += n
            st.last_t = t1
            if track:
                st.track.extend(track)
                del st.track[:-TRACK]
        elif kind == "refused":
            for i, detail, t, fld in msg[1]:
                st.errors.append(f"{detail} (index {i}, time_s {t})")
                self._tell(st, {"type": "error", "detail": detail, "index": i, "time_s": t, "field": fld})
            del st.errors[:-100]
        elif kind == "full":
            text = f"the stream has its {msg[1]} samples (the limit); end it and start another"
            if not st.errors or st.errors[-1] != text:
                st.errors.append(text)
            self._tell(st, {"type": "error", "detail": text})
            if st.session_id is not None:
                self.end(st, "ended")
        elif kind == "flushed":
            self._close(st)
        elif kind == "estimate":
            st.estimate = msg[1]
            if msg[2] is not None:
                st.history.append(msg[2])
                del st.history[:-HISTORY]
            self._tell(st, msg[3])
        elif kind == "error":
            st.filter_error = msg[1]
            self._tell(st, {"type": "error", "detail": f"the filter stopped: {msg[1]}"})
        elif kind == "done":
            self._procs.pop(st.id, None)
            if st.state == "running":            # the process died under a running stream
                st.filter_error = st.filter_error or "the filter process ended"
                st.end_state = st.end_state or "broken"
                self._close(st)
            self._evict(st)
        if not sync:
            self._advise_next()

    def _evict(self, st: Stream) -> None:
        """The filter is done: the stream's record goes to the store, the stream leaves memory
        (after its listeners have had the last estimate: they hold it), and one last advice on
        the whole trial is queued."""
        est = st.estimate
        st.settled = True
        if (est and est.get("t_s") is not None and not est.get("error") and st.samples >= ADVICE_MIN_SAMPLES
                and st.model_dict is not None and self._advisor is not None):
            prior = {n: c["prior_std"] for n, c in est["coefficients"].items()}
            self._final_advice.append(("advise", st.id, st.model_dict, est["theta"], est["free"], prior,
                                       st.options.get("meas_std") or {}, str(st.path)))
            st.settled = False                   # until its last advice is in
        st.model_dict = None
        self._save(st)
        self.streams.pop(st.id, None)

    # -- which manoeuvre next (the advisor process) --------------------------------------------
    def _start_advisor(self, loop) -> None:
        if self._advisor is not None:
            return
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=advice_worker, args=(child,), daemon=True, name="acv-telemetry-advice")
        proc.start()
        child.close()
        self._advisor = (proc, parent)
        loop.add_reader(parent.fileno(), self._advice_readable, parent, loop)

    def _advise_next(self) -> None:
        """Ask the advisor about the stream whose advice is most overdue, if it is idle (an
        ended stream's last advice first)."""
        if self._advisor is None or self._advising is not None:
            return
        if self._final_advice:
            req = self._final_advice.pop(0)
            try:
                self._advisor[1].send(req)
            except (OSError, BrokenPipeError):
                return
            self._advising = req[1]
            return
        now = time.monotonic()
        due = [s for s in self.streams.values()
               if s.advice_due is not None and s.advice_due <= now and s.estimate and s.estimate.get("t_s") is not None
               and s.samples >= ADVICE_MIN_SAMPLES and not s.estimate.get("error")]
        if not due:
            return
        st = min(due, key=lambda s: s.advice_due)
        est = st.estimate
        prior = {n: c["prior_std"] for n, c in est["coefficients"].items()}
        try:
            self._advisor[1].send(("advise", st.id, st.model_dict, est["theta"], est["free"], prior,
                                   st.options.get("meas_std") or {}, str(st.path)))
        except (OSError, BrokenPipeError):
            return
        self._advising = st.id
        st.advice_due = None

    def _advice_readable(self, conn, loop) -> None:
        if self._gone:
            loop.remove_reader(conn.fileno())
            return
        try:
            _, sid, out = conn.recv()
        except (EOFError, OSError, ValueError):
            loop.remove_reader(conn.fileno())
            self._advisor = None
            return
        self._advising = None
        st = self.streams.get(sid)
        if st is not None:
            st.advice = out
            if st.advice_due is None and st.state == "running":
                st.advice_due = time.monotonic() + ADVICE_EVERY_S
        else:                                    # an ended stream's last advice: into its record
            gone = self.get(sid)
            if gone is not None:
                gone.advice, gone.settled = out, True
                self._save(gone)
        self._advise_next()

    # -- a training session as the source -----------------------------------------------------
    def open_session(self, session_id: str, name: str, base_model_id: str, options: dict, model_dict: dict) -> Stream:
        """A stream fed by a training session's recording rows (see the module's docstring)."""
        rec = self.recordings
        if rec is None or not rec.enabled:
            raise RuntimeError("the recordings are off (setting track_s = 0): a session cannot be streamed")
        if any(s.session_id == session_id and s.state == "running" for s in self.streams.values()):
            raise RuntimeError(f"session {session_id} is already streamed into an identification")
        st = self.open(name, base_model_id, options, SESSION_COLUMNS, model_dict, source=f"session {session_id}")
        st.session_id = session_id
        loop = asyncio.get_running_loop()

        def rows_in(rows):                   # the recordings' writer thread; None: the session ended
            loop.call_soon_threadsafe(self._session_rows, st, rows)

        rec.tap(session_id, st.id, rows_in)
        return st

    def _session_rows(self, st: Stream, rows) -> None:
        if st.state != "running":
            return
        if rows is None:
            self.end(st, "ended")
            return
        self.add(st, [session_row(r) for r in rows])      # checked by the stream's process

    # -- after a crash ------------------------------------------------------------------------
    def close_unfinished(self) -> int:
        """At start: the trial rows of streams a crash left open get their rows, duration and
        channels from their file (up to its last complete line; a partial line is cut off)."""
        from sim.triallog import TrialLogError, read_trial_log
        from ident.online_advice import complete_lines
        from .trials import summary
        n = 0
        for r in self.store.query("SELECT id, sha256, meta_json, rows FROM trials WHERE sha256 LIKE 'stream-%'"):
            try:
                meta = json.loads(r["meta_json"] or "{}")
            except ValueError:
                meta = {}
            if meta.get("stream_state", "open" if r["rows"] == 0 else "ended") != "open":
                continue
            path = self.trials.dir / f"{r['sha256']}.csv"
            rows, duration, channels, samples = 0, 0.0, [], {}
            if path.exists():
                data = path.read_bytes()
                good = complete_lines(data)
                if len(good) != len(data):
                    with open(path, "r+b") as f:
                        f.truncate(len(good))
                try:
                    s = summary(read_trial_log(good, name=path.name))
                    rows, duration, channels, samples = s["rows"], s["duration_s"], s["channels"], s["samples"]
                except TrialLogError:
                    pass                          # no sample yet (a header only)
            meta = {**meta, "stream_state": "broken", "closed": "the server stopped during the stream"}
            with self.store.transaction() as db:
                db.execute("UPDATE trials SET rows = ?, duration_s = ?, size_bytes = ?, channels_json = ?, "
                           "samples_json = ?, meta_json = ? WHERE id = ?",
                           (rows, duration, path.stat().st_size if path.exists() else 0, json.dumps(channels),
                            json.dumps(samples), json.dumps(meta), r["id"]))
            log.warning("telemetry trial %s left open by a crash: completed from its file (%d rows)", r["id"], rows)
            n += 1
        for r in self.store.query("SELECT id, trial_id, record_json FROM telemetry_streams WHERE state = 'running'"):
            rec = json.loads(r["record_json"])
            t = self.store.one("SELECT rows FROM trials WHERE id = ?", (r["trial_id"],))
            rec.update(state="broken", samples=t["rows"] if t else rec.get("samples", 0),
                       filter_error=rec.get("filter_error") or "the server stopped during the stream")
            pub = {k: rec.get(k) for k in ("stream_id", "trial_id", "name", "state", "base_model_id", "samples",
                                           "t_s", "created_at", "ended_at", "frozen", "filter_error", "source",
                                           "session_id", "advice", "settled")}
            pub["settled"] = True
            if rec.get("estimate"):
                pub["estimate"] = {k: rec["estimate"].get(k) for k in ("t_s", "samples", "coefficients", "innovation")}
            with self.store.transaction() as db:
                db.execute("UPDATE telemetry_streams SET state = 'broken', public_json = ?, record_json = ? "
                           "WHERE id = ?", (json.dumps(pub), json.dumps(rec), r["id"]))
        return n

    def _tell(self, st: Stream, msg: dict) -> None:
        for q in list(st.listeners):
            try:
                q.put_nowait(msg)
            except asyncio.QueueFull:
                pass

    def shutdown(self) -> None:
        """Running streams end "broken": their processes' last accepted rows are filed (by their
        reader threads, directly: the event loop is here) and their trials closed, within 5 s."""
        with self._lock:
            self._closed = True
        running = [st for st in self.streams.values() if st.state == "running"]
        for st in running:
            try:
                self.end(st, "broken")
            except Exception:  # noqa: BLE001
                log.exception("stream %s not closed cleanly", st.id)
        t_end = time.monotonic() + 5.0
        for st in running:
            st.closed.wait(max(0.0, t_end - time.monotonic()))
            with self._lock:
                if st.state == "running":
                    try:
                        self._close(st)
                    except Exception:  # noqa: BLE001
                        log.exception("stream %s not closed cleanly", st.id)
        for proc, conn, q, _ in list(self._procs.values()):
            proc.join(timeout=2.0)
            if proc.is_alive():
                proc.terminate()
        with self._lock:
            self._gone = True
        if self._advisor is not None:
            proc, conn = self._advisor
            try:
                conn.send(("stop",))
            except (OSError, BrokenPipeError):
                pass
            proc.join(timeout=2.0)
            if proc.is_alive():
                proc.terminate()

    # -- freeze -------------------------------------------------------------------------------
    def freeze(self, st: Stream, base_model) -> str:
        """Store the current estimate as a model (its covariance and the stream and time in the
        provenance): a training session can fly it at once (GET /api/models lists it)."""
        from sim.modelfile import save_model
        est = st.estimate
        if not est or est.get("t_s") is None:
            raise ValueError("no estimate yet: the filter has not had a sample")
        mid = "m-" + secrets.token_hex(6)
        d = self.models.dir / mid
        tmp = self.models.dir / f".tmp-{mid}"
        tmp.mkdir(parents=True)
        model = base_model.with_coefficients(est["theta"], name=f"{st.name} at t={est['t_s']:.1f} s")
        prov = {"method": "online EKF (telemetry stream)", "stream_id": st.id, "trial_id": st.trial_id,
                "t_s": est["t_s"], "samples": est["samples"], "frozen_at": time.time(),
                "base_model_id": st.base_model_id, "free": est["free"], "covariance": est["cov"],
                "coefficients": est["coefficients"]}
        save_model(model, tmp / "model.json", prov)
        os.replace(tmp, d)
        summary = {"method": "online", "free": est["free"], "stream_id": st.id, "t_s": est["t_s"]}
        with self.store.transaction() as db:
            self.models.insert(db, mid, model.name, None, "online", [st.trial_id], summary)
        st.frozen.append({"model_id": mid, "t_s": est["t_s"]})
        if st.id not in self.streams:            # an ended stream: its record says so
            self._save(st)
        return mid
