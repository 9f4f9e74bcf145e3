"""What the craft can do: the full-power run a speed objective is scored against (issue 23.14).

A ``speed`` objective asks for ``min_kn`` within ``within_s``; how long that takes at best is the
physics' business, not the trainee's (the default model needs about 80 s from rest to 35 kn in the
hump's headwind).  ``full_power(model, exercise, wind, dt)`` flies the exercise's start state with
the session's model and wind scenario: rudder 0, both propellers commanded full ahead from t = 0
(the actuators moving at their rates from the trim pitch the session starts with), the same RK4
step and actuator model as the sessions (sim.integrate), until the fastest ``min_kn`` asked for is
reached or the exercise's time limit.  The result, a ``Reference``, says for any speed objective how
long the perfect run takes from the speed it became current at.

It costs about 4000 model steps (0.5-1.5 s of CPU): the ExerciseService runs it once per exercise
start in a worker thread of its own, never on the event loop, and keeps the last few by model,
definition and step (``ReferenceCache``).
"""
from __future__ import annotations

import bisect
import math
import threading
from collections import OrderedDict

from sim.integrate import DEFAULT_ACTUATORS, Actuators, actuate, clip_command, rk4_step
from sim.manoeuvres import initial_state, trim_pitch
from sim.units import KNOT

CACHE_ENTRIES = 32        # full-power runs kept (a few floats per 0.1 s each): one per model x exercise x dt


class Reference:
    """A full-power run: ``t`` [s] and the fastest speed so far ``kn`` (non-decreasing), sampled
    every step."""

    def __init__(self, t: list[float], kn: list[float]):
        self.t, self.kn = t, kn

    def time_to(self, kn: float) -> float | None:
        """The time the run first reaches ``kn`` (interpolated), None if it never does."""
        if not self.kn or kn > self.kn[-1]:
            return None
        i = bisect.bisect_left(self.kn, kn)
        if i == 0:
            return self.t[0]
        k0, k1 = self.kn[i - 1], self.kn[i]
        f = (kn - k0) / (k1 - k0) if k1 > k0 else 1.0
        return self.t[i - 1] + f * (self.t[i] - self.t[i - 1])

    def perfect_s(self, from_kn: float, to_kn: float) -> float:
        """The shortest time from ``from_kn`` to ``to_kn`` at full power: 0 when the run never gets
        there (nothing to hold a trainee to), or when from_kn is already as fast."""
        t1 = self.time_to(to_kn)
        if t1 is None:
            return 0.0
        t0 = self.time_to(max(from_kn, self.kn[0])) or 0.0
        return max(0.0, t1 - t0)


def full_power(model, exercise, wind, dt: float, actuators: Actuators = DEFAULT_ACTUATORS) -> Reference:
    """Fly ``exercise``'s start at full power with ``model`` in ``wind`` (a sim.wind.WindScenario
    whose t = 0 is the exercise's start) at step ``dt``."""
    goals = [o.min_kn for o in exercise.objectives if o.type == "speed"]
    stop_kn = max(goals) if goals else 0.0
    st = exercise.start
    x = tuple(float(v) for v in (st.x_m, st.y_m, *initial_state(st.speed_kn, st.heading_deg)[2:]))
    p = trim_pitch(model, x[3], wind, x[2])
    act = clip_command((0.0, p, p, 0.0), actuators)
    cmd = clip_command((0.0, 1.0, 1.0, 0.0), actuators)
    f = model.deriv
    n = int(math.ceil(float(exercise.time_limit_s) / dt))
    best = math.hypot(x[3], x[4]) / KNOT
    ts, kns = [0.0], [best]
    for k in range(n):
        t = k * dt
        act = actuate(act, cmd, dt, actuators)
        x = rk4_step(f, x, act, wind.at(t), dt)
        if not all(math.isfinite(v) for v in x):
            break
        best = max(best, math.hypot(x[3], x[4]) / KNOT)
        ts.append(t + dt)
        kns.append(best)
        if best >= stop_kn:
            break
    return Reference(ts, kns)


class ReferenceCache:
    """The last CACHE_ENTRIES full-power runs by (model id, definition, dt), made by one worker
    thread; ``request(key, make, done)`` calls ``done(reference)`` from that thread (at once when
    the run is kept)."""

    def __init__(self, entries: int = CACHE_ENTRIES):
        self.entries = entries
        self._kept: OrderedDict = OrderedDict()
        self._lock = threading.Lock()
        self._queue: list = []
        self._wake = threading.Condition(self._lock)
        self._thread: threading.Thread | None = None
        self._stop = False

    def get(self, key):
        with self._lock:
            ref = self._kept.get(key)
            if ref is not None:
                self._kept.move_to_end(key)
            return ref

    def request(self, key, make, done) -> None:
        ref = self.get(key)
        if ref is not None:
            done(ref)
            return
        with self._lock:
            if len(self._queue) >= 4 * self.entries:       # bounded: the oldest waiting request goes
                self._queue.pop(0)
            self._queue.append((key, make, done))
            if self._thread is None or not self._thread.is_alive():
                self._stop = False
                self._thread = threading.Thread(target=self._work, name="acv-exercise-reference", daemon=True)
                self._thread.start()
            self._wake.notify()

    def stop(self) -> None:
        with self._lock:
            self._stop = True
            self._wake.notify()

    def _work(self) -> None:
        import logging
        log = logging.getLogger("acv.exercises")
        while True:
            with self._lock:
                while not self._queue and not self._stop:
                    self._wake.wait()
                if self._stop:
                    return
                key, make, done = self._queue.pop(0)
                ref = self._kept.get(key)
            if ref is None:
                try:
                    ref = make()
                except Exception:      # noqa: BLE001 -- a model that fails here scores as before (no reference)
                    log.exception("the full-power reference run failed")
                    continue
                with self._lock:
                    self._kept[key] = ref
                    while len(self._kept) > self.entries:
                        self._kept.popitem(last=False)
            try:
                done(ref)
            except Exception:          # noqa: BLE001
                log.exception("handing the full-power reference over failed")
