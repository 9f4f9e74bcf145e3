"""The seed's separated (MMG-style) 3-DOF model, linear in its coefficients.

Seed: Xiao, Liu, Ma, "System Identification of Air Cushion Vehicle Motion Model Based on
EKF", eq. 17 (equations of motion), 19 (aerodynamic), 20 (hydrodynamic/skirt), 21 (rudder).

One definition, the term table ``TERMS`` below, feeds everything: the simulator's
derivative (scalar and batched), the regressors used by least squares, and the analytic
Jacobians used by the EKF.  At model construction the table is turned into Python source
once (a few milliseconds) and compiled twice: with ``math`` for one craft (fast scalar code)
and with ``numpy`` for a batch of craft or a whole log at once (state arrays shaped (6, N)).

Every term is ``coefficient * weight * product(factor ** power)``; a term may enter more
than one equation (C_R4 is the rudder lift in Y and, times the rudder arm, in N).

Mirror symmetry (port/starboard): under v -> -v, r -> -r, delta -> -delta, wind mirrored,
X must be even and Y, N odd.  The seed's Y_Avv v^2, Y_Hvv v^2, X_Auv u v and X_Huv u v are
not, so this model uses Y_Avv v|v|, Y_Hvv v|v|, X_Auv u|v| and X_Huv u|v| (docs/model.md).
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Mapping, NamedTuple

import numpy as np

from .propulsion import Propulsion

STRUCTURE = "mmg-3dof-v1"


class Term(NamedTuple):
    name: str                     # coefficient name, ASCII, as in the seed's Table 1
    eqs: tuple                    # ((equation "X"|"Y"|"N", weight or constant name), ...)
    factors: tuple                # ((factor name, power), ...)
    unit: str                     # SI unit of the coefficient
    cite: str                     # where the term comes from


# Factors: value expression and partial derivatives with respect to (u, v, r, psi).
# ua, va: air-relative velocity in body axes; beta: drift angle atan2(-v, |u|) (equal to
# atan2(-v, u) going ahead; bounded to +-90 deg going astern, where atan2(-v, u) would jump
# between +-180 deg and N_Hbeta * beta would flip sign with the smallest sway);
# Pd: S_r * sum_i P_ri, rudder area times duct slipstream dynamic pressure.
FACTORS = {
    "u": ("u", {"u": "1.0"}),
    "v": ("v", {"v": "1.0"}),
    "r": ("r", {"r": "1.0"}),
    "av": ("abs(v)", {"v": "sgn(v)"}),
    "ua": ("ua", {"u": "1.0", "psi": "dua_dpsi"}),
    "va": ("va", {"v": "1.0", "psi": "dva_dpsi"}),
    "ava": ("abs(va)", {"v": "sgn(va)", "psi": "sgn(va)*dva_dpsi"}),
    "beta": ("beta", {"u": "dbeta_du", "v": "dbeta_dv"}),  # beta = atan2(-v, |u|)
    "Pd": ("Pd", {"u": "dPd_dua", "psi": "dPd_dua*dua_dpsi"}),
    "delta": ("delta", {}),
    "adelta": ("abs(delta)", {}),
}


def _t(name, eq, factors, unit, cite):
    eqs = tuple((e, 1.0) for e in eq) if isinstance(eq, str) else eq
    return Term(name, eqs, tuple(factors.items()), unit, cite)


_A19, _H20, _R21 = "seed eq. 19 (aerodynamic)", "seed eq. 20 (hydrodynamic)", "seed eq. 21 (rudder)"
_SYM = "; mirror-symmetric form, see module docstring"
TERMS: tuple[Term, ...] = (
    _t("X_Au", "X", {"ua": 1}, "N s/m", _A19),
    _t("X_Auu", "X", {"ua": 2}, "N s^2/m^2", _A19),
    _t("X_Avv", "X", {"va": 2}, "N s^2/m^2", _A19),
    _t("X_Auv", "X", {"ua": 1, "ava": 1}, "N s^2/m^2", _A19 + _SYM),
    _t("X_Hu", "X", {"u": 1}, "N s/m", _H20),
    _t("X_Huu", "X", {"u": 2}, "N s^2/m^2", _H20),
    _t("X_Hvv", "X", {"v": 2}, "N s^2/m^2", _H20),
    _t("X_Huv", "X", {"u": 1, "av": 1}, "N s^2/m^2", _H20 + _SYM),
    _t("Y_Av", "Y", {"va": 1}, "N s/m", _A19),
    _t("Y_Avv", "Y", {"va": 1, "ava": 1}, "N s^2/m^2", _A19 + _SYM),
    _t("Y_Auv", "Y", {"ua": 1, "va": 1}, "N s^2/m^2", _A19),
    _t("Y_Hv", "Y", {"v": 1}, "N s/m", _H20),
    _t("Y_Hvv", "Y", {"v": 1, "av": 1}, "N s^2/m^2", _H20 + _SYM),
    _t("Y_Huv", "Y", {"u": 1, "v": 1}, "N s^2/m^2", _H20),
    _t("N_Av", "N", {"va": 1}, "N s", _A19),
    _t("N_Ar", "N", {"r": 1}, "N m s", _A19),
    _t("N_Avvv", "N", {"va": 3}, "N s^3/m^2", _A19),
    _t("N_Arrr", "N", {"r": 3}, "N m s^3", _A19),
    _t("N_Avvr", "N", {"va": 2, "r": 1}, "N s^3/m", _A19),
    _t("N_Avrr", "N", {"va": 1, "r": 2}, "N m s^3/m", _A19),
    _t("N_Hv", "N", {"v": 1}, "N s", _H20),
    _t("N_Hr", "N", {"r": 1}, "N m s", _H20),
    _t("N_Hbeta", "N", {"beta": 1}, "N m/rad", _H20),
    _t("N_Hvvv", "N", {"v": 3}, "N s^3/m^2", _H20),
    _t("N_Hrrr", "N", {"r": 3}, "N m s^3", _H20),
    _t("N_Hvvr", "N", {"v": 2, "r": 1}, "N s^3/m", _H20),
    _t("N_Hvrr", "N", {"v": 1, "r": 2}, "N m s^3/m", _H20),
    _t("C_R1", (("X", -1.0),), {"Pd": 1}, "-", _R21),
    _t("C_R2", (("X", -1.0),), {"Pd": 1, "adelta": 1}, "1/rad", _R21),
    _t("C_R3", (("X", -1.0),), {"Pd": 1, "delta": 2}, "1/rad^2", _R21),
    _t("C_R4", (("Y", -1.0), ("N", "-x_R")), {"Pd": 1, "delta": 1}, "1/rad", _R21 + "; moment x_R * Y_R"),
)
COEFFICIENT_NAMES: tuple[str, ...] = tuple(t.name for t in TERMS)
EQUATIONS = ("X", "Y", "N")

# Named structures: the seed's, and variants that extend it (register new ones here).
STRUCTURES: dict[str, tuple[Term, ...]] = {STRUCTURE: TERMS}


@dataclass(frozen=True)
class MMGConstants:
    """Constants of the MMG model that are not identified (SI)."""

    mass: float = 160.0e3      # kg (E: Cummings 1975 gives 158.8 t for JEFF(B))
    Iz: float = 2.79e7         # kg m^2 (Cummings 1975)
    m_x: float = 0.0           # kg, surge added mass (seed: from slender-body theory; ~0 on cushion)
    m_y: float = 0.0           # kg, sway added mass
    J_z: float = 0.0           # kg m^2, added yaw inertia
    propulsion: Propulsion = field(default_factory=Propulsion)

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in ("mass", "Iz", "m_x", "m_y", "J_z")}
        d["propulsion"] = self.propulsion.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: Mapping) -> "MMGConstants":
        kw = {k: float(d[k]) for k in ("mass", "Iz", "m_x", "m_y", "J_z") if k in d}
        return cls(propulsion=Propulsion.from_dict(d.get("propulsion", {})), **kw)


def weight_matrix(c: MMGConstants, terms: tuple[Term, ...] = TERMS) -> np.ndarray:
    """W (3, n): how much of term k enters equation X, Y, N (force = (W * phi) @ theta)."""
    W = np.zeros((3, len(terms)))
    for k, t in enumerate(terms):
        for eq, w in t.eqs:
            W[EQUATIONS.index(eq), k] = _const(w, c)
    return W


def _const(w, c: MMGConstants) -> float:
    return float(w) if not isinstance(w, str) else (
        -getattr(c.propulsion, w[1:]) if w.startswith("-") else getattr(c.propulsion, w))


# ----------------------------------------------------------------------------------------
# Code generation
# ----------------------------------------------------------------------------------------

def _pow(e: str, p: int) -> str:
    return e if p == 1 else "*".join([f"({e})"] * p)


# Shared subexpressions that factor expressions may use by name (emitted once, when used).
HELPERS: dict[str, str] = {}


def _fval(f: str) -> str:
    """A factor's value in generated code: the plain name, or the local F_<name> it is kept in."""
    e = FACTORS[f][0]
    return e if e.isidentifier() else f"F_{f}"


def _factor_locals(terms: tuple[Term, ...]) -> str:
    """Lines that compute each used helper and compound factor once (common subexpressions)."""
    used = list(dict.fromkeys(f for t in terms for f, _p in t.factors))
    text = " ".join([FACTORS[f][0] for f in used] + [d for f in used for d in FACTORS[f][1].values()])
    lines = []
    for name, expr in reversed(list(HELPERS.items())):        # helpers may use earlier helpers
        if re.search(rf"\b{name}\b", text):
            text += " " + expr
    lines += [f"    {n} = {e}" for n, e in HELPERS.items() if re.search(rf"\b{n}\b", text)]
    lines += [f"    F_{f} = {FACTORS[f][0]}" for f in used if not FACTORS[f][0].isidentifier()]
    return "\n".join(lines) + "\n"


def _term_expr(t: Term) -> str:
    return "*".join(_pow(_fval(f), p) for f, p in t.factors)


def _term_grad(t: Term, var: str) -> str | None:
    parts = []
    for i, (f, p) in enumerate(t.factors):
        d = FACTORS[f][1].get(var)
        if d is None:
            continue
        rest = [_pow(_fval(g), q) for j, (g, q) in enumerate(t.factors) if j != i]
        head = [f"{float(p)!r}*{_pow(_fval(f), p - 1)}" if p > 1 else None, f"({d})"]
        parts.append("*".join([h for h in head if h] + rest))
    return " + ".join(parts) if parts else None


def _preamble(c: MMGConstants) -> str:
    p = c.propulsion
    return f"""
    cw = cos(psiw - psi)
    sw = sin(psiw - psi)
    ua = u + Vw*cw
    va = v + Vw*sw
    kp = {p.reverse_ratio!r}*(tau_p < 0.0) + (tau_p >= 0.0)
    ks = {p.reverse_ratio!r}*(tau_s < 0.0) + (tau_s >= 0.0)
    Tp = kp*{p.T_max!r}*(tau_p - abs(tau_p)*(ua - (tau_p < 0.0)*(ua + abs(ua)))/{p.V0!r})
    Ts = ks*{p.T_max!r}*(tau_s - abs(tau_s)*(ua - (tau_s < 0.0)*(ua + abs(ua)))/{p.V0!r})
    Pd = {p.S_r * 0.5 * p.rho_a!r}*(2.0*ua*ua + (abs(Tp) + abs(Ts))/{p.rho_a * p.A_d!r})
    beta = atan2(-v, abs(u))
"""


def _preamble_grad(c: MMGConstants) -> str:
    p = c.propulsion
    return f"""
    dua_dpsi = Vw*sw
    dva_dpsi = -Vw*cw
    q = u*u + v*v + 1e-12
    dbeta_du = v*sgn(u)/q
    dbeta_dv = -abs(u)/q
    dTp = -kp*abs(tau_p)*{p.T_max / p.V0!r}*(1.0 - (tau_p < 0.0)*(1.0 + sgn(ua)))
    dTs = -ks*abs(tau_s)*{p.T_max / p.V0!r}*(1.0 - (tau_s < 0.0)*(1.0 + sgn(ua)))
    dPd_dua = {p.S_r * 0.5 * p.rho_a!r}*(4.0*ua + (sgn(Tp)*dTp + sgn(Ts)*dTs)/{p.rho_a * p.A_d!r})
"""


def _known_forces(c: MMGConstants) -> str:
    p = c.propulsion
    return f"""
    X0 = Tp + Ts
    Y0 = {p.F_B!r}*bow
    N0 = {p.y_P!r}*(Tp - Ts) + {p.x_B * p.F_B!r}*bow
"""


_HEAD = """
    _x, _y, psi, u, v, r = x
    delta, tau_p, tau_s, bow = c
    Vw, psiw = w
"""


def _known_grad(c: MMGConstants) -> tuple:
    """Expressions of d X0/du, d X0/dpsi, d N0/du, d N0/dpsi (Y0 = F_B bow has none)."""
    yP = c.propulsion.y_P
    return ("(dTp + dTs)", "(dTp + dTs)*dua_dpsi", f"{yP!r}*(dTp - dTs)", f"{yP!r}*(dTp - dTs)*dua_dpsi")


def source_pieces(c: MMGConstants, terms: tuple[Term, ...] = TERMS) -> dict:
    """The pieces ``generate_source`` assembles, for code that generates its own functions from
    this one model definition (ident.ekf fuses the forces with the coefficients as an argument).

    head: unpacks x, c, w (the locals psi, u, v, r, delta, tau_p, tau_s, bow, Vw, psiw);
    preamble + locals: the factors; known: X0, Y0, N0; preamble_grad: the factors' partials;
    terms: each term's expression; grads[var]: each term's d/d var (None: structurally 0) for
    var in u, v, r, psi; known_grad: d X0/du, d X0/dpsi, d N0/du, d N0/dpsi; namespace: the
    functions the code calls (scalar math)."""
    return {"head": _HEAD, "preamble": _preamble(c), "locals": _factor_locals(terms), "known": _known_forces(c),
            "preamble_grad": _preamble_grad(c), "terms": [_term_expr(t) for t in terms],
            "grads": {var: [_term_grad(t, var) for t in terms] for var in ("u", "v", "r", "psi")},
            "known_grad": _known_grad(c), "namespace": dict(_SCALAR_NS)}


def generate_source(c: MMGConstants, theta: np.ndarray, terms: tuple[Term, ...] = TERMS,
                    structure: str = STRUCTURE) -> str:
    """Python source of three functions for these constants (theta baked into deriv)."""
    W = weight_matrix(c, terms)
    sums = {}
    for i, eq in enumerate(EQUATIONS):
        parts = [f"{float(theta[k] * W[i, k])!r}*{_term_expr(t)}" for k, t in enumerate(terms)
                 if W[i, k] != 0.0 and theta[k] != 0.0]
        sums[eq] = " + ".join(parts) if parts else "0.0"
    locals_ = _factor_locals(terms)
    Mx, My, Jz = (float(a) for a in (c.mass + c.m_x, c.mass + c.m_y, c.Iz + c.J_z))
    phis = ",\n        ".join(_term_expr(t) for t in terms)
    grads = []
    for var in ("u", "v", "r", "psi"):
        g = [_term_grad(t, var) or "zero" for t in terms]
        grads.append("(" + ", ".join(g) + ",)")
    return f'''
def deriv(x, c, w):
    """State derivative (6,) for state x, control c, wind w (model {structure})."""
{_HEAD}{_preamble(c)}{locals_}{_known_forces(c)}
    X = {sums["X"]} + X0
    Y = {sums["Y"]} + Y0
    N = {sums["N"]} + N0
    cp = cos(psi)
    sp = sin(psi)
    return (u*cp - v*sp, u*sp + v*cp, r, (X + {My!r}*v*r)/{Mx!r}, (Y - {Mx!r}*u*r)/{My!r}, N/{Jz!r})


def regressor(x, c, w):
    """phi (n terms,) and the known forces (X0, Y0, N0)."""
{_HEAD}{_preamble(c)}{locals_}{_known_forces(c)}
    return (
        {phis},
    ), (X0, Y0, N0)


def regressor_grad(x, c, w):
    """phi, d phi / d(u, v, r, psi), known forces and their derivatives d/d(u, psi)."""
{_HEAD}{_preamble(c)}{locals_}{_known_forces(c)}{_preamble_grad(c)}
    zero = 0.0*u
    phi = (
        {phis},
    )
    dphi = (
        {(","+chr(10)+"        ").join(grads)},
    )
    return phi, dphi, (X0, Y0, N0), ({", ".join(_known_grad(c))})
'''


def _sgn_scalar(a):
    return 1.0 if a > 0.0 else (-1.0 if a < 0.0 else 0.0)


_SCALAR_NS = {"cos": math.cos, "sin": math.sin, "atan2": math.atan2, "sgn": _sgn_scalar}
_ARRAY_NS = {"cos": np.cos, "sin": np.sin, "atan2": np.arctan2, "sgn": np.sign}


def _compile(src: str, ns: dict) -> dict:
    scope = dict(ns)
    exec(compile(src, f"<{STRUCTURE} generated>", "exec"), scope)  # noqa: S102 (our own source)
    return scope


class MMGModel:
    """The separated model with given coefficients (SI) and constants.

    ``deriv(x, c, w)`` takes sequences of floats and returns a tuple of 6 floats;
    ``deriv_batch(X, C, W)`` takes arrays shaped (6, N), (4, N), (2, N) and returns (6, N).
    ``regressor_batch`` returns Phi (3, n, N) and the known forces F0 (3, N) such that
    force = einsum('enk,n->ek', Phi, theta) + F0 exactly.
    """

    def __init__(self, coefficients: Mapping[str, float] | np.ndarray, constants: MMGConstants | None = None,
                 name: str = "mmg", structure: str = STRUCTURE):
        if structure not in STRUCTURES:
            raise ValueError(f"unknown MMG structure {structure!r}; known: {sorted(STRUCTURES)}")
        self.structure = structure
        self.terms = STRUCTURES[structure]
        self.coefficient_names = tuple(t.name for t in self.terms)
        self.constants = constants or MMGConstants()
        if isinstance(coefficients, Mapping):
            unknown = set(coefficients) - set(self.coefficient_names)
            if unknown:
                raise ValueError(f"unknown coefficient(s) for {structure}: {sorted(unknown)}")
            theta = np.array([float(coefficients.get(n, 0.0)) for n in self.coefficient_names])
        else:
            theta = np.asarray(coefficients, dtype=float).copy()
            if theta.shape != (len(self.terms),):
                raise ValueError(f"expected {len(self.terms)} coefficients, got shape {theta.shape}")
        if not np.all(np.isfinite(theta)):
            raise ValueError("coefficients must be finite")
        self.theta = theta
        self.name = name
        self.W = weight_matrix(self.constants, self.terms)
        src = generate_source(self.constants, theta, self.terms, structure)
        self.source = src
        s, a = _compile(src, _SCALAR_NS), _compile(src, _ARRAY_NS)
        self.deriv = s["deriv"]
        self._deriv_batch = a["deriv"]
        self.regressor = s["regressor"]
        self._regressor_batch = a["regressor"]
        self.regressor_grad = s["regressor_grad"]
        self._regressor_grad_batch = a["regressor_grad"]

    @property
    def coefficients(self) -> dict:
        return dict(zip(self.coefficient_names, self.theta.tolist()))

    def with_coefficients(self, theta, name: str | None = None) -> "MMGModel":
        return MMGModel(theta, self.constants, name or self.name, self.structure)

    def deriv_batch(self, X, C, W) -> np.ndarray:
        return np.array(self._deriv_batch(X, C, W))

    def regressor_batch(self, X, C, W):
        """Phi (3, n, N) and F0 (3, N) for N samples."""
        phi, f0 = self._regressor_batch(X, C, W)
        N = np.shape(X)[1]
        phi = np.array([np.broadcast_to(p, (N,)) for p in phi])   # (n, N)
        f0 = np.array([np.broadcast_to(f, (N,)) for f in f0])
        return self.W[:, :, None] * phi[None, :, :], f0

    def forces(self, x, c, w):
        """(X, Y, N) in body axes [N, N, N m] for one state."""
        phi, f0 = self.regressor(x, c, w)
        return tuple(self.W @ (self.theta * np.array(phi)) + np.array(f0))

    def mass_matrix_diag(self) -> tuple[float, float, float]:
        c = self.constants
        return c.mass + c.m_x, c.mass + c.m_y, c.Iz + c.J_z

    def to_dict(self) -> dict:
        return {"structure": self.structure, "coefficients": self.coefficients,
                "constants": self.constants.to_dict()}


def coefficient_units(structure: str = STRUCTURE) -> dict:
    return {t.name: t.unit for t in STRUCTURES[structure]}


# ----------------------------------------------------------------------------------------
# Variant "mmg-3dof-hump-v1" (added by helper B2, ident realism study; bench/study_realism.py):
# the seed's terms plus wave-making drag with its humps, which the seed's polynomials in u and
# v cannot represent (an ACV that slows in a turn drops through the main hump, Fr ~ 0.56, to
# about the secondary one, Fr ~ 0.33: Yun & Bliault; Fr = V / sqrt(g L_c), L_c = 23.5 m,
# Cummings 1975).  Hump shapes are fixed Gaussians in ln(V); their sizes are identified:
# drag along the water velocity (u/V, v/V) and its growth with drift (|v|/V, the wider beam).
# Also two yaw-moment terms the seed's N equation lacks: N_Auv ua va and N_Hvv v|v|.
# ----------------------------------------------------------------------------------------
HELPERS.update({
    "Vh2": "(u*u + v*v + 1e-6)",     # water speed squared (regularised at rest)
    "Vh": "sqrt(Vh2)",
    "Vh3": "(Vh2*Vh)",
    "lnVh": "log(Vh)",
})


def _hump(name: str, v_peak: float, width: float):
    z = f"(lnVh - {math.log(v_peak)!r})"
    h = f"exp(-0.5*({z}/{width!r})**2)"
    dh = f"(-F_{name}*{z}/{width * width!r}/Vh2)"
    return h, {"u": f"{dh}*u", "v": f"{dh}*v"}


FACTORS.update({
    "hump1": _hump("hump1", 8.5027, 0.3),   # main hump, Fr 0.56 (V = 8.50 m/s)
    "hump2": _hump("hump2", 5.0105, 0.2),   # secondary hump, Fr 0.33 (V = 5.01 m/s)
    "cu": ("u/Vh", {"u": "v*v/Vh3", "v": "-u*v/Vh3"}),
    "cv": ("v/Vh", {"u": "-u*v/Vh3", "v": "u*u/Vh3"}),
    "scv": ("abs(v)/Vh", {"u": "-u*abs(v)/Vh3", "v": "sgn(v)*u*u/Vh3"}),
})
_SCALAR_NS.update(exp=math.exp, log=math.log, sqrt=math.sqrt)
_ARRAY_NS.update(exp=np.exp, log=np.log, sqrt=np.sqrt)
_HUMP = "wave-making hump (Yun & Bliault); variant mmg-3dof-hump-v1"
HUMP_TERMS: tuple[Term, ...] = (
    _t("X_Hw1", "X", {"hump1": 1, "cu": 1}, "N", _HUMP),
    _t("X_Hw1d", "X", {"hump1": 1, "cu": 1, "scv": 1}, "N", _HUMP + "; drift widens the beam"),
    _t("Y_Hw1", "Y", {"hump1": 1, "cv": 1}, "N", _HUMP),
    _t("Y_Hw1d", "Y", {"hump1": 1, "cv": 1, "scv": 1}, "N", _HUMP + "; drift widens the beam"),
    _t("X_Hw2", "X", {"hump2": 1, "cu": 1}, "N", _HUMP + " (secondary)"),
    _t("Y_Hw2", "Y", {"hump2": 1, "cv": 1}, "N", _HUMP + " (secondary)"),
    # yaw moment of the hull's air flow ~ q_a sin(2 beta_a) ~ ua va (Cummings 1975), which the
    # seed's N_Av va holds only at one speed, and of a quadratic skirt side force ahead of the CG
    _t("N_Auv", "N", {"ua": 1, "va": 1}, "N s^2/m", "Cummings 1975 aerodynamic yaw moment; variant mmg-3dof-hump-v1"),
    _t("N_Hvv", "N", {"v": 1, "av": 1}, "N s^2/m", "skirt side force ahead of the CG; variant mmg-3dof-hump-v1"),
)
STRUCTURES["mmg-3dof-hump-v1"] = TERMS + HUMP_TERMS
