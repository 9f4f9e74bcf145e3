"""Trial logs turned into the arrays the estimators use, and validation of the input.

Every estimator works on ``TrialData``: the measured channels present in the log, in the
filter's order (u, v, r, psi, x, y), the actual controls and the wind, with the log's own
time base (trials may differ in length and sample rate; steps may even vary inside a trial).
Bad input raises ``IdentificationError`` naming the trial and the time; doubtful input
(constant channels, no excitation, gaps) is returned as warnings that end in the result.
"""
from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field

import numpy as np

from sim.triallog import TrialLog, fill_gaps
from sim.units import DEG

from .errors import IdentificationError

# Filter order of the measured channels and their index in the filter's dynamic state.
CHANNELS = ("u", "v", "r", "psi", "x", "y")
STATE_INDEX = {name: i for i, name in enumerate(CHANNELS)}

# Prior std of a trial's unknown initial state around its estimate from the first samples, in
# units of each channel's measurement-noise std (ident.output_error fits it with this prior;
# ident.identifiability marginalises it out with the same one).
INITIAL_STATE_STD_FACTOR = 10.0
MIN_SAMPLES = 20          # fewer samples than this: IdentificationError
MIN_DURATION_S = 10.0     # shorter than this: IdentificationError
# A trial is "not excited" when both of these peak-to-peak ranges are below their limits.
EXCITATION_RUDDER_RAD = 0.5 * DEG
EXCITATION_YAW_RATE = 0.05 * DEG
# A measured channel whose peak-to-peak range is below this (in its SI unit) is constant.
CONSTANT_RANGE = {"u": 1e-6, "v": 1e-9, "r": 1e-9, "psi": 1e-9, "x": 1e-6, "y": 1e-6}


@dataclass
class TrialData:
    """One trial as arrays: t (N,) s; meas (N, m) the measured channels ``channels`` (SI, in
    CHANNELS order, psi unwrapped), NaN where a channel has no sample at that time (sensors at
    different rates: every estimator uses only the samples there are); controls (N, 4); wind
    (N, 2), finite everywhere."""

    name: str
    t: np.ndarray
    channels: tuple
    meas: np.ndarray
    controls: np.ndarray
    wind: np.ndarray
    meta: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    digest: str = ""
    excited: bool = True

    def __len__(self) -> int:
        return len(self.t)

    @property
    def has_positions(self) -> bool:
        return "x" in self.channels

    def channel(self, name: str) -> np.ndarray | None:
        return self.meas[:, self.channels.index(name)] if name in self.channels else None

    @property
    def observed(self) -> np.ndarray:
        """(N, m) bool: where each measured channel has a sample."""
        return np.isfinite(self.meas)

    @property
    def complete(self) -> bool:
        return bool(np.all(np.isfinite(self.meas)))

    def filled_channel(self, name: str) -> np.ndarray | None:
        """The channel with its gaps linearly interpolated (held at the ends)."""
        a = self.channel(name)
        return None if a is None else fill_gaps(self.t, a)

    @property
    def max_rudder(self) -> float:
        return float(np.max(np.abs(self.controls[:, 0])))

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])


def as_trial_log(obj, k: int = 0) -> TrialLog:
    """A TrialLog from a TrialLog or a ``sim.integrate.Trajectory`` (anything with t, x (N,6),
    u (N,4), wind (N,2))."""
    if isinstance(obj, TrialLog):
        return obj
    if hasattr(obj, "x") and np.ndim(getattr(obj, "x")) == 2 and hasattr(obj, "wind"):
        return TrialLog.from_trajectory(obj)
    raise IdentificationError(f"trial {k}: expected a TrialLog (sim.triallog) or a Trajectory, "
                              f"got {type(obj).__name__}")


def trial_name(log: TrialLog, k: int) -> str:
    meta = log.meta or {}
    for key in ("name", "file", "source", "manoeuvre"):
        if meta.get(key):
            return f"{k}:{meta[key]}"
    return f"trial{k}"


def _digest(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    return h.hexdigest()[:16]


def prepare_trial(obj, k: int = 0) -> TrialData:
    """Validate one trial and turn it into ``TrialData`` (raises IdentificationError)."""
    log = as_trial_log(obj, k)
    name = trial_name(log, k)
    t = np.asarray(log.t, dtype=float)
    n = len(t)
    if n < MIN_SAMPLES or (n and t[-1] - t[0] < MIN_DURATION_S):
        dur = float(t[-1] - t[0]) if n else 0.0
        raise IdentificationError(f"the log is too short: {n} samples over {dur:.1f} s; the minimum "
                                  f"is {MIN_SAMPLES} samples and {MIN_DURATION_S:g} s", trial=name)
    if not np.all(np.isfinite(t)):
        i = int(np.argmin(np.isfinite(t)))
        raise IdentificationError(f"time is not finite at sample {i}", trial=name)
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.argmax(dt <= 0))
        raise IdentificationError(f"time is not strictly increasing at sample {i + 1}", trial=name,
                                  time_s=float(t[i + 1]))
    channels = tuple(c for c in CHANNELS if getattr(log, c, None) is not None)
    if not channels:
        raise IdentificationError("the log has no measured channel (u, v, r, heading, x, y)", trial=name)
    meas = np.column_stack([np.asarray(getattr(log, c), dtype=float) for c in channels])
    controls = np.asarray(log.controls(), dtype=float)
    wind = np.asarray(log.wind(), dtype=float)
    labels = ["rudder", "pitch_p", "pitch_s", "bow", "wind_speed", "wind_from"]
    allv = np.column_stack([controls, wind])
    bad = ~np.isfinite(allv)
    if bad.any():
        i, j = map(int, np.argwhere(bad)[0])
        raise IdentificationError(f"input {labels[j]!r} is not a finite number (NaN or inf) at sample "
                                  f"{i}; controls and wind need a value at every sample", trial=name,
                                  time_s=float(t[i]))
    # a measured channel: NaN is "no sample at this time"; inf is an error; at least 2 samples
    if np.any(np.isinf(meas)):
        i, j = map(int, np.argwhere(np.isinf(meas))[0])
        raise IdentificationError(f"channel {channels[j]!r} is infinite at sample {i}", trial=name,
                                  time_s=float(t[i]))
    ok = np.isfinite(meas)
    for j, c in enumerate(channels):
        if np.count_nonzero(ok[:, j]) < 2:
            raise IdentificationError(f"channel {c!r} has {np.count_nonzero(ok[:, j])} samples; a measured "
                                      "channel needs at least 2 (leave it out if it was not measured)",
                                      trial=name)
    for a, b in (("x", "y"), ("u", "v")):
        if a in channels and np.any(ok[:, channels.index(a)] != ok[:, channels.index(b)]):
            i = int(np.argmax(ok[:, channels.index(a)] != ok[:, channels.index(b)]))
            raise IdentificationError(f"channels {a!r} and {b!r} must be sampled together; sample {i} has one "
                                      "without the other", trial=name, time_s=float(t[i]))
    if "psi" in channels:
        j = channels.index("psi")
        meas[ok[:, j], j] = np.unwrap(meas[ok[:, j], j])
    warnings = []
    for j, c in enumerate(channels):
        col = meas[ok[:, j], j]
        if np.ptp(col) < CONSTANT_RANGE[c]:
            warnings.append(f"trial {name!r}: channel {c!r} is constant ({col[0]:.6g}); it carries "
                            "no information about the motion")
    if "u" not in channels and "x" not in channels:
        warnings.append(f"trial {name!r}: neither velocities (u, v) nor positions (x, y) are measured; "
                        "the surge and sway terms are informed only through the heading")
    med = float(np.median(dt))
    if dt.max() > 5.0 * med:
        i = int(np.argmax(dt))
        warnings.append(f"trial {name!r}: a gap of {dt[i]:.2f} s at t={t[i]:.2f} s (median step "
                        f"{med:.3f} s)")
    r = meas[:, channels.index("r")] if "r" in channels else None
    if r is not None:
        r = r[np.isfinite(r)]
    elif "psi" in channels:
        j = channels.index("psi")
        r = np.gradient(meas[ok[:, j], j], t[ok[:, j]])
    excited = not (np.ptp(controls[:, 0]) < EXCITATION_RUDDER_RAD
                   and (r is None or np.ptp(r) < EXCITATION_YAW_RATE))
    if not excited:
        warnings.append(f"trial {name!r} has no excitation (rudder and yaw rate nearly constant, e.g. a "
                        "straight run): it informs the surge (X) terms at most")
    return TrialData(name=name, t=t, channels=channels, meas=meas, controls=controls, wind=wind,
                     meta=dict(log.meta or {}), warnings=warnings + list(log.warnings or []),
                     digest=_digest(t, meas, controls, wind), excited=excited)


def prepare_trials(trials) -> list[TrialData]:
    """Validate a list of trials (TrialLog or Trajectory); raises IdentificationError."""
    if isinstance(trials, (TrialLog, TrialData)) or hasattr(trials, "wind"):
        trials = [trials]
    try:
        trials = list(trials)
    except TypeError:
        raise IdentificationError(f"trials must be a list of TrialLog, got {type(trials).__name__}") from None
    if not trials:
        raise IdentificationError("no trials given")
    out = [t if isinstance(t, TrialData) else prepare_trial(t, k) for k, t in enumerate(trials)]
    return out


def body_velocity_from_positions(t, x, y, psi0: float, fit_s: float, side: str = "right") -> tuple[float, float]:
    """(u, v) at the start from straight-line fits of the positions over their samples in the first
    ``fit_s`` seconds (``start_fit``), rotated into the body axes with the heading psi0 (a log with
    positions but no velocities)."""
    xd, yd = start_fit(t, x, fit_s, side=side)[1], start_fit(t, y, fit_s, side=side)[1]
    c, s_ = math.cos(psi0), math.sin(psi0)
    return float(xd * c + yd * s_), float(-xd * s_ + yd * c)


def start_fit(t, a, fit_s: float, min_samples: int = 3, side: str = "right") -> tuple[float, float] | None:
    """(value at t[0], slope) of a straight-line fit of channel ``a`` over its samples in the
    first ``fit_s`` seconds (``side`` "right": up to and including t[0] + fit_s, "left":
    before it; at least ``min_samples`` of them, taking later ones when the window has fewer;
    NaN marks a missing sample); (its value, 0) with one sample, None with none."""
    t = np.asarray(t, dtype=float)
    ok = np.nonzero(np.isfinite(a))[0]
    if ok.size == 0:
        return None
    if ok.size == 1:
        return float(a[ok[0]]), 0.0
    k = max(min(min_samples, ok.size), int(np.searchsorted(t[ok], t[0] + fit_s, side=side)))
    sel = ok[:k]
    slope, value = np.polyfit(t[sel] - t[0], np.asarray(a, dtype=float)[sel], 1)
    return float(value), float(slope)


# growth of an unmeasured-at-the-start channel's uncertainty per second of age of its first sample
_START_DRIFT = {"u": 1.0, "v": 1.0, "r": 1.0 * DEG, "psi": 5.0 * DEG, "x": 30.0, "y": 30.0}


def initial_dynamic_state(trial: TrialData, nd: int) -> tuple[list, list]:
    """First estimate of the filter's dynamic state (u, v, r, psi[, x, y]) and its variance
    from the first samples: measured values where present (None: the variance is the channel's
    measurement noise; a channel whose first sample comes later starts from that sample with a
    variance grown by its age), otherwise finite differences of the positions / heading
    (velocities), or zero with a wide variance."""
    t = trial.t
    k = min(len(t) - 1, 5)
    h = t[k] - t[0]
    x0 = [0.0] * nd
    var = [0.0] * nd
    wide = (10.0 ** 2, 5.0 ** 2, (5.0 * DEG) ** 2, (math.pi) ** 2, 1e4, 1e4)
    for c in CHANNELS[:nd]:
        i = STATE_INDEX[c]
        col = trial.channel(c)
        if col is None:
            var[i] = wide[i]
        elif math.isfinite(col[0]):
            x0[i], var[i] = float(col[0]), None
        else:
            j = int(np.argmax(np.isfinite(col)))
            x0[i] = float(col[j])
            var[i] = min(wide[i] if i < 4 else math.inf, (_START_DRIFT[c] * (t[j] - t[0])) ** 2) or None
    if trial.channel("u") is None and trial.channel("x") is not None:
        psi = x0[3]
        x, y = trial.channel("x"), trial.channel("y")
        if trial.complete:
            xd = (x[k] - x[0]) / h
            yd = (y[k] - y[0]) / h
            x0[0] = xd * math.cos(psi) + yd * math.sin(psi)
            x0[1] = -xd * math.sin(psi) + yd * math.cos(psi)
        else:                      # positions at their own rate: a fit over their first samples
            x0[0], x0[1] = body_velocity_from_positions(t, x, y, psi, 0.5)
        var[0] = var[1] = 1.0
    if trial.channel("r") is None and trial.channel("psi") is not None:
        psi = trial.channel("psi")
        if trial.complete:
            x0[2] = float((psi[k] - psi[0]) / h)
        else:
            x0[2] = start_fit(t, psi, 0.5)[1]
        var[2] = (1.0 * DEG) ** 2
    return x0, var
