"""Content-Security-Policy for every HTML answer (issue 22.1).

Three policies, one per kind of page:

- **The pages** (static/: /trainee, /instructor, /identify, /recordings, /static/*.html) and
  every other HTML answer that sets none of its own (FastAPI's /docs): scripts only from this
  server (``script-src 'self'``, plus the SHA-256 of each inline ``<script>`` of the answer, which
  /docs has), styles only from this server, connections only to this server (``'self'`` covers
  its WebSockets), frames only from this server and from its other host name (the 3D view is
  loaded from there: static/common.js ``viewerUrl``), and no framing by anyone else.
- **The 3D view** (/viewer, app/training/viewer.py): viser's client unpacks its code at run time
  into an inline module script and WebAssembly (its page is one inline script: a zstd decoder in
  WebAssembly that writes a ``<script type=module>`` with the code, and its WebAssembly glue
  makes functions with ``Function(...)``), so it needs ``'unsafe-inline'``, ``'unsafe-eval'`` and
  ``'wasm-unsafe-eval'``: it is loaded from the other host name (another origin, where no token
  is kept), and its connections are limited to the viser
  server's WebSocket on the same host name (``connect-src``, with data: and blob:, which viser
  fetches for its own decoding), so that a link naming another
  server cannot connect anywhere else (the route refuses such links too).
- **Documents** (the debrief, a model's report): no script at all, inline styles (they are single
  self-contained files) and inline images.
"""
from __future__ import annotations

import base64
import hashlib
import re

_INLINE_SCRIPT = re.compile(rb"<script(?![^>]*\bsrc=)[^>]*>(.*?)</script>", re.S | re.I)


def other_host(host: str) -> str:
    """The other name of this machine that the 3D view is loaded from (static/common.js)."""
    return {"127.0.0.1": "localhost", "localhost": "127.0.0.1"}.get(host, host)


def split_host(host_header: str) -> tuple[str, str]:
    """("127.0.0.1", ":8000") from a Host header (IPv6 in brackets kept whole)."""
    m = re.fullmatch(r"(\[[^\]]*\]|[^:]*)(:\d+)?", host_header or "")
    return (m.group(1), m.group(2) or "") if m else ("", "")


def script_hashes(body: bytes) -> list[str]:
    return ["'sha256-" + base64.b64encode(hashlib.sha256(m.group(1)).digest()).decode() + "'"
            for m in _INLINE_SCRIPT.finditer(body)]


def page_policy(host_header: str, scheme: str, body: bytes = b"") -> str:
    host, port = split_host(host_header)
    alt = other_host(host)
    frames = " ".join(dict.fromkeys(f"{scheme}://{h}{port}" for h in (host, alt) if h))
    scripts = " ".join(["'self'", *script_hashes(body)])
    return (f"default-src 'self'; script-src {scripts}; style-src 'self'; img-src 'self' data: blob:; "
            f"connect-src 'self'; frame-src 'self' {frames}; frame-ancestors 'self'; "
            f"base-uri 'none'; form-action 'self'; object-src 'none'")


def viewer_policy(host_header: str, scheme: str, viser_port: int | None) -> str:
    host, port = split_host(host_header)
    ws = "wss" if scheme == "https" else "ws"
    # data: and blob: too: viser's client fetches its own data: URLs (decoding); neither leaves
    # the page
    connect = f"{ws}://{host}:{viser_port} data: blob:" if viser_port else "'none'"
    ancestors = " ".join(dict.fromkeys(f"{scheme}://{h}{port}" for h in (host, other_host(host)) if h))
    return (f"default-src 'self'; script-src 'self' 'unsafe-inline' 'unsafe-eval' 'wasm-unsafe-eval'; "
            f"style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; font-src 'self' data:; "
            f"worker-src 'self' blob:; connect-src {connect}; frame-ancestors 'self' {ancestors}; "
            f"base-uri 'none'; form-action 'none'; object-src 'none'")


DOCUMENT_POLICY = ("default-src 'none'; style-src 'unsafe-inline'; img-src 'self' data:; base-uri 'none'; "
                   "form-action 'none'; frame-ancestors 'self'")


class ContentSecurityPolicy:
    """ASGI middleware: an HTML answer without a Content-Security-Policy of its own gets the
    pages' policy (with the hashes of its inline scripts)."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        held: dict = {}

        async def wrapped(message):
            if message["type"] == "http.response.start":
                headers = message.get("headers", [])
                ctype = next((v for k, v in headers if k.lower() == b"content-type"), b"")
                has = any(k.lower() == b"content-security-policy" for k, _ in headers)
                if ctype.startswith(b"text/html") and not has:
                    held["start"], held["body"] = message, []     # wait for the body's scripts
                    return
                return await send(message)
            if message["type"] == "http.response.body" and "start" in held:
                held["body"].append(message.get("body", b""))
                if message.get("more_body"):
                    return
                body = b"".join(held.pop("body"))
                start = held.pop("start")
                host = next((v.decode("latin-1") for k, v in scope["headers"] if k == b"host"), "")
                policy = page_policy(host, scope.get("scheme", "http"), body)
                start = {**start, "headers": [*start.get("headers", []),
                                              (b"content-security-policy", policy.encode())]}
                await send(start)
                return await send({"type": "http.response.body", "body": body})
            return await send(message)

        await self.app(scope, receive, wrapped)
