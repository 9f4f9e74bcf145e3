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
WebSocket given in ``?websocket=``, as viser's client does on viser's own port.
"""
from __future__ import annotations

import functools
from pathlib import Path

from fastapi import APIRouter, HTTPException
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


@router.get("/viewer", include_in_schema=False)
def viewer_page():
    try:
        html = viewer_html()
    except RuntimeError as e:
        raise HTTPException(503, str(e)) from None
    return HTMLResponse(html, headers={"Cache-Control": "no-cache", "X-Content-Type-Options": "nosniff",
                                       "Referrer-Policy": "no-referrer"})
