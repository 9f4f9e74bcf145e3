"""The pages (static/: plain HTML, JS, CSS): /trainee, /instructor, /recordings (replay and debrief), /static/*, /api/config and
/api/whoami (the role of the page's token, so a page opened with the wrong one can say so).

The pages carry their token in the URL (?token=...), send it as a bearer token to the API and in
the WebSocket auth message, and learn the viser port from /api/config.
"""
from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, Depends, HTTPException, Request
from fastapi.responses import FileResponse, RedirectResponse, Response

from ..training import protocol
from .auth import Role, require_any

STATIC = Path(__file__).resolve().parents[2] / "static"     # static/ beside app/ (source checkout / editable install)


def static_dir(request: Request) -> Path:
    d = request.app.state.settings.static_dir
    return Path(d).resolve() if d else STATIC

router = APIRouter(tags=["pages"])

PAGES = {"trainee": "trainee.html", "instructor": "instructor.html", "recordings": "recordings.html"}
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


@router.get("/recordings", include_in_schema=False)
def recordings_page(request: Request):
    return FileResponse(static_dir(request) / PAGES["recordings"], media_type=TYPES[".html"], headers=HEADERS)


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
            "stream_hz": st.settings.stream_hz, "protocol": protocol.PROTOCOL_VERSION}


@router.get("/api/whoami", tags=["health"],
            responses={401: {"description": "no valid role token"}})
def whoami(role: Role = Depends(require_any)) -> dict:
    """The role of the bearer token: ``{"role": "trainee"}`` or ``{"role": "instructor"}``; 401
    for anything else (a session's control token is no role token)."""
    return {"role": role.value}
