"""The stages of ident.api.identify, each alone: prepare, noise, outliers, free set, estimation
chain and each estimator, result, analysis -- and identify as their sequence."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ident import IdentificationError, identify
from ident.api import (Estimate, FreeSet, IdentifyOptions, analysis_stage, assemble_result, estimate,
                       estimate_ekf, estimate_ls, estimation_chain, free_set, noise_stage, outlier_stage, prepare,
                       trial_warnings)
from ident.ekf import DEFAULT_MEAS_STD
from ident.trials import reference_model
from sim.manoeuvres import straight_run, zigzag
from sim.noise import NoiseModel
from sim.triallog import TrialLog

LATERAL = ["Y_Hv", "N_Hv", "N_Hr", "C_R4"]


@pytest.fixture(scope="module")
def truth():
    return reference_model()


@pytest.fixture(scope="module")
def logs(truth):
    return [TrialLog.from_trajectory(zigzag(truth, a, duration_s=60.0), meta={"name": f"zz{a}"}) for a in (10, 20)]


@pytest.fixture(scope="module")
def noisy(truth, logs):
    return [NoiseModel(seed=7 + k).apply(lg) for k, lg in enumerate(logs)]


def opts(**kw) -> IdentifyOptions:
    return IdentifyOptions.from_any(kw)


def perturbed(model, names, factor=1.2):
    th = model.theta.copy()
    for n in names:
        th[model.coefficient_names.index(n)] *= factor
    return model.with_coefficients(th)


# -- prepare -------------------------------------------------------------------------------------

def test_prepare_checks_method_options_and_model(truth, logs):
    with pytest.raises(IdentificationError, match="unknown method 'kalman'"):
        prepare(logs, "kalman", None, truth)
    with pytest.raises(IdentificationError, match="unknown option 'bogus'"):
        prepare(logs, "ekf", {"bogus": 1}, truth)
    with pytest.raises(IdentificationError, match="needs method 'oe'"):
        prepare(logs, "ekf", {"calibrate": ["heading_bias"]}, truth)
    with pytest.raises(IdentificationError, match="base_model must be an MMGModel"):
        prepare(logs, "ekf", None, object())
    job = prepare(logs[0], "ls", {"passes": 2}, truth)          # one log, not in a list
    assert job.logs == [logs[0]] and len(job.data) == 1 and job.opts.passes == 2 and job.base_model is truth
    assert len(job.data[0]) == len(logs[0].t)


# -- noise ---------------------------------------------------------------------------------------

def test_noise_given_keeps_the_options_and_warns_when_the_logs_are_noisier(truth, noisy):
    data = prepare(noisy, "ls", None, truth).data
    o = opts()
    st = noise_stage(data, o)
    assert st.opts is o and st.extra == {} and st.warnings == []
    small = opts(meas_std={"x": 0.05})          # the logs' GNSS noise is 0.5 m: ten times the assumed
    st = noise_stage(data, small)
    assert st.opts is small and any(w.startswith("measurement noise of x") for w in st.warnings), st.warnings


def test_noise_estimate_takes_the_logs_noise_and_keeps_the_given(truth, noisy):
    data = prepare(noisy, "ls", None, truth).data
    st = noise_stage(data, opts(noise="estimate", meas_std={"u": 0.123}))
    used = st.opts.meas_std
    assert used["u"] == 0.123                                   # given: kept
    assert 0.35 < used["x"] < 0.7                               # sim.noise's 0.5 m, estimated
    assert st.extra["noise"]["given"] == {"u": 0.123}
    assert st.extra["noise"]["used"] == {**DEFAULT_MEAS_STD, **used}


# -- outliers ------------------------------------------------------------------------------------

def test_outlier_stage_leaves_out_a_jump_in_data_and_logs(truth, noisy):
    x = noisy[1].x.copy()
    x[200] += 40.0
    logs = [noisy[0], noisy[1].copy(x=x)]
    data = prepare(logs, "ls", None, truth).data
    st = outlier_stage(data, logs, opts())
    assert st.extra == {"outliers": {"1": {"x": [200], "y": [200]}}}     # a GNSS fix: x and y go together
    assert st.logs[0] is logs[0] and np.isnan(st.logs[1].x[200]) and not np.isnan(logs[1].x[200])
    assert np.isnan(st.data[1].meas[200, st.data[1].channels.index("x")])
    assert any("outlier" in w for w in st.warnings)
    kept = outlier_stage(data, logs, opts(outliers="keep"))
    assert kept.data is data and kept.logs is logs and kept.extra == {} and kept.warnings == []


# -- free set ------------------------------------------------------------------------------------

def test_free_set_default_holds_zeros_without_prior(truth, logs):
    data = prepare(logs, "ls", None, truth).data
    th = truth.theta.copy()
    names = truth.coefficient_names
    th[names.index("X_Avv")] = 0.0
    base = truth.with_coefficients(th)
    fs = free_set(base, opts(prior_fraction=0.25), data)
    assert "X_Avv" not in fs.names and len(fs.names) == len(names) - 1
    assert any("X_Avv" in w and "held at 0" in w for w in fs.warnings)
    assert np.array_equal(fs.index, [names.index(n) for n in fs.names])
    assert np.allclose(fs.prior_std, 0.25 * np.abs(th[fs.index]))
    fs2 = free_set(base, opts(prior_std={"X_Avv": 3.0}), data)
    assert "X_Avv" in fs2.names and fs2.prior_std[list(fs2.names).index("X_Avv")] == 3.0 and fs2.warnings == []


def test_free_set_refuses_what_cannot_be_estimated(truth, logs):
    data = prepare(logs, "ls", None, truth).data
    with pytest.raises(IdentificationError, match="unknown coefficient"):
        free_set(truth, opts(free=["X_Hw1"]), data)              # a coefficient of another structure
    th = truth.theta.copy()
    th[truth.coefficient_names.index("Y_Hv")] = 0.0
    with pytest.raises(IdentificationError, match=r"\['Y_Hv'\] have an initial guess of 0"):
        free_set(truth.with_coefficients(th), opts(free=["Y_Hv", "N_Hv"]), data)
    calm = prepare([TrialLog.from_trajectory(straight_run(truth, 30.0, 1.0, 30.0))], "ls", None, truth).data
    with pytest.raises(IdentificationError, match="no trial has excitation"):
        free_set(truth, opts(free=["X_Hu", "Y_Hv"]), calm)
    fs = free_set(truth, opts(free=["X_Hu", "X_Huu"]), calm)    # surge only: fine
    assert fs.names == ("X_Hu", "X_Huu")


def test_trial_warnings_in_trial_order(truth, logs):
    data = prepare(logs, "ls", None, truth).data
    data[0].warnings.append("first")
    data[1].warnings.append("second")
    assert trial_warnings(data)[-2:] == ["first", "second"]


# -- estimation ----------------------------------------------------------------------------------

@pytest.mark.parametrize("method,kw,chain", [
    ("ekf", {}, ("ekf",)), ("ls", {}, ("ls",)), ("oe", {}, ("ekf", "oe")),
    ("oe", {"oe_start": "ls"}, ("ls", "oe")), ("ekf", {"initial": "ls"}, ("ls", "ekf")),
    ("oe", {"initial": "ls"}, ("ls", "ekf", "oe")), ("ls", {"initial": "ls", "oe_start": "ls"}, ("ls",))])
def test_estimation_chain(method, kw, chain):
    assert estimation_chain(method, opts(**kw)) == chain


def _job(truth, logs, free, **kw):
    base = perturbed(truth, free)
    o = opts(free=free, **kw)
    data = prepare(logs, "ls", o, base).data
    return base, o, data, free_set(base, o, data)


def test_estimate_ls_alone_moves_only_the_free_coefficients_toward_the_truth(truth, logs):
    base, o, data, fs = _job(truth, logs, LATERAL)
    est = estimate_ls(base, data, fs, o)
    held = np.setdiff1d(np.arange(len(base.theta)), fs.index)
    assert np.array_equal(est.theta[held], base.theta[held])
    assert est.cov.shape == (4, 4) and np.all(np.linalg.eigvalsh(0.5 * (est.cov + est.cov.T)) > 0)
    err0 = np.abs(base.theta[fs.index] / truth.theta[fs.index] - 1)       # 20 % off
    err = np.abs(est.theta[fs.index] / truth.theta[fs.index] - 1)
    assert np.all(err < 0.5 * err0), err
    assert est.extra["ls"]["rank"] == 4 and est.history == []


def test_estimate_ekf_alone_and_the_chain_starting_from_ls(truth, logs):
    base, o, data, fs = _job(truth, logs, LATERAL, meas_std={c: 1e-3 * s for c, s in DEFAULT_MEAS_STD.items()},
                             initial="ls")
    ls = estimate_ls(base, data, fs, o)
    ekf = estimate_ekf(base, data, fs, ls.theta, o)
    err = np.abs(ekf.theta[fs.index] / truth.theta[fs.index] - 1)
    assert np.all(err < 0.01), err                              # noise-free data: the truth
    assert len(ekf.history) == o.passes and ekf.cov.shape == (4, 4)
    chained = estimate("ekf", base, data, fs, o)                # ls -> ekf, as identify runs it
    assert np.allclose(chained.theta, ekf.theta, rtol=1e-12, atol=0) and np.allclose(chained.cov, ekf.cov)
    assert set(chained.extra) == {"ls"} and chained.history == ekf.history


# -- result --------------------------------------------------------------------------------------

def test_assemble_result_spreads_the_free_block_and_warns_for_the_uninformed(truth, logs):
    data = prepare(logs, "ls", None, truth).data
    fs = FreeSet(("Y_Hv", "N_Hv"), np.array([truth.coefficient_names.index(n) for n in ("Y_Hv", "N_Hv")]),
                 truth.theta.copy(), np.array([10.0, 2.0]), [])
    cov = np.array([[4.0, 1.0], [1.2, 3.9]])                    # not quite symmetric: averaged
    est = Estimate(truth.theta * 1.01, cov, [], {"ls": {"rank": 2}}, [])
    res = assemble_result("ls", truth, data, fs, est, opts(), ["w0"], {"noise": 1})
    i, j = fs.index
    assert res.std[i] == 2.0 and math.isclose(res.std[j], math.sqrt(3.9))
    assert res.cov[i, j] == res.cov[j, i] == 1.1 and np.count_nonzero(res.cov) == 4
    assert res.prior_std[i] == 10.0 and np.count_nonzero(res.prior_std) == 2
    # N_Hv's std 1.97 is above 0.9 of its prior 2.0: not informed; Y_Hv's 2 of 10 is
    assert res.warnings[0] == "w0" and len(res.warnings) == 2 and res.warnings[1].startswith("N_Hv: not informed")
    assert res.extra == {"noise": 1} and res.free == fs.names and res.model.name == f"{truth.name}-ls"
    assert np.array_equal(res.model.theta, est.theta) and [t["samples"] for t in res.trials] == [len(d) for d in data]


# -- analysis ------------------------------------------------------------------------------------

def test_analysis_stage_alone_and_when_it_fails(truth, logs):
    base, o, data, fs = _job(truth, logs, LATERAL)
    est = estimate_ls(base, data, fs, o)
    res = assemble_result("ls", base, data, fs, est, o, [], {})
    a, notes = analysis_stage(res, logs, fs, o)
    assert notes == [] and a["names"] == LATERAL and set(a["status"].values()) <= {"identified", "combination",
                                                                                    "not identified"}
    # its design probability, over the coefficients the Fisher analysis identifies (the method may lower some)
    assert 0.0 < a["design"]["probability"] <= 1.0
    assert set(a["design"]["identified"]) >= {n for n, s in a["status"].items() if s == "identified"}
    a, notes = analysis_stage(res, [], fs, o)                   # no trials: the analysis fails, the estimate stands
    assert a is None and notes == ["identifiability analysis failed: IdentifiabilityError: no trials given"]


# -- identify = the sequence of the stages -------------------------------------------------------

def test_identify_is_the_sequence_of_its_stages(truth, noisy):
    free = LATERAL + ["X_Hu"]
    base = perturbed(truth, free)
    options = {"free": free, "noise": "estimate"}
    res = identify(noisy, "ls", options, base_model=base)
    job = prepare(noisy, "ls", options, base)
    noise = noise_stage(job.data, job.opts)
    clean = outlier_stage(job.data, job.logs, noise.opts)
    fs = free_set(base, noise.opts, clean.data)
    est = estimate("ls", base, clean.data, fs, noise.opts)
    by_hand = assemble_result("ls", base, clean.data, fs, est, noise.opts,
                              noise.warnings + clean.warnings + fs.warnings + trial_warnings(clean.data)
                              + est.warnings, {**noise.extra, **clean.extra, **est.extra})
    ident_, notes = analysis_stage(by_hand, clean.logs, fs, noise.opts)
    assert np.array_equal(res.theta, by_hand.theta) and np.array_equal(res.cov, by_hand.cov)
    assert res.warnings == by_hand.warnings + notes and res.options == by_hand.options
    assert res.identifiability["posterior_std"] == ident_["posterior_std"]
    assert list(res.extra) == ["noise", "ls"]
