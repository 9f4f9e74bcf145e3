"""Outliers in the measured channels (ident.outliers): found against the running median, left out
as missing samples, so every estimator skips them; clean logs lose nothing."""
from __future__ import annotations

import numpy as np
import pytest

import ident
from ident.data import prepare_trials
from ident.ekf import DEFAULT_MEAS_STD
from ident.errors import IdentificationError
from ident.outliers import find, reject, without
from ident.trials import fit_set, reference_model, zigzag_trial
from sim.noise import NoiseModel
from sim.triallog import with_channel_rates


@pytest.fixture(scope="module")
def model():
    return reference_model()


def with_jumps(logs, seed=0):
    """GNSS jumps (6 per trial, 20-30 m) and yaw-rate spikes (2 per trial, 5 deg/s); their rows."""
    g = np.random.default_rng(seed)
    out, rows = [], []
    for lg in logs:
        x, y, r = lg.x.copy(), lg.y.copy(), lg.r.copy()
        i = np.sort(g.choice(len(x), 6, replace=False))
        j = np.sort(g.choice(len(x), 2, replace=False))
        x[i] += 30.0
        y[i[:3]] -= 20.0
        r[j] += np.radians(5.0)
        out.append(lg.copy(x=x, y=y, r=r))
        rows.append((i.tolist(), j.tolist()))
    return out, rows


@pytest.mark.parametrize("noisy,rates", [(False, None), (True, None), (False, {"x": 1.0, "u": 1.0}),
                                         (True, {"x": 1.0, "u": 1.0})])
def test_clean_logs_lose_nothing(model, noisy, rates):
    logs = fit_set(model, NoiseModel() if noisy else None, seed=3)       # 25 deg turn in wind included
    if rates:                                                             # 1 Hz GNSS: 15 m between fixes
        logs = [with_channel_rates(lg, rates) for lg in logs]
    data, found, warnings = reject(prepare_trials(logs), DEFAULT_MEAS_STD)
    assert found == {} and warnings == []
    assert all(np.array_equal(a.meas, b.meas, equal_nan=True) for a, b in zip(data, prepare_trials(logs)))


def test_jumps_and_spikes_are_found_exactly_and_pairs_go_together(model):
    logs, rows = with_jumps(fit_set(model, NoiseModel(), seed=3))
    data, found, warnings = reject(prepare_trials(logs), DEFAULT_MEAS_STD)
    for k, (i, j) in enumerate(rows):
        assert found[k]["x"] == i and found[k]["y"] == i      # y jumped in 3 of them: it goes with x
        assert found[k]["r"] == j
        ch = data[k].channels
        assert np.all(np.isnan(data[k].meas[i, ch.index("y")])) and np.isnan(data[k].meas[j, ch.index("r")]).all()
    assert any("6 outlier samples of x, y left out" in w for w in warnings), warnings


def test_identification_leaves_them_out(model):
    clean = fit_set(model, NoiseModel(), seed=3)
    jumpy, _ = with_jumps(clean)
    names = list(model.coefficient_names)
    i = names.index("C_R1")
    opts = {"identifiability": False}
    rc = ident.identify(clean, method="ekf", base_model=model, options=opts)
    rk = ident.identify(jumpy, method="ekf", base_model=model, options={**opts, "outliers": "keep"})
    rr = ident.identify(jumpy, method="ekf", base_model=model, options=opts)
    err = lambda r: abs(r.theta[i] / model.coefficients["C_R1"] - 1)   # noqa: E731
    assert abs(rr.theta[i] - rc.theta[i]) < 0.1 * rc.std[i]             # as if the log had been clean
    assert err(rk) > 2 * err(rr)                                        # kept, the jumps pull it away
    assert set(rr.extra["outliers"]) == {"0", "1", "2", "3"} and "outliers" not in rk.extra
    assert any("outlier samples of x, y left out" in w for w in rr.warnings)


def test_the_analyses_on_logs_skip_them_too(model):
    logs, rows = with_jumps([zigzag_trial(model, 15.0)])
    cleaned = without(logs, {"0": {"x": rows[0][0], "y": rows[0][0]}})
    assert np.isnan(cleaned[0].x[rows[0][0]]).all() and np.isfinite(logs[0].x).all()
    res = ident.identify(logs, method="ls", base_model=model)        # the identifiability analysis runs on them
    assert res.identifiability and "outliers" in res.extra


def test_too_many_is_not_outliers_but_a_warning(model):
    log = NoiseModel(seed=1).apply(zigzag_trial(model, 15.0))
    g = np.random.default_rng(2)
    r = log.r + np.where(g.random(len(log.t)) < 0.1, np.radians(5.0), 0.0)      # 10 % of the samples
    data, found, warnings = reject(prepare_trials([log.copy(r=r)]), DEFAULT_MEAS_STD)
    assert found == {} and any("more than 2 %, so none is left out" in w for w in warnings), warnings


def test_find_on_a_channel_at_its_own_rate(model):
    log = with_channel_rates(NoiseModel(seed=4).apply(zigzag_trial(model, 15.0)), {"x": 1.0})
    x = log.x.copy()
    k = np.nonzero(np.isfinite(x))[0][40]
    x[k] += 25.0
    m = find(log.t, x, 0.5)
    assert np.nonzero(m)[0].tolist() == [k]


def test_bad_option(model):
    with pytest.raises(IdentificationError, match="option outliers: Input should be 'reject' or 'keep'"):
        ident.identify(fit_set(model)[:1], method="ls", base_model=model, options={"outliers": "drop"})
    with pytest.raises(IdentificationError, match="option outlier_threshold: Input should be greater than 0"):
        ident.identify(fit_set(model)[:1], method="ls", base_model=model, options={"outlier_threshold": 0})


def test_validation_leaves_a_held_out_logs_outliers_out(model):
    from ident.validate import validate
    from ident.trials import turning_trial
    clean = NoiseModel(seed=6).apply(turning_trial(model, 20.0))
    jumpy, rows = with_jumps([clean])
    vc, vj = validate(model, [clean])["trials"][0], validate(model, [jumpy[0]])["trials"][0]
    assert vj["outliers"] == {"x": 6, "y": 6, "r": 2} and "outliers" not in vc
    assert vj["open_loop"]["track_max_m"] == pytest.approx(vc["open_loop"]["track_max_m"], rel=0.05)
