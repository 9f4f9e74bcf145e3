"""The result of an identification: estimates, uncertainty, diagnostics, provenance."""
from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass, field

import numpy as np

from sim.modelfile import model_to_dict


def _jsonable(o):
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return _jsonable(o.tolist())
    if isinstance(o, (np.floating, float)):
        f = float(o)
        return f if math.isfinite(f) else None
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.bool_,)):
        return bool(o)
    if o is None or isinstance(o, (str, int, bool)):
        return o
    if hasattr(o, "to_dict"):
        return _jsonable(o.to_dict())
    return str(o)


@dataclass
class IdentificationResult:
    """What ``ident.identify`` returns.

    model: an MMGModel with the estimates (coefficients not freed keep the base values);
    names: all coefficient names of the structure, in order; theta (n,): the estimates;
    std (n,): their standard deviations (0 for coefficients not freed); cov (n, n): their
    covariance (zero rows/columns for those not freed); prior_std (n,): the prior standard
    deviation of each free coefficient (0 for the others); free: names estimated; method:
    "ekf" | "ls" | "oe"; warnings: what the caller should know (doubtful input, coefficients
    that did not move, ...); history: per stage and pass, the NIS and subsampled coefficient
    trajectories; identifiability: ident.identifiability.analyse(...).to_dict() or None;
    options: the options used (dict); trials: name, samples, duration and hash of each trial;
    extra: method-specific figures (condition number, cost, smoothed states, ...).
    """

    model: object
    names: tuple
    theta: np.ndarray
    std: np.ndarray
    cov: np.ndarray
    prior_std: np.ndarray
    free: tuple
    method: str
    warnings: list = field(default_factory=list)
    history: list = field(default_factory=list)
    identifiability: dict | None = None
    options: dict = field(default_factory=dict)
    trials: list = field(default_factory=list)
    extra: dict = field(default_factory=dict)
    base_theta: np.ndarray | None = None
    elapsed_s: float = 0.0

    @property
    def coefficients(self) -> dict:
        return dict(zip(self.names, self.theta.tolist()))

    @property
    def free_index(self) -> list:
        return [list(self.names).index(n) for n in self.free]

    def interval95(self) -> np.ndarray:
        """(n, 2) 95 % intervals (estimate -+ 1.96 std)."""
        return np.column_stack([self.theta - 1.96 * self.std, self.theta + 1.96 * self.std])

    def table(self) -> list:
        """One row per coefficient: name, free, estimate, std, prior std, relative std."""
        rows = []
        for i, n in enumerate(self.names):
            th, sd = float(self.theta[i]), float(self.std[i])
            rows.append({"name": n, "free": n in self.free, "estimate": th, "std": sd,
                         "prior_std": float(self.prior_std[i]),
                         "rel_std": sd / abs(th) if th else None,
                         "base": None if self.base_theta is None else float(self.base_theta[i])})
        return rows

    def to_dict(self) -> dict:
        """JSON-able summary (the smoothed state histories are left out)."""
        extra = {k: v for k, v in self.extra.items() if k != "smoothed"}
        return _jsonable({
            "method": self.method, "structure": self.model.structure, "names": list(self.names),
            "theta": self.theta, "std": self.std, "prior_std": self.prior_std, "free": list(self.free),
            "coefficients": self.coefficients, "table": self.table(), "cov": self.cov,
            "warnings": self.warnings, "history": self.history, "identifiability": self.identifiability,
            "options": self.options, "trials": self.trials, "extra": extra, "elapsed_s": self.elapsed_s})

    def provenance(self) -> dict:
        return _jsonable({
            "method": self.method, "options": self.options,
            "trials": [{k: t[k] for k in ("name", "hash", "samples", "duration_s") if k in t}
                       for t in self.trials],
            "free": list(self.free),
            "std": {n: float(self.std[i]) for i, n in enumerate(self.names) if n in self.free},
            "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "tool": "ident.identify", "warnings": self.warnings})

    def to_model_file(self, name: str | None = None) -> dict:
        """The model file (sim.modelfile format) of the identified model, with provenance."""
        return model_to_dict(self.model, provenance=self.provenance(), name=name)
