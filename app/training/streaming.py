"""From the physics thread to the WebSocket clients.

``StateHub.on_tick`` runs in the physics thread after each tick: on the stream ticks (20 Hz of
the 50 Hz ticks: tick k streams when floor(k*stream/physics) moves) and right after a tick that
applied a session's new command, it encodes the states of the sessions somebody watches and
hands them to the event loop (``call_soon_threadsafe``).  Each connection has a ``Subscriber``:
a one-message slot (latest wins, so a slow client gets fewer states and never a backlog).
"""
from __future__ import annotations

import asyncio
import math

from .protocol import encode_state


class Subscriber:
    def __init__(self):
        self.latest: str | None = None
        self.event = asyncio.Event()
        self.dropped = 0
        self.ended: str | None = None      # set when the session is deleted

    def offer(self, msg: str) -> None:
        if self.latest is not None:
            self.dropped += 1
        self.latest = msg
        self.event.set()

    async def next(self) -> str | None:
        """The latest state message; None once the session has ended (see ``ended``)."""
        await self.event.wait()
        self.event.clear()
        if self.ended is not None:
            return None
        msg, self.latest = self.latest, None
        return msg


class StateHub:
    def __init__(self, loop: asyncio.AbstractEventLoop, physics_hz: float, stream_hz: float):
        self.loop = loop
        self.ratio = stream_hz / physics_hz
        self.subscribers: dict[str, set[Subscriber]] = {}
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

    def subscribe(self, session_id: str) -> Subscriber:
        sub = Subscriber()
        self.subscribers.setdefault(session_id, set()).add(sub)
        return sub

    def unsubscribe(self, session_id: str, sub: Subscriber) -> None:
        subs = self.subscribers.get(session_id)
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
