"""The ACV training simulator service: FastAPI (REST, WebSocket, pages) and a viser 3D scene.

`app` uses `sim` (and `ident`); nothing imports `app`.  Entry point: `acv-server` / `python -m app`.

The folders are what a user does:

- ``app.training``: trainees steering sessions, the physics process and real-time loop, the
  WebSocket protocol, state streaming, session tracks, the viser 3D scene;
- ``app.identification``: engineers uploading trials, identification jobs, stored models;
- ``app.core``: what both share: settings, role tokens and auth, the SQLite store, static pages,
  health.

``app.main`` builds the FastAPI application from their routers; ``app.__main__`` is the command.
"""
