"""/viewer: viser's client from the installed wheel with the frame-rate script in front of its
own scripts (app/training/viewer.py); the cap itself is measured in Chromium in
tests/test_app_bridge_browser.py."""
from __future__ import annotations

from pathlib import Path

import viser
from fastapi import FastAPI
from fastapi.testclient import TestClient

from app.training import viewer


def test_viewer_page_is_visers_client_with_the_frame_script_first():
    html = viewer.viewer_html()
    wheel = (Path(viser.__file__).resolve().parent / "client" / "build" / "index.html").read_text()
    i = html.index(viewer.FRAMES_SCRIPT)
    assert i < html.index("<script", i + len(viewer.FRAMES_SCRIPT)), "the cap must run before viser's scripts"
    assert html.replace(viewer.FRAMES_SCRIPT, "", 1) == wheel     # nothing else changed
    app = FastAPI()
    app.include_router(viewer.router)
    r = TestClient(app).get("/viewer?websocket=ws%3A%2F%2F127.0.0.1%3A1%2F&fps=10")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert r.text == html


def test_a_missing_client_is_a_clear_503(monkeypatch):
    def missing():
        raise RuntimeError("viser's client page is missing (x/index.html: No such file or directory)")
    monkeypatch.setattr(viewer, "viewer_html", missing)
    app = FastAPI()
    app.include_router(viewer.router)
    r = TestClient(app).get("/viewer")
    assert r.status_code == 503 and "viser's client page is missing" in r.json()["detail"]
