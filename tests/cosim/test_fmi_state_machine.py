"""The FMI 2.0 Co-Simulation state machine, enforced by every project FMU.

For each FMU, each state (instantiated, initializationMode, stepComplete, terminated)
and each function that reaches the FMU's Python side, the call gets fmi2OK where the
standard's table (FMI 2.0.4, section 4.2.4) allows it, else an error status: fmi2Discard
for fmi2DoStep (nothing changed), fmi2Fatal for the others (pythonfmu 0.7.0 lets Python
answer only OK, Discard from doStep, and Fatal), with a message at error level naming
the call and the state.  After a Fatal every call answers Fatal; fmi2Reset gives a
fresh instance.  The table below is written from the standard, not from the code.

fmi2DoStep: the communication point must be the end of the last step within a
relative tolerance of 1e-9 (``nanopos.cosim.slave.T_RTOL``), finite, and the step size
finite and positive; otherwise fmi2Discard with the state untouched.
"""

from __future__ import annotations

import gc
import math

import build_fmus
import pytest
from fmi_fuzz_engine import DISCARD, ERROR, FATAL, OK, Raw
from test_lifecycle import stimulus

pytestmark = pytest.mark.fmu
MODELS = sorted(build_fmus.expected_fmus())
H = 5e-5

# the standard's table, for the functions our Python side answers
# (fmi2SetReal: "param" = a parameter, variability fixed; "input" = an input)
ALLOWED = {
    "setupExperiment": {"instantiated"},
    "enterInitializationMode": {"instantiated"},
    "exitInitializationMode": {"initializationMode"},
    "doStep": {"stepComplete"},
    "terminate": {"stepComplete"},
    "getReal": {"initializationMode", "stepComplete", "terminated"},
    "setReal param": {"instantiated", "initializationMode"},
    # the standard lists initializationMode and stepComplete; we accept inputs from
    # instantiation on, as fmpy sets them there (nanopos.cosim.slave.SET_INPUT)
    "setReal input": {"instantiated", "initializationMode", "stepComplete"},
    "getFMUstate": {"instantiated", "initializationMode", "stepComplete", "terminated"},
}
STATES = ["instantiated", "initializationMode", "stepComplete", "terminated"]


def _first(md_vars, causality, type_="Real"):
    for v in md_vars:
        if v.causality == causality and v.type == type_:
            return v
    return None


def drive_to(f: Raw, state: str):
    """Bring a fresh instance into ``state`` (every call must succeed)."""
    if state == "instantiated":
        return
    assert f.call(f.fmu.setupExperiment, None, 0.0, None)[0] == OK
    assert f.call(f.fmu.enterInitializationMode)[0] == OK
    if state == "initializationMode":
        return
    assert f.call(f.fmu.exitInitializationMode)[0] == OK
    assert f.call(f.fmu.doStep, 0.0, H, True)[0] == OK
    if state == "stepComplete":
        return
    assert f.call(f.fmu.terminate)[0] == OK


def do_call(f: Raw, call: str):
    vs = list(f.vars.values())
    fmu = f.fmu
    if call == "setupExperiment":
        return f.call(fmu.setupExperiment, None, 0.0, None)
    if call == "enterInitializationMode":
        return f.call(fmu.enterInitializationMode)
    if call == "exitInitializationMode":
        return f.call(fmu.exitInitializationMode)
    if call == "doStep":
        # the next communication point of the state: 0 before the first step
        return f.call(fmu.doStep, H if f.stepped else 0.0, H, True)
    if call == "terminate":
        return f.call(fmu.terminate)
    if call == "getReal":
        v = _first(vs, "output")
        return f.call(fmu.getReal, [v.valueReference])
    if call == "setReal param":
        v = _first(vs, "parameter")
        return f.call(fmu.setReal, [v.valueReference], [float(v.start)])
    if call == "setReal input":
        v = _first(vs, "input")
        return f.call(fmu.setReal, [v.valueReference], [0.0])
    if call == "getFMUstate":
        st, s = f.call(fmu.getFMUstate)
        if st == OK:
            fmu.freeFMUstate(s)
        return st, None
    raise ValueError(call)


CASES = [(m, s, c) for m in MODELS for s in STATES for c in ALLOWED]


@pytest.mark.parametrize("model,state,call", CASES, ids=[f"{m}-{s}-{c}" for m, s, c in CASES])
def test_every_call_in_every_state(fmu_dir, model, state, call):
    f = Raw(fmu_dir / f"{model}.fmu", "sm")
    try:
        if call == "setReal input" and not _first(f.vars.values(), "input"):
            pytest.skip("no input")
        drive_to(f, state)
        f.stepped = state in ("stepComplete", "terminated")
        n = len(f.logs)
        st, _ = do_call(f, call)
        allowed = state in ALLOWED[call]
        if allowed:
            assert st == OK, (st, f.logs[n:])
            return
        assert st == (DISCARD if call == "doStep" else FATAL), (st, f.logs[n:])
        errors = [m for s, m in f.logs[n:] if s >= ERROR]
        fmi_name = "fmi2" + call.split()[0][0].upper() + call.split()[0][1:]
        assert any(fmi_name in m and f"state {state}" in m for m in errors), errors
        if st == FATAL:  # the instance is dead now: every call answers Fatal, naming the state
            n = len(f.logs)
            v = _first(f.vars.values(), "output")
            assert f.call(f.fmu.getReal, [v.valueReference])[0] == FATAL
            assert any("state fatal" in m for _, m in f.logs[n:])
            # fmi2Reset gives a fresh instance that runs
            assert f.call(f.fmu.reset)[0] == OK
            f.stepped = False
            drive_to(f, "stepComplete")
    finally:
        f.free()


def test_the_table_covers_each_state():
    # every state allows some calls and forbids others: the matrix above is not trivial
    for s in STATES:
        assert any(s in a for a in ALLOWED.values())
        assert any(s not in a for a in ALLOWED.values())


def _stepping(fmu_dir, model, name="t"):
    f = Raw(fmu_dir / f"{model}.fmu", name)
    drive_to(f, "initializationMode")
    assert f.call(f.fmu.exitInitializationMode)[0] == OK
    return f


def _outputs(f):
    outs = [v for v in f.vars.values() if v.causality == "output" and v.type == "Real"]
    return f.fmu.getReal([v.valueReference for v in outs])


def _drive(f, k0, n):
    ins = [v for v in f.vars.values() if v.causality == "input"]
    rows = []
    for k in range(k0, k0 + n):
        if ins:
            f.fmu.setReal([v.valueReference for v in ins], [stimulus(v.name, k) for v in ins])
        assert f.call(f.fmu.doStep, k * H, H, True)[0] == OK, f.logs[-3:]
        rows.append(_outputs(f))
    return rows


@pytest.mark.parametrize("model", MODELS)
def test_do_step_time_must_continue_the_last_step(fmu_dir, model):
    f = _stepping(fmu_dir, model)
    g = _stepping(fmu_dir, model, "ref")
    try:
        _drive(f, 0, 20)
        _drive(g, 0, 20)
        tn = 20 * H  # the end of the last step
        bad = [math.nan, math.inf, -math.inf, tn - H, tn + H, 0.0, tn * (1 + 3e-9), -tn]
        saved = f.fmu.getFMUstate()
        for t in bad:
            before = _outputs(f)
            n = len(f.logs)
            assert f.call(f.fmu.doStep, t, H, True)[0] == DISCARD, (t, f.logs[n:])
            msg = " ".join(m for s, m in f.logs[n:] if s >= ERROR)
            assert "fmi2DoStep" in msg and repr(t) in msg, msg
            assert _outputs(f) == before  # state untouched
            # stepFailed (FMI 2.0): no step until a state taken before is restored
            assert f.call(f.fmu.doStep, tn, H, True)[0] == DISCARD
            assert f.call(f.fmu.setFMUstate, saved)[0] == OK
        f.fmu.freeFMUstate(saved)
        # within the tolerance (a master computing t = k*h or t += h): accepted
        ins = [v for v in f.vars.values() if v.causality == "input"]
        for x in (f, g):
            if ins:
                x.fmu.setReal([v.valueReference for v in ins], [stimulus(v.name, 20) for v in ins])
        t_k = (20 * H) * (1 + 4e-10)
        assert f.call(f.fmu.doStep, t_k, H, True)[0] == OK, f.logs[-3:]
        assert g.call(g.fmu.doStep, 20 * H, H, True)[0] == OK
        # the refused calls changed nothing: the same outputs as the instance that never saw them
        # (the reference computes from the absolute time: there t_k's last bits may show)
        if model != "ScanReference":
            assert _outputs(f) == _outputs(g)
    finally:
        f.free()
        g.free()


@pytest.mark.parametrize("h", [0.0, -H, math.nan, math.inf, -math.inf])
def test_bad_step_sizes_are_discarded(fmu_dir, h):
    f = _stepping(fmu_dir, "PidController")
    try:
        n = len(f.logs)
        saved = f.fmu.getFMUstate()
        assert f.call(f.fmu.doStep, 0.0, h, True)[0] == DISCARD
        assert any(repr(h) in m and "step size" in m for _, m in f.logs[n:])
        assert f.call(f.fmu.doStep, 0.0, H, True)[0] == DISCARD  # stepFailed (FMI 2.0)
        assert f.call(f.fmu.setFMUstate, saved)[0] == OK  # the state before: back to stepComplete
        assert f.call(f.fmu.doStep, 0.0, H, True)[0] == OK  # the same step, fixed, goes on
        f.fmu.freeFMUstate(saved)
    finally:
        f.free()


def test_exit_initialization_mid_run_is_refused_and_rebuilds_nothing(fmu_dir):
    """(Before: a mid-run fmi2ExitInitializationMode rebuilt the PID's core: u 8.875 -> 0.)"""
    f = _stepping(fmu_dir, "PidController")
    try:
        vr = {v.name: v.valueReference for v in f.vars.values()}
        f.fmu.setReal([vr["y_ref"]], [5.0])
        for k in range(10):
            assert f.call(f.fmu.doStep, k * H, H, True)[0] == OK
        assert f.fmu.getReal([vr["u"]])[0] != 0.0
        n = len(f.logs)
        assert f.call(f.fmu.exitInitializationMode)[0] == FATAL
        assert any("fmi2ExitInitializationMode" in m and "state stepComplete" in m for _, m in f.logs[n:])
        assert f.call(f.fmu.doStep, 10 * H, H, True)[0] == FATAL  # dead: no silent restart
    finally:
        f.free()


def test_setup_experiment_start_time_is_the_first_communication_point(fmu_dir):
    f = Raw(fmu_dir / "PiezoAxis.fmu", "t0")
    try:
        assert f.call(f.fmu.setupExperiment, None, 2.5, None)[0] == OK
        f.fmu.enterInitializationMode()
        f.fmu.exitInitializationMode()
        saved = f.fmu.getFMUstate()
        assert f.call(f.fmu.doStep, 0.0, H, True)[0] == DISCARD  # not the start time
        f.fmu.setFMUstate(saved)  # out of stepFailed
        f.fmu.freeFMUstate(saved)
        assert f.call(f.fmu.doStep, 2.5, H, True)[0] == OK
        assert f.call(f.fmu.doStep, 2.5 + H, H, True)[0] == OK
    finally:
        f.free()
    for t0 in (math.nan, math.inf):
        g = Raw(fmu_dir / "PiezoAxis.fmu", "t0bad")
        try:
            assert g.call(g.fmu.setupExperiment, None, t0, None)[0] == FATAL
            assert any("startTime" in m and repr(t0) in m for _, m in g.logs)
        finally:
            g.free()
    gc.collect()  # a reference-count fault would surface here


RESOURCE_CHILD = """
import ctypes, os, sys
import fmpy.fmi2 as F
from nanopos.cosim.fmi_host import extracted
md, unzip = extracted(sys.argv[1])
unzip = str(unzip)
res = {"null": None, "empty": b"", "wrong": b"file:///nonexistent/resources",
       "path": (unzip + "/resources").encode(),
       "uri": ("file://" + unzip + "/resources").encode()}[sys.argv[2]]
f = F.FMU2Slave(guid=md.guid, unzipDirectory=unzip, instanceName="r",
                modelIdentifier=md.coSimulation.modelIdentifier)
cb = F.fmi2CallbackFunctions()
cb.logger = F.fmi2CallbackLoggerTYPE(lambda *a: None)
cb.allocateMemory = F.fmi2CallbackAllocateMemoryTYPE(F.calloc)
cb.freeMemory = F.fmi2CallbackFreeMemoryTYPE(F.free)
c = f.fmi2Instantiate(b"r", 1, md.guid.encode(), res, ctypes.byref(cb), 0, 0)
print("instantiated", bool(c), flush=True)
os._exit(0)
"""


@pytest.mark.parametrize(
    "location,survives", [("null", False), ("empty", False), ("wrong", False), ("path", True), ("uri", True)]
)
def test_what_pythonfmu_crashes_on_before_our_code(fmu_dir, location, survives):
    """docs/drop-in.md "What crashes before our code": pythonfmu 0.7.0's fmi2Instantiate
    with a resource location that is NULL, empty or wrong kills the host before any of
    our Python runs.  Should a pythonfmu release fix it, this test says so."""
    import os
    import subprocess
    import sys

    env = {**os.environ, "PYTHONPATH": str(fmu_dir.parents[1] / "src")}
    p = subprocess.run(
        [sys.executable, "-c", RESOURCE_CHILD, str(fmu_dir / "PidController.fmu"), location],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    if survives:
        assert p.returncode == 0 and "instantiated True" in p.stdout, p.stderr[-2000:]
    else:
        assert p.returncode in (-6, -11, 134, 139), (p.returncode, p.stdout, p.stderr[-2000:])
