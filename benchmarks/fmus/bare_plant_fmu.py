"""PiezoAxis with no checks at fmi2DoStep (benchmark only, not a valid FMU).

The ports, parameters, core and step glue of ``fmus/plant/piezo_axis_fmu.py``; fmi2DoStep
runs the core's step and copies the outputs, nothing else (see ``bare_reference_fmu.py``).
"""

from nanopos.cosim import slave as _slave
from nanopos.cosim.declarations import piezo_axis as _decl
from nanopos.physics import plant as _plant


class BarePlant(_slave.NanoposSlave):
    description = "Benchmark stand-in: PiezoAxis with no checks at fmi2DoStep."

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare(_decl.VARIABLES, _decl.CONSTRAINTS, _decl.PRESETS)

    def build_core(self):
        cls = _plant.PiezoAxisPlant
        self.core = cls.from_params(**{k: getattr(self, k) for k in cls.PARAM_DEFAULTS})
        self._copy_out()

    def _copy_out(self):
        c = self.core
        self.y_s, self.y, self.H, self.saturated = c.y_s, c.y, c.H, c.saturated
        self.v_amp, self.i_amp, self.limited = c.v_amp, c.i_amp, c.limited

    def do_step(self, current_time, step_size):
        self.core.step(self.u, self.disturbance, step_size)
        self._copy_out()
        return True
