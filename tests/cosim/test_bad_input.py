"""Bad input table: every case is answered by an FMI error status with a log message
at error level naming the variable and the value, and the host goes on.

Policy (nanopos.cosim.slave, docs/fmu-errors.md): a non-finite
input or a step size that is not finite and positive -> fmi2Discard (state
untouched: the same instance steps on once the input is fixed); a bad parameter
(non-finite, out of range, breaking a constraint of the law), a fixed parameter set
after initialisation or an unknown value reference -> fmi2Fatal (the instance is
freed; a fresh one runs normally in the same process).

Each row drives the FMU through the raw FMI 2.0 API (fmpy's FMU2Slave, one call at a
time) so that the status of the very call that fails, and the log status, are seen.
"""

from __future__ import annotations

import gc
import math

import pytest
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

from nanopos.cosim.fmi_host import extracted

try:
    from fmpy import calloc, free
except ImportError:  # pragma: no cover
    from fmpy.fmi2 import calloc, free

pytestmark = pytest.mark.fmu
H = 5e-5
DISCARD, ERROR, FATAL = 2, 3, 4
NAN, INF = math.nan, math.inf

# (model, kind, name, value): kind "input" (set, then doStep -> Discard), "step" (doStep with
# step size value -> Discard), "param" (set in initialisation mode; the set or
# exitInitializationMode -> Fatal), "fixed" (set after initialisation -> Fatal),
# "vr_get" / "vr_set" (value reference `value` that does not exist -> Fatal).
# "params" rows give several parameters at once (name: the one the message must name).
CASES = [
    # non-finite inputs
    ("PiezoAxis", "input", "u", NAN),
    ("PiezoAxis", "input", "disturbance", INF),
    ("PidController", "input", "y_s", NAN),
    ("PidController", "input", "y_ref", -INF),
    ("PpfiController", "input", "y_s", INF),
    ("GfntsmcController", "input", "y_s", NAN),
    ("GfntsmcController", "input", "dy_ref", INF),
    ("LhosmcController", "input", "y_ref", NAN),
    # step sizes that are not finite and positive
    ("PiezoAxis", "step", "step size", 0.0),
    ("ScanReference", "step", "step size", -H),
    ("PidController", "step", "step size", NAN),
    ("PpfiController", "step", "step size", -INF),
    ("GfntsmcController", "step", "step size", INF),
    ("LhosmcController", "step", "step size", 0.0),
    # GFNTSMC exponents against the paper's constraints (tuned preset: n = 2 uses p8/q8)
    ("GfntsmcController", "param", "p8", 26),  # even p
    ("GfntsmcController", "param", "q8", 12),  # even q
    ("GfntsmcController", "param", "p8", 27),  # 27/13 > n-j+1 = 2
    ("GfntsmcController", "param", "p8", 11),  # 11/13 < n-j = 1
    ("GfntsmcController", "params", "p0", dict(design_modes=4, design_delay=2, p0=131)),  # n=10: 131/13 > 10
    ("GfntsmcController", "params", "lam1", dict(lam1=7, lam2=5)),  # lam1/lam2 on the wrong side of 1
    ("GfntsmcController", "params", "lam3", dict(lam3=5, lam4=7)),  # lam3/lam4 on the wrong side of 1
    ("GfntsmcController", "param", "lam2", 4),  # even lambda
    # beta / alpha not positive
    ("GfntsmcController", "param", "alpha", 0.0),
    ("GfntsmcController", "param", "beta", -1e-4),
    ("LhosmcController", "param", "beta", 0.0),
    # negative gains where the law needs them positive
    ("GfntsmcController", "param", "phi1", -1.0),
    ("GfntsmcController", "param", "phi3", -20.0),
    ("LhosmcController", "param", "phi1", -100.0),
    ("PidController", "param", "KP", -1.5),
    ("PidController", "param", "KI", -6500.0),
    ("PpfiController", "param", "KI", -1490.0),
    # plant: eps that makes the plant unstable (poles cross into the right half plane at
    # -0.995; every a_k times 1 + eps <= 0 at -1 and below), non-finite
    ("PiezoAxis", "param", "eps", -0.995),
    ("PiezoAxis", "param", "eps", -1.0),
    ("PiezoAxis", "param", "eps", -3.0),
    ("PiezoAxis", "param", "eps", NAN),
    ("ScanReference", "param", "frequency", 0.0),
    # a fixed parameter set after initialisation
    ("PidController", "fixed", "KD", 1e-3),
    ("GfntsmcController", "fixed", "alpha", 2.0),
    ("PiezoAxis", "fixed", "eps", 0.1),
    # value references that do not exist
    ("PiezoAxis", "vr_get", "value reference", 99999),
    ("GfntsmcController", "vr_set", "value reference", 4242),
]


def _id(case):
    model, kind, name, value = case
    v = "+".join(f"{k}={x}" for k, x in value.items()) if isinstance(value, dict) else repr(value)
    return f"{model}-{kind}-{name}-{v}"


class RawInstance:
    """One FMU instance through fmpy's raw FMU2Slave: statuses per call, logs kept."""

    def __init__(self, fmu, name):
        md, unzip = extracted(fmu)
        self.vars = {v.name: v for v in md.modelVariables}
        self.logs: list[tuple[int, str]] = []

        def logger(env, inst, status, category, message):
            self.logs.append((int(status), message.decode("utf-8", "replace")))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._cb = cb
        self.fmu = FMU2Slave(
            guid=md.guid,
            unzipDirectory=unzip,
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName=name,
        )
        self.fmu.instantiate(callbacks=cb, loggingOn=True)
        self.fmu.setupExperiment(startTime=0.0)

    def status(self, fn, *args) -> int:
        try:
            fn(*args)
        except Exception as exc:  # fmpy's FMICallException carries the status
            st = getattr(exc, "status", None)
            if st is None:
                raise
            return int(st)
        return 0

    def setter(self, name, value):
        v = self.vars[name]
        vr = [v.valueReference]
        if v.type == "Real":
            return lambda: self.fmu.setReal(vr, [float(value)])
        if v.type == "Integer":
            return lambda: self.fmu.setInteger(vr, [int(value)])
        return lambda: self.fmu.setBoolean(vr, [bool(value)])

    def error_text(self) -> str:
        return " | ".join(m for s, m in self.logs if s >= ERROR)

    def free(self):
        # fmi2FreeInstance only: the library stays loaded (see nanopos.cosim.fmi_host)
        self.fmu.fmi2FreeInstance(self.fmu.component)


def _value_text(value):
    if isinstance(value, float):
        return repr(value)
    return str(value)


@pytest.mark.parametrize("case", CASES, ids=[_id(c) for c in CASES])
def test_bad_input_gets_an_error_status_and_a_message(fmu_dir, case):
    model, kind, name, value = case
    fmu = fmu_dir / f"{model}.fmu"
    f = RawInstance(fmu, "bad")
    try:
        if kind in ("param", "params"):
            params = value if kind == "params" else {name: value}
            f.fmu.enterInitializationMode()
            st = 0
            for k, v in params.items():
                st = max(st, f.status(f.setter(k, v)))
                if st:
                    break
            if st == 0:
                st = f.status(f.fmu.exitInitializationMode)
            expected = FATAL
            value = params[name]
        else:
            f.fmu.enterInitializationMode()
            f.fmu.exitInitializationMode()
            saved = f.fmu.getFMUstate()
            if kind == "input":
                assert f.status(f.setter(name, value)) == 0  # checked at the step
                st = f.status(f.fmu.doStep, 0.0, H)
                expected = DISCARD
            elif kind == "step":
                st = f.status(f.fmu.doStep, 0.0, value)
                expected = DISCARD
            elif kind == "fixed":
                st = f.status(f.setter(name, value))
                expected = FATAL
            elif kind == "vr_get":
                st = f.status(f.fmu.getReal, [value])
                expected = FATAL
            elif kind == "vr_set":
                st = f.status(f.fmu.setReal, [value], [1.0])
                expected = FATAL
            else:  # pragma: no cover
                raise ValueError(kind)
        assert st == expected, (st, f.logs)
        text = f.error_text()  # messages logged at error level (fmi2Error or worse)
        print(f"\n{model} {kind} {name}: status {st}: {text}")
        assert name in text, text
        assert _value_text(value) in text, text
        if expected == DISCARD:
            # the values were left untouched and the instance is in stepFailed (FMI 2.0):
            # the state taken before restored, a good input / step goes on from t = 0
            assert f.status(f.fmu.doStep, 0.0, H) == DISCARD
            assert f.status(f.fmu.setFMUstate, saved) == 0
            if kind == "input":
                assert f.status(f.setter(name, 0.0)) == 0
            assert f.status(f.fmu.doStep, 0.0, H) == 0
    finally:
        f.free()
    gc.collect()  # a reference-count error would surface here, inside this test
    # the host is alive: a fresh instance of the same FMU initialises and steps
    g = RawInstance(fmu, "after")
    try:
        g.fmu.enterInitializationMode()
        g.fmu.exitInitializationMode()
        assert g.status(g.fmu.doStep, 0.0, H) == 0
    finally:
        g.free()


def test_table_size():
    assert len(CASES) >= 25
    assert {c[0] for c in CASES} >= {
        "PiezoAxis",
        "ScanReference",
        "PidController",
        "PpfiController",
        "GfntsmcController",
        "LhosmcController",
    }
