"""Browser test with Debian's Chromium (never a browser download) driven by playwright-python:
the trainee page steers a craft with the keyboard, the HUD heading changes, and the viser 3D
canvas is present inside the iframe; the instructor page lists the sessions.  Screenshots go to
the test artifacts (the README's pictures are made by scripts/screenshots)."""
from __future__ import annotations

import re
import time
from pathlib import Path

import httpx
import pytest

from conftest import CHROMIUM, wait_for, wait_js
from servers import running_server

pytestmark = pytest.mark.skipif(not Path(CHROMIUM).exists(), reason=f"{CHROMIUM} is missing (apt-get install chromium)")


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("acv-browser"), viser=True) as s:
        yield s


def heading(page) -> float:
    return float(page.locator("#h-heading").inner_text())




def dismiss_viewer_notices(page):
    """Close viser's 'software WebGL' notice (headless Chromium has no GPU) before a screenshot."""
    try:
        page.frame_locator("#view").locator(".mantine-Notification-closeButton").first.click(timeout=2000)
    except Exception:   # noqa: BLE001 -- no notice: nothing to close
        pass


def canvas_in_viewer(page):
    frame = page.frame_locator("#view")
    try:
        return frame.locator("canvas").count() > 0
    except Exception:   # noqa: BLE001 -- the frame may still be loading
        return False


def test_trainee_page_keys_turn_the_craft(browser, srv, artifacts_dir):
    page = browser.new_page(viewport={"width": 1280, "height": 760})
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(srv.url(f"/trainee?token={srv.trainee_token}&name=Trainee%201"))
    wait_js(page, "document.getElementById('status').textContent === 'connected'", timeout=30)
    wait_for(lambda: page.locator("#h-heading").inner_text() not in ("–", ""))
    sid = re.search(r"session=([0-9a-f]+)", page.url).group(1)
    h0 = heading(page)
    for _ in range(4):                               # 4 x 5 deg of starboard rudder
        page.keyboard.press("ArrowRight")
    wait_for(lambda: page.locator("#h-rudder-cmd").inner_text() == "20")
    wait_for(lambda: (heading(page) - h0) % 360.0 > 1.0 and (heading(page) - h0) % 360.0 < 180.0, timeout=40)
    # the server agrees: the session turned to starboard under the page's command
    s = httpx.get(srv.url(f"/api/sessions/{sid}"), headers=srv.headers()).json()
    assert s["state"]["rudder_cmd_deg"] == 20.0 and s["state"]["r_degps"] > 0
    page.keyboard.press("c")
    wait_for(lambda: page.locator("#h-rudder-cmd").inner_text() == "0")
    page.keyboard.press("ArrowUp")                   # pitch up/down change the pitch command
    page.keyboard.press("ArrowDown")
    page.keyboard.press("ArrowDown")
    wait_for(lambda: httpx.get(srv.url(f"/api/sessions/{sid}"), headers=srv.headers()).json()
             ["state"]["pitch_port_cmd"] < 1.0)
    # the 3D view: viser's client inside the iframe draws on a canvas
    wait_for(lambda: canvas_in_viewer(page), timeout=60)
    assert srv.viser_url.rstrip("/").split(":")[-1] in page.locator("#view").get_attribute("src")
    wait_for(lambda: httpx.get(srv.url("/api/health")).json()["viser"]["clients"] >= 1)
    time.sleep(3.0)                                  # let the scene and camera settle for the picture
    dismiss_viewer_notices(page)
    shot = artifacts_dir / "trainee.png"
    page.screenshot(path=str(shot))
    assert shot.stat().st_size > 10_000
    assert not errors, errors
    page.close()


def test_instructor_page_lists_sessions_and_applies_wind(browser, srv, artifacts_dir):
    for name, heading in (("Bravo", 300.0), ("Charlie", 60.0)):
        httpx.post(srv.url("/api/sessions"), json={"name": name, "heading_deg": heading},
                   headers=srv.headers("trainee")).raise_for_status()
    page = browser.new_page(viewport={"width": 1400, "height": 800})
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(srv.url(f"/instructor?token={srv.instructor_token}"))
    wait_js(page, "document.getElementById('status').textContent === 'connected'", timeout=30)
    wait_for(lambda: "Charlie" in page.locator("#sessions").inner_text())
    page.get_by_role("button", name="2 m/s from 90°").click()
    wait_for(lambda: all(s["wind"]["speed_mps"] == 2.0 and s["wind"]["from_deg"] == 90.0
                         for s in httpx.get(srv.url("/api/sessions"), headers=srv.headers()).json()))
    wait_for(lambda: "2.0 m/s from 090°" in page.locator("#sessions").inner_text())
    track = page.locator("#sessions tr", has_text="Charlie").locator("a.track")      # the debrief download
    assert "/track.csv?token=" in track.get_attribute("href")
    with page.expect_download() as dl:
        track.click(force=True)      # no wait for two "stable" frames: the viewer's software WebGL starves them
    text = Path(dl.value.path()).read_text()
    assert "# manoeuvre: training session Charlie" in text and "rudder_deg" in text
    wait_for(lambda: canvas_in_viewer(page), timeout=60)
    time.sleep(3.0)
    dismiss_viewer_notices(page)
    shot = artifacts_dir / "instructor.png"
    page.screenshot(path=str(shot))
    assert not errors, errors
    page.close()


FAKE_GAMEPAD = """
window.__axes = [0, 0, 0, 0];
navigator.getGamepads = () => [{connected: true, id: "test pad", axes: window.__axes,
                                 buttons: [0, 1, 2, 3, 4, 5].map(() => ({pressed: false}))}];
"""


def test_trainee_gamepad_steers(browser, srv):
    page = browser.new_page()
    page.add_init_script(FAKE_GAMEPAD)               # the Gamepad API, as a connected pad reports it
    page.goto(srv.url(f"/trainee?token={srv.trainee_token}&name=Pad"))
    wait_js(page, "document.getElementById('status').textContent === 'connected'", timeout=30)
    wait_for(lambda: page.locator("#h-rudder-cmd").inner_text() not in ("–", ""))
    page.evaluate("window.__axes = [0.5, 0, 0, -0.6]")      # stick right, right stick up
    wait_for(lambda: page.locator("#h-rudder-cmd").inner_text() == "15")
    sid = re.search(r"session=([0-9a-f]+)", page.url).group(1)
    st = httpx.get(srv.url(f"/api/sessions/{sid}"), headers=srv.headers()).json()["state"]
    assert st["rudder_cmd_deg"] == 15.0 and st["pitch_port_cmd"] == pytest.approx(0.6)
    assert "test pad" in page.locator("#gamepad").inner_text()
    page.close()


def test_instructor_creates_and_deletes_a_session(browser, srv):
    page = browser.new_page(viewport={"width": 1400, "height": 800})
    page.goto(srv.url(f"/instructor?token={srv.instructor_token}"))
    wait_js(page, "document.getElementById('status').textContent === 'connected'", timeout=30)
    page.fill("#n-name", "Delta")
    page.fill("#n-heading", "90")
    page.click("#create")
    link = page.locator("#created a")
    link.wait_for(timeout=15000)
    href = link.get_attribute("href")
    assert "/trainee?session=" in href and "control=" in href
    sid = re.search(r"session=([0-9a-f]+)", href).group(1)
    s = httpx.get(srv.url(f"/api/sessions/{sid}"), headers=srv.headers()).json()
    assert s["name"] == "Delta" and s["initial"]["heading_deg"] == 90.0
    wait_for(lambda: "Delta" in page.locator("#sessions").inner_text())
    page.locator("#sessions tr", has_text="Delta").get_by_role("button", name="delete").click()
    wait_for(lambda: httpx.get(srv.url(f"/api/sessions/{sid}"), headers=srv.headers()).status_code == 404)
    wait_for(lambda: "Delta" not in page.locator("#sessions").inner_text())
    page.close()
    # a trainee link the instructor hands out opens its session without the trainee token
    s = httpx.post(srv.url("/api/sessions"), json={"name": "Echo"}, headers=srv.headers()).json()
    page = browser.new_page()
    page.goto(srv.url(f"/trainee?session={s['id']}&control={s['control_token']}"))
    wait_js(page, "document.getElementById('status').textContent === 'connected'", timeout=30)
    assert page.locator("#craft").inner_text() == "Echo"
    # the helm takes keys once the first state has set the controls (on a loaded machine that
    # can come well after "connected")
    wait_js(page, "window.ACVTrainee && window.ACVTrainee.last() !== null", timeout=30)
    page.keyboard.press("d")
    wait_for(lambda: httpx.get(srv.url(f"/api/sessions/{s['id']}"), headers=srv.headers()).json()
             ["state"]["rudder_cmd_deg"] == 5.0)
    # the page's track link works with the session's control token alone (no role token here)
    href = page.locator("#track").get_attribute("href")
    assert page.locator("#track").is_visible() and "control=" in href and "token=" not in href
    csv = page.evaluate("async (u) => { const r = await fetch(u); "
                        "return r.status + ' ' + r.headers.get('content-type') + '\\n' + await r.text(); }", href)
    assert csv.startswith("200 text/csv") and "# manoeuvre: training session Echo" in csv, csv[:200]
    page.close()


def test_wind_angles_read_0_to_360_and_calm_says_calm(browser, srv, artifacts_dir):
    """Issue 23.10: in calm air the conning display showed "calm, 0 m/s from -12°"; directions
    read 000-359 and never "-0"."""
    s = httpx.post(srv.url("/api/sessions"), json={"name": "Calm", "heading_deg": 12.0},
                   headers=srv.headers()).json()
    page = browser.new_page()
    page.goto(srv.url(f"/trainee?session={s['id']}&control={s['control_token']}"))
    wait_js(page, "window.ACVTrainee && window.ACVTrainee.last() !== null", timeout=30)
    fig = page.locator("#h-wind").locator("xpath=ancestor::figcaption")
    wait_for(lambda: "calm" in fig.inner_text(), what="calm on the wind gauge", seen=fig.inner_text)
    text = fig.inner_text()
    assert "-" not in text and "−" not in text and "from" not in text.split("apparent")[0], text
    page.screenshot(path=str(artifacts_dir / "trainee-calm.png"))
    httpx.put(srv.url(f"/api/sessions/{s['id']}/wind"), json={"speed_mps": 8.0, "from_deg": 350.0},
              headers=srv.headers()).raise_for_status()
    wait_for(lambda: page.locator("#h-wind-from").inner_text() == "350", what="the wind from 350° T",
             seen=fig.inner_text)
    # relative to the bow: from 338° (350 - 12), not -22°
    wait_for(lambda: page.locator("#h-wind-rel").inner_text() == "338", what="the wind 338° relative",
             seen=fig.inner_text)
    text = fig.inner_text()
    assert "-" not in text and "−" not in text and "calm" not in text, text
    page.screenshot(path=str(artifacts_dir / "trainee-wind.png"))
    page.close()


def test_no_page_logs_an_error_or_a_failed_request(browser, srv):
    """Issue 23.11: every page in normal use, without a console error, a failed request or an
    answer of 400 or more (the free trainee page asked for /score?definition=true: 404)."""
    T, I = srv.trainee_token, srv.instructor_token
    pages = [(f"/trainee?token={T}&name=Free", "window.ACVTrainee && window.ACVTrainee.last() !== null"),
             (f"/trainee?token={T}&exercise=lane", "document.getElementById('exercise') !== null"),
             (f"/instructor?token={I}", "document.getElementById('status').textContent === 'connected'"),
             (f"/identify?token={I}", "document.readyState === 'complete'"),
             (f"/recordings?token={I}", "document.querySelector('#recs tr[data-id]') !== null"),
             ("/", "document.readyState === 'complete'")]
    for path, ready in pages:
        page = browser.new_page(viewport={"width": 1280, "height": 760})
        bad = []
        page.on("console", lambda m: bad.append(f"console {m.type}: {m.text}") if m.type == "error" else None)
        page.on("pageerror", lambda e: bad.append(f"page error: {e}"))
        page.on("requestfailed", lambda r: bad.append(f"failed: {r.url} {r.failure}"))
        page.on("response", lambda r: bad.append(f"{r.status}: {r.url}") if r.status >= 400 else None)
        page.goto(srv.url(path))
        wait_js(page, ready, timeout=30, what=f"{path.split('?')[0]} ready")
        time.sleep(2.5)                    # the pages' polls and the WebSocket's first messages
        page.close()                       # (closing ends the WebSocket: not a failed request)
        assert not bad, (path.split("?")[0], bad)
