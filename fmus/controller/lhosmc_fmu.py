"""LhosmcController.fmu: linear high-order sliding-mode control (the paper's benchmark).

Thin wrapper of :class:`nanopos.control.lhosmc.Lhosmc` (linear high-order
surface, equivalent control, boundary-layer switching, same observer, stable
inversion and inverse Bouc-Wen feedforward as the GFNTSMC; docs/gfntsmc.md).
At ``doStep(t, h)`` the inputs are the samples at ``t``; the output ``u`` is
the command held over ``[t, t + h]``.  Reference derivatives beyond ``dy_ref``
are taken as zero.
"""

from nanopos.control.lhosmc import PARAM_SPECS, Lhosmc
from nanopos_fmu_base import NanoposSlave


def _positive(v):
    return None if v > 0 else "must be > 0"


def _nonneg(v):
    return None if v >= 0 else "must be >= 0"


def _one_of(*vals):
    def check(v):
        return None if v in vals else f"must be one of {vals}"
    return check


CHECKS = {
    "design_modes": _one_of(1, 2, 3, 4), "design_delay": _one_of(0, 1, 2), "delay_steps": _one_of(0, 1),
    "beta": _positive, "phi1": _positive, "k_sw": _nonneg, "bl": _positive, "e_scale": _positive,
    "kf_qv": _positive, "kf_qw": _positive, "kf_r": _positive, "sensor_gain": _positive, "d": _positive,
    "u_max": _positive,
}


class LhosmcController(NanoposSlave):
    description = ("LHOSMC: linear high-order sliding surface (1 + beta s)^(n-1) e, equivalent control, "
                   "boundary-layer switching, Kalman phase observer, stable inversion of B, inverse "
                   "Bouc-Wen feedforward.")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.port("y_ref", "input", 0.0, "reference position at t_k", "um")
        self.port("dy_ref", "input", 0.0, "reference velocity at t_k (higher derivatives taken as 0)", "um/s")
        self.port("y_s", "input", 0.0, "sensor voltage at t_k", "V")
        self.port("u", "output", 0.0, "amplifier input command held over [t_k, t_k + h]", "V")
        for name, default in Lhosmc.PARAM_DEFAULTS.items():
            desc, unit, kind = PARAM_SPECS[name]
            if kind == "boolean":
                default = bool(default)
            elif kind == "integer":
                default = int(default)
            else:
                default = float(default)
            self.param(name, default, desc, unit, CHECKS.get(name), kind=kind)

    def build_core(self):
        self.core = Lhosmc.from_params(**{k: getattr(self, k) for k in Lhosmc.PARAM_DEFAULTS})
        self.u = 0.0

    def step_core(self, t, h):
        self.u = self.core.step(self.y_ref, self.dy_ref, self.y_s, h)
