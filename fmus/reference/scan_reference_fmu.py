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
from nanopos.cosim.declarations import scan_reference as _decl
from nanopos.physics import reference as _ref

#: the declaration (nanopos.cosim.declarations): VARIABLES, WAVEFORMS as there
VARIABLES = _decl.VARIABLES
WAVEFORMS = _decl.WAVEFORMS


class ScanReference(_slave.NanoposSlave):
    description = _decl.DESCRIPTION

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare(VARIABLES, _decl.CONSTRAINTS, _decl.PRESETS)
        self._t0 = 0.0

    def build_core(self):
        core = _ref.ScanReference.from_params(
            **{k: getattr(self, k) for k in _ref.ScanReference.PARAM_DEFAULTS}
        )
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
