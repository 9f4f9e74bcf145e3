"""Where identification jobs run: the executors the JobManager (jobs.py) drives.

``make_executor(settings)``: a ``DaskExecutor`` (app/identification/dask_executor.py, the only
module that imports ``distributed``) when ``settings.dask_scheduler`` names a scheduler, else a
``LocalExecutor``: worker processes of this machine (the default, as before).

Every executor has, all called from the JobManager's monitor thread unless said otherwise:

- ``name`` ("local" or "dask"), stored in the job's record when it starts;
- ``start()`` / ``stop()``; ``tick()`` once per monitor round (connecting, housekeeping);
- ``capacity()``: jobs it may run at once now (the JobManager keeps the others queued);
- ``launch(jid, spec) -> handle`` (raises when it cannot start the job); ``spec`` as for
  ``runner.run_job`` with each trial as a path, plus models_dir;
- ``request_cancel(handle)`` (any thread: the job stops at its next check);
- ``terminate(handle) -> str`` (the cancel grace has passed, or the service stops): what was done;
- ``poll(handles, timeout) -> [(jid, kind, payload)]``: progress, "started" (a worker took the
  job: {worker, pid, attempt}) and the outcomes (done, failed, cancelled); waits at most
  ``timeout``.  A "done" job's model directory is in ``<models_dir>/<model_id>`` before it is
  reported;
- ``alive(handle)``; ``exit_text(handle)``: why a job that is not alive gave no outcome;
- ``info(handle) -> dict``: what the job's record shows while it runs (worker_pid, ...);
- ``reap(handle)``: after the job's end; ``abandon(jid)``: a job a dead service left running
  (recovery at start), so that nothing keeps working on it.
"""
from __future__ import annotations

import multiprocessing as mp
import multiprocessing.connection as mp_connection
import os
import shutil
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from ..core.children import watch_parent_thread
from .runner import internal_error, model_id_for, run_job

WORKER_NICE = 10   # identification workers run at a lower CPU priority than the server


def make_executor(settings):
    if settings.dask_scheduler:
        from .dask_executor import DaskExecutor
        return DaskExecutor(settings.dask_scheduler)
    return LocalExecutor(settings.ident_workers)


# -- local worker processes ------------------------------------------------------------------
def idle_priority() -> str:
    """SCHED_IDLE for this process where the system has it: the worker takes the CPU only when
    the real-time loop, the server, the clients and a browser do not want it (a niceness of 10
    still took enough of a 2-core machine to double the command-to-state p99 of 100 sessions).
    Lowering a process's priority needs no privilege.  Returns the policy in force."""
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        return "idle"
    except (AttributeError, OSError):
        return "normal"


def worker_main(job: dict, out, cancel, parent_pid: int) -> None:
    """Run one identification job in a child process (runner.run_job), its model directory first
    in ``<models_dir>/.tmp-<model id>``, renamed to ``<models_dir>/<model id>`` when done.  ``out``
    is the sending end of the job's own pipe: (job_id, kind, payload) tuples, progress
    {fraction, message}, then one of done {model_id, name, summary}, failed {error}, cancelled {}."""
    try:
        # niceness WORKER_NICE whatever the server's (it asks for -10: then +20), so that the
        # workers stay below the real-time loop, the server and a browser on the same machine
        os.nice(max(0, WORKER_NICE - os.nice(0)))
    except OSError:
        pass
    idle_priority()
    watch_parent_thread(parent_pid)
    jid = job["id"]
    models_dir = Path(job["models_dir"])
    tmp = models_dir / f".tmp-{model_id_for(jid)}"
    try:
        shutil.rmtree(tmp, ignore_errors=True)
        kind, payload = run_job(job, lambda k, p: out.send((jid, k, p)), cancel, tmp)
        if kind == "done":
            os.replace(tmp, models_dir / payload["model_id"])
        out.send((jid, kind, payload))
    except BaseException as e:  # noqa: BLE001 - every failure is reported, never a silent death
        traceback.print_exc()
        out.send((jid, "failed", internal_error(e)))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        out.close()


@dataclass
class _LocalJob:
    jid: str
    proc: object
    cancel: object
    conn: object = None


class LocalExecutor:
    """Each job one ``multiprocessing`` process of the 'spawn' context (``workers`` at once): its
    own pipe for the messages, a shared Event as ``cancel``; terminate() ends the process."""

    name = "local"

    def __init__(self, workers: int):
        self.workers = workers
        self.ctx = mp.get_context("spawn")

    def start(self) -> None:
        pass

    def stop(self) -> None:
        pass

    def tick(self) -> None:
        pass

    def capacity(self) -> int:
        return self.workers

    def launch(self, jid: str, spec: dict) -> _LocalJob:
        cancel = self.ctx.Event()
        reader, writer = self.ctx.Pipe(duplex=False)
        proc = self.ctx.Process(target=worker_main, args=(spec, writer, cancel, os.getpid()),
                                name=f"acv-ident-{jid}", daemon=True)
        try:
            proc.start()
        except BaseException:
            reader.close()
            raise
        finally:
            writer.close()                    # the child has its own copy
        return _LocalJob(jid, proc, cancel, reader)

    def request_cancel(self, h: _LocalJob) -> None:
        h.cancel.set()

    def terminate(self, h: _LocalJob) -> str:
        h.cancel.set()
        h.proc.terminate()
        return "the worker was terminated"

    def poll(self, handles: dict, timeout: float) -> list:
        """What the workers sent (each job has its own pipe, so a worker terminated while sending
        cannot block the others)."""
        conns = {h.conn: h for h in handles.values() if h.conn is not None}
        if not conns:
            time.sleep(timeout)
            return []
        out = []
        for c in mp_connection.wait(list(conns), timeout=timeout):
            try:
                while c.poll():
                    out.append(c.recv())
            except (EOFError, OSError):        # the worker has closed its end (or died)
                c.close()
                conns[c].conn = None
        return out

    def alive(self, h: _LocalJob) -> bool:
        return h.proc.is_alive()

    def exit_text(self, h: _LocalJob) -> str:
        return f"the worker process ended without a result (exit code {h.proc.exitcode})"

    def info(self, h: _LocalJob) -> dict:
        return {"worker_pid": h.proc.pid}

    def reap(self, h: _LocalJob, timeout: float = 0.1) -> None:
        h.proc.join(timeout)
        if h.proc.is_alive() and timeout > 1:
            h.proc.kill()
            h.proc.join(2)

    def abandon(self, jid: str) -> None:
        pass                               # a worker whose parent died has exited by itself
