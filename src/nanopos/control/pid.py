"""PID baseline of the paper (Section 4.2), literally as published.

Law (continuous design)::

    e   = y_ref / sensor_gain - y_s                       [V]   (sensor volts)
    u   = KP*e + KI * int(e) dt + KD * de/dt             [V]   (amplifier input)
    KP = 1.5, KI = 6500 1/s, KD = 0.0005 s

Discretisation (sampled at t_k, output held over [t_k, t_k + h]): backward
differences for both the integral and the derivative over the sample interval
``dt_k = t_k - t_{k-1}`` (the sum of the step sizes since the previous sample; the
first sample's is its step h; at a constant step dt = h),

    I_k = I_{k-1} + dt_k*e_k             (s -> (1 - z^-1)/h in 1/s)
    D_k = KD*(e_k - e_{k-1})/dt_k        (tau_d = 0, as published: unfiltered)
    D_k = (tau_d*D_{k-1} + KD*(e_k - e_{k-1})) / (tau_d + dt_k)   (tau_d > 0:
          KD*s/(tau_d*s + 1) with the same backward difference)
    u_fb,k = KP*e_k + KI*I_k + D_k

A step shorter than ``h_min = MIN_SAMPLE_FRACTION * h_design`` (50 ns) is no sample
(nanopos.control.stepsize): the command and the state are held and its time counts
towards the next sample interval, so every interval is at least ``h_min``.

At reset ``I = 0``, ``e_{-1} = 0``, ``D_{-1} = 0`` (the loop starts at rest;
a reference that does not start at 0 gives a derivative kick KD*e_0/h).
``dy_ref`` is not used: the D term differentiates the sampled error.
Known discretisation error against the continuous design at x = w*h:
``h/(1 - e^{-jx}) - 1/(jw) = h*(1/2 - j*(cot(x/2)/2 - 1/x))``, modulus
``h*(1/2 + x^2/144 + ...)`` (the backward integrator is the trapezoidal one
plus ``KI*h/2``) and ``|(1 - e^{-jx})/h - jw| <= w*x/2``; both errors are
real and positive to leading order, so they add.

The optional inverse Bouc-Wen feedforward is described in ``_baseline.py``
(default off: the paper's baseline).
"""

from __future__ import annotations

import numpy as np

from .. import declare as _d
from ..physics.hysteresis import BoucWenParams
from ._baseline import BW_DEFAULTS, FeedforwardPart, finite, merge_params
from .stepsize import DESIGN_STEP, MIN_SAMPLE_FRACTION, STEP_RTOL, StepSnap

__all__ = ["Pid", "PARAM_CHECKS"]

#: the check of each parameter (nanopos.declare; PidController.fmu declares these, both FMU
#: kinds apply them where a value is set and this core at construction, in the same words)
PARAM_CHECKS = {
    "KP": _d.nonneg,
    "KI": _d.nonneg,
    "KD": _d.nonneg,
    "tau_d": _d.nonneg,
    **_d.FEEDFORWARD_CHECKS,
}


class Pid:
    """Discrete PID on sensor volts (see module docstring).

    Parameters
    ----------
    KP, KI, KD : float
        Proportional [V/V], integral [1/s] and derivative [s] gains, >= 0 (the
        published 1.5, 6500, 0.0005).
    tau_d : float
        Time constant [s] of the derivative filter ``KD*s/(tau_d*s + 1)``; 0 (as
        published): unfiltered.
    feedforward : bool
        The exact inverse Bouc-Wen feedforward on (default off: the paper's law).
    ff_scale : float
        Weight of ``y_ref`` in the feedforward target ``H* = ff_scale*y_ref + d*u_fb``.
    sensor_gain : float
        Sensor sensitivity [um/V], > 0.
    bouc_wen : BoucWenParams, optional
        The controller's nominal Bouc-Wen model (default: the reference plant's).
    u_max : float
        Amplifier clamp [V] that the feedforward's model follows, > 0.
    """

    #: FMU parameter names and defaults (PidController.fmu declares exactly these)
    PARAM_DEFAULTS = {
        "KP": 1.5,
        "KI": 6500.0,
        "KD": 0.0005,
        "tau_d": 0.0,
        "feedforward": False,
        "ff_scale": 1.0,
        "sensor_gain": 5.0,
        **BW_DEFAULTS,
        "u_max": 10.0,
    }

    @classmethod
    def from_params(cls, **kw) -> "Pid":
        """Build from flat FMU-style parameters ``kw`` (names of ``PARAM_DEFAULTS``)."""
        p = merge_params("Pid", cls.PARAM_DEFAULTS, kw)
        _d.check_values(PARAM_CHECKS, p)  # before the Bouc-Wen model is built: the declared words
        return cls(
            KP=p["KP"],
            KI=p["KI"],
            KD=p["KD"],
            tau_d=p["tau_d"],
            feedforward=p["feedforward"],
            ff_scale=p["ff_scale"],
            sensor_gain=p["sensor_gain"],
            bouc_wen=BoucWenParams(p["d"], p["a1"], p["a2"], p["a3"]),
            u_max=p["u_max"],
        )

    def __init__(
        self,
        KP: float = 1.5,
        KI: float = 6500.0,
        KD: float = 0.0005,
        tau_d: float = 0.0,
        feedforward: bool = False,
        ff_scale: float = 1.0,
        sensor_gain: float = 5.0,
        bouc_wen: BoucWenParams | None = None,
        u_max: float = 10.0,
    ):
        bw = bouc_wen or BoucWenParams()
        given = dict(KP=KP, KI=KI, KD=KD, tau_d=tau_d, sensor_gain=sensor_gain, u_max=u_max)
        _d.check_values(PARAM_CHECKS, {**given, "d": bw.d, "a1": bw.a1})
        self.KP, self.KI, self.KD = finite("KP", KP), finite("KI", KI), finite("KD", KD)
        self.tau_d = finite("tau_d", tau_d)
        self.sensor_gain = finite("sensor_gain", sensor_gain)
        u_max = finite("u_max", u_max)
        self.ff = FeedforwardPart(feedforward, finite("ff_scale", ff_scale), self.sensor_gain, bw, u_max)
        self.h_design = DESIGN_STEP
        self.step_rtol = STEP_RTOL
        self._snap = StepSnap(DESIGN_STEP)  # ulp-level step differences: the known step
        self.h_min = MIN_SAMPLE_FRACTION * DESIGN_STEP  # shorter steps are no sample [s]
        self.reset()

    def reset(self) -> None:
        """Back to the state after construction: the loop at rest."""
        self.I = 0.0
        self.e_prev = 0.0
        self.D = 0.0
        self.since = 0.0  # time from the last sample to the coming step [s] (0: no sample yet)
        self.u = 0.0  # the last command (held by a step that is no sample)
        self.ff.reset()

    def step(self, y_ref: float, dy_ref: float, y_s: float, h: float) -> float:
        """The command ``u`` [V] held over ``[t_k, t_k + h]`` from the samples at ``t_k``:
        ``y_ref`` [um], ``y_s`` [V]; ``dy_ref`` is not used; ``h`` the step [s]."""
        if 0.0 < h < self.h_min:  # no sample (module docstring); h <= 0 is refused as before
            self.hold(h)
            return self.u
        if h != DESIGN_STEP:
            h = self._snap.memo.get(h) or self._snap(h)  # within STEP_RTOL of a known step: that step
        dt = self.since or h  # the sample interval (the first sample: its step)
        e = y_ref / self.sensor_gain - y_s
        self.I += dt * e
        de = e - self.e_prev
        if self.tau_d > 0.0:
            self.D = (self.tau_d * self.D + self.KD * de) / (self.tau_d + dt)
        else:
            self.D = self.KD * de / dt
        self.e_prev = e
        self.since = h
        u_fb = self.KP * e + self.KI * self.I + self.D
        ff = self.ff
        self.u = u = ff.output(y_ref, u_fb) if ff.enabled else u_fb
        return u

    def hold(self, h: float) -> None:
        """A step of ``h`` that is no sample: its time goes to the next sample interval."""
        if self.since:
            self.since += h

    # ---- state --------------------------------------------------------------
    def get_state(self) -> dict:
        """The internal state as a JSON-able value (what an FMU state stores)."""
        return {
            "I": self.I,
            "e_prev": self.e_prev,
            "D": self.D,
            "since": self.since,
            "u": self.u,
            "ff": self.ff.get_state(),
        }

    def set_state(self, st: dict) -> None:
        """Restore the internal state ``st`` read by :meth:`get_state`."""
        self.I = float(st["I"])
        self.e_prev = float(st["e_prev"])
        self.D = float(st["D"])
        self.since = float(st["since"])
        self.u = float(st["u"])
        self.ff.set_state(st["ff"])

    def step_state(self) -> tuple:
        """What a step changes of :meth:`get_state`, as one flat tuple of numbers read
        after every step of the FMU (the state a refused step restores,
        :meth:`set_step_state`)."""
        bw = self.ff.inv.bw
        return (self.I, self.e_prev, self.D, self.since, self.u, bw.u, bw.h)

    def set_step_state(self, st: tuple) -> None:
        """Restore ``st`` read by :meth:`step_state`."""
        bw = self.ff.inv.bw
        self.I, self.e_prev, self.D, self.since, self.u, bw.u, bw.h = st

    # ---- linear analysis ----------------------------------------------------
    def linear_feedback_ss(self, h: float):
        """``x+ = A x + B y_s``, ``u = C x + D y_s`` at the step ``h`` with y_ref = 0,
        feedforward off.

        State ``x = [I_{k-1}, e_{k-1}]`` (unfiltered) or ``[I_{k-1}, e_{k-1}, D_{k-1}]``
        (tau_d > 0); ``e = -y_s``.
        """
        KP, KI, KD, td = self.KP, self.KI, self.KD, self.tau_d
        if td > 0.0:
            g = 1.0 / (td + h)
            A = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, -KD * g, td * g]])
            B = np.array([[-h], [-1.0], [-KD * g]])
            C = np.array([[KI, -KD * g, td * g]])
            D = np.array([[-(KP + KI * h + KD * g)]])
        else:
            A = np.array([[1.0, 0.0], [0.0, 0.0]])
            B = np.array([[-h], [-1.0]])
            C = np.array([[KI, -KD / h]])
            D = np.array([[-(KP + KI * h + KD / h)]])
        return A, B, C, D
