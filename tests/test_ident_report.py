"""ident.report: the Table-1-shaped coefficient table, combinations, JSON and figures."""
import json

import pytest

import ident
from ident.report import write_report
from ident.trials import reference_model, zigzag_set, zigzag_trial
from ident.validate import validate


@pytest.fixture(scope="module")
def fitted():
    truth = reference_model()
    logs = zigzag_set(truth)
    guess = truth.with_coefficients(truth.theta * 1.1, name="guess")
    res = ident.identify(logs, method="ls", base_model=guess)
    return truth, res


def _rows(md):
    return {line.split("|")[1].strip(): line for line in md.splitlines()
            if line.startswith("| ") and not line.startswith("| coefficient")}


def test_markdown_table_has_every_free_coefficient_and_json_is_valid(fitted, tmp_path):
    truth, res = fitted
    doc = write_report(res, tmp_path / "r.md", tmp_path / "r.json", truth=truth)
    md = (tmp_path / "r.md").read_text()
    rows = _rows(md)
    assert res.free and all(n in rows for n in res.free)
    loaded = json.loads((tmp_path / "r.json").read_text())
    assert loaded == doc
    assert [r["name"] for r in loaded["coefficients"]] == list(res.free)
    statuses = {r["name"]: r["status"] for r in loaded["coefficients"]}
    assert statuses == {n: res.identifiability["status"][n] for n in res.free}


def test_not_identified_and_combination_have_no_value(fitted, tmp_path):
    truth, res = fitted
    doc = write_report(res, tmp_path / "r.md", tmp_path / "r.json", truth=truth)
    rows = {r["name"]: r for r in doc["coefficients"]}
    # calm zig-zags: the v^2 r yaw terms are not informed; X_Au only in combination with X_Hu
    assert rows["N_Hvvr"]["status"] == "not identified"
    assert rows["X_Au"]["status"] == "combination"
    for n in ("N_Hvvr", "X_Au"):
        assert rows[n]["estimate"] is None and rows[n]["std"] is None and rows[n]["ci95"] is None
    md_rows = _rows((tmp_path / "r.md").read_text())
    est = f"{res.theta[list(res.names).index('N_Hvvr')]:.5g}"
    assert "not identified" in md_rows["N_Hvvr"] and est not in md_rows["N_Hvvr"]
    combos = {c["expression"]: c for c in doc["combinations"]}
    assert "X_Au + X_Hu" in combos and combos["X_Au + X_Hu"]["estimate"] is not None
    ok = rows["C_R4"]
    assert ok["status"] == "identified" and ok["ci95"][0] < ok["estimate"] < ok["ci95"][1]
    assert ok["rel_error"] == pytest.approx((ok["estimate"] - ok["truth"]) / ok["truth"])


def test_validation_section_and_figures(fitted, tmp_path):
    truth, res = fitted
    held = [zigzag_trial(truth, 20.0, duration_s=80.0)]
    v = validate(res.model, held, truth=truth)
    doc = write_report(res, tmp_path / "r.md", tmp_path / "r.json", figures_dir=tmp_path / "fig", validation=v)
    md = (tmp_path / "r.md").read_text()
    assert "## Validation on held-out manoeuvres" in md and "first_overshoot_deg" in md
    assert doc["figures"] and all((tmp_path / f).stat().st_size > 10000 for f in doc["figures"])
    assert "series" not in json.loads((tmp_path / "r.json").read_text())["validation"]["trials"][0]
    doc = write_report(res, tmp_path / "f.md", tmp_path / "f.json", validation={**v, "held_out": False},
                       title="My title")
    md = (tmp_path / "f.md").read_text()
    assert md.startswith("# My title\n") and json.loads((tmp_path / "f.json").read_text())["title"] == "My title"
    assert "## Validation on the fitted trials (none held out)" in md and "| fitted trial |" in md
    assert "## Validation on held-out manoeuvres" not in md


def test_design_section_states_the_analysis_design_probability(fitted, tmp_path):
    truth, res = fitted
    d = res.identifiability["design"]
    assert 0.0 < d["probability"] <= 1.0 and d["identified"]
    write_report(res, tmp_path / "r.md", truth=truth)
    md = (tmp_path / "r.md").read_text()
    assert "## Design: the chance of meeting 3 % / 15 %" in md
    assert f"is {100 * d['probability']:.1f} % with the prior ({100 * d['probability_prior_free']:.1f} % without)" in md
    weakest = min(d["coefficients"].items(), key=lambda kv: kv[1]["p"])
    if weakest[1]["p"] < 0.995:                 # listed in the table with its chance
        assert f"| {weakest[0]} | {100 * weakest[1]['bar']:g}% |" in md and f"{100 * weakest[1]['p']:.1f}% |" in md
