"""A recording's debrief as one self-contained HTML file (inline SVG and CSS, no script, no link
out), so that it can be downloaded, mailed and opened anywhere.

``debrief_html(recording, track, events, exercise)``: the track over the scenery (the exercise's
gates and lines when it has any), speed over ground, heading and course over ground, drift,
rudder, propeller pitch and bow thruster against time, the instructor's actions and the score
events on a list, and the objectives with their score.  ``track`` is the recording's array in
``app.training.recorder.COLUMNS`` order (SI); the page shows knots and degrees, and says so.

Bounded (issue 22: a 4 h debrief was a 15.2 MiB file): each time plot is decimated to its
resolution (``PLOT_BUCKETS`` columns, each keeping its smallest and largest value, so that a spike
stays), the plan to ``PLAN_POINTS`` points, the event marks to one per pixel column; the summary
figures are of every row.  The events table is bounded by the caller (MAX_DEBRIEF_EVENTS).
"""
from __future__ import annotations

import html
import math
import time

import numpy as np

from .recorder import COLUMNS

KN = 1852.0 / 3600.0
_C = {c: k for k, c in enumerate(COLUMNS)}
W, H, PAD = 640, 170, 44
COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e")


def _e(v) -> str:
    return html.escape(str(v), quote=True)


def _ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    span = hi - lo or 1.0
    raw = span / n
    p = 10 ** math.floor(math.log10(raw))
    step = next(k * p for k in (1, 2, 5, 10) if k * p >= raw)
    first = math.ceil(lo / step) * step
    return [first + i * step for i in range(int((hi - first) / step + 1e-9) + 1)]


def _path(xs, ys, fx, fy) -> str:
    pts = " ".join(f"{fx(x):.1f},{fy(y):.1f}" for x, y in zip(xs, ys) if math.isfinite(x) and math.isfinite(y))
    return pts


PLOT_BUCKETS = 600          # a plot's columns (about its width in pixels): each keeps its min and max
PLAN_POINTS = 4000          # the most points of the track on the plan


def envelope(t: np.ndarray, s: np.ndarray, buckets: int = PLOT_BUCKETS) -> tuple[np.ndarray, np.ndarray]:
    """A series decimated for a plot ``buckets`` columns wide: the smallest and the largest value of
    each column, at the column's middle time (so a spike stays in the plot); a short series as it is."""
    n = len(t)
    if n <= 2 * buckets:
        return t, s
    edges = np.linspace(0, n, buckets + 1).astype(int)[:-1]
    with np.errstate(all="ignore"):
        lo, hi = np.fmin.reduceat(s, edges), np.fmax.reduceat(s, edges)
    ends = np.append(edges[1:], n) - 1
    mid = 0.5 * (t[edges] + t[ends])
    return np.repeat(mid, 2), np.column_stack([lo, hi]).ravel()


def _event_marks(events: list[dict], t0: float, t1: float, fx) -> list[str]:
    """One mark per pixel column that has instructor actions or score events (their kinds and
    times in its title), so that thousands of events do not make thousands of lines."""
    cols: dict[int, list[dict]] = {}
    for ev in events:
        if ev["kind"] != "command" and t0 <= ev["t_s"] <= t1:
            cols.setdefault(int(round(fx(ev["t_s"]))), []).append(ev)
    out = []
    for x, evs in cols.items():
        what = ", ".join(f"{e['kind']} at {e['t_s']:.1f} s" for e in evs[:3]) + (f" and {len(evs) - 3} more"
                                                                              if len(evs) > 3 else "")
        out.append(f'<line x1="{x}" x2="{x}" y1="16" y2="{H - 22}" class="ev"><title>{_e(what)}</title></line>')
    return out


def _series_svg(title: str, unit: str, t: np.ndarray, series: list[tuple[str, np.ndarray]],
                events: list[dict]) -> str:
    if len(t) > 2 * PLOT_BUCKETS:            # decimated to the plot's resolution (the extremes kept)
        dec = [envelope(t, s) for _, s in series]
        t = dec[0][0]
        series = [(name, d[1]) for (name, _), d in zip(series, dec)]
    vals = np.concatenate([s for _, s in series]) if series else np.zeros(1)
    vals = vals[np.isfinite(vals)]
    lo, hi = (float(vals.min()), float(vals.max())) if len(vals) else (0.0, 1.0)
    if hi - lo < 1e-9:
        lo, hi = lo - 1.0, hi + 1.0
    t0, t1 = (float(t[0]), float(t[-1])) if len(t) > 1 else (0.0, 1.0)
    fx = lambda v: PAD + (v - t0) / (t1 - t0 or 1.0) * (W - PAD - 10)
    fy = lambda v: H - 22 - (v - lo) / (hi - lo) * (H - 40)
    out = [f'<svg class="plot" data-name="{_e(title)}" viewBox="0 0 {W} {H}" width="{W}" height="{H}" '
           f'role="img" aria-label="{_e(title)} [{_e(unit)}] against time">',
           f'<text x="{PAD}" y="12" class="t">{_e(title)} [{_e(unit)}]</text>']
    for v in _ticks(lo, hi, 4):
        out.append(f'<line x1="{PAD}" x2="{W - 10}" y1="{fy(v):.1f}" y2="{fy(v):.1f}" class="g"/>'
                   f'<text x="{PAD - 4}" y="{fy(v) + 4:.1f}" class="l" text-anchor="end">{v:g}</text>')
    for v in _ticks(t0, t1, 6):
        out.append(f'<text x="{fx(v):.1f}" y="{H - 6}" class="l" text-anchor="middle">{v:g}</text>')
    out += _event_marks(events, t0, t1, fx)
    for k, (name, s) in enumerate(series):
        out.append(f'<polyline class="s" stroke="{COLOURS[k % len(COLOURS)]}" points="{_path(t, s, fx, fy)}">'
                   f'<title>{_e(name)}</title></polyline>')
    if len(series) > 1:
        for k, (name, _) in enumerate(series):
            out.append(f'<text x="{W - 12}" y="{26 + 12 * k}" class="l" text-anchor="end" '
                       f'fill="{COLOURS[k % len(COLOURS)]}">{_e(name)}</text>')
    out.append(f'<text x="{W - 10}" y="{H - 6}" class="l" text-anchor="end">t [s]</text></svg>')
    return "".join(out)


def _scenery_lines(exercise: dict | None) -> list[tuple[str, tuple, tuple]]:
    """(label, a, b) segments [m north, east] from an exercise definition: gate objectives and any
    scenery item given by endpoints (a, b) or a polyline (points)."""
    if not exercise:
        return []
    out = []
    for k, o in enumerate(exercise.get("objectives") or []):
        if isinstance(o, dict) and "a" in o and "b" in o:
            out.append((str(o.get("id", f"gate {k + 1}")), tuple(o["a"]), tuple(o["b"])))
    items = (exercise.get("scenery") or [])
    if isinstance(items, dict):
        items = [dict(v, id=k) if isinstance(v, dict) else v for k, v in items.items()]
    for it in items if isinstance(items, list) else []:
        if not isinstance(it, dict):
            continue
        if "a" in it and "b" in it:
            out.append((str(it.get("id", it.get("type", ""))), tuple(it["a"]), tuple(it["b"])))
        pts = it.get("points")
        if isinstance(pts, list):
            for p, q in zip(pts, pts[1:]):
                out.append((str(it.get("id", it.get("type", ""))), tuple(p), tuple(q)))
    return [(n, a, b) for n, a, b in out if len(a) == 2 and len(b) == 2]


def _plan_svg(a: np.ndarray, exercise: dict | None) -> str:
    x, y = a[:, _C["x"]], a[:, _C["y"]]
    lines = _scenery_lines(exercise)
    xs = np.concatenate([x] + [np.array([p[0], q[0]]) for _, p, q in lines])
    ys = np.concatenate([y] + [np.array([p[1], q[1]]) for _, p, q in lines])
    cx, cy = (xs.min() + xs.max()) / 2, (ys.min() + ys.max()) / 2
    half = max(xs.max() - xs.min(), ys.max() - ys.min(), 50.0) / 2 * 1.1
    S = 480
    fx = lambda e: S / 2 + (e - cy) / half * (S / 2 - 10)         # east to the right
    fy = lambda n: S / 2 - (n - cx) / half * (S / 2 - 10)         # north up
    out = [f'<svg class="plot plan" data-name="track" viewBox="0 0 {S} {S}" width="{S}" height="{S}" role="img" '
           f'aria-label="track, north up">', f'<rect x="0" y="0" width="{S}" height="{S}" class="sea"/>']
    scale = next(k * 10 ** m for m in range(0, 6) for k in (1, 2, 5) if k * 10 ** m >= half / 3)
    out.append(f'<line x1="12" x2="{12 + scale / half * (S / 2 - 10):.1f}" y1="{S - 14}" y2="{S - 14}" class="bar"/>'
               f'<text x="12" y="{S - 20}" class="l">{scale:g} m</text>'
               f'<text x="{S - 8}" y="20" class="l" text-anchor="end">N ↑</text>')
    for name, p, q in lines:
        out.append(f'<line x1="{fx(p[1]):.1f}" y1="{fy(p[0]):.1f}" x2="{fx(q[1]):.1f}" y2="{fy(q[0]):.1f}" '
                   f'class="scenery"><title>{_e(name)}</title></line>')
    keep = np.unique(np.append(np.linspace(0, len(x) - 1, min(len(x), PLAN_POINTS)).astype(int), len(x) - 1))
    pts = " ".join(f"{fx(e):.1f},{fy(n):.1f}" for n, e in zip(x[keep], y[keep]))
    out.append(f'<polyline class="s track" stroke="#c2185b" points="{pts}"/>')
    out.append(f'<circle cx="{fx(y[0]):.1f}" cy="{fy(x[0]):.1f}" r="4" class="start"><title>start</title></circle>'
               f'<circle cx="{fx(y[-1]):.1f}" cy="{fy(x[-1]):.1f}" r="4" class="end"><title>end</title></circle></svg>')
    return "".join(out)


CSS = """body{font:14px/1.4 system-ui,sans-serif;margin:1.5em;color:#123;max-width:70em}
h1{font-size:1.4em}h2{font-size:1.1em;margin-top:1.4em}table{border-collapse:collapse}
td,th{border:1px solid #ccd;padding:2px 8px;text-align:left}th{background:#eef}
.plot{display:block;margin:0.4em 0;max-width:100%;height:auto}.g{stroke:#dde;stroke-width:1}
.l{font-size:10px;fill:#456}.t{font-size:11px;font-weight:600;fill:#123}
.s{fill:none;stroke-width:1.5}.ev{stroke:#f90;stroke-dasharray:3 3}.sea{fill:#eaf3fb}
.scenery{stroke:#333;stroke-width:2}.bar{stroke:#123;stroke-width:2}.start{fill:#2ca02c}.end{fill:#d62728}
.passed{color:#1a7f37}.failed{color:#c62828}.pending{color:#777}
.grid{display:flex;flex-wrap:wrap;gap:1em;align-items:flex-start}"""


def debrief_html(rec: dict, track: np.ndarray, events: list[dict], exercise: dict | None = None,
                 commands: int | None = None) -> str:
    """``events``: the instructor actions and score events (commands may be left out and counted
    in ``commands``)."""
    a = np.asarray(track, dtype=float)
    title = f"Debrief: {rec.get('name') or rec['id']}" + (f" ({rec['exercise']})" if rec.get("exercise") else "")
    started = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime(rec["started_at"])) if rec.get("started_at") else "–"
    parts = [f"<!doctype html><html lang='en'><head><meta charset='utf-8'><title>{_e(title)}</title>"
             f"<meta name='viewport' content='width=device-width, initial-scale=1'><style>{CSS}</style></head><body>",
             f"<h1>{_e(title)}</h1>",
             f"<p>Recording <code>{_e(rec['id'])}</code> of session <code>{_e(rec['session_id'])}</code>, model "
             f"<code>{_e(rec.get('model_id'))}</code>; started {started}; {rec.get('duration_s', 0):.1f} s of "
             f"session time, {rec.get('rows', len(a))} samples"
             + (f"; ended: {_e(rec['end_reason'])}" if rec.get("end_reason") else "; still running")
             + (f"; <b>truncated</b>: {_e(rec['truncated'])}" if rec.get("truncated") else "") + ".</p>"]
    score = rec.get("score") or None
    parts.append("<h2>Score</h2>")
    if score:
        parts.append(f"<p id='total'>Total <b>{_e(score.get('total'))}</b> / 100"
                     f"{'' if score.get('finished') else ' (running total: not finished)'}.</p>")
        parts.append("<table id='objectives'><thead><tr><th>objective</th><th>status</th><th>score</th>"
                     "<th>detail</th></tr></thead><tbody>")
        for o in score.get("objectives") or []:
            st = str(o.get("status", ""))
            parts.append(f"<tr><td>{_e(o.get('id'))}</td><td class='{_e(st)}'>{_e(st)}</td>"
                         f"<td>{_e(o.get('score'))}</td><td>{_e(o.get('detail', ''))}</td></tr>")
        parts.append("</tbody></table>")
    else:
        parts.append("<p id='total'>No exercise score: a free session (no objectives).</p>"
                     "<table id='objectives'><thead><tr><th>objective</th><th>status</th><th>score</th>"
                     "<th>detail</th></tr></thead><tbody></tbody></table>")
    if len(a) >= 2:
        t = a[:, _C["t"]]
        u, v, psi = a[:, _C["u"]], a[:, _C["v"]], a[:, _C["psi"]]
        sog = np.hypot(u, v) / KN
        hdg = np.degrees(psi)                      # continuous across north (the recording's psi)
        hdg -= 360.0 * math.floor(float(np.nanmin(hdg)) / 360.0)     # the lowest in [0, 360)
        drift = np.degrees(np.arctan2(-v, u))      # docs/model.md: heading - course over ground
        cog = hdg - drift
        parts.append("<h2>Track and time histories</h2><div class='grid'>")
        parts.append(_plan_svg(a, exercise))
        parts.append("<div>")
        parts.append(_series_svg("speed over ground", "kn", t, [("speed", sog)], events))
        parts.append(_series_svg("heading and course over ground", "deg, continuous across north", t,
                                 [("heading", hdg), ("course over ground", cog)], events))
        parts.append(_series_svg("drift angle (heading minus course, + in a starboard turn)", "deg", t, [("drift", drift)], events))
        parts.append(_series_svg("rudder", "deg, + turns to starboard", t,
                                 [("rudder", np.degrees(a[:, _C["rudder"]]))], events))
        parts.append(_series_svg("propeller pitch and bow thruster", "%, + ahead / + starboard", t,
                                 [("pitch port", 100 * a[:, _C["pitch_p"]]), ("pitch starboard", 100 * a[:, _C["pitch_s"]]),
                                  ("bow thruster", 100 * a[:, _C["bow"]])], events))
        parts.append(_series_svg("true wind speed", "m/s", t, [("wind", a[:, _C["wind_speed"]])], events))
        parts.append("</div></div>")
        parts.append(f"<p>Summary: top speed {sog.max():.1f} kn, mean speed {sog.mean():.1f} kn, largest drift "
                     f"{np.abs(drift).max():.1f}°, distance run {np.sum(np.hypot(np.diff(a[:, _C['x']]), np.diff(a[:, _C['y']]))):.0f} m.</p>")
    else:
        parts.append("<p>Fewer than 2 samples recorded: nothing to plot.</p>")
    acts = [e for e in events if e["kind"] != "command"]
    n_cmd = commands if commands is not None else sum(int(e.get("data", {}).get("n", 1))
                                                      for e in events if e["kind"] == "command")
    parts.append(f"<h2>Events</h2><p>{n_cmd} commands from the helm; instructor actions and score events:</p>"
                 "<table id='events'><thead><tr><th>t [s]</th><th>event</th><th>details</th></tr></thead><tbody>")
    for e in acts:
        d = ", ".join(f"{k} {v}" for k, v in (e.get("data") or {}).items())
        parts.append(f"<tr><td>{e['t_s']:.1f}</td><td>{_e(e['kind'])}</td><td>{_e(d)}</td></tr>")
    parts.append("</tbody></table><p style='color:#678;font-size:0.85em'>ACV trainer debrief; positions x north, "
                 "y east [m]; angles in degrees, speeds in knots, as labelled.</p></body></html>")
    return "".join(parts)
