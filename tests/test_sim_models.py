"""The two craft models: MMG regressors against forces and gradients, mirror symmetry,
LCAC behaviour of the physics model (speed, turning circles, hump), RK4 order."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim.integrate import rk4_step, simulate
from sim.manoeuvres import Hold, initial_state, straight_run, trim_pitch, turning_circle, zigzag
from sim.metrics import metrics_for_trajectory
from sim.mmg import COEFFICIENT_NAMES, MMGModel
from sim.modelfile import default_model
from sim.physics import PhysicsModel
from sim.units import DEG, KNOT
from sim.wind import WindScenario

PHYS = PhysicsModel()
MMG = default_model()


def _random_inputs(n, seed=0, wind=True):
    rng = np.random.default_rng(seed)
    X = np.array([rng.uniform(-500, 500, n), rng.uniform(-500, 500, n), rng.uniform(-math.pi, math.pi, n),
                  rng.uniform(1, 22, n), rng.uniform(-6, 6, n), rng.uniform(-0.08, 0.08, n)])
    C = np.array([rng.uniform(-0.5, 0.5, n), rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)])
    W = np.array([rng.uniform(0, 12, n) * wind, rng.uniform(0, 2 * math.pi, n)])
    return X, C, W


def _seed_forces(model, x, c, w):
    """The seed's eq. 19-21 written out by hand (with the mirror-symmetric v|v|, u|v| forms)."""
    k = model.coefficients
    p = model.constants.propulsion
    _, _, psi, u, v, r = x
    d, tp, ts, bow = c
    Vw, fw = w
    ua, va = u + Vw * math.cos(fw - psi), v + Vw * math.sin(fw - psi)
    def T(tau):     # ahead tau T_max (1 - u_a/V0); reverse reverse_ratio tau T_max (1 - |u_a|/V0)
        return tau * p.T_max * (1 - ua / p.V0) if tau >= 0 else p.reverse_ratio * tau * p.T_max * (1 - abs(ua) / p.V0)
    Tp, Ts = T(tp), T(ts)
    Pd = p.S_r * 0.5 * p.rho_a * (2 * ua * ua + (abs(Tp) + abs(Ts)) / (p.rho_a * p.A_d))
    beta = math.atan2(-v, u)
    X = (k["X_Au"] * ua + k["X_Auu"] * ua ** 2 + k["X_Avv"] * va ** 2 + k["X_Auv"] * ua * abs(va)
         + k["X_Hu"] * u + k["X_Huu"] * u ** 2 + k["X_Hvv"] * v ** 2 + k["X_Huv"] * u * abs(v)
         - (k["C_R1"] + k["C_R2"] * abs(d) + k["C_R3"] * d * d) * Pd + Tp + Ts)
    YR = -k["C_R4"] * d * Pd
    Y = (k["Y_Av"] * va + k["Y_Avv"] * va * abs(va) + k["Y_Auv"] * ua * va
         + k["Y_Hv"] * v + k["Y_Hvv"] * v * abs(v) + k["Y_Huv"] * u * v + YR + p.F_B * bow)
    N = (k["N_Av"] * va + k["N_Ar"] * r + k["N_Avvv"] * va ** 3 + k["N_Arrr"] * r ** 3
         + k["N_Avvr"] * va ** 2 * r + k["N_Avrr"] * va * r * r
         + k["N_Hv"] * v + k["N_Hr"] * r + k["N_Hbeta"] * beta + k["N_Hvvv"] * v ** 3 + k["N_Hrrr"] * r ** 3
         + k["N_Hvvr"] * v * v * r + k["N_Hvrr"] * v * r * r
         + p.x_R * YR + p.y_P * (Tp - Ts) + p.x_B * p.F_B * bow)
    return np.array([X, Y, N])


def _close(a, b, rel=1e-9):
    a, b = np.asarray(a, float), np.asarray(b, float)
    scale = np.maximum(np.abs(b), 1e-6 * np.max(np.abs(b)) + 1e-300)
    return np.all(np.abs(a - b) <= rel * scale)


# --------------------------------------------------------------------------------------
# MMG: regressor . coefficients == force, by every code path
# --------------------------------------------------------------------------------------

def test_mmg_force_paths_agree_with_the_seed_equations():
    # the seed's terms of the default model (which may be a variant with extra terms)
    m = MMGModel({n: MMG.coefficients[n] for n in COEFFICIENT_NAMES}, MMG.constants)
    assert len(m.theta) == len(COEFFICIENT_NAMES) == 31
    X, C, W = _random_inputs(200, seed=1)
    Phi, F0 = m.regressor_batch(X, C, W)
    Fb = np.einsum("enk,n->ek", Phi, m.theta) + F0
    Mx, My, Jz = m.mass_matrix_diag()
    Db = m.deriv_batch(X, C, W)
    for k in range(X.shape[1]):
        x, c, w = X[:, k], C[:, k], W[:, k]
        f_hand = _seed_forces(m, x, c, w)
        f = np.array(m.forces(x, c, w))
        assert _close(f, f_hand), (k, f, f_hand)
        assert _close(Fb[:, k], f_hand)
        phi, f0 = m.regressor(x, c, w)
        assert _close(m.W @ (m.theta * np.array(phi)) + np.array(f0), f_hand)
        d = np.array(m.deriv(tuple(x), tuple(c), tuple(w)))
        u, v, r, psi = x[3], x[4], x[5], x[2]
        expect = [u * math.cos(psi) - v * math.sin(psi), u * math.sin(psi) + v * math.cos(psi), r,
                  (f_hand[0] + My * v * r) / Mx, (f_hand[1] - Mx * u * r) / My, f_hand[2] / Jz]
        assert _close(d, expect), (k, d, expect)
        assert _close(Db[:, k], d)


def test_mmg_regressor_grad_matches_central_differences():
    m = MMG
    X, C, W = _random_inputs(40, seed=2)
    for k in range(X.shape[1]):
        x, c, w = list(X[:, k]), tuple(C[:, k]), tuple(W[:, k])
        phi, dphi, f0, df0 = m.regressor_grad(x, c, w)
        assert _close(phi, m.regressor(x, c, w)[0], 1e-12)
        for j, idx in enumerate((3, 4, 5, 2)):          # d/du, d/dv, d/dr, d/dpsi
            h = 1e-6 * max(1.0, abs(x[idx]))
            xp, xm = list(x), list(x)
            xp[idx] += h
            xm[idx] -= h
            (pp, fp), (pm, fm) = m.regressor(xp, c, w), m.regressor(xm, c, w)
            fd = (np.array(pp) - np.array(pm)) / (2 * h)
            an = np.array(dphi[j], dtype=float)
            tol = 1e-5 * (np.abs(fd) + np.max(np.abs(fd)) * 1e-6 + 1e-9)
            assert np.all(np.abs(an - fd) <= tol), (k, j, np.flatnonzero(np.abs(an - fd) > tol))
            if idx in (3, 2):
                fdX0 = (fp[0] - fm[0]) / (2 * h)
                fdN0 = (fp[2] - fm[2]) / (2 * h)
                aX0, aN0 = (df0[0], df0[2]) if idx == 3 else (df0[1], df0[3])
                assert aX0 == pytest.approx(fdX0, rel=1e-5, abs=1e-6)
                assert aN0 == pytest.approx(fdN0, rel=1e-5, abs=1e-6)


def test_thrust_falls_with_the_airspeed_along_it():
    from sim.propulsion import Propulsion, thrust
    p = Propulsion()
    assert thrust(1.0, 0.0, p) == p.T_max and thrust(-1.0, 0.0, p) == -p.reverse_ratio * p.T_max
    assert 0 < thrust(1.0, 20.0, p) < p.T_max                  # ahead, moving ahead
    assert -p.reverse_ratio * p.T_max < thrust(-1.0, -10.0, p) < 0   # reverse pitch, moving astern
    assert thrust(0.5, 10.0, p) * p.reverse_ratio == pytest.approx(-thrust(-0.5, -10.0, p))
    assert thrust(-1.0, 10.0, p) == pytest.approx(thrust(-1.0, -10.0, p))   # reverse pitch going ahead: no gain
    assert np.allclose(thrust(np.array([0.5, -0.5]), np.array([10.0, -10.0]), p),
                       [thrust(0.5, 10.0, p), thrust(-0.5, -10.0, p)])
    tr = simulate(PHYS, (0, 0, 0, 0, 0, 0), Hold(0.0, -1.0, -1.0), 400.0, 0.05, log_dt=5.0)
    assert -10.0 < tr.x[-1, 3] < -3.0                          # backs at a bounded speed
    # the crash stop from 40 kn against lcac.md's 500 yd: tests/test_sim_stopping.py


def test_mmg_rejects_bad_coefficients():
    with pytest.raises(ValueError, match="unknown coefficient"):
        MMGModel({"X_Au": 1.0, "bogus": 2.0})
    with pytest.raises(ValueError, match="expected 31"):
        MMGModel(np.zeros(5))
    with pytest.raises(ValueError, match="finite"):
        MMGModel(np.full(31, np.nan))


def test_physics_batch_equals_scalar():
    X, C, W = _random_inputs(300, seed=5)
    X[3:5, :4] = 0.0                       # at rest
    X[3, 4:8] = -3.0                       # astern
    F, F0 = PHYS.forces_batch(X, C, W)
    D = PHYS.deriv_batch(X, C, W)
    for k in range(X.shape[1]):
        f, f0 = PHYS.forces(X[:, k], C[:, k], W[:, k])
        assert _close(F[:, k], f, 1e-12) and _close(F0[:, k], f0, 1e-12)
        assert _close(D[:, k], PHYS.deriv(X[:, k], C[:, k], W[:, k]), 1e-12)


# --------------------------------------------------------------------------------------
# mirror symmetry
# --------------------------------------------------------------------------------------

def _mirror(tr):
    x = tr.x.copy()
    x[:, 1:3] *= -1
    x[:, 4:6] *= -1
    return x


@pytest.mark.parametrize("model", [PHYS, MMG], ids=["physics", "mmg"])
def test_mirror_symmetry(model):
    """Rudder, bow thruster, pitch difference and wind mirrored: y, psi, v, r change sign."""
    x0 = initial_state(25.0)
    law = Hold(12 * DEG, 0.8, 0.6, 0.3, start_s=1.0)
    mlaw = Hold(-12 * DEG, 0.6, 0.8, -0.3, start_s=1.0)
    w, mw = WindScenario(6.0, 50.0), WindScenario(6.0, -50.0)
    a = simulate(model, x0, law, 60.0, 0.05, w, 0.5)
    b = simulate(model, x0, mlaw, 60.0, 0.05, mw, 0.5)
    assert np.max(np.abs(a.x[:, 2])) > 0.5                   # it did turn
    assert np.allclose(b.x, _mirror(a), rtol=1e-9, atol=1e-9 * np.max(np.abs(a.x)))


def test_mirror_symmetry_of_the_zigzag():
    a = zigzag(PHYS, 15, duration_s=80, dt=0.05)
    b = zigzag(PHYS, 15, duration_s=80, dt=0.05, port_first=True)
    assert np.allclose(b.x, _mirror(a), rtol=1e-9, atol=1e-9 * np.max(np.abs(a.x)))


# --------------------------------------------------------------------------------------
# LCAC behaviour (physics model) and a sane default MMG model
# --------------------------------------------------------------------------------------

def test_straight_run_reaches_and_holds_its_steady_speed():
    tr = straight_run(PHYS, 0.0, 1.0, duration_s=500, dt=0.05, log_dt=1.0)
    V = tr.x[:, 3] / KNOT
    assert 38.0 <= V[-1] <= 45.0                              # 40+ kn at full pitch
    assert abs(V[-1] - V[-60]) < 0.05                         # held over the last minute
    assert np.all(np.abs(tr.x[:, 4]) < 1e-9) and np.all(np.abs(tr.x[:, 2]) < 1e-12)


@pytest.mark.parametrize("model", [PHYS, MMG], ids=["physics", "mmg"])
def test_trim_pitch_holds_30_kn(model):
    x0 = initial_state(30.0)
    p = trim_pitch(model, x0[3])
    assert 0.3 < p < 1.0
    tr = simulate(model, x0, Hold(0.0, p, p), 300.0, 0.05, log_dt=1.0)
    assert np.max(np.abs(tr.x[:, 3] / KNOT - 30.0)) < 1e-6


@pytest.fixture(scope="module")
def physics_turns():
    return {d: metrics_for_trajectory(turning_circle(PHYS, d, duration_s=max(600.0, 8000.0 / d), dt=0.05))
            for d in (5, 8, 10, 13, 15)}


def test_turning_radius_and_speed_fall_as_the_rudder_grows(physics_turns):
    R = [physics_turns[d]["steady_radius_m"] for d in (5, 8, 10, 13, 15)]
    V = [physics_turns[d]["steady_speed_kn"] for d in (5, 8, 10, 13, 15)]
    assert all(np.isfinite(R)) and all(np.isfinite(V))
    assert all(a > b for a, b in zip(R, R[1:])), R
    assert all(a > b for a, b in zip(V, V[1:])), V
    # LCAC handling: 2000 yd or more turning radius at speed with gentle rudder
    assert R[0] > 1829.0


def test_turn_drift_is_large_and_the_hump_is_met_from_13_deg(physics_turns):
    drift = [physics_turns[d]["drift_deg"] for d in (5, 8, 10, 13, 15)]
    assert all(a < b for a, b in zip(drift, drift[1:]))
    assert drift[0] > 3.0 and drift[-1] > 12.0
    hump_kn = 0.56 * math.sqrt(9.81 * PHYS.params.L_c) / KNOT   # Fr = 0.56 on the cushion length
    for d in (5, 8, 10):
        assert physics_turns[d]["steady_speed_kn"] > hump_kn + 5, d
    for d in (13, 15):
        assert physics_turns[d]["steady_speed_kn"] < hump_kn, d


def test_gentle_zigzags_stay_above_the_hump():
    for a in (5, 10):
        tr = zigzag(PHYS, a, duration_s=200, dt=0.05, log_dt=1.0)
        assert np.min(np.hypot(tr.x[:, 3], tr.x[:, 4])) / KNOT > 25.0, a


def test_default_mmg_turns_both_ways_and_does_not_diverge():
    s = metrics_for_trajectory(turning_circle(MMG, 30, duration_s=300, dt=0.05))
    p = metrics_for_trajectory(turning_circle(MMG, -30, duration_s=300, dt=0.05))
    assert s["steady_radius_m"] == pytest.approx(p["steady_radius_m"], rel=1e-6)
    assert s["turn_side"] == "starboard" and p["turn_side"] == "port"
    z = zigzag(MMG, 25, duration_s=240, dt=0.05, log_dt=1.0)
    assert np.all(np.isfinite(z.x))
    assert np.max(np.hypot(z.x[:, 3], z.x[:, 4])) / KNOT < 31.0
    assert np.min(z.x[:, 3]) > 2.0


# --------------------------------------------------------------------------------------
# RK4 order
# --------------------------------------------------------------------------------------

@pytest.mark.parametrize("model", [PHYS, MMG], ids=["physics", "mmg"])
def test_rk4_converges_at_fourth_order(model):
    """A smooth manoeuvre (controls constant, already in a turn): halving dt divides the
    error at t = 20 s by about 16."""
    x0 = (0.0, 0.0, 0.0, 14.0, -1.0, 0.01)
    c, w = (10 * DEG, 0.7, 0.7, 0.0), (2.0, -1.2)     # air from port: v_a stays < 0 (no |v_a| kink)

    def run(h):
        x = x0
        for _ in range(int(round(20.0 / h))):
            x = rk4_step(model.deriv, x, c, w, h)
        return np.array(x)

    ref = run(0.0125)
    e = [np.max(np.abs(run(h) - ref)) for h in (0.4, 0.2, 0.1)]
    for a, b in zip(e, e[1:]):
        assert 14.0 < a / b < 18.0, e


def test_trim_pitch_uses_the_initial_heading_in_wind():
    """Heading east into a 6 m/s easterly needs more pitch than heading north across it."""
    w = WindScenario(6.0, 90.0)
    p_east = trim_pitch(PHYS, 15.0, w, math.pi / 2)
    p_north = trim_pitch(PHYS, 15.0, w, 0.0)
    assert p_east > p_north + 0.02
    d = PHYS.deriv((0, 0, math.pi / 2, 15.0, 0, 0), (0, p_east, p_east, 0), w.at(0.0))
    assert abs(d[3]) < 1e-9
    tr = turning_circle(PHYS, 0.0, speed_kn=25.0, heading_deg=90.0, wind=w, duration_s=60, dt=0.05)
    assert tr.meta["pitch"] == pytest.approx(trim_pitch(PHYS, 25.0 * KNOT, w, math.pi / 2))
    assert np.max(np.abs(tr.x[:, 3] - 25.0 * KNOT)) < 1e-6     # the speed is held
