"""Trial-log reader and writer (sim.triallog): the contract of docs/trial-log-format.md."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim import manoeuvres, physics
from sim.triallog import (EARTH_RADIUS_M, TrialLog, TrialLogError, latlon_to_local,
                          read_schedule, read_trial_log, trial_log_to_csv, write_trial_log)
from sim.units import DEG

HEADER = ("time_s,x_m,y_m,heading_deg,u_mps,v_mps,r_degps,rudder_deg,pitch_port,pitch_stbd,"
          "bow_thruster,wind_speed_mps,wind_from_deg")
COLS = HEADER.split(",")


def good_rows(n=5):
    return [f"{0.1 * k:.1f},{1.5 * k},{0.1 * k},{10 + k},15,0.1,0.5,{k},0.8,0.8,0,2,45"
            for k in range(n)]


def good_text(n=5, meta=("# craft: test", "# manoeuvre: zigzag 15/15")):
    """Metadata on lines 1-2, header on line 3, data rows on lines 4..3+n."""
    return "\n".join([*meta, HEADER, *good_rows(n)]) + "\n"


def with_cell(line_no, column, value, n=5):
    """good_text with the cell of ``column`` on file line ``line_no`` replaced."""
    lines = good_text(n).split("\n")
    cells = lines[line_no - 1].split(",")
    cells[COLS.index(column)] = value
    lines[line_no - 1] = ",".join(cells)
    return "\n".join(lines)


def without_columns(*columns, text=None):
    """good_text (or ``text``, same header) with ``columns`` removed from header and rows."""
    drop = {COLS.index(c) for c in columns}
    lines = (good_text() if text is None else text).split("\n")
    return "\n".join(",".join(c for i, c in enumerate(ln.split(",")) if i not in drop)
                     if ln and not ln.startswith("#") else ln for ln in lines)


without_column = without_columns


def raises(source, row, column, *words, check_row=True, **kw):
    with pytest.raises(TrialLogError) as ei:
        read_trial_log(source, **kw)
    e = ei.value
    msg = str(e)
    if not check_row:
        row = e.row
    assert e.row == row, msg
    assert e.column == column, msg
    if row is not None:
        assert f"line {row}" in msg
    if column is not None:
        assert f"column {column!r}" in msg
    for w in words:
        assert w in msg, msg
    return e


# -- every bad-log case names its row and column -------------------------------------------
CELL_CASES = [
    # (file line, column, bad value, words in the message)
    (5, "u_mps", "nan", ["not a finite number"]),
    (6, "heading_deg", "inf", ["not a finite number"]),
    (7, "v_mps", "-Infinity", ["not a finite number"]),
    (4, "r_degps", "abc", ["'abc' is not a number"]),
    (8, "x_m", "", ["empty cell"]),
    (6, "pitch_port", "1,5", None),                      # an extra comma: a column-count error
    (6, "rudder_deg", "50", ["45 deg", "rudder limit"]),
    (7, "rudder_deg", "-45.5", ["45 deg"]),
    (5, "pitch_stbd", "1.2", ["[-1, 1]"]),
    (8, "pitch_port", "-1.01", ["[-1, 1]"]),
    (4, "bow_thruster", "2", ["[-1, 1]"]),
    (5, "heading_deg", "800", ["heading range", "720"]),
    (5, "heading_deg", "-400", ["-360"]),
    (6, "wind_speed_mps", "-1", ["[0, 100] m/s"]),
    (6, "time_s", "0.1", ["strictly increasing"]),        # equal to the previous row
    (7, "time_s", "0.05", ["strictly increasing"]),       # earlier than the previous row
]


@pytest.mark.parametrize("line,column,value,words", CELL_CASES)
def test_bad_cell_names_row_and_column(line, column, value, words):
    text = with_cell(line, column, value)
    if words is None:     # "1,5" splits into two cells: the row has 14 cells
        raises(text, line, "wind_from_deg", "14 cells", "13")
    else:
        raises(text, line, column, *words)


def test_the_first_bad_row_is_named_among_several():
    text = with_cell(7, "u_mps", "x")
    lines = text.split("\n")
    lines[4] = lines[4].replace(",15,", ",nan,", 1)     # line 5 has a NaN in u_mps
    raises("\n".join(lines), 5, "u_mps", "not a finite number")


@pytest.mark.parametrize("column", ["time_s", "heading_deg", "rudder_deg", "pitch_port",
                                    "pitch_stbd"])
def test_missing_required_column(column):
    raises(without_column(column), 3, column, "required column missing")


def test_needs_velocities_or_positions():
    raises(without_columns("x_m", "y_m", "u_mps", "v_mps"), 3, "u_mps",
           "u_mps and v_mps, or x_m and y_m")


@pytest.mark.parametrize("present,absent", [("x_m", "y_m"), ("u_mps", "v_mps"),
                                            ("wind_speed_mps", "wind_from_deg")])
def test_half_a_pair_is_an_error(present, absent):
    raises(without_column(absent), 3, absent, f"goes with {present!r}")


def test_positions_alone_or_velocities_alone_are_enough():
    a = read_trial_log(without_columns("u_mps", "v_mps"))
    assert a.u is None and a.x is not None and a.channels == ("x", "y", "psi", "r")
    b = read_trial_log(without_columns("x_m", "y_m", "r_degps"))
    assert b.x is None and b.r is None and b.channels == ("psi", "u", "v")


def test_duplicate_column():
    text = good_text().replace("pitch_stbd,bow_thruster", "pitch_stbd,pitch_port")
    raises(text, 3, "pitch_port", "duplicate column")


def test_row_with_too_few_cells():
    lines = good_text().split("\n")
    lines[5] = ",".join(lines[5].split(",")[:9])
    raises("\n".join(lines), 6, "pitch_stbd", "9 cells", "header has 13")


def test_empty_file():
    raises("", 1, None, "empty trial log")
    raises(b"", 1, None, "empty trial log")
    raises("# craft: x\n\n\n", 3, None, "no header row")


def test_header_only_and_one_row():
    raises("# craft: x\n" + HEADER + "\n", 3, None, "header only")
    raises(HEADER + "\n" + good_rows(1)[0] + "\n", 2, None, "only 1 data row", "at least 2")


def test_binary_bytes():
    data = good_text().encode()
    k = data.index(b"\n", data.index(b"\n", data.index(b"time_s")) + 1)   # end of line 4
    raises(data[:k + 3] + b"\xff\xfe\x00\x01" + data[k + 3:], 5, None, "NUL byte", "binary")
    raises(data[:k + 3] + b"\xff\xfa" + data[k + 3:], 5, None, "not UTF-8", "0xff")
    raises(good_text().encode("utf-16"), 1, None, "UTF-16")


@pytest.mark.parametrize("header,column,words", [
    ("time_s;x_m;y_m;heading_deg", "time_s;x_m;y_m;heading_deg", ["';'", "use commas"]),
    ("time_s\tx_m\ty_m", "time_s\tx_m\ty_m", ["'\\t'"]),
    ("time_s,x m,y_m", "x m", ["letters, digits"]),
    ("0.0,1.5,0.1,10", "0.0", ["looks like data", "header row"]),
])
def test_header_that_is_not_csv(header, column, words):
    raises(f"# craft: x\n{header}\n1,2,3,4\n2,3,4,5\n", 2, column, "not comma-separated", *words)


def test_empty_column_name():
    raises(good_text().replace("wind_from_deg\n", "wind_from_deg,\n"), 3, None,
           "empty column name at position 14", "trailing comma")


def test_size_guard():
    raises(good_text(20), 4 + 10, None, "too many rows", "10", max_rows=10)
    assert len(read_trial_log(good_text(10), max_rows=10)) == 10


def test_missing_file(tmp_path):
    e = raises(tmp_path / "nope.csv", None, None, "cannot read")
    assert "nope.csv" in str(e)


# -- robustness -------------------------------------------------------------------------------
def test_crlf_bom_blank_lines_and_sources(tmp_path):
    ref = read_trial_log(good_text())
    crlf = "\ufeff\r\n" + good_text().replace("\n", "\r\n") + "\r\n\r\n   \n"
    p = tmp_path / "log.csv"
    p.write_bytes(crlf.encode("utf-8"))
    for src in (crlf, crlf.encode(), p, str(p)):
        log = read_trial_log(src)
        np.testing.assert_array_equal(log.t, ref.t)
        np.testing.assert_array_equal(log.psi, ref.psi)
        assert log.meta["craft"] == "test" and log.meta["manoeuvre"] == "zigzag 15/15"
    assert read_trial_log(p).meta == ref.meta
    with pytest.raises(TrialLogError) as ei:
        read_trial_log(p.read_bytes().replace(b"0.8,0.8", b"0.8,xx", 1), name="up.csv")
    assert str(ei.value).startswith("up.csv, line 5")    # BOM line counts as line 1


def test_cr_only_line_ends():
    log = read_trial_log(good_text().replace("\n", "\r"))
    np.testing.assert_array_equal(log.t, read_trial_log(good_text()).t)


def test_mutated_files_give_a_trial_log_error_or_a_log():
    """Random byte edits of a good file: the reader never fails with anything else."""
    rng = np.random.default_rng(11)
    base = good_text(8).encode()
    alphabet = b"0123456789.,-+e\n\r#: nafx\xff\x00\xc3"
    kinds = set()
    for _ in range(400):
        data = bytearray(base)
        for _ in range(int(rng.integers(1, 4))):
            k = int(rng.integers(0, len(data)))
            op = rng.integers(0, 3)
            ch = alphabet[int(rng.integers(0, len(alphabet)))]
            if op == 0:
                data[k] = ch
            elif op == 1:
                data.insert(k, ch)
            else:
                del data[k]
        try:
            log = read_trial_log(bytes(data))
            assert len(log) >= 2 and np.all(np.diff(log.t) > 0)
            kinds.add("ok")
        except TrialLogError as e:
            n_lines = bytes(data).replace(b"\r\n", b"\n").replace(b"\r", b"\n").count(b"\n") + 1
            assert e.row is None or 1 <= e.row <= n_lines + 1, str(e)
            kinds.add(type(e).__name__)
    assert kinds == {"ok", "TrialLogError"}


def test_units_and_defaults():
    log = read_trial_log(good_text())
    assert log.psi[1] == pytest.approx(11 * DEG)
    assert log.rudder[3] == pytest.approx(3 * DEG)
    assert log.r[0] == pytest.approx(0.5 * DEG)
    assert log.wind_from[0] == pytest.approx(45 * DEG)
    assert log.controls().shape == (5, 4) and log.wind().shape == (5, 2)
    no_bow = read_trial_log(without_column("bow_thruster"))
    np.testing.assert_array_equal(no_bow.bow, np.zeros(5))
    no_wind = read_trial_log(without_columns("wind_speed_mps", "wind_from_deg"))
    assert no_wind.wind_speed is None
    np.testing.assert_array_equal(no_wind.wind(), np.zeros((5, 2)))


def test_heading_is_unwrapped_across_north():
    rows = [f"{k},0,0,{h},15,0,0,0,0.5,0.5,0,0,0" for k, h in
            enumerate([358.0, 359.5, 0.5, 2.0, 1.0, 359.0])]
    log = read_trial_log(HEADER + "\n" + "\n".join(rows))
    np.testing.assert_allclose(log.psi / DEG, [358, 359.5, 360.5, 362, 361, 359])


def test_heading_jump_warns():
    rows = [f"{k},0,0,{h},15,0,0,0,0.5,0.5,0,0,0" for k, h in enumerate([10.0, 12.0, 140.0, 141.0])]
    log = read_trial_log(HEADER + "\n" + "\n".join(rows))
    assert len(log.warnings) == 1 and "line 4" in log.warnings[0] and "128 deg" in log.warnings[0]


def test_unknown_columns_are_ignored_with_a_warning():
    text = good_text().replace("wind_from_deg\n", "wind_from_deg,gps_quality\n")
    text = "\n".join(ln + ",4" if ln and ln[0].isdigit() else ln for ln in text.split("\n"))
    log = read_trial_log(text, name="trial7.csv")
    assert len(log.warnings) == 1
    assert "gps_quality" in log.warnings[0] and "ignored" in log.warnings[0]
    np.testing.assert_array_equal(log.t, read_trial_log(good_text()).t)
    assert read_trial_log(good_text()).warnings == []


# -- lat/lon ------------------------------------------------------------------------------------
def test_latlon_known_offsets():
    x, y = latlon_to_local([45.0, 45.01, 45.0], [7.0, 7.0, 7.01])
    assert x[1] == pytest.approx(1111.95, abs=0.01) and y[1] == 0.0
    assert x[2] == 0.0 and y[2] == pytest.approx(1111.95 * math.cos(45 * DEG), abs=0.01)
    x, y = latlon_to_local([0.0, 0.0], [179.995, -179.995])       # across the date line
    assert y[1] == pytest.approx(0.01 * DEG * EARTH_RADIUS_M, rel=1e-9) and x[1] == 0.0


def test_latlon_columns_replace_xy():
    text = good_text().replace("x_m,y_m", "lat_deg,lon_deg")
    lines = text.split("\n")
    for i in range(3, 8):
        c = lines[i].split(",")
        k = i - 3
        c[1], c[2] = f"{60 + 0.01 * k:.2f}", "5.0"
        lines[i] = ",".join(c)
    log = read_trial_log("\n".join(lines))
    np.testing.assert_allclose(log.x, 1111.95 * np.arange(5), atol=0.05)
    np.testing.assert_allclose(log.y, 0.0, atol=1e-9)
    assert log.meta["origin_lat_deg"] == "60" and log.meta["origin_lon_deg"] == "5"
    assert log.warnings == []
    far = "\n".join(lines).replace(",60.04,", ",60.4,")
    w = read_trial_log(far).warnings
    assert len(w) == 1 and "44 km" in w[0]
    lines[6] = lines[6].replace(",60.03,", ",95,")
    bad = "\n".join(lines)
    raises(bad, 7, "lat_deg", "[-90, 90]")


# -- writing and the round trip -----------------------------------------------------------------
def synthetic_log(n=2000, seed=3):
    rng = np.random.default_rng(seed)
    t = 0.1 * np.arange(n)
    r = 0.08 * np.sin(t / 20)
    return TrialLog(t=t, x=np.cumsum(rng.normal(0, 2, n)) + 12345.678, y=rng.normal(0, 500, n),
                    psi=-0.3 + 0.08 * t + 0.05 * np.sin(t),   # < 0 at first, then 2.5 turns
                    u=rng.normal(12, 3, n), v=rng.normal(0, 1e-3, n), r=r,
                    rudder=rng.uniform(-30, 30, n) * DEG, pitch_p=rng.uniform(-1, 1, n),
                    pitch_s=np.ones(n), bow=rng.uniform(-1, 1, n),
                    wind_speed=rng.uniform(0, 12, n), wind_from=rng.uniform(-7, 7, n),
                    meta={"craft": "LCAC 91", "manoeuvre": "turning circle 10", "note": "a\nb"})


def assert_logs_close(a: TrialLog, b: TrialLog, rtol=1e-6):
    np.testing.assert_allclose(b.t, a.t, rtol=1e-12, atol=1e-9)
    for n in ("x", "y", "u", "v", "r", "rudder", "pitch_p", "pitch_s", "bow", "wind_speed"):
        np.testing.assert_allclose(getattr(b, n), getattr(a, n), rtol=rtol, atol=1e-300,
                                   err_msg=n)
    # angles: equal modulo a whole number of turns, the same number for every sample
    k = (b.psi - a.psi) / (2 * math.pi)
    assert np.all(np.abs(k - np.round(k[0])) < 1e-7)
    dw = np.angle(np.exp(1j * (b.wind_from - a.wind_from)))
    assert np.max(np.abs(dw)) < 1e-7


def test_round_trip(tmp_path):
    log = synthetic_log()
    assert np.ptp(log.psi) > 4 * math.pi and log.psi[0] < 0        # wrapping is exercised
    p = tmp_path / "rt.csv"
    write_trial_log(log, p)
    back = read_trial_log(p)
    assert_logs_close(log, back)
    assert back.meta["craft"] == "LCAC 91" and back.meta["note"] == "a b"
    assert back.meta["format"] == "acv-trial-log 1"
    assert back.channels == log.channels == ("x", "y", "psi", "u", "v", "r")
    text = p.read_text()
    assert "-0," not in text and "\r" not in text
    heading = np.array([float(ln.split(",")[3]) for ln in text.splitlines()[5:]])
    assert heading.min() >= 0 and heading.max() < 360
    assert trial_log_to_csv(back) == trial_log_to_csv(read_trial_log(trial_log_to_csv(back)))


def test_round_trip_without_optional_channels():
    log = synthetic_log(50)
    log = log.copy(x=None, y=None, r=None, wind_speed=None, wind_from=None)
    back = read_trial_log(trial_log_to_csv(log))
    assert back.x is None and back.r is None and back.wind_speed is None
    np.testing.assert_allclose(back.u, log.u, rtol=1e-6)


def test_from_trajectory_logs_the_actual_controls():
    model = physics.PhysicsModel()
    traj = manoeuvres.turning_circle(model, 20, duration_s=8.0, start_s=1.0)
    log = TrialLog.from_trajectory(traj, {"craft": "sim"})
    # the rudder is rate-limited: the actual rudder lags the command
    assert np.any(np.abs(traj.u[:, 0] - traj.cmd[:, 0]) > 1 * DEG)
    np.testing.assert_array_equal(log.rudder, traj.u[:, 0])
    np.testing.assert_array_equal(log.pitch_p, traj.u[:, 1])
    for k, n in enumerate(("x", "y", "psi", "u", "v", "r")):
        np.testing.assert_array_equal(getattr(log, n), traj.x[:, k])
    np.testing.assert_array_equal(log.wind(), traj.wind)
    assert log.meta["manoeuvre"] == "turning circle 20" and log.meta["craft"] == "sim"
    assert_logs_close(log, read_trial_log(trial_log_to_csv(log)))


def test_trialog_checks_shapes():
    with pytest.raises(ValueError, match="shape"):
        TrialLog(t=np.arange(3.0), psi=np.zeros(4), rudder=np.zeros(3), pitch_p=np.zeros(3),
                 pitch_s=np.zeros(3))
    with pytest.raises(ValueError, match="both x and y"):
        TrialLog(t=np.arange(3.0), psi=np.zeros(3), rudder=np.zeros(3), pitch_p=np.zeros(3),
                 pitch_s=np.zeros(3), x=np.zeros(3))


# -- schedule files -----------------------------------------------------------------------------
def test_schedule_reads_and_holds():
    sched, meta, warnings = read_schedule("# by: hand\ntime_s,rudder_deg,pitch_port,pitch_stbd\n"
                                          "0,0,0.8,0.8\n10,15,0.8,0.6\n")
    assert sched(5.0, None, None) == (0.0, 0.8, 0.8, 0.0)
    assert sched(12.0, None, None) == pytest.approx((15 * DEG, 0.8, 0.6, 0.0))
    assert meta == {"by": "hand"} and warnings == []


@pytest.mark.parametrize("text,row,column,word", [
    ("time_s,rudder_deg,pitch_port\n0,0,1\n", 1, "pitch_stbd", "required column missing"),
    ("time_s,rudder_deg,pitch_port,pitch_stbd\n0,0,1,1\n5,60,1,1\n", 3, "rudder_deg", "45"),
    ("time_s,rudder_deg,pitch_port,pitch_stbd\n0,0,1,1\n0,0,1,1\n", 3, "time_s", "increasing"),
    ("time_s,rudder_deg,pitch_port,pitch_stbd\n0,0,1,1\n5,0,q,1\n", 3, "pitch_port", "'q'"),
    ("time_s,rudder_deg,pitch_port,pitch_stbd,bow_thruster\n0,0,1,1,3\n", 2, "bow_thruster",
     "[-1, 1]"),
    ("time_s,rudder_deg,pitch_port,pitch_stbd\n-1,0,1,1\n", 2, "time_s", "[0, inf)"),
    ("time_s,rudder_deg,pitch_port,pitch_stbd\n", 2, None, "header only"),
])
def test_bad_schedule(text, row, column, word):
    with pytest.raises(TrialLogError) as ei:
        read_schedule(text)
    e = ei.value
    assert (e.row, e.column) == (row, column), str(e)
    assert word in str(e) and f"line {row}" in str(e)


# -- size and physical limits (issue 11, items 2, 12 and 13) ---------------------------------
def test_a_10_mib_cell_is_a_trial_log_error_naming_line_and_column():
    """2,000 rows (26,000 cells): a fixed-width array sized by the longest cell would need a TiB."""
    n = 2000
    text = with_cell(3 + n, "u_mps", "x" * (10 * 1024 * 1024), n=n)
    e = raises(text.encode(), 3 + n, "u_mps", "characters")
    assert len(str(e)) < 500                       # the message does not echo the cell


def test_a_long_cell_costs_memory_in_proportion_to_the_file():
    import tracemalloc

    data = with_cell(20, "u_mps", "x" * (100 * 1024), n=40).encode()
    tracemalloc.start()
    try:
        with pytest.raises(TrialLogError) as ei:
            read_trial_log(data, name="long.csv")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert (ei.value.row, ei.value.column) == (20, "u_mps"), str(ei.value)
    assert peak < 20 * len(data), f"peak {peak} bytes for a {len(data)}-byte file"


def test_a_long_number_cell_is_refused_too():
    """A cell float() would take (digits padded with spaces) is still over the cell limit."""
    raises(with_cell(6, "x_m", "1" + " " * 5000), 6, "x_m", "characters")


def test_the_empty_cell_path_keeps_memory_in_proportion_to_the_file():
    """Empty measured cells take the second path; with one cell padded to the cell limit, no
    array is sized by the longest cell times the number of cells."""
    import tracemalloc

    from sim.triallog import MAX_CELL_CHARS

    rows = [f"{0.1 * k:.1f},{1.5 * k},{0.1 * k},{(10 + k) % 360},"
            + ("15,0.1" if k % 2 == 0 else ",") + f",0.5,{k % 30},0.8,0.8,0,2,45" for k in range(2000)]
    rows[0] = rows[0].replace(",15,", "," + " " * (MAX_CELL_CHARS - 2) + "15,")   # padded: allowed
    data = ("\n".join(["# craft: test", HEADER, *rows]) + "\n").encode()   # u, v in every other row
    tracemalloc.start()
    try:
        log = read_trial_log(data)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert log.sample_counts()["u"] == 1000 and log.u[0] == 15
    assert peak < 40 * len(data), f"peak {peak} bytes for a {len(data)}-byte file"


def test_a_long_column_name_and_too_many_columns_are_refused():
    from sim.triallog import MAX_COLUMNS

    raises(good_text().replace("wind_from_deg\n", "wind_from_deg," + "a" * 5000 + "\n"), 3, None,
           "characters")
    extra = ",".join(f"extra{k}" for k in range(MAX_COLUMNS))
    lines = good_text().split("\n")
    lines = [ln + "," + extra if k == 2 else (ln + ",0" * MAX_COLUMNS if k > 2 and ln else ln)
             for k, ln in enumerate(lines)]
    raises("\n".join(lines), 3, None, "columns", str(MAX_COLUMNS))


def test_metadata_is_capped_per_line_and_in_total():
    from sim.triallog import MAX_META_CHARS, MAX_META_LINE_CHARS

    big = "# note: " + "y" * (5 * 1024 * 1024)
    raises(good_text(meta=("# craft: test", big)), 2, None, "metadata", str(MAX_META_LINE_CHARS))
    ok_line = "# note: " + "y" * (MAX_META_LINE_CHARS - 8)
    assert len(read_trial_log(good_text(meta=(ok_line,))).meta["note"]) == MAX_META_LINE_CHARS - 8
    many = tuple(f"# k{k}: " + "z" * 900 for k in range(MAX_META_CHARS // 900 + 2))
    e = raises(good_text(meta=many), None, None, "metadata", str(MAX_META_CHARS), check_row=False)
    assert e.row is not None and 1 <= e.row <= len(many)
    # '#' lines among the rows are comments, not metadata: skipped, but still bounded per line
    text = good_text().replace("\n0.2,", "\n# " + "c" * 100 + "\n0.2,", 1)
    assert len(read_trial_log(text)) == 5


PHYSICAL_CASES = [
    # (file line, column, value, words in the message)
    (5, "u_mps", "1e308", ["60 m/s"]),
    (6, "u_mps", "-61", ["60 m/s"]),
    (7, "v_mps", "75", ["60 m/s"]),
    (5, "r_degps", "200", ["120 deg/s"]),
    (6, "r_degps", "-1e300", ["120 deg/s"]),
    (4, "x_m", "1e308", ["2e+07 m"]),
    (7, "y_m", "-3e7", ["2e+07 m"]),
    (6, "wind_speed_mps", "1e308", ["[0, 100] m/s"]),
    (5, "wind_from_deg", "1e308", ["[-360, 720]"]),
    (8, "time_s", "1e308", ["1e+10 s"]),
]


@pytest.mark.parametrize("line,column,value,words", PHYSICAL_CASES)
def test_physically_impossible_values_are_refused(line, column, value, words):
    raises(with_cell(line, column, value), line, column, *words)


def test_u_1e308_in_every_row_is_refused_at_the_first_row():
    lines = good_text().split("\n")
    lines[3:8] = [ln.replace(",15,", ",1e308,") for ln in lines[3:8]]
    raises("\n".join(lines), 4, "u_mps", "60 m/s")


def test_time_steps_and_duration_are_bounded():
    from sim.triallog import MAX_DURATION_S, MIN_TIME_STEP_S

    tiny = good_text().replace("\n0.1,", "\n1e-300,", 1).replace("\n0.2,", "\n2e-300,", 1)
    raises(tiny, 5, "time_s", "time step", f"{MIN_TIME_STEP_S:g} s")
    span = with_cell(8, "time_s", "1e9")        # 0 .. 1e9 s: within |t| <= 1e10, too long a trial
    raises(span, 8, "time_s", "spans", f"{MAX_DURATION_S:g} s")
    # a log on Unix time (1.7e9 s) at 10 Hz is fine
    lines = good_text().split("\n")
    lines[3:8] = [f"{1.7e9 + 0.1 * k:.1f}," + ln.split(",", 1)[1] for k, ln in enumerate(lines[3:8])]
    assert len(read_trial_log("\n".join(lines))) == 5
