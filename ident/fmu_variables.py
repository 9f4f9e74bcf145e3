"""The FMU's variables (ident.fmu): names, value references, units and descriptions.

One list, in value-reference order, that both the C source (ident.fmu_source) and
modelDescription.xml (ident.fmu_description) are written from:

- outputs, named as the session's state messages (docs/protocol.md): x_m, y_m, heading_deg,
  u_mps, v_mps, r_degps, sog_kn, cog_deg, drift_deg;
- inputs, named as the trial-log columns (docs/trial-log-format.md): rudder_deg, pitch_port,
  pitch_stbd, bow_thruster, wind_speed_mps, wind_from_deg: the actuator positions and the true
  wind as a trial log holds them;
- parameters: the initial state x0_m, y0_m, heading0_deg, u0_mps, v0_mps, r0_degps, the internal
  RK4 step rk4_step_s, then one per coefficient of the model's structure, named as in the model
  file, with its unit and its term from sim.mmg's term table.
"""
from __future__ import annotations

from typing import NamedTuple

from sim import mmg


class Variable(NamedTuple):
    name: str
    vr: int                 # value reference = index in the C value array
    causality: str          # output | input | parameter
    unit: str               # unit name ("" for none)
    description: str
    start: float | None     # None: computed (outputs)


OUTPUTS = (
    ("x_m", "m", "position north of the origin"),
    ("y_m", "m", "position east of the origin"),
    ("heading_deg", "deg", "heading from north, clockwise, 0-360"),
    ("u_mps", "m/s", "surge velocity over the ground, body axes, forward"),
    ("v_mps", "m/s", "sway velocity over the ground, body axes, to starboard"),
    ("r_degps", "deg/s", "yaw rate, clockwise positive"),
    ("sog_kn", "kn", "speed over ground, hypot(u, v)"),
    ("cog_deg", "deg", "course over ground, 0-360 true (the heading when the craft is at rest)"),
    ("drift_deg", "deg", "drift angle atan2(-v, u) (docs/model.md: positive in a starboard turn; 0 at rest)"),
)
INPUTS = (
    ("rudder_deg", "deg", "rudder angle (actuator position), positive turns the craft to starboard; "
                          "clipped to +-RUDDER_MAX_DEG deg"),
    ("pitch_port", "", "port propeller pitch (actuator position), -1 full astern .. 1 full ahead; clipped"),
    ("pitch_stbd", "", "starboard propeller pitch (actuator position), -1 .. 1; clipped"),
    ("bow_thruster", "", "bow thruster (actuator position), -1 .. 1, positive pushes the bow to starboard; clipped"),
    ("wind_speed_mps", "m/s", "true wind speed"),
    ("wind_from_deg", "deg", "true wind direction it comes from, from north, clockwise"),
)
STATE_PARAMETERS = (
    ("x0_m", "m", "initial position north of the origin"),
    ("y0_m", "m", "initial position east of the origin"),
    ("heading0_deg", "deg", "initial heading from north, clockwise"),
    ("u0_mps", "m/s", "initial surge velocity"),
    ("v0_mps", "m/s", "initial sway velocity"),
    ("r0_degps", "deg/s", "initial yaw rate"),
)
RK4_STEP_S = 0.02           # s, the simulator's default step (sim.integrate, the sessions' 50 Hz)
RUDDER_MAX_DEG = 30.0       # sim.integrate.Actuators().rudder_max
_FACTOR_TEXT = {"ua": "u_a", "va": "v_a", "ava": "|v_a|", "av": "|v|", "adelta": "|delta|", "beta": "beta_H",
                "Pd": "P_d", "cu": "u/V", "cv": "v/V", "scv": "|v|/V"}


def _regressor_text(term: mmg.Term) -> str:
    parts = []
    for f, p in term.factors:
        t = _FACTOR_TEXT.get(f, f)
        parts.append(t if p == 1 else f"{t}^{p}")
    return " ".join(parts)


def coefficient_description(term: mmg.Term) -> str:
    eqs = ", ".join(eq if w == 1.0 else f"{eq} (weight {w})" for eq, w in term.eqs)
    return f"coefficient of {_regressor_text(term)} in {eqs}; {term.cite}"


def variables(structure: str, coefficients: dict) -> list[Variable]:
    """All variables of the FMU of a model of ``structure`` with ``coefficients`` (name: SI value)."""
    out: list[Variable] = []

    def add(name, causality, unit, desc, start):
        out.append(Variable(name, len(out), causality, unit, desc, start))

    for name, unit, desc in OUTPUTS:
        add(name, "output", unit, desc, None)
    for name, unit, desc in INPUTS:
        add(name, "input", unit, desc.replace("RUDDER_MAX_DEG", f"{RUDDER_MAX_DEG:g}"), 0.0)
    for name, unit, desc in STATE_PARAMETERS:
        add(name, "parameter", unit, desc, 0.0)
    add("rk4_step_s", "parameter", "s", "largest internal step of the fixed-step RK4 in doStep: a communication "
        "step H is integrated in ceil(H / rk4_step_s) equal steps", RK4_STEP_S)
    for term in mmg.STRUCTURES[structure]:
        add(term.name, "parameter", "" if term.unit == "-" else term.unit, coefficient_description(term),
            float(coefficients[term.name]))
    return out


def first(vs: list[Variable], causality: str) -> int:
    return next(v.vr for v in vs if v.causality == causality)
