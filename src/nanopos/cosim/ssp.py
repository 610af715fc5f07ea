"""Closed loops of the project's FMUs as SSP 1.0 System Structure Packages.

One ``.ssp`` per controller: a ZIP with ``SystemStructure.ssd`` (SSP 1.0,
namespace ``http://ssp-standard.org/SSP1/SystemStructureDescription``) and the
three FMUs under ``resources/``::

    ref  (ScanReference) --y_ref, dy_ref--> ctrl (<controller>) --u--> plant (PiezoAxis)
                                              ^------------- y_s ----------'

Every parameter of every component is bound to an explicit value (inline
``ssv:ParameterSet`` per component: the FMU's start value unless the caller
gives another), so the package states the whole experiment.  SSP 1.0 has no
place for a communication step (``DefaultExperiment`` holds start and stop
only): the system's description names the 20 kHz step (50 us) and importers
are given it explicitly.

Parameter sets per coupling (``COUPLING_SETS``).  The closed-loop packages carry
two complete parameter sets for every component:

* ``jacobi`` (the package's default: the one inline binding of every component, so every
  importer that applies bindings applies this one): the plant's ``tau = 0``.
  A Jacobi master (libcosim, ecos, OMSimulator, fmpy's ``simulate_ssp``, Simulink's FMU
  block) gives the controller's command to the plant one communication step later than our
  Gauss-Seidel master; at 20 kHz that step *is* the 50 us loop delay the plant's 2/2
  Pade factor stands for (docs/drop-in.md), so the plant leaves it out and the loop
  has the delay of the paper's loop again (a pure sample delay instead of the Pade
  factor's smooth one; within 3 % on every Table 1 cell).
* ``gauss-seidel``: every parameter at the FMU's start value (``tau = 50 us``), for a
  master that steps the controller before the plant within a communication step.  It is
  the separate file ``resources/gauss-seidel.ssv`` (an SSP 1.0 parameter set, names
  ``instance.parameter``), bound nowhere in the SSD: importers differ in which of several
  inline bindings they apply (libcosim the first, OMSimulator 3.0.0 the last), so the SSD
  holds one.  Bind the file at the system level, or give its values to the importer.

ecos applies inline values only for the set named at ``init(parameter_set="jacobi")``;
libcosim and OMSimulator apply the inline binding unasked; fmpy is given the set's
values (``tests/dropin_helpers``).

OMSimulator needs its vendor annotation on the system (``ssc:Annotation
type="org.openmodelica"`` with ``oms:SimulationInformation``: a fixed-step master,
``oms-ma``, at the package's step); without it OMSimulator 3.0.0 aborts at import.
Other importers ignore it (an SSP 1.0 annotation of another vendor).

No FMI calls here: the model descriptions are read as XML from the FMU
archives.  ``build_fmus.py`` calls :func:`build_closed_loop_ssps` after it has
built the FMUs.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

__all__ = [
    "CONTROLLERS",
    "LOOP_CONNECTIONS",
    "REFERENCE_FMU",
    "PLANT_FMU",
    "closed_loop",
    "fmu_parameters",
    "write_ssp",
    "build_closed_loop_ssps",
    "H",
    "COUPLING_SETS",
    "DEFAULT_SET",
    "parameter_sets_of",
    "coupling_plant_params",
    "ssv_name",
    "OMS_NS",
]

PARAMETER_SET = "nanopos"  # the name of the one set of a package written without parameter_sets
#: per coupling: parameter values (instance -> {name: value}) over the components' own;
#: the first is the closed-loop packages' default (module docstring)
COUPLING_SETS = {
    "jacobi": {"plant": {"tau": 0.0}},  # the coupling's one-step delay is the loop delay
    "gauss-seidel": {},
}
DEFAULT_SET = next(iter(COUPLING_SETS))
H = 5e-5  # the project's communication step [s] (20 kHz)
REFERENCE_FMU = "ScanReference"
PLANT_FMU = "PiezoAxis"
CONTROLLERS = ("GfntsmcController", "LhosmcController", "PpfiController", "PidController")
# (output, input) pairs, "instance.variable"
LOOP_CONNECTIONS = (
    ("ref.y_ref", "ctrl.y_ref"),
    ("ref.dy_ref", "ctrl.dy_ref"),
    ("plant.y_s", "ctrl.y_s"),
    ("ctrl.u", "plant.u"),
)

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    # OMSimulator's vendor namespace (the one OMSimulator writes itself; it reads the
    # elements by their prefixed names "oms:...", so the prefix must be "oms")
    "oms": "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd",
}
OMS_NS = NS["oms"]
for _p, _u in NS.items():
    ET.register_namespace(_p, _u)


def _q(prefix: str, tag: str) -> str:
    return f"{{{NS[prefix]}}}{tag}"


def _model_description(fmu: Path) -> ET.Element:
    with zipfile.ZipFile(fmu) as zf:
        return ET.fromstring(zf.read("modelDescription.xml"))


def fmu_variables(fmu: Path) -> list[dict]:
    """Every scalar variable of an FMU: name, causality, type, start, unit."""
    out = []
    for sv in _model_description(fmu).find("ModelVariables"):
        typ = sv[0]
        out.append(
            dict(
                name=sv.get("name"),
                causality=sv.get("causality", "local"),
                type=typ.tag,
                start=typ.get("start"),
                unit=typ.get("unit"),
            )
        )
    return out


def fmu_parameters(fmu: Path) -> dict[str, tuple[str, str]]:
    """Parameter name -> (FMI type, start value as written in the model description)."""
    return {v["name"]: (v["type"], v["start"]) for v in fmu_variables(fmu) if v["causality"] == "parameter"}


def closed_loop(
    fmu_dir: str | Path,
    controller: str,
    ref_params: dict | None = None,
    ctrl_params: dict | None = None,
    plant_params: dict | None = None,
):
    """(components, connections) of reference + controller + plant, in the master's format:
    ``{"ref": (path, params), "ctrl": ..., "plant": ...}`` and ``[("ref.y_ref", "ctrl.y_ref"), ...]``."""
    d = Path(fmu_dir)
    components = {
        "ref": (d / f"{REFERENCE_FMU}.fmu", dict(ref_params or {})),
        "ctrl": (d / f"{controller}.fmu", dict(ctrl_params or {})),
        "plant": (d / f"{PLANT_FMU}.fmu", dict(plant_params or {})),
    }
    return components, list(LOOP_CONNECTIONS)


def coupling_plant_params(coupling: str, plant_params: dict | None = None) -> dict:
    """The plant parameters of ``COUPLING_SETS[coupling]`` over ``plant_params``."""
    if coupling not in COUPLING_SETS:
        raise ValueError(f"coupling {coupling!r}: one of {sorted(COUPLING_SETS)}")
    return {**(plant_params or {}), **COUPLING_SETS[coupling].get("plant", {})}


def ssv_name(set_name: str) -> str:
    """The archive path of a package's unbound parameter set ``set_name``."""
    return f"resources/{set_name}.ssv"


def parameter_sets_of(ssp_path: str | Path) -> dict[str, dict[str, dict[str, str]]]:
    """The parameter sets of a package: ``{set name: {instance: {parameter: value as
    written}}}``, the inline bindings first (in binding order; the first is the default),
    then the unbound ``resources/*.ssv`` sets (names ``instance.parameter``)."""
    with zipfile.ZipFile(ssp_path) as zf:
        root = ET.fromstring(zf.read("SystemStructure.ssd"))
        ssvs = {
            n: ET.fromstring(zf.read(n))
            for n in sorted(zf.namelist())
            if n.startswith("resources/") and n.endswith(".ssv")
        }
    out: dict = {}
    for comp in root.iter(_q("ssd", "Component")):
        for ps in comp.iter(_q("ssv", "ParameterSet")):
            vals = out.setdefault(ps.get("name"), {}).setdefault(comp.get("name"), {})
            for p in ps.iter(_q("ssv", "Parameter")):
                vals[p.get("name")] = p[0].get("value")
    for name, ps in ssvs.items():
        sname = ps.get("name")
        if sname in out:
            raise ValueError(f"{ssp_path}: {name}: parameter set {sname!r} is also bound inline")
        vals = out.setdefault(sname, {})
        for p in ps.iter(_q("ssv", "Parameter")):
            inst, pname = p.get("name").split(".", 1)
            vals.setdefault(inst, {})[pname] = p[0].get("value")
    return out


def _ssv(set_name: str, values: dict, types: dict) -> bytes:
    """An SSP 1.0 parameter set file: ``values`` {instance: {parameter: value}}, written
    with the qualified names ``instance.parameter`` (a binding at the system level)."""
    ps = ET.Element(_q("ssv", "ParameterSet"), version="1.0", name=set_name)
    plist = ET.SubElement(ps, _q("ssv", "Parameters"))
    for inst in values:
        for k in sorted(values[inst]):
            typ = types[inst][k]
            p = ET.SubElement(plist, _q("ssv", "Parameter"), name=f"{inst}.{k}")
            ET.SubElement(p, _q("ssv", typ), value=_fmt(typ, values[inst][k]))
    ET.indent(ps)
    return ET.tostring(ps, encoding="UTF-8", xml_declaration=True)


def _oms_annotation(system: ET.Element, step_size: float) -> None:
    """OMSimulator's annotation of the system: a weakly coupled system (``oms-ma``, its
    fixed-step master algorithm) at ``step_size``; OMSimulator's names and attributes
    as it exports them.  The tolerances are read but unused by a fixed-step master."""
    ann = ET.SubElement(
        ET.SubElement(system, _q("ssd", "Annotations")), _q("ssc", "Annotation"), type="org.openmodelica"
    )
    info = ET.SubElement(ET.SubElement(ann, _q("oms", "Annotations")), _q("oms", "SimulationInformation"))
    ET.SubElement(
        info,
        _q("oms", "FixedStepMaster"),
        description="oms-ma",
        stepSize=repr(float(step_size)),
        absoluteTolerance="0.0001",
        relativeTolerance="0.0001",
    )


def _fmt(typ: str, value) -> str:
    if typ == "Boolean":
        if isinstance(value, str):
            return "true" if value.lower() in ("true", "1") else "false"
        return "true" if value else "false"
    if typ == "Integer":
        return str(int(value))
    if typ == "Real":
        return repr(float(value))
    return str(value)


def write_ssp(
    path: str | Path,
    components: dict,
    connections,
    name: str = "closed_loop",
    step_size: float = H,
    stop_time: float = 0.1,
    outputs=("plant.y",),
    parameter_sets: dict | None = None,
) -> Path:
    """Write an SSP 1.0 package of ``components`` (instance -> (fmu path, params)) and
    ``connections`` ((out, in) pairs "instance.variable"); ``outputs`` are further output
    connectors ("instance.variable") declared for importers to record.

    ``parameter_sets``: ``{set name: {instance: {parameter: value}}}``, each set the
    components' values with these over them.  The first is the default: one inline
    binding per component; every further set is the unbound file ``ssv_name(name)``
    (module docstring).  None: one set named ``PARAMETER_SET``.

    The system carries OMSimulator's annotation (a fixed-step master at ``step_size``)."""
    path = Path(path)
    if parameter_sets is None:
        parameter_sets = {PARAMETER_SET: {}}
    if not parameter_sets:
        raise ValueError("parameter_sets: at least one set")
    for sname, over in parameter_sets.items():
        for inst in over:
            if inst not in components:
                raise KeyError(f"parameter set {sname!r}: no component {inst!r}")
    used_in = {c: set() for c in components}
    used_out = {c: set() for c in components}
    for o in outputs:
        c, v = o.split(".", 1)
        if c in used_out:
            used_out[c].add(v)
    for a, b in connections:
        ca, va = a.split(".", 1)
        cb, vb = b.split(".", 1)
        used_out[ca].add(va)
        used_in[cb].add(vb)

    root = ET.Element(
        _q("ssd", "SystemStructureDescription"),
        version="1.0",
        name=name,
        generationTool="nanopos-fmu (nanopos.cosim.ssp)",
    )
    desc = f"scan reference + controller + piezo axis, closed loop, fixed step {step_size!r} s"
    if len(parameter_sets) > 1:
        first, *rest = parameter_sets
        desc += (
            f"; parameter set {first} bound (the default); not bound: "
            + ", ".join(f"{r} ({ssv_name(r)})" for r in rest)
            + (
                "; jacobi: plant tau = 0, for masters that couple in Jacobi order at this step "
                "(the coupling's one-step delay is the loop delay)"
                if "jacobi" in parameter_sets
                else ""
            )
        )
    system = ET.SubElement(root, _q("ssd", "System"), name=name, description=desc)
    elements = ET.SubElement(system, _q("ssd", "Elements"))
    units = set()
    types: dict = {}  # instance -> {parameter: FMI type}
    set_values: dict = {}  # set name -> instance -> {parameter: value}
    for inst, (fmu, params) in components.items():
        fmu = Path(fmu)
        variables = {v["name"]: v for v in fmu_variables(fmu)}
        comp = ET.SubElement(
            elements,
            _q("ssd", "Component"),
            name=inst,
            type="application/x-fmu-sharedlibrary",
            source=f"resources/{fmu.name}",
        )
        conns = ET.SubElement(comp, _q("ssd", "Connectors"))
        for kind, names in (("input", sorted(used_in[inst])), ("output", sorted(used_out[inst]))):
            for vname in names:
                v = variables[vname]
                cn = ET.SubElement(conns, _q("ssd", "Connector"), name=vname, kind=kind)
                attrs = {"unit": v["unit"]} if v["unit"] else {}
                if v["unit"]:
                    units.add(v["unit"])
                ET.SubElement(cn, _q("ssc", v["type"]), **attrs)
        pvals = {k: v["start"] for k, v in variables.items() if v["causality"] == "parameter"}
        for k, val in params.items():
            if k not in pvals:
                raise KeyError(f"{fmu.name} has no parameter {k!r}")
            pvals[k] = val
        types[inst] = {k: variables[k]["type"] for k in pvals}
        for sname, over in parameter_sets.items():
            svals = dict(pvals)
            for k, val in over.get(inst, {}).items():
                if k not in svals:
                    raise KeyError(f"parameter set {sname!r}: {fmu.name} has no parameter {k!r}")
                svals[k] = val
            set_values.setdefault(sname, {})[inst] = svals
        if pvals:
            sname = next(iter(parameter_sets))  # the default: the one inline binding
            svals = set_values[sname][inst]
            pbs = ET.SubElement(comp, _q("ssd", "ParameterBindings"))
            pb = ET.SubElement(pbs, _q("ssd", "ParameterBinding"))
            ps = ET.SubElement(
                ET.SubElement(pb, _q("ssd", "ParameterValues")),
                _q("ssv", "ParameterSet"),
                version="1.0",
                name=sname,
            )
            plist = ET.SubElement(ps, _q("ssv", "Parameters"))
            for k in sorted(svals):
                v = variables[k]
                p = ET.SubElement(plist, _q("ssv", "Parameter"), name=k)
                # values in the FMU's own units (no unit attribute: nothing to convert)
                ET.SubElement(p, _q("ssv", v["type"]), value=_fmt(v["type"], svals[k]))
    cx = ET.SubElement(system, _q("ssd", "Connections"))
    for a, b in connections:
        ca, va = a.split(".", 1)
        cb, vb = b.split(".", 1)
        ET.SubElement(
            cx, _q("ssd", "Connection"), startElement=ca, startConnector=va, endElement=cb, endConnector=vb
        )
    _oms_annotation(system, step_size)
    # units of the connectors (SSP 1.0: ssd:Units after ssd:System)
    from_fmu = {}
    for _, (fmu, _) in components.items():
        md = _model_description(Path(fmu))
        ud = md.find("UnitDefinitions")
        for u in ud if ud is not None else []:
            from_fmu[u.get("name")] = u.find("BaseUnit")
    if units:
        ue = ET.SubElement(root, _q("ssd", "Units"))
        for u in sorted(units):
            un = ET.SubElement(ue, _q("ssc", "Unit"), name=u)
            bu = from_fmu.get(u)
            ET.SubElement(un, _q("ssc", "BaseUnit"), **(dict(bu.attrib) if bu is not None else {}))
    ET.SubElement(root, _q("ssd", "DefaultExperiment"), startTime="0.0", stopTime=repr(float(stop_time)))
    ET.indent(root)
    xml = ET.tostring(root, encoding="UTF-8", xml_declaration=True)

    part = path.with_suffix(".ssp.part")
    with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("SystemStructure.ssd", xml)
        for sname in list(parameter_sets)[1:]:
            zf.writestr(
                ssv_name(sname), _ssv(sname, {i: v for i, v in set_values[sname].items() if v}, types)
            )
        for _, (fmu, _) in components.items():
            zf.write(fmu, f"resources/{Path(fmu).name}")
    os.replace(part, path)
    return path


def build_closed_loop_ssps(
    fmu_dir: str | Path, dest: str | Path | None = None, quiet: bool = True
) -> list[Path]:
    """One ``<Controller>Loop.ssp`` per controller FMU present in ``fmu_dir``
    (none if the reference or the plant FMU is missing)."""
    fmu_dir = Path(fmu_dir)
    dest = Path(dest) if dest is not None else fmu_dir
    dest.mkdir(parents=True, exist_ok=True)
    if not (fmu_dir / f"{REFERENCE_FMU}.fmu").exists() or not (fmu_dir / f"{PLANT_FMU}.fmu").exists():
        return []
    out = []
    for ctrl in CONTROLLERS:
        if not (fmu_dir / f"{ctrl}.fmu").exists():
            continue
        comps, conns = closed_loop(fmu_dir, ctrl)
        name = ctrl.replace("Controller", "") + "Loop"
        p = write_ssp(dest / f"{name}.ssp", comps, conns, name=name, parameter_sets=COUPLING_SETS)
        out.append(p)
        if not quiet:
            print(f"built {p}")
    return out
