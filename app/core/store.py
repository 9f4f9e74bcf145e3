"""Persistent records: standard-library sqlite3 in WAL mode, in the data directory.

The schema is versioned with ``PRAGMA user_version`` and a list of migrations applied in order,
each in one transaction (``MIGRATIONS[i]`` brings the schema from version i to i + 1).  To change
the schema, append a migration; never edit one that has shipped.

One connection shared by the threads of the process, serialised by a lock; statements are short.
"""
from __future__ import annotations

import json
import sqlite3
import threading
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

MIGRATIONS: list[tuple[str, str]] = [
    ("sessions", """
        CREATE TABLE sessions (
            id            TEXT PRIMARY KEY,
            name          TEXT NOT NULL,
            model_id      TEXT NOT NULL,
            control_token TEXT NOT NULL,
            speed_kn      REAL NOT NULL,
            heading_deg   REAL NOT NULL,
            wind_json     TEXT NOT NULL,
            created_at    REAL NOT NULL
        );
    """),
    # C2 (identification service): trials, identification jobs, stored models (app/identification/trials.py,
    # app/identification/jobs.py, app/identification/models_store.py hold the statements that use them).
    ("trials", """
        CREATE TABLE trials (
            id            TEXT PRIMARY KEY,      -- first 16 hex digits of sha256
            sha256        TEXT NOT NULL UNIQUE,  -- the file is <data_dir>/trials/<sha256>.csv
            filename      TEXT NOT NULL,         -- as uploaded; display only, never a path
            size_bytes    INTEGER NOT NULL,
            rows          INTEGER NOT NULL,
            duration_s    REAL NOT NULL,
            channels_json TEXT NOT NULL,
            warnings_json TEXT NOT NULL,
            meta_json     TEXT NOT NULL,
            created_at    REAL NOT NULL
        );
    """),
    ("jobs", """
        CREATE TABLE jobs (
            id             TEXT PRIMARY KEY,
            status         TEXT NOT NULL,        -- queued | running | done | failed | cancelled
            method         TEXT NOT NULL,
            options_json   TEXT NOT NULL,
            trial_ids_json TEXT NOT NULL,
            progress       REAL NOT NULL DEFAULT 0,
            message        TEXT,
            model_id       TEXT,
            error          TEXT,
            created_at     REAL NOT NULL,
            started_at     REAL,
            finished_at    REAL
        );
        CREATE INDEX jobs_status ON jobs (status, created_at);
    """),
    ("models", """
        CREATE TABLE models (
            id           TEXT PRIMARY KEY,       -- files in <data_dir>/models/<id>/
            name         TEXT NOT NULL,
            job_id       TEXT,
            method       TEXT,
            trial_ids_json TEXT NOT NULL,
            summary_json TEXT NOT NULL,
            created_at   REAL NOT NULL
        );
    """),
    # the trials an identification job validates on without fitting them (app/identification/jobs.py)
    ("jobs held-out trials", """
        ALTER TABLE jobs ADD COLUMN held_out_ids_json TEXT NOT NULL DEFAULT '[]';
    """),
    # each measured channel's number of samples (fewer than the rows: logged at a lower rate)
    ("trial channel samples", """
        ALTER TABLE trials ADD COLUMN samples_json TEXT NOT NULL DEFAULT '{}';
    """),
    # the role whose token created a session: the trainee token's session limit counts them
    ("session creator", """
        ALTER TABLE sessions ADD COLUMN created_by TEXT NOT NULL DEFAULT 'instructor';
    """),
    # every session recorded as it runs, kept past the session (app/training/recordings.py)
    ("recordings", """
        CREATE TABLE recordings (
            id          TEXT PRIMARY KEY,
            session_id  TEXT NOT NULL,           -- no foreign key: a recording outlives its session
            name        TEXT NOT NULL,
            exercise    TEXT,
            model_id    TEXT NOT NULL,
            meta_json   TEXT NOT NULL,
            started_at  REAL NOT NULL,           -- wall clock [s since the epoch]
            ended_at    REAL,                    -- NULL while the session runs
            end_reason  TEXT,
            t_start     REAL,                    -- session time of the first and last row [s]
            t_end       REAL,
            rows        INTEGER NOT NULL DEFAULT 0,
            bytes       INTEGER NOT NULL DEFAULT 0,
            truncated   TEXT,                    -- why rows stopped being taken, if they did
            score_json  TEXT
        );
        CREATE INDEX recordings_session ON recordings (session_id, started_at);
        CREATE TABLE recording_chunks (
            recording_id TEXT NOT NULL REFERENCES recordings (id) ON DELETE CASCADE,
            seq          INTEGER NOT NULL,
            t0           REAL NOT NULL,
            rows         INTEGER NOT NULL,
            data         BLOB NOT NULL,          -- rows of recordings.CHUNK_DTYPE, little-endian
            PRIMARY KEY (recording_id, seq)
        );
        CREATE TABLE recording_events (
            recording_id TEXT NOT NULL REFERENCES recordings (id) ON DELETE CASCADE,
            seq          INTEGER NOT NULL,
            t_s          REAL NOT NULL,          -- session time [s]
            wall         REAL NOT NULL,
            kind         TEXT NOT NULL,          -- command | wind | pause | resume | reset | reposition | objective | score | ...
            data_json    TEXT NOT NULL,
            PRIMARY KEY (recording_id, seq)
        );
    """),
    # a session's start position (a session without a row starts at the origin), the uploaded
    # exercises and the exercise each session runs (app/training/exercises/service.py).  IF NOT
    # EXISTS: before this migration the tables were made when first used.
    ("session starts and exercises", """
        CREATE TABLE IF NOT EXISTS session_starts (id TEXT PRIMARY KEY, x_m REAL NOT NULL, y_m REAL NOT NULL);
        CREATE TABLE IF NOT EXISTS exercises (id TEXT PRIMARY KEY, definition_json TEXT NOT NULL,
                                              created_at REAL NOT NULL);
        CREATE TABLE IF NOT EXISTS session_exercises (session_id TEXT PRIMARY KEY, exercise_id TEXT NOT NULL,
                                                      definition_json TEXT NOT NULL);
    """),
    # where an identification job ran: 'local' (worker processes) or 'dask' (app/identification/executors.py)
    ("jobs executor", """
        ALTER TABLE jobs ADD COLUMN executor TEXT;
    """),
    # the telemetry streams (app/identification/telemetry.py): an ended stream leaves the server's
    # memory and is answered from here (its last estimate, a thinned history and track)
    ("telemetry streams", """
        CREATE TABLE telemetry_streams (
            id           TEXT PRIMARY KEY,
            trial_id     TEXT NOT NULL,
            created_at   REAL NOT NULL,
            state        TEXT NOT NULL,          -- running | ended | broken
            public_json  TEXT NOT NULL,          -- what GET /api/telemetry lists (small)
            record_json  TEXT NOT NULL           -- the rest: last estimate whole, history, track, options
        );
        CREATE INDEX telemetry_streams_created ON telemetry_streams (created_at);
    """),
]
"""(name, SQL) pairs; C2 appended trials, jobs, models; then the jobs' held-out trials, then the
trials' per-channel sample counts, then the sessions' creator, then the recordings, then the
sessions' start positions and exercises, then the jobs' executor, then the telemetry streams."""


class StoreError(RuntimeError):
    pass


class Store:
    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        self._db = sqlite3.connect(str(self.path), check_same_thread=False, isolation_level=None)
        self._db.row_factory = sqlite3.Row
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA foreign_keys=ON")
        self._db.execute("PRAGMA busy_timeout=5000")
        self.migrate()

    # -- schema ---------------------------------------------------------------------------
    @property
    def version(self) -> int:
        return int(self._db.execute("PRAGMA user_version").fetchone()[0])

    def migrate(self, migrations: list[tuple[str, str]] | None = None) -> int:
        """Apply the migrations after the current version, in order; returns the new version."""
        migrations = MIGRATIONS if migrations is None else migrations
        with self._lock:
            v = self.version
            if v > len(migrations):
                raise StoreError(f"{self.path}: schema version {v} is newer than this program "
                                 f"({len(migrations)}); upgrade the program")
            for i in range(v, len(migrations)):
                name, sql = migrations[i]
                try:
                    self._db.executescript(f"BEGIN IMMEDIATE;\n{sql}\nPRAGMA user_version={i + 1};\nCOMMIT;")
                except sqlite3.Error as e:
                    if self._db.in_transaction:
                        self._db.execute("ROLLBACK")
                    raise StoreError(f"migration {i + 1} ({name}) failed: {e}") from e
            return self.version

    # -- generic access -------------------------------------------------------------------
    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        """``with store.transaction() as db: db.execute(...)``: all or nothing."""
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                yield self._db
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            else:
                self._db.execute("COMMIT")

    def execute(self, sql: str, params: tuple | dict = ()) -> int:
        """Run one statement (autocommit); returns the number of rows changed."""
        with self._lock:
            return self._db.execute(sql, params).rowcount

    def query(self, sql: str, params: tuple | dict = ()) -> list[dict]:
        with self._lock:
            return [dict(r) for r in self._db.execute(sql, params).fetchall()]

    def one(self, sql: str, params: tuple | dict = ()) -> dict | None:
        rows = self.query(sql, params)
        return rows[0] if rows else None

    def close(self) -> None:
        with self._lock:
            self._db.close()

    # -- session records ------------------------------------------------------------------
    # A session's start position is in session_starts (no row: the origin), its exercise in
    # session_exercises (app/training/exercises/service.py; no row: none).

    def insert_session(self, rec: dict[str, Any]) -> None:
        r = dict(rec)
        r["wind_json"] = json.dumps(r.pop("wind"))
        r.setdefault("created_at", time.time())
        r.setdefault("created_by", "instructor")
        x_m, y_m = float(r.pop("x_m", 0.0)), float(r.pop("y_m", 0.0))
        with self.transaction() as db:
            db.execute("INSERT INTO sessions (id, name, model_id, control_token, speed_kn, heading_deg, "
                       "wind_json, created_at, created_by) VALUES (:id, :name, :model_id, :control_token, "
                       ":speed_kn, :heading_deg, :wind_json, :created_at, :created_by)", r)
            if x_m or y_m:
                db.execute("INSERT OR REPLACE INTO session_starts (id, x_m, y_m) VALUES (?, ?, ?)",
                           (r["id"], x_m, y_m))

    def update_session_wind(self, session_id: str, wind: dict) -> None:
        self.execute("UPDATE sessions SET wind_json = ? WHERE id = ?", (json.dumps(wind), session_id))

    def delete_session(self, session_id: str) -> bool:
        with self.transaction() as db:
            db.execute("DELETE FROM session_starts WHERE id = ?", (session_id,))
            return db.execute("DELETE FROM sessions WHERE id = ?", (session_id,)).rowcount > 0

    def list_sessions(self) -> list[dict]:
        rows = self.query("SELECT s.*, COALESCE(p.x_m, 0.0) AS x_m, COALESCE(p.y_m, 0.0) AS y_m, "
                          "e.exercise_id AS exercise FROM sessions s "
                          "LEFT JOIN session_starts p ON p.id = s.id "
                          "LEFT JOIN session_exercises e ON e.session_id = s.id "
                          "ORDER BY s.created_at, s.id")
        for r in rows:
            r["wind"] = json.loads(r.pop("wind_json"))
        return rows
