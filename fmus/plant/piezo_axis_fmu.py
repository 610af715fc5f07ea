"""PiezoAxis.fmu: one piezo nanopositioner axis (10th order + Bouc-Wen).

Thin wrapper of :class:`nanopos.physics.plant.PiezoAxisPlant`; the equations are in
``src/nanopos/physics/plant.py``, ``linear.py`` and ``hysteresis.py``.

Parameter ranges: besides the physical constraints, every parameter of the plant model
has a finite declared range (``bounded``) wide enough for any real stage and narrow
enough that no valid set can overflow the model (a 1e308 mode frequency or Bouc-Wen
coefficient would give inf/NaN outputs); the Bouc-Wen coefficients must also keep
h bounded: a3 <= a2 (with a2 + a3 > 0) and a1/(a2 + a3) <= 1e6 um (the declared
``CONSTRAINTS``, at fmi2ExitInitializationMode, in both kinds).  ``eps`` must keep the
plant stable: for the reference modes and delay that is -0.1456 < eps < 42.39 (the
poles of the scaled denominator cross the imaginary axis there;
``tests/cosim/test_fmu_state.py`` finds the window again); fmi2ExitInitializationMode
refuses an unstable set, naming eps and the unstable poles.
"""

# Modules only, no class or function imported by name: pythonfmu's binary runs this
# file again at every fmi2Instantiate and leaks a little for every class it finds in
# the file's namespace (nanopos.cosim.slave._SlaveMeta); the slave must be the only one.
from nanopos.cosim import slave as _slave
from nanopos.cosim.declarations import piezo_axis as _decl
from nanopos.physics import plant as _plant

#: the declaration (nanopos.cosim.declarations): VARIABLES, H_BOUND as there
VARIABLES = _decl.VARIABLES
H_BOUND = _decl.H_BOUND


class PiezoAxis(_slave.NanoposSlave):
    description = _decl.DESCRIPTION

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare(VARIABLES, _decl.CONSTRAINTS, _decl.PRESETS)

    def build_core(self):
        cls = _plant.PiezoAxisPlant
        self.core = cls.from_params(**{k: getattr(self, k) for k in cls.PARAM_DEFAULTS})
        self._copy_out()

    def _copy_out(self):
        c = self.core
        self.y_s, self.y, self.H, self.saturated = c.y_s, c.y, c.H, c.saturated
        self.v_amp, self.i_amp, self.limited = c.v_amp, c.i_amp, c.limited

    def step_core(self, t, h):
        self.core.step(self.u, self.disturbance, h)
        self._copy_out()
