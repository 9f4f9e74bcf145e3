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
    reverse_ratio: float = 0.3  # static reverse-pitch thrust relative to ahead (E, calibrated: crash stop from 40 kn
                                # in about 500 yd, lcac.md; Cummings' thrust at about -13 deg blade pitch; 4.8 m/s astern at most)
    rho_a: float = RHO_AIR   # kg/m^3

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "Propulsion":
        names = {f.name for f in fields(cls)}
        return cls(**{k: float(v) for k, v in d.items() if k in names})


def thrust(tau, ua, p: Propulsion):
    """Thrust of one propeller [N], tau the pitch in -1..1, u_a the airspeed along the craft's axis:

        ahead   (tau >= 0)  T = tau T_max (1 - u_a / V0)
        reverse (tau < 0)   T = reverse_ratio tau T_max (1 - |u_a| / V0)

    Ahead this is the fit to Cummings 1975.  In reverse pitch the thrust falls with the airspeed
    either way: going astern (along the thrust) as ahead, and going ahead (a crash stop) because
    the propeller then blows against the oncoming air, its induced velocity (about 25 m/s at full
    reverse) comparable to the airspeed, so it works in its own recirculating wake (the
    vortex-ring state) and does not gain thrust from the inflow as a blade-element extrapolation
    would say; Cummings' thrust polynomial continued to reverse pitch falls the same way (at
    40 kn to 0.69 of its static value at -27 deg, where 1 - u_a / V0 = 0.71; 0.87 at -13 deg).
    ``reverse_ratio`` is calibrated on the crash stop (docs/model.md section 6.1).  Works on
    floats and numpy arrays."""
    neg = tau < 0.0
    k = p.reverse_ratio * neg + (tau >= 0.0)     # exactly reverse_ratio or 1
    ua_eff = ua - neg * (ua + abs(ua))          # u_a ahead, -|u_a| in reverse pitch
    return k * p.T_max * (tau - abs(tau) * ua_eff / p.V0)


def duct_pressure_sum(ua, Tp, Ts, p: Propulsion):
    """S_r * sum_i P_ri: rudder area times the slipstream dynamic pressures of both ducts [N].

    Duct velocity V_di^2 = u_a^2 + |T_i| / (rho_a A_d) (Cummings 1975), P_ri = rho_a V_di^2 / 2.
    """
    return p.S_r * 0.5 * p.rho_a * (2.0 * ua * ua + (abs(Tp) + abs(Ts)) / (p.rho_a * p.A_d))
