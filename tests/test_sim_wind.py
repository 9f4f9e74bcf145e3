"""Wind scenarios (gust bounds, reproducibility, events) and the craft's response to a beam wind."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim.integrate import simulate
from sim.manoeuvres import Hold
from sim.modelfile import default_model
from sim.physics import PhysicsModel
from sim.units import KNOT
from sim.wind import CALM, WindEvent, WindScenario, parse_wind

T = np.arange(0.0, 1800.0, 0.37)


def _series(w, t=T):
    return np.array([w.at(float(x)) for x in t])


def _ddeg(a_rad, b_deg):
    return np.degrees(np.angle(np.exp(1j * (np.asarray(a_rad) - math.radians(b_deg)))))


def test_gusts_stay_within_their_bounds_and_use_them():
    w = WindScenario(8.0, 0.0, gust_speed_mps=1.0, gust_dir_deg=5.0, seed=4)
    s = _series(w)
    dv = s[:, 0] - 8.0
    dd = _ddeg(s[:, 1], 0.0)                                 # across north: 355 deg is -5
    assert np.max(np.abs(dv)) <= 1.0 + 1e-12 and np.max(np.abs(dd)) <= 5.0 + 1e-9
    assert np.max(np.abs(dv)) > 0.6 and np.max(np.abs(dd)) > 3.0  # the gusts do vary
    assert abs(np.mean(dv)) < 0.3


def test_gusts_are_low_pass_filtered_noise():
    w = WindScenario(8.0, 90.0, gust_speed_mps=1.0, gust_dir_deg=5.0, gust_tau_s=5.0, seed=1)
    t = np.arange(0.0, 3000.0, 0.1)
    g = _series(w, t)[:, 0] - 8.0
    g = g - g.mean()
    rho = lambda lag: np.dot(g[:-lag], g[lag:]) / np.dot(g, g)   # noqa: E731
    assert rho(1) > 0.95                                      # smooth over 0.1 s
    assert rho(200) < 0.2                                     # forgotten after 20 s (4 tau)


def test_same_seed_same_series_and_other_seed_other_series():
    a = WindScenario(6.0, 45.0, 1.0, 5.0, seed=7)
    b = WindScenario(6.0, 45.0, 1.0, 5.0, seed=7)
    c = WindScenario(6.0, 45.0, 1.0, 5.0, seed=8)
    sa, sb, sc = _series(a), _series(b), _series(c)
    assert np.array_equal(sa, sb)
    assert not np.allclose(sa, sc)


def test_value_at_t_does_not_depend_on_query_order():
    fwd = _series(WindScenario(6.0, 45.0, 1.0, 5.0, seed=2))
    w = WindScenario(6.0, 45.0, 1.0, 5.0, seed=2)
    order = np.random.default_rng(0).permutation(len(T))
    back = np.empty_like(fwd)
    w.at(1700.0)                                              # far ahead first
    for k in order:
        back[k] = w.at(float(T[k]))
    assert np.array_equal(fwd, back)


def test_step_and_ramp_events():
    w = WindScenario(4.0, 350.0, events=(WindEvent(100.0, 10.0, 90.0, "step"),
                                          WindEvent(50.0, 8.0, 10.0, "ramp", ramp_s=20.0)))
    assert [e.t_s for e in w.events] == [50.0, 100.0]          # sorted by time
    s, f = w.at(49.9)
    assert s == pytest.approx(4.0) and math.degrees(f) == pytest.approx(350.0)
    s, f = w.at(60.0)                                         # halfway along the ramp
    assert s == pytest.approx(6.0)
    assert _ddeg(f, 0.0) == pytest.approx(0.0, abs=1e-9)       # the short way round, via north
    s, f = w.at(75.0)
    assert s == pytest.approx(8.0) and math.degrees(f) == pytest.approx(10.0)
    s, f = w.at(100.0)
    assert s == pytest.approx(10.0) and math.degrees(f) == pytest.approx(90.0)


def test_event_changes_gust_bounds_and_round_trips():
    w = WindScenario(5.0, 0.0, 0.0, 0.0, seed=3, events=(WindEvent(10.0, 5.0, 0.0, gust_speed_mps=1.0),))
    assert w.at(5.0) == (5.0, 0.0)
    later = _series(w, np.arange(10.0, 300.0, 0.5))
    assert np.max(np.abs(later[:, 0] - 5.0)) > 0.3
    w2 = WindScenario.from_dict(w.to_dict())
    assert w2 == w and np.array_equal(_series(w2, np.arange(0, 100, 0.7)), _series(w, np.arange(0, 100, 0.7)))


def test_bad_wind_is_a_clear_error():
    with pytest.raises(ValueError, match="SPEED_MPS@FROM_DEG"):
        parse_wind("fast")
    with pytest.raises(ValueError, match=">= 0"):
        WindScenario(-1.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        WindScenario(float("nan"), 0.0)
    with pytest.raises(ValueError, match="step"):
        WindEvent(1.0, 2.0, 3.0, kind="gust")
    assert parse_wind("2@45") == WindScenario(2.0, 45.0)
    assert parse_wind("calm") is CALM


@pytest.mark.parametrize("model", [PhysicsModel(), default_model()], ids=["physics", "mmg"])
def test_beam_wind_makes_the_craft_drift_downwind_and_weathercock(model):
    """Heading north at 5 kn, propellers idle, 10 m/s from the east: the craft drifts west
    (downwind) and its bow turns toward the east (into the wind)."""
    tr = simulate(model, (0, 0, 0, 5 * KNOT, 0, 0), Hold(0, 0, 0), 60.0, 0.05, WindScenario(10.0, 90.0), 1.0)
    y, psi = tr.x[:, 1], tr.x[:, 2]
    assert y[-1] < -10.0                                     # drifted west
    assert np.all(np.diff(y[5:]) < 0)
    assert math.degrees(psi[-1]) > 10.0                      # bow swung toward east
    assert math.degrees(psi[-1]) < 100.0
    # mirrored: wind from the west, the craft drifts east and turns to port
    tm = simulate(model, (0, 0, 0, 5 * KNOT, 0, 0), Hold(0, 0, 0), 60.0, 0.05, WindScenario(10.0, 270.0), 1.0)
    assert tm.x[-1, 1] == pytest.approx(-y[-1], rel=1e-9)
    assert tm.x[-1, 2] == pytest.approx(-psi[-1], rel=1e-9)


def test_replace_gives_the_new_seed_its_own_gusts():
    from dataclasses import replace
    a = WindScenario(6.0, 45.0, 1.0, 5.0, seed=1)
    sa = _series(a, np.arange(0, 200, 1.0))
    b = replace(a, seed=2)
    assert not np.allclose(_series(b, np.arange(0, 200, 1.0)), sa)
    assert np.array_equal(_series(b, np.arange(0, 200, 1.0)),
                          _series(WindScenario(6.0, 45.0, 1.0, 5.0, seed=2), np.arange(0, 200, 1.0)))
