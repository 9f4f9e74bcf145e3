"""app.training.recorder.TrackRecorder: each session's track at 10 Hz, bounded, as a trial log."""
from __future__ import annotations

import math

import numpy as np
import pytest

from app.training.recorder import CHUNK_ROWS, TrackRecorder
from sim.triallog import read_trial_log, trial_log_to_csv
from sim.units import DEG


def snap(t, psi=0.0, rudder=0.0):
    return {"t": t, "x": 10.0 * t, "y": -2.0 * t, "psi": psi, "u": 10.0, "v": -0.5, "r": 0.01,
            "act": (rudder, 0.6, 0.7, 0.1), "wind": (3.0, math.radians(45.0))}


def stream_times(seconds, hz=50.0, stream_hz=20.0):
    """The times of the stream ticks of the physics process (as app.training.streaming.StateHub)."""
    ratio = stream_hz / hz
    return [k / hz for k in range(int(seconds * hz)) if math.floor((k + 1) * ratio) != math.floor(k * ratio)]


def test_rows_every_tenth_of_a_second_from_20_hz_frames():
    rec = TrackRecorder(max_s=600.0)
    for t in stream_times(30.0):
        rec.record("a", snap(t))
    a = rec.array("a")
    d = np.diff(a[:, 0])
    assert len(a) == pytest.approx(300, abs=2)
    assert d.min() > 0.07 and d.max() < 0.13 and abs(d.mean() - 0.1) < 1e-3
    assert a[5, 1] == pytest.approx(10.0 * a[5, 0], rel=1e-6)       # x = 10 t, stored float32


@pytest.mark.parametrize("t0", [0.06, 0.04, 0.55])
def test_a_first_frame_off_the_grid_starts_the_track_at_the_next_grid_point(t0):
    """A session whose first frame the recorder sees at an odd time (it joined late): no short
    first interval, every row on the 0.1 s grid (seen in CI: a 0.06 s first step)."""
    rec = TrackRecorder()
    for t in [t0 + k * 0.05 for k in range(200)]:
        rec.record("a", snap(round(t, 9)))
    d = np.diff(rec.array("a")[:, 0])
    assert rec.array("a")[0, 0] >= math.ceil(t0 / 0.1 - 1e-9) * 0.1 - 1e-9
    assert d.min() > 0.07 and d.max() < 0.13


def test_heading_stays_continuous_across_north():
    rec = TrackRecorder()
    for k, t in enumerate(np.arange(0.0, 60.0, 0.1)):
        rec.record("a", snap(t, psi=(0.2 * t) % (2 * math.pi)))      # 12 deg/s, wraps twice
    psi = rec.array("a")[:, 3]
    assert np.abs(np.diff(psi)).max() < 0.021 and psi[-1] == pytest.approx(0.2 * 59.9, rel=1e-5)


def test_retention_keeps_at_least_max_s_and_is_bounded():
    rec = TrackRecorder(max_s=100.0)
    for t in np.arange(0.0, 1000.0, 0.1):
        rec.record("a", snap(t))
    a = rec.array("a")
    span = a[-1, 0] - a[0, 0]
    assert 100.0 <= span <= 100.0 + 2 * CHUNK_ROWS * 0.1 and rec.rows("a") == len(a)
    assert a[-1, 0] == pytest.approx(999.9)
    last = rec.array("a", last_s=5.0)
    assert len(last) == 51 and last[0, 0] == pytest.approx(994.9)
    rec.drop("a")
    assert rec.rows("a") == 0 and rec.to_trial_log("a", {}) is None


def test_off_records_nothing():
    rec = TrackRecorder(max_s=0.0)
    rec.record("a", snap(0.0))
    rec.record("a", snap(1.0))
    assert not rec.enabled and rec.rows("a") == 0


def test_track_is_a_trial_log_the_reader_accepts():
    rec = TrackRecorder()
    for t in stream_times(20.0):
        rec.record("a", snap(t, psi=math.radians(350.0) + 0.01 * t, rudder=math.radians(12.0)))
    log = rec.to_trial_log("a", {"manoeuvre": "training session alpha", "session_id": "a"})
    back = read_trial_log(trial_log_to_csv(log).encode(), name="track.csv")
    assert back.meta["session_id"] == "a" and back.meta["manoeuvre"] == "training session alpha"
    assert tuple(back.channels) == ("x", "y", "psi", "u", "v", "r")
    np.testing.assert_allclose(back.rudder, 12.0 * DEG, rtol=1e-6)
    np.testing.assert_allclose(back.pitch_p, 0.6, rtol=1e-6)
    np.testing.assert_allclose(back.wind_from, 45.0 * DEG, rtol=1e-6)
    np.testing.assert_allclose(np.unwrap(back.psi), log.psi, atol=1e-6)   # across 360 deg
    assert len(back.t) == len(log.t) and back.t[-1] == pytest.approx(log.t[-1])
