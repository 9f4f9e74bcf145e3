"""Every list route is paged (?limit=, ?offset=; X-Total-Count and Link: rel="next"), against a
real server: a list answer never grows with the store."""
from __future__ import annotations

import contextlib
import io

import httpx
import pytest

from servers import running_server
from sim.cli import main as acv_sim


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    d = tmp_path_factory.mktemp("paging")
    with running_server(d / "data", viser=False) as s:
        p = d / "z.csv"
        with contextlib.redirect_stdout(io.StringIO()):
            assert acv_sim(["zigzag", "10", "--duration-s", "20", "--seed", "1", "--out", str(p)]) == 0
        text = p.read_text()
        for i in range(3):      # three different files (the store keeps one copy of equal bytes)
            r = httpx.post(s.url("/api/trials"), headers=s.headers(), timeout=60,
                           files={"file": (f"z{i}.csv", (f"# copy: {i}\n" + text).encode(), "text/csv")})
            assert r.status_code == 201, r.text
        yield s


def test_trials_are_paged(srv):
    h = srv.headers("trainee")
    every = httpx.get(srv.url("/api/trials"), headers=h).json()
    assert len(every) == 3
    r = httpx.get(srv.url("/api/trials"), params={"limit": 2}, headers=h)
    assert r.status_code == 200 and [t["id"] for t in r.json()] == [t["id"] for t in every[:2]]
    assert r.headers["X-Total-Count"] == "3"
    assert r.headers["Link"] == '</api/trials?limit=2&offset=2>; rel="next"'
    nxt = httpx.get(srv.url("/api/trials?limit=2&offset=2"), headers=h)
    assert [t["id"] for t in nxt.json()] == [every[2]["id"]] and "Link" not in nxt.headers
    assert httpx.get(srv.url("/api/trials"), params={"offset": 10}, headers=h).json() == []


@pytest.mark.parametrize("path", ["/api/trials", "/api/models", "/api/sessions", "/api/identifications",
                                  "/api/recordings"])
def test_limits_are_bounded(srv, path):
    h = srv.headers()
    assert httpx.get(srv.url(path), params={"limit": 1}, headers=h).status_code == 200
    for bad in ({"limit": 0}, {"limit": 1001}, {"offset": -1}, {"limit": "x"}):
        r = httpx.get(srv.url(path), params=bad, headers=h)
        assert r.status_code == 422, (path, bad, r.status_code)
        assert "limit" in r.json()["detail"] or "offset" in r.json()["detail"]


def test_models_are_paged_with_the_default_first(srv):
    r = httpx.get(srv.url("/api/models"), params={"limit": 1}, headers=srv.headers())
    assert r.headers["X-Total-Count"] == "1" and r.json()[0]["id"] == "default"
