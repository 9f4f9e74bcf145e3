"""The compiled EKF step (ident.ekf_kernel) against the numpy path, and the fused model code
(ident.ekf forces / linearisation / RK4 generated from sim.mmg.source_pieces) against the
model's own functions."""
from __future__ import annotations

import math

import numpy as np
import pytest

from ident import ekf_kernel
from ident.data import prepare_trial
from ident.ekf import AugmentedEKF, FilterSettings, make_forces, make_linearise, make_param_deriv, rk4
from ident.errors import IdentificationError
from ident.trials import reference_model, turning_trial, zigzag_trial
from sim.modelfile import default_model
from sim.noise import NoiseModel
from sim.wind import WindScenario

needs_numba = pytest.mark.skipif(not ekf_kernel.AVAILABLE, reason="numba not installed")
WIND = WindScenario(speed_mps=10.0, from_deg=45.0)


@pytest.fixture(scope="module")
def truth():
    return reference_model()


def _rel(a, b):
    return float(np.max(np.abs(a - b)) / max(1e-300, np.max(np.abs(b))))


def _run(model, trial, free, kernel, relinearise=False, **kw):
    base = model.theta.copy()
    base[free] *= 1.2
    scale = 0.5 * np.abs(base[free])
    ekf = AugmentedEKF(model, free, base, scale, FilterSettings(kernel=kernel, **kw))
    if relinearise:      # the model at coefficients 10 % off the truth the other way (ident.api's later passes)
        lin = model.theta.copy()
        lin[free] *= 0.9
        ekf.linearise_at(lin)
    run = ekf.run_trial(trial, smoother=kw.pop("_smooth", False))
    return ekf, run


CASES = {
    # positions measured (8 states of the dynamic block: nd = 6), all coefficients free
    "positions, all free": dict(log="turn", channels=None, free="all", kw={}),
    # u v r psi only (nd = 4, contiguous selection)
    "u v r psi": dict(log="zz", channels=("x", "y"), free="all", kw={}),
    # no velocities: r, psi, x, y, a selection C that is not the first m states; a subset free
    "no u v, subset free": dict(log="zz", channels=("u", "v"), free="subset", kw={}),
    # two sub-steps per sample (composition of [F | G]), random-walk coefficients
    "sub-steps, theta_q": dict(log="zz", channels=("x", "y"), free="all", kw={"max_substep": 0.05, "theta_q": 1e-4}),
    # the model at fixed coefficients, the prediction linear in z (between_passes "relinearise"):
    # one sub-step (the fused compiled prediction) and two
    "relinearised": dict(log="turn", channels=None, free="all", kw={"relinearise": True}),
    "relinearised, sub-steps": dict(log="zz", channels=("x", "y"), free="subset",
                                    kw={"relinearise": True, "max_substep": 0.05}),
}


@needs_numba
@pytest.mark.parametrize("case", list(CASES))
def test_compiled_step_agrees_with_numpy(truth, case):
    c = CASES[case]
    log = (turning_trial(truth, 25.0, wind=WIND, duration_s=120.0) if c["log"] == "turn"
           else zigzag_trial(truth, 15.0, duration_s=90.0))
    log = NoiseModel(seed=3).apply(log)
    if c["channels"]:
        log = log.copy(**{ch: None for ch in c["channels"]})
    trial = prepare_trial(log, 0)
    names = truth.coefficient_names
    free = (list(range(len(names))) if c["free"] == "all"
            else [names.index(n) for n in ("Y_Hv", "N_Hv", "N_Hr", "C_R4", "X_Hu", "Y_Av")])
    a, ra = _run(truth, trial, free, "numpy", **c["kw"])
    b, rb = _run(truth, trial, free, "numba", **c["kw"])
    assert b.compiled and not a.compiled
    assert _rel(b.z, a.z) < 1e-9
    assert _rel(b.Pzz, a.Pzz) < 1e-9
    assert _rel(rb.states, ra.states) < 1e-10
    np.testing.assert_allclose(rb.nis, ra.nis, rtol=1e-8, atol=1e-10)
    assert np.array_equal(b.Pzz, b.Pzz.T)


@needs_numba
def test_compiled_smoother_agrees(truth):
    log = NoiseModel(seed=4).apply(zigzag_trial(truth, 15.0, duration_s=60.0)).copy(x=None, y=None)
    trial = prepare_trial(log, 0)
    free = list(range(len(truth.theta)))
    out = []
    for kernel in ("numpy", "numba"):
        base = truth.theta * 1.2
        ekf = AugmentedEKF(truth, free, base, 0.5 * np.abs(base), FilterSettings(kernel=kernel))
        out.append(ekf.run_trial(trial, smoother=True))
    assert _rel(out[1].smoothed, out[0].smoothed) < 1e-10
    assert _rel(out[1].smoothed_std, out[0].smoothed_std) < 1e-8


@needs_numba
def test_kernel_rejects_mismatched_work_arrays():
    n, nd, m = 10, 4, 4
    P = np.eye(n)
    with pytest.raises(ValueError, match="shapes"):
        ekf_kernel.update(P, np.zeros(6), np.zeros(m), 3, np.arange(m), np.ones(m),
                          np.empty((n, m)), np.empty((m, m)), np.empty((n, m)),   # K^T given as (n, m)
                          np.empty((m, n)), np.empty(n), np.zeros(n - nd), np.zeros(6), np.zeros(6),
                          np.ones(n - nd), np.arange(n - nd), np.zeros(m), np.zeros(m, dtype=np.int64))
    with pytest.raises(ValueError, match="shapes"):
        ekf_kernel.predict(P, np.zeros((nd, n)), np.zeros((nd, n - 1)), np.zeros(nd), 0.0)


def test_kernel_choice(truth, monkeypatch):
    free = [0, 1]
    th = truth.theta
    assert AugmentedEKF(truth, free, th, np.ones(2), FilterSettings(kernel="numpy")).compiled is False
    assert AugmentedEKF(truth, free, th, np.ones(2), FilterSettings(kernel="auto")).compiled is ekf_kernel.AVAILABLE
    # dense covariance always runs numpy
    assert AugmentedEKF(truth, free, th, np.ones(2), FilterSettings(covariance="dense")).compiled is False
    with pytest.raises(ValueError, match="kernel"):
        AugmentedEKF(truth, free, th, np.ones(2), FilterSettings(kernel="fortran"))
    monkeypatch.setattr(ekf_kernel, "AVAILABLE", False)
    assert AugmentedEKF(truth, free, th, np.ones(2), FilterSettings(kernel="auto")).compiled is False
    with pytest.raises(IdentificationError, match="numba"):
        AugmentedEKF(truth, free, th, np.ones(2), FilterSettings(kernel="numba"))


@pytest.mark.parametrize("which", ["seed structure", "default model (hump variant)"])
def test_fused_model_code_matches_the_model(truth, which):
    """The fused forces, derivative, linearisation and RK4 step (generated from
    sim.mmg.source_pieces) give the model's own forces and derivative, at coefficients other
    than the model's (they take them as an argument)."""
    model = truth if which == "seed structure" else default_model()
    rng = np.random.default_rng(7)
    fth, fp = make_forces(model), make_param_deriv(model)
    lin4, lin6 = make_linearise(model, 4), make_linearise(model, 6)
    Mx, My, Jz = model.mass_matrix_diag()
    for _ in range(25):
        th = model.theta * rng.uniform(0.5, 1.5, model.theta.size)
        other = model.with_coefficients(th)
        u, v, r, psi = rng.uniform(-2, 20), rng.uniform(-3, 3), rng.uniform(-0.1, 0.1), rng.uniform(-4, 4)
        c = (rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 1.0), rng.uniform(-0.3, 1.0), rng.uniform(-1, 1))
        w = (rng.uniform(0, 15), rng.uniform(-math.pi, math.pi))
        x = (0.0, 0.0, psi, u, v, r)
        np.testing.assert_allclose(fth(psi, u, v, r, c, w, th.tolist()), other.forces(x, c, w),
                                   rtol=1e-11, atol=1e-6)
        d = other.deriv(x, c, w)                      # (x', y', psi', u', v', r')
        want = (d[3], d[4], d[5], d[2], d[0], d[1])
        np.testing.assert_allclose(fp(u, v, r, psi, c, w, th.tolist()), want, rtol=1e-11, atol=1e-12)
        f4, A4, phi = lin4(u, v, r, psi, c, w, th.tolist())
        f6, A6, _ = lin6(u, v, r, psi, c, w, th.tolist())
        np.testing.assert_allclose(f4, want, rtol=1e-11, atol=1e-12)
        np.testing.assert_allclose(np.array(A6).reshape(6, 6)[:4, :4], np.array(A4).reshape(4, 4), rtol=1e-12)
        np.testing.assert_allclose(phi, other.regressor(x, c, w)[0], rtol=1e-12, atol=1e-12)
        # one RK4 step of the generated step function equals ident.ekf.rk4 with the derivative
        s = [u, v, r, psi, 1.0, 2.0]
        step = AugmentedEKF(model, [0], th, np.ones(1))._step
        np.testing.assert_allclose(step(s, c, c, c, w, w, w, th.tolist(), 0.1, f6),
                                   rk4(fp, s, c, c, c, w, w, w, th.tolist(), 0.1, f6), rtol=1e-12, atol=1e-12)
