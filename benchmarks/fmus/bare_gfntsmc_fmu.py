"""GfntsmcController with no checks at fmi2DoStep (benchmark only, not a valid FMU).

The ports, parameters, core and step glue (``ControllerSlave.step_core``) of
``fmus/controller/gfntsmc_fmu.py``; fmi2DoStep runs that glue and nothing else (see
``bare_reference_fmu.py``).
"""

from nanopos.control import gfntsmc as _core
from nanopos.cosim import slave as _slave
from nanopos.cosim.declarations import gfntsmc as _decl


class BareGfntsmc(_slave.ControllerSlave):
    description = "Benchmark stand-in: GfntsmcController with no checks at fmi2DoStep."

    core_class = _core.Gfntsmc

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare(_decl.VARIABLES, _decl.CONSTRAINTS, _decl.PRESETS)

    def do_step(self, current_time, step_size):
        self.step_core(current_time, step_size)
        return True
