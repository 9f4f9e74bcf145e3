"""Sensors away from the CG (sim.sensors, and the trial-log metadata gnss_offset_m and
velocity_offset_m): signs, consistency with the kinematics, the reader, and what an uncorrected
antenna offset does to an identification."""
from __future__ import annotations

import math

import numpy as np
import pytest

import ident
from ident.trials import fit_set, reference_model, turning_trial
from sim.noise import NoiseModel
from sim.sensors import cg_position, cg_velocity, sensor_position, sensor_velocity
from sim.triallog import TrialLogError, read_trial_log, trial_log_to_csv


@pytest.fixture(scope="module")
def model():
    return reference_model()


@pytest.mark.parametrize("psi_deg,fwd,stbd,dx,dy", [
    (0.0, 10.0, 0.0, 10.0, 0.0),      # heading north: forward is north
    (90.0, 10.0, 0.0, 0.0, 10.0),     # heading east: forward is east
    (0.0, 0.0, 2.0, 0.0, 2.0),        # heading north: starboard is east
    (90.0, 0.0, 2.0, -2.0, 0.0),      # heading east: starboard is south
])
def test_signs_of_the_antenna_position(psi_deg, fwd, stbd, dx, dy):
    xa, ya = sensor_position(100.0, 50.0, math.radians(psi_deg), fwd, stbd)
    assert (xa - 100.0, ya - 50.0) == (pytest.approx(dx, abs=1e-12), pytest.approx(dy, abs=1e-12))
    assert cg_position(xa, ya, math.radians(psi_deg), fwd, stbd) == (pytest.approx(100.0), pytest.approx(50.0))


def test_velocity_offset_matches_the_kinematics_of_the_position_offset(model):
    """Differentiate the antenna's track of a turning circle and rotate it into the body axes:
    that is sensor_velocity at the same point (ties both conventions to psi' = r)."""
    lg = turning_trial(model, 25.0, log_dt=0.02)
    fwd, stbd = 8.0, -1.5
    xa, ya = sensor_position(lg.x, lg.y, lg.psi, fwd, stbd)
    xd, yd = np.gradient(xa, lg.t), np.gradient(ya, lg.t)
    c, s = np.cos(lg.psi), np.sin(lg.psi)
    ub, vb = xd * c + yd * s, -xd * s + yd * c
    ua, va = sensor_velocity(lg.u, lg.v, lg.r, fwd, stbd)
    k = slice(5, -5)
    assert np.max(np.abs(ub[k] - ua[k])) < 2e-3 and np.max(np.abs(vb[k] - va[k])) < 2e-3
    assert np.max(np.abs(va - lg.v)) > 0.5          # a turn: the bow moves to starboard faster than the CG
    u, v = cg_velocity(ua, va, lg.r, fwd, stbd)
    np.testing.assert_allclose(np.column_stack([u, v]), np.column_stack([lg.u, lg.v]), atol=1e-12)


def _antenna_log(lg, fwd, stbd, meta, uv=True):
    xa, ya = sensor_position(lg.x, lg.y, lg.psi, fwd, stbd)
    ch = dict(x=xa, y=ya)
    if uv:
        ch["u"], ch["v"] = sensor_velocity(lg.u, lg.v, lg.r, fwd, stbd)
    else:
        ch["u"] = ch["v"] = None
    return lg.copy(**ch, meta={**lg.meta, **meta})


def test_the_reader_moves_positions_and_velocities_to_the_cg(model):
    lg = turning_trial(model, 25.0)
    text = trial_log_to_csv(_antenna_log(lg, 8.5, -1.2, {"gnss_offset_m": "8.5, -1.2"}))
    text = text.replace("# gnss_offset_m: 8.5, -1.2", "# gnss_offset_m: 8.5, -1.2\n# velocity_offset_m: 8.5; -1.2")
    back = read_trial_log(text)
    assert np.max(np.abs(back.x - lg.x)) < 1e-3 and np.max(np.abs(back.v - lg.v)) < 1e-5
    assert "gnss_offset_m" not in back.meta and "8.5 m forward, -1.2 m to starboard" in back.meta["position_reference"]
    assert "velocity_reference" in back.meta
    again = read_trial_log(trial_log_to_csv(back))            # written back: not moved twice
    assert np.max(np.abs(again.x - back.x)) < 1e-3


@pytest.mark.parametrize("value,words", [("8.5", "expected 'FORWARD, STARBOARD'"), ("a, b", "expected"),
                                         ("500, 0", r"within \+-100 m"), ("nan, 0", "within")])
def test_bad_offsets_name_their_line(model, value, words):
    text = trial_log_to_csv(turning_trial(model, 25.0).copy(meta={"gnss_offset_m": value}))
    with pytest.raises(TrialLogError, match=words) as ei:
        read_trial_log(text, name="a.csv")
    assert ei.value.row == 2 and "a.csv, line 2" in str(ei.value)


def test_an_offset_without_its_channels_is_a_warning(model):
    lg = turning_trial(model, 25.0).copy(x=None, y=None, meta={"gnss_offset_m": "5, 0"})
    back = read_trial_log(trial_log_to_csv(lg))
    assert any("'gnss_offset_m' given but the log has no positions" in w for w in back.warnings)


def test_an_uncorrected_antenna_offset_biases_the_identification(model):
    """GNSS-only logs (positions, heading, yaw rate) of an antenna 8 m forward of the CG: read
    without the offset the estimates are off by over a hundred standard deviations; with it they
    are within the intervals."""
    clean = fit_set(model, None)
    names = list(model.coefficient_names)
    worst = {}
    for label, meta in (("raw", {}), ("corrected", {"gnss_offset_m": "8, 0"})):
        logs = [read_trial_log(trial_log_to_csv(NoiseModel(seed=k).apply(_antenna_log(lg, 8.0, 0.0, meta, uv=False))))
                for k, lg in enumerate(clean)]
        r = ident.identify(logs, method="ekf", base_model=model)
        st = r.identifiability["status"]
        z = [abs(r.theta[names.index(n)] - model.coefficients[n]) / r.std[names.index(n)]
             for n in r.free if st[n] == "identified"]
        assert len(z) >= 18
        worst[label] = max(z)
        lv = [t["innovation_levels"] for t in r.history[-1]["trials"]]
        warned = [w for w in r.warnings if "the innovations of" in w]
        if label == "raw":          # the EKF's per-channel innovation levels say the data do not fit
            assert max(max(t["x"], t["y"]) for t in lv) > 3.0, lv
            named = {c.strip() for w in warned for c in w.split("the innovations of ")[1].split(" are ")[0].split(",")}
            assert {"x", "y"} & named, warned
        else:
            assert all(0.7 < v < 1.4 for t in lv for v in t.values()) and not warned, (lv, warned)
    assert worst["raw"] > 20.0 and worst["corrected"] < 4.5, worst


def test_output_error_calibrates_an_unknown_antenna_offset_and_compass_bias(model):
    """Logs whose metadata say nothing of the sensors: a GNSS antenna 8 m forward and 1 m to port,
    a compass reading 1 deg high.  Output error with calibrate finds both (within 4 std) and the
    coefficients as if the sensors had been at the CG; the report says so."""
    clean = fit_set(model, None)
    logs = []
    for k, lg in enumerate(clean):
        xa, ya = sensor_position(lg.x, lg.y, lg.psi, 8.0, -1.0)
        logs.append(NoiseModel(seed=k).apply(lg.copy(x=xa, y=ya, u=None, v=None, psi=lg.psi + math.radians(1.0))))
    r = ident.identify(logs, method="oe", base_model=model, options={"calibrate": ["gnss_offset", "heading_bias"]})
    cal = r.extra["oe"]["calibration"]
    assert abs(cal["gnss_fwd_m"] - 8.0) < 4 * cal["gnss_fwd_m_std"] and cal["gnss_fwd_m_std"] < 0.2
    assert abs(cal["gnss_stbd_m"] + 1.0) < 4 * cal["gnss_stbd_m_std"] and cal["gnss_stbd_m_std"] < 0.2
    assert abs(cal["heading_bias_rad"] - math.radians(1.0)) < 4 * cal["heading_bias_rad_std"]
    assert 0.8 < r.extra["oe"]["s2"] < 1.25                     # the data fit to their noise
    names, st = list(r.names), r.identifiability["status"]
    z = [abs(r.theta[names.index(n)] - model.coefficients[n]) / r.std[names.index(n)]
         for n in r.free if st[n] == "identified"]
    assert len(z) >= 18 and max(z) < 4.5
    from ident.report import write_report
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        write_report(r, f"{d}/r.md")
        md = open(f"{d}/r.md").read()
    assert "## Sensor calibration (output error)" in md and "m forward" in md and "heading bias" in md


def test_calibrate_needs_output_error_and_known_names(model):
    logs = fit_set(model, None)[:1]
    with pytest.raises(ident.IdentificationError, match="needs method 'oe'"):
        ident.identify(logs, method="ekf", base_model=model, options={"calibrate": ["gnss_offset"]})
    with pytest.raises(ident.IdentificationError, match="option calibrate.0: Input should be 'gnss_offset' or 'heading_bias'"):
        ident.identify(logs, method="oe", base_model=model, options={"calibrate": ["lever"]})
