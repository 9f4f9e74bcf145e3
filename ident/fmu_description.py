"""modelDescription.xml of the FMU (ident.fmu): FMI 2.0, co-simulation, from ident.fmu_variables.

Deterministic: no generation date, the variables in value-reference order, the units sorted.
"""
from __future__ import annotations

from xml.sax.saxutils import quoteattr

from .fmu_variables import RK4_STEP_S, Variable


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
        lines += [f"    <Unit {_attrs(name=u)}/>" for u in units]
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
