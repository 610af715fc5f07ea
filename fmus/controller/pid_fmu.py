"""PidController.fmu: the paper's PID baseline on sensor volts (KP 1.5, KI 6500, KD 0.0005).

Thin wrapper of :class:`nanopos.control.pid.Pid` (law, discretisation and the
optional inverse Bouc-Wen feedforward are documented there and in
docs/baselines.md).  At ``doStep(t, h)`` the inputs are the samples at ``t``;
the output ``u`` is the command held over ``[t, t + h]``.
"""

from nanopos.control.pid import Pid
from nanopos.cosim.slave import ControllerSlave, Param, controller_ports, feedforward_model_params, nonneg

_D = Pid.PARAM_DEFAULTS
#: the ports and parameters, in value-reference order (the native twin is generated from them)
VARIABLES = [
    *controller_ports("not used by the PID"),
    Param("KP", _D["KP"], "proportional gain", "V/V", nonneg),
    Param("KI", _D["KI"], "integral gain (backward difference)", "1/s", nonneg),
    Param("KD", _D["KD"], "derivative gain (backward difference)", "s", nonneg),
    Param("tau_d", _D["tau_d"], "derivative filter time constant, KD*s/(tau_d*s + 1); "
          "0 = unfiltered, as published", "s", nonneg),
    Param("feedforward", _D["feedforward"], "exact inverse Bouc-Wen feedforward: command = "
          "inverse of H* = ff_scale*y_ref + d*u_fb (false: u = u_fb, as published)", kind="boolean"),
    Param("ff_scale", _D["ff_scale"], "weight of y_ref in the feedforward target H*", "1"),
    *feedforward_model_params(_D),
]


class PidController(ControllerSlave):
    description = ("PID baseline (paper Sec. 4.2) on the error y_ref/sensor_gain - y_s in sensor volts, "
                   "backward-difference I and D, optional derivative filter and inverse Bouc-Wen "
                   "feedforward.")

    core_class = Pid

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare(VARIABLES)
