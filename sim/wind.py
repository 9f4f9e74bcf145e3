"""Wind as a scenario over time: a mean that steps or ramps at given times, plus gusts.

Gusts follow the seed (section IV): the direction varies within +-gust_dir and the speed
within +-gust_speed around the mean, driven by Gaussian white noise.  The white noise is
low-pass filtered (first-order, time constant ``gust_tau_s``; exact discretisation of an
Ornstein-Uhlenbeck process on a 0.1 s grid, standard deviation a third of the bound, then
clipped to the bound) so the wind is physical, and seeded so a run is reproducible.

``WindScenario.at(t)`` is a pure function of t for a given scenario: the gust series is
generated sequentially from the seed and only memoised, so the value at t never depends
on which times were asked for before.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .units import DEG

GUST_DT = 0.1          # s, grid of the gust series
_CHUNK = 6000          # samples generated at a time (10 minutes)


@dataclass(frozen=True)
class WindEvent:
    """From ``t_s`` on, the mean wind moves to (speed_mps, from_deg): at once ("step") or
    linearly over ``ramp_s`` seconds ("ramp"). Gust bounds, when given, change with it."""

    t_s: float
    speed_mps: float
    from_deg: float
    kind: str = "step"
    ramp_s: float = 0.0
    gust_speed_mps: float | None = None
    gust_dir_deg: float | None = None

    def __post_init__(self):
        if self.kind not in ("step", "ramp"):
            raise ValueError(f"wind event kind must be 'step' or 'ramp', got {self.kind!r}")
        for n in ("t_s", "speed_mps", "from_deg", "ramp_s"):
            if not math.isfinite(getattr(self, n)):
                raise ValueError(f"wind event {n} must be finite")
        if self.speed_mps < 0 or self.ramp_s < 0:
            raise ValueError("wind event speed_mps and ramp_s must be >= 0")


@dataclass(frozen=True)
class WindScenario:
    """Mean wind (speed [m/s], direction it comes from [deg from north, clockwise]),
    gust bounds, and timed events.  Calm by default."""

    speed_mps: float = 0.0
    from_deg: float = 0.0
    gust_speed_mps: float = 0.0
    gust_dir_deg: float = 0.0
    gust_tau_s: float = 5.0
    seed: int = 0
    events: tuple[WindEvent, ...] = ()
    _cache: dict = field(default_factory=dict, compare=False, repr=False, hash=False)

    def __post_init__(self):
        for n in ("speed_mps", "from_deg", "gust_speed_mps", "gust_dir_deg", "gust_tau_s"):
            if not math.isfinite(getattr(self, n)):
                raise ValueError(f"wind {n} must be finite")
        if self.speed_mps < 0 or self.gust_speed_mps < 0 or self.gust_dir_deg < 0 or self.gust_tau_s <= 0:
            raise ValueError("wind speed and gust bounds must be >= 0 and gust_tau_s > 0")
        object.__setattr__(self, "events", tuple(sorted(self.events, key=lambda e: e.t_s)))
        # a fresh memo for every scenario: dataclasses.replace() would otherwise hand the old
        # scenario's gust series (another seed or time constant) to the new one
        object.__setattr__(self, "_cache", {})

    # -- mean -----------------------------------------------------------------------------
    def mean_at(self, t: float) -> tuple[float, float, float, float]:
        """(speed, from [rad], gust_speed bound, gust_dir bound [rad]) of the mean at t."""
        spd, frm = self.speed_mps, self.from_deg * DEG
        gs, gd = self.gust_speed_mps, self.gust_dir_deg * DEG
        for e in self.events:
            if t < e.t_s:
                break
            tgt_s, tgt_f = e.speed_mps, e.from_deg * DEG
            a = 1.0 if e.kind == "step" or e.ramp_s == 0 else min(1.0, (t - e.t_s) / e.ramp_s)
            dfrm = math.remainder(tgt_f - frm, 2 * math.pi)
            spd, frm = spd + a * (tgt_s - spd), frm + a * dfrm
            if e.gust_speed_mps is not None:
                gs = e.gust_speed_mps
            if e.gust_dir_deg is not None:
                gd = e.gust_dir_deg * DEG
        return spd, frm % (2 * math.pi), gs, gd

    # -- gusts ----------------------------------------------------------------------------
    def _gust_series(self, n: int) -> np.ndarray:
        """(n, 2) unit gust series (speed, direction), each within [-1, 1]."""
        c = self._cache
        have = c.get("g", np.zeros((0, 2)))
        if len(have) < n:
            rng = c.setdefault("rng", np.random.default_rng(self.seed))
            g = c.get("last", np.zeros(2))
            a = math.exp(-GUST_DT / self.gust_tau_s)
            b = math.sqrt(1 - a * a)
            need = max(n - len(have), _CHUNK)
            noise = rng.standard_normal((need, 2))
            out = np.empty((need, 2))
            for k in range(need):
                g = a * g + b * noise[k]
                out[k] = g
            c["last"] = g
            have = np.vstack([have, np.clip(out / 3.0, -1.0, 1.0)])
            c["g"] = have
        return have

    def at(self, t: float) -> tuple[float, float]:
        """(speed [m/s], from [rad]) at time t [s]."""
        spd, frm, gs, gd = self.mean_at(t)
        if gs > 0.0 or gd > 0.0:
            s = max(t, 0.0) / GUST_DT
            k = int(s)
            g = self._gust_series(k + 2)
            f = s - k
            gsp, gdir = (1 - f) * g[k] + f * g[k + 1]
            spd = max(0.0, spd + gs * gsp)
            frm = (frm + gd * gdir) % (2 * math.pi)
        return spd, frm

    def with_events(self, *events: WindEvent) -> "WindScenario":
        return replace(self, events=self.events + tuple(events), _cache={})

    def to_dict(self) -> dict:
        return {"speed_mps": self.speed_mps, "from_deg": self.from_deg,
                "gust_speed_mps": self.gust_speed_mps, "gust_dir_deg": self.gust_dir_deg,
                "gust_tau_s": self.gust_tau_s, "seed": self.seed,
                "events": [e.__dict__.copy() for e in self.events]}

    @classmethod
    def from_dict(cls, d: dict) -> "WindScenario":
        d = dict(d)
        ev = tuple(WindEvent(**e) for e in d.pop("events", ()))
        return cls(events=ev, **d)


CALM = WindScenario()


def parse_wind(text: str) -> WindScenario:
    """'2@45' -> 2 m/s from 45 deg; 'calm' or '' -> calm."""
    if text in ("", "calm", "0"):
        return CALM
    try:
        spd, frm = text.split("@")
        return WindScenario(speed_mps=float(spd), from_deg=float(frm))
    except ValueError as e:
        raise ValueError(f"wind must look like SPEED_MPS@FROM_DEG (e.g. 2@45), got {text!r}") from e
