"""app.training.recorder.TrackSampler (rows at 10 Hz on the session-time grid) and
app.training.recordings.Recordings (every session recorded into the store as it runs)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from app.core.store import Store
from app.training.recorder import TrackSampler
from app.training.recordings import Recordings
from sim.triallog import read_trial_log, trial_log_to_csv
from sim.units import DEG


def snap(t, psi=0.0, rudder=0.0):
    return {"t": t, "x": 10.0 * t, "y": -2.0 * t, "psi": psi, "u": 10.0, "v": -0.5, "r": 0.01,
            "act": (rudder, 0.6, 0.7, 0.1), "wind": (3.0, math.radians(45.0))}


def stream_times(seconds, hz=50.0, stream_hz=20.0, t0=0.0):
    """The times of the stream ticks of the physics process (as app.training.streaming.StateHub)."""
    ratio = stream_hz / hz
    return [t0 + k / hz for k in range(int(seconds * hz)) if math.floor((k + 1) * ratio) != math.floor(k * ratio)]


class FakeSession:
    def __init__(self, sid="a", name="alpha"):
        self.id, self.name, self.model_id = sid, name, "default"
        self.speed_kn, self.heading_deg, self.x0_m, self.y0_m = 30.0, 10.0, 0.0, 0.0


@pytest.fixture
def recs(tmp_path):
    store = Store(tmp_path / "acv.sqlite3")
    r = Recordings(store)
    yield r
    store.close()


def sampled(times, **kw):
    s = TrackSampler()
    return np.array([row for t in times if (row := s.sample(snap(t, **kw))) is not None])


def test_rows_every_tenth_of_a_second_from_20_hz_frames():
    a = sampled(stream_times(30.0))
    d = np.diff(a[:, 0])
    assert len(a) == pytest.approx(300, abs=2)
    assert d.min() > 0.07 and d.max() < 0.13 and abs(d.mean() - 0.1) < 1e-3
    assert a[5, 1] == pytest.approx(10.0 * a[5, 0])


@pytest.mark.parametrize("t0", [0.06, 0.04, 0.55])
def test_a_first_frame_off_the_grid_starts_the_track_at_the_next_grid_point(t0):
    """A session whose first frame the recorder sees at an odd time (it joined late): no short
    first interval, every row on the 0.1 s grid (seen in CI: a 0.06 s first step)."""
    a = sampled([round(t0 + k * 0.05, 9) for k in range(200)])
    d = np.diff(a[:, 0])
    assert a[0, 0] >= math.ceil(t0 / 0.1 - 1e-9) * 0.1 - 1e-9
    assert d.min() > 0.07 and d.max() < 0.13


def test_heading_stays_continuous_across_north():
    s = TrackSampler()
    rows = [s.sample(snap(t, psi=(0.2 * t) % (2 * math.pi))) for t in np.arange(0.0, 60.0, 0.1)]
    psi = np.array([r[3] for r in rows if r is not None])
    assert np.abs(np.diff(psi)).max() < 0.021 and psi[-1] == pytest.approx(0.2 * 59.9, rel=1e-5)


def test_rows_reach_the_store_at_each_flush_and_memory_holds_only_what_waits(recs, tmp_path):
    rid = recs.start(FakeSession())
    for k, t in enumerate(stream_times(120.0)):
        recs.record("a", snap(t))
        if k % 10 == 9:                    # the writer's flush, every 0.5 s of frames
            recs.flush()
            assert recs.buffered() == 0
        assert recs.buffered() <= 6        # never more than one flush's rows wait in memory
    recs.flush()
    # a second connection (another process after a crash) reads every row
    other = Recordings(Store(tmp_path / "acv.sqlite3"))
    a = other.array(rid)
    assert len(a) == pytest.approx(1200, abs=2) and a[-1, 0] == pytest.approx(119.9, abs=0.06)
    r = other.get(rid)
    assert r["rows"] == len(a) and r["running"] and r["duration_s"] == pytest.approx(a[-1, 0] - a[0, 0])
    last = other.array(rid, last_s=5.0)
    assert len(last) == pytest.approx(50, abs=1) and last[-1, 0] == a[-1, 0]


def test_rows_before_start_are_kept_and_a_session_never_started_is_forgotten(recs):
    """The physics may send a frame before the API has started the recording: those rows belong
    to it; a session nobody starts a recording for holds nothing for long."""
    for t in stream_times(1.0):
        recs.record("a", snap(t))
    rid = recs.start(FakeSession())
    for t in stream_times(1.0, t0=1.0):
        recs.record("a", snap(t))
    recs.flush()
    assert recs.array(rid)[0, 0] < 0.2 and len(recs.array(rid)) == pytest.approx(19, abs=1)
    recs.record("z", snap(0.0))
    recs._live["z"].seen -= 11.0
    recs.flush()
    assert "z" not in recs._live


def test_ending_closes_the_recording_and_it_outlives_the_session(recs):
    rid = recs.start(FakeSession())
    for t in stream_times(3.0):
        recs.record("a", snap(t))
    recs.event("a", 1.0, "wind", {"speed_mps": 10.0})
    assert recs.running(rid)
    recs.end("a", "the session was deleted by the instructor")
    r = recs.get(rid)
    assert not r["running"] and r["end_reason"].startswith("the session was deleted") and not recs.running(rid)
    assert r["rows"] == pytest.approx(30, abs=1)
    recs.record("a", snap(3.1))            # late frames of an ended session start nothing
    recs.flush()
    assert recs.get(rid)["rows"] == r["rows"]
    ev, n = recs.events(rid, 10, 0)
    assert n == 1 and ev[0]["kind"] == "wind" and ev[0]["data"] == {"speed_mps": 10.0}
    assert recs.delete(rid) and recs.get(rid) is None and recs.array(rid).shape == (0, 13)


def test_the_score_goes_with_the_recording(recs):
    rid = recs.start(FakeSession())
    recs.set_score("a", {"total": 40, "finished": False, "objectives": []})
    recs.flush()
    assert recs.get(rid)["score"]["total"] == 40
    recs.set_score("a", {"total": 85, "finished": True, "objectives": [{"id": "g1", "status": "passed"}]})
    recs.end("a", "done")
    r = recs.get(rid)
    assert r["score"] == {"total": 85, "finished": True, "objectives": [{"id": "g1", "status": "passed"}]}


def test_commands_coalesce_to_ten_a_second(recs):
    rid = recs.start(FakeSession())
    for k in range(1000):                  # 1000 commands in 10 s: a flood
        recs.event("a", k * 0.01, "command", {"rudder": k * 1e-4})
    recs.flush()
    ev, n = recs.events(rid, 1000, 0, "command")
    assert n == 100 and sum(e["data"]["n"] for e in ev) == 1000
    assert ev[0]["data"]["rudder"] == pytest.approx(9e-4)      # the last of its 0.1 s


def test_a_crash_leaves_open_recordings_that_the_next_start_closes(tmp_path):
    store = Store(tmp_path / "acv.sqlite3")
    recs = Recordings(store)
    rid = recs.start(FakeSession())
    for t in stream_times(2.0):
        recs.record("a", snap(t))
    recs.flush()
    # no stop(): the process died; the next start closes it where its last row is
    again = Recordings(Store(tmp_path / "acv.sqlite3"))
    assert again.close_unfinished() == 1
    r = again.get(rid)
    assert not r["running"] and r["end_reason"] == "the server stopped" and r["rows"] == pytest.approx(20, abs=1)


def test_limits_are_written_into_the_recording(tmp_path):
    store = Store(tmp_path / "acv.sqlite3")
    recs = Recordings(store, max_s=5.0)
    rid = recs.start(FakeSession())
    for t in stream_times(10.0):
        recs.record("a", snap(t))
    recs.flush()
    r = recs.get(rid)
    assert r["duration_s"] == pytest.approx(5.0, abs=0.11) and "track_s" in r["truncated"]
    small = Recordings(store, max_bytes=2000)
    rid2 = small.start(FakeSession("b"))
    for k, t in enumerate(stream_times(10.0)):
        small.record("b", snap(t))
        if k % 10 == 9:
            small.flush()
    r2 = small.get(rid2)
    assert "recordings_max_mb" in r2["truncated"] and r2["bytes"] < 4000


def test_off_records_nothing(tmp_path):
    recs = Recordings(Store(tmp_path / "acv.sqlite3"), max_s=0.0)
    assert recs.start(FakeSession()) is None
    recs.record("a", snap(0.0))
    assert not recs.enabled and recs.buffered() == 0


def test_track_is_a_trial_log_the_reader_accepts(recs):
    rid = recs.start(FakeSession())
    for t in stream_times(20.0):
        recs.record("a", snap(t, psi=math.radians(350.0) + 0.01 * t, rudder=math.radians(12.0)))
    recs.flush()
    log = recs.to_trial_log(rid, {"manoeuvre": "training session alpha", "session_id": "a"})
    back = read_trial_log(trial_log_to_csv(log).encode(), name="track.csv")
    assert back.meta["session_id"] == "a" and back.meta["manoeuvre"] == "training session alpha"
    assert tuple(back.channels) == ("x", "y", "psi", "u", "v", "r")
    np.testing.assert_allclose(back.rudder, 12.0 * DEG, rtol=1e-6)
    np.testing.assert_allclose(back.pitch_p, 0.6, rtol=1e-6)
    np.testing.assert_allclose(back.wind_from, 45.0 * DEG, rtol=1e-6)
    np.testing.assert_allclose(np.unwrap(back.psi), log.psi, atol=1e-6)   # across 360 deg
    assert len(back.t) == len(log.t) and back.t[-1] == pytest.approx(log.t[-1])
