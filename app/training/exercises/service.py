"""Exercises in the running server: the definitions (shipped and uploaded), which session runs
which exercise, and the scoring of the running ones.

``ExerciseService(app_state)`` is ``app.state.exercises``.  The shipped definitions are
``library/*.json`` (package data); instructor uploads and the session -> exercise links are in
two tables of the SQLite store made here with ``CREATE TABLE IF NOT EXISTS`` -- deliberately not
a numbered migration in app/core/store.py, so that they cannot collide with the migrations added
in parallel (the recordings) -- ``exercises`` (id, definition_json, created_at) and
``session_exercises`` (session id, exercise id, the definition as started).

Scoring runs in a thread of the server process (``ExerciseService.start()``), never in the
physics loop: every ``period_s`` (0.1 s) it takes the latest state of each session that runs an
exercise (the physics process's frames in the default mode, the live Session in the threaded
mode: ``session.snapshot()`` in both) and feeds its Evaluator; every ``publish_every`` rounds, and
whenever an objective is decided, it sends the watchers an ``objective`` WebSocket message
(docs/protocol.md).  Decisions go to the recordings as events (kind "objective", and "finished"),
when the recordings module is there (``app.state.recordings``).
"""
from __future__ import annotations

import json
import logging
import math
import threading
import time
import zlib
from collections import OrderedDict
from pathlib import Path

from pydantic import ValidationError

from .evaluator import Evaluator
from .reference import ReferenceCache, full_power
from .schema import Exercise

log = logging.getLogger("acv.exercises")

LIBRARY = Path(__file__).parent / "library"
ENDED_SCORES_KEPT = 200

class ExerciseExists(ValueError):
    pass


def load_library(folder: Path = LIBRARY) -> dict[str, Exercise]:
    """The shipped exercises by id (a broken file is a programming error: it raises)."""
    out: dict[str, Exercise] = {}
    for f in sorted(folder.glob("*.json")):
        ex = Exercise.model_validate(json.loads(f.read_text()))
        if ex.id != f.stem:
            raise ValueError(f"{f}: id {ex.id!r} differs from the file name")
        out[ex.id] = ex
    return out


def recording_event(app_state, session_id: str, t_s: float, kind: str, payload: dict) -> None:
    """Hand an event to the recordings (app/training/recordings.py) when there are any; never raises."""
    rec = getattr(app_state, "recordings", None)
    if rec is None:
        return
    try:
        rec.event(session_id, float(t_s), kind, payload)
    except Exception:       # noqa: BLE001 -- a recording problem must not break the exercise
        log.exception("recording event %s of %s failed", kind, session_id)


def recording_score(app_state, session_id: str, score: dict) -> None:
    """The score so far to the session's recording (Recordings.set_score), when there is one."""
    rec = getattr(app_state, "recordings", None)
    fn = getattr(rec, "set_score", None)
    if fn is None:
        return
    try:
        fn(session_id, score)
    except Exception:       # noqa: BLE001
        log.exception("recording score of %s failed", session_id)


class _Run:
    """One session's exercise: its definition and evaluator, and the session time its t = 0 is."""

    def __init__(self, exercise: Exercise, epoch: int, phase: int = 0):
        self.exercise = exercise
        self.phase = phase          # the round (mod publish_every, and mod 10) of its messages and scores
        self.ev = Evaluator(exercise)
        self.epoch = epoch          # frames of an older epoch are from before the (re)start: skipped
        self.t0: float | None = None
        self.last_epoch = epoch
        self.last_t: float | None = None
        self.finished_sent = False
        self.rounds_since_score = 10 - phase % 10
        self.lock = threading.Lock()


class ExerciseService:
    def __init__(self, app_state, period_s: float = 0.1, publish_every: int = 5):
        self.st = app_state
        self.period_s, self.publish_every = period_s, publish_every
        self.library = load_library()
        self.store = app_state.store             # its tables: migration "session starts and exercises"
        self.runs: dict[str, _Run] = {}
        self.ended: OrderedDict[str, dict] = OrderedDict()     # session id -> final score of a gone session
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.rounds = 0
        self.round_s: list[float] = []          # duration of the last rounds (health, benchmarks)
        self.references = ReferenceCache()      # full-power runs for the speed objectives (reference.py)

    def info(self) -> dict:
        """For /api/health: sessions scored, scoring rounds, the last 100 rounds' duration."""
        r = sorted(self.round_s)
        return {"running": len(self.runs), "rounds": self.rounds, "period_s": self.period_s,
                "round_ms_mean": round(1e3 * sum(r) / len(r), 3) if r else None,
                "round_ms_max": round(1e3 * r[-1], 3) if r else None}

    # -- definitions ----------------------------------------------------------------------------
    def list(self) -> list[dict]:
        out = [{"id": e.id, "name": e.name, "briefing": e.briefing, "source": "shipped"}
               for e in self.library.values()]
        for r in self.store.query("SELECT id, definition_json FROM exercises ORDER BY created_at, id"):
            try:
                e = Exercise.model_validate(json.loads(r["definition_json"]))
            except (ValidationError, ValueError):
                continue
            out.append({"id": e.id, "name": e.name, "briefing": e.briefing, "source": "uploaded"})
        return out

    def get(self, exercise_id: str) -> tuple[Exercise, str] | None:
        """(definition, "shipped" | "uploaded") or None."""
        if exercise_id in self.library:
            return self.library[exercise_id], "shipped"
        r = self.store.one("SELECT definition_json FROM exercises WHERE id = ?", (exercise_id,))
        if r is None:
            return None
        return Exercise.model_validate(json.loads(r["definition_json"])), "uploaded"

    def add(self, ex: Exercise, most: int | None = None) -> None:
        """Store an uploaded exercise; ExerciseExists for a taken id or when ``most`` uploaded
        exercises are stored already (setting max_exercises)."""
        if ex.id in self.library:
            raise ExerciseExists(f"exercise id {ex.id!r} is a shipped exercise: choose another id")
        with self.store.transaction() as db:
            if db.execute("SELECT 1 FROM exercises WHERE id = ?", (ex.id,)).fetchone():
                raise ExerciseExists(f"an uploaded exercise {ex.id!r} exists: delete it first or choose another id")
            if most is not None and db.execute("SELECT COUNT(*) FROM exercises").fetchone()[0] >= most:
                raise ExerciseExists(f"{most} uploaded exercises are stored, the most kept (ACV_MAX_EXERCISES): "
                                     "delete one first (DELETE /api/exercises/{id})")
            db.execute("INSERT INTO exercises (id, definition_json, created_at) VALUES (?, ?, ?)",
                       (ex.id, ex.model_dump_json(), time.time()))

    def delete(self, exercise_id: str) -> bool:
        return self.store.execute("DELETE FROM exercises WHERE id = ?", (exercise_id,)) > 0

    # -- sessions -------------------------------------------------------------------------------
    def attach(self, session, exercise: Exercise, persist: bool = True) -> None:
        """``session`` runs ``exercise`` from now on (from its next state)."""
        if persist:
            self.store.execute("INSERT OR REPLACE INTO session_exercises (session_id, exercise_id, definition_json) "
                               "VALUES (?, ?, ?)", (session.id, exercise.id, exercise.model_dump_json()))
        with self._lock:
            run = self.runs[session.id] = _Run(exercise, getattr(session, "epoch", 0), _phase(session.id))
        self._reference(session, run)

    def _reference(self, session, run: _Run) -> None:
        """Hand ``run``'s evaluator the full-power run of its exercise on ``session``'s model and
        wind scenario (reference.py), made in the cache's worker thread: never on the event loop,
        which calls attach (a kept run is handed over at once)."""
        ex = run.exercise
        if not any(o.type == "speed" for o in ex.objectives) or getattr(session, "model", None) is None:
            return
        model, wind, dt = session.model, session.wind, float(getattr(session, "dt", 0.02))
        actuators = getattr(self.st.sessions, "actuators", None)
        key = (getattr(session, "model_id", None), id(model), ex.model_dump_json(),
               json.dumps(wind.to_dict(), sort_keys=True), dt)

        def make():
            return full_power(model, ex, wind, dt, *([actuators] if actuators is not None else []))

        def done(ref):
            with run.lock:
                run.ev.set_reference(ref)
        self.references.request(key, make, done)

    def restore(self) -> int:
        """Re-attach the exercises of the sessions the store restored (each starts again)."""
        n = 0
        for r in self.store.query("SELECT session_id, definition_json FROM session_exercises"):
            s = self.st.sessions.get(r["session_id"])
            if s is None:
                self.store.execute("DELETE FROM session_exercises WHERE session_id = ?", (r["session_id"],))
                continue
            try:
                self.attach(s, Exercise.model_validate(json.loads(r["definition_json"])), persist=False)
                n += 1
            except (ValidationError, ValueError) as e:
                log.warning("session %s: its exercise is not restored: %s", r["session_id"], e)
        return n

    def exercise_of(self, session_id: str) -> Exercise | None:
        run = self.runs.get(session_id)
        return run.exercise if run is not None else None

    def restart(self, session) -> None:
        """After a reset of ``session`` (its epoch already counts it): a fresh evaluator whose
        t = 0 is the first state of the new epoch."""
        with self._lock:
            run = self.runs.get(session.id)
            if run is not None:
                new = self.runs[session.id] = _Run(run.exercise, getattr(session, "epoch", 0), run.phase)
        if run is not None:
            self._reference(session, new)

    def score(self, session_id: str) -> dict | None:
        run = self.runs.get(session_id)
        if run is None:
            return self.ended.get(session_id)
        with run.lock:
            return run.ev.score()

    def message(self, session_id: str, run: _Run) -> str:
        with run.lock:
            sc = run.ev.score()
            live = run.ev.live()
        return json.dumps({"type": "objective", "session_id": session_id, "exercise": run.exercise.id,
                           "t_s": sc["t_s"], "time_limit_s": sc["time_limit_s"], "total": sc["total"],
                           "finished": sc["finished"], "collision": sc["collision"], "current": live,
                           "objectives": [{k: o[k] for k in ("id", "label", "status", "score", "detail")}
                                          for o in sc["objectives"]]})

    # -- the scoring thread ---------------------------------------------------------------------
    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name="acv-exercises", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self.references.stop()
        if self._thread is not None:
            self._thread.join(5)
            self._thread = None

    def _loop(self) -> None:
        while not self._stop.wait(self.period_s):
            t = time.perf_counter()
            try:
                self.step()
            except Exception:        # noqa: BLE001 -- keep scoring
                log.exception("exercise scoring failed")
            self.round_s = (self.round_s + [time.perf_counter() - t])[-100:]

    def step(self) -> None:
        """One scoring round over every session that runs an exercise."""
        self.rounds += 1
        sessions, hub = self.st.sessions, self.st.hub
        out = []
        for sid, run in list(self.runs.items()):
            s = sessions.get(sid)
            if s is None:
                self._gone(sid, run)
                continue
            decided = self.feed(run, s.snapshot())
            for d in decided:
                recording_event(self.st, sid, s.t, "objective", d)
            if decided or run.rounds_since_score >= 10:      # the recording keeps the score (1 Hz, and at once)
                run.rounds_since_score = 0
                with run.lock:
                    recording_score(self.st, sid, run.ev.score())
            run.rounds_since_score += 1
            if run.ev.finished and not run.finished_sent:
                run.finished_sent = True
                sc = run.ev.score()
                recording_event(self.st, sid, s.t, "finished", {"total": sc["total"], "collision": sc["collision"]})
            publish = (self.rounds + run.phase) % self.publish_every == 0     # spread over the rounds
            if (publish or decided) and hub.watchers(sid):
                out.append((sid, self.message(sid, run)))
        if out:
            hub.publish_side(out, kind="objective")

    @staticmethod
    def feed(run: _Run, snap: dict) -> list[dict]:
        """Feed one state snapshot (Session.snapshot()) to the run's evaluator."""
        epoch = int(snap.get("epoch", 0))
        if epoch < run.epoch:
            return []                       # from before the restart
        t = float(snap["t"])
        if run.t0 is None:
            run.t0 = t
        jump = epoch != run.last_epoch
        if not jump and run.last_t is not None and t <= run.last_t:
            return []                       # paused, or the same frame again
        run.last_epoch, run.last_t = epoch, t
        if not all(math.isfinite(float(snap[k])) for k in ("x", "y", "psi", "u", "v")):
            return []
        with run.lock:
            return run.ev.update(t - run.t0, snap["x"], snap["y"], snap["psi"], snap["u"], snap["v"], jump=jump)

    def _gone(self, sid: str, run: _Run) -> None:
        with self._lock:
            self.runs.pop(sid, None)
        with run.lock:
            self.ended[sid] = run.ev.score()
        while len(self.ended) > ENDED_SCORES_KEPT:
            self.ended.popitem(last=False)
        if self.st.sessions.get(sid) is None:
            self.store.execute("DELETE FROM session_exercises WHERE session_id = ?", (sid,))


def _phase(session_id: str) -> int:
    """A session's phase in the scoring rounds: the sessions' objective messages and recorded
    scores are spread over the rounds instead of all coming in the same one (a burst of 100
    messages every 0.5 s held up the event loop's state messages)."""
    return zlib.crc32(session_id.encode()) % 1000


def notify(app_state, session_id: str, kind: str, detail: str) -> None:
    """An on-screen notice for the session's trainee (WebSocket message ``notice``)."""
    s = app_state.sessions.get(session_id)
    msg = json.dumps({"type": "notice", "kind": kind, "detail": detail,
                      "t_s": round(float(s.t), 3) if s is not None else None})
    app_state.hub.publish_side([(session_id, msg)], kind="notice")
