"""Fixed-step RK4 integration with actuator limits and rates.

Controls and wind are held over a step (zero-order hold): the actuators move toward the
command at the start of each step (rate-limited, then clipped), the wind is evaluated at the
step's start, then one classical RK4 step integrates the craft state.  The derivative
functions are pure, so the same inputs give the same trajectory, bit for bit.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from .state import NC
from .units import DEG
from .wind import CALM, WindScenario


@dataclass(frozen=True)
class Actuators:
    """Limits and rates of the control devices (SI: rad, rad/s, 1/s)."""

    rudder_max: float = 30.0 * DEG
    rudder_rate: float = 12.0 * DEG    # rad/s (issue: about 10-15 deg/s)
    pitch_rate: float = 0.5            # 1/s, full pitch reversal in 4 s (E)
    bow_rate: float = 1.0              # 1/s (E)

    def limits(self):
        return ((-self.rudder_max, self.rudder_max), (-1.0, 1.0), (-1.0, 1.0), (-1.0, 1.0))

    def rates(self):
        return (self.rudder_rate, self.pitch_rate, self.pitch_rate, self.bow_rate)


DEFAULT_ACTUATORS = Actuators()


def clip_command(cmd: Sequence[float], act: Actuators = DEFAULT_ACTUATORS) -> tuple:
    return tuple(min(hi, max(lo, float(c))) for c, (lo, hi) in zip(cmd, act.limits()))


def actuate(actual: Sequence[float], command: Sequence[float], dt: float,
            act: Actuators = DEFAULT_ACTUATORS) -> tuple:
    """Move the actuators from ``actual`` toward ``command`` for dt seconds (pure)."""
    out = []
    for a, c, rate, (lo, hi) in zip(actual, command, act.rates(), act.limits()):
        c = min(hi, max(lo, c))
        step = rate * dt
        out.append(a + max(-step, min(step, c - a)))
    return tuple(out)


def rk4_step(f: Callable, x: Sequence[float], c, w, h: float) -> tuple:
    """One classical Runge-Kutta step of x' = f(x, c, w) with c and w held (scalar)."""
    k1 = f(x, c, w)
    k2 = f([xi + 0.5 * h * ki for xi, ki in zip(x, k1)], c, w)
    k3 = f([xi + 0.5 * h * ki for xi, ki in zip(x, k2)], c, w)
    k4 = f([xi + h * ki for xi, ki in zip(x, k3)], c, w)
    h6 = h / 6.0
    return tuple(xi + h6 * (a + 2.0 * b + 2.0 * cc + d) for xi, a, b, cc, d in zip(x, k1, k2, k3, k4))


def rk4_step_batch(f: Callable, X: np.ndarray, C: np.ndarray, W: np.ndarray, h: float) -> np.ndarray:
    """One RK4 step for a batch: X (6, N), C (4, N), W (2, N); f returns (6, N)."""
    k1 = f(X, C, W)
    k2 = f(X + 0.5 * h * k1, C, W)
    k3 = f(X + 0.5 * h * k2, C, W)
    k4 = f(X + h * k3, C, W)
    return X + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@dataclass
class Trajectory:
    """Samples of a run: t (N,), x (N, 6) state, u (N, 4) actual controls, cmd (N, 4)
    commands, wind (N, 2) (speed m/s, from rad)."""

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    cmd: np.ndarray
    wind: np.ndarray
    meta: dict


Control = Callable[[float, Sequence[float], Sequence[float]], Sequence[float]]
"""A control law: command = control(t, state, previous command).  Pure by contract:
anything it needs to remember (a zig-zag's current side) it reads from the previous command."""


def simulate(model, x0: Sequence[float], control: Control, t_end: float, dt: float = 0.02,
             wind: WindScenario = CALM, log_dt: float | None = None,
             actuators: Actuators = DEFAULT_ACTUATORS, u0: Sequence[float] | None = None,
             meta: dict | None = None) -> Trajectory:
    """Integrate ``model`` from x0 for t_end seconds with fixed step dt; sample every log_dt.

    The actuators start at ``u0`` (default: the command at t = 0, clipped).  A model with a
    ``fly`` method (ident.compiled.Flight: the same loop compiled) runs that where it can."""
    fly = getattr(model, "fly", None)
    if fly is not None:
        tr = fly(x0, control, t_end, dt, wind, log_dt, actuators, u0, meta)
        if tr is not None:
            return tr
    if not (dt > 0 and math.isfinite(dt)) or not (t_end > 0 and math.isfinite(t_end)):
        raise ValueError("dt and t_end must be positive and finite")
    log_dt = dt if log_dt is None else log_dt
    every = max(1, int(round(log_dt / dt)))
    n = int(round(t_end / dt))
    x = tuple(float(v) for v in x0)
    cmd = clip_command(control(0.0, x, (0.0,) * NC), actuators)
    act = clip_command(u0, actuators) if u0 is not None else cmd
    f = model.deriv
    T, Xs, Us, Cs, Ws = [], [], [], [], []
    for k in range(n + 1):
        t = k * dt
        cmd = clip_command(control(t, x, cmd), actuators)
        w = wind.at(t)
        act = actuate(act, cmd, dt, actuators)
        if k % every == 0:
            T.append(t); Xs.append(x); Us.append(act); Cs.append(cmd); Ws.append(w)
        if k == n:
            break
        x = rk4_step(f, x, act, w, dt)
        if not all(math.isfinite(v) for v in x):
            raise FloatingPointError(f"simulation diverged at t={t:.2f} s (state {x})")
    return Trajectory(np.array(T), np.array(Xs), np.array(Us), np.array(Cs), np.array(Ws),
                      dict(meta or {}, model=getattr(model, "name", "?"), dt=dt))
