"""A physics model of the LCAC: the stand-in for the real craft that trials are simulated on.

Forces in body axes at the CG (x forward, y starboard), from:
- hull aerodynamics as functions of the apparent wind angle (Cummings 1975 coefficients),
- cushion momentum drag rho_a Q along the air-relative velocity,
- wave-making drag with its hump (Yun & Bliault), growing with cushion pressure squared and
  with drift (the craft yawed meets a wider wave-making beam),
- skirt drag, linear plus quadratic in water speed,
- propeller thrust falling with airspeed, rudders in the duct slipstream, bow thrusters
  (``sim.propulsion``, shared with the MMG model).
Every parameter, with its source or "estimate", is in ``PhysicsParams`` and docs/model.md.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace

import numpy as np

from .propulsion import Propulsion, thrust
from .units import G, RHO_AIR, RHO_WATER

STRUCTURE = "lcac-physics-v1"


@dataclass(frozen=True)
class PhysicsParams:
    mass: float = 160.0e3          # kg; E (Cummings 1975: 158.8 t; full load 170-185 t)
    Iz: float = 2.79e7             # kg m^2; Cummings 1975
    L_c: float = 23.5              # m, cushion length; Cummings 1975
    B_c: float = 12.7              # m, cushion mean beam; Cummings 1975
    S_c: float = 297.0             # m^2, cushion (planform) area; Cummings 1975
    S_f: float = 77.7              # m^2, frontal area; Cummings 1975
    L_hull: float = 26.8           # m, length on cushion; fact sheets (reference length for N_aero)
    p_c: float = 5.2e3             # Pa, cushion pressure (weight / area); Cummings 1975
    Q: float = 400.0               # m^3/s, cushion air flow; E
    C_D_air: float = 0.5           # frontal drag coefficient at beta_a = 0; Cummings 1975
    C_Y_air: float = 0.624         # side-force coefficient, * sin(beta_a) on S_c; Cummings 1975
    C_N_air: float = 0.1           # yaw-moment coefficient, * sin(2 beta_a) on S_c L_hull; Cummings 1975 (sign E: weathercock-stable)
    S_duct: float = 30.0           # m^2, side area of the two propeller ducts and fins; E
    C_Y_duct: float = 0.8          # side-force coefficient of the ducts, * sin(beta_a); E
    C_w_max: float = 0.9           # peak wave-making drag coefficient; E, calibrated (lcac.md check used 1-1.5)
    Fr_hump: float = 0.56          # Froude number of the main hump; Yun & Bliault
    hump_width: float = 0.435      # width of the hump in ln(Fr) below the peak; E
    hump_width_hi: float = 0.2     # width of the hump in ln(Fr) above the peak (steep post-hump fall); E, calibrated
    C_w2_ratio: float = 0.3        # secondary hump (Fr 0.33) relative to the main; E
    Fr_hump2: float = 0.33         # Froude number of the secondary hump; Yun & Bliault
    skirt_Xu: float = 750.0        # N s/m, skirt surge drag, linear; E, calibrated
    skirt_Xuu: float = 89.4        # N s^2/m^2, skirt surge drag, quadratic; E, calibrated (41 kn at full pitch)
    skirt_Yv: float = 10000.0      # N s/m, skirt sway drag, linear; E, calibrated
    skirt_Yvv: float = 450.0       # N s^2/m^2, skirt sway drag, quadratic; E
    skirt_x_cp: float = 1.0        # m, centre of the skirt side force forward of the CG; E, calibrated
    N_r: float = 3.76e6            # N m s, yaw damping; Cummings 1975
    rudder_C_L: float = 3.04       # 1/rad, rudder lift slope (0.053 per deg); Cummings 1975
    rudder_C_D0: float = 0.02      # rudder drag at zero angle; E
    rudder_C_Dd: float = 1.385     # 1/rad^2, rudder drag growth (0.422e-3 per deg^2); Cummings 1975
    rudder_stall: float = 0.5236   # rad, rudder angle beyond which the lift no longer grows (30 deg); E
    propulsion: Propulsion = field(default_factory=Propulsion)
    rho_a: float = RHO_AIR
    rho_w: float = RHO_WATER

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "PhysicsParams":
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown physics parameter(s): {sorted(unknown)}")
        kw = {k: float(v) for k, v in d.items() if k != "propulsion"}
        base = cls()
        prop = Propulsion.from_dict({**base.propulsion.to_dict(), **d.get("propulsion", {})})
        return replace(base, propulsion=prop, **kw)


class PhysicsModel:
    """Same interface as ``MMGModel``: ``deriv(x, c, w)`` -> 6-tuple, ``forces(x, c, w)``."""

    structure = STRUCTURE

    def __init__(self, params: PhysicsParams | None = None, name: str = "lcac-physics"):
        self.params = params or PhysicsParams()
        self.name = name

    def forces(self, x, c, w):
        """Total (X, Y, N) in body axes, and the known propulsion part (X0, Y0, N0)."""
        p = self.params
        pr = p.propulsion
        _x, _y, psi, u, v, r = x
        delta, tau_p, tau_s, bow = c
        Vw, psiw = w
        # air-relative velocity in body axes
        ua = u + Vw * math.cos(psiw - psi)
        va = v + Vw * math.sin(psiw - psi)
        Va2 = ua * ua + va * va
        ba = math.atan2(va, ua)                 # apparent wind angle: +ve air from starboard
        qa = 0.5 * p.rho_a * Va2
        # hull aerodynamics (Cummings 1975)
        Xa = -qa * p.S_f * p.C_D_air * math.cos(ba)
        Ya = -qa * p.S_c * p.C_Y_air * math.sin(ba)
        # propeller ducts and fins aft of the CG: side force at the rudders (weathercock)
        Yd = -qa * p.S_duct * p.C_Y_duct * math.sin(ba)
        Na = qa * p.S_c * p.L_hull * p.C_N_air * math.sin(2.0 * ba) + pr.x_R * Yd
        Ya += Yd
        # cushion momentum drag
        Xm = -p.rho_a * p.Q * ua
        Ym = -p.rho_a * p.Q * va
        # wave-making drag along the water velocity; beam across the motion grows with drift
        V = math.hypot(u, v)
        Xw = Yw = 0.0
        if V > 1e-6:
            cb, sb = abs(u) / V, abs(v) / V
            l_eff = p.L_c * cb + p.B_c * sb
            b_eff = p.B_c * cb + p.L_c * sb
            Fr = V / math.sqrt(G * l_eff)
            z = math.log(Fr / p.Fr_hump)
            z /= p.hump_width if z < 0.0 else p.hump_width_hi
            z2 = math.log(Fr / p.Fr_hump2) / (0.5 * p.hump_width)
            Cw = p.C_w_max * (math.exp(-0.5 * z * z) + p.C_w2_ratio * math.exp(-0.5 * z2 * z2))
            Rw = Cw * p.p_c ** 2 * b_eff / (p.rho_w * G)
            Xw, Yw = -Rw * u / V, -Rw * v / V
        # skirt drag
        Xs = -(p.skirt_Xu * u + p.skirt_Xuu * u * abs(u))
        Ys = -(p.skirt_Yv * v + p.skirt_Yvv * v * abs(v))
        Ns = p.skirt_x_cp * Ys - p.N_r * r
        # propellers, rudders in the slipstream, bow thrusters
        Tp = thrust(tau_p, ua, pr)      # falls with the airspeed (reverse pitch: either way)
        Ts = thrust(tau_s, ua, pr)
        Pd = pr.S_r * 0.5 * pr.rho_a * (2.0 * ua * ua + (abs(Tp) + abs(Ts)) / (pr.rho_a * pr.A_d))
        d = max(-p.rudder_stall, min(p.rudder_stall, delta))
        Xr = -(p.rudder_C_D0 + p.rudder_C_Dd * delta * delta) * Pd
        Yr = -p.rudder_C_L * d * Pd
        Nr = pr.x_R * Yr
        X0 = Tp + Ts
        Y0 = pr.F_B * bow
        N0 = pr.y_P * (Tp - Ts) + pr.x_B * pr.F_B * bow
        X = Xa + Xm + Xw + Xs + Xr + X0
        Y = Ya + Ym + Yw + Ys + Yr + Y0
        N = Na + Ns + Nr + N0
        return (X, Y, N), (X0, Y0, N0)

    def deriv(self, x, c, w):
        (X, Y, N), _ = self.forces(x, c, w)
        p = self.params
        psi, u, v, r = x[2], x[3], x[4], x[5]
        cp, sp = math.cos(psi), math.sin(psi)
        return (u * cp - v * sp, u * sp + v * cp, r,
                X / p.mass + v * r, Y / p.mass - u * r, N / p.Iz)

    def forces_batch(self, X, C, W):
        """``forces`` for many states at once: X (6, N), C (4, N), W (2, N) -> (F (3, N), F0 (3, N)).
        The same formulas as ``forces``, written with numpy (tests check they agree)."""
        p = self.params
        pr = p.propulsion
        X, C, W = (np.asarray(a, dtype=float) for a in (X, C, W))
        psi, u, v, r = X[2], X[3], X[4], X[5]
        delta, tau_p, tau_s, bow = C
        Vw, psiw = W
        ua = u + Vw * np.cos(psiw - psi)
        va = v + Vw * np.sin(psiw - psi)
        Va2 = ua * ua + va * va
        ba = np.arctan2(va, ua)
        qa = 0.5 * p.rho_a * Va2
        sba = np.sin(ba)
        Xa = -qa * p.S_f * p.C_D_air * np.cos(ba)
        Ya = -qa * p.S_c * p.C_Y_air * sba
        Yd = -qa * p.S_duct * p.C_Y_duct * sba
        Na = qa * p.S_c * p.L_hull * p.C_N_air * np.sin(2.0 * ba) + pr.x_R * Yd
        Ya = Ya + Yd
        Xm = -p.rho_a * p.Q * ua
        Ym = -p.rho_a * p.Q * va
        V = np.hypot(u, v)
        moving = V > 1e-6
        Vs = np.where(moving, V, 1.0)
        cb, sb = np.abs(u) / Vs, np.abs(v) / Vs
        l_eff = np.where(moving, p.L_c * cb + p.B_c * sb, p.L_c)
        b_eff = p.B_c * cb + p.L_c * sb
        Fr = Vs / np.sqrt(G * l_eff)
        z = np.log(Fr / p.Fr_hump)
        z = z / np.where(z < 0.0, p.hump_width, p.hump_width_hi)
        z2 = np.log(Fr / p.Fr_hump2) / (0.5 * p.hump_width)
        Cw = p.C_w_max * (np.exp(-0.5 * z * z) + p.C_w2_ratio * np.exp(-0.5 * z2 * z2))
        Rw = np.where(moving, Cw * p.p_c ** 2 * b_eff / (p.rho_w * G), 0.0)
        Xw, Yw = -Rw * u / Vs, -Rw * v / Vs
        Xs = -(p.skirt_Xu * u + p.skirt_Xuu * u * np.abs(u))
        Ys = -(p.skirt_Yv * v + p.skirt_Yvv * v * np.abs(v))
        Ns = p.skirt_x_cp * Ys - p.N_r * r
        Tp = thrust(tau_p, ua, pr)
        Ts = thrust(tau_s, ua, pr)
        Pd = pr.S_r * 0.5 * pr.rho_a * (2.0 * ua * ua + (np.abs(Tp) + np.abs(Ts)) / (pr.rho_a * pr.A_d))
        d = np.clip(delta, -p.rudder_stall, p.rudder_stall)
        Xr = -(p.rudder_C_D0 + p.rudder_C_Dd * delta * delta) * Pd
        Yr = -p.rudder_C_L * d * Pd
        Nr = pr.x_R * Yr
        X0 = Tp + Ts
        Y0 = pr.F_B * bow + 0.0 * u
        N0 = pr.y_P * (Tp - Ts) + pr.x_B * pr.F_B * bow
        F = np.array([Xa + Xm + Xw + Xs + Xr + X0, Ya + Ym + Yw + Ys + Yr + Y0, Na + Ns + Nr + N0])
        return F, np.array([X0, Y0, N0])

    def deriv_batch(self, X, C, W):
        """State derivatives (6, N) for X (6, N), C (4, N), W (2, N)."""
        (Fx, Fy, Fn), _ = self.forces_batch(X, C, W)
        p = self.params
        psi, u, v, r = X[2], X[3], X[4], X[5]
        cp, sp = np.cos(psi), np.sin(psi)
        return np.array([u * cp - v * sp, u * sp + v * cp, r + 0.0 * u,
                         Fx / p.mass + v * r, Fy / p.mass - u * r, Fn / p.Iz])

    def to_dict(self) -> dict:
        return {"structure": STRUCTURE, "constants": self.params.to_dict()}
