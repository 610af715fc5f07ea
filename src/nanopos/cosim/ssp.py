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

No FMI calls here: the model descriptions are read as XML from the FMU
archives.  ``build_fmus.py`` calls :func:`build_closed_loop_ssps` after it has
built the FMUs.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

__all__ = ["CONTROLLERS", "LOOP_CONNECTIONS", "REFERENCE_FMU", "PLANT_FMU", "closed_loop",
           "fmu_parameters", "write_ssp", "build_closed_loop_ssps", "H"]

PARAMETER_SET = "nanopos"  # one name for every component's bound values (ecos applies one named set)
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
}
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
        out.append(dict(name=sv.get("name"), causality=sv.get("causality", "local"),
                        type=typ.tag, start=typ.get("start"), unit=typ.get("unit")))
    return out


def fmu_parameters(fmu: Path) -> dict[str, tuple[str, str]]:
    """Parameter name -> (FMI type, start value as written in the model description)."""
    return {v["name"]: (v["type"], v["start"]) for v in fmu_variables(fmu) if v["causality"] == "parameter"}


def closed_loop(fmu_dir: str | Path, controller: str, ref_params: dict | None = None,
                ctrl_params: dict | None = None, plant_params: dict | None = None):
    """(components, connections) of reference + controller + plant, in the master's format:
    ``{"ref": (path, params), "ctrl": ..., "plant": ...}`` and ``[("ref.y_ref", "ctrl.y_ref"), ...]``."""
    d = Path(fmu_dir)
    components = {
        "ref": (d / f"{REFERENCE_FMU}.fmu", dict(ref_params or {})),
        "ctrl": (d / f"{controller}.fmu", dict(ctrl_params or {})),
        "plant": (d / f"{PLANT_FMU}.fmu", dict(plant_params or {})),
    }
    return components, list(LOOP_CONNECTIONS)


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


def write_ssp(path: str | Path, components: dict, connections, name: str = "closed_loop",
              step_size: float = H, stop_time: float = 0.1, outputs=("plant.y",)) -> Path:
    """Write an SSP 1.0 package of ``components`` (instance -> (fmu path, params)) and
    ``connections`` ((out, in) pairs "instance.variable"); ``outputs`` are further output
    connectors ("instance.variable") declared for importers to record."""
    path = Path(path)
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

    root = ET.Element(_q("ssd", "SystemStructureDescription"), version="1.0", name=name,
                      generationTool="nanopos-fmu (nanopos.cosim.ssp)")
    system = ET.SubElement(root, _q("ssd", "System"), name=name,
                           description="scan reference + controller + piezo axis, closed loop, "
                                       f"fixed step {step_size!r} s")
    elements = ET.SubElement(system, _q("ssd", "Elements"))
    units = set()
    for inst, (fmu, params) in components.items():
        fmu = Path(fmu)
        variables = {v["name"]: v for v in fmu_variables(fmu)}
        comp = ET.SubElement(elements, _q("ssd", "Component"), name=inst,
                             type="application/x-fmu-sharedlibrary", source=f"resources/{fmu.name}")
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
        if pvals:
            pb = ET.SubElement(ET.SubElement(comp, _q("ssd", "ParameterBindings")),
                               _q("ssd", "ParameterBinding"))
            ps = ET.SubElement(ET.SubElement(pb, _q("ssd", "ParameterValues")), _q("ssv", "ParameterSet"),
                               version="1.0", name=PARAMETER_SET)
            plist = ET.SubElement(ps, _q("ssv", "Parameters"))
            for k in sorted(pvals):
                v = variables[k]
                p = ET.SubElement(plist, _q("ssv", "Parameter"), name=k)
                # values in the FMU's own units (no unit attribute: nothing to convert)
                ET.SubElement(p, _q("ssv", v["type"]), value=_fmt(v["type"], pvals[k]))
    cx = ET.SubElement(system, _q("ssd", "Connections"))
    for a, b in connections:
        ca, va = a.split(".", 1)
        cb, vb = b.split(".", 1)
        ET.SubElement(cx, _q("ssd", "Connection"), startElement=ca, startConnector=va,
                      endElement=cb, endConnector=vb)
    # units of the connectors (SSP 1.0: ssd:Units after ssd:System)
    from_fmu = {}
    for _, (fmu, _) in components.items():
        md = _model_description(Path(fmu))
        ud = md.find("UnitDefinitions")
        for u in (ud if ud is not None else []):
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
        for _, (fmu, _) in components.items():
            zf.write(fmu, f"resources/{Path(fmu).name}")
    os.replace(part, path)
    return path


def build_closed_loop_ssps(fmu_dir: str | Path, dest: str | Path | None = None,
                           quiet: bool = True) -> list[Path]:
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
        p = write_ssp(dest / f"{name}.ssp", comps, conns, name=name)
        out.append(p)
        if not quiet:
            print(f"built {p}")
    return out
