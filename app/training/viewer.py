"""The 3D viewer's page, /viewer: viser's own client (from the installed viser wheel, read at
start, not copied into this repository) with one script of ours in front of it,
static/viewer-frames.js, which caps the viewer's frame rate (``?fps=``; default 30 frames a
second with a GPU, 5 when WebGL renders in software) and, in software rendering, halves its pixel
ratio (unless the page set viser's ``?fixedDpr=``).

Why: with software WebGL (SwiftShader, no GPU, as on many classroom PCs) viser's client renders
as fast as it can while the scene changes (at 20 Hz here), which takes 70-87 % of a core in
Chromium's GPU process and starves the trainee page's socket and keys on a 2-core PC
(docs/benchmarks.md, browser-latency).  A frame there costs the GPU process 0.1-0.25 s of CPU
(measured: 4-7 frames/s at 70-87 % of a core), so the cost is per frame and per pixel: fewer
frames and a quarter of the pixels give the page's socket and keys their CPU back.

The page is served by this app (its port), and the viewer connects to the viser server's
WebSocket given in ``?websocket=``, as viser's client does on viser's own port; only this
service's own viser port is accepted there, and the page's Content-Security-Policy lets it connect
nowhere else (app/core/csp.py).
"""
from __future__ import annotations

import functools
from pathlib import Path

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import HTMLResponse

router = APIRouter(tags=["pages"])

FRAMES_SCRIPT = '<script src="/static/viewer-frames.js"></script>'


@functools.lru_cache(maxsize=1)
def viewer_html() -> str:
    """viser's client page with the frame-rate script first in its <head> (so it runs before
    viser's own scripts); ``RuntimeError`` when the installed viser has no built client."""
    import viser
    path = Path(viser.__file__).resolve().parent / "client" / "build" / "index.html"
    try:
        html = path.read_text(encoding="utf-8")
    except OSError as e:
        raise RuntimeError(f"viser's client page is missing ({path}: {e.strerror})") from None
    i = html.find("<head>")
    if i < 0:
        raise RuntimeError(f"viser's client page {path} has no <head>")
    i += len("<head>")
    return html[:i] + FRAMES_SCRIPT + html[i:]


def check_websocket(value: str | None, host_header: str, viser_port: int | None) -> str | None:
    """None when ``?websocket=`` names this service's own viser server (ws:// or wss:// on the
    host name the page was loaded from, the viser port, path /, and only ``follow`` / ``view`` in
    its query), else what is wrong with it.  A link naming any other server is refused: viser's
    client runs the GUI HTML its server sends, so another server could run script on this
    service's origin (issue 22.1)."""
    from urllib.parse import parse_qsl, urlsplit
    from ..core.csp import split_host
    if viser_port is None:
        return "this server runs no 3D view (started with --no-viser)"
    if not value:
        return "?websocket= is missing: open the 3D view from the trainee or instructor page"
    try:
        u = urlsplit(value)
        port = u.port
    except ValueError:
        return "?websocket= is not a WebSocket address"
    host, _ = split_host(host_header)
    want = f"ws://{host}:{viser_port}/"
    if u.scheme not in ("ws", "wss") or (u.hostname or "") != host.strip("[]") or port != viser_port:
        return f"?websocket= must be this service's own 3D view, {want} (it names {u.scheme}://{u.netloc}/)"
    if u.path not in ("", "/") or u.fragment or u.username or u.password:
        return f"?websocket= must be {want} with at most ?follow= and ?view="
    if any(k not in ("follow", "view") for k, _ in parse_qsl(u.query, keep_blank_values=True)):
        return f"?websocket= may carry only follow= and view= (it has {u.query!r})"
    return None


@router.get("/viewer", include_in_schema=False)
def viewer_page(request: Request, websocket: str | None = None):
    from ..core.csp import viewer_policy
    scene = request.app.state.scene
    port = scene.port if scene is not None else None
    host = request.headers.get("host", "")
    wrong = check_websocket(websocket, host, port)
    if wrong is not None:
        raise HTTPException(400, wrong)
    try:
        html = viewer_html()
    except RuntimeError as e:
        raise HTTPException(503, str(e)) from None
    return HTMLResponse(html, headers={"Cache-Control": "no-cache", "X-Content-Type-Options": "nosniff",
                                       "Referrer-Policy": "no-referrer",
                                       "Content-Security-Policy": viewer_policy(host, request.url.scheme, port)})
