"""How a craft model behaves against the LCAC facts: top speed, stopping, turning circles and zig-zags.

    python -m sim.calibration [--model physics|mmg|FILE.json] [--speed-kn 30] [--dt 0.02] [--stops]

Prints markdown tables (the ones in docs/model.md): the steady speed at full pitch in calm
water (from rest, 600 s), stopping (crash stop: full astern pitch ordered at 40 and 30 kn;
coasting: pitch 0) until the speed is under 2 kn, turning circles started at ``speed_kn`` with the trim pitch held
(steady radius, speed, drift, yaw rate, advance, tactical diameter) for rudder 5..30 deg, both
ways, and zig-zags 5/5..25/25 (overshoots, lowest speed).  Every figure is measured by
``sim.manoeuvres`` and ``sim.metrics``; nothing is fitted here.
"""
from __future__ import annotations

import argparse

import numpy as np

from .manoeuvres import stopping_distance, straight_run, turning_circle, zigzag
from .metrics import metrics_for_trajectory
from .modelfile import load_named
from .units import KNOT

TURN_RUDDERS = (5, 8, 10, 13, 15, 20, 25, 30)
ZIGZAGS = (5, 10, 15, 20, 25)
STOPS = ((40.0, -1.0), (30.0, -1.0), (40.0, 0.0), (30.0, 0.0))   # (speed kn, pitch ordered)
YARD = 0.9144


def top_speed_kn(model, duration_s: float = 600.0, dt: float = 0.05) -> float:
    tr = straight_run(model, 0.0, 1.0, duration_s=duration_s, dt=dt, log_dt=1.0)
    return float(np.hypot(tr.x[-1, 3], tr.x[-1, 4]) / KNOT)


def turn_rows(model, rudders=TURN_RUDDERS, speed_kn: float = 30.0, dt: float = 0.02) -> list[dict]:
    rows = []
    for d in rudders:
        dur = max(700.0, 9000.0 / abs(d))
        m = metrics_for_trajectory(turning_circle(model, d, speed_kn=speed_kn, duration_s=dur, dt=dt))
        p = metrics_for_trajectory(turning_circle(model, -d, speed_kn=speed_kn, duration_s=dur, dt=dt))
        m["rudder_deg"] = d
        m["port_radius_m"] = p["steady_radius_m"]
        rows.append(m)
    return rows


def stop_rows(model, stops=STOPS, dt: float = 0.02) -> list[dict]:
    rows = []
    for kn, pitch in stops:
        m = stopping_distance(model, kn, pitch, dt=dt)
        m["speed_kn"], m["pitch"] = kn, pitch
        rows.append(m)
    return rows


def zigzag_rows(model, angles=ZIGZAGS, speed_kn: float = 30.0, dt: float = 0.02) -> list[dict]:
    rows = []
    for a in angles:
        tr = zigzag(model, a, speed_kn=speed_kn, dt=dt, duration_s=240.0)
        m = metrics_for_trajectory(tr)
        m["min_speed_kn"] = float(np.hypot(tr.x[:, 3], tr.x[:, 4]).min() / KNOT)
        m["end_speed_kn"] = float(np.hypot(tr.x[-1, 3], tr.x[-1, 4]) / KNOT)
        m["angle_deg"] = a
        rows.append(m)
    return rows


def _f(v, fmt="{:.0f}"):
    return "n/a" if not np.isfinite(v) else fmt.format(v)


def stop_table(model, dt: float = 0.02) -> list[str]:
    out = ["Stopping from the trim pitch, calm water (pitch ordered at t = 0, moving at 0.5/s; "
           "until the speed is under 2 kn):", "",
           "| from kn | pitch ordered | distance m | distance yd | head reach m | time s | lowest speed kn |",
           "|---|---|---|---|---|---|---|"]
    for m in stop_rows(model, dt=dt):
        out.append(f"| {m['speed_kn']:g} | {m['pitch']:g} ({'crash stop' if m['pitch'] < 0 else 'coasting'}) "
                   f"| {_f(m['distance_m'])} | {_f(m['distance_m'] / YARD)} | {_f(m['head_reach_m'])} "
                   f"| {_f(m['time_s'], '{:.1f}')} | {m['min_speed_kn']:.2f} |")
    return out


def report(model, speed_kn: float = 30.0, dt: float = 0.02) -> str:
    out = [f"Top speed at full pitch, calm water: {top_speed_kn(model):.1f} kn", ""] + stop_table(model, dt)
    out += ["",
           f"Turning circles from {speed_kn:g} kn, trim pitch held (starboard; port radius for symmetry):", "",
           "| rudder deg | steady radius m | port radius m | speed kn | drift deg | yaw rate deg/s "
           "| advance m | transfer m | tactical diameter m |", "|---|---|---|---|---|---|---|---|---|"]
    for m in turn_rows(model, speed_kn=speed_kn, dt=dt):
        out.append(f"| {m['rudder_deg']} | {_f(m['steady_radius_m'])} | {_f(m['port_radius_m'])} "
                   f"| {_f(m['steady_speed_kn'], '{:.1f}')} | {_f(m['drift_deg'], '{:.1f}')} "
                   f"| {_f(m['yaw_rate_degps'], '{:.2f}')} | {_f(m['advance_m'])} | {_f(m['transfer_m'])} "
                   f"| {_f(m['tactical_diameter_m'])} |")
    out += ["", f"Zig-zags from {speed_kn:g} kn (240 s):", "",
            "| zig-zag | 1st overshoot deg | 2nd overshoot deg | period s | lowest speed kn | final speed kn |",
            "|---|---|---|---|---|---|"]
    for m in zigzag_rows(model, speed_kn=speed_kn, dt=dt):
        out.append(f"| {m['angle_deg']}/{m['angle_deg']} | {_f(m['first_overshoot_deg'], '{:.1f}')} "
                   f"| {_f(m['second_overshoot_deg'], '{:.1f}')} | {_f(m['period_s'], '{:.1f}')} "
                   f"| {m['min_speed_kn']:.1f} | {m['end_speed_kn']:.1f} |")
    return "\n".join(out)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", default="physics", help="physics, mmg (the default MMG file) or a model file")
    ap.add_argument("--speed-kn", type=float, default=30.0)
    ap.add_argument("--dt", type=float, default=0.02)
    ap.add_argument("--stops", action="store_true", help="print only the stopping table")
    a = ap.parse_args(argv)
    model = load_named(a.model)
    print("\n".join(stop_table(model, a.dt)) if a.stops else report(model, a.speed_kn, a.dt))


if __name__ == "__main__":
    main()
