"""``identify``: the one entry point of the identification package.

    identify(trials, method="ekf" | "ls" | "oe", options=None, progress=None, cancel=None,
             base_model=None) -> IdentificationResult

trials: TrialLogs (sim.triallog) or Trajectories, of any lengths and sample rates.
options: a dict (or IdentifyOptions) -- see ident.options.IdentifyOptions (a pydantic model: the
one schema of the options) for every key, its type, bounds and default.
progress(fraction 0..1, message) is called at least every 0.5 % of the work and finally with
1.0; cancel (anything with ``is_set()``, e.g. threading.Event) is checked at the same points
and stops the run with ident.errors.Cancelled.  base_model: the MMGModel that gives the
structure, the constants, the initial guess and the values of the coefficients not freed
(default: sim's default model file).

EKF schedule (method "ekf"): with ``staged`` (not the default) and at least two trials, stage 1
estimates the linear coefficients (terms of degree one in the motion variables, no |.|) from
the mildest excited trial (smallest rudder), stage 2 all free coefficients from the other
trials, the linear ones starting from the stage-1 posterior (mean and covariance) -- the
seed's batch scheme (section 3.2).  Without staging (default; or with one trial) one joint
stage runs over all trials.  Each stage makes ``passes`` passes over its trials; between passes the
estimate is carried and the coefficient covariance is re-inflated to the stage's prior
(``between_passes="reinflate"``, default: the last pass sees every sample once, so its
covariance is not over-confident) or carried (``"carry"``: counts the data again each pass).
With ``smoother`` the last pass is followed by a Rauch-Tung-Striebel smoother of the states.
"""
from __future__ import annotations

import math
import time

import numpy as np

from sim.mmg import MMGModel

from . import lsq, output_error
from .data import CHANNELS, prepare_trials
from .ekf import AugmentedEKF
from .errors import Cancelled, IdentificationError
from .noise import estimate as noise_estimate
from .options import (COEFFICIENT_NAMES, DEFAULT_MEAS_STD, IdentifyOptions,  # noqa: F401 (ident.api's names)
                      options_error_text)
from .result import IdentificationResult

METHODS = ("ekf", "ls", "oe")
DATA_ERRORS = (np.linalg.LinAlgError, FloatingPointError, OverflowError, ZeroDivisionError, ValueError)
"""What numbers out of range raise in numpy / scipy: identify reports them as IdentificationError
(which trial, when known) -- a job that fails on its data says what in the data was wrong."""


NIS_WARN_FACTOR = 10.0    # mean NIS on the last pass above this many times its expectation m
LEVEL_WARN = 3.0          # a channel's mean y^2 / S above this (its innovations 1.7x their expected size)


def nis_warnings(history) -> list:
    """Warnings for the trials whose mean normalised innovation squared on the EKF's last pass
    is far above its expectation (the mean number of channels per update m): the model (structure,
    fixed coefficients) or the noise settings do not match those data, so the estimates and
    their intervals are not to be trusted even though the filter did not diverge; and for those
    with a channel whose innovations' mean y^2 / S is above LEVEL_WARN (its innovations larger
    than model and noise allow), naming the channels.  A few channels high and the rest near 1
    points at those sensors (noise, place on the craft, time base)."""
    if not history:
        return []
    out = []
    for tr in history[-1]["trials"]:
        m, nis = tr.get("nis_expected", len(tr["channels"])), tr["nis_mean"]
        if math.isfinite(nis) and nis > NIS_WARN_FACTOR * m:
            out.append(f"EKF, trial {tr['name']}: mean normalised innovation {nis:.3g} on the last pass for "
                       f"{m:.3g} channels per sample (expected about {m:.3g}): the model or the noise settings (meas_std, "
                       "state_q) do not match these data; treat the estimates and their intervals with caution")
        lv = tr.get("innovation_levels") or {}
        high = {c: v for c, v in lv.items() if v > LEVEL_WARN}
        if high:
            rest = ", ".join(f"{c} {v:.2g}" for c, v in lv.items() if c not in high)
            hint = ("check those channels' noise (meas_std), a sensor away from the CG (metadata gnss_offset_m, "
                    "velocity_offset_m) or their time base" if rest else
                    "the model (structure, fixed coefficients) or the noise settings do not fit these data")
            out.append(f"EKF, trial {tr['name']}: the innovations of {', '.join(high)} are "
                       + ", ".join(f"{v:.2g}" for v in high.values())
                       + " times their expected variance on the last pass (1 when model and noise fit"
                       + (f"; {rest}" if rest else "") + f"): {hint}")
    return out


def is_linear(term) -> bool:
    """A term of degree at most one in the motion variables (u, v, r, beta, delta and the
    air-relative ua, va), with no absolute value; Pd (known dynamic pressure) counts 0."""
    degree = 0
    for f, p in term.factors:
        if f in ("av", "ava", "adelta"):
            return False
        if f != "Pd":
            degree += p
    return degree <= 1


# What each stage costs, measured (python -m bench.ident_stage_costs: CPU seconds on the project's
# 2-core machine, compiled EKF; the standard zig-zags, default model): the progress of identify is
# the fraction of this predicted time that is done, so the bar moves in proportion to the time.
STAGE_COST_S = {
    # loading the compiled code and the first calls, once a process: measured 1.0 s, weighted 0 --
    # one call that cannot report on its way, so its share would be one jump of the bar (the tests
    # ask for a report at least every 1 % of the work); the bar says "loading" meanwhile
    "start": 0.0,
    "ekf_sample_pass": 76e-6,    # one EKF step (a sample, a pass)
    "ls_sample": 48e-6,          # equation-error least squares, per sample
    "oe_sample_eval": 331e-6,    # output error, per sample and evaluation (residuals and Jacobian)
    "analysis_sample": 41e-6,    # the identifiability analysis, per sample
}


def stage_work(samples: int, method: str, opts, use_ekf: bool, use_ls: bool) -> dict:
    """Predicted seconds of each stage of ``identify`` (STAGE_COST_S): the weights of its progress."""
    c = STAGE_COST_S
    ekf = samples * opts.passes * c["ekf_sample_pass"] if use_ekf else 0.0
    start = c["start"] if use_ekf else 0.0
    return {"start": start, "ekf": ekf, "ls": samples * c["ls_sample"] if use_ls else 0.0,
            "oe": samples * opts.oe_max_nfev * c["oe_sample_eval"] if method == "oe" else 0.0,
            "analysis": samples * c["analysis_sample"] if opts.identifiability else 0.0}


class _Progress:
    """Monotone progress in 0..1 over ``total`` units of work; checks cancel on every call."""

    def __init__(self, progress, cancel, total: float):
        self.cb, self.cancel, self.total, self.done, self.last = progress, cancel, max(total, 1e-9), 0.0, -1.0

    def check(self):
        if self.cancel is not None and self.cancel.is_set():
            raise Cancelled("identification cancelled")

    def report(self, done: float, message: str):
        self.check()
        self.done = max(self.done, min(done, self.total))
        f = self.done / self.total
        if self.cb is not None and f > self.last:
            self.last = f
            self.cb(float(min(f, 1.0)), message)

    def finish(self, message="done"):
        if self.cb is not None:
            self.cb(1.0, message)


# ----------------------------------------------------------------------------------------

def identify(trials, method: str = "ekf", options=None, progress=None, cancel=None,
             base_model=None) -> IdentificationResult:
    try:
        return _identify(trials, method, options, progress, cancel, base_model)
    except (IdentificationError, Cancelled):
        raise
    except DATA_ERRORS as e:
        raise IdentificationError(f"the {method} computation failed on these trials' data ({type(e).__name__}: "
                                  f"{e}); check the logs for values far beyond a craft's motion") from e


def _identify(trials, method, options, progress, cancel, base_model) -> IdentificationResult:
    t_start = time.perf_counter()
    if method not in METHODS:
        raise IdentificationError(f"unknown method {method!r}; use one of {list(METHODS)}")
    opts = IdentifyOptions.from_any(options).check_method(method)
    if base_model is None:
        from sim.modelfile import default_model
        base_model = default_model()
    if not isinstance(base_model, MMGModel):
        raise IdentificationError(f"base_model must be an MMGModel (sim.mmg), got {type(base_model).__name__}")
    logs = list(trials) if isinstance(trials, (list, tuple)) else [trials]
    data = prepare_trials(logs)
    names = tuple(base_model.coefficient_names)
    warnings = []
    extra = {}
    if opts.noise == "estimate":
        est, notes = noise_estimate(data, DEFAULT_MEAS_STD)
        given = dict(opts.meas_std)
        opts = opts.model_copy(update={"meas_std": {**est, **given}})
        extra["noise"] = {"method": "estimated from the trials (ident.noise)", "estimated": est,
                          "given": given, "used": {**DEFAULT_MEAS_STD, **opts.meas_std}}
        warnings += notes
    else:                       # is the noise assumed as large as the logs' own? (too small: intervals too narrow)
        from .noise import check as noise_check
        _, notes = noise_check(data, {**DEFAULT_MEAS_STD, **opts.meas_std}, DEFAULT_MEAS_STD)
        warnings += notes
    if opts.outliers == "reject":
        from .outliers import reject, without
        data, found, notes = reject(data, DEFAULT_MEAS_STD, threshold=opts.outlier_threshold)
        warnings += notes
        if found:
            extra["outliers"] = {str(k): v for k, v in found.items()}
            logs = without(logs, found)
    if opts.free is None:       # all, except zeros without a prior std (no scale to start from)
        held = [n for n, v in zip(names, base_model.theta) if v == 0.0 and n not in opts.prior_std]
        if held:
            warnings.append(f"{held} are 0 in the base model and have no prior_std: held at 0 (give "
                            "options['prior_std'] to estimate them)")
        free_names = tuple(n for n in names if n not in held)
    else:
        free_names = tuple(opts.free)
    unknown = [n for n in free_names if n not in names]
    if unknown:
        raise IdentificationError(f"unknown coefficient(s) in 'free': {unknown}; the structure "
                                  f"{base_model.structure} has {list(names)}")
    if not free_names:
        raise IdentificationError("no free coefficients: 'free' is empty")
    if len(set(free_names)) != len(free_names):
        raise IdentificationError("'free' lists a coefficient twice")
    free = np.array([names.index(n) for n in free_names])
    base = base_model.theta.copy()
    prior_std = np.array([float(opts.prior_std[n]) if n in opts.prior_std else opts.prior_fraction * abs(base[i])
                          for n, i in zip(free_names, free)])
    zero = [n for n, s in zip(free_names, prior_std) if not s > 0]
    if zero:
        raise IdentificationError(f"coefficient(s) {zero} have an initial guess of 0, so prior_fraction gives "
                                  "no prior std: set options['prior_std'] for them")
    warnings += [w for tr in data for w in tr.warnings]
    excited = [tr for tr in data if tr.excited]
    lateral = [n for n, i in zip(free_names, free) if np.any(base_model.W[1:, i] != 0)]
    if not excited and lateral:
        raise IdentificationError("no trial has excitation (rudder and yaw rate nearly constant in every "
                                  f"trial), so the sway and yaw coefficients {lateral[:4]}"
                                  f"{'...' if len(lateral) > 4 else ''} cannot be identified; add a zig-zag "
                                  "or a turning circle, or free only surge (X) terms")
    samples = sum(len(tr) for tr in data)
    use_ekf = method == "ekf" or (method == "oe" and opts.oe_start == "ekf")
    use_ls = method == "ls" or (method == "oe" and opts.oe_start == "ls") or opts.initial == "ls"
    w = stage_work(samples, method, opts, use_ekf, use_ls)
    prog = _Progress(progress, cancel, sum(w.values()))
    ekf_work, ident_work = w["ekf"], w["analysis"]
    prog.report(0.0, f"{method}: {len(data)} trial(s), {samples} samples, {len(free)} free coefficients")

    history = []
    cov_f = None
    if use_ls:
        r = lsq.fit_trials(base_model, data, free, base[free] if opts.ls_prior else None,
                           prior_std if opts.ls_prior else None, opts.ls_window_s)
        theta, cov_f = r.theta, r.cov
        extra["ls"] = {"cond": r.cond, "sigma_XYN": r.sigma.tolist(), "rows": r.n_rows, "rank": r.rank}
        if r.rank < len(free):
            warnings.append(f"least squares: the design matrix has rank {r.rank} < {len(free)} free "
                            f"coefficients (condition number {r.cond:.3g}): some are confounded and keep "
                            "their prior split")
        prog.report(prog.done + w["ls"], "least squares done")
    else:
        theta = base.copy()
    if method == "ekf" or (method == "oe" and opts.oe_start == "ekf"):
        theta, cov_f, history, smoothed = _run_ekf(base_model, data, free, theta, prior_std, opts, prog,
                                                   warnings, w["start"], ekf_work)
        if smoothed:
            extra["smoothed"] = smoothed
        warnings += nis_warnings(history)
    if method == "oe":
        done0 = prog.done

        def oe_prog(f, msg):
            prog.report(done0 + f * w["oe"], msg)

        theta, cov_f, info = output_error.fit(base_model.with_coefficients(theta), data, free, theta,
                                              base[free], prior_std, {**DEFAULT_MEAS_STD, **opts.meas_std},
                                              opts.oe_max_nfev, opts.hold, opts.max_substep, oe_prog, cancel,
                                              opts.control_delay_s, calibrate=tuple(opts.calibrate))
        extra["oe"] = info
        if info.get("segment_s"):
            warnings.append(f"output error: the start does not fly open loop over whole trials; fitted on "
                            f"{info['segment_s']:g} s segments, each with its own initial state")
        if info["status"] == 0:
            warnings.append(f"output error stopped at the evaluation limit ({opts.oe_max_nfev}); raise "
                            "oe_max_nfev for a converged fit")
    n = len(names)
    cov = np.zeros((n, n))
    cov[np.ix_(free, free)] = 0.5 * (cov_f + cov_f.T)
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    ps_full = np.zeros(n)
    ps_full[free] = prior_std
    for n_, i in zip(free_names, free):
        if std[i] > 0.9 * ps_full[i]:
            warnings.append(f"{n_}: not informed by these trials (posterior std {std[i] / ps_full[i]:.2f} of the "
                            "prior); its value stays near the initial guess")
    model = base_model.with_coefficients(theta, name=f"{base_model.name}-{method}")
    trials_info = [{"name": tr.name, "hash": tr.digest, "samples": len(tr), "duration_s": tr.duration,
                    "channels": list(tr.channels), "max_rudder_deg": math.degrees(tr.max_rudder),
                    "channel_samples": {c: int(k) for c, k in zip(tr.channels, tr.observed.sum(axis=0))},
                    "excited": tr.excited} for tr in data]
    result = IdentificationResult(model=model, names=names, theta=theta, std=std, cov=cov,
                                  prior_std=ps_full, free=free_names, method=method, warnings=warnings,
                                  history=history, options=opts.to_dict(), trials=trials_info, extra=extra,
                                  base_theta=base)
    if opts.identifiability:
        prog.report(prog.done, "identifiability analysis")
        result.identifiability = _identifiability(model, logs, free_names, prior_std, result, opts, warnings)
        prog.report(prog.done + ident_work, "identifiability analysis done")
    prog.check()
    result.elapsed_s = time.perf_counter() - t_start
    prog.finish(f"{method}: done in {result.elapsed_s:.1f} s")
    return result


def _identifiability(model, logs, free_names, prior_std, result, opts, warnings):
    try:
        from . import identifiability
    except ImportError:
        return None
    try:
        noise = {**DEFAULT_MEAS_STD, **opts.meas_std}
        out = identifiability.analyse(model, logs, list(free_names), prior_std, result, noise_std=noise)
        return method_statuses(out.to_dict(), result)
    except Cancelled:
        raise
    except Exception as e:  # noqa: BLE001 - the estimate stands; say why the analysis is missing
        warnings.append(f"identifiability analysis failed: {type(e).__name__}: {e}")
        return None


def method_statuses(d: dict, result) -> dict:
    """The analysis's statuses, with "identified" lowered to "not identified" where the method's
    own estimate is not determined: the Fisher information of the trials assumes an exact model
    and white measurement noise, while e.g. the EKF's process noise (state_q) discounts the data,
    so a coefficient the trials could fix may still end near its prior in this estimate."""
    names = list(result.names)
    for k, n in enumerate(d["names"]):
        if d["status"].get(n) != "identified":
            continue
        i = names.index(n)
        ps = float(result.prior_std[i])
        r = float(result.std[i]) / ps if ps > 0 else 0.0
        if r > d["r_max"]:
            d["status"][n] = "not identified"
            d["notes"].append(f"{n}: the trials could determine it (Fisher information: posterior/prior std "
                              f"{d['posterior_over_prior'][k]:.2f}) but this {result.method} estimate did not (its "
                              f"posterior/prior std {r:.2f}): reported as not identified")
    return d


def _stages(model, data, free, opts, warnings):
    if not opts.staged or len(data) < 2:
        return [("joint", free, data)]
    lin = np.array([i for i in free if is_linear(model.terms[i])], dtype=int)
    excited = [tr for tr in data if tr.excited]
    if len(lin) == 0 or len(lin) == len(free) or not excited:
        return [("joint", free, data)]
    mild = min(excited, key=lambda tr: tr.max_rudder)
    rest = [tr for tr in data if tr is not mild]
    return [("linear", lin, [mild]), ("all", free, rest)]


def _run_ekf(model, data, free, theta, prior_std, opts, prog, warnings, start_work=0.0, pass_work=None):
    """The EKF stages and passes; progress: ``start_work`` once the filter's code is loaded, then
    ``pass_work`` spread over the samples of every pass (default: one unit a sample)."""
    settings = opts.filter_settings()
    stages = _stages(model, data, free, opts, warnings)
    names = model.coefficient_names
    samples_all = sum(len(tr) for _, _, trs in stages for tr in trs) * opts.passes
    per = (pass_work / samples_all) if pass_work else 1.0
    total_done = prog.done
    loaded = False
    history, smoothed = [], {}
    cov_prev, idx_prev = None, None
    for si, (stage, sfree, strials) in enumerate(stages):
        pos = {int(i): j for j, i in enumerate(free)}
        scale = prior_std[[pos[int(i)] for i in sfree]]
        ekf = AugmentedEKF(model, sfree, theta, scale, settings)
        if not loaded:
            prog.report(total_done, "EKF: loading the compiled filter")
            ekf.warm()
            total_done += start_work
            prog.report(total_done, "EKF: compiled filter loaded")
            loaded = True
        Pzz0 = np.eye(len(sfree))
        if cov_prev is not None:         # coefficients estimated before: their posterior as prior
            where = {int(i): j for j, i in enumerate(idx_prev)}
            common = [(a, where[int(i)]) for a, i in enumerate(sfree) if int(i) in where]
            for a, pa in common:
                for b, pb in common:
                    Pzz0[a, b] = cov_prev[pa, pb] / (scale[a] * scale[b])
        ekf.Pzz = Pzz0.copy()
        for p in range(opts.passes):
            if p > 0 and opts.between_passes == "reinflate":
                ekf.Pzz = Pzz0.copy()
            last = si == len(stages) - 1 and p == opts.passes - 1
            rec = {"stage": stage, "pass": p + 1, "trials": []}
            for tr in strials:
                base_done = total_done
                every = max(1, int(prog.total / per / 200))
                msg = f"EKF {stage} stage, pass {p + 1}/{opts.passes}, {tr.name}"

                def tick(k, base_done=base_done, msg=msg):
                    prog.report(base_done + k * per, msg)

                try:
                    run = ekf.run_trial(tr, tick=tick, tick_every=every, smoother=last and opts.smoother,
                                        hist_every=max(1, len(tr) // 100))
                except IdentificationError:
                    raise
                except DATA_ERRORS as e:   # the numbers of this trial broke the filter: say so, and where
                    raise IdentificationError(f"the filter failed on this trial's data ({type(e).__name__}: "
                                              f"{e}); values far beyond a craft's motion?", trial=tr.name) from None
                if not np.all(np.isfinite(ekf.theta)):
                    raise IdentificationError("the filter diverged: the coefficient estimates are not finite after "
                                              "this trial", trial=tr.name)
                total_done += len(tr) * per
                prog.report(total_done, msg)
                ev = max(1, len(tr) // 100)
                rec["trials"].append({
                    "name": tr.name, "nis_mean": run.nis_mean, "nis_expected": run.nis_expected,
                    "innovation_levels": run.levels,
                    "channels": list(tr.channels),
                    "nis_t": tr.t[1::ev].tolist(), "nis": run.nis[::ev].tolist(),
                    "t": run.t_hist.tolist(),
                    "theta": {names[i]: (theta[i] + scale[j] * run.z_hist[:, j]).tolist()
                              for j, i in enumerate(sfree)}})
                if run.smoothed is not None:
                    smoothed[tr.name] = {"t": tr.t.tolist(),
                                         **{c: run.smoothed[:, k].tolist() for k, c in enumerate(CHANNELS[:run.smoothed.shape[1]])},
                                         **{c + "_std": run.smoothed_std[:, k].tolist()
                                            for k, c in enumerate(CHANNELS[:run.smoothed.shape[1]])}}
            th = ekf.theta
            sd = ekf.theta_std
            rec["theta"] = {names[i]: float(th[i]) for i in sfree}
            rec["std"] = {names[i]: float(sd[j]) for j, i in enumerate(sfree)}
            history.append(rec)
        # passes of this stage over fewer samples than planned: keep the progress honest
        total_done = max(total_done, prog.done)
        theta = ekf.theta
        cov_prev, idx_prev = ekf.theta_cov, np.asarray(sfree)
    # the last stage holds every free coefficient (joint, or stage 2 = all free)
    if not np.array_equal(np.sort(idx_prev), np.sort(free)):
        raise AssertionError("internal: the last EKF stage must hold every free coefficient")
    order = [list(idx_prev).index(i) for i in free]
    cov = cov_prev[np.ix_(order, order)]
    return theta, cov, history, smoothed
