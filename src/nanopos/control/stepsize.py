"""Step sizes as the controllers see them: the design step and a relative tolerance.

A host does not always pass the same ``h`` for a fixed-step run.  fmpy's
``simulate_fmu`` and fmusim compute ``h = t_{k+1} - t_k`` from accumulated or
multiplied times, so ``h`` differs from the intended step by a few ulps of ``t``:
``|h - h_0| <= ulp(t)``, i.e. a relative difference of at most
``2.2e-16 * t / h_0`` (``4.4e-12`` per second of simulated time at 20 kHz).  Such a
step is the intended step, rounded; a controller that rebuilt its discretisation
for every such value (observer, inverse filter, Tustin coefficients) would cost a
rebuild per step and compute a different controller for each ulp.

Rule (every controller core): a step ``h`` within ``STEP_RTOL`` (relative) of a
step the controller already uses is *that* step, exactly: the controller's
arithmetic is then bit for bit the arithmetic of the constant-step run.

Why ``STEP_RTOL = 1e-9``:

* it covers the rounding of the host's time arithmetic for runs up to
  ``1e-9 / 4.4e-12 = 227 s`` of simulated time at 20 kHz (4.5 million steps; every
  shipped scenario is under 1 s);
* it is far below any step a user would choose on purpose (a 20 kHz controller run at
  19.99999998 kHz is not a configuration anybody means);
* what it can change: versus the constant-step run, nothing (the controller computes
  exactly the constant-step arithmetic; what remains is the plant's and the
  reference's own use of the host's times, a few 1e-13 um in 0.1 s: tested in
  tests/cosim/test_jitter.py).  Versus a controller rebuilt for the host's exact ``h`` it
  differs by ``K * |h/h_0 - 1|`` with ``K`` the sensitivity of the loop to a relative
  change of the controller's step, measured ``K <= 6.4`` (V or um per unit, all four
  controllers, ``python benchmarks/jitter_speed.py`` prints it): for the jitter hosts
  really produce (``<= 4.4e-12`` per simulated second) that is at most
  ``2.8e-11 * t/s``, below 1e-12 for the first 35 ms and of the order of the
  rounding of the rebuild itself after; for a step that really is ``1e-9`` off it
  would be 6.4e-9 V, and such a step is then run as the design step.

A step further than ``STEP_RTOL`` from every known step is a different rate: the
sliding-mode controllers build (and keep, up to ``MAX_STEPS`` sizes) a
discretisation for it, and the FMUs log a warning (``nanopos.cosim.slave``).

Short steps (``MIN_SAMPLE_FRACTION``).  Hosts end a run with a round-off-sized step
(OMSimulator 3.0.0: h = 2.86e-15 s after 0.1 s at 20 kHz) or take a short step to reach
an event.  Rule (every controller, both kinds): a step shorter than
``MIN_SAMPLE_FRACTION`` of the controller's design step is no sample: the FMU answers
fmi2OK, the command and every state stay exactly as they are, no input is read, and the
first such step is logged as a warning (``ControllerSlave.step_core``; the native twins:
``step_held`` in fmus/native/common/stepsize.c).  Why ``1e-3``:

* a step 1000 times shorter than the design step (50 ns at 20 kHz, a 20 MHz host) is no
  sampling rate a 20 kHz controller is run at on purpose;
* round-off remainders are far below it (at most ``N * ulp(t)``: 7e-9 s after a million
  steps at t = 50 s);
* every sample interval is then at least 50 ns: the PID, whose law divides by the time
  since its previous sample (nanopos.control.pid; held steps count into it), turns a
  jump ``dx`` of an input into at most ``KD * dx / 50 ns``, where dividing by the
  coming step (the law before) gave 3.5e11 V at h = 2.86e-15 s;
* what a held step changes in the loop: the controller's command is that of the last
  sample for up to 50 ns longer (tested: after OMSimulator's 2.86e-15 s the run goes
  on as the design-step run to 7.7e-12 V).

A host that steps only below it gets the held command throughout (and the warning).
Steps of 50 ns and more are samples: PPF-I and the sliding-mode controllers run their
discretisation for that step (another rate, warned about above).
"""

from __future__ import annotations

import math

__all__ = ["DESIGN_STEP", "STEP_RTOL", "MAX_STEPS", "MIN_SAMPLE_FRACTION", "same_step", "StepSnap"]

DESIGN_STEP = 5e-5  # s: 20 kHz, the sampling rate the controllers are designed and tuned for
STEP_RTOL = 1e-9  # relative: see the module docstring
MAX_STEPS = 16  # distinct step sizes a controller keeps a discretisation (or anchor) for
MIN_SAMPLE_FRACTION = 1e-3  # shortest sample interval / design step (module docstring)


def same_step(h: float, ref: float) -> bool:
    """True when ``h`` is ``ref`` up to the rounding of a host's time arithmetic."""
    return abs(h - ref) <= STEP_RTOL * ref


class StepSnap:
    """Maps a step size to its representative: the first known step within
    ``STEP_RTOL`` (the design step is known from the start), else the step itself,
    which becomes known (up to ``MAX_STEPS`` of them).  Steps that are not finite
    and positive are returned unchanged and never become known."""

    __slots__ = ("steps", "memo")

    def __init__(self, design: float = DESIGN_STEP):
        self.steps = [float(design)]
        self.memo: dict[float, float] = {}  # h -> representative, for the hot path: memo.get(h)

    def __call__(self, h: float) -> float:
        for s in self.steps:
            if abs(h - s) <= STEP_RTOL * s:
                break
        else:
            if math.isfinite(h) and h > 0.0 and len(self.steps) < MAX_STEPS:
                self.steps.append(h)
            s = h
        if s > 0.0:  # never memoise NaN or a step that is not positive
            if len(self.memo) >= 1024:
                self.memo.clear()
            self.memo[h] = s
        return s
