"""Manoeuvre metrics on synthetic cases with known answers, clean and noisy."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from sim.metrics import (format_metrics, metrics_for_log, metrics_for_trajectory, turning_metrics,
                         zigzag_metrics)
from sim.units import DEG, KNOT

RATE = 12 * DEG   # rudder rate of the synthetic logs


def _ramp_rudder(t, target):
    """Rate-limited rudder following a piecewise-constant order."""
    d = np.zeros_like(t)
    for i in range(1, len(t)):
        step = RATE * (t[i] - t[i - 1])
        d[i] = d[i - 1] + np.clip(target[i] - d[i - 1], -step, step)
    return d


def _circle(R=400.0, V=15.0, te=10.0, T=400.0, dt=0.1, side=1.0, beta=0.0, psi0=0.0):
    """Straight for te seconds, then a perfect circle of radius R at speed V (course turns at
    V/R); the heading leads the course by the drift angle beta (positive in a starboard turn)."""
    t = np.arange(0.0, T, dt)
    r = side * V / R
    s = np.clip(t - te, 0, None)
    chi = psi0 + r * s                                      # course
    x = np.where(t < te, V * (t - te) * math.cos(psi0), R * (np.sin(psi0 + r * s) - math.sin(psi0)) * side)
    y = np.where(t < te, V * (t - te) * math.sin(psi0), R * (math.cos(psi0) - np.cos(psi0 + r * s)) * side)
    b = np.where(t < te, 0.0, side * beta)
    psi = chi + b
    u, v = V * np.cos(b), -V * np.sin(b)
    rr = np.where(t < te, 0.0, r)
    rudder = np.where(t < te, 0.0, side * 10 * DEG)
    return t, x, y, psi, u, v, rr, rudder


def test_perfect_circle_gives_advance_transfer_diameter():
    R, V = 400.0, 15.0
    m = turning_metrics(*_circle(R, V))
    assert m["turn_side"] == "starboard"
    # the rudder jumps between the samples at 9.9 and 10 s: the execute is interpolated in
    # between, and the craft runs straight at V from there to the start of the circle
    assert 9.9 <= m["execute_time_s"] < 10.0
    lead = 10.0 - m["execute_time_s"]
    assert m["advance_m"] == pytest.approx(R + V * lead, abs=0.05)
    assert m["transfer_m"] == pytest.approx(R, abs=0.05)
    assert m["tactical_diameter_m"] == pytest.approx(2 * R, abs=0.05)
    assert m["steady_radius_m"] == pytest.approx(R, rel=1e-6)
    assert m["radius_method"] == "circle fit"
    assert m["radius_vr_m"] == pytest.approx(R, rel=1e-9)
    assert m["steady_speed_kn"] == pytest.approx(V / KNOT, rel=1e-9)
    assert m["yaw_rate_degps"] == pytest.approx(V / R / DEG, rel=1e-9)
    assert m["drift_deg"] == pytest.approx(0.0, abs=1e-9)
    assert m["time_to_90_s"] == pytest.approx(math.pi / 2 * R / V + lead, abs=0.01)
    assert m["time_to_180_s"] == pytest.approx(math.pi * R / V + lead, abs=0.01)


def test_port_circle_with_drift_and_other_heading():
    # heading east, port turn, 20 deg drift: the heading leads the course by 20 deg, so the
    # heading reaches 90 deg change when the course has changed by 70 deg
    R, V, beta = 300.0, 10.0, 20 * DEG
    t, x, y, psi, u, v, r, d = _circle(R, V, side=-1.0, beta=beta, psi0=90 * DEG, T=600)
    m = turning_metrics(t, x, y, psi, u, v, r, d)
    assert m["turn_side"] == "port"
    assert m["drift_deg"] == pytest.approx(-20.0, abs=1e-6)
    assert m["steady_radius_m"] == pytest.approx(R, rel=1e-6)
    assert m["yaw_rate_degps"] == pytest.approx(-V / R / DEG, rel=1e-9)
    # heading change 90 deg = drift jump (20 at execute) + course change 70 deg
    c = 70 * DEG
    lead = V * (10.0 - m["execute_time_s"])
    assert m["advance_m"] == pytest.approx(R * math.sin(c) + lead, abs=0.05)
    assert m["transfer_m"] == pytest.approx(R * (1 - math.cos(c)), abs=0.05)
    assert m["tactical_diameter_m"] == pytest.approx(R * (1 - math.cos(160 * DEG)), abs=0.05)


def test_circle_metrics_with_noise_and_without_velocities():
    R, V = 400.0, 15.0
    t, x, y, psi, u, v, r, d = _circle(R, V)
    rng = np.random.default_rng(1)
    xn, yn = x + rng.normal(0, 0.5, len(t)), y + rng.normal(0, 0.5, len(t))
    pn = psi + rng.normal(0, 0.2 * DEG, len(t))
    m = turning_metrics(t, xn, yn, pn, None, None, None, d)
    assert m["advance_m"] == pytest.approx(R + 1.4, abs=2.0)
    assert m["transfer_m"] == pytest.approx(R, abs=2.0)
    assert m["tactical_diameter_m"] == pytest.approx(2 * R, abs=2.0)
    assert m["steady_radius_m"] == pytest.approx(R, rel=0.005)
    assert m["steady_speed_kn"] == pytest.approx(V / KNOT, rel=0.01)
    assert m["yaw_rate_degps"] == pytest.approx(V / R / DEG, rel=0.01)


def test_turn_that_never_reaches_90_deg_gives_nan_with_reason():
    t, x, y, psi, u, v, r, d = _circle(4000.0, 15.0, T=300)   # 290 s * 15/4000 rad = 62 deg
    m = turning_metrics(t, x, y, psi, u, v, r, d)
    assert math.isnan(m["advance_m"]) and math.isnan(m["tactical_diameter_m"])
    assert any("90" in s for s in m["reasons"])
    assert math.isnan(m["steady_radius_m"])


def _zigzag_log(A=14.0, c=2.0, n=10.0, w=0.1, te=5.0, T=140.0, dt=0.1, m=10.0, noise=0.0):
    """Heading deviation A sin(w (t - te)) + c (deg) after te; the rudder is reversed (at a
    finite rate) each time the deviation crosses +-n, as a zig-zag controller would."""
    t = np.arange(0.0, T, dt)
    s = np.clip(t - te, 0, None)
    dpsi = np.where(t < te, 0.0, A * np.sin(w * s) + c)
    target = np.zeros_like(t)
    side = 1.0
    for i in range(len(t)):
        if t[i] < te:
            continue
        if side > 0 and dpsi[i] >= n:
            side = -1.0
        elif side < 0 and dpsi[i] <= -n:
            side = 1.0
        target[i] = side * m * DEG
    rudder = _ramp_rudder(t, target)
    psi = 30 * DEG + dpsi * DEG
    if noise:
        psi = psi + np.random.default_rng(3).normal(0, noise * DEG, len(t))
    return t, psi, rudder


def _zigzag_truth(A, c, n, w):
    a1 = math.asin((n - c) / A)                      # first up-crossing of +n
    a3 = 2 * math.pi + a1
    return {"first": A + c - n, "first_t": math.pi / 2 / w, "second": A - c - n,
            "second_t": 1.5 * math.pi / w, "reach": a1 / w, "period": (a3 - a1) / w}


@pytest.mark.parametrize("noise", [0.0, 0.2])
def test_sine_heading_gives_known_overshoots(noise):
    A, c, n, w = 14.0, 2.0, 10.0, 0.1
    tr = _zigzag_truth(A, c, n, w)
    m = zigzag_metrics(*_zigzag_log(A, c, n, w, noise=noise))
    tol, ttol = (0.05, 0.15) if noise == 0 else (0.1, 0.4)
    assert m["switch_deg"] == pytest.approx(n, abs=tol)
    assert m["first_overshoot_deg"] == pytest.approx(tr["first"], abs=tol)
    assert m["second_overshoot_deg"] == pytest.approx(tr["second"], abs=tol)
    assert m["first_overshoot_time_s"] == pytest.approx(tr["first_t"], abs=ttol)
    assert m["second_overshoot_time_s"] == pytest.approx(tr["second_t"], abs=ttol)
    assert m["reach_time_s"] == pytest.approx(tr["reach"], abs=0.15)
    assert m["period_s"] == pytest.approx(tr["period"], abs=0.15)
    assert m["first_side"] == "starboard"


def test_known_switch_angle_is_used():
    A, c, n, w = 14.0, 2.0, 10.0, 0.1
    m = zigzag_metrics(*_zigzag_log(A, c, n, w), switch_deg=10.0)
    assert m["switch_deg"] == 10.0
    assert m["first_overshoot_deg"] == pytest.approx(A + c - n, abs=0.01)


def test_zigzag_without_reversal_reports_why():
    t = np.arange(0, 50, 0.1)
    m = zigzag_metrics(t, 0.01 * t, np.full_like(t, 5 * DEG))
    assert math.isnan(m["first_overshoot_deg"])
    assert any("never reversed" in s for s in m["reasons"])


def test_bad_input_is_a_clear_error():
    t = np.arange(0, 10, 0.1)
    with pytest.raises(ValueError, match="psi has"):
        zigzag_metrics(t, t[:-1], t)
    bad = t.copy()
    bad[5] = bad[4]
    with pytest.raises(ValueError, match="strictly increasing"):
        zigzag_metrics(bad, t, t)
    with pytest.raises(ValueError, match="positions"):
        turning_metrics(t, None, None, t, None, None, None, t)


def test_dispatch_by_meta_and_by_detection():
    t, x, y, psi, u, v, r, d = _circle(400.0, 15.0)
    log = SimpleNamespace(t=t, x=x, y=y, psi=psi, u=u, v=v, r=r, rudder=d,
                          meta={"manoeuvre": "turning circle 10"})
    assert metrics_for_log(log)["manoeuvre"] == "turning circle"
    log.meta = {}
    assert metrics_for_log(log)["tactical_diameter_m"] == pytest.approx(800.0, abs=0.05)
    tz, pz, dz = _zigzag_log()
    zl = SimpleNamespace(t=tz, x=None, y=None, psi=pz, u=None, v=None, r=None, rudder=dz,
                         meta={"manoeuvre": "zigzag 10/8"})
    assert metrics_for_log(zl)["switch_deg"] == 8.0        # from the meta string
    zl.meta = {"manoeuvre": "something else"}
    assert metrics_for_log(zl)["manoeuvre"] == "zigzag"
    assert "| first_overshoot_deg |" in format_metrics(metrics_for_log(zl))


def test_metrics_of_a_simulated_zigzag_match_the_controller():
    from sim.manoeuvres import zigzag
    from sim.physics import PhysicsModel
    tr = zigzag(PhysicsModel(), 10, duration_s=120)
    m = metrics_for_trajectory(tr)
    assert m["switch_deg"] == pytest.approx(10.0, abs=0.1)   # estimated from the log (meta says 10)
    dpsi = np.degrees(np.unwrap(tr.x[:, 2]))
    # the first overshoot is the maximum heading deviation minus n, to the sample resolution
    assert m["first_overshoot_deg"] == pytest.approx(dpsi[: int(60 / 0.1)].max() - 10.0, abs=0.02)


def test_port_first_zigzag_is_the_mirror():
    A, c, n, w = 14.0, 2.0, 10.0, 0.1
    t, psi, d = _zigzag_log(A, c, n, w)
    s = zigzag_metrics(t, psi, d)
    p = zigzag_metrics(t, 2 * psi[0] - psi, -d)               # heading mirrored about its start
    assert p["first_side"] == "port" and s["first_side"] == "starboard"
    for k in ("first_overshoot_deg", "second_overshoot_deg", "first_overshoot_time_s", "period_s"):
        assert p[k] == pytest.approx(s[k], abs=1e-9), k
