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


class PpfiController(_slave.ControllerSlave):
    description = ("PPF-I baseline (paper Sec. 4.2): _slave.positive position feedback damping "
                   "ppf_b0/(s^2 + ppf_a1 s + ppf_a0) (Tustin) plus integral tracking KI/s, on sensor "
                   "volts; optional inverse Bouc-Wen feedforward.")

    core_class = _core.PpfI

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.controller_ports("not used by PPF-I")
        d = _core.PpfI.PARAM_DEFAULTS
        self.param("ppf_b0", d["ppf_b0"], "PPF numerator b0 [1/s^2] (Eq. 25: 6.320e7)", None, _slave.nonneg)
        self.param("ppf_a1", d["ppf_a1"], "PPF denominator s coefficient (Eq. 25: 11740)", "1/s",
                   _slave.positive)
        self.param("ppf_a0", d["ppf_a0"], "PPF denominator constant [1/s^2] (Eq. 25: 4.855e7)", None,
                   _slave.positive)
        self.param("KI", d["KI"], "integral tracking gain (backward difference)", "1/s", _slave.nonneg)
        self.param("feedforward", d["feedforward"], "exact inverse Bouc-Wen feedforward: command = "
                   "inverse of H* = ff_scale*y_ref + d*u_fb, PPF on y_s - ppf_ref*y_ref/sensor_gain "
                   "(false: the published law)", kind="boolean")
        self.param("ff_scale", d["ff_scale"], "weight of y_ref in the feedforward target H* "
                   "(feedforward only)", "1")
        self.param("ppf_ref", d["ppf_ref"], "weight of the reference in the PPF input "
                   "(feedforward only; 1: the PPF damps the error)", "1")
        self.feedforward_model_params(d)
