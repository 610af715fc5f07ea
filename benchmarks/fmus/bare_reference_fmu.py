"""ScanReference with no checks at fmi2DoStep (benchmark only, not a valid FMU).

The ports, parameters, core and step glue of ``fmus/reference/scan_reference_fmu.py``;
fmi2DoStep runs the core's step and nothing else: no state machine, time, input, output or
state check, no state kept for a refused step, no guard.  With the other two ``bare_*``
scripts it measures what the GFNTSMC loop would cost if every check were free
(``benchmarks/cosim_speed.py``).
"""

from nanopos.cosim import slave as _slave
from nanopos.cosim.declarations import scan_reference as _decl
from nanopos.physics import reference as _ref


class BareReference(_slave.NanoposSlave):
    description = "Benchmark stand-in: ScanReference with no checks at fmi2DoStep."

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare(_decl.VARIABLES, _decl.CONSTRAINTS, _decl.PRESETS)
        self._t0 = 0.0

    def build_core(self):
        core = _ref.ScanReference.from_params(
            **{k: getattr(self, k) for k in _ref.ScanReference.PARAM_DEFAULTS}
        )
        core.reset(self._t0)
        self.core = core
        self.y_ref, self.dy_ref = core.y_ref, core.dy_ref

    def on_setup_experiment(self, start_time):
        self._t0 = start_time

    def do_step(self, current_time, step_size):
        core = self.core
        core.step(current_time, step_size)
        self.y_ref, self.dy_ref = core.y_ref, core.dy_ref
        return True
