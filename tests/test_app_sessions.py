"""Unit tests of the service's pieces without a server: session stepping (determinism, batching,
equality with sim.integrate.simulate), loop scheduling, rate limiting, store migrations,
settings, tokens, protocol, the craft mesh and its pose."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from app.core.auth import Role, Tokens, load_or_create_tokens
from app.training.craft_mesh import BEAM, LENGTH, hovercraft_parts
from app.training.protocol import CommandMessage, StateMessage, client_message, state_dict
from app.training.realtime import LoopStats, schedule
from app.training.scene import heading_wxyz, world
from app.training.sessions import SessionManager, run_commands
from app.core.settings import SettingsError, load_settings
from app.core.store import MIGRATIONS, Store, StoreError
from app.training.ws import TokenBucket
from sim.integrate import simulate
from sim.manoeuvres import Schedule
from sim.units import DEG
from sim.wind import WindEvent, WindScenario

PLAN = [(0, {"rudder": 10 * DEG}), (150, {"rudder": -20 * DEG, "pitch_port": 0.6}),
        (151, {"bow": 0.5}), (400, {"rudder": 0.0, "pitch_stbd": 0.8})]


def fresh(n_extra=0, batch=True, wind=None):
    m = SessionManager(dt=0.02, batch=batch)
    s = m.create("a", wind=wind or WindScenario(3.0, 60.0, 1.0, 5.0, seed=4))
    for i in range(n_extra):
        o = m.create(f"o{i}", heading_deg=30.0 * i)
        o.submit({"rudder": (-1) ** i * 0.2})
    return m, s


def test_same_commands_same_ticks_same_trajectory_bit_for_bit():
    m1, s1 = fresh()
    m2, s2 = fresh()
    a = run_commands(m1, s1, PLAN, 600)
    b = run_commands(m2, s2, PLAN, 600)
    assert np.array_equal(a, b)
    assert [t for t, _, _ in s1.command_log] == [0, 150, 151, 400]
    # and a different plan gives a different trajectory (the test can fail)
    m3, s3 = fresh()
    c = run_commands(m3, s3, PLAN[:2], 600)
    assert not np.allclose(a, c)


def test_a_command_takes_effect_at_the_next_tick():
    m, s = fresh()
    for _ in range(5):
        m.step_all()
    s.submit({"rudder": 0.3}, seq=7)
    assert s.cmd[0] == 0.0 and s.ack_seq is None
    m.step_all()
    assert s.command_log[-1][0] == 5 and s.cmd[0] == pytest.approx(0.3) and s.ack_seq == 7
    assert s.act[0] == pytest.approx(12 * DEG * 0.02)      # rate-limited: 12 deg/s


def test_batched_group_matches_the_session_stepped_alone():
    m1, s1 = fresh(batch=False)
    m2, s2 = fresh(n_extra=6, batch=True)
    m3, s3 = fresh(n_extra=0, batch=True)
    assert len(m2.sessions) == 7
    a = run_commands(m1, s1, PLAN, 500)
    b = run_commands(m2, s2, PLAN, 500)
    c = run_commands(m3, s3, PLAN, 500)
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-9)      # scalar and vectorised code agree
    assert np.array_equal(b, c)     # and other sessions in the batch do not change a trajectory


def test_session_stepping_equals_sim_simulate():
    """The session follows sim.integrate.simulate's order (command, wind, actuate, RK4)."""
    wind = WindScenario(2.0, 90.0, events=(WindEvent(3.0, 6.0, 135.0, "ramp", 2.0),))
    m = SessionManager(dt=0.02, batch=False)
    s = m.create("a", wind=wind)
    p = s.cmd[1]
    times = [0.0, 2.0, 5.0]
    cmds = [(0.0, p, p, 0.0), (15 * DEG, p, p, 0.0), (-10 * DEG, 0.7, p, 0.2)]
    plan = [(0, {"rudder": 0.0}), (100, {"rudder": 15 * DEG}),
            (250, {"rudder": -10 * DEG, "pitch_port": 0.7, "bow": 0.2})]
    X = run_commands(m, s, plan, 400)
    tr = simulate(s.model, X[0], Schedule.from_arrays(times, cmds), 400 * 0.02, 0.02, wind,
                  u0=cmds[0])
    np.testing.assert_allclose(X, tr.x, rtol=0, atol=1e-9)


def test_positive_rudder_turns_to_starboard():
    m, s = fresh(wind=WindScenario())
    X = run_commands(m, s, [(0, {"rudder": 20 * DEG})], 250)
    assert X[-1, 2] > 0.5 * DEG                    # heading increases (clockwise)
    m2, s2 = fresh(wind=WindScenario())
    assert run_commands(m2, s2, [(0, {"rudder": -20 * DEG})], 250)[-1, 2] < -0.5 * DEG


def test_set_wind_restarts_the_scenario_clock():
    m, s = fresh(wind=WindScenario())
    for _ in range(100):
        m.step_all()
    s.set_wind(WindScenario(0.0, 0.0, events=(WindEvent(1.0, 5.0, 90.0),)))
    for _ in range(49):
        m.step_all()
    assert s.w[0] == 0.0
    m.step_all()
    m.step_all()
    assert s.w == pytest.approx((5.0, math.pi / 2))


def test_loop_schedule_catches_up_then_skips():
    assert schedule(1.0, 0.0, 50, 0.02, 10) == (50, pytest.approx(0.0), 0)
    k, late, skipped = schedule(1.1, 0.0, 50, 0.02, 10)      # 5 ticks behind: run them
    assert (k, skipped) == (50, 0) and late == pytest.approx(0.1)
    k, late, skipped = schedule(2.0, 0.0, 50, 0.02, 10)      # 50 behind: skip ahead
    assert skipped == 50 and k == 100 and 0 <= late < 0.02
    st = LoopStats()
    st.lateness.extend([0.001] * 99 + [0.05])
    st.ticks = 100
    assert st.summary()["lateness_ms"]["p50"] == pytest.approx(1.0)


def test_token_bucket():
    t = [0.0]
    b = TokenBucket(100.0, 20, clock=lambda: t[0])
    assert all(b.take() for _ in range(20)) and not b.take()
    t[0] += 0.1                       # 10 more allowed after 0.1 s
    assert sum(b.take() for _ in range(30)) == 10


def test_store_migrations(tmp_path):
    st = Store(tmp_path / "a.sqlite")
    assert st.version == len(MIGRATIONS)
    st.insert_session({"id": "s1", "name": "n", "model_id": "default", "control_token": "c",
                       "speed_kn": 30.0, "heading_deg": 0.0, "wind": {"speed_mps": 2.0}})
    st.close()
    extra = MIGRATIONS + [("bad", "CREATE TABLE x (a INT); CREATE TABLE x (a INT);")]
    st = Store(tmp_path / "a.sqlite")
    assert st.list_sessions()[0]["wind"] == {"speed_mps": 2.0}
    with pytest.raises(StoreError, match="migration"):
        st.migrate(extra)
    assert st.version == len(MIGRATIONS)                       # rolled back
    assert not st.query("SELECT name FROM sqlite_master WHERE name='x'")
    assert st.migrate(MIGRATIONS + [("x", "CREATE TABLE x (a INT);")]) == len(MIGRATIONS) + 1
    with pytest.raises(StoreError, match="newer"):
        st.migrate(MIGRATIONS)
    assert st.one("PRAGMA journal_mode")["journal_mode"] == "wal"


def test_settings_env_then_overrides():
    s = load_settings({"port": 9001}, env={"ACV_PORT": "9000", "ACV_VISER_PORT": "9100", "ACV_VISER": "0"})
    assert (s.port, s.viser_port, s.viser, s.host) == (9001, 9100, False, "127.0.0.1")
    with pytest.raises(SettingsError, match="physics_hz"):
        load_settings({"physics_hz": -1}, env={})
    with pytest.raises(SettingsError, match="differ"):
        load_settings({"port": 8000, "viser_port": 8000}, env={})


def test_tokens_generated_once_and_kept(tmp_path):
    s = load_settings({"data_dir": tmp_path}, env={})
    t1 = load_or_create_tokens(s)
    t2 = load_or_create_tokens(s)
    assert t1.source == "generated" and t2.source == "data_dir"
    assert (t1.trainee, t1.instructor) == (t2.trainee, t2.instructor) and t1.trainee != t1.instructor
    assert (tmp_path / "tokens.json").stat().st_mode & 0o077 == 0
    e = load_or_create_tokens(load_settings({"data_dir": tmp_path}, env={"ACV_TRAINEE_TOKEN": "t" * 10,
                                                                          "ACV_INSTRUCTOR_TOKEN": "i" * 10}))
    assert e.role_of("i" * 10) is Role.instructor and e.role_of("t" * 10) is Role.trainee
    assert e.role_of("x" * 10) is None and e.role_of(None) is None
    assert Tokens("a", "b").role_of("a") is Role.trainee


def test_protocol_messages():
    m, s = fresh()
    for _ in range(30):
        m.step_all()
    d = state_dict(s.snapshot())
    StateMessage.model_validate(d)                   # every field present and in range
    assert 0.0 <= d["heading_deg"] < 360.0 and d["speed_kn"] > 20
    json.dumps(d, allow_nan=False)
    c = client_message.validate_python({"type": "command", "rudder_deg": 10, "seq": 3})
    assert isinstance(c, CommandMessage) and c.si_values() == {"rudder": pytest.approx(10 * DEG)}
    for bad in ({"type": "command", "rudder_deg": 31}, {"type": "command", "pitch_port": float("nan")},
                {"type": "command", "pitch_port": "1"}, {"type": "command", "bow_thruster": True},
                {"type": "command", "x": 1}, {"type": "ping", "seq": -1}):
        with pytest.raises(ValueError):
            client_message.validate_python(bad)


def test_heading_370_is_reported_as_10():
    m = SessionManager()
    s = m.create("a", heading_deg=360.0)
    s.x = (0.0, 0.0, 370 * DEG, 10.0, 0.0, 0.0)
    assert state_dict(s.snapshot())["heading_deg"] == pytest.approx(10.0)


def _rotate(q, v):
    w, x, y, z = q
    u = np.array([x, y, z])
    return v + 2 * np.cross(u, np.cross(u, v) + w * v)


def test_craft_pose_and_mesh():
    fwd = np.array([1.0, 0.0, 0.0])
    np.testing.assert_allclose(_rotate(heading_wxyz(0.0), fwd), [0, 1, 0], atol=1e-12)        # north = +Y
    np.testing.assert_allclose(_rotate(heading_wxyz(math.pi / 2), fwd), [1, 0, 0], atol=1e-12)  # east = +X
    np.testing.assert_allclose(world(100.0, 20.0), [20.0, 100.0, 0.0])
    parts = hovercraft_parts()
    assert set(parts) == {"skirt", "deck", "sides", "cabin", "propellers"}
    allv = np.vstack([v for v, f, c in parts.values()])
    for v, f, _ in parts.values():
        assert f.min() >= 0 and f.max() < len(v)
    ext = allv.max(axis=0) - allv.min(axis=0)
    assert ext[0] == pytest.approx(LENGTH, rel=0.01) and ext[1] == pytest.approx(BEAM, rel=0.01)
    props = parts["propellers"][0]
    assert props[:, 0].max() < -LENGTH / 4        # the ducted propellers are at the stern


def test_fast_state_encoding_matches_the_model():
    from app.training.protocol import encode_state
    m = SessionManager()
    sessions = [m.create(f"c{i}", heading_deg=45.0 * i, wind=WindScenario(2.0, 350.0, 1.0, 5.0)) for i in range(8)]
    sessions[0].submit({"rudder": 0.2}, seq=3)
    for _ in range(40):
        m.step_all()
    for s in sessions:
        fast = json.loads(encode_state(s.snapshot()))
        ref = state_dict(s.snapshot())
        StateMessage.model_validate(fast)
        assert fast.keys() == ref.keys()
        for k, v in ref.items():
            if isinstance(v, float):
                d = abs(fast[k] - v)
                assert min(d, abs(d - 360.0)) < 1e-3, k
            else:
                assert fast[k] == v, k
    assert json.loads(encode_state(sessions[0].snapshot()))["ack_seq"] == 3


def test_physics_process_frame_round_trip():
    """The packed frame the physics process sends gives back the session's snapshot."""
    from app.training.physics_process import _pack, _unpack
    m, s = fresh(n_extra=2)
    s.submit({"rudder": 0.1}, seq=11)
    for _ in range(30):
        m.step_all()
    ids, a, acks = _pack(m.list())
    for sid, row, ack in zip(ids, a, acks):
        ref = m.get(sid).snapshot()
        got = _unpack(sid, ref["name"], row, ack)
        assert got.keys() == ref.keys()
        for k, v in ref.items():
            if isinstance(v, tuple):
                assert got[k] == pytest.approx(v, abs=0, rel=0)
            else:
                assert got[k] == v, k


def _unstable_model():
    """The default model with its surge damping turned into a strong drive: u grows without
    bound and the state becomes non-finite within a few seconds."""
    from sim.modelfile import default_model
    d = default_model()
    th = d.theta.copy()
    th[d.coefficient_names.index("X_Hu")] = 1e9
    return d.with_coefficients(th, name="unstable")


def test_divergence_is_reported_by_the_physics_process():
    """A session whose model diverges in the physics process is marked diverged in the server
    process (REST shows it), and a sound session next to it keeps running."""
    import time as _time

    from app.training.physics_process import RemoteSessions
    bad, good = _unstable_model(), None
    from sim.modelfile import default_model
    good = default_model()
    models = {"bad": bad, "good": good}
    rs = RemoteSessions(load_settings({"physics_realtime": False, "physics_nice": 0}),
                        model_resolver=lambda mid: (mid, models[mid]))
    rs.start()
    try:
        b = rs.create("b", "bad")
        g = rs.create("g", "good")
        deadline = _time.monotonic() + 20.0
        while b.diverged is None and _time.monotonic() < deadline:
            _time.sleep(0.05)
        assert b.diverged is not None and "diverged" in b.diverged
        t0 = g.t
        _time.sleep(0.5)
        assert g.t > t0 and g.diverged is None
    finally:
        rs.stop()


def _old_database(path, version: int, insert: str) -> Store:
    """A database written by an older service (schema ``version``) with one row, opened (and so
    migrated) by today's Store."""
    import sqlite3

    db = sqlite3.connect(path)
    for _, sql in MIGRATIONS[:version]:
        db.executescript(sql)
    db.execute(f"PRAGMA user_version={version}")
    db.execute(insert)
    db.commit()
    db.close()
    return Store(path)


def test_a_version_4_database_keeps_its_jobs_through_migration_5(tmp_path):
    """A data directory of the service before held-out trials (schema 4): its jobs stay and read
    as holding nothing out."""
    import json as _json

    st = _old_database(tmp_path / "old.sqlite", 4,
                       "INSERT INTO jobs (id, status, method, options_json, trial_ids_json, created_at) "
                       "VALUES ('j-000000000001', 'done', 'ekf', '{}', '[\"abc\"]', 1.0)")
    assert st.version == len(MIGRATIONS) >= 6
    row = st.one("SELECT * FROM jobs WHERE id = 'j-000000000001'")
    assert _json.loads(row["trial_ids_json"]) == ["abc"] and _json.loads(row["held_out_ids_json"]) == []


def test_a_version_5_database_keeps_its_trials_through_migration_6(tmp_path):
    """Trials stored before the per-channel sample counts (schema 5) stay, with samples {}."""
    from app.identification.trials import TrialStore

    st = _old_database(tmp_path / "old.sqlite", 5,
                       "INSERT INTO trials (id, sha256, filename, size_bytes, rows, duration_s, channels_json, "
                       "warnings_json, meta_json, created_at) VALUES ('0123456789abcdef', '0123456789abcdef00', "
                       "'a.csv', 10, 5, 0.4, '[\"x\", \"y\", \"psi\"]', '[]', '{}', 1.0)")
    assert st.version == len(MIGRATIONS) >= 6
    rec = TrialStore._out(st.one("SELECT * FROM trials WHERE id = '0123456789abcdef'"))
    assert rec["channels"] == ["x", "y", "psi"] and rec["samples"] == {} and rec["rows"] == 5


def test_a_version_6_database_keeps_its_sessions_through_migration_7(tmp_path):
    """Sessions stored before their creator was (schema 6) stay, as the instructor's."""
    st = _old_database(tmp_path / "old.sqlite", 6,
                       "INSERT INTO sessions (id, name, model_id, control_token, speed_kn, heading_deg, "
                       "wind_json, created_at) VALUES ('s1', 'n', 'default', 'c', 30.0, 0.0, '{}', 1.0)")
    assert st.version == len(MIGRATIONS) >= 7
    assert [(r["id"], r["created_by"]) for r in st.list_sessions()] == [("s1", "instructor")]
    st.insert_session({"id": "s2", "name": "m", "model_id": "default", "control_token": "d",
                       "speed_kn": 30.0, "heading_deg": 0.0, "wind": {}, "created_by": "trainee"})
    assert [r["created_by"] for r in st.list_sessions()] == ["instructor", "trainee"]
