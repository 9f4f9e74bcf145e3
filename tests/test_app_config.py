"""/api/config and the service's version, in-process (no server): the protocol number is the one
the WebSocket speaks (app/training/protocol.py), the version pyproject.toml's (issue 24)."""
from __future__ import annotations

import importlib.metadata
import tomllib
from pathlib import Path
from types import SimpleNamespace

from fastapi import FastAPI
from fastapi.testclient import TestClient

from app.core import pages
from app.core.settings import load_settings
from app.training import protocol


def config_app():
    app = FastAPI()
    app.state.settings = load_settings({})
    app.state.scene = SimpleNamespace(port=8081)
    app.include_router(pages.router)
    return app


def test_config_says_the_protocol_the_websocket_speaks(monkeypatch):
    c = TestClient(config_app())
    assert c.get("/api/config").json()["protocol"] == protocol.PROTOCOL_VERSION
    monkeypatch.setattr(protocol, "PROTOCOL_VERSION", 7)        # one definition: it follows
    st = load_settings({})
    assert c.get("/api/config").json() == {"viser_port": 8081, "physics_hz": st.physics_hz,
                                           "stream_hz": st.stream_hz, "protocol": 7}


def test_the_service_version_is_pyprojects():
    from app import main
    project = tomllib.loads((Path(__file__).resolve().parent.parent / "pyproject.toml").read_text())["project"]
    assert main.VERSION == project["version"] == importlib.metadata.version("acv-trainer")
