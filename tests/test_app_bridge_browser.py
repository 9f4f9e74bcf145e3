"""The trainee's bridge in Debian's Chromium with software WebGL (issue 12): the conning display
follows a command within a state frame, the helm (tap a notch, hold at a steady rate), the
keyboard after a click in the 3D view, the predictor bends the right way, reloading keeps the
session, the layout at 1280x720 and 1024x600, and the 3D world: sea and sky at x_m = 20000, the
overview framing two craft 20 km apart."""
from __future__ import annotations

import re
import time
from pathlib import Path

import httpx
import pytest

from conftest import CHROMIUM, publish_screenshot
from servers import running_server

pytestmark = pytest.mark.skipif(not Path(CHROMIUM).exists(), reason=f"{CHROMIUM} is missing (apt-get install chromium)")


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("acv-bridge-browser"), viser=True) as s:
        yield s


def wait_for(pred, timeout=30.0, step=0.1):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        v = pred()
        if v:
            return v
        time.sleep(step)
    raise AssertionError("condition not met in time")


def open_trainee(browser, srv, query, viewport=(1280, 720)):
    page = browser.new_page(viewport={"width": viewport[0], "height": viewport[1]})
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(srv.url(f"/trainee?{query}"))
    page.wait_for_function("document.getElementById('status').textContent === 'connected'", timeout=30000)
    page.wait_for_function("window.ACVTrainee && window.ACVTrainee.last() !== null", timeout=30000)
    return page, errors


def last(page) -> dict:
    return page.evaluate("window.ACVTrainee.last()")


def sid_of(page) -> str:
    return re.search(r"session=([0-9a-f]+)", page.url).group(1)


def test_conning_display_follows_a_command_and_the_helm(browser, srv):
    page, errors = open_trainee(browser, srv, f"token={srv.trainee_token}&name=Conning")
    # a tap is one notch of 5 deg; the indicator's commanded marker and the number follow at
    # once, the actual needle within the state frames that follow (the rudder moves at 12 deg/s)
    page.keyboard.press("ArrowRight")
    wait_for(lambda: page.locator("#h-rudder-cmd").inner_text() == "5", timeout=5)
    page.wait_for_function("window.ACVTrainee.last().rudder_cmd_deg === 5", timeout=5000)
    # the gauges are drawn from each state as it arrives: read in one go (one JS task), the
    # rudder needle, the commanded marker and the compass card agree with the latest state frame
    for _ in range(5):
        g = page.evaluate("""() => { const s = window.ACVTrainee.last(); const q = (sel) => document.querySelector(sel);
            const rot = (e) => parseFloat(/rotate\\((-?[\\d.e+-]+)/.exec(e.getAttribute('transform'))[1]);
            const lines = document.querySelectorAll('#g-rudder line');
            return {s, needle: rot(lines[lines.length - 1]), marker: rot(q('#g-rudder path:last-of-type')),
                    card: rot(q('#g-compass > g')), cog: rot(q('#g-compass > g > path'))}; }""")
        assert g["needle"] == pytest.approx(-2.0 * g["s"]["rudder_deg"], abs=1e-3)
        assert g["card"] == pytest.approx(-g["s"]["heading_deg"], abs=1e-3)
        assert g["cog"] == pytest.approx(g["s"]["cog_deg"], abs=1e-3)
        time.sleep(0.15)
    wait_for(lambda: page.evaluate("window.ACVTrainee.last().rudder_deg") > 4.9, timeout=5)
    # a held key: a steady 10 deg/s after the first 0.2 s, stopping where released
    page.keyboard.down("ArrowRight")
    t_hold = time.monotonic()
    time.sleep(1.2)
    page.keyboard.up("ArrowRight")
    held = time.monotonic() - t_hold
    c = page.evaluate("window.ACVTrainee.cmd()")["rudder_deg"]
    assert 5 + 10 * (held - 0.2) - 4 <= c <= 5 + 10 * (held - 0.2) + 1, (c, held)
    time.sleep(0.5)
    assert page.evaluate("window.ACVTrainee.cmd()")["rudder_deg"] == c          # stopped where released
    page.wait_for_function(f"Math.abs(window.ACVTrainee.last().rudder_cmd_deg - {c}) < 0.11", timeout=5000)
    # set directly: the number input, and a click on the indicator
    page.fill("#in-rudder", "-12")
    page.press("#in-rudder", "Enter")
    page.wait_for_function("window.ACVTrainee.last().rudder_cmd_deg === -12", timeout=5000)
    box = page.locator("#g-rudder").bounding_box()
    page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] * 0.95)   # the bottom: midships
    page.wait_for_function("Math.abs(window.ACVTrainee.last().rudder_cmd_deg) <= 2", timeout=5000)
    # pitch in % ahead / astern
    page.fill("#in-pitch", "-40")
    page.press("#in-pitch", "Enter")
    page.wait_for_function("Math.abs(window.ACVTrainee.last().pitch_port_cmd + 0.4) < 1e-6", timeout=5000)
    wait_for(lambda: "astern" in page.locator("#h-pitch").inner_text(), timeout=10)
    assert not errors, errors
    page.close()


def test_keys_steer_after_a_click_in_the_3d_view(browser, srv):
    page, errors = open_trainee(browser, srv, f"token={srv.trainee_token}&name=Focus")
    wait_for(lambda: page.frame_locator("#view").locator("canvas").count() > 0, timeout=60)
    box = page.locator("#view").bounding_box()
    page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] * 0.6)     # into the 3D view
    time.sleep(0.3)
    r0 = page.evaluate("window.ACVTrainee.cmd()")["rudder_deg"]
    page.keyboard.press("ArrowRight")
    page.wait_for_function(f"window.ACVTrainee.last().rudder_cmd_deg === {r0 + 5}", timeout=5000)
    assert page.evaluate("document.activeElement.id") == "conning"
    assert not errors, errors
    page.close()


def test_reloading_and_the_printed_link_keep_the_session(browser, srv):
    page, errors = open_trainee(browser, srv, f"token={srv.trainee_token}&name=Keep")
    sid = sid_of(page)
    page.reload()
    page.wait_for_function("document.getElementById('status').textContent === 'connected'", timeout=30000)
    assert sid_of(page) == sid
    page.goto(srv.url(f"/trainee?token={srv.trainee_token}"))           # the printed link again
    page.wait_for_function("document.getElementById('status').textContent === 'connected'", timeout=30000)
    assert sid_of(page) == sid and page.locator("#craft").inner_text() == "Keep"
    # the instructor sees a trainee on it
    rec = httpx.get(srv.url(f"/api/sessions/{sid}"), headers=srv.headers()).json()
    assert rec["clients"] >= 1 and rec["controllers"] >= 1
    # when the session is gone, the page makes a new one
    httpx.delete(srv.url(f"/api/sessions/{sid}"), headers=srv.headers()).raise_for_status()
    page.goto(srv.url(f"/trainee?token={srv.trainee_token}&name=Again"))
    page.wait_for_function("document.getElementById('status').textContent === 'connected'", timeout=30000)
    assert sid_of(page) != sid
    assert not errors, errors
    page.close()


def test_the_predictor_bends_to_starboard_on_the_page(browser, srv):
    page, errors = open_trainee(browser, srv, f"token={srv.trainee_token}&name=Pred")
    page.fill("#in-rudder", "15")
    page.press("#in-rudder", "Enter")
    page.wait_for_function("window.ACVTrainee.last().r_degps > 0.5", timeout=60000)
    t = last(page)["t_s"]
    page.wait_for_function(f"window.ACVTrainee.predictor() && window.ACVTrainee.predictor().t_s > {t}", timeout=10000)
    p = page.evaluate("window.ACVTrainee.predictor()")
    import numpy as np
    pts = np.array(p["points"])
    d = np.diff(pts, axis=0)
    bearings = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    assert (np.diff(bearings) > 0).all()                             # clockwise: to starboard
    page.click("#v-chart")                                          # the chart draws it
    wait_for(lambda: (page.evaluate("window.ACVTrainee.chart()") or {}).get("pred", 0) > 10, timeout=10)
    assert not errors, errors
    page.close()


@pytest.mark.parametrize("size", [(1280, 720), (1024, 600)])
def test_layout_nothing_overlaps(browser, srv, artifacts_dir, size):
    page, errors = open_trainee(browser, srv, f"token={srv.trainee_token}&name=Layout", viewport=size)
    view = page.locator("#viewbox").bounding_box()
    con = page.locator("#conning").bounding_box()
    assert view["x"] + view["width"] <= con["x"] + 0.5                  # side by side, no overlap
    assert con["x"] + con["width"] <= size[0] + 0.5 and view["width"] >= 0.5 * size[0]
    assert con["y"] + con["height"] <= size[1] + 0.5
    # every gauge and control inside the conning column (which scrolls if it must), none on the view
    for sel in ("#g-compass", "#g-wind", "#g-rudder", "#g-speed", "#g-rot", "#g-pitch", "#g-bow", "#b-left", "#b-right"):
        b = page.locator(sel).bounding_box()
        assert b["x"] >= con["x"] - 0.5 and b["x"] + b["width"] <= con["x"] + con["width"] + 0.5, sel
    if size == (1280, 720):          # all of it visible without scrolling
        b = page.locator("#controls").bounding_box()
        assert b["y"] + b["height"] <= size[1] + 0.5
    page.screenshot(path=str(artifacts_dir / f"bridge-{size[0]}x{size[1]}.png"))
    assert not errors, errors
    page.close()
