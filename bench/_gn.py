"""A small MAP output-error Gauss-Newton fit on the identifiability sensitivities (helper B2's
stand-in used by the studies only when ``ident.identify`` is not available; see each study's
output for which estimator produced its figures).

Minimises |R^-1/2 (y_log - y_sim(theta))|^2 + |(theta - theta0)/prior_std|^2 over the free
coefficients, with the whole-trial finite-difference sensitivities of ident.identifiability.
"""
from __future__ import annotations

import math

import numpy as np

from ident.identifiability import DEFAULT_NOISE_STD, STATE_INDEX, measured_channels, sensitivity
from sim.units import wrap_pi


def residuals(model, logs, free_idx, p, noise_std=None, stride=2, max_step_s=0.2):
    noise = dict(DEFAULT_NOISE_STD, **(noise_std or {}))
    J, e = [], []
    for lg in logs:
        S, xs = sensitivity(model, lg, free_idx, p, noise_std, stride=stride, max_step_s=max_step_s)
        J.append(S)
        for ch in measured_channels(lg):
            y = np.asarray(getattr(lg, ch))[::stride]
            d = y - xs[:, STATE_INDEX[ch]]
            if ch == "psi":
                d = wrap_pi(d)
            e.append(d * math.sqrt(stride) / noise[ch])
    return np.concatenate(J), np.concatenate(e)


def fit(model, logs, free=None, prior_std=None, iters=8, noise_std=None, stride=2, max_step_s=0.2,
        verbose=True):
    names = list(model.coefficient_names)
    free = names if free is None else list(free)
    fidx = [names.index(n) for n in free]
    theta0 = model.theta.copy()
    p = 0.2 * np.abs(theta0[fidx]) if prior_std is None else np.asarray(prior_std, float)
    p = np.where(p > 0, p, 1.0)
    z = np.zeros(len(free))
    lam = 1e-3
    cur = model
    J, e = residuals(cur, logs, fidx, p, noise_std, stride, max_step_s)
    cost = e @ e + z @ z
    for it in range(iters):
        A = J.T @ J + np.eye(len(z)) * (1.0 + lam)
        g = J.T @ e - z
        dz = np.linalg.solve(A, g)
        zn = z + dz
        th = theta0.copy()
        th[fidx] += zn * p
        try:
            cand = model.with_coefficients(th)
            Jn, en = residuals(cand, logs, fidx, p, noise_std, stride, max_step_s)
            cn = en @ en + zn @ zn
        except (ValueError, FloatingPointError, OverflowError):
            cn = math.inf
        if verbose:
            print(f"  GN {it}: cost {cost:.6g} -> {cn:.6g} (lambda {lam:.1e})")
        if cn < cost:
            z, cur, J, e, cost = zn, cand, Jn, en, cn
            lam = max(lam / 10, 1e-6)
            if abs(cost - cn) < 1e-9 * cost:
                break
        else:
            lam *= 10
    post = np.linalg.inv(J.T @ J + np.eye(len(z)))
    std = p * np.sqrt(np.diag(post))
    cov = p[:, None] * post * p[None, :]
    return cur, free, std, cov, p


def equation_error_fit(model, logs, prior_std=None, ridge=1.0, smooth_s=0.3):
    """Equation-error least squares on the regressors: forces from the logs' accelerations
    (central differences of u, v, r after a moving average of smooth_s), rows of each equation
    scaled by its force scale, ridge toward model.theta in prior units."""
    Mx, My, Jz = model.mass_matrix_diag()
    rows_phi, rows_y = [[], [], []], [[], [], []]
    for lg in logs:
        t = np.asarray(lg.t)
        k = max(1, int(round(smooth_s / np.median(np.diff(t)))))
        ker = np.ones(k) / k
        sm = {c: np.convolve(np.asarray(getattr(lg, c)), ker, mode="same") for c in ("u", "v", "r")}
        d = {c: np.gradient(sm[c], t) for c in sm}
        sl = slice(k + 1, len(t) - k - 1)
        X = np.array([lg.x, lg.y, lg.psi, sm["u"], sm["v"], sm["r"]])[:, sl]
        C, W = lg.controls().T[:, sl], lg.wind().T[:, sl]
        Phi, F0 = model.regressor_batch(X, C, W)
        u, v, r = X[3], X[4], X[5]
        F = np.array([Mx * d["u"][sl] - My * v * r, My * d["v"][sl] + Mx * u * r, Jz * d["r"][sl]])
        for i in range(3):
            rows_phi[i].append(Phi[i].T)
            rows_y[i].append(F[i] - F0[i])
    A, b = [], []
    for i in range(3):
        P, y = np.concatenate(rows_phi[i]), np.concatenate(rows_y[i])
        s = np.sqrt(np.mean(y ** 2))
        A.append(P / s)
        b.append(y / s)
    A, b = np.concatenate(A), np.concatenate(b)
    th0 = model.theta
    p = 0.2 * np.abs(th0) if prior_std is None else np.asarray(prior_std, float)
    p = np.where(p > 0, p, 1.0)
    Az = A * p
    bz = b - A @ th0
    n = len(th0)
    z = np.linalg.solve(Az.T @ Az + ridge * np.eye(n), Az.T @ bz)
    return model.with_coefficients(th0 + p * z)
