"""acv-sim end to end (sim.cli.main) in a temporary folder."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest

from sim.cli import main
from sim.triallog import read_trial_log
from sim.units import DEG, KNOT


def run(argv, capsys):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    return rc, out, err


def table(out: str) -> dict:
    """The metrics markdown table printed by the CLI: metric -> first value column."""
    rows = [ln.strip("|").split("|") for ln in out.splitlines() if ln.startswith("| ")]
    return {r[0].strip(): r[1].strip() for r in rows}


def test_zigzag_writes_a_readable_log_and_prints_metrics(tmp_path, capsys):
    out_csv = tmp_path / "z15.csv"
    rc, out, _ = run(["zigzag", 15, 15, "--speed-kn", 30, "--out", out_csv], capsys)
    assert rc == 0
    log = read_trial_log(out_csv)
    assert log.meta["manoeuvre"] == "zigzag 15/15"
    assert log.meta["craft"] == "lcac-physics" and log.meta["model"] == "physics"
    assert log.meta["seed"] == "0" and log.meta["wind"] == "calm"
    assert log.meta["noise"].startswith("gaussian")
    assert log.meta["command"] == f"acv-sim zigzag 15 15 --speed-kn 30 --out {out_csv}"
    assert np.allclose(np.diff(log.t), 0.1)                     # --log-hz 10 by default
    assert log.u[0] == pytest.approx(30 * KNOT, abs=0.3)        # 30 kn start, with noise
    assert np.max(np.abs(log.rudder)) == pytest.approx(15 * DEG, abs=1e-6)
    m = table(out)
    assert "| metric | simulated | logged (with noise) |" in out
    assert 0 < float(m["first_overshoot_deg"]) < 30
    assert 0 < float(m["second_overshoot_deg"]) < 30
    assert float(m["switch_deg"]) == pytest.approx(15, abs=0.5)
    assert f"wrote {out_csv}" in out


def test_turn_with_wind_and_no_noise(tmp_path, capsys):
    out_csv = tmp_path / "t10.csv"
    rc, out, _ = run(["turn", 20, "--speed-kn", 30, "--wind", "2@45", "--noise", "none",
                      "--duration-s", 150, "--log-hz", 5, "--out", out_csv], capsys)
    assert rc == 0
    log = read_trial_log(out_csv)
    assert log.meta["manoeuvre"] == "turning circle 20" and log.meta["noise"] == "none"
    assert log.meta["wind"] == "2 m/s from 45 deg"
    np.testing.assert_allclose(log.wind_speed, 2.0)
    np.testing.assert_allclose(log.wind_from, 45 * DEG)
    assert np.allclose(np.diff(log.t), 0.2) and log.t[-1] == pytest.approx(150)
    m = table(out)
    assert "logged (with noise)" not in out
    for k in ("advance_m", "transfer_m", "tactical_diameter_m", "steady_radius_m",
              "steady_speed_kn", "drift_deg", "yaw_rate_degps"):
        assert k in m
    assert m["turn_side"] == "starboard" and float(m["heading_change_deg"]) > 90
    assert float(m["advance_m"]) > 0 and float(m["transfer_m"]) > 0


def test_seed_and_noise_are_reproducible(tmp_path, capsys):
    paths = []
    for k, seed in enumerate((3, 3, 4)):
        p = tmp_path / f"z{k}.csv"
        run(["zigzag", 10, "--duration-s", 20, "--seed", seed, "--gust-speed", 1, "--gust-dir",
             5, "--wind", "5@90", "--out", p], capsys)
        paths.append(p)
    a, b, c = (read_trial_log(p) for p in paths)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.wind_speed, b.wind_speed)
    assert not np.allclose(a.x, c.x)
    assert np.ptp(a.wind_speed) > 0.1                         # gusts are on
    assert "gusts +-1 m/s +-5 deg" in a.meta["wind"]


def test_run_schedule_and_params(tmp_path, capsys):
    sched = tmp_path / "commands.csv"
    sched.write_text("time_s,rudder_deg,pitch_port,pitch_stbd,bow_thruster\r\n"
                     "0,0,0.8,0.8,0\r\n5,20,0.8,0.8,0\r\n15,-20,1,0.6,0.5\r\n")
    out_a, out_b = tmp_path / "a.csv", tmp_path / "b.csv"
    rc, out, _ = run(["run", "--schedule", sched, "--noise", "none", "--duration-s", 30,
                      "--out", out_a], capsys)
    assert rc == 0
    a = read_trial_log(out_a)
    assert a.meta["manoeuvre"] == "schedule" and a.t[-1] == pytest.approx(30)
    k = int(np.searchsorted(a.t, 25.0))
    assert a.rudder[k] == pytest.approx(-20 * DEG) and a.bow[k] == pytest.approx(0.5)
    assert a.pitch_s[k] == pytest.approx(0.6)
    params = tmp_path / "heavy.json"
    params.write_text(json.dumps({"mass": 240000.0}))
    rc, _, _ = run(["run", "--schedule", sched, "--noise", "none", "--duration-s", 30,
                    "--params", params, "--out", out_b], capsys)
    assert rc == 0
    b = read_trial_log(out_b)
    assert "heavy.json" in b.meta["craft"] and b.meta["params"] == str(params)
    # a heavier craft is slower to change speed: it ends up elsewhere
    assert np.max(np.abs(b.u - a.u)) > 0.05
    assert np.max(np.hypot(b.x - a.x, b.y - a.y)) > 1.0


def test_mmg_model_and_ident_input(tmp_path, capsys):
    out_csv = tmp_path / "id.csv"
    rc, out, _ = run(["ident-input", "--model", "mmg", "--duration-s", 40, "--seed", 1,
                      "--out", out_csv], capsys)
    assert rc == 0
    log = read_trial_log(out_csv)
    assert log.meta["manoeuvre"] == "identification input" and log.meta["model"] == "mmg"
    assert log.t[-1] == pytest.approx(40)
    assert len(np.unique(np.round(log.rudder, 6))) > 10     # a multi-step rudder
    assert "no standard manoeuvre metrics" in out


BAD_ARGS = [
    (["zigzag", "20", "--duration-s", "90000"], "86400 s"),                   # the reader's limits
    (["zigzag", "20", "--log-hz", "20000", "--dt", "0.00005"], "10000 Hz"),
    ([], "required"),
    (["hover"], "invalid choice"),
    (["zigzag"], "required"),
    (["zigzag", "abc"], "not a number"),
    (["zigzag", "40"], "actuator limit"),
    (["zigzag", "15", "--speed-kn", "-3"], "must be >= 0"),
    (["zigzag", "15", "--speed-kn", "nan"], "must be finite"),
    (["zigzag", "15", "--wind", "2-45"], "SPEED_MPS@FROM_DEG"),
    (["zigzag", "15", "--noise", "lots"], "invalid choice"),
    (["zigzag", "15", "--seed", "x"], "not an integer"),
    (["zigzag", "15", "--dt", "0"], "must be > 0"),
    (["zigzag", "15", "--log-hz", "7"], "whole multiple"),
    (["zigzag", "15", "--model", "{tmp}/missing.json"], "--model"),
    (["zigzag", "15", "--model", "{tmp}/notjson.json"], "not valid JSON"),
    (["zigzag", "15", "--params", "{tmp}/unknown.json"], "unknown physics parameter"),
    (["zigzag", "15", "--params", "{tmp}/string.json"], "must be a finite number"),
    (["zigzag", "15", "--model", "mmg", "--params", "{tmp}/unknown.json"], "not a physics model"),
    (["zigzag", "15", "--params", "{tmp}/prop.json"], "unknown propulsion parameter"),
    (["zigzag", "15", "--params", "{tmp}/massless.json"], "'mass' must be > 0"),
    (["zigzag", "15", "--speed-kn", "500"], "at most 100 kn"),
    (["zigzag", "15", "--heading-deg", "1e300"], "within [-360, 360]"),
    (["zigzag", "15", "--out", "{tmp}/no/such/dir/z.csv"], "existing folder"),
    (["turn", "0"], "non-zero"),
    (["turn", "35"], "actuator limit"),
    (["run"], "--schedule"),
    (["run", "--schedule", "{tmp}/missing.csv"], "cannot read"),
    (["run", "--schedule", "{tmp}/bad_schedule.csv"], "line 3, column 'rudder_deg'"),
]


@pytest.mark.parametrize("argv,words", BAD_ARGS)
def test_bad_arguments_exit_2_with_a_message(argv, words, tmp_path, capsys):
    (tmp_path / "notjson.json").write_text("{mass: 1")
    (tmp_path / "unknown.json").write_text('{"mass": 1.7e5, "wingspan": 3}')
    (tmp_path / "string.json").write_text('{"mass": "heavy"}')
    (tmp_path / "prop.json").write_text('{"propulsion": {"nonsense": 1}}')
    (tmp_path / "massless.json").write_text('{"mass": 0}')
    (tmp_path / "bad_schedule.csv").write_text(
        "time_s,rudder_deg,pitch_port,pitch_stbd\n0,0,1,1\n5,90,1,1\n")
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    with pytest.raises(SystemExit) as ei:
        main(argv)
    out, err = capsys.readouterr()
    assert ei.value.code == 2
    assert "Traceback" not in err and "usage: acv-sim" in err
    assert words in err, err


def test_help_lists_every_command(capsys):
    """Issue 23.13: acv-sim --help did not list stream."""
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for cmd in ("zigzag", "turn", "run", "ident-input", "stream"):
        assert re.search(rf"^\s+{cmd}\b", out, re.M), f"{cmd} is not in acv-sim --help:\n{out}"
