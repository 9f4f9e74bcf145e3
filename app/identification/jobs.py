"""Identification jobs: accepted in the database, run in worker processes, watched by a thread.

``JobManager(store, trials, models, settings)``: ``submit(trial_ids, method, options,
held_out_ids)`` records a queued job (``QueueFull`` when ``settings.ident_queue_size`` jobs
already wait; ``options`` a JobOptions, validated before anything is stored), ``cancel(id)``,
``delete(id)`` (an ended job's record), ``get(id)``, ``list()``, ``subscribe(id, loop)`` (an ``asyncio.Event`` set on every change, for
the server-sent events), ``start()`` / ``stop()`` (the lifespan).

Each running job runs on the executor (executors.py): by default one ``multiprocessing`` process
of the 'spawn' context per job (at most ``settings.ident_workers`` at once); with
``settings.dask_scheduler`` a task on that Dask cluster (dask_executor.py; at most as many at once
as it has worker threads).  Either runs runner.run_job: it parses the trial files, calls the
identification entry point (``settings.ident_function``, default ``ident:identify``) with a
progress callback and a ``cancel`` event, re-simulates the held-out trials (else, said so in the
report, the fitted ones) for validation, asks ``ident.advice`` which extra trial would inform
most, writes the model file, the result and the report into a temporary directory, renamed to
``<data_dir>/models/<model_id>/``.  Progress and the outcome come back through the executor
(the job's own pipe; Dask's structured events and the task's result), read by the monitor
thread, which updates the database (the job row and the model row in one transaction) and
wakes the subscribers.  The job's record names its executor ("local" or "dask").  Nothing of
this runs on the event loop or the real-time thread: the work is in other processes.

Cancelling a running job sets its event (the identification stops at its next check) and
terminates the process (Dask: releases the task) if it has not ended within
``settings.ident_cancel_grace_s`` (default 5 s).  A local worker whose parent dies (SIGKILL of the service) exits by itself
(a Dask task of a dead service is cancelled when the service starts again).  At start, jobs
left "running" by a process that died are marked failed ("interrupted by a restart"); queued
jobs are queued again.  A clean stop terminates the running jobs and queues them again, so a
restart loses nothing accepted.
"""
from __future__ import annotations

import asyncio
import collections
import json
import logging
import secrets
import shutil
import threading
import time
from dataclasses import dataclass, field
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ident.options import MAX_COEFFICIENTS, CoefficientName, IdentifyOptions, _int, _num, options_error_text

from ..core.store import Store
from .executors import make_executor
from .runner import model_id_for

log = logging.getLogger("acv.jobs")

METHODS = ("ekf", "ls", "oe")
TERMINAL = ("done", "failed", "cancelled")
CANCEL_GRACE_S = 5.0       # the default of settings.ident_cancel_grace_s
DEAD_GRACE_S = 1.0          # a dead worker's last message may still be in the pipe
PROGRESS_DB_INTERVAL_S = 1.0
RESTART_ERROR = "interrupted by a restart: the service stopped while the job was running"


class QueueFull(RuntimeError):
    pass


class OnlineValue(BaseModel):
    model_config = ConfigDict(extra="forbid", title="OnlineValue")
    value: _num(-1e12, 1e12)
    std: _num(0.0, 1e12)


class OnlineEstimate(BaseModel):
    """A live stream's estimate, which the job's report compares with its own (set by POST
    /api/telemetry/{stream_id}/identify)."""
    model_config = ConfigDict(extra="forbid", title="OnlineEstimate")
    stream_id: Annotated[str, Field(strict=True, pattern=r"^s-[0-9a-f]{12}$")]
    t_s: _num(-1e9, 1e9)
    samples: _int(0, 10**9)
    coefficients: Annotated[dict[CoefficientName, OnlineValue], Field(max_length=MAX_COEFFICIENTS)]


class JobOptions(IdentifyOptions):
    """The ``options`` of an identification job: ident.options.IdentifyOptions (the one schema of
    the identification options) and the service's ``base_model_id`` and ``compare_online``."""

    model_config = ConfigDict(extra="forbid", title="JobOptions")

    base_model_id: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")] | None = Field(
        None, description="a stored model (GET /api/models) that gives the structure, the constants, the "
                          "initial guess and the coefficients not freed; default: 'default'")

    compare_online: OnlineEstimate | None = Field(
        None, description="a live stream's estimate (coefficient: value, std) that the report compares with "
                          "the batch one (POST /api/telemetry/{stream_id}/identify sets it)")

    def ident_options(self) -> dict:
        """What ``identify`` gets: the options given, without the service's fields."""
        return self.model_dump(exclude_unset=True, exclude={"base_model_id", "compare_online"})


def printable(value):
    """``value`` with every string made encodable (lone surrogates escaped), recursively."""
    if isinstance(value, str):
        return value.encode("utf-8", "backslashreplace").decode("utf-8")
    if isinstance(value, list):
        return [printable(v) for v in value]
    if isinstance(value, dict):
        return {printable(k): printable(v) for k, v in value.items()}
    return value


def stored_options(text: str) -> tuple[JobOptions | None, str | None]:
    """A job row's options_json validated against JobOptions: (options, None), or (None, why)
    for a record an older version stored without validating it."""
    try:
        return JobOptions.model_validate(json.loads(text)), None
    except ValidationError as e:
        why = options_error_text(e)
    except (ValueError, TypeError, RecursionError) as e:
        why = f"not readable JSON ({type(e).__name__})"
    return None, printable(f"the stored options are not valid (a record of an older version): {why}")[:2000]


class JobStateError(RuntimeError):
    pass


def new_job_id() -> str:
    return "j-" + secrets.token_hex(6)


# -- the service side ------------------------------------------------------------------------
def _id_list(text: str) -> list[str]:
    """A stored list of trial ids (an older version's bad record: what of it is a list of strings)."""
    try:
        v = json.loads(text)
    except (ValueError, TypeError, RecursionError):
        return []
    return [printable(x)[:100] for x in v[:50] if isinstance(x, str)] if isinstance(v, list) else []


@dataclass
class _Running:
    handle: object                  # the executor's
    started: float
    cancel_deadline: float | None = None
    cancel_requested: bool = False
    dead_since: float | None = None
    final: bool = False


@dataclass
class _Live:
    progress: float = 0.0
    message: str | None = None
    db_written: float = 0.0
    subscribers: set = field(default_factory=set)


class JobManager:
    def __init__(self, store: Store, trials, models, settings):
        self.store, self.trials, self.models, self.settings = store, trials, models, settings
        self.executor = make_executor(settings)
        self.lock = threading.RLock()
        self.waiting: collections.deque[str] = collections.deque()
        self.running: dict[str, _Running] = {}
        self.live: dict[str, _Live] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- lifecycle ------------------------------------------------------------------------
    def recover(self) -> dict:
        """Jobs left running by a dead process fail; queued jobs wait again."""
        now = time.time()
        with self.store.transaction() as db:
            left = [r["id"] for r in db.execute("SELECT id FROM jobs WHERE status='running'").fetchall()]
            n_failed = db.execute("UPDATE jobs SET status='failed', error=?, finished_at=? WHERE status='running'",
                                  (RESTART_ERROR, now)).rowcount
        self.abandoned = left               # the executor stops what may still run them (monitor thread)
        queued = self.store.query("SELECT id FROM jobs WHERE status='queued' ORDER BY created_at, id")
        with self.lock:
            self.waiting.extend(r["id"] for r in queued)
        return {"failed": n_failed, "requeued": len(queued)}

    def start(self) -> dict:
        info = self.recover()
        self.executor.start()
        self._thread = threading.Thread(target=self._monitor, name="acv-jobs", daemon=True)
        self._thread.start()
        return info

    def stop(self) -> None:
        """Terminate the running jobs and queue them again (a clean stop loses nothing)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)
        with self.lock:
            running = list(self.running.items())
            self.running.clear()
        for jid, r in running:
            try:
                self.executor.terminate(r.handle)
            except Exception:  # noqa: BLE001 - the job is queued again whatever the executor says
                log.exception("stopping job %s", jid)
        for jid, r in running:
            try:
                self.executor.reap(r.handle, timeout=3)
            except Exception:  # noqa: BLE001
                log.exception("stopping job %s", jid)
            self.store.execute("UPDATE jobs SET status='queued', progress=0, message=?, started_at=NULL "
                               "WHERE id=? AND status='running'", ("queued again after a service stop", jid))
        self.executor.stop()
        for p in self.models.dir.glob(".tmp-*"):
            shutil.rmtree(p, ignore_errors=True)
        self.trials.close()

    # -- requests -------------------------------------------------------------------------
    def submit(self, trial_ids: list[str], method: str, options: JobOptions | dict | None,
               held_out_ids: list[str] | tuple = ()) -> dict:
        """Record a queued job; ``options`` is validated (JobOptions) before anything is stored
        and stored as given (the fields set)."""
        if not isinstance(options, JobOptions):
            options = JobOptions.model_validate(options or {})
        given = options.model_dump(mode="json", exclude_unset=True)
        with self.lock:
            if len(self.waiting) >= self.settings.ident_queue_size:
                raise QueueFull(f"the identification queue is full ({self.settings.ident_queue_size} jobs "
                                "waiting); try again when a job has finished")
            jid = new_job_id()
            self.store.execute("INSERT INTO jobs (id, status, method, options_json, trial_ids_json, "
                               "held_out_ids_json, progress, message, created_at) "
                               "VALUES (?, 'queued', ?, ?, ?, ?, 0, ?, ?)",
                               (jid, method, json.dumps(given), json.dumps(trial_ids),
                                json.dumps(list(held_out_ids)), "waiting for a worker", time.time()))
            self.waiting.append(jid)
        return self.get(jid)

    def cancel(self, jid: str) -> dict:
        with self.lock:
            job = self.get(jid)
            if job is None:
                raise KeyError(jid)
            if job["status"] in TERMINAL:
                raise JobStateError(f"job {jid} is already {job['status']}")
            if jid in self.waiting:
                self.waiting.remove(jid)
                self._finish(jid, "cancelled", error=None, message="cancelled before it started")
            elif jid in self.running:
                r = self.running[jid]
                r.cancel_requested = True
                self.executor.request_cancel(r.handle)
                if r.cancel_deadline is None:
                    r.cancel_deadline = time.monotonic() + self.settings.ident_cancel_grace_s
                self._set_live(jid, message="cancelling")
        return self.get(jid)

    def delete(self, jid: str) -> None:
        """Remove an ended job's record (and what a worker may have left of its files); the model
        it made stays (a model of its own).  KeyError if unknown, JobStateError if queued or
        running (cancel it first)."""
        with self.lock:
            r = self.store.one("SELECT status FROM jobs WHERE id = ?", (jid,))
            if r is None:
                raise KeyError(jid)
            if r["status"] not in TERMINAL:
                raise JobStateError(f"job {jid} is {r['status']}: cancel it first (POST "
                                    f"/api/identifications/{jid}/cancel), then delete it")
            self.store.execute("DELETE FROM jobs WHERE id = ?", (jid,))
            live = self.live.pop(jid, None)
        shutil.rmtree(self.models.dir / f".tmp-{model_id_for(jid)}", ignore_errors=True)
        if live is not None:              # the event streams see the job gone
            for loop, ev in list(live.subscribers):
                try:
                    loop.call_soon_threadsafe(ev.set)
                except RuntimeError:
                    pass

    def get(self, jid: str) -> dict | None:
        r = self.store.one("SELECT * FROM jobs WHERE id = ?", (jid,))
        return self._out(r) if r else None

    def list(self, limit: int = 200, offset: int = 0) -> list[dict]:
        """The jobs, newest first."""
        rows = self.store.query("SELECT * FROM jobs ORDER BY created_at DESC, id LIMIT ? OFFSET ?",
                                (limit, offset))
        return [self._out(r) for r in rows]

    def count(self) -> int:
        return int(self.store.one("SELECT COUNT(*) AS n FROM jobs")["n"])

    def _out(self, r: dict) -> dict:
        """The job's JSON.  A record an older version stored without validating it (options
        nested 900 deep, lone surrogates, ...) still lists: its options are null and
        ``options_error`` says why; its strings are made encodable."""
        live = self.live.get(r["id"])
        options, options_error = stored_options(r["options_json"])
        out = {"id": r["id"], "status": r["status"], "method": r["method"],
               "options": options.model_dump(mode="json", exclude_unset=True) if options else None,
               "trial_ids": _id_list(r["trial_ids_json"]),
               "held_out_trial_ids": _id_list(r["held_out_ids_json"]),
               "progress": r["progress"], "message": r["message"], "model_id": r["model_id"],
               "error": r["error"], "created_at": r["created_at"], "started_at": r["started_at"],
               "finished_at": r["finished_at"], "executor": r["executor"]}
        if options_error:
            out["options_error"] = options_error
        out = printable(out)
        if live is not None and r["status"] == "running":
            out["progress"], out["message"] = live.progress, live.message
        run = self.running.get(r["id"])
        if run is not None and r["status"] == "running":
            out.update(self.executor.info(run.handle))
        if r["status"] == "queued":
            with self.lock:
                w = list(self.waiting)
            out["queue_position"] = w.index(r["id"]) + 1 if r["id"] in w else None
        return out

    # -- subscribers (server-sent events) -------------------------------------------------
    def subscribe(self, jid: str, loop: asyncio.AbstractEventLoop) -> tuple:
        ev = asyncio.Event()
        token = (loop, ev)
        with self.lock:
            self.live.setdefault(jid, _Live()).subscribers.add(token)
        return token

    def unsubscribe(self, jid: str, token: tuple) -> None:
        with self.lock:
            live = self.live.get(jid)
            if live is not None:
                live.subscribers.discard(token)

    def _notify(self, jid: str) -> None:
        with self.lock:
            live = self.live.get(jid)
            subs = list(live.subscribers) if live else []
        for loop, ev in subs:
            try:
                loop.call_soon_threadsafe(ev.set)
            except RuntimeError:        # the loop is closed
                pass

    def _set_live(self, jid: str, progress: float | None = None, message: str | None = None,
                  reset: bool = False) -> None:
        """The running job's progress (never going back, unless ``reset``: a job started again)."""
        with self.lock:
            live = self.live.setdefault(jid, _Live())
            if progress is not None:
                live.progress = progress if reset else max(live.progress, progress)
            if message is not None:
                live.message = message
            write = time.monotonic() - live.db_written >= PROGRESS_DB_INTERVAL_S
            if write:
                live.db_written = time.monotonic()
        if write:
            self.store.execute("UPDATE jobs SET progress=?, message=? WHERE id=? AND status='running'",
                               (live.progress, live.message, jid))
        self._notify(jid)

    def _finish(self, jid: str, status: str, error: str | None, message: str | None = None,
                model: dict | None = None) -> None:
        now = time.time()
        with self.store.transaction() as db:
            if model is not None:
                self.models.insert(db, model["model_id"], model["name"], jid, model["method"],
                                   model["trial_ids"], model["summary"])
            db.execute("UPDATE jobs SET status=?, error=?, message=?, finished_at=?, model_id=?, "
                       "progress=CASE WHEN ?='done' THEN 1.0 ELSE progress END WHERE id=?",
                       (status, error, message, now, model["model_id"] if model else None, status, jid))
        if status != "done" and self.live.get(jid) is not None:
            self.store.execute("UPDATE jobs SET progress=? WHERE id=?", (self.live[jid].progress, jid))
        self._notify(jid)

    # -- the monitor thread ---------------------------------------------------------------
    def _monitor(self) -> None:
        while not self._stop.is_set():
            try:
                while self.abandoned:
                    self.executor.abandon(self.abandoned.pop())
                self.executor.tick()
                self._drain(timeout=0.2)
                self._check_running()
                self._start_waiting()
            except Exception:  # noqa: BLE001 - the monitor must survive one bad event
                log.exception("identification monitor")
                time.sleep(0.5)

    def _drain(self, timeout: float) -> None:
        """Read what the executor's workers sent (waits at most ``timeout``)."""
        with self.lock:
            handles = {jid: r.handle for jid, r in self.running.items()}
        for msg in self.executor.poll(handles, timeout):
            self._handle(*msg)

    def _handle(self, jid: str, kind: str, payload: dict) -> None:
        with self.lock:
            r = self.running.get(jid)
        if r is None or r.final:
            return
        if kind == "progress":
            self._set_live(jid, payload["fraction"], payload["message"])
            return
        if kind == "started":             # a (Dask) worker took the job; again after a lost worker
            attempt = int(payload.get("attempt", 1))
            again = f" (attempt {attempt}: the worker that ran it before was lost)" if attempt > 1 else ""
            self._set_live(jid, 0.0 if attempt > 1 else None, f"running on {payload.get('worker')}{again}",
                           reset=attempt > 1)
            return
        r.final = True
        job = self.get(jid)
        if kind == "done":
            self._set_live(jid, 1.0, "done")
            self._finish(jid, "done", None, "done", model={**payload, "method": job["method"],
                                                          "trial_ids": job["trial_ids"]})
        elif kind == "cancelled":
            self._finish(jid, "cancelled", None, "cancelled")
        else:
            self._finish(jid, "failed", payload.get("error") or "failed", "failed")

    def _check_running(self) -> None:
        now = time.monotonic()
        with self.lock:
            items = list(self.running.items())
        ex = self.executor
        for jid, r in items:
            alive = ex.alive(r.handle)
            if alive and not r.final and r.cancel_deadline is not None and now > r.cancel_deadline:
                what = ex.terminate(r.handle)
                r.final = True
                self._finish(jid, "cancelled", None, f"cancelled ({what})")
                alive = False
            if alive:
                continue
            if r.dead_since is None:
                r.dead_since = now
            if not r.final and now - r.dead_since < DEAD_GRACE_S:
                continue
            ex.reap(r.handle)
            shutil.rmtree(self.models.dir / f".tmp-{model_id_for(jid)}", ignore_errors=True)   # what a killed worker left
            if not r.final:
                r.final = True
                if r.cancel_requested:
                    self._finish(jid, "cancelled", None, "cancelled")
                else:
                    self._finish(jid, "failed", ex.exit_text(r.handle), "failed")
            with self.lock:
                self.running.pop(jid, None)
                live = self.live.get(jid)
                if live is not None and not live.subscribers:
                    self.live.pop(jid, None)

    def _start_waiting(self) -> None:
        while True:
            with self.lock:               # held through the launch: a cancel sees the job queued or running
                if not self.waiting or len(self.running) >= self.executor.capacity():
                    return
                jid = self.waiting.popleft()
                job = self.get(jid)
                if job is None or job["status"] != "queued":
                    continue
                self._launch(job)

    def _launch(self, job: dict) -> None:
        jid = job["id"]
        row = self.store.one("SELECT options_json FROM jobs WHERE id = ?", (jid,))
        opts, why = stored_options(row["options_json"]) if row else (None, "the job is gone")
        if opts is None:                  # never run on options that were not validated
            self._finish(jid, "failed", why, "failed")
            return
        base_id, options = opts.base_model_id, opts.ident_options()
        trials, held_out = [], []
        for ids, files, what in ((job["trial_ids"], trials, "trial"),
                                 (job["held_out_trial_ids"], held_out, "held-out trial")):
            for tid in ids:
                rec = self.trials.get(tid)
                if rec is None or not self.trials.file_path(rec).exists():
                    self._finish(jid, "failed", f"{what} {tid} is no longer stored (deleted after the job "
                                                 "was accepted)", "failed")
                    return
                files.append((tid, str(self.trials.file_path(rec)), rec["filename"]))
        base_path = None
        if base_id and base_id != "default":
            base_path = self.models.model_path(base_id)
            if base_path is None:
                self._finish(jid, "failed", f"base model {base_id} is not stored", "failed")
                return
            base_path = str(base_path)
        spec = {"id": jid, "method": job["method"], "options": options, "trials": trials, "held_out": held_out,
                "models_dir": str(self.models.dir), "function": self.settings.ident_function,
                "base_model_path": base_path,
                "online": opts.compare_online.model_dump() if opts.compare_online is not None else None}
        with self.lock:
            self.live.setdefault(jid, _Live()).progress = 0.0
        self.store.execute("UPDATE jobs SET status='running', started_at=?, progress=0, message=?, executor=? "
                           "WHERE id=?", (time.time(), f"starting on the {self.executor.name} executor",
                                          self.executor.name, jid))
        try:
            handle = self.executor.launch(jid, spec)
        except Exception as e:  # noqa: BLE001
            self._finish(jid, "failed", f"could not start the job on the {self.executor.name} executor: "
                                        f"{type(e).__name__}: {e}", "failed")
            return
        with self.lock:
            self.running[jid] = _Running(handle, time.monotonic())
        self._notify(jid)
