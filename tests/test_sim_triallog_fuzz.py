"""Property test of the trial-log reader with empty cells (hypothesis): any mix of blanked,
garbled and kept cells either reads as a log that keeps the contract (gaps only in measured
channels, pairs together, at least 2 samples per channel, finite elsewhere) or is refused with a
TrialLogError naming a line; an accepted log always prepares for identification or is refused
with an IdentificationError.  Never another exception."""
from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ident.data import prepare_trial
from ident.errors import IdentificationError
from sim.triallog import TrialLogError, read_trial_log

HEADER = ["time_s", "x_m", "y_m", "heading_deg", "u_mps", "v_mps", "r_degps", "rudder_deg", "pitch_port",
          "pitch_stbd", "bow_thruster", "wind_speed_mps", "wind_from_deg"]
N = 40


def _rows():
    t = np.arange(N) * 0.5
    return [[f"{t[k]:.1f}", f"{7.5 * k:.2f}", f"{0.1 * k:.2f}", f"{(350 + 2 * k) % 360:.1f}", "15", "0.1",
             "0.5" if k % 7 else "-0.5", f"{5 * np.sin(k / 5):.2f}", "0.8", "0.8", "0", "2", "45"] for k in range(N)]


CELL = st.tuples(st.integers(0, N - 1), st.integers(0, len(HEADER) - 1),
                 st.sampled_from(["", " ", "nan", "x", "1e999", "-3", "400", "0.5", "1,2"]))


@settings(max_examples=300, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(CELL, max_size=25), st.sets(st.sampled_from(("x_m", "u_mps", "r_degps", "heading_deg")), max_size=3))
def test_reader_keeps_the_contract_or_names_the_line(edits, thinned):
    rows = _rows()
    for c in thinned:                 # a sensor at a lower rate: every other row empty (both of a pair)
        for k in range(1, N, 2):
            for col in {"x_m": ("x_m", "y_m"), "u_mps": ("u_mps", "v_mps")}.get(c, (c,)):
                rows[k][HEADER.index(col)] = ""
    for k, j, v in edits:
        rows[k][j] = v
    text = "# manoeuvre: fuzz\n" + ",".join(HEADER) + "\n" + "\n".join(",".join(r) for r in rows) + "\n"
    try:
        log = read_trial_log(text, name="fuzz.csv")
    except TrialLogError as e:
        assert e.row is not None and 1 <= e.row <= N + 2 and str(e).startswith("fuzz.csv, line "), str(e)
        return
    for c in ("rudder", "pitch_p", "pitch_s", "bow", "wind_speed", "wind_from"):
        assert np.all(np.isfinite(getattr(log, c))), c
    assert np.all(np.isfinite(log.t)) and np.all(np.diff(log.t) > 0)
    for c in log.channels:
        a = getattr(log, c)
        assert not np.any(np.isinf(a)) and np.count_nonzero(np.isfinite(a)) >= 2, c
    assert np.array_equal(log.observed("x"), log.observed("y")) and np.array_equal(log.observed("u"), log.observed("v"))
    try:
        prepare_trial(log)
    except IdentificationError as e:
        assert str(e)
