"""Manoeuvre metrics, the same code for simulated and for measured runs.

Zig-zag (IMO MSC.137(76) definitions): the rudder execute is the first rudder order; the
heading deviation is measured from the heading at execute; the switching angle n is the
heading deviation at which the rudder is reversed; the first (second) overshoot angle is how
far the heading deviation goes beyond n after the first (second) reversal.

Turning circle: advance (along the initial heading) and transfer (across it, positive toward
the turn) from the rudder execute point to where the heading has changed by 90 deg; tactical
diameter is the transfer at 180 deg; steady turning radius, speed, drift angle and yaw rate
over the steady part of the turn (the last full turn, at least the part beyond 180 deg).

Stopping (crash stop, coasting): from the order (the first sample) until the speed over ground
first falls below a threshold (2 kn by default): the distance run along the track (track
reach), the head reach along the initial heading, the time, and the lowest speed of the run.

Noisy logs: crossings and extremes come from local least-squares fits of several samples
(a line through a crossing, a parabola through an extreme), never from the nearest sample.

Every result is a plain dict of floats (NaN when not defined) with SI units or the unit in
its key name (``_deg``, ``_s``, ``_m``, ``_kn``, ``_degps``); ``reasons`` lists why a value
is NaN.  Times (``..._time_s``) are measured from the rudder execute.
"""
from __future__ import annotations

import math
import re

import numpy as np

from .units import DEG, KNOT

NAN = float("nan")
EXECUTE_TOL = 0.2 * DEG    # the rudder execute: |rudder| first exceeds this (or 5 % of the amplitude)


# ----------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------

def _as_1d(name, a, n=None):
    a = np.asarray(a, dtype=float)
    if a.ndim != 1:
        raise ValueError(f"metrics: {name} must be a 1-D array, got shape {a.shape}")
    if n is not None and len(a) != n:
        raise ValueError(f"metrics: {name} has {len(a)} samples, time has {n}")
    if not np.all(np.isfinite(a)):
        k = int(np.flatnonzero(~np.isfinite(a))[0])
        raise ValueError(f"metrics: {name} is not finite at sample {k}")
    return a


def _check_time(t):
    t = _as_1d("t", t)
    if len(t) < 5:
        raise ValueError(f"metrics: need at least 5 samples, got {len(t)}")
    if np.any(np.diff(t) <= 0):
        k = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        raise ValueError(f"metrics: time must be strictly increasing (sample {k})")
    return t


def _window(t, tc, half):
    """Indices of the samples within +-half of tc (at least 2 each side where available)."""
    i = int(np.searchsorted(t, tc))
    lo = min(int(np.searchsorted(t, tc - half)), max(0, i - 2))
    hi = max(int(np.searchsorted(t, tc + half, side="right")), min(len(t), i + 2))
    return slice(lo, hi)


def _fit_at(t, y, tc, half, deg=2):
    """Value at tc of a local polynomial least-squares fit (interpolation if too few points)."""
    s = _window(t, tc, half)
    ts, ys = t[s], y[s]
    if len(ts) <= deg + 1:
        return float(np.interp(tc, t, y))
    c = np.polyfit(ts - tc, ys, deg)
    return float(c[-1])


def _crossing(t, y, level, direction, start_idx=0, half=1.0):
    """First time at or after sample start_idx where y crosses ``level`` going ``direction``
    (+1 up, -1 down); refined by a local straight-line fit.  NaN if it never does."""
    z = direction * (y[start_idx:] - level)
    idx = np.flatnonzero((z[:-1] < 0) & (z[1:] >= 0))
    if len(idx) == 0:
        if len(z) and z[0] >= 0:
            return float(t[start_idx])
        return NAN
    k = start_idx + int(idx[0])
    t0 = t[k] + (t[k + 1] - t[k]) * (level - y[k]) / (y[k + 1] - y[k])
    s = _window(t, t0, half)
    if s.stop - s.start >= 4:
        b, a = np.polyfit(t[s] - t0, y[s], 1)
        if b * direction > 0:
            t1 = t0 + (level - a) / b
            if t[s.start] <= t1 <= t[s.stop - 1]:
                return float(t1)
    return float(t0)


def _extreme(t, y, i0, i1, sign):
    """Time and value of the extreme (max for sign +1, min for -1) of y on samples i0..i1,
    refined by a parabola fitted to the samples around the extreme sample."""
    seg = sign * y[i0:i1]
    if len(seg) == 0:
        return NAN, NAN
    k = i0 + int(np.argmax(seg))
    dt = np.median(np.diff(t))
    half = max(5 * dt, 0.4 * (t[k] - t[i0]))
    s = _window(t, t[k], half)
    s = slice(max(s.start, i0), min(s.stop, i1))
    ts, ys = t[s], y[s]
    if len(ts) >= 5:
        c2, c1, c0 = np.polyfit(ts - t[k], ys, 2)
        if c2 * sign < 0:
            tv = -c1 / (2 * c2)
            if ts[0] <= t[k] + tv <= ts[-1]:
                return float(t[k] + tv), float(c0 - c1 * c1 / (4 * c2))
    return float(t[k]), float(y[k])


def _execute(t, rudder, tol):
    """Time of the rudder execute: first crossing of |rudder| over tol (interpolated)."""
    a = np.abs(rudder)
    idx = np.flatnonzero(a > tol)
    if len(idx) == 0:
        return NAN, 0
    k = int(idx[0])
    if k == 0:
        return float(t[0]), 0
    te = t[k - 1] + (t[k] - t[k - 1]) * (tol - a[k - 1]) / (a[k] - a[k - 1])
    return float(te), k


def _initial_heading(t, psi_u, te, k):
    """Mean heading over the 2 s before execute (noise-robust); the interpolated value if none."""
    s = (t >= te - 2.0) & (t <= te)
    if np.count_nonzero(s) >= 3:
        return float(np.mean(psi_u[s]))
    return float(np.interp(te, t, psi_u))


# ----------------------------------------------------------------------------------------
# zig-zag
# ----------------------------------------------------------------------------------------

def zigzag_metrics(t, psi, rudder, switch_deg: float | None = None) -> dict:
    """Zig-zag metrics from time [s], heading [rad] and rudder angle [rad] (actual or ordered).

    ``switch_deg``: the switching angle n if known (else estimated from the heading at the
    rudder reversals).  Returns first/second overshoot angles [deg] and their times [s from
    execute], execute_time_s (absolute), reach_time_s (execute to first reversal order:
    heading deviation reaching n), period_s (first to third reversal), rudder_deg (m),
    switch_deg (n), and ``reasons`` for NaNs."""
    t = _check_time(t)
    psi = _as_1d("psi", psi, len(t))
    rudder = _as_1d("rudder", rudder, len(t))
    out = {"manoeuvre": "zigzag", "execute_time_s": NAN, "rudder_deg": NAN, "switch_deg": NAN,
           "reach_time_s": NAN, "first_overshoot_deg": NAN, "first_overshoot_time_s": NAN,
           "second_overshoot_deg": NAN, "second_overshoot_time_s": NAN, "period_s": NAN,
           "first_side": "", "reversals": 0, "reasons": []}
    m = float(np.percentile(np.abs(rudder), 95))
    if m < 0.1 * DEG:
        out["reasons"].append("no rudder applied")
        return out
    out["rudder_deg"] = m / DEG
    te, ke = _execute(t, rudder, min(0.05 * m, EXECUTE_TOL))
    out["execute_time_s"] = te
    psi_u = np.unwrap(psi)
    psi0 = _initial_heading(t, psi_u, te, ke)
    dpsi = (psi_u - psi0) / DEG
    # rudder sides: +1 / -1 once |rudder| exceeds half the amplitude (hysteresis)
    side = np.zeros(len(t))
    cur = 0.0
    for i, d in enumerate(rudder):
        if d > 0.5 * m:
            cur = 1.0
        elif d < -0.5 * m:
            cur = -1.0
        side[i] = cur
    first = side[np.flatnonzero(side)[0]] if np.any(side) else 0.0
    out["first_side"] = "starboard" if first > 0 else "port"
    # reversal orders: the last sample at the plateau before the rudder leaves it for the other side
    flips = np.flatnonzero((side[1:] != side[:-1]) & (side[:-1] != 0)) + 1
    orders = []
    tol = max(0.03 * m, 0.1 * DEG)
    for f in flips:
        plateau = side[f - 1] * m
        j = f - 1
        while j > 0 and abs(rudder[j] - plateau) > tol and side[j - 1] == side[f - 1]:
            j -= 1
        # the rudder leaves the plateau between samples j and j+1: extrapolate its ramp back
        to = float(t[j])
        if j + 2 <= f + 1 and j + 2 < len(t):
            slope = (rudder[j + 2] - rudder[j + 1]) / (t[j + 2] - t[j + 1])
            if slope * plateau < 0:
                to = float(np.clip(t[j + 1] - (rudder[j + 1] - plateau) / slope, t[j], t[j + 1]))
        orders.append((int(j), to))
    out["reversals"] = len(orders)
    if not orders:
        out["reasons"].append("the rudder was never reversed: no overshoot")
        return out
    if switch_deg is None:
        ns = [abs(_fit_at(t, dpsi, to, 1.0, 2)) for _, to in orders[:4]]
        n = float(np.median(ns))
    else:
        n = float(switch_deg)
    out["switch_deg"] = n
    out["reach_time_s"] = orders[0][1] - te
    for which, k in (("first", 0), ("second", 1)):
        if k >= len(orders):
            out["reasons"].append(f"no {which} overshoot: fewer than {k + 1} rudder reversals")
            continue
        sgn = side[orders[k][0]]       # heading moving this way when the rudder is reversed
        i0 = orders[k][0]
        i1 = orders[k + 1][0] if k + 1 < len(orders) else len(t)
        if k + 1 >= len(orders):
            # the extreme must be inside the log: the heading must have turned back
            seg = sgn * dpsi[i0:]
            if len(seg) < 3 or int(np.argmax(seg)) >= len(seg) - 2:
                out["reasons"].append(f"{which} overshoot not reached before the log ends")
                continue
        tx, vx = _extreme(t, dpsi, i0, i1, sgn)
        out[f"{which}_overshoot_deg"] = sgn * vx - n
        out[f"{which}_overshoot_time_s"] = tx - te
    if len(orders) >= 3:
        out["period_s"] = orders[2][1] - orders[0][1]
    else:
        out["reasons"].append("period needs three rudder reversals")
    return out


# ----------------------------------------------------------------------------------------
# turning circle
# ----------------------------------------------------------------------------------------

def _circle_fit(x, y):
    """Least-squares circle (Kasa, then Gauss-Newton on the geometric distance): (xc, yc, R)."""
    A = np.column_stack([x, y, np.ones_like(x)])
    b = x * x + y * y
    (a1, a2, a3), *_ = np.linalg.lstsq(A, b, rcond=None)
    xc, yc = a1 / 2, a2 / 2
    R = math.sqrt(max(a3 + xc * xc + yc * yc, 0.0))
    for _ in range(10):
        dx, dy = x - xc, y - yc
        d = np.hypot(dx, dy)
        d[d == 0] = 1e-12
        res = d - R
        J = np.column_stack([-dx / d, -dy / d, -np.ones_like(d)])
        step, *_ = np.linalg.lstsq(J, -res, rcond=None)
        xc, yc, R = xc + step[0], yc + step[1], R + step[2]
        if np.max(np.abs(step)) < 1e-9 * max(R, 1.0):
            break
    return float(xc), float(yc), float(abs(R))


def _smooth_derivative(t, y, half=1.0):
    """dy/dt by local straight-line fits over +-half seconds (noise-robust)."""
    out = np.empty(len(t))
    for i in range(len(t)):
        s = _window(t, t[i], half)
        if s.stop - s.start >= 3:
            out[i] = np.polyfit(t[s] - t[i], y[s], 1)[0]
        else:
            out[i] = np.gradient(y, t)[i]
    return out


def turning_metrics(t, x, y, psi, u, v, r, rudder) -> dict:
    """Turning-circle metrics from time [s], position x north, y east [m] (or None), heading
    [rad], body velocities u, v [m/s] (or None), yaw rate [rad/s] (or None), rudder [rad].

    Returns advance_m, transfer_m (at 90 deg heading change), tactical_diameter_m (transfer at
    180 deg), steady_radius_m (circle fit to the steady part if it spans >= 180 deg of heading,
    else V/r) with radius_method, radius_vr_m, steady_speed_kn, drift_deg (beta = atan2(-v, u),
    mean over the steady part; positive in a starboard turn with the bow inside), yaw_rate_degps
    (signed), turn_side, heading_change_deg (total), execute_time_s, time_to_90_s,
    time_to_180_s, and ``reasons`` for NaNs."""
    t = _check_time(t)
    n = len(t)
    psi = _as_1d("psi", psi, n)
    rudder = _as_1d("rudder", rudder, n)
    have_xy = x is not None and y is not None
    have_uv = u is not None and v is not None
    if not have_xy and not have_uv:
        raise ValueError("metrics: a turning circle needs positions (x, y) or velocities (u, v)")
    out = {"manoeuvre": "turning circle", "execute_time_s": NAN, "rudder_deg": NAN, "turn_side": "",
           "heading_change_deg": NAN, "advance_m": NAN, "transfer_m": NAN, "tactical_diameter_m": NAN,
           "time_to_90_s": NAN, "time_to_180_s": NAN, "steady_radius_m": NAN, "radius_method": "",
           "radius_vr_m": NAN, "steady_speed_kn": NAN, "drift_deg": NAN, "yaw_rate_degps": NAN,
           "reasons": []}
    m = float(np.percentile(np.abs(rudder), 95))
    te, ke = _execute(t, rudder, min(0.05 * m, EXECUTE_TOL)) if m >= 0.1 * DEG else (float(t[0]), 0)
    if m < 0.1 * DEG:
        out["reasons"].append("no rudder applied: execute taken at the first sample")
    out["execute_time_s"] = te
    out["rudder_deg"] = float(np.median(rudder[ke:])) / DEG
    psi_u = np.unwrap(psi)
    psi0 = _initial_heading(t, psi_u, te, ke)
    dpsi = psi_u - psi0
    side = 1.0 if dpsi[-1] >= 0 else -1.0
    out["turn_side"] = "starboard" if side > 0 else "port"
    a = side * dpsi / DEG                       # heading change toward the turn, deg
    out["heading_change_deg"] = float(a[-1])
    if have_uv:
        u = _as_1d("u", u, n)
        v = _as_1d("v", v, n)
    if have_xy:
        x = _as_1d("x", x, n)
        y = _as_1d("y", y, n)
    else:   # dead reckoning from the body velocities
        from scipy.integrate import cumulative_trapezoid
        xd = u * np.cos(psi) - v * np.sin(psi)
        yd = u * np.sin(psi) + v * np.cos(psi)
        x = cumulative_trapezoid(xd, t, initial=0.0)
        y = cumulative_trapezoid(yd, t, initial=0.0)
    if not have_uv:
        xd, yd = _smooth_derivative(t, x), _smooth_derivative(t, y)
        u = xd * np.cos(psi) + yd * np.sin(psi)
        v = -xd * np.sin(psi) + yd * np.cos(psi)
    rr = _as_1d("r", r, n) if r is not None else _smooth_derivative(t, psi_u)
    x0 = _fit_at(t, x, te, 1.0, 1)
    y0 = _fit_at(t, y, te, 1.0, 1)
    c0, s0 = math.cos(psi0), math.sin(psi0)
    along = (x - x0) * c0 + (y - y0) * s0
    across = side * (-(x - x0) * s0 + (y - y0) * c0)
    for ang, keys in ((90.0, ("advance_m", "transfer_m", "time_to_90_s")),
                      (180.0, (None, "tactical_diameter_m", "time_to_180_s"))):
        tc = _crossing(t, a, ang, +1, ke)
        if not math.isfinite(tc):
            out["reasons"].append(f"the heading never changed by {ang:g} deg")
            continue
        if keys[0]:
            out[keys[0]] = _fit_at(t, along, tc, 1.0)
        out[keys[1]] = _fit_at(t, across, tc, 1.0)
        out[keys[2]] = tc - te
    # steady part: the last full turn, or the part beyond 180 deg if shorter
    total = a[-1]
    if total < 180.0 + 30.0:
        out["reasons"].append(f"no steady turn: heading changed only {total:.0f} deg")
        return out
    a_start = max(total - 360.0, 180.0)
    ss = (a >= a_start) & (t >= te)
    span = total - a_start
    if span < 360.0:
        out["reasons"].append(f"steady part spans {span:.0f} deg of heading (< a full turn)")
    V = np.hypot(u[ss], v[ss])
    r_mean = float(np.mean(rr[ss]))
    out["steady_speed_kn"] = float(np.mean(V)) / KNOT
    out["drift_deg"] = float(np.degrees(np.mean(np.arctan2(-v[ss], u[ss]))))
    out["yaw_rate_degps"] = r_mean / DEG
    out["radius_vr_m"] = float(np.mean(V) / abs(r_mean)) if r_mean != 0 else NAN
    if have_xy and span >= 180.0:
        _, _, R = _circle_fit(x[ss], y[ss])
        out["steady_radius_m"], out["radius_method"] = R, "circle fit"
    else:
        out["steady_radius_m"], out["radius_method"] = out["radius_vr_m"], "V/r"
    return out


# ----------------------------------------------------------------------------------------
# stopping
# ----------------------------------------------------------------------------------------

def stopping_metrics(t, x, y, u, v, stop_kn: float = 2.0) -> dict:
    """Stopping distance and time from the order at t[0] until the speed over ground hypot(u, v)
    first falls below ``stop_kn``: ``distance_m`` along the track (the sum of the steps between
    positions), ``head_reach_m`` along the initial direction of motion, ``time_s``; and
    ``start_speed_kn``, ``min_speed_kn`` (the lowest speed of the whole run).  The crossing is
    refined by a local straight-line fit of the speed; NaN (with a reason) if it never stops."""
    t = _check_time(t)
    x, y, u, v = (_as_1d(n, a, len(t)) for n, a in (("x", x), ("y", y), ("u", u), ("v", v)))
    V = np.hypot(u, v)
    out = {"manoeuvre": "stop", "stop_kn": float(stop_kn), "start_speed_kn": float(V[0] / KNOT),
           "min_speed_kn": float(V.min() / KNOT), "distance_m": NAN, "head_reach_m": NAN,
           "time_s": NAN, "reasons": []}
    level = stop_kn * KNOT
    if V[0] < level:
        out["reasons"].append(f"the run starts below {stop_kn:g} kn")
        return out
    tc = _crossing(t, V, level, -1, 0, half=0.5)
    if not math.isfinite(tc):
        out["reasons"].append(f"the speed never falls below {stop_kn:g} kn (lowest {V.min() / KNOT:.2f} kn)")
        return out
    track = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    course0 = math.atan2(y[1] - y[0], x[1] - x[0]) if track[1] > 0 else 0.0
    head = (x - x[0]) * math.cos(course0) + (y - y[0]) * math.sin(course0)
    out["time_s"] = tc - float(t[0])
    out["distance_m"] = float(np.interp(tc, t, track))
    out["head_reach_m"] = float(np.interp(tc, t, head))
    return out


# ----------------------------------------------------------------------------------------
# dispatch
# ----------------------------------------------------------------------------------------

_ZZ = re.compile(r"zig-?zag\s*([0-9.]+)\s*/\s*([0-9.]+)", re.I)


def _kind(manoeuvre: str, rudder) -> tuple[str, float | None]:
    s = (manoeuvre or "").strip().lower()
    mz = _ZZ.search(s)
    if mz:
        return "zigzag", float(mz.group(2))
    if s.startswith("zigzag") or s.startswith("zig-zag"):
        return "zigzag", None
    if s.startswith("turn"):
        return "turning circle", None
    # fallback: a zig-zag reverses the rudder at least twice; a turn holds it
    m = float(np.percentile(np.abs(rudder), 95)) if len(rudder) else 0.0
    if m < 0.1 * DEG:
        return "unknown", None
    sd = np.sign(rudder[np.abs(rudder) > 0.5 * m])
    flips = int(np.count_nonzero(sd[1:] != sd[:-1]))
    return ("zigzag", None) if flips >= 2 else ("turning circle", None)


def _dispatch(t, x, y, psi, u, v, r, rudder, manoeuvre):
    rudder = np.asarray(rudder, dtype=float)
    kind, n = _kind(manoeuvre, rudder)
    if kind == "zigzag":
        return zigzag_metrics(t, psi, rudder, n)
    if kind == "turning circle":
        return turning_metrics(t, x, y, psi, u, v, r, rudder)
    return {"manoeuvre": "unknown", "reasons": [f"no metrics for manoeuvre {manoeuvre!r} "
                                                "(not a zig-zag or turning circle, and no rudder)"]}


def metrics_for_log(log) -> dict:
    """Metrics of a TrialLog, chosen by log.meta["manoeuvre"] ("zigzag 15/15", "turning circle
    10"), else detected from the rudder (two or more reversals: zig-zag; held: turn).  A channel
    logged at a lower rate than the rows (empty cells) is interpolated between its samples."""
    if hasattr(log, "filled"):
        log = log.filled()
    return _dispatch(log.t, log.x, log.y, log.psi, log.u, log.v, log.r, log.rudder,
                     str((log.meta or {}).get("manoeuvre", "")))


def metrics_for_trajectory(traj) -> dict:
    """Metrics of a simulated ``Trajectory`` (actual rudder, true states)."""
    X = traj.x
    return _dispatch(traj.t, X[:, 0], X[:, 1], X[:, 2], X[:, 3], X[:, 4], X[:, 5], traj.u[:, 0],
                     str(traj.meta.get("manoeuvre", "")))


def format_metrics(m: dict) -> str:
    """A two-column markdown table of a metrics dict (for the CLI and the README)."""
    rows = ["| metric | value |", "|---|---|"]
    for k, val in m.items():
        if k == "reasons":
            continue
        if isinstance(val, float):
            val = "n/a" if not math.isfinite(val) else f"{val:.4g}"
        rows.append(f"| {k} | {val} |")
    for why in m.get("reasons", []):
        rows.append(f"| note | {why} |")
    return "\n".join(rows)
