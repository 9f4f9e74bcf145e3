"""From the physics thread to the WebSocket clients.

``StateHub.on_tick`` runs in the physics thread after each tick: on the stream ticks (20 Hz of
the 50 Hz ticks: tick k streams when floor(k*stream/physics) moves) and right after a tick that
applied a session's new command, it encodes the states of the sessions somebody watches and
hands them to the event loop (``call_soon_threadsafe``).  Each connection has a ``Subscriber``:
a one-message slot (latest wins, so a slow client gets fewer states and never a backlog), plus
a slot per other message type (``offer_side``: the predictor's messages, latest of each type wins,
sent before the next state).
"""
from __future__ import annotations

import asyncio
import math
import time

from .protocol import encode_state


class Subscriber:
    def __init__(self, role: str | None = None):
        self.latest: str | None = None
        self.side: dict[str, str] = {}     # message type -> latest message of that type
        self.event = asyncio.Event()
        self.dropped = 0
        self.ended: str | None = None      # set when the session is deleted
        self.role = role                   # "control" or "watch" (None: not told)

    def offer(self, msg: str) -> None:
        if self.latest is not None:
            self.dropped += 1
        self.latest = msg
        self.event.set()

    def offer_side(self, kind: str, msg: str) -> None:
        self.side[kind] = msg
        self.event.set()

    async def next(self) -> str | None:
        """The next message: a side message (e.g. the predictor) first, else the latest state;
        None once the session has ended (see ``ended``)."""
        while True:
            await self.event.wait()
            self.event.clear()
            if self.ended is not None:
                return None
            if self.side:
                msg = self.side.pop(next(iter(self.side)))
                if self.side or self.latest is not None:
                    self.event.set()
                return msg
            if self.latest is not None:
                msg, self.latest = self.latest, None
                return msg


class StateHub:
    def __init__(self, loop: asyncio.AbstractEventLoop, physics_hz: float, stream_hz: float):
        self.loop = loop
        self.ratio = stream_hz / physics_hz
        self.subscribers: dict[str, set[Subscriber]] = {}
        self.last_client: dict[str, float] = {}     # session id -> when its last client left (or came)
        self.frames = 0

    def is_stream_tick(self, tick: int) -> bool:
        return math.floor((tick + 1) * self.ratio) != math.floor(tick * self.ratio)

    # physics thread
    def on_tick(self, tick: int, sessions: list) -> None:
        stream = self.is_stream_tick(tick)
        subs = self.subscribers
        out = [(s.id, encode_state(s.snapshot())) for s in sessions
               if (stream or s.applied_at_last_tick) and subs.get(s.id)]
        if out:
            self.loop.call_soon_threadsafe(self._publish, out)

    # reader thread of the physics process (app/training/physics_process.py)
    def on_frame(self, frame: list) -> None:
        """(session id, snapshot) pairs from the physics process: encode the watched ones."""
        subs = self.subscribers
        out = [(sid, encode_state(snap)) for sid, snap in frame if subs.get(sid)]
        if out:
            self.loop.call_soon_threadsafe(self._publish, out)

    # event loop
    def _publish(self, out: list) -> None:
        self.frames += 1
        for sid, msg in out:
            for sub in tuple(self.subscribers.get(sid, ())):
                sub.offer(msg)

    # any thread (the predictor's): messages besides the states, to each watcher of the session
    def publish_side(self, out: list, kind: str = "predictor") -> None:
        if out:
            self.loop.call_soon_threadsafe(self._publish_side, out, kind)

    def _publish_side(self, out: list, kind: str) -> None:
        for sid, msg in out:
            for sub in tuple(self.subscribers.get(sid, ())):
                sub.offer_side(kind, msg)

    def subscribe(self, session_id: str, role: str | None = None) -> Subscriber:
        sub = Subscriber(role)
        self.subscribers.setdefault(session_id, set()).add(sub)
        self.last_client[session_id] = time.time()
        return sub

    def unsubscribe(self, session_id: str, sub: Subscriber) -> None:
        subs = self.subscribers.get(session_id)
        self.last_client[session_id] = time.time()
        if subs is not None:
            subs.discard(sub)
            if not subs:
                self.subscribers.pop(session_id, None)

    def end(self, session_id: str, detail: str) -> None:
        """Tell the watchers of a deleted session (their connections then close)."""
        for sub in self.subscribers.pop(session_id, set()):
            sub.ended = detail
            sub.event.set()

    def watchers(self, session_id: str) -> int:
        return len(self.subscribers.get(session_id, ()))

    def controllers(self, session_id: str) -> int:
        """Connections that may steer the session (its control token or the instructor's)."""
        return sum(1 for s in self.subscribers.get(session_id, ()) if s.role == "control")

    def idle_s(self, session_id: str, now: float | None = None, since: float | None = None) -> float:
        """Seconds without any client (0 while one is connected); ``since``: when the session
        came to be, for one nobody has connected to yet."""
        if self.subscribers.get(session_id):
            return 0.0
        t = self.last_client.get(session_id, since)
        return 0.0 if t is None else max(0.0, (now or time.time()) - t)
