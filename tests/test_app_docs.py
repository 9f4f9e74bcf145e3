"""The API docs work offline (issue 11, item 14): /docs (Swagger UI) loads every file from this
server (the fastapi-offline package), none from a CDN or another host; a browser with every
non-local request blocked still renders the operations list.  /redoc is off (ReDoc's bundle
loads its logo from its vendor's host)."""
from __future__ import annotations

import re
from pathlib import Path
from urllib.parse import urljoin, urlparse

import httpx
import pytest

from conftest import CHROMIUM
from servers import running_server

# src=/href= attributes, and the url the page's script hands to Swagger UI
REF = re.compile(r"""(?:src|href)\s*=\s*["']([^"']+)["']|\burl\s*:\s*["']([^"']+)["']""")


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("acv-docs"), viser=False) as s:
        yield s


def references(html: str) -> list[str]:
    return [a or b for a, b in REF.findall(html)]


def test_docs_reference_only_this_server(srv):
    page = "/docs"
    r = httpx.get(srv.url(page))
    assert r.status_code == 200 and "text/html" in r.headers["content-type"]
    html = r.text
    foreign = sorted({u for u in re.findall(r"""(?:https?:)?//[^\s"'<>)]+""", html)
                      if urlparse(u if u.startswith("http") else "http:" + u).netloc != f"127.0.0.1:{srv.port}"})
    assert not foreign, f"{page} refers to other hosts: {foreign}"
    refs = references(html)
    assert any(u.endswith(".js") for u in refs) and "/openapi.json" in refs, refs
    assert any(u.endswith(".css") for u in refs) and any("favicon" in u for u in refs), refs
    # Swagger UI would show a badge from validator.swagger.io when the server is not on localhost
    assert re.search(r'"validatorUrl"\s*:\s*null', html), "the online validator is not turned off"
    for u in refs:                                   # every file the page loads is served here
        a = httpx.get(urljoin(srv.url(page), u))
        assert a.status_code == 200 and a.content, f"{page}: {u} -> {a.status_code}"
    r = httpx.get(srv.url("/redoc"))                # not half offline: off, and the answer says where the docs are
    assert r.status_code == 404 and "/docs" in r.json()["detail"], r.text     # (issue 23.13)


@pytest.mark.skipif(not Path(CHROMIUM).exists(), reason=f"{CHROMIUM} is missing (apt-get install chromium)")
def test_docs_render_without_internet(browser, srv):
    page = "/docs"
    ctx = browser.new_context()
    blocked = []

    def only_local(route):
        host = urlparse(route.request.url).hostname
        if host in ("127.0.0.1", "localhost"):
            route.continue_()
        else:
            blocked.append(route.request.url)
            route.abort()

    ctx.route("**/*", only_local)
    p = ctx.new_page()
    errors = []
    p.on("pageerror", lambda e: errors.append(str(e)))
    p.goto(srv.url(page))
    p.locator(".opblock-summary-path").first.wait_for(timeout=30000)
    paths = p.locator(".opblock-summary-path").all_inner_texts()
    assert "/api/health" in paths and "/api/sessions" in paths, paths
    assert not blocked, f"{page} tried to reach other hosts: {blocked}"
    assert not errors, errors
    ctx.close()


def test_start_up_links_name_every_page_and_the_readme_quotes_them(tmp_path, capsys):
    """Issue 23.13: the start-up lines left out /recordings; README.md quotes them."""
    from types import SimpleNamespace

    from app.core.settings import Settings
    from app.main import print_banner
    tokens = SimpleNamespace(trainee="<trainee token>", instructor="<instructor token>", source="generated")
    print_banner(Settings(data_dir=tmp_path / "data", port=8000), tokens, 8081)
    lines = [ln for ln in capsys.readouterr().out.splitlines() if "http://" in ln]
    pages = {urlparse(re.search(r"https?://[^\s?]+", ln).group(0)).path for ln in lines}
    assert {"/trainee", "/instructor", "/identify", "/recordings", "/docs"} <= pages, lines
    readme = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    for ln in lines:
        if ":8000/" in ln:
            assert ln.rstrip() in readme, f"README.md does not quote the start-up line {ln!r}"
