"""PpfiController.fmu: the paper's PPF damping + integral tracking baseline on sensor volts.

Thin wrapper of :class:`nanopos.control.ppfi.PpfI` (block diagram, Tustin
discretisation of Eq. 25 and the optional inverse Bouc-Wen feedforward are
documented there and in docs/baselines.md).  At ``doStep(t, h)`` the inputs
are the samples at ``t``; the output ``u`` is the command held over
``[t, t + h]``.
"""

# Modules only, no class or function imported by name: pythonfmu's binary runs this
# file again at every fmi2Instantiate and leaks a little for every class it finds in
# the file's namespace (nanopos.cosim.slave._SlaveMeta); the slave must be the only one.
from nanopos.control import ppfi as _core
from nanopos.cosim import slave as _slave
from nanopos.cosim.declarations import ppfi as _decl

#: the declaration (nanopos.cosim.declarations): VARIABLES as there
VARIABLES = _decl.VARIABLES


class PpfiController(_slave.ControllerSlave):
    description = _decl.DESCRIPTION

    core_class = _core.PpfI

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare(VARIABLES)
