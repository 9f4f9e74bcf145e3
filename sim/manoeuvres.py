"""Standard manoeuvres for any model with ``deriv(x, c, w)``: zig-zag, turning circle,
straight run / acceleration, stopping (crash stop, coasting), identification input, and a
schedule from a table.

The seed's runs start at the origin, heading north, at 30 kn with the propeller setting
held: ``trim_pitch`` finds the pitch that holds the initial speed in a straight calm run.
Every control law here is a pure function of (t, state, previous command).
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
import numpy as np
from scipy.optimize import brentq

from .integrate import DEFAULT_ACTUATORS, Actuators, Trajectory, simulate
from .units import DEG, KNOT, wrap_pi
from .wind import CALM, WindScenario


def trim_pitch(model, speed_mps: float, wind: WindScenario = CALM, heading: float = 0.0) -> float:
    """Equal pitch on both propellers that makes the surge acceleration zero at speed_mps on
    ``heading`` [rad] in the wind at t = 0, no sway or yaw; 1.0 if even full pitch cannot hold
    that speed (-1.0 if even full reverse pitch cannot slow it)."""
    w = wind.at(0.0)

    def udot(tau):
        return model.deriv((0.0, 0.0, heading, speed_mps, 0.0, 0.0), (0.0, tau, tau, 0.0), w)[3]

    if speed_mps <= 0:
        return 0.0
    if udot(1.0) < 0:
        return 1.0
    if udot(-1.0) > 0:
        return -1.0
    return float(brentq(udot, -1.0, 1.0, xtol=1e-10))


def initial_state(speed_kn: float = 30.0, heading_deg: float = 0.0) -> tuple:
    return (0.0, 0.0, heading_deg * DEG, speed_kn * KNOT, 0.0, 0.0)


@dataclass(frozen=True)
class ZigZag:
    """m/n zig-zag: rudder to +-m when the heading deviation from the initial heading
    passes -+n (starboard first by default).  Pure: the current side is read from the sign
    of the previous rudder command."""

    rudder: float          # rad
    switch: float          # rad
    psi0: float
    pitch: float
    port_first: bool = False
    start_s: float = 0.0

    def __call__(self, t, x, prev):
        if t < self.start_s:
            return (0.0, self.pitch, self.pitch, 0.0)
        dpsi = wrap_pi(x[2] - self.psi0)
        side = math.copysign(1.0, prev[0]) if prev[0] != 0.0 else (-1.0 if self.port_first else 1.0)
        if side > 0 and dpsi >= self.switch:
            side = -1.0
        elif side < 0 and dpsi <= -self.switch:
            side = 1.0
        return (side * self.rudder, self.pitch, self.pitch, 0.0)


@dataclass(frozen=True)
class Hold:
    """Constant rudder and pitch (after ``start_s``; straight before)."""

    rudder: float
    pitch_p: float
    pitch_s: float
    bow: float = 0.0
    start_s: float = 0.0

    def __call__(self, t, x, prev):
        d = self.rudder if t >= self.start_s else 0.0
        return (d, self.pitch_p, self.pitch_s, self.bow)


@dataclass(frozen=True)
class Schedule:
    """Commands from a table, held between rows: times (N,), commands (N, 4) in SI."""

    times: tuple
    commands: tuple

    @classmethod
    def from_arrays(cls, t, cmd) -> "Schedule":
        t = np.asarray(t, dtype=float)
        cmd = np.asarray(cmd, dtype=float)
        if t.ndim != 1 or cmd.shape != (len(t), 4) or len(t) == 0:
            raise ValueError("schedule needs times (N,) and commands (N, 4), N >= 1")
        if np.any(np.diff(t) <= 0):
            raise ValueError("schedule times must be strictly increasing")
        return cls(tuple(t.tolist()), tuple(map(tuple, cmd.tolist())))

    def __call__(self, t, x, prev):
        k = max(0, bisect.bisect_right(self.times, t + 1e-9) - 1)
        return self.commands[k]


def zigzag(model, m_deg: float, n_deg: float | None = None, speed_kn: float = 30.0,
           heading_deg: float = 0.0, port_first: bool = False, duration_s: float | None = None,
           wind: WindScenario = CALM, dt: float = 0.02, log_dt: float = 0.1,
           actuators: Actuators = DEFAULT_ACTUATORS, start_s: float = 2.0) -> Trajectory:
    n_deg = m_deg if n_deg is None else n_deg
    x0 = initial_state(speed_kn, heading_deg)
    pitch = trim_pitch(model, x0[3], wind, x0[2])
    law = ZigZag(m_deg * DEG, n_deg * DEG, x0[2], pitch, port_first, start_s)
    T = duration_s or (60.0 + 1200.0 / max(m_deg, 1.0))
    return simulate(model, x0, law, T, dt, wind, log_dt, actuators,
                    meta={"manoeuvre": f"zigzag {m_deg:g}/{n_deg:g}" + (" port" if port_first else ""),
                          "speed_kn": speed_kn, "pitch": pitch})


def turning_circle(model, rudder_deg: float, speed_kn: float = 30.0, heading_deg: float = 0.0,
                   duration_s: float | None = None, wind: WindScenario = CALM, dt: float = 0.02,
                   log_dt: float = 0.1, actuators: Actuators = DEFAULT_ACTUATORS,
                   start_s: float = 2.0, pitch: float | None = None) -> Trajectory:
    x0 = initial_state(speed_kn, heading_deg)
    p = trim_pitch(model, x0[3], wind, x0[2]) if pitch is None else pitch
    # long enough for the steady part of a full turn (5 deg from 30 kn: a 2.8 km radius)
    T = duration_s or max(300.0, 9000.0 / max(abs(rudder_deg), 1.0))
    return simulate(model, x0, Hold(rudder_deg * DEG, p, p, 0.0, start_s), T, dt, wind, log_dt,
                    actuators, meta={"manoeuvre": f"turning circle {rudder_deg:g}",
                                     "speed_kn": speed_kn, "pitch": p})


def straight_run(model, speed_kn: float = 0.0, pitch: float = 1.0, duration_s: float = 300.0,
                 heading_deg: float = 0.0, wind: WindScenario = CALM, dt: float = 0.02,
                 log_dt: float = 0.1, actuators: Actuators = DEFAULT_ACTUATORS) -> Trajectory:
    """Acceleration (or deceleration) in a straight line from speed_kn with the pitch given."""
    x0 = initial_state(speed_kn, heading_deg)
    return simulate(model, x0, Hold(0.0, pitch, pitch), duration_s, dt, wind, log_dt, actuators,
                    u0=(0.0, pitch, pitch, 0.0),
                    meta={"manoeuvre": "straight run", "speed_kn": speed_kn, "pitch": pitch})


def stopping_run(model, speed_kn: float = 40.0, pitch: float = -1.0, duration_s: float | None = None,
                 heading_deg: float = 0.0, wind: WindScenario = CALM, dt: float = 0.02,
                 log_dt: float = 0.1, actuators: Actuators = DEFAULT_ACTUATORS) -> Trajectory:
    """Stopping trial: running straight at ``speed_kn`` with the trim pitch, ``pitch`` (-1: full
    astern, a crash stop; 0: coasting) is ordered at t = 0 and held, rudder amidships.  The
    propellers move from the trim pitch at the actuators' rate (0.5 per second: 4 s from full
    ahead to full astern)."""
    x0 = initial_state(speed_kn, heading_deg)
    p0 = trim_pitch(model, x0[3], wind, x0[2])
    T = duration_s or (120.0 if pitch < 0 else 400.0)
    return simulate(model, x0, Hold(0.0, pitch, pitch), T, dt, wind, log_dt, actuators,
                    u0=(0.0, p0, p0, 0.0),
                    meta={"manoeuvre": f"stop pitch {pitch:g}", "speed_kn": speed_kn, "pitch": pitch,
                          "trim_pitch": p0})


def stopping_distance(model, speed_kn: float = 40.0, pitch: float = -1.0, stop_kn: float = 2.0,
                      **kw) -> dict:
    """``sim.metrics.stopping_metrics`` of a ``stopping_run``: the distance run [m] and the time
    [s] from the order until the speed over ground is below ``stop_kn``, and the lowest speed."""
    from .metrics import stopping_metrics
    tr = stopping_run(model, speed_kn, pitch, **kw)
    X = tr.x
    return stopping_metrics(tr.t, X[:, 0], X[:, 1], X[:, 3], X[:, 4], stop_kn=stop_kn)


def identification_input(duration_s: float = 300.0, seed: int = 0, rudder_max_deg: float = 20.0,
                         hold_s: tuple = (4.0, 15.0), pitch_range: tuple = (0.5, 1.0),
                         differential: float = 0.2, bow: bool = True) -> Schedule:
    """Random multi-step rudder with pitch (and differential pitch, bow thruster) changes."""
    rng = np.random.default_rng(seed)
    t, rows = 0.0, []
    while t < duration_s:
        d = rng.uniform(-rudder_max_deg, rudder_max_deg) * DEG
        p = rng.uniform(*pitch_range)
        dp = rng.uniform(-differential, differential)
        b = rng.uniform(-1, 1) if bow and rng.random() < 0.3 else 0.0
        rows.append((t, d, min(1.0, p + dp), min(1.0, p - dp), b))
        t += rng.uniform(*hold_s)
    a = np.array(rows)
    return Schedule.from_arrays(a[:, 0], a[:, 1:])


def run_schedule(model, schedule: Schedule, speed_kn: float = 30.0, heading_deg: float = 0.0,
                 duration_s: float | None = None, wind: WindScenario = CALM, dt: float = 0.02,
                 log_dt: float = 0.1, actuators: Actuators = DEFAULT_ACTUATORS) -> Trajectory:
    x0 = initial_state(speed_kn, heading_deg)
    T = duration_s or (schedule.times[-1] + 20.0)
    return simulate(model, x0, schedule, T, dt, wind, log_dt, actuators, u0=schedule.commands[0],
                    meta={"manoeuvre": "schedule", "speed_kn": speed_kn})
