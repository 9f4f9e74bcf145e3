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
    r = TestClient(viewer_app(8081)).get("/viewer?websocket=ws%3A%2F%2Ftestserver%3A8081%2F&fps=10")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert r.text == html
    # it may connect to the viser server on the page's own host name only
    csp = r.headers["content-security-policy"]
    assert "connect-src ws://testserver:8081 data: blob:;" in csp and "'wasm-unsafe-eval'" in csp, csp


def viewer_app(viser_port):
    from types import SimpleNamespace
    app = FastAPI()
    app.state.scene = SimpleNamespace(port=viser_port) if viser_port else None
    app.include_router(viewer.router)
    return app


def test_the_viewer_connects_only_to_the_services_own_viser_port():
    """Issue 22.1: /viewer?websocket= naming any other server is refused (400, saying what it must
    be): viser's client runs the GUI HTML its server sends, on this service's origin."""
    c = TestClient(viewer_app(8081))
    ok = ["ws://testserver:8081/", "ws://testserver:8081/?follow=abc&view=0123", "wss://testserver:8081"]
    for w in ok:
        assert c.get("/viewer", params={"websocket": w}).status_code == 200, w
    bad = ["ws://127.0.0.1:9999/", "ws://evil.example:8081/", "ws://testserver:8082/", "http://testserver:8081/",
           "ws://testserver:8081/other", "ws://user@testserver:8081/", "ws://testserver:8081/?x=1",
           "ws://testserver:notaport/", "", "javascript:alert(1)"]
    for w in bad:
        r = c.get("/viewer", params={"websocket": w})
        assert r.status_code == 400 and "websocket" in r.json()["detail"], (w, r.status_code, r.text[:200])
    assert "missing" in c.get("/viewer").json()["detail"]
    r = TestClient(viewer_app(None)).get("/viewer", params={"websocket": "ws://testserver:8081/"})
    assert r.status_code == 400 and "no 3D view" in r.json()["detail"]


def test_a_missing_client_is_a_clear_503(monkeypatch):
    def missing():
        raise RuntimeError("viser's client page is missing (x/index.html: No such file or directory)")
    monkeypatch.setattr(viewer, "viewer_html", missing)
    r = TestClient(viewer_app(8081)).get("/viewer?websocket=ws://testserver:8081/")
    assert r.status_code == 503 and "viser's client page is missing" in r.json()["detail"]
