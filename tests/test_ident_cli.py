"""acv-ident fit / validate on CSV trial logs."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from sim.manoeuvres import zigzag
from sim.modelfile import load_model, save_model
from sim.triallog import TrialLog, write_trial_log
from ident.cli import TerminalProgress, main

FREE = "Y_Hv,N_Hv,N_Hr,C_R4"


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    from ident.trials import reference_model
    truth = reference_model()
    th = truth.theta.copy()
    for n in FREE.split(","):
        th[truth.coefficient_names.index(n)] *= 1.2
    base = d / "base.json"
    save_model(truth.with_coefficients(th, name="perturbed"), base)
    paths = []
    for a in (10, 20):
        p = d / f"zz{a}.csv"
        write_trial_log(TrialLog.from_trajectory(zigzag(truth, a, duration_s=60.0)), p)
        paths.append(p)
    return d, base, paths, truth


def test_fit_writes_a_model_file_sim_flies(files, capsys):
    d, base, paths, truth = files
    out = d / "model.json"
    rc = main(["fit", *map(str, paths), "--method", "ekf", "--free", FREE, "--base", str(base),
               "--out", str(out)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "\r" not in cap.err and "100.0%" in cap.err           # not a terminal: plain progress lines
    m = load_model(out)
    for n in FREE.split(","):
        i = truth.coefficient_names.index(n)
        assert abs(m.theta[i] / truth.theta[i] - 1) < 0.05, n
    prov = json.loads(out.read_text())["provenance"]
    assert prov["method"] == "ekf" and len(prov["trials"]) == 2 and prov["date"]
    traj = zigzag(m, 15, duration_s=30.0)
    assert np.all(np.isfinite(traj.x))


def test_fit_bad_input_exits_1_with_a_message(files, capsys):
    d, base, paths, _ = files
    bad = d / "bad.csv"
    bad.write_text("time_s,heading_deg\n0,1\n")
    assert main(["fit", str(bad), "--out", str(d / "x.json")]) == 1
    assert "acv-ident: error:" in capsys.readouterr().err
    assert main(["fit", str(paths[0]), "--free", "Nope", "--out", str(d / "x.json")]) == 1
    assert "unknown coefficient" in capsys.readouterr().err


def test_fit_with_report(files):
    pytest.importorskip("ident.report")
    d, base, paths, _ = files
    rep = d / "report.md"
    rc = main(["fit", *map(str, paths), "--method", "ls", "--free", FREE, "--base", str(base),
               "--out", str(d / "ls.json"), "--report", str(rep), "--no-progress"])
    assert rc == 0 and rep.exists() and "Y_Hv" in rep.read_text()
    assert "Measurement noise std, given" in rep.read_text()
    rc = main(["fit", *map(str, paths), "--method", "ls", "--free", FREE, "--base", str(base), "--noise", "estimate",
               "--out", str(d / "ls2.json"), "--report", str(rep), "--no-progress"])
    assert rc == 0 and "Measurement noise std, estimated from the trials" in rep.read_text()


def test_fit_with_held_out_trials_validates_on_them(files, capsys):
    pytest.importorskip("ident.report")
    d, base, paths, _ = files
    rep = d / "held.md"
    rc = main(["fit", str(paths[0]), "--method", "ls", "--free", FREE, "--base", str(base),
               "--out", str(d / "held.json"), "--report", str(rep), "--held-out", str(paths[1]), "--no-progress"])
    assert rc == 0, capsys.readouterr().err
    text = rep.read_text()
    assert "## Validation on held-out manoeuvres" in text and "| held-out trial |" in text
    assert "zigzag 20/20" in text and "zigzag 10/10 |" not in text      # only the held-out trial
    figs = list((d / "held_figures").glob("*.png"))
    assert len(figs) == 1 and f"held_figures/{figs[0].name}" in text
    with pytest.raises(SystemExit, match="needs --report"):
        main(["fit", str(paths[0]), "--free", FREE, "--out", str(d / "x.json"), "--held-out", str(paths[1])])


def test_fit_with_advice_names_the_next_trial(files, capsys):
    pytest.importorskip("ident.advice")
    d, base, paths, _ = files
    rep, rep_json = d / "adv.md", d / "adv.json"
    rc = main(["fit", str(paths[0]), "--method", "ls", "--free", FREE, "--base", str(base), "--out",
               str(d / "adv_model.json"), "--report", str(rep), "--report-json", str(rep_json), "--advice",
               "--no-progress"])
    assert rc == 0, capsys.readouterr().err
    adv = json.loads(rep_json.read_text())["advice"]
    best = adv["candidates"][0]["name"]
    assert len(adv["candidates"]) >= 5 and f"The most informative extra trial is: {best}" in adv["summary"]
    text = rep.read_text()
    assert "## Experiment advice" in text and f"adding **{best}**" in text
    assert adv["summary"] in capsys.readouterr().out
    with pytest.raises(SystemExit, match="needs --report"):
        main(["fit", str(paths[0]), "--free", FREE, "--out", str(d / "x.json"), "--advice"])


def test_validate(files, capsys):
    pytest.importorskip("ident.validate")
    d, base, paths, _ = files
    out = d / "val.json"
    assert main(["validate", str(base), str(paths[0]), "--json", str(out)]) == 0
    assert json.loads(out.read_text())


def test_missing_files_exit_1_with_a_message_naming_them(files, capsys):
    d, base, paths, _ = files
    assert main(["validate", str(d / "none.json"), str(paths[0])]) == 1
    err = capsys.readouterr().err
    assert "acv-ident: error:" in err and "none.json" in err and "Traceback" not in err
    assert main(["fit", str(paths[0]), "--base", str(d / "nobase.json"), "--out", str(d / "x.json")]) == 1
    assert "nobase.json" in capsys.readouterr().err
    assert main(["validate", str(base), str(d / "none.csv")]) == 1
    assert "none.csv" in capsys.readouterr().err


def test_progress_bar_uses_carriage_returns():
    import io
    s = io.StringIO()
    bar = TerminalProgress(stream=s, width=10, tty=True)
    bar(0.5, "half")
    bar(1.0, "done")
    bar.close()
    text = s.getvalue()
    assert text.count("\r") == 2 and "[#####.....]" in text and "[##########]" in text and text.endswith("\n")


def test_progress_without_a_terminal_is_plain_lines(files):
    """Issue 11 item 17: `acv-ident fit ... > log 2>&1` wrote hundreds of carriage-return redraws
    into one line of the log.  Not a terminal: plain lines, at most one every PLAIN_MIN_GAP_S."""
    import time

    from ident.cli import PLAIN_MIN_GAP_S
    d, base, paths, _ = files
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "ident.cli", "fit", str(paths[0]), "--method", "ekf", "--free", FREE,
                        "--base", str(base), "--passes", "2", "--out", str(d / "plain.json")],
                       capture_output=True, timeout=600)          # bytes: text mode would turn \r into \n
    elapsed = time.monotonic() - t0
    out, err = r.stdout.decode(), r.stderr.decode()
    assert r.returncode == 0, err
    assert "\r" not in out and "\r" not in err, err[:500]
    lines = [ln for ln in err.split("\n") if "%" in ln]
    assert 2 <= len(lines) <= 2 + elapsed / PLAIN_MIN_GAP_S, lines
    assert "100.0%" in lines[-1], lines


def test_plain_progress_lines_are_spaced():
    import io
    now = [0.0]
    s = io.StringIO()
    bar = TerminalProgress(stream=s, clock=lambda: now[0])
    for k in range(1, 1001):                   # 1000 calls over 100 s, the stage changing every 10 s
        now[0] = k * 0.1
        bar(k / 1000, f"stage {k // 100}")
    bar.close()
    lines = s.getvalue().splitlines()
    assert "\r" not in s.getvalue()
    assert 10 <= len(lines) <= 2 + 100 / 2, lines          # every stage seen, at most one line per 2 s
    assert lines[-1].startswith("[100.0%]"), lines


def test_entry_point_is_installed():
    r = subprocess.run([sys.executable, "-m", "ident.cli", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "fit" in r.stdout and "validate" in r.stdout
