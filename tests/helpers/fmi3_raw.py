"""A raw ctypes binding of a native FMI 3.0 FMU (build/fmus/fmi3): every fmi3 call answers
its status instead of raising, the logMessage callback keeps every message.  The FMI 3.0
counterpart of ``native_helpers.NativeLib`` / ``Raw`` (tests/native/test_fmi3*.py, the fuzz
engine).
"""

from __future__ import annotations

import ctypes
from pathlib import Path

from nanopos.cosim.fmi_host import extracted

OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4
PLATFORM = "x86_64-linux"

LOG_MESSAGE = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_char_p)
INTERMEDIATE = ctypes.CFUNCTYPE(
    None,
    ctypes.c_void_p,
    ctypes.c_double,
    ctypes.c_bool,
    ctypes.c_bool,
    ctypes.c_bool,
    ctypes.c_bool,
    ctypes.POINTER(ctypes.c_bool),
    ctypes.POINTER(ctypes.c_double),
)

_D, _I, _U, _S, _P, _B, _Bo = (
    ctypes.c_double,
    ctypes.c_int,
    ctypes.c_uint32,
    ctypes.c_size_t,
    ctypes.c_void_p,
    ctypes.c_char_p,
    ctypes.c_bool,
)
_VR = ctypes.POINTER(ctypes.c_uint32)
_PBo = ctypes.POINTER(ctypes.c_bool)
SIGNATURES = {
    "fmi3GetVersion": (_B, []),
    "fmi3SetDebugLogging": (_I, [_P, _Bo, _S, ctypes.POINTER(_B)]),
    "fmi3InstantiateCoSimulation": (
        _P,
        [_B, _B, _B, _Bo, _Bo, _Bo, _Bo, _VR, _S, _P, LOG_MESSAGE, INTERMEDIATE],
    ),
    "fmi3InstantiateModelExchange": (_P, [_B, _B, _B, _Bo, _Bo, _P, LOG_MESSAGE]),
    "fmi3FreeInstance": (None, [_P]),
    "fmi3EnterInitializationMode": (_I, [_P, _Bo, _D, _D, _Bo, _D]),
    "fmi3ExitInitializationMode": (_I, [_P]),
    "fmi3EnterEventMode": (_I, [_P]),
    "fmi3EnterStepMode": (_I, [_P]),
    "fmi3Terminate": (_I, [_P]),
    "fmi3Reset": (_I, [_P]),
    "fmi3GetFloat64": (_I, [_P, _VR, _S, ctypes.POINTER(_D), _S]),
    "fmi3SetFloat64": (_I, [_P, _VR, _S, ctypes.POINTER(_D), _S]),
    "fmi3GetInt32": (_I, [_P, _VR, _S, ctypes.POINTER(ctypes.c_int32), _S]),
    "fmi3SetInt32": (_I, [_P, _VR, _S, ctypes.POINTER(ctypes.c_int32), _S]),
    "fmi3GetBoolean": (_I, [_P, _VR, _S, _PBo, _S]),
    "fmi3SetBoolean": (_I, [_P, _VR, _S, _PBo, _S]),
    "fmi3GetFloat32": (_I, [_P, _VR, _S, ctypes.POINTER(ctypes.c_float), _S]),
    "fmi3GetString": (_I, [_P, _VR, _S, ctypes.POINTER(_B), _S]),
    "fmi3GetFMUState": (_I, [_P, ctypes.POINTER(_P)]),
    "fmi3SetFMUState": (_I, [_P, _P]),
    "fmi3FreeFMUState": (_I, [_P, ctypes.POINTER(_P)]),
    "fmi3SerializedFMUStateSize": (_I, [_P, _P, ctypes.POINTER(_S)]),
    "fmi3SerializeFMUState": (_I, [_P, _P, ctypes.c_char_p, _S]),
    "fmi3DeserializeFMUState": (_I, [_P, ctypes.c_char_p, _S, ctypes.POINTER(_P)]),
    "fmi3GetNumberOfVariableDependencies": (_I, [_P, _U, ctypes.POINTER(_S)]),
    "fmi3DoStep": (_I, [_P, _D, _D, _Bo, _PBo, _PBo, _PBo, ctypes.POINTER(_D)]),
    "fmi3UpdateDiscreteStates": (_I, [_P, _PBo, _PBo, _PBo, _PBo, _PBo, ctypes.POINTER(_D)]),
    "fmi3GetOutputDerivatives": (_I, [_P, _VR, _S, ctypes.POINTER(ctypes.c_int32), ctypes.POINTER(_D), _S]),
    "fmi3GetDirectionalDerivative": (
        _I,
        [_P, _VR, _S, _VR, _S, ctypes.POINTER(_D), _S, ctypes.POINTER(_D), _S],
    ),
    "fmi3EnterConfigurationMode": (_I, [_P]),
    "fmi3EnterContinuousTimeMode": (_I, [_P]),
    "fmi3SetTime": (_I, [_P, _D]),
    "fmi3ActivateModelPartition": (_I, [_P, _U, _D]),
}


class Fmi3Lib:
    """The binary of one native FMI 3.0 FMU, loaded with ctypes (RTLD_LOCAL)."""

    def __init__(self, fmu: Path):
        md, d = extracted(fmu)
        self.md = md
        self.token = md.guid  # fmpy reads instantiationToken into .guid
        self.model = md.coSimulation.modelIdentifier
        self.vars = {v.name: v for v in md.modelVariables}
        self.dir = Path(d)
        self.path = self.dir / "binaries" / PLATFORM / f"{self.model}.so"
        self.dll = ctypes.CDLL(str(self.path))
        for name, (res, args) in SIGNATURES.items():
            f = getattr(self.dll, name)
            f.restype, f.argtypes = res, args

    def vr(self, name: str) -> int:
        return self.vars[name].valueReference


class Raw3:
    """One instance driven call by call: methods answer the fmi3Status (an int); ``logs``
    keeps (status, category, message)."""

    def __init__(
        self,
        lib: Fmi3Lib,
        name: str = "raw3",
        token: str | None = None,
        logging_on: bool = False,
        event_mode: bool = False,
        instantiate: bool = True,
    ):
        self.lib = lib
        self.logs: list[tuple[int, str, str]] = []

        def log_message(env, status, category, message):
            self.logs.append((status, (category or b"").decode(), (message or b"").decode()))

        self._cb = LOG_MESSAGE(log_message)
        self._iu = INTERMEDIATE()
        self.c = None
        if instantiate:
            self.c = lib.dll.fmi3InstantiateCoSimulation(
                name.encode(),
                (token or lib.token).encode(),
                b"",
                False,
                logging_on,
                event_mode,
                False,
                None,
                0,
                None,
                self._cb,
                self._iu,
            )

    def __getattr__(self, fn: str):
        """``raw.DoStep(t, h, ...)`` is ``fmi3DoStep(c, t, h, ...)``."""
        f = getattr(self.lib.dll, "fmi3" + fn)
        return lambda *args: f(self.c, *args)

    def messages(self) -> str:
        return "\n".join(m for _, _, m in self.logs)

    def last(self) -> str:
        return self.logs[-1][2] if self.logs else ""

    def _arr(self, names):
        vrs = [self.lib.vr(n) for n in names]
        return (ctypes.c_uint32 * len(vrs))(*vrs), len(vrs)

    def set_real(self, **values) -> int:
        vr, n = self._arr(values)
        return self.lib.dll.fmi3SetFloat64(self.c, vr, n, (ctypes.c_double * n)(*values.values()), n)

    def set_integer(self, **values) -> int:
        vr, n = self._arr(values)
        return self.lib.dll.fmi3SetInt32(self.c, vr, n, (ctypes.c_int32 * n)(*values.values()), n)

    def set_boolean(self, **values) -> int:
        vr, n = self._arr(values)
        return self.lib.dll.fmi3SetBoolean(self.c, vr, n, (ctypes.c_bool * n)(*values.values()), n)

    def get_real(self, *names) -> tuple[int, list[float]]:
        vr, n = self._arr(names)
        out = (ctypes.c_double * n)()
        st = self.lib.dll.fmi3GetFloat64(self.c, vr, n, out, n)
        return st, list(out)

    def set_param(self, name, value) -> int:
        t = self.lib.vars[name].type
        if t == "Float64":
            return self.set_real(**{name: value})
        if t == "Int32":
            return self.set_integer(**{name: value})
        return self.set_boolean(**{name: bool(value)})

    def start(self, params: dict | None = None, t0: float = 0.0) -> None:
        assert self.EnterInitializationMode(False, 0.0, t0, False, 0.0) == OK, self.messages()
        for k, v in (params or {}).items():
            assert self.set_param(k, v) == OK, self.messages()
        assert self.ExitInitializationMode() == OK, self.messages()

    def do_step(self, t: float, h: float) -> tuple[int, float]:
        """(status, lastSuccessfulTime)."""
        flags = [ctypes.c_bool(True) for _ in range(3)]
        last = ctypes.c_double(-1.0)
        st = self.DoStep(t, h, True, *[ctypes.byref(f) for f in flags], ctypes.byref(last))
        if st <= DISCARD:  # a refused call (fmi3Error) need not write them
            assert not any(f.value for f in flags), "fmi3DoStep set eventHandlingNeeded/terminate/earlyReturn"
        return st, last.value

    def get_state(self) -> ctypes.c_void_p:
        s = ctypes.c_void_p()
        assert self.GetFMUState(ctypes.byref(s)) == OK, self.messages()
        return s

    def serialize(self, s) -> bytes:
        n = ctypes.c_size_t()
        assert self.SerializedFMUStateSize(s, ctypes.byref(n)) == OK, self.messages()
        buf = ctypes.create_string_buffer(n.value)
        assert self.SerializeFMUState(s, buf, n.value) == OK, self.messages()
        return buf.raw

    def deserialize(self, data: bytes) -> tuple[int, ctypes.c_void_p]:
        s = ctypes.c_void_p()
        st = self.DeserializeFMUState(data, len(data), ctypes.byref(s))
        return st, s

    def free_state(self, s) -> int:
        return self.FreeFMUState(ctypes.byref(s))

    def free(self) -> None:
        if self.c:
            self.lib.dll.fmi3FreeInstance(self.c)
            self.c = None
