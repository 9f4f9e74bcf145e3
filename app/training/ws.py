"""WebSocket /ws/sessions/{id}: steer a session and receive its state (protocol in docs/protocol.md).

Auth: ``?token=`` in the URL, or a first message ``{"type": "auth", "token": ...}`` within
``settings.ws_auth_timeout_s``.  The session's control token or the instructor token may steer;
the trainee token may watch (read-only: commands get an error with code 403).  Any other token
closes with 4401, whether the session exists or not: only an authenticated client learns that
there is no such session (4404).  Bad messages get ``{"type": "error", ...}`` and the connection
stays open; a message over the size limit closes with 1009.  Every frame counts against the
connection's rate limit (app/training/ratelimit.py): over it, messages are dropped (one error,
code 429) and a client that keeps on is closed with 1008.  The session lives on without clients:
a reconnecting client continues it.
"""
from __future__ import annotations

import asyncio
import json
import secrets

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from pydantic import ValidationError

from ..core.auth import Role
from .ratelimit import CLOSE as _OVER, DROP as _DROP, SCOPE_KEY, TokenBucket  # noqa: F401 (TokenBucket: API)
from .protocol import (CLIENT_TYPES, CLOSE_ENDED, CLOSE_NOT_FOUND, CLOSE_POLICY, CLOSE_TOO_BIG,
                       CLOSE_TOO_MANY, CLOSE_UNAUTHORIZED, PROTOCOL_VERSION, AuthMessage, ClientHello, CommandMessage,
                       EndedMessage, ErrorMessage, PingMessage, PongMessage, ServerHello, client_message,
                       encode_state)

router = APIRouter()


class Occupancy:
    """Open WebSocket connections per client address and clients per session (event-loop only,
    so no lock): ``enter(key, limit)`` takes a place or returns False, ``leave(key)`` frees it."""

    def __init__(self):
        self.counts: dict = {}

    def enter(self, key, limit: int) -> bool:
        n = self.counts.get(key, 0)
        if n >= limit:
            return False
        self.counts[key] = n + 1
        return True

    def leave(self, key) -> None:
        n = self.counts.get(key, 0) - 1
        if n > 0:
            self.counts[key] = n
        else:
            self.counts.pop(key, None)


def occupancy(app_state) -> Occupancy:
    occ = getattr(app_state, "ws_occupancy", None)
    if occ is None:
        occ = app_state.ws_occupancy = Occupancy()
    return occ

class _Close(Exception):
    def __init__(self, code: int, reason: str):
        self.code, self.reason = code, reason


def _error(detail: str, code: int = 400) -> str:
    return ErrorMessage(detail=detail, code=code).model_dump_json()


def _validation_detail(e: ValidationError) -> str:
    parts = []
    for err in e.errors():
        loc = ".".join(str(x) for x in err.get("loc", ()) if not (isinstance(x, str) and x in CLIENT_TYPES))
        parts.append(f"{loc or 'message'}: {err.get('msg')}")
    return "invalid message: " + "; ".join(parts)


class Connection:
    def __init__(self, ws: WebSocket, app_state, session_id: str):
        self.ws, self.st, self.session_id = ws, app_state, session_id
        s = app_state.settings
        self.max_bytes = s.ws_max_message_bytes
        # The bucket of the connection's protocol (which counts the protocol pings), else one of its own.
        ext = (getattr(ws, "scope", None) or {}).get("extensions") or {}
        self.bucket = ext.get(SCOPE_KEY) or TokenBucket(s.ws_max_rate_hz, s.ws_burst)
        self.throttled = False
        self.send_lock = asyncio.Lock()
        self.role: str | None = None

    async def send(self, text: str) -> None:
        async with self.send_lock:
            await self.ws.send_text(text)

    async def receive_text(self) -> str:
        """The next text message within the size and rate limits (messages over the rate are
        dropped; the first of a run gets an error); raises _Close or WebSocketDisconnect."""
        while True:
            msg = await self.ws.receive()
            if msg["type"] == "websocket.disconnect":
                raise WebSocketDisconnect(msg.get("code", 1000))
            data = msg.get("text")
            if data is None:
                data = msg.get("bytes") or b""
                size = len(data)
            else:
                size = len(data.encode("utf-8")) if len(data) * 4 > self.max_bytes else len(data)
            if size > self.max_bytes:
                raise _Close(CLOSE_TOO_BIG, f"message of {size} bytes over the limit of {self.max_bytes}")
            verdict = self.bucket.check()
            if verdict == _OVER:
                raise _Close(CLOSE_POLICY, self.bucket.describe())
            if verdict == _DROP:
                if not self.throttled:
                    self.throttled = True
                    await self.send(_error(f"{self.bucket.describe()}: messages are dropped; a client "
                                           f"that keeps on is closed (1008)", 429))
                continue
            self.throttled = False
            if isinstance(data, bytes):
                return ""       # parsed as an error below: binary messages are not part of the protocol
            return data

    def parse(self, text: str):
        """A client message model, or a str (the error detail)."""
        if text == "":
            return "binary or empty messages are not part of the protocol: send JSON text"
        try:
            raw = json.loads(text)
        except (json.JSONDecodeError, RecursionError) as e:
            return f"malformed JSON: {e}"
        if not isinstance(raw, dict):
            return "a message must be a JSON object with a 'type'"
        t = raw.get("type")
        if t not in CLIENT_TYPES:
            return f"unknown message type {t!r}; expected one of {', '.join(CLIENT_TYPES)}"
        try:
            return client_message.validate_python(raw)
        except ValidationError as e:
            return _validation_detail(e)

    def authorise(self, token: str | None, session, ended: dict | None = None) -> str | None:
        """'control', 'watch' or None (constant-time comparisons, as on the REST paths).  The
        control token of a session that has ended (``ended``: its record) still authenticates, so
        that its page learns it has ended (4404) and makes a new one."""
        own = session.control_token if session is not None else (ended or {}).get("control_token")
        if token and own and secrets.compare_digest(token.encode("utf-8", "surrogatepass"), own.encode()):
            return "control"
        role = self.st.tokens.role_of(token)
        if role is Role.instructor:
            return "control"
        if role is Role.trainee:
            return "watch"
        return None

    async def run(self, query_token: str | None) -> None:
        ws, st = self.ws, self.st
        occ = occupancy(st)
        client = ("client", ws.client.host if ws.client else None)
        await ws.accept()
        if not occ.enter(client, st.settings.ws_max_per_client):
            await self._close(CLOSE_TOO_MANY, f"more than {st.settings.ws_max_per_client} WebSocket "
                                              f"connections from this address")
            return
        try:
            await self._run(query_token, occ)
        finally:
            occ.leave(client)

    async def _run(self, query_token: str | None, occ: Occupancy) -> None:
        st = self.st
        try:
            # Authenticate first: a client without a valid token gets 4401 whether the session
            # exists or not (so a stranger cannot probe which sessions exist).
            token = query_token
            if token is None:
                timeout = st.settings.ws_auth_timeout_s
                try:
                    m = self.parse(await asyncio.wait_for(self.receive_text(), timeout))
                except asyncio.TimeoutError:
                    raise _Close(CLOSE_UNAUTHORIZED, f"no auth message within {timeout:g} s") from None
                if not isinstance(m, AuthMessage):
                    raise _Close(CLOSE_UNAUTHORIZED, "the first message must be {\"type\": \"auth\", \"token\": ...}")
                token = m.token
            session = st.sessions.get(self.session_id)
            ended = getattr(st, "ended", {}).get(self.session_id) if session is None else None
            self.role = self.authorise(token, session, ended)
            if self.role is None:
                raise _Close(CLOSE_UNAUTHORIZED, "invalid token for this session")
            if session is None:
                raise _Close(CLOSE_NOT_FOUND, f"no session with id {self.session_id!r}")
            place = ("session", session.id)
            if not occ.enter(place, st.settings.ws_max_per_session):
                raise _Close(CLOSE_TOO_MANY, f"this session has {st.settings.ws_max_per_session} clients "
                                             f"already (the most at once)")
            try:
                await self._serve(session)
            finally:
                occ.leave(place)
        except _Close as c:
            await self._close(c.code, c.reason)
        except (WebSocketDisconnect, RuntimeError):
            pass        # the client went away (RuntimeError: send after close)

    async def _serve(self, session) -> None:
        """Hello, the current state, then the session's states out and commands in until either
        side ends (raises _Close / WebSocketDisconnect as receive_text does)."""
        st = self.st
        svc = getattr(st, "exercises", None)
        ex = svc.exercise_of(session.id) if svc is not None else None
        await self.send(ServerHello(session_id=session.id, name=session.name, role=self.role,
                                    exercise=ex.id if ex is not None else None,
                                    physics_hz=st.settings.physics_hz,
                                    stream_hz=st.settings.stream_hz).model_dump_json())
        await self.send(encode_state(session.snapshot()))
        sub = st.hub.subscribe(session.id, self.role)
        sender = asyncio.create_task(self._sender(sub))
        try:
            await self._receiver(session, sender)
        finally:
            st.hub.unsubscribe(session.id, sub)
            sender.cancel()

    async def _close(self, code: int, reason: str) -> None:
        try:
            async with self.send_lock:
                await self.ws.close(code, reason[:120])
        except (RuntimeError, WebSocketDisconnect):
            pass

    async def _sender(self, sub) -> None:
        try:
            while True:
                msg = await sub.next()
                if msg is None:
                    await self.send(EndedMessage(detail=sub.ended).model_dump_json())
                    await self._close(CLOSE_ENDED, "session ended")
                    return
                await self.send(msg)
        except (WebSocketDisconnect, RuntimeError, asyncio.CancelledError):
            return
        except Exception:      # e.g. the connection closed under us
            return

    async def _receiver(self, session, sender: asyncio.Task) -> None:
        while True:
            recv = asyncio.ensure_future(self.receive_text())
            done, _ = await asyncio.wait({recv, sender}, return_when=asyncio.FIRST_COMPLETED)
            if sender in done:          # the session ended and the sender closed the connection
                recv.cancel()
                return
            text = recv.result()        # may raise _Close / WebSocketDisconnect
            m = self.parse(text)
            if isinstance(m, str):
                await self.send(_error(m))
            elif isinstance(m, CommandMessage):
                if self.role != "control":
                    await self.send(_error("read-only connection: steering needs the session's "
                                           "control token or the instructor token", 403))
                else:
                    values = m.si_values()
                    session.submit(values, m.seq, self.st.sessions.actuators)
                    self.st.recordings.event(session.id, session.t, "command", {**values, "seq": m.seq})
            elif isinstance(m, PingMessage):
                await self.send(PongMessage(seq=m.seq).model_dump_json())
            elif isinstance(m, ClientHello):
                if m.protocol != PROTOCOL_VERSION:
                    await self.send(_error(f"protocol {m.protocol} not supported; this server speaks "
                                           f"{PROTOCOL_VERSION}", 409))
            elif isinstance(m, AuthMessage):
                await self.send(_error("already authenticated", 400))


@router.websocket("/ws/sessions/{session_id}")
async def session_socket(websocket: WebSocket, session_id: str, token: str | None = None):
    await Connection(websocket, websocket.app.state, session_id).run(token)
