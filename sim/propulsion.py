"""Propellers, rudders' slipstream and bow thrusters: the known (not identified) forces.

Shared by the MMG model and the physics model, so both craft are driven by the same
engines.  Numbers from ../shared/reference/lcac.md (Cummings 1975, second-hand); see the
parameter table in docs/model.md.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields

from .units import RHO_AIR


@dataclass(frozen=True)
class Propulsion:
    """Propulsion and control-device constants (SI)."""

    T_max: float = 55.0e3    # N, static thrust per propeller at full pitch (fit to Cummings at ~27 deg, E)
    V0: float = 70.0         # m/s, airspeed at which thrust falls to zero (fit to Cummings, E)
    y_P: float = 4.6         # m, lateral arm of each propeller from the centre line (E)
    A_d: float = 11.4        # m^2, duct area (Cummings 1975)
    S_r: float = 4.39        # m^2, rudder area per duct (Cummings 1975)
    x_R: float = -10.5       # m, rudder position aft of the CG (E; the transcribed -20.5 m is unphysical)
    F_B: float = 8.0e3       # N, bow-thruster side force at full command, both ports together (E)
    x_B: float = 10.0        # m, bow-thruster position forward of the CG (E)
    reverse_ratio: float = 0.5  # reverse-pitch thrust relative to ahead (E: crash stop from 40 kn in 344 m; 8 m/s astern at most)
    rho_a: float = RHO_AIR   # kg/m^3

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "Propulsion":
        names = {f.name for f in fields(cls)}
        return cls(**{k: float(v) for k, v in d.items() if k in names})


def thrust(tau, ua, p: Propulsion):
    """Thrust of one propeller [N]: T = k T_max (tau - |tau| u_a / V0), tau the pitch in -1..1,
    k = 1 ahead (tau >= 0) and ``reverse_ratio`` in reverse pitch.

    Ahead this is tau T_max (1 - u_a / V0), the fit to Cummings 1975; in reverse pitch the
    thrust falls with the airspeed along its own direction (going astern), so a craft backing
    does not gain thrust as it speeds up.  Works on floats and numpy arrays."""
    k = 1.0 - (1.0 - p.reverse_ratio) * (tau < 0.0)
    return k * p.T_max * (tau - abs(tau) * ua / p.V0)


def duct_pressure_sum(ua, Tp, Ts, p: Propulsion):
    """S_r * sum_i P_ri: rudder area times the slipstream dynamic pressures of both ducts [N].

    Duct velocity V_di^2 = u_a^2 + |T_i| / (rho_a A_d) (Cummings 1975), P_ri = rho_a V_di^2 / 2.
    """
    return p.S_r * 0.5 * p.rho_a * (2.0 * ua * ua + (abs(Tp) + abs(Ts)) / (p.rho_a * p.A_d))
