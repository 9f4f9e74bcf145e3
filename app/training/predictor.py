"""The predictor: where each watched craft will be in 30 s and 60 s if its controls stay as they are.

Integrated ahead by the server with the session's own model object (``session.model``, the one
the physics steps), from the latest state the server has (the physics process's last frame), with
the actuators moving on toward the present command at their rates (``sim.integrate.actuate``) and
the session's mean wind of now held (gusts and the instructor's scheduled changes are not
foreseen: a real predictor does not know them either).  RK4 with ``STEP_S`` steps: about 4 ms of
CPU for one craft with the scalar derivative; groups of ``BATCH_MIN`` or more sessions of one
model use its vectorised ``deriv_batch``.

A thread of the server runs it at ``settings.predictor_hz`` (default 1 Hz): it takes the watched
sessions' numbers (``request``) and has a ``PredictorWorker`` process integrate them
(``settings.predictor_process``, the default), never the physics process, so it cannot delay a
tick.  The worker has its own GIL: integrating 100 crafts in a thread of the server (the stalls came
every 1.3-1.5 s: 1 s of wait plus the run) held up the event loop's WebSocket traffic each time,
and the command-to-state p99 of 100 sessions was 200-340 ms against 36-38 ms without the
predictor (bench/bench_load.py, docs/benchmarks.md).
The worker's model is rebuilt from the session model's file dict, as the physics process's is.
Only sessions somebody watches (a WebSocket subscriber) are predicted; the result goes to their
subscribers as a ``predictor`` message (docs/protocol.md).
"""
from __future__ import annotations

import json
import logging
import math
import multiprocessing as mp
import os
import threading
import time

import numpy as np

from sim.integrate import DEFAULT_ACTUATORS, Actuators, actuate, rk4_step, rk4_step_batch

from .sessions import _actuate_batch

log = logging.getLogger("acv.predictor")

HORIZON_S = 60.0
STEP_S = 0.5            # RK4 step [s]; 30 s ahead agrees with a 0.02 s integration within ~1 m
POINT_S = 2.0           # spacing of the points sent [s]
BATCH_MIN = 32          # from this many sessions of one model, the vectorised derivative is cheaper


def held_wind(session) -> tuple:
    """(speed, from [rad]) of the session's mean wind now (no gusts, no future events)."""
    try:
        spd, frm, _, _ = session.wind.mean_at(session.t - session.wind_t0)
        return float(spd), float(frm)
    except Exception:   # noqa: BLE001 -- a wind object without mean_at: the last step's wind
        return tuple(session.snapshot()["wind"])


def predict(model, x, act, cmd, wind, horizon_s: float = HORIZON_S, step_s: float = STEP_S,
            point_s: float = POINT_S, actuators: Actuators = DEFAULT_ACTUATORS,
            yield_gil: bool = False) -> np.ndarray:
    """States (n_points, 6) at t = 0, point_s, ..., horizon_s ahead (scalar derivative)."""
    n = int(round(horizon_s / step_s))
    every = max(1, int(round(point_s / step_s)))
    x, act = tuple(map(float, x)), tuple(map(float, act))
    out = [x]
    f = model.deriv
    for k in range(1, n + 1):
        act = actuate(act, cmd, step_s, actuators)
        x = rk4_step(f, x, act, wind, step_s)
        if k % every == 0:
            out.append(x)
        if yield_gil:
            time.sleep(0)
    return np.array(out)


def predict_batch(model, X, A, Cmd, W, horizon_s: float = HORIZON_S, step_s: float = STEP_S,
                  point_s: float = POINT_S, actuators: Actuators = DEFAULT_ACTUATORS,
                  yield_gil: bool = False) -> np.ndarray:
    """The same for a batch: X (6, N), A, Cmd (4, N), W (2, N) -> (n_points, 6, N)."""
    n = int(round(horizon_s / step_s))
    every = max(1, int(round(point_s / step_s)))
    X, A = np.array(X, dtype=float), np.array(A, dtype=float)
    Cmd, W = np.array(Cmd, dtype=float), np.array(W, dtype=float)
    out = [X]
    for k in range(1, n + 1):
        A = _actuate_batch(A, Cmd, step_s, actuators)
        X = rk4_step_batch(model.deriv_batch, X, A, W, step_s)
        if k % every == 0:
            out.append(X)
        if yield_gil:
            time.sleep(0)
    return np.array(out)


def message(session_id: str, t_s: float, states: np.ndarray, point_s: float = POINT_S) -> dict:
    """The ``predictor`` message of one session's predicted states (n_points, 6)."""
    def at(k):
        s = states[min(k, len(states) - 1)]
        return {"t_ahead_s": round(min(k, len(states) - 1) * point_s, 3), "x_m": round(float(s[0]), 2),
                "y_m": round(float(s[1]), 2), "heading_deg": round(math.degrees(float(s[2])) % 360.0, 2)}
    finite = np.isfinite(states).all(axis=1)
    states = states[: int(np.argmin(finite)) if not finite.all() else len(states)]
    return {"type": "predictor", "session_id": session_id, "t_s": round(float(t_s), 3),
            "dt_s": point_s, "horizon_s": round((len(states) - 1) * point_s, 3),
            "points": [[round(float(s[0]), 2), round(float(s[1]), 2)] for s in states],
            "at_30s": at(int(round(30.0 / point_s))), "at_60s": at(int(round(60.0 / point_s)))}


def request(session) -> tuple | None:
    """What the integration needs of one session, as plain numbers: (session id, t [s], state
    (x, y, psi, u, v, r), actuators (4), command (4), held wind (speed, from)); None for a session
    that cannot be predicted (diverged, or no model)."""
    if getattr(session, "diverged", None) or getattr(session, "model", None) is None:
        return None
    sn = session.snapshot()
    return (session.id, sn["t"], (sn["x"], sn["y"], sn["psi"], sn["u"], sn["v"], sn["r"]),
            tuple(sn["act"]), tuple(sn["cmd"]), held_wind(session))


def predict_requests(models: dict, reqs: list, actuators: Actuators = DEFAULT_ACTUATORS,
                     yield_gil: bool = False) -> list[dict]:
    """``predictor`` messages of requests ``(model key, request(session))``, ``models``: key -> model
    object.  Pure: the same numbers give the same messages wherever it runs."""
    groups: dict = {}
    for key, rq in reqs:
        groups.setdefault(key, []).append(rq)
    out = []
    for key, group in groups.items():
        model = models[key]
        if len(group) >= BATCH_MIN and hasattr(model, "deriv_batch"):
            X, A, C, W = (np.array([rq[i] for rq in group], dtype=float).T for i in (2, 3, 4, 5))
            P = predict_batch(model, X, A, C, W, actuators=actuators, yield_gil=yield_gil)
            per = [P[:, :, j] for j in range(len(group))]
        else:
            per = [predict(model, rq[2], rq[3], rq[4], rq[5], actuators=actuators, yield_gil=yield_gil)
                   for rq in group]
        out += [message(rq[0], rq[1], states) for rq, states in zip(group, per)]
    return out


def predict_sessions(sessions, actuators: Actuators = DEFAULT_ACTUATORS, yield_gil: bool = False) -> list[dict]:
    """``predictor`` messages of the given sessions (Session or RemoteSession objects), here."""
    models, reqs = {}, []
    for s in sessions:
        rq = request(s)
        if rq is not None:
            models[id(s.model)] = s.model
            reqs.append((id(s.model), rq))
    return predict_requests(models, reqs, actuators, yield_gil)


# -- the worker process ----------------------------------------------------------------------
_WORKER_MODELS: dict = {}          # in the worker: model key -> model object


def _worker_init(nice: int, parent_pid: int) -> None:
    from ..core.children import watch_parent_thread
    watch_parent_thread(parent_pid)          # a killed server leaves no worker behind
    if nice:
        try:
            os.nice(nice)
        except OSError:
            pass


def _worker_predict(new_models: dict, reqs: list, actuators: Actuators) -> list[tuple[str, str]]:
    """In the worker process: take the models it has not seen yet (key -> model dict), predict,
    and give back (session id, message as JSON text)."""
    from sim.modelfile import model_from_dict
    for key, d in new_models.items():
        _WORKER_MODELS[key] = model_from_dict(d)
    return [(m["session_id"], json.dumps(m, separators=(",", ":")))
            for m in predict_requests(_WORKER_MODELS, reqs, actuators)]


class PredictorWorker:
    """The integration in a process of its own (spawned on first use, niceness ``nice`` above the
    server's): the server's GIL is never held by it, so the event loop's WebSocket traffic and the
    physics frames are not held up behind it.  Each model goes to the worker once (as its model
    file dict); a worker that died is started again on the next run and gets every model anew."""

    def __init__(self, nice: int = 5, timeout_s: float = 30.0):
        self.nice, self.timeout_s = nice, timeout_s
        self._pool = None
        self._sent: dict[int, tuple[str, object]] = {}     # id(model) -> (key, model): the model is held, so
        self.restarts = 0                                   # its id is not reused while it is known

    def _key(self, model, new: dict) -> str:
        got = self._sent.get(id(model))
        if got is None:
            from sim.modelfile import model_to_dict
            got = (f"m{len(self._sent)}", model)
            self._sent[id(model)] = got
            new[got[0]] = model_to_dict(model)
        return got[0]

    MAX_MODELS = 64          # models held for the worker; beyond, the worker starts afresh

    def _ensure(self):
        if len(self._sent) > self.MAX_MODELS:
            self.close()
        if self._pool is None:
            from concurrent.futures import ProcessPoolExecutor
            self._pool = ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("spawn"),
                                             initializer=_worker_init, initargs=(self.nice, os.getpid()))
            self._sent.clear()
        return self._pool

    def warm(self) -> None:
        """Start the worker and have it import what it integrates with (before the first run)."""
        try:
            self._ensure().submit(_worker_predict, {}, [], DEFAULT_ACTUATORS).result(self.timeout_s)
        except Exception as e:  # noqa: BLE001 -- the first run tries again
            log.warning("the predictor's worker did not start: %s", e)
            self.close()

    def run(self, sessions, actuators: Actuators) -> list[tuple[str, str]]:
        from concurrent.futures.process import BrokenProcessPool
        pool = self._ensure()
        new: dict = {}
        reqs = []
        for s in sessions:
            rq = request(s)
            if rq is not None:
                reqs.append((self._key(s.model, new), rq))
        if not reqs:
            return []
        try:
            return pool.submit(_worker_predict, new, reqs, actuators).result(self.timeout_s)
        except (BrokenProcessPool, TimeoutError, OSError) as e:
            log.warning("the predictor's worker failed (%s: %s): it starts again on the next run",
                        type(e).__name__, e)
            self.close()
            self.restarts += 1
            return []

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None


class Predictor:
    """A thread: every 1/hz seconds, the predictor messages of the watched sessions to the hub,
    integrated in a ``PredictorWorker`` process (``worker=None``: in this thread, yielding the GIL
    between RK4 steps)."""

    def __init__(self, manager, hub, hz: float = 1.0, worker: PredictorWorker | None = None):
        self.manager, self.hub, self.hz = manager, hub, float(hz)
        self.worker = worker
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.runs = 0
        self.run_s = 0.0

    def start(self) -> None:
        if self.hz <= 0:
            return
        self._thread = threading.Thread(target=self._run, name="acv-predictor", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)
        if self.worker is not None:
            self.worker.close()

    def _run(self) -> None:
        period = 1.0 / self.hz
        if self.worker is not None:
            self.worker.warm()
        t_next = time.monotonic()
        while True:                              # at a fixed rate: every period from the start
            t_next += period
            if self._stop.wait(max(0.0, t_next - time.monotonic())):
                break
            if time.monotonic() - t_next > period:          # far behind: do not burst
                t_next = time.monotonic()
            t0 = time.perf_counter()
            try:
                self.run_once()
            except Exception:   # noqa: BLE001 -- the predictor must never take the service down
                log.exception("prediction failed")
            self.runs += 1
            self.run_s += time.perf_counter() - t0

    def run_once(self) -> int:
        watched = [self.manager.get(sid) for sid in list(self.hub.subscribers)]
        watched = [s for s in watched if s is not None]
        if not watched:
            return 0
        actuators = getattr(self.manager, "actuators", DEFAULT_ACTUATORS)
        if self.worker is not None:
            out = self.worker.run(watched, actuators)
        else:
            out = [(m["session_id"], json.dumps(m, separators=(",", ":")))
                   for m in predict_sessions(watched, actuators, yield_gil=True)]
        self.hub.publish_side(out)
        return len(out)

    def info(self) -> dict:
        return {"hz": self.hz, "runs": self.runs, "in_process": self.worker is None,
                "worker_restarts": self.worker.restarts if self.worker is not None else 0,
                "run_ms_mean": round(1e3 * self.run_s / self.runs, 3) if self.runs else None}
