"""Standards compliance of every project FMU: fmpy's validator, fmutool -check of the
FMU Manipulation Toolbox, units, descriptions, default experiment, and capability
flags that are true in practice (each flag the FMU claims is exercised here or in
test_lifecycle.py)."""

from __future__ import annotations

import math
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import build_fmus
import pytest

from nanopos.cosim.fmi_host import FmuInstance

pytestmark = pytest.mark.fmu
MODELS = sorted(build_fmus.expected_fmus())  # every fmus/*/*_fmu.py, as they land
H = 5e-5

# SI base-unit exponents and factor each unit name must carry (FMI 2.0 BaseUnit)
SI = {
    "V": (dict(kg=1, m=2, s=-3, A=-1), 1.0),
    "um": (dict(m=1), 1e-6),
    "um/s": (dict(m=1, s=-1), 1e-6),
    "s": (dict(s=1), 1.0),
    "Hz": (dict(s=-1), 1.0),
}
# port name -> unit, wherever the port appears
PORT_UNITS = {
    "u": "V",
    "y_s": "V",
    "y": "um",
    "y_ref": "um",
    "dy_ref": "um/s",
    "H": "um",
    "disturbance": "um",
}


def _md(fmu: Path) -> ET.Element:
    with zipfile.ZipFile(fmu) as zf:
        return ET.fromstring(zf.read("modelDescription.xml"))


@pytest.fixture(params=MODELS)
def fmu(request, fmu_dir) -> Path:
    return fmu_dir / f"{request.param}.fmu"


def test_fmpy_validate_cli_finds_no_problem(fmu):
    out = subprocess.run(
        [sys.executable, "-m", "fmpy", "validate", str(fmu)], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stdout + out.stderr
    assert "No problems found" in out.stdout, out.stdout


def test_fmutool_check_finds_no_error(fmu):
    exe = shutil.which("fmutool") or str(Path(sys.executable).with_name("fmutool"))
    out = subprocess.run([exe, "-input", str(fmu), "-check"], capture_output=True, text=True, timeout=120)
    text = out.stdout + out.stderr
    assert out.returncode == 0, text
    assert "compliant with FMI-2.0" in text, text
    assert "No semantic error" in text, text
    assert "ERROR" not in text, text


def test_units_descriptions_default_experiment(fmu):
    md = _md(fmu)
    declared = {}
    for u in md.find("UnitDefinitions"):
        bu = u.find("BaseUnit")
        declared[u.get("name")] = (
            {
                k: int(v)
                for k, v in (bu.attrib if bu is not None else {}).items()
                if k not in ("factor", "offset")
            },
            float((bu.attrib if bu is not None else {}).get("factor", 1.0)),
        )
    for name, (exps, factor) in SI.items():
        if name in declared:
            assert declared[name][0] == exps, name
            assert declared[name][1] == factor, name  # exact decimal literals in the XML
    for sv in md.find("ModelVariables"):
        name = sv.get("name")
        assert (sv.get("description") or "").strip(), f"{name} has no description"
        typ = sv[0]
        unit = typ.get("unit")
        if unit:
            assert unit in declared, f"{name}: unit {unit} not in UnitDefinitions"
        if name in PORT_UNITS and sv.get("causality") in ("input", "output"):
            assert unit == PORT_UNITS[name], (name, unit)
    de = md.find("DefaultExperiment")
    assert float(de.get("stepSize")) == 5e-5
    assert float(de.get("startTime")) == 0.0


def test_capability_flags_are_as_built(fmu):
    cs = _md(fmu).find("CoSimulation")
    for flag, value in build_fmus.OPTIONS.items():
        assert cs.get(flag) == str(value).lower(), flag
    # pythonfmu offers no directional derivatives: the FMU must not claim them
    assert cs.get("providesDirectionalDerivative", "false") == "false"


def test_variable_step_size_is_accepted(fmu):
    """canHandleVariableCommunicationStepSize: several step sizes in one run, all OK
    and every output stays finite."""
    with FmuInstance(fmu, "varstep") as f:
        t = 0.0
        for h in (5e-5, 1e-6, 2.5e-4, 3.3e-5, 1e-3):
            f.do_step(t, h)
            t += h
        for name, v in f.vars.items():
            if v.causality == "output" and v.type == "Real":
                assert math.isfinite(f.get(name)), name


def test_serialized_state_restores_bit_identically(fmu):
    """canSerializeFMUstate: serialise after 40 steps, step on 60, deserialise, redo the 60:
    same outputs, bit for bit."""
    with FmuInstance(fmu, "serialize") as f:
        inputs = [n for n, v in f.vars.items() if v.causality == "input"]
        outputs = [n for n, v in f.vars.items() if v.causality == "output" and v.type == "Real"]

        def run(k0, n):
            rows = []
            for k in range(k0, k0 + n):
                for j, name in enumerate(inputs):
                    f.set(name, 0.1 * (j + 1) * math.sin(0.05 * k))
                f.do_step(k * H, H)
                rows.append([f.get(o) for o in outputs])
            return rows

        run(0, 40)
        st = f.fmu.getFMUstate()
        blob = f.fmu.serializeFMUstate(st)
        f.fmu.freeFMUstate(st)
        assert len(blob) > 0
        first = run(40, 60)
        st2 = f.fmu.deSerializeFMUstate(blob)
        f.fmu.setFMUstate(st2)
        f.fmu.freeFMUstate(st2)
        assert run(40, 60) == first
