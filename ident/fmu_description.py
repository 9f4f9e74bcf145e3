"""modelDescription.xml of the FMU (ident.fmu): FMI 2.0, co-simulation, from ident.fmu_variables.

Deterministic: no generation date, the variables in value-reference order, the units sorted.
"""
from __future__ import annotations

import math
import re
from xml.sax.saxutils import quoteattr

from sim.units import KNOT

from .fmu_variables import RK4_STEP_S, Variable

# SI base units of the unit names used here (FMI 2.0 section 2.2.2, BaseUnit: exponents of kg, m,
# s, A, K, mol, cd, rad and a factor): "N s^2/m^2" -> {kg: 1, m: -1}; deg, kn with their factors
_BASE = {"N": {"kg": 1, "m": 1, "s": -2}, "m": {"m": 1}, "s": {"s": 1}, "rad": {"rad": 1}, "kg": {"kg": 1},
         "deg": {"rad": 1}, "kn": {"m": 1, "s": -1}}
_FACTOR = {"deg": math.pi / 180.0, "kn": KNOT}


def base_unit(name: str) -> tuple[dict, float] | None:
    """(exponents, factor) of a unit name made of _BASE's symbols with ^powers, one '/', and
    per-second forms 'm/s', 'deg/s'; None for a name it cannot read (then no BaseUnit)."""
    num, _, den = name.partition("/")
    exps: dict = {}
    factor = 1.0
    for part, sign in ((num, 1), (den, -1)):
        for tok in part.split():
            m = re.fullmatch(r"([A-Za-z]+)(?:\^(\d+))?", tok)
            if tok == "1" and sign == 1:
                continue
            if not m or m.group(1) not in _BASE:
                return None
            p = sign * int(m.group(2) or 1)
            for k, e in _BASE[m.group(1)].items():
                exps[k] = exps.get(k, 0) + e * p
            factor *= _FACTOR.get(m.group(1), 1.0) ** p
    return {k: e for k, e in exps.items() if e}, factor


def _unit_xml(name: str) -> str:
    b = base_unit(name)
    if b is None:
        return f"    <Unit {_attrs(name=name)}/>"
    exps, factor = b
    attrs = {k: str(exps[k]) for k in ("kg", "m", "s", "A", "K", "mol", "cd", "rad") if k in exps}
    if factor != 1.0:
        attrs["factor"] = repr(factor)
    return f"    <Unit {_attrs(name=name)}>\n      <BaseUnit {_attrs(**attrs)}/>\n    </Unit>"


def _attrs(**kw) -> str:
    return " ".join(f"{k}={quoteattr(str(v))}" for k, v in kw.items() if v is not None)


def model_description(variables: list[Variable], *, model_name: str, identifier: str, guid: str,
                      description: str, tool: str, source_file: str, stop_time: float = 100.0) -> str:
    units = sorted({v.unit for v in variables if v.unit})
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             "<fmiModelDescription " + _attrs(
                 fmiVersion="2.0", modelName=model_name, guid=guid, description=description,
                 generationTool=tool, variableNamingConvention="flat",
                 numberOfEventIndicators="0") + ">",
             "  <CoSimulation " + _attrs(
                 modelIdentifier=identifier, canHandleVariableCommunicationStepSize="true",
                 canInterpolateInputs="false", canRunAsynchronuously="false",
                 canBeInstantiatedOnlyOncePerProcess="false", canNotUseMemoryManagementFunctions="true",
                 canGetAndSetFMUstate="false", canSerializeFMUstate="false",
                 providesDirectionalDerivative="false") + ">",
             "    <SourceFiles>",
             f"      <File {_attrs(name=source_file)}/>",
             "    </SourceFiles>",
             "  </CoSimulation>"]
    if units:
        lines.append("  <UnitDefinitions>")
        lines += [_unit_xml(u) for u in units]
        lines.append("  </UnitDefinitions>")
    lines.append("  <DefaultExperiment " + _attrs(startTime="0.0", stopTime=repr(float(stop_time)),
                                                   stepSize=repr(RK4_STEP_S)) + "/>")
    lines.append("  <ModelVariables>")
    for v in variables:
        if v.causality == "output":
            var = _attrs(name=v.name, valueReference=v.vr, description=v.description, causality="output",
                         variability="continuous", initial="calculated")
            real = _attrs(unit=v.unit or None)
        elif v.causality == "input":
            var = _attrs(name=v.name, valueReference=v.vr, description=v.description, causality="input",
                         variability="continuous")
            real = _attrs(unit=v.unit or None, start=repr(float(v.start)))
        else:
            var = _attrs(name=v.name, valueReference=v.vr, description=v.description, causality="parameter",
                         variability="fixed", initial="exact")
            real = _attrs(unit=v.unit or None, start=repr(float(v.start)))
        lines.append(f"    <ScalarVariable {var}>")
        lines.append(f"      <Real {real}/>" if real else "      <Real/>")
        lines.append("    </ScalarVariable>")
    lines.append("  </ModelVariables>")
    outs = [v for v in variables if v.causality == "output"]
    lines.append("  <ModelStructure>")
    lines.append("    <Outputs>")     # no direct feedthrough: an output depends on the state only
    lines += [f"      <Unknown index=\"{v.vr + 1}\" dependencies=\"\"/>" for v in outs]
    lines.append("    </Outputs>")
    lines.append("    <InitialUnknowns>")
    lines += [f"      <Unknown index=\"{v.vr + 1}\"/>" for v in outs]
    lines.append("    </InitialUnknowns>")
    lines.append("  </ModelStructure>")
    lines.append("</fmiModelDescription>")
    return "\n".join(lines) + "\n"
