"""The instructor page knows whose token it has and shows the wind that blows (issue 11, items 15
and 16): GET /api/whoami; opened with the trainee token (or a bad one) the page says so and
hides the instructor's controls; errors show in a banner at the top; the sessions' wind column
shows the mean wind now and the events still to come, not the scenario's base."""
from __future__ import annotations

import re
from pathlib import Path

import httpx
import pytest

from conftest import CHROMIUM, wait_for as conftest_wait_for, wait_js
from servers import running_server

browser_only = pytest.mark.skipif(not Path(CHROMIUM).exists(),
                                  reason=f"{CHROMIUM} is missing (apt-get install chromium)")
INSTRUCTOR_ONLY = ("fieldset.presets", "#wind-custom", "#sessions button.danger",
                   "#ex-sessions .ex-actions button")       # pause, reset, reposition (issue 22.8)


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("acv-instructor"), viser=False) as s:
        yield s


def wait_for(pred, timeout=15.0, step=0.2):
    return conftest_wait_for(pred, timeout, step)


def ramped_session(srv, name: str) -> dict:
    """A session whose scenario (8 m/s from 60 deg) ramped to 16 m/s from 135 deg over 1.5 s
    after 0.5 s, with one more step (to 4 m/s from 200 deg) still to come in 10 minutes."""
    s = httpx.post(srv.url("/api/sessions"), json={"name": name}, headers=srv.headers()).json()
    body = {"wind": {"speed_mps": 8.0, "from_deg": 60.0},
            "events": [{"after_s": 0.5, "kind": "ramp", "ramp_s": 1.5, "speed_mps": 16.0, "from_deg": 135.0},
                       {"after_s": 600.0, "kind": "step", "speed_mps": 4.0, "from_deg": 200.0}]}
    httpx.post(srv.url(f"/api/sessions/{s['id']}/scenario"), json=body, headers=srv.headers()).raise_for_status()
    wait_for(lambda: httpx.get(srv.url(f"/api/sessions/{s['id']}"), headers=srv.headers()).json()
             ["state"]["wind_speed_mps"] > 15.9)             # the ramp has run
    return s


def test_pages_are_served(srv):
    """static/ is found from app/core/pages.py (it was looked for in app/static/: every page 500)."""
    for path in ("/trainee", "/instructor", "/identify", "/static/common.js", "/static/instructor.js"):
        r = httpx.get(srv.url(path))
        assert r.status_code == 200 and r.content, (path, r.status_code)


def test_whoami_tells_the_role_of_a_token(srv):
    for role in ("trainee", "instructor"):
        r = httpx.get(srv.url("/api/whoami"), headers=srv.headers(role))
        assert r.status_code == 200 and r.json() == {"role": role}, r.text
    assert httpx.get(srv.url("/api/whoami")).status_code == 401
    assert httpx.get(srv.url("/api/whoami"), headers={"Authorization": "Bearer nope"}).status_code == 401


def test_session_list_gives_the_wind_now_and_to_come(srv):
    s = ramped_session(srv, "Ramp")
    got = next(x for x in httpx.get(srv.url("/api/sessions"), headers=srv.headers()).json() if x["id"] == s["id"])
    assert got["wind"]["speed_mps"] == 8.0                   # the scenario as applied, unchanged
    now = got["wind_now"]
    assert now["speed_mps"] == pytest.approx(16.0) and now["from_deg"] == pytest.approx(135.0), now
    assert now["t_s"] > 2.0
    (ev,) = got["wind_to_come"]                              # the ramp has run; the step has not
    assert ev["kind"] == "step" and ev["speed_mps"] == 4.0 and ev["from_deg"] == 200.0
    assert 590.0 < ev["starts_in_s"] < 598.0, ev


@browser_only
def test_instructor_page_shows_the_wind_that_blows(browser, srv):
    s = ramped_session(srv, "Gale")
    page = browser.new_page(viewport={"width": 1400, "height": 800})
    page.goto(srv.url(f"/instructor?token={srv.instructor_token}"))
    row = page.locator("#sessions tr", has_text="Gale")
    row.wait_for(timeout=15000)
    cell = row.locator("td").nth(6)                           # the wind column
    wait_for(lambda: "16.0 m/s from 135°" in cell.inner_text())
    text = cell.inner_text()
    assert "8.0 m/s from 060°" not in text, text              # not the scenario's base
    assert "4.0 m/s from 200°" in text and re.search(r"in 59\d s", text), text   # still to come
    page.close()
    httpx.delete(srv.url(f"/api/sessions/{s['id']}"), headers=srv.headers())


@browser_only
def test_instructor_page_with_the_trainee_token_says_so(browser, srv):
    httpx.post(srv.url("/api/sessions"), json={"name": "Watched"}, headers=srv.headers("trainee")).raise_for_status()
    page = browser.new_page(viewport={"width": 1400, "height": 800})
    page.goto(srv.url(f"/instructor?token={srv.trainee_token}"))
    notice = page.locator("#role-notice")
    notice.wait_for(state="visible", timeout=10000)
    assert "trainee token" in notice.inner_text() and "instructor token" in notice.inner_text()
    assert page.locator("#status").inner_text() != "connected"
    page.locator("#sessions tr", has_text="Watched").wait_for(timeout=10000)   # a trainee may read the list
    page.locator("#ex-sessions tr", has_text="Watched").wait_for(timeout=10000)
    for sel in INSTRUCTOR_ONLY:                               # but not change the wind or delete
        loc = page.locator(sel)
        assert sel.startswith("#sessions") or loc.count() > 0, sel      # there, and hidden
        assert all(not loc.nth(i).is_visible() for i in range(loc.count())), sel
    page.close()
    # a token that is no role token: said, and nothing to do
    page = browser.new_page(viewport={"width": 1400, "height": 800})
    page.goto(srv.url("/instructor?token=not-a-token"))
    notice = page.locator("#role-notice")
    notice.wait_for(state="visible", timeout=10000)
    assert "not valid" in notice.inner_text()
    for sel in (*INSTRUCTOR_ONLY, "#new-session"):
        loc = page.locator(sel)
        assert all(not loc.nth(i).is_visible() for i in range(loc.count())), sel
    page.close()


@browser_only
def test_instructor_page_errors_show_at_the_top(browser, srv):
    httpx.post(srv.url("/api/sessions"), json={"name": "Target"}, headers=srv.headers()).raise_for_status()
    page = browser.new_page(viewport={"width": 1400, "height": 500})
    page.goto(srv.url(f"/instructor?token={srv.instructor_token}"))
    wait_js(page, "document.getElementById('status').textContent === 'connected'", timeout=15)
    page.fill("#n-speed", "99")                               # over the 60 kn limit: 422
    page.click("#create")
    banner = page.locator("#banner")
    banner.wait_for(state="visible", timeout=10000)
    assert "422" in banner.inner_text() and "speed_kn" in banner.inner_text(), banner.inner_text()
    box = banner.bounding_box()                               # where the user looks: in view, at the top
    assert box is not None and 0 <= box["y"] < 120, box
    assert not page.locator("#role-notice").is_visible()
    # the exercise panel's errors go to the banner too (issue 22.8): a reposition at 999 kn
    page.click("#banner-close")
    page.locator("#ex-sessions tr", has_text="Target").locator("button[data-action=reposition]").click()
    page.fill("#ex-rs", "999")
    page.click("#ex-repos-go")
    banner.wait_for(state="visible", timeout=10000)
    assert "422" in banner.inner_text() and "speed_kn" in banner.inner_text(), banner.inner_text()
    for sel in (*INSTRUCTOR_ONLY, "#new-session"):           # the instructor sees every control
        assert page.locator(sel).first.is_visible(), sel
    page.close()
