"""Round-off-sized and short communication steps, the controller FMUs of pythonfmu
(the rule: nanopos.control.stepsize, ``MIN_SAMPLE_FRACTION``; the native twins:
tests/native/test_short_steps_native.py).

A step shorter than ``1e-3`` of the controller's design step (50 ns) is no sample: the
FMU answers fmi2OK, the command and the state stay as they are (one warning says so),
and the run goes on as if the step had not been asked (the PID counts its time into the
next sample interval).  OMSimulator 3.0.0 ends a 20 kHz run with h = 2.86e-15 s, where the
PID used to answer u = 3.5e11 V with fmi2OK.

Inputs: the open loop of tests/native_helpers.stimulus as functions of time (a 50 Hz,
10 um sine, its slope, the sensor lagging two samples): smooth, so a design-step run and
a run with short steps in it see the same signals at the same times.
"""

from __future__ import annotations

import math

import native_helpers as nh
import numpy as np
import pytest

from nanopos.cosim.fmi_host import FmuInstance

pytestmark = pytest.mark.fmu
H = 5e-5
ROUND_OFF = 2.86e-15  # OMSimulator 3.0.0's last step after 0.1 s at 20 kHz
CONTROLLERS = ["PidController", "PpfiController", "GfntsmcController", "LhosmcController"]
WARNING = 1  # fmi2Warning


def inputs(t: float) -> dict:
    w = 2 * math.pi * 50.0
    return {
        "y_ref": 10.0 * math.sin(w * t),
        "dy_ref": 10.0 * w * math.cos(w * t),
        "y_s": 10.0 * math.sin(w * (t - 2 * H)) / 5.0,
    }


def run(fmu, hs, jump: dict | None = None):
    """u after each step of sizes ``hs`` (times accumulated: t += h), the logs; ``jump``
    {step index: dy_s} adds to the sensor input of those steps."""
    f = FmuInstance(fmu, "short")
    try:
        t, us = 0.0, []
        for k, h in enumerate(hs):
            for name, v in inputs(t).items():
                f.set(name, v + (jump or {}).get(k, 0.0) if name == "y_s" else v)
            f.do_step(t, h)  # raises unless fmi2OK / fmi2Warning
            t += h
            us.append(f.get("u"))
        return np.array(us), list(f.logs)
    finally:
        f.free()


def held_warnings(logs) -> list[str]:
    return [m for s, m in logs if s == WARNING and "no sample" in m]


def check_short_steps(fmu):
    """The behaviour asked of every controller (the native twins: the same commands)."""
    n = 300
    base, _ = run(fmu, [H] * (n + 21))
    # the round-off-sized last step: held, u is the command of the last design step, fmi2OK
    u, logs = run(fmu, [H] * n + [ROUND_OFF])
    assert u[-1] == u[-2] == base[n - 1]
    w = held_warnings(logs)
    assert len(w) == 1 and "h = 2.86e-15 s" in w[0] and "5e-08 s" in w[0], logs
    # a run that goes on after it is the design-step run shifted by 2.86e-15 s: the inputs
    # (smooth) move by at most 2.86e-15 s * 3.1e3 um/s (y_ref's slope) = 9e-12 um, and the
    # command follows them with a gain of about 1 V/um over these 20 steps (measured:
    # 4.2e-13 V PID, 5.3e-13 V PPF-I, 7.7e-12 V GFNTSMC and LHOSMC): 1e-10 V leaves a factor 10
    u2, _ = run(fmu, [H] * n + [ROUND_OFF] + [H] * 20)
    assert np.array_equal(u2[:n], base[:n])
    assert np.max(np.abs(u2[n + 1 :] - base[n : n + 20])) < 1e-10
    # a sensor jump during the held step changes nothing: the step takes no sample
    u3, _ = run(fmu, [H] * n + [ROUND_OFF] + [H] * 20, jump={n: 1e-3})
    assert np.array_equal(u3, u2)
    # many short steps in a row: every one held (once reported); the next design step samples
    u4, logs4 = run(fmu, [H] * n + [1e-8] * 50 + [H] * 5)
    assert np.all(u4[n : n + 50] == base[n - 1])
    assert len(held_warnings(logs4)) == 1
    assert np.all(np.isfinite(u4)) and np.max(np.abs(u4)) <= 1.01 * np.max(np.abs(base))
    # 50.1 ns is a sample; 49.9 ns is not (the shortest sample interval: 1e-3 * 5e-5 s)
    u5, logs5 = run(fmu, [H] * n + [4.99e-8, 5.01e-8])
    assert u5[n] == base[n - 1] and u5[n + 1] != base[n - 1]
    return base


@pytest.mark.parametrize("model", CONTROLLERS)
def test_short_steps_are_held(model):
    check_short_steps(nh.python_fmu(model))


def test_pid_differences_divide_by_the_sample_interval():
    """The PID with a 1 us step among design steps: the 1 us step's own sample has the
    design interval (the command of the design-step run, bit for bit); the sample after it
    has a 1 us interval, so its derivative is the smooth error's slope and the command moves
    less than over a design step.  The law before divided the difference since the last
    sample by the coming step: the 1 us step answered u = 0.284 V against -1.27 V here."""
    fmu = nh.python_fmu("PidController")
    n = 300
    base, _ = run(fmu, [H] * (n + 2))
    u, _ = run(fmu, [H] * n + [1e-6, H])
    assert u[n] == base[n]
    assert abs(u[n + 1] - base[n]) < abs(base[n + 1] - base[n])
