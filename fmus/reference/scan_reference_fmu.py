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


class ScanReference(_slave.NanoposSlave):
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
        # finite ranges: no valid set overflows (dy_ref = 4 amplitude frequency <= 4e12 um/s)
        self.param("frequency", d["frequency"], "fundamental frequency (at most 1 MHz)", "Hz",
                   _slave.bounded(0.0, 1e6, lo_open=True))
        self.param("amplitude", d["amplitude"], "half the peak-to-peak span (at most 1e6 um)", "um",
                   _slave.bounded(0.0, 1e6))
        self.param("offset", d["offset"], "constant added to the waveform (|offset| <= 1e6 um)", "um",
                   _slave.bounded(-1e6, 1e6))
        self.param("phase", d["phase"], "phase advance [rad] (|phase| <= 1e6)", "1",
                   _slave.bounded(-1e6, 1e6))
        self.param("steps", d["steps"], "number of staircase levels", kind="integer",
                   check=lambda v: None if v >= 2 else "must be >= 2")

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
