"""The native FMUs' FMI glue (fmus/native/common/fmi2_glue.c) and build: what the
archive holds, the FMI 2.0 state machine call by call, refused arguments, FMU
states, memory over 10,000 instantiate/free cycles, standards checkers.

The glue is one file shared by every model, so the call-by-call tests drive the
native PidController (inputs, an output, Real and Boolean parameters) and
ScanReference (Integer parameters, no inputs) through a raw ctypes binding
(native_helpers.Raw: every call answers its status, the logger keeps every
message); the archive checks run for every native model built.
"""

from __future__ import annotations

import ctypes
import math
import random
import re
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from native_helpers import (
    DISCARD,
    ERROR,
    OK,
    SIGNATURES,
    H,
    NativeLib,
    Raw,
    model_variables,
    native_dir,
    native_fmu,
    python_fmu,
)
from san_build import build_host, build_sanitized

pytestmark = pytest.mark.fmu
ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "fmus" / "native"))
import build_native  # noqa: E402

MODELS = build_native.models()
NAN, INF = math.nan, math.inf


@pytest.fixture(scope="module")
def pid_lib():
    return NativeLib(native_fmu("PidController"))


@pytest.fixture(scope="module")
def ref_lib():
    return NativeLib(native_fmu("ScanReference"))


@pytest.fixture
def pid(pid_lib):
    r = Raw(pid_lib)
    assert r.c, r.messages()
    yield r
    r.free()


def running(lib, params=None, n=0):
    """A Raw instance after initialisation and n steps of the PID stimulus."""
    r = Raw(lib)
    r.start(params)
    for k in range(n):
        step(r, k)
    return r


def step(r, k, h=H):
    if "y_s" in r.lib.vars:
        assert r.set_real(y_ref=10.0 * math.sin(2 * math.pi * 50 * k * h), y_s=0.3 * k * h * 1e3) == OK
    st = r.DoStep(k * h, h, 1)
    assert st == OK, r.messages()


# ---- the archive -----------------------------------------------------------------------
@pytest.mark.parametrize("model", MODELS)
def test_archive_has_binary_sources_and_description(model):
    fmu = native_fmu(model)
    with zipfile.ZipFile(fmu) as z:
        names = set(z.namelist())
        root = ET.fromstring(z.read("modelDescription.xml"))
    assert f"binaries/linux64/{model}.so" in names
    cs = root.find("CoSimulation")
    assert cs.get("modelIdentifier") == model
    assert cs.get("needsExecutionTool") == "false"
    assert cs.get("canGetAndSetFMUstate") == "true" and cs.get("canSerializeFMUstate") == "true"
    listed = sorted(f.get("name") for f in cs.find("SourceFiles"))
    shipped = sorted(n[len("sources/") :] for n in names if n.startswith("sources/") and n.endswith(".c"))
    assert listed == shipped and "fmi2_glue.c" in listed and f"{model}_vars.c" in listed
    assert not any(n.startswith("resources/") for n in names)  # no Python inside


@pytest.mark.parametrize("model", MODELS)
def test_same_variables_as_the_pythonfmu_twin(model):
    """Both modelDescriptions come from the script's VARIABLES: the same name, value
    reference, type, causality, variability, initial, unit, description and start (the
    start exactly: both write the shortest exact repr; build_fmus.settle_model_description
    rewrites pythonfmu's 15 significant digits)."""
    nat, py = model_variables(native_fmu(model)), model_variables(python_fmu(model))
    assert [v["name"] for v in nat] == [v["name"] for v in py]
    for a, b in zip(nat, py, strict=True):
        assert a == b


@pytest.mark.parametrize("model", MODELS)
def test_binary_needs_libc_and_libm_only(model, tmp_path):
    with zipfile.ZipFile(native_fmu(model)) as z:
        lib = tmp_path / f"{model}.so"
        lib.write_bytes(z.read(f"binaries/linux64/{model}.so"))
    undefined = build_native.undefined_symbols(lib)
    assert undefined and not [s for s in undefined if re.search(r"^_?Py|python", s, re.I)]
    if shutil.which("objdump"):
        needed = re.findall(
            r"NEEDED\s+(\S+)",
            subprocess.run(["objdump", "-p", str(lib)], capture_output=True, text=True).stdout,
        )
        assert needed and all(re.match(r"lib(c|m)\.so", n) for n in needed), needed
    exported = subprocess.run(
        ["nm", "-D", "--defined-only", str(lib)], capture_output=True, text=True
    ).stdout.split()
    funcs = sorted(s for s in exported if s.startswith("fmi2"))
    assert funcs == sorted(SIGNATURES)  # the 34 FMI 2.0 Co-Simulation functions, only those global
    assert "MODEL_INTERFACE" not in exported and "model_log" not in exported


@pytest.mark.parametrize("model", MODELS)
def test_fmpy_validate_finds_no_problem(model):
    r = subprocess.run(
        [sys.executable, "-m", "fmpy", "validate", str(native_fmu(model))],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0 and "No problems found" in r.stdout, r.stdout + r.stderr


@pytest.mark.parametrize("model", MODELS)
def test_fmutool_check_finds_no_error(model):
    exe = shutil.which("fmutool") or str(Path(sys.executable).with_name("fmutool"))
    if not Path(exe).exists():
        pytest.skip("fmutool is not installed")
    r = subprocess.run(
        [exe, "-input", str(native_fmu(model)), "-check"], capture_output=True, text=True, timeout=120
    )
    out = r.stdout + r.stderr
    assert r.returncode == 0, out
    assert "No semantic error" in out and "compliant with FMI-2.0" in out, out
    assert not re.search(r"\bERROR\b", out), out


def test_shipped_sources_compile_into_a_working_binary(tmp_path):
    """An importer on another platform compiles sources/*.c: do it here and run it."""
    fmu = native_fmu("PidController")
    with zipfile.ZipFile(fmu) as z:
        z.extractall(tmp_path)
    src = tmp_path / "sources"
    out = tmp_path / "binaries" / "linux64" / "PidController.so"
    subprocess.run(
        [
            "gcc",
            "-std=c99",
            "-O2",
            "-fPIC",
            "-shared",
            "-I",
            str(src),
            *map(str, sorted(src.glob("*.c"))),
            "-o",
            str(out),
            "-lm",
        ],
        check=True,
    )
    lib = NativeLib.__new__(NativeLib)
    ref = NativeLib(fmu)
    lib.md, lib.guid, lib.model, lib.vars, lib.dir = ref.md, ref.guid, ref.model, ref.vars, tmp_path
    lib.dll = ctypes.CDLL(str(out))
    for name, (res, args) in SIGNATURES.items():
        f = getattr(lib.dll, name)
        f.restype, f.argtypes = res, args
    a, b = running(lib, n=20), running(ref, n=20)
    assert a.get_real("u") == b.get_real("u")
    a.free(), b.free()


# ---- instantiation ---------------------------------------------------------------------
def test_instantiate_refuses_bad_arguments_without_crashing(pid_lib):
    bad_guid = Raw(pid_lib, guid="{00000000-0000-0000-0000-000000000000}")
    assert not bad_guid.c and "GUID" in bad_guid.messages()
    me = Raw(pid_lib, fmu_type=0)
    assert not me.c and "Co-Simulation only" in me.messages()
    assert pid_lib.dll.fmi2Instantiate(b"x", 1, pid_lib.guid.encode(), b"", None, 0, 0) is None
    assert pid_lib.dll.fmi2Instantiate(b"x", 1, None, None, ctypes.byref(me.callbacks), 0, 0) is None
    # a missing or empty resource location is fine (the native models need no resources)
    c = pid_lib.dll.fmi2Instantiate(None, 1, pid_lib.guid.encode(), None, ctypes.byref(me.callbacks), 0, 0)
    assert c
    pid_lib.dll.fmi2FreeInstance(c)
    assert me.outstanding == 0
    assert pid_lib.dll.fmi2GetVersion() == b"2.0" and pid_lib.dll.fmi2GetTypesPlatform() == b"default"


def test_a_null_component_answers_error(pid_lib):
    d = pid_lib.dll
    assert d.fmi2DoStep(None, 0.0, H, 1) == ERROR
    assert d.fmi2Terminate(None) == ERROR
    d.fmi2FreeInstance(None)


# ---- the state machine -----------------------------------------------------------------
def _vr(r, name):
    return (ctypes.c_uint * 1)(r.lib.vr(name))


def forbidden(r, call: str):
    """Run one FMI call by name with valid arguments (the state is what is wrong)."""
    vr, out = _vr(r, "u"), (ctypes.c_double * 1)()
    return {
        "SetupExperiment": lambda: r.SetupExperiment(0, 0.0, 0.0, 0, 0.0),
        "EnterInitializationMode": r.EnterInitializationMode,
        "ExitInitializationMode": r.ExitInitializationMode,
        "Terminate": r.Terminate,
        "DoStep": lambda: r.DoStep(0.0, H, 1),
        "GetReal": lambda: r.GetReal(vr, 1, out),
        "SetReal": lambda: r.set_real(y_s=0.1),
        "GetStatus": lambda: r.GetStatus(0, ctypes.byref(ctypes.c_int())),
        "CancelStep": r.CancelStep,
    }[call]()


FORBIDDEN = {
    "instantiated": ["ExitInitializationMode", "Terminate", "DoStep", "GetReal", "GetStatus", "CancelStep"],
    "initialization mode": [
        "SetupExperiment",
        "EnterInitializationMode",
        "Terminate",
        "DoStep",
        "GetStatus",
        "CancelStep",
    ],
    "step complete": ["SetupExperiment", "EnterInitializationMode", "ExitInitializationMode", "CancelStep"],
    "terminated": [
        "SetupExperiment",
        "EnterInitializationMode",
        "ExitInitializationMode",
        "Terminate",
        "DoStep",
        "SetReal",
        "CancelStep",
    ],
}


def _to_state(r, state):
    if state == "instantiated":
        return
    assert r.SetupExperiment(0, 0.0, 0.0, 0, 0.0) == OK
    assert r.EnterInitializationMode() == OK
    if state == "initialization mode":
        return
    assert r.ExitInitializationMode() == OK
    if state == "terminated":
        assert r.Terminate() == OK


@pytest.mark.parametrize("state,call", [(s, c) for s, calls in FORBIDDEN.items() for c in calls])
def test_a_forbidden_call_answers_error_and_changes_nothing(pid_lib, state, call):
    r = Raw(pid_lib)
    _to_state(r, state)
    n = len(r.logs)
    # fmi2DoStep outside stepComplete: fmi2Discard, as every refused step (docs/drop-in.md
    # "One error table"); every other forbidden call fmi2Error
    assert forbidden(r, call) == (DISCARD if call == "DoStep" else ERROR)
    msg = r.logs[n][2] if len(r.logs) > n else ""
    assert f"fmi2{call}" in msg and state in msg, msg
    # the instance goes on as if the call had not been made
    if state == "instantiated":
        r.start()
    elif state == "initialization mode":
        assert r.ExitInitializationMode() == OK
    if state in ("instantiated", "initialization mode", "step complete"):
        step(r, 0)
        step(r, 1)
    else:
        assert r.get_real("u")[0] == OK
        assert r.Reset() == OK
        r.start()
        step(r, 0)
    r.free()


def test_lifecycle_with_reset_repeats_bit_for_bit(pid_lib):
    r = Raw(pid_lib)
    runs = []
    for _ in range(3):
        r.start(dict(KP=1.1))
        for k in range(30):
            step(r, k)
        runs.append(r.get_real("u")[1])
        assert r.Terminate() == OK and r.Reset() == OK
    assert runs[0] == runs[1] == runs[2]
    r.free()
    assert r.outstanding == 0


@pytest.mark.parametrize(
    "t,h,what",
    [
        (NAN, H, "currentCommunicationPoint"),
        (INF, H, "currentCommunicationPoint"),
        (-H, H, "currentCommunicationPoint"),
        (2 * H, H, "currentCommunicationPoint"),
        (1e-6 * H, H, "currentCommunicationPoint"),
        (0.0, 0.0, "communicationStepSize"),
        (0.0, -H, "communicationStepSize"),
        (0.0, NAN, "communicationStepSize"),
        (0.0, INF, "communicationStepSize"),
    ],
)
def test_bad_step_times_are_refused_and_change_nothing(pid_lib, t, h, what):
    """fmi2Discard, the values untouched, the instance in stepFailed (FMI 2.0): a state
    taken before the step brings it back, and it goes on as if the call had not been made."""
    a, b = running(pid_lib, n=10), running(pid_lib, n=10)
    assert a.set_real(y_ref=1.0, y_s=0.1) == OK
    saved = a.get_state()
    u = a.get_real("u")
    t_ = 10 * H + t if math.isfinite(t) and what == "currentCommunicationPoint" else t
    if what == "communicationStepSize":
        t_ = 10 * H
    assert a.DoStep(t_, h, 1) == DISCARD
    assert what in a.last()
    assert a.get_real("u") == u
    assert a.DoStep(10 * H, H, 1) == DISCARD and "step failed" in a.last()
    assert a.SetFMUstate(saved) == OK and a.free_state(saved) == OK
    step(a, 10)
    step(b, 10)
    assert a.get_real("u") == b.get_real("u")
    a.free(), b.free()


def test_accumulated_time_within_the_tolerance_is_accepted(pid_lib):
    r = running(pid_lib)
    t = 0.0
    for _ in range(1000):  # t accumulated: off t0 + k*h by up to ~1e-16 relative per step
        assert r.set_real(y_s=0.01) == OK
        assert r.DoStep(t, H, 1) == OK, r.messages()
        t += H
    v = ctypes.c_double()
    assert r.GetRealStatus(2, ctypes.byref(v)) == OK  # fmi2LastSuccessfulTime
    assert v.value == t
    r.free()


@pytest.mark.parametrize("value", [NAN, INF, -INF])
def test_a_non_finite_input_is_discarded_with_the_state_untouched(pid_lib, value):
    a, b = running(pid_lib, n=10), running(pid_lib, n=10)
    saved = a.get_state()
    u_before = a.get_real("u")
    assert a.set_real(y_s=value) == OK  # inputs are checked at the step
    assert a.DoStep(10 * H, H, 1) == DISCARD
    assert re.search(r"input y_s = (nan|inf|-inf) is not finite", a.last(), re.I), a.last()
    assert a.get_real("u") == u_before  # outputs untouched
    st = ctypes.c_int()
    assert a.GetStatus(0, ctypes.byref(st)) == OK and st.value == DISCARD
    # step failed: FMI 2.0 allows only terminate, get, state restore, reset, free
    assert a.DoStep(10 * H, H, 1) == DISCARD and "step failed" in a.last()
    assert a.set_real(y_s=0.1) == ERROR
    assert a.SetFMUstate(saved) == OK  # back to the state before the discarded step
    step(a, 10)
    step(b, 10)
    assert a.get_real("u") == b.get_real("u")
    a.free_state(saved)
    a.free(), b.free()


def test_a_step_that_would_give_a_non_finite_output_is_discarded(pid_lib):
    r = running(pid_lib, n=5)
    u = r.get_real("u")
    assert r.set_real(y_s=-1e308, y_ref=0.0) == OK  # KP*e overflows: the Python twin answers u = inf
    assert r.DoStep(5 * H, H, 1) == DISCARD
    assert "not finite" in r.messages() and r.get_real("u") == u
    assert r.Terminate() == OK
    r.free()


def test_ppfi_tiny_step_is_held_not_poisoning_later_steps():
    lib = NativeLib(native_fmu("PpfiController"))
    a, b = running(lib, n=5), running(lib, n=5)
    s = a.get_state()
    u = a.get_real("u")
    # (2/h)^2 would overflow (the Python twin once gave NaN ever after): a step this short
    # is no sample (stepsize.h), u and the state held
    assert a.DoStep(5 * H, 1e-300, 1) == OK
    assert a.get_real("u") == u
    assert a.SetFMUstate(s) == OK
    step(a, 5), step(b, 5)
    assert a.get_real("u") == b.get_real("u") and math.isfinite(a.get_real("u")[1][0])
    a.free_state(s)
    a.free(), b.free()


def test_scan_reference_overflowing_amplitude_is_refused(ref_lib):
    # the declared range (bounded: amplitude in [0, 1e6] um) refuses it where it is set,
    # so no valid parameter set reaches an overflowing initialisation
    r = Raw(ref_lib)
    assert r.SetupExperiment(0, 0.0, 0.0, 0, 0.0) == OK and r.EnterInitializationMode() == OK
    assert r.set_real(amplitude=1e308) == ERROR
    assert "parameter amplitude = 1e+308: must be in [0.0, 1000000.0]" in r.last(), r.last()
    assert r.ExitInitializationMode() == OK  # the refused value was not stored
    assert r.get_real("amplitude") == (OK, [10.0])  # the start value
    assert r.DoStep(0.0, H, 1) == OK
    r.free()


# ---- values ----------------------------------------------------------------------------
def test_parameters_are_fixed_after_initialisation(pid):
    pid.start()
    assert pid.set_real(KP=2.0) == ERROR
    assert "parameter KP is fixed: cannot set it to 2.0 after initialisation" in pid.last()
    assert pid.set_boolean(feedforward=1) == ERROR and "feedforward" in pid.last()
    step(pid, 0)


@pytest.mark.parametrize("value", [NAN, INF, -INF])
def test_a_non_finite_parameter_is_refused_naming_it(pid, value):
    assert pid.set_real(KI=value) == ERROR
    assert re.search(r"parameter KI = (nan|inf|-inf) is not finite", pid.last(), re.I), pid.last()
    pid.start()  # the refused value was not stored
    assert pid.get_real("KI") == (OK, [6500.0])


def test_a_bad_parameter_value_is_refused_naming_it_and_the_value(pid):
    # the declared check (VARIABLES of pid_fmu.py, generated into the table) acts where
    # the value is set
    assert pid.SetupExperiment(0, 0.0, 0.0, 0, 0.0) == OK and pid.EnterInitializationMode() == OK
    assert pid.set_real(KP=-1.5) == ERROR
    assert "fmi2SetReal: parameter KP = -1.5: must be >= 0" in pid.last()
    assert pid.ExitInitializationMode() == OK  # the refused value was not stored
    assert pid.get_real("KP") == (OK, [1.5])


@pytest.mark.parametrize(
    "model,name,bad,good,why",
    [
        ("ScanReference", "waveform", 7, 3, r"must be one of \(0, 1, 2, 3\)"),
        ("ScanReference", "steps", 1, 2, "must be >= 2"),
        ("ScanReference", "frequency", 0.0, 1.0, r"must be in \(0.0, 1000000.0\]"),
        ("ScanReference", "amplitude", 2e6, 0.0, r"must be in \[0.0, 1000000.0\]"),
        ("PiezoAxis", "f1", 2e7, 1e7, r"must be in \(0.0, 10000000.0\]"),
        ("PiezoAxis", "tau", 1e-300, 0.0, r"must be 0 or in \[1e-09, 0.01\]"),
        ("PiezoAxis", "tau", 0.02, 1e-9, r"must be 0 or in \[1e-09, 0.01\]"),
        ("PiezoAxis", "sensor_gain", 1e-7, 1e6, r"must be in \[1e-06, 1000000.0\]"),
        ("PiezoAxis", "eps", -1.0, -0.5, r"must be in \(-1.0, 1000.0\]"),
        ("PiezoAxis", "noise_seed", -3, 0, "must be >= 0"),
        ("GfntsmcController", "p0", 2, 3, "must be a positive odd integer"),
        ("GfntsmcController", "design_modes", 5, 4, r"must be one of \(1, 2, 3, 4\)"),
        ("PpfiController", "ppf_a1", 0.0, 1.0, "must be > 0"),
    ],
)
def test_declared_checks_act_in_both_twins_where_the_value_is_set(model, name, bad, good, why):
    lib = NativeLib(native_fmu(model))
    r = Raw(lib)
    assert r.SetupExperiment(0, 0.0, 0.0, 0, 0.0) == OK and r.EnterInitializationMode() == OK
    assert r.set_param(name, bad) == ERROR
    assert re.search(rf"parameter {name} = {bad!r}: {why}", r.last()), r.last()
    assert r.set_param(name, good) == OK
    r.free()
    # the pythonfmu twin refuses the same value at the same call in the same words (its
    # answer is Fatal)
    from nanopos.cosim.fmi_host import FmiError, FmuInstance

    with pytest.raises(FmiError, match=rf"parameter {name} = {bad!r}: {why}"):
        FmuInstance(python_fmu(model), "twin", params={name: bad})


def test_the_glue_knows_every_declared_check_kind():
    import codegen

    from nanopos.cosim.slave import Check

    assert codegen.CHECKS == ("none", *Check.KINDS)


@pytest.mark.parametrize(
    "model,name,value",
    [
        ("PiezoAxis", "f1", 1e7),  # (0, 1e7]: the closed end
        ("PiezoAxis", "noise_std", 1e3),
        ("PiezoAxis", "u_max", 1e4),
        ("PiezoAxis", "tau", 1e-2),
        ("PiezoAxis", "tau", 1e-9),
        ("PiezoAxis", "tau", 0.0),
        ("PiezoAxis", "sensor_gain", 1e-6),  # [1e-6, 1e6]
        ("ScanReference", "frequency", 1e6),
        ("ScanReference", "offset", -1e6),
    ],
)
def test_declared_range_ends_are_accepted_by_both_twins(model, name, value):
    lib = NativeLib(native_fmu(model))
    r = Raw(lib)
    assert r.SetupExperiment(0, 0.0, 0.0, 0, 0.0) == OK and r.EnterInitializationMode() == OK
    assert r.set_param(name, value) == OK, r.last()
    r.free()
    from nanopos.cosim.fmi_host import FmuInstance

    with FmuInstance(python_fmu(model), "twin", params={name: value}) as f:
        assert f.get(name) == value


@pytest.mark.parametrize(
    "params,why",
    [
        (
            dict(a2=-999.0, a3=1e3, u_max=1e4),
            r"parameter a3 = 1000.0 must be <= a2 = -999.0 \(Bouc-Wen: else \|h\| grows exponentially",
        ),
        (dict(a2=0.1, a3=0.9), r"parameter a3 = 0.9 must be <= a2 = 0.1 "),
        (
            dict(a1=1e3, a2=5e-4, a3=4e-4),
            r"parameter a1 = 1000.0: a1/\(a2 \+ a3\) = 1111111.11111\d* um \(the bound of \|h\|\) must be <= "
            r"1000000.0 um",
        ),
    ],
)
def test_bouc_wen_coefficients_together_are_refused_by_both_twins(params, why):
    """Each value within its declared range, together they let h grow without bound:
    both twins refuse them at fmi2ExitInitializationMode, in the same words
    (the declared CONSTRAINTS of nanopos/cosim/declarations/piezo_axis.py)."""
    lib = NativeLib(native_fmu("PiezoAxis"))
    r = Raw(lib)
    assert r.SetupExperiment(0, 0.0, 0.0, 0, 0.0) == OK and r.EnterInitializationMode() == OK
    assert r.set_real(**params) == OK
    assert r.ExitInitializationMode() == ERROR
    assert re.search(why, r.messages()), r.messages()
    r.free()
    from nanopos.cosim.fmi_host import FmiError, FmuInstance

    with pytest.raises(FmiError, match=why):
        FmuInstance(python_fmu("PiezoAxis"), "twin", params=params)
    # the boundaries' valid sides initialise in both (a2 = a3: |h| <= a1/(a2 + a3) still)
    ok = dict(a1=1e3, a2=5e-4, a3=5e-4)
    r = Raw(lib)
    assert r.SetupExperiment(0, 0.0, 0.0, 0, 0.0) == OK and r.EnterInitializationMode() == OK
    assert r.set_real(**ok) == OK and r.ExitInitializationMode() == OK
    r.free()
    FmuInstance(python_fmu("PiezoAxis"), "twin", params=ok).free()


def test_value_references_types_and_causalities_are_checked(pid):
    pid.start()
    bad = (ctypes.c_uint * 1)(999)
    out = (ctypes.c_double * 1)()
    assert pid.GetReal(bad, 1, out) == ERROR and "unknown value reference 999" in pid.last()
    fb = (ctypes.c_uint * 1)(pid.lib.vr("feedforward"))
    assert pid.GetReal(fb, 1, out) == ERROR and "Boolean variable, not Real" in pid.last()
    assert pid.set_real(u=1.0) == ERROR and "not settable (causality output)" in pid.last()
    assert pid.GetReal(None, 1, out) == ERROR
    assert pid.GetString(_vr(pid, "u"), 1, (ctypes.c_char_p * 1)()) == ERROR
    # a refused vector sets nothing, not even the valid elements before the bad one
    vr = (ctypes.c_uint * 2)(pid.lib.vr("y_s"), pid.lib.vr("u"))
    assert pid.SetReal(vr, 2, (ctypes.c_double * 2)(0.25, 1.0)) == ERROR
    assert pid.get_real("y_s") == (OK, [0.0])
    assert pid.GetReal(None, 0, None) == OK  # nothing asked, nothing wrong


def test_unsupported_functions_answer_error(pid):
    pid.start()
    vr, out, order = _vr(pid, "u"), (ctypes.c_double * 1)(), (ctypes.c_int * 1)(1)
    assert pid.GetDirectionalDerivative(vr, 1, vr, 1, out, out) == ERROR
    assert "not supported" in pid.last()
    assert pid.SetRealInputDerivatives(_vr(pid, "y_s"), 1, order, out) == ERROR
    assert pid.GetRealOutputDerivatives(vr, 1, order, out) == ERROR
    assert pid.CancelStep() == ERROR
    step(pid, 0)


def test_debug_logging_categories(pid):
    cats = (ctypes.c_char_p * 2)(b"logStatusError", b"logAll")
    assert pid.SetDebugLogging(1, 2, cats) == OK
    bad = (ctypes.c_char_p * 1)(b"logNothing")
    assert pid.SetDebugLogging(1, 1, bad) == ERROR and "logNothing" in pid.last()


def test_messages_with_percent_signs_reach_printf_hosts_intact(pid):
    # the logger's message is used as a printf format by C hosts: '%' is doubled
    assert all("%" not in m.replace("%%", "") for _, _, m in pid.logs)


# ---- FMU states ------------------------------------------------------------------------
def _outputs(r, k0, n):
    rows = []
    for k in range(k0, k0 + n):
        step(r, k)
        rows.append(r.get_real(*[v for v, x in r.lib.vars.items() if x.causality == "output"])[1])
    return rows


@pytest.mark.parametrize("params", [{}, dict(feedforward=True, tau_d=1e-4)])
def test_state_round_trips_bit_for_bit(pid_lib, params):
    a = running(pid_lib, params, n=50)
    s = a.get_state()
    first = _outputs(a, 50, 100)
    assert a.SetFMUstate(s) == OK
    assert _outputs(a, 50, 100) == first
    data = a.serialize(s)
    # into another running instance: everything restored, outputs readable at once, same future
    b = running(pid_lib, dict(KP=3.0), n=3)
    st, s2 = b.deserialize(data)
    assert st == OK and b.SetFMUstate(s2) == OK
    assert a.SetFMUstate(s) == OK
    assert b.get_real("u") == a.get_real("u")
    assert b.get_real("KP", "tau_d") == a.get_real("KP", "tau_d")
    assert _outputs(b, 50, 100) == first
    assert b.serialize(s2) == data
    for r, x in ((a, s), (b, s2)):
        assert r.free_state(x) == OK
        r.free()
        assert r.outstanding == 0


def test_get_state_into_an_existing_state_overwrites_it(pid_lib):
    a = running(pid_lib, n=5)
    s = a.get_state()
    step(a, 5)
    u = a.get_real("u")
    assert a.GetFMUstate(ctypes.byref(s)) == OK  # the same block, now the later state
    assert a.outstanding == 4  # instance, name, model and one state (no second one)
    step(a, 6)
    assert a.SetFMUstate(s) == OK and a.get_real("u") == u
    a.free_state(s)
    a.free()


def test_a_state_of_another_lifecycle_phase_is_refused_both_ways(pid_lib):
    """FMI 2.0 has no state-machine transition for fmi2SetFMUstate: a state restores into
    its own phase only (the pythonfmu twin: the same, fmi2Fatal), the running phases
    stepComplete / stepFailed / error into one another."""
    a = Raw(pid_lib)
    early = a.get_state()
    a.start()
    step(a, 0)
    running_state = a.get_state()
    u = a.get_real("u")
    assert a.SetFMUstate(early) == ERROR and "another lifecycle phase" in a.last()
    b = Raw(pid_lib)  # instantiated
    assert b.SetFMUstate(running_state) == ERROR and "another lifecycle phase" in b.last()
    step(a, 1)  # nothing of that touched a
    assert a.Terminate() == OK
    assert a.SetFMUstate(running_state) == ERROR and "terminated" in a.last()
    for x in (early, running_state):
        a.free_state(x)
    assert a.get_real("u")[0] == OK and u[0] == OK
    a.free(), b.free()


def test_foreign_truncated_and_garbage_states_are_refused(pid_lib, ref_lib):
    pid = running(pid_lib, n=5)
    ref = running(ref_lib, n=5)
    good = pid.serialize(s := pid.get_state())
    foreign = ref.get_state()
    u = pid.get_real("u")

    # a state of another native FMU is not in this library's table: refused unread
    assert pid.SetFMUstate(foreign) == ERROR and "not a live FMU state of PidController" in pid.last()
    assert pid.SetFMUstate(None) == ERROR and "NULL" in pid.last()
    st, _ = pid.deserialize(ref.serialize(foreign))
    assert st == ERROR and "ScanReference" in pid.last()
    for bad, why in [
        (good[:-1], "truncated"),
        (good[:100], "too few|truncated"),
        (b"", "too few"),
        (good + b"\0", "padded"),
        (bytes(random.Random(1).randrange(256) for _ in range(len(good))), "not an FMU state"),
    ]:
        st, _ = pid.deserialize(bad)
        assert st == ERROR and re.search(why, pid.last()), (why, pid.last())
    flipped = bytearray(good)
    flipped[-3] ^= 0x10  # one bit of the model struct
    st, _ = pid.deserialize(bytes(flipped))
    assert st == ERROR and "checksum" in pid.last()
    other_build = bytearray(good)
    other_build[8 + 48] ^= 0x01  # one character of the GUID
    st, _ = pid.deserialize(bytes(other_build))
    assert st == ERROR and "another build" in pid.last()
    # nothing of that touched the instance
    assert pid.get_real("u") == u
    step(pid, 5)
    for r, x in ((pid, s), (ref, foreign)):
        r.free_state(x)
        r.free()
        assert r.outstanding == 0


# ---- memory ----------------------------------------------------------------------------
def test_every_allocation_goes_through_the_callbacks_and_is_freed(pid_lib):
    r = Raw(pid_lib, instantiate=False)
    d = pid_lib.dll
    for _ in range(200):
        c = d.fmi2Instantiate(b"m", 1, pid_lib.guid.encode(), b"", ctypes.byref(r.callbacks), 0, 0)
        r.c = c
        assert r.outstanding == 3  # instance, its name, the model struct
        r.start(dict(feedforward=True))
        step(r, 0)
        s = r.get_state()
        r.serialize(s)
        assert r.outstanding == 4
        r.free_state(s)
        d.fmi2FreeInstance(c)
        assert r.outstanding == 0


RSS_SCRIPT = textwrap.dedent("""
    import ctypes, sys
    sys.path.insert(0, {tests!r})
    from native_helpers import NativeLib, Raw, H
    lib = NativeLib({fmu!r})
    r = Raw(lib, instantiate=False)
    d, guid = lib.dll, lib.guid.encode()
    def rss():
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * 4096
    def cycle():
        c = d.fmi2Instantiate(b"m", 1, guid, b"", ctypes.byref(r.callbacks), 0, 0)
        d.fmi2SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0)
        d.fmi2EnterInitializationMode(c)
        d.fmi2ExitInitializationMode(c)
        d.fmi2DoStep(c, 0.0, H, 1)
        d.fmi2FreeInstance(c)
    for _ in range(1000):
        cycle()
    before = rss()
    for _ in range({n}):
        cycle()
    print(rss() - before, r.outstanding)
""")


def test_no_memory_growth_over_10000_instantiate_free_cycles():
    """RSS after 10,000 full lifecycles (instantiate, initialise, step, free) minus RSS
    after 1,000 warm-up ones, in a fresh process.  Bound 64 kB: the smallest leak, one
    32-byte heap chunk per cycle, would add 320 kB; the loop itself allocates nothing
    that lives on (the allocation count is checked exactly, too)."""
    fmu = native_fmu("PidController")
    r = subprocess.run(
        [
            sys.executable,
            "-c",
            RSS_SCRIPT.format(
                tests=str(Path(__file__).resolve().parents[1] / "helpers"), fmu=str(fmu), n=10_000
            ),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    growth, outstanding = map(int, r.stdout.split())
    print(f"RSS growth over 10,000 cycles: {growth} bytes")
    assert outstanding == 0
    assert growth <= 64 * 1024, growth


# ---- a C host under AddressSanitizer and UndefinedBehaviorSanitizer --------------------
C_HOST = Path(__file__).parent / "c_host" / "native_loop.c"
LOOP_VRS = [
    ("ref", "y_ref"),
    ("ref", "dy_ref"),
    ("ctrl", "y_ref"),
    ("ctrl", "dy_ref"),
    ("ctrl", "y_s"),
    ("ctrl", "u"),
    ("plant", "u"),
    ("plant", "y_s"),
    ("plant", "y"),
]


@pytest.fixture(scope="module")
def san_host(tmp_path_factory):
    """The host and every loop FMU compiled from the FMU's shipped sources with the
    sanitizers (the -O2 binaries are not instrumented)."""
    if shutil.which("gcc") is None:
        pytest.skip("no gcc")
    tmp = tmp_path_factory.mktemp("native_c_host")
    exe = tmp / "native_loop"
    build_host(C_HOST, exe)
    libs = {}
    for model in ("ScanReference", "PidController", "PpfiController", "PiezoAxis"):
        libs[model] = build_sanitized(native_fmu(model), tmp)  # its sources/ under ASan+UBSan
    return exe, libs


def python_loop(models: dict, n: int, h: float = H) -> list[list[float]]:
    """The host's loop (same order) through ctypes on the -O2 binaries."""
    inst = {k: running(NativeLib(native_fmu(m))) for k, m in models.items()}
    rows = []
    for k in range(n):
        t = k * h
        _, (y_ref, dy_ref) = inst["ref"].get_real("y_ref", "dy_ref")
        _, (y_s,) = inst["plant"].get_real("y_s")
        c = inst["ctrl"]
        assert c.set_real(y_ref=y_ref, dy_ref=dy_ref, y_s=y_s) == OK
        assert c.DoStep(t, h, 1) == OK
        _, (u,) = c.get_real("u")
        assert inst["plant"].set_real(u=u) == OK and inst["plant"].DoStep(t, h, 1) == OK
        _, (y,) = inst["plant"].get_real("y")
        assert inst["ref"].DoStep(t, h, 1) == OK
        rows.append([t, y_ref, u, y])
    for r in inst.values():
        r.free()
    return rows


@pytest.mark.parametrize("controller", ["PidController", "PpfiController"])
def test_c_host_under_sanitizers_runs_the_loop_with_an_empty_environment(san_host, controller):
    """``env -i``: no LD_PRELOAD, PYTHONHOME, PYTHONPATH (nothing at all).  The host first
    makes forbidden calls and passes bad states (each must answer an error status), then
    runs the closed loop with a state round trip halfway; any sanitizer report aborts it."""
    exe, libs = san_host
    models = {"ref": "ScanReference", "ctrl": controller, "plant": "PiezoAxis"}
    guids = {k: NativeLib(native_fmu(m)).guid for k, m in models.items()}
    vrs = ",".join(str(NativeLib(native_fmu(models[k])).vr(name)) for k, name in LOOP_VRS)
    n = 400
    r = subprocess.run(
        [
            "env",
            "-i",
            str(exe),
            str(n),
            repr(H),
            str(libs["ScanReference"]),
            guids["ref"],
            str(libs[controller]),
            guids["ctrl"],
            str(libs["PiezoAxis"]),
            guids["plant"],
            vrs,
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-4000:]
    assert "runtime error" not in r.stderr and "AddressSanitizer" not in r.stderr
    rows = [[float(x) for x in line.split()] for line in r.stdout.splitlines()]
    assert len(rows) == n
    # the instrumented build computes the same numbers (same IEEE operations, no
    # contraction in ISO C mode): equal to the last bit
    assert rows == python_loop(models, n)
    assert max(abs(row[3]) for row in rows) > 1.0  # the plant did move


@pytest.mark.parametrize(
    "runs", [pytest.param(5, id="5"), pytest.param(100, id="100", marks=pytest.mark.slow)]
)
def test_host_processes_exit_cleanly(san_host, runs):
    """Every host process ends with status 0 (the pythonfmu FMUs abort at exit now and then)."""
    exe, libs = san_host
    models = {"ref": "ScanReference", "ctrl": "PidController", "plant": "PiezoAxis"}
    guids = {k: NativeLib(native_fmu(m)).guid for k, m in models.items()}
    vrs = ",".join(str(NativeLib(native_fmu(models[k])).vr(name)) for k, name in LOOP_VRS)
    codes = [
        subprocess.run(
            [
                "env",
                "-i",
                str(exe),
                "40",
                repr(H),
                str(libs["ScanReference"]),
                guids["ref"],
                str(libs["PidController"]),
                guids["ctrl"],
                str(libs["PiezoAxis"]),
                guids["plant"],
                vrs,
            ],
            capture_output=True,
            timeout=120,
        ).returncode
        for _ in range(runs)
    ]
    assert codes == [0] * runs


# ---- independent importers: libcosim and ecos ---------------------------------------------
IMPORTER_N = 2000  # 0.1 s at 20 kHz, as tests/cosim/test_importers.py
JACOBI_PID = {"KP": 1.5 * 0.6, "KI": 6500.0 * 0.6, "KD": 5e-4 * 0.6}  # see tests/cosim/test_importers.py


@pytest.mark.parametrize("importer", ["libcosim", "ecos"])
@pytest.mark.parametrize(
    "controller", ["GfntsmcController", "LhosmcController", "PpfiController", "PidController"]
)
def test_native_loops_under_libcosim_and_ecos_agree_with_our_master(importer, controller):
    """Both importers couple in Jacobi order; our master runs the same loop the same way.
    1e-9 um: what may differ is the time each passes to fmi2DoStep (integer ns, an
    accumulated sum, k*h), a few ulps of the reference's phase."""
    import importlib.metadata

    import dropin_helpers as dh

    from nanopos.cosim.master import cosimulate
    from nanopos.cosim.ssp import closed_loop

    dist = "libcosimpy" if importer == "libcosim" else "ecospy"
    try:
        importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        pytest.skip(f"{dist} is not installed")
    native_fmu(controller)
    comps, conns = closed_loop(
        native_dir(), controller, ctrl_params=JACOBI_PID if controller == "PidController" else None
    )
    comps = {k: (str(p), v) for k, (p, v) in comps.items()}
    record = ["plant.y", "ctrl.u"]
    res = cosimulate(comps, conns, 0.0, IMPORTER_N * H, H, record, coupling="jacobi")
    ref = np.column_stack([res[r] for r in record])[1:]
    func = {"libcosim": "run_libcosim", "ecos": "run_ecos"}[importer]
    got = dh.in_subprocess(func, components=comps, connections=conns, n_steps=IMPORTER_N, h=H, record=record)
    dy = float(np.max(np.abs(got[:, 0] - ref[:, 0])))
    print(f"\n{importer} native {controller}: max|dy| = {dy:.3e} um")
    assert np.max(np.abs(ref[:, 0])) > 1.0
    assert dy <= 1e-9


def test_a_restored_state_restores_the_parameters_it_computes_with(pid_lib):
    # the pythonfmu PID reported KP = 1.1 and computed with 1.4 after such a restore
    a, b = running(pid_lib, dict(KP=1.1), n=20), running(pid_lib, dict(KP=1.4), n=20)
    s = a.get_state()
    assert b.SetFMUstate(s) == OK
    assert b.get_real("KP") == (OK, [1.1]) and b.get_real("u") == a.get_real("u")
    step(a, 20), step(b, 20)
    assert b.get_real("u") == a.get_real("u")
    a.free_state(s)
    a.free(), b.free()


def test_without_a_c_compiler_the_native_build_says_so_and_skips(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(build_native, "find_cc", lambda: None)
    assert build_native.build_all(tmp_path, tmp_path / "native") == []
    assert "no C compiler found" in capsys.readouterr().err
    assert not (tmp_path / "native").exists()
