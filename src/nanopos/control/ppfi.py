"""PPF-I baseline of the paper (Section 4.2): positive position feedback
damping plus integral tracking, on sensor volts.

Block diagram (all signals in volts except y_ref [um])::

                 +---------+  e    +----------+ u_I
    y_ref/sg --->(+)------->| KI / s  |--------->(+)---> u_fb ---> [feedforward] ---> u
                 -^         +----------+          +^
                  |                                |  u_P (positive feedback)
                  |         +----------------+     |
    y_s ----------+-------->| C_PPF(s)       |-----+
                            +----------------+

    C_PPF(s) = ppf_b0 / (s^2 + ppf_a1*s + ppf_a0)   (Eq. 25: 6.320e7 / (s^2 + 11740 s + 4.855e7))
    u_fb     = C_PPF * y_s + KI * int(y_ref/sg - y_s) dt,   KI = 1490 1/s,  sg = sensor_gain

The damping loop is a *positive* feedback loop (``+C_PPF * y_s``); with the
small-signal plant gain d/sg = 0.64 V/V it is stable because
0.64 * C_PPF(0) = 0.64 * 1.302 = 0.833 < 1.  The reference enters only through
the integral tracking loop (outer loop), as in Fleming/Aphale's damping +
tracking scheme the paper cites.

Discretisation: C_PPF by Tustin (``s -> (2/h)(z-1)/(z+1)``, no prewarping;
its exact frequency warping is ``C_d(e^{jwh}) = C_PPF(j*(2/h)*tan(w*h/2))``),
realised in direct form II transposed; the integral by a backward difference
``I_k = I_{k-1} + h*e_k`` (error ``h/(1-e^{-jx}) - 1/(jw) = h*(1/2 - j*(cot(x/2)/2 - 1/x))``).

Feedforward (optional, ``feedforward = True``; ``_baseline.py``): the
command becomes the exact inverse Bouc-Wen of ``H* = ff_scale*y_ref + d*u_fb``
and the PPF acts on ``y_s - ppf_ref*y_ref/sg`` instead of ``y_s``:

    u_fb = C_PPF * (y_s - ppf_ref*y_ref/sg) + KI * int(y_ref/sg - y_s) dt

The positive feedback loop on ``y_s`` alone already supplies
``(d/sg)*C_PPF(0) = 83 %`` of the DC drive at y = y_ref, so adding the full
reference feedforward on top counts it twice.  Two consistent choices:

* ``ppf_ref = 1, ff_scale = 1`` (the default when feedforward is on): the PPF
  damps the *error*, the feedforward supplies the whole drive; the only term
  that drives the error is then the plant's own ``(G - 1)*y_ref``.
* ``ppf_ref = 0, ff_scale = 1 - (d/sg)*ppf_b0/ppf_a0 = 0.1668``
  (``PPF_FF_SCALE``): the PPF stays on y_s, the feedforward supplies only the
  DC remainder; exact at DC but the PPF's lag (26 deg at 300 Hz) is left in
  the drive.

The first is about twice better on every triangle (docs/baselines.md).  With
``feedforward = False`` both parameters are ignored: the law is the published one.
"""

from __future__ import annotations

import numpy as np

from .. import declare as _d
from ..physics.hysteresis import BoucWenParams
from ._baseline import BW_DEFAULTS, FeedforwardPart, finite, merge_params
from .stepsize import DESIGN_STEP, MIN_SAMPLE_FRACTION, STEP_RTOL, StepSnap

__all__ = ["PpfI", "tustin_ppf", "PPF_FF_SCALE", "PARAM_CHECKS"]

#: the check of each parameter (nanopos.declare; PpfiController.fmu declares these, both FMU
#: kinds apply them where a value is set and this core at construction, in the same words);
#: ppf_a1, ppf_a0 > 0: a stable filter
PARAM_CHECKS = {
    "ppf_b0": _d.nonneg,
    "ppf_a1": _d.positive,
    "ppf_a0": _d.positive,
    "KI": _d.nonneg,
    **_d.FEEDFORWARD_CHECKS,
}

PPF_B0, PPF_A1, PPF_A0 = 6.320e7, 11740.0, 4.855e7
#: 1 - (d/sensor_gain)*C_PPF(0) for the published numbers: the DC drive the PPF loop does not supply
PPF_FF_SCALE = 1.0 - (BW_DEFAULTS["d"] / 5.0) * PPF_B0 / PPF_A0


def tustin_ppf(b0: float, a1: float, a0: float, h: float):
    """Tustin image of ``b0/(s^2 + a1 s + a0)`` at the step ``h`` [s]: (num, den) in z^-1,
    den[0] = 1."""
    c = 2.0 / h
    d0 = c * c + a1 * c + a0
    den = np.array([1.0, (2.0 * a0 - 2.0 * c * c) / d0, (c * c - a1 * c + a0) / d0])
    num = np.array([b0, 2.0 * b0, b0]) / d0
    return num, den


class PpfI:
    """Discrete PPF damping + integral tracking (see module docstring).

    Parameters
    ----------
    ppf_b0, ppf_a1, ppf_a0 : float
        ``C_PPF(s) = ppf_b0/(s^2 + ppf_a1*s + ppf_a0)`` (Eq. 25: 6.320e7, 11740,
        4.855e7); ``ppf_b0 >= 0``, ``ppf_a1, ppf_a0 > 0``.
    KI : float
        Integral tracking gain [1/s], >= 0 (published 1490).
    feedforward : bool
        The exact inverse Bouc-Wen feedforward on (default off: the paper's law).
    ff_scale : float
        Weight of ``y_ref`` in the feedforward target ``H* = ff_scale*y_ref + d*u_fb``.
    ppf_ref : float
        Weight of the reference in the PPF's input ``y_s - ppf_ref*y_ref/sensor_gain``
        (feedforward only).
    sensor_gain : float
        Sensor sensitivity [um/V], > 0.
    bouc_wen : BoucWenParams, optional
        The controller's nominal Bouc-Wen model (default: the reference plant's).
    u_max : float
        Amplifier clamp [V] that the feedforward's model follows, > 0.
    """

    #: FMU parameter names and defaults (PpfiController.fmu declares exactly these)
    PARAM_DEFAULTS = {
        "ppf_b0": PPF_B0,
        "ppf_a1": PPF_A1,
        "ppf_a0": PPF_A0,
        "KI": 1490.0,
        "feedforward": False,
        "ff_scale": 1.0,
        "ppf_ref": 1.0,
        "sensor_gain": 5.0,
        **BW_DEFAULTS,
        "u_max": 10.0,
    }

    @classmethod
    def from_params(cls, **kw) -> "PpfI":
        """Build from flat FMU-style parameters ``kw`` (names of ``PARAM_DEFAULTS``)."""
        p = merge_params("PpfI", cls.PARAM_DEFAULTS, kw)
        _d.check_values(PARAM_CHECKS, p)  # before the Bouc-Wen model is built: the declared words
        return cls(
            ppf_b0=p["ppf_b0"],
            ppf_a1=p["ppf_a1"],
            ppf_a0=p["ppf_a0"],
            KI=p["KI"],
            feedforward=p["feedforward"],
            ff_scale=p["ff_scale"],
            ppf_ref=p["ppf_ref"],
            sensor_gain=p["sensor_gain"],
            bouc_wen=BoucWenParams(p["d"], p["a1"], p["a2"], p["a3"]),
            u_max=p["u_max"],
        )

    def __init__(
        self,
        ppf_b0: float = PPF_B0,
        ppf_a1: float = PPF_A1,
        ppf_a0: float = PPF_A0,
        KI: float = 1490.0,
        feedforward: bool = False,
        ff_scale: float = 1.0,
        ppf_ref: float = 1.0,
        sensor_gain: float = 5.0,
        bouc_wen: BoucWenParams | None = None,
        u_max: float = 10.0,
    ):
        bw = bouc_wen or BoucWenParams()
        given = dict(ppf_b0=ppf_b0, ppf_a1=ppf_a1, ppf_a0=ppf_a0, KI=KI, sensor_gain=sensor_gain, u_max=u_max)
        _d.check_values(PARAM_CHECKS, {**given, "d": bw.d, "a1": bw.a1})
        self.ppf_b0, self.ppf_a1 = finite("ppf_b0", ppf_b0), finite("ppf_a1", ppf_a1)
        self.ppf_a0, self.KI = finite("ppf_a0", ppf_a0), finite("KI", KI)
        self.sensor_gain = finite("sensor_gain", sensor_gain)
        u_max = finite("u_max", u_max)
        self.ff = FeedforwardPart(feedforward, finite("ff_scale", ff_scale), self.sensor_gain, bw, u_max)
        # the PPF's reference weight acts only with the feedforward on (published law otherwise)
        self.ppf_ref = finite("ppf_ref", ppf_ref)
        self._w_ref = self.ppf_ref if self.ff.enabled else 0.0
        self._h = None
        self.h_design = DESIGN_STEP
        self.h_min = MIN_SAMPLE_FRACTION * DESIGN_STEP  # shorter steps are no sample (stepsize.py)
        self.step_rtol = STEP_RTOL
        self._snap = StepSnap(DESIGN_STEP)  # ulp-level step differences: the known step
        self.reset()

    def _coeffs(self, h: float):
        if h != self._h:
            self._num, self._den = tustin_ppf(self.ppf_b0, self.ppf_a1, self.ppf_a0, h)
            self._h = h
            # the hot path runs on Python floats (the same IEEE values, no numpy scalars)
            (n0, n1, n2), (_, d1, d2) = self._num.tolist(), self._den.tolist()
            self._c = (n0, n1, n2, d1, d2)
        return self._num, self._den

    def reset(self) -> None:
        """Back to the state after construction: the loop at rest."""
        self.s1 = 0.0  # direct form II transposed states of C_PPF
        self.s2 = 0.0
        self.I = 0.0
        self.ff.reset()

    def step(self, y_ref: float, dy_ref: float, y_s: float, h: float) -> float:
        """The command ``u`` [V] held over ``[t_k, t_k + h]`` from the samples at ``t_k``:
        ``y_ref`` [um], ``y_s`` [V]; ``dy_ref`` is not used; ``h`` the step [s]."""
        if h != self._h:
            h = self._snap.memo.get(h) or self._snap(h)  # within STEP_RTOL of a known step: that step
            if h != self._h:
                self._coeffs(h)
        n0, n1, n2, d1, d2 = self._c
        sg = self.sensor_gain
        w_ref = self._w_ref
        x = y_s - w_ref * y_ref / sg if w_ref else y_s
        v = n0 * x + self.s1  # C_PPF * y_s (positive feedback)
        self.s1 = n1 * x - d1 * v + self.s2
        self.s2 = n2 * x - d2 * v
        self.I = I = self.I + h * (y_ref / sg - y_s)
        u_fb = v + self.KI * I
        ff = self.ff
        return ff.output(y_ref, u_fb) if ff.enabled else u_fb

    # ---- state --------------------------------------------------------------
    def get_state(self) -> dict:
        """The internal state as a JSON-able value (what an FMU state stores)."""
        return {"s1": self.s1, "s2": self.s2, "I": self.I, "ff": self.ff.get_state()}

    def set_state(self, st: dict) -> None:
        """Restore the internal state ``st`` read by :meth:`get_state`."""
        self.s1 = float(st["s1"])
        self.s2 = float(st["s2"])
        self.I = float(st["I"])
        self.ff.set_state(st["ff"])

    def step_state(self) -> tuple:
        """What a step changes of :meth:`get_state`, as one flat tuple of numbers read
        after every step of the FMU (the state a refused step restores,
        :meth:`set_step_state`)."""
        bw = self.ff.inv.bw
        return (self.s1, self.s2, self.I, bw.u, bw.h)

    def set_step_state(self, st: tuple) -> None:
        """Restore ``st`` read by :meth:`step_state`."""
        bw = self.ff.inv.bw
        self.s1, self.s2, self.I, bw.u, bw.h = st

    # ---- linear analysis ----------------------------------------------------
    def linear_feedback_ss(self, h: float):
        """``x+ = A x + B y_s``, ``u = C x + D y_s`` at the step ``h`` with y_ref = 0,
        feedforward off.

        State ``x = [s1, s2, I]`` (the DF-II-T states of C_PPF, the integral).
        """
        (n0, n1, n2), (_, d1, d2) = tustin_ppf(self.ppf_b0, self.ppf_a1, self.ppf_a0, h)
        A = np.array([[-d1, 1.0, 0.0], [-d2, 0.0, 0.0], [0.0, 0.0, 1.0]])
        B = np.array([[n1 - d1 * n0], [n2 - d2 * n0], [-h]])
        C = np.array([[1.0, 0.0, self.KI]])
        D = np.array([[n0 - self.KI * h]])
        return A, B, C, D
