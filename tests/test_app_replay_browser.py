"""Replay and debrief in Debian's Chromium (issue 13 item 5): the recordings page replays two
recordings overlaid on one plan, plays, pauses and seeks; deleting asks first; the debrief page
renders its plots and tables."""
from __future__ import annotations

import json
import time
from pathlib import Path

import httpx
import pytest

from conftest import CHROMIUM, publish_screenshot, wait_for, wait_js
from servers import running_server
from test_app_api import until, ws_connect

pytestmark = pytest.mark.skipif(not Path(CHROMIUM).exists(), reason=f"{CHROMIUM} is missing (apt-get install chromium)")


def _steer(srv, s, rudder_deg):
    with ws_connect(srv, s["id"], s["control_token"]) as ws:
        until(ws, lambda m: m["type"] == "state")
        ws.send(json.dumps({"type": "command", "seq": 1, "rudder_deg": rudder_deg}))
        until(ws, lambda m: m["type"] == "state" and m.get("ack_seq") == 1)


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("acv-replay"), viser=False) as srv:
        h = srv.headers()
        runs = [httpx.post(srv.url("/api/sessions"), json={"name": n, "speed_kn": 30}, headers=h).json()
                for n in ("straight", "turning")]
        _steer(srv, runs[1], 25)
        time.sleep(1.5)
        httpx.put(srv.url(f"/api/sessions/{runs[1]['id']}/wind"), json={"speed_mps": 8.0, "from_deg": 90.0},
                  headers=h).raise_for_status()
        time.sleep(4.0)
        for s in runs:
            assert httpx.delete(srv.url(f"/api/sessions/{s['id']}"), headers=h).status_code == 204
        recs = httpx.get(srv.url("/api/recordings"), headers=h).json()
        yield srv, [r["id"] for r in recs]


def test_replay_overlays_plays_and_seeks(browser, two_runs, tmp_path):
    srv, ids = two_runs
    page = browser.new_page(viewport={"width": 1280, "height": 720})
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(srv.url(f"/recordings?token={srv.instructor_token}"))
    page.wait_for_selector("#recs tr[data-id]")
    assert page.locator("#recs tr[data-id]").count() == 2
    for rid in ids:
        page.locator(f"#recs tr[data-id='{rid}'] input[type=checkbox]").check()
    page.click("#replay-btn")
    wait_js(page, "window.replay.runs.length === 2 && window.replay.tMax > 4")
    # both tracks are drawn: at the end, the colours of the two runs are on the plan
    page.evaluate("window.replay.seek(window.replay.tMax)")
    seen = page.evaluate("""() => { const c = document.getElementById('plan'), g = c.getContext('2d');
        const d = g.getImageData(0, 0, c.width, c.height).data; const want = [[255,79,216],[255,225,74]];
        return want.map((w) => { let n = 0; for (let i = 0; i < d.length; i += 4)
            if (Math.abs(d[i]-w[0]) < 8 && Math.abs(d[i+1]-w[1]) < 8 && Math.abs(d[i+2]-w[2]) < 8) n++; return n; }); }""")
    assert min(seen) > 50, seen
    # play at 4x from the start: the time moves on; pause: it stops
    page.evaluate("window.replay.seek(0)")
    page.select_option("#rate", "4")
    page.click("#play")
    wait_for(lambda: page.evaluate("window.replay.t") > 1.0, timeout=10)
    page.click("#play")
    wait_for(lambda: not page.evaluate("window.replay.playing"), timeout=5)
    t_paused = page.evaluate("window.replay.t")
    time.sleep(0.5)
    assert page.evaluate("window.replay.t") == t_paused and page.locator("#play").inner_text() == "▶ play"
    # seek with the slider: the readout shows that moment of each run, the turning one turned
    page.evaluate("() => { const s = document.getElementById('seek'); s.value = '4.0'; s.dispatchEvent(new Event('input')); }")
    rows = page.locator("#readout tr")
    assert rows.count() == 2
    t_cells = [float(rows.nth(k).locator("td").nth(2).inner_text()) for k in range(2)]
    assert all(abs(t - 4.0) <= 0.15 for t in t_cells), t_cells
    rudders = sorted(float(rows.nth(k).locator("td").nth(6).inner_text()) for k in range(2))
    assert abs(rudders[0]) < 0.5 and rudders[1] > 10.0, rudders
    # drift with the sign of docs/model.md (heading - course, atan2(-v, u)): + in the starboard
    # turn, as the conning display and the state message give it (issue 23.5)
    drifts = {float(rows.nth(k).locator("td").nth(6).inner_text()): float(rows.nth(k).locator("td").nth(5).inner_text())
              for k in range(2)}
    assert drifts[max(drifts)] > 0.5 and abs(drifts[min(drifts)]) < 0.5, drifts
    assert "-0.0" not in page.locator("#readout").inner_text()
    # the instructor's wind change is on the list and the timeline
    assert "wind" in page.locator("#actions").inner_text()
    shot = tmp_path / "replay.png"
    page.screenshot(path=str(shot))
    publish_screenshot(shot, "replay.png")
    # deleting asks first: dismissed, nothing is deleted
    page.once("dialog", lambda d: d.dismiss())
    page.locator(f"#recs tr[data-id='{ids[0]}'] button.danger").click()
    time.sleep(0.5)
    assert httpx.get(srv.url(f"/api/recordings/{ids[0]}"), headers=srv.headers()).status_code == 200
    assert not errors, errors
    page.close()


def test_debrief_page_renders_plots_and_tables(browser, two_runs, tmp_path):
    srv, ids = two_runs
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    page.goto(srv.url(f"/api/recordings/{ids[1]}/debrief.html?token={srv.trainee_token}"))
    plots = page.locator("svg.plot")
    assert plots.count() == 7
    for k in range(plots.count()):
        box = plots.nth(k).bounding_box()
        assert box and box["width"] > 200 and box["height"] > 100
    assert page.locator("svg.plan polyline.track").get_attribute("points").count(",") > 40
    assert page.locator("table#objectives").count() == 1 and page.locator("#total").inner_text()
    ev = page.locator("table#events tbody tr")
    assert ev.count() == 1 and "wind" in ev.first.inner_text()
    shot = tmp_path / "debrief.png"
    page.screenshot(path=str(shot), full_page=True)
    publish_screenshot(shot, "debrief.png")
    r = httpx.get(srv.url(f"/api/recordings/{ids[1]}/debrief.html?download=true"), headers=srv.headers())
    assert r.status_code == 200 and "attachment" in r.headers["content-disposition"]
    assert "<script" not in r.text and "http://" not in r.text and "https://" not in r.text     # self-contained
    page.close()
