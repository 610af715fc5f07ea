"""ScanReference.fmu: scan reference y_ref(t), dy_ref(t) (triangle, sine, staircase, ramp).

Thin wrapper of :class:`nanopos.physics.reference.ScanReference` (equations there).
The waveform is an Integer parameter: 0 triangle, 1 sine, 2 staircase, 3 ramp.
Outputs are valid at t0 after initialisation; after ``doStep(t, h)`` they are
the values at ``t + h``, computed from the absolute time (never accumulated).
"""

# Modules only, no class or function imported by name: pythonfmu's binary runs this
# file again at every fmi2Instantiate and leaks a little for every class it finds in
# the file's namespace (nanopos.cosim.slave._SlaveMeta); the slave must be the only one.
from nanopos.cosim import slave as _slave
from nanopos.physics import reference as _ref

WAVEFORMS = _ref.WAVEFORMS
_CODES = ", ".join(f"{v} {k}" for k, v in WAVEFORMS.items())
_D = _ref.ScanReference.PARAM_DEFAULTS
#: the ports and parameters, in value-reference order (the native twin is generated from them).
#: Finite ranges: no valid set overflows (dy_ref = 4 amplitude frequency <= 4e12 um/s).
VARIABLES = [
    _slave.Port("y_ref", "output", 0.0, "reference position", "um"),
    _slave.Port("dy_ref", "output", 0.0, "reference velocity (slope of the segment starting here)", "um/s"),
    _slave.Param("waveform", _D["waveform"], f"waveform code: {_CODES}",
                 check=_slave.one_of(*WAVEFORMS.values()), kind="integer"),
    _slave.Param("frequency", _D["frequency"], "fundamental frequency (at most 1 MHz)", "Hz",
                 _slave.bounded(0.0, 1e6, lo_open=True)),
    _slave.Param("amplitude", _D["amplitude"], "half the peak-to-peak span (at most 1e6 um)", "um",
                 _slave.bounded(0.0, 1e6)),
    _slave.Param("offset", _D["offset"], "constant added to the waveform (|offset| <= 1e6 um)", "um",
                 _slave.bounded(-1e6, 1e6)),
    _slave.Param("phase", _D["phase"], "phase advance [rad] (|phase| <= 1e6)", "1",
                 _slave.bounded(-1e6, 1e6)),
    _slave.Param("steps", _D["steps"], "number of staircase levels", check=_slave.at_least(2),
                 kind="integer"),
    _slave.Param("corner_time", _D["corner_time"], "triangle only: corners rounded over this time "
                 "(jerk-limited, acceleration a triangle; 0: sharp; <= 1/(2 frequency))", "s",
                 _slave.nonneg),
]


class ScanReference(_slave.NanoposSlave):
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

    def on_setup_experiment(self, start_time):
        self._t0 = start_time

    def _copy_out(self):
        self.y_ref, self.dy_ref = self.core.y_ref, self.core.dy_ref

    def step_core(self, t, h):
        self.core.step(t, h)
        self._copy_out()
