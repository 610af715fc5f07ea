"""Generate the C variable table of a native FMU from its list of FMI variables.

    python fmus/native/codegen.py build/fmus/PidController.fmu OUTDIR

For a model ``M`` it writes

* ``M_vars.h``: ``typedef struct { ... } MVars;`` with one field per FMI
  variable, named exactly as the variable (Real -> double, Integer -> int,
  Boolean -> int 0/1), ``void MVars_defaults(MVars *v)`` (the start values)
  and one ``M_VR_<name>`` enumerator per value reference;
* ``M_vars.c``: the start values and the table the glue works from
  (``vartable.h``): name, value reference, type, causality, variability,
  ``offsetof`` of the field and the declared check of a parameter, plus the
  model's GUID.

The variables come from a pythonfmu modelDescription.xml (``read_fmu``) so the
two twins share names, value references, causalities, variabilities, start
values and units.  Start values are written with Python's ``repr`` of the
parsed double, which the C compiler reads back to the same double.
"""

from __future__ import annotations

import argparse
import hashlib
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
CHECKS = ("none", "positive", "nonneg", "odd", "one_of", "greater", "at_least")
C_KEYWORDS = set("""auto break case char const continue default do double else enum extern float for goto
if inline int long register restrict return short signed sizeof static struct switch typedef union
unsigned void volatile while _Bool _Complex _Imaginary I""".split())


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
        out.append(Variable(
            name=sv.get("name"), vr=int(sv.get("valueReference")), type=typ.tag,
            causality=sv.get("causality", "local"), variability=sv.get("variability", "continuous"),
            start=typ.get("start"), unit=typ.get("unit"), description=sv.get("description", ""),
            initial=sv.get("initial")))
    return root, out


def read_fmu(fmu: Path) -> tuple[ET.Element, list[Variable]]:
    """The modelDescription root and variables of an FMU archive (or a modelDescription.xml)."""
    fmu = Path(fmu)
    if fmu.suffix == ".xml":
        return parse_model_description(fmu.read_bytes())
    with zipfile.ZipFile(fmu) as z:
        return parse_model_description(z.read("modelDescription.xml"))


def check_variables(model: str, variables: list[Variable]) -> None:
    """What the C side relies on: C identifiers, value references 0..n-1 in order."""
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", model):
        raise ValueError(f"model name {model!r} is not a C identifier")
    for i, v in enumerate(variables):
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", v.name) or v.name in C_KEYWORDS:
            raise ValueError(f"{model}: variable name {v.name!r} cannot be a C struct field")
        if v.vr != i:
            raise ValueError(f"{model}: variable {v.name!r} has value reference {v.vr}, expected {i} "
                             "(the glue indexes the table by value reference)")
        if v.type not in C_TYPES:
            raise ValueError(f"{model}: variable {v.name!r} of type {v.type} is not supported")
        if v.causality not in CAUSALITIES or v.variability not in VARIABILITIES:
            raise ValueError(f"{model}: variable {v.name!r}: causality {v.causality!r} / "
                             f"variability {v.variability!r}")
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
        if not -2**31 <= n < 2**31:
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
        h.update(repr((v.name, v.vr, v.type, v.causality, v.variability, v.start, v.unit,
                       v.check, v.check_args)).encode())
    h.update(salt)
    x = h.hexdigest()
    return f"{{{x[0:8]}-{x[8:12]}-{x[12:16]}-{x[16:20]}-{x[20:32]}}}"


def generate(model: str, variables: list[Variable], guid: str) -> tuple[str, str]:
    """(<Model>_vars.h, <Model>_vars.c) source texts."""
    check_variables(model, variables)
    guard = f"NANOPOS_{model.upper()}_VARS_H"
    h = [f"/* generated by fmus/native/codegen.py from the FMI variables of {model}: do not edit */",
         f"#ifndef {guard}", f"#define {guard}", "",
         "typedef struct {"]
    for v in variables:
        h.append(f"    {C_TYPES[v.type]} {v.name};  /* vr {v.vr}, {v.causality} {v.type}"
                 + (f" [{v.unit}]" if v.unit else "") + " */")
    h += [f"}} {model}Vars;", "",
          f"/* the start values of every variable */",
          f"void {model}Vars_defaults({model}Vars *v);", "",
          "enum {"]
    h += [f"    {model}_VR_{v.name} = {v.vr}," for v in variables]
    h += [f"    {model}_N_VARS = {len(variables)}", "};", "", "#endif", ""]

    c = [f"/* generated by fmus/native/codegen.py from the FMI variables of {model}: do not edit */",
         "#include <stddef.h>", '#include "vartable.h"', f'#include "{model}_vars.h"', "",
         f"void {model}Vars_defaults({model}Vars *v)", "{"]
    c += [f"    v->{v.name} = {c_start(v)};" for v in variables]
    c += ["}", "", f"const char MODEL_GUID[] = {c_string(guid)};", "",
          "const VarInfo MODEL_VARS[] = {"]
    for v in variables:
        args = ", ".join(repr(float(a)) for a in v.check_args) or "0.0"
        c.append(f"    {{{c_string(v.name)}, {v.vr}u, VT_{v.type.upper()}, "
                 f"VC_{_snake(v.causality).upper()}, VV_{v.variability.upper()}, "
                 f"offsetof({model}Vars, {v.name}), CHECK_{v.check.upper()}, {len(v.check_args)}, "
                 f"{{{args}}}}},")
    c += ["};", "", f"const size_t MODEL_N_VARS = {len(variables)};", "",
          f"/* the glue needs the model struct to start with {model}Vars */",
          f"const size_t MODEL_VARS_SIZE = sizeof({model}Vars);", ""]
    for v in variables:
        if len(v.check_args) > 8:
            raise ValueError(f"{model}: variable {v.name}: more than 8 check arguments")
    return "\n".join(h), "\n".join(c)


def _snake(s: str) -> str:
    return re.sub(r"(?<!^)([A-Z])", r"_\1", s)


def write(model: str, variables: list[Variable], outdir: Path, guid: str) -> list[Path]:
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    htext, ctext = generate(model, variables, guid)
    paths = [outdir / f"{model}_vars.h", outdir / f"{model}_vars.c"]
    paths[0].write_text(htext)
    paths[1].write_text(ctext)
    return paths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("fmu", type=Path, help="a pythonfmu FMU (or its modelDescription.xml)")
    ap.add_argument("outdir", type=Path)
    args = ap.parse_args(argv)
    root, variables = read_fmu(args.fmu)
    model = root.find("CoSimulation").get("modelIdentifier")
    for p in write(model, variables, args.outdir, model_guid(model, variables)):
        print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
