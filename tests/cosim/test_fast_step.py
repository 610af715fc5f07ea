"""The generated fmi2DoStep (nanopos.cosim.slave ``_fast_step``) against the general one.

A slave whose checked outputs are plain attributes and whose kept state is a flat tuple of
numbers serves fmi2DoStep through a path generated for its ports: the inputs, the outputs
and the state each checked through one sum, anything unusual handed to the general path.
It must answer every call exactly as :meth:`NanoposSlave.do_step` does.  Two instances of
each FMU, one on each path, get the same calls (good steps, every kind of refused step,
inputs whose sum overflows while each is finite, a core that raises or leaves a non-finite
output or state); after each call the answers, the messages, the phase, the time and the
whole state must be equal.  The slaves are called in this process (no binary).
"""

from __future__ import annotations

import json
import math

import pytest
from slaves import SCRIPTS, make_slave

from nanopos.cosim import slave as slave_mod
from nanopos.cosim.fmi_states import STEP

H = 5e-5


make = make_slave


def uses_fast_path(s) -> bool:
    return "do_step" in s.__dict__


def general(s):
    """The same instance served by the general path only."""
    s.__dict__.pop("do_step")
    assert not uses_fast_path(s)
    return s


@pytest.mark.parametrize("model", list(SCRIPTS))
def test_every_fmu_of_ours_and_the_floor_take_the_generated_path(model):
    s = make(model)
    assert uses_fast_path(s)
    assert s.do_step.__name__ == "do_step"


def test_a_state_that_is_not_flat_numbers_takes_the_general_path():
    # the moving noise generator's state (a dict) is part of the plant's kept tuple
    s = make("PiezoAxis", {"noise_std": 2e-3, "noise_seed": 3})
    assert not uses_fast_path(s)
    assert s.do_step(0.0, H) is True


def snapshot(s):
    outs = [getattr(s, n) if n in s._plain else s.vars_by_name[n].getter() for n in s._outputs]
    return json.dumps(
        [s.core.get_state(), outs, s._phase, s._t_next, [m.msg for m in s.log_queue]],
        allow_nan=True,
        default=repr,
    )


def nominal(s, k):
    tri = 10.0 * (1.0 - abs(((50.0 * k * H) % 1.0) * 4.0 - 2.0))
    vals = {"y_ref": tri, "dy_ref": 2000.0, "y_s": 0.19 * tri, "u": 0.3 * tri, "disturbance": 0.0}
    return {n: vals.get(n, 0.0) for n in s._inputs}


def set_inputs(s, values):
    for name, v in values.items():
        s.set_real([s.vars_by_name[name].value_reference], [v])


def script(s):
    """(description, action(slave) -> answer) of the calls both instances get, in order."""
    steps = []
    k = [0]

    def good(s_):
        set_inputs(s_, nominal(s_, k[0]))
        return s_.do_step(k[0] * H, H)

    def advance(s_):
        k[0] += 1

    def call(t, h):
        return lambda s_: s_.do_step(t, h)

    for _ in range(20):
        steps += [("good step", good), ("next", None)]
    t = lambda: k[0] * H  # noqa: E731
    steps += [
        ("t nan", lambda s_: s_.do_step(math.nan, H)),
        ("t inf", lambda s_: s_.do_step(math.inf, H)),
        ("t -inf", lambda s_: s_.do_step(-math.inf, H)),
        ("t one step late", lambda s_: s_.do_step(t() + H, H)),
        ("t one step early", lambda s_: s_.do_step(t() - H, H)),
        ("h 0", lambda s_: s_.do_step(t(), 0.0)),
        ("h < 0", lambda s_: s_.do_step(t(), -H)),
        ("h nan", lambda s_: s_.do_step(t(), math.nan)),
        ("h inf", lambda s_: s_.do_step(t(), math.inf)),
        ("t within the tolerance", lambda s_: s_.do_step(t() * (1.0 + 1e-12), H)),
        ("next", None),
    ]
    for name in s._inputs:
        for bad in (math.nan, math.inf, -math.inf):
            steps.append(
                (
                    f"input {name} = {bad}",
                    lambda s_, n=name, b=bad: (set_inputs(s_, {n: b}), s_.do_step(t(), H))[1],
                )
            )
    if len(s._inputs) >= 2:  # finite inputs whose sum overflows: the step must run
        a, b = s._inputs[:2]
        steps.append(
            (
                "inputs summing to inf",
                lambda s_: (set_inputs(s_, {a: 1e308, b: 1e308}), s_.do_step(t(), H))[1],
            )
        )
        steps.append(
            (
                "inputs summing to nan",
                lambda s_: (set_inputs(s_, {a: 1e308, b: -1e308}), s_.do_step(t(), H))[1],
            )
        )
        steps.append(("next", None))
    for _ in range(5):
        steps += [("good step", good), ("next", None)]
    steps += [("not in STEP", lambda s_: (setattr(s_, "_phase", "terminated"), s_.do_step(t(), H))[1])]
    return steps, advance, call


def poisoned(s, how):
    real = s.core.step

    def step(*args):
        out = real(*args)
        how(s)
        return out

    return real, step


def run_both(fast, slow):
    steps, advance, _ = script(fast)
    refused = 0
    for i, (what, action) in enumerate(steps):
        if action is None:
            advance(None)
            continue
        for s_ in (fast, slow):
            if s_._phase != STEP:
                s_._phase = STEP  # (white box: what restoring an FMU state taken before would do)
        a, b = action(fast), action(slow)
        assert a == b, (i, what, a, b)
        assert snapshot(fast) == snapshot(slow), (i, what)
        refused += a is False
    return refused


@pytest.mark.parametrize("model", [m for m in SCRIPTS if not m.startswith("Floor")])
def test_the_generated_path_answers_like_the_general_one(model):
    fast, slow = make(model), general(make(model))
    assert uses_fast_path(fast)
    refused = run_both(fast, slow)
    # every refusal of the script was reached: 9 of t and h, 3 per input, the last call
    assert refused >= 10 + 3 * len(fast._inputs)


def stepped_pair(model, n=10):
    """Two instances of ``model``, on the generated and on the general path, after the same
    ``n`` good steps."""
    fast, slow = make(model), general(make(model))
    for k in range(n):
        for s_ in (fast, slow):
            set_inputs(s_, nominal(s_, k))
            assert s_.do_step(k * H, H) is True
    return fast, slow


def _core_failures(model):
    """(what, function of the slave run after the core's step) for this model."""
    out = [("the core raises OverflowError", lambda s: (_ for _ in ()).throw(OverflowError("forced")))]
    out.append(("the core raises ValueError", lambda s: (_ for _ in ()).throw(ValueError("forced"))))
    state = {
        "PiezoAxis": lambda s: s.core.z.__setitem__(1, complex(math.inf, 0.0)),
        "GfntsmcController": lambda s: s.core.xi.__setitem__(0, math.nan),
        "LhosmcController": lambda s: s.core.xi.__setitem__(0, math.nan),
        "PidController": lambda s: setattr(s.core, "I", math.nan),
        "PpfiController": lambda s: setattr(s.core, "s1", math.inf),
    }
    if model in state:
        out.append(("a non-finite kept state", state[model]))
    big = {  # finite state values whose sum overflows: the step must be accepted
        "PidController": lambda s: (setattr(s.core, "I", 1e308), setattr(s.core, "e_prev", 1e308)),
        "PpfiController": lambda s: (setattr(s.core, "s1", 1e308), setattr(s.core, "s2", 1e308)),
    }
    if model in big:
        out.append(("a kept state summing to inf", big[model]))
    return out


@pytest.mark.parametrize("model", [m for m in SCRIPTS if not m.startswith("Floor")])
def test_a_failing_core_is_answered_alike(model):
    for what, how in _core_failures(model):
        fast, slow = stepped_pair(model)
        for s_ in (fast, slow):
            real, bad = poisoned(s_, how)
            s_.core.step = bad
        for s_ in (fast, slow):
            set_inputs(s_, nominal(s_, 10))
        a, b = fast.do_step(10 * H, H), slow.do_step(10 * H, H)
        assert a == b, what
        assert snapshot(fast) == snapshot(slow), what


@pytest.mark.parametrize("model", [m for m in SCRIPTS if not m.startswith("Floor")])
def test_a_non_finite_output_is_answered_alike(model):
    """Every checked output in turn left non-finite by the slave's step (the core's state
    finite): refused alike, and the outputs from before restored."""
    probe = make(model)
    for i, name in enumerate(probe._checked_plain):
        fast, slow = stepped_pair(model)
        for s_ in (fast, slow):
            real = s_.step_core

            def step_core(t, h, s_=s_, real=real, name=name, bad=math.nan if i % 2 else -math.inf):
                real(t, h)
                setattr(s_, name, bad)

            s_.step_core = step_core
            set_inputs(s_, nominal(s_, 10))
        before = snapshot(fast)
        assert fast.do_step(10 * H, H) is False
        assert slow.do_step(10 * H, H) is False
        assert snapshot(fast) == snapshot(slow), name
        assert f"output {name} would be" in fast.log_queue[-1].msg
        assert json.loads(snapshot(fast))[:2] == json.loads(before)[:2]  # state and outputs


def test_the_generated_source_is_cached_per_layout():
    a, b = make("PidController"), make("PidController")
    assert a.do_step.__func__ is b.do_step.__func__
    assert len(slave_mod._FAST_STEPS) >= 1
