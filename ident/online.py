"""Online identification: the augmented EKF on a live telemetry stream, one sample at a time.

``OnlineIdentifier(base_model, options, columns)`` takes samples as trial-log columns
(docs/trial-log-format.md: time_s, x_m, y_m, heading_deg, u_mps, v_mps, r_degps, rudder_deg,
pitch_port, pitch_stbd, bow_thruster, wind_speed_mps, wind_from_deg; degrees at this edge, SI
inside) and runs the same filter as batch identification (ident.ekf.TrialFilter, its compiled
kernel where numba is installed): ``add(sample)`` after ``parse_sample``; ``estimate()`` gives
the coefficients so far with their std and status (the batch report's words: "identified",
"combination", "not identified") and each channel's innovation level.

The first samples (HEAD_SAMPLES, or fewer at the end) are held until the filter starts: its
initial dynamic state comes from them as in batch (ident.data.initial_dynamic_state), then they
are stepped through.  ``parse_sample`` checks one sample and raises SampleError naming the field.
Pure: no I/O (app.identification.telemetry runs it in a worker process).
"""
from __future__ import annotations

import math

import numpy as np

from sim.units import DEG

from .data import CHANNELS, TrialData, initial_dynamic_state
from .ekf import AugmentedEKF
from .options import StreamOptions

HEAD_SAMPLES = 6                 # the batch initial state looks at the first 6 samples
STATUS_RATIO = 0.3               # posterior/prior std at most this: informed (ident.identifiability's r_max)

# trial-log column -> (channel or input, scale to SI, lower, upper bound in the column's unit)
MEASURED = {"x_m": ("x", 1.0, -2e7, 2e7), "y_m": ("y", 1.0, -2e7, 2e7),
            "heading_deg": ("psi", DEG, -360.0, 720.0), "u_mps": ("u", 1.0, -60.0, 60.0),
            "v_mps": ("v", 1.0, -60.0, 60.0), "r_degps": ("r", DEG, -120.0, 120.0)}
INPUTS = {"rudder_deg": (0, DEG, -45.0, 45.0), "pitch_port": (1, 1.0, -1.0, 1.0), "pitch_stbd": (2, 1.0, -1.0, 1.0),
          "bow_thruster": (3, 1.0, -1.0, 1.0)}
WIND = {"wind_speed_mps": (0, 1.0, 0.0, 100.0), "wind_from_deg": (1, DEG, -360.0, 720.0)}
COLUMNS = ("time_s", *MEASURED, *INPUTS, *WIND)
REQUIRED = ("time_s", "heading_deg", "rudder_deg", "pitch_port", "pitch_stbd")
PAIRS = (("x_m", "y_m"), ("u_mps", "v_mps"), ("wind_speed_mps", "wind_from_deg"))


class SampleError(ValueError):
    """A sample refused: ``field`` names the column (or None), the message says what."""

    def __init__(self, message: str, field: str | None = None):
        super().__init__(message)
        self.field = field


def check_columns(columns) -> tuple:
    """The stream's columns (trial-log names) in the format's order; SampleError for an unknown
    or missing one."""
    if not isinstance(columns, (list, tuple)) or not all(isinstance(c, str) for c in columns):
        raise SampleError("columns must be a list of trial-log column names (strings)", "columns")
    cols = list(columns)
    unknown = [c for c in cols if c not in COLUMNS]
    if unknown:
        raise SampleError(f"unknown column(s) {unknown[:5]}; the trial-log columns are {list(COLUMNS)}", unknown[0])
    missing = [c for c in REQUIRED if c not in cols]
    if missing:
        raise SampleError(f"missing column(s) {missing}: a stream needs {list(REQUIRED)} and u_mps/v_mps or x_m/y_m",
                          missing[0])
    if not ("u_mps" in cols or "x_m" in cols):
        raise SampleError("a stream needs u_mps with v_mps, or x_m with y_m", "u_mps")
    for a, b in PAIRS:
        if (a in cols) != (b in cols):
            raise SampleError(f"columns {a!r} and {b!r} go together", a if a not in cols else b)
    return tuple(c for c in COLUMNS if c in cols)


def parse_sample(d: dict, columns: tuple, last_t: float | None) -> dict:
    """One sample (a dict of trial-log columns; a measured channel may be null or absent: not
    measured at that time) checked against the columns: a finite number within the format's
    range in every required cell, pairs together, time after ``last_t``.  Returns the row
    {column: float or None}; SampleError naming the field otherwise."""
    if not isinstance(d, dict):
        raise SampleError("a sample must be a JSON object of trial-log columns")
    extra = [k for k in d if k not in columns and k != "type"]
    if extra:
        raise SampleError(f"field(s) {[str(k)[:40] for k in extra[:5]]} are not columns of this stream "
                          f"({list(columns)})", str(extra[0])[:40])
    row = {}
    for c in columns:
        v = d.get(c)
        measured = c in MEASURED
        if v is None:
            if not measured:
                raise SampleError(f"{c} is missing (time, controls and wind need a value in every sample)", c)
            row[c] = None
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise SampleError(f"{c} must be a number, got {type(v).__name__}", c)
        try:
            v = float(v)
        except OverflowError:                   # an integer beyond a float's range (10**400)
            raise SampleError(f"{c} is not a finite number (too large)", c) from None
        if not math.isfinite(v):
            raise SampleError(f"{c} is not a finite number", c)
        lo, hi = (MEASURED.get(c) or INPUTS.get(c) or WIND.get(c) or (None, None, -1e12, 1e12))[2:]
        if not lo <= v <= hi:
            raise SampleError(f"{c}={v:g} is outside [{lo:g}, {hi:g}]", c)
        row[c] = v
    for a, b in PAIRS:
        if a in columns and (row[a] is None) != (row[b] is None):
            raise SampleError(f"{a} and {b} must be measured together", a)
    if not any(row[c] is not None for c in columns if c in MEASURED):
        pass                                     # a pure prediction: allowed
    t = row["time_s"]
    if last_t is not None and not t > last_t:
        raise SampleError(f"time_s={t:g} is not after the previous sample's {last_t:g} "
                          "(out of order or a duplicate time)", "time_s")
    return row


class OnlineIdentifier:
    """The filter on a stream: base model, StreamOptions (free coefficients, prior, filter
    settings), the stream's columns."""

    def __init__(self, base_model, options=None, columns=COLUMNS, name: str = "stream"):
        self.opts = StreamOptions.from_any(options)
        self.columns = check_columns(columns)
        self.model = base_model
        names = list(base_model.coefficient_names)
        theta_b = np.asarray(base_model.theta, dtype=float)
        # free: the given ones; else every coefficient with a prior (a guess of 0 needs its prior_std)
        free_names = (list(self.opts.free) if self.opts.free else
                      [n for n, v in zip(names, theta_b) if v != 0.0 or n in self.opts.prior_std])
        unknown = [n for n in free_names if n not in names]
        if unknown:
            raise ValueError(f"free coefficient(s) {unknown} are not in the base model's structure")
        self.names = names
        self.free_names = free_names
        self.free = [names.index(n) for n in free_names]
        theta0 = np.asarray(base_model.theta, dtype=float)
        scale = np.array([self.opts.prior_std.get(n, self.opts.prior_fraction * abs(theta0[i]))
                          for n, i in zip(free_names, self.free)])
        zero = [n for n, s in zip(free_names, scale) if not s > 0]
        if zero:
            raise ValueError(f"coefficient(s) {zero} have an initial guess 0: give their prior_std")
        self.prior_std = scale
        self.ekf = AugmentedEKF(base_model, self.free, theta0, scale, self.opts.filter_settings())
        self.ekf.warm()
        self.channels = tuple(ch for ch in CHANNELS
                              if any(MEASURED[c][0] == ch for c in self.columns if c in MEASURED))
        self.name = name
        self.tf = None
        self._head: list = []
        self._psi_last = None
        self.samples = 0
        self.t = None
        self.error: str | None = None

    # -- samples --------------------------------------------------------------------------
    def _si(self, row: dict):
        """(t, y (channels, SI, heading unwrapped against the previous one), c, w)."""
        y = np.full(len(self.channels), np.nan)
        for c in self.columns:
            if c in MEASURED and row[c] is not None:
                ch, k = MEASURED[c][0], MEASURED[c][1]
                y[self.channels.index(ch)] = row[c] * k
        if "psi" in self.channels:
            j = self.channels.index("psi")
            if math.isfinite(y[j]):
                if self._psi_last is not None:
                    y[j] = self._psi_last + math.remainder(y[j] - self._psi_last, 2 * math.pi)
                self._psi_last = y[j]
        c = [0.0, 0.0, 0.0, 0.0]
        for col, (i, k, _, _) in INPUTS.items():
            if col in self.columns:
                c[i] = row[col] * k
        w = [0.0, 0.0]
        for col, (i, k, _, _) in WIND.items():
            if col in self.columns:
                w[i] = row[col] * k
        return row["time_s"], y, c, w

    def add(self, row: dict) -> None:
        """One sample (a row from ``parse_sample``) into the filter."""
        if self.error is not None:
            return
        s = self._si(row)
        self.samples += 1
        self.t = s[0]
        if self.tf is None:
            self._head.append(s)
            if len(self._head) >= HEAD_SAMPLES:
                self._start()
            return
        self._step(s)

    def _start(self) -> None:
        head = self._head
        tr = TrialData(name=self.name, t=np.array([s[0] for s in head]), channels=self.channels,
                       meas=np.array([s[1] for s in head]).reshape(len(head), len(self.channels)),
                       controls=np.array([s[2] for s in head]), wind=np.array([s[3] for s in head]))
        st = self.ekf.settings
        delay = (st.control_delay_s or 0.0) if st.hold == "linear" else 0.0   # no simulator meta on a stream
        dt = float(np.median(np.diff(tr.t))) if len(head) > 1 else 0.1
        self.tf = self.ekf.trial_filter(self.name, self.channels, delay=delay, dfr=delay / max(dt, 1e-9))
        t, y, c, w = head[0]
        try:
            self.tf.start(t, y, c, w, initial_dynamic_state(tr, self.tf.nd))
        except ValueError as e:
            self.error = str(e)
            return
        for s in head[1:]:
            self._step(s)
        self._head = []

    def _step(self, s) -> None:
        try:
            self.tf.step(*s)
        except ValueError as e:                  # IdentificationError: diverged (which time, why)
            self.error = str(e)

    def finish(self) -> None:
        """End of the stream: a short one (fewer than HEAD_SAMPLES samples) starts now."""
        if self.tf is None and self._head and self.error is None:
            self._start()

    # -- the estimate ---------------------------------------------------------------------
    def estimate(self) -> dict:
        """{"t_s", "samples", "coefficients": {name: {value, std, status}}, "innovation":
        {channel: level}, "theta": all coefficients, "cov": covariance of the free ones (SI),
        "free", "error"}."""
        tf = self.tf
        if tf is None or tf.k < 0:
            theta = np.asarray(self.model.theta, dtype=float)
            Pzz = np.eye(len(self.free))
            levels = {}
        else:
            theta, Pzz, levels = tf.theta, tf.Pzz, tf.levels()
        std = self.prior_std * np.sqrt(np.clip(np.diag(Pzz), 0.0, None))
        ratio = np.sqrt(np.clip(np.diag(Pzz), 0.0, None))              # posterior / prior std
        try:
            cond = 1.0 / np.sqrt(np.clip(np.diag(np.linalg.inv(Pzz)), 1e-300, None))   # with the others known
        except np.linalg.LinAlgError:
            cond = ratio
        coeffs = {}
        for k, (n, i) in enumerate(zip(self.free_names, self.free)):
            status = ("identified" if ratio[k] <= STATUS_RATIO
                      else "combination" if cond[k] <= STATUS_RATIO else "not identified")
            coeffs[n] = {"value": float(theta[i]), "std": float(std[k]), "status": status,
                         "prior_std": float(self.prior_std[k])}
        cov = Pzz * np.outer(self.prior_std, self.prior_std)
        return {"t_s": self.t, "samples": self.samples, "coefficients": coeffs,
                "innovation": {c: round(v, 4) for c, v in levels.items()}, "theta": theta.tolist(),
                "free": list(self.free_names), "cov": cov.tolist(), "error": self.error}
