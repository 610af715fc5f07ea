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

_D = _core.PpfI.PARAM_DEFAULTS
#: the ports and parameters, in value-reference order (the native twin is generated from them)
VARIABLES = [
    *_slave.controller_ports("not used by PPF-I"),
    _slave.Param("ppf_b0", _D["ppf_b0"], "PPF numerator b0 [1/s^2] (Eq. 25: 6.320e7)", "1/s2",
                 _slave.nonneg),
    _slave.Param("ppf_a1", _D["ppf_a1"], "PPF denominator s coefficient (Eq. 25: 11740)", "1/s",
                 _slave.positive),
    _slave.Param("ppf_a0", _D["ppf_a0"], "PPF denominator constant [1/s^2] (Eq. 25: 4.855e7)", "1/s2",
                 _slave.positive),
    _slave.Param("KI", _D["KI"], "integral tracking gain (backward difference)", "1/s", _slave.nonneg),
    _slave.Param("feedforward", _D["feedforward"], "exact inverse Bouc-Wen feedforward: command = "
                 "inverse of H* = ff_scale*y_ref + d*u_fb, PPF on y_s - ppf_ref*y_ref/sensor_gain "
                 "(false: the published law)", kind="boolean"),
    _slave.Param("ff_scale", _D["ff_scale"], "weight of y_ref in the feedforward target H* "
                 "(feedforward only)", "1"),
    _slave.Param("ppf_ref", _D["ppf_ref"], "weight of the reference in the PPF input "
                 "(feedforward only; 1: the PPF damps the error)", "1"),
    *_slave.feedforward_model_params(_D),
]


class PpfiController(_slave.ControllerSlave):
    description = ("PPF-I baseline (paper Sec. 4.2): positive position feedback damping "
                   "ppf_b0/(s^2 + ppf_a1 s + ppf_a0) (Tustin) plus integral tracking KI/s, on sensor "
                   "volts; optional inverse Bouc-Wen feedforward.")

    core_class = _core.PpfI

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare(VARIABLES)
