"""app.training.debrief.debrief_html: one self-contained HTML file per recording."""
from __future__ import annotations

import math
import re

import numpy as np

from app.training.debrief import debrief_html
from app.training.recorder import COLUMNS

KN = 1852.0 / 3600.0


def track(n=300):
    t = np.arange(n) * 0.1
    a = np.zeros((n, len(COLUMNS)))
    c = {k: i for i, k in enumerate(COLUMNS)}
    a[:, c["t"]] = t
    a[:, c["u"]] = 15.0
    a[:, c["v"]] = -1.0
    a[:, c["x"]] = 15.0 * t
    a[:, c["psi"]] = math.radians(10.0)
    a[:, c["rudder"]] = math.radians(12.0)
    a[:, c["pitch_p"]] = a[:, c["pitch_s"]] = 0.8
    return a


REC = {"id": "0123456789abcdef", "session_id": "s1", "name": "alpha <b>", "exercise": "lane", "model_id": "default",
       "started_at": 1.8e9, "duration_s": 29.9, "rows": 300, "end_reason": "the session was deleted by the instructor",
       "truncated": None,
       "score": {"total": 72, "finished": True,
                 "objectives": [{"id": "gate1", "status": "passed", "score": 100, "detail": "through, 3 m off centre"},
                                {"id": "gate2", "status": "failed", "score": 0, "detail": "gate 2 missed by 42 m to port"}]}}
EXERCISE = {"objectives": [{"id": "gate1", "type": "gate", "a": [100.0, -30.0], "b": [100.0, 30.0]},
                           {"id": "gate2", "type": "gate", "a": [300.0, 50.0], "b": [300.0, 110.0]}]}


def test_plots_tables_and_units():
    h = debrief_html(REC, track(), [{"t_s": 5.0, "wall": 0, "kind": "wind", "data": {"speed_mps": 10.0}}],
                     EXERCISE, commands=12)
    assert h.count('<svg class="plot') == 7
    assert "[kn]" in h and "[deg" in h and "t [s]" in h
    # the objectives table, row per objective, escaped names
    assert h.count("<tr><td>gate") == 2 and "missed by 42 m to port" in h and "alpha &lt;b&gt;" in h
    assert "<b>72</b> / 100" in h
    # the gates are drawn on the plan (2 scenery lines), the track as a polyline of every sample
    assert h.count('class="scenery"') == 2
    pts = re.search(r'class="s track" stroke="[^"]+" points="([^"]+)"', h).group(1).split()
    assert len(pts) == 300
    # speed over ground: hypot(15, -1) m/s in knots, and the summary
    assert f"top speed {math.hypot(15, 1) / KN:.1f} kn" in h
    assert "12 commands from the helm" in h and h.count("<tr><td>5.0</td><td>wind</td>") == 1
    assert "<script" not in h and "http" not in h.replace("http-equiv", "")


def test_a_free_session_without_score_and_an_empty_track():
    rec = {**REC, "exercise": None, "score": None, "end_reason": None}
    h = debrief_html(rec, np.empty((0, len(COLUMNS))), [])
    assert "No exercise score" in h and "Fewer than 2 samples" in h and "still running" in h


def _plot(h, name_start):
    m = re.search(r'<svg class="plot" data-name="' + re.escape(name_start) + r'.*?</svg>', h)
    assert m, f"no plot {name_start!r}"
    return m.group(0)


def test_drift_has_the_sign_of_docs_model_md():
    """docs/model.md: drift = atan2(-v, u) = heading - course over ground (issue 23.5).  The track
    slides to port (v = -1 m/s at u = 15 m/s): drift +3.8 deg, the course 3.8 deg left of the
    heading (10 deg): 6.2 deg."""
    h = debrief_html(REC, track(), [], EXERCISE)
    want = math.degrees(math.atan2(1.0, 15.0))
    svg = _plot(h, "drift angle")
    assert "heading minus course" in svg
    ticks = [float(v) for v in re.findall(r'class="l" text-anchor="end">(-?[0-9.e+-]+)</text>', svg)]
    assert ticks and min(ticks) > 0 and min(ticks) <= want <= max(ticks), (ticks, want)
    # the course over ground is heading - drift: its plot's ticks reach down to 6.2, not up to 13.8
    cog = _plot(h, "heading and course")
    ticks = [float(v) for v in re.findall(r'class="l" text-anchor="end">(-?[0-9.e+-]+)</text>', cog)]
    assert min(ticks) < 10.0 - want + 1.0 and max(ticks) < 10.0 + 1.0, ticks
