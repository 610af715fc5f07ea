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


class PidController(_slave.ControllerSlave):
    description = ("PID baseline (paper Sec. 4.2) on the error y_ref/sensor_gain - y_s in sensor volts, "
                   "backward-difference I and D, optional derivative filter and inverse Bouc-Wen "
                   "feedforward.")

    core_class = _core.Pid

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.controller_ports("not used by the PID")
        d = _core.Pid.PARAM_DEFAULTS
        self.param("KP", d["KP"], "proportional gain", "V/V", _slave.nonneg)
        self.param("KI", d["KI"], "integral gain (backward difference)", "1/s", _slave.nonneg)
        self.param("KD", d["KD"], "derivative gain (backward difference)", "s", _slave.nonneg)
        self.param("tau_d", d["tau_d"], "derivative filter time constant, KD*s/(tau_d*s + 1); "
                   "0 = unfiltered, as published", "s", _slave.nonneg)
        self.param("feedforward", d["feedforward"], "exact inverse Bouc-Wen feedforward: command = "
                   "inverse of H* = ff_scale*y_ref + d*u_fb (false: u = u_fb, as published)",
                   kind="boolean")
        self.param("ff_scale", d["ff_scale"], "weight of y_ref in the feedforward target H*", "1")
        self.feedforward_model_params(d)
