"""Objectives and scores of an exercise: pure code fed with successive states (no clock, no I/O).

    ev = Evaluator(exercise)                    # an app.training.exercises.schema.Exercise
    decided = ev.update(t_s, x, y, psi, u, v)   # exercise time [s], SI state (as the session's)
    ev.score()  -> {"total", "finished", "objectives": [{"id", "status", "score", "detail"}], ...}
    ev.live()   -> the current objective's live numbers (bearing, distance, cross-track, speed ...)

The objectives are taken in list order: only the *current* one (the first still pending) is
evaluated, so gates are passed in order; when it is decided the next becomes current.  Collisions
with the scenery (the ship's hull and the well-deck walls, tested with the craft's four corners)
are checked at every update whatever the current objective: a collision fails the current
objective and every one after it and ends the run.  The run also ends when every objective is
decided, or at the exercise's ``time_limit_s`` (what is pending then fails).

Between two samples the craft is taken to move in a straight line (the segment is tested against a
gate or a landing zone); ``update(..., jump=True)`` (a reposition) starts a new segment.  The scoring
rubric is in docs/exercises.md; the numbers are in the functions below.  Units: SI inside, the
details and live numbers give degrees, knots and metres with their units.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from sim.units import KNOT

from ..craft_mesh import BEAM as CRAFT_BEAM_M, LENGTH as CRAFT_LENGTH_M
from .schema import Exercise

PENDING, PASSED, FAILED = "pending", "passed", "failed"
COLLISION_PENALTY = 20.0       # points off the total for a collision (which also ends the run)
MISS_RANGE_M = 1000.0          # a gate's line crossed within this of its centre (or 5 widths) is a miss
MOVING_KN = 5.0                # stop_in_box: the craft must have gone faster than stop_kn + this first


def _metres(m: float) -> str:
    """A distance for a message: whole metres from 10 m, tenths under (a miss of 0.4 m is not
    "0 m"), "under 0.1" below that."""
    m = abs(m)
    if m >= 9.5:
        return f"{m:.0f}"
    return f"{m:.1f}" if m >= 0.05 else "under 0.1"


def _kn_under(kn: float) -> str:
    """A speed found under a limit, rounded down to 0.1 kn: never shown equal to (or over) it."""
    return f"{math.floor(kn * 10 + 1e-9) / 10:.1f}"


def _kn_over(kn: float) -> str:
    """A speed found over a limit, rounded up to 0.1 kn: never shown equal to (or under) it."""
    return f"{math.ceil(kn * 10 - 1e-9) / 10:.1f}"


def _wrap180(d: float) -> float:
    return (d + 180.0) % 360.0 - 180.0


def _cross(ax, ay, bx, by) -> float:
    return ax * by - ay * bx


def _hdg(psi: float) -> float:
    return math.degrees(psi) % 360.0


def _bearing(fx, fy, tx, ty) -> float:
    """True bearing [deg, 0-360] from (fx, fy) to (tx, ty), x north, y east."""
    return math.degrees(math.atan2(ty - fy, tx - fx)) % 360.0


def segment_crossing(p0, p1, a, b):
    """Where the craft's path p0 -> p1 crosses the line through a, b: (t along the path, s along
    a -> b), or None when they are parallel or the crossing is not in (0, 1] of the path."""
    dx, dy = p1[0] - p0[0], p1[1] - p0[1]
    ex, ey = b[0] - a[0], b[1] - a[1]
    den = _cross(dx, dy, ex, ey)
    if abs(den) < 1e-12:
        return None
    wx, wy = a[0] - p0[0], a[1] - p0[1]
    t = _cross(wx, wy, ex, ey) / den
    s = _cross(wx, wy, dx, dy) / den
    if not (0.0 < t <= 1.0):
        return None
    return t, s


@dataclass
class Sample:
    t: float          # exercise time [s]
    x: float          # north [m]
    y: float          # east [m]
    psi: float        # heading [rad]
    u: float          # surge [m/s] (over the ground)
    v: float          # sway [m/s]
    vn: float = 0.0   # velocity over the ground, north [m/s]
    ve: float = 0.0   # east [m/s]

    def __post_init__(self):
        c, s = math.cos(self.psi), math.sin(self.psi)
        self.vn, self.ve = self.u * c - self.v * s, self.u * s + self.v * c

    @property
    def speed(self) -> float:
        return math.hypot(self.u, self.v)

    @property
    def heading_deg(self) -> float:
        return _hdg(self.psi)

    @property
    def p(self) -> tuple:
        return (self.x, self.y)


@dataclass
class ObjState:
    spec: object
    label: str
    status: str = PENDING
    score: float = 0.0
    detail: str = "not started"
    active_since: float | None = None      # exercise time it became the current objective
    origin: tuple | None = None            # gates: where the leg to it starts (cross-track)
    work: dict = field(default_factory=dict)

    def out(self) -> dict:
        return {"id": self.spec.id, "type": self.spec.type, "label": self.label, "status": self.status,
                "score": round(self.score, 1), "detail": self.detail}


class Ship:
    """The scenery's ship at exercise time t: centre, unit vectors ahead and to starboard, speed."""

    def __init__(self, spec):
        self.spec = spec
        h = math.radians(spec.heading_deg)
        self.f = (math.cos(h), math.sin(h))
        self.s = (-math.sin(h), math.cos(h))
        self.V = spec.speed_kn * KNOT

    def centre(self, t: float) -> tuple:
        d = self.V * max(0.0, t)
        return (self.spec.start[0] + d * self.f[0], self.spec.start[1] + d * self.f[1])

    def frame(self, t: float, x: float, y: float) -> tuple:
        """(along, across) of a point: metres ahead of the ship's centre and to its starboard."""
        cx, cy = self.centre(t)
        dx, dy = x - cx, y - cy
        return dx * self.f[0] + dy * self.f[1], dx * self.s[0] + dy * self.s[1]

    def closing(self, smp: Sample) -> float:
        """The craft's speed relative to the ship along the ship's axis [m/s], + ahead (into the well deck)."""
        return (smp.vn - self.V * self.f[0]) * self.f[0] + (smp.ve - self.V * self.f[1]) * self.f[1]

    def collision(self, t: float, smp: Sample, length: float, beam: float) -> str | None:
        """What the craft's outline touches, or None (the hull is solid, the well deck open).  The
        outline is tested at its corners and at points along its edges (every quarter of its
        length and beam), so that a ship's edge cannot slip between two corners."""
        sp = self.spec
        L2, B2 = sp.length_m / 2, sp.beam_m / 2
        centre_al, centre_ac = self.frame(t, smp.x, smp.y)
        reach = math.hypot(length, beam) / 2
        if abs(centre_al) > L2 + reach or abs(centre_ac) > B2 + reach:
            return None                                       # far from the ship
        wd = sp.well_deck
        c, s = math.cos(smp.psi), math.sin(smp.psi)
        for fa, fs in _outline(length, beam):
            px = smp.x + fa * c - fs * s
            py = smp.y + fa * s + fs * c
            al, ac = self.frame(t, px, py)
            if abs(al) > L2 or abs(ac) > B2:
                continue                                  # outside the hull
            side = "starboard" if ac > 0 else "port"
            if wd is None:
                return f"the {sp.name}'s {side} side"
            in_wd_along = al <= -L2 + wd.length_m
            if in_wd_along and abs(ac) <= wd.width_m / 2:
                continue                                  # in the well deck: open water
            if in_wd_along:
                if centre_al > -L2:
                    return f"the well deck's {side} wall"
                return f"the {sp.name}'s stern, {side} of the well-deck gate"
            if abs(ac) <= wd.width_m / 2 and centre_al > -L2:
                return "the forward end of the well deck"
            return f"the {sp.name}'s {side} side"
        return None


_OUTLINES: dict = {}


def _outline(length: float, beam: float) -> list:
    """Points of the craft's outline (ahead, to starboard of its centre) [m]: corners and edges."""
    key = (length, beam)
    if key not in _OUTLINES:
        fr = (-0.5, -0.25, 0.0, 0.25, 0.5)
        pts = {(a * length, b * beam) for a in fr for b in fr if abs(a) == 0.5 or abs(b) == 0.5}
        _OUTLINES[key] = sorted(pts, key=lambda p: (-p[0], p[1]))
    return _OUTLINES[key]


class Evaluator:
    def __init__(self, exercise: Exercise, craft_length_m: float = CRAFT_LENGTH_M,
                 craft_beam_m: float = CRAFT_BEAM_M):
        self.ex = exercise
        self.craft_length, self.craft_beam = craft_length_m, craft_beam_m
        self.ship = Ship(exercise.scenery.ship) if exercise.scenery.ship is not None else None
        self.objs: list[ObjState] = []
        n_gate = 0
        for o in exercise.objectives:
            if o.type == "gate":
                n_gate += 1
            self.objs.append(ObjState(o, o.label or _default_label(o, n_gate)))
        self.cur = 0
        self.prev: Sample | None = None
        self.last: Sample | None = None
        self.t = 0.0
        self.finished = False
        self.collision: str | None = None
        self.start = (exercise.start.x_m, exercise.start.y_m)
        # what the craft can do (reference.py): the full-power run speed objectives are scored
        # against; None until the ExerciseService has it (then 100 - 50 t/T, as before)
        self.reference = None

    # -- feeding ------------------------------------------------------------------------------
    def update(self, t: float, x: float, y: float, psi: float, u: float, v: float,
               jump: bool = False) -> list[dict]:
        """One state at exercise time t [s]; returns the objectives decided by it (their out())."""
        if self.finished:
            return []
        smp = Sample(float(t), float(x), float(y), float(psi), float(u), float(v))
        if self.last is not None and smp.t < self.last.t:
            return []                                       # an old frame: ignore
        prev = None if (jump or self.last is None) else self.last
        self.prev, self.last, self.t = prev, smp, smp.t
        decided: list[ObjState] = []
        if self.ship is not None:
            hit = self.ship.collision(smp.t, smp, self.craft_length, self.craft_beam)
            if hit is not None:
                self.collision = f"collision with {hit} at {smp.speed / KNOT:.1f} kn (t = {smp.t:.0f} s)"
                for k, o in enumerate(self.objs[self.cur:]):
                    o.status, o.score = FAILED, 0.0
                    o.detail = self.collision if k == 0 else "not attempted: the run ended with a collision"
                    decided.append(o)
                self.cur = len(self.objs)
                self.finished = True
                return [o.out() for o in decided]
        while self.cur < len(self.objs):
            o = self.objs[self.cur]
            if o.active_since is None:
                self._activate(o, smp)
            verdict = self._judge(o, prev, smp)
            if verdict is None:
                within = o.spec.within_s
                if within is not None and smp.t - o.active_since >= within:
                    verdict = (FAILED, 0.0, self._timeout_detail(o, smp, f"not done within {within:g} s"))
            if verdict is None:
                break
            o.status, o.score, o.detail = verdict
            decided.append(o)
            self.cur += 1
            prev = None          # the next objective starts from this sample
        if self.cur < len(self.objs) and smp.t >= self.ex.time_limit_s:
            for o in self.objs[self.cur:]:
                if o.active_since is None:
                    o.status, o.score, o.detail = FAILED, 0.0, "not reached: time-out"
                else:
                    o.status, o.score = FAILED, 0.0
                    o.detail = self._timeout_detail(o, smp, "time-out")
                decided.append(o)
            self.cur = len(self.objs)
        if self.cur >= len(self.objs):
            self.finished = True
        return [o.out() for o in decided]

    def set_reference(self, reference) -> None:
        """The full-power run (reference.Reference) of this exercise on the session's model."""
        self.reference = reference

    def _activate(self, o: ObjState, smp: Sample) -> None:
        o.active_since = smp.t
        o.work["from_kn"] = smp.speed / KNOT
        o.detail = "current"
        if o.spec.type == "gate":
            before = self.objs[self.cur - 1].spec if self.cur > 0 else None
            o.origin = _centre(before) if before is not None and before.type == "gate" else smp.p

    # -- the objectives -----------------------------------------------------------------------
    def _judge(self, o: ObjState, prev: Sample | None, smp: Sample):
        return getattr(self, "_judge_" + o.spec.type)(o, o.spec, prev, smp)

    def _judge_gate(self, o, g, prev, smp):
        if prev is None:
            return None
        hit = segment_crossing(prev.p, smp.p, g.a, g.b)
        if hit is None:
            return None
        t, s = hit
        width = math.dist(g.a, g.b)
        px, py = prev.x + t * (smp.x - prev.x), prev.y + t * (smp.y - prev.y)
        kn = smp.speed / KNOT
        if 0.0 <= s <= 1.0:
            if g.min_kn is not None and kn < g.min_kn:
                return FAILED, 0.0, f"{o.label} failed: crossed at {_kn_under(kn)} kn, under the {g.min_kn:g} kn asked for"
            if g.max_kn is not None and kn > g.max_kn:
                return FAILED, 0.0, f"{o.label} failed: crossed at {_kn_over(kn)} kn, over the {g.max_kn:g} kn limit"
            off = (s - 0.5) * width
            score = 100.0 - 50.0 * abs(off) / (width / 2)
            side = _side(smp.x - prev.x, smp.y - prev.y, *_centre(g), px, py)
            where = "in the middle" if abs(off) < 0.5 else f"{_metres(off)} m {side} of its centre"
            return PASSED, score, f"{o.label} passed {where} at {kn:.1f} kn"
        cx, cy = _centre(g)
        if math.hypot(px - cx, py - cy) > max(MISS_RANGE_M, 5 * width):
            return None                                     # far along its line: not an attempt
        miss = (-s if s < 0 else s - 1.0) * width
        side = _side(smp.x - prev.x, smp.y - prev.y, cx, cy, px, py)
        return FAILED, 0.0, f"{o.label} missed by {_metres(miss)} m to {side}"

    def _judge_speed(self, o, sp, prev, smp):
        kn = smp.speed / KNOT
        o.work["best_kn"] = max(o.work.get("best_kn", 0.0), kn)
        if kn < sp.min_kn:
            return None
        took = smp.t - o.active_since
        allowed = sp.within_s or max(1.0, self.ex.time_limit_s - o.active_since)
        # against what the craft can do: the time full power takes from the speed it had when
        # the objective became current (docs/exercises.md); 100 at that time, 50 at the limit
        ref = self.reference
        perfect = min(ref.perfect_s(o.work.get("from_kn", 0.0), sp.min_kn), allowed) if ref is not None else 0.0
        slack = allowed - perfect
        score = 100.0 - 50.0 * min(1.0, max(0.0, took - perfect) / slack) if slack > 1e-9 else 100.0
        if took < 0.5:
            return PASSED, score, f"{sp.min_kn:g} kn reached at once (t = {smp.t:.0f} s)"
        how = f"; full power takes {perfect:.0f} s" if perfect >= 0.5 else ""
        return PASSED, score, (f"{sp.min_kn:g} kn reached {took:.0f} s after it was asked for "
                               f"(t = {smp.t:.0f} s{how})")

    def _judge_heading_hold(self, o, h, prev, smp):
        w = o.work
        err = _wrap180(smp.heading_deg - h.heading_deg)
        dt = smp.t - prev.t if prev is not None else 0.0
        fast = h.min_kn is None or smp.speed / KNOT >= h.min_kn
        if abs(err) <= h.tol_deg and fast:
            w["held"] = w.get("held", 0.0) + dt
            w["sq"] = w.get("sq", 0.0) + err * err * dt
        else:
            w["held"], w["sq"] = 0.0, 0.0
        w["best"] = max(w.get("best", 0.0), w["held"])
        w["err"] = err
        if w["held"] < h.hold_s:
            return None
        rms = math.sqrt(w["sq"] / w["held"]) if w["held"] > 0 else 0.0
        score = 100.0 - 50.0 * min(1.0, rms / h.tol_deg)
        return PASSED, score, (f"held {h.heading_deg:03.0f}° ±{h.tol_deg:g}° for {h.hold_s:g} s "
                               f"(rms error {rms:.1f}°)")

    def _box(self, b, smp) -> tuple:
        hr = math.radians(b.heading_deg)
        dx, dy = smp.x - b.center[0], smp.y - b.center[1]
        return (dx * math.cos(hr) + dy * math.sin(hr), -dx * math.sin(hr) + dy * math.cos(hr))

    def _judge_stop_in_box(self, o, b, prev, smp):
        kn = smp.speed / KNOT
        if kn > b.stop_kn + MOVING_KN:
            o.work["moving"] = True
        if not o.work.get("moving") or kn >= b.stop_kn:
            return None
        al, ac = self._box(b, smp)
        hl, hw = b.length_m / 2, b.width_m / 2
        if abs(al) <= hl and abs(ac) <= hw:
            score = 100.0 - 50.0 * max(abs(al) / hl, abs(ac) / hw)
            return PASSED, score, (f"stopped in the box, {abs(al):.0f} m {'past' if al > 0 else 'short of'} "
                                   f"its centre and {abs(ac):.0f} m to {'starboard' if ac > 0 else 'port'}")
        parts = []
        if al < -hl:
            parts.append(f"{_metres(-hl - al)} m short of the box")
        elif al > hl:
            parts.append(f"{_metres(al - hl)} m past the box")
        if abs(ac) > hw:
            parts.append(f"{_metres(abs(ac) - hw)} m to {'starboard' if ac > 0 else 'port'} of it")
        return FAILED, 0.0, "stopped " + ", ".join(parts)

    def _judge_beach_landing(self, o, bl, prev, smp):
        if prev is None:
            return None
        hit = segment_crossing(prev.p, smp.p, bl.a, bl.b)
        if hit is None:
            return None
        t, s = hit
        width = math.dist(bl.a, bl.b)
        kn = smp.speed / KNOT
        herr = _wrap180(smp.heading_deg - bl.heading_deg)
        if not (0.0 <= s <= 1.0):
            cx, cy = _centre(bl)
            px, py = prev.x + t * (smp.x - prev.x), prev.y + t * (smp.y - prev.y)
            if math.hypot(px - cx, py - cy) > max(MISS_RANGE_M, 5 * width):
                return None
            miss = (-s if s < 0 else s - 1.0) * width
            return FAILED, 0.0, f"landed {_metres(miss)} m outside the landing zone"
        if kn > bl.max_kn:
            return FAILED, 0.0, f"landed at {_kn_over(kn)} kn, over the {bl.max_kn:g} kn limit"
        if abs(herr) > bl.tol_deg:
            return FAILED, 0.0, (f"landed on {smp.heading_deg:03.0f}°, {abs(herr):.0f}° off "
                                 f"{bl.heading_deg:03.0f}° ±{bl.tol_deg:g}°")
        score = 100.0 - 25.0 * abs(herr) / bl.tol_deg - 25.0 * kn / bl.max_kn
        return PASSED, score, f"landed on {smp.heading_deg:03.0f}° at {kn:.1f} kn"

    def _judge_well_deck(self, o, wdo, prev, smp):
        ship = self.ship
        sp = ship.spec
        L2 = sp.length_m / 2
        al, ac = ship.frame(smp.t, smp.x, smp.y)
        closing_kn = ship.closing(smp) / KNOT
        w = o.work
        w["al"], w["ac"], w["closing_kn"] = al, ac, closing_kn
        if prev is not None and "entered_kn" not in w:
            pal, pac = ship.frame(prev.t, prev.x, prev.y)
            if pal < -L2 <= al:
                f = (-L2 - pal) / (al - pal)
                cross_ac = pac + f * (ac - pac)
                if abs(cross_ac) <= sp.well_deck.width_m / 2:
                    if closing_kn > wdo.max_closing_kn:
                        return FAILED, 0.0, (f"entered the well deck at {_kn_over(closing_kn)} kn closing speed, "
                                             f"over the {wdo.max_closing_kn:g} kn limit")
                    w["entered_kn"], w["entered_off"] = closing_kn, cross_ac
        if "entered_kn" in w and al >= -L2 + self.craft_length / 2 + 2.0:
            score = 100.0 - 50.0 * min(1.0, max(0.0, w["entered_kn"]) / wdo.max_closing_kn)
            return PASSED, score, (f"in the well deck: entered at {w['entered_kn']:.1f} kn closing speed, "
                                   f"{abs(w['entered_off']):.1f} m off the centreline")
        return None

    def _timeout_detail(self, o: ObjState, smp: Sample, why: str) -> str:
        sp = o.spec
        if sp.type == "gate" or sp.type == "beach_landing":
            cx, cy = _centre(sp)
            return f"{o.label} not reached ({why}): {math.hypot(cx - smp.x, cy - smp.y):.0f} m from it"
        if sp.type == "speed":
            return f"{sp.min_kn:g} kn not reached ({why}): at most {_kn_under(o.work.get('best_kn', 0.0))} kn"
        if sp.type == "heading_hold":
            return (f"{sp.heading_deg:03.0f}° ±{sp.tol_deg:g}° held for at most {o.work.get('best', 0.0):.0f} s "
                    f"of {sp.hold_s:g} s ({why})")
        if sp.type == "stop_in_box":
            al, _ = self._box(sp, smp)
            where = ("at the box's centre" if abs(al) < 0.05 else
                     f"{_metres(al)} m {'past' if al > 0 else 'short of'} the box's centre")
            return f"not stopped ({why}): {smp.speed / KNOT:.1f} kn, {where}"
        if sp.type == "well_deck":
            return f"not in the well deck ({why})"
        return why

    # -- output -------------------------------------------------------------------------------
    def total(self) -> float:
        wsum = sum(o.spec.weight for o in self.objs)
        tot = sum(o.spec.weight * o.score for o in self.objs) / wsum if wsum > 0 else 0.0
        if self.collision:
            tot -= COLLISION_PENALTY
        return round(max(0.0, min(100.0, tot)), 1)

    def current(self) -> ObjState | None:
        return self.objs[self.cur] if self.cur < len(self.objs) and not self.finished else None

    def score(self) -> dict:
        cur = self.current()
        return {"exercise": self.ex.id, "total": self.total(), "finished": self.finished,
                "t_s": round(self.t, 3), "time_limit_s": self.ex.time_limit_s, "collision": self.collision,
                "current": cur.spec.id if cur is not None else None,
                "objectives": [o.out() for o in self.objs]}

    def live(self) -> dict | None:
        """The current objective's numbers for the trainee (edge units, named), or None."""
        o, smp = self.current(), self.last
        if o is None or smp is None:
            return None
        sp = o.spec
        kn = smp.speed / KNOT
        out = {"id": sp.id, "type": sp.type, "label": o.label, "speed_kn": round(kn, 2),
               "heading_deg": round(smp.heading_deg, 1)}
        limit = sp.within_s if sp.within_s is not None else None
        left = self.ex.time_limit_s - smp.t
        if limit is not None and o.active_since is not None:
            left = min(left, limit - (smp.t - o.active_since))
        out["time_left_s"] = round(max(0.0, left), 1)
        if sp.type in ("gate", "beach_landing"):
            cx, cy = _centre(sp)
            out["bearing_deg"] = round(_bearing(smp.x, smp.y, cx, cy), 1)
            out["distance_m"] = round(math.hypot(cx - smp.x, cy - smp.y), 1)
            if sp.type == "gate":
                ox, oy = o.origin or self.start
                lx, ly = cx - ox, cy - oy
                n = math.hypot(lx, ly)
                if n > 1e-6:
                    out["cross_track_m"] = round(_cross(lx, ly, smp.x - ox, smp.y - oy) / n, 1)
                if sp.min_kn is not None:
                    out["min_kn"] = sp.min_kn
                if sp.max_kn is not None:
                    out["max_kn"] = sp.max_kn
            else:
                out["target_heading_deg"], out["tol_deg"], out["max_kn"] = sp.heading_deg, sp.tol_deg, sp.max_kn
        elif sp.type == "speed":
            out["min_kn"] = sp.min_kn
        elif sp.type == "heading_hold":
            out.update(target_heading_deg=sp.heading_deg, tol_deg=sp.tol_deg,
                       error_deg=round(_wrap180(smp.heading_deg - sp.heading_deg), 1),
                       held_s=round(o.work.get("held", 0.0), 1), hold_s=sp.hold_s)
            if sp.min_kn is not None:
                out["min_kn"] = sp.min_kn
        elif sp.type == "stop_in_box":
            al, ac = self._box(sp, smp)
            out.update(to_centre_m=round(-al, 1), off_axis_m=round(ac, 1), stop_kn=sp.stop_kn,
                       bearing_deg=round(_bearing(smp.x, smp.y, *sp.center), 1),
                       distance_m=round(math.dist(smp.p, sp.center), 1))
        elif sp.type == "well_deck":
            ship = self.ship
            L2 = ship.spec.length_m / 2
            al, ac = ship.frame(smp.t, smp.x, smp.y)
            gx, gy = ship.centre(smp.t)
            gx, gy = gx - L2 * ship.f[0], gy - L2 * ship.f[1]
            out.update(to_gate_m=round(-L2 - al, 1), off_centreline_m=round(ac, 1),
                       closing_kn=round(ship.closing(smp) / KNOT, 2), max_closing_kn=sp.max_closing_kn,
                       bearing_deg=round(_bearing(smp.x, smp.y, gx, gy), 1),
                       distance_m=round(math.hypot(gx - smp.x, gy - smp.y), 1),
                       half_clearance_m=round((ship.spec.well_deck.width_m - self.craft_beam) / 2, 2))
        return out


def _centre(o) -> tuple:
    return ((o.a[0] + o.b[0]) / 2, (o.a[1] + o.b[1]) / 2)


def _side(dx, dy, cx, cy, px, py) -> str:
    """'port' when the craft (moving along (dx, dy), at p) left the point c to its starboard."""
    return "port" if _cross(dx, dy, cx - px, cy - py) > 0 else "starboard"


def _default_label(o, n_gate: int) -> str:
    if o.type == "gate":
        return f"gate {n_gate}"
    if o.type == "speed":
        return f"reach {o.min_kn:g} kn"
    return {"heading_hold": "hold the heading", "stop_in_box": "stop in the box",
            "beach_landing": "land on the beach", "well_deck": "enter the well deck"}[o.type]
