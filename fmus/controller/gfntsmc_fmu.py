"""GfntsmcController.fmu: GFNTSMC with inverse Bouc-Wen feedforward (paper Sec. 3).

Thin wrapper of :class:`nanopos.control.gfntsmc.Gfntsmc`; the law, the stable
inversion, the observer and the presets are documented there and in
docs/gfntsmc.md.  At ``doStep(t, h)`` the inputs are the samples at ``t``; the
output ``u`` is the command held over ``[t, t + h]``; ``s1..s9`` and ``ds_last``
are the sliding variables of that step (zeros beyond n - 1).  Reference
derivatives beyond ``dy_ref`` are taken as zero (exact between the corners of
triangle and raster scans).
"""

# Modules only, no class or function imported by name: pythonfmu's binary runs this
# file again at every fmi2Instantiate and leaks a little for every class it finds in
# the file's namespace (nanopos.cosim.slave._SlaveMeta); the slave must be the only one.
from nanopos.control import gfntsmc as _core
from nanopos.cosim import slave as _slave

_pos = _slave.positive
CHECKS = {
    "preset": _slave.one_of(0, 1), "design_modes": _slave.one_of(1, 2, 3, 4),
    "design_delay": _slave.one_of(0, 1, 2), "delay_steps": _slave.one_of(0, 1),
    **{k: _pos for k in ("alpha", "beta", "phi1", "phi2", "phi3", "e_scale", "kf_qv", "kf_qw", "kf_r",
                         "sensor_gain", "d", "u_max")},
    **{f"p{i}": _slave.odd for i in range(9)}, **{f"q{i}": _slave.odd for i in range(9)},
    **{f"lam{i}": _slave.odd for i in range(1, 5)}, "ki_e": _slave.nonneg, "ki2_e": _slave.nonneg,
    # repetitive control; the period's length in samples (rc_lead + 2 rc_order + 2 to 8192)
    # is checked by the core at initialisation, where the step size is known
    "rc_period": _slave.zero_or_in_range(1e-4, 10.0), "rc_gain": _slave.bounded(0.0, 2.0, True, True),
    "rc_lead": _slave.in_range(0, 64), "rc_order": _slave.in_range(0, 128),
}


def _s(j):
    return lambda slave: slave.core.s[j - 1] if slave.core is not None else 0.0


#: the ports and parameters, in value-reference order (the native twin is generated from them);
#: the diagnostics are read from the core only when an importer asks for them
VARIABLES = [
    *_slave.controller_ports("higher derivatives taken as 0"),
    *[_slave.Port(f"s{j}", "output", 0.0, f"sliding variable s_{j} of the step (0 if j > n-1)",
                  unit="1", getter=_s(j), in_core_state=True)
      for j in range(1, 10)],
    _slave.Port("ds_last", "output", 0.0, "ds_{n-1}/dt demanded by the reaching law (Eq. 15)",
                unit="1/s", getter=lambda slave: slave.core.ds_last if slave.core is not None else 0.0,
                in_core_state=True),
    *_slave.params_from_specs(_core.Gfntsmc, _core.PARAM_SPECS, CHECKS),
]


class GfntsmcController(_slave.ControllerSlave):
    description = ("GFNTSMC (recursive non-singular fast terminal manifold, double-power reaching law, "
                   "order n design model, Kalman phase observer, stable inversion of B) with inverse "
                   "Bouc-Wen feedforward; presets tuned (0, default) and paper (1).")

    core_class = _core.Gfntsmc

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare(VARIABLES)
