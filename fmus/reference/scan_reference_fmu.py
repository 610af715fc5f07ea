"""ScanReference.fmu: scan reference y_ref(t), dy_ref(t) (triangle, sine, staircase, ramp).

Thin wrapper of :class:`nanopos.physics.reference.ScanReference` (equations there).
The waveform is an Integer parameter: 0 triangle, 1 sine, 2 staircase, 3 ramp.
Outputs are valid at t0 after initialisation; after ``doStep(t, h)`` they are
the values at ``t + h``, computed from the absolute time (never accumulated).
"""

from nanopos.physics import reference as _ref
from nanopos.cosim.slave import NanoposSlave

WAVEFORMS = _ref.WAVEFORMS
_CODES = ", ".join(f"{v} {k}" for k, v in WAVEFORMS.items())


class ScanReference(NanoposSlave):
    description = "Scan reference for a nanopositioner axis: triangle, sine, raster staircase or ramp."

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.port("y_ref", "output", 0.0, "reference position", "um")
        self.port("dy_ref", "output", 0.0, "reference velocity (slope of the segment starting here)",
                  "um/s")
        self._t0 = 0.0
        d = _ref.ScanReference.PARAM_DEFAULTS
        self.param("waveform", d["waveform"], f"waveform code: {_CODES}", kind="integer",
                   check=lambda v: None if v in WAVEFORMS.values() else f"must be one of {_CODES}")
        self.param("frequency", d["frequency"], "fundamental frequency", "Hz",
                   lambda v: None if v > 0 else "must be > 0")
        self.param("amplitude", d["amplitude"], "half the peak-to-peak span", "um",
                   lambda v: None if v >= 0 else "must be >= 0")
        self.param("offset", d["offset"], "constant added to the waveform", "um")
        self.param("phase", d["phase"], "phase advance [rad]", "1")
        self.param("steps", d["steps"], "number of staircase levels", kind="integer",
                   check=lambda v: None if v >= 2 else "must be >= 2")
        self.param("corner_time", d["corner_time"], "triangle only: corners rounded over this time "
                   "(jerk-limited, acceleration a triangle; 0: sharp; <= 1/(2 frequency))", "s",
                   lambda v: None if v >= 0 else "must be >= 0")

    def build_core(self):
        core = _ref.ScanReference.from_params(
            **{k: getattr(self, k) for k in _ref.ScanReference.PARAM_DEFAULTS})
        core.reset(self._t0)
        self.core = core
        self._copy_out()

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._t0 = start_time

    def _copy_out(self):
        self.y_ref, self.dy_ref = self.core.y_ref, self.core.dy_ref

    def step_core(self, t, h):
        self.core.step(t, h)
        self._copy_out()
