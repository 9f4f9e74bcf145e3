"""Request bodies take JSON types as the schema says: no boolean where a number is asked for (it was
accepted: {"wind": {"speed_mps": false}} on POST /api/scenario was applied to every session), no
string for a number, no float for an integer; every refusal is a 422 naming the field, and
nothing is applied."""
from __future__ import annotations

import httpx
import pytest

from servers import running_server


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("strict") / "data", viser=False) as s:
        yield s


BAD = [
    ("post", "/api/scenario", {"wind": {"speed_mps": False, "from_deg": 0.0}}, "speed_mps"),
    ("post", "/api/scenario", {"events": [{"after_s": 0, "speed_mps": 1, "from_deg": 0, "gust_dir_deg": False}]},
     "gust_dir_deg"),
    ("put", "/api/wind", {"speed_mps": 2.0, "from_deg": 10.0, "seed": False}, "seed"),
    ("put", "/api/wind", {"speed_mps": "2", "from_deg": 10.0}, "speed_mps"),
    ("put", "/api/wind", {"speed_mps": 2.0, "from_deg": 10.0, "seed": 1.5}, "seed"),
    ("post", "/api/sessions", {"speed_kn": True}, "speed_kn"),
    ("post", "/api/identifications", {"trial_ids": "abc"}, "trial_ids"),
    ("post", "/api/telemetry", {"session_id": 5}, "session_id"),
    ("post", "/api/telemetry", {"session_id": "x", "options": {"theta_q": True}}, "theta_q"),
]


@pytest.mark.parametrize("method,path,body,field", BAD, ids=[f"{m} {p} {f}" for m, p, _, f in BAD])
def test_wrong_json_types_are_refused(srv, method, path, body, field):
    before = httpx.get(srv.url("/api/sessions"), headers=srv.headers()).json()
    r = httpx.request(method.upper(), srv.url(path), json=body, headers=srv.headers(), timeout=30)
    assert r.status_code == 422, (r.status_code, r.text)
    assert field in r.json()["detail"], r.json()
    after = httpx.get(srv.url("/api/sessions"), headers=srv.headers()).json()
    assert [(s["id"], s["wind"]) for s in after] == [(s["id"], s["wind"]) for s in before]


def test_numbers_as_json_integers_are_still_numbers(srv):
    r = httpx.put(srv.url("/api/wind"), json={"speed_mps": 2, "from_deg": 10, "seed": 3}, headers=srv.headers())
    assert r.status_code == 200, r.text


def test_an_integral_float_is_an_integer(srv):
    """JSON Schema's integer includes 171.0 (schemathesis sends it as schema-valid)."""
    r = httpx.put(srv.url("/api/wind"), json={"speed_mps": 2, "from_deg": 10, "seed": 171.0}, headers=srv.headers())
    assert r.status_code == 200 and r.json()["wind"]["seed"] == 171, r.text
