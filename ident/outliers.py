"""Outliers in the measured channels (a GNSS multipath jump, a dropped gyro word), found and left out.

A sample is an outlier when it is further from what its neighbours say (the median of the
straight lines through the symmetric pairs of samples around it, over ``window_s`` on the
channel's own samples: see ``find``) than ``threshold`` times the channel's scale: the larger of
the robust spread of those residuals (1.4826 x their median absolute deviation) and the
channel's default measurement-noise std (sim.noise.NoiseModel: 0.5 m, 0.2 deg, 0.1 deg/s,
0.05 m/s), so a noise-free or very quiet log is not cut at its own curvature.  With the default
threshold of 8, a position jump beyond 4 m, a heading spike beyond 1.6 deg, a yaw-rate spike beyond
0.8 deg/s or a velocity spike beyond 0.4 m/s is an outlier; Gaussian noise at the assumed level
practically never is (P(|z| > 8) is 1e-15).

Left out means: that channel has no sample there (NaN in the trial data), exactly as a channel
logged at a lower rate (ident.data), so every estimator and the identifiability analysis skip it.
x and y go together, and u and v.  When more than ``max_fraction`` of a channel's samples would go,
the channel is not touched and a warning says so: that many are not outliers but a log (or a noise
setting) to look at.
"""
from __future__ import annotations

import numpy as np

MAD_TO_STD = 1.482602218505602
WINDOW_S = 1.0
THRESHOLD = 8.0
MAX_FRACTION = 0.02
PAIRS = {"x": "y", "y": "x", "u": "v", "v": "u"}


def find(t, y, floor: float, window_s: float = WINDOW_S, threshold: float = THRESHOLD) -> np.ndarray:
    """(N,) bool: the samples of channel ``y`` (NaN: no sample) further than threshold x
    max(robust spread, floor) from what their neighbours say.

    What the neighbours say: for each pair of samples j before and j after (j = 1..w, on the
    channel's own samples, w covering ``window_s`` each side and at least 3), the straight line
    between them evaluated at the sample's time; the median of those w predictions.  A straight
    line is exact for a trend (a track at speed, a heading in a steady turn) and one bad
    neighbour spoils only one of the w pairs.  Samples with fewer than 3 pairs (the first and last
    ones) are not judged."""
    y = np.asarray(y, dtype=float)
    out = np.zeros(len(y), dtype=bool)
    ok = np.nonzero(np.isfinite(y))[0]
    if ok.size < 7:
        return out
    ys, ts = y[ok], np.asarray(t, dtype=float)[ok]
    n = ys.size
    h = float(np.median(np.diff(ts)))
    w = max(3, int(round(window_s / h))) if h > 0 else 3
    w = min(w, (n - 1) // 2)
    pred = np.full((n, w), np.nan)
    k = np.arange(n)
    for j in range(1, w + 1):
        a, b = k - j, k + j
        v = (a >= 0) & (b < n)
        ka, kb, kk = a[v], b[v], k[v]
        f = (ts[kk] - ts[ka]) / (ts[kb] - ts[ka])
        pred[kk, j - 1] = ys[ka] + f * (ys[kb] - ys[ka])
    judged = np.count_nonzero(np.isfinite(pred), axis=1) >= 3
    e = np.zeros(n)
    e[judged] = ys[judged] - np.nanmedian(pred[judged], axis=1)
    ej = e[judged]
    spread = MAD_TO_STD * float(np.median(np.abs(ej - np.median(ej)))) if ej.size else 0.0
    out[ok[judged & (np.abs(e) > threshold * max(spread, floor))]] = True
    return out


def outlier_rows(t, columns: dict, floors: dict, window_s: float = WINDOW_S, threshold: float = THRESHOLD,
                 max_fraction: float = MAX_FRACTION) -> tuple[dict, dict]:
    """The outliers of one trial's measured channels ``columns`` ({channel: (N,) array, NaN: no
    sample}): ({channel: sorted sample indices} to leave out, {channel: (count, samples)} of the
    channels where more than ``max_fraction`` would go and none is left out).  x and y, u and v
    go together."""
    bad = {c: find(t, a, floors[c], window_s, threshold) for c, a in columns.items()}
    for c in list(bad):
        p = PAIRS.get(c)
        if p in bad:
            bad[c] = bad[c] | bad[p]
    rows, refused = {}, {}
    for c, m in bad.items():
        n_bad, n_have = int(m.sum()), int(np.isfinite(columns[c]).sum())
        if not n_bad:
            continue
        if n_bad > max_fraction * n_have or n_have - n_bad < 2:
            refused[c] = (n_bad, n_have)
        else:
            rows[c] = np.nonzero(m)[0].tolist()
    return rows, refused


def _notes(name, t, rows, refused, threshold, max_fraction) -> list:
    out = [f"trial {name!r}: channel {c!r} has {n} of {have} samples beyond {threshold:g} times its noise from "
           f"what their neighbours say: more than {100 * max_fraction:g} %, so none is left out; check the log "
           "and the noise settings" for c, (n, have) in refused.items()]
    for c, r in rows.items():
        if c in ("y", "v") and PAIRS[c] in rows:
            continue
        label = f"{c}, {PAIRS[c]}" if c in PAIRS and PAIRS[c] in rows else c
        times = ", ".join(f"{t[i]:.1f}" for i in r[:5]) + (" ..." if len(r) > 5 else "")
        out.append(f"trial {name!r}: {len(r)} outlier sample{'s' if len(r) != 1 else ''} of {label} left out "
                   f"(t = {times} s): beyond {threshold:g} times the channel's noise from what the neighbouring "
                   "samples say")
    return out


def reject(data: list, floors: dict, window_s: float = WINDOW_S, threshold: float = THRESHOLD,
           max_fraction: float = MAX_FRACTION) -> tuple[list, dict, list]:
    """Leave the outliers out of every trial (ident.data.TrialData): (new TrialData list, {trial
    index: {channel: [sample indices]}}, warnings)."""
    import dataclasses

    out, found, warnings = [], {}, []
    for k, tr in enumerate(data):
        cols = {c: tr.meas[:, j] for j, c in enumerate(tr.channels)}
        rows, refused = outlier_rows(tr.t, cols, floors, window_s, threshold, max_fraction)
        warnings += _notes(tr.name, tr.t, rows, refused, threshold, max_fraction)
        if rows:
            found[k] = rows
            meas = tr.meas.copy()
            for c, r in rows.items():
                meas[r, tr.channels.index(c)] = np.nan
            tr = dataclasses.replace(tr, meas=meas)
        out.append(tr)
    return out, found, warnings


def without(logs: list, found: dict) -> list:
    """The trial logs (sim.triallog.TrialLog) with the samples ``reject`` found set to NaN (for the
    analyses that work on logs: identifiability, advice)."""
    out = []
    for k, lg in enumerate(logs):
        rows = found.get(k) or found.get(str(k))
        if not rows:
            out.append(lg)
            continue
        ch = {}
        for c, r in rows.items():
            a = np.array(getattr(lg, c), dtype=float)
            a[np.asarray(r, dtype=int)] = np.nan
            ch[c] = a
        out.append(lg.copy(**ch))
    return out


def clean_log(log, floors: dict, threshold: float = THRESHOLD, max_fraction: float = MAX_FRACTION):
    """One trial log (sim.triallog.TrialLog) with its outliers set to NaN, as ``reject`` does for
    the trial data: (log, number of samples left out per channel)."""
    rows, _ = outlier_rows(log.t, {c: np.asarray(getattr(log, c), dtype=float) for c in log.channels}, floors,
                           threshold=threshold, max_fraction=max_fraction)
    if not rows:
        return log, {}
    return without([log], {0: rows})[0], {c: len(r) for c, r in rows.items()}
