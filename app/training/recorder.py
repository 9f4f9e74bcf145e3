"""A session's state frames sampled to the trial-log rate: one row per ``RECORD_DT_S`` of session time.

``TrackSampler.sample(snapshot)`` is called with every state frame (the physics process's frames
in the default mode, every tick in the threaded mode) and returns a row for the first frame at or
after the next due time (else None), so in the default mode (frames on the 20 Hz stream ticks of
the 50 Hz loop) the rows are 0.08-0.12 s apart; a first frame off that grid (the recorder joined
late) is skipped up to the next grid point.  A row is the state after the tick and the actuator
positions and true wind of that tick, in ``COLUMNS`` order (SI: m, rad, m/s, rad/s); the heading
is kept continuous across north (turns added), as the trial-log reader expects.

The rows go to ``app.training.recordings.Recordings``, which writes them to the store.
"""
from __future__ import annotations

import math

RECORD_DT_S = 0.1
COLUMNS = ("t", "x", "y", "psi", "u", "v", "r", "rudder", "pitch_p", "pitch_s", "bow", "wind_speed", "wind_from")
_EPS = 1e-9


class TrackSampler:
    __slots__ = ("dt", "due", "psi_turns", "psi_prev", "started")

    def __init__(self, dt: float = RECORD_DT_S):
        self.dt = float(dt)
        self.due = -math.inf                  # session time of the next row
        self.psi_turns = 0.0                  # added to the heading to keep it continuous
        self.psi_prev: float | None = None
        self.started = False

    def sample(self, snap: dict) -> tuple | None:
        t = float(snap["t"])
        if not self.started:
            self.started = True
            g = t / self.dt
            if abs(g - round(g)) > 0.2:        # the first frame seen is off the grid: start at the next
                self.due = math.ceil(g) * self.dt  # grid point, so every row is on the dt grid (+- jitter)
                return None
        if t < self.due - _EPS:
            return None
        self.due = (math.floor(t / self.dt + _EPS) + 1) * self.dt     # the next multiple of dt
        psi = float(snap["psi"])
        if self.psi_prev is not None:
            self.psi_turns -= 2 * math.pi * round((psi - self.psi_prev) / (2 * math.pi))
        self.psi_prev = psi
        act, wind = snap["act"], snap["wind"]
        return (t, snap["x"], snap["y"], psi + self.psi_turns, snap["u"], snap["v"], snap["r"],
                act[0], act[1], act[2], act[3], wind[0], wind[1])
