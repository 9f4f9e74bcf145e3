"""Each session's track, kept in the server process for the debrief and as a trial log.

``TrackRecorder.record(session_id, snapshot)`` is called with every state frame (the physics
process's frames in the default mode, every tick in the threaded mode) and keeps one row per
``RECORD_DT_S`` of session time: the first frame at or after the next due time, so in the
default mode (frames on the 20 Hz stream ticks of the 50 Hz loop) the rows are 0.08-0.12 s apart;
a first frame off that grid (the recorder joined late) is skipped up to the next grid point.
A row is the state after the tick and the actuator positions and true wind of that tick.  Rows
are float32 (times float64) in chunks of ``CHUNK_ROWS``; a session keeps its last ``max_s`` seconds (setting
``track_s``; 0 turns recording off); the oldest chunk goes first.  In memory only: a restart or
deleting the session drops its track.

``to_trial_log(session_id, meta, last_s)`` gives a ``sim.triallog.TrialLog`` (SI inside; the CSV
writer gives the columns of docs/trial-log-format.md, angles in degrees).
"""
from __future__ import annotations

import math
import threading

import numpy as np

from sim.triallog import TrialLog

RECORD_DT_S = 0.1
CHUNK_ROWS = 600
COLUMNS = ("t", "x", "y", "psi", "u", "v", "r", "rudder", "pitch_p", "pitch_s", "bow", "wind_speed", "wind_from")
_EPS = 1e-9


class _Track:
    __slots__ = ("times", "chunks", "n_last", "due", "psi_turns", "psi_prev")

    def __init__(self):
        self.times: list[np.ndarray] = []     # float64 session times, one array per chunk
        self.chunks: list[np.ndarray] = []    # float32 rows of COLUMNS[1:]
        self.n_last = CHUNK_ROWS              # rows used in the last chunk (full: the next row opens one)
        self.due = -math.inf                  # session time of the next row
        self.psi_turns = 0.0                  # added to the heading to keep it continuous
        self.psi_prev = None

    def rows(self) -> int:
        return 0 if not self.chunks else (len(self.chunks) - 1) * CHUNK_ROWS + self.n_last


class TrackRecorder:
    def __init__(self, max_s: float = 1800.0, dt: float = RECORD_DT_S):
        self.dt = float(dt)
        self.enabled = max_s > 0
        # one chunk more than max_s needs: after the oldest goes, at least max_s remain
        self.max_chunks = math.ceil(max_s / (self.dt * CHUNK_ROWS)) + 1 if self.enabled else 0
        self._tracks: dict[str, _Track] = {}
        self._lock = threading.Lock()

    def record(self, session_id: str, snap: dict) -> None:
        if not self.enabled:
            return
        t = float(snap["t"])
        with self._lock:
            tr = self._tracks.get(session_id)
            if tr is None:
                tr = self._tracks[session_id] = _Track()
                g = t / self.dt
                if abs(g - round(g)) > 0.2:        # the first frame seen is off the grid: start at the next
                    tr.due = math.ceil(g) * self.dt  # grid point, so every row is on the dt grid (+- jitter)
                    return
            if t < tr.due - _EPS:
                return
            tr.due = (math.floor(t / self.dt + _EPS) + 1) * self.dt     # the next multiple of dt
            psi = float(snap["psi"])
            if tr.psi_prev is not None:
                tr.psi_turns -= 2 * math.pi * round((psi - tr.psi_prev) / (2 * math.pi))
            tr.psi_prev = psi
            act, wind = snap["act"], snap["wind"]
            if tr.n_last == CHUNK_ROWS:
                tr.times.append(np.empty(CHUNK_ROWS))
                tr.chunks.append(np.empty((CHUNK_ROWS, len(COLUMNS) - 1), dtype=np.float32))
                tr.n_last = 0
                if len(tr.chunks) > self.max_chunks:
                    tr.times.pop(0)
                    tr.chunks.pop(0)
            tr.times[-1][tr.n_last] = t
            tr.chunks[-1][tr.n_last] = (snap["x"], snap["y"], psi + tr.psi_turns, snap["u"], snap["v"], snap["r"],
                                        act[0], act[1], act[2], act[3], wind[0], wind[1])
            tr.n_last += 1

    def on_frame(self, frame: list) -> None:
        """(session id, snapshot) pairs (RemoteSessions' on_frame)."""
        for sid, snap in frame:
            self.record(sid, snap)

    def on_tick(self, tick: int, sessions: list) -> None:
        """The threaded loop's on_tick: every session's snapshot."""
        for s in sessions:
            self.record(s.id, s.snapshot())

    def drop(self, session_id: str) -> None:
        with self._lock:
            self._tracks.pop(session_id, None)

    def rows(self, session_id: str) -> int:
        with self._lock:
            tr = self._tracks.get(session_id)
            return tr.rows() if tr else 0

    def array(self, session_id: str, last_s: float | None = None) -> np.ndarray:
        """(N, len(COLUMNS)) float64 rows, oldest first (the last ``last_s`` seconds if given)."""
        with self._lock:
            tr = self._tracks.get(session_id)
            if tr is None or not tr.chunks:
                return np.empty((0, len(COLUMNS)))
            t = np.concatenate(tr.times[:-1] + [tr.times[-1][:tr.n_last]])
            rows = np.concatenate(tr.chunks[:-1] + [tr.chunks[-1][:tr.n_last]]).astype(np.float64)
        a = np.column_stack([t, rows])
        if last_s is not None and len(a):
            a = a[a[:, 0] >= a[-1, 0] - last_s - _EPS]
        return a

    def to_trial_log(self, session_id: str, meta: dict, last_s: float | None = None) -> TrialLog | None:
        """The track as a TrialLog (None with fewer than 2 rows)."""
        a = self.array(session_id, last_s)
        if len(a) < 2:
            return None
        return TrialLog(meta=dict(meta), **{n: a[:, k] for k, n in enumerate(COLUMNS)})
