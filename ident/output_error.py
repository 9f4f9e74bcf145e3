"""Output-error (simulation-error) refinement with scipy.optimize.least_squares.

For candidate coefficients the MMG model is simulated over every whole trial, open loop,
through the logged controls and wind (the same RK4 propagation and control hold as the
EKF, ident.ekf.rk4), from an initial state estimated from the trial's first second.  The
residuals are the measured channels minus the simulated ones divided by their noise std
(heading differences wrapped to (-pi, pi]); a Gaussian prior on the free coefficients
(mean: the base values, std: prior_std) adds one residual per coefficient, so directions
the data does not inform stay at the prior.  Parameters are scaled as in the EKF
(theta = theta0 + prior_std * z).  The covariance is s^2 (J^T J)^-1 from the Jacobian at the
solution, s^2 = 2 cost / (residuals - parameters) (close to 1 when the noise std is right).
"""
from __future__ import annotations

import math

import numpy as np
from scipy.optimize import least_squares

from .data import STATE_INDEX, TrialData
from .ekf import DEFAULT_MEAS_STD, _sub_inputs, hold_inputs, make_param_deriv, rk4, trial_delay
from .errors import Cancelled, IdentificationError


def initial_state(trial: TrialData, fit_s: float = 1.0) -> list:
    """(u, v, r, psi, x, y) at the first sample: a straight-line fit over the first fit_s
    seconds of each measured channel (noise averaged out); unmeasured ones from the kinematics
    or zero."""
    t = trial.t
    k = max(3, int(np.searchsorted(t, t[0] + fit_s)))
    s = [0.0] * 6
    for c in trial.channels:
        a = trial.channel(c)[:k]
        p = np.polyfit(t[:k] - t[0], a, 1)
        s[STATE_INDEX[c]] = float(p[1])
    if "u" not in trial.channels and "x" in trial.channels:
        xd = np.polyfit(t[:k] - t[0], trial.channel("x")[:k], 1)[0]
        yd = np.polyfit(t[:k] - t[0], trial.channel("y")[:k], 1)[0]
        psi = s[3]
        s[0] = float(xd * math.cos(psi) + yd * math.sin(psi))
        s[1] = float(-xd * math.sin(psi) + yd * math.cos(psi))
    if "r" not in trial.channels and "psi" in trial.channels:
        s[2] = float(np.polyfit(t[:k] - t[0], trial.channel("psi")[:k], 1)[0])
    return s


def simulate_trial(fp, theta, trial: TrialData, s0, hold: str = "linear", max_substep: float = 0.1,
                   delay: float | None = None):
    """Open-loop simulation (N, 6) of (u, v, r, psi, x, y) at the trial's samples, with the
    EKF's propagation (same RK4, control hold and delay)."""
    th = list(theta)
    t = trial.t.tolist()
    d = trial_delay(trial, delay)
    cs, cm, ce, ws, wm, we = hold_inputs(trial, hold, d)
    C, W = trial.controls, trial.wind
    out = np.empty((len(t), 6))
    s = list(s0)
    out[0] = s
    for k in range(1, len(t)):
        h = t[k] - t[k - 1]
        nsub = max(1, int(math.ceil(h / max_substep - 1e-9)))
        if nsub == 1:
            s = rk4(fp, s, cs[k - 1], cm[k - 1], ce[k - 1], ws[k - 1], wm[k - 1], we[k - 1], th, h)
        else:
            for j in range(nsub):
                a, b, c, wa, wb, wc = _sub_inputs(C[k - 1], C[k], W[k - 1], W[k], j, nsub, hold, d / h)
                s = rk4(fp, s, a, b, c, wa, wb, wc, th, h / nsub)
        if not (abs(s[0]) < 1e3 and abs(s[1]) < 1e3 and abs(s[2]) < 50.0):
            out[k:] = np.nan
            break
        out[k] = s
    return out


def fit(model, trials, free, theta_start, prior_mean, prior_std, meas_std=None, max_nfev: int = 30,
        hold: str = "linear", max_substep: float = 0.1, progress=None, cancel=None, delay=None):
    """Refine the free coefficients by output error.  Returns (theta (n,), cov (nf, nf),
    info dict: cost, nfev, status, message, s2, rms per channel)."""
    free = np.asarray(free, dtype=int)
    nf = len(free)
    meas_std = {**DEFAULT_MEAS_STD, **(meas_std or {})}
    fp = make_param_deriv(model)
    theta = model.theta.copy()
    scale = np.asarray(prior_std, dtype=float)
    z0 = (np.asarray(theta_start)[free] - np.asarray(prior_mean)) / scale
    s0 = [initial_state(tr) for tr in trials]
    cols = [[STATE_INDEX[c] for c in tr.channels] for tr in trials]
    sig = [np.array([meas_std[c] for c in tr.channels]) for tr in trials]
    ipsi = [tr.channels.index("psi") if "psi" in tr.channels else -1 for tr in trials]
    n_res = sum(len(tr) * len(tr.channels) for tr in trials) + nf
    calls = {"n": 0}
    expected = max(1, max_nfev * (nf + 1))

    def residuals(z):
        if cancel is not None and cancel.is_set():
            raise Cancelled("output-error fit cancelled")
        calls["n"] += 1
        if progress is not None:
            progress(min(1.0, calls["n"] / expected), f"output error: simulation {calls['n']}")
        th = theta.copy()
        th[free] = prior_mean + scale * z
        out = []
        for tr, s, c, sg, ip in zip(trials, s0, cols, sig, ipsi):
            sim = simulate_trial(fp, th, tr, s, hold, max_substep, delay)[:, c]
            d = sim - tr.meas
            if ip >= 0:
                d[:, ip] = np.angle(np.exp(1j * d[:, ip]))
            d = d / sg
            d[~np.isfinite(d)] = 1e6        # a diverging candidate: large, finite residuals
            out.append(d.ravel())
        out.append(z)                        # prior: z ~ N(0, 1) about the base values
        return np.concatenate(out)

    r0 = residuals(z0)
    if not np.all(np.isfinite(r0)) or np.any(np.abs(r0[:-nf]) >= 1e6):
        raise IdentificationError("the starting coefficients give a diverging simulation; output error "
                                  "needs a start that flies (use method 'ekf' or 'ls' first)")
    sol = least_squares(residuals, z0, x_scale=1.0, max_nfev=max_nfev, method="trf")
    J = sol.jac
    dof = max(1, n_res - nf)
    s2 = 2.0 * sol.cost / dof
    cov_z = np.linalg.pinv(J.T @ J) * max(s2, 1e-300)
    th = theta.copy()
    th[free] = prior_mean + scale * sol.x
    cov = cov_z * np.outer(scale, scale)
    res = sol.fun[:-nf]
    info = {"cost": float(sol.cost), "nfev": int(sol.nfev), "status": int(sol.status),
            "message": str(sol.message), "s2": float(s2), "residual_rms": float(np.sqrt(np.mean(res ** 2))),
            "cost_start": float(0.5 * r0 @ r0)}
    return th, cov, info
