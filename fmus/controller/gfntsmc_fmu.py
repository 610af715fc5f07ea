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
from nanopos.cosim.slave import (
    ControllerSlave,
    Port,
    controller_ports,
    nonneg,
    odd,
    one_of,
    params_from_specs,
    positive,
)

CHECKS = {
    "preset": one_of(0, 1), "design_modes": one_of(1, 2, 3, 4), "design_delay": one_of(0, 1, 2),
    "delay_steps": one_of(0, 1), "alpha": positive, "beta": positive, "phi1": positive,
    "phi2": positive, "phi3": positive, "e_scale": positive, "kf_qv": positive, "kf_qw": positive,
    "kf_r": positive, "sensor_gain": positive, "d": positive, "u_max": positive,
    **{f"p{i}": odd for i in range(9)}, **{f"q{i}": odd for i in range(9)},
    **{f"lam{i}": odd for i in range(1, 5)}, "ki_e": nonneg, "ki2_e": nonneg,
}


def _s(j):
    return lambda slave: slave.core.s[j - 1] if slave.core is not None else 0.0


#: the ports and parameters, in value-reference order (the native twin is generated from them);
#: the diagnostics are read from the core only when an importer asks for them
VARIABLES = [
    *controller_ports("higher derivatives taken as 0"),
    *[Port(f"s{j}", "output", 0.0, f"sliding variable s_{j} of the step (0 if j > n-1)", getter=_s(j))
      for j in range(1, 10)],
    Port("ds_last", "output", 0.0, "ds_{n-1}/dt demanded by the reaching law (Eq. 15)",
         getter=lambda slave: slave.core.ds_last if slave.core is not None else 0.0),
    *params_from_specs(Gfntsmc, PARAM_SPECS, CHECKS),
]


class GfntsmcController(ControllerSlave):
    description = ("GFNTSMC (recursive non-singular fast terminal manifold, double-power reaching law, "
                   "order n design model, Kalman phase observer, stable inversion of B) with inverse "
                   "Bouc-Wen feedforward; presets tuned (0, default) and paper (1).")

    core_class = Gfntsmc

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare(VARIABLES)
