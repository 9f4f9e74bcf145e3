"""Simulation sessions and their stepping, without any wall clock.

A ``Session`` is one craft: a model, a state (SI: x, y [m], psi [rad], u, v [m/s], r [rad/s]),
the actual actuator positions and the commanded ones, a wind scenario, a name.  The
``SessionManager`` holds them and advances all of them by one fixed step with ``step_all()``:
sessions that share a model object with ``deriv_batch`` (every MMG session of the same
coefficient set) are integrated together in one vectorised RK4 step; other models (the physics
model) step one by one.  The real-time loop (app/training/realtime.py) only decides *when* to call it.

Each tick k, for each session, in the order of ``sim.integrate.simulate``: the pending command
(if any) becomes the command, the wind is evaluated at t = k dt, the actuators move toward the
command through their limits and rates, and one RK4 step integrates the state with the actuators
held.  So the same commands at the same ticks give the same trajectory.  The last
``COMMAND_LOG_LEN`` applied commands are kept with their tick (``Session.command_log``, a bounded
deque: a session's memory does not grow with the commands it is sent; its recording keeps every
command, in the store: app/training/recordings.py).
"""
from __future__ import annotations

import math
import secrets
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Iterable

import numpy as np

from sim.integrate import DEFAULT_ACTUATORS, Actuators, actuate, clip_command, rk4_step, rk4_step_batch
from sim.manoeuvres import initial_state, trim_pitch
from sim.wind import CALM, WindScenario

DEFAULT_MODEL_ID = "default"

CONTROL_FIELDS = ("rudder", "pitch_port", "pitch_stbd", "bow")   # index order of sim.state controls
COMMAND_LOG_LEN = 256        # applied commands kept per session (Session.command_log)


class SessionError(ValueError):
    pass


class UnknownModel(SessionError):
    pass


class SessionLimit(SessionError):
    """The trainee token may not create another session now (its own limit, or only the
    instructor's reserve is left): 429."""


def check_room(sessions: dict, created_by: str, max_sessions: int, trainee_limit: int | None = None,
               trainee_cap: int | None = None) -> None:
    """Raise SessionError when there is no room for one more session made by ``created_by``
    ("trainee" or "instructor"): ``max_sessions`` in all; the trainee token at most
    ``trainee_limit`` sessions of its own, and none once ``trainee_cap`` sessions exist (the
    rest is the instructor's reserve).  Call with the manager's lock held."""
    n = len(sessions)
    if n >= max_sessions:
        raise SessionError(f"too many sessions (at most {max_sessions}); the instructor can delete some")
    if created_by != "trainee":
        return
    if trainee_limit is not None:
        mine = sum(1 for s in sessions.values() if s.created_by == "trainee")
        if mine >= trainee_limit:
            raise SessionLimit(f"the trainee token already has {mine} sessions, the most it may have at once "
                               f"({trainee_limit}); the instructor can delete sessions")
    if trainee_cap is not None and n >= trainee_cap:
        raise SessionLimit(f"{n} of {max_sessions} sessions exist; the remaining {max_sessions - n} are "
                           f"reserved for the instructor")


ModelResolver = Callable[[str | None], tuple[str, object]]
"""model_id or None -> (model_id, model).  Raises UnknownModel for an id it does not know.
The model object must be shared between calls for the same id (sessions batch by identity)."""


def default_model_resolver() -> ModelResolver:
    """A resolver that knows only the default model file (sim.modelfile.default_model())."""
    from sim.modelfile import default_model
    cache: dict[str, object] = {}
    lock = threading.Lock()

    def resolve(model_id: str | None):
        mid = model_id or DEFAULT_MODEL_ID
        if mid != DEFAULT_MODEL_ID:
            raise UnknownModel(f"unknown model_id {model_id!r}")
        with lock:
            if mid not in cache:
                cache[mid] = default_model()
            return mid, cache[mid]

    return resolve


@dataclass
class Session:
    id: str
    name: str
    model_id: str
    model: object
    control_token: str
    x: tuple                       # state, SI
    act: tuple                     # actual controls (rudder rad, pitch p, pitch s, bow)
    cmd: tuple                     # commanded controls
    wind: WindScenario = CALM
    wind_t0: float = 0.0           # session time at which the scenario's t = 0
    speed_kn: float = 30.0         # initial conditions, for the record
    heading_deg: float = 0.0
    x0_m: float = 0.0              # start position north of the origin [m]
    y0_m: float = 0.0              # start position east of the origin [m]
    created_at: float = field(default_factory=time.time)
    created_by: str = "instructor"  # the role whose token created it: "trainee" | "instructor"
    tick: int = 0
    dt: float = 0.02
    pending: tuple | None = None   # (command tuple, seq) taken at the next tick
    ack_seq: int | None = None     # client sequence number of the last applied command
    command_log: deque = field(default_factory=lambda: deque(maxlen=COMMAND_LOG_LEN))  # (tick, cmd, seq)
    applied_at_last_tick: bool = False
    w: tuple = (0.0, 0.0)          # wind used in the last step
    diverged: str | None = None
    paused: bool = False           # the instructor paused it: no tick, its clock and state stand still
    epoch: int = 0                 # +1 at each reset or reposition (a jump in the state, not motion)

    @property
    def t(self) -> float:
        return self.tick * self.dt

    def submit(self, values: dict, seq: int | None = None, actuators: Actuators = DEFAULT_ACTUATORS) -> tuple:
        """Queue a command for the next tick.  ``values`` maps any subset of CONTROL_FIELDS to
        SI values (rudder rad); missing fields keep the current command (or the pending one).
        Returns the (clipped) command tuple that will be applied."""
        base = self.pending[0] if self.pending is not None else self.cmd
        new = list(base)
        for k, v in values.items():
            new[CONTROL_FIELDS.index(k)] = float(v)
        cmd = clip_command(new, actuators)
        self.pending = (cmd, seq)      # one tuple assignment: atomic for the stepping thread
        return cmd

    def set_wind(self, wind: WindScenario) -> None:
        """From the next tick on, the wind follows ``wind`` with its t = 0 now."""
        self.wind, self.wind_t0 = wind, self.t

    def wind_now(self) -> tuple:
        return self.wind.at(self.t - self.wind_t0)

    # -- derived quantities (SI) ---------------------------------------------------------
    def snapshot(self) -> dict:
        x, y, psi, u, v, r = self.x
        return {"id": self.id, "name": self.name, "tick": self.tick, "t": self.t, "x": x, "y": y,
                "psi": psi, "u": u, "v": v, "r": r, "speed": math.hypot(u, v),
                "drift": math.atan2(-v, u) if (u or v) else 0.0, "act": self.act, "cmd": self.cmd,
                "wind": self.w, "ack_seq": self.ack_seq, "paused": self.paused, "epoch": self.epoch}

    def place(self, x_m: float, y_m: float, heading_deg: float, speed_kn: float,
              reset_controls: bool = False, wind: WindScenario | None = None) -> None:
        """Put the craft at (x_m north, y_m east) on ``heading_deg`` at ``speed_kn`` ahead (no
        drift, no turn): the instructor's reposition, or a reset to the start (``reset_controls``:
        rudder 0, bow thruster 0, the trim pitch for that speed held, any queued command dropped;
        ``wind``: the scenario restarts, its t = 0 now).  The clock goes on: session time never
        runs backwards (a recording's time axis stays monotonic)."""
        x0 = (float(x_m), float(y_m), *initial_state(speed_kn, heading_deg)[2:])
        if wind is not None:
            self.set_wind(wind)
        if reset_controls:
            p = trim_pitch(self.model, x0[3], self.wind, x0[2])
            c0 = clip_command((0.0, p, p, 0.0))
            self.pending = None
            self.act = self.cmd = c0
        self.x = tuple(map(float, x0))
        self.diverged = None
        self.epoch += 1


def make_session(model_id: str, model, name: str, speed_kn: float = 30.0, heading_deg: float = 0.0,
                 wind: WindScenario = CALM, dt: float = 0.02, session_id: str | None = None,
                 control_token: str | None = None, created_at: float | None = None,
                 created_by: str = "instructor", x_m: float = 0.0, y_m: float = 0.0) -> Session:
    """A session at (x_m north, y_m east) of the origin with the given speed and heading, the
    trim pitch held, rudder 0."""
    x0 = (float(x_m), float(y_m), *initial_state(speed_kn, heading_deg)[2:])
    p = trim_pitch(model, x0[3], wind, x0[2])
    c0 = clip_command((0.0, p, p, 0.0))
    s = Session(id=session_id or secrets.token_hex(6), name=name, model_id=model_id, model=model,
                control_token=control_token or secrets.token_urlsafe(18), x=tuple(map(float, x0)),
                act=c0, cmd=c0, wind=wind, speed_kn=speed_kn, heading_deg=heading_deg, dt=dt,
                created_at=created_at or time.time(), created_by=created_by, x0_m=float(x_m), y0_m=float(y_m))
    s.w = s.wind_now()
    return s


def _actuate_batch(A: np.ndarray, Cmd: np.ndarray, dt: float, act: Actuators) -> np.ndarray:
    """Vectorised sim.integrate.actuate: A, Cmd (4, N).  Same float operations, same results."""
    lim = np.array(act.limits())
    step = np.array(act.rates())[:, None] * dt
    c = np.minimum(lim[:, 1:2], np.maximum(lim[:, 0:1], Cmd))
    return A + np.maximum(-step, np.minimum(step, c - A))


class SessionManager:
    """All live sessions; ``step_all()`` advances each by one tick (thread-safe with ``lock``).
    ``max_sessions`` in all; the trainee token's ``trainee_limit`` and ``trainee_cap`` (check_room)."""

    def __init__(self, dt: float = 0.02, model_resolver: ModelResolver | None = None,
                 actuators: Actuators = DEFAULT_ACTUATORS, max_sessions: int = 500, batch: bool = True,
                 trainee_limit: int | None = None, trainee_cap: int | None = None):
        self.dt = float(dt)
        self.model_resolver = model_resolver or default_model_resolver()
        self.actuators = actuators
        self.max_sessions = max_sessions
        self.trainee_limit, self.trainee_cap = trainee_limit, trainee_cap
        self.batch = batch
        self.lock = threading.RLock()
        self.sessions: dict[str, Session] = {}

    # -- membership -----------------------------------------------------------------------
    def create(self, name: str | None = None, model_id: str | None = None, speed_kn: float = 30.0,
               heading_deg: float = 0.0, wind: WindScenario = CALM, session_id: str | None = None,
               control_token: str | None = None, created_at: float | None = None,
               created_by: str = "instructor", x_m: float = 0.0, y_m: float = 0.0) -> Session:
        mid, model = self.model_resolver(model_id)
        with self.lock:
            self.check_room(created_by)
        s = make_session(mid, model, name or "craft", speed_kn, heading_deg, wind, self.dt,
                         session_id, control_token, created_at, created_by, x_m, y_m)
        if not name:
            s.name = f"craft {s.id[:4]}"
        with self.lock:
            self.check_room(created_by)          # again: others may have been created meanwhile
            self.sessions[s.id] = s
        return s

    def check_room(self, created_by: str) -> None:
        check_room(self.sessions, created_by, self.max_sessions, self.trainee_limit, self.trainee_cap)

    def remove(self, session_id: str) -> Session | None:
        with self.lock:
            return self.sessions.pop(session_id, None)

    # -- the instructor's control of a running session (app/training/api_exercises.py) ------------
    def pause(self, session_id: str, paused: bool = True) -> None:
        with self.lock:
            s = self.sessions.get(session_id)
            if s is not None:
                s.paused = bool(paused)

    def place(self, session_id: str, x_m: float, y_m: float, heading_deg: float, speed_kn: float,
              reset_controls: bool = False, wind: WindScenario | None = None) -> None:
        with self.lock:
            s = self.sessions.get(session_id)
            if s is not None:
                s.place(x_m, y_m, heading_deg, speed_kn, reset_controls, wind)

    def get(self, session_id: str) -> Session | None:
        return self.sessions.get(session_id)

    def list(self) -> list[Session]:
        with self.lock:
            return list(self.sessions.values())

    # -- stepping -------------------------------------------------------------------------
    def step_all(self) -> list[Session]:
        """Advance every session by one tick; returns the sessions stepped."""
        with self.lock:
            sessions = list(self.sessions.values())
            groups: dict[int, list[Session]] = {}
            for s in sessions:
                if s.diverged or s.paused:
                    s.applied_at_last_tick = False
                    continue
                self._begin_tick(s)
                key = id(s.model) if self.batch and hasattr(s.model, "deriv_batch") else id(s)
                groups.setdefault(key, []).append(s)
            for group in groups.values():
                # Batched even when alone, so a session's trajectory does not depend on how many
                # other sessions share its model.
                if not (self.batch and hasattr(group[0].model, "deriv_batch")):
                    for s in group:
                        self._step_one(s)
                else:
                    self._step_group(group)
            return sessions

    def _begin_tick(self, s: Session) -> None:
        p = s.pending
        s.applied_at_last_tick = False
        if p is not None:
            s.pending = None
            s.cmd, s.ack_seq = p
            s.command_log.append((s.tick, p[0], p[1]))
            s.applied_at_last_tick = True
        s.w = s.wind_now()

    def _finish(self, s: Session, x) -> None:
        x = tuple(float(v) for v in x)
        if not all(math.isfinite(v) for v in x):
            s.diverged = f"simulation diverged at t={s.t:.2f} s"
            return
        s.x = x
        s.tick += 1

    def _step_one(self, s: Session) -> None:
        s.act = actuate(s.act, s.cmd, self.dt, self.actuators)
        self._finish(s, rk4_step(s.model.deriv, s.x, s.act, s.w, self.dt))

    def _step_group(self, group: list[Session]) -> None:
        X = np.array([s.x for s in group], dtype=float).T
        A = _actuate_batch(np.array([s.act for s in group], dtype=float).T,
                           np.array([s.cmd for s in group], dtype=float).T, self.dt, self.actuators)
        W = np.array([s.w for s in group], dtype=float).T
        Xn = rk4_step_batch(group[0].model.deriv_batch, X, A, W, self.dt)
        for j, s in enumerate(group):
            s.act = tuple(A[:, j].tolist())
            self._finish(s, Xn[:, j])


def run_commands(manager: SessionManager, session: Session, commands: Iterable[tuple[int, dict]],
                 n_ticks: int) -> np.ndarray:
    """Step ``manager`` n_ticks times, submitting ``commands`` ((tick, values)) before their tick;
    returns the session's states (n_ticks + 1, 6).  For tests and replays."""
    plan: dict[int, list[dict]] = {}
    for k, v in commands:
        plan.setdefault(int(k), []).append(v)
    out = [session.x]
    for k in range(n_ticks):
        for v in plan.get(k, ()):
            session.submit(v, actuators=manager.actuators)
        manager.step_all()
        out.append(session.x)
    return np.array(out)
