"""Logs with positions and heading only (a GNSS-only trial: no u, v, r channels, which the
trial-log format allows): the initial state is started from the positions, so the
identifiability analysis and the validation run on them as on full logs."""
from __future__ import annotations

import math

import numpy as np
import pytest

import ident
from ident.identifiability import IdentifiabilityError, initial_state_of
from ident.trials import STEADY_WIND, reference_model, turning_trial, zigzag_trial
from ident.validate import validate
from sim.noise import NoiseModel
from sim.units import KNOT


@pytest.fixture(scope="module")
def model():
    return reference_model()


def gnss_only(log):
    return log.copy(u=None, v=None, r=None)


def test_initial_state_from_positions_matches_the_truth(model):
    log = zigzag_trial(model, 15.0, heading_deg=30.0)      # noise-free; straight for its first 2 s
    full, pos = initial_state_of(log), initial_state_of(gnss_only(log))
    assert full[3] == pytest.approx(30.0 * KNOT)
    np.testing.assert_allclose(pos[[0, 1, 2, 4, 5]], full[[0, 1, 2, 4, 5]], atol=1e-6)   # x, y, psi, v, r
    assert pos[3] == pytest.approx(full[3], abs=0.05)      # u: the mean speed of the first 2 s
    assert math.isclose(pos[2], math.radians(30.0), abs_tol=1e-12)


def test_initial_state_needs_speed_or_positions(model):
    log = zigzag_trial(model, 15.0).copy(u=None, v=None, x=None, y=None)
    with pytest.raises(IdentifiabilityError, match="neither a 'u' channel nor positions"):
        initial_state_of(log)
    noisy = NoiseModel(seed=3).apply(zigzag_trial(model, 15.0))
    x0 = initial_state_of(gnss_only(noisy))
    assert abs(x0[3] - 30.0 * KNOT) < 0.5 and abs(x0[4]) < 0.5     # 2 s fit of 0.5 m position noise


def test_identify_and_validate_gnss_only_logs(model):
    logs = [gnss_only(NoiseModel(seed=k).apply(zigzag_trial(model, a))) for k, a in enumerate((5.0, 15.0, 25.0))]
    logs.append(gnss_only(NoiseModel(seed=9).apply(turning_trial(model, 25.0, wind=STEADY_WIND))))
    res = ident.identify(logs, method="ekf", base_model=model)
    assert not [w for w in res.warnings if "identifiability analysis failed" in w], res.warnings
    st = res.identifiability["status"]
    assert set(st) == set(res.free)
    assert sum(v == "identified" for v in st.values()) >= 15
    assert st["N_Ar"] == st["N_Hr"] == "combination"
    names = list(res.names)
    for n in ("Y_Hv", "N_Hv", "C_R4", "X_Hu"):                      # well informed even without u, v, r
        i = names.index(n)
        assert st[n] == "identified"
        assert abs(res.theta[i] - model.coefficients[n]) < 4 * res.std[i], n
    from ident.report import _noise_md
    assert _noise_md(res)[0].endswith(": psi 0.2 deg, x 0.5 m, y 0.5 m.")      # only the logged channels
    val = validate(res.model, [gnss_only(zigzag_trial(model, 20.0))])
    tr = val["trials"][0]
    assert "diverged" not in tr["open_loop"] and "diverged" not in tr["closed_loop"]
    assert tr["closed_loop"]["heading_rms_deg"] < 2.0 and tr["closed_loop"]["track_rms_m"] < 20.0
    # the speed of the GNSS-only log comes from its positions: compared, and close to the truth's
    assert "from its positions" in tr["speed_reference"]
    assert tr["closed_loop"]["speed_rms_mps"] < 0.3 and tr["open_loop"]["speed_rms_mps"] < 0.3


def test_speed_from_positions_matches_the_logged_speed(model):
    from ident.validate import _series_of_log
    log = NoiseModel(seed=5).apply(turning_trial(model, 25.0, wind=STEADY_WIND))
    full, pos = _series_of_log(log), _series_of_log(gnss_only(log))
    truth = _series_of_log(turning_trial(model, 25.0, wind=STEADY_WIND))
    sp_true = np.hypot(truth["u"], truth["v"])
    sp = np.hypot(pos["u"], pos["v"])
    inner = slice(40, -40)                                 # away from the ends of the filter window
    assert "speed_from" not in full and pos["speed_from"] == "positions"
    assert np.sqrt(np.mean((sp - sp_true)[inner] ** 2)) < 0.1        # 0.5 m noise, 4 s window: about 0.07
    assert np.sqrt(np.mean((pos["v"] - full["v"])[inner] ** 2)) < 0.3
