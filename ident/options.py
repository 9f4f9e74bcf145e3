"""The options of identification: one typed definition of each (pydantic models).

``FilterSettings``   the augmented EKF's options (ident.ekf: noise, process noise, propagation,
                     divergence, kernel); the filter takes it as it is.
``PriorOptions``     which coefficients are free and their prior.
``IdentifyOptions``  ``ident.identify``'s options: the two above and the estimators' own
                     (passes, staging, noise estimation, outliers, least squares, output error,
                     analysis).  ``acv-ident fit --options``, the service's identification jobs
                     (app.identification.jobs.JobOptions adds base_model_id), its telemetry
                     streams (``StreamOptions``) and the result and report (``to_dict``) use it.
``StreamOptions``    a live stream's (ident.online): the filter's options and the prior.

Every field is declared once, with its type, bounds and default.  Unknown fields are refused;
numbers are strict (no booleans or strings as numbers) and finite, within generous bounds (they
refuse only the absurd, such as a 401-digit integer); coefficient names must be those of a
structure of sim.mmg (``identify`` then checks them against the base model's).  SI units.

This module imports only sim (and pydantic): ident.ekf, ident.api and the service import it, not
the other way round.
"""
from __future__ import annotations

from typing import Annotated, Literal

from pydantic import (AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field, StrictBool, ValidationError,
                      WithJsonSchema, field_validator)

from sim.mmg import STRUCTURES
from sim.units import DEG

from .data import CHANNELS
from .errors import IdentificationError

# Measurement noise standard deviations (SI) per channel: the defaults of sim.noise.NoiseModel.
try:
    from sim.noise import NoiseModel as _NM

    _s = _NM().sigmas()          # (x, y, psi, u, v, r)
    DEFAULT_MEAS_STD = {"x": _s[0], "y": _s[1], "psi": _s[2], "u": _s[3], "v": _s[4], "r": _s[5]}
except ImportError:             # pragma: no cover - sim.noise is part of sim
    DEFAULT_MEAS_STD = {"x": 0.5, "y": 0.5, "psi": 0.2 * DEG, "u": 0.05, "v": 0.05, "r": 0.1 * DEG}

# Process noise (continuous, std per sqrt(s)) on the dynamic states: small, it stands for the
# model's own discretisation error and keeps P well conditioned on noise-free data.  It also sets
# how long the filter remembers: a random walk of q^2 t reaches the variance of the mean of the
# measurements over t after t ~ sqrt(R / (rate q^2)), about 50 s for u and v at these values
# (16 s at the 10x larger values before issue 14) -- a shorter memory discards the information
# of the long trials (a 240 s identification input: the EKF's reported std 1.6x the Cramer-Rao
# bound at the old values, 1.0x at these; python -m bench.ekf_efficiency).
DEFAULT_STATE_Q = {"u": 1e-4, "v": 1e-4, "r": 1e-6, "psi": 1e-7, "x": 1e-4, "y": 1e-4}
HOLDS = ("linear", "zoh", "staircase")
KERNELS = ("auto", "numba", "numpy")
CALIBRATION_NAMES = ("gnss_offset", "heading_bias")    # ident.output_error.CALIBRATIONS' keys


def _num(lo=None, hi=None, *, gt=None, lt=None):
    """A strict, finite float (an int is accepted; a bool or a string is not) within bounds."""
    return Annotated[float, Field(strict=True, allow_inf_nan=False, ge=lo, le=hi, gt=gt, lt=lt)]


def _integral(v):
    """JSON Schema's integer includes 3.0: take an integral float as that int (a bool, a string or
    3.5 still fail the strict int check)."""
    return int(v) if isinstance(v, float) and v.is_integer() and abs(v) < 2 ** 63 else v


def _int(lo, hi):
    """A strict int within bounds (3 and 3.0 are accepted; True, "3" and 3.5 are not)."""
    return Annotated[int, Field(strict=True, ge=lo, le=hi), BeforeValidator(_integral)]


COEFFICIENT_NAMES = tuple(sorted({t.name for terms in STRUCTURES.values() for t in terms}))


def _known_coefficient(name: str) -> str:
    if name not in COEFFICIENT_NAMES:
        raise ValueError(f"unknown coefficient {name[:40]!r}: the coefficients of sim.mmg's structures are "
                         f"{', '.join(COEFFICIENT_NAMES)}")
    return name


CoefficientName = Annotated[str, Field(strict=True, max_length=40), AfterValidator(_known_coefficient),
                            WithJsonSchema({"type": "string", "enum": list(COEFFICIENT_NAMES)})]
"""Any coefficient name of a structure of sim.mmg (identify checks it against the base model's)."""
Channel = Literal[CHANNELS]
Calibration = Literal[CALIBRATION_NAMES]
MAX_COEFFICIENTS = 200
PositiveStd = _num(gt=0.0, hi=1e12)
NoiseStd = _num(0.0, 1e6)


class _Options(BaseModel):
    model_config = ConfigDict(extra="forbid")

    @classmethod
    def from_any(cls, options):
        """The options from None, an instance (of this class or another options class: the
        fields this one has) or a dict (IdentificationError naming each bad option)."""
        if options is None:
            return cls()
        if isinstance(options, _Options):
            if type(options) is cls:
                return options
            return cls.from_any(options.model_dump(include=set(cls.model_fields), exclude_unset=True))
        if not isinstance(options, dict):
            raise IdentificationError(f"options must be a dict, got {type(options).__name__}")
        try:
            return cls.model_validate(options)
        except ValidationError as e:
            raise IdentificationError(options_error_text(e, known=cls.model_fields)) from None

    def to_dict(self) -> dict:
        return self.model_dump()


class FilterSettings(_Options):
    """Tuning of the augmented EKF (ident.ekf), SI.

    meas_std: measurement noise std per channel (u, v [m/s], r [rad/s], psi [rad], x, y [m]),
        R = diag; channels left out take sim.noise.NoiseModel's defaults (DEFAULT_MEAS_STD;
        with identify's noise "estimate", the estimate).
    state_q: continuous process noise std per dynamic state (per sqrt s); left out: DEFAULT_STATE_Q.
    theta_q: random walk of the scaled coefficients z (per sqrt s; 0: constant, seed eq. 18).
    max_substep: longest RK4 / linearisation sub-step [s] (0.1).
    hold: "linear" (controls and wind interpolated between samples, default), "zoh", or
        "staircase" (the simulator's own step from the log's meta "dt", controls held over each
        at the rate-limited actuator's position rebuilt from the samples, ident.ekf._rate_limited:
        exactly the simulator's discretisation, for noise-free consistency studies; about 5x slower).
    control_delay_s: delay of the interpolated controls [s]; None (default): half the simulator
        step when a log's meta has "dt" (simulated logs), else 0 (ident.ekf.trial_delay).
    covariance: "block" (default) or "dense" covariance prediction.
    kernel: "auto" (default: the compiled step of ident.ekf_kernel where numba is installed,
        else numpy), "numba" or "numpy" -- the same equations (block-wise covariance; "dense"
        always runs numpy; tests: agreement to 1e-10).
    nis_factor, nis_steps: divergence when the NIS exceeds nis_factor times its 99.9 % chi-square
        quantile for nis_steps updates in a row (1000, 50).
    check_every: samples between Cholesky checks of P (100; and at the end of every trial).
    """

    model_config = ConfigDict(extra="forbid", title="FilterSettings")

    meas_std: dict[Channel, NoiseStd] = Field(default_factory=dict)
    state_q: dict[Channel, NoiseStd] = Field(default_factory=dict)
    theta_q: _num(0.0, 1e3) = 0.0
    max_substep: _num(gt=0.0, hi=10.0) = 0.1
    hold: Literal[HOLDS] = "linear"
    control_delay_s: _num(0.0, lt=10.0) | None = None
    covariance: Literal["block", "dense"] = "block"
    kernel: Literal[KERNELS] = "auto"
    nis_factor: _num(gt=0.0, hi=1e12) = 1000.0
    nis_steps: _int(1, 10 ** 7) = 50
    check_every: _int(1, 10 ** 7) = 100

    @property
    def noise_std(self) -> dict:
        """meas_std completed with the defaults: the std of every channel."""
        return {**DEFAULT_MEAS_STD, **self.meas_std}

    @property
    def process_std(self) -> dict:
        """state_q completed with the defaults."""
        return {**DEFAULT_STATE_Q, **self.state_q}

    def filter_settings(self) -> "FilterSettings":
        """The filter's own options (every FilterSettings field of these options), meas_std
        and state_q completed with the defaults."""
        kw = {n: getattr(self, n) for n in FilterSettings.model_fields}
        kw["meas_std"], kw["state_q"] = self.noise_std, self.process_std
        return FilterSettings(**kw)


class PriorOptions(_Options):
    """free: names of the coefficients to estimate (None: all of the structure); the others keep
        the base model's values.
    prior_fraction: prior std of a free coefficient as a fraction of |initial guess| (0.5).
    prior_std: absolute prior std per coefficient name, overriding prior_fraction (needed for
        a coefficient whose initial guess is 0)."""

    free: Annotated[list[CoefficientName], Field(min_length=1, max_length=MAX_COEFFICIENTS,
                                                 json_schema_extra={"uniqueItems": True})] | None = None
    prior_fraction: _num(gt=0.0, hi=1e3) = 0.5
    prior_std: Annotated[dict[CoefficientName, PositiveStd], Field(max_length=MAX_COEFFICIENTS)] = \
        Field(default_factory=dict)

    @field_validator("free")
    @classmethod
    def _no_repeated_names(cls, v):
        if v is not None and len(set(v)) != len(v):
            raise ValueError(f"lists a name twice: {sorted({n for n in v if v.count(n) > 1})}")
        return v


class IdentifyOptions(PriorOptions, FilterSettings):
    """Options of ``identify`` (SI units; every field has a documented default): the one typed
    schema of the identification options -- ``identify`` and ``acv-ident fit --options`` validate
    against it, the service takes it as the ``options`` of POST /api/identifications (its OpenAPI
    document describes it) and the result and report carry its dump (``to_dict``).  The filter's
    options are FilterSettings' and the prior's PriorOptions' (see them); the others:

    initial: "base" (the base model's values, default) or "ls" (the least-squares estimate)
        as the initial guess of the EKF; the prior mean stays the base value for ls and oe.
    passes: passes over the data per EKF stage (3).
    between_passes: "relinearise" (default), "reinflate" or "carry" (see ident.api's docstring).
    staged: EKF staging as in the seed, linear coefficients from the mildest trial first (False:
        one joint stage over all trials -- staging fixes the linear terms while the nonlinear
        ones are still wrong and was measured worse: noise-free fit set, 30 free, 5 passes,
        13 coefficients off by more than 1 % staged against 3 joint; with between_passes
        "relinearise" stage 2 keeps the stage-1 posterior as its prior, bias and all: use "reinflate"
        with staging).
    smoother: Rauch-Tung-Striebel smoothing of the states on the last pass (False).
    noise: "given" (default: meas_std and the defaults; the logs' own noise is checked and a
        channel whose noise is more than twice the assumed std gets a warning, ident.noise.check:
        its intervals would be too narrow) or "estimate": each channel's noise std
        estimated from the trials themselves (ident.noise: robust spread of third differences;
        channels given in meas_std keep the given value); the estimate is in the result's
        extra["noise"] and the report.
    ls_window_s: Savitzky-Golay window of the least-squares accelerations [s] (1.0).
    ls_prior: append the Gaussian prior to the least-squares rows (True).
    oe_start: "ekf" (default) or "ls": where the output-error refinement starts.
    oe_max_nfev: evaluations allowed to scipy.optimize.least_squares (30).
    identifiability: call ident.identifiability.analyse on the result (True).
    outliers: "reject" (default: samples further than outlier_threshold times the channel's noise
        from what their neighbouring samples say are left out, ident.outliers; listed in the
        warnings and in extra["outliers"]) or "keep".
    outlier_threshold: that factor (8.0).
    calibrate: sensor parameters output error fits with the coefficients (method "oe" only):
        "gnss_offset" (the antenna's place forward and starboard of the CG, for logs whose
        metadata do not give gnss_offset_m) and/or "heading_bias" (a constant compass error);
        ident.output_error.fit; the estimates are in extra["oe"]["calibration"] and the report.
    """

    model_config = ConfigDict(extra="forbid", title="IdentifyOptions")

    initial: Literal["base", "ls"] = "base"
    passes: _int(1, 50) = 3
    between_passes: Literal["relinearise", "reinflate", "carry"] = "relinearise"
    staged: StrictBool = False
    smoother: StrictBool = False
    noise: Literal["given", "estimate"] = "given"
    ls_window_s: _num(gt=0.0, hi=600.0) = 1.0
    ls_prior: StrictBool = True
    oe_start: Literal["ekf", "ls"] = "ekf"
    oe_max_nfev: _int(1, 100_000) = 30
    identifiability: StrictBool = True
    outliers: Literal["reject", "keep"] = "reject"
    outlier_threshold: _num(gt=0.0, hi=1e6) = 8.0
    calibrate: Annotated[list[Calibration], Field(max_length=len(CALIBRATION_NAMES),
                                                  json_schema_extra={"uniqueItems": True})] = \
        Field(default_factory=list)

    @field_validator("calibrate")
    @classmethod
    def _no_repeats(cls, v):
        if v is not None and len(set(v)) != len(v):
            raise ValueError(f"lists a name twice: {sorted({n for n in v if v.count(n) > 1})}")
        return v

    def check_method(self, method: str | None = None) -> "IdentifyOptions":
        """IdentificationError for the options that need another method than ``method``."""
        if self.calibrate and method is not None and method != "oe":
            raise IdentificationError(
                f"option calibrate ({list(self.calibrate)}) needs method 'oe' (output error fits the "
                f"sensor parameters); got method {method!r}")
        return self


class StreamOptions(PriorOptions, FilterSettings):
    """The options of a live telemetry stream (ident.online): the filter's (FilterSettings) and
    the prior (PriorOptions), the same fields as IdentifyOptions'."""

    model_config = ConfigDict(extra="forbid", title="StreamOptions")


def options_error_text(e: ValidationError, prefix: str = "option", known=None) -> str:
    """'option prior_fraction: Input should be ...; unknown option 'bogus' ...' -- input values
    only where they are short strings (a huge number or a deep list is not repeated)."""
    known = sorted(known if known is not None else IdentifyOptions.model_fields)
    parts = []
    for err in e.errors(include_url=False):
        loc = [str(x) for x in err.get("loc", ()) if x != "[key]"]
        where, kind, inp = ".".join(loc), err.get("type"), err.get("input")
        shown = repr(inp) if isinstance(inp, str) and len(inp) <= 40 else None
        if kind == "extra_forbidden" and len(loc) == 1:
            parts.append(f"unknown option {loc[0]!r}; known: {known}")
        elif kind == "literal_error" and loc[:1] in (["meas_std"], ["state_q"]) and len(loc) == 2:
            parts.append(f"{prefix} {where}: unknown channel{' ' + shown if shown else ''}; channels: {list(CHANNELS)}")
        elif kind == "too_short" and loc == ["free"]:
            parts.append("no free coefficients: option 'free' is empty (leave it out to free all)")
        else:
            parts.append(f"{prefix} {where}: {err.get('msg')}" if where else f"{prefix}s: {err.get('msg')}")
    text = "; ".join(parts[:10]) + (f" (and {len(parts) - 10} more)" if len(parts) > 10 else "")
    return text.encode("utf-8", "backslashreplace").decode("utf-8")
