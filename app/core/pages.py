"""The pages (static/: plain HTML, JS, CSS): /trainee, /instructor, /static/*, and /api/config.

The pages carry their token in the URL (?token=...), send it as a bearer token to the API and in
the WebSocket auth message, and learn the viser port from /api/config.
"""
from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import FileResponse, RedirectResponse, Response

STATIC = Path(__file__).resolve().parents[2] / "static"     # source checkout / editable install (app/core/pages.py -> static/)


def static_dir(request: Request) -> Path:
    d = request.app.state.settings.static_dir
    return Path(d).resolve() if d else STATIC

router = APIRouter(tags=["pages"])

PAGES = {"trainee": "trainee.html", "instructor": "instructor.html"}
TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
         ".css": "text/css; charset=utf-8", ".png": "image/png", ".svg": "image/svg+xml"}
HEADERS = {"Cache-Control": "no-cache", "X-Content-Type-Options": "nosniff", "Referrer-Policy": "no-referrer"}


@router.get("/", include_in_schema=False)
def index():
    return RedirectResponse("/static/index.html")


@router.get("/favicon.ico", include_in_schema=False)
def favicon():
    return Response(status_code=204)


@router.get("/trainee", include_in_schema=False)
def trainee_page(request: Request):
    return FileResponse(static_dir(request) / PAGES["trainee"], media_type=TYPES[".html"], headers=HEADERS)


@router.get("/instructor", include_in_schema=False)
def instructor_page(request: Request):
    return FileResponse(static_dir(request) / PAGES["instructor"], media_type=TYPES[".html"], headers=HEADERS)


@router.get("/static/{name}", include_in_schema=False)
def static_file(name: str, request: Request):
    root = static_dir(request)
    p = (root / name).resolve()
    if p.parent != root or not p.is_file() or p.suffix not in TYPES:
        raise HTTPException(404, f"no static file {name!r}")
    return FileResponse(p, media_type=TYPES[p.suffix], headers=HEADERS)


@router.get("/api/config", tags=["health"])
def config(request: Request) -> dict:
    """What the pages need to know: the viser port and the rates (no auth; no secrets)."""
    st = request.app.state
    scene = st.scene
    return {"viser_port": scene.port if scene else None, "physics_hz": st.settings.physics_hz,
            "stream_hz": st.settings.stream_hz, "protocol": 1}
