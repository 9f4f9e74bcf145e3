"""Measurement noise (sim.noise): per-channel Gaussian, documented defaults, seeded."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim.noise import NoiseModel
from sim.triallog import TrialLog, read_trial_log, trial_log_to_csv
from sim.units import DEG


def clean_log(n, psi0=0.0, with_velocity=True):
    t = 0.1 * np.arange(n)
    z = np.zeros(n)
    return TrialLog(t=t, x=10.0 * t, y=z + 3.0, psi=z + psi0, u=(z + 10.0) if with_velocity else None,
                    v=z.copy() if with_velocity else None, r=z.copy(), rudder=z + 0.1,
                    pitch_p=z + 0.7, pitch_s=z + 0.7, wind_speed=z + 2, wind_from=z + 1,
                    meta={"craft": "test"})


def test_defaults_are_the_documented_ones():
    m = NoiseModel()
    assert (m.position_m, m.heading_deg, m.yaw_rate_degps, m.velocity_mps) == (0.5, 0.2, 0.1, 0.05)
    assert m.sigmas() == pytest.approx((0.5, 0.5, 0.2 * DEG, 0.05, 0.05, 0.1 * DEG))


def test_standard_deviations_on_a_long_log():
    log = clean_log(40_000)
    m = NoiseModel(position_m=0.5, heading_deg=0.2, yaw_rate_degps=0.1, velocity_mps=0.05, seed=4)
    noisy = m.apply(log)
    for name, sigma in zip(("x", "y", "psi", "u", "v", "r"), m.sigmas()):
        e = getattr(noisy, name) - getattr(log, name)
        assert np.std(e) == pytest.approx(sigma, rel=0.10), name
        assert abs(np.mean(e)) < 0.05 * sigma, name
    # the channels are independent of each other
    c = np.corrcoef(noisy.x - log.x, noisy.y - log.y)[0, 1]
    assert abs(c) < 0.03
    # controls and wind are logged as they were
    for name in ("rudder", "pitch_p", "pitch_s", "bow", "wind_speed", "wind_from"):
        np.testing.assert_array_equal(getattr(noisy, name), getattr(log, name))


def test_other_sigmas_scale():
    log = clean_log(20_000)
    noisy = NoiseModel(position_m=2.0, heading_deg=1.0, yaw_rate_degps=0.0, velocity_mps=0.0,
                       seed=1).apply(log)
    assert np.std(noisy.x - log.x) == pytest.approx(2.0, rel=0.1)
    assert np.std(noisy.psi - log.psi) == pytest.approx(1.0 * DEG, rel=0.1)
    np.testing.assert_array_equal(noisy.r, log.r)
    np.testing.assert_array_equal(noisy.u, log.u)


def test_seed_reproducibility():
    log = clean_log(500)
    a = NoiseModel(seed=7).apply(log)
    b = NoiseModel(seed=7).apply(log)
    c = NoiseModel(seed=8).apply(log)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.psi, b.psi)
    assert not np.allclose(a.x, c.x)
    # a channel's noise does not depend on which other channels the log has
    d = NoiseModel(seed=7).apply(clean_log(500, with_velocity=False))
    np.testing.assert_array_equal(d.x, a.x)
    np.testing.assert_array_equal(d.r, a.r)
    assert d.u is None


def test_apply_returns_a_new_log_and_none_adds_nothing():
    log = clean_log(300)
    x0 = log.x.copy()
    noisy = NoiseModel(seed=2).apply(log)
    np.testing.assert_array_equal(log.x, x0)          # input untouched
    assert noisy is not log and noisy.meta is not log.meta
    assert "gaussian" in noisy.meta["noise"] and "noise" not in log.meta
    quiet = NoiseModel.none().apply(log)
    for name in ("x", "y", "psi", "u", "v", "r"):
        np.testing.assert_array_equal(getattr(quiet, name), getattr(log, name))
    assert quiet.meta["noise"] == "none" and NoiseModel.none().is_none


def test_heading_stays_continuous_across_north_and_through_the_file():
    log = clean_log(2000, psi0=0.0)              # heading north: the noise crosses 0/360
    noisy = NoiseModel(seed=3).apply(log)
    assert np.any(noisy.psi < 0) and np.any(noisy.psi > 0)
    assert np.max(np.abs(np.diff(noisy.psi))) < 2 * DEG       # no 360 deg jumps
    text = trial_log_to_csv(noisy)
    heading = np.array([float(ln.split(",")[3]) for ln in text.splitlines()[4:]])
    assert heading.min() >= 0 and heading.max() < 360 and heading.max() > 359
    back = read_trial_log(text)
    k = (back.psi - noisy.psi) / (2 * math.pi)
    assert np.all(np.abs(k - np.round(k[0])) < 1e-7)


@pytest.mark.parametrize("kw", [{"position_m": -1.0}, {"heading_deg": float("nan")},
                                {"velocity_mps": "0.1"}, {"seed": -1}, {"seed": 1.5}])
def test_bad_parameters(kw):
    with pytest.raises(ValueError):
        NoiseModel(**kw)
