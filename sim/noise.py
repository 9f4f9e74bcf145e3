"""Measurement noise for generated trial logs: zero-mean Gaussian, white, per channel, seeded.

Defaults (one standard deviation; documented in docs/trial-log-format.md):
position 0.5 m (x and y each), heading 0.2 deg, yaw rate 0.1 deg/s, velocities 0.05 m/s
(u and v each).  Controls and wind are logged as they were (no noise).

Reproducible: the noise of every channel is drawn from one
``numpy.random.default_rng((NOISE_STREAM, seed))`` as a (6, N) block in the fixed order
x, y, psi, u, v, r, so a channel's noise depends only on the seed and the number of rows, not
on which other channels the log has.  ``NOISE_STREAM`` keeps the stream apart from the
``default_rng(seed)`` streams of gusts and identification inputs given the same seed.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .state import STATE_NAMES
from .triallog import TrialLog
from .units import DEG

NOISE_STREAM = 0x4E4F495345    # "NOISE": the noise's own random stream for a given seed


@dataclass(frozen=True)
class NoiseModel:
    position_m: float = 0.5
    heading_deg: float = 0.2
    yaw_rate_degps: float = 0.1
    velocity_mps: float = 0.05
    seed: int = 0

    def __post_init__(self):
        for n in ("position_m", "heading_deg", "yaw_rate_degps", "velocity_mps"):
            v = getattr(self, n)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"noise {n} must be a finite number >= 0, got {v!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"noise seed must be an integer >= 0, got {self.seed!r}")

    @classmethod
    def none(cls) -> "NoiseModel":
        return cls(0.0, 0.0, 0.0, 0.0)

    @property
    def is_none(self) -> bool:
        return self.sigmas() == (0.0,) * 6

    def sigmas(self) -> tuple:
        """Standard deviations in SI, in sim.state.STATE_NAMES order (x, y, psi, u, v, r)."""
        p, w = float(self.position_m), float(self.velocity_mps)
        return (p, p, self.heading_deg * DEG, w, w, self.yaw_rate_degps * DEG)

    def to_dict(self) -> dict:
        return asdict(self)

    def describe(self) -> str:
        if self.is_none:
            return "none"
        return (f"gaussian seed={self.seed}: position {self.position_m:g} m, heading "
                f"{self.heading_deg:g} deg, yaw rate {self.yaw_rate_degps:g} deg/s, "
                f"velocity {self.velocity_mps:g} m/s")

    def apply(self, log: TrialLog) -> TrialLog:
        """A new log with noise added to the state channels present (psi stays continuous,
        the writer wraps it to [0, 360) deg).  The input log is not changed."""
        n = len(log.t)
        e = np.random.default_rng((NOISE_STREAM, int(self.seed))).standard_normal((len(STATE_NAMES), n))
        changes = {}
        for k, (name, s) in enumerate(zip(STATE_NAMES, self.sigmas())):
            a = getattr(log, name)
            if a is not None:
                changes[name] = a + s * e[k]
        out = log.copy(**changes)
        out.meta["noise"] = self.describe()
        return out
