"""Helpers of the native-FMU tests: where the native twins are, a raw ctypes
binding of a native binary (every fmi2 call answers its status instead of
raising, the logger keeps every message, the memory callbacks count what is
outstanding), and runs of a twin pair through ``fmpy.fmi2.FMU2Slave`` on the
same inputs.
"""

from __future__ import annotations

import ctypes
import functools
import math
import shutil
import subprocess
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import build_fmus
import numpy as np
import pytest

from nanopos.cosim.fmi_host import FmuInstance, extracted

OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4
H = 5e-5
CO_SIMULATION = 1


@functools.lru_cache(maxsize=None)
def _built() -> bool:
    """Build (when stale) once per test process: the FMUs, their GUIDs included, then stay
    the same for the whole run even while the sources are being edited."""
    build_fmus.ensure_built(build_fmus.DEFAULT_DEST)
    return bool(build_fmus.expected_native_fmus())


def native_dir() -> Path:
    return build_fmus.DEFAULT_DEST / "native"


def native_fmu(model: str) -> Path:
    """The native twin of ``model`` (built with the project's FMUs), or a skip when this
    machine has no C compiler."""
    if not _built():
        pytest.skip("no C compiler: native FMUs are not built")
    p = native_dir() / f"{model}.fmu"
    if not p.exists():
        pytest.fail(f"{p} was not built (python build_fmus.py says why)")
    return p


def python_fmu(model: str) -> Path:
    _built()
    return build_fmus.DEFAULT_DEST / f"{model}.fmu"


def _start(typ: str, text):
    if text is None:
        return None
    if typ == "Boolean":
        return text.strip().lower() in ("true", "1")
    return int(text) if typ == "Integer" else float(text)


def model_variables(fmu: Path) -> list[dict]:
    """name, vr, type, causality, variability, start (parsed: the two kinds write e.g.
    "0" and "0.0"), unit, initial of every variable, in order."""
    with zipfile.ZipFile(fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    out = []
    for sv in root.find("ModelVariables"):
        typ = next(c for c in sv if c.tag in ("Real", "Integer", "Boolean", "String"))
        out.append(
            dict(
                name=sv.get("name"),
                vr=int(sv.get("valueReference")),
                type=typ.tag,
                causality=sv.get("causality"),
                variability=sv.get("variability"),
                start=_start(typ.tag, typ.get("start")),
                unit=typ.get("unit"),
                initial=sv.get("initial"),
                description=sv.get("description"),
            )
        )
    return out


# ---- raw binding ---------------------------------------------------------------------
LOGGER = ctypes.CFUNCTYPE(
    None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p
)
ALLOC = ctypes.CFUNCTYPE(ctypes.c_void_p, ctypes.c_size_t, ctypes.c_size_t)
FREE = ctypes.CFUNCTYPE(None, ctypes.c_void_p)
STEP_FINISHED = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int)


class Callbacks(ctypes.Structure):
    _fields_ = [
        ("logger", LOGGER),
        ("allocateMemory", ALLOC),
        ("freeMemory", FREE),
        ("stepFinished", STEP_FINISHED),
        ("componentEnvironment", ctypes.c_void_p),
    ]


_libc = ctypes.CDLL(None)
_libc.calloc.restype = ctypes.c_void_p
_libc.calloc.argtypes = [ctypes.c_size_t, ctypes.c_size_t]
_libc.free.argtypes = [ctypes.c_void_p]

_D, _I, _U, _S, _P, _B = (
    ctypes.c_double,
    ctypes.c_int,
    ctypes.c_uint,
    ctypes.c_size_t,
    ctypes.c_void_p,
    ctypes.c_char_p,
)
_VR = ctypes.POINTER(ctypes.c_uint)
SIGNATURES = {
    "fmi2GetTypesPlatform": (_B, []),
    "fmi2GetVersion": (_B, []),
    "fmi2SetDebugLogging": (_I, [_P, _I, _S, ctypes.POINTER(_B)]),
    "fmi2Instantiate": (_P, [_B, _I, _B, _B, ctypes.c_void_p, _I, _I]),
    "fmi2FreeInstance": (None, [_P]),
    "fmi2SetupExperiment": (_I, [_P, _I, _D, _D, _I, _D]),
    "fmi2EnterInitializationMode": (_I, [_P]),
    "fmi2ExitInitializationMode": (_I, [_P]),
    "fmi2Terminate": (_I, [_P]),
    "fmi2Reset": (_I, [_P]),
    "fmi2GetReal": (_I, [_P, _VR, _S, ctypes.POINTER(_D)]),
    "fmi2GetInteger": (_I, [_P, _VR, _S, ctypes.POINTER(_I)]),
    "fmi2GetBoolean": (_I, [_P, _VR, _S, ctypes.POINTER(_I)]),
    "fmi2GetString": (_I, [_P, _VR, _S, ctypes.POINTER(_B)]),
    "fmi2SetReal": (_I, [_P, _VR, _S, ctypes.POINTER(_D)]),
    "fmi2SetInteger": (_I, [_P, _VR, _S, ctypes.POINTER(_I)]),
    "fmi2SetBoolean": (_I, [_P, _VR, _S, ctypes.POINTER(_I)]),
    "fmi2SetString": (_I, [_P, _VR, _S, ctypes.POINTER(_B)]),
    "fmi2GetFMUstate": (_I, [_P, ctypes.POINTER(_P)]),
    "fmi2SetFMUstate": (_I, [_P, _P]),
    "fmi2FreeFMUstate": (_I, [_P, ctypes.POINTER(_P)]),
    "fmi2SerializedFMUstateSize": (_I, [_P, _P, ctypes.POINTER(_S)]),
    "fmi2SerializeFMUstate": (_I, [_P, _P, ctypes.c_char_p, _S]),
    "fmi2DeSerializeFMUstate": (_I, [_P, ctypes.c_char_p, _S, ctypes.POINTER(_P)]),
    "fmi2GetDirectionalDerivative": (_I, [_P, _VR, _S, _VR, _S, ctypes.POINTER(_D), ctypes.POINTER(_D)]),
    "fmi2SetRealInputDerivatives": (_I, [_P, _VR, _S, ctypes.POINTER(_I), ctypes.POINTER(_D)]),
    "fmi2GetRealOutputDerivatives": (_I, [_P, _VR, _S, ctypes.POINTER(_I), ctypes.POINTER(_D)]),
    "fmi2DoStep": (_I, [_P, _D, _D, _I]),
    "fmi2CancelStep": (_I, [_P]),
    "fmi2GetStatus": (_I, [_P, _I, ctypes.POINTER(_I)]),
    "fmi2GetRealStatus": (_I, [_P, _I, ctypes.POINTER(_D)]),
    "fmi2GetIntegerStatus": (_I, [_P, _I, ctypes.POINTER(_I)]),
    "fmi2GetBooleanStatus": (_I, [_P, _I, ctypes.POINTER(_I)]),
    "fmi2GetStringStatus": (_I, [_P, _I, ctypes.POINTER(_B)]),
}


class NativeLib:
    """The binary of one native FMU, loaded with ctypes (RTLD_LOCAL)."""

    def __init__(self, fmu: Path):
        md, d = extracted(fmu)
        self.md = md
        self.guid = md.guid
        self.model = md.coSimulation.modelIdentifier
        self.vars = {v.name: v for v in md.modelVariables}
        self.dir = Path(d)
        self.dll = ctypes.CDLL(str(self.dir / "binaries" / "linux64" / f"{self.model}.so"))
        for name, (res, args) in SIGNATURES.items():
            f = getattr(self.dll, name)
            f.restype, f.argtypes = res, args

    def vr(self, name: str) -> int:
        return self.vars[name].valueReference


class Raw:
    """One instance of a native FMU driven call by call: methods answer the fmi2Status
    (an int); ``logs`` keeps (status, category, message); ``outstanding`` counts the
    blocks allocated through the callbacks and not freed yet."""

    def __init__(
        self,
        lib: NativeLib,
        name: str = "raw",
        guid: str | None = None,
        fmu_type: int = CO_SIMULATION,
        logging_on: bool = False,
        instantiate: bool = True,
    ):
        self.lib = lib
        self.logs: list[tuple[int, str, str]] = []
        self.outstanding = 0
        self.blocks: dict[int, int] = {}

        def logger(env, inst, status, category, message):
            self.logs.append((status, (category or b"").decode(), (message or b"").decode()))

        def alloc(n, size):
            p = _libc.calloc(n, size)
            if p:
                self.outstanding += 1
                self.blocks[p] = n * size
            return p

        def free(p):
            if p:
                self.outstanding -= 1
                self.blocks.pop(p, None)
            _libc.free(p)

        self._cb_refs = (LOGGER(logger), ALLOC(alloc), FREE(free), STEP_FINISHED(0))
        self.callbacks = Callbacks(*self._cb_refs, None)
        self.c = None
        if instantiate:
            self.c = lib.dll.fmi2Instantiate(
                name.encode(),
                fmu_type,
                (guid or lib.guid).encode(),
                b"",
                ctypes.byref(self.callbacks),
                0,
                int(logging_on),
            )

    def __getattr__(self, fn: str):
        """``raw.DoStep(t, h, 1)`` is ``fmi2DoStep(c, t, h, 1)``."""
        f = getattr(self.lib.dll, "fmi2" + fn)
        return lambda *args: f(self.c, *args)

    def messages(self) -> str:
        return "\n".join(m for _, _, m in self.logs)

    def last(self) -> str:
        return self.logs[-1][2] if self.logs else ""

    # ---- values by name ----
    def _arr(self, names):
        vrs = [self.lib.vr(n) for n in names]
        return (ctypes.c_uint * len(vrs))(*vrs), len(vrs)

    def set_real(self, **values) -> int:
        vr, n = self._arr(values)
        return self.lib.dll.fmi2SetReal(self.c, vr, n, (ctypes.c_double * n)(*values.values()))

    def set_integer(self, **values) -> int:
        vr, n = self._arr(values)
        return self.lib.dll.fmi2SetInteger(self.c, vr, n, (ctypes.c_int * n)(*values.values()))

    def set_boolean(self, **values) -> int:
        vr, n = self._arr(values)
        return self.lib.dll.fmi2SetBoolean(self.c, vr, n, (ctypes.c_int * n)(*values.values()))

    def get_real(self, *names) -> tuple[int, list[float]]:
        vr, n = self._arr(names)
        out = (ctypes.c_double * n)()
        st = self.lib.dll.fmi2GetReal(self.c, vr, n, out)
        return st, list(out)

    def set_param(self, name, value) -> int:
        t = self.lib.vars[name].type
        if t == "Real":
            return self.set_real(**{name: value})
        if t == "Integer":
            return self.set_integer(**{name: value})
        return self.set_boolean(**{name: int(bool(value))})

    def start(self, params: dict | None = None, t0: float = 0.0) -> None:
        """setupExperiment, initialisation with ``params``; asserts every status is OK."""
        assert self.SetupExperiment(0, 0.0, t0, 0, 0.0) == OK, self.messages()
        assert self.EnterInitializationMode() == OK, self.messages()
        for k, v in (params or {}).items():
            assert self.set_param(k, v) == OK, self.messages()
        assert self.ExitInitializationMode() == OK, self.messages()

    def get_state(self) -> ctypes.c_void_p:
        s = ctypes.c_void_p()
        assert self.GetFMUstate(ctypes.byref(s)) == OK, self.messages()
        return s

    def serialize(self, s) -> bytes:
        n = ctypes.c_size_t()
        assert self.SerializedFMUstateSize(s, ctypes.byref(n)) == OK, self.messages()
        buf = ctypes.create_string_buffer(n.value)
        assert self.SerializeFMUstate(s, buf, n.value) == OK, self.messages()
        return buf.raw

    def deserialize(self, data: bytes) -> tuple[int, ctypes.c_void_p]:
        s = ctypes.c_void_p()
        st = self.DeSerializeFMUstate(data, len(data), ctypes.byref(s))
        return st, s

    def free_state(self, s) -> int:
        return self.FreeFMUstate(ctypes.byref(s))

    def free(self) -> None:
        if self.c:
            self.lib.dll.fmi2FreeInstance(self.c)
            self.c = None


# ---- twin runs through fmpy ------------------------------------------------------------
def stimulus(name: str, k: int) -> float:
    """A deterministic input of port ``name`` at step k: the signals of a loop tracking a
    50 Hz, 10 um sine with a 2-sample lag, a 700 Hz ripple on the sensor and a slow
    disturbance; large enough to drive the Bouc-Wen feedforward through its loops."""
    t = k * H
    w = 2 * math.pi * 50.0
    if name == "u":
        return 2.0 * math.sin(w * t) + 0.5
    if name == "disturbance":
        return 0.01 * math.sin(2 * math.pi * 300.0 * t)
    if name == "y_ref":
        return 10.0 * math.sin(w * t)
    if name == "dy_ref":
        return 10.0 * w * math.cos(w * t)
    if name == "y_s":
        return (10.0 * math.sin(w * (t - 2 * H)) + 0.05 * math.sin(2 * math.pi * 700.0 * t)) / 5.0
    raise KeyError(name)


def run_twin(
    fmu: Path, params: dict, n: int, h: float = H, t0: float = 0.0, inputs=stimulus, hs=None
) -> tuple[list[str], np.ndarray]:
    """(output names, rows): the outputs after initialisation, then after each of n steps
    of size h (or ``hs[k]``) with ``inputs(name, k)`` set before step k (through FMU2Slave)."""
    with FmuInstance(fmu, "twin", params=params, start_time=t0) as f:
        ins = [v for v, x in f.vars.items() if x.causality == "input"]
        outs = [v for v, x in f.vars.items() if x.causality == "output"]
        rows = [[f.get(o) for o in outs]]
        t = t0
        for k in range(n):
            for name in ins:
                f.set(name, inputs(name, k))
            hk = h if hs is None else hs[k]
            f.do_step(t, hk)
            t = t0 + (k + 1) * h if hs is None else t + hk
            rows.append([f.get(o) for o in outs])
    return outs, np.array(rows, dtype=float)


_SYSTEM_LIBM: dict[str, Path] = {}


def native_fmu_system_libm(model: str) -> Path:
    """The native twin of ``model`` built with the C library's exp, log, pow, sin, cos, hypot,
    log1p instead of the FMUs' own (``build_native.py --system-libm``, linux64 only; every
    model once per test process): the Python twins call the C library's (``math.exp``,
    ``x ** y``, ...), so a test that compares the twins bit for bit (the same operations in
    the same order) compares this build.  The shipped FMUs (:func:`native_fmu`) compute those
    functions themselves (``common/detmath.c``: the same bits on every platform, correctly
    rounded where glibc's are not always) and agree with the Python twins within the bounds
    of tests/native/test_native_agreement.py."""
    if not _built():
        pytest.skip("no C compiler: native FMUs are not built")
    if not _SYSTEM_LIBM:
        import atexit
        import shutil
        import subprocess
        import sys
        import tempfile

        dest = Path(tempfile.mkdtemp(prefix="nanopos_native_libm_"))
        atexit.register(shutil.rmtree, dest, ignore_errors=True)
        script = build_fmus.ROOT / "fmus" / "native" / "build_native.py"
        r = subprocess.run(
            [sys.executable, str(script), "--dest", str(dest), "--platforms", "linux64", "--system-libm"],
            capture_output=True,
            text=True,
        )
        if r.returncode != 0:
            pytest.fail(f"build_native.py --system-libm failed:\n{r.stdout}{r.stderr}")
        _SYSTEM_LIBM.update({p.stem: p for p in dest.glob("*.fmu")})
    return _SYSTEM_LIBM[model]


def compare_twins(
    model: str, params: dict, n: int, system_libm: bool = False, **kw
) -> tuple[list[str], np.ndarray, np.ndarray]:
    """(outputs, python rows, native rows) of both twins on the same inputs; ``system_libm``:
    the native twin built with the C library's elementary functions
    (:func:`native_fmu_system_libm`), else the shipped one."""
    outs_p, a = run_twin(python_fmu(model), params, n, **kw)
    outs_n, b = run_twin(native_fmu_system_libm(model) if system_libm else native_fmu(model), params, n, **kw)
    assert outs_p == outs_n
    return outs_p, a, b


def open_loop(f, k0: int, steps: int, freq: float, sensor, outputs, h: float = H) -> list:
    """Drive a controller FMU instance ``f`` open loop from step ``k0`` for ``steps`` steps:
    the triangle of ``freq`` Hz (tests/test_gfntsmc.triangle) as y_ref / dy_ref and
    ``sensor(k, y_ref)`` as y_s (inputs independent of the outputs); the rows of ``outputs``."""
    from test_gfntsmc import triangle

    rows = []
    for k in range(k0, k0 + steps):
        yr, dyr = triangle(k * h, freq)
        f.set("y_ref", yr)
        f.set("dy_ref", dyr)
        f.set("y_s", sensor(k, yr))
        f.do_step(k * h, h)
        rows.append([f.get(n) for n in outputs])
    return rows


def common_test_lib(out: Path, files, *defines: str) -> Path:
    """Files of fmus/native/common (names) as one shared library for ctypes, compiled with the
    native FMUs' flags (``build_native.CFLAGS``) and every function exported
    (``-DNANOPOS_EXPORT_ALL``, so not ``-fvisibility=hidden``), plus ``defines``; skips the
    test when there is no C compiler."""
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler (gcc) on this machine")
    flags = [f for f in build_fmus._native().CFLAGS if f != "-fvisibility=hidden"]
    common = build_fmus.NATIVE / "common"
    cmd = [cc, *flags, "-shared", "-DNANOPOS_EXPORT_ALL", *defines, "-o", str(out)]
    subprocess.run(
        [*cmd, *(str(common / f) for f in files), "-lm"], check=True, capture_output=True, text=True
    )
    return out
