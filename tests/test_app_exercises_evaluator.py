"""Exercise definitions and their scoring, without a server (issue 13, items 1 and 2).

The evaluator is pure code fed with states: these tests feed it synthetic straight-line paths,
and whole runs of the shipped exercises simulated faster than real time (the SessionManager
stepped in a loop at 10 Hz, the evaluator fed at every step)."""
from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest
from pydantic import ValidationError

from app.training.exercises.evaluator import COLLISION_PENALTY, Evaluator, segment_crossing
from app.training.exercises.schema import Exercise
from app.training.exercises.service import LIBRARY, load_library
from app.training.sessions import SessionManager
from sim.units import KNOT
from sim.wind import WindScenario

SHIPPED = ("hump", "stop", "lane", "beach", "welldeck")


def lib(name: str) -> Exercise:
    return load_library()[name]


def minimal(**kw) -> dict:
    d = {"id": "t", "name": "test", "briefing": "b", "start": {"x_m": 0, "y_m": 0, "heading_deg": 0, "speed_kn": 20},
         "time_limit_s": 100, "objectives": [{"id": "g1", "type": "gate", "a": [100, -10], "b": [100, 10]}]}
    d.update(kw)
    return d


def feed_line(ev: Evaluator, p0, p1, kn: float = 20.0, dt: float = 0.5, psi: float | None = None):
    """Straight from p0 to p1 at kn over the ground, heading along the path (or psi)."""
    dist = math.dist(p0, p1)
    V = kn * KNOT
    h = math.atan2(p1[1] - p0[1], p1[0] - p0[0]) if psi is None else psi
    beta = math.atan2(p1[1] - p0[1], p1[0] - p0[0]) - h     # course - heading: v = V sin(beta)
    u, v = V * math.cos(beta), V * math.sin(beta)
    n = max(1, int(dist / (V * dt)))
    t0 = ev.t if ev.last is not None else 0.0
    out = []
    for k in range(n + 1):
        f = k / n
        out += ev.update(t0 + k * dist / V / n, p0[0] + f * (p1[0] - p0[0]), p0[1] + f * (p1[1] - p0[1]), h, u, v)
    return out


def test_shipped_library_is_complete_and_valid():
    ex = load_library()
    assert set(SHIPPED) <= set(ex)
    for name in SHIPPED:
        e = ex[name]
        assert len(e.briefing) > 80 and e.name and e.objectives
        raw = json.loads((LIBRARY / f"{name}.json").read_text())
        assert {"x_m", "y_m", "heading_deg", "speed_kn"} <= set(raw["start"])
    assert all(o.type == "gate" for o in ex["lane"].objectives) and len(ex["lane"].objectives) >= 3
    assert ex["lane"].wind.speed_mps == 10 and ex["welldeck"].scenery.ship.speed_kn == 5
    assert ex["welldeck"].objectives[0].type == "well_deck" and ex["beach"].objectives[-1].type == "beach_landing"


@pytest.mark.parametrize("change, field", [
    ({"objectives": [{"id": "g1", "type": "gate", "a": [100, -10]}]}, "b"),
    ({"objectives": [{"id": "g1", "type": "gate", "a": [100, -10], "b": [100, 10], "wide": 3}]}, "wide"),
    ({"objectives": [{"id": "g1", "type": "gate", "a": [100, -10], "b": [100, True]}]}, "b"),
    ({"objectives": [{"id": "g1", "type": "tunnel"}]}, "tunnel"),
    ({"start": {"x_m": 0, "y_m": 0, "heading_deg": 400, "speed_kn": 20}}, "heading_deg"),
    ({"time_limit_s": "100"}, "time_limit_s"),
    ({"objectives": [{"id": "g1", "type": "gate", "a": [100, -10], "b": [100, 10]},
                     {"id": "g1", "type": "speed", "min_kn": 10}]}, "unique"),
    ({"objectives": [{"id": "w", "type": "well_deck", "max_closing_kn": 5}]}, "scenery.ship"),
    ({"wind": {"speed_mps": 5, "from_deg": 90, "events": [{"t_s": 10, "speed_mps": 2, "from_deg": 90, "kind": "gust"}]}}, "kind"),
])
def test_bad_definitions_name_the_field(change, field):
    with pytest.raises(ValidationError) as e:
        Exercise.model_validate(minimal(**change))
    assert field in str(e.value), str(e.value)


def test_segment_crossing():
    assert segment_crossing((0, 0), (10, 0), (5, -1), (5, 1)) == pytest.approx((0.5, 0.5))
    assert segment_crossing((0, 0), (4, 0), (5, -1), (5, 1)) is None          # not reached yet
    t, s = segment_crossing((0, 0), (10, 0), (5, 1), (5, 3))                   # the line, beyond b
    assert s < 0 and t == pytest.approx(0.5)


def test_gate_passed_missed_and_in_order():
    ex = Exercise.model_validate(minimal(objectives=[
        {"id": "g1", "type": "gate", "a": [100, -10], "b": [100, 10]},
        {"id": "g2", "type": "gate", "a": [200, -10], "b": [200, 10]},
        {"id": "g3", "type": "gate", "a": [300, -10], "b": [300, 10], "min_kn": 25}]))
    ev = Evaluator(ex)
    feed_line(ev, (0, 0), (150, 5))
    sc = ev.score()["objectives"]
    assert sc[0]["status"] == "passed" and 80 < sc[0]["score"] < 100 and "port" not in sc[0]["detail"]
    # g2 missed: the craft crosses its line 52 m east of its eastern post (b); g2 left to port of the
    # craft, so the craft passed it to starboard
    decided = feed_line(ev, (150, 5), (250, 119))
    assert decided[0]["id"] == "g2" and decided[0]["status"] == "failed"
    assert decided[0]["detail"] == "gate 2 missed by 52 m to starboard", decided[0]["detail"]
    feed_line(ev, (250, 119), (280, 0), kn=20)
    decided = feed_line(ev, (280, 0), (350, 0), kn=20)                        # through g3, too slow
    assert decided[0]["status"] == "failed" and "under the 25 kn" in decided[0]["detail"]
    s = ev.score()
    assert s["finished"] and s["total"] == pytest.approx(sc[0]["score"] / 3, abs=0.1)


def test_gate_missed_to_port_and_only_the_current_gate_counts():
    ex = Exercise.model_validate(minimal(objectives=[
        {"id": "g1", "type": "gate", "a": [100, -10], "b": [100, 10]},
        {"id": "g2", "type": "gate", "a": [50, -10], "b": [50, 10]}]))
    ev = Evaluator(ex)
    d = feed_line(ev, (0, -52), (120, -52))       # crosses g2's line first: g2 is not current, no matter
    assert [x["id"] for x in d] == ["g1"] and d[0]["detail"] == "gate 1 missed by 42 m to port"
    d = feed_line(ev, (120, -52), (120, 0)) + feed_line(ev, (120, 0), (0, 0))   # back south through g2
    assert d and d[0]["id"] == "g2" and d[0]["status"] == "passed"


def test_live_numbers_for_a_gate():
    ex = Exercise.model_validate(minimal())
    ev = Evaluator(ex)
    ev.update(0.0, 0.0, 0.0, 0.0, 10.0, 0.0)
    ev.update(1.0, 20.0, 6.0, 0.0, 10.0, 0.0)
    live = ev.live()
    assert live["id"] == "g1" and live["distance_m"] == pytest.approx(math.hypot(80, 6), abs=0.1)
    assert live["bearing_deg"] == pytest.approx(math.degrees(math.atan2(-6, 80)) % 360, abs=0.1)
    assert live["cross_track_m"] == pytest.approx(6.0)            # + starboard of the leg
    assert live["speed_kn"] == pytest.approx(10 / KNOT, abs=0.01)


def test_time_out_fails_what_is_pending():
    ex = Exercise.model_validate(minimal(time_limit_s=10))
    ev = Evaluator(ex)
    ev.update(0, 0, 0, 0, 1, 0)
    d = ev.update(10.0, 10, 0, 0, 1, 0)
    assert ev.finished and d[0]["status"] == "failed" and "time-out" in d[0]["detail"] and "90 m" in d[0]["detail"]
    assert ev.score()["total"] == 0.0


def test_heading_hold_and_speed():
    ex = Exercise.model_validate(minimal(objectives=[
        {"id": "fast", "type": "speed", "min_kn": 30, "within_s": 100},
        {"id": "hold", "type": "heading_hold", "heading_deg": 350, "tol_deg": 5, "hold_s": 20, "within_s": 60}]))
    ev = Evaluator(ex)
    for k in range(11):                                   # accelerates 0 -> 30 kn in 10 s
        ev.update(k, 0, 0, 0, k * 3 * KNOT, 0)
    s = ev.score()["objectives"]
    assert s[0]["status"] == "passed" and s[0]["score"] == pytest.approx(95.0)
    psi = math.radians(357)                               # 7 deg off 350: outside
    for k in range(11, 30):
        ev.update(k, 0, 0, psi, 15, 0)
    assert ev.score()["objectives"][1]["status"] == "pending"
    psi = math.radians(352)
    for k in range(30, 52):
        ev.update(k, 0, 0, psi, 15, 0)
    s = ev.score()["objectives"][1]
    assert s["status"] == "passed" and s["score"] == pytest.approx(100 - 50 * 2 / 5, abs=0.5), s


def welldeck(max_closing=5.0) -> Evaluator:
    return Evaluator(Exercise.model_validate(minimal(
        start={"x_m": 0, "y_m": 0, "heading_deg": 0, "speed_kn": 10}, time_limit_s=400,
        scenery={"ship": {"start": [300, 0], "heading_deg": 0, "speed_kn": 5, "length_m": 186, "beam_m": 26,
                          "well_deck": {"width_m": 15.2, "length_m": 134}}},
        objectives=[{"id": "in", "type": "well_deck", "max_closing_kn": max_closing}])))


def drive(ev, y_off: float, kn: float, t_end: float, dt: float = 0.1):
    """Straight north at kn, y_off east of the ship's centreline, from 60 m astern of its stern."""
    out, x = [], 300 - 93 - 60.0
    V = kn * KNOT
    for k in range(int(t_end / dt)):
        out += ev.update(k * dt, x + V * k * dt, y_off, 0.0, V, 0.0)
        if ev.finished:
            break
    return out


def test_well_deck_entry_on_the_centreline_passes():
    ev = welldeck()
    d = drive(ev, 0.0, 8.0, 300)            # 3 kn faster than the ship
    assert d and d[0]["status"] == "passed", d
    assert "entered at 3.0 kn closing" in d[0]["detail"] and ev.collision is None
    assert ev.score()["total"] == pytest.approx(100 - 50 * 3 / 5, abs=0.2)


def test_well_deck_wall_ends_the_run():
    ev = welldeck()
    V, s = 8.0 * KNOT, 5 * KNOT
    ev.update(0.0, 300 - 93 - 30, 0.0, 0.0, V, 0.0)             # astern, on the centreline
    ev.update(10.0, 300 + 10 * s - 93 + 8, 0.0, 0.0, V, 0.0)    # 8 m in, on the centreline: clear
    assert ev.collision is None
    d = ev.update(10.5, 300 + 10.5 * s - 93 + 10, 0.6, 0.0, V, 0.0)  # 0.6 m to starboard: the craft's
    assert ev.finished and ev.collision and "well deck's starboard wall" in ev.collision, ev.collision
    assert d[0]["status"] == "failed"                           # side (7.15 m) is past the wall (7.6 m)
    assert ev.score()["total"] == 0.0
    ev = welldeck()
    drive(ev, 0.6, 8.0, 300)                # entering 0.6 m off: the corner meets the stern beside the gate
    assert "stern, starboard of the well-deck gate" in ev.collision, ev.collision
    ev = welldeck()
    drive(ev, 12.0, 8.0, 300)               # beside the gate: the stern
    assert "stern, starboard of the well-deck gate" in ev.collision
    ev = welldeck()
    drive(ev, -21.0, 8.0, 300)              # beside the ship: along her port side, 0.85 m clear
    assert ev.collision is None
    ev = welldeck()
    drive(ev, -16.0, 8.0, 300)              # 16 m to port: the craft's starboard side touches her port side
    assert "port" in ev.collision and "stern" in ev.collision       # her stern, port of the gate


def test_well_deck_too_fast_fails():
    d = drive(welldeck(), 0.0, 12.0, 300)   # 7 kn closing
    assert d[0]["status"] == "failed" and "over the 5 kn limit" in d[0]["detail"]


def test_collision_penalty_in_total():
    ev = welldeck()
    assert COLLISION_PENALTY > 0
    drive(ev, 0.6, 8.0, 300)
    assert ev.score()["collision"] and ev.score()["finished"]


def test_beach_landing():
    ex = lib("beach")
    ev = Evaluator(ex)
    feed_line(ev, (0, 0), (0, 1000), kn=20, psi=math.radians(90))
    d = feed_line(ev, (0, 1000), (0, 1520), kn=12, psi=math.radians(95))
    assert d and d[0]["id"] == "land" and d[0]["status"] == "passed", d
    ev = Evaluator(ex)
    feed_line(ev, (0, 0), (0, 1000), kn=20, psi=math.radians(90))
    d = feed_line(ev, (0, 1000), (0, 1520), kn=20, psi=math.radians(90))
    assert d[0]["status"] == "failed" and "over the 15 kn limit" in d[0]["detail"]
    ev = Evaluator(ex)
    feed_line(ev, (0, 0), (0, 1000), kn=20, psi=math.radians(90))
    d = feed_line(ev, (0, 1000), (-200, 1520), kn=10, psi=math.radians(90))
    assert d[0]["status"] == "failed" and "outside the landing zone" in d[0]["detail"]


# -- whole runs of the shipped exercises, simulated faster than real time ---------------------
def simulate(ex: Exercise, helm, dt: float = 0.1):
    """Run ``ex`` on the default model: helm(session, evaluator) -> command values (SI) or None."""
    m = SessionManager(dt=dt)
    s = m.create("t", ex.model_id, ex.start.speed_kn, ex.start.heading_deg,
                 WindScenario.from_dict(ex.wind.model_dump()), x_m=ex.start.x_m, y_m=ex.start.y_m)
    ev = Evaluator(ex)
    while not ev.finished:
        ev.update(s.t, *s.x[:5])
        c = helm(s, ev)
        if c:
            s.submit(c)
        m.step_all()
    return ev


def lane_helm():
    """A helmsman for a lane of gates: holds a heading (rudder and bow thruster together, PD on the
    heading) that an outer loop sets from the cross-track error of the leg to the current gate,
    with an integral that finds the crab angle the crosswind asks for."""
    st = {"i": 0.0}

    def helm(s, ev):
        o = ev.current()
        if o is None:
            return None
        g = o.spec
        x, y, psi, u, v, r = s.x
        ox, oy = o.origin or ev.start
        cx, cy = (g.a[0] + g.b[0]) / 2, (g.a[1] + g.b[1]) / 2
        course = math.atan2(cy - oy, cx - ox)
        n = math.hypot(cx - ox, cy - oy)
        xte = ((cx - ox) * (y - oy) - (cy - oy) * (x - ox)) / n          # + starboard of the leg
        st["i"] = max(-0.5, min(0.5, st["i"] - 0.0002 * xte * s.dt))
        want = course + max(-0.5, min(0.5, -0.005 * xte + st["i"]))
        c = max(-1.0, min(1.0, 6.0 * math.remainder(want - psi, 2 * math.pi) - 30.0 * r))
        return {"rudder": c * math.radians(30), "bow": c, "pitch_port": 1.0, "pitch_stbd": 1.0}
    return helm


def steer_to(s, tx, ty):
    x, y, psi, u, v, r = s.x
    err = math.remainder(math.atan2(ty - y, tx - x) - psi, 2 * math.pi)
    return max(-math.radians(30), min(math.radians(30), math.radians(30) * (6.0 * err - 30.0 * r)))


def test_lane_steering_helmsman_beats_hard_over():
    ex = lib("lane")
    good = simulate(ex, lane_helm()).score()
    bad = simulate(ex, lambda s, ev: {"rudder": math.radians(30)}).score()
    assert all(o["status"] == "passed" for o in good["objectives"]), good
    assert good["total"] > 70 and bad["total"] < 20 and good["total"] > bad["total"], (good, bad)
    assert all(o["status"] == "failed" for o in bad["objectives"]), bad


def stop_helm(astern_at_x: float):
    def helm(s, ev):
        p = -1.0 if s.x[0] >= astern_at_x else 1.0
        return {"rudder": steer_to(s, s.x[0] + 500, 0.0), "pitch_port": p, "pitch_stbd": p}
    return helm


def test_stop_in_the_box_passes_and_overrun_fails():
    ex = lib("stop")
    marker = ex.objectives[0].a[0]
    ok = simulate(ex, stop_helm(marker)).score()        # full astern at the marker: ~455 m from 38 kn
    assert [o["status"] for o in ok["objectives"]] == ["passed", "passed"], ok
    late = simulate(ex, stop_helm(marker + 150)).score()
    assert late["objectives"][1]["status"] == "failed" and "past the box" in late["objectives"][1]["detail"], late
    assert ok["total"] > late["total"]


def test_messages_say_what_happened():
    """Issue 23.10: a miss under 0.5 m is not "missed by 0 m"; a gate failed for its speed does
    not say "passed"; a speed just under the limit is not rounded up to it."""
    ex = Exercise.model_validate(minimal(objectives=[
        {"id": "g1", "type": "gate", "a": [100, -10], "b": [100, 10]},
        {"id": "g2", "type": "gate", "a": [200, -10], "b": [200, 10], "min_kn": 20},
        {"id": "g3", "type": "gate", "a": [300, -10], "b": [300, 10], "max_kn": 20},
        {"id": "fast", "type": "speed", "min_kn": 25, "within_s": 5}]))
    ev = Evaluator(ex)
    d = feed_line(ev, (0, -10.4), (150, -10.4))
    assert d[0]["detail"] == "gate 1 missed by 0.4 m to port", d[0]["detail"]
    d = feed_line(ev, (150, 0), (250, 0), kn=19.96)
    assert d[0]["status"] == "failed" and "passed" not in d[0]["detail"], d[0]["detail"]
    assert d[0]["detail"] == "gate 2 failed: crossed at 19.9 kn, under the 20 kn asked for", d[0]["detail"]
    d = feed_line(ev, (250, 0), (350, 0), kn=20.02)
    assert d[0]["detail"] == "gate 3 failed: crossed at 20.1 kn, over the 20 kn limit", d[0]["detail"]
    d = feed_line(ev, (350, 0), (450, 0), kn=24.97)
    assert d and d[0]["id"] == "fast" and d[0]["status"] == "failed", d
    assert "at most 24.9 kn" in d[0]["detail"], d[0]["detail"]


def hump_run(tmp_path, idle_s: float):
    """The hump through the ExerciseService (as a session runs it): idle for idle_s, then full
    ahead; the evaluator fed at 10 Hz until its first objective (35 kn) is decided."""
    from types import SimpleNamespace

    from app.core.store import Store
    from app.training.exercises.service import ExerciseService
    from conftest import wait_for
    ex = lib("hump")
    m = SessionManager(dt=0.1)
    s = m.create("t", ex.model_id, ex.start.speed_kn, ex.start.heading_deg,
                 WindScenario.from_dict(ex.wind.model_dump()), x_m=ex.start.x_m, y_m=ex.start.y_m)
    svc = ExerciseService(SimpleNamespace(store=Store(tmp_path / "acv.sqlite"), sessions=m))
    svc.attach(s, ex, persist=False)
    ev = svc.runs[s.id].ev
    wait_for(lambda: getattr(ev, "reference", None) is not None, timeout=120,
             what="the hump's full-power reference run")
    while ev.score()["objectives"][0]["status"] == "pending":
        ev.update(s.t, *s.x[:5])
        p = 1.0 if s.t >= idle_s else 0.0
        s.submit({"pitch_port": p, "pitch_stbd": p})
        m.step_all()
    svc.stop() if hasattr(svc, "stop") else None
    return ev.score()["objectives"][0]


def test_the_hump_scores_against_what_the_craft_can_do(tmp_path):
    """Issue 23.14: with 100 - 50 t/T a full-power run from the start scored 77 (the physics needs
    about 80 s to 35 kn of the 180 s allowed).  Scored against the time a full-power run takes on
    the session's model and wind: full power at once scores 100, 20 s of idling first costs
    50 * 20 / (180 - the full-power time)."""
    best = hump_run(tmp_path, 0.0)
    assert best["status"] == "passed" and best["score"] >= 99.0, best
    late = hump_run(tmp_path, 20.0)
    took = float(re.search(r"reached (\d+) s", late["detail"]).group(1))
    perfect = float(re.search(r"full power takes (\d+) s", late["detail"]).group(1))
    assert 40 < perfect < 120 and took == pytest.approx(perfect + 20, abs=2.5), late
    assert late["score"] == pytest.approx(100 - 50 * 20 / (180 - perfect), abs=1.5), late
