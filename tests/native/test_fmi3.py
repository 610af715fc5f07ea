"""The FMI 3.0 Co-Simulation twins of the native FMUs (build/fmus/fmi3, docs/fmi3.md).

* built from the same declaration: the variables of every FMI 3.0 twin are its FMI 2.0
  twin's (name, value reference, causality, variability, start, unit; Real -> Float64,
  Integer -> Int32), plus the independent variable ``time``; every output in the
  ModelStructure with no dependency; an instantiationToken of its own;
* checked by a host nobody here wrote: ``fmpy validate`` finds no problem; fmpy's
  FMI 3.0 API (``FMU3Slave`` through ``FmuInstance``) runs each FMU and gives the FMI 2.0
  twin's outputs bit for bit on the same inputs;
* the library exports exactly the functions of ``fmi3.h`` (every function of FMI 3.0);
* in the closed loops of the four controllers the FMI 3.0 twins give the FMI 2.0 twins'
  results bit for bit, Gauss-Seidel and Jacobi, with the Python and with the C step loop;
* the same answers on bad input as the FMI 2.0 twins (``BAD_INPUT``: the status and
  what the message names; the table of docs/fmi3.md);
* FMU states: get / set / serialize / deserialize continue bit for bit; a state of the
  FMI 2.0 twin, a truncated or a corrupted state is refused.
"""

from __future__ import annotations

import ctypes
import subprocess
import sys
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "helpers"))
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "fmus" / "native"))

import build_fmus  # noqa: E402
import native_helpers as nh  # noqa: E402
from fmi3_raw import DISCARD, ERROR, OK, Fmi3Lib, Raw3  # noqa: E402

from nanopos.cosim.master import cosimulate  # noqa: E402

pytestmark = pytest.mark.fmu
MODELS = [
    "GfntsmcController",
    "LhosmcController",
    "PidController",
    "PiezoAxis",
    "PpfiController",
    "ScanReference",
]
CONTROLLERS = ["PidController", "GfntsmcController", "LhosmcController", "PpfiController"]
H = 5e-5


def fmi3_fmu(model: str) -> Path:
    nh.native_fmu(model)  # builds when stale (the FMI 3.0 twins come with the native ones)
    p = build_fmus.DEFAULT_DEST / "fmi3" / f"{model}.fmu"
    if not p.exists():
        pytest.fail(f"{p} was not built (python build_fmus.py says why)")
    return p


def md_root(fmu: Path) -> ET.Element:
    with zipfile.ZipFile(fmu) as z:
        return ET.fromstring(z.read("modelDescription.xml"))


def test_the_build_lists_a_fmi3_twin_of_every_native_model():
    assert sorted(build_fmus.expected_fmi3_fmus()) == sorted(build_fmus.expected_native_fmus()) == MODELS


@pytest.mark.parametrize("model", MODELS)
def test_fmpy_validate_finds_no_problem(model):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(fmi3_fmu(model))) == []


@pytest.mark.parametrize("model", MODELS)
def test_the_variables_are_the_fmi2_twins(model):
    f3, f2 = fmi3_fmu(model), nh.native_fmu(model)
    r3, r2 = md_root(f3), md_root(f2)
    assert r3.get("fmiVersion") == "3.0"
    token = r3.get("instantiationToken")
    assert token and token != r2.get("guid")
    types = {"Float64": "Real", "Int32": "Integer", "Boolean": "Boolean"}
    v3 = list(r3.find("ModelVariables"))
    v2 = nh.model_variables(f2)
    assert [v.get("name") for v in v3[:-1]] == [v["name"] for v in v2]
    for e, v in zip(v3[:-1], v2, strict=True):
        assert types[e.tag] == v["type"], v["name"]
        assert int(e.get("valueReference")) == v["vr"]
        for key in ("causality", "variability", "initial", "unit", "description"):
            assert e.get(key) == v[key], (v["name"], key)
        assert nh._start(v["type"], e.get("start")) == v["start"], v["name"]
    t = v3[-1]
    assert (t.tag, t.get("name"), t.get("causality"), t.get("valueReference")) == (
        "Float64",
        "time",
        "independent",
        str(len(v2)),
    )
    outs = [(o.get("valueReference"), o.get("dependencies")) for o in r3.find("ModelStructure")]
    assert outs == [(str(v["vr"]), "") for v in v2 if v["causality"] == "output"]
    cs = r3.find("CoSimulation")
    assert cs.get("modelIdentifier") == model and cs.get("needsExecutionTool") == "false"
    with zipfile.ZipFile(f3) as z:
        names = z.namelist()
    assert f"binaries/x86_64-linux/{model}.so" in names and "sources/buildDescription.xml" in names
    assert "sources/fmi3_glue.c" in names and "sources/fmi2_glue.c" not in names


@pytest.mark.parametrize("model", ["PidController", "PiezoAxis"])
def test_the_library_exports_exactly_the_fmi3_functions(model):
    import build_fmi3

    lib = Fmi3Lib(fmi3_fmu(model))
    assert build_fmi3.exported_symbols(lib.path) == build_fmi3.fmi3_functions()
    assert len(build_fmi3.fmi3_functions()) == 75  # FMI 3.0 declares 75 functions
    assert lib.dll.fmi3GetVersion() == b"3.0"


@pytest.mark.parametrize("platform", ["x86_64-linux", "x86_64-windows", "x86_64-darwin", "aarch64-darwin"])
def test_the_fmus_carry_every_platform_exporting_the_fmi3_functions(tmp_path, platform):
    """The platforms of the FMI 2.0 twins (zig's C compiler; FMI 3.0 has one folder per
    architecture): each binary exports exactly the functions of fmi3.h (the Windows and macOS
    ones are built, not run here).  Without the ziglang wheel only x86_64-linux is built."""
    import build_fmi3
    import build_native

    if build_native.zig_cc() is None and platform != "x86_64-linux":
        pytest.skip("the ziglang wheel is not installed: x86_64-linux only")
    suffix = {"linux": ".so", "windows": ".dll", "darwin": ".dylib"}[platform.split("-", 1)[1]]
    name = f"binaries/{platform}/PidController{suffix}"
    with zipfile.ZipFile(fmi3_fmu("PidController")) as z:
        assert name in z.namelist(), f"the FMU has no {platform} binary"
        z.extract(name, tmp_path)
    if suffix == ".dylib" and build_native.find_lipo() is None:
        pytest.skip("llvm (llvm-nm) is not installed to read a Mach-O export table")
    assert build_fmi3.exported_symbols(tmp_path / name) == build_fmi3.fmi3_functions()


@pytest.mark.parametrize("model", MODELS)
def test_fmpy_fmi3_api_gives_the_fmi2_twins_outputs_bit_for_bit(model):
    params = {"noise_std": 0.0} if model == "PiezoAxis" else {}
    outs2, a = nh.run_twin(nh.native_fmu(model), params, 400)
    outs3, b = nh.run_twin(fmi3_fmu(model), params, 400)  # FmuInstance drives fmpy.fmi3.FMU3Slave
    assert outs2 == outs3
    assert np.array_equal(a, b)
    assert np.isfinite(a).all() and np.ptp(a, axis=0).max() > 0  # the run moved


def _loop(kind: str, ctrl: str, coupling: str, fast: bool):
    d = build_fmus.DEFAULT_DEST / kind
    comps = {
        "ref": (d / "ScanReference.fmu", {"frequency": 100.0}),
        "ctrl": (d / f"{ctrl}.fmu", {}),
        "plant": (d / "PiezoAxis.fmu", {}),
    }
    conns = [
        ("ref.y_ref", "ctrl.y_ref"),
        ("ref.dy_ref", "ctrl.dy_ref"),
        ("plant.y_s", "ctrl.y_s"),
        ("ctrl.u", "plant.u"),
    ]
    return cosimulate(
        comps,
        conns,
        0.0,
        0.02,
        H,
        ["plant.y", "ctrl.u", "ref.y_ref", "plant.saturated"],
        coupling=coupling,
        order=["ref", "ctrl", "plant"],
        fast_loop=fast,
    )


@pytest.mark.parametrize("coupling", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("ctrl", CONTROLLERS)
def test_closed_loops_give_the_fmi2_twins_results_bit_for_bit(ctrl, coupling):
    for m in ("ScanReference", ctrl, "PiezoAxis"):
        fmi3_fmu(m)
    ref = _loop("native", ctrl, coupling, fast=True)
    assert np.abs(ref["plant.y"]).max() > 1.0  # the loop tracks the scan (um)
    for fast in (False, True):  # the Python step loop and the C one (fastloop.c)
        got = _loop("fmi3", ctrl, coupling, fast)
        for name in ref.dtype.names:
            assert np.array_equal(ref[name], got[name]), (name, fast)


# ---- the same answers on bad input ------------------------------------------------------
def _pair(model):
    """(FMI 2.0 raw instance, FMI 3.0 raw instance), both initialised with defaults."""
    r2 = nh.Raw(nh.NativeLib(nh.native_fmu(model)), logging_on=True)
    r3 = Raw3(Fmi3Lib(fmi3_fmu(model)), logging_on=True)
    return r2, r3


def _first(lib, pred):
    return next(v.name for v in lib.md.modelVariables if pred(v))


def _bad_vr(r):
    vr = (ctypes.c_uint * 1)(99999)
    out = (ctypes.c_double * 1)()
    if isinstance(r, Raw3):
        return r.GetFloat64(vr, 1, out, 1)
    return r.GetReal(vr, 1, out)


def _step(r, t, h):
    return r.do_step(t, h)[0] if isinstance(r, Raw3) else r.DoStep(t, h, 1)


#: (what, model, action(raw) -> status, status, words both messages name); the action runs
#: on an initialised instance (step mode / step complete) unless it says otherwise
BAD_INPUT = [
    (
        "step before initialisation",
        "PidController",
        "fresh",
        lambda r: _step(r, 0.0, H),
        DISCARD,
        ["DoStep", "not allowed in state instantiated"],
    ),
    (
        "terminate before initialisation",
        "PidController",
        "fresh",
        lambda r: r.Terminate(),
        ERROR,
        ["Terminate", "not allowed in state instantiated"],
    ),
    ("unknown value reference", "PidController", "init", _bad_vr, ERROR, ["unknown value reference 99999"]),
    (
        "set an output",
        "PidController",
        "init",
        lambda r: r.set_real(u=1.0),
        ERROR,
        ["u (value reference", "is not settable (causality output)"],
    ),
    (
        "set a fixed parameter after initialisation",
        "PidController",
        "init",
        lambda r: r.set_real(KP=1.0),
        ERROR,
        ["parameter KP is fixed: cannot set it to 1.0 after initialisation"],
    ),
    (
        "parameter outside its range",
        "PidController",
        "fresh",
        lambda r: r.set_real(KP=-1.0),
        ERROR,
        ["parameter KP = -1.0: must be >= 0"],
    ),
    (
        "non-finite parameter",
        "PidController",
        "fresh",
        lambda r: r.set_real(KP=float("inf")),
        ERROR,
        ["parameter KP = inf is not finite"],
    ),
    (
        "Integer parameter not one of its values",
        "ScanReference",
        "fresh",
        lambda r: r.set_integer(waveform=7),
        ERROR,
        ["parameter waveform = 7: must be one of (0, 1, 2, 3)"],
    ),
    (
        "parameter outside an interval",
        "PiezoAxis",
        "fresh",
        lambda r: r.set_real(eps=-1.0),
        ERROR,
        ["parameter eps = -1.0: must be in (-1.0, 1000.0]"],
    ),
    (
        "non-finite input, then a step",
        "PidController",
        "init",
        lambda r: (r.set_real(y_s=float("nan")), _step(r, 0.0, H))[1],
        DISCARD,
        ["DoStep: input y_s = nan is not finite (t = 0.0 s)"],
    ),
    (
        "a step after the discard",
        "PidController",
        "init",
        lambda r: (r.set_real(y_s=float("nan")), _step(r, 0.0, H), _step(r, 0.0, H))[2],
        DISCARD,
        ["DoStep: not allowed in state step"],
    ),
    (
        "step size 0",
        "PidController",
        "init",
        lambda r: _step(r, 0.0, 0.0),
        DISCARD,
        ["communicationStepSize = 0.0 s must be finite and > 0"],
    ),
    (
        "step size NaN",
        "PidController",
        "init",
        lambda r: _step(r, 0.0, float("nan")),
        DISCARD,
        ["communicationStepSize = nan s must be finite and > 0"],
    ),
    (
        "communication point not the end of the last step",
        "PidController",
        "init",
        lambda r: _step(r, 1e-3, H),
        DISCARD,
        ["currentCommunicationPoint = 0.001 s is not the end of the last step, 0.0 s"],
    ),
    (
        "truncated FMU state",
        "PidController",
        "init",
        lambda r: r.deserialize(r.serialize(r.get_state())[:100])[0],
        ERROR,
        ["100 bytes are too few"],
    ),
    (
        "corrupted FMU state",
        "PidController",
        "init",
        lambda r: r.deserialize(_flip(r.serialize(r.get_state())))[0],
        ERROR,
        ["checksum does not match"],
    ),
    (
        "the FMU state passed where its address belongs (free)",
        "PidController",
        "init",
        lambda r: _free_state_itself(r),
        ERROR,
        ["the FMU state was passed where the address of a variable holding one belongs"],
    ),
    (
        "FMU state of another model",
        "PidController",
        "init",
        lambda r: r.deserialize(_other_state(r))[0],
        ERROR,
        ["the FMU state is one of PiezoAxis, not of PidController"],
    ),
]


def _free_state_itself(r) -> int:
    """FreeFMUState(state) where FreeFMUState(&state) belongs (fmusim 0.0.x does this when it
    writes --final-fmu-state-file): refused, not a crash (nothing is freed)."""
    s = r.get_state()
    wrong = ctypes.cast(s, ctypes.POINTER(ctypes.c_void_p))
    return r.FreeFMUState(wrong) if isinstance(r, Raw3) else r.FreeFMUstate(wrong)


def _flip(blob: bytes) -> bytes:
    b = bytearray(blob)
    b[-3] ^= 0x40
    return bytes(b)


def _other_state(r) -> bytes:
    """A serialized state of PiezoAxis of the same FMI version as ``r``."""
    if isinstance(r, Raw3):
        o = Raw3(Fmi3Lib(fmi3_fmu("PiezoAxis")))
    else:
        o = nh.Raw(nh.NativeLib(nh.native_fmu("PiezoAxis")))
    o.start()
    blob = o.serialize(o.get_state())
    o.free()
    return blob


@pytest.mark.parametrize("case", BAD_INPUT, ids=[c[0] for c in BAD_INPUT])
def test_bad_input_gets_the_fmi2_twins_answer(case):
    what, model, phase, action, status, words = case
    r2, r3 = _pair(model)
    try:
        if phase == "init":
            r2.start()
            r3.start()
        n2, n3 = len(r2.logs), len(r3.logs)
        st2, st3 = action(r2), action(r3)
        assert (st2, st3) == (status, status), (r2.messages(), r3.messages())
        m2 = "\n".join(m for _, _, m in r2.logs[n2:])
        m3 = "\n".join(m for _, _, m in r3.logs[n3:])
        for w in words:
            assert w in m2, (w, m2)
            assert w in m3, (w, m3)
        assert "fmi3" in m3 and "fmi2" not in m3, m3  # the FMI 3.0 twin names its own calls
        # the instance stays usable: a valid FMI 3.0 state can be read back
        assert r3.GetFMUState(ctypes.byref(ctypes.c_void_p())) == OK
    finally:
        r2.free()
        r3.free()


def test_fmi3_only_refusals():
    r3 = Raw3(Fmi3Lib(fmi3_fmu("PidController")), logging_on=True)
    try:
        assert Raw3(r3.lib, token="{00000000-0000-0000-0000-000000000000}").c is None
        r3.start()
        vr = (ctypes.c_uint32 * 2)(r3.lib.vr("u"), r3.lib.vr("y_s"))
        out = (ctypes.c_double * 2)()
        assert r3.GetFloat64(vr, 2, out, 1) == ERROR
        assert "nValues = 1 must equal nValueReferences = 2" in r3.last()
        assert r3.GetFloat32(vr, 1, (ctypes.c_float * 1)(), 1) == ERROR
        assert "is a Float64 variable, not Float32" in r3.last()
        assert r3.EnterEventMode() == ERROR and "eventModeUsed = false" in r3.last()
        assert r3.EnterConfigurationMode() == ERROR and "no structural parameters" in r3.last()
        assert r3.SetTime(0.0) == ERROR and "Co-Simulation only" in r3.last()
        assert r3.set_real(y_s=1.0) == OK
        t = (ctypes.c_uint32 * 1)(len(r3.lib.md.modelVariables) - 1)  # time
        assert r3.GetFloat64(t, 1, out, 1) == OK and out[0] == 0.0
        assert r3.do_step(0.0, H) == (OK, H)
        assert r3.GetFloat64(t, 1, out, 1) == OK and out[0] == H
        n = ctypes.c_size_t(7)
        assert r3.GetNumberOfVariableDependencies(r3.lib.vr("u"), ctypes.byref(n)) == OK and n.value == 0
        s2 = nh.Raw(nh.NativeLib(nh.native_fmu("PidController")))
        s2.start()
        blob2 = s2.serialize(s2.get_state())
        s2.free()
        assert r3.deserialize(blob2)[0] == ERROR
        assert "not an FMU state of a nanopos native FMI 3.0 FMU" in r3.last()
        me = r3.lib.dll.fmi3InstantiateModelExchange(
            b"me", r3.lib.token.encode(), b"", False, False, None, r3._cb
        )
        assert me is None and "Co-Simulation only" in r3.last()
    finally:
        r3.free()


@pytest.mark.parametrize("model", ["PiezoAxis", "GfntsmcController"])
def test_fmu_state_continues_bit_for_bit(model):
    r = Raw3(Fmi3Lib(fmi3_fmu(model)))
    try:
        r.start()
        outs = [v.name for v in r.lib.md.modelVariables if v.causality == "output" and v.type == "Float64"]
        ins = [v.name for v in r.lib.md.modelVariables if v.causality == "input"]

        def run(k0, n):
            rows = []
            for k in range(k0, k0 + n):
                assert r.set_real(**{i: nh.stimulus(i, k) for i in ins}) == OK
                assert r.do_step(k * H, H)[0] == OK, r.messages()
                rows.append(r.get_real(*outs)[1])
            return rows

        run(0, 50)
        s = r.get_state()
        blob = r.serialize(s)
        first = run(50, 100)
        assert r.SetFMUState(s) == OK
        again = run(50, 100)
        st, s2 = r.deserialize(blob)
        assert st == OK and r.SetFMUState(s2) == OK
        third = run(50, 100)
        assert first == again == third
        assert r.free_state(s) == OK and r.free_state(s2) == OK
    finally:
        r.free()


def test_nm_reads_no_undefined_symbol_beyond_libc_and_libm():
    lib = Fmi3Lib(fmi3_fmu("PiezoAxis"))
    needed = subprocess.run(["objdump", "-p", str(lib.path)], capture_output=True, text=True).stdout
    libs = sorted(line.split()[1] for line in needed.splitlines() if "NEEDED" in line)
    assert all(x.startswith(("libc.so", "libm.so")) for x in libs), libs
