"""The predictor: where each watched craft will be in 30 s and 60 s if its controls stay as they are.

Integrated ahead by the server with the session's own model object (``session.model``, the one
the physics steps), from the latest state the server has (the physics process's last frame), with
the actuators moving on toward the present command at their rates (``sim.integrate.actuate``) and
the session's mean wind of now held (gusts and the instructor's scheduled changes are not
foreseen: a real predictor does not know them either).  RK4 with ``STEP_S`` steps: about 4 ms of
CPU for one craft with the scalar derivative; groups of ``BATCH_MIN`` or more sessions of one
model use its vectorised ``deriv_batch``.

It runs in a thread of the server process at ``settings.predictor_hz`` (default 1 Hz), never in
the physics process, so it cannot delay a tick; between RK4 steps it yields the GIL
(``time.sleep(0)``) so that the event loop's WebSocket traffic is not held up behind it.  Only
sessions somebody watches (a WebSocket subscriber) are predicted; the result goes to their
subscribers as a ``predictor`` message (docs/protocol.md).
"""
from __future__ import annotations

import json
import logging
import math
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


def predict_sessions(sessions, actuators: Actuators = DEFAULT_ACTUATORS, yield_gil: bool = False) -> list[dict]:
    """``predictor`` messages of the given sessions (Session or RemoteSession objects)."""
    groups: dict[int, list] = {}
    for s in sessions:
        if getattr(s, "diverged", None) or getattr(s, "model", None) is None:
            continue
        groups.setdefault(id(s.model), []).append(s)
    out = []
    for group in groups.values():
        snaps = [s.snapshot() for s in group]
        X = [(sn["x"], sn["y"], sn["psi"], sn["u"], sn["v"], sn["r"]) for sn in snaps]
        winds = [held_wind(s) for s in group]
        model = group[0].model
        if len(group) >= BATCH_MIN and hasattr(model, "deriv_batch"):
            P = predict_batch(model, np.array(X).T, np.array([sn["act"] for sn in snaps]).T,
                              np.array([sn["cmd"] for sn in snaps]).T, np.array(winds).T,
                              actuators=actuators, yield_gil=yield_gil)
            per = [P[:, :, j] for j in range(len(group))]
        else:
            per = [predict(model, x, sn["act"], sn["cmd"], w, actuators=actuators, yield_gil=yield_gil)
                   for x, sn, w in zip(X, snaps, winds)]
        for s, sn, states in zip(group, snaps, per):
            out.append(message(s.id, sn["t"], states))
    return out


class Predictor:
    """A thread: every 1/hz seconds, the predictor messages of the watched sessions to the hub."""

    def __init__(self, manager, hub, hz: float = 1.0):
        self.manager, self.hub, self.hz = manager, hub, float(hz)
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

    def _run(self) -> None:
        period = 1.0 / self.hz
        while not self._stop.wait(period):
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
        msgs = predict_sessions(watched, getattr(self.manager, "actuators", DEFAULT_ACTUATORS), yield_gil=True)
        self.hub.publish_side([(m["session_id"], json.dumps(m, separators=(",", ":"))) for m in msgs])
        return len(msgs)

    def info(self) -> dict:
        return {"hz": self.hz, "runs": self.runs,
                "run_ms_mean": round(1e3 * self.run_s / self.runs, 3) if self.runs else None}
