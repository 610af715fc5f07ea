"""PidController.fmu: the paper's PID baseline on sensor volts (KP 1.5, KI 6500, KD 0.0005).

Thin wrapper of :class:`nanopos.control.pid.Pid` (law, discretisation and the
optional inverse Bouc-Wen feedforward are documented there and in
docs/baselines.md).  At ``doStep(t, h)`` the inputs are the samples at ``t``;
the output ``u`` is the command held over ``[t, t + h]``.
"""

# Modules only, no class or function imported by name: pythonfmu's binary runs this
# file again at every fmi2Instantiate and leaks a little for every class it finds in
# the file's namespace (nanopos.cosim.slave._SlaveMeta); the slave must be the only one.
from nanopos.control import pid as _core
from nanopos.cosim import slave as _slave
from nanopos.cosim.declarations import pid as _decl

#: the declaration (nanopos.cosim.declarations): VARIABLES as there
VARIABLES = _decl.VARIABLES


class PidController(_slave.ControllerSlave):
    description = _decl.DESCRIPTION

    core_class = _core.Pid

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare(VARIABLES)
