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
stage runs over all trials.  Each stage makes ``passes`` passes over its trials.  Between passes
(``between_passes``):

- ``"relinearise"`` (default): every pass after the first starts again from the stage's prior
  (z = 0, its covariance) with the model evaluated at the previous pass's estimate theta_lin
  (AugmentedEKF.linearise_at): RK4 and the Jacobians at theta_lin, the prediction linear in z
  about it, X(k|k-1) = RK4(X, theta_lin) + G (z - z_lin).  The model is linear in the
  coefficients, so such a pass is (to first order in the state) the Kalman filter of the problem
  linearised about theta_lin -- a Gauss-Newton step of the whole batch -- and its covariance counts
  each sample once.  The first pass is the plain EKF (the model at its running estimate), whose
  early samples are linearised about a still poor estimate.  With these passes (and state_q at
  its present defaults) the EKF's estimates come within about 0.1 bound of output error's on the
  same data and its reported std at the Cramer-Rao bound (python -m bench.ekf_efficiency
  --reference; bench.study_consistency for the bars over 20 seeds).
- ``"reinflate"``: the estimate carried, the coefficient covariance re-inflated to the stage's
  prior (each sample seen once by the last pass, which starts at the previous estimate).
- ``"carry"``: estimate and covariance carried (counts the data again each pass: over-confident).

With ``smoother`` the last pass is followed by a Rauch-Tung-Striebel smoother of the states.
"""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from sim.mmg import MMGModel

from . import lsq, output_error
from .accuracy import is_linear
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
# The pipeline.  ``identify`` is the sequence of its stages, each a function of its inputs that
# returns a small record of its outputs (tests/test_ident_stages.py runs each alone):
#
#   prepare      trials, method, options, base model -> Prepared (checked options, logs, TrialData)
#   noise_stage  data, options                       -> NoiseStage (options with the meas_std used)
#   outlier_stage data, logs, options                -> OutlierStage (data and logs without outliers)
#   free_set     base model, options, data           -> FreeSet (free coefficients, their prior std)
#   estimate     method, base model, data, free set  -> Estimate (theta, covariance, history), by
#                the chain of estimation_chain(method, options): ls, ekf and/or oe, each its own
#                stage (estimate_ls, estimate_ekf, estimate_oe) starting from the one before
#   assemble_result ...                              -> IdentificationResult
#   analysis_stage result, logs, free set, options   -> the identifiability analysis (or None)
#
# Each stage's warnings and extra figures are its own; identify gathers them in stage order.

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
    job = prepare(trials, method, options, base_model)
    noise = noise_stage(job.data, job.opts)
    clean = outlier_stage(job.data, job.logs, noise.opts)
    opts, data, model = noise.opts, clean.data, job.base_model
    free = free_set(model, opts, data)
    work = stage_work(sum(len(tr) for tr in data), method, opts, *uses(method, opts))
    prog = _Progress(progress, cancel, sum(work.values()))
    prog.report(0.0, f"{method}: {len(data)} trial(s), {sum(len(tr) for tr in data)} samples, "
                     f"{len(free.index)} free coefficients")
    est = estimate(method, model, data, free, opts, prog, cancel, work)
    warnings = noise.warnings + clean.warnings + free.warnings + trial_warnings(data) + est.warnings
    result = assemble_result(method, model, data, free, est, opts, warnings,
                             {**noise.extra, **clean.extra, **est.extra})
    if opts.identifiability:
        prog.report(prog.done, "identifiability analysis")
        result.identifiability, notes = analysis_stage(result, clean.logs, free, opts)
        result.warnings += notes
        prog.report(prog.done + work["analysis"], "identifiability analysis done")
    prog.check()
    result.elapsed_s = time.perf_counter() - t_start
    prog.finish(f"{method}: done in {result.elapsed_s:.1f} s")
    return result


@dataclasses.dataclass(frozen=True)
class Prepared:
    """Stage "prepare": the method and options checked, the base model, the trials as given
    (``logs``: what the analysis re-simulates) and as the estimators read them (``data``:
    ident.data.TrialData, one per log)."""
    method: str
    opts: IdentifyOptions
    base_model: MMGModel
    logs: list
    data: list


def prepare(trials, method: str = "ekf", options=None, base_model=None) -> Prepared:
    """Check the method and the options (IdentificationError naming what is wrong), take sim's
    default model where no base model is given, and read the trials (ident.data.prepare_trials)."""
    if method not in METHODS:
        raise IdentificationError(f"unknown method {method!r}; use one of {list(METHODS)}")
    opts = IdentifyOptions.from_any(options).check_method(method)
    if base_model is None:
        from sim.modelfile import default_model
        base_model = default_model()
    if not isinstance(base_model, MMGModel):
        raise IdentificationError(f"base_model must be an MMGModel (sim.mmg), got {type(base_model).__name__}")
    logs = list(trials) if isinstance(trials, (list, tuple)) else [trials]
    return Prepared(method, opts, base_model, logs, prepare_trials(logs))


@dataclasses.dataclass(frozen=True)
class NoiseStage:
    """Stage "noise": the options with the measurement noise the estimators use (``opts.meas_std``:
    the given values, completed by the trials' own estimate with noise "estimate"), its warnings,
    and with noise "estimate" extra["noise"] (estimated, given, used)."""
    opts: IdentifyOptions
    warnings: list
    extra: dict


def noise_stage(data, opts: IdentifyOptions) -> NoiseStage:
    """noise "estimate": each channel's std from the trials (ident.noise.estimate; given channels
    keep their value); noise "given": the assumed noise checked against the logs' own
    (ident.noise.check: a warning where the logs' noise is more than twice the assumed)."""
    if opts.noise == "estimate":
        est, notes = noise_estimate(data, DEFAULT_MEAS_STD)
        given = dict(opts.meas_std)
        opts = opts.model_copy(update={"meas_std": {**est, **given}})
        return NoiseStage(opts, list(notes), {"noise": {
            "method": "estimated from the trials (ident.noise)", "estimated": est, "given": given,
            "used": {**DEFAULT_MEAS_STD, **opts.meas_std}}})
    from .noise import check as noise_check
    _, notes = noise_check(data, {**DEFAULT_MEAS_STD, **opts.meas_std}, DEFAULT_MEAS_STD)
    return NoiseStage(opts, list(notes), {})


@dataclasses.dataclass(frozen=True)
class OutlierStage:
    """Stage "outliers": the trials without the rejected samples (``data`` for the estimators,
    ``logs`` for the analysis), the warnings, and extra["outliers"] ({trial index: {channel:
    rows}}) where any were found."""
    data: list
    logs: list
    warnings: list
    extra: dict


def outlier_stage(data, logs, opts: IdentifyOptions) -> OutlierStage:
    """outliers "reject": samples further than outlier_threshold times the channel's noise from
    what their neighbours say are left out (ident.outliers); "keep": nothing changes."""
    if opts.outliers != "reject":
        return OutlierStage(data, logs, [], {})
    from .outliers import reject, without
    data, found, notes = reject(data, DEFAULT_MEAS_STD, threshold=opts.outlier_threshold)
    if not found:
        return OutlierStage(data, logs, list(notes), {})
    return OutlierStage(data, without(logs, found), list(notes), {"outliers": {str(k): v for k, v in found.items()}})


@dataclasses.dataclass(frozen=True)
class FreeSet:
    """Stage "free set": the coefficients estimated (``names``; ``index`` into the base model's
    coefficient vector), the base model's values (``base``, all coefficients) and each free
    coefficient's prior std (``prior_std``, in the order of ``names``)."""
    names: tuple
    index: np.ndarray
    base: np.ndarray
    prior_std: np.ndarray
    warnings: list


def free_set(base_model: MMGModel, opts: IdentifyOptions, data) -> FreeSet:
    """``opts.free`` (default: every coefficient of the structure except those that are 0 in the
    base model and have no prior_std: no scale to start from), checked against the structure;
    prior std prior_std[name] or prior_fraction * |base value|.  IdentificationError for unknown
    or repeated names, an empty set, a zero prior std, or sway/yaw coefficients freed when no
    trial is excited."""
    names = tuple(base_model.coefficient_names)
    warnings = []
    if opts.free is None:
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
    lateral = [n for n, i in zip(free_names, free) if np.any(base_model.W[1:, i] != 0)]
    if lateral and not any(tr.excited for tr in data):
        raise IdentificationError("no trial has excitation (rudder and yaw rate nearly constant in every "
                                  f"trial), so the sway and yaw coefficients {lateral[:4]}"
                                  f"{'...' if len(lateral) > 4 else ''} cannot be identified; add a zig-zag "
                                  "or a turning circle, or free only surge (X) terms")
    return FreeSet(free_names, free, base, prior_std, warnings)


def trial_warnings(data) -> list:
    """What reading the trials found (ident.data: each TrialData's warnings), in trial order."""
    return [w for tr in data for w in tr.warnings]


def uses(method: str, opts: IdentifyOptions) -> tuple[bool, bool]:
    """(EKF runs, least squares runs) for ``method`` with these options."""
    use_ekf = method == "ekf" or (method == "oe" and opts.oe_start == "ekf")
    use_ls = method == "ls" or (method == "oe" and opts.oe_start == "ls") or opts.initial == "ls"
    return use_ekf, use_ls


def estimation_chain(method: str, opts: IdentifyOptions) -> tuple:
    """The estimators run, in order, each starting from the one before: least squares where
    the method is "ls", output error starts from it (oe_start "ls") or the EKF starts from it
    (initial "ls"); the EKF for "ekf" and for "oe" started by it; output error last for "oe"."""
    use_ekf, use_ls = uses(method, opts)
    return tuple(s for s, on in (("ls", use_ls), ("ekf", use_ekf), ("oe", method == "oe")) if on)


@dataclasses.dataclass
class Estimate:
    """What an estimation stage gives: ``theta`` (all coefficients; those not free keep the base
    values), ``cov`` (free x free, in FreeSet order; None before any estimator ran), the EKF's
    per-pass ``history``, ``extra`` figures (extra["ls"], extra["smoothed"], extra["oe"]) and
    warnings."""
    theta: np.ndarray
    cov: np.ndarray | None = None
    history: list = dataclasses.field(default_factory=list)
    extra: dict = dataclasses.field(default_factory=dict)
    warnings: list = dataclasses.field(default_factory=list)


def estimate(method: str, model: MMGModel, data, free: FreeSet, opts: IdentifyOptions, prog=None, cancel=None,
             work: dict | None = None) -> Estimate:
    """Stage "estimate": the estimators of ``estimation_chain`` in turn, from the base values;
    each one's theta and covariance replace the previous, extra figures and warnings add up.
    ``work``: each stage's share of the progress (``stage_work``)."""
    if work is None:
        work = stage_work(sum(len(tr) for tr in data), method, opts, *uses(method, opts))
    prog = prog if prog is not None else _Progress(None, cancel, sum(work.values()))
    est = Estimate(theta=free.base.copy())
    for step in estimation_chain(method, opts):
        if step == "ls":
            nxt = estimate_ls(model, data, free, opts)
            prog.report(prog.done + work["ls"], "least squares done")
        elif step == "ekf":
            nxt = estimate_ekf(model, data, free, est.theta, opts, prog, work["start"], work["ekf"])
        else:
            nxt = estimate_oe(model, data, free, est.theta, opts, prog, cancel, work["oe"])
        est = Estimate(nxt.theta, nxt.cov, nxt.history or est.history, {**est.extra, **nxt.extra},
                       est.warnings + nxt.warnings)
    return est


def estimate_ls(model: MMGModel, data, free: FreeSet, opts: IdentifyOptions) -> Estimate:
    """Equation-error least squares (ident.lsq), with the Gaussian prior rows where ls_prior."""
    r = lsq.fit_trials(model, data, free.index, free.base[free.index] if opts.ls_prior else None,
                       free.prior_std if opts.ls_prior else None, opts.ls_window_s)
    warnings = []
    if r.rank < len(free.index):
        warnings.append(f"least squares: the design matrix has rank {r.rank} < {len(free.index)} free "
                        f"coefficients (condition number {r.cond:.3g}): some are confounded and keep "
                        "their prior split")
    return Estimate(r.theta, r.cov, extra={"ls": {"cond": r.cond, "sigma_XYN": r.sigma.tolist(), "rows": r.n_rows,
                                                  "rank": r.rank}}, warnings=warnings)


def estimate_ekf(model: MMGModel, data, free: FreeSet, theta0, opts: IdentifyOptions, prog=None,
                 start_work: float = 0.0, pass_work: float | None = None) -> Estimate:
    """The augmented EKF's stages and passes from ``theta0`` (``_run_ekf``), with the warnings
    for trials whose innovations are far above their expectation (``nis_warnings``)."""
    prog = prog if prog is not None else _Progress(None, None, 1.0)
    theta, cov, history, smoothed = _run_ekf(model, data, free.index, theta0, free.prior_std, opts, prog,
                                             [], start_work, pass_work)
    return Estimate(theta, cov, history, {"smoothed": smoothed} if smoothed else {}, nis_warnings(history))


def estimate_oe(model: MMGModel, data, free: FreeSet, theta0, opts: IdentifyOptions, prog=None, cancel=None,
                work: float = 1.0) -> Estimate:
    """Output error (ident.output_error.fit) from ``theta0``, prior mean the base values."""
    prog = prog if prog is not None else _Progress(None, cancel, max(work, 1e-9))
    done0 = prog.done

    def oe_prog(f, msg):
        prog.report(done0 + f * work, msg)

    fi = free.index
    theta, cov, info = output_error.fit(model.with_coefficients(theta0), data, fi, theta0, free.base[fi],
                                        free.prior_std, {**DEFAULT_MEAS_STD, **opts.meas_std}, opts.oe_max_nfev,
                                        opts.hold, opts.max_substep, oe_prog, cancel, opts.control_delay_s,
                                        calibrate=tuple(opts.calibrate))
    warnings = []
    if info.get("segment_s"):
        warnings.append(f"output error: the start does not fly open loop over whole trials; fitted on "
                        f"{info['segment_s']:g} s segments, each with its own initial state")
    if info["status"] == 0:
        warnings.append(f"output error stopped at the evaluation limit ({opts.oe_max_nfev}); raise "
                        "oe_max_nfev for a converged fit")
    return Estimate(theta, cov, extra={"oe": info}, warnings=warnings)


def assemble_result(method: str, model: MMGModel, data, free: FreeSet, est: Estimate, opts: IdentifyOptions,
                    warnings: list, extra: dict) -> IdentificationResult:
    """Stage "result": the estimate over every coefficient of the structure (covariance and
    prior std zero outside the free set), a warning for each free coefficient the trials did not
    inform (posterior std above 0.9 of its prior), and the trials' summary."""
    names = tuple(model.coefficient_names)
    fi = free.index
    n = len(names)
    cov = np.zeros((n, n))
    cov[np.ix_(fi, fi)] = 0.5 * (est.cov + est.cov.T)
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    ps_full = np.zeros(n)
    ps_full[fi] = free.prior_std
    warnings = list(warnings)
    for n_, i in zip(free.names, fi):
        if std[i] > 0.9 * ps_full[i]:
            warnings.append(f"{n_}: not informed by these trials (posterior std {std[i] / ps_full[i]:.2f} of the "
                            "prior); its value stays near the initial guess")
    trials_info = [{"name": tr.name, "hash": tr.digest, "samples": len(tr), "duration_s": tr.duration,
                    "channels": list(tr.channels), "max_rudder_deg": math.degrees(tr.max_rudder),
                    "channel_samples": {c: int(k) for c, k in zip(tr.channels, tr.observed.sum(axis=0))},
                    "excited": tr.excited} for tr in data]
    return IdentificationResult(model=model.with_coefficients(est.theta, name=f"{model.name}-{method}"),
                                names=names, theta=est.theta, std=std, cov=cov, prior_std=ps_full, free=free.names,
                                method=method, warnings=warnings, history=est.history, options=opts.to_dict(),
                                trials=trials_info, extra=dict(extra), base_theta=free.base)


def analysis_stage(result: IdentificationResult, logs, free: FreeSet, opts: IdentifyOptions) -> tuple:
    """Stage "analysis": (ident.identifiability.analyse of the result on the logs, with its design
    probability (ident.accuracy.design: the chance that an efficient estimator meets 3 % / 15 % on
    the coefficients these trials identify, in ["design"]) and the method's own statuses
    (``method_statuses``), or None; warnings).  A failing analysis leaves the estimate standing and
    says why in a warning; Cancelled passes through."""
    try:
        from . import accuracy, identifiability
    except ImportError:
        return None, []
    try:
        noise = {**DEFAULT_MEAS_STD, **opts.meas_std}
        out = identifiability.analyse(result.model, logs, list(free.names), free.prior_std, result, noise_std=noise)
        d = out.to_dict()
        d["design"] = accuracy.design(d, result.model)
        return method_statuses(d, result), []
    except Cancelled:
        raise
    except Exception as e:  # noqa: BLE001 - the estimate stands; say why the analysis is missing
        return None, [f"identifiability analysis failed: {type(e).__name__}: {e}"]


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
            if p > 0 and opts.between_passes == "relinearise":
                ekf.linearise_at(ekf.theta)          # the previous pass's estimate
                ekf.z, ekf.Pzz = np.zeros(len(sfree)), Pzz0.copy()      # the stage's prior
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
