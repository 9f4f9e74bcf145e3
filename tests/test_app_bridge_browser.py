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

from conftest import CHROMIUM, wait_for, wait_js
from servers import running_server

pytestmark = pytest.mark.skipif(not Path(CHROMIUM).exists(), reason=f"{CHROMIUM} is missing (apt-get install chromium)")


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("acv-bridge-browser"), viser=True) as s:
        yield s




# the commands the page sends, with the event that sent them (window.event: "keydown", ... or none)
SENT_HOOK = """(() => { window.__sent = []; const send = WebSocket.prototype.send;
  WebSocket.prototype.send = function (d) { try { const m = JSON.parse(d); if (m.type === 'command')
    window.__sent.push({...m, by: window.event ? window.event.type : null}); } catch (e) {} return send.call(this, d); }; })();"""


def open_trainee(browser, srv, query, viewport=(1280, 720), init_script=None):
    page = browser.new_page(viewport={"width": viewport[0], "height": viewport[1]})
    if init_script:
        page.add_init_script(init_script)
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(srv.url(f"/trainee?{query}"))
    wait_js(page, "document.getElementById('status').textContent === 'connected'", timeout=30)
    wait_js(page, "window.ACVTrainee && window.ACVTrainee.last() !== null", timeout=30)
    return page, errors


def last(page) -> dict:
    return page.evaluate("window.ACVTrainee.last()")


def sid_of(page) -> str:
    return re.search(r"session=([0-9a-f]+)", page.url).group(1)


def test_conning_display_follows_a_command_and_the_helm(browser, srv):
    page, errors = open_trainee(browser, srv, f"token={srv.trainee_token}&name=Conning", init_script=SENT_HOOK)
    # a key down sends its notch of 5 deg at once (a tap's command does not wait for the key up);
    # the indicator's commanded marker and the number follow at once, the actual needle within
    # the state frames that follow (the rudder moves at 12 deg/s)
    page.keyboard.down("ArrowRight")
    sent = page.evaluate("window.__sent")
    page.keyboard.up("ArrowRight")
    assert sent and sent[0]["by"] == "keydown" and sent[0]["rudder_deg"] == 5, sent
    # (the page sets it in the key's handler; 15 s: with two browsers rendering in software on a
    # loaded 2-core machine the handler itself once ran more than 5 s late)
    wait_for(lambda: page.locator("#h-rudder-cmd").inner_text() == "5", timeout=15)
    wait_js(page, "window.ACVTrainee.last().rudder_cmd_deg === 5", timeout=15)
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
    # a held key: a steady 10 deg/s from the key down (never less than the notch), stopping
    # where released
    t_hold = time.monotonic()
    page.keyboard.down("ArrowRight")
    time.sleep(1.2)
    page.keyboard.up("ArrowRight")
    held = time.monotonic() - t_hold
    c = page.evaluate("window.ACVTrainee.cmd()")["rudder_deg"]
    assert 5 + 10 * held - 4 <= c <= 5 + 10 * held + 1, (c, held)
    time.sleep(0.5)
    assert page.evaluate("window.ACVTrainee.cmd()")["rudder_deg"] == c          # stopped where released
    wait_js(page, f"Math.abs(window.ACVTrainee.last().rudder_cmd_deg - {c}) < 0.11", timeout=15)
    # set directly: the number input, and a click on the indicator
    page.fill("#in-rudder", "-12")
    page.press("#in-rudder", "Enter")
    wait_js(page, "window.ACVTrainee.last().rudder_cmd_deg === -12", timeout=15)
    box = page.locator("#g-rudder").bounding_box()
    page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] * 0.95)   # the bottom: midships
    wait_js(page, "Math.abs(window.ACVTrainee.last().rudder_cmd_deg) <= 2", timeout=15)
    # pitch in % ahead / astern
    page.fill("#in-pitch", "-40")
    page.press("#in-pitch", "Enter")
    wait_js(page, "Math.abs(window.ACVTrainee.last().pitch_port_cmd + 0.4) < 1e-6", timeout=15)
    wait_for(lambda: "astern" in page.locator("#h-pitch").inner_text(), timeout=10)
    assert not errors, errors
    page.close()


def test_keys_steer_after_a_click_in_the_3d_view(browser, srv, isolate="1"):
    """(With ?isolate=0, the viewer in the page's process, the key's command was not acknowledged
    within 20 s on the loaded 2-core machine; the default viewer is cross-site, in its own process.)"""
    page, errors = open_trainee(browser, srv, f"token={srv.trainee_token}&name=Focus{isolate}&isolate={isolate}")
    wait_for(lambda: page.frame_locator("#view").locator("canvas").count() > 0, timeout=60)
    box = page.locator("#view").bounding_box()
    page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] * 0.6)     # into the 3D view
    # the page takes the keyboard back from the viewer at once (a task after the window's blur;
    # a key pressed before that, on a loaded machine, still goes to the viewer)
    wait_js(page, "document.activeElement !== document.getElementById('view')", timeout=15)
    r0 = page.evaluate("window.ACVTrainee.cmd()")["rudder_deg"]
    page.keyboard.press("ArrowRight")
    # (a generous timeout: on this loaded 2-core machine the viewer's software rendering in the
    # page's process can delay the page by seconds; the latency is measured elsewhere)
    wait_js(page, f"window.ACVTrainee.last().rudder_cmd_deg === {r0 + 5}", timeout=20)
    assert page.evaluate("document.activeElement.id") == "conning"
    assert not errors, errors
    page.close()


def test_the_3d_view_draws_at_most_its_frame_cap(browser, srv):
    """The viewer (/viewer of the app, on the other host name: its own process) runs viser's
    client behind static/viewer-frames.js: with ?viewfps=8 it draws at most 8 frames a second
    while the scene changes at 20 Hz (it would draw up to 60 without the cap); software WebGL is
    detected and drawn at half the pixel ratio."""
    page, errors = open_trainee(browser, srv, f"token={srv.trainee_token}&name=Frames&viewfps=8")
    src = page.locator("#view").get_attribute("src")
    assert f":{srv.port}/viewer?websocket=" in src and "fps=8" in src
    assert ("localhost" in src) != ("localhost" in page.url), "the viewer is on the other host name"
    wait_for(lambda: page.frame_locator("#view").locator("canvas").count() > 0, timeout=60)
    frame = next(f for f in page.frames if "/viewer?" in f.url)
    page.keyboard.down("ArrowRight")                 # a turn: the scene changes all the time
    n0, t0 = frame.evaluate("window.__viewerFrames.frames"), time.monotonic()
    time.sleep(3.0)
    n1, t1 = frame.evaluate("window.__viewerFrames.frames"), time.monotonic()
    page.keyboard.up("ArrowRight")
    info = frame.evaluate("window.__viewerFrames")
    assert info["fps"] == 8
    # headless Chromium renders WebGL in software (SwiftShader): the viewer says so and draws at
    # half the pixel ratio, which viser read from the URL the script rewrote before viser started
    assert info["software"] and "SwiftShader" in info["renderer"] and info["dpr"] == "0.5", info
    assert "fixedDpr=0.5" in frame.evaluate("location.search")
    assert 3 <= n1 - n0 <= 8 * (t1 - t0) + 2, (n1 - n0, t1 - t0)
    assert not errors, errors
    page.close()


def test_reloading_and_the_printed_link_keep_the_session(browser, srv):
    page, errors = open_trainee(browser, srv, f"token={srv.trainee_token}&name=Keep")
    sid = sid_of(page)
    page.reload()
    wait_js(page, "document.getElementById('status').textContent === 'connected'", timeout=30)
    assert sid_of(page) == sid
    page.goto(srv.url(f"/trainee?token={srv.trainee_token}"))           # the printed link again
    wait_js(page, "document.getElementById('status').textContent === 'connected'", timeout=30)
    assert sid_of(page) == sid and page.locator("#craft").inner_text() == "Keep"
    # the instructor sees a trainee on it
    rec = httpx.get(srv.url(f"/api/sessions/{sid}"), headers=srv.headers()).json()
    assert rec["clients"] >= 1 and rec["controllers"] >= 1
    # when the session is gone, the page makes a new one
    httpx.delete(srv.url(f"/api/sessions/{sid}"), headers=srv.headers()).raise_for_status()
    page.goto(srv.url(f"/trainee?token={srv.trainee_token}&name=Again"))
    wait_js(page, "document.getElementById('status').textContent === 'connected'", timeout=30)
    assert sid_of(page) != sid
    assert not errors, errors
    page.close()


def test_a_deleted_session_is_replaced_at_once_20_times(browser, srv):
    """Issue 30: the instructor deletes the trainee's session; the open page (the trainee token in
    its link) is connected to a new session within 5 s, 20 times out of 20; and a page opened from
    the printed link right after a deletion (before the old page has learnt of it) does the same.
    The recovery times are printed (from the DELETE's answer to "connected" on the new session)."""
    page, errors = open_trainee(browser, srv, f"token={srv.trainee_token}&name=Phoenix")
    times = []
    for i in range(20):
        sid = page.evaluate("window.ACVTrainee.session()")
        httpx.delete(srv.url(f"/api/sessions/{sid}"), headers=srv.headers()).raise_for_status()
        t0 = time.monotonic()
        try:
            wait_js(page, f"window.ACVTrainee.session() !== {sid!r} && document.getElementById('status').textContent === 'connected'", timeout=5)
        except Exception:
            raise AssertionError(f"deletion {i + 1}: not connected to a new session within 5 s; the page shows "
                                 f"status {page.locator('#status').inner_text()!r}, message "
                                 f"{page.locator('#msg').inner_text()!r}, session "
                                 f"{page.evaluate('window.ACVTrainee.session()')!r} (deleted {sid!r})") from None
        times.append(time.monotonic() - t0)
    print(f"recovery after deletion, 20 times: median {sorted(times)[10]:.2f} s, max {max(times):.2f} s")
    # the printed link opened right after a deletion, in the same tab (its storage still names the
    # deleted session until the old page has heard of the deletion)
    for i in range(5):
        sid = page.evaluate("window.ACVTrainee.session()")
        httpx.delete(srv.url(f"/api/sessions/{sid}"), headers=srv.headers()).raise_for_status()
        t0 = time.monotonic()
        page.goto(srv.url(f"/trainee?token={srv.trainee_token}&name=Again"))
        try:
            wait_js(page, f"window.ACVTrainee && window.ACVTrainee.session() && window.ACVTrainee.session() !== {sid!r} "
                f"&& document.getElementById('status').textContent === 'connected'", timeout=5)
        except Exception:
            raise AssertionError(f"reopened link {i + 1}: not connected to a new session within 5 s; status "
                                 f"{page.locator('#status').inner_text()!r}, message {page.locator('#msg').inner_text()!r}"
                                 f", session {page.evaluate('window.ACVTrainee && window.ACVTrainee.session()')!r}") from None
        times.append(time.monotonic() - t0)
    assert max(times) < 5.0, times
    assert not errors, errors
    page.close()


CSP_HOOK = """(() => { window.__csp = []; document.addEventListener('securitypolicyviolation',
  (e) => window.__csp.push(e.violatedDirective + ' ' + e.blockedURI)); })();"""


def test_the_viewer_never_connects_to_a_server_the_link_names(browser, srv):
    """Issue 22.1: /viewer?websocket=ws://127.0.0.1:<a port of the test's own>/ makes no
    connection to that port (the route refuses it: 400); and inside the real viewer, a WebSocket
    to that port is blocked by the viewer's Content-Security-Policy."""
    import socket
    lst = socket.socket()
    lst.bind(("127.0.0.1", 0))
    lst.listen(8)
    lst.settimeout(0.5)
    port = lst.getsockname()[1]
    page = browser.new_page()
    page.add_init_script(CSP_HOOK)
    r = page.goto(srv.url(f"/viewer?websocket=ws://127.0.0.1:{port}/"))
    assert r.status == 400 and f"must be this service's own 3D view" in page.content()
    # the real viewer (own viser port): its scripts may not open a socket to the test's port
    page.goto(srv.url(f"/viewer?websocket=ws://127.0.0.1:{srv.viser_port}/"))
    wait_for(lambda: page.locator("canvas").count() > 0, timeout=60, what="the viewer's canvas")
    page.evaluate(f"try {{ window.__ws = new WebSocket('ws://127.0.0.1:{port}/'); }} catch (e) {{ window.__wsErr = String(e); }}")
    wait_for(lambda: page.evaluate("window.__csp.some((v) => v.startsWith('connect-src'))"), timeout=10,
             what="a connect-src violation", seen=lambda: page.evaluate("window.__csp"))
    try:
        conn, _ = lst.accept()
        conn.close()
        raise AssertionError(f"the viewer connected to port {port}")
    except socket.timeout:
        pass
    finally:
        lst.close()
    page.close()


PAGES = ["/trainee", "/instructor", "/identify", "/recordings", "/static/index.html", "/docs"]


def test_every_page_sends_a_content_security_policy_and_runs_under_it(browser, srv):
    """Issue 22.1: every page answers with a Content-Security-Policy (no inline script, connections
    only to this server); and the pages, the 3D view included, run under it without a violation."""
    for path in PAGES + [f"/viewer?websocket=ws://127.0.0.1:{srv.viser_port}/"]:
        r = httpx.get(srv.url(path))
        csp = r.headers.get("content-security-policy", "")
        assert r.status_code == 200 and "script-src" in csp and "connect-src" in csp, (path, r.status_code, csp)
        if not path.startswith("/viewer"):
            assert "'unsafe-inline'" not in csp.split("script-src")[1].split(";")[0], (path, csp)
    page, errors = open_trainee(browser, srv, f"token={srv.trainee_token}&name=Policy", init_script=CSP_HOOK)
    wait_for(lambda: page.frame_locator("#view").locator("canvas").count() > 0, timeout=60, what="the 3D view's canvas")
    frame = next(f for f in page.frames if "/viewer?" in f.url)
    frame.evaluate(CSP_HOOK.replace("window.__csp = [];", "window.__csp = window.__csp || [];"))
    time.sleep(1.0)                                          # a second of the running view
    assert page.evaluate("window.__csp") == [] and frame.evaluate("window.__csp") == [], \
        (page.evaluate("window.__csp"), frame.evaluate("window.__csp"))
    for path in ["/instructor", "/identify", "/recordings"]:
        page.goto(srv.url(f"{path}?token={srv.instructor_token}"))
        page.wait_for_load_state("load")
        time.sleep(1.5)                                      # an observation window: its first polls
        assert page.evaluate("window.__csp") == [], (path, page.evaluate("window.__csp"))
    assert not errors, errors
    page.close()


def test_a_control_token_is_not_readable_by_another_sessions_page(browser, srv):
    """Issue 22.1: control tokens are kept per tab (sessionStorage), not site-wide: a page of
    another session in another tab of the same browser finds no trace of it; a reload of its own
    tab still finds the session."""
    ctx = browser.new_context()
    a, b = ctx.new_page(), ctx.new_page()
    for page, name in ((a, "TabA"), (b, "TabB")):
        page.goto(srv.url(f"/trainee?token={srv.trainee_token}&name={name}"))
        wait_js(page, "document.getElementById('status').textContent === 'connected'", timeout=30)
    sa, sb = (p.evaluate("window.ACVTrainee.session()") for p in (a, b))
    assert sa != sb
    rec = httpx.get(srv.url(f"/api/sessions/{sa}"), headers=srv.headers()).json()
    token_a = rec["control_token"]
    dump = b.evaluate("JSON.stringify([Object.entries(localStorage), Object.entries(sessionStorage)])")
    assert token_a not in dump and sa not in dump, dump
    assert token_a not in a.evaluate("JSON.stringify(Object.entries(localStorage))")
    assert "control=" not in a.url                                  # nor in the address bar
    a.reload()
    wait_js(a, "document.getElementById('status').textContent === 'connected'", timeout=30)
    assert a.evaluate("window.ACVTrainee.session()") == sa
    ctx.close()


def test_the_predictor_bends_to_starboard_on_the_page(browser, srv):
    page, errors = open_trainee(browser, srv, f"token={srv.trainee_token}&name=Pred")
    page.fill("#in-rudder", "15")
    page.press("#in-rudder", "Enter")
    wait_js(page, "window.ACVTrainee.last().r_degps > 0.5", timeout=60)
    t = last(page)["t_s"]
    wait_js(page, f"window.ACVTrainee.predictor() && window.ACVTrainee.predictor().t_s > {t}", timeout=10)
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


def _pixels(path: Path):
    """The screenshot as a (H, W, 3) array (PNG decoded with the standard library)."""
    import struct
    import zlib
    import numpy as np
    data = path.read_bytes()
    pos, chunks, w = 8, [], None
    while pos < len(data):
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + n]
        if kind == b"IHDR":
            w, h, depth, ctype = struct.unpack(">IIBB", body[:10])
            assert depth == 8 and ctype in (2, 6)
            bpp = 3 if ctype == 2 else 4
        elif kind == b"IDAT":
            chunks.append(body)
        pos += 12 + n
    raw = zlib.decompress(b"".join(chunks))
    stride = w * bpp
    out = np.zeros((h, stride), dtype=np.int32)
    prev = np.zeros(stride, dtype=np.int32)
    for y in range(h):
        f, line = raw[y * (stride + 1)], np.frombuffer(raw, np.uint8, stride, y * (stride + 1) + 1).astype(np.int32)
        cur = line.copy()
        if f == 1:
            for x in range(bpp, stride):
                cur[x] = (cur[x] + cur[x - bpp]) & 255
        elif f == 2:
            cur = (cur + prev) & 255
        elif f == 3:
            for x in range(stride):
                cur[x] = (cur[x] + ((cur[x - bpp] if x >= bpp else 0) + prev[x]) // 2) & 255
        elif f == 4:
            for x in range(stride):
                a = cur[x - bpp] if x >= bpp else 0
                b, c = prev[x], prev[x - bpp] if x >= bpp else 0
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                cur[x] = (cur[x] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
        out[y], prev = cur, cur
    return out.reshape(h, w, bpp)[:, :, :3]


def test_sea_under_and_sky_over_a_craft_20_km_out_and_the_overview_frames_20_km(browser, srv, artifacts_dir):
    import numpy as np
    far = httpx.post(srv.url("/api/sessions"), json={"name": "North20k", "x_m": 20000, "speed_kn": 20},
                     headers=srv.headers("trainee")).json()
    httpx.post(srv.url("/api/sessions"), json={"name": "Home0", "x_m": 0, "y_m": 0, "speed_kn": 5},
               headers=srv.headers("trainee")).raise_for_status()
    # ?isolate=0: the viewer in the page's process (headless Chromium's software WebGL composites a
    # cross-site viewer washed out in screenshots; static/trainee.js)
    # viewfps=15&viewdpr=1: the full-quality view these colour bounds were set on (in software
    # rendering the viewer's own default is 5 frames/s at half the pixel ratio)
    page, errors = open_trainee(browser, srv, f"session={far['id']}&control={far['control_token']}"
                                              "&isolate=0&viewfps=15&viewdpr=1")
    assert last(page)["x_m"] > 19999
    wait_for(lambda: page.frame_locator("#view").locator("canvas").count() > 0, timeout=60)
    time.sleep(8.0)                                           # the scene, the sea and the camera settle
    box = page.locator("#view").bounding_box()
    shot = artifacts_dir / "bridge-20km.png"
    page.screenshot(path=str(shot))
    img = _pixels(shot)
    x0, x1 = int(box["x"] + 0.4 * box["width"]), int(box["x"] + 0.6 * box["width"])
    sky = img[int(box["y"] + 0.03 * box["height"]):int(box["y"] + 0.08 * box["height"]), x0:x1].reshape(-1, 3).mean(axis=0)
    sea = img[int(box["y"] + 0.88 * box["height"]):int(box["y"] + 0.97 * box["height"]), x0:x1].reshape(-1, 3).mean(axis=0)
    # sky: blue, lighter than the sea, not white; sea: a darker blue under the craft
    assert sky[2] > sky[0] + 40 and sky[2] > 150 and sky.min() < 200, sky
    assert sea[2] > sea[0] + 40 and sea.mean() < 150, sea
    assert sky.mean() > sea.mean() + 30, (sky, sea)
    # the overview frames both craft, 20 km apart: each has a mast (orange, screen-thick) and both
    # masts are in the picture, the far one in the upper half, the one at the origin lower down
    page.click("#v-all")
    wait_for(lambda: page.frame_locator("#view").locator("canvas").count() > 0, timeout=60)

    def masts():
        shot = artifacts_dir / "bridge-overview-20km.png"
        page.screenshot(path=str(shot))
        img = _pixels(shot)
        v = img[int(box["y"]):int(box["y"] + box["height"]), int(box["x"]):int(box["x"] + box["width"])]
        orange = (v[:, :, 0] > 200) & (v[:, :, 1] > 70) & (v[:, :, 1] < 170) & (v[:, :, 2] < 100)
        rows = np.nonzero(orange.any(axis=1))[0]
        if not len(rows) or not (rows.min() < 0.5 * len(v) < rows.max()):
            return None
        return [v]
    v = wait_for(masts, timeout=90, step=2.0)[0]
    mid = v[int(0.4 * len(v)):int(0.6 * len(v)), int(0.4 * v.shape[1]):int(0.6 * v.shape[1])].reshape(-1, 3).mean(axis=0)
    assert mid[2] > mid[0] + 30 and mid.mean() < 200, mid          # sea between them, not a white void
    assert not errors, errors
    page.close()
