"""Measurement noise estimated from the logs (ident.noise, identify option noise="estimate")."""
from __future__ import annotations

import numpy as np
import pytest

from ident import IdentificationError, identify
from ident.data import prepare_trials
from ident.ekf import DEFAULT_MEAS_STD
from ident.noise import estimate
from ident.report import write_report
from ident.trials import reference_model, turning_trial, zigzag_trial
from sim.noise import NoiseModel
from sim.wind import WindScenario


@pytest.fixture(scope="module")
def truth():
    return reference_model()


@pytest.fixture(scope="module")
def clean(truth):
    return [zigzag_trial(truth, 15.0, duration_s=120.0),
            turning_trial(truth, 25.0, wind=WindScenario(speed_mps=10.0, from_deg=45.0), duration_s=150.0)]


@pytest.mark.parametrize("scale", [1.0, 3.0])
def test_estimate_recovers_the_noise_it_was_given(clean, scale):
    nm = NoiseModel(0.5 * scale, 0.2 * scale, 0.1 * scale, 0.05 * scale)
    logs = [NoiseModel(**{**nm.to_dict(), "seed": k}).apply(lg) for k, lg in enumerate(clean)]
    est, notes = estimate(prepare_trials(logs), DEFAULT_MEAS_STD)
    true = dict(zip(("x", "y", "psi", "u", "v", "r"), nm.sigmas()))
    assert set(est) == set(true) and not notes
    for ch, s in est.items():
        assert s == pytest.approx(true[ch], rel=0.08), ch


def test_noise_free_logs_get_the_floor_and_a_note(clean):
    est, notes = estimate(prepare_trials(clean), DEFAULT_MEAS_STD)
    for ch, s in est.items():
        assert s == pytest.approx(1e-3 * DEFAULT_MEAS_STD[ch]), ch
    assert len(notes) == len(est) and all("none measurable" in n for n in notes)


def test_uneven_steps_and_missing_channels(clean):
    lg = NoiseModel(seed=3).apply(clean[0]).copy(x=None, y=None)
    tr = prepare_trials([lg])[0]
    t = tr.t.copy()
    t[1::2] += 0.03                       # every other step uneven: no equal triple left
    tr.t = t
    est, notes = estimate([tr], DEFAULT_MEAS_STD)
    assert set(est) == {"u", "v", "r", "psi"}           # no positions measured: none estimated
    assert est["u"] == DEFAULT_MEAS_STD["u"] and any("too few" in n for n in notes)


def test_identify_uses_and_reports_the_estimate(truth, clean, tmp_path):
    nm = NoiseModel(1.5, 0.6, 0.3, 0.15)                 # three times the defaults
    logs = [NoiseModel(**{**nm.to_dict(), "seed": k}).apply(lg) for k, lg in enumerate(clean)]
    free = ["Y_Hv", "N_Hv", "N_Hr", "C_R4"]
    given = identify(logs, "ekf", {"free": free, "identifiability": False}, base_model=truth)
    est = identify(logs, "ekf", {"free": free, "identifiability": False, "noise": "estimate",
                                 "meas_std": {"x": 2.0}}, base_model=truth)
    used = est.extra["noise"]["used"]
    assert used["u"] == pytest.approx(0.15, rel=0.1) and used["x"] == 2.0     # given channels win
    assert est.options["meas_std"]["u"] == used["u"]
    # three times the assumed noise: every interval is clearly wider (measured 1.5-2.6x here; not
    # 3x, as the process noise and the prior do not scale with R)
    k = [list(truth.coefficient_names).index(n) for n in free]
    ratio = est.std[k] / given.std[k]
    assert np.all(ratio > 1.3) and np.all(ratio < 4.5), ratio
    doc = write_report(est, tmp_path / "r.md", tmp_path / "r.json")
    text = (tmp_path / "r.md").read_text()
    assert "estimated from the trials" in text and "u 0.1" in text
    assert doc["noise"]["used"]["x"] == 2.0


def test_bad_noise_option(truth, clean):
    with pytest.raises(IdentificationError, match="noise"):
        identify(clean, "ekf", {"noise": "guess"}, base_model=truth)


def test_quantised_log_gets_its_rounding_noise(clean):
    """A heading logged to 0.5 deg: at least the rounding noise q / sqrt(12) (the floor when the
    third differences of a slow signal on the grid are mostly 0), not a noise-free floor."""
    q = np.radians(0.5)
    tr = prepare_trials([clean[0]])[0]
    j = tr.channels.index("psi")
    tr.meas[:, j] = np.round(tr.meas[:, j] / q) * q
    est, notes = estimate([tr], DEFAULT_MEAS_STD)
    assert q / np.sqrt(12.0) <= est["psi"] <= 1.3 * q / np.sqrt(12.0)
    slow = prepare_trials([clean[0]])[0]          # a slower signal: mostly zero differences
    slow.meas[:, j] = np.round(slow.meas[:, j] / (20 * q)) * (20 * q)
    est2, _ = estimate([slow], DEFAULT_MEAS_STD)
    assert est2["psi"] >= 20 * q / np.sqrt(12.0) * (1 - 1e-12)


@pytest.mark.parametrize("heading_deg,position_m,warned", [(0.2, 0.5, set()), (0.6, 2.0, {"psi", "x", "y"}),
                                                           (0.2, 1.5, {"x", "y"})])
def test_identify_warns_when_the_logs_are_noisier_than_assumed(truth, clean, heading_deg, position_m, warned):
    """With noise 'given', the logs' own noise is checked against the assumed one: more than twice
    as large is a warning naming the channel (intervals would be too narrow)."""
    logs = [NoiseModel(position_m, heading_deg, 0.1, 0.05, seed=k).apply(lg) for k, lg in enumerate(clean)]
    res = identify(logs, method="ls", base_model=truth, options={"identifiability": False})
    got = {w.split()[3].rstrip(":") for w in res.warnings if w.startswith("measurement noise of ")}
    assert got == warned, res.warnings
    told = identify(logs, method="ls", base_model=truth,
                    options={"identifiability": False, "meas_std": {"x": 2.0, "y": 2.0, "psi": np.radians(0.6)}})
    assert not [w for w in told.warnings if w.startswith("measurement noise of ")]


def test_noise_free_logs_are_not_warned_about(truth, clean):
    res = identify(clean, method="ls", base_model=truth, options={"identifiability": False})
    assert not [w for w in res.warnings if w.startswith("measurement noise of ")]
