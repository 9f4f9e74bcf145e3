"""Measurement noise estimated from the trial logs themselves (option ``noise="estimate"``).

The filter's R, the output error's weights and the identifiability analysis all need each
channel's noise standard deviation; a wrong one makes every interval wrong (too wide or,
worse, too narrow).  A log's noise is estimated from its third differences

    d_k = y_{k+3} - 3 y_{k+2} + 3 y_{k+1} - y_k,      var(d) = 20 sigma^2 for white noise,

which remove any signal up to a quadratic in time; the rest of a smooth manoeuvre's signal is
of order y''' dt^3 (a few 1e-5 of the noise at 10 Hz here).  The spread is taken robustly
(1.4826 times the median absolute deviation, so a rudder step's kink or an outlier does not
count) over every trial of the set (the same sensors), using only triples of equal sample
steps.  What it measures is the white part of the noise: a slowly wandering error (a GPS
random walk, a compass bias) is not seen.  A channel whose estimate is below a floor gets the
floor and a note: ``floor_fraction`` of the default std (noise-free data), or the rounding noise
q / sqrt(12) of a quantised log (q its resolution, the smallest step between samples), which
third differences of a slow signal on a grid (mostly zero) would miss.
"""
from __future__ import annotations

import math

import numpy as np

from .data import CHANNELS, TrialData

D3_VAR = 20.0                # var(third difference) / sigma^2 for white noise
MAD_TO_STD = 1.482602218505602
FLOOR_FRACTION = 1e-3        # of the default std (sim.noise.NoiseModel): a noise-free log's R
MIN_DIFFERENCES = 30


def third_differences(tr: TrialData, channel: str) -> np.ndarray:
    """The channel's third differences over runs of equal sample steps (empty if absent); a
    channel that misses samples (sensors at different rates) is taken at its own samples."""
    y = tr.channel(channel)
    if y is None:
        return np.empty(0)
    t = tr.t
    ok = np.isfinite(y)
    if not ok.all():
        y, t = y[ok], t[ok]
    if len(y) < 4:
        return np.empty(0)
    h = np.diff(t)
    same = (np.abs(h[1:-1] - h[:-2]) <= 1e-6 * h[:-2]) & (np.abs(h[2:] - h[:-2]) <= 1e-6 * h[:-2])
    d = y[3:] - 3.0 * y[2:-1] + 3.0 * y[1:-2] - y[:-3]
    return d[same & np.isfinite(d)]


def quantum(trials: list, channel: str) -> float:
    """The smallest non-zero step between consecutive samples of the channel (the resolution of
    a quantised log, whose rounding noise is quantum / sqrt(12); tiny for continuous data)."""
    q = math.inf
    for tr in trials:
        y = tr.channel(channel)
        if y is not None:
            y = y[np.isfinite(y)]
        if y is not None and len(y) > 1:
            d = np.abs(np.diff(y))
            d = d[d > 0]
            if d.size:
                q = min(q, float(d.min()))
    return 0.0 if math.isinf(q) else q


def estimate(trials: list, defaults: dict, floor_fraction: float = FLOOR_FRACTION,
             measured: set | None = None) -> tuple[dict, list]:
    """({channel: std (SI)} for the channels measured in any trial, notes).  ``measured``, if
    given, receives the channels whose value is a measurement (not the default for too few
    samples, not the floor)."""
    std, notes = {}, []
    for ch in CHANNELS:
        if not any(ch in tr.channels for tr in trials):
            continue
        d = np.concatenate([third_differences(tr, ch) for tr in trials])
        floor = max(floor_fraction * defaults[ch], quantum(trials, ch) / math.sqrt(12.0))
        if d.size < MIN_DIFFERENCES:
            std[ch] = defaults[ch]
            notes.append(f"noise of {ch}: too few equally spaced samples ({d.size} differences) to estimate; "
                         "the default is used")
            continue
        s = MAD_TO_STD * float(np.median(np.abs(d - np.median(d)))) / math.sqrt(D3_VAR)
        if not s > floor:
            notes.append(f"noise of {ch}: none measurable (estimate {s:.3g}; noise-free or coarsely quantised "
                         f"data), set to {floor:.3g} ({floor_fraction:g} of the default)")
            s = floor
        elif measured is not None:
            measured.add(ch)
        std[ch] = s
    return std, notes


CHECK_FACTOR = 2.0   # a logged noise this many times the assumed one gets a warning (ident.api.identify)


def check(trials: list, used: dict, defaults: dict, factor: float = CHECK_FACTOR) -> tuple[dict, list]:
    """Whether the noise the estimators assume (``used``) is as large as the logs' own: ({channel:
    estimate} of the channels measured, warnings for those whose estimate is more than ``factor``
    times the assumed std -- there the standard deviations and intervals come out too narrow)."""
    from .report import _UNITS

    seen: set = set()
    est, _ = estimate(trials, defaults, measured=seen)
    warnings = []
    for ch in CHANNELS:
        if ch in seen and est[ch] > factor * used[ch]:
            unit, k = _UNITS[ch]
            warnings.append(f"measurement noise of {ch}: the logs' own is about {est[ch] * k:.3g} {unit} (ident.noise), "
                            f"{est[ch] / used[ch]:.1f} times the {used[ch] * k:.3g} {unit} assumed, so the standard "
                            "deviations and intervals are too narrow; give meas_std or use noise 'estimate'")
    return {c: est[c] for c in seen}, warnings
