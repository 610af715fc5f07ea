"""ScanReference.fmu: scan reference y_ref(t), dy_ref(t) (triangle, sine, staircase, ramp).

Thin wrapper of :class:`nanopos.physics.reference.ScanReference` (equations there).
The waveform is an Integer parameter: 0 triangle, 1 sine, 2 staircase, 3 ramp.
Outputs are valid at t0 after initialisation; after ``doStep(t, h)`` they are
the values at ``t + h``, computed from the absolute time (never accumulated).
"""

from nanopos.cosim.slave import NanoposSlave, Param, Port, at_least, nonneg, one_of, positive
from nanopos.physics import reference as _ref

WAVEFORMS = _ref.WAVEFORMS
_CODES = ", ".join(f"{v} {k}" for k, v in WAVEFORMS.items())
_D = _ref.ScanReference.PARAM_DEFAULTS
#: the ports and parameters, in value-reference order (the native twin is generated from them)
VARIABLES = [
    Port("y_ref", "output", 0.0, "reference position", "um"),
    Port("dy_ref", "output", 0.0, "reference velocity (slope of the segment starting here)", "um/s"),
    Param("waveform", _D["waveform"], f"waveform code: {_CODES}", check=one_of(*WAVEFORMS.values()),
          kind="integer"),
    Param("frequency", _D["frequency"], "fundamental frequency", "Hz", positive),
    Param("amplitude", _D["amplitude"], "half the peak-to-peak span", "um", nonneg),
    Param("offset", _D["offset"], "constant added to the waveform", "um"),
    Param("phase", _D["phase"], "phase advance [rad]", "1"),
    Param("steps", _D["steps"], "number of staircase levels", check=at_least(2), kind="integer"),
    Param("corner_time", _D["corner_time"], "triangle only: corners rounded over this time "
          "(jerk-limited, acceleration a triangle; 0: sharp; <= 1/(2 frequency))", "s", nonneg),
]


class ScanReference(NanoposSlave):
    description = "Scan reference for a nanopositioner axis: triangle, sine, raster staircase or ramp."

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare(VARIABLES)
        self._t0 = 0.0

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
