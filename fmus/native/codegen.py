"""Generate the C variable table of a native FMU from its list of FMI variables.

    python fmus/native/codegen.py fmus/controller/pid_fmu.py PidController OUTDIR

For a model ``M`` it writes

* ``M_vars.h``: ``typedef struct { ... } MVars;`` with one field per FMI
  variable, named exactly as the variable (Real -> double, Integer -> int,
  Boolean -> int 0/1), ``void MVars_defaults(MVars *v)`` (the start values)
  and one ``M_VR_<name>`` enumerator per value reference;
* ``M_vars.c``: the start values and the table the glue works from
  (``vartable.h``): name, value reference, type, causality, variability,
  ``offsetof`` of the field and the declared check of a parameter, plus the
  model's GUID.

The variables come from the one declaration both twins are built from: the
module-level ``VARIABLES`` list of ``nanopos.cosim.declarations.<name>`` for the FMU
script ``fmus/*/<name>_fmu.py`` (``nanopos.declare.Port`` / ``Param``, with the
parameter checks as ``Check`` objects; ``read_declaration``; no pythonfmu needed),
in value-reference order, so the two
twins share names, value references, causalities, variabilities, start values,
units and checks.  The native modelDescription is written from the same list
(``model_description``).  ``read_fmu`` reads the variables of a built FMU instead
(for comparisons).  Start values are written with Python's ``repr`` of the
double, which the C compiler reads back to the same double.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import re
import sys
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from xml.etree import ElementTree as ET

TYPES = ("Real", "Integer", "Boolean", "String")
C_TYPES = {"Real": "double", "Integer": "int", "Boolean": "int"}
CAUSALITIES = ("parameter", "calculatedParameter", "input", "output", "local", "independent")
VARIABILITIES = ("constant", "fixed", "tunable", "discrete", "continuous")
# the parameter checks the glue applies at fmi2Set* (vartable.h: VarCheck)
CHECKS = (
    "none",
    "positive",
    "nonneg",
    "odd",
    "one_of",
    "greater",
    "at_least",
    "in_range",
    "interval",
    "zero_or_in_range",
)
C_KEYWORDS = set(
    """auto break case char const continue default do double else enum extern float for goto
if inline int long register restrict return short signed sizeof static struct switch typedef union
unsigned void volatile while _Bool _Complex _Imaginary I""".split()
)


@dataclass
class Variable:
    name: str
    vr: int
    type: str  # Real, Integer, Boolean
    causality: str
    variability: str
    start: str | None  # as written in the XML
    unit: str | None = None
    description: str = ""
    initial: str | None = None
    check: str = "none"  # one of CHECKS
    check_args: tuple = field(default_factory=tuple)


def parse_model_description(xml: str | bytes) -> tuple[ET.Element, list[Variable]]:
    root = ET.fromstring(xml)
    out = []
    for sv in root.find("ModelVariables"):
        typ = next((c for c in sv if c.tag in TYPES), None)
        if typ is None:
            raise ValueError(f"variable {sv.get('name')!r} has no type element")
        out.append(
            Variable(
                name=sv.get("name"),
                vr=int(sv.get("valueReference")),
                type=typ.tag,
                causality=sv.get("causality", "local"),
                variability=sv.get("variability", "continuous"),
                start=typ.get("start"),
                unit=typ.get("unit"),
                description=sv.get("description", ""),
                initial=sv.get("initial"),
            )
        )
    return root, out


def read_fmu(fmu: Path) -> tuple[ET.Element, list[Variable]]:
    """The modelDescription root and variables of an FMU archive (or a modelDescription.xml)."""
    fmu = Path(fmu)
    if fmu.suffix == ".xml":
        return parse_model_description(fmu.read_bytes())
    with zipfile.ZipFile(fmu) as z:
        return parse_model_description(z.read("modelDescription.xml"))


ROOT = Path(__file__).resolve().parents[2]


def declaration_module(script: Path) -> str:
    """The declaration module of an FMU script: ``fmus/<kind>/<name>_fmu.py`` is declared
    by ``nanopos.cosim.declarations.<name>``."""
    return f"nanopos.cosim.declarations.{Path(script).stem.removesuffix('_fmu')}"


def _load_declaration(script: Path):
    """Import the declaration of an FMU script (with the project's src/ importable); it
    needs no pythonfmu."""
    src = str(ROOT / "src")
    if src not in sys.path:
        sys.path.insert(0, src)
    return importlib.import_module(declaration_module(script))


def _start_text(kind: str, value) -> str:
    if kind == "boolean":
        return "true" if value else "false"
    if kind == "integer":
        return str(int(value))
    return repr(float(value))


def read_declaration(script: Path, model: str, module=None) -> tuple[dict, list[Variable]]:
    """(model info, variables) of ``model`` as its declaration module declares them (the
    module-level ``VARIABLES`` in value-reference order; ``module``: that module object,
    default the one of ``script``, :func:`declaration_module`).  The info carries the
    declared ``constraints`` and ``presets`` too."""
    mod = module if module is not None else _load_declaration(Path(script))
    from nanopos import declare as sl

    if getattr(mod, "MODEL", model) != model:
        raise ValueError(f"{script}: its declaration {mod.__name__} declares {mod.MODEL}, not {model}")
    decl = getattr(mod, "VARIABLES", None)
    if not decl:
        raise ValueError(f"{mod.__name__}: no module-level VARIABLES declaration")
    out = []
    for vr, d in enumerate(decl):
        typ = {"real": "Real", "integer": "Integer", "boolean": "Boolean"}[d.kind]
        if isinstance(d, sl.Port):
            causality = d.causality
            variability = "continuous" if d.kind == "real" else "discrete"
            check, args, initial = "none", (), "exact" if causality == "output" else None
        else:
            causality, variability, initial = "parameter", "fixed", None
            c = d.check
            if c is not None and not isinstance(c, sl.Check):
                raise ValueError(f"{script}: parameter {d.name}: check {c!r} is not a Check object")
            check, args = (c.kind, tuple(float(a) for a in c.args)) if c is not None else ("none", ())
        out.append(
            Variable(
                name=d.name,
                vr=vr,
                type=typ,
                causality=causality,
                variability=variability,
                start=_start_text(d.kind, d.start),
                unit=d.unit,
                description=d.description,
                initial=initial,
                check=check,
                check_args=args,
            )
        )
    info = dict(
        model=model,
        description=getattr(mod, "DESCRIPTION", ""),
        author=sl.AUTHOR,
        license=sl.LICENSE,
        version=sl.VERSION,
        default_experiment=sl.DEFAULT_EXPERIMENT,
        units={u: sl.UNITS[u] for u in sorted({v.unit for v in out if v.unit})},
        constraints=list(getattr(mod, "CONSTRAINTS", ())),
        presets=getattr(mod, "PRESETS", None),
    )
    return info, out


LOG_CATEGORIES = [
    ("logStatusWarning", "Log messages with fmi2Warning status."),
    ("logStatusDiscard", "Log messages with fmi2Discard status."),
    ("logStatusError", "Log messages with fmi2Error status."),
    ("logStatusFatal", "Log messages with fmi2Fatal status."),
    ("logAll", "Log all messages."),
]


def model_description(
    info: dict, variables: list[Variable], guid: str, c_files: list[str], tool: str
) -> bytes:
    """The native FMU's modelDescription.xml, from the declaration."""
    root = ET.Element(
        "fmiModelDescription",
        fmiVersion="2.0",
        modelName=info["model"],
        guid=guid,
        description=info["description"],
        author=info["author"],
        license=info["license"],
        version=info["version"],
        generationTool=tool,
        variableNamingConvention="structured",
        numberOfEventIndicators="0",
    )
    cs = ET.SubElement(root, "CoSimulation")
    for key, val in (
        ("modelIdentifier", info["model"]),
        ("needsExecutionTool", "false"),
        ("canHandleVariableCommunicationStepSize", "true"),
        ("canInterpolateInputs", "false"),
        ("maxOutputDerivativeOrder", "0"),
        ("canRunAsynchronuously", "false"),
        ("canBeInstantiatedOnlyOncePerProcess", "false"),
        ("canNotUseMemoryManagementFunctions", "false"),
        ("canGetAndSetFMUstate", "true"),
        ("canSerializeFMUstate", "true"),
        ("providesDirectionalDerivative", "false"),
    ):
        cs.set(key, val)
    sf = ET.SubElement(cs, "SourceFiles")
    for name in c_files:
        ET.SubElement(sf, "File", name=name)
    if info["units"]:
        ud = ET.SubElement(root, "UnitDefinitions")
        for name, base in info["units"].items():
            u = ET.SubElement(ud, "Unit", name=name)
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
        sv = ET.SubElement(mv, "ScalarVariable", **attrs)
        t = ET.SubElement(sv, v.type, start=v.start)
        if v.unit:
            t.set("unit", v.unit)
    ms = ET.SubElement(root, "ModelStructure")
    outs = ET.SubElement(ms, "Outputs")
    for i, v in enumerate(variables, start=1):
        if v.causality == "output":
            # outputs change in fmi2DoStep only: no direct dependency on an input
            ET.SubElement(outs, "Unknown", index=str(i), dependencies="")
    ET.indent(root, space="\t")
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8") + b"\n"


def check_variables(model: str, variables: list[Variable]) -> None:
    """What the C side relies on: C identifiers, value references 0..n-1 in order."""
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", model):
        raise ValueError(f"model name {model!r} is not a C identifier")
    for i, v in enumerate(variables):
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", v.name) or v.name in C_KEYWORDS:
            raise ValueError(f"{model}: variable name {v.name!r} cannot be a C struct field")
        if v.vr != i:
            raise ValueError(
                f"{model}: variable {v.name!r} has value reference {v.vr}, expected {i} "
                "(the glue indexes the table by value reference)"
            )
        if v.type not in C_TYPES:
            raise ValueError(f"{model}: variable {v.name!r} of type {v.type} is not supported")
        if v.causality not in CAUSALITIES or v.variability not in VARIABILITIES:
            raise ValueError(
                f"{model}: variable {v.name!r}: causality {v.causality!r} / variability {v.variability!r}"
            )
        if v.check not in CHECKS:
            raise ValueError(f"{model}: variable {v.name!r}: unknown check {v.check!r}")


def c_start(v: Variable) -> str:
    if v.type == "Real":
        x = float(v.start) if v.start is not None else 0.0
        text = repr(x)
        if text in ("inf", "-inf", "nan"):
            raise ValueError(f"variable {v.name}: start {v.start!r} is not finite")
        return text if any(ch in text for ch in ".en") else text + ".0"
    if v.type == "Integer":
        n = int(v.start) if v.start is not None else 0
        if not -(2**31) <= n < 2**31:
            raise ValueError(f"variable {v.name}: start {n} is not an int32")
        return str(n)
    s = (v.start or "false").strip().lower()
    if s not in ("true", "false", "1", "0"):
        raise ValueError(f"variable {v.name}: Boolean start {v.start!r}")
    return "1" if s in ("true", "1") else "0"


def c_string(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


def model_guid(model: str, variables: list[Variable], salt: bytes = b"") -> str:
    """A GUID (8-4-4-4-12 hex) that changes with the variables and the given sources digest."""
    h = hashlib.sha256(model.encode())
    for v in variables:
        h.update(
            repr(
                (v.name, v.vr, v.type, v.causality, v.variability, v.start, v.unit, v.check, v.check_args)
            ).encode()
        )
    h.update(salt)
    x = h.hexdigest()
    return f"{{{x[0:8]}-{x[8:12]}-{x[12:16]}-{x[16:20]}-{x[20:32]}}}"


def _kinds(variables: list[Variable]) -> dict:
    return {v.name: {"Real": "real", "Integer": "integer", "Boolean": "boolean"}[v.type] for v in variables}


def _c_presets(model: str, variables: list[Variable], presets) -> list[str]:
    """``<Model>Vars_presets``: the parameters as the model uses them (the declared preset
    tables applied to a copy)."""
    params = {v.name: v for v in variables if v.causality == "parameter"}
    out = [f"void {model}Vars_presets(const {model}Vars *v, {model}Vars *out)", "{", "    *out = *v;"]
    if presets is not None:
        sel = params.get(presets.selector)
        if sel is None or sel.type != "Integer":
            raise ValueError(f"{model}: preset selector {presets.selector!r} is not an Integer parameter")
        for code, table in sorted(presets.tables.items()):
            out.append(f"    if (v->{presets.selector} == {int(code)}) {{")
            for name, value in table.items():
                var = params.get(name)
                if var is None:
                    raise ValueError(f"{model}: preset {code} sets {name!r}, not a parameter")
                if name == presets.selector:
                    raise ValueError(f"{model}: preset {code} sets its own selector {name!r}")
                lit = c_start(Variable(name, 0, var.type, "parameter", "fixed", _preset_text(var, value)))
                out.append(f"        out->{name} = {lit};")
            out.append("    }")
    out += ["}", ""]
    return out


def _preset_text(var: Variable, value) -> str:
    if var.type == "Boolean":
        return "true" if value else "false"
    if var.type == "Integer":
        if float(value) != int(value):
            raise ValueError(f"preset value {value!r} of Integer parameter {var.name} is not an integer")
        return str(int(value))
    return repr(float(value))


def _c_constraints(model: str, variables: list[Variable], constraints) -> list[str]:
    """``model_constraints`` (vartable.h): the declared constraints in their order, on the
    values after the presets, with the messages of nanopos.declare.Constraint."""
    params = {v.name for v in variables if v.causality == "parameter"}
    kinds = _kinds(variables)
    for c in constraints:
        missing = c.names() - params
        if missing:
            raise ValueError(f"{model}: constraint {c.expr!r} reads {sorted(missing)}, not parameters")
    out = ["const char *model_constraints(const void *vars, char *buf, size_t n)", "{"]
    if not constraints:
        out += ["    (void)vars;", "    (void)buf;", "    (void)n;", "    return NULL;", "}", ""]
        return out
    out += [
        f"    {model}Vars e;",
        f"    {model}Vars_presets((const {model}Vars *)vars, &e);",
        '    if (n == 0) return "";',
        "    buf[0] = '\\0';",
    ]
    for c in constraints:
        cond, when, pieces = c.c_parts(lambda name: f"e.{name}", kinds)
        test = f"!{cond}" if when is None else f"{when} && !{cond}"
        out.append(f"    if ({test}) {{  /* {_c_comment(c.expr)} */")
        for kind, text, spec in pieces:
            if kind == "text":
                out.append(f"        vt_append_text(buf, n, {c_string(text)});")
            elif kind == "spec":
                out.append(f"        vt_append_format(buf, n, {c_string('%' + spec)}, {text});")
            else:
                typ = "VT_REAL" if kind == "real" else "VT_INTEGER"
                out.append(f"        vt_append_value(buf, n, {typ}, {text});")
        out += ["        return buf;", "    }"]
    out += ["    return NULL;", "}", ""]
    return out


def _c_comment(text: str) -> str:
    return text.replace("*/", "* /")


def generate(
    model: str, variables: list[Variable], guid: str, constraints=(), presets=None
) -> tuple[str, str]:
    """(<Model>_vars.h, <Model>_vars.c) source texts: the struct, the start values, the
    variable table, the preset tables (``<Model>Vars_presets``) and the constraints
    (``model_constraints``) of the declaration."""
    check_variables(model, variables)
    guard = f"NANOPOS_{model.upper()}_VARS_H"
    h = [
        f"/* generated by fmus/native/codegen.py from the FMI variables of {model}: do not edit */",
        f"#ifndef {guard}",
        f"#define {guard}",
        "",
        "typedef struct {",
    ]
    for v in variables:
        h.append(
            f"    {C_TYPES[v.type]} {v.name};  /* vr {v.vr}, {v.causality} {v.type}"
            + (f" [{v.unit}]" if v.unit else "")
            + " */"
        )
    h += [
        f"}} {model}Vars;",
        "",
        "/* the start values of every variable */",
        f"void {model}Vars_defaults({model}Vars *v);",
        "",
        "/* v with the declared preset tables applied (the parameters as the model uses them) */",
        f"void {model}Vars_presets(const {model}Vars *v, {model}Vars *out);",
        "",
        "enum {",
    ]
    h += [f"    {model}_VR_{v.name} = {v.vr}," for v in variables]
    h += [f"    {model}_N_VARS = {len(variables)}", "};", "", "#endif", ""]

    c = [
        f"/* generated by fmus/native/codegen.py from the FMI variables of {model}: do not edit */",
        '#include "fmu_visibility.h"',
        "#include <stddef.h>",
        '#include "vartable.h"',
        f'#include "{model}_vars.h"',
        "",
        f"void {model}Vars_defaults({model}Vars *v)",
        "{",
    ]
    c += [f"    v->{v.name} = {c_start(v)};" for v in variables]
    c += ["}", "", f"const char MODEL_GUID[] = {c_string(guid)};", "", "const VarInfo MODEL_VARS[] = {"]
    for v in variables:
        args = ", ".join(repr(float(a)) for a in v.check_args) or "0.0"
        c.append(
            f"    {{{c_string(v.name)}, {v.vr}u, VT_{v.type.upper()}, "
            f"VC_{_snake(v.causality).upper()}, VV_{v.variability.upper()}, "
            f"offsetof({model}Vars, {v.name}), CHECK_{v.check.upper()}, {len(v.check_args)}, "
            f"{{{args}}}}},"
        )
    c += [
        "};",
        "",
        f"const size_t MODEL_N_VARS = {len(variables)};",
        "",
        f"/* the glue needs the model struct to start with {model}Vars */",
        f"const size_t MODEL_VARS_SIZE = sizeof({model}Vars);",
        "",
    ]
    c += _c_presets(model, variables, presets)
    c += _c_constraints(model, variables, list(constraints))
    for v in variables:
        if len(v.check_args) > 8:
            raise ValueError(f"{model}: variable {v.name}: more than 8 check arguments")
    return "\n".join(h), "\n".join(c)


def _snake(s: str) -> str:
    return re.sub(r"(?<!^)([A-Z])", r"_\1", s)


def write(
    model: str, variables: list[Variable], outdir: Path, guid: str, constraints=(), presets=None
) -> list[Path]:
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    htext, ctext = generate(model, variables, guid, constraints, presets)
    paths = [outdir / f"{model}_vars.h", outdir / f"{model}_vars.c"]
    paths[0].write_text(htext)
    paths[1].write_text(ctext)
    return paths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("script", type=Path, help="an FMU script fmus/*/*_fmu.py")
    ap.add_argument("model", help="its FMU class (the model name)")
    ap.add_argument("outdir", type=Path)
    args = ap.parse_args(argv)
    model = args.model
    info, variables = read_declaration(args.script, model)
    for p in write(
        model, variables, args.outdir, model_guid(model, variables), info["constraints"], info["presets"]
    ):
        print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
