"""Request bodies: checked before they are read, capped, timed, and counted per client (issue 22).

FastAPI reads and parses a route's JSON body before it runs the route's dependencies, the token
check among them: without this middleware an 80 MiB body with no token was read whole (12.9 s,
+1 GB of memory) before its 401, and a body that never ended held its connection for ever.
``BodyGuard`` is a pure ASGI middleware in front of the routes.  For an HTTP request that carries
a body (Content-Length above 0, or chunked) on a route of the app, in this order:

1. the role token, from ``Authorization: Bearer`` (or ``?token=`` on a route that takes it), is
   checked against what the route's dependencies ask for (found once per route in its dependency
   tree: ``require_instructor``, ``require_any``, ``require_reader``): 401 or 403 at once, with
   the route's own words, before a byte of the body is read;
2. at most ``max_bodies_per_client`` bodies arrive at once from one client address (429);
3. a JSON body over ``max_json_bytes`` gets 413: at once when its Content-Length says so, else
   as soon as the bytes counted pass it;
4. the whole body must arrive within ``json_body_timeout_s`` (408).
The body, read here (it is small), is then handed to the route as it came.

A route that streams its body itself with limits of its own (the trial upload: its size cap and
timeouts, app/identification/api_trials.py) is marked with ``@own_body_limits``: it gets steps 1
and 2 (its slot held until its body has arrived), not 3 and 4.  An answer sent before the body
has been read whole closes the connection (``Connection: close``), so that a client cannot keep
a connection by never finishing its body.  Requests to no route, WebSockets and lifespan pass
through untouched.
"""
from __future__ import annotations

import asyncio
import json
from collections import defaultdict

from starlette.routing import Match

from .auth import require_any, require_instructor, require_reader

INSTRUCTOR, ANY, READER = "instructor", "any", "reader"

UNAUTHORIZED = "missing or invalid bearer token (Authorization: Bearer <token>)"
UNAUTHORIZED_READER = "missing or invalid token (Authorization: Bearer <token> or ?token=)"
FORBIDDEN = "this action needs the instructor token"


def own_body_limits(endpoint):
    """Mark a route's endpoint that reads its body itself, with limits of its own."""
    endpoint.__acv_own_body_limits__ = True
    return endpoint


def _needs(dependant) -> str | None:
    """The role a route's dependency tree asks for: INSTRUCTOR, ANY, READER or None."""
    found, stack = set(), [dependant]
    while stack:
        d = stack.pop()
        call = getattr(d, "call", None)
        if call is require_instructor:
            found.add(INSTRUCTOR)
        elif call is require_any:
            found.add(ANY)
        elif call is require_reader:
            found.add(READER)
        stack.extend(getattr(d, "dependencies", ()) or ())
    for role in (INSTRUCTOR, ANY, READER):
        if role in found:
            return role
    return None


def _flatten(routes):
    """Every route with a dependency tree, in the router's order; FastAPI 0.168 keeps an included
    router's routes behind an ``_IncludedRouter`` whose ``effective_candidates()`` gives them with
    their full paths (older versions list them flat)."""
    for r in routes:
        if hasattr(r, "effective_candidates"):
            yield from _flatten(r.effective_candidates())
        elif getattr(r, "dependant", None) is not None and hasattr(r, "matches"):
            yield r


def _bearer(headers: list) -> str | None:
    for k, v in headers:
        if k == b"authorization":
            scheme, _, cred = v.decode("latin-1").partition(" ")
            return cred.strip() if scheme.lower() == "bearer" and cred.strip() else None
    return None


def _query_token(query: bytes) -> str | None:
    from urllib.parse import parse_qsl
    for k, v in parse_qsl(query.decode("latin-1"), keep_blank_values=False):
        if k == "token":
            return v
    return None


class _Abort(Exception):
    def __init__(self, status: int, detail: str, headers: dict | None = None):
        self.status, self.detail, self.headers = status, detail, headers or {}


async def _answer(send, status: int, detail: str, headers: dict | None = None) -> None:
    body = json.dumps({"detail": detail}).encode()
    hdrs = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
            (b"connection", b"close")]
    hdrs += [(k.lower().encode(), v.encode()) for k, v in (headers or {}).items()]
    await send({"type": "http.response.start", "status": status, "headers": hdrs})
    await send({"type": "http.response.body", "body": body})


class BodyGuard:
    def __init__(self, app):
        self.app = app
        self._routes: dict[int, tuple[str | None, bool]] = {}
        self._flat: list | None = None          # the app's routes, included routers flattened
        self.in_flight: defaultdict[str, int] = defaultdict(int)     # client address -> bodies arriving

    # -- the route a request goes to, and what it needs ----------------------------------------
    def _route_of(self, scope):
        app = scope.get("app")
        if self._flat is None:
            self._flat = list(_flatten(getattr(getattr(app, "router", None), "routes", ())))
        for route in self._flat:
            dependant = route.dependant
            match, _ = route.matches(scope)
            if match is Match.FULL:
                key = id(route)
                if key not in self._routes:
                    own = bool(getattr(route.endpoint, "__acv_own_body_limits__", False))
                    self._routes[key] = (_needs(dependant), own)
                return app, self._routes[key]
        return app, None

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = scope.get("headers") or []
        length, chunked = None, False
        for k, v in headers:
            if k == b"content-length":
                try:
                    length = int(v)
                except ValueError:
                    length = None
            elif k == b"transfer-encoding" and b"chunked" in v.lower():
                chunked = True
        if not chunked and not length:
            return await self.app(scope, receive, send)          # no body
        app, found = self._route_of(scope)
        if found is None:                                        # 404 / 405: no body is read
            return await self.app(scope, receive, _closing(send, lambda: False))
        needs, own = found
        settings = app.state.settings
        try:
            self._check_role(app, scope, headers, needs)
        except _Abort as e:
            return await _answer(send, e.status, e.detail, e.headers)
        client = scope["client"][0] if scope.get("client") else "?"
        cap = settings.max_bodies_per_client
        if self.in_flight[client] >= cap:
            return await _answer(send, 429, f"{cap} request bodies are already arriving from this client "
                                            f"address (ACV_MAX_BODIES_PER_CLIENT); send one when one is done",
                                 {"Retry-After": "1"})
        self.in_flight[client] += 1
        held = [True]

        def release():
            if held[0]:
                held[0] = False
                self.in_flight[client] -= 1
                if self.in_flight[client] <= 0:
                    del self.in_flight[client]

        try:
            if own:
                await self._pass_streaming(scope, receive, send, release)
            else:
                await self._read_then_pass(scope, receive, send, settings, length, release)
        finally:
            release()

    @staticmethod
    def _check_role(app, scope, headers, needs) -> None:
        if needs is None:
            return
        token = _bearer(headers)
        if token is None and needs == READER:
            token = _query_token(scope.get("query_string", b""))
        role = app.state.tokens.role_of(token)
        if role is None:
            raise _Abort(401, UNAUTHORIZED_READER if needs == READER else UNAUTHORIZED,
                         {"WWW-Authenticate": "Bearer"})
        if needs == INSTRUCTOR and role.value != "instructor":
            raise _Abort(403, FORBIDDEN)

    async def _pass_streaming(self, scope, receive, send, release):
        finished = [False]

        async def counted():
            msg = await receive()
            if msg["type"] != "http.request" or not msg.get("more_body", False):
                finished[0] = True
                release()                                        # its body has arrived (or gone)
            return msg

        await self.app(scope, counted, _closing(send, lambda: finished[0]))

    async def _read_then_pass(self, scope, receive, send, settings, length, release):
        cap, limit_s = settings.max_json_bytes, settings.json_body_timeout_s
        if length is not None and length > cap:
            return await _answer(send, 413, f"the request body ({length} bytes) is larger than the limit of "
                                            f"{cap} bytes (ACV_MAX_JSON_BYTES)")
        loop = asyncio.get_running_loop()
        deadline = loop.time() + limit_s
        parts, total = [], 0
        while True:
            try:
                msg = await _within(receive(), deadline - loop.time())
            except asyncio.TimeoutError:
                return await _answer(send, 408, f"the request body did not arrive within {limit_s:g} s "
                                                f"(ACV_JSON_BODY_TIMEOUT_S); nothing was done")
            if msg["type"] == "http.disconnect":
                return                                           # the client went away: nothing to answer
            chunk = msg.get("body", b"")
            total += len(chunk)
            if total > cap:
                return await _answer(send, 413, f"the request body is larger than the limit of {cap} bytes "
                                                f"(ACV_MAX_JSON_BYTES)")
            parts.append(chunk)
            if not msg.get("more_body", False):
                break
        release()
        body = b"".join(parts)
        given = [False]

        async def replay():
            if not given[0]:
                given[0] = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)


async def _within(awaitable, seconds: float):
    """``await awaitable`` within ``seconds`` (asyncio.TimeoutError after).  asyncio.timeout (3.11)
    does not suspend when the awaitable is ready, as a body already received is: a quick body then
    holds its per-client slot without the event loop turning, so bursts of quick requests are never
    counted as bodies arriving at once."""
    if hasattr(asyncio, "timeout"):
        async with asyncio.timeout(max(0.0, seconds)):
            return await awaitable
    return await asyncio.wait_for(awaitable, timeout=max(0.0, seconds))


def _closing(send, body_done):
    """``send`` that adds ``Connection: close`` to an answer started before the body was read."""
    async def wrapped(msg):
        if msg["type"] == "http.response.start" and not body_done():
            hdrs = [(k, v) for k, v in msg.get("headers", []) if k.lower() != b"connection"]
            msg = {**msg, "headers": hdrs + [(b"connection", b"close")]}
        await send(msg)
    return wrapped
