"""LHOSMC: linear high-order sliding-mode control (the paper's third benchmark).

Linear high-order sliding surface, equivalent control and a continuous
switching term (boundary-layer saturation)::

    s   = sum_{k=0}^{n-1} C(n-1, k) beta^k e^(k) = (1 + beta d/dt)^(n-1) e,   e = (y - y_d)/e_scale
    ds/dt = -phi1 s - k_sw sat(s / bl)

The equivalent control solves ``ds/dt`` for ``e^(n)`` exactly as the GFNTSMC
does (same scaled time T = beta, same design model, observer, stable inversion
of B and inverse Bouc-Wen feedforward: :mod:`nanopos.control._smc`); the
switching term is continuous (no chattering by construction), linear inside
the layer ``|s| < bl``.  Its linear version (for the analysis) is the reaching
law with slope ``phi1 + k_sw/bl``, exact while ``|s| < bl``.

The paper publishes no LHOSMC numbers ("well tuned"); the defaults are tuned
by the same method as the GFNTSMC ``tuned`` preset (docs/gfntsmc.md): same
design order and observer, the linear part placed with the same margins,
then a tuning run of ``k_sw`` and ``bl``.
"""

from __future__ import annotations

import math

from .. import declare as _d
from ._smc import BW_DEFAULTS, COMMON_SPECS, S_BOUND, SmcBase, compile_function, lit, merge, num

__all__ = ["Lhosmc"]

TUNED = {
    "design_modes": 1,
    "design_delay": 0,
    "delay_steps": 1,
    "beta": 1.0 / (2.0 * math.pi * 2000.0),
    # linear slope phi1 + k_sw/bl = 2*pi*1500 1/s: the same placed loop as the GFNTSMC tuned preset
    "phi1": 2.0 * math.pi * 1500.0 - 1000.0,
    "k_sw": 1000.0,
    "bl": 1.0,
    "e_scale": 1.0,
    "kf_qv": 0.015,
    "kf_qw": 0.003,
    "kf_r": 0.03,
}

#: (description, unit, kind) of every FMU parameter of LhosmcController.fmu
PARAM_SPECS = {
    "k_sw": ("switching gain of k_sw*sat(s/bl) (0: linear reaching only)", "um/s", "real"),
    "bl": ("boundary-layer width of the switching term", "um", "real"),
    **COMMON_SPECS,
}

# ---- the declared checks (nanopos.declare): this core and both FMU kinds apply them ----------
#: the check of each parameter (the FMUs: where it is set; the core: at construction)
PARAM_CHECKS = {
    "design_modes": _d.one_of(1, 2, 3, 4),
    "design_delay": _d.one_of(0, 1, 2),
    "delay_steps": _d.one_of(0, 1),
    "k_sw": _d.nonneg,
    **{
        k: _d.positive
        for k in ("beta", "phi1", "bl", "e_scale", "kf_qv", "kf_qw", "kf_r", "sensor_gain", "d", "u_max")
    },
}
_N = "2 * design_modes + design_delay"
#: the design order n = 2 design_modes + design_delay (the law's tables hold n <= 10)
CONSTRAINTS = [
    _d.Constraint(f"2 <= {_N} and {_N} <= 10", f"design order n = {{{_N}!d}} must be 2..10"),
]


class Lhosmc(SmcBase):
    """LHOSMC core (registry name ``LhosmcController``).

    ``params``: keyword parameters named as in ``PARAM_DEFAULTS`` (the FMU's
    parameters); those not given take their defaults.  A bad value raises a
    ValueError naming the parameter.
    """

    PARAM_DEFAULTS = {**TUNED, "feedforward": True, "sensor_gain": 5.0, **BW_DEFAULTS, "u_max": 10.0}

    @classmethod
    def from_params(cls, **kw) -> "Lhosmc":
        """Build from flat FMU-style parameters ``kw`` (names of ``PARAM_DEFAULTS``)."""
        return cls(**merge("Lhosmc", cls.PARAM_DEFAULTS, kw))

    def __init__(self, **params):
        p = merge("Lhosmc", self.PARAM_DEFAULTS, params)
        _d.check_values(PARAM_CHECKS, p)
        self.params = p
        self.beta = num("beta", p["beta"], 0.0)
        self.phi1 = num("phi1", p["phi1"], 0.0)
        self.k_sw = num("k_sw", p["k_sw"], 0.0, strict=False)
        self.bl = num("bl", p["bl"], 0.0)
        self.T = self.beta
        self._linear = False
        self._setup(p)
        n = self.n
        _d.constraint_error(
            CONSTRAINTS, {"design_modes": self.design_modes, "design_delay": self.design_delay}
        )
        self._binom = [float(math.comb(n - 1, k)) for k in range(n)]
        self._law = self._law_kernel().__get__(self)  # the hot path; the class _law is the reference

    def _linear_copy(self) -> "Lhosmc":
        lin = Lhosmc(**{**self.params, "feedforward": False})
        lin._linear = True
        return lin

    def _law(self, z: list, yd: float, dyd: float) -> float:
        """Instances carry the generated ``_law_kernel`` under this name (same results);
        this class method is the reference ``_law_ref``."""
        return self._law_ref(z, yd, dyd)

    def _law_kernel(self):
        """Straight-line source of ``_law_ref`` for this n and these gains (the hot path):
        the same operations in the same order, coefficients as exact literals; it hands
        over to ``_law_ref`` (which raises the guard) when ``|s|`` is not within the bound,
        and for the linear copy."""
        n, T, es, cb = self.n, self.T, self.e_scale, self._binom
        ln = [
            "def law(self, z, yd, dyd):",
            "    if self._linear:",
            "        return self._law_ref(z, yd, dyd)",
            f"    {', '.join(f'z{k}' for k in range(n))} = z",
        ]
        for k in range(n):
            num_ = "(z0 - yd)" if k == 0 else (f"(z1 - {lit(T)}*dyd)" if k == 1 else f"z{k}")
            ln.append(f"    e{k} = {num_}" + ("" if es == 1.0 else f" / {lit(es)}"))  # x/1.0 == x

        def term(c, e):  # 1.0*x == x
            return e if c == 1.0 else f"{lit(c)}*{e}"

        s_ = " + ".join(term(cb[k], f"e{k}") for k in range(n))
        R = " + ".join(term(cb[k - 1], f"e{k}") for k in range(1, n))
        ln += [
            f"    s = {s_}",
            f"    R = {R}",
            f"    if not abs(s) <= {lit(S_BOUND)}:",
            "        return self._law_ref(z, yd, dyd)",
            f"    self.s[{n - 2}] = s",
            f"    x = s / {lit(self.bl)}",
            f"    target = {lit(-T)} * ({lit(self.phi1)}*s + {lit(self.k_sw)}*"
            "(x if -1.0 < x < 1.0 else (1.0 if x > 0 else -1.0)))",
            "    V = target - R" if es == 1.0 else f"    V = {lit(es)}*(target - R)",
        ]
        for k, ak in enumerate(self._a):
            ln.append(f"    V += {lit(ak)}*z{k}")
        ln += [f"    self.ds_last = target / {lit(T)}", "    return V", ""]
        return compile_function("\n".join(ln), "law")

    def _law_ref(self, z: list, yd: float, dyd: float) -> float:
        """The law as loops (reference for ``_law_kernel``, the linear version and the guard)."""
        n = self.n
        T = self.T
        es = self.e_scale
        cb = self._binom
        s = 0.0
        R = 0.0  # ds/dtau without the e~_n term (its coefficient C(n-1, n-1) = 1)
        for k in range(n):
            ek = (z[k] - (yd if k == 0 else (T * dyd if k == 1 else 0.0))) / es
            s += cb[k] * ek
            if k:
                R += cb[k - 1] * ek
        if not abs(s) <= S_BOUND:
            raise ArithmeticError(f"divergence guard: s = {s!r} (bound {S_BOUND:g})")
        if self._linear:
            reach = (self.phi1 + self.k_sw / self.bl) * s
        else:
            x = s / self.bl
            reach = self.phi1 * s + self.k_sw * (x if -1.0 < x < 1.0 else (1.0 if x > 0 else -1.0))
        self.s[n - 2] = s
        target = -T * reach
        self.ds_last = target / T
        V = es * (target - R)
        a = self._a
        for k in range(n):
            V += a[k] * z[k]
        return V
