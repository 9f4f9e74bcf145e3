"""What the data actually given can and cannot tell about the MMG coefficients.

Output sensitivities.  Each trial is re-simulated with the model through its logged controls
and wind (RK4; controls interpolated linearly between log samples, wind held over a step) and
differentiated with respect to the free coefficients and the initial state in the same pass:
the forward sensitivity equations of the discrete RK4 scheme (``forward_sensitivities``), with
the Jacobians d f / d x and d f / d theta from the model's generated term table (sim.mmg
regressor_grad) at every stage point of the trial in one vectorised call, and the state and
tangent recursions compiled (ident.compiled, ident.ekf_kernel.tangent_rk4) where numba is
installed.  ``sensitivity(..., method="fd")`` keeps the original path, central finite
differences of 2n+1 whole-trial re-simulations; tests/test_ident_sensitivity.py checks that the
two give the same information (posterior standard deviations within 1e-4; central differences
are only first-order accurate where a trajectory crosses a kink of |v| or sgn).  The measured
channels' sensitivities are whitened by the measurement noise and scaled by each coefficient's
prior standard deviation:

    S_z[k, j] = d y_k / d theta_j * prior_std_j / sigma_k,

so S_z^T S_z is the Fisher information in prior units and the posterior covariance (Gaussian,
linearised) is  D (S_z^T S_z + I)^-1 D,  D = diag(prior_std).

The initial state of each trial (x, y, psi, u, v, r at its first sample) is not known either:
the estimators fit it (ident.output_error) or filter it (ident.ekf) from the noisy first
samples.  By default (``initial_state="estimated"``) each trial therefore carries six nuisance
parameters, in units of their channel's noise std with the prior N(0, INITIAL_STATE_STD_FACTOR^2)
that ident.output_error gives them, and the coefficients' information is the marginal one
(Schur complement): the trial's block becomes the n x n factor R22 of the QR decomposition of
[[S_0, S_z], [I / f, 0]], whose R22^T R22 = S_z^T S_z - S_z^T S_0 (S_0^T S_0 + I/f^2)^-1 S_0^T S_z.
Everything below uses only S_z^T S_z, so the rest of the analysis is unchanged.  This matters:
a coefficient seen mainly through the slow speed response (C_R1, the rudder drag) trades off
against the unknown initial speed; on ident.trials.informative_set its posterior std is 1.2%
with the initial state estimated against 0.35% with it taken as known from the first sample,
and the estimators' own std (EKF without process noise, output error) is 1.2%.
``initial_state="known", residual_noise=False`` gives the old, optimistic figure.

Where the model does not follow the data to the assumed noise (model or discretisation
error, or more noise than assumed), the information is smaller than the noise alone says: per
trial and channel the rms of the whitened re-simulation residuals (initial state corrected by
S_0) is computed, and a channel missed by more than RESIDUAL_MARGIN (1.5) times its noise
takes that residual level as its noise (``residual_noise``, default on; the levels are in
``residual_levels`` and a note names the trials and channels).  With the right model and noise
the levels are about 1 and nothing changes.  A direction of coefficient space
with singular value s is known to 1/sqrt(1 + s^2) of its prior: it is *resolved* if s >= s_min.

Structural confounding is found scale-free: the sensitivity columns are normalised to unit
length and the directions with singular value below ``collinear`` (1e-4: the outputs of the
combination cancel to 0.01%) are *unresolved*.  Confounded groups are the connected components
of the correlation-normalised projector onto that subspace (rotation-invariant, so degenerate
null vectors do not mix groups); a group's identifiable combinations are the functionals
c . theta orthogonal (in coefficient space) to its unresolved directions, e.g. X_Au + X_Hu.

Status of a coefficient:
- "identified": in no confounded group and posterior/prior std <= r_max (0.3 by default);
- "combination": in a confounded group with an informed combination (posterior/prior <= r_max):
  only the combination's estimate and standard deviation are reported;
- "not identified": anything else: the data does not inform it (or only too weakly): no value.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sim.units import DEG, wrap_pi

from .data import INITIAL_STATE_STD_FACTOR, body_velocity_from_positions, start_fit

CHANNELS = ("x", "y", "psi", "u", "v", "r")
STATE_INDEX = {n: i for i, n in enumerate(CHANNELS)}
# sim.noise.NoiseModel defaults: position 0.5 m, heading 0.2 deg, yaw rate 0.1 deg/s, velocity 0.05 m/s
DEFAULT_NOISE_STD = {"x": 0.5, "y": 0.5, "psi": 0.2 * DEG, "u": 0.05, "v": 0.05, "r": 0.1 * DEG}
AIR_WATER = {"ua": "u", "va": "v", "ava": "av"}
INITIAL_STATES = ("estimated", "known")
# A channel whose re-simulation residuals exceed this many times its assumed noise std has its
# noise taken as the residual level in the analysis (see sensitivity_blocks).
RESIDUAL_MARGIN = 1.5


class IdentifiabilityError(ValueError):
    pass


# ----------------------------------------------------------------------------------------
# Batched re-simulation through a log
# ----------------------------------------------------------------------------------------

def deriv_theta(model, X, C, W, Theta):
    """State derivative (6, M) for M columns, each with its own coefficients Theta (n, M)."""
    Phi, F0 = model.regressor_batch(X, C, W)
    F = np.einsum("enm,nm->em", Phi, Theta) + F0
    Mx, My, Jz = model.mass_matrix_diag()
    psi, u, v, r = X[2], X[3], X[4], X[5]
    cp, sp = np.cos(psi), np.sin(psi)
    return np.array([u * cp - v * sp, u * sp + v * cp, r,
                     (F[0] + My * v * r) / Mx, (F[1] - Mx * u * r) / My, F[2] / Jz])


INITIAL_FIT_S = 2.0    # window of the straight-line fits that start an unmeasured velocity [s]


def initial_state_of(log, fit_s: float = INITIAL_FIT_S) -> np.ndarray:
    """(x, y, psi, u, v, r) at the log's first sample: measured channels as logged; u and v, where
    not logged, from straight-line fits of the positions over the first ``fit_s`` seconds rotated
    into the body axes (a GNSS-only log); r, where not logged, from the heading's slope; x, y
    where not logged 0 (only the track's origin).  A channel with no sample in the first row
    (sensors at different rates) starts from a straight-line fit of its first samples
    (ident.data.start_fit).  IdentifiabilityError when neither u nor the positions are logged
    (nothing gives the speed), or the heading is missing."""
    name = (log.meta or {}).get("manoeuvre", "?")
    t = np.asarray(log.t, dtype=float)

    def col(n):
        a = getattr(log, n, None)
        return None if a is None else np.asarray(a, dtype=float)

    def first(a):
        if a is None:
            return None
        return float(a[0]) if math.isfinite(a[0]) else start_fit(t, a, fit_s)[0]

    psi = col("psi")
    if psi is None:
        raise IdentifiabilityError(f"log {name!r} has no 'psi' channel: cannot start a re-simulation")
    ok = np.isfinite(psi)
    psi = psi.copy()
    psi[ok] = np.unwrap(psi[ok])
    x, y, u, v, r = col("x"), col("y"), col("u"), col("v"), col("r")
    x0 = {"x": first(x) if x is not None else 0.0, "y": first(y) if y is not None else 0.0,
          "psi": first(psi), "u": first(u), "v": first(v), "r": first(r)}
    if u is None or v is None:
        if x is None or y is None:
            if u is None:
                raise IdentifiabilityError(f"log {name!r} has neither a 'u' channel nor positions (x, y): "
                                           "nothing gives the initial speed of a re-simulation")
            x0["v"] = 0.0
        else:
            ub, vb = body_velocity_from_positions(t, x, y, x0["psi"], fit_s)
            x0["u"] = ub if u is None else x0["u"]
            x0["v"] = vb if v is None else x0["v"]
    if r is None:
        x0["r"] = start_fit(t, psi, fit_s)[1]
    return np.array([float(x0[n]) for n in CHANNELS])


def simulate_log(model, log, Theta=None, max_step_s: float = 0.1, stride: int = 1, x0=None):
    """Re-simulate ``log`` through its logged controls and wind with M coefficient columns.

    x0: initial state (6,) in CHANNELS order for every column, or (6, M) one per column
    (default: the log's first sample).  Returns (t_out (K,), states (K, 6, M)) at the log
    samples t[::stride]."""
    t = np.asarray(log.t, dtype=float)
    if len(t) < 3:
        raise IdentifiabilityError("log too short to re-simulate (fewer than 3 samples)")
    if Theta is None:
        tt, xs = simulate_log_scalar(model, log, max_step_s, x0)
        return tt[::max(1, int(stride))], xs[::max(1, int(stride)), :, None]
    Theta = np.asarray(Theta, dtype=float)
    if Theta.ndim == 1:
        Theta = Theta[:, None]
    M = Theta.shape[1]
    U = np.asarray(log.controls(), dtype=float)        # (N, 4)
    Wn = np.asarray(log.wind(), dtype=float)           # (N, 2)
    idx = np.arange(0, len(t), max(1, int(stride)))
    xs = np.empty((len(idx), 6, M))
    X0 = initial_state_of(log) if x0 is None else np.asarray(x0, dtype=float)
    X = X0.copy() if X0.ndim == 2 else np.repeat(X0[:, None], M, axis=1)
    if X.shape != (6, M):
        raise IdentifiabilityError(f"x0 must have shape (6,) or (6, {M}), got {X0.shape}")
    xs[0] = X

    def ctrl(tt):
        return np.array([np.interp(tt, t, U[:, i]) for i in range(4)])[:, None] * np.ones((1, M))

    for k in range(1, len(idx)):
        ta, tb = t[idx[k - 1]], t[idx[k]]
        nsub = max(1, int(math.ceil((tb - ta) / max_step_s - 1e-9)))
        h = (tb - ta) / nsub
        Wk = Wn[idx[k - 1]][:, None] * np.ones((1, M))
        for j in range(nsub):
            t0 = ta + j * h
            c0, c1, c2 = ctrl(t0), ctrl(t0 + 0.5 * h), ctrl(t0 + h)
            k1 = deriv_theta(model, X, c0, Wk, Theta)
            k2 = deriv_theta(model, X + 0.5 * h * k1, c1, Wk, Theta)
            k3 = deriv_theta(model, X + 0.5 * h * k2, c1, Wk, Theta)
            k4 = deriv_theta(model, X + h * k3, c2, Wk, Theta)
            X = X + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        if not np.all(np.isfinite(X)):
            raise IdentifiabilityError(f"re-simulation diverged at t = {tb:.1f} s")
        xs[k] = X
    return t[idx], xs


def simulate_log_scalar(model, log, max_step_s: float = 0.02, x0=None):
    """One run of any model with ``deriv(x, c, w)`` through the log's controls and wind (same
    scheme as ``simulate_log``, scalar code): (t (N,), states (N, 6))."""
    t = np.asarray(log.t, dtype=float)
    U = np.asarray(log.controls(), dtype=float)
    Wn = np.asarray(log.wind(), dtype=float)
    f = model.deriv
    x = tuple(float(a) for a in (initial_state_of(log) if x0 is None else x0))
    out = np.empty((len(t), 6))
    out[0] = x
    for k in range(1, len(t)):
        ta, tb = t[k - 1], t[k]
        ua, ub = U[k - 1], U[k]
        w = (float(Wn[k - 1, 0]), float(Wn[k - 1, 1]))
        nsub = max(1, int(math.ceil((tb - ta) / max_step_s - 1e-9)))
        h = (tb - ta) / nsub
        for j in range(nsub):
            a0, a1 = j / nsub, (j + 0.5) / nsub
            a2 = (j + 1.0) / nsub
            c0 = tuple((1 - a0) * ua + a0 * ub)
            c1 = tuple((1 - a1) * ua + a1 * ub)
            c2 = tuple((1 - a2) * ua + a2 * ub)
            try:
                k1 = f(x, c0, w)
                k2 = f([xi + 0.5 * h * ki for xi, ki in zip(x, k1)], c1, w)
                k3 = f([xi + 0.5 * h * ki for xi, ki in zip(x, k2)], c1, w)
                k4 = f([xi + h * ki for xi, ki in zip(x, k3)], c2, w)
            except (ValueError, OverflowError, ZeroDivisionError) as e:
                raise IdentifiabilityError(f"re-simulation diverged at t = {ta:.1f} s ({e})") from e
            x = tuple(xi + h / 6.0 * (p + 2.0 * q + 2.0 * rr + s_) for xi, p, q, rr, s_ in zip(x, k1, k2, k3, k4))
        if not all(math.isfinite(v) for v in x):
            raise IdentifiabilityError(f"re-simulation diverged at t = {tb:.1f} s")
        out[k] = x
    return t, out


def measured_channels(log) -> list:
    ch = getattr(log, "channels", None)
    ch = list(ch) if ch is not None else [n for n in CHANNELS if getattr(log, n, None) is not None]
    return [c for c in ch if c in STATE_INDEX]


def substep_inputs(log, stride: int = 1, max_step_s: float = 0.1):
    """The RK4 sub-steps of a re-simulation through ``log`` (``simulate_log``'s scheme), as
    arrays over all sub-steps s: h (S,), controls at each sub-step's start, middle and end
    (3, S, 4: linear interpolation between the log samples), the wind (S, 2: held over each
    sample interval) and ``last`` (S,) the output row (sample index in t[::stride]) a sub-step
    ends, -1 where it does not end a sample interval."""
    t = np.asarray(log.t, dtype=float)
    U = np.asarray(log.controls(), dtype=float)
    Wn = np.asarray(log.wind(), dtype=float)
    idx = np.arange(0, len(t), max(1, int(stride)))
    ta, tb = t[idx[:-1]], t[idx[1:]]
    nsub = np.maximum(1, np.ceil((tb - ta) / max_step_s - 1e-9).astype(int))
    h_int = (tb - ta) / nsub
    k_of = np.repeat(np.arange(1, len(idx)), nsub)           # interval k-1 -> k of each sub-step
    first = np.repeat(np.cumsum(nsub) - nsub, nsub)
    j = np.arange(len(k_of)) - first                         # sub-step j of its interval
    h = h_int[k_of - 1]
    t0 = ta[k_of - 1] + j * h
    times = np.stack([t0, t0 + 0.5 * h, t0 + h])
    ctrl = np.stack([np.stack([np.interp(tt, t, U[:, i]) for i in range(4)], axis=-1) for tt in times])
    wind = Wn[idx[k_of - 1]]
    last = np.where(j == nsub[k_of - 1] - 1, k_of, -1)
    return h, ctrl, wind, last, idx


# state order of ident.ekf's generated step (u, v, r, psi, x, y) <-> CHANNELS (x, y, psi, u, v, r)
_TO_EKF = [3, 4, 5, 2, 0, 1]
_FROM_EKF = [4, 5, 3, 0, 1, 2]


COMPILED = True
"""Run the re-simulations' generated step compiled (ident.compiled) where numba is installed."""


def _stages_function(model):
    """(step, coefficients, loop) of ident.ekf's generated RK4 step with its stages: compiled
    (ident.compiled; coefficients an array; ``loop`` runs all sub-steps) where numba is
    installed, else the Python code (loop None)."""
    if COMPILED:
        from . import compiled
        fns = compiled.functions(model)
        if fns is not None:
            return fns["stages"], np.ascontiguousarray(model.theta, dtype=float), fns["resimulate"]
    from .ekf import make_rk4_stages
    return make_rk4_stages(model), model.theta.tolist(), None


def _nominal_stages(model, x0, h, ctrl, wind, last, t_out):
    """RK4 through the sub-steps with the model's generated step (ident.ekf.rk4_stages_source:
    the scheme of ``simulate_log``, one call a sub-step): the states at the four stage points
    of every sub-step (S, 4, 6) and the states at the output rows (K, 6), CHANNELS order."""
    step, th, loop = _stages_function(model)
    S = len(h)
    x = tuple(float(x0[i]) for i in _TO_EKF)
    if loop is not None:
        X, K1, K2, K3 = np.empty((S + 1, 6)), np.empty((S, 6)), np.empty((S, 6)), np.empty((S, 6))
        c = [np.ascontiguousarray(a) for a in ctrl]
        loop(np.array(x), c[0], c[1], c[2], np.ascontiguousarray(wind, dtype=float), np.ascontiguousarray(h),
             th, X, K1, K2, K3)
        X, K1, K2, K3 = (a[:, _FROM_EKF] for a in (X, K1, K2, K3))
    else:
        C0, C1, C2 = (tuple(map(tuple, c.tolist())) for c in ctrl)
        Wl = list(map(tuple, wind.tolist()))
        hl = h.tolist()
        xs, k1s, k2s, k3s = [x], [], [], []
        for s in range(S):
            x, k1, k2, k3 = step(x, C0[s], C1[s], C2[s], Wl[s], th, hl[s])
            xs.append(x)
            k1s.append(k1)
            k2s.append(k2)
            k3s.append(k3)
        X = np.array(xs)[:, _FROM_EKF]               # (S + 1, 6): start of every sub-step, and the end
        K1, K2, K3 = (np.array(k)[:, _FROM_EKF] for k in (k1s, k2s, k3s))
    if not np.all(np.isfinite(X)):
        bad = int(np.argmax(~np.all(np.isfinite(X[1:]), axis=1)))
        k = last[bad:][last[bad:] >= 0]
        raise IdentifiabilityError(f"re-simulation diverged at t = {t_out[k[0] if len(k) else -1]:.1f} s")
    X1 = X[:-1]
    hh = (0.5 * h)[:, None]
    stages = np.stack([X1, X1 + hh * K1, X1 + hh * K2, X1 + h[:, None] * K3], axis=1)
    out = np.empty((len(t_out), 6))
    out[0] = X[0]
    ends = last >= 0
    out[last[ends]] = X[1:][ends]
    return stages, out


def jacobians(model, X, C, W, free_idx):
    """A = d f / d x (M, 6, 6) and B = d f / d theta_free (M, 6, nf) of the state derivative at
    M points (X (6, M), C (4, M), W (2, M); state order CHANNELS = x, y, psi, u, v, r), from the
    model's generated regressor_grad (the same term table as its derivative):

        d(X, Y, N)/d s = (W theta) @ d phi / d s + d F0 / d s   for s in (u, v, r, psi),
        u' = (X + My v r)/Mx,  v' = (Y - Mx u r)/My,  r' = N/Jz,  psi' = r,
        x' = u cos psi - v sin psi,  y' = u sin psi + v cos psi,
        d (u', v', r')/d theta_k = W[:, k] phi_k / (Mx, My, Jz)."""
    M = X.shape[1]
    phi, dphi, _f0, df0 = model._regressor_grad_batch(X, C, W)
    n = len(phi)

    def arr(seq):
        out = np.empty((len(seq), M))
        for i, a in enumerate(seq):
            out[i] = a
        return out

    Wt = model.W * model.theta[None, :]                      # (3, n)
    dF = {var: Wt @ arr(d) for var, d in zip(("u", "v", "r", "psi"), dphi)}   # (3, M) each
    dX0u, dX0p, dN0u, dN0p = (np.broadcast_to(a, (M,)) for a in df0)
    dF["u"][0] += dX0u
    dF["psi"][0] += dX0p
    dF["u"][2] += dN0u
    dF["psi"][2] += dN0p
    Mx, My, Jz = model.mass_matrix_diag()
    psi, u, v, r = X[2], X[3], X[4], X[5]
    cp, sp = np.cos(psi), np.sin(psi)
    A = np.zeros((M, 6, 6))
    A[:, 0, 2], A[:, 0, 3], A[:, 0, 4] = -(u * sp + v * cp), cp, -sp      # x'
    A[:, 1, 2], A[:, 1, 3], A[:, 1, 4] = u * cp - v * sp, sp, cp          # y'
    A[:, 2, 5] = 1.0                                                      # psi' = r
    inv = (Mx, My, Jz)
    for e in range(3):
        for col, var in ((2, "psi"), (3, "u"), (4, "v"), (5, "r")):
            A[:, 3 + e, col] = dF[var][e] / inv[e]
    A[:, 3, 4] += My * r / Mx                                             # Coriolis
    A[:, 3, 5] += My * v / Mx
    A[:, 4, 3] -= Mx * r / My
    A[:, 4, 5] -= Mx * u / My
    fi = np.asarray(free_idx, dtype=int)
    Pf = arr([phi[k] for k in fi])                                        # (nf, M)
    B = np.zeros((M, 6, len(fi)))
    for e in range(3):
        B[:, 3 + e, :] = (model.W[e, fi][:, None] * Pf / inv[e]).T
    return A, B


def forward_sensitivities(model, log, free_idx, scale, x0=None, stride: int = 1, max_step_s: float = 0.1):
    """The re-simulation of ``simulate_log`` and its exact derivatives, in one pass per trial.

    The forward sensitivity equations of the discrete RK4 scheme (its tangent linear map):
    with A_i, B_i the Jacobians (``jacobians``) at the four stage points of a sub-step,

        dk1 = A1 dx + B1,  dk2 = A2 (dx + h/2 dk1) + B2,  dk3 = A3 (dx + h/2 dk2) + B3,
        dk4 = A4 (dx + h dk3) + B4,  dx' = dx + h/6 (dk1 + 2 dk2 + 2 dk3 + dk4),

    from S = [0, I] (columns: the free coefficients times ``scale``, then the six initial
    states): compiled (ident.ekf_kernel.tangent_rk4) where numba is installed, else composed over
    all sub-steps at once into dx' = Phi dx + Gamma (batched numpy products) and S' = Phi S + [Gamma, 0].  The Jacobians come from the model's generated term table
    (sim.mmg regressor_grad), evaluated at every stage point of the trial in one vectorised call.
    Returns (t_out (K,), nominal states (K, 6), dY (K, 6, nf + 6))."""
    t = np.asarray(log.t, dtype=float)
    if len(t) < 3:
        raise IdentifiabilityError("log too short to re-simulate (fewer than 3 samples)")
    h, ctrl, wind, last, idx = substep_inputs(log, stride, max_step_s)
    X0 = initial_state_of(log) if x0 is None else np.asarray(x0, dtype=float)
    stages, xs = _nominal_stages(model, X0, h, ctrl, wind, last, t[idx])
    S = len(h)
    nf = len(free_idx)
    Xb = stages.transpose(2, 1, 0).reshape(6, 4 * S)                      # (6, [stage, sub-step])
    Cb = np.concatenate([ctrl[0], ctrl[1], ctrl[1], ctrl[2]]).T           # stage order 1, 2, 3, 4
    Wb = np.concatenate([wind] * 4).T
    A, B = jacobians(model, Xb, Cb, Wb, free_idx)
    A = A.reshape(4, S, 6, 6)
    B = B.reshape(4, S, 6, nf) * np.asarray(scale, dtype=float)
    dY = np.empty((len(idx), 6, nf + 6))
    from . import ekf_kernel
    if COMPILED and ekf_kernel.AVAILABLE:
        ekf_kernel.tangent_rk4(np.ascontiguousarray(A), np.ascontiguousarray(B), np.ascontiguousarray(h),
                               np.ascontiguousarray(last, dtype=np.int64), dY)
        return t[idx], xs, dY
    I6 = np.eye(6)                      # the same recursion in numpy: composed over all sub-steps
    hh = (0.5 * h)[:, None, None]
    P1, Q1 = A[0], B[0]
    P2, Q2 = A[1] @ (I6 + hh * P1), A[1] @ (hh * Q1) + B[1]
    P3, Q3 = A[2] @ (I6 + hh * P2), A[2] @ (hh * Q2) + B[2]
    P4, Q4 = A[3] @ (I6 + 2 * hh * P3), A[3] @ (2 * hh * Q3) + B[3]
    h6 = (h / 6.0)[:, None, None]
    Phi = I6 + h6 * (P1 + 2 * P2 + 2 * P3 + P4)
    Gam = h6 * (Q1 + 2 * Q2 + 2 * Q3 + Q4)
    Sx = np.zeros((6, nf + 6))
    Sx[:, nf:] = I6
    dY[0] = Sx
    G = np.zeros((6, nf + 6))
    lastl = last.tolist()
    for s in range(S):
        G[:, :nf] = Gam[s]
        Sx = Phi[s] @ Sx + G
        if lastl[s] >= 0:
            dY[lastl[s]] = Sx
    return t[idx], xs, dY


def sensitivity(model, log, free_idx, scale, noise_std=None, rel_step: float = 1e-4, stride: int = 1,
                max_step_s: float = 0.1, initial_state: bool = False, method: str = "forward"):
    """Whitened, prior-scaled output sensitivity S_z (rows: channel x sample, cols: free) of one log.

    method "forward" (default): the forward sensitivity equations of the re-simulation
    (``forward_sensitivities``: exact derivatives of the discrete scheme, one pass);
    "fd": central differences of whole re-simulations with step rel_step * scale_j (2n+1
    columns of ``simulate_log``; tests check the two agree).  With stride > 1 only every
    stride-th sample is used and the rows are weighted by sqrt(stride) (same information
    density).  Returns (S_z, nominal states (K, 6)); with ``initial_state`` also S_0 (same
    rows, 6 columns): the sensitivity to the initial state in CHANNELS order, each in units of
    its channel's noise std."""
    if method == "fd":
        return sensitivity_fd(model, log, free_idx, scale, noise_std, rel_step, stride, max_step_s, initial_state)
    if method != "forward":
        raise IdentifiabilityError(f"sensitivity method must be 'forward' or 'fd', got {method!r}")
    noise = dict(DEFAULT_NOISE_STD, **(noise_std or {}))
    nf = len(free_idx)
    _, xs, dY = forward_sensitivities(model, log, free_idx, scale, stride=stride, max_step_s=max_step_s)
    sig0 = np.array([noise[c] for c in CHANNELS])
    rows, rows0 = [], []
    for ch in measured_channels(log):
        w = (math.sqrt(stride) / noise[ch]) * observed_rows(log, ch, stride)[:, None]
        d = dY[:, STATE_INDEX[ch], :]
        rows.append(d[:, :nf] * w)                                   # d y / d z_j  (z = theta/scale)
        if initial_state:
            rows0.append(d[:, nf:] * sig0[None, :] * w)              # d y / d (x0_i / sigma_i)
    if initial_state:
        return np.concatenate(rows, axis=0), xs, np.concatenate(rows0, axis=0)
    return np.concatenate(rows, axis=0), xs


def sensitivity_fd(model, log, free_idx, scale, noise_std=None, rel_step: float = 1e-4, stride: int = 1,
                   max_step_s: float = 0.1, initial_state: bool = False):
    """``sensitivity`` by finite differences (the analysis's original path, kept as the
    reference of the tests).

    Central differences with step rel_step * scale_j (the model is linear in theta, so the
    error is second order in the state response only).  With stride > 1 only every stride-th
    sample is used and the rows are weighted by sqrt(stride) (same information density).
    Returns (S_z, nominal states (K, 6)); with ``initial_state`` also S_0 (same rows, 6 columns):
    the sensitivity to the initial state in CHANNELS order, each in units of its channel's noise
    std (steps of 1e-3 of it), from 12 more columns of the same batch."""
    noise = dict(DEFAULT_NOISE_STD, **(noise_std or {}))
    n = len(free_idx)
    th = model.theta
    m0 = 2 * n + 1
    M = m0 + (12 if initial_state else 0)
    Theta = np.repeat(th[:, None], M, axis=1)
    for a, j in enumerate(free_idx):
        Theta[j, 1 + 2 * a] += rel_step * scale[a]
        Theta[j, 2 + 2 * a] -= rel_step * scale[a]
    x0 = initial_state_of(log)
    X0 = np.repeat(x0[:, None], M, axis=1)
    h0 = np.array([1e-3 * noise[c] for c in CHANNELS])
    if initial_state:
        for i in range(6):
            X0[i, m0 + 2 * i] += h0[i]
            X0[i, m0 + 2 * i + 1] -= h0[i]
    _, xs = simulate_log(model, log, Theta, max_step_s=max_step_s, stride=stride, x0=X0)
    rows, rows0 = [], []
    for ch in measured_channels(log):
        y = xs[:, STATE_INDEX[ch], :]                                  # (K, M)
        # rows of the samples the channel has (zero rows elsewhere: no information)
        w = (math.sqrt(stride) / noise[ch]) * observed_rows(log, ch, stride)[:, None]
        rows.append((y[:, 1:m0:2] - y[:, 2:m0:2]) / (2.0 * rel_step) * w)   # d y / d z_j  (z = theta/scale)
        if initial_state:
            rows0.append((y[:, m0::2] - y[:, m0 + 1::2]) / 2e-3 * w)   # d y / d (x0_i / sigma_i)
    if initial_state:
        return np.concatenate(rows, axis=0), xs[:, :, 0], np.concatenate(rows0, axis=0)
    return np.concatenate(rows, axis=0), xs[:, :, 0]


def marginal_block(Sz, S0, factor: float = INITIAL_STATE_STD_FACTOR) -> np.ndarray:
    """n x n block with the Gram matrix of S_z after the nuisance columns S_0 (prior
    N(0, factor^2) each) are marginalised out: R22 of QR([[S_0, S_z], [I / factor, 0]])."""
    k, n = S0.shape[1], Sz.shape[1]
    A = np.zeros((Sz.shape[0] + k, k + n))
    A[:Sz.shape[0], :k] = S0
    A[:Sz.shape[0], k:] = Sz
    A[Sz.shape[0]:, :k] = np.eye(k) / factor
    R = np.linalg.qr(A, mode="r")
    return R[k:, k:]


# ----------------------------------------------------------------------------------------
# Analysis
# ----------------------------------------------------------------------------------------

@dataclass
class Identifiability:
    names: list                    # free coefficient names
    theta: np.ndarray              # estimate (or linearisation point) of the free coefficients
    prior_std: np.ndarray
    posterior_std: np.ndarray
    cov: np.ndarray                # posterior covariance (linearised), SI
    correlation: np.ndarray
    ratio: np.ndarray              # posterior / prior std
    singular_values: np.ndarray    # of S_z, descending
    singular_vectors: np.ndarray   # right singular vectors (columns), over names (prior-scaled)
    status: dict                   # name -> "identified" | "combination" | "not identified"
    groups: list                   # confounded groups (dicts)
    r_max: float
    collinear: float
    collinearity_values: np.ndarray   # singular values of the unit-column sensitivity
    n_samples: int
    channels: list
    notes: list = field(default_factory=list)
    initial_state: str = "estimated"   # each trial's initial state: nuisance ("estimated") or "known"
    residual_levels: list | None = None   # per trial {channel: residual rms / noise std}, if computed

    def value(self, name):
        """(estimate, std) if identified, else None (never a made-up value)."""
        k = self.names.index(name)
        return (float(self.theta[k]), float(self.posterior_std[k])) if self.status[name] == "identified" else None

    def group_of(self, name):
        for g in self.groups:
            if name in g["members"]:
                return g
        return None

    def to_dict(self) -> dict:
        f = lambda a: np.asarray(a, dtype=float).tolist()   # noqa: E731
        return {
            "names": list(self.names), "estimate": f(self.theta), "prior_std": f(self.prior_std),
            "posterior_std": f(self.posterior_std), "posterior_over_prior": f(self.ratio),
            "status": dict(self.status), "groups": self.groups,
            "singular_values": f(self.singular_values),
            "singular_vectors": f(self.singular_vectors), "correlation": f(self.correlation),
            "r_max": self.r_max,
            "collinear_threshold": self.collinear, "collinearity_values": f(self.collinearity_values), "n_samples": self.n_samples, "channels": self.channels,
            "notes": list(self.notes), "initial_state": self.initial_state,
            "residual_levels": self.residual_levels,
        }


def observed_rows(log, ch: str, stride: int = 1) -> np.ndarray:
    """(K,) 1.0 where channel ``ch`` has a sample at t[::stride], 0.0 where it has none."""
    a = np.asarray(getattr(log, ch), dtype=float)[::max(1, int(stride))]
    return np.isfinite(a).astype(float)


def whitened_residuals(log, xs, noise_std=None, stride: int = 1) -> np.ndarray:
    """Measured minus simulated channels (rows as in ``sensitivity``: channel-major, samples
    t[::stride], heading differences wrapped), each divided by its noise std; 0 where the
    channel has no sample."""
    noise = dict(DEFAULT_NOISE_STD, **(noise_std or {}))
    out = []
    for ch in measured_channels(log):
        d = np.asarray(getattr(log, ch), dtype=float)[::max(1, int(stride))] - xs[:, STATE_INDEX[ch]]
        d = (wrap_pi(d) if ch == "psi" else d) / noise[ch]
        out.append(np.where(np.isfinite(d), d, 0.0))
    return np.concatenate(out)


def residual_factors(log, e, S0=None, factor: float = INITIAL_STATE_STD_FACTOR, stride: int = 1) -> dict:
    """Per measured channel, the rms of the whitened residuals e (after the best linearised
    correction of the initial state where S0 is given): about 1 when the model follows the
    data to the assumed noise, larger when model or discretisation error dominates."""
    if S0 is not None:
        q = np.linalg.solve(S0.T @ S0 + np.eye(S0.shape[1]) / factor ** 2, S0.T @ e)
        e = e - S0 @ q
    chs = measured_channels(log)
    K = len(e) // max(1, len(chs))
    out = {}
    for i, ch in enumerate(chs):
        ok = observed_rows(log, ch, stride) > 0          # rms over the samples the channel has
        out[ch] = float(np.sqrt(np.mean(e[i * K:(i + 1) * K][ok] ** 2)))
    return out


def sensitivity_blocks(model, trials, free, prior_std, noise_std=None, stride: int = 1,
                       max_step_s: float = 0.1, initial_state: str = "estimated",
                       residual_noise: bool = True, factors_out: list | None = None,
                       method: str = "forward") -> list:
    """Per trial a matrix B with B^T B = the trial's Fisher information on the scaled free
    coefficients, for reuse across analyses of trial subsets: S_z itself with
    ``initial_state="known"``, else (default "estimated") the marginal block of S_z with the
    trial's initial state as nuisance (``marginal_block``).

    residual_noise: where the model's re-simulation misses a channel by more than
    RESIDUAL_MARGIN times its assumed noise (rms of the whitened residuals, initial state
    corrected), that channel's noise is taken as the residual level instead (its rows are
    divided by the ratio): the information the data carry about the model is limited by how well
    the model follows them.  The ratios of each trial are appended to ``factors_out``.
    method: how ``sensitivity`` differentiates ("forward" sensitivity equations, or "fd")."""
    if initial_state not in INITIAL_STATES:
        raise IdentifiabilityError(f"initial_state must be one of {INITIAL_STATES}, got {initial_state!r}")
    names_all = list(model.coefficient_names)
    fidx = [names_all.index(n) for n in free]
    p = _prior_array(model, list(free), prior_std)
    if initial_state == "known" and not residual_noise:
        return [sensitivity(model, lg, fidx, p, noise_std, stride=stride, max_step_s=max_step_s, method=method)[0]
                for lg in trials]
    out = []
    for lg in trials:
        Sz, xs, S0 = sensitivity(model, lg, fidx, p, noise_std, stride=stride, max_step_s=max_step_s,
                                 initial_state=True, method=method)
        if residual_noise:
            rho = residual_factors(lg, whitened_residuals(lg, xs, noise_std, stride),
                                   S0 if initial_state == "estimated" else None, stride=stride)
            scale = {ch: (r if r > RESIDUAL_MARGIN else 1.0) for ch, r in rho.items()}
            if factors_out is not None:
                factors_out.append(rho)
            if any(v != 1.0 for v in scale.values()):
                K = Sz.shape[0] // len(rho)
                w = np.concatenate([np.full(K, 1.0 / scale[ch]) for ch in rho])[:, None]
                Sz, S0 = Sz * w, S0 * w
        out.append(Sz if initial_state == "known" else marginal_block(Sz, S0))
    return out


def default_prior_std(model, names, rel: float = 0.2) -> np.ndarray:
    """20% of each coefficient's size (the seed's initial guesses were off by up to 20%)."""
    th = np.array([model.coefficients[n] for n in names])
    return rel * np.abs(th)


def _prior_array(model, names, prior_std) -> np.ndarray:
    if prior_std is None:
        p = default_prior_std(model, names)
    elif isinstance(prior_std, dict):
        missing = [n for n in names if n not in prior_std]
        if missing:
            raise IdentifiabilityError(f"prior_std has no value for {missing}")
        p = np.array([float(prior_std[n]) for n in names])
    else:
        p = np.asarray(prior_std, dtype=float)
        if p.shape != (len(names),):
            raise IdentifiabilityError(f"prior_std needs {len(names)} values (one per free coefficient), "
                                       f"got shape {p.shape}")
    bad = [n for n, v in zip(names, p) if not (np.isfinite(v) and v > 0)]
    if bad:
        raise IdentifiabilityError(f"prior standard deviation must be positive and finite for {bad}")
    return p


def _twin_note(terms, members) -> str:
    fac = {t.name: dict(t.factors) for t in terms}
    eqs = {t.name: tuple(e for e, _ in t.eqs) for t in terms}
    sig = lambda n, air: tuple(sorted((AIR_WATER.get(f, f) if air else f, p) for f, p in fac[n].items()))  # noqa: E731
    if len({sig(n, False) for n in members}) == 1 and len({eqs[n] for n in members}) == 1:
        return "identical regressors in the same equation: no trial can separate them"
    if len({sig(n, True) for n in members}) == 1 and len({eqs[n] for n in members}) == 1:
        return ("aerodynamic/hydrodynamic twins: the same monomial of the air- and water-relative "
                "velocities, which coincide without wind")
    return "their output sensitivities are (nearly) collinear in these trials"


def _fmt_combo(names, c) -> str:
    parts = []
    for n, w in zip(names, c):
        if abs(w) < 1e-9:
            continue
        sgn = "-" if w < 0 else "+"
        mag = "" if abs(abs(w) - 1.0) < 5e-3 else f"{abs(w):.3g} "
        parts.append(f"{sgn} {mag}{n}")
    s = " ".join(parts)
    return s[2:] if s.startswith("+ ") else s


def analyse(model, trials, free=None, prior_std=None, result=None, noise_std=None, r_max: float = 0.3,
            collinear: float = 1e-4, stride: int = 1, max_step_s: float = 0.1,
            link: float = 0.3, blocks: list | None = None, initial_state: str = "estimated",
            residual_noise: bool = True, sensitivity_method: str = "forward") -> Identifiability:
    """Identifiability of the free coefficients from ``trials`` (TrialLogs).

    model: the MMG model to linearise about (``result.model`` if a result is given);
    free: names estimated (default: result.free or all); prior_std: dict / array over free
    (default: result.prior_std, else 20% of each coefficient); noise_std: per-channel measurement
    noise (SI) overriding DEFAULT_NOISE_STD; r_max: largest posterior/prior std of an identified
    coefficient or combination; collinear: singular value of the unit-column sensitivity below
    which a direction is structurally unresolved; stride/max_step_s: re-simulation sampling;
    blocks: the trials' sensitivities from ``sensitivity_blocks`` (same free, prior and
    initial_state), if known; initial_state: "estimated" (default: each trial's initial state
    is a nuisance, as the estimators treat it) or "known" (taken from the first sample);
    residual_noise: use the residual level for channels the model misses by more than
    RESIDUAL_MARGIN times their noise (see ``sensitivity_blocks``; noted in ``notes``);
    sensitivity_method: "forward" (default: forward sensitivity equations) or "fd" (finite
    differences of whole re-simulations, the original path)."""
    if result is not None:
        model = result.model
        free = list(result.free) if free is None else free
        if prior_std is None and getattr(result, "prior_std", None) is not None:
            ps = np.asarray(result.prior_std, dtype=float)
            prior_std = ps if ps.shape == (len(free),) else ps[[list(result.names).index(n) for n in free]]
    names_all = list(model.coefficient_names)
    notes = []
    if free is None:
        free = names_all
        if prior_std is None:      # a zero coefficient has no scale for a default prior: held
            free = [n for n in names_all if model.coefficients[n] != 0.0]
            if len(free) < len(names_all):
                notes.append("held at 0 (no prior scale): " + ", ".join(n for n in names_all if n not in free))
    free = list(free)
    unknown = [n for n in free if n not in names_all]
    if unknown:
        raise IdentifiabilityError(f"unknown coefficient(s) {unknown}")
    if not trials:
        raise IdentifiabilityError("no trials given")
    if initial_state not in INITIAL_STATES:
        raise IdentifiabilityError(f"initial_state must be one of {INITIAL_STATES}, got {initial_state!r}")
    fidx = [names_all.index(n) for n in free]
    if (prior_std is not None and not isinstance(prior_std, dict) and len(free) != len(names_all)
            and np.shape(prior_std) == (len(names_all),)):
        prior_std = np.asarray(prior_std, dtype=float)[fidx]     # given over all coefficients
    p = _prior_array(model, free, prior_std)
    if blocks is None:
        factors: list = []
        blocks = sensitivity_blocks(model, trials, free, p, noise_std, stride, max_step_s, initial_state,
                                    residual_noise, factors, method=sensitivity_method)
        for k, (lg, rho) in enumerate(zip(trials, factors)):
            big = {ch: r for ch, r in rho.items() if r > RESIDUAL_MARGIN}
            if big:
                meta = getattr(lg, "meta", {}) or {}
                name = meta.get("name") or meta.get("manoeuvre") or f"trial {k}"
                notes.append(f"{name}: the model's re-simulation misses "
                             + ", ".join(f"{ch} by {r:.3g}x" for ch, r in big.items())
                             + " the assumed noise std (model or discretisation error, or noise larger than "
                             "assumed); the analysis takes that residual level as the noise of those channels")
        residual_levels = factors if residual_noise else None
    elif len(blocks) != len(trials):
        raise IdentifiabilityError("need one sensitivity block per trial")
    else:
        residual_levels = None
    channels = sorted({c for lg in trials for c in measured_channels(lg)})
    nsamp = sum(len(lg.t) for lg in trials)   # sample times (a channel may have fewer: rates)
    Sz = np.concatenate(blocks, axis=0)
    n = len(free)
    _, s, Vt = np.linalg.svd(Sz, full_matrices=False)
    V = Vt.T
    s_full = np.zeros(n)
    s_full[:len(s)] = s
    post_z = (V / (1.0 + s_full ** 2)) @ V.T
    cov = p[:, None] * post_z * p[None, :]
    pstd = np.sqrt(np.diag(cov))
    corr = cov / np.outer(pstd, pstd)
    ratio = pstd / p
    # structural confounding: near-null directions of the unit-column sensitivity (scale-free)
    cn = np.linalg.norm(Sz, axis=0)
    cn_safe = np.where(cn > 0, cn, 1.0)
    Sn = Sz / cn_safe
    _, sn, Vnt = np.linalg.svd(Sn, full_matrices=False)
    sn_full = np.zeros(n)
    sn_full[:len(sn)] = sn
    Vn = Vnt.T
    V0 = Vn[:, sn_full < collinear]
    P0 = V0 @ V0.T
    in_null = (np.diag(P0) > 0.05) & (cn > 0)
    d = np.sqrt(np.maximum(np.diag(P0), 1e-300))
    Pn = np.abs(P0) / np.outer(d, d)
    members = [j for j in range(n) if in_null[j]]
    seen, comps = set(), []
    for j in members:
        if j in seen:
            continue
        stack, comp = [j], []
        seen.add(j)
        while stack:
            a = stack.pop()
            comp.append(a)
            for b in members:
                if b not in seen and Pn[a, b] > link:
                    seen.add(b)
                    stack.append(b)
        comps.append(sorted(comp))
    theta_free = (np.asarray(result.theta, dtype=float)[[list(result.names).index(nm) for nm in free]]
                  if result is not None else model.theta[fidx].copy())
    cov_est = cov
    if result is not None and getattr(result, "cov", None) is not None:
        rc = np.asarray(result.cov, dtype=float)
        if rc.shape == (len(result.names), len(result.names)) and len(result.names) != n:
            ri = [list(result.names).index(nm) for nm in free]
            cov_est = rc[np.ix_(ri, ri)]
        elif rc.shape == (n, n):
            cov_est = rc
    status = {nm: ("identified" if ratio[j] <= r_max else "not identified") for j, nm in enumerate(free)}
    groups = []
    terms = model.terms
    for comp in comps:
        gnames = [free[j] for j in comp]
        if len(comp) == 1:
            status[gnames[0]] = "not identified"     # no sensitivity of its own
            continue
        Nth = p[comp, None] * V0[comp, :] / cn_safe[comp, None]   # unresolved directions, theta coords
        Uq, sq, _ = np.linalg.svd(Nth, full_matrices=True)
        m = min(max(int(round(float(np.trace(P0[np.ix_(comp, comp)])))), 1), len(comp))
        null_basis = Uq[:, :m]
        comb_basis = Uq[:, m:]                       # orthogonal complement: identifiable functionals
        combos = []
        for c in comb_basis.T:
            c = c / c[np.argmax(np.abs(c))]
            c = np.where(np.abs(c) < 1e-6, 0.0, c)
            est = float(c @ theta_free[comp])
            sd = float(math.sqrt(max(c @ cov_est[np.ix_(comp, comp)] @ c, 0.0)))
            sd_lin = float(math.sqrt(max(c @ cov[np.ix_(comp, comp)] @ c, 0.0)))
            sd_prior = float(math.sqrt(np.sum((c * p[comp]) ** 2)))
            combos.append({"weights": dict(zip(gnames, c.tolist())), "expression": _fmt_combo(gnames, c),
                           "estimate": est, "std": sd, "posterior_over_prior": sd_lin / sd_prior,
                           "informed": bool(sd_lin / sd_prior <= r_max)})
        cols = Sn[:, comp]
        G = np.abs(cols.T @ cols)
        np.fill_diagonal(G, 0.0)
        informed = any(c["informed"] for c in combos)
        for nm in gnames:
            status[nm] = "combination" if informed else "not identified"
        groups.append({"members": gnames, "combinations": combos, "informed": informed,
                       "unresolved_directions": [dict(zip(gnames, (v / v[np.argmax(np.abs(v))]).tolist()))
                                                 for v in null_basis.T],
                       "max_sensitivity_cosine": float(G.max()), "note": _twin_note(terms, gnames)})
    if nsamp < 50:
        notes.append(f"only {nsamp} samples in all: the linearised statistics are rough")
    return Identifiability(free, theta_free, p, pstd, cov, corr, ratio, s_full, V, status, groups,
                           r_max, collinear, sn_full, nsamp, channels, notes, initial_state, residual_levels)
