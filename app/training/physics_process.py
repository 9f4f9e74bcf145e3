"""The real-time loop in a process of its own (the default), so that it has its own GIL.

In one process the physics thread waits for the GIL whenever the event loop (sending thousands
of state messages a second) or the scene holds it, and when the machine is busy the holder may
itself be waiting for a CPU: the tick is late.  Here the child process runs the SessionManager
and the RealtimeLoop (the same code as the threaded mode); the server process keeps a mirror.

Parent -> child (a pipe, read by the loop before each tick, so a command still takes effect at
the next tick): ("model", key, model dict), ("create", key, params), ("remove", id),
("cmd", id, values, seq), ("wind", id, wind dict), ("pause", id, bool), ("place", id, params),
("stop",).
Child -> parent (a pipe written by a sender thread of the child, so the loop never blocks on
it; frames are dropped rather than queued when the parent is slow):
("frame", tick, ids, numbers (N, 22), acks, applied) on the stream ticks and after a tick that
applied a command; ("stats", lateness list, durations list, ticks, overruns, skipped, error).

``RemoteSessions`` offers what the API, the WebSocket handler and the scene use of a
SessionManager (create, remove, get, list, sessions, lock, actuators) and of a RealtimeLoop
(start, stop, running, error, stats).
"""
from __future__ import annotations

import logging
import math
import multiprocessing as mp
import os
import queue
import threading
import time
from typing import Callable

import numpy as np

from sim.integrate import DEFAULT_ACTUATORS
from sim.wind import CALM, WindScenario

from .realtime import LoopStats, RealtimeLoop
from .sessions import ModelResolver, SessionManager, check_room, default_model_resolver, make_session

log = logging.getLogger("acv.physics")

STATS_PERIOD_S = 0.25
STARTUP_TIMEOUT_S = 60.0
_FIELDS = 22     # tick, t, x, y, psi, u, v, r, speed, drift, act (4), cmd (4), wind (2), paused, epoch


def _pack(sessions) -> tuple:
    ids, acks = [], []
    a = np.empty((len(sessions), _FIELDS))
    for j, s in enumerate(sessions):
        x, y, psi, u, v, r = s.x
        ids.append(s.id)
        acks.append(s.ack_seq)
        a[j] = (s.tick, s.t, x, y, psi, u, v, r, math.hypot(u, v),
                math.atan2(-v, u) if (u or v) else 0.0, *s.act, *s.cmd, *s.w, s.paused, s.epoch)
    return ids, a, acks


def _unpack(sid: str, name: str, row, ack) -> dict:
    return {"id": sid, "name": name, "tick": int(row[0]), "t": float(row[1]), "x": float(row[2]),
            "y": float(row[3]), "psi": float(row[4]), "u": float(row[5]), "v": float(row[6]),
            "r": float(row[7]), "speed": float(row[8]), "drift": float(row[9]),
            "act": tuple(row[10:14].tolist()), "cmd": tuple(row[14:18].tolist()),
            "wind": tuple(row[18:20].tolist()), "ack_seq": ack, "paused": bool(row[20]),
            "epoch": int(row[21])}


# -- child ----------------------------------------------------------------------------------
def physics_main(conn, hz: float, stream_hz: float, max_catchup: int, switch_interval_s: float,
                 batch: bool = True, nice: int = 0, realtime: bool = False) -> None:
    """Entry point of the physics process."""
    if nice:
        try:
            os.nice(nice)        # a negative value needs CAP_SYS_NICE
        except OSError as e:
            print(f"  (the physics process keeps its priority: niceness {nice} needs CAP_SYS_NICE: {e.strerror})",
                  flush=True)
    policy = "normal"
    if realtime:
        # SCHED_FIFO: the tick preempts the server, the clients and identification workers at
        # once.  The loop sleeps between ticks (it spins at most ~0.3 ms before a deadline and a
        # tick takes a few ms), and the kernel's real-time throttling bounds it in any case.
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
            policy = "fifo"
        except (OSError, AttributeError) as e:
            print(f"  (the physics process keeps normal scheduling: SCHED_FIFO needs CAP_SYS_NICE: "
                  f"{getattr(e, 'strerror', e)})", flush=True)
    from sim.modelfile import model_from_dict
    models: dict[str, object] = {}
    manager = SessionManager(dt=1.0 / hz, max_sessions=1_000_000, batch=batch,
                             model_resolver=lambda key: (key, models[key]))
    by_id = manager.sessions
    ratio = stream_hz / hz
    out: queue.Queue = queue.Queue(maxsize=8)
    events: queue.Queue = queue.Queue()          # never dropped (a divergence is sent once)
    reported: set = set()
    pending_stats = {"t": 0.0}
    loop: RealtimeLoop | None = None
    stopping = threading.Event()

    def apply(op) -> None:
        kind = op[0]
        if kind == "cmd":
            s = by_id.get(op[1])
            if s is not None:
                s.submit(op[2], op[3], manager.actuators)
        elif kind == "wind":
            s = by_id.get(op[1])
            if s is not None:
                s.set_wind(WindScenario.from_dict(op[2]))
        elif kind == "pause":
            manager.pause(op[1], op[2])
        elif kind == "place":
            p = op[2]
            reported.discard(op[1])           # a diverged craft placed anew steps again
            manager.place(op[1], p["x_m"], p["y_m"], p["heading_deg"], p["speed_kn"], p["reset_controls"],
                          WindScenario.from_dict(p["wind"]) if p.get("wind") is not None else None)
        elif kind == "create":
            p = op[2]
            manager.create(p["name"], op[1], p["speed_kn"], p["heading_deg"],
                           WindScenario.from_dict(p["wind"]), session_id=p["id"],
                           control_token="-", created_at=p["created_at"],
                           x_m=p.get("x_m", 0.0), y_m=p.get("y_m", 0.0))
        elif kind == "remove":
            manager.remove(op[1])
        elif kind == "model":
            models[op[1]] = model_from_dict(op[2])
        elif kind == "stop":
            stopping.set()
            loop._stop.set()

    def before_tick() -> None:
        try:
            while conn.poll():
                apply(conn.recv())
        except (EOFError, OSError):          # the server process is gone
            stopping.set()
            loop._stop.set()

    def on_tick(tick: int, sessions: list) -> None:
        for s in sessions:
            if s.diverged and s.id not in reported:
                reported.add(s.id)
                events.put(("diverged", s.id, s.diverged))
        stream = math.floor((tick + 1) * ratio) != math.floor(tick * ratio)
        chosen = sessions if stream else [s for s in sessions if s.applied_at_last_tick]
        if chosen:
            ids, a, acks = _pack(chosen)
            try:
                out.put_nowait(("frame", tick, ids, a, acks))
            except queue.Full:
                pass                          # the parent is behind: drop, never block the loop

    def sender() -> None:
        last = 0
        while not stopping.is_set():
            try:
                msg = out.get(timeout=STATS_PERIOD_S if last else 0.02)
            except queue.Empty:
                msg = None
            try:
                while not events.empty():
                    conn.send(events.get_nowait())
                if msg is not None:
                    conn.send(msg)
                if time.monotonic() - pending_stats["t"] >= STATS_PERIOD_S and loop is not None:
                    st = loop.stats
                    n = st.ticks - last
                    late = list(st.lateness)[-n:] if n > 0 else []
                    dur = list(st.duration)[-n:] if n > 0 else []
                    last = st.ticks
                    pending_stats["t"] = time.monotonic()
                    conn.send(("stats", late, dur, st.ticks, st.overruns, st.skipped,
                               repr(loop.error) if loop.error else None))
            except (BrokenPipeError, EOFError, OSError):
                stopping.set()
                if loop is not None:
                    loop._stop.set()
                return

    loop = RealtimeLoop(manager, hz, on_tick=on_tick, max_catchup=max_catchup,
                        switch_interval_s=switch_interval_s, before_tick=before_tick)
    t = threading.Thread(target=sender, name="acv-physics-sender", daemon=True)
    loop.start()
    conn.send(("ready", os.getpid(), os.nice(0), policy))
    t.start()
    while loop.running and not stopping.is_set():
        time.sleep(0.2)
    loop.stop()
    stopping.set()
    t.join(2)


# -- parent ---------------------------------------------------------------------------------
class RemoteSession:
    """The server process's mirror of a session that lives in the physics process."""

    def __init__(self, owner: "RemoteSessions", local):
        self._owner = owner
        for k in ("id", "name", "model_id", "model", "control_token", "speed_kn", "heading_deg",
                  "x0_m", "y0_m", "created_at", "created_by", "wind", "wind_t0", "dt"):
            setattr(self, k, getattr(local, k))
        self.latest = {**local.snapshot()}
        self.diverged = None
        self.paused = False
        self.epoch = 0            # resets and repositions sent (the frames' epoch catches up)

    @property
    def tick(self) -> int:
        return self.latest["tick"]

    @property
    def t(self) -> float:
        return self.latest["t"]

    def snapshot(self) -> dict:
        return self.latest

    def submit(self, values: dict, seq: int | None = None, actuators=None) -> None:
        self._owner._send(("cmd", self.id, dict(values), seq))

    def set_wind(self, wind: WindScenario) -> None:
        self.wind, self.wind_t0 = wind, self.t
        self._owner._send(("wind", self.id, wind.to_dict()))

    def place(self, x_m: float, y_m: float, heading_deg: float, speed_kn: float,
              reset_controls: bool = False, wind: WindScenario | None = None) -> None:
        if wind is not None:
            self.wind, self.wind_t0 = wind, self.t
        self.epoch += 1
        self.diverged = None
        self._owner._send(("place", self.id, {"x_m": float(x_m), "y_m": float(y_m),
                                              "heading_deg": float(heading_deg), "speed_kn": float(speed_kn),
                                              "reset_controls": bool(reset_controls),
                                              "wind": wind.to_dict() if wind is not None else None}))


class RemoteSessions:
    def __init__(self, settings, model_resolver: ModelResolver | None = None,
                 on_frame: Callable[[list], None] | None = None):
        self.settings = settings
        self.dt = 1.0 / settings.physics_hz
        self.model_resolver = model_resolver or default_model_resolver()
        self.max_sessions = settings.max_sessions
        self.trainee_limit = settings.max_sessions_per_trainee_token
        self.trainee_cap = settings.trainee_session_cap
        self.actuators = DEFAULT_ACTUATORS
        self.lock = threading.RLock()
        self.sessions: dict[str, RemoteSession] = {}
        self.on_frame = on_frame          # (list of (session id, snapshot dict)) in the reader thread
        self.stats = LoopStats()
        self.error: str | None = None
        self._models_sent: dict[int, str] = {}
        self._send_lock = threading.Lock()
        self._proc = None
        self._conn = None
        self._reader = None
        self._closing = False
        self._pending_create: dict = {}        # created before start(): sent by start()
        self._ready = threading.Event()
        self.pid: int | None = None
        self.nice: int | None = None          # the physics process's niceness
        self.policy: str | None = None        # its scheduling policy: "fifo" or "normal"

    # -- life cycle -------------------------------------------------------------------------
    def start(self) -> None:
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe(duplex=True)
        s = self.settings
        self._proc = ctx.Process(target=physics_main, name="acv-physics", daemon=True,
                                 args=(child, s.physics_hz, s.stream_hz, s.max_catchup_ticks,
                                       s.switch_interval_s, True, s.physics_nice, s.physics_realtime))
        self._proc.start()
        child.close()
        self._conn = parent
        # Re-send what exists (sessions restored before the start).
        with self.lock:
            pending = list(self.sessions.values())
        for rs in pending:
            self._send_create(rs, *self._pending_create.pop(rs.id))
        self._reader = threading.Thread(target=self._read, name="acv-physics-reader", daemon=True)
        self._reader.start()
        if not self._ready.wait(STARTUP_TIMEOUT_S):
            self.stop(1.0)
            raise RuntimeError(f"the physics process did not start in {STARTUP_TIMEOUT_S:g} s")

    def stop(self, timeout: float = 5.0) -> None:
        self._closing = True
        if self._conn is not None:
            try:
                self._send(("stop",))
            except OSError:
                pass
        if self._proc is not None:
            self._proc.join(timeout)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(2)
        if self._conn is not None:
            self._conn.close()

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    # -- membership (the SessionManager interface) -------------------------------------------
    def create(self, name: str | None = None, model_id: str | None = None, speed_kn: float = 30.0,
               heading_deg: float = 0.0, wind: WindScenario = CALM, session_id: str | None = None,
               control_token: str | None = None, created_at: float | None = None,
               created_by: str = "instructor", x_m: float = 0.0, y_m: float = 0.0) -> RemoteSession:
        mid, model = self.model_resolver(model_id)
        with self.lock:
            self.check_room(created_by)
        local = make_session(mid, model, name or "craft", speed_kn, heading_deg, wind, self.dt,
                             session_id, control_token, created_at, created_by, x_m, y_m)
        if not name:
            local.name = f"craft {local.id[:4]}"
        rs = RemoteSession(self, local)
        with self.lock:
            self.check_room(created_by)          # again: others may have been created meanwhile
            self.sessions[rs.id] = rs
        if self._conn is None:                       # not started yet: sent by start()
            self._pending_create[rs.id] = (mid, model)
        else:
            self._send_create(rs, mid, model)
        return rs

    def check_room(self, created_by: str) -> None:
        check_room(self.sessions, created_by, self.max_sessions, self.trainee_limit, self.trainee_cap)

    def _send_create(self, rs: RemoteSession, mid: str, model) -> None:
        from sim.modelfile import model_to_dict
        key = self._models_sent.get(id(model))
        if key is None:
            key = f"{mid}#{len(self._models_sent)}"
            self._send(("model", key, model_to_dict(model)))
            self._models_sent[id(model)] = key
        self._send(("create", key, {"id": rs.id, "name": rs.name, "speed_kn": rs.speed_kn,
                                    "heading_deg": rs.heading_deg, "wind": rs.wind.to_dict(),
                                    "created_at": rs.created_at, "x_m": rs.x0_m, "y_m": rs.y0_m}))

    def remove(self, session_id: str) -> RemoteSession | None:
        with self.lock:
            rs = self.sessions.pop(session_id, None)
        if rs is not None and self._conn is not None:
            self._send(("remove", session_id))
        return rs

    def get(self, session_id: str) -> RemoteSession | None:
        return self.sessions.get(session_id)

    # -- the instructor's control (the SessionManager interface) ----------------------------------
    def pause(self, session_id: str, paused: bool = True) -> None:
        rs = self.sessions.get(session_id)
        if rs is not None:
            rs.paused = bool(paused)
            self._send(("pause", session_id, bool(paused)))

    def place(self, session_id: str, x_m: float, y_m: float, heading_deg: float, speed_kn: float,
              reset_controls: bool = False, wind: WindScenario | None = None) -> None:
        rs = self.sessions.get(session_id)
        if rs is not None:
            rs.place(x_m, y_m, heading_deg, speed_kn, reset_controls, wind)

    def list(self) -> list[RemoteSession]:
        with self.lock:
            return list(self.sessions.values())

    # -- pipes ----------------------------------------------------------------------------------
    def _send(self, msg) -> None:
        with self._send_lock:
            self._conn.send(msg)

    def _read(self) -> None:
        conn = self._conn
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                if not self._closing:
                    self.error = "the physics process ended"
                    log.error("the physics process ended")
                return
            if msg[0] == "ready":
                self.pid, self.nice, self.policy = msg[1], msg[2], msg[3]
            elif msg[0] == "frame":
                _, tick, ids, a, acks = msg
                frame = []
                sessions = self.sessions
                for sid, row, ack in zip(ids, a, acks):
                    rs = sessions.get(sid)
                    if rs is None:
                        continue
                    snap = _unpack(sid, rs.name, row, ack)
                    rs.latest = snap
                    frame.append((sid, snap))
                if self.on_frame is not None and frame:
                    try:
                        self.on_frame(frame)
                    except Exception:       # noqa: BLE001 -- keep reading
                        log.exception("state publication failed")
            elif msg[0] == "diverged":
                rs = self.sessions.get(msg[1])
                if rs is not None:
                    rs.diverged = msg[2]
                    log.warning("session %s: %s", msg[1], msg[2])
            elif msg[0] == "stats":
                _, late, dur, ticks, overruns, skipped, err = msg
                st = self.stats
                st.lateness.extend(late)
                st.duration.extend(dur)
                if late:
                    st.max_lateness = max(st.max_lateness, max(late))
                st.ticks, st.overruns, st.skipped = ticks, overruns, skipped
                if err:
                    self.error = err
                if ticks > 0:
                    self._ready.set()             # the loop is ticking

