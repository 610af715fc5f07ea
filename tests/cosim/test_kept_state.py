"""The state a refused step keeps (nanopos.cosim.slave ``_bind_kept_state``).

After every step the slave keeps the core's state for a step that may be refused next: a
core with ``step_state`` / ``set_step_state`` (every core of ours) is kept through that flat
tuple of what a step changes, any other through ``get_state`` / ``set_state``.
What must hold either way, for every FMU and for the variants whose steps move more state
(noise, bench effects, integral action, repetitive control):

* a step refused after the core has stepped (it raises, or leaves a non-finite output or
  internal value) leaves ``get_state()`` and every output exactly as before, and the
  instance goes on bit for bit like a twin that never took that step;
* a non-finite value anywhere in the kept tuple (a complex modal state too) refuses the step;
* ``set_step_state(step_state())`` after further steps gives ``get_state()`` of then.

The slaves are called in this process (the FMU scripts' classes, no binary): the same
Python the binary calls.
"""

from __future__ import annotations

import json
import math

import pytest
from slaves import make_slave

from nanopos.cosim.fmi_states import STEP, STEP_FAILED

H = 5e-5
# (model, parameters, kept through step_state)
CASES = [
    ("ScanReference", {"frequency": 50.0, "amplitude": 10.0}, True),
    ("PiezoAxis", {}, True),
    ("PiezoAxis", {"noise_std": 2e-3, "noise_seed": 3}, True),
    ("PiezoAxis", {"noise_density": 1e-3, "amp_bw": 5e3, "creep_gain": 0.05, "dac_bits": 16}, True),
    ("GfntsmcController", {}, True),
    ("GfntsmcController", {"ki_e": 200.0, "ki2_e": 1e4}, True),
    ("GfntsmcController", {"rc_period": 0.01, "rc_gain": 0.5}, True),
    ("LhosmcController", {}, True),
    ("PidController", {}, True),
    ("PpfiController", {}, True),
]


def _id(case):
    model, params, _ = case
    return model + "".join(f"-{k}={v}" for k, v in params.items())


make = make_slave


def inputs(s, k):
    """A stimulus of every Real input at step k (a 50 Hz triangle for the references)."""
    tri = 10.0 * (1.0 - abs(((50.0 * k * H) % 1.0) * 4.0 - 2.0))
    vals = {"y_ref": tri, "dy_ref": 2000.0, "y_s": 0.19 * tri, "u": 0.3 * tri, "disturbance": 0.0}
    return {n: vals.get(n, 0.0) for n in s._inputs}


def step(s, k):
    for name, v in inputs(s, k).items():
        s.set_real([s.vars_by_name[name].value_reference], [v])
    return s.do_step(k * H, H)


def outputs(s):
    return [getattr(s, n) if n in s._plain else s.vars_by_name[n].getter() for n in s._outputs]


def frozen(s):
    """The core's whole state and the outputs, bit for bit (-0.0 and nan spelled out)."""
    return json.dumps([s.core.get_state(), outputs(s)], allow_nan=True, default=repr)


def poison(core, how):
    """Wrap the core's step: the real step, then ``how(core)``."""
    real = core.step

    def step(*args):
        out = real(*args)
        how(core)
        return out

    core.step = step
    return real


@pytest.mark.parametrize("case", CASES, ids=[_id(c) for c in CASES])
def test_a_refused_step_leaves_the_state_and_outputs_as_before(case):
    model, params, fast = case
    s, twin = make(model, params), make(model, params)
    assert (s._keep.__name__ == "step_state") is fast
    for k in range(300):
        assert step(s, k) and step(twin, k)
    before = frozen(s)
    assert before == frozen(twin)

    def overflow(core):
        raise OverflowError("forced by the test after the core stepped")

    real = poison(s.core, overflow)
    assert step(s, 300) is False
    assert s._phase == STEP_FAILED
    assert frozen(s) == before
    s.core.step = real
    s._phase = STEP  # (white box: what restoring an FMU state taken before would do)
    for k in range(300, 600):
        assert step(s, k) and step(twin, k)
        assert outputs(s) == outputs(twin), k
    assert frozen(s) == frozen(twin)


def _nan_in_kept_state(model):
    """A function that puts a NaN into one value of the core's kept state only."""
    if model == "PiezoAxis":
        return lambda core: core.z.__setitem__(2, complex(math.nan, 0.0))  # a complex modal state
    if model in ("GfntsmcController", "LhosmcController"):
        return lambda core: core.xi.__setitem__(1, math.nan)  # an observer state
    if model == "PidController":
        return lambda core: setattr(core, "e_prev", math.nan)
    if model == "PpfiController":
        return lambda core: setattr(core, "s2", math.inf)
    raise KeyError(model)


@pytest.mark.parametrize(
    "model", ["PiezoAxis", "GfntsmcController", "LhosmcController", "PidController", "PpfiController"]
)
def test_a_non_finite_kept_value_refuses_the_step(model):
    s = make(model, {})
    for k in range(50):
        assert step(s, k)
    before = frozen(s)
    poison(s.core, _nan_in_kept_state(model))
    n = len(s.log_queue)
    assert step(s, 50) is False
    assert "the internal state would not be finite" in " ".join(m.msg for m in s.log_queue[n:])
    assert frozen(s) == before


@pytest.mark.parametrize("case", [c for c in CASES if c[2]], ids=[_id(c) for c in CASES if c[2]])
def test_step_state_round_trip(case):
    model, params, _ = case
    s = make(model, params)
    core = s.core
    for k in range(200):
        kept = core.step_state()
        before = json.dumps(core.get_state(), default=repr)
        assert step(s, k)
        if k % 37 == 5:  # back to the state before the step, then the step again
            core.set_step_state(kept)
            assert json.dumps(core.get_state(), default=repr) == before
            s._t_next = k * H
            assert step(s, k)
