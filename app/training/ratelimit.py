"""Per-connection rate limit of the WebSocket: every frame a client sends counts, before and
after authentication.

One ``TokenBucket`` per connection (``settings.ws_max_rate_hz`` sustained, bursts of
``settings.ws_burst``).  A frame over the limit is dropped (a message: not handled, the client gets
one error, code 429, per episode; a protocol ping: not answered); a client that keeps on until it
owes another ``burst`` frames is closed with 1008.

Protocol-level ping frames never reach the application: uvicorn's WebSocket protocol answers them
itself, as fast as they come.  ``limited_ws_protocol(settings)`` is that protocol
(``websockets-sansio``, the default, or ``websockets``) with the connection's bucket in front of
the pongs; it hands the same bucket to the application in the ASGI scope
(``scope["extensions"][SCOPE_KEY]``), so that messages and pings share it.
"""
from __future__ import annotations

import time

OK, DROP, CLOSE = "ok", "drop", "close"
SCOPE_KEY = "acv.rate_limit"
CLOSE_POLICY = 1008


class TokenBucket:
    """``rate`` frames per second sustained, ``burst`` at once; a client over the limit may run up a
    debt of ``debt`` frames (default: ``burst``) before it is closed."""

    def __init__(self, rate: float, burst: int, clock=time.monotonic, debt: float | None = None):
        self.rate, self.burst, self.clock = float(rate), float(burst), clock
        self.debt = float(burst if debt is None else debt)
        self.level, self.t = float(burst), clock()

    def _refill(self) -> None:
        now = self.clock()
        self.level = min(self.burst, self.level + (now - self.t) * self.rate)
        self.t = now

    def take(self) -> bool:
        """One frame if there is room (True); else False, and nothing is taken."""
        self._refill()
        if self.level < 1.0:
            return False
        self.level -= 1.0
        return True

    def check(self) -> str:
        """OK (within the limit), DROP (over it: drop the frame) or CLOSE (over it by ``debt``
        frames: close the connection).  Every frame counts, dropped ones too."""
        self._refill()
        self.level -= 1.0
        if self.level >= 0.0:
            return OK
        if self.level <= -self.debt:
            return CLOSE
        return DROP

    def describe(self) -> str:
        return f"more than {self.rate:g} messages/s (bursts of {self.burst:g})"


def limited_ws_protocol(settings, impl: str | None = None):
    """uvicorn's WebSocket protocol class ``impl`` (default settings.ws_impl) whose protocol pings
    go through the connection's TokenBucket."""
    impl = impl or settings.ws_impl
    rate, burst = settings.ws_max_rate_hz, settings.ws_burst
    if impl == "websockets-sansio":
        return _sansio(rate, burst)
    if impl == "websockets":
        return _legacy(rate, burst)
    raise ValueError(f"unknown WebSocket implementation {impl!r}")


def _sansio(rate: float, burst: int):
    from uvicorn.protocols.websockets.websockets_sansio_impl import WebSocketsSansIOProtocol
    from websockets.frames import Opcode

    class LimitedSansIOProtocol(WebSocketsSansIOProtocol):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.acv_bucket = TokenBucket(rate, burst)
            self.acv_over = False
            recv_frame = self.conn.recv_frame

            def limited_recv_frame(frame):
                # websockets' protocol queues the pong of a ping in recv_frame: a ping over the
                # limit does not get there (no pong, no event).
                if frame.opcode is Opcode.PING or frame.opcode is Opcode.PONG:
                    verdict = self.acv_bucket.check()
                    if verdict != OK:
                        self.acv_over = self.acv_over or verdict == CLOSE
                        return
                recv_frame(frame)

            self.conn.recv_frame = limited_recv_frame

        async def run_asgi(self) -> None:
            self.scope.setdefault("extensions", {})[SCOPE_KEY] = self.acv_bucket
            await super().run_asgi()

        def data_received(self, data: bytes) -> None:
            super().data_received(data)
            if self.acv_over and not self.close_sent and not self.transport.is_closing():
                self.conn.fail(CLOSE_POLICY, self.acv_bucket.describe())
                self.transport.write(b"".join(self.conn.data_to_send()))
                self.close_sent = True
                self.queue.put_nowait({"type": "websocket.disconnect", "code": CLOSE_POLICY})
                self.transport.close()

    return LimitedSansIOProtocol


def _legacy(rate: float, burst: int):
    from uvicorn.protocols.websockets.websockets_impl import WebSocketProtocol

    class LimitedLegacyProtocol(WebSocketProtocol):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.acv_bucket = TokenBucket(rate, burst)

        async def run_asgi(self) -> None:
            self.scope.setdefault("extensions", {})[SCOPE_KEY] = self.acv_bucket
            await super().run_asgi()

        async def pong(self, data=b"") -> None:
            # the legacy protocol answers a received ping with self.pong(data); uvicorn never
            # sends unsolicited pongs
            verdict = self.acv_bucket.check()
            if verdict == OK:
                await super().pong(data)
            elif verdict == CLOSE:
                self.fail_connection(CLOSE_POLICY, self.acv_bucket.describe())

    return LimitedLegacyProtocol
