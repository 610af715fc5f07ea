"""FMU states that restore everything, refused states, and steps that never give a
non-finite output with fmi2OK.

* fmi2SetFMUstate restores every parameter, rebuilds the core from them when they
  differ from the instance's, and the outputs read right after it are the state's;
* a state of another FMU, of another structure (another layout of the internal state,
  e.g. GFNTSMC design_modes) or of another lifecycle phase, and bytes that are not a
  serialised state, are refused with fmi2Fatal and a message saying why; the host
  survives (the reference counts of pythonfmu's binary stay right: gc.collect());
* a step that would give a non-finite output is refused with fmi2Discard, the state
  untouched; parameters that would overflow are refused; subnormal inputs are fine;
* the plant's eps window is where the documentation says.
"""

from __future__ import annotations

import gc
import math
import random

import pytest
from fmi_fuzz_engine import DISCARD, ERROR, FATAL, OK, Raw
from test_lifecycle import run, stimulus

from nanopos.cosim.fmi_host import FmiError, FmuInstance

pytestmark = pytest.mark.fmu
H = 5e-5


def raw_stepping(fmu_dir, model, params=None, name="r"):
    f = Raw(fmu_dir / f"{model}.fmu", name)
    f.fmu.setupExperiment(startTime=0.0)
    f.fmu.enterInitializationMode()
    for k, v in (params or {}).items():
        var = f.vars[k]
        if var.type == "Real":
            f.fmu.setReal([var.valueReference], [float(v)])
        elif var.type == "Integer":
            f.fmu.setInteger([var.valueReference], [int(v)])
        else:
            f.fmu.setBoolean([var.valueReference], [bool(v)])
    f.fmu.exitInitializationMode()
    return f


def refused(f, fn, *args, words=()):
    n = len(f.logs)
    st, _ = f.call(fn, *args)
    text = " | ".join(m for s, m in f.logs[n:] if s >= ERROR)
    assert st == FATAL, (st, text)
    for w in words:
        assert w in text, text
    return text


# ---- restored states restore everything ---------------------------------------------
def test_pid_state_restores_its_gains_and_computes_with_them(fmu_dir):
    """(Before: a KP = 1.1 state restored into KP = 1.4 reported 1.1 and computed with 1.4.)"""
    with (
        FmuInstance(fmu_dir / "PidController.fmu", "a", {"KP": 1.1}) as a,
        FmuInstance(fmu_dir / "PidController.fmu", "b", {"KP": 1.4}) as b,
    ):
        run(a, 0, 50)
        run(b, 0, 30, scale=-0.3)
        st = a.fmu.getFMUstate()
        blob = a.fmu.serializeFMUstate(st)
        a.fmu.freeFMUstate(st)
        s2 = b.fmu.deSerializeFMUstate(blob)
        b.fmu.setFMUstate(s2)
        b.fmu.freeFMUstate(s2)
        assert b.get("KP") == 1.1
        assert b.get("u") == a.get("u")  # readable at once
        assert run(b, 50, 100) == run(a, 50, 100)  # and it computes with KP = 1.1, bit for bit


@pytest.mark.parametrize("model", ["PiezoAxis", "GfntsmcController", "PpfiController", "ScanReference"])
def test_outputs_are_the_states_right_after_restoring_into_a_fresh_instance(fmu_dir, model):
    """(Before: outputs read right after restoring into a fresh instance were 0.0.)"""
    with FmuInstance(fmu_dir / f"{model}.fmu", "src") as a, FmuInstance(fmu_dir / f"{model}.fmu", "dst") as b:
        run(a, 0, 120)
        outs = [n for n, v in a.vars.items() if v.causality == "output"]
        want = [a.get(n) for n in outs]
        assert any(w != 0 for w in want)
        blob = a.fmu.serializeFMUstate(a.fmu.getFMUstate())
        s = b.fmu.deSerializeFMUstate(blob)
        b.fmu.setFMUstate(s)
        assert [b.get(n) for n in outs] == want


def test_random_rollbacks_are_bit_identical(fmu_dir):
    """Noisy plant (its noise generator is in the state): 40 random roll-backs, each redo
    bit-identical to the first pass."""
    rnd = random.Random(12)
    with FmuInstance(fmu_dir / "PiezoAxis.fmu", "rb", {"noise_std": 1e-3, "noise_seed": 3}) as f:
        k = 0
        saved = {}
        history = {}
        for _ in range(40):
            if saved and rnd.random() < 0.5:
                k0 = rnd.choice(sorted(saved))
                f.fmu.setFMUstate(saved[k0])
                k = k0
            else:
                saved[k] = f.fmu.getFMUstate()
            n = rnd.randrange(1, 30)
            rows = run(f, k, n)
            for i, r in enumerate(rows):
                history.setdefault(k + i, r)
                assert history[k + i] == r, k + i
            k += n
        for s in saved.values():
            f.fmu.freeFMUstate(s)


# ---- refused states ----------------------------------------------------------------------
def test_state_of_another_structure_is_refused(fmu_dir):
    """(Before: a design_modes = 2 state went into a design_modes = 1 instance with OK,
    and the next step was Fatal.)"""
    a = raw_stepping(fmu_dir, "GfntsmcController", {"design_modes": 2}, "a")
    b = raw_stepping(fmu_dir, "GfntsmcController", {"design_modes": 1}, "b")
    try:
        a.fmu.doStep(0.0, H)
        st = a.fmu.getFMUstate()
        refused(b, b.fmu.setFMUstate, st, words=("fmi2SetFMUstate", "another structure"))
        a.fmu.freeFMUstate(st)
    finally:
        a.free()
        b.free()
    gc.collect()


def test_state_of_another_phase_is_refused_both_ways(fmu_dir):
    """(Before: a state taken before initialisation let a running instance go on.)"""
    early = Raw(fmu_dir / "PidController.fmu", "early")
    running = raw_stepping(fmu_dir, "PidController", name="running")
    try:
        s_early = early.fmu.getFMUstate()
        running.fmu.doStep(0.0, H)
        s_run = running.fmu.getFMUstate()
        refused(
            running,
            running.fmu.setFMUstate,
            s_early,
            words=("state instantiated", "state stepComplete", "another lifecycle phase"),
        )
        refused(early, early.fmu.setFMUstate, s_run, words=("another lifecycle phase",))
    finally:
        early.free()
        running.free()
    gc.collect()


def test_state_of_another_fmu_is_refused(fmu_dir):
    pid = raw_stepping(fmu_dir, "PidController", name="pid")
    plant = raw_stepping(fmu_dir, "PiezoAxis", name="plant")
    try:
        s = pid.fmu.getFMUstate()
        refused(plant, plant.fmu.setFMUstate, s, words=("'PidController'", "not of PiezoAxis"))
        # serialised and deserialised through the plant, it is still the PID's: refused too
        blob = plant.fmu.serializeFMUstate(s)
        pid.fmu.freeFMUstate(s)
        g = raw_stepping(fmu_dir, "PiezoAxis", name="plant2")
        try:
            s2 = g.fmu.deSerializeFMUstate(blob)
            refused(g, g.fmu.setFMUstate, s2, words=("'PidController'",))
        finally:
            g.free()
    finally:
        pid.free()
        plant.free()
    gc.collect()


@pytest.mark.parametrize("kind", ["garbage", "truncated", "empty", "json-list", "tampered"])
def test_bytes_that_are_no_state_are_refused_and_the_host_survives(fmu_dir, kind):
    a = raw_stepping(fmu_dir, "LhosmcController", name="a")
    try:
        a.fmu.doStep(0.0, H)
        blob = bytes(a.fmu.serializeFMUstate(a.fmu.getFMUstate()))
        data = {
            "garbage": bytes(random.Random(1).randrange(256) for _ in range(300)),
            "truncated": blob[: len(blob) // 2],
            "empty": b"",
            "json-list": b"[1, 2, 3]",
            "tampered": blob.replace(b'"xi": [', b'"xi": [0.0, ', 1),
        }[kind]
        assert data != blob
        st, s = a.call(a.fmu.deSerializeFMUstate, data)
        assert st == OK  # the binary asks the class, without an instance: refused at the set
        words = ("another structure",) if kind == "tampered" else ("fmi2DeSerializeFMUstate",)
        refused(a, a.fmu.setFMUstate, s, words=("fmi2SetFMUstate",) + words)
    finally:
        a.free()
    gc.collect()
    with FmuInstance(fmu_dir / "LhosmcController.fmu", "after") as g:  # the process goes on
        run(g, 0, 5)


def test_state_left_by_a_refused_tiny_step_restores(fmu_dir):
    """(Before: a state left by an earlier fatal step with h = 5e-324 crashed the host.)"""
    f = raw_stepping(fmu_dir, "GfntsmcController", name="tiny")
    try:
        f.fmu.doStep(0.0, H)
        st, _ = f.call(f.fmu.doStep, H, 5e-324, True)
        assert st in (OK, DISCARD)
        s = f.fmu.getFMUstate()
        g = raw_stepping(fmu_dir, "GfntsmcController", name="tiny2")
        try:
            g.fmu.setFMUstate(s)
            assert g.call(g.fmu.doStep, 2 * H if st == DISCARD else H + 5e-324, H, True)[0] in (OK, DISCARD)
        finally:
            g.free()
        f.fmu.freeFMUstate(s)
    finally:
        f.free()
    gc.collect()


# ---- never a non-finite output with fmi2OK -----------------------------------------------
@pytest.mark.parametrize(
    "model,inputs",
    [
        ("PidController", {"y_s": -1e308}),
        ("PidController", {"y_ref": 1.7e308, "y_s": -1.7e308}),
        ("PpfiController", {"y_s": 1.7e308, "y_ref": -1.7e308}),
        ("LhosmcController", {"y_s": 1e308}),
    ],
)
def test_a_step_that_would_overflow_is_discarded_state_untouched(fmu_dir, model, inputs):
    """(Before: PID with y_s = -1e308 answered OK with u = inf.)"""
    f = raw_stepping(fmu_dir, model, name="ovf")
    g = raw_stepping(fmu_dir, model, name="ref")
    try:
        vr = {v.name: v.valueReference for v in f.vars.values()}
        ins = [v for v in f.vars.values() if v.causality == "input"]
        outs = [v.valueReference for v in f.vars.values() if v.causality == "output" and v.type == "Real"]
        for k in range(20):
            for x in (f, g):
                x.fmu.setReal([v.valueReference for v in ins], [stimulus(v.name, k) for v in ins])
                x.fmu.doStep(k * H, H)  # raises unless OK
        before = f.fmu.getReal(outs)
        saved = f.fmu.getFMUstate()
        for name, v in inputs.items():
            f.fmu.setReal([vr[name]], [v])
        n = len(f.logs)
        st, _ = f.call(f.fmu.doStep, 20 * H, H, True)
        text = " ".join(m for s, m in f.logs[n:] if s >= ERROR)
        if st == FATAL:  # the controller's own divergence guard, named
            assert "divergence guard" in text, text
            return
        assert st == DISCARD, text
        assert "would be" in text or "overflows" in text or "would not be finite" in text, text
        assert f.fmu.getReal(outs) == before
        f.fmu.setFMUstate(saved)  # out of stepFailed (FMI 2.0), the inputs as before too
        f.fmu.freeFMUstate(saved)
        for k in range(20, 40):  # untouched: it goes on exactly like the instance that never saw it
            for x in (f, g):
                x.fmu.setReal([v.valueReference for v in ins], [stimulus(v.name, k) for v in ins])
                x.fmu.doStep(k * H, H)  # raises unless OK
            assert f.fmu.getReal(outs) == g.fmu.getReal(outs)
    finally:
        f.free()
        g.free()


def test_ppfi_with_a_tiny_step_never_gives_nan(fmu_dir):
    """(Before: PPF-I with h = 1e-300 gave NaN ever after.)"""
    f = raw_stepping(fmu_dir, "PpfiController", name="tiny")
    try:
        vr = {v.name: v.valueReference for v in f.vars.values()}
        f.fmu.setReal([vr["y_ref"], vr["y_s"]], [1.0, 0.1])
        f.fmu.doStep(0.0, H)
        saved = f.fmu.getFMUstate()
        st, _ = f.call(f.fmu.doStep, H, 1e-300, True)
        assert st in (OK, DISCARD)
        if st == DISCARD:
            f.fmu.setFMUstate(saved)  # out of stepFailed (FMI 2.0)
        f.fmu.freeFMUstate(saved)
        t = H + 1e-300 if st == OK else H
        for _ in range(10):
            f.fmu.doStep(t, H)  # raises unless OK
            t += H
            assert math.isfinite(f.fmu.getReal([vr["u"]])[0])
    finally:
        f.free()


@pytest.mark.parametrize(
    "model,params,word",
    [
        ("ScanReference", {"amplitude": 1e308}, "amplitude"),
        ("ScanReference", {"frequency": 1e308}, "frequency"),
        ("PiezoAxis", {"a3": 1e308}, "a3"),
        ("PiezoAxis", {"f1": 1e308}, "f1"),
        ("PiezoAxis", {"tau": 1e-300}, "tau"),
        ("PiezoAxis", {"a2": -999.0, "a3": 1e3, "u_max": 1e4}, "a2"),  # was: exp overflow in h
        ("PiezoAxis", {"a1": 1e3, "a2": 5e-4, "a3": 4e-4}, "a1/(a2 + a3)"),  # |h| up to 1.1e6 um
        ("PiezoAxis", {"eps": -0.15}, "eps"),
        ("PiezoAxis", {"eps": 42.4}, "eps"),
    ],
)
def test_parameters_that_would_overflow_are_refused(fmu_dir, model, params, word):
    with pytest.raises(FmiError, match="fatal") as ei:
        FmuInstance(fmu_dir / f"{model}.fmu", "big", params)
    assert word in str(ei.value)


@pytest.mark.parametrize(
    "model,params",
    [
        ("ScanReference", dict(amplitude=1e6, frequency=1e6, offset=1e6, phase=1e6)),
        ("ScanReference", dict(amplitude=1e6, frequency=1e6, offset=-1e6, waveform=1)),
        (
            "PiezoAxis",
            dict(
                f1=1e7,
                zeta1=100.0,
                g1=1e3,
                d=1e3,
                a1=1e3,
                a2=1e3,
                a3=-999.99,
                sensor_gain=1e-6,
                u_max=1e4,
                noise_std=1e3,
                tau=1e-2,
            ),
        ),
        (
            "PiezoAxis",
            dict(
                f1=1e7,
                f2=1e7,
                f3=1e7,
                f4=1e7,
                zeta1=1e-3,
                d=1e-12,
                a1=1e3,
                a2=1.001e-3,
                a3=0.0,
                sensor_gain=1e6,
                u_max=1e4,
                tau=1e-9,
            ),
        ),
        ("PiezoAxis", dict(eps=-0.145)),
        ("PiezoAxis", dict(eps=42.39)),
    ],
)
def test_extreme_valid_parameters_give_finite_outputs(fmu_dir, model, params):
    with FmuInstance(fmu_dir / f"{model}.fmu", "corner", params) as f:
        outs = [n for n, v in f.vars.items() if v.causality == "output"]
        for k in range(200):
            if "u" in f.vars:
                f.set("u", 1e4 * (1 if (k // 20) % 2 else -1))
            f.do_step(k * H, H)  # raises on anything but OK
            for n in outs:
                assert math.isfinite(f.get(n)), (k, n)


@pytest.mark.parametrize("preset", [0, 1])
@pytest.mark.parametrize("value", [5e-324, -5e-324, 1e-310, 2.2250738585072014e-308, 2.3e-308])
def test_gfntsmc_takes_subnormal_inputs(fmu_dir, preset, value):
    """(Before: any subnormal input made GFNTSMC's jets divide by it: NaN, the guard, Fatal.)"""
    f = raw_stepping(fmu_dir, "GfntsmcController", {"preset": preset}, "sub")
    try:
        vr = {v.name: v.valueReference for v in f.vars.values()}
        for k, name in enumerate(["y_ref", "dy_ref", "y_s"] * 2):
            f.fmu.setReal([vr[name]], [value])
            assert f.call(f.fmu.doStep, k * H, H, True)[0] == OK, f.logs[-3:]
            assert math.isfinite(f.fmu.getReal([vr["u"]])[0])
    finally:
        f.free()


def test_eps_window_is_the_documented_one():
    """The stability window of eps for the reference modes and delay, found again by
    bisection on the plant model: -0.1456 < eps < 42.39 (docs/fmu-errors.md, PiezoAxis parameters)."""
    from nanopos.physics.linear import LinearAxis

    def stable(e):
        try:
            LinearAxis(eps=e)
            return True
        except ValueError:
            return False

    def edge(good, bad):
        for _ in range(50):
            mid = 0.5 * (good + bad)
            good, bad = (mid, bad) if stable(mid) else (good, mid)
        return good

    lo, hi = edge(0.0, -0.99), edge(0.0, 100.0)
    assert -0.14565 < lo < -0.14555, lo
    assert 42.385 < hi < 42.395, hi
    # no hole inside the window
    assert all(stable(lo + (hi - lo) * i / 400) for i in range(1, 400))
