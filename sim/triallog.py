"""Trial logs: the CSV contract between trials (simulated or measured) and identification.

A log is UTF-8 CSV (a BOM is allowed; CRLF or LF).  ``# key: value`` lines above the one
header row carry metadata; then one row per sample.  Columns (units at the edge, SI inside):

    time_s  x_m  y_m  heading_deg  u_mps  v_mps  r_degps  rudder_deg  pitch_port  pitch_stbd
    [bow_thruster]  [wind_speed_mps]  [wind_from_deg]      (lat_deg, lon_deg instead of x/y)

Required: time_s, heading_deg, rudder_deg, pitch_port, pitch_stbd, and u_mps + v_mps or
x_m + y_m (or lat_deg + lon_deg).  A measured channel's cell may be empty (no sample at that
time: sensors at different rates; NaN in the TrialLog); metadata ``gnss_offset_m`` and
``velocity_offset_m`` (forward, starboard of the CG) move positions and velocities from their
sensors to the CG (sim.sensors).  The full contract, with every error
and an example message, is docs/trial-log-format.md.  The reader validates the header in Python, parses the
numbers with numpy in one go, checks the ranges vectorised, and only on an error walks the
cells to name the first bad row and column.
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .state import STATE_NAMES
from .units import DEG

# -- the contract -------------------------------------------------------------------------
COLUMNS = ("time_s", "x_m", "y_m", "heading_deg", "u_mps", "v_mps", "r_degps", "rudder_deg",
           "pitch_port", "pitch_stbd", "bow_thruster", "wind_speed_mps", "wind_from_deg")
GEO_COLUMNS = ("lat_deg", "lon_deg")
KNOWN_COLUMNS = COLUMNS + GEO_COLUMNS
ALWAYS_REQUIRED = ("time_s", "heading_deg", "rudder_deg", "pitch_port", "pitch_stbd")
SCHEDULE_REQUIRED = ("time_s", "rudder_deg", "pitch_port", "pitch_stbd")
SCHEDULE_COLUMNS = SCHEDULE_REQUIRED + ("bow_thruster",)
# Measured channels may have empty cells: no sample at that time (sensors at different rates).
# Time, controls and wind need a value in every row (the model is driven by them).
MEASURED_COLUMNS = ("x_m", "y_m", "lat_deg", "lon_deg", "heading_deg", "u_mps", "v_mps", "r_degps")
PAIRS = (("x_m", "y_m"), ("lat_deg", "lon_deg"), ("u_mps", "v_mps"))
MIN_CHANNEL_SAMPLES = 2        # a measured column needs at least this many values

RUDDER_LIMIT_DEG = 45.0        # |rudder_deg| above this is an error (actuators stop at 30)
UNIT_TOLERANCE = 1e-3          # pitch and bow thruster may exceed [-1, 1] by this much
HEADING_RANGE_DEG = (-360.0, 720.0)
EARTH_RADIUS_M = 6371008.8     # mean Earth radius (IUGG), for the equirectangular plane
DEFAULT_MAX_ROWS = 2_000_000   # size guard: about 55 h at 10 Hz
FORMAT_NAME = "acv-trial-log 1"
GEO_EXTENT_WARN_M = 20e3       # warn when a lat/lon track goes further than this from the origin
HEADING_JUMP_WARN_DEG = 90.0   # warn when the heading jumps more than this between rows

# size limits: the reader's memory stays in proportion to the file
MAX_CELL_CHARS = 100           # characters in a cell (spaces included) and in a column name
MAX_COLUMNS = 64               # columns in the header (13 of the format, the rest ignored)
MAX_META_LINE_CHARS = 1024     # characters in a '#' line above the header (stripped)
MAX_META_CHARS = 16384         # characters in all '#' lines above the header together

# physical limits: values no LCAC trial can reach (the craft does about 40-50 kn, 20-26 m/s)
SPEED_LIMIT_MPS = 60.0         # |u_mps|, |v_mps| (117 kn)
YAW_RATE_LIMIT_DEGPS = 120.0   # |r_degps| (about 2.1 rad/s)
POSITION_LIMIT_M = 2e7         # |x_m|, |y_m|: half the Earth's circumference (any projected grid)
WIND_SPEED_LIMIT_MPS = 100.0   # wind_speed_mps (stronger than any recorded gust)
WIND_FROM_RANGE_DEG = (-360.0, 720.0)
TIME_LIMIT_S = 1e10            # |time_s| (Unix time fits until the year 2286)
MIN_TIME_STEP_S = 1e-4         # between rows: no trial log is faster than 10 kHz
MAX_DURATION_S = 86400.0       # last time minus first: 24 h

_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class TrialLogError(ValueError):
    """Bad trial log or schedule file.  ``row`` is the 1-based line number in the file
    (None when no line applies), ``column`` the column name (None when none applies)."""

    def __init__(self, message: str, row: int | None = None, column: str | None = None,
                 name: str = "<upload>"):
        self.row, self.column, self.name, self.reason = row, column, name, message
        where = [name]
        if row is not None:
            where.append(f"line {row}")
        if column is not None:
            where.append(f"column {column!r}")
        super().__init__(", ".join(where) + ": " + message)


# -- the in-memory log --------------------------------------------------------------------
@dataclass
class TrialLog:
    """A trial in SI: t [s]; x, y [m north, east] or None; psi [rad, from north clockwise,
    continuous (unwrapped)]; u, v [m/s body] or None; r [rad/s] or None; rudder [rad];
    pitch_p, pitch_s [-1..1]; bow [-1..1] (zeros when the file has none); wind_speed [m/s]
    and wind_from [rad, direction it comes from] or None; meta (str keys); warnings.

    A measured channel (x, y, psi, u, v, r) may hold NaN where the log has no sample at that
    time (an empty cell: sensors logged at different rates); x and y, u and v are missing
    together.  Time, controls and wind are finite in every row.  ``observed(name)`` is the
    mask of samples, ``complete`` says whether there is no gap, ``filled()`` interpolates."""

    t: np.ndarray
    psi: np.ndarray
    rudder: np.ndarray
    pitch_p: np.ndarray
    pitch_s: np.ndarray
    x: np.ndarray | None = None
    y: np.ndarray | None = None
    u: np.ndarray | None = None
    v: np.ndarray | None = None
    r: np.ndarray | None = None
    bow: np.ndarray | None = None
    wind_speed: np.ndarray | None = None
    wind_from: np.ndarray | None = None
    meta: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)

    def __post_init__(self):
        self.t = np.asarray(self.t, dtype=float)
        n = self.t.shape[0] if self.t.ndim == 1 else -1
        if n < 0:
            raise ValueError("TrialLog.t must be one-dimensional")
        if self.bow is None:
            self.bow = np.zeros(n)
        for name in ("psi", "rudder", "pitch_p", "pitch_s", "x", "y", "u", "v", "r", "bow",
                     "wind_speed", "wind_from"):
            a = getattr(self, name)
            if a is None:
                continue
            a = np.asarray(a, dtype=float)
            if a.shape != (n,):
                raise ValueError(f"TrialLog.{name} has shape {a.shape}, expected ({n},)")
            setattr(self, name, a)
        if (self.x is None) != (self.y is None):
            raise ValueError("TrialLog needs both x and y or neither")
        if (self.u is None) != (self.v is None):
            raise ValueError("TrialLog needs both u and v or neither")
        if (self.wind_speed is None) != (self.wind_from is None):
            raise ValueError("TrialLog needs both wind_speed and wind_from or neither")

    def __len__(self) -> int:
        return len(self.t)

    @property
    def channels(self) -> tuple:
        """Names (sim.state.STATE_NAMES order) of the measured state channels present."""
        return tuple(n for n in STATE_NAMES if getattr(self, n) is not None)

    def observed(self, name: str) -> np.ndarray:
        """(N,) bool: the samples where channel ``name`` (x, y, psi, u, v, r) has a value."""
        a = getattr(self, name)
        if a is None:
            return np.zeros(len(self.t), dtype=bool)
        return np.isfinite(a)

    @property
    def complete(self) -> bool:
        """True when every measured channel present has a value in every row."""
        return all(bool(np.all(np.isfinite(getattr(self, c)))) for c in self.channels)

    def sample_counts(self) -> dict:
        """{channel: number of samples} of the measured channels present."""
        return {c: int(np.count_nonzero(np.isfinite(getattr(self, c)))) for c in self.channels}

    def filled(self) -> "TrialLog":
        """This log with every gap of a measured channel filled by linear interpolation in time
        between its samples (held constant before the first and after the last), for uses that
        need a value in every row: manoeuvre metrics, plots, smoothing.  ``self`` when complete."""
        if self.complete:
            return self
        return self.copy(**{c: fill_gaps(self.t, getattr(self, c)) for c in self.channels})

    def controls(self) -> np.ndarray:
        """(N, 4): rudder [rad], pitch_p, pitch_s, bow."""
        return np.column_stack([self.rudder, self.pitch_p, self.pitch_s, self.bow])

    def wind(self) -> np.ndarray:
        """(N, 2): speed [m/s], from [rad]; zeros when the log has no wind."""
        if self.wind_speed is None:
            return np.zeros((len(self.t), 2))
        return np.column_stack([self.wind_speed, self.wind_from])

    def copy(self, **changes) -> "TrialLog":
        """A deep copy (arrays, meta, warnings), with ``changes`` applied."""
        kw = {k: (None if v is None else np.array(v)) for k, v in self.__dict__.items()
              if isinstance(v, np.ndarray) or v is None}
        kw.update(meta=dict(self.meta), warnings=list(self.warnings))
        kw.update(changes)
        return replace(self, **kw)

    @classmethod
    def from_trajectory(cls, traj, meta: dict | None = None) -> "TrialLog":
        """A log of a ``sim.integrate.Trajectory``: the state, the *actual* (rate-limited)
        controls and the wind; meta is the trajectory's meta updated with ``meta``."""
        X, U, W = np.asarray(traj.x), np.asarray(traj.u), np.asarray(traj.wind)
        return cls(t=np.array(traj.t, dtype=float), x=X[:, 0], y=X[:, 1], psi=X[:, 2],
                   u=X[:, 3], v=X[:, 4], r=X[:, 5], rudder=U[:, 0], pitch_p=U[:, 1],
                   pitch_s=U[:, 2], bow=U[:, 3], wind_speed=W[:, 0], wind_from=W[:, 1],
                   meta={**dict(traj.meta or {}), **dict(meta or {})})


def fill_gaps(t, a) -> np.ndarray:
    """Channel ``a`` (NaN: no sample) with its gaps interpolated linearly in time ``t`` between
    its samples, held before the first and after the last; ``a`` itself when it has no gap."""
    ok = np.isfinite(a)
    return a if ok.all() else np.interp(t, t[ok], a[ok])


# the measured channels that are sampled together (one sensor)
CHANNEL_GROUPS = {"x": ("x", "y"), "y": ("x", "y"), "psi": ("psi",), "u": ("u", "v"),
                  "v": ("u", "v"), "r": ("r",)}


def with_channel_rates(log: TrialLog, rates_hz: dict) -> TrialLog:
    """A copy of ``log`` with some measured channels kept at lower rates, as sensors at
    different rates would log them: ``{"x": 1.0, "u": 2.0}`` keeps the positions (x and y
    together) at 1 Hz and the velocities (u and v) at 2 Hz, the first row of each 1/rate
    interval from the log's start; NaN (an empty cell in the file) elsewhere.  A rate at or
    above the log's own keeps every row."""
    changes = {}
    t = np.asarray(log.t, dtype=float)
    for key, hz in rates_hz.items():
        if key not in CHANNEL_GROUPS:
            raise ValueError(f"unknown channel {key!r}; one of {', '.join(CHANNEL_GROUPS)}")
        hz = float(hz)
        if not (math.isfinite(hz) and hz > 0):
            raise ValueError(f"rate of {key!r} must be a positive number of Hz, got {hz}")
        slot = np.floor((t - t[0]) * hz + 1e-9)
        keep = np.concatenate([[True], np.diff(slot) > 0])
        for c in CHANNEL_GROUPS[key]:
            a = getattr(log, c)
            if a is None:
                raise ValueError(f"the log has no {c!r} channel to thin")
            changes[c] = np.where(keep, a, math.nan)
    return log.copy(**changes)


# -- writing ------------------------------------------------------------------------------
def _meta_text(v) -> str:
    return " ".join(str(v).split())   # one line, no control characters


def trial_log_to_csv(log: TrialLog) -> str:
    """The log as CSV text: metadata lines, header, rows (degrees at the edge; heading and
    wind direction wrapped to [0, 360); time with 10 significant digits, the rest 7)."""
    return "".join(iter_trial_log_csv(log))


def iter_trial_log_csv(log: TrialLog, rows_per_piece: int = 5000):
    """``trial_log_to_csv``'s text in pieces: the metadata lines and the header, then the rows,
    ``rows_per_piece`` at a time (to stream a long log without holding all of its text)."""
    cols: list[tuple[str, np.ndarray, str]] = [("time_s", log.t, "%.10g")]
    if log.x is not None:
        cols += [("x_m", log.x, "%.7g"), ("y_m", log.y, "%.7g")]
    cols.append(("heading_deg", np.mod(log.psi / DEG, 360.0), "%.9g"))
    if log.u is not None:
        cols += [("u_mps", log.u, "%.7g"), ("v_mps", log.v, "%.7g")]
    if log.r is not None:
        cols.append(("r_degps", log.r / DEG, "%.7g"))
    cols += [("rudder_deg", log.rudder / DEG, "%.7g"), ("pitch_port", log.pitch_p, "%.7g"),
             ("pitch_stbd", log.pitch_s, "%.7g"), ("bow_thruster", log.bow, "%.7g")]
    if log.wind_speed is not None:
        cols += [("wind_speed_mps", log.wind_speed, "%.7g"),
                 ("wind_from_deg", np.mod(log.wind_from / DEG, 360.0), "%.9g")]
    meta = {"format": FORMAT_NAME, **{k: v for k, v in log.meta.items() if k != "format"}}
    head = [f"# {_meta_text(k).replace(':', '_')}: {_meta_text(v)}" for k, v in meta.items()]
    head.append(",".join(c[0] for c in cols))
    yield "\n".join(head) + "\n"
    fmt = ",".join(c[2] for c in cols)
    data = np.column_stack([c[1] for c in cols])
    data = np.where(data == 0.0, 0.0, data)            # no "-0" in the file
    gaps = not np.all(np.isfinite(data))                # a gap in a measured channel: empty cell
    step = max(1, int(rows_per_piece))
    for lo in range(0, len(data), step):
        rows = [fmt % tuple(row) for row in data[lo:lo + step].tolist()]
        if gaps:
            rows = [_NAN_CELL.sub("", ln) for ln in rows]
        yield "\n".join(rows) + "\n"


_NAN_CELL = re.compile(r"(?:(?<=,)|^)nan(?=,|$)")


def write_trial_log(log: TrialLog, path) -> None:
    Path(path).write_text(trial_log_to_csv(log), encoding="utf-8", newline="\n")


# -- reading: text, header ----------------------------------------------------------------
def _decode(data: bytes, name: str) -> str:
    if data[:2] in (b"\xff\xfe", b"\xfe\xff"):
        raise TrialLogError("the file is UTF-16 text; save it as UTF-8 CSV", row=1, name=name)
    nul = data.find(b"\x00")
    if nul >= 0:
        raise TrialLogError(f"binary data (a NUL byte at byte offset {nul}); a trial log "
                            "is UTF-8 CSV text", row=data.count(b"\n", 0, nul) + 1, name=name)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise TrialLogError(f"not UTF-8 text (byte 0x{data[e.start]:02x} at byte offset "
                            f"{e.start}); a trial log is UTF-8 CSV",
                            row=data.count(b"\n", 0, e.start) + 1, name=name) from None


def _source_text(source, name: str) -> tuple[str, str]:
    """(text, name) from a path, CSV text or bytes."""
    if isinstance(source, (bytes, bytearray, memoryview)):
        return _decode(bytes(source), name), name
    if isinstance(source, os.PathLike) or (isinstance(source, str) and source.strip()
                                           and "\n" not in source and "," not in source):
        path = Path(source)
        if name == "<upload>":
            name = str(path)
        try:
            data = path.read_bytes()
        except OSError as e:
            raise TrialLogError(f"cannot read the file ({e.strerror or e})", name=name) from None
        return _decode(data, name), name
    if isinstance(source, str):
        return (source[1:] if source.startswith("\ufeff") else source), name
    raise TypeError(f"read_trial_log needs a path, CSV text or bytes, not {type(source).__name__}")


@dataclass
class _Table:
    name: str
    meta: dict
    header_row: int              # line number of the header
    names: list                  # column names in file order
    rows: np.ndarray             # (N,) line numbers of the data rows
    data: np.ndarray             # (N, ncol) floats: finite, or NaN where ``empty``
    warnings: list
    empty: np.ndarray | None = None   # (N, ncol) bool: empty cells (allowed columns only)
    meta_rows: dict = field(default_factory=dict)   # metadata key -> its line number


def _parse_table(text: str, name: str, max_rows: int, what: str = "trial log",
                 may_be_empty: tuple = ()) -> _Table:
    """The header and the numbers.  Cells of the columns named in ``may_be_empty`` may be
    empty (NaN in ``data``, True in ``empty``); any other empty cell, an unparsable one or a
    non-finite number (``nan``, ``inf`` written out) is an error naming its line and column."""
    if "\r" in text:                      # CRLF, or old Mac CR-only line ends
        text = text.replace("\r\n", "\n").replace("\r", "\n")
    lines = text.split("\n")
    meta: dict = {}
    meta_rows: dict = {}
    h = 0                                 # index of the header line
    meta_chars = 0
    while h < len(lines):
        s = lines[h].strip()
        if s and not s.startswith("#"):
            break
        if s.startswith("#"):
            meta_chars += len(s)
            _check_meta_size(len(s), meta_chars, h + 1, name)
            body = s.lstrip("#").strip()
            if ":" in body:
                key, _, val = body.partition(":")
                if key.strip():
                    meta[key.strip()] = val.strip()
                    meta_rows[key.strip()] = h + 1
        h += 1
    if h == len(lines):
        raise TrialLogError(f"empty {what}: no header row (the first line that is not blank "
                            "and not a '#' metadata line)", row=max(1, len(lines) - (lines[-1] == "")),
                            name=name)
    header_row = h + 1
    raw = lines[h].strip()
    if raw.count(",") >= MAX_COLUMNS:
        raise TrialLogError(f"{raw.count(',') + 1} columns in the header; a trial log has at most "
                            f"{MAX_COLUMNS}", row=header_row, name=name)
    names = [c.strip().strip('"').strip() for c in raw.split(",")]
    long_name = next((c for c in names if len(c) > MAX_CELL_CHARS), None)
    if long_name is not None:
        raise TrialLogError(f"a column name of {len(long_name)} characters; a name has at most "
                            f"{MAX_CELL_CHARS}", row=header_row, name=name)
    for pos, c in enumerate(names, start=1):
        if not c:
            raise TrialLogError(f"empty column name at position {pos} of the header (a stray "
                                "or trailing comma?)", row=header_row, name=name)
        if not _NAME_RE.match(c):
            sep = next((s for s in (";", "\t", "|") if s in raw), None)
            if sep:
                hint = f" (it looks separated by {sep!r}; use commas)"
            elif _is_number(c):
                hint = " (the first row looks like data: the file needs a header row)"
            else:
                hint = " (a column name is letters, digits and '_')"
            raise TrialLogError(f"the header is not comma-separated CSV column names: {c!r}"
                                f"{hint}", row=header_row, column=c[:40] or None, name=name)
    seen = set()
    for c in names:
        if c in seen:
            raise TrialLogError("duplicate column in the header", row=header_row, column=c,
                                name=name)
        seen.add(c)

    # data rows: skip blank and '#' lines, keep their line numbers
    body = [(i + 1, ln) for i, ln in enumerate(lines[h + 1:], start=h + 1)
            if ln.strip() and not ln.lstrip().startswith("#")]
    if len(body) > max_rows:
        raise TrialLogError(f"too many rows: more than the limit of {max_rows}",
                            row=body[max_rows][0], name=name)
    rows = np.array([i for i, _ in body], dtype=np.int64)
    cells = [ln for _, ln in body]
    ncol = len(names)
    counts = np.array([ln.count(",") for ln in cells], dtype=np.int64) + 1
    bad = np.nonzero(counts != ncol)[0]
    if bad.size:
        j = int(bad[0])
        got = int(counts[j])
        col = names[got] if got < ncol else names[-1]
        more = f"(missing from column {col!r} on)" if got < ncol else f"(extra after {col!r})"
        raise TrialLogError(f"{got} cells, the header has {ncol} {more}", row=int(rows[j]),
                            column=col, name=name)
    allowed = np.array([c in may_be_empty for c in names], dtype=bool)
    empty = None
    if cells:
        flat = ",".join(cells).split(",")
        _check_cell_lengths(flat, rows, names, name)
        try:
            data = np.array(flat, dtype=float).reshape(len(cells), ncol)
        except ValueError:
            data = None
        if data is None and allowed.any():         # empty cells where they are allowed?
            data, empty = _parse_with_blanks(flat, len(cells), allowed)
        if data is None:
            data = _parse_cells(cells, rows, names, name, allowed)
    else:
        data = np.zeros((0, ncol))
    bad = ~np.isfinite(data)
    if empty is not None:
        bad &= ~empty
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise TrialLogError(f"{data[i, j]!s} is not a finite number", row=int(rows[i]),
                            column=names[j], name=name)
    return _Table(name, meta, header_row, names, rows, data, [], empty, meta_rows)


def _check_meta_size(line_chars: int, total_chars: int, row: int, name: str) -> None:
    """A '#' line above the header of ``line_chars`` characters, ``total_chars`` so far: within
    MAX_META_LINE_CHARS and MAX_META_CHARS, else an error naming the line."""
    if line_chars > MAX_META_LINE_CHARS:
        raise TrialLogError(f"a metadata line of {line_chars} characters; a '#' line above the header "
                            f"holds at most {MAX_META_LINE_CHARS}", row=row, name=name)
    if total_chars > MAX_META_CHARS:
        raise TrialLogError(f"the metadata lines up to here have {total_chars} characters; all '#' "
                            f"lines above the header together hold at most {MAX_META_CHARS}",
                            row=row, name=name)


def _check_cell_lengths(flat: list, rows: np.ndarray, names: list, name: str) -> None:
    """Every cell (``flat``: the cells row by row) within MAX_CELL_CHARS characters, else an
    error naming the first long cell's line and column (without echoing it)."""
    lengths = np.fromiter(map(len, flat), dtype=np.int64, count=len(flat))
    long_ = np.flatnonzero(lengths > MAX_CELL_CHARS)
    if long_.size:
        i, j = divmod(int(long_[0]), len(names))
        raise TrialLogError(f"a cell of {int(lengths[long_[0]])} characters; a cell holds at most "
                            f"{MAX_CELL_CHARS} (one number)", row=int(rows[i]), column=names[j], name=name)


def _parse_with_blanks(flat: list, n: int, allowed: np.ndarray):
    """(data, empty) of cells some of which are blank, or (None, None) when a blank cell is in a
    column that may not be empty or a cell is not a number.  Strips in Python (no fixed-width
    string array: its size would be the longest cell times the number of cells)."""
    txt = [c.strip() for c in flat]
    blank = np.fromiter((not c for c in txt), dtype=bool, count=len(txt)).reshape(n, len(allowed))
    if np.any(blank & ~allowed[None, :]):
        return None, None
    try:
        data = np.array([c or "nan" for c in txt], dtype=float).reshape(blank.shape)
    except ValueError:
        return None, None
    return data, (blank if blank.any() else None)


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def _parse_cells(cells, rows, names, name, allowed) -> np.ndarray:
    """The slow path: parse cell by cell and raise on the first bad cell in file order."""
    out = np.empty((len(cells), len(names)))
    for i, (line, row) in enumerate(zip(cells, rows)):
        for j, (c, col) in enumerate(zip(line.split(","), names)):
            try:
                v = float(c)
            except ValueError:
                shown = c.strip()[:30]
                if not shown and allowed[j]:
                    out[i, j] = math.nan
                    continue
                if not shown:
                    ok = [m for m in MEASURED_COLUMNS if m in names]
                    msg = ("empty cell (only measured channels may be empty"
                           + (f": {', '.join(ok)}" if ok else "")
                           + "; time, controls and wind need a value in every row)")
                else:
                    msg = f"{shown!r} is not a number"
                raise TrialLogError(msg, row=int(row), column=col, name=name) from None
            if not math.isfinite(v):       # a NaN before the unparsable cell comes first
                raise TrialLogError(f"{v!s} is not a finite number", row=int(row), column=col,
                                    name=name)
            out[i, j] = v
    return out


def _check_range(tab: _Table, col: str, lo: float, hi: float, what: str):
    j = tab.names.index(col)
    a = tab.data[:, j]
    bad = np.nonzero((a < lo) | (a > hi))[0]
    if bad.size:
        i = int(bad[0])
        raise TrialLogError(f"{a[i]:g} is outside {what}", row=int(tab.rows[i]), column=col,
                            name=tab.name)


def _check_time(tab: _Table):
    t = tab.data[:, tab.names.index("time_s")]
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if bad.size:
        i = int(bad[0]) + 1
        raise TrialLogError(f"time {t[i]:g} s is not after the previous row's {t[i - 1]:g} s "
                            "(time_s must be strictly increasing)", row=int(tab.rows[i]),
                            column="time_s", name=tab.name)


def _check_time_limits(tab: _Table):
    """time_s within +-TIME_LIMIT_S, strictly increasing, steps of at least MIN_TIME_STEP_S and
    a span of at most MAX_DURATION_S."""
    _check_range(tab, "time_s", -TIME_LIMIT_S, TIME_LIMIT_S, f"+-{TIME_LIMIT_S:g} s")
    _check_time(tab)
    t = tab.data[:, tab.names.index("time_s")]
    dt = np.diff(t)
    short = np.nonzero(dt < MIN_TIME_STEP_S)[0]
    if short.size:
        i = int(short[0]) + 1
        raise TrialLogError(f"time step {dt[i - 1]:g} s from the previous row is below the minimum of "
                            f"{MIN_TIME_STEP_S:g} s (no trial log is faster than "
                            f"{1 / MIN_TIME_STEP_S:g} Hz)", row=int(tab.rows[i]), column="time_s",
                            name=tab.name)
    late = np.nonzero(t - t[0] > MAX_DURATION_S)[0]
    if late.size:
        i = int(late[0])
        raise TrialLogError(f"the log spans {t[i] - t[0]:g} s from line {int(tab.rows[0])} to here; a trial "
                            f"log covers at most {MAX_DURATION_S:g} s ({MAX_DURATION_S / 3600:g} h)",
                            row=int(tab.rows[i]), column="time_s", name=tab.name)


def _check_physical(tab: _Table):
    """Speeds, yaw rate, positions, wind within what no LCAC trial can exceed."""
    limits = (("u_mps", SPEED_LIMIT_MPS, "m/s"), ("v_mps", SPEED_LIMIT_MPS, "m/s"),
              ("r_degps", YAW_RATE_LIMIT_DEGPS, "deg/s"), ("x_m", POSITION_LIMIT_M, "m"),
              ("y_m", POSITION_LIMIT_M, "m"))
    for col, lim, unit in limits:
        if col in tab.names:
            _check_range(tab, col, -lim, lim, f"the physical limit of +-{lim:g} {unit}")
    if "wind_speed_mps" in tab.names:
        _check_range(tab, "wind_speed_mps", 0.0, WIND_SPEED_LIMIT_MPS,
                     f"[0, {WIND_SPEED_LIMIT_MPS:g}] m/s")
    if "wind_from_deg" in tab.names:
        lo, hi = WIND_FROM_RANGE_DEG
        _check_range(tab, "wind_from_deg", lo, hi, f"the direction range [{lo:g}, {hi:g}] deg")


def _check_controls(tab: _Table):
    lim, tol = RUDDER_LIMIT_DEG, UNIT_TOLERANCE
    _check_range(tab, "rudder_deg", -lim, lim, f"the rudder limit of +-{lim:g} deg")
    for c in ("pitch_port", "pitch_stbd", "bow_thruster"):
        if c in tab.names:
            _check_range(tab, c, -1 - tol, 1 + tol, "[-1, 1]")


def _col(tab: _Table, c: str) -> np.ndarray:
    return tab.data[:, tab.names.index(c)]


def _require_rows(tab: _Table, n_min: int, what: str):
    n = len(tab.rows)
    if n == 0:
        raise TrialLogError(f"header only: the {what} has no data rows",
                            row=tab.header_row + 1, name=tab.name)
    if n < n_min:
        raise TrialLogError(f"only {n} data row; a {what} needs at least {n_min}",
                            row=int(tab.rows[-1]), name=tab.name)


OFFSET_KEYS = {"gnss_offset_m": "positions", "velocity_offset_m": "velocities"}


def _offset(tab: _Table, meta: dict, key: str):
    """(forward, starboard) [m] of the metadata line ``key: FORWARD, STARBOARD``, or None."""
    from .sensors import MAX_OFFSET_M

    if key not in meta:
        return None
    parts = [p.strip() for p in str(meta[key]).replace(";", ",").split(",")]
    try:
        fwd, stbd = (float(p) for p in parts)
    except ValueError:
        raise TrialLogError(f"metadata {key!r}: expected 'FORWARD, STARBOARD' in metres from the CG "
                            f"(e.g. '8.5, -1.2'), got {meta[key]!r}", row=tab.meta_rows.get(key),
                            name=tab.name) from None
    if not (math.isfinite(fwd) and math.isfinite(stbd)) or max(abs(fwd), abs(stbd)) > MAX_OFFSET_M:
        raise TrialLogError(f"metadata {key!r}: {meta[key]!r} is not within +-{MAX_OFFSET_M:g} m of the CG "
                            "(metres, body axes: forward, starboard)", row=tab.meta_rows.get(key), name=tab.name)
    return fwd, stbd


def _to_cg(tab: _Table, meta: dict, warnings: list, t, x, y, psi, u, v, r):
    """Positions and velocities moved from their sensors to the CG where the metadata give the
    sensors' places (``gnss_offset_m``, ``velocity_offset_m``: forward, starboard [m]);
    sim.sensors has the kinematics.  The key is replaced by a ``*_reference`` line saying what
    was done, so a written log is read back unchanged."""
    from .sensors import cg_position, cg_velocity

    def filled(a):
        return fill_gaps(t, a)

    for key, what in OFFSET_KEYS.items():
        off = _offset(tab, meta, key)
        if off is None:
            continue
        have = x if what == "positions" else u
        if have is None:
            warnings.append(f"{tab.name}: metadata {key!r} given but the log has no {what}; ignored")
            continue
        fwd, stbd = off
        if what == "positions":
            x, y = cg_position(x, y, filled(psi), fwd, stbd)
            ref = "position_reference"
            src = "a GNSS antenna"
        else:
            rate = filled(r) if r is not None else np.gradient(filled(psi), t)
            u, v = cg_velocity(u, v, rate, fwd, stbd)
            ref = "velocity_reference"
            src = "a speed sensor" + ("" if r is not None else " (yaw rate from the heading's slope)")
        del meta[key]
        meta[ref] = f"CG, moved from {src} at {fwd:g} m forward, {stbd:g} m to starboard ({key})"
    return x, y, u, v


def _check_gaps(tab: _Table, use_geo: bool) -> list:
    """Empty cells of the measured columns: the two of a pair empty together, every column
    with at least MIN_CHANNEL_SAMPLES values.  Returns one note per column with gaps."""
    empty = tab.empty
    for a, b in PAIRS:
        if a in tab.names and b in tab.names:
            ea, eb = empty[:, tab.names.index(a)], empty[:, tab.names.index(b)]
            odd = np.nonzero(ea != eb)[0]
            if odd.size:
                i = int(odd[0])
                full, gap = (b, a) if ea[i] else (a, b)
                raise TrialLogError(f"empty cell, but {full!r} has a value in this row: {a!r} "
                                    f"and {b!r} are sampled together (both empty or both given)",
                                    row=int(tab.rows[i]), column=gap, name=tab.name)
    notes = []
    n = len(tab.rows)
    t = tab.data[:, tab.names.index("time_s")] if "time_s" in tab.names else None
    second = {b for _, b in PAIRS}
    for c in MEASURED_COLUMNS:
        if c not in tab.names or (c in ("lat_deg", "lon_deg") and not use_geo):
            continue
        ok = ~empty[:, tab.names.index(c)]
        k = int(np.count_nonzero(ok))
        if k < MIN_CHANNEL_SAMPLES:
            raise TrialLogError(f"only {k} of {n} rows have a value; a measured column needs at "
                                f"least {MIN_CHANNEL_SAMPLES} (leave the column out if it was not "
                                "measured)", row=tab.header_row, column=c, name=tab.name)
        if k < n and c not in second:
            label = next((f"{a!r} and {b!r}" for a, b in PAIRS if a == c), f"{c!r}")
            rate = ""
            if t is not None:
                span = float(t[ok][-1] - t[ok][0])
                if span > 0:
                    rate = f" (about {(k - 1) / span:.3g} Hz)"
            notes.append(f"{tab.name}: {label} have a value in {k} of {n} rows{rate}; the empty "
                         "cells are times they were not measured")
    return notes


# -- reading: the trial log ---------------------------------------------------------------
def read_trial_log(source, name: str = "<upload>", max_rows: int = DEFAULT_MAX_ROWS) -> TrialLog:
    """Read a trial log from a path (str or PathLike), CSV text (a str with a newline or a
    comma) or bytes.  Raises ``TrialLogError`` naming the line and column of the first
    problem; unknown columns are ignored with a message in ``.warnings``."""
    text, name = _source_text(source, name)
    tab = _parse_table(text, name, max_rows, may_be_empty=MEASURED_COLUMNS)
    have = set(tab.names)
    hr = tab.header_row

    def missing(c, why=""):
        raise TrialLogError(f"required column missing{why}; the header has "
                            f"{', '.join(tab.names)}", row=hr, column=c, name=name)

    for c in ALWAYS_REQUIRED:
        if c not in have:
            missing(c)
    for a, b in (("x_m", "y_m"), ("y_m", "x_m"), ("u_mps", "v_mps"), ("v_mps", "u_mps"),
                 ("lat_deg", "lon_deg"), ("lon_deg", "lat_deg"),
                 ("wind_speed_mps", "wind_from_deg"), ("wind_from_deg", "wind_speed_mps")):
        if a in have and b not in have:
            missing(b, f" (it goes with {a!r})")
    if not ({"u_mps", "x_m", "lat_deg"} & have):
        missing("u_mps", " (a log needs u_mps and v_mps, or x_m and y_m, or lat_deg and "
                "lon_deg)")
    warnings = [f"{name}: column {c!r} is not part of the trial-log format; ignored"
                for c in tab.names if c not in KNOWN_COLUMNS]
    use_geo = "lat_deg" in have and "x_m" not in have
    if "lat_deg" in have and not use_geo:
        warnings.append(f"{name}: both x_m/y_m and lat_deg/lon_deg given; lat/lon ignored")

    _require_rows(tab, 2, "trial log")
    if tab.empty is not None:
        warnings += _check_gaps(tab, use_geo)
    _check_time_limits(tab)
    _check_range(tab, "heading_deg", *HEADING_RANGE_DEG,
                 f"the heading range [{HEADING_RANGE_DEG[0]:g}, {HEADING_RANGE_DEG[1]:g}] deg")
    _check_controls(tab)
    _check_physical(tab)
    meta = dict(tab.meta)
    if use_geo:
        _check_range(tab, "lat_deg", -90.0, 90.0, "[-90, 90] deg")
        _check_range(tab, "lon_deg", -180.0, 360.0, "[-180, 360] deg")
        lat, lon = _col(tab, "lat_deg"), _col(tab, "lon_deg")
        i0 = int(np.argmax(np.isfinite(lat)))           # the first fix (rows may be empty)
        x, y = latlon_to_local(lat, lon, lat[i0], lon[i0])
        meta.setdefault("origin_lat_deg", f"{lat[i0]:.9g}")
        meta.setdefault("origin_lon_deg", f"{lon[i0]:.9g}")
        meta.setdefault("position_from", "lat_deg/lon_deg, equirectangular plane at the first fix")
        extent = float(np.nanmax(np.hypot(x, y)))
        if extent > GEO_EXTENT_WARN_M:
            warnings.append(f"{name}: the track reaches {extent / 1000:.0f} km from the first "
                            "fix; the equirectangular plane loses accuracy beyond about "
                            f"{GEO_EXTENT_WARN_M / 1000:.0f} km")
    elif "x_m" in have:
        x, y = _col(tab, "x_m"), _col(tab, "y_m")
    else:
        x = y = None

    heading = _col(tab, "heading_deg")
    hok = np.nonzero(np.isfinite(heading))[0]         # rows with a heading sample
    jump = np.abs(np.mod(np.diff(heading[hok]) + 180.0, 360.0) - 180.0)
    if jump.size and jump.max() > HEADING_JUMP_WARN_DEG:
        i = int(np.argmax(jump)) + 1
        warnings.append(f"{name}: line {int(tab.rows[hok[i]])}: the heading changes by "
                        f"{jump[i - 1]:.0f} deg from the previous sample; the reader unwraps it "
                        "assuming less than 180 deg between samples (log faster?)")
    psi = np.full(len(heading), math.nan)
    psi[hok] = np.unwrap(heading[hok] * DEG)

    def opt(c, scale=1.0):
        return _col(tab, c) * scale if c in have else None

    u, v, r = opt("u_mps"), opt("v_mps"), opt("r_degps", DEG)
    x, y, u, v = _to_cg(tab, meta, warnings, _col(tab, "time_s"), x, y, psi, u, v, r)
    wf = opt("wind_from_deg", DEG)
    return TrialLog(
        t=_col(tab, "time_s").copy(), x=None if x is None else np.array(x),
        y=None if y is None else np.array(y),
        psi=psi, u=u, v=v,
        r=r, rudder=_col(tab, "rudder_deg") * DEG,
        pitch_p=np.clip(_col(tab, "pitch_port"), -1, 1),
        pitch_s=np.clip(_col(tab, "pitch_stbd"), -1, 1),
        bow=np.clip(_col(tab, "bow_thruster"), -1, 1) if "bow_thruster" in have else None,
        wind_speed=opt("wind_speed_mps"), wind_from=None if wf is None else np.mod(wf, 2 * math.pi),
        meta=meta, warnings=warnings)


def latlon_to_local(lat_deg, lon_deg, lat0_deg: float | None = None,
                    lon0_deg: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Equirectangular local tangent plane at (lat0, lon0) (default: the first fix):
    x = R dlat [m north], y = R cos(lat0) dlon [m east], R = 6371008.8 m, dlon wrapped
    to (-180, 180].  Good to about 1e-3 relative within 10 km of the origin."""
    lat = np.asarray(lat_deg, dtype=float)
    lon = np.asarray(lon_deg, dtype=float)
    lat0 = float(lat[0]) if lat0_deg is None else float(lat0_deg)
    lon0 = float(lon[0]) if lon0_deg is None else float(lon0_deg)
    dlon = np.mod(lon - lon0 + 180.0, 360.0) - 180.0
    x = EARTH_RADIUS_M * (lat - lat0) * DEG
    y = EARTH_RADIUS_M * math.cos(lat0 * DEG) * dlon * DEG
    return x, y


# -- reading: a command schedule ----------------------------------------------------------
def read_schedule(source, name: str = "<schedule>", max_rows: int = DEFAULT_MAX_ROWS):
    """A command schedule (time_s, rudder_deg, pitch_port, pitch_stbd, optional
    bow_thruster; held between rows) as a ``sim.manoeuvres.Schedule`` in SI, and its
    metadata and warnings: returns (schedule, meta, warnings)."""
    from .manoeuvres import Schedule

    text, name = _source_text(source, name)
    tab = _parse_table(text, name, max_rows, what="schedule")
    for c in SCHEDULE_REQUIRED:
        if c not in tab.names:
            raise TrialLogError(f"required column missing; a schedule has "
                                f"{', '.join(SCHEDULE_COLUMNS[:-1])} and optional bow_thruster",
                                row=tab.header_row, column=c, name=name)
    warnings = [f"{name}: column {c!r} is not a schedule column; ignored"
                for c in tab.names if c not in SCHEDULE_COLUMNS]
    _require_rows(tab, 1, "schedule")
    _check_time(tab)
    _check_range(tab, "time_s", 0.0, math.inf, "[0, inf) s")
    _check_controls(tab)
    bow = np.clip(_col(tab, "bow_thruster"), -1, 1) if "bow_thruster" in tab.names \
        else np.zeros(len(tab.rows))
    cmd = np.column_stack([_col(tab, "rudder_deg") * DEG, np.clip(_col(tab, "pitch_port"), -1, 1),
                           np.clip(_col(tab, "pitch_stbd"), -1, 1), bow])
    return Schedule.from_arrays(_col(tab, "time_s"), cmd), tab.meta, warnings
