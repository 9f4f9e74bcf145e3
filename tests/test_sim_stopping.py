"""Stopping: the crash stop against the LCAC's "500 yd or more to stop" (../shared/reference/lcac.md),
the stopping metric on a run with a known answer, and the default MMG model against the physics."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim.manoeuvres import stopping_distance, stopping_run
from sim.metrics import stopping_metrics
from sim.modelfile import default_model
from sim.physics import PhysicsModel
from sim.units import KNOT

YARD = 0.9144
STOP_MIN_M = 500 * YARD     # 457 m: "500 yd or more to stop" (lcac.md), the crash stop is the shortest stop
STOP_MAX_M = 520.0          # "or a little more": the calibration puts it at 491 m (docs/model.md section 6)


def test_stopping_metrics_on_a_constant_deceleration():
    a, v0 = 0.5, 20.0                                      # m/s^2, m/s: stops at 40 s after 400 m
    t = np.arange(0.0, 60.0, 0.1)
    V = np.maximum(v0 - a * t, 0.0)
    s = np.where(t < v0 / a, v0 * t - 0.5 * a * t * t, v0 * v0 / (2 * a))
    c, sn = math.cos(0.3), math.sin(0.3)                   # heading 0.3 rad, no drift
    m = stopping_metrics(t, 100.0 + s * c, -50.0 + s * sn, V, 0.0 * V, stop_kn=2.0)
    t2 = (v0 - 2 * KNOT) / a
    assert m["time_s"] == pytest.approx(t2, abs=0.02)
    assert m["distance_m"] == pytest.approx(v0 * t2 - 0.5 * a * t2 * t2, abs=0.05)
    assert m["head_reach_m"] == pytest.approx(m["distance_m"], abs=1e-6)
    assert m["start_speed_kn"] == pytest.approx(v0 / KNOT) and m["min_speed_kn"] == 0.0
    never = stopping_metrics(t, s * c, s * sn, V + 2.0, 0.0 * V)
    assert math.isnan(never["distance_m"]) and "never falls below" in never["reasons"][0]


def test_physics_crash_stop_from_40_kn_takes_500_yd():
    m = stopping_distance(PhysicsModel(), 40.0, -1.0)
    assert STOP_MIN_M <= m["distance_m"] <= STOP_MAX_M, m
    assert 40.0 < m["time_s"] < 60.0 and m["min_speed_kn"] < 0.5
    coast = stopping_distance(PhysicsModel(), 40.0, 0.0)
    assert coast["distance_m"] > 1.5 * m["distance_m"]        # astern pitch is the shorter stop


def test_physics_crash_stop_with_instant_pitch_is_still_500_yd():
    """The issue's reproduction (acv-sim run --schedule, pitch -1 from t = 0, no pitch ramp) is
    the shortest crash stop the simulator can fly: it also needs 500 yd."""
    from sim.integrate import simulate
    from sim.manoeuvres import Hold
    tr = simulate(PhysicsModel(), (0, 0, 0, 40 * KNOT, 0, 0), Hold(0.0, -1.0, -1.0), 90.0, 0.02, log_dt=0.1)
    m = stopping_metrics(tr.t, tr.x[:, 0], tr.x[:, 1], tr.x[:, 3], tr.x[:, 4])
    assert STOP_MIN_M <= m["distance_m"] <= STOP_MAX_M, m


def test_default_mmg_crash_stop_matches_the_physics():
    ph = stopping_distance(PhysicsModel(), 40.0, -1.0)["distance_m"]
    mm = stopping_distance(default_model(), 40.0, -1.0)["distance_m"]
    assert mm == pytest.approx(ph, rel=0.1)


def test_stopping_run_starts_from_the_trim_pitch_and_ramps_the_pitch():
    tr = stopping_run(PhysicsModel(), 30.0, -1.0, duration_s=10.0)
    p0 = tr.meta["trim_pitch"]
    assert 0.3 < p0 < 1.0 and tr.u[0, 1] == pytest.approx(p0 - 0.5 * 0.02)
    k = int(np.searchsorted(tr.t, 2.0))
    assert tr.u[k, 1] == pytest.approx(p0 - 0.5 * tr.t[k] - 0.5 * 0.02, abs=1e-9)   # 0.5 per second
    assert tr.u[-1, 1] == -1.0
