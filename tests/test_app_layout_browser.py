"""The trainee and instructor pages at 800x600 and on a 390x844 phone (issue 12, "Layout"), and the
instructor page's chart of every craft, in Debian's Chromium: nothing wider than the screen
(document scrollWidth <= innerWidth), the 3D view and the chart have a size, and every control
is reachable: scrolled into view, the element at its centre is the control itself (not the
conning display, the 3D view's iframe with viser's panels, or another page element)."""
from __future__ import annotations

from pathlib import Path

import httpx
import pytest

from conftest import CHROMIUM, wait_for, wait_js
from servers import running_server

pytestmark = pytest.mark.skipif(not Path(CHROMIUM).exists(), reason=f"{CHROMIUM} is missing (apt-get install chromium)")

SIZES = ((800, 600), (390, 844))
TRAINEE_CONTROLS = ("#b-left", "#b-centre", "#b-right", "#b-pitch-down", "#b-stop", "#b-pitch-up", "#in-rudder",
                    "#in-pitch", "#b-bow-port", "#b-bow-stbd", "#g-rudder", "#g-pitch", "#v-3d", "#v-all", "#v-chart",
                    "#track")
INSTRUCTOR_CONTROLS = ("fieldset.presets button", "#gusts", "#w-speed", "#apply-wind", "#apply-scenario", "#n-name",
                       "#create", "#sessions input", "#sessions button", "#sessions a", "#c-zoom-in", "#c-zoom-out",
                       "#c-orient")

MEASURE = """(sels) => {
  const out = { scrollWidth: document.documentElement.scrollWidth, innerWidth: innerWidth, covered: [], missing: [] };
  for (const sel of sels) {
    const all = document.querySelectorAll(sel);
    if (!all.length) out.missing.push(sel);
    for (const e of all) {
      e.scrollIntoView({ block: "center", inline: "center" });
      const r = e.getBoundingClientRect(), x = r.left + r.width / 2, y = r.top + r.height / 2;
      const hit = document.elementFromPoint(x, y);
      if (r.width < 1 || r.height < 1 || r.left < -0.5 || r.right > innerWidth + 0.5 || !hit || !(hit === e || e.contains(hit)))
        out.covered.push([sel, Math.round(r.left), Math.round(r.right), hit ? hit.id || hit.tagName : null]);
    }
  }
  window.scrollTo(0, 0);
  return out;
}"""


def size_of(page, sel):
    b = page.locator(sel).bounding_box()
    return (0, 0) if b is None else (b["width"], b["height"])


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("acv-layout-browser"), viser=True) as s:
        for name, x in (("Alpha", 0.0), ("Bravo", 1500.0)):
            httpx.post(s.url("/api/sessions"), json={"name": name, "x_m": x, "speed_kn": 10},
                       headers=s.headers()).raise_for_status()
        yield s


def check(page, controls, label):
    m = page.evaluate(MEASURE, list(controls))
    assert m["scrollWidth"] <= m["innerWidth"], (label, m)
    assert not m["missing"] and not m["covered"], (label, m)


def test_trainee_page_fits_800x600_and_a_phone(browser, srv):
    page = browser.new_page(viewport={"width": SIZES[0][0], "height": SIZES[0][1]})
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(srv.url(f"/trainee?token={srv.trainee_token}&name=Small"))
    wait_js(page, "window.ACVTrainee && window.ACVTrainee.last() !== null", timeout=30)
    for w, h in SIZES:
        page.set_viewport_size({"width": w, "height": h})
        page.click("#v-3d")
        view = size_of(page, "#view")
        assert view[0] >= 0.5 * w and view[1] >= 150, (w, h, view)
        check(page, TRAINEE_CONTROLS, f"trainee {w}x{h}")
        page.click("#v-chart")
        chart = size_of(page, "#chart")
        assert chart[0] >= 0.5 * w and chart[1] >= 150, (w, h, chart)
        page.click("#v-3d")
    assert not errors, errors
    page.close()


def test_instructor_page_fits_800x600_and_a_phone(browser, srv):
    page = browser.new_page(viewport={"width": SIZES[0][0], "height": SIZES[0][1]})
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(srv.url(f"/instructor?token={srv.instructor_token}"))
    page.locator("#sessions tr", has_text="Bravo").wait_for(timeout=15000)
    for w, h in SIZES:
        page.set_viewport_size({"width": w, "height": h})
        for sel in ("#view", "#chart"):
            s = size_of(page, sel)
            assert s[0] >= 0.45 * w and s[1] >= 150, (w, h, sel, s)
        check(page, INSTRUCTOR_CONTROLS, f"instructor {w}x{h}")
    assert not errors, errors
    page.close()


def magenta_pixels(page) -> int:
    return page.evaluate("""() => { const c = document.getElementById('chart');
        const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data; let n = 0;
        for (let i = 0; i < d.length; i += 4) if (d[i] > 230 && d[i + 1] < 110 && d[i + 2] > 190) n++;
        return n; }""")


def test_instructor_chart_shows_every_craft_and_highlights_the_selected_one(browser, srv):
    ids = {s["name"]: s["id"] for s in httpx.get(srv.url("/api/sessions"), headers=srv.headers()).json()}
    page = browser.new_page(viewport={"width": 1280, "height": 720})
    page.goto(srv.url(f"/instructor?token={srv.instructor_token}"))
    # every craft in the frame (Alpha at the origin, Bravo 1.5 km north): the range (centre to the
    # nearer edge) fits them, drawn 10 times a second
    info = wait_for(lambda: (lambda i: i if i and i["others"] >= 2 and i["range"] >= 1000 else None)(
        page.evaluate("window.ACVInstructor.chart()")), timeout=15)
    assert info["highlight"] is None and info["fit"] and info["range"] <= 2000, info
    page.wait_for_timeout(300)
    assert magenta_pixels(page) == 0                       # nothing selected: no craft in the own colour
    page.locator("#sessions tr", has_text="Bravo").locator("input[name=sel]").check()
    wait_for(lambda: page.evaluate("window.ACVInstructor.chart()")["highlight"] == ids["Bravo"], timeout=5)
    # the selected craft (and its track) in magenta (generous: reading the canvas back waits for
    # Chromium's GPU process, which on a loaded 2-core machine draws the 3D view for seconds)
    wait_for(lambda: magenta_pixels(page) > 50, timeout=20)
    page.close()
