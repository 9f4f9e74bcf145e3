"""Browser test of the identification page with Debian's Chromium (playwright-python,
executable_path; never a browser download): upload trial logs (file chooser and drag and drop),
see a bad file refused with its line and column, hold one trial out, run an EKF job to done
with the progress bar,
read the coefficient table and the validation plots, start a session with the model in one
click.  Screenshot to the test artifacts (docs/img/identify.png with ACV_UPDATE_SCREENSHOTS=1)."""
from __future__ import annotations

import contextlib
import io
from pathlib import Path

import httpx
import pytest

from conftest import CHROMIUM, publish_screenshot, wait_js
from servers import running_server
from sim.modelfile import default_model
from sim.cli import main as acv_sim
from test_app_ident_service import ZIGZAGS, make_logs, set_cell

pytestmark = pytest.mark.skipif(not Path(CHROMIUM).exists(), reason=f"{CHROMIUM} is missing (apt-get install chromium)")


@pytest.fixture(scope="module")
def srv(tmp_path_factory):
    with running_server(tmp_path_factory.mktemp("acv-ident-browser"), viser=False) as s:
        yield s


DROP_JS = """([name, text]) => {
  const dt = new DataTransfer();
  dt.items.add(new File([text], name, { type: "text/csv" }));
  const drop = document.getElementById("drop");
  drop.dispatchEvent(new DragEvent("dragover", { dataTransfer: dt, bubbles: true, cancelable: true }));
  drop.dispatchEvent(new DragEvent("drop", { dataTransfer: dt, bubbles: true, cancelable: true }));
}"""


def test_identification_page_runs_a_job_and_shows_the_table(browser, srv, tmp_path, artifacts_dir):
    logs = make_logs(tmp_path)
    with contextlib.redirect_stdout(io.StringIO()):          # the held-out one from a 1 Hz GNSS
        assert acv_sim(["zigzag", *ZIGZAGS[2], "--duration-s", "60", "--seed", "2", "--channel-hz", "x=1",
                        "--out", str(logs[2])]) == 0
    bad, bad_line = set_cell(logs[0], 30, "v_mps", "nan")
    (tmp_path / "bad.csv").write_bytes(bad)
    page = browser.new_page(viewport={"width": 1500, "height": 1000})
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(srv.url(f"/identify?token={srv.instructor_token}"))
    page.wait_for_selector("#status.ok")

    page.set_input_files("#files", [str(logs[0]), str(logs[1]), str(tmp_path / "bad.csv")])
    page.evaluate(DROP_JS, [logs[2].name, logs[2].read_text()])          # drag and drop
    rows = page.locator("#trials tr")
    wait_js(page, "document.querySelectorAll('#trials td.ok, #trials td.warn').length === 3", timeout=30)
    wait_js(page, "document.querySelectorAll('#trials td.bad').length === 1", timeout=30)
    refused = page.locator("#trials td.bad").inner_text()
    assert f"line {bad_line}" in refused and "v_mps" in refused, refused
    assert rows.count() == 4
    stored = httpx.get(srv.url("/api/trials"), headers=srv.headers()).json()
    assert sorted(t["filename"] for t in stored) == sorted(p.name for p in logs)
    gnss = page.locator("#trials tr", has_text=logs[2].name).inner_text()
    assert "x y (1 Hz) psi u v r" in gnss, gnss                 # a channel at a lower rate shows its rate
    assert "x y psi u v r" in page.locator("#trials tr", has_text=logs[0].name).inner_text()

    page.locator("#trials tr", has_text=logs[2].name).locator("select.use").select_option("hold")
    page.select_option("#method", "oe")                     # sensor calibration: output error only
    assert page.is_enabled("#cal-gnss") and page.is_enabled("#cal-heading")
    page.check("#cal-gnss")
    page.select_option("#method", "ekf")
    assert not page.is_enabled("#cal-gnss")                 # checked but not sent with the EKF
    page.select_option("#noise", "estimate")
    page.select_option("#outliers", "keep")
    page.click("#start")
    wait_js(page, "document.getElementById('pct').textContent.startsWith('running')", timeout=60)
    wait_js(page, "document.getElementById('pct').textContent === 'done 100 %'", timeout=240)
    page.wait_for_selector("#result:not([hidden])")
    jobs = httpx.get(srv.url("/api/identifications"), headers=srv.headers()).json()
    sent = max(jobs, key=lambda j: j["created_at"])["options"] if jobs else None
    assert sent and sent.get("outliers") == "keep" and sent.get("noise") == "estimate" and "calibrate" not in sent, sent
    wait_js(page, "document.querySelectorAll('#coef tbody tr').length > 0", timeout=30)
    coef = page.locator("#coef tbody tr")
    n_coef = coef.count()
    names = list(default_model().coefficients)
    assert n_coef == len(names)
    rep = httpx.get(srv.url(f"/api/models/{page.locator('#result-id').inner_text()}/report"),
                    headers=srv.headers()).json()
    for k, r in enumerate(rep["coefficients"]):      # a value only where the data determine it
        cells = coef.nth(k).locator("td").all_inner_texts()
        assert cells[0] == names[k] == r["name"] and cells[5] == r["status"]
        assert cells[6] == ("yes" if r["identified"] else "no")
        if r["identified"]:
            assert float(cells[2]) == pytest.approx(r["estimate"], rel=1e-3) and cells[3] != "–"
        else:
            assert cells[2] in ("not identified", "in combination") and cells[3] == "–", cells
    combos = page.locator("#combos tbody tr")
    assert combos.count() == len(rep["combinations"]) > 0
    assert "N_Ar" in page.locator("#combos").inner_text()
    identified = page.locator("#coef tbody tr.identified").count()
    counts = page.locator("#counts").inner_text()
    assert f"{identified} identified" in counts, counts
    wait_js(page, "[...document.querySelectorAll('#figures img')].length > 0 && "
                           "[...document.querySelectorAll('#figures img')].every(i => i.complete && i.naturalWidth > 0)", timeout=30)
    assert page.locator("#bar").evaluate("b => b.value") == 1
    assert page.locator("#figures img").count() == 1                    # the held-out trial only
    assert "1 held-out" in page.locator("#validation-title").inner_text()
    assert "The most informative extra trial is" in page.locator("#advice").inner_text()
    jobs = httpx.get(srv.url("/api/identifications"), headers=srv.headers()).json()
    assert any(j["options"].get("noise") == "estimate" for j in jobs), jobs   # the page's noise choice
    held = [t["id"] for t in stored if t["filename"] == logs[2].name]
    assert jobs[0]["held_out_trial_ids"] == held and held[0] not in jobs[0]["trial_ids"], jobs[0]

    page.screenshot(path=str(artifacts_dir / "identify.png"), full_page=True)
    publish_screenshot(artifacts_dir / "identify.png", "identify.png")

    model_id = page.locator("#result-id").inner_text()
    with page.context.expect_page() as popup:
        page.click("#fly")
    trainee = popup.value
    trainee.wait_for_load_state()
    assert "/trainee?session=" in trainee.url
    sid = trainee.url.split("session=")[1].split("&")[0]
    s = httpx.get(srv.url(f"/api/sessions/{sid}"), headers=srv.headers()).json()
    assert s["model_id"] == model_id
    trainee.close()
    assert not errors, errors
