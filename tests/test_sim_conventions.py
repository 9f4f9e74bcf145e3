"""Sign conventions (docs/model.md), for both craft models, and the actuator limits and rates."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim.integrate import Actuators, actuate, clip_command, simulate
from sim.manoeuvres import Hold, initial_state
from sim.modelfile import default_model
from sim.physics import PhysicsModel
from sim.units import DEG, KNOT, wrap_pi
from sim.wind import WindScenario

MODELS = {"physics": PhysicsModel(), "mmg": default_model()}


def _run(model, x0, law, t=20.0, wind=None, dt=0.05):
    kw = {"wind": wind} if wind is not None else {}
    return simulate(model, x0, law, t, dt, log_dt=0.5, **kw)


@pytest.mark.parametrize("name", MODELS)
def test_positive_rudder_turns_to_starboard(name):
    tr = _run(MODELS[name], initial_state(30.0), Hold(10 * DEG, 0.6, 0.6))
    assert tr.x[-1, 5] > 0 and tr.x[-1, 2] > 0              # r > 0 and the heading grows
    assert tr.x[-1, 1] > 0                                  # and the craft moves east of its start line


@pytest.mark.parametrize("name", MODELS)
def test_heading_rate_is_r_and_axes_are_north_east(name):
    m = MODELS[name]
    for psi_deg, (dx, dy) in ((0, (1, 0)), (90, (0, 1)), (180, (-1, 0)), (270, (0, -1))):
        d = m.deriv((0, 0, psi_deg * DEG, 10.0, 0.0, 0.02), (0, 0.5, 0.5, 0), (0.0, 0.0))
        assert d[2] == 0.02                                 # psi' = r: positive r, heading grows
        assert d[0] == pytest.approx(10 * dx, abs=1e-9) and d[1] == pytest.approx(10 * dy, abs=1e-9)
    # sway v is to starboard: heading north, v > 0 moves the craft east
    d = m.deriv((0, 0, 0.0, 0.0, 2.0, 0.0), (0, 0, 0, 0), (0.0, 0.0))
    assert d[1] == pytest.approx(2.0) and d[0] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("name", MODELS)
def test_wind_from_north_pushes_the_craft_south(name):
    tr = _run(MODELS[name], (0, 0, 0, 0, 0, 0), Hold(0, 0, 0), 30.0, WindScenario(10.0, 0.0))
    assert tr.x[-1, 0] < -1.0                               # x (north) decreases
    assert abs(tr.x[-1, 1]) < 1e-6 and abs(tr.x[-1, 2]) < 1e-9


@pytest.mark.parametrize("name", MODELS)
def test_bow_thruster_positive_turns_the_bow_to_starboard(name):
    tr = _run(MODELS[name], (0, 0, 0, 0.0, 0, 0), Hold(0, 0, 0, bow=1.0), 10.0)
    assert tr.x[-1, 5] > 0 and tr.x[-1, 2] > 0


@pytest.mark.parametrize("name", MODELS)
def test_more_port_pitch_turns_to_starboard(name):
    tr = _run(MODELS[name], initial_state(20.0), Hold(0, 0.9, 0.4), 20.0)
    assert tr.x[-1, 5] > 0 and tr.x[-1, 2] > 0


def test_drift_angle_sign():
    """beta = atan2(-v, u): in a starboard turn the craft slides to port (v < 0), beta > 0."""
    tr = _run(MODELS["physics"], initial_state(30.0), Hold(10 * DEG, 0.6, 0.6), 60.0)
    u, v = tr.x[-1, 3], tr.x[-1, 4]
    assert v < 0 and math.atan2(-v, u) > 0


def test_rudder_and_pitch_move_at_their_rates_and_stop_at_their_limits():
    act = Actuators()
    a = (0.0, 0.0, 0.0, 0.0)
    dt = 0.1
    hist = []
    for _ in range(40):
        a = actuate(a, (math.radians(45), 1.0, -1.0, 1.0), dt, act)
        hist.append(a)
    h = np.array(hist)
    assert np.allclose(np.diff(h[:20, 0]), act.rudder_rate * dt)          # 12 deg/s
    assert h[-1, 0] == pytest.approx(act.rudder_max)                    # stops at 30 deg
    assert np.max(h[:, 0]) <= act.rudder_max + 1e-15
    assert h[1, 1] == pytest.approx(2 * act.pitch_rate * dt)             # 0.5 per second
    assert h[1, 2] == pytest.approx(-2 * act.pitch_rate * dt)
    assert h[-1, 1] == 1.0 and h[-1, 2] == -1.0
    assert clip_command((1.0, 2.0, -3.0, 0.5)) == (act.rudder_max, 1.0, -1.0, 0.5)


def test_simulated_rudder_follows_the_rate_limit():
    tr = simulate(MODELS["mmg"], initial_state(30.0), Hold(20 * DEG, 0.6, 0.6, start_s=1.0), 5.0, 0.02,
                  log_dt=0.02)
    d = tr.u[:, 0]
    rate = np.diff(d) / 0.02
    assert np.max(rate) == pytest.approx(12 * DEG, rel=1e-9)
    assert d[-1] == pytest.approx(20 * DEG)
    assert np.all(tr.cmd[tr.t >= 1.0, 0] == pytest.approx(20 * DEG))


def test_wrap_pi():
    assert wrap_pi(math.pi) == pytest.approx(math.pi)
    assert wrap_pi(-math.pi) == pytest.approx(math.pi)
    assert wrap_pi(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert KNOT == pytest.approx(0.514444, rel=1e-5)
