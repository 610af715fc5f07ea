"""The step-size rule of nanopos.control.stepsize in the native controllers (common/
stepsize.c, common/smc.c): a step within STEP_RTOL = 1e-9 (relative) of a step already
used is that step, exactly; any other step is another rate, discretised once and kept
(up to MAX_STEPS = 16, the design step never dropped); a step other than the design
step is warned about through the logger (fmi2Warning, the step still OK), as the
pythonfmu twins do (nanopos.cosim.slave.ControllerSlave).

Tolerances: none where the arithmetic is the same (PID, PPF-I: bit-identical twins when
the native one is built with the C library's exp, log, ... as the Python one calls them,
native_helpers.native_fmu_system_libm;
any controller against itself: a snapped step *is* the known step); the sliding-mode
twins against each other at the bar of tests/native/test_native_smc.py (1e-9 um on y, 1e-9
relative on the outputs: the observer's DARE and matrix exponentials are not computed
in the same order as scipy's, measured ~1e-13).
"""

from __future__ import annotations

import numpy as np
import pytest
from native_helpers import H, compare_twins, native_fmu, python_fmu, run_twin
from test_native_smc import GF_OUT, LH_OUT, closed_loop, compare

from nanopos.control.stepsize import MAX_STEPS, STEP_RTOL
from nanopos.cosim.fmi_host import FmuInstance

pytestmark = pytest.mark.fmu
BASELINES = ("PidController", "PpfiController")
SMC = (("GfntsmcController", GF_OUT), ("LhosmcController", LH_OUT))

# steps within STEP_RTOL of the design step or of a rate already used (0.5e-9 and
# 0.9e-9 relative: inside the tolerance, but far beyond any ulp of t), and 20 other
# rates (more than MAX_STEPS: the kept ones are bounded, the design step stays)
NEAR = [H * (1 + 0.5 * STEP_RTOL), H * (1 - 0.9 * STEP_RTOL), H]
RATES = [H * (1.0 + 0.05 * (j + 1)) for j in range(MAX_STEPS + 4)]


def _schedule(n):
    """Design-step blocks with near-design steps, other rates (each twice, once within
    the tolerance of itself), and back to the design step."""
    hs = []
    for j, r in enumerate(RATES):
        hs += NEAR * 3
        hs += [r, r * (1 + 0.7 * STEP_RTOL), RATES[j // 2]]
    hs += NEAR * 20
    return (hs * (n // len(hs) + 1))[:n]


@pytest.mark.parametrize("model", BASELINES)
def test_near_steps_are_the_known_step_bit_for_bit(model):
    """A step within 1e-9 of 5e-5 s gives exactly the run at 5e-5 s (both twins)."""
    hs = [NEAR[k % 3] for k in range(1500)]
    for fmu in (native_fmu(model), python_fmu(model)):
        _, a = run_twin(fmu, dict(feedforward=True), 1500, hs=hs)
        _, b = run_twin(fmu, dict(feedforward=True), 1500, hs=[H] * 1500)
        assert np.array_equal(a, b), (fmu, np.max(np.abs(a - b)))


@pytest.mark.parametrize("model", BASELINES)
def test_baselines_follow_the_rule_with_many_rates(model):
    # the native twins with the C library's exp, ... (the Python twins'): the same operations
    outs, a, b = compare_twins(model, dict(feedforward=True), 1500, system_libm=True, hs=_schedule(1500))
    for j, name in enumerate(outs):
        assert np.array_equal(a[:, j], b[:, j]), (name, np.max(np.abs(a[:, j] - b[:, j])))


def _replay(path, inputs, hs, outputs):
    rows = []
    with FmuInstance(path, "replay", {}) as fmu:
        t = 0.0
        for inp, h in zip(inputs, hs, strict=True):
            for n, v in zip(("y_ref", "dy_ref", "y_s"), inp, strict=True):
                fmu.set(n, v)
            fmu.do_step(t, h)
            t += h
            rows.append([fmu.get(n) for n in outputs])
    return np.array(rows)


@pytest.mark.parametrize("model,outputs", SMC, ids=[m for m, _ in SMC])
def test_smc_near_steps_are_the_known_step_bit_for_bit(model, outputs):
    """The inputs of a closed loop replayed with steps within 1e-9 of 5e-5 s and of
    another rate: every output exactly that of the run at the known steps (both twins;
    a closed loop itself would not do: the plant steps with the host's h, and the
    sliding-mode loop carries that difference of ~1e-11 um up to ~1e-3 um)."""
    rows, err = closed_loop(native_fmu(model), {}, 1200, 100.0, outputs)
    assert err is None
    inputs = [(yr, dyr, y / 5.0) for (y, *_), (yr, dyr) in zip(rows, _refs(1200), strict=True)]
    known = [H if k < 900 else 2 * H for k in range(1200)]
    # (the first step of the other rate is that rate: it becomes known)
    near = [NEAR[k % 3] if k < 900 else 2 * H * (1 - 0.9 * STEP_RTOL * (k > 900)) for k in range(1200)]
    for path in (native_fmu(model), python_fmu(model)):
        a, b = _replay(path, inputs, known, outputs), _replay(path, inputs, near, outputs)
        assert np.array_equal(a, b), (path, np.max(np.abs(a - b)))


def _refs(n):
    from test_native_smc import triangle

    return [triangle(k * H, 100.0) for k in range(n)]


@pytest.mark.parametrize("model,outputs", SMC, ids=[m for m, _ in SMC])
def test_smc_twins_agree_with_many_rates(model, outputs):
    """20 rates (more than the 16 kept: the oldest non-design one is dropped and built
    again when it comes back), near steps in between: the twins agree to the bar."""
    hs = _schedule(1500)
    rows = [
        closed_loop(p, {}, len(hs), 100.0, outputs, h_of=lambda k: hs[k])
        for p in (python_fmu(model), native_fmu(model))
    ]
    assert rows[0][1] is None and rows[1][1] is None, (rows[0][1], rows[1][1])
    compare(rows[0][0], rows[1][0], outputs)


@pytest.mark.parametrize("model", [m for m, _ in SMC] + list(BASELINES))
def test_step_size_warnings_are_those_of_the_twin(model):
    """Once per distinct step size (STEP_RTOL), at most 4, then one line; the same text
    as the pythonfmu twin's (which prefixes its instance name), status fmi2Warning."""
    hs = [H] * 3 + NEAR + [2 * H, 2 * H * (1 + 0.5 * STEP_RTOL), H, 1e-4 / 3, 2 * H]
    hs += [H * (1.0 + 0.1 * (k % 10 + 1)) for k in range(30)] + [H] * 3
    said = []
    for fmu in (python_fmu(model), native_fmu(model)):
        with FmuInstance(fmu, "ctrl") as f:
            t = 0.0
            for h in hs:
                f.set("y_ref", 1.0)
                f.do_step(t, h)  # raises on anything but OK / warning
                t += h
            said.append([m.removeprefix("[ctrl] ").strip() for s, m in f.logs if s == 1])
    assert said[0] == said[1]
    assert len(said[1]) == 5 and "not reported" in said[1][4]
    assert "step size h = 0.0001 s (10000 Hz)" in said[1][0]
