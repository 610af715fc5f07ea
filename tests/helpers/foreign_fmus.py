"""FMUs the project did not make, built by the tests into a temporary folder.

* :func:`build_pythonfmu_pid`: a pythonfmu controller that implements the published PID
  law itself (no nanopos import) under other variable names (``r``, ``r_dot``, ``meas``,
  ``cmd``; parameters ``Kp``, ``Ki``, ``Kd``, ``sens``).
* :func:`build_c_pid`: the same law as a self-contained C FMI 2.0 Co-Simulation FMU (its
  own entry points, not the project's glue), in other units (``r`` in m, ``cmd`` in mV)
  and with a ``mode`` parameter: 0 runs, 1 calls ``abort()``, 2 loops forever and 3 answers
  fmi2Error at the first step with ``t >= fail_at``.
* :func:`repackage`: an FMU with its modelDescription edited (variables renamed, units or
  capabilities changed), the binary kept.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tempfile
import uuid
import zipfile
from pathlib import Path

PY_PID = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Real


class ForeignPid(Fmi2Slave):
    """PID on sensor volts, e = r/sens - meas, backward-difference I and D."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.r = 0.0
        self.r_dot = 0.0
        self.meas = 0.0
        self.cmd = 0.0
        self.Kp = 1.5
        self.Ki = 6500.0
        self.Kd = 0.0005
        self.sens = 5.0
        self.I = 0.0
        self.e_prev = 0.0
        for name in ("r", "r_dot", "meas"):  # (pythonfmu 0.7 declares no units)
            self.register_variable(Real(name, causality=Fmi2Causality.input, start=0.0))
        self.register_variable(Real("cmd", causality=Fmi2Causality.output))
        for name in ("Kp", "Ki", "Kd", "sens"):
            self.register_variable(Real(name, causality=Fmi2Causality.parameter,
                                        variability=Fmi2Variability.tunable))

    def do_step(self, current_time, step_size):
        e = self.r / self.sens - self.meas
        self.I += step_size * e
        d = self.Kd * (e - self.e_prev) / step_size
        self.e_prev = e
        self.cmd = self.Kp * e + self.Ki * self.I + d
        return True
'''

C_PID = r"""
/* A foreign FMI 2.0 Co-Simulation PID: r [m], r_dot [m/s], meas [V] in, cmd [mV] out. */
#include <math.h>
#include <signal.h>
#include <stdlib.h>
#include <string.h>

typedef void *fmi2Component;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef const char *fmi2String;
typedef int fmi2Status;
#define OK 0
#define ERR 3
#define EXPORT __attribute__((visibility("default")))

enum { R, R_DOT, MEAS, CMD, KP, KI, KD, SENS, FAIL_AT, NREAL };
enum { MODE, NINT };

typedef struct { double x[NREAL]; int i[NINT]; double I, e_prev; } Pid;

EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }
EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean l, size_t n, const fmi2String s[])
{ (void)c; (void)l; (void)n; (void)s; return OK; }

static void defaults(Pid *p)
{
    memset(p, 0, sizeof *p);
    p->x[KP] = 1.5; p->x[KI] = 6500.0; p->x[KD] = 0.0005; p->x[SENS] = 5.0; p->x[FAIL_AT] = 1e300;
}

EXPORT fmi2Component fmi2Instantiate(fmi2String n, int type, fmi2String guid, fmi2String loc,
                                     const void *cb, fmi2Boolean vis, fmi2Boolean log)
{
    (void)n; (void)type; (void)guid; (void)loc; (void)cb; (void)vis; (void)log;
    Pid *p = calloc(1, sizeof *p);
    if (p) defaults(p);
    return p;
}
EXPORT void fmi2FreeInstance(fmi2Component c) { free(c); }
EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean a, fmi2Real b, fmi2Real t0,
                                      fmi2Boolean d, fmi2Real e)
{ (void)c; (void)a; (void)b; (void)t0; (void)d; (void)e; return OK; }
EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return OK; }
EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c) { (void)c; return OK; }
EXPORT fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return OK; }
EXPORT fmi2Status fmi2Reset(fmi2Component c) { defaults((Pid *)c); return OK; }

EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[])
{
    Pid *p = c;
    for (size_t k = 0; k < n; k++) { if (vr[k] >= NREAL) return ERR; v[k] = p->x[vr[k]]; }
    return OK;
}
EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[])
{
    Pid *p = c;
    for (size_t k = 0; k < n; k++) { if (vr[k] >= NREAL || vr[k] == CMD) return ERR; p->x[vr[k]] = v[k]; }
    return OK;
}
EXPORT fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[])
{
    Pid *p = c;
    for (size_t k = 0; k < n; k++) { if (vr[k] >= NINT) return ERR; v[k] = p->i[vr[k]]; }
    return OK;
}
EXPORT fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                 const fmi2Integer v[])
{
    Pid *p = c;
    for (size_t k = 0; k < n; k++) { if (vr[k] >= NINT) return ERR; p->i[vr[k]] = v[k]; }
    return OK;
}

EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean nsp)
{
    Pid *p = c;
    (void)nsp;
    if (t >= p->x[FAIL_AT]) {
        if (p->i[MODE] == 1) abort();
        if (p->i[MODE] == 2) { volatile int spin = 1; while (spin) { } }
        if (p->i[MODE] == 3) return ERR;
    }
    double *x = p->x;
    double e = x[R] * 1e6 / x[SENS] - x[MEAS];
    p->I += h * e;
    double d = x[KD] * (e - p->e_prev) / h;
    p->e_prev = e;
    x[CMD] = 1e3 * (x[KP] * e + x[KI] * p->I + d);
    return OK;
}

#define STUB(name, ...) EXPORT fmi2Status name(__VA_ARGS__) { return ERR; }
STUB(fmi2GetBoolean, fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[])
STUB(fmi2SetBoolean, fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[])
STUB(fmi2GetString, fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[])
STUB(fmi2SetString, fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[])
STUB(fmi2GetFMUstate, fmi2Component c, void **s)
STUB(fmi2SetFMUstate, fmi2Component c, void *s)
STUB(fmi2FreeFMUstate, fmi2Component c, void **s)
STUB(fmi2SerializedFMUstateSize, fmi2Component c, void *s, size_t *n)
STUB(fmi2SerializeFMUstate, fmi2Component c, void *s, char b[], size_t n)
STUB(fmi2DeSerializeFMUstate, fmi2Component c, const char b[], size_t n, void **s)
STUB(fmi2GetDirectionalDerivative, fmi2Component c, const fmi2ValueReference a[], size_t na,
     const fmi2ValueReference b[], size_t nb, const fmi2Real dv[], fmi2Real df[])
STUB(fmi2SetRealInputDerivatives, fmi2Component c, const fmi2ValueReference vr[], size_t n,
     const fmi2Integer o[], const fmi2Real v[])
STUB(fmi2GetRealOutputDerivatives, fmi2Component c, const fmi2ValueReference vr[], size_t n,
     const fmi2Integer o[], fmi2Real v[])
STUB(fmi2CancelStep, fmi2Component c)
STUB(fmi2GetStatus, fmi2Component c, int s, fmi2Status *v)
STUB(fmi2GetRealStatus, fmi2Component c, int s, fmi2Real *v)
STUB(fmi2GetIntegerStatus, fmi2Component c, int s, fmi2Integer *v)
STUB(fmi2GetBooleanStatus, fmi2Component c, int s, fmi2Boolean *v)
STUB(fmi2GetStringStatus, fmi2Component c, int s, fmi2String *v)
"""

C_MD = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="CPid" guid="{guid}" generationTool="a test of nanopos-fmu"
  variableNamingConvention="flat" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="CPid" canHandleVariableCommunicationStepSize="true"/>
  <UnitDefinitions>{units}</UnitDefinitions>
  <DefaultExperiment startTime="0" stepSize="5e-05"/>
  <ModelVariables>
{variables}  </ModelVariables>
  <ModelStructure>
    <Outputs><Unknown index="4"/></Outputs>
  </ModelStructure>
</fmiModelDescription>
"""


#: the C PID's variables: name, value reference, causality, type, start, unit
C_VARS = [
    ("r", 0, "input", "Real", "0", "m"),
    ("r_dot", 1, "input", "Real", "0", "m/s"),
    ("meas", 2, "input", "Real", "0", "V"),
    ("cmd", 3, "output", "Real", "0", "{cmd_unit}"),
    ("Kp", 4, "parameter", "Real", "1.5", None),
    ("Ki", 5, "parameter", "Real", "6500", None),
    ("Kd", 6, "parameter", "Real", "0.0005", None),
    ("sens", 7, "parameter", "Real", "5", None),
    ("fail_at", 8, "parameter", "Real", "1e300", None),
    ("mode", 0, "parameter", "Integer", "0", None),
]


def _c_variables(cmd_unit: str) -> str:
    rows = []
    for name, vr, caus, typ, start, unit in C_VARS:
        var = "continuous" if caus in ("input", "output") else "tunable"
        init = ' initial="exact"' if caus == "output" else ""
        u = f' unit="{unit.format(cmd_unit=cmd_unit)}"' if unit else ""
        rows.append(
            f'    <ScalarVariable name="{name}" valueReference="{vr}" causality="{caus}" '
            f'variability="{var}"{init}><{typ} start="{start}"{u}/></ScalarVariable>\n'
        )
    return "".join(rows)


def build_pythonfmu_pid(dest: Path) -> Path:
    """ForeignPid.fmu (pythonfmu) in ``dest``."""
    from pythonfmu.builder import FmuBuilder

    src = dest / "src"
    src.mkdir(parents=True, exist_ok=True)
    script = src / "foreign_pid.py"
    script.write_text(PY_PID)
    sys.path.insert(0, str(src))  # the builder imports the script to describe it
    try:
        FmuBuilder.build_FMU(
            script, dest=dest, needsExecutionTool=True, canHandleVariableCommunicationStepSize=True
        )
    finally:
        sys.path.remove(str(src))
    return dest / "ForeignPid.fmu"


def build_c_pid(dest: Path, cmd_unit: str = "mV") -> Path:
    """CPid.fmu (C, compiled here with ``-std=c99 -Wall -Wextra -Werror``) in ``dest``."""
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        raise RuntimeError("no C compiler")
    with tempfile.TemporaryDirectory(prefix="cpid_") as tmp:
        return _build_c_pid(cc, Path(tmp), Path(dest), cmd_unit)


def _build_c_pid(cc, work: Path, dest: Path, cmd_unit: str) -> Path:
    (work / "binaries" / "linux64").mkdir(parents=True, exist_ok=True)
    (work / "cpid.c").write_text(C_PID)
    subprocess.run(
        [
            cc,
            "-std=c99",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-Wno-unused-parameter",
            "-O2",
            "-ffp-contract=off",
            "-fPIC",
            "-shared",
            "-fvisibility=hidden",
            "-o",
            str(work / "binaries" / "linux64" / "CPid.so"),
            str(work / "cpid.c"),
            "-lm",
        ],
        check=True,
        capture_output=True,
    )
    units = "".join(f'<Unit name="{u}"/>' for u in sorted({"m", "m/s", "V", cmd_unit}))
    md = C_MD.format(guid="{" + str(uuid.uuid4()) + "}", units=units, variables=_c_variables(cmd_unit))
    out = dest / ("CPid.fmu" if cmd_unit == "mV" else f"CPid_{cmd_unit}.fmu")
    with zipfile.ZipFile(out, "w") as z:
        z.writestr("modelDescription.xml", md)
        z.write(work / "binaries" / "linux64" / "CPid.so", "binaries/linux64/CPid.so")
    return out


def repackage(src: Path, dest: Path, rename: dict | None = None, edit=None, drop=()) -> Path:
    """A copy of the FMU ``src`` at ``dest`` with variables renamed (``rename``: old ->
    new), its modelDescription text passed through ``edit`` and members ``drop``-ped."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            if any(item.filename.startswith(d) for d in drop):
                continue
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                text = data.decode()
                for old, new in (rename or {}).items():
                    text = re.sub(rf'name="{re.escape(old)}"', f'name="{new}"', text)
                if edit is not None:
                    text = edit(text)
                data = text.encode()
            zout.writestr(item, data)
    return dest


if __name__ == "__main__":  # python tests/helpers/foreign_fmus.py DEST: the C PID of the example
    out = build_c_pid(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("."))
    print(f"built {out}")
