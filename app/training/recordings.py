"""Every session recorded from start to end into the SQLite store, as it happens.

A recording holds the session's state at the trial-log rate (one row per ``RECORD_DT_S`` of
session time: position, heading, velocities, actuator positions, true wind; sampled by
``app.training.recorder.TrackSampler`` from the same frames the WebSocket clients get), every
command and every instructor action with its session time, and the score events.  Rows and
events wait in memory for at most ``flush_s`` (0.5 s): a writer thread commits them to the store
in one transaction, so a crash (SIGKILL) loses at most the last ``flush_s`` plus the frame in
flight, and the server's memory per session is bounded by what arrives in ``flush_s``.

Tables (migration "recordings", app/core/store.py): ``recordings`` (one row per recording: its
session, name, exercise, model, wall-clock start and end, session-time span, rows, bytes, score),
``recording_chunks`` (the rows written in one flush: one BLOB of ``CHUNK_DTYPE`` records) and
``recording_events`` (kind, session time, wall time, JSON payload).

A recording outlives its session: deleting or ending a session closes its recording (``ended_at``
and ``end_reason``); only ``delete`` (DELETE /api/recordings/{id}, instructor, asked for on the
pages) removes one.  A server start closes the recordings a crash left open ("the server
stopped"); the restored sessions, which restart from their start state, get new recordings.

Bounds: a recording stops taking rows after ``max_s`` seconds of session time (setting
``track_s``), and every recording stops taking rows and events once all of them hold
``max_bytes`` (setting ``recordings_max_mb``); either is written into the recording
(``truncated``) and logged, never silently.  Commands are coalesced to at most one event per
``COMMAND_DT_S`` per session (the last values, with the count merged), so a flooding client
cannot fill the disk.
"""
from __future__ import annotations

import json
import logging
import threading
import time
import uuid
from dataclasses import dataclass, field

import numpy as np

from sim.triallog import TrialLog

from ..core.store import Store
from .recorder import COLUMNS, TrackSampler

log = logging.getLogger("acv.recordings")

FLUSH_S = 0.5
COMMAND_DT_S = 0.1
CHUNK_DTYPE = np.dtype([("t", "<f8")] + [(c, "<f4") for c in COLUMNS[1:]])
UNSTARTED_KEEP_S = 10.0       # rows of a session nobody started a recording for are dropped after this


@dataclass
class _Live:
    """A session's recording while it runs: what waits for the next flush."""
    recording_id: str | None
    sampler: TrackSampler
    rows: list = field(default_factory=list)           # tuples of COLUMNS
    events: list = field(default_factory=list)         # (t_s, wall, kind, data)
    last_command: list | None = None                   # the command event still open for merging
    seq_chunk: int = 0
    seq_event: int = 0
    t_start: float | None = None
    t_end: float | None = None
    n_rows: int = 0
    truncated: str | None = None
    seen: float = field(default_factory=time.monotonic)
    closing: tuple | None = None                       # (ended_at, reason) once the session ended
    score: dict | None = None                          # the exercise's score, to write at the next flush


class Recordings:
    def __init__(self, store: Store, max_s: float = 14400.0, max_bytes: int = 2 << 30,
                 dt: float = 0.1, flush_s: float = FLUSH_S):
        self.store = store
        self.enabled = max_s > 0
        self.max_s, self.max_bytes, self.dt, self.flush_s = float(max_s), int(max_bytes), float(dt), float(flush_s)
        self._live: dict[str, _Live] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._taps: dict[str, dict] = {}    # session id -> {key: callback(rows or None)}
        row = store.one("SELECT COALESCE(SUM(bytes), 0) AS b FROM recordings")
        self.bytes_total = int(row["b"]) if row else 0

    # -- life cycle ---------------------------------------------------------------------------
    def close_unfinished(self, reason: str = "the server stopped") -> int:
        """At start: recordings a crash left open end where their last row is."""
        return self.store.execute("UPDATE recordings SET ended_at = COALESCE(ended_at, started_at + "
                                  "COALESCE(t_end - t_start, 0)), end_reason = ? WHERE ended_at IS NULL",
                                  (reason,))

    def start_writer(self) -> None:
        self._thread = threading.Thread(target=self._run, name="acv-recordings", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Flush what waits and close every running recording ("the server stopped")."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)
        now = time.time()
        with self._lock:
            for lv in self._live.values():
                if lv.recording_id and lv.closing is None:
                    lv.closing = (now, "the server stopped")
        self.flush()

    # -- what the service calls --------------------------------------------------------------
    def start(self, session, exercise: str | None = None, meta: dict | None = None) -> str | None:
        """A new recording for a session that was just created (or restored)."""
        if not self.enabled:
            return None
        rid = uuid.uuid4().hex[:16]
        m = {"initial": {"speed_kn": session.speed_kn, "heading_deg": session.heading_deg,
                         "x_m": session.x0_m, "y_m": session.y0_m}, **(meta or {})}
        self.store.execute(
            "INSERT INTO recordings (id, session_id, name, exercise, model_id, meta_json, started_at) "
            "VALUES (?, ?, ?, ?, ?, ?, ?)",
            (rid, session.id, session.name, exercise, session.model_id, json.dumps(m), time.time()))
        with self._lock:
            lv = self._live.get(session.id)
            if lv is None or lv.recording_id is not None:
                lv = self._live[session.id] = _Live(rid, TrackSampler(self.dt))
            else:
                lv.recording_id = rid        # frames came first: keep their rows
        return rid

    def record(self, session_id: str, snap: dict) -> None:
        """A state frame (the reader thread of the physics pipe, or the threaded loop's tick)."""
        if not self.enabled:
            return
        with self._lock:
            lv = self._live.get(session_id)
            if lv is None:
                lv = self._live[session_id] = _Live(None, TrackSampler(self.dt))
            if lv.closing is not None or lv.truncated:
                return
            row = lv.sampler.sample(snap)
            if row is None:
                return
            if lv.t_start is None:
                lv.t_start = row[0]
            elif row[0] - lv.t_start > self.max_s:
                lv.truncated = f"the recording reached its longest, {self.max_s:g} s (setting track_s)"
                log.warning("session %s: %s", session_id, lv.truncated)
                return
            lv.rows.append(row)
            lv.seen = time.monotonic()

    def on_frame(self, frame: list) -> None:
        for sid, snap in frame:
            self.record(sid, snap)

    def on_tick(self, tick: int, sessions: list) -> None:
        for s in sessions:
            self.record(s.id, s.snapshot())

    def event(self, session_id: str, t_s: float, kind: str, data: dict | None = None) -> None:
        """A command, an instructor action or a score event at session time ``t_s``."""
        if not self.enabled:
            return
        data = dict(data or {})
        wall = time.time()
        with self._lock:
            lv = self._live.get(session_id)
            if lv is None or lv.closing is not None or lv.truncated:
                return
            if kind == "command":
                last = lv.last_command
                if last is not None and t_s - last[0] < COMMAND_DT_S - 1e-9:
                    last[3] = {**last[3], **data, "n": last[3].get("n", 1) + 1}
                    return
                ev = [float(t_s), wall, kind, {**data, "n": 1}]
                lv.last_command = ev
            else:
                ev = [float(t_s), wall, kind, data]
            lv.events.append(ev)

    def set_score(self, session_id: str, score: dict) -> None:
        """The exercise's score so far (final once ``score["finished"]``): kept with the recording,
        written at the next flush (GET /api/recordings shows it)."""
        with self._lock:
            lv = self._live.get(session_id)
            if lv is not None and lv.recording_id is not None:
                lv.score = dict(score)

    def end(self, session_id: str, reason: str) -> str | None:
        """The session ended (deleted, or no client for too long): flush and close its recording."""
        with self._lock:
            lv = self._live.get(session_id)
            if lv is None:
                return None
            lv.closing = (time.time(), reason)
            rid = lv.recording_id
        self.flush()
        return rid

    def tap(self, session_id: str, key: str, callback) -> None:
        """``callback(rows)`` with the session's rows (tuples of COLUMNS) as each flush writes
        them, and ``callback(None)`` once when the session ends; called on the writer thread
        (keep it short: app.identification.telemetry hands the rows to the event loop)."""
        with self._lock:
            self._taps.setdefault(session_id, {})[key] = callback

    def untap(self, session_id: str, key: str) -> None:
        with self._lock:
            taps = self._taps.get(session_id)
            if taps is not None:
                taps.pop(key, None)
                if not taps:
                    del self._taps[session_id]

    def _tell_taps(self, work) -> None:
        for sid, lv, rows, *_ in work:
            with self._lock:
                taps = list((self._taps.get(sid) or {}).values())
                if lv.closing is not None:
                    self._taps.pop(sid, None)
            for cb in taps:
                try:
                    if rows:
                        cb(rows)
                    if lv.closing is not None:
                        cb(None)
                except Exception:  # noqa: BLE001 - a tap never stops the recordings
                    log.exception("a recording tap of session %s failed", sid)

    # -- the writer ---------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.wait(self.flush_s):
            try:
                self.flush()
            except Exception:      # noqa: BLE001 -- keep recording; the next flush retries
                log.exception("writing the recordings failed")

    def flush(self) -> int:
        """Commit what waits, in one transaction; returns the rows written."""
        now = time.monotonic()
        work = []
        with self._lock:
            for sid, lv in list(self._live.items()):
                if lv.recording_id is None:
                    if now - lv.seen > UNSTARTED_KEEP_S:
                        del self._live[sid]              # nobody started a recording for it
                    continue
                if not (lv.rows or lv.events or lv.closing or lv.score):
                    continue
                over = self.bytes_total >= self.max_bytes
                if over and not lv.truncated:
                    lv.truncated = (f"the recordings reached their disk budget, "
                                    f"{self.max_bytes / 2**20:g} MiB (setting recordings_max_mb)")
                    log.warning("session %s: %s", sid, lv.truncated)
                rows, lv.rows = ([] if over else lv.rows), []
                events, lv.events = ([] if over else lv.events), []
                lv.last_command = None      # written (or dropped): the next command opens a new event
                if rows:
                    lv.t_end = rows[-1][0]
                    lv.n_rows += len(rows)
                work.append((sid, lv, rows, events, lv.seq_chunk, lv.seq_event, lv.score))
                lv.score = None
                lv.seq_chunk += 1 if rows else 0
                lv.seq_event += len(events)
                if lv.closing is not None:
                    del self._live[sid]
        if not work:
            return 0
        n = 0
        with self.store.transaction() as db:
            for sid, lv, rows, events, seq_c, seq_e, score in work:
                rid = lv.recording_id
                size = 0
                if rows:
                    blob = np.array([tuple(r) for r in rows], dtype=CHUNK_DTYPE).tobytes()
                    db.execute("INSERT INTO recording_chunks (recording_id, seq, t0, rows, data) "
                               "VALUES (?, ?, ?, ?, ?)", (rid, seq_c, rows[0][0], len(rows), blob))
                    size += len(blob)
                    n += len(rows)
                if events:
                    ev_rows = [(rid, seq_e + k, e[0], e[1], e[2], json.dumps(e[3], allow_nan=False))
                               for k, e in enumerate(events)]
                    db.executemany("INSERT INTO recording_events (recording_id, seq, t_s, wall, kind, "
                                   "data_json) VALUES (?, ?, ?, ?, ?, ?)", ev_rows)
                    size += sum(len(r[5]) + 40 for r in ev_rows)
                ended_at, reason = lv.closing or (None, None)
                db.execute("UPDATE recordings SET rows = ?, t_start = ?, t_end = ?, bytes = bytes + ?, "
                           "truncated = ?, ended_at = COALESCE(?, ended_at), end_reason = COALESCE(?, end_reason) "
                           "WHERE id = ?", (lv.n_rows, lv.t_start, lv.t_end, size, lv.truncated,
                                            ended_at, reason, rid))
                if score is not None:
                    db.execute("UPDATE recordings SET score_json = ? WHERE id = ?",
                               (json.dumps(score, allow_nan=False), rid))
                self.bytes_total += size
        if self._taps:
            self._tell_taps(work)
        return n

    # -- reading ------------------------------------------------------------------------------
    def buffered(self) -> int:
        """Rows and events waiting for the writer (a bound of the memory the recordings hold)."""
        with self._lock:
            return sum(len(lv.rows) + len(lv.events) for lv in self._live.values())

    def get(self, recording_id: str) -> dict | None:
        r = self.store.one("SELECT * FROM recordings WHERE id = ?", (recording_id,))
        return _out(r) if r else None

    def latest_for_session(self, session_id: str) -> str | None:
        r = self.store.one("SELECT id FROM recordings WHERE session_id = ? ORDER BY started_at DESC, "
                           "rowid DESC LIMIT 1", (session_id,))
        return r["id"] if r else None

    def list(self, limit: int, offset: int, session_id: str | None = None,
             exercise: str | None = None) -> tuple[list[dict], int]:
        where, args = [], []
        if session_id is not None:
            where.append("session_id = ?")
            args.append(session_id)
        if exercise is not None:
            where.append("exercise = ?")
            args.append(exercise)
        w = f"WHERE {' AND '.join(where)}" if where else ""
        total = self.store.one(f"SELECT COUNT(*) AS n FROM recordings {w}", tuple(args))["n"]
        rows = self.store.query(f"SELECT * FROM recordings {w} ORDER BY started_at, rowid LIMIT ? OFFSET ?",
                                (*args, limit, offset))
        return [_out(r) for r in rows], total

    def array(self, recording_id: str, last_s: float | None = None) -> np.ndarray:
        """(N, len(COLUMNS)) float64 rows, oldest first (the last ``last_s`` seconds if given)."""
        sql, args = "SELECT data FROM recording_chunks WHERE recording_id = ?", [recording_id]
        if last_s is not None:
            end = self.store.one("SELECT t_end FROM recordings WHERE id = ?", (recording_id,))
            if end and end["t_end"] is not None:
                sql += " AND t0 >= ?"
                args.append(end["t_end"] - last_s - 2.0 * self.flush_s - 1.0)
        blobs = [r["data"] for r in self.store.query(sql + " ORDER BY seq", tuple(args))]
        if not blobs:
            return np.empty((0, len(COLUMNS)))
        rec = np.frombuffer(b"".join(blobs), dtype=CHUNK_DTYPE)
        a = np.column_stack([rec[c].astype(np.float64) for c in COLUMNS])
        if last_s is not None and len(a):
            a = a[a[:, 0] >= a[-1, 0] - last_s - 1e-9]
        return a

    def events(self, recording_id: str, limit: int, offset: int, kind: str | None = None,
               exclude: str | None = None) -> tuple[list[dict], int]:
        w, args = "WHERE recording_id = ?", [recording_id]
        if kind is not None:
            w += " AND kind = ?"
            args.append(kind)
        if exclude is not None:
            w += " AND kind != ?"
            args.append(exclude)
        total = self.store.one(f"SELECT COUNT(*) AS n FROM recording_events {w}", tuple(args))["n"]
        rows = self.store.query(f"SELECT t_s, wall, kind, data_json FROM recording_events {w} "
                                f"ORDER BY seq LIMIT ? OFFSET ?", (*args, limit, offset))
        return [{"t_s": r["t_s"], "wall": r["wall"], "kind": r["kind"], "data": json.loads(r["data_json"])}
                for r in rows], total

    def command_count(self, recording_id: str) -> int:
        r = self.store.one("SELECT COALESCE(SUM(json_extract(data_json, '$.n')), 0) AS n FROM recording_events "
                           "WHERE recording_id = ? AND kind = 'command'", (recording_id,))
        return int(r["n"]) if r else 0

    def to_trial_log(self, recording_id: str, meta: dict, last_s: float | None = None) -> TrialLog | None:
        """The recorded track as a TrialLog (None with fewer than 2 rows)."""
        a = self.array(recording_id, last_s)
        if len(a) < 2:
            return None
        return TrialLog(meta=dict(meta), **{n: a[:, k] for k, n in enumerate(COLUMNS)})

    def running(self, recording_id: str) -> bool:
        with self._lock:
            return any(lv.recording_id == recording_id for lv in self._live.values())

    def delete(self, recording_id: str) -> bool:
        with self.store.transaction() as db:
            r = db.execute("SELECT bytes FROM recordings WHERE id = ?", (recording_id,)).fetchone()
            if r is None:
                return False
            db.execute("DELETE FROM recording_events WHERE recording_id = ?", (recording_id,))
            db.execute("DELETE FROM recording_chunks WHERE recording_id = ?", (recording_id,))
            db.execute("DELETE FROM recordings WHERE id = ?", (recording_id,))
        self.bytes_total = max(0, self.bytes_total - int(r[0]))
        return True


def _out(r: dict) -> dict:
    span = (r["t_end"] - r["t_start"]) if r["t_start"] is not None and r["t_end"] is not None else 0.0
    return {"id": r["id"], "session_id": r["session_id"], "name": r["name"], "exercise": r["exercise"],
            "model_id": r["model_id"], "started_at": r["started_at"], "ended_at": r["ended_at"],
            "end_reason": r["end_reason"], "duration_s": round(span, 3), "rows": r["rows"],
            "bytes": r["bytes"], "truncated": r["truncated"],
            "score": json.loads(r["score_json"]) if r["score_json"] else None,
            "meta": json.loads(r["meta_json"]), "running": r["ended_at"] is None,
            "track_path": f"/api/recordings/{r['id']}/track.csv"}
