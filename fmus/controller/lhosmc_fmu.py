"""LhosmcController.fmu: linear high-order sliding-mode control (the paper's benchmark).

Thin wrapper of :class:`nanopos.control.lhosmc.Lhosmc` (linear high-order
surface, equivalent control, boundary-layer switching, same observer, stable
inversion and inverse Bouc-Wen feedforward as the GFNTSMC; docs/gfntsmc.md).
At ``doStep(t, h)`` the inputs are the samples at ``t``; the output ``u`` is
the command held over ``[t, t + h]``.  Reference derivatives beyond ``dy_ref``
are taken as zero.
"""

from nanopos.control.lhosmc import PARAM_SPECS, Lhosmc
from nanopos.cosim.slave import ControllerSlave, controller_ports, nonneg, one_of, params_from_specs, positive

CHECKS = {
    "design_modes": one_of(1, 2, 3, 4), "design_delay": one_of(0, 1, 2), "delay_steps": one_of(0, 1),
    "beta": positive, "phi1": positive, "k_sw": nonneg, "bl": positive, "e_scale": positive,
    "kf_qv": positive, "kf_qw": positive, "kf_r": positive, "sensor_gain": positive, "d": positive,
    "u_max": positive,
}

#: the ports and parameters, in value-reference order (the native twin is generated from them)
VARIABLES = [*controller_ports("higher derivatives taken as 0"),
             *params_from_specs(Lhosmc, PARAM_SPECS, CHECKS)]


class LhosmcController(ControllerSlave):
    description = ("LHOSMC: linear high-order sliding surface (1 + beta s)^(n-1) e, equivalent control, "
                   "boundary-layer switching, Kalman phase observer, stable inversion of B, inverse "
                   "Bouc-Wen feedforward.")

    core_class = Lhosmc

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare(VARIABLES)
