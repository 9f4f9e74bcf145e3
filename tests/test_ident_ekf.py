"""The augmented EKF: Jacobians, recovery on noise-free data, block vs dense, divergence,
heading wrap, smoother."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim.manoeuvres import zigzag
from sim.noise import NoiseModel
from sim.triallog import TrialLog
from sim.units import DEG
from ident import IdentificationError, identify
from ident.data import TrialData, prepare_trial
from ident import ekf_kernel
from ident.ekf import DEFAULT_MEAS_STD, AugmentedEKF, FilterSettings, make_param_deriv, wrap

SUBSET = ["Y_Hv", "N_Hv", "N_Hr", "C_R4", "X_Hu"]
TIGHT = {c: 1e-3 * s for c, s in DEFAULT_MEAS_STD.items()}   # noise-free data: trust it


@pytest.fixture(scope="module")
def truth():
    # the seed-structure envelope fit (what sim's default file held before ident.make_default
    # regenerated it with the hump variant)
    from sim.fit_default import fit
    from sim.physics import PhysicsModel
    return fit(PhysicsModel())[0]


@pytest.fixture(scope="module")
def logs(truth):
    return [TrialLog.from_trajectory(zigzag(truth, a, duration_s=80.0), meta={"name": f"zz{a}"})
            for a in (5, 15, 25)]


def perturbed(model, names, factor=1.2):
    th = model.theta.copy()
    for n in names:
        th[model.coefficient_names.index(n)] *= factor
    return model.with_coefficients(th)


def test_wrap_is_half_open():
    assert wrap(math.pi) == pytest.approx(math.pi)
    assert wrap(-math.pi) == pytest.approx(math.pi)
    assert wrap(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap(2 * DEG - 2 * math.pi) == pytest.approx(2 * DEG)


@pytest.mark.parametrize("nd", [4, 6])
def test_jacobian_matches_finite_differences(truth, nd):
    """A = d f / d s and B = d f / d z from regressor_grad against central differences of
    the propagated derivative, at a state with drift, yaw, wind and every control moving."""
    free = list(range(len(truth.theta)))
    scale = np.where(truth.theta != 0, 0.3 * np.abs(truth.theta), 1.0)
    ekf = AugmentedEKF(truth, free, truth.theta, scale)
    ekf.z = np.random.default_rng(1).normal(0, 0.2, len(free))
    fp = make_param_deriv(truth)
    s = [14.0, -1.3, 0.04, 0.6, 120.0, -40.0][:nd]
    c, w = (0.21, 0.8, 0.55, 0.3), (9.0, 2.1)
    f, A, B = ekf.jacobian(s, c, w, nd)
    th = ekf.theta

    def F(state, z):
        t = ekf.theta0.copy()
        t[ekf.free] += ekf.scale * z
        st = list(state) + [0.0] * (6 - nd)
        return np.array(fp(st[0], st[1], st[2], st[3], c, w, t.tolist())[:nd])

    np.testing.assert_allclose(f, F(s, ekf.z), rtol=1e-12, atol=1e-14)
    for j in range(nd):
        e = 1e-6 * max(1.0, abs(s[j]))
        sp, sm = list(s), list(s)
        sp[j] += e
        sm[j] -= e
        col = (F(sp, ekf.z) - F(sm, ekf.z)) / (2 * e)
        np.testing.assert_allclose(A[:, j], col, rtol=1e-5, atol=1e-9, err_msg=f"d f / d s[{j}]")
    for j in range(len(free)):
        zp, zm = ekf.z.copy(), ekf.z.copy()
        zp[j] += 1e-4
        zm[j] -= 1e-4
        col = (F(s, zp) - F(s, zm)) / 2e-4
        np.testing.assert_allclose(B[:, j], col, rtol=1e-6, atol=1e-12, err_msg=f"d f / d z[{j}]")
    assert np.allclose(th, ekf.theta)


def test_ekf_recovers_perturbed_subset(truth, logs):
    base = perturbed(truth, SUBSET)
    res = identify(logs, "ekf", {"free": SUBSET, "meas_std": TIGHT, "identifiability": False},
                   base_model=base)
    for n in SUBSET:
        i = truth.coefficient_names.index(n)
        assert abs(res.theta[i] / truth.theta[i] - 1) < 0.01, (n, res.theta[i] / truth.theta[i])
        assert abs(base.theta[i] / truth.theta[i] - 1) > 0.19          # it did move
    fixed = [i for i, n in enumerate(truth.coefficient_names) if n not in SUBSET]
    np.testing.assert_array_equal(res.theta[fixed], base.theta[fixed])
    assert res.history and all(np.isfinite(t["nis_mean"]) for h in res.history for t in h["trials"])
    assert {h["stage"] for h in res.history} == {"joint"}        # all linear: nothing to stage


def test_staged_ekf_linear_first_then_nonlinear(truth, logs):
    free = SUBSET + ["Y_Hvv", "N_Hvrr"]
    base = perturbed(truth, free)
    # between_passes "reinflate": the stage-1 posterior (linear terms from the mildest trial with the
    # nonlinear ones still 20 % off, so biased, and tight on noise-free data) is the prior of stage 2;
    # "relinearise" keeps that prior on every pass and ends with Y_Hvv +1.7 %, "reinflate" re-centres it
    # on each pass's estimate and forgets the bias
    res = identify(logs, "ekf", {"free": free, "meas_std": TIGHT, "identifiability": False, "staged": True,
                                 "between_passes": "reinflate"}, base_model=base)
    stages = [(h["stage"], sorted(h["theta"])) for h in res.history]
    assert stages[0] == ("linear", sorted(SUBSET))
    assert stages[-1] == ("all", sorted(free))
    assert [t["name"] for t in res.history[0]["trials"]] == ["0:zz5"]     # the mildest trial
    for n in free:
        i = truth.coefficient_names.index(n)
        assert abs(res.theta[i] / truth.theta[i] - 1) < 0.01, (n, res.theta[i] / truth.theta[i])


def test_block_and_dense_covariance_prediction_agree(truth, logs):
    tr = prepare_trial(logs[1], 1)
    free = [truth.coefficient_names.index(n) for n in SUBSET]
    base = perturbed(truth, SUBSET)
    out = []
    for mode in ("block", "dense"):
        ekf = AugmentedEKF(truth, free, base.theta, 0.5 * np.abs(base.theta[free]),
                           FilterSettings(covariance=mode, theta_q=1e-4))
        ekf.run_trial(tr)
        out.append((ekf.z.copy(), ekf.Pzz.copy()))
    np.testing.assert_allclose(out[0][0], out[1][0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(out[0][1], out[1][1], rtol=1e-9, atol=1e-15)


def test_covariance_stays_symmetric_positive_definite(truth, logs):
    tr = prepare_trial(logs[2], 2)
    free = [i for i, v in enumerate(truth.theta) if v != 0]
    ekf = AugmentedEKF(truth, free, truth.theta, 0.5 * np.abs(truth.theta[free]))
    ekf.run_trial(tr)
    assert np.array_equal(ekf.Pzz, ekf.Pzz.T)
    assert np.all(np.linalg.eigvalsh(ekf.Pzz) > 0)
    assert np.all(np.diag(ekf.Pzz) <= 1.0 + 1e-9)        # data only shrinks the prior


KERNELS = ["numpy"] + (["numba"] if ekf_kernel.AVAILABLE else [])


def _absurd(truth):
    th = truth.theta.copy()
    names = truth.coefficient_names
    th[names.index("N_Hr")] *= -30.0           # absurd: yaw damping turned into a strong yaw drive
    th[names.index("N_Ar")] *= -30.0
    return truth.with_coefficients(th)


@pytest.mark.parametrize("kernel", KERNELS)
def test_divergence_is_detected_with_where_and_why(truth, logs, kernel):
    # nis_factor 10: the absurd model's innovations (mean NIS about 400 for 6 channels) stay
    # above 10 x chi2_0.999(6) = 225; at the default 1000 x which check fires first depends on
    # rounding (P losing definiteness in one kernel, not in the other)
    with pytest.raises(IdentificationError) as ei:
        identify(logs[:1], "ekf", {"free": ["Y_Hv", "C_R4"], "identifiability": False, "staged": False,
                                   "kernel": kernel, "nis_factor": 10.0}, base_model=_absurd(truth))
    e = ei.value
    assert e.trial is not None and e.time_s is not None
    assert any(w in e.reason for w in ("NIS", "physical range", "NaN", "positive definite")), e.reason


@pytest.mark.parametrize("kernel", KERNELS)
def test_absurd_model_is_never_a_silent_result(truth, logs, kernel):
    """Default options: the absurd model either stops with an error or its result says that the
    innovations are far outside their covariance."""
    try:
        res = identify(logs[:1], "ekf", {"free": ["Y_Hv", "C_R4"], "identifiability": False, "staged": False,
                                         "kernel": kernel}, base_model=_absurd(truth))
    except IdentificationError as e:
        assert e.trial is not None and e.time_s is not None
        return
    assert any("mean normalised innovation" in w and "0:zz5" in w for w in res.warnings), res.warnings


def test_matching_model_gives_no_innovation_warning(truth, logs):
    res = identify(logs[:1], "ekf", {"free": ["Y_Hv", "C_R4"], "identifiability": False},
                   base_model=perturbed(truth, ["Y_Hv", "C_R4"]))
    assert not [w for w in res.warnings if "normalised innovation" in w], res.warnings


def test_heading_wrap_through_north(truth):
    """A zig-zag about north logged with headings wrapped to [0, 2 pi): the filter's wrapped
    innovations give the same estimate as the continuous heading."""
    traj = zigzag(truth, 15, duration_s=70.0, heading_deg=358.0)
    log = TrialLog.from_trajectory(traj)
    cont = prepare_trial(log, 0)
    psi = cont.channel("psi")
    assert psi.min() < 2 * math.pi < psi.max()          # it does cross north
    j = cont.channels.index("psi")
    meas = cont.meas.copy()
    meas[:, j] = np.mod(meas[:, j], 2 * math.pi)        # 359 deg -> 1 deg jumps in the data
    wrapped = TrialData(name="wrapped", t=cont.t, channels=cont.channels, meas=meas,
                        controls=cont.controls, wind=cont.wind, meta=cont.meta)
    free = [truth.coefficient_names.index(n) for n in SUBSET]
    base = perturbed(truth, SUBSET)
    runs = []
    for tr in (cont, wrapped):
        ekf = AugmentedEKF(truth, free, base.theta, 0.5 * np.abs(base.theta[free]))
        runs.append((ekf.run_trial(tr), ekf.z.copy()))
    np.testing.assert_allclose(runs[0][1], runs[1][1], rtol=1e-7, atol=1e-10)
    assert runs[1][0].nis.max() < 1e3


def test_smoother_reduces_state_error_on_noisy_data(truth):
    traj = zigzag(truth, 15, duration_s=60.0)
    clean = TrialLog.from_trajectory(traj)
    noisy = NoiseModel(seed=3).apply(clean)
    res = identify([noisy], "ekf", {"free": ["N_Hr", "C_R4"], "smoother": True, "identifiability": False,
                                   "passes": 1}, base_model=truth)
    sm = next(iter(res.extra["smoothed"].values()))
    r_true = clean.r
    err_meas = np.sqrt(np.mean((noisy.r - r_true) ** 2))
    err_smooth = np.sqrt(np.mean((np.array(sm["r"]) - r_true) ** 2))
    assert err_smooth < 0.5 * err_meas
    assert len(sm["r_std"]) == len(r_true)


def test_control_holds_between_samples(logs):
    """linear: on the line between samples, lagged by half the simulator step (meta dt);
    staircase: the simulator's own sub-steps, held; zoh: the sample value."""
    from ident.ekf import _sub_inputs, hold_inputs, substeps, trial_delay
    tr = prepare_trial(logs[1], 1)
    assert tr.meta["dt"] == 0.02 and trial_delay(tr, None) == pytest.approx(0.01)
    assert trial_delay(tr, 0.0) == 0.0
    k = int(np.argmax(np.abs(np.diff(tr.controls[:, 0]))))       # an interval on a rudder ramp
    c0, c1 = tr.controls[k, 0], tr.controls[k + 1, 0]
    cs, cm, ce, *_ = hold_inputs(tr, "linear", 0.01)
    assert cs[k][0] == pytest.approx(c0 - 0.1 * (c1 - c0))
    assert cm[k][0] == pytest.approx(c0 + 0.4 * (c1 - c0))
    assert ce[k][0] == pytest.approx(c0 + 0.9 * (c1 - c0))
    cz = hold_inputs(tr, "zoh")
    assert cz[0][k] == cz[1][k] == cz[2][k] == tuple(tr.controls[k])
    assert set(substeps(tr, "staircase", 0.1)[1:]) == {5} and set(substeps(tr, "linear", 0.1)[1:]) == {1}
    a, b, c, *_ = _sub_inputs(tr.controls[k], tr.controls[k + 1], tr.wind[k], tr.wind[k + 1], 2, 5,
                              "staircase", 0.0, tr.controls[k - 1], 0.1)
    assert a == b == c and a[0] == pytest.approx(c0 + 0.4 * (c1 - c0))     # a full-rate ramp


def test_rate_limited_reconstruction_matches_the_simulator_actuator():
    """Commands switching inside log intervals: the reconstructed positions at every
    simulator step equal sim.integrate.actuate's (ramp starts and stops between samples)."""
    from sim.integrate import DEFAULT_ACTUATORS, actuate
    from ident.ekf import _rate_limited
    dt, n = 0.02, 5
    cmd = [(0.0, 0.5, 0.5, 0.0)] * 7 + [(30 * DEG, 0.5, 0.5, 0.0)] * 200 + [(-10 * DEG, 0.9, 0.2, 0.0)] * 300
    act, seq = (0.0, 0.5, 0.5, 0.0), []
    for c in cmd:
        act = actuate(act, c, dt)
        seq.append(act)
    seq = np.array(seq)
    rates = DEFAULT_ACTUATORS.rates()
    for k in range(1, (len(seq) - 1) // n):
        for i in range(4):
            c0, c1, cp = seq[n * k, i], seq[n * (k + 1), i], seq[n * (k - 1), i]
            for j in range(n):
                got = _rate_limited(c0, c1, cp, rates[i] * dt, j, n)
                assert got == pytest.approx(seq[n * k + j, i], abs=1e-12), (k, i, j)


@pytest.mark.parametrize("hold", ["zoh", "staircase"])
def test_other_holds_run_and_recover(truth, logs, hold):
    base = perturbed(truth, ["N_Hr", "C_R4"])
    res = identify(logs[1:], "ekf", {"free": ["N_Hr", "C_R4"], "hold": hold, "meas_std": TIGHT,
                                     "identifiability": False, "passes": 2}, base_model=base)
    tol = 0.01 if hold == "staircase" else 0.05          # zoh lags the simulator's ramps
    for n in ("N_Hr", "C_R4"):
        i = truth.coefficient_names.index(n)
        assert abs(res.theta[i] / truth.theta[i] - 1) < tol, (hold, n, res.theta[i] / truth.theta[i])


def test_divergence_by_persistent_innovations(truth, logs):
    """NIS far above its chi-square range for nis_steps updates in a row stops the run."""
    base = perturbed(truth, ["N_Hr"], 3.0)
    with pytest.raises(IdentificationError, match="NIS above") as ei:
        identify(logs[1:2], "ekf", {"free": ["C_R4"], "meas_std": TIGHT, "nis_factor": 1.0, "nis_steps": 5,
                                    "identifiability": False}, base_model=base)
    assert ei.value.time_s is not None and ei.value.time_s > 0


def test_nan_inside_the_filter_is_caught(truth, logs):
    """A NaN that gets past the input checks (TrialData built by hand) stops the filter with
    where and why instead of returning NaN estimates."""
    tr = prepare_trial(logs[1], 1)
    ctrl = tr.controls.copy()
    ctrl[200:, 0] = np.nan
    bad = TrialData(name="poisoned", t=tr.t, channels=tr.channels, meas=tr.meas, controls=ctrl,
                    wind=tr.wind, meta=tr.meta)
    free = [truth.coefficient_names.index("C_R4")]
    ekf = AugmentedEKF(truth, free, truth.theta, [1.0])
    with pytest.raises(IdentificationError) as ei:
        ekf.run_trial(bad)
    assert ei.value.trial == "poisoned" and 19.0 < ei.value.time_s < 20.5
    assert "NaN" in ei.value.reason or "positive definite" in ei.value.reason


def test_relinearised_passes_converge_without_counting_the_data_twice(truth, logs):
    """between_passes "relinearise": every pass after the first starts from the stage's prior with
    the model at the previous pass's estimate (Gauss-Newton passes), so more passes leave the
    reported std where it is and move the estimate by a small fraction of it; "carry" counts the
    data once more each pass (its std shrinks about as 1 / sqrt(passes))."""
    free = ["Y_Hv", "N_Hv", "N_Hr", "C_R4"]
    base = perturbed(truth, free)
    noisy = [NoiseModel(seed=20 + k).apply(lg) for k, lg in enumerate(logs[1:])]
    idx = [truth.coefficient_names.index(n) for n in free]
    out = {}
    for mode in ("relinearise", "carry"):
        for passes in (3, 4):
            r = identify(noisy, "ekf", {"free": free, "passes": passes, "between_passes": mode,
                                        "identifiability": False}, base_model=base)
            out[mode, passes] = (r.theta[idx], r.std[idx])
    (th3, sd3), (th4, sd4) = out["relinearise", 3], out["relinearise", 4]
    np.testing.assert_allclose(sd4, sd3, rtol=0.01)
    assert np.all(np.abs(th4 - th3) < 0.05 * sd3)
    assert np.all(np.abs(th3 / truth.theta[idx] - 1) < 5 * sd3 / np.abs(truth.theta[idx]))
    c3, c4 = out["carry", 3][1], out["carry", 4][1]
    assert np.all(c4 < 0.95 * c3)
