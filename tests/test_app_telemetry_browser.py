"""Browser test of the live identification view (issue 15) with Debian's Chromium (playwright-python,
executable_path): a simulated sea trial streams (ident.stream_client at --speed 20) while the
identification page is open; the page follows the stream, its coefficient estimates change between
two reads while samples arrive, their bands are drawn, and "freeze" stores a model that GET
/api/models lists with the stream's provenance and that the page offers to fly.  Issue 22: the
page polls the stream with ?since= (only what is new) and not at all once it has settled."""
from __future__ import annotations

import json

import threading
import time
from pathlib import Path

import httpx
import pytest

from conftest import CHROMIUM, wait_for, wait_js
from servers import INSTRUCTOR, running_server

pytestmark = pytest.mark.skipif(not Path(CHROMIUM).exists(), reason=f"{CHROMIUM} is missing (apt-get install chromium)")
pytest.importorskip("websockets.sync.client")

FREE = ["Y_Hv", "N_Hv", "N_Hr", "C_R2", "C_R3", "X_Hu"]


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("acv-telemetry-browser"), viser=False) as s:
        yield s


def values(page) -> dict:
    return page.evaluate("""() => Object.fromEntries([...document.querySelectorAll('#live-coef tr[data-coef]')]
        .map((tr) => [tr.dataset.coef, Number(tr.querySelector('td.value').dataset.value)]))""")


def test_live_view_shows_coefficients_moving_and_freezes_a_model(browser, srv, artifacts_dir):
    from ident.stream_client import stream_log
    from ident.trials import zigzag_trial
    from sim.modelfile import default_model
    from sim.noise import NoiseModel
    base = default_model()
    craft = base.with_coefficients([v * (1.2 if n in FREE else 1.0) for n, v in zip(base.coefficient_names, base.theta)])
    log = NoiseModel(seed=5).apply(zigzag_trial(craft, 15.0, duration_s=400.0))
    page = browser.new_page(viewport={"width": 1500, "height": 1100})
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    polls = []
    page.on("request", lambda r: polls.append(r.url) if "/api/telemetry/s-" in r.url and r.method == "GET" else None)
    page.goto(srv.url(f"/identify?token={INSTRUCTOR}"))
    page.wait_for_selector("#status.ok")
    out, failed = {}, []

    def send():
        try:
            out.update(stream_log(srv.ws_url(""), INSTRUCTOR, log, speed=20.0, name="browser sea trial",
                                  options={"free": FREE, "control_delay_s": 0.01}))
        except Exception as e:  # noqa: BLE001 - reported by the test
            failed.append(e)

    th = threading.Thread(target=send, daemon=True)
    th.start()
    try:
        # the page follows the running stream on its own (the newest running one)
        wait_js(page, "document.querySelectorAll('#live-coef tr[data-coef]').length === 6", timeout=60,
                what="six coefficient rows")
        assert page.locator("#live-state").get_attribute("data-state") == "running"
        first = values(page)
        assert set(first) == set(FREE)
        wait_js(page, f"""[...document.querySelectorAll('#live-coef tr[data-coef]')]
            .some((tr) => Number(tr.querySelector('td.value').dataset.value) !== {json.dumps(first)}[tr.dataset.coef])""",
                timeout=30, what="an estimate moving")
        second = values(page)
        moved = [n for n in FREE if second[n] != first[n]]
        assert moved, (first, second)
        streams = httpx.get(srv.url("/api/telemetry"), headers={"Authorization": f"Bearer {INSTRUCTOR}"}).json()
        assert streams[0]["state"] == "running"             # moved while samples arrived
        # each coefficient's band and estimate are drawn, and its status in the report's words
        wait_js(page, "document.querySelectorAll('#live-coef svg.spark polygon.band').length === 6",
                timeout=30, what="six bands drawn")
        statuses = page.locator("#live-coef td.cstatus").all_inner_texts()
        assert set(statuses) <= {"identified", "in combination", "not identified"}, statuses
        assert page.locator("#live-innovation tr[data-channel]").count() >= 4
        assert page.locator("#live-track polyline").count() == 1
        page.click("#live-freeze")
        page.wait_for_selector("#live-fly", timeout=30000)
        mid = page.locator("#live-frozen").inner_text().split("model ")[1].split()[0]
        page.screenshot(path=str(artifacts_dir / "telemetry-live.png"), full_page=True)
    finally:
        th.join(timeout=120)
    assert not failed, failed
    models = httpx.get(srv.url("/api/models"), headers={"Authorization": f"Bearer {INSTRUCTOR}"}).json()
    m = next(m for m in models if m["id"] == mid)
    sid = streams[0]["stream_id"]
    assert m["method"] == "online" and m["summary"]["stream_id"] == sid, m
    assert m["trial_ids"] == [streams[0]["trial_id"]]
    prov = httpx.get(srv.url(f"/api/models/{mid}"), headers={"Authorization": f"Bearer {INSTRUCTOR}"}).json()
    assert "stream_id" in str(prov) and sid in str(prov)
    # at the end: the batch identification is offered
    wait_for(lambda: page.locator("#live-state").get_attribute("data-state") != "running", timeout=30)
    page.wait_for_selector("#live-batch:not([hidden])", timeout=10000)
    # only what is new, and nothing once the stream has settled (its last estimate and advice in)
    mine = [u for u in polls if f"/api/telemetry/{sid}" in u]
    assert len(mine) >= 3 and all("since=" in u for u in mine[-3:]), mine[-5:]
    wait_for(lambda: httpx.get(srv.url(f"/api/telemetry/{sid}"),
                               headers={"Authorization": f"Bearer {INSTRUCTOR}"}).json()["settled"], timeout=120)
    time.sleep(2.5)                                  # the page's next poll sees it settled
    n = len(polls)
    time.sleep(4.5)                                  # two more poll periods
    assert len(polls) == n, polls[n:]
    assert not errors, errors
