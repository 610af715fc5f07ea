"""GfntsmcController.fmu: GFNTSMC with inverse Bouc-Wen feedforward (paper Sec. 3).

Thin wrapper of :class:`nanopos.control.gfntsmc.Gfntsmc`; the law, the stable
inversion, the observer and the presets are documented there and in
docs/gfntsmc.md.  At ``doStep(t, h)`` the inputs are the samples at ``t``; the
output ``u`` is the command held over ``[t, t + h]``; ``s1..s9`` and ``ds_last``
are the sliding variables of that step (zeros beyond n - 1).  Reference
derivatives beyond ``dy_ref`` are taken as zero (exact between the corners of
triangle and raster scans).
"""

# Modules only, no class or function imported by name: pythonfmu's binary runs this
# file again at every fmi2Instantiate and leaks a little for every class it finds in
# the file's namespace (nanopos.cosim.slave._SlaveMeta); the slave must be the only one.
from nanopos.control import gfntsmc as _core
from nanopos.cosim import slave as _slave
from nanopos.cosim.declarations import gfntsmc as _decl

#: the declaration (nanopos.cosim.declarations): CHECKS, VARIABLES as there
CHECKS = _decl.CHECKS
VARIABLES = _decl.VARIABLES


class GfntsmcController(_slave.ControllerSlave):
    description = _decl.DESCRIPTION

    core_class = _core.Gfntsmc

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare(VARIABLES, _decl.CONSTRAINTS, _decl.PRESETS)
