"""LhosmcController.fmu: linear high-order sliding-mode control (the paper's benchmark).

Thin wrapper of :class:`nanopos.control.lhosmc.Lhosmc` (linear high-order
surface, equivalent control, boundary-layer switching, same observer, stable
inversion and inverse Bouc-Wen feedforward as the GFNTSMC; docs/gfntsmc.md).
At ``doStep(t, h)`` the inputs are the samples at ``t``; the output ``u`` is
the command held over ``[t, t + h]``.  Reference derivatives beyond ``dy_ref``
are taken as zero.
"""

# Modules only, no class or function imported by name: pythonfmu's binary runs this
# file again at every fmi2Instantiate and leaks a little for every class it finds in
# the file's namespace (nanopos.cosim.slave._SlaveMeta); the slave must be the only one.
from nanopos.control import lhosmc as _core
from nanopos.cosim import slave as _slave
from nanopos.cosim.declarations import lhosmc as _decl

#: the declaration (nanopos.cosim.declarations): CHECKS, VARIABLES as there
CHECKS = _decl.CHECKS
VARIABLES = _decl.VARIABLES


class LhosmcController(_slave.ControllerSlave):
    description = _decl.DESCRIPTION

    core_class = _core.Lhosmc

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare(VARIABLES, _decl.CONSTRAINTS, _decl.PRESETS)
