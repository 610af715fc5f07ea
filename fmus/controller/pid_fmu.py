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

_D = _core.Pid.PARAM_DEFAULTS
#: the ports and parameters, in value-reference order (the native twin is generated from them)
VARIABLES = [
    *_slave.controller_ports("not used by the PID"),
    _slave.Param("KP", _D["KP"], "proportional gain", "V/V", _slave.nonneg),
    _slave.Param("KI", _D["KI"], "integral gain (backward difference)", "1/s", _slave.nonneg),
    _slave.Param("KD", _D["KD"], "derivative gain (backward difference)", "s", _slave.nonneg),
    _slave.Param("tau_d", _D["tau_d"], "derivative filter time constant, KD*s/(tau_d*s + 1); "
                 "0 = unfiltered, as published", "s", _slave.nonneg),
    _slave.Param("feedforward", _D["feedforward"], "exact inverse Bouc-Wen feedforward: command = "
                 "inverse of H* = ff_scale*y_ref + d*u_fb (false: u = u_fb, as published)", kind="boolean"),
    _slave.Param("ff_scale", _D["ff_scale"], "weight of y_ref in the feedforward target H*", "1"),
    *_slave.feedforward_model_params(_D),
]


class PidController(_slave.ControllerSlave):
    description = ("PID baseline (paper Sec. 4.2) on the error y_ref/sensor_gain - y_s in sensor volts, "
                   "backward-difference I and D, optional derivative filter and inverse Bouc-Wen "
                   "feedforward.")

    core_class = _core.Pid

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare(VARIABLES)
