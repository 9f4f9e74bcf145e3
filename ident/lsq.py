"""Equation-error least squares on the model's regressors (the fast initial guess, a baseline).

The forces are computed from smoothed accelerations (seed eq. 17 solved for the forces):

    X = Mx u' - My v r,   Y = My v' + Mx u r,   N = Jz r',

and regressed on ``model.regressor_batch`` (force = W theta phi + F0) with the known forces
F0 and the terms of the coefficients that are not free moved to the left-hand side.  The
velocities and accelerations come from Savitzky-Golay filters (scipy.signal.savgol_filter)
of the logged u, v, r -- or of the positions and heading when velocities are not logged.
Each equation is weighted by the inverse of its residual standard deviation (two passes:
first by the inverse of the target's RMS).  A Gaussian prior on the free coefficients
(mean: the base values, std: prior_std) is appended as extra rows, so a pair the data cannot
separate keeps its prior split instead of a made-up one; the covariance is
sigma^2 (A^T A)^-1 of the weighted, prior-augmented system, and the condition number is that
of the column-scaled weighted design matrix without the prior.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .data import TrialData
from .errors import IdentificationError


@dataclass
class LSResult:
    theta: np.ndarray        # all coefficients (free ones estimated)
    cov: np.ndarray          # (nf, nf) covariance of the free ones
    cond: float              # condition number of the column-scaled design matrix
    sigma: np.ndarray        # (3,) residual std of the X, Y, N equations [N, N, N m]
    n_rows: int
    rank: int


def smoothed_motion(trial: TrialData, window_s: float = 1.0, polyorder: int = 3):
    """(t, S (6, N) state x, y, psi, u, v, r; acc (3, N) u', v', r'; controls (4, N); wind
    (2, N)) on a uniform grid, smoothed with a Savitzky-Golay filter of ``window_s`` and with
    half a window trimmed at both ends (where the filter is one-sided).  A channel that misses
    samples (sensors at different rates) is first interpolated linearly between its samples."""
    t = trial.t
    h = float(np.median(np.diff(t)))
    meas, C, W = trial.meas, trial.controls, trial.wind
    if not trial.complete:       # channels at their own rates: interpolate each between its samples
        meas = np.column_stack([trial.filled_channel(c) for c in trial.channels])
    if np.max(np.abs(np.diff(t) - h)) > 0.01 * h:        # resample onto a uniform grid
        tu = np.arange(t[0], t[-1] + 0.5 * h, h)
        meas = np.column_stack([np.interp(tu, t, meas[:, j]) for j in range(meas.shape[1])])
        C = np.column_stack([np.interp(tu, t, C[:, j]) for j in range(4)])
        W = np.column_stack([np.interp(tu, t, W[:, j]) for j in range(2)])
        t = tu
    n = len(t)
    win = max(polyorder + 2, int(round(window_s / h)) | 1)
    if win % 2 == 0:
        win += 1
    if n < 2 * win + 5:
        raise IdentificationError(f"too short for equation-error least squares ({n} samples; needs "
                                  f"{2 * win + 5} with a {window_s:g} s smoothing window)", trial=trial.name)

    def sg(a, d=0):
        from scipy.signal import savgol_filter      # here: scipy.signal takes a second to import
        return savgol_filter(a, win, polyorder, deriv=d, delta=h, mode="interp")

    ch = trial.channels
    psi = sg(meas[:, ch.index("psi")]) if "psi" in ch else None
    if "u" in ch:
        u, v = sg(meas[:, ch.index("u")]), sg(meas[:, ch.index("v")])
        ud, vd = sg(meas[:, ch.index("u")], 1), sg(meas[:, ch.index("v")], 1)
    elif "x" in ch and psi is not None:
        xd, yd = sg(meas[:, ch.index("x")], 1), sg(meas[:, ch.index("y")], 1)
        cp, sp = np.cos(psi), np.sin(psi)
        u, v = xd * cp + yd * sp, -xd * sp + yd * cp
        ud, vd = sg(u, 1), sg(v, 1)
    else:
        raise IdentificationError("equation-error least squares needs u, v or x, y", trial=trial.name)
    if "r" in ch:
        r, rd = sg(meas[:, ch.index("r")]), sg(meas[:, ch.index("r")], 1)
    elif psi is not None:
        r, rd = sg(meas[:, ch.index("psi")], 1), sg(meas[:, ch.index("psi")], 2)
    else:
        raise IdentificationError("equation-error least squares needs r or the heading", trial=trial.name)
    if psi is None:
        raise IdentificationError("equation-error least squares needs the heading", trial=trial.name)
    x = sg(meas[:, ch.index("x")]) if "x" in ch else np.zeros(n)
    y = sg(meas[:, ch.index("y")]) if "y" in ch else np.zeros(n)
    k = slice(win // 2, n - win // 2)
    S = np.vstack([x, y, psi, u, v, r])[:, k]
    acc = np.vstack([ud, vd, rd])[:, k]
    return t[k], S, acc, C[k].T, W[k].T


def forces_from_accelerations(model, S, acc):
    """(3, N) body forces X, Y, N from the state (6, N) and accelerations u', v', r'."""
    Mx, My, Jz = model.mass_matrix_diag()
    u, v, r = S[3], S[4], S[5]
    return np.vstack([Mx * acc[0] - My * v * r, My * acc[1] + Mx * u * r, Jz * acc[2]])


def fit_arrays(model, blocks, free, prior_mean=None, prior_std=None, weights=None, names=None) -> LSResult:
    """Least squares on blocks [(S (6, N), C (4, N), W (2, N), acc (3, N)), ...].

    free: indices of the coefficients to estimate (the others keep model.theta); prior_mean,
    prior_std (nf,): the Gaussian prior (None: no prior rows); weights (3,): fixed equation
    weights (None: the two-pass residual weighting); names: the blocks' trial names (in the
    IdentificationError for a block whose equations are not finite)."""
    free = np.asarray(free, dtype=int)
    theta = model.theta.copy()
    fixed = np.setdiff1d(np.arange(len(theta)), free)
    A_eq, b_eq = [[], [], []], [[], [], []]
    names = list(names) if names is not None else [None] * len(blocks)
    for (S, C, W, acc), name in zip(blocks, names):
        with np.errstate(over="ignore", invalid="ignore"):
            Phi, F0 = model.regressor_batch(S, C, W)             # (3, n, N), (3, N)
            F = forces_from_accelerations(model, S, acc)
        for what, a in (("smoothed states and accelerations", np.concatenate([S.ravel(), acc.ravel()])),
                        ("regressors of the equations", np.asarray(Phi)),
                        ("forces", np.concatenate([F.ravel(), np.asarray(F0).ravel()]))):
            if not np.all(np.isfinite(a)):
                big = float(np.nanmax(np.abs(S[np.isfinite(S)]))) if np.any(np.isfinite(S)) else math.nan
                raise IdentificationError(f"least squares: the {what} are not finite (the largest state value is "
                                          f"{big:.3g}: values far beyond a craft's motion)", trial=name)
        for e in range(3):
            b = F[e] - F0[e] - theta[fixed] @ Phi[e, fixed, :]
            A_eq[e].append(Phi[e, free, :].T)
            b_eq[e].append(b)
    A_eq = [np.vstack(a) for a in A_eq]
    b_eq = [np.concatenate(b) for b in b_eq]
    used = [e for e in range(3) if np.any(A_eq[e] != 0.0)]
    if not used:
        raise IdentificationError("none of the free coefficients enters the equations")

    def solve(w):
        A = np.vstack([A_eq[e] * w[e] for e in used])
        b = np.concatenate([b_eq[e] * w[e] for e in used])
        nrows = len(b)
        if prior_std is not None:
            A = np.vstack([A, np.diag(1.0 / prior_std)])
            b = np.concatenate([b, prior_mean / prior_std])
        cs = np.linalg.norm(A, axis=0)
        cs[cs == 0] = 1.0
        As = A / cs
        zs, *_ = np.linalg.lstsq(As, b, rcond=None)
        return zs / cs, A, b, cs, nrows

    try:
        if weights is None:
            w = np.array([1.0 / max(np.sqrt(np.mean(b_eq[e] ** 2)), 1e-300) for e in range(3)])
            th, *_ = solve(w)
            sig = np.array([np.sqrt(np.mean((A_eq[e] @ th - b_eq[e]) ** 2)) for e in range(3)])
            floor = np.array([1e-9 * np.sqrt(np.mean(b_eq[e] ** 2)) + 1e-12 for e in range(3)])
            w = 1.0 / np.maximum(sig, floor)
        else:
            w = np.asarray(weights, dtype=float)
        th, A, b, cs, nrows = solve(w)
    except np.linalg.LinAlgError as e:
        raise IdentificationError(f"least squares did not converge on these data ({e})") from None
    res = A @ th - b
    dof = max(1, len(b) - len(free))
    s2 = float(res @ res) / dof
    As = A / cs
    _, sv, Vt = np.linalg.svd(As[:nrows], full_matrices=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
    rank = int(np.sum(sv > sv[0] * 1e-12))
    cov = s2 * np.linalg.pinv(As.T @ As) / np.outer(cs, cs)
    sigma = np.array([np.sqrt(np.mean((A_eq[e] @ th - b_eq[e]) ** 2)) for e in range(3)])
    theta[free] = th
    return LSResult(theta=theta, cov=cov, cond=cond, sigma=sigma, n_rows=nrows, rank=rank)


def fit_trials(model, trials, free, prior_mean=None, prior_std=None, window_s: float = 1.0) -> LSResult:
    """Equation-error least squares over TrialData: smoothed accelerations, then fit_arrays."""
    blocks = []
    for tr in trials:
        _, S, acc, C, W = smoothed_motion(tr, window_s)
        blocks.append((S, C, W, acc))
    return fit_arrays(model, blocks, free, prior_mean, prior_std, names=[tr.name for tr in trials])
