"""Scan references: triangle, sine and raster-style staircase / ramp (no FMI).

Every value is computed from the absolute time ``t`` (the master passes
``t = t0 + k*h``), never accumulated, so triangle corners stay exact in time over
any number of periods.  With ``x = frequency*t + phase/(2*pi)`` (cycles) and
``c = x - floor(x)`` the position in the cycle:

============  ============  ===================================================
waveform      code          y_ref - offset  (A = amplitude)
============  ============  ===================================================
triangle      0             ``4Ac`` on [0, 1/4), ``A(2 - 4c)`` on [1/4, 3/4),
                            ``A(4c - 4)`` on [3/4, 1): starts at ``offset``
                            going up, like a sine; slope ``+/-4Af``
sine          1             ``A sin(2 pi c)``
staircase     2             ``A(-1 + 2*floor(c*steps)/(steps - 1))``: ``steps``
                            flat levels from -A to +A, then back to -A
                            (the slow axis of a raster scan); ``dy_ref = 0``
ramp          3             ``A(2c - 1)``: sawtooth from -A to +A, slope ``2Af``
============  ============  ===================================================

Corners: a cycle position within 1e-9 cycles of a corner (a quarter cycle for
the triangle, a level or cycle boundary for staircase / ramp) is snapped onto
it, so a sample that lands on a corner up to rounding sees the corner value
exactly and the slope of the segment that *starts* there (the one the
controller's held command acts on over ``[t_k, t_k + h]``).

Rounded (jerk-limited) triangle corners, ``corner_time`` = T > 0 (default 0: sharp):
the triangle is convolved with a triangular kernel of total width T (two moving
averages of width w = T/2), which changes it only within +/-w of each corner.  With
``tau = t - t_c`` the time from the corner value ``y_c`` where the slope changes from
``v1`` to ``v2`` (``+/-4Af``)::

    y  = y_c + v1 tau + (v2 - v1) R(tau),   dy = v1 + (v2 - v1) R'(tau)
    R  = (tau + w)^3 / (6 w^2),        R' = (tau + w)^2 / (2 w^2)      on [-w, 0]
    R  = tau + (w - tau)^3 / (6 w^2),  R' = 1 - (w - tau)^2 / (2 w^2)  on [0, w]

so the acceleration is a triangle of peak ``(v2 - v1)/w`` and the jerk is
``+/-(v2 - v1)/w^2``; the peak is cut by ``|v2 - v1| w / 6`` (``4 A f T / 6``).
Needs ``T f <= 1/2`` (the windows of two corners do not overlap).

Stepping semantics (as for every core of the project): after ``reset(t0)`` the
outputs ``y_ref``, ``dy_ref`` hold the values at ``t0``; after ``step(t, h)``
they hold the values at ``t + h``.
"""

from __future__ import annotations

import math

from .. import declare as _d
from .params import finite, merge_params

__all__ = ["ScanReference", "WAVEFORMS", "PARAM_CHECKS", "CONSTRAINTS"]

#: waveform name -> integer code of the FMU parameter ``waveform``
WAVEFORMS = {"triangle": 0, "sine": 1, "staircase": 2, "ramp": 3}
#: the check of each parameter (nanopos.declare; ScanReference.fmu declares these, both FMU
#: kinds apply them where a value is set and this core at construction, in the same words).
#: Finite ranges: no valid set overflows (dy_ref = 4 amplitude frequency <= 4e12 um/s).
PARAM_CHECKS = {
    "waveform": _d.one_of(*WAVEFORMS.values()),
    "frequency": _d.bounded(0.0, 1e6, lo_open=True),
    "amplitude": _d.bounded(0.0, 1e6),
    "offset": _d.bounded(-1e6, 1e6),
    "phase": _d.bounded(-1e6, 1e6),
    "steps": _d.at_least(2),
    "corner_time": _d.nonneg,
}
#: the parameters together (nanopos.declare; this core and both FMU kinds apply them)
CONSTRAINTS = [
    _d.Constraint(
        "corner_time * frequency <= 0.5",
        "parameter corner_time = {corner_time} s must be <= "
        "1/(2 frequency) = {0.5 / frequency} s (corner windows may not overlap)",
    ),
]

_SNAP = 1e-9  # cycles: far above rounding of f*t (1e-12 at 1e4 cycles), far below one sample


class ScanReference:
    """A periodic scan reference ``y_ref(t)`` [um] and its slope ``dy_ref(t)`` [um/s].

    Parameters
    ----------
    waveform : int or str
        0 / "triangle", 1 / "sine", 2 / "staircase", 3 / "ramp".
    frequency : float
        Fundamental frequency [Hz], in (0, 1e6].
    amplitude : float
        Half the peak-to-peak span [um], in [0, 1e6].
    offset : float
        Added constant [um], in [-1e6, 1e6].
    phase : float
        Phase [rad], in [-1e6, 1e6]: the waveform is advanced by ``phase/(2 pi)`` cycles.
    steps : int
        Number of levels of the staircase (>= 2).
    t0 : float
        Start time [s] (the outputs after construction are the values at t0).
    corner_time : float
        Triangle only: the corners rounded over this time [s] (jerk-limited; 0: sharp;
        at most ``1/(2 frequency)``).
    """

    PARAM_DEFAULTS = {
        "waveform": 0,
        "frequency": 50.0,
        "amplitude": 10.0,
        "offset": 0.0,
        "phase": 0.0,
        "steps": 8,
        "corner_time": 0.0,
    }

    @classmethod
    def from_params(cls, **kw) -> "ScanReference":
        """Build from flat FMU-style parameters ``kw`` (names of ``PARAM_DEFAULTS``)."""
        return cls(**merge_params("ScanReference", cls.PARAM_DEFAULTS, kw))

    def __init__(
        self,
        waveform=0,
        frequency=50.0,
        amplitude=10.0,
        offset=0.0,
        phase=0.0,
        steps=8,
        t0=0.0,
        corner_time=0.0,
    ):
        if isinstance(waveform, str):
            if waveform not in WAVEFORMS:
                names, codes = tuple(WAVEFORMS), tuple(WAVEFORMS.values())
                raise ValueError(
                    f"parameter waveform = {waveform!r}: must be one of {names} or a code of {codes}"
                )
            waveform = WAVEFORMS[waveform]
        given = dict(
            waveform=waveform,
            frequency=frequency,
            amplitude=amplitude,
            offset=offset,
            phase=phase,
            steps=steps,
            corner_time=corner_time,
        )
        _d.check_values(PARAM_CHECKS, given)
        self.waveform = _d.integer_value("waveform", waveform)
        self.frequency = finite("frequency", frequency)
        self.amplitude = finite("amplitude", amplitude)
        self.offset = finite("offset", offset)
        self.phase = finite("phase", phase)
        self.steps = _d.integer_value("steps", steps)
        self.corner_time = finite("corner_time", corner_time)
        _d.constraint_error(CONSTRAINTS, {"corner_time": self.corner_time, "frequency": self.frequency})
        self._phase_cycles = self.phase / (2.0 * math.pi)
        self.reset(t0)

    # ---- sampled-data interface ----------------------------------------------
    def reset(self, t0: float = 0.0) -> None:
        """The outputs become the values at ``t0`` [s]."""
        self.y_ref, self.dy_ref = self.value(t0)

    def step(self, t: float, h: float) -> None:
        """Advance over [t, t+h]: the outputs become the values at ``t + h``."""
        self.y_ref, self.dy_ref = self.value(t + h)

    def get_state(self):
        """``[y_ref, dy_ref]``, the current outputs."""
        return [self.y_ref, self.dy_ref]

    def set_state(self, st) -> None:
        """Restore the outputs ``st`` read by :meth:`get_state`."""
        self.y_ref, self.dy_ref = float(st[0]), float(st[1])

    def step_state(self) -> tuple:
        """What a step changes (the outputs), as the flat tuple an FMU keeps after every
        step for a refused one (:meth:`set_step_state`)."""
        return (self.y_ref, self.dy_ref)

    def set_step_state(self, st: tuple) -> None:
        """Restore ``st`` read by :meth:`step_state`."""
        self.y_ref, self.dy_ref = st

    # ---- the waveform ----------------------------------------------------------
    def cycle_position(self, t: float) -> float:
        """Position in the cycle at the time ``t`` [s], c in [0, 1), snapped onto corners
        (see module doc)."""
        x = self.frequency * t + self._phase_cycles
        c = x - math.floor(x)
        if self.waveform == 0:
            grid = 4.0
        elif self.waveform == 2:
            grid = float(self.steps)
        else:
            grid = 1.0
        q = round(c * grid)
        if abs(c * grid - q) < _SNAP * grid:
            c = q / grid
        if c >= 1.0:
            c -= 1.0
        return c

    def value(self, t: float) -> tuple[float, float]:
        """(y_ref [um], dy_ref [um/s]) at time t [s]."""
        c = self.cycle_position(t)
        A, f, w = self.amplitude, self.frequency, self.waveform
        if w == 0 and self.corner_time > 0.0:
            hw = 0.5 * self.corner_time * f  # half-width of a corner window [cycles]
            for cc, yc, v1 in ((0.25, A, 4.0 * A * f), (0.75, -A, -4.0 * A * f)):
                if abs(c - cc) < hw:
                    wt = 0.5 * self.corner_time
                    tau = (c - cc) / f
                    dv = -2.0 * v1
                    if tau <= 0.0:
                        R = (tau + wt) ** 3 / (6.0 * wt * wt)
                        dR = (tau + wt) ** 2 / (2.0 * wt * wt)
                    else:
                        R = tau + (wt - tau) ** 3 / (6.0 * wt * wt)
                        dR = 1.0 - (wt - tau) ** 2 / (2.0 * wt * wt)
                    return self.offset + yc + v1 * tau + dv * R, v1 + dv * dR
        if w == 0:
            if c < 0.25:
                y, dy = 4.0 * A * c, 4.0 * A * f
            elif c < 0.75:
                y, dy = A * (2.0 - 4.0 * c), -4.0 * A * f
            else:
                y, dy = A * (4.0 * c - 4.0), 4.0 * A * f
        elif w == 1:
            a = 2.0 * math.pi * c
            y, dy = A * math.sin(a), 2.0 * math.pi * f * A * math.cos(a)
        elif w == 2:
            level = min(math.floor(c * self.steps), self.steps - 1)
            y, dy = A * (-1.0 + 2.0 * level / (self.steps - 1)), 0.0
        else:
            y, dy = A * (2.0 * c - 1.0), 2.0 * A * f
        return self.offset + y, dy
