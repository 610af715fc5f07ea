"""GfntsmcController.fmu: GFNTSMC with inverse Bouc-Wen feedforward (paper Sec. 3).

Thin wrapper of :class:`nanopos.control.gfntsmc.Gfntsmc`; the law, the stable
inversion, the observer and the presets are documented there and in
docs/gfntsmc.md.  At ``doStep(t, h)`` the inputs are the samples at ``t``; the
output ``u`` is the command held over ``[t, t + h]``; ``s1..s9`` and ``ds_last``
are the sliding variables of that step (zeros beyond n - 1).  Reference
derivatives beyond ``dy_ref`` are taken as zero (exact between the corners of
triangle and raster scans).
"""

from nanopos.control.gfntsmc import PARAM_SPECS, Gfntsmc
from nanopos_fmu_base import NanoposSlave


def _positive(v):
    return None if v > 0 else "must be > 0"


def _odd(v):
    return None if v > 0 and v % 2 == 1 else "must be a positive odd integer"


def _one_of(*vals):
    def check(v):
        return None if v in vals else f"must be one of {vals}"
    return check


CHECKS = {
    "preset": _one_of(0, 1), "design_modes": _one_of(1, 2, 3, 4), "design_delay": _one_of(0, 1, 2),
    "delay_steps": _one_of(0, 1), "alpha": _positive, "beta": _positive, "phi1": _positive,
    "phi2": _positive, "phi3": _positive, "e_scale": _positive, "kf_qv": _positive, "kf_qw": _positive,
    "kf_r": _positive, "sensor_gain": _positive, "d": _positive, "u_max": _positive,
    **{f"p{i}": _odd for i in range(9)}, **{f"q{i}": _odd for i in range(9)},
    **{f"lam{i}": _odd for i in range(1, 5)},
}


class GfntsmcController(NanoposSlave):
    description = ("GFNTSMC (recursive non-singular fast terminal manifold, double-power reaching law, "
                   "order n design model, Kalman phase observer, stable inversion of B) with inverse "
                   "Bouc-Wen feedforward; presets tuned (0, default) and paper (1).")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.port("y_ref", "input", 0.0, "reference position at t_k", "um")
        self.port("dy_ref", "input", 0.0, "reference velocity at t_k (higher derivatives taken as 0)", "um/s")
        self.port("y_s", "input", 0.0, "sensor voltage at t_k", "V")
        self.port("u", "output", 0.0, "amplifier input command held over [t_k, t_k + h]", "V")
        # diagnostics are read from the core only when an importer asks for them
        for j in range(1, 10):
            self.port(f"s{j}", "output", 0.0, f"sliding variable s_{j} of the step (0 if j > n-1)",
                      getter=lambda j=j: self.core.s[j - 1] if self.core is not None else 0.0)
        self.port("ds_last", "output", 0.0, "ds_{n-1}/dt demanded by the reaching law (Eq. 15)",
                  getter=lambda: self.core.ds_last if self.core is not None else 0.0)
        for name, default in Gfntsmc.PARAM_DEFAULTS.items():
            desc, unit, kind = PARAM_SPECS[name]
            if kind == "boolean":
                default = bool(default)
            elif kind == "integer":
                default = int(default)
            else:
                default = float(default)
            self.param(name, default, desc, unit, CHECKS.get(name), kind=kind)

    def build_core(self):
        self.core = Gfntsmc.from_params(**{k: getattr(self, k) for k in Gfntsmc.PARAM_DEFAULTS})
        self.u = 0.0

    def step_core(self, t, h):
        self.u = self.core.step(self.y_ref, self.dy_ref, self.y_s, h)
