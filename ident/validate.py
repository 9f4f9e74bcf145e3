"""Validation of an identified model on held-out manoeuvres.

Two re-simulations of every held-out log, both reported:

- open loop: the model is flown through the log's *actual* controls and wind (controls
  interpolated linearly between samples, RK4 at 0.02 s) from the log's first state.  This tests
  the model on exactly the inputs of the trial, but a zig-zag flown open loop is no longer a
  zig-zag: the rudder reversals stay at the logged times, not where this model's heading crosses
  the switch angle;
- closed loop: the manoeuvre itself is flown again (the zig-zag's rudder reverses when *this*
  model's heading passes the switch angle; the turning circle holds its rudder), with the logged
  pitch, the log's wind scenario (meta "wind") and the simulator's step, as a trial would be.
  This is what the manoeuvre metrics (overshoots, tactical diameter) are compared on.

Reference: the truth model flown the same way when ``truth`` is given (synthetic trials), else
the log itself (measured).  Errors: heading (deg), speed over ground (m/s), track (distance
between positions at the same time, m), rms and max; metrics from ``sim.metrics``.
"""
from __future__ import annotations

import math
import re

import numpy as np

from sim.integrate import simulate
from sim.manoeuvres import Hold, ZigZag
from sim.metrics import metrics_for_trajectory, metrics_for_log
from sim.units import DEG, KNOT, wrap_pi
from sim.wind import CALM, WindScenario

from .ekf import DEFAULT_MEAS_STD
from .identifiability import IdentifiabilityError, initial_state_of, simulate_log_scalar
from .outliers import clean_log

METRIC_KEYS = {"zigzag": ("first_overshoot_deg", "second_overshoot_deg", "first_overshoot_time_s",
                          "period_s"),
               "turning circle": ("tactical_diameter_m", "advance_m", "transfer_m", "steady_radius_m",
                                  "steady_speed_kn", "drift_deg")}


class ValidationError(ValueError):
    pass


def manoeuvre_of(log) -> dict | None:
    """How to fly the log's manoeuvre again: {"kind", "rudder_deg", "switch_deg", ...} or None."""
    meta = log.meta or {}
    kind = meta.get("kind")
    text = str(meta.get("manoeuvre", "")).strip().lower()
    rudder = meta.get("rudder_deg")
    switch = meta.get("switch_deg")
    if kind is None:
        m = re.match(r"zig-?zag\s+([\d.]+)\s*/\s*([\d.]+)", text)
        t = re.match(r"turning(?: circle)?\s+(-?[\d.]+)", text)
        if m:
            kind, rudder, switch = "zigzag", float(m.group(1)), float(m.group(2))
        elif t:
            kind, rudder = "turning", float(t.group(1))
        else:
            return None
    if rudder is None:
        return None
    wind = meta.get("wind")
    try:
        wind = WindScenario.from_dict(wind) if isinstance(wind, dict) else None
    except (TypeError, ValueError):
        wind = None
    if wind is None:
        ws = np.asarray(log.wind())
        wind = CALM if not np.any(ws[:, 0] > 0) else WindScenario(speed_mps=float(np.mean(ws[:, 0])),
                                                                   from_deg=math.degrees(float(ws[0, 1])))
    return {"kind": kind, "rudder_deg": float(rudder), "switch_deg": float(switch if switch is not None else rudder),
            "port_first": "port" in text, "pitch": float(meta.get("pitch", log.pitch_p[0])),
            "start_s": float(meta.get("start_s", 2.0)), "dt": float(meta.get("dt", 0.02)), "wind": wind,
            "heading_deg": float(meta.get("heading_deg", math.degrees(float(log.psi[0]))))}


def fly(model, log, spec: dict | None = None):
    """Closed-loop re-run of the log's manoeuvre with ``model``: a sim Trajectory (or None)."""
    spec = spec or manoeuvre_of(log)
    if spec is None:
        return None
    x0 = initial_state_of(log)
    if "speed_kn" in (log.meta or {}):
        x0 = np.array([0.0, 0.0, spec["heading_deg"] * DEG, float(log.meta["speed_kn"]) * KNOT, 0.0, 0.0])
    if spec["kind"] == "zigzag":
        law = ZigZag(spec["rudder_deg"] * DEG, spec["switch_deg"] * DEG, float(x0[2]), spec["pitch"],
                     spec["port_first"], spec["start_s"])
    else:
        law = Hold(spec["rudder_deg"] * DEG, spec["pitch"], spec["pitch"], 0.0, spec["start_s"])
    t = np.asarray(log.t, dtype=float)
    log_dt = float(np.median(np.diff(t)))
    tr = simulate(model, tuple(x0), law, float(t[-1] - t[0]), spec["dt"], spec["wind"], log_dt,
                  meta={"manoeuvre": str(log.meta.get("manoeuvre", spec["kind"]))})
    tr.t = tr.t + t[0]
    return tr


def errors(t, a: dict, b: dict) -> dict:
    """rms and max of heading (deg), speed (m/s), track (m) between two runs on times t."""
    out = {}
    dpsi = np.degrees(np.abs(wrap_pi(np.asarray(a["psi"]) - np.asarray(b["psi"]))))
    out["heading_rms_deg"], out["heading_max_deg"] = _rms(dpsi), float(np.max(dpsi))
    if a.get("u") is not None and b.get("u") is not None:
        ds = np.abs(np.hypot(a["u"], a["v"]) - np.hypot(b["u"], b["v"]))
        out["speed_rms_mps"], out["speed_max_mps"] = _rms(ds), float(np.max(ds))
    if a.get("x") is not None and b.get("x") is not None:
        dd = np.hypot(np.asarray(a["x"]) - b["x"], np.asarray(a["y"]) - b["y"])
        out["track_rms_m"], out["track_max_m"] = _rms(dd), float(np.max(dd))
    return out


def _rms(a) -> float:
    return float(math.sqrt(np.mean(np.square(a))))


POSITION_SPEED_WINDOW_S = 4.0   # Savitzky-Golay window of the speed of a log that has only positions


def _series_of_log(log) -> dict:
    """The log's channels; u and v of a log with positions but no velocities (GNSS only) from a
    Savitzky-Golay derivative of the positions (quadratic, POSITION_SPEED_WINDOW_S), rotated into
    the body axes, so its speed over ground can be compared ("speed_from": "positions")."""
    out = {k: (None if getattr(log, k) is None else np.asarray(getattr(log, k), dtype=float))
           for k in ("x", "y", "psi", "u", "v", "r")}
    t = np.asarray(log.t, dtype=float)
    if out["u"] is None and out["x"] is not None and len(t) >= 5:
        from scipy.signal import savgol_filter
        h = float(np.median(np.diff(t)))
        w = max(5, int(round(POSITION_SPEED_WINDOW_S / h)) | 1)      # odd, at least 5 samples
        if w > len(t):
            w = len(t) if len(t) % 2 else len(t) - 1
        xd = savgol_filter(out["x"], w, 2, deriv=1, delta=h)
        yd = savgol_filter(out["y"], w, 2, deriv=1, delta=h)
        c, sn = np.cos(out["psi"]), np.sin(out["psi"])
        out["u"], out["v"] = xd * c + yd * sn, -xd * sn + yd * c
        out["speed_from"] = "positions"
    return out


def _series_of_states(X) -> dict:
    return {k: X[:, i] for i, k in enumerate(("x", "y", "psi", "u", "v", "r"))}


def _on(t, tr) -> dict:
    return {k: np.interp(t, tr.t, tr.x[:, i]) for i, k in enumerate(("x", "y", "psi", "u", "v", "r"))}


def _metric_diff(mi: dict, mr: dict) -> dict:
    kind = mr.get("manoeuvre") or mi.get("manoeuvre")
    out = {}
    for k in METRIC_KEYS.get(kind, ()):
        a, b = mi.get(k), mr.get(k)
        if a is None or b is None or not (np.isfinite(a) and np.isfinite(b)):
            continue
        out[k] = {"identified": float(a), "reference": float(b), "difference": float(a - b),
                  "relative": float((a - b) / b) if b != 0 else None}
    return out


def validate(model, logs, truth=None) -> dict:
    """Re-simulate held-out ``logs`` with ``model`` (an MMGModel); compare with ``truth`` (any
    model with ``deriv``; then the truth is flown the same way) or, without it, with the logs."""
    if not logs:
        raise ValidationError("no held-out logs to validate on")
    trials = []
    for k, log in enumerate(logs):
        name = str((log.meta or {}).get("manoeuvre", f"trial {k + 1}"))
        if len(log.t) < 3:
            raise ValidationError(f"held-out log {name!r} is too short ({len(log.t)} samples)")
        t = np.asarray(log.t, dtype=float)
        entry = {"name": name, "reference": "truth" if truth is not None else "log"}
        # outliers of the log (a GNSS jump) are left out of the comparison, as identify does
        log, left_out = clean_log(log, DEFAULT_MEAS_STD)
        if left_out:
            entry["outliers"] = left_out
        # a channel logged at a lower rate is compared through its interpolation between samples
        # (the re-simulations start from the samples themselves: initial_state_of)
        if left_out:
            entry["outlier_note"] = ("outlier samples left out of the comparison (ident.outliers): "
                                     + ", ".join(f"{c} {k}" for c, k in left_out.items()))
        if not log.complete:
            entry["gaps"] = ("channels logged at lower rates ("
                             + ", ".join(f"{c}: {k} of {len(t)} rows" for c, k in log.sample_counts().items()
                                         if k < len(t))
                             + ") are interpolated linearly between their samples for the comparison")
        # open loop through the logged controls
        measured = _series_of_log(log.filled())
        series = {"t": t, "log": measured, "open_loop": None, "rudder_log": np.asarray(log.rudder)}
        if truth is not None:
            _, xr = simulate_log_scalar(truth, log, max_step_s=0.02)
            ref_ol = _series_of_states(xr)
        else:
            ref_ol = measured
        try:
            _, xs = simulate_log_scalar(model, log, max_step_s=0.02)
            series["open_loop"] = ol = _series_of_states(xs)
            entry["open_loop"] = errors(t, ol, ref_ol)
        except (IdentifiabilityError, FloatingPointError, OverflowError) as e:
            entry["open_loop"] = {"diverged": str(e)}
        # closed loop: fly the manoeuvre again
        spec = manoeuvre_of(log.filled())
        if spec is not None:
            if truth is not None:
                trt = fly(truth, log, spec)
                ref_cl = _on(t, trt)
                mr = metrics_for_trajectory(trt)
                series["truth"] = ref_cl
            else:
                ref_cl = measured
                mr = metrics_for_log(log)
            entry["manoeuvre"] = {k: v for k, v in spec.items() if k != "wind"} | {"wind": spec["wind"].to_dict()}
            try:
                with np.errstate(all="ignore"):
                    tr = fly(model, log, spec)
            except (FloatingPointError, OverflowError, ValueError, ZeroDivisionError) as e:
                entry["closed_loop"] = {"diverged": str(e)}
                entry["metrics"] = {"identified": None, "reference": _clean(mr), "compare": {}}
            else:
                cl = _on(t, tr)
                series["closed_loop"] = cl
                series["rudder_closed_loop"] = np.interp(t, tr.t, tr.u[:, 0])
                mi = metrics_for_trajectory(tr)
                entry["closed_loop"] = errors(t, cl, ref_cl)
                entry["metrics"] = {"identified": _clean(mi), "reference": _clean(mr),
                                    "compare": _metric_diff(mi, mr)}
        else:
            entry["closed_loop"] = None
            entry["metrics"] = None
            entry["note"] = "manoeuvre not recognised from meta: open-loop comparison only"
        if measured.get("speed_from"):
            entry["speed_reference"] = (f"the log's speed from its positions (Savitzky-Golay derivative, "
                                        f"{POSITION_SPEED_WINDOW_S:g} s): it has no u, v")
        entry["series"] = series
        trials.append(entry)
    return {"reference": "truth" if truth is not None else "log", "trials": trials}


def _clean(m: dict) -> dict:
    out = {}
    for k, v in m.items():
        if isinstance(v, (np.floating, np.integer)):
            v = v.item()
        if isinstance(v, float) and not math.isfinite(v):
            v = None
        out[k] = v
    return out


def strip_series(validation: dict) -> dict:
    """The validation dict without its time series (for JSON)."""
    return {**validation, "trials": [{k: v for k, v in tr.items() if k != "series"}
                                     for tr in validation.get("trials", [])]}
