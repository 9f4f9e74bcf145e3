"""Identification jobs on a Dask cluster (``ACV_DASK_SCHEDULER`` / ``--dask-scheduler``).

The only module of the service that imports ``distributed`` (``pip install -e '.[cluster]'``);
jobs.py loads it through executors.make_executor only when the setting is given.  The workers
need the project installed (the same image or ``pip install -e '.[cluster]'``) and nothing else:
no shared disk.

- **Data, not paths.**  ``launch`` reads the trial files (and a stored base model) in the service
  and sends their bytes with the task; the task returns the model directory's files as bytes
  (model.json, result.json, report.md, report.json, figures/...), which the service writes into
  ``<models_dir>/.tmp-<model id>`` and renames to ``<models_dir>/<model id>``.
- **Progress** through Dask's structured events: the task calls ``Worker.log_event(TOPIC, ...)``
  ("started" with its worker, pid; then "progress"); the service's client subscribes to the
  topic (``Client.subscribe_topic``) and the monitor thread reads what the handler queued.
- **Cancellation** through a ``distributed.Event`` per job (``cancel_event_name``): the service
  sets it; a thread in the task waits on it and sets the ``threading.Event`` that the
  identification checks (its ``cancel`` hook).  When the task has not ended ``settings.ident_cancel_grace_s`` (default 5 s)
  after, the job is marked cancelled and its future released (a thread on a Dask worker cannot
  be killed; it ends at its next check).
- **A lost worker.**  The scheduler runs the task again on another worker (a new "started"
  event: the job's record says "attempt 2", its progress starts again) until
  ``distributed.scheduler.allowed-failures`` (3) workers have died with it: then the future's
  KilledWorker fails the job, saying so.  A job whose cluster has had no worker for
  ``NO_WORKER_FAIL_S`` fails; a lost scheduler connection fails the running jobs.
- **Capacity**: jobs run at once = the cluster's worker threads (asked every
  ``CAPACITY_REFRESH_S``); the others stay queued in the service (the same queue and limit as
  the local executor).  Unreachable scheduler: no job starts, and the service retries the
  connection every ``CONNECT_RETRY_S``.
"""
from __future__ import annotations

import json
import logging
import os
import queue
import secrets
import shutil
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import distributed

from .runner import internal_error, model_id_for, run_job

log = logging.getLogger("acv.jobs.dask")

TOPIC = "acv-ident-jobs"
CONNECT_RETRY_S = 5.0
CONNECT_TIMEOUT_S = 5.0
CAPACITY_REFRESH_S = 2.0
NO_WORKER_FAIL_S = 60.0
RESULT_TIMEOUT_S = 60.0


def cancel_event_name(jid: str) -> str:
    return f"acv-ident-cancel-{jid}"


# -- the task (runs on a Dask worker) --------------------------------------------------------------
def _files(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def dask_job(job: dict, topic: str = TOPIC) -> tuple[str, dict, dict]:
    """One identification job on a Dask worker: runner.run_job with the trials as bytes; returns
    (kind, payload, files of the model directory if done).  Progress and "started" go out as
    structured events on ``topic``; the job's ``distributed.Event`` is its cancel."""
    import tempfile
    worker = distributed.get_worker()
    client = distributed.get_client()
    jid = job["id"]

    def send(kind, payload):
        worker.log_event(topic, {"job": jid, "kind": kind, "payload": payload})

    send("started", {"worker": worker.address, "pid": os.getpid(), "host": socket.gethostname()})
    cancel, ended = threading.Event(), threading.Event()
    flag = distributed.Event(cancel_event_name(jid), client=client)

    def watch():
        while not ended.is_set():
            try:
                if flag.wait(timeout=0.5):
                    cancel.set()
                    return
            except Exception:  # noqa: BLE001 - a lost scheduler: the task's result is lost anyway
                if ended.wait(1.0):
                    return

    threading.Thread(target=watch, name=f"acv-cancel-{jid}", daemon=True).start()
    try:
        with tempfile.TemporaryDirectory(prefix="acv-ident-") as d:
            out_dir = Path(d) / "model"
            try:
                kind, payload = run_job(job, send, cancel, out_dir)
            except Exception as e:  # noqa: BLE001 - every failure is reported
                log.exception("identification job %s", jid)
                return "failed", internal_error(e), {}
            return kind, payload, _files(out_dir) if kind == "done" else {}
    finally:
        ended.set()


# -- the service side ------------------------------------------------------------------------------
@dataclass
class _DaskJob:
    jid: str
    future: object
    models_dir: Path
    attempts: int = 0
    worker: str | None = None
    pid: int | None = None
    collected: bool = False
    cancel_sent: bool = False
    dead_reason: str | None = None


class DaskExecutor:
    name = "dask"

    def __init__(self, address: str):
        self.address = address
        self.client = None
        self.events: queue.Queue = queue.Queue()
        self.lock = threading.Lock()
        self.to_cancel: set[str] = set()         # set by request_cancel (any thread), sent by tick
        self._next_connect = 0.0
        self._threads, self._threads_at = 0, 0.0
        self._no_workers_since: float | None = None
        self.last_error: str | None = None

    # -- connection, capacity ------------------------------------------------------------------
    def start(self) -> None:
        pass                                      # connected by the monitor thread (tick)

    def stop(self) -> None:
        if self.client is not None:
            try:
                self.client.close(timeout=3)
            except Exception:  # noqa: BLE001
                pass
            self.client = None

    def _connect(self) -> None:
        try:
            self.client = distributed.Client(self.address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
            self.client.subscribe_topic(TOPIC, self._on_event)
            self.last_error = None
            log.warning("identification jobs run on the Dask scheduler %s", self.address)
        except Exception as e:  # noqa: BLE001 - the service runs on; no job starts until it connects
            self.client = None
            self._next_connect = time.monotonic() + CONNECT_RETRY_S
            if self.last_error is None:
                log.warning("cannot reach the Dask scheduler %s (%s: %s); retrying every %.0f s",
                            self.address, type(e).__name__, e, CONNECT_RETRY_S)
            self.last_error = f"{type(e).__name__}: {e}"

    def _on_event(self, event) -> None:          # the client's event loop thread
        _, msg = event
        if isinstance(msg, dict):
            self.events.put(msg)

    def tick(self) -> None:
        if self.client is None:
            if time.monotonic() >= self._next_connect:
                self._connect()
            return
        with self.lock:
            names, self.to_cancel = list(self.to_cancel), set()
        for jid in names:
            self._set_cancel(jid)

    def _set_cancel(self, jid: str) -> None:
        try:
            distributed.Event(cancel_event_name(jid), client=self.client).set()
        except Exception as e:  # noqa: BLE001
            log.warning("could not cancel job %s on the Dask scheduler: %s", jid, e)

    def capacity(self) -> int:
        if self.client is None:
            return 0
        now = time.monotonic()
        if now - self._threads_at >= CAPACITY_REFRESH_S:
            self._threads_at = now
            try:
                self._threads = int(sum(self.client.nthreads().values()))
            except Exception:  # noqa: BLE001 - the scheduler is unreachable: start nothing
                self._threads = 0
            if self._threads == 0:
                self._no_workers_since = self._no_workers_since or now
            else:
                self._no_workers_since = None
        return self._threads

    # -- jobs ------------------------------------------------------------------------------------
    def launch(self, jid: str, spec: dict) -> _DaskJob:
        if self.client is None:
            raise RuntimeError(f"not connected to the Dask scheduler {self.address}")
        job = {k: v for k, v in spec.items() if k not in ("models_dir", "base_model_path")}
        for part in ("trials", "held_out"):
            job[part] = [(tid, Path(p).read_bytes(), name) for tid, p, name in spec.get(part) or []]
        if spec.get("base_model_path"):
            job["base_model"] = json.loads(Path(spec["base_model_path"]).read_text())
        # a job queued again by a clean stop kept the event its stop set (which ended the task it
        # had then): this run starts uncancelled
        distributed.Event(cancel_event_name(jid), client=self.client).clear()
        future = self.client.submit(dask_job, job, TOPIC, key=f"acv-ident-{jid}-{secrets.token_hex(3)}",
                                    pure=False)
        future.add_done_callback(lambda f: self.events.put({"job": jid, "kind": "_finished"}))
        return _DaskJob(jid, future, Path(spec["models_dir"]))

    def request_cancel(self, h: _DaskJob) -> None:
        with self.lock:
            self.to_cancel.add(h.jid)
        h.cancel_sent = True

    def terminate(self, h: _DaskJob) -> str:
        if self.client is not None:
            self._set_cancel(h.jid)
            try:
                h.future.cancel()
            except Exception:  # noqa: BLE001
                pass
        h.collected = True
        return "the Dask task was released; its worker thread stops at its next check"

    def poll(self, handles: dict, timeout: float) -> list:
        out = []
        try:
            msgs = [self.events.get(timeout=timeout)]
        except queue.Empty:
            return out
        while True:
            try:
                msgs.append(self.events.get_nowait())
            except queue.Empty:
                break
        for m in msgs:
            h = handles.get(m.get("job"))
            if h is None or h.collected:
                continue                           # another service's job, or one already ended
            kind, payload = m.get("kind"), m.get("payload") or {}
            if kind == "started":
                h.attempts += 1
                h.worker, h.pid = payload.get("worker"), payload.get("pid")
                out.append((h.jid, "started", {"worker": h.worker, "pid": h.pid, "attempt": h.attempts}))
            elif kind == "progress":
                out.append((h.jid, "progress", payload))
            elif kind == "_finished":
                out.append(self._collect(h))
        return out

    def _collect(self, h: _DaskJob) -> tuple:
        """The finished future's outcome; a done job's files written into the model store."""
        h.collected = True
        f = h.future
        if f.status == "cancelled":
            return h.jid, "failed", {"error": "the Dask scheduler dropped the job (the service lost its "
                                              f"connection to {self.address}, or the task was cancelled there)"}
        if f.status == "error":
            e = f.exception(timeout=RESULT_TIMEOUT_S)
            if type(e).__name__ == "KilledWorker":
                return h.jid, "failed", {"error": f"the Dask workers running the job died ({e.allowed_failures + 1} "
                                                  f"times, last {getattr(e.last_worker, 'address', e.last_worker)}); "
                                                  "it is not run again"}
            return h.jid, "failed", {"error": f"the Dask worker could not run the job: {type(e).__name__}: {e}"}
        try:
            kind, payload, files = f.result(timeout=RESULT_TIMEOUT_S)
        except Exception as e:  # noqa: BLE001
            return h.jid, "failed", {"error": f"the job's result did not come back from the Dask cluster: "
                                              f"{type(e).__name__}: {e}"}
        if kind != "done":
            return h.jid, kind, payload
        mid = model_id_for(h.jid)
        tmp = h.models_dir / f".tmp-{mid}"
        try:
            shutil.rmtree(tmp, ignore_errors=True)
            for rel, data in files.items():
                p = tmp / rel
                if p.resolve().parent != tmp.resolve() and tmp.resolve() not in p.resolve().parents:
                    raise ValueError(f"a result file outside the model directory: {rel!r}")
                p.parent.mkdir(parents=True, exist_ok=True)
                with open(p, "wb") as fh:
                    fh.write(data)
                    fh.flush()
                    os.fsync(fh.fileno())
            os.replace(tmp, h.models_dir / mid)
        except (OSError, ValueError) as e:
            shutil.rmtree(tmp, ignore_errors=True)
            return h.jid, "failed", {"error": f"the model could not be stored: {e}"}
        return h.jid, "done", payload

    def alive(self, h: _DaskJob) -> bool:
        if h.collected:
            return False
        if self.client is None:
            h.dead_reason = f"the service lost its connection to the Dask scheduler {self.address}"
            return False
        if self._no_workers_since is not None and time.monotonic() - self._no_workers_since > NO_WORKER_FAIL_S:
            h.dead_reason = (f"the Dask cluster {self.address} has had no worker for {NO_WORKER_FAIL_S:.0f} s "
                             "(the job's worker was lost and none took it over)")
            try:
                h.future.cancel()
            except Exception:  # noqa: BLE001
                pass
            return False
        return True

    def exit_text(self, h: _DaskJob) -> str:
        return h.dead_reason or f"the Dask task ended without a result ({h.future.status})"

    def info(self, h: _DaskJob) -> dict:
        return {"dask_scheduler": self.address, "dask_worker": h.worker, "worker_pid": h.pid,
                "attempt": h.attempts}

    def reap(self, h: _DaskJob, timeout: float = 0.1) -> None:
        if h.cancel_sent and h.future.done() and self.client is not None:
            try:                                   # the task has ended: the event may go
                distributed.Event(cancel_event_name(h.jid), client=self.client).clear()
            except Exception:  # noqa: BLE001
                pass

    def abandon(self, jid: str) -> None:
        with self.lock:
            self.to_cancel.add(jid)
