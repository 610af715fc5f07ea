"""The FMI 3.0 modelDescription (and buildDescription) of a native FMU, from the declaration.

The FMI 3.0 twin of ``codegen.model_description``: the same variables
(``codegen.read_declaration``: the ``VARIABLES`` of the FMU script, in value-reference
order, so both twins share names, value references, causalities, variabilities, start
values, units and checks) written the FMI 3.0 way:

* ``fmiVersion="3.0"`` and an ``instantiationToken`` (``fmi3_token``: the FMI 2.0
  GUID's hash over the declaration and the sources, with the FMI 3.0 glue in place of
  the FMI 2.0 one, so it differs from the FMI 2.0 twin's GUID and changes with it);
* the variable types Float64 (FMI 2.0 Real), Int32 (Integer) and Boolean, the unit
  on the Float64 element, every unit in ``UnitDefinitions``;
* the independent variable ``time`` (FMI 3.0 requires exactly one), value reference
  one past the declared variables (the glue answers it with the current time);
* ``ModelStructure``: one ``Output`` per output with ``dependencies=""``: the
  outputs change in ``fmi3DoStep`` only, never when an input is set, so no output
  depends directly on an input (no algebraic loop for an importer);
* ``CoSimulation`` with the capabilities the glue has (no event mode, no early return,
  no intermediate update; FMU state get/set/serialize), and
  ``canHandleVariableCommunicationStepSize="true"`` as the models really behave (a
  step of any size is exact for the plant; the controllers discretise for the step
  they are given, docs/fmi3.md);
* FMI 3.0 keeps the sources out of the modelDescription:
  ``sources/buildDescription.xml`` (``build_description``) lists them.
"""

from __future__ import annotations

import hashlib
from xml.etree import ElementTree as ET

import codegen

FMI3_TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean"}

LOG_CATEGORIES = [
    ("logStatusWarning", "Log messages with fmi3Warning status."),
    ("logStatusDiscard", "Log messages with fmi3Discard status."),
    ("logStatusError", "Log messages with fmi3Error status."),
    ("logStatusFatal", "Log messages with fmi3Fatal status."),
    ("logAll", "Log all messages."),
]

CO_SIMULATION = (
    ("needsExecutionTool", "false"),
    ("canBeInstantiatedOnlyOncePerProcess", "false"),
    ("canGetAndSetFMUState", "true"),
    ("canSerializeFMUState", "true"),
    ("providesDirectionalDerivatives", "false"),
    ("providesAdjointDerivatives", "false"),
    ("canHandleVariableCommunicationStepSize", "true"),
    ("maxOutputDerivativeOrder", "0"),
    ("providesIntermediateUpdate", "false"),
    ("mightReturnEarlyFromDoStep", "false"),
    ("canReturnEarlyAfterIntermediateUpdate", "false"),
    ("hasEventMode", "false"),
)


def fmi3_token(model: str, variables: list[codegen.Variable], sources_digest: bytes) -> str:
    """The instantiationToken: ``codegen.model_guid`` over the declaration and the digest of
    the FMI 3.0 build's sources, marked as FMI 3.0 (a build of the same sources and
    declaration gives the same token; the FMI 2.0 twin never has it)."""
    return codegen.model_guid(model, variables, b"fmi3\0" + sources_digest)


def time_vr(variables: list[codegen.Variable]) -> int:
    """The value reference of ``time``: one past the declared variables (fmi3_glue.c VR_TIME)."""
    return len(variables)


def model_description(info: dict, variables: list[codegen.Variable], token: str, tool: str) -> bytes:
    """The native FMU's FMI 3.0 modelDescription.xml, from the declaration."""
    codegen.check_variables(info["model"], variables)
    if any(v.name == "time" for v in variables):
        raise ValueError(
            f"{info['model']}: a declared variable is named 'time', the name of the "
            "FMI 3.0 independent variable"
        )
    root = ET.Element(
        "fmiModelDescription",
        fmiVersion="3.0",
        modelName=info["model"],
        instantiationToken=token,
        description=info["description"],
        author=info["author"],
        version=info["version"],
        license=info["license"],
        generationTool=tool,
        variableNamingConvention="structured",
    )
    cs = ET.SubElement(root, "CoSimulation", modelIdentifier=info["model"])
    for key, val in CO_SIMULATION:
        cs.set(key, val)
    units = dict(info["units"])
    units.setdefault("s", {"s": 1})  # the unit of time
    ud = ET.SubElement(root, "UnitDefinitions")
    for name in sorted(units):
        u = ET.SubElement(ud, "Unit", name=name)
        base = units[name]
        if base:
            ET.SubElement(
                u, "BaseUnit", **{k: repr(v) if isinstance(v, float) else str(v) for k, v in base.items()}
            )
    lc = ET.SubElement(root, "LogCategories")
    for name, desc in LOG_CATEGORIES:
        ET.SubElement(lc, "Category", name=name, description=desc)
    t0, t1, dt = info["default_experiment"]
    ET.SubElement(root, "DefaultExperiment", startTime=repr(t0), stopTime=repr(t1), stepSize=repr(dt))
    mv = ET.SubElement(root, "ModelVariables")
    for v in variables:
        attrs = dict(
            name=v.name,
            valueReference=str(v.vr),
            description=v.description,
            causality=v.causality,
            variability=v.variability,
        )
        if v.initial:
            attrs["initial"] = v.initial
        attrs["start"] = v.start
        if v.unit:
            attrs["unit"] = v.unit
        ET.SubElement(mv, FMI3_TYPES[v.type], **attrs)
    ET.SubElement(
        mv,
        "Float64",
        name="time",
        valueReference=str(time_vr(variables)),
        description="Simulation time",
        causality="independent",
        variability="continuous",
        unit="s",
    )
    ms = ET.SubElement(root, "ModelStructure")
    for v in variables:
        if v.causality == "output":
            ET.SubElement(ms, "Output", valueReference=str(v.vr), dependencies="")
    ET.indent(root, space="\t")
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8") + b"\n"


def build_description(model: str, c_files: list[str]) -> bytes:
    """``sources/buildDescription.xml``: the C files of the FMU's ``sources/`` (C99, libm)."""
    root = ET.Element("fmiBuildDescription", fmiVersion="3.0")
    bc = ET.SubElement(root, "BuildConfiguration", modelIdentifier=model)
    fs = ET.SubElement(bc, "SourceFileSet", language="C99")
    for name in c_files:
        ET.SubElement(fs, "SourceFile", name=name)
    ET.SubElement(bc, "Library", name="m", description="the C math library (libm)")
    ET.indent(root, space="\t")
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8") + b"\n"


def digest_of(files) -> bytes:
    """sha256 over (name, bytes) of the given files, in order."""
    h = hashlib.sha256()
    for f in files:
        h.update(f.name.encode() + f.read_bytes())
    return h.digest()
