"""identify(): least squares, output error, progress, cancellation, bad input, result files."""
from __future__ import annotations

import json
import threading

import numpy as np
import pytest

from sim.manoeuvres import straight_run, turning_circle, zigzag
from sim.modelfile import model_from_dict
from sim.triallog import TrialLog
from sim.wind import WindScenario
from ident import Cancelled, IdentificationError, identify
from ident import lsq, output_error
from ident.data import prepare_trial
from ident.ekf import DEFAULT_MEAS_STD

LINEAR = ["Y_Hv", "N_Hv", "N_Hr", "C_R4", "X_Hu"]
TIGHT = {c: 1e-3 * s for c, s in DEFAULT_MEAS_STD.items()}
FAST = {"identifiability": False}


@pytest.fixture(scope="module")
def truth():
    # fixed seed-structure coefficients (ident.trials), not sim's regenerated default file
    from ident.trials import reference_model
    return reference_model()


@pytest.fixture(scope="module")
def trajs(truth):
    return [zigzag(truth, a, duration_s=70.0) for a in (5, 15, 25)]


@pytest.fixture(scope="module")
def logs(trajs):
    return [TrialLog.from_trajectory(t, meta={"name": f"zz{k}"}) for k, t in enumerate(trajs)]


def perturbed(model, names, factor=1.2):
    th = model.theta.copy()
    for n in names:
        th[model.coefficient_names.index(n)] *= factor
    return model.with_coefficients(th)


def rel_err(res, truth, names):
    idx = [truth.coefficient_names.index(n) for n in names]
    return np.abs(res[idx] / truth.theta[idx] - 1)


# -- least squares ---------------------------------------------------------------------------

def test_ls_exact_with_exact_accelerations(truth, trajs):
    """Noise-free states with the model's own accelerations: the equation error is zero at
    the truth, so least squares (no prior) returns it, for every hydrodynamic and rudder term
    (aerodynamic terms fixed: in calm water they are their hydrodynamic twins)."""
    turn = turning_circle(truth, 20.0, duration_s=80.0, wind=WindScenario(8.0, 60.0))
    names = truth.coefficient_names
    free = [i for i, n in enumerate(names) if (n.startswith(("X_H", "Y_H", "N_H", "C_R"))
                                               and truth.theta[i] != 0)]
    start = perturbed(truth, [names[i] for i in free], 1.3)
    blocks = []
    for tr in [*trajs, turn]:
        S, C, W = tr.x.T, tr.u.T, tr.wind.T
        acc = truth.deriv_batch(S, C, W)[3:6]
        blocks.append((S, C, W, acc))
    r = lsq.fit_arrays(start, blocks, free)
    np.testing.assert_allclose(r.theta[free], truth.theta[free], rtol=1e-6)
    assert r.cov.shape == (len(free), len(free)) and np.isfinite(r.cond) and r.cond > 1


def test_ls_from_logs_recovers_linear_terms(truth, logs):
    base = perturbed(truth, LINEAR)
    res = identify(logs, "ls", {"free": LINEAR, **FAST}, base_model=base)
    assert np.all(rel_err(res.theta, truth, LINEAR) < 0.03), rel_err(res.theta, truth, LINEAR)
    assert res.extra["ls"]["cond"] > 1 and np.all(res.std[[truth.coefficient_names.index(n) for n in LINEAR]] > 0)


def test_ls_reports_confounded_pair(truth, logs):
    """X_Au and X_Hu multiply the same u in calm water: rank deficient, flagged, prior split kept."""
    res = identify(logs, "ls", {"free": ["X_Au", "X_Hu"], **FAST}, base_model=perturbed(truth, ["X_Au", "X_Hu"]))
    assert any("rank" in w for w in res.warnings), res.warnings


# -- output error ----------------------------------------------------------------------------

def test_output_error_improves_on_perturbed_start(truth, logs):
    names = ["Y_Hv", "N_Hr", "C_R4"]
    base = perturbed(truth, names, 1.0)
    data = [prepare_trial(lg, k) for k, lg in enumerate(logs)]
    free = [truth.coefficient_names.index(n) for n in names]
    start = truth.theta.copy()
    start[free] *= 1.15
    theta, cov, info = output_error.fit(base, data, free, start, truth.theta[free] * 1.15,
                                        0.5 * np.abs(truth.theta[free]), TIGHT, max_nfev=20)
    e0, e1 = rel_err(start, truth, names), rel_err(theta, truth, names)
    assert np.all(e1 < 0.1 * e0), (e0, e1)
    assert info["cost"] < 1e-3 * info["cost_start"]
    assert cov.shape == (3, 3) and np.all(np.diag(cov) > 0)


def test_output_error_misfit_scales_the_data_not_the_prior(truth, logs):
    """Told a noise std 4x too small, output error's s2 is about 16 and its covariance scales what
    the data say by it: an informed coefficient's std is what it is with the right noise std, and
    one the data do not inform (N_Hvvr in calm zig-zags) keeps its prior std, not 4x it."""
    from sim.noise import NoiseModel
    names = ["Y_Hv", "N_Hr", "C_R4", "N_Hvvr"]
    noisy = [prepare_trial(NoiseModel(seed=k).apply(lg), k) for k, lg in enumerate(logs)]
    free = [truth.coefficient_names.index(n) for n in names]
    prior = 0.2 * np.abs(truth.theta[free])
    out = {}
    for label, f in (("right", 1.0), ("told 4x too small", 0.25)):
        meas = {c: f * v for c, v in DEFAULT_MEAS_STD.items()}
        _, cov, info = output_error.fit(truth, noisy, free, truth.theta.copy(), truth.theta[free], prior, meas,
                                        max_nfev=10)
        out[label] = (np.sqrt(np.diag(cov)), info["s2"])
    (std_r, s2_r), (std_t, s2_t) = out["right"], out["told 4x too small"]
    assert 0.8 < s2_r < 1.25 and 12.0 < s2_t < 20.0, (s2_r, s2_t)
    np.testing.assert_allclose(std_t[:3], std_r[:3], rtol=0.1)           # informed: the same std
    k = names.index("N_Hvvr")
    assert 0.95 < std_r[k] / prior[k] <= 1.0 + 1e-9 and 0.95 < std_t[k] / prior[k] <= 1.0 + 1e-9


def test_oe_method_through_identify(truth, logs):
    base = perturbed(truth, LINEAR[:3])
    res = identify(logs[1:], "oe", {"free": LINEAR[:3], "meas_std": TIGHT, "oe_max_nfev": 10, **FAST},
                   base_model=base)
    assert res.method == "oe" and "oe" in res.extra and res.history      # EKF start, then OE
    assert np.all(rel_err(res.theta, truth, LINEAR[:3]) < 0.01)


# -- progress, cancellation ------------------------------------------------------------------

@pytest.mark.parametrize("method", ["ekf", "ls"])
def test_progress_is_monotone_and_reaches_one(truth, logs, method):
    seen = []
    identify(logs, method, {"free": LINEAR, **FAST}, progress=lambda f, m: seen.append((f, m)),
             base_model=truth)
    fr = [f for f, _ in seen]
    assert fr[-1] == 1.0 and all(b >= a for a, b in zip(fr, fr[1:]))
    assert all(0.0 <= f <= 1.0 and isinstance(m, str) for f, m in seen)
    if method == "ekf":
        gaps = np.diff(fr)
        assert len(fr) > 100 and gaps.max() <= 0.011          # at least every 1 % of the work


def test_cancel_stops_a_running_identification(truth, logs):
    ev = threading.Event()
    seen = []

    def progress(f, m):
        seen.append(f)
        if f > 0.2:
            ev.set()

    with pytest.raises(Cancelled):
        identify(logs, "ekf", {"free": LINEAR, "passes": 3, **FAST}, progress=progress, cancel=ev,
                 base_model=truth)
    assert 0.2 < max(seen) < 0.3


def test_cancel_before_start(truth, logs):
    ev = threading.Event()
    ev.set()
    with pytest.raises(Cancelled):
        identify(logs, "ls", {"free": LINEAR, **FAST}, cancel=ev, base_model=truth)


# -- bad input -------------------------------------------------------------------------------

def test_too_short_log(truth, logs):
    short = logs[0].copy(t=logs[0].t[:15], **{k: getattr(logs[0], k)[:15] for k in
                         ("psi", "rudder", "pitch_p", "pitch_s", "x", "y", "u", "v", "r", "bow",
                          "wind_speed", "wind_from")})
    with pytest.raises(IdentificationError, match=r"too short: 15 samples.*minimum is 20 samples"):
        identify([short], "ekf", FAST, base_model=truth)


def test_no_excitation_alone_is_an_error_and_with_others_a_warning(truth, logs):
    run = TrialLog.from_trajectory(straight_run(truth, speed_kn=30.0, pitch=0.6, duration_s=40.0),
                                   meta={"name": "straight"})
    with pytest.raises(IdentificationError, match="no trial has excitation"):
        identify([run], "ekf", {"free": LINEAR, **FAST}, base_model=truth)
    res = identify([run, logs[1]], "ls", {"free": LINEAR, **FAST}, base_model=truth)
    assert any("straight" in w and "no excitation" in w for w in res.warnings), res.warnings


def test_constant_channel_is_a_warning(truth, logs):
    lg = logs[1].copy()
    lg.v = np.full_like(lg.v, 0.3)
    res = identify([lg, logs[2]], "ls", {"free": LINEAR, **FAST}, base_model=truth)
    assert any("'v' is constant" in w for w in res.warnings), res.warnings


def test_nan_control_is_a_clear_error(truth, logs):
    lg = logs[1].copy()
    lg.rudder[123] = np.nan
    with pytest.raises(IdentificationError) as ei:
        identify([lg], "ekf", {"free": LINEAR, **FAST}, base_model=truth)
    assert "'rudder'" in str(ei.value) and "12.30 s" in str(ei.value)


def test_missing_velocities_uses_positions(truth, logs):
    lg = logs[1].copy(u=None, v=None)
    assert "u" not in lg.channels and "x" in lg.channels
    res = identify([lg], "ekf", {"free": ["N_Hr", "C_R4"], "meas_std": TIGHT, **FAST},
                   base_model=perturbed(truth, ["N_Hr", "C_R4"]))
    assert np.all(rel_err(res.theta, truth, ["N_Hr", "C_R4"]) < 0.02)


def test_mixed_sample_rates(truth, logs):
    slow = logs[2]
    k = np.arange(0, len(slow.t), 2)                      # 5 Hz
    slow5 = slow.copy(t=slow.t[k], **{n: getattr(slow, n)[k] for n in
                      ("psi", "rudder", "pitch_p", "pitch_s", "x", "y", "u", "v", "r", "bow",
                       "wind_speed", "wind_from")})
    res = identify([logs[1], slow5], "ekf", {"free": LINEAR, "meas_std": TIGHT, **FAST},
                   base_model=perturbed(truth, LINEAR))
    assert np.all(rel_err(res.theta, truth, LINEAR) < 0.02)
    assert [t["samples"] for t in res.trials] == [len(logs[1].t), len(k)]


@pytest.mark.parametrize("opts, match", [
    ({"passes": 0}, "passes"), ({"hold": "cubic"}, "hold"), ({"bogus": 1}, "unknown option"),
    ({"free": ["Y_Hv", "Nope"]}, "unknown coefficient"), ({"meas_std": {"q": 1.0}}, "unknown channel"),
    ({"free": []}, "no free coefficients"), ({"free": ["N_Hbeta"]}, "prior_std"),
])
def test_bad_options(truth, logs, opts, match):
    base = truth.with_coefficients(np.where(np.array(truth.coefficient_names) == "N_Hbeta", 0.0, truth.theta))
    with pytest.raises(IdentificationError, match=match):
        identify(logs[:1], "ekf", {**opts, **FAST}, base_model=base)


def test_bad_method_and_trials(truth, logs):
    with pytest.raises(IdentificationError, match="unknown method"):
        identify(logs, "magic", FAST, base_model=truth)
    with pytest.raises(IdentificationError, match="no trials"):
        identify([], "ekf", FAST, base_model=truth)
    with pytest.raises(IdentificationError, match="expected a TrialLog"):
        identify(["not a log"], "ekf", FAST, base_model=truth)


# -- the result ------------------------------------------------------------------------------

def test_result_is_json_and_a_model_file_sim_loads(truth, logs):
    res = identify(logs, "ekf", {"free": LINEAR, **FAST}, base_model=perturbed(truth, LINEAR))
    d = json.loads(json.dumps(res.to_dict()))
    assert d["method"] == "ekf" and d["free"] == LINEAR and len(d["theta"]) == len(truth.theta)
    mf = json.loads(json.dumps(res.to_model_file(name="ident-test")))
    assert mf["provenance"]["method"] == "ekf"
    assert [t["hash"] for t in mf["provenance"]["trials"]] == [t["hash"] for t in res.trials]
    m = model_from_dict(mf)
    np.testing.assert_allclose(m.theta, res.theta)
    traj = zigzag(m, 10, duration_s=30.0)
    assert np.all(np.isfinite(traj.x))
    assert res.std[truth.coefficient_names.index("X_Au")] == 0.0          # not freed
    assert np.all(res.interval95()[:, 0] <= res.theta)


def test_identifiability_is_attached_when_available(truth, logs):
    pytest.importorskip("ident.identifiability")
    res = identify(logs[1:], "ls", {"free": LINEAR}, base_model=truth)
    assert res.identifiability is not None and "names" in res.identifiability


def test_segments_for_multiple_shooting(logs):
    tr = prepare_trial(logs[0], 0)                    # 70 s
    parts = output_error.segments(tr, 30.0)
    assert len(parts) == 2                            # 0-30 s and 30-70 s (a 10 s tail joins)
    assert sum(len(p) for p in parts) == len(tr)
    np.testing.assert_array_equal(np.concatenate([p.t for p in parts]), tr.t)
    assert output_error.segments(tr, 60.0) == [tr]


def test_cancel_during_output_error(truth, logs):
    ev = threading.Event()
    seen = []

    def progress(f, m):
        seen.append((f, m))
        if m.startswith("output error"):
            ev.set()

    with pytest.raises(Cancelled):
        identify(logs, "oe", {"free": ["N_Hr", "C_R4"], "oe_start": "ls", **FAST}, progress=progress,
                 cancel=ev, base_model=truth)
    assert any(m.startswith("output error") for _, m in seen)
    fr = [f for f, _ in seen]
    assert all(b >= a for a, b in zip(fr, fr[1:]))


def test_options_and_filter_settings_are_one_definition():
    """The filter's options are declared once (ident.options.FilterSettings): identify's options,
    a stream's and the service's job options are subclasses with those very fields, and the
    filter takes any of them (its own fields, meas_std and state_q completed with the defaults)."""
    import ident.api
    import ident.ekf
    from app.identification.jobs import JobOptions
    from ident.options import (DEFAULT_MEAS_STD, DEFAULT_STATE_Q, FilterSettings, IdentifyOptions, PriorOptions,
                               StreamOptions)
    assert ident.ekf.FilterSettings is FilterSettings and ident.api.IdentifyOptions is IdentifyOptions
    for cls in (IdentifyOptions, StreamOptions, JobOptions):
        assert issubclass(cls, FilterSettings) and issubclass(cls, PriorOptions)
        for n, f in FilterSettings.model_fields.items():
            assert cls.model_fields[n].annotation == f.annotation and cls.model_fields[n].default == f.default, n
    assert set(StreamOptions.model_fields) == set(FilterSettings.model_fields) | set(PriorOptions.model_fields)
    built = IdentifyOptions(control_delay_s=0.01, kernel="numpy", theta_q=1e-3,
                            meas_std={"u": 0.2}).filter_settings()
    assert type(built) is FilterSettings
    assert (built.control_delay_s, built.kernel, built.theta_q) == (0.01, "numpy", 1e-3)
    assert built.meas_std == {**DEFAULT_MEAS_STD, "u": 0.2} and built.state_q == DEFAULT_STATE_Q
    assert FilterSettings().noise_std == DEFAULT_MEAS_STD     # channels left out: the defaults
    with pytest.raises(ValueError, match="hold"):
        FilterSettings(hold="cubic")
    from sim.modelfile import default_model
    m = default_model()
    ekf = ident.ekf.AugmentedEKF(m, [0], m.theta, [1.0], IdentifyOptions(max_substep=0.05, passes=2))
    assert type(ekf.settings) is FilterSettings and ekf.settings.max_substep == 0.05
