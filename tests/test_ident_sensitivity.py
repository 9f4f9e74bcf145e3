"""ident.identifiability's output sensitivities: the forward sensitivity equations (one pass per
trial, the default) against the finite differences of whole re-simulations (the original path),
the compiled path against the numpy one, and ident.compiled's model code against the Python."""
import math

import numpy as np
import pytest

from ident import identifiability as I
from ident.trials import STEADY_WIND, reference_model, turning_trial, zigzag_trial


@pytest.fixture(scope="module")
def model():
    return reference_model()


@pytest.fixture(scope="module")
def logs(model):
    from sim.noise import NoiseModel
    raw = [zigzag_trial(model, 15.0, duration_s=60.0), turning_trial(model, 25.0, wind=STEADY_WIND, duration_s=60.0)]
    return [NoiseModel(seed=k).apply(lg) for k, lg in enumerate(raw)]


def _free(model):
    free = [k for k, v in enumerate(model.theta) if v != 0.0]
    return free, 0.5 * np.abs(model.theta[free])


@pytest.mark.parametrize("stride,max_step", [(1, 0.1), (2, 0.2), (1, 0.04)])
def test_forward_sensitivities_match_finite_differences(model, logs, stride, max_step):
    free, scale = _free(model)
    for lg in logs:
        Sz, xs, S0 = I.sensitivity(model, lg, free, scale, stride=stride, max_step_s=max_step, initial_state=True)
        Fz, fxs, F0 = I.sensitivity(model, lg, free, scale, stride=stride, max_step_s=max_step, initial_state=True,
                                    method="fd")
        assert np.max(np.abs(xs - fxs)) < 1e-9                    # the same re-simulation
        a, b = np.hstack([Sz, S0]), np.hstack([Fz, F0])
        col = np.linalg.norm(a - b, axis=0) / np.linalg.norm(b, axis=0)
        # central differences are second-order accurate: 1e-8 where the model is smooth; a few
        # columns see the kinks of |v| and sgn (first order there, 1e-4 relative at most)
        assert np.median(col) < 1e-7
        assert col.max() < 1e-3
        # the Fisher information (marginal of the initial state) and what it implies
        Ma, Mb = I.marginal_block(Sz, S0), I.marginal_block(Fz, F0)
        Ga, Gb = Ma.T @ Ma, Mb.T @ Mb
        assert np.allclose(Ga, Gb, rtol=1e-3, atol=1e-6 * np.max(np.abs(Gb)))
        pa = np.sqrt(np.diag(np.linalg.inv(Ga + np.eye(len(free)))))
        pb = np.sqrt(np.diag(np.linalg.inv(Gb + np.eye(len(free)))))
        assert np.max(np.abs(pa / pb - 1)) < 1e-4


def test_analysis_by_forward_sensitivities_is_the_old_analysis(model, logs):
    free = [n for n in model.coefficient_names if model.coefficients[n] != 0.0]
    a = I.analyse(model, logs, free, stride=2, max_step_s=0.2)
    b = I.analyse(model, logs, free, stride=2, max_step_s=0.2, sensitivity_method="fd")
    assert a.status == b.status
    assert np.max(np.abs(a.posterior_std / b.posterior_std - 1)) < 1e-4
    assert np.max(np.abs(a.singular_values - b.singular_values)) < 1e-5 * b.singular_values.max()
    for ra, rb in zip(a.residual_levels, b.residual_levels):
        assert ra == pytest.approx(rb, rel=1e-9)


def test_a_wrong_derivative_is_caught(model, logs):
    """The comparison can fail: one Jacobian entry dropped (the Coriolis term of u') changes
    the sensitivities far beyond the tolerance above."""
    free, scale = _free(model)
    lg = logs[0]
    good = I.sensitivity(model, lg, free, scale, stride=2, max_step_s=0.2)[0]
    orig = I.jacobians

    def broken(*a, **k):
        A, B = orig(*a, **k)
        A[:, 3, 5] = 0.0
        return A, B

    try:
        I.jacobians = broken
        bad = I.sensitivity(model, lg, free, scale, stride=2, max_step_s=0.2)[0]
    finally:
        I.jacobians = orig
    assert np.max(np.abs(bad - good)) > 1e-2 * np.max(np.abs(good))


def test_compiled_and_numpy_paths_agree(model, logs, monkeypatch):
    from ident import ekf_kernel
    if not ekf_kernel.AVAILABLE:
        pytest.skip("numba not installed: only the numpy path runs")
    free, scale = _free(model)
    lg = logs[1]
    a = I.forward_sensitivities(model, lg, free, scale)
    monkeypatch.setattr(I, "COMPILED", False)
    b = I.forward_sensitivities(model, lg, free, scale)
    assert np.max(np.abs(a[1] - b[1])) < 1e-9
    assert np.max(np.abs(a[2] - b[2])) <= 1e-9 * np.max(np.abs(b[2]))


def test_compiled_model_code_is_the_python_code(model):
    from ident import compiled
    from ident.ekf import make_linearise, make_rk4_stages, make_rk4_step
    fns = compiled.functions(model)
    if fns is None:
        pytest.skip("numba not installed")
    rng = np.random.default_rng(1)
    th = model.theta * (1 + 0.1 * rng.normal(size=len(model.theta)))
    for _ in range(5):
        s = (rng.uniform(-5, 20), rng.uniform(-3, 3), rng.uniform(-0.1, 0.1), rng.uniform(-3, 3), 10.0, -4.0)
        c = (rng.uniform(-0.5, 0.5), rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1))
        w = (rng.uniform(0, 15), rng.uniform(-math.pi, math.pi))
        for nd in (4, 6):
            a = fns[f"lin{nd}"](*s[:4], c, w, th)
            b = make_linearise(model, nd)(*s[:4], c, w, th.tolist())
            for x, y in zip(a, b):
                assert np.array_equal(np.array(x), np.array(y))
        a = fns["step"](s, c, c, c, w, w, w, th, 0.1, a[0])
        b = make_rk4_step(model)(list(s), c, c, c, w, w, w, th.tolist(), 0.1, b[0])
        assert np.array_equal(np.array(a), np.array(b))
        a = fns["stages"](s, c, c, c, w, th, 0.1)
        b = make_rk4_stages(model)(list(s), c, c, c, w, th.tolist(), 0.1)
        for x, y in zip(a, b):
            assert np.array_equal(np.array(x), np.array(y))


def test_chi_square_table_is_scipys():
    from scipy.stats import chi2

    from ident.ekf import chi2_999
    for d in range(1, 12):
        assert chi2_999(d) == pytest.approx(float(chi2.ppf(0.999, d)), rel=1e-12)


def test_compiled_flight_is_the_simulators(model):
    """ident.compiled.Flight flies sim.manoeuvres' laws (zig-zag, hold, schedule) with the
    simulator's steps: the logs agree to rounding; another law falls back to sim's own loop."""
    from ident.compiled import Flight, functions
    from ident.trials import identification_input_trial
    from sim.integrate import simulate
    if functions(model) is None:
        pytest.skip("numba not installed")
    fm = Flight(model)
    for make in (lambda m: zigzag_trial(m, 15.0, wind=STEADY_WIND, duration_s=80.0),
                 lambda m: turning_trial(m, 25.0, duration_s=60.0),
                 lambda m: identification_input_trial(m, duration_s=60.0)):
        a, b = make(fm), make(model)
        assert a.meta == b.meta
        for ch in ("x", "y", "psi", "u", "v", "r", "rudder", "pitch_p", "pitch_s", "bow", "wind_speed", "wind_from"):
            assert np.max(np.abs(getattr(a, ch) - getattr(b, ch))) < 1e-9, ch
    law = lambda t, x, prev: (0.1, 0.5, 0.5, 0.0)          # noqa: E731 - not a sim.manoeuvres law
    tr = simulate(fm, (0, 0, 0, 15.0, 0, 0), law, 5.0)
    assert np.array_equal(tr.x, simulate(model, (0, 0, 0, 15.0, 0, 0), law, 5.0).x)


def test_progress_follows_the_predicted_stage_costs(model, logs):
    """identify's progress: monotone, ends at 1, and the EKF's passes take the share of the total
    that ident.api.STAGE_COST_S predicts for them."""
    from ident import identify
    from ident.api import STAGE_COST_S
    rec = []
    identify(logs, "ekf", {"passes": 2}, base_model=model, progress=lambda f, m: rec.append((f, m)))
    fr = [f for f, _ in rec]
    assert fr == sorted(fr) and fr[-1] == 1.0
    n = sum(len(lg.t) for lg in logs)
    c = STAGE_COST_S
    total = c["start"] + 2 * n * c["ekf_sample_pass"] + n * c["analysis_sample"]
    before_analysis = max(f for f, m in rec if m.startswith("EKF"))
    assert before_analysis == pytest.approx((c["start"] + 2 * n * c["ekf_sample_pass"]) / total, abs=0.01)
