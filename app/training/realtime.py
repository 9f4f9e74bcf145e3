"""The real-time loop: a thread that calls ``SessionManager.step_all()`` at a fixed rate.

Tick k is due at the absolute deadline t0 + k dt (no drift: lateness never accumulates).  After
a late tick the loop runs the missed ticks back to back to catch up, up to ``max_catchup`` ticks
behind; beyond that it skips ahead (the simulation then lags the wall clock) and counts the
skipped ticks.  It records each tick's lateness (start - deadline) and counts overruns (a tick
that ended after the next one was due).  After each tick it calls ``on_tick(k, sessions)``
(the state streamer), which must be quick.

Nothing CPU-heavy runs here: identification runs in worker processes.  By default the loop runs
in a process of its own (app/training/physics_process.py) so it does not share a GIL with the server;
with ``--physics-thread`` it runs in a thread of the server, and ``sys.setswitchinterval``
(settings.switch_interval_s, 1 ms by default) bounds its waits for the GIL.
"""
from __future__ import annotations

import sys
import threading
import time
from collections import deque
from typing import Callable

import numpy as np

from .sessions import SessionManager


class LoopStats:
    """Tick timing: counts, and lateness / duration over the last ``window`` ticks."""

    def __init__(self, window: int = 30000):
        self.ticks = 0
        self.overruns = 0
        self.skipped = 0
        self.lateness = deque(maxlen=window)    # s
        self.duration = deque(maxlen=window)    # s
        self.max_lateness = 0.0

    def summary(self, last: int | None = None) -> dict:
        """Counts since the start; percentiles over the last ``last`` ticks (default: the window)."""
        n = len(self.lateness) if last is None else max(1, min(int(last), len(self.lateness)))
        late = np.array(self.lateness)[len(self.lateness) - n:] * 1e3
        dur = np.array(self.duration)[len(self.duration) - n:] * 1e3
        pct = (lambda a, q: float(np.percentile(a, q)) if len(a) else None)
        return {"ticks": self.ticks, "overruns": self.overruns, "skipped": self.skipped,
                "window": len(late),
                "lateness_ms": {"p50": pct(late, 50), "p99": pct(late, 99),
                                "max": float(late.max()) if len(late) else None,
                                "max_ever": self.max_lateness * 1e3},
                "tick_duration_ms": {"p50": pct(dur, 50), "p99": pct(dur, 99)}}


def schedule(now: float, t0: float, k: int, dt: float, max_catchup: int) -> tuple[int, float, int]:
    """Which tick to run at ``now``: (k, lateness [s], ticks skipped).  Tick k is due at
    t0 + k dt; when more than max_catchup ticks behind, skip ahead to the latest due tick."""
    late = now - (t0 + k * dt)
    behind = int(late / dt) if late > 0 else 0
    if behind > max_catchup:
        k += behind
        return k, now - (t0 + k * dt), behind
    return k, late, 0


class RealtimeLoop:
    def __init__(self, manager: SessionManager, hz: float = 50.0,
                 on_tick: Callable[[int, list], None] | None = None, max_catchup: int = 10,
                 switch_interval_s: float | None = 0.001, clock: Callable[[], float] = time.perf_counter,
                 before_tick: Callable[[], None] | None = None):
        self.manager = manager
        self.dt = 1.0 / hz
        self.hz = hz
        self.on_tick = on_tick
        self.before_tick = before_tick      # e.g. take the queued operations (commands, new sessions)
        self.max_catchup = max_catchup
        self.switch_interval_s = switch_interval_s
        self.clock = clock
        self.stats = LoopStats()
        self.tick = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    def start(self) -> None:
        if self.switch_interval_s:
            sys.setswitchinterval(self.switch_interval_s)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="acv-realtime", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def _run(self) -> None:
        clock, dt, st = self.clock, self.dt, self.stats
        t0 = clock()
        k = 0
        while not self._stop.is_set():
            deadline = t0 + k * dt
            now = clock()
            if now < deadline:
                # Sleep to just before the deadline, then spin the last ~0.3 ms for precision.
                if deadline - now > 0.0005:
                    if self._stop.wait(deadline - now - 0.0003):
                        break
                while clock() < deadline:
                    pass
                now = clock()
            k, late, skipped = schedule(now, t0, k, dt, self.max_catchup)
            st.skipped += skipped
            deadline = t0 + k * dt
            try:
                if self.before_tick is not None:
                    self.before_tick()
                sessions = self.manager.step_all()
                if self.on_tick is not None:
                    self.on_tick(self.tick, sessions)
            except BaseException as e:             # keep the loop alive; report in /api/health
                self.error = e
            end = clock()
            st.ticks += 1
            st.lateness.append(late)
            st.duration.append(end - now)
            st.max_lateness = max(st.max_lateness, late)
            if end > deadline + dt:
                st.overruns += 1
            k += 1
            self.tick += 1
