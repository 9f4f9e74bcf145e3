"""The ACV training simulator service: FastAPI (REST, WebSocket, pages) and a viser 3D scene.

`app` uses `sim` (and `ident`); nothing imports `app`.  Entry point: `acv-server` / `python -m app`.
"""
