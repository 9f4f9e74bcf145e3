"""Browser tests of the exercises (issue 13, item 5) with Debian's Chromium: the trainee page shows
the briefing, the current objective with its live numbers, the instructor's notices, 'paused', and
the score at the end; the instructor page starts a session on an exercise from its picker and
pauses, resumes, resets and repositions it with the buttons.  No viser (the chart and the conning
display are enough here); screenshots go to the test artifacts."""
from __future__ import annotations

import json
import re
from pathlib import Path

import httpx
import pytest
from websockets.sync.client import connect

from conftest import CHROMIUM, publish_screenshot, wait_for, wait_js
from servers import running_server

pytestmark = pytest.mark.skipif(not Path(CHROMIUM).exists(), reason=f"{CHROMIUM} is missing (apt-get install chromium)")

QUICK = {   # finishes by itself in 6 s: a speed objective already met, then a time-out
    "id": "quick", "name": "Quick one", "briefing": "Hold on for a few seconds: this is the briefing text.",
    "start": {"x_m": 0, "y_m": 0, "heading_deg": 0, "speed_kn": 30}, "time_limit_s": 6,
    "scenery": {"markers": [{"name": "buoy", "at": [300, 0]}]},
    "objectives": [{"id": "fast", "type": "speed", "min_kn": 20},
                   {"id": "far", "type": "gate", "label": "far gate", "a": [3000, -50], "b": [3000, 50]}]}


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("acv-ex-browser"), viser=False) as s:
        assert httpx.post(s.url("/api/exercises"), json=QUICK, headers=s.headers()).status_code == 201
        yield s


def api(srv, method, path, **kw):
    return httpx.request(method, srv.url(path), headers=srv.headers(), timeout=30, **kw)


def text(page, sel) -> str:
    try:
        return page.locator(sel).inner_text(timeout=1000)
    except Exception:   # noqa: BLE001 -- not there yet
        return ""


def test_trainee_sees_briefing_objective_notices_and_score(browser, srv, artifacts_dir):
    s = api(srv, "POST", "/api/sessions", json={"exercise": "quick", "name": "T1"}).json()
    sid = s["id"]
    # the speed objective is met at once, the far gate is then current: paused there (the exercise's
    # clock stands still), so that a slow page load does not meet the time-out
    wait_for(lambda: api(srv, "GET", f"/api/sessions/{sid}/score").json()["current"] == "far", timeout=20)
    api(srv, "POST", f"/api/sessions/{sid}/pause")
    page = browser.new_page(viewport={"width": 1280, "height": 760})
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(srv.url(f"/trainee?session={sid}&control={s['control_token']}"))
    wait_for(lambda: "briefing text" in text(page, "#ex-briefing-text"), timeout=30)
    assert text(page, "#ex-name") == "Quick one"
    wait_for(lambda: text(page, "#ex-cur-label") == "far gate", timeout=20)
    wait_for(lambda: "bearing 000°" in text(page, "#ex-live") and " m" in text(page, "#ex-live"), timeout=10)
    live = text(page, "#ex-live")
    assert "cross-track" in live and "kn" in live and "s left" in live, live
    # paused: a badge and the clock say so
    wait_for(lambda: page.locator("#ex-paused").is_visible(), timeout=10)
    assert page.locator("#ex-clock-paused").is_visible()
    page.locator("#v-chart").click()
    wait_for(lambda: page.evaluate("ACVChart.instances.some((c) => c.info().scenery)"), timeout=10)
    page.wait_for_timeout(1000)
    shot = artifacts_dir / "exercise-trainee.png"
    page.screenshot(path=str(shot))
    # the instructor's actions come as notices
    api(srv, "PUT", f"/api/sessions/{sid}/wind", json={"speed_mps": 5, "from_deg": 90})
    wait_for(lambda: "changed the wind" in text(page, "#ex-notice"), timeout=10)
    api(srv, "POST", f"/api/sessions/{sid}/resume")
    wait_for(lambda: "resumed" in text(page, "#ex-notice"), timeout=10)
    wait_for(lambda: not page.locator("#ex-paused").is_visible(), timeout=10)
    # the time-out ends it: the score and the table
    wait_for(lambda: page.locator("#ex-result").is_visible(), timeout=30)
    final = text(page, "#ex-final-total")
    sc = api(srv, "GET", f"/api/sessions/{sid}/score").json()
    assert sc["finished"] and float(final) == pytest.approx(sc["total"], abs=0.05)
    table = text(page, "#ex-result table")
    assert "far gate" in table and "failed" in table and "passed" in table
    shot = artifacts_dir / "exercise-trainee-score.png"
    page.screenshot(path=str(shot))
    publish_screenshot(shot, "exercise-trainee.png")
    assert not errors, errors
    page.close()


def test_instructor_starts_pauses_resets_repositions(browser, srv, artifacts_dir):
    page = browser.new_page(viewport={"width": 1400, "height": 900})
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(srv.url(f"/instructor?token={srv.instructor_token}"))
    wait_for(lambda: page.locator("#ex-pick option[value=lane]").count() == 1, timeout=20)
    page.select_option("#ex-pick", "lane")
    assert "across the lane" in text(page, "#ex-pick-briefing")
    page.fill("#ex-name-in", "Ex 1")
    page.click("#ex-create")
    wait_for(lambda: page.locator("#ex-created-link").count() == 1, timeout=20)
    sid = re.search(r"session=([0-9a-f]+)", page.locator("#ex-created-link").get_attribute("href")).group(1)
    rec = api(srv, "GET", f"/api/sessions/{sid}").json()
    assert rec["exercise"] == "lane" and rec["name"] == "Ex 1"
    row = page.locator(f"#ex-sessions tr[data-id='{sid}']")
    wait_for(lambda: row.count() == 1 and "/" in row.locator("td").nth(3).inner_text(), timeout=20)
    # the trainee's controls, live: a command over the session's WebSocket shows in the row
    with connect(srv.ws_url(f"/ws/sessions/{sid}"), open_timeout=20) as ws:
        ws.send(json.dumps({"type": "auth", "token": rec["control_token"]}))
        ws.send(json.dumps({"type": "command", "rudder_deg": 12.0, "bow_thruster": -0.5, "pitch_stbd": 0.5}))
        wait_for(lambda: row.locator("td").nth(3).inner_text().endswith("/ 12.0")
                 and row.locator("td").nth(4).inner_text().endswith("/ 0.50")
                 and row.locator("td").nth(5).inner_text() == "-0.50", timeout=20)
    wait_for(lambda: "gate 1" in row.locator("td").nth(6).inner_text(), timeout=20)
    row.locator("button[data-action=pause]").click()
    wait_for(lambda: api(srv, "GET", f"/api/sessions/{sid}").json()["paused"], timeout=10)
    wait_for(lambda: row.locator("button[data-action=resume]").count() == 1, timeout=10)
    row.locator("button[data-action=resume]").click()
    wait_for(lambda: not api(srv, "GET", f"/api/sessions/{sid}").json()["paused"], timeout=10)
    # reposition: the form is filled with the craft's state, edited, and sent
    row.locator("button[data-action=reposition]").click()
    assert page.locator("#ex-repos").is_visible()
    page.fill("#ex-rx", "5000")
    page.fill("#ex-ry", "-2000")
    page.fill("#ex-rh", "270")
    page.fill("#ex-rs", "15")
    page.click("#ex-repos-go")
    st = wait_for(lambda: (lambda st: st if abs(st["x_m"] - 5000) < 50 else None)(
        api(srv, "GET", f"/api/sessions/{sid}").json()["state"]), timeout=10)
    assert abs(st["y_m"] + 2000) < 50 and abs(st["heading_deg"] - 270) < 5
    shot = artifacts_dir / "exercise-instructor.png"
    page.screenshot(path=str(shot))
    publish_screenshot(shot, "exercise-instructor.png")
    row.locator("button[data-action=reset]").click()
    wait_for(lambda: (lambda st: abs(st["x_m"]) < 100 and abs(st["y_m"]) < 50)(
        api(srv, "GET", f"/api/sessions/{sid}").json()["state"]), timeout=10)
    wait_for(lambda: "reset" in text(page, "#ex-msg"), timeout=5)
    assert not errors, errors
    page.close()


def test_the_exercise_link_always_starts_the_exercise(browser, srv):
    """Issue 23.4: /trainee?token=...&exercise=quick starts a new session on the exercise, even in a
    tab that had a free session before (which a plain /trainee?token= link continues); a reload of
    the exercise's page keeps its session."""
    page = browser.new_page(viewport={"width": 1280, "height": 760})
    page.goto(srv.url(f"/trainee?token={srv.trainee_token}&name=Free"))
    wait_js(page, "document.getElementById('status').textContent === 'connected'", what="the free session")
    free = page.evaluate("window.ACVTrainee.session()")
    page.goto(srv.url(f"/trainee?token={srv.trainee_token}"))           # the printed link: continues it
    wait_js(page, "document.getElementById('status').textContent === 'connected'", what="the free session again")
    assert page.evaluate("window.ACVTrainee.session()") == free
    page.goto(srv.url(f"/trainee?token={srv.trainee_token}&exercise=quick"))
    sid = wait_js(page, f"document.getElementById('status').textContent === 'connected' && "
                        f"window.ACVTrainee.session() !== {free!r} && window.ACVTrainee.session()",
                  what="a new session on the exercise")
    rec = api(srv, "GET", f"/api/sessions/{sid}").json()
    assert rec["exercise"] == "quick", rec
    wait_for(lambda: "briefing text" in text(page, "#ex-briefing-text"), timeout=30, what="the exercise's briefing")
    page.reload()
    wait_js(page, "document.getElementById('status').textContent === 'connected'", what="the exercise's session after a reload")
    assert page.evaluate("window.ACVTrainee.session()") == sid
    page.close()
