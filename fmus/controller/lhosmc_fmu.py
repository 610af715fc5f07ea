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

CHECKS = {
    "design_modes": _slave.one_of(1, 2, 3, 4), "design_delay": _slave.one_of(0, 1, 2),
    "delay_steps": _slave.one_of(0, 1), "k_sw": _slave.nonneg,
    **{k: _slave.positive for k in ("beta", "phi1", "bl", "e_scale", "kf_qv", "kf_qw", "kf_r", "sensor_gain",
                                    "d", "u_max")},
}

#: the ports and parameters, in value-reference order (the native twin is generated from them)
VARIABLES = [*_slave.controller_ports("higher derivatives taken as 0"),
             *_slave.params_from_specs(_core.Lhosmc, _core.PARAM_SPECS, CHECKS)]


class LhosmcController(_slave.ControllerSlave):
    description = ("LHOSMC: linear high-order sliding surface (1 + beta s)^(n-1) e, equivalent control, "
                   "boundary-layer switching, Kalman phase observer, stable inversion of B, inverse "
                   "Bouc-Wen feedforward.")

    core_class = _core.Lhosmc

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare(VARIABLES)
