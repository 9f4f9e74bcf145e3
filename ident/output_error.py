"""Output-error (simulation-error) refinement with scipy.optimize.least_squares.

For candidate coefficients the MMG model is simulated over every whole trial, open loop,
through the logged controls and wind (the same RK4 propagation and control hold as the
EKF, ident.ekf.rk4), from an initial state estimated from the trial's first second.  The
residuals are the measured channels minus the simulated ones divided by their noise std
(heading differences wrapped to (-pi, pi]); a Gaussian prior on the free coefficients
(mean: the base values, std: prior_std) adds one residual per coefficient, so directions
the data does not inform stay at the prior.  Parameters are scaled as in the EKF
(theta = theta0 + prior_std * z).  The covariance is (J_d^T J_d / s^2 + J_p^T J_p)^-1 from the
data rows J_d and the prior rows J_p of the Jacobian at the solution, with the data's residual
variance s^2 = |r_d|^2 / (data residuals - parameters) (close to 1 when the noise std is right):
a misfit inflates what the data say, never the prior, so an uninformed coefficient keeps its
prior std.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .data import INITIAL_STATE_STD_FACTOR, STATE_INDEX, TrialData, body_velocity_from_positions, start_fit
from .options import CALIBRATION_NAMES
from .ekf import DEFAULT_MEAS_STD, _sub_inputs, hold_inputs, make_param_deriv, rk4, substeps, trial_delay
from .errors import Cancelled, IdentificationError


def initial_state(trial: TrialData, fit_s: float = 1.0) -> list:
    """(u, v, r, psi, x, y) at the first sample: a straight-line fit over the first fit_s
    seconds of each measured channel's samples (noise averaged out; ident.data.start_fit, which
    takes a channel logged at a lower rate over its first samples); unmeasured ones from the
    kinematics or zero."""
    t = trial.t
    s = [0.0] * 6
    for c in trial.channels:
        s[STATE_INDEX[c]] = (start_fit(t, trial.channel(c), fit_s, side="left") or (0.0, 0.0))[0]
    if "u" not in trial.channels and "x" in trial.channels:
        s[0], s[1] = body_velocity_from_positions(t, trial.channel("x"), trial.channel("y"), s[3], fit_s,
                                                  side="left")
    if "r" not in trial.channels and "psi" in trial.channels:
        s[2] = start_fit(t, trial.channel("psi"), fit_s, side="left")[1]
    return s


def simulate_trial(fp, theta, trial: TrialData, s0, hold: str = "linear", max_substep: float = 0.1,
                   delay: float | None = None):
    """Open-loop simulation (N, 6) of (u, v, r, psi, x, y) at the trial's samples, with the
    EKF's propagation (same RK4, control hold and delay)."""
    th = list(theta)
    t = trial.t.tolist()
    d = trial_delay(trial, delay) if hold == "linear" else 0.0
    cs, cm, ce, ws, wm, we = hold_inputs(trial, hold, d)
    C, W = trial.controls, trial.wind
    nsubs = substeps(trial, hold, max_substep)
    out = np.empty((len(t), 6))
    s = list(s0)
    out[0] = s
    for k in range(1, len(t)):
        h = t[k] - t[k - 1]
        nsub = nsubs[k]
        if nsub == 1:
            s = rk4(fp, s, cs[k - 1], cm[k - 1], ce[k - 1], ws[k - 1], wm[k - 1], we[k - 1], th, h)
        else:
            for j in range(nsub):
                a, b, c, wa, wb, wc = _sub_inputs(C[k - 1], C[k], W[k - 1], W[k], j, nsub, hold, d / h, C[max(0, k - 2)], h)
                s = rk4(fp, s, a, b, c, wa, wb, wc, th, h / nsub)
        if not (abs(s[0]) < 1e3 and abs(s[1]) < 1e3 and abs(s[2]) < 50.0):
            out[k:] = np.nan
            break
        out[k] = s
    return out


def simulate_sensitivities(lin, fp, WsM, theta, trial: TrialData, s0, hold: str = "linear",
                           max_substep: float = 0.1, delay: float | None = None):
    """Open-loop simulation (N, 6) of (u, v, r, psi, x, y) with its sensitivities to the
    scaled free coefficients, Sz (N, 6, nf), and to the initial state, S0 (N, 6, 6).

    Forward sensitivity recursion with the EKF's discrete transition (ident.ekf):
    Sz <- F Sz + G, S0 <- F S0, F = I + h A + h^2/2 A^2, G = (h I + h^2/2 A) B, A and B
    from the EKF's generated linearisation at the simulated state (a second-order
    approximation of the RK4 map's own derivative: Gauss-Newton steps stay good and the
    residuals themselves are exact)."""
    th = list(theta)
    t = trial.t.tolist()
    N, nf = len(t), WsM.shape[1]
    d = trial_delay(trial, delay) if hold == "linear" else 0.0
    cs, cm, ce, ws, wm, we = hold_inputs(trial, hold, d)
    nsubs = substeps(trial, hold, max_substep)
    C, W = trial.controls, trial.wind
    out = np.empty((N, 6))
    Sz = np.zeros((N, 6, nf))
    S0 = np.zeros((N, 6, 6))
    s = list(s0)
    out[0] = s
    S0[0] = np.eye(6)
    I6 = np.eye(6)
    B = np.zeros((6, nf))
    for k in range(1, N):
        h = t[k] - t[k - 1]
        nsub = nsubs[k]
        hs = h / nsub
        sz, s0k = Sz[k - 1], S0[k - 1]
        for j in range(nsub):
            if nsub == 1:
                a, b, c, wa, wb, wc = cs[k - 1], cm[k - 1], ce[k - 1], ws[k - 1], wm[k - 1], we[k - 1]
            else:
                a, b, c, wa, wb, wc = _sub_inputs(C[k - 1], C[k], W[k - 1], W[k], j, nsub, hold, d / h, C[max(0, k - 2)], h)
            f, A, phi = lin(s[0], s[1], s[2], s[3], a, wa, th)
            A = np.array(A).reshape(6, 6)
            np.multiply(WsM, np.asarray(phi)[_FREE_CACHE[id(WsM)]], out=B[:3])
            H = hs * I6 + (0.5 * hs * hs) * A
            F = I6 + H @ A
            sz = F @ sz + H @ B
            s0k = F @ s0k
            s = rk4(fp, s, a, b, c, wa, wb, wc, th, hs, f)
        if not (abs(s[0]) < 1e3 and abs(s[1]) < 1e3 and abs(s[2]) < 50.0 and math.isfinite(s[3])):
            out[k:] = np.nan
            break
        out[k], Sz[k], S0[k] = s, sz, s0k
    return out, Sz, S0


_FREE_CACHE: dict = {}


def segments(trial: TrialData, seg_s: float) -> list:
    """The trial cut into consecutive pieces of about seg_s seconds (a short tail joins the
    last piece); each piece gets its own initial state in the fit (multiple shooting)."""
    t = trial.t
    if t[-1] - t[0] <= 1.5 * seg_s:
        return [trial]
    edges = list(np.searchsorted(t, np.arange(t[0], t[-1], seg_s)))[1:]
    if t[-1] - t[edges[-1]] < 0.5 * seg_s:
        edges = edges[:-1]
    out, a = [], 0
    for b in [*edges, len(t)]:
        out.append(dataclasses.replace(trial, name=f"{trial.name}[{t[a]:.0f}-{t[b - 1]:.0f} s]",
                                       t=t[a:b], meas=trial.meas[a:b], controls=trial.controls[a:b],
                                       wind=trial.wind[a:b], warnings=[]))
        a = b
    return out


def fit(model, trials, free, theta_start, prior_mean, prior_std, meas_std=None, max_nfev: int = 30,
        hold: str = "linear", max_substep: float = 0.1, progress=None, cancel=None, delay=None,
        initial_std_factor: float = INITIAL_STATE_STD_FACTOR, segment_s: float | None = None,
        calibrate: tuple = ()):
    """Refine the free coefficients by output error.

    Parameters: the scaled coefficients z (theta = prior_mean + prior_std z, prior N(0, 1))
    and, per trial, the initial state (u, v, r, psi, x, y) = estimate + meas_std * q with a
    wide prior q ~ N(0, initial_std_factor^2) (a wrong initial state would otherwise be
    absorbed by the coefficients).  Jacobian: analytic forward sensitivities
    (simulate_sensitivities).  Returns (theta (n,), cov (nf, nf) of the free coefficients,
    info dict: cost, cost_start, nfev, njev, status, message, s2, residual_rms, segment_s).

    segment_s: fit on pieces of this length, each with its own initial state (None: whole
    trials).  When the start does not fly over whole trials (the open-loop simulation leaves
    the physical range, as an unstable or extrapolating model does), the fit falls back to
    segments of 120, 60, then 30 s and says so in info["segment_s"].

    calibrate: sensor parameters fitted with the coefficients, shared by all trials (the same
    sensors): "gnss_offset" (the antenna's place, forward and starboard of the CG [m], prior
    N(0, 10 m)) and/or "heading_bias" (the compass reads psi + b [rad], prior N(0, 2 deg)); the
    predicted positions are those of the antenna (sim.sensors.sensor_position) and the predicted
    heading psi + b.  Their estimates and standard deviations are in info["calibration"]."""
    for seg in ([segment_s] if segment_s else [None, 120.0, 60.0, 30.0]):
        pieces = list(trials) if seg is None else [p for tr in trials for p in segments(tr, seg)]
        try:
            th, cov, info = _fit(model, pieces, free, theta_start, prior_mean, prior_std, meas_std, max_nfev,
                                 hold, max_substep, progress, cancel, delay, initial_std_factor, calibrate)
        except _StartDiverges:
            if seg == 30.0 or segment_s:
                raise IdentificationError("the starting coefficients give a diverging simulation even over "
                                          f"{seg or 'whole'} s segments; output error needs a start that "
                                          "flies (use method 'ekf' or 'ls' first)") from None
            continue
        info["segment_s"] = seg
        return th, cov, info


class _StartDiverges(Exception):
    pass


CALIBRATIONS = {"gnss_offset": (("gnss_fwd_m", 10.0), ("gnss_stbd_m", 10.0)),
                "heading_bias": (("heading_bias_rad", math.radians(2.0)),)}
if tuple(CALIBRATIONS) != CALIBRATION_NAMES:       # the options' names (ident.options) are these
    raise ImportError(f"ident.output_error.CALIBRATIONS {tuple(CALIBRATIONS)} != ident.options.CALIBRATION_NAMES")


def _fit(model, trials, free, theta_start, prior_mean, prior_std, meas_std, max_nfev, hold, max_substep,
         progress, cancel, delay, initial_std_factor, calibrate=()):
    from .ekf import make_linearise

    free = np.asarray(free, dtype=int)
    nf = len(free)
    meas_std = {**DEFAULT_MEAS_STD, **(meas_std or {})}
    fp = make_param_deriv(model)
    lin = make_linearise(model, 6)
    theta = model.theta.copy()
    scale = np.asarray(prior_std, dtype=float)
    Mx, My, Jz = model.mass_matrix_diag()
    WsM = model.W[:, free] * scale[None, :] / np.array([Mx, My, Jz])[:, None]
    _FREE_CACHE.clear()
    _FREE_CACHE[id(WsM)] = free
    prior_mean = np.asarray(prior_mean, dtype=float)
    z0 = (np.asarray(theta_start)[free] - prior_mean) / scale
    nt = len(trials)
    s_est = [np.array(initial_state(tr)) for tr in trials]
    s_scale = np.array([meas_std[c] for c in ("u", "v", "r", "psi", "x", "y")])
    cols = [[STATE_INDEX[c] for c in tr.channels] for tr in trials]
    sig = [np.array([meas_std[c] for c in tr.channels]) for tr in trials]
    ipsi = [tr.channels.index("psi") if "psi" in tr.channels else -1 for tr in trials]
    obs = [tr.observed for tr in trials]             # (N, m): a channel may miss samples (rates)
    n_obs = sum(int(o.sum()) for o in obs)           # the data residuals that count
    n_data = sum(len(tr) * len(tr.channels) for tr in trials)   # rows (0 where no sample)
    unknown = [c for c in calibrate if c not in CALIBRATIONS]
    if unknown:
        raise IdentificationError(f"calibrate: unknown sensor parameter(s) {unknown}; known: {list(CALIBRATIONS)}")
    cal = [pc for c in CALIBRATIONS if c in calibrate for pc in CALIBRATIONS[c]]
    ncal, c0 = len(cal), nf + 6 * nt                  # the calibration parameters come last in p
    cal_scale = np.array([sc for _, sc in cal])
    k_gnss = next((i for i, (n, _) in enumerate(cal) if n == "gnss_fwd_m"), None)
    k_bias = next((i for i, (n, _) in enumerate(cal) if n == "heading_bias_rad"), None)
    npar = nf + 6 * nt + ncal
    n_res = n_data + npar
    calls = {"n": 0}
    expected = max(1, max_nfev)
    cache = {}

    def evaluate(p):
        key = p.tobytes()
        if key in cache:
            return cache[key]
        if cancel is not None and cancel.is_set():
            raise Cancelled("output-error fit cancelled")
        calls["n"] += 1
        if progress is not None:
            progress(min(1.0, calls["n"] / expected), f"output error: simulation {calls['n']}")
        z = p[:nf]
        th = theta.copy()
        th[free] = prior_mean + scale * z
        cv = cal_scale * p[c0:]                      # calibration values (SI)
        res, jac = [], np.zeros((n_res, npar))
        row = 0
        for i, (tr, c, sg, ip) in enumerate(zip(trials, cols, sig, ipsi)):
            if i and progress is not None:            # finer steps: within one evaluation, per piece
                if cancel is not None and cancel.is_set():
                    raise Cancelled("output-error fit cancelled")
                progress(min(1.0, (calls["n"] - 1 + i / nt) / expected),
                         f"output error: simulation {calls['n']}, {tr.name}")
            q = p[nf + 6 * i: nf + 6 * i + 6]
            s0 = s_est[i] + s_scale * q
            sim, Sz, S0 = simulate_sensitivities(lin, fp, WsM, th, tr, s0, hold, max_substep, delay)
            Jc = np.zeros((len(tr), 6, ncal))           # d prediction / d calibration value
            if ncal:
                sim, Sz, S0 = sim.copy(), Sz.copy(), S0.copy()
                psi = sim[:, 3]
                cp, sp = np.cos(psi), np.sin(psi)
                if k_gnss is not None:                  # the antenna's track (sim.sensors.sensor_position)
                    fwd, stbd = cv[k_gnss], cv[k_gnss + 1]
                    dx, dy = -fwd * sp - stbd * cp, fwd * cp - stbd * sp     # d (x_a, y_a) / d psi
                    for S in (Sz, S0):
                        S[:, 4] += dx[:, None] * S[:, 3]
                        S[:, 5] += dy[:, None] * S[:, 3]
                    sim[:, 4] += fwd * cp - stbd * sp
                    sim[:, 5] += fwd * sp + stbd * cp
                    Jc[:, 4, k_gnss], Jc[:, 5, k_gnss] = cp, sp
                    Jc[:, 4, k_gnss + 1], Jc[:, 5, k_gnss + 1] = -sp, cp
                if k_bias is not None:                  # the compass reads psi + b
                    sim[:, 3] += cv[k_bias]
                    Jc[:, 3, k_bias] = 1.0
            ob = obs[i]
            dlt = sim[:, c] - np.where(ob, tr.meas, 0.0)
            if ip >= 0:
                dlt[:, ip] = np.angle(np.exp(1j * dlt[:, ip]))
            dlt = dlt / sg
            bad = ~np.isfinite(dlt)
            dlt[bad] = 1e6               # a diverging candidate: large, finite residuals
            dlt[~ob] = 0.0               # no sample: no residual
            m = len(c)
            res.append(dlt.ravel())
            Jz = (Sz[:, c, :] / sg[None, :, None]) * ob[:, :, None]
            J0 = ((S0[:, c, :] * s_scale[None, None, :]) / sg[None, :, None]) * ob[:, :, None]
            Jz, J0 = Jz.reshape(-1, nf), J0.reshape(-1, 6)
            Jz[~np.isfinite(Jz)] = 0.0
            J0[~np.isfinite(J0)] = 0.0
            n = len(tr) * m
            jac[row:row + n, :nf] = Jz
            jac[row:row + n, nf + 6 * i: nf + 6 * i + 6] = J0
            if ncal:
                Jcc = ((Jc[:, c, :] * cal_scale[None, None, :]) / sg[None, :, None]) * ob[:, :, None]
                jac[row:row + n, c0:] = np.nan_to_num(Jcc.reshape(-1, ncal))
            row += n
        res.append(z)                                    # coefficient prior
        res.append(p[nf:c0] / initial_std_factor)        # initial-state prior
        res.append(p[c0:])                               # calibration prior N(0, cal_scale^2)
        jac[row:row + nf, :nf] = np.eye(nf)
        jac[row + nf:row + nf + 6 * nt, nf:c0] = np.eye(6 * nt) / initial_std_factor
        jac[row + nf + 6 * nt:, c0:] = np.eye(ncal)
        out = (np.concatenate(res), jac)
        cache.clear()
        cache[key] = out
        return out

    p0 = np.concatenate([z0, np.zeros(6 * nt + ncal)])
    r0, _ = evaluate(p0)
    if np.any(np.abs(r0[:n_data]) >= 1e6):
        raise _StartDiverges()
    from scipy.optimize import least_squares        # here: not imported by the commands that do not fit
    sol = least_squares(lambda p: evaluate(p)[0], p0, jac=lambda p: evaluate(p)[1], max_nfev=max_nfev,
                        method="trf", x_scale=1.0)
    res, J = evaluate(sol.x)
    rd, Jd, Jp = res[:n_data], J[:n_data], J[n_data:]
    s2 = float(rd @ rd) / max(1, n_obs - npar)           # residual variance of the data (whitened)
    # the data's information scaled by s2, the priors' as given: a coefficient (or initial state)
    # the data do not inform keeps its prior std whatever s2 is
    cov_p = np.linalg.pinv(Jd.T @ Jd / max(s2, 1e-300) + Jp.T @ Jp)
    th = theta.copy()
    th[free] = prior_mean + scale * sol.x[:nf]
    cov = cov_p[:nf, :nf] * np.outer(scale, scale)
    calibration = {}
    for k, (name, sc) in enumerate(cal):
        calibration[name] = float(sc * sol.x[c0 + k])
        calibration[name + "_std"] = float(sc * math.sqrt(max(cov_p[c0 + k, c0 + k], 0.0)))
    info = {"cost": float(sol.cost), "nfev": int(sol.nfev), "njev": int(sol.njev or 0), "status": int(sol.status),
            "message": str(sol.message), "s2": float(s2),
            "residual_rms": float(np.sqrt(float(rd @ rd) / max(1, n_obs))), "cost_start": float(0.5 * r0 @ r0),
            "initial_states": [(s_est[i] + s_scale * sol.x[nf + 6 * i: nf + 6 * i + 6]).tolist()
                               for i in range(nt)], "calibration": calibration}
    return th, cov, info
