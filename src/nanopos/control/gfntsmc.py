"""GFNTSMC: global fast non-singular terminal sliding-mode control with inverse
Bouc-Wen feedforward (the paper's Section 3), general in the design order n.

Law (scaled time tau = t/T with T = beta, so ``beta * d/dt = d/dtau``)::

    s_0 = e = (y - y_d) / e_scale
    s_j = s_{j-1} + alpha [s_{j-1}]^(p_{j-1}/q_{j-1}) + beta ds_{j-1}/dt,  j = 1..n-1   (Eq. 8)
    ds_{n-1}/dt = -(phi1 s_{n-1} + phi2 [s_{n-1}]^(lam1/lam2) + phi3 [s_{n-1}]^(lam3/lam4))  (Eq. 15)

``ds_{n-1}/dt = beta^(n-1) e^(n) + R(e, .., e^(n-1))`` (Eq. 10); every
derivative of the manifolds is computed exactly with jets
(:mod:`nanopos.control.jets`).  Solving for ``e^(n)`` and adding the model,
``V_c = y_d^(n) + e_scale*e^(n) + sum a_k y^(k)`` (Eq. 13-14); then
``H* = V_c / B~(s)`` (stable inversion, :mod:`observer`) and the inverse
Bouc-Wen gives u (no double counting, :mod:`_smc`).  The phase variables
``y^(k)`` come from the Kalman observer; ``y_d`` derivatives beyond the first
are zero (exact between the corners of triangles and raster scans).

Constraints enforced (precise ``ValueError`` naming the parameter):
p_j, q_j, lam_i positive odd integers; ``n-j < p_{j-1}/q_{j-1} < n-j+1``
(j = 1..n-1); alpha, beta, phi1..3 > 0; ``0 < lam1/lam2 < 1`` and
``lam3/lam4 > 1``.  The paper's Section 3.2 states the opposite pair of
exponent inequalities (``lam1/lam2 > 1``, ``lam3/lam4 < 1``), Section 4.1 the pair
above, and the published numbers (3/5, 9/7) follow Section 4.1: that is what is
enforced (a term with exponent < 1 near the surface, > 1 far from it).

Exponent indices: ``p0..p8, q0..q8`` are the paper's (n = 10).  A design of
order n < 10 uses the last n-1 pairs (p_{10-n} .. p_8 for s_0 .. s_{n-2}), so that
the published exponents satisfy the constraint for every n.

Divergence guard: any |s_j| or |z~_k| above 1e100, a non-finite value, or
|H*| above 1e6 um raises ``ArithmeticError`` naming the quantity.
"""

from __future__ import annotations

import math

import numpy as np

from .. import declare as _d
from ._smc import BW_DEFAULTS, COMMON_SPECS, S_BOUND, SmcBase, compile_function, integer, lit, merge, num, odd
from .jets import TINY, jspow, signed_pow

__all__ = ["Gfntsmc", "PRESETS"]

PAPER_P = (129, 115, 103, 89, 77, 63, 51, 37, 25)
PAPER_Q = (13,) * 9

_COMMON = {
    "feedforward": True,
    "sensor_gain": 5.0,
    **BW_DEFAULTS,
    "u_max": 10.0,
}

#: tuned (preset 0): n = 2 on the 716 Hz mode, one-sample prediction; see docs/gfntsmc.md
TUNED = {
    "design_modes": 1,
    "design_delay": 0,
    "delay_steps": 1,
    "alpha": 0.2,
    "beta": 1.0 / (2.0 * math.pi * 2000.0),
    **{f"p{i}": v for i, v in enumerate(PAPER_P)},
    **{f"q{i}": v for i, v in enumerate(PAPER_Q)},
    "phi1": 2.0 * math.pi * 1500.0,
    "phi2": 0.005 * 2.0 * math.pi * 1500.0,
    "phi3": 0.05 * 2.0 * math.pi * 1500.0,
    "lam1": 3,
    "lam2": 5,
    "lam3": 9,
    "lam4": 7,
    "e_scale": 1.0,
    "kf_qv": 0.015,
    "kf_qw": 0.003,
    "kf_r": 0.03,
}

#: paper (preset 1): Section 4.1 numbers, n = 10 on the nominal 10th-order model
PAPER = {
    "design_modes": 4,
    "design_delay": 2,
    "delay_steps": 0,
    "alpha": 0.005,
    "beta": 1e-4,
    **{f"p{i}": v for i, v in enumerate(PAPER_P)},
    **{f"q{i}": v for i, v in enumerate(PAPER_Q)},
    "phi1": 20.0,
    "phi2": 20.0,
    "phi3": 20.0,
    "lam1": 3,
    "lam2": 5,
    "lam3": 9,
    "lam4": 7,
    "e_scale": 1.0,
    "kf_qv": 0.05,
    "kf_qw": 0.02,
    "kf_r": 1e-3,
}

PRESETS = {0: TUNED, 1: PAPER}

#: repetitive control (off by default; docs/fair.md "Repetitive control")
RC_DEFAULTS = {
    "rc_period": 0.0,
    "rc_gain": 0.7,
    "rc_lead": 3,
    "rc_order": 8,
    "rc_e_max": 5.0,
    "rc_ref_tol": 0.01,
}
#: how far rc_period / h may be from a whole number of samples (relative): importers' ulp jitter
RC_WHOLE_TOL = 1e-6
#: the watch: learning off once a period's sum of e^2 passes this times the first period's (the
#: margin keeps sensor noise, a few % of a period's sum, from switching a learning that helps off)
RC_WATCH = 1.25
#: longest learned period in samples (the native twin keeps its buffers in the instance)
RC_MAX = 8192
#: highest order of the learning filter, and the longest lead
RC_ORDER_MAX = 128
RC_LEAD_MAX = 64

#: (description, unit, kind) of every FMU parameter of GfntsmcController.fmu
PARAM_SPECS = {
    "ki_e": (
        "integral action on the tracking error: the law tracks y_ref + x_I, dx_I/dt = ki_e "
        "(y_ref - y) (0: off)",
        "1/s",
        "real",
    ),
    "ki2_e": ("second integrator: dx_2/dt = ki2_e (y_ref - y) added to dx_I/dt (0: off)", "1/s2", "real"),
    "rc_period": (
        "repetitive control: period of the scan it learns (0: off); the law tracks "
        "y_ref + c, c learned from the error one period earlier",
        "s",
        "real",
    ),
    "rc_gain": ("repetitive control: learning gain gamma (0 < gamma < 2)", "1", "real"),
    "rc_lead": ("repetitive control: phase lead m in samples (the loop delay from c to y)", None, "integer"),
    "rc_order": (
        "repetitive control: order K of the zero-phase binomial filter Q of the learned "
        "correction (2K + 1 taps, |Q| = cos(pi f h)^(2K); 0: none)",
        None,
        "integer",
    ),
    "rc_e_max": (
        "repetitive control: no learning from a step whose |error| exceeds this (nor from a "
        "step whose command reaches u_max)",
        "um",
        "real",
    ),
    "rc_ref_tol": (
        "repetitive control: the reference must repeat one rc_period later within this, "
        "else what was learned is dropped and learning waits for a whole period",
        "um",
        "real",
    ),
    "preset": (
        "0 = tuned (the parameters as given; their defaults are the tuned design), 1 = paper "
        "(Sec. 4.1 set, n = 10 on the nominal model; replaces every law/design/observer parameter)",
        None,
        "integer",
    ),
    "alpha": ("fast-terminal coefficient of the manifold (Eq. 8)", "1", "real"),
    **{
        f"p{i}": (
            f"numerator of the exponent p{i}/q{i} (paper index, n = 10; order n uses p(10-n)..p8)",
            None,
            "integer",
        )
        for i in range(9)
    },
    **{f"q{i}": (f"denominator of the exponent p{i}/q{i}", None, "integer") for i in range(9)},
    "phi2": ("reaching-law gain of [s]^(lam1/lam2)", "1/s", "real"),  # s is dimensionless, as phi1
    "phi3": ("reaching-law gain of [s]^(lam3/lam4)", "1/s", "real"),
    **{f"lam{i}": (f"reaching-law exponent integer lambda_{i} (odd)", None, "integer") for i in range(1, 5)},
    **COMMON_SPECS,
}
LAW_KEYS = tuple(TUNED)

# ---- the declared checks (nanopos.declare): this core and both FMU kinds apply them ----------
_pos = _d.positive
#: the check of each parameter (the FMUs: where it is set; the core: at construction)
PARAM_CHECKS = {
    "preset": _d.one_of(0, 1),
    "design_modes": _d.one_of(1, 2, 3, 4),
    "design_delay": _d.one_of(0, 1, 2),
    "delay_steps": _d.one_of(0, 1),
    **{
        k: _pos
        for k in (
            "alpha",
            "beta",
            "phi1",
            "phi2",
            "phi3",
            "e_scale",
            "kf_qv",
            "kf_qw",
            "kf_r",
            "sensor_gain",
            "d",
            "u_max",
        )
    },
    **{f"p{i}": _d.odd for i in range(9)},
    **{f"q{i}": _d.odd for i in range(9)},
    **{f"lam{i}": _d.odd for i in range(1, 5)},
    "ki_e": _d.nonneg,
    "ki2_e": _d.nonneg,
    # repetitive control; the period's length in samples (rc_lead + 2 rc_order + 2 to RC_MAX)
    # is checked at initialisation, where the step size is known
    "rc_period": _d.zero_or_in_range(1e-4, 10.0),
    "rc_gain": _d.bounded(0.0, 2.0, True, True),
    "rc_lead": _d.in_range(0, RC_LEAD_MAX),
    "rc_order": _d.in_range(0, RC_ORDER_MAX),
    "rc_e_max": _pos,
    "rc_ref_tol": _pos,
}
#: the reaching-law exponents together (paper Sec. 4.1)
LAM_CONSTRAINTS = [
    _d.Constraint("lam1 / lam2 < 1", "parameters lam1/lam2 = {lam1}/{lam2} must be < 1 (paper Sec. 4.1)"),
    _d.Constraint("lam3 / lam4 > 1", "parameters lam3/lam4 = {lam3}/{lam4} must be > 1 (paper Sec. 4.1)"),
]
#: the manifold exponents: for design order n = 2 design_modes + design_delay, s_{j-1}
#: (j = 1..n-1) has the exponent p_i/q_i, i = j - 1 + 10 - n, which must lie strictly
#: between n - j = 9 - i and n - j + 1 = 10 - i (used: i >= 10 - n)
_N = "2 * design_modes + design_delay"
EXPONENT_CONSTRAINTS = [
    _d.Constraint(
        f"{9 - i} < p{i} / q{i} and p{i} / q{i} < {10 - i}",
        f"parameters p{i}/q{i} = {{p{i}}}/{{q{i}}} = {{p{i} / q{i}:.6g}} (exponent of "
        f"s_{{{_N} - {10 - i}!d}}, n = {{{_N}!d}}) must lie strictly between n-j = {9 - i} and "
        f"n-j+1 = {10 - i}",
        when=f"{_N} >= {10 - i}",
    )
    for i in range(9)
]
#: every constraint of the parameters together, in the order the core applies them
CONSTRAINTS = LAM_CONSTRAINTS + EXPONENT_CONSTRAINTS
#: the presets: preset 1 replaces the law, design-model and observer parameters by PAPER
PRESET_TABLES = _d.Presets("preset", {1: PAPER})


def rc_taps(K: int) -> tuple:
    """The 2K + 1 weights binom(2K, i) / 4^K of the learning filter (exact integers, one division)."""
    return tuple(math.comb(2 * K, i) / 4.0**K for i in range(2 * K + 1))


class Gfntsmc(SmcBase):
    """GFNTSMC core (registry name ``GfntsmcController``).

    ``preset`` 0 ("tuned", default) uses the given law parameters (their
    defaults are the tuned design); ``preset`` 1 ("paper") replaces every law,
    design-model and observer parameter by the published set (Section 4.1);
    feedforward, Bouc-Wen model, sensor gain and clamp stay as given.

    ``params``: keyword parameters named as in ``PARAM_DEFAULTS`` (the FMU's
    parameters); those not given take their defaults.  A bad value raises a
    ValueError naming the parameter.
    """

    PARAM_DEFAULTS = {"preset": 0, **TUNED, **_COMMON, "ki_e": 0.0, "ki2_e": 0.0, **RC_DEFAULTS}

    @classmethod
    def from_params(cls, **kw) -> "Gfntsmc":
        """Build from flat FMU-style parameters ``kw`` (names of ``PARAM_DEFAULTS``)."""
        p = merge("Gfntsmc", cls.PARAM_DEFAULTS, kw)
        return cls(**p)

    def __init__(self, **params):
        p = merge("Gfntsmc", self.PARAM_DEFAULTS, params)
        preset = integer("preset", p["preset"])
        msg = PARAM_CHECKS["preset"](preset)
        if msg:
            raise ValueError(f"parameter preset = {p['preset']!r}: {msg}")
        p = PRESET_TABLES.apply(p)
        _d.check_values(PARAM_CHECKS, p)
        self.preset = preset
        self.params = p
        self.alpha = num("alpha", p["alpha"], 0.0)
        self.beta = num("beta", p["beta"], 0.0)
        self.phi = tuple(num(f"phi{i}", p[f"phi{i}"], 0.0) for i in (1, 2, 3))
        lam = [odd(f"lam{i}", p[f"lam{i}"]) for i in (1, 2, 3, 4)]
        _d.constraint_error(LAM_CONSTRAINTS, {f"lam{i}": v for i, v in enumerate(lam, start=1)})
        self.rho1, self.rho2 = lam[0] / lam[1], lam[2] / lam[3]
        self.T = self.beta
        self._linear = False
        # integral action on the tracking error (0: off, the law as published)
        self.ki_e = num("ki_e", p["ki_e"], 0.0, strict=False)
        self.ki2_e = num("ki2_e", p["ki2_e"], 0.0, strict=False)
        self._integral = self.ki_e > 0.0 or self.ki2_e > 0.0
        self.rc_period = num("rc_period", p["rc_period"], 0.0, strict=False)
        self.rc_gain = num("rc_gain", p["rc_gain"], 0.0)
        self.rc_lead = integer("rc_lead", p["rc_lead"])  # in range: PARAM_CHECKS
        self.rc_order = integer("rc_order", p["rc_order"])
        self.rc_e_max = num("rc_e_max", p["rc_e_max"], 0.0)
        self.rc_ref_tol = num("rc_ref_tol", p["rc_ref_tol"], 0.0)
        self.rc_taps = rc_taps(self.rc_order)
        self._rc = self.rc_period > 0.0
        self._rc_n = 0
        self._setup(p)
        self._set_exponents(p)
        self._alloc()
        self._law = self._law_kernel().__get__(self)  # the hot path; the class _law is the reference

    def _set_exponents(self, p: dict) -> None:
        n = self.n
        if not 2 <= n <= 10:
            raise ValueError(f"design order n = {n} must be 2..10")
        self.r = []
        self.r_int = []
        for j in range(1, n):
            i = j - 1 + 10 - n  # FMU index of the exponent of s_{j-1}
            pp, qq = odd(f"p{i}", p[f"p{i}"]), odd(f"q{i}", p[f"q{i}"])
            r = pp / qq
            _d.constraint_error(
                EXPONENT_CONSTRAINTS[i : i + 1],
                {
                    f"p{i}": pp,
                    f"q{i}": qq,
                    "design_modes": p["design_modes"],
                    "design_delay": p["design_delay"],
                },
            )
            self.r.append(r)
            self.r_int.append(pp if qq == 1 else 0)

    def _alloc(self) -> None:
        n = self.n
        self._S = [0.0] * (n + 1)
        self._P = [0.0] * (n + 1)
        self._Sn = [0.0] * (n + 1)

    _GENERATED = SmcBase._GENERATED + ("_inner",)
    _BUILT = SmcBase._BUILT + ("_inner",)  # with integral action: the kernel of that step size

    # ---- integral action on the tracking error (ki_e > 0) ------------------------------
    # The law tracks the shifted reference r = y_ref + x_I with dr/dt = dy_ref + ki_e e + x_2,
    # e = y_ref - y (measured, um), x_I(k+1) = x_I(k) + h (ki_e e(k) + x_2(k)),
    # x_2(k+1) = x_2(k) + h ki2_e e(k) (forward Euler; step k uses x_I(k), x_2(k)).  ki2_e
    # makes the loop follow ramps without a velocity lag (a DC-gain error of the plant is a
    # ramp disturbance on a triangle).  The shift also passes through the inverse Bouc-Wen
    # feedforward, so the integrators correct a DC-gain error where the drive is made.
    #
    # ---- repetitive control (rc_period > 0) ----------------------------------------------
    # A plug-in repetitive controller on the reference: the law (and the inverse Bouc-Wen
    # feedforward) track r = y_ref + x_I + c[k], with c a table of N = round(rc_period / h)
    # samples played once per period, and its slope dr/dt += (c[k+1] - c[k]) / h (c is a
    # piecewise-linear signal: the one-step prediction of r is then c[k+1] exactly).  After
    # step k's command, with e(k) the measured error and j = k - m (mod N) the phase whose
    # correction e(k) answers (m = rc_lead, the loop's delay in samples), K = rc_order:
    #     R[j] = c[j] + gamma e(k),   c[j-K] = sum_i w_i R[j-2K+i]   (i = 0..2K, mod N)
    # with w_i = binom(2K, i) / 4^K: c <- Q (c + gamma z^m e) once per period, Q the
    # zero-phase binomial low-pass, |Q| = cos(pi f h)^(2K) <= 1.  The learning converges where
    # |Q (1 - gamma z^m T)| < 1 (T: from r to y), and Q's leak bounds what it cannot learn
    # (noise, content above Q's band).  c and R start at 0; a change of step size that changes
    # N restarts them.  N must be a whole number of steps (a period between two samples has no
    # table: refused, naming the nearest frequencies that have one).
    #
    # What keeps the learning from making things worse (each the same in the native twin):
    # * the reference must be periodic with rc_period: y_ref is kept one period back (table
    #   Y) and a step whose y_ref differs from it by more than rc_ref_tol drops c and R and
    #   restarts (a staircase, a frequency change, an abrupt start: nothing learned from one
    #   period is replayed on another);
    # * learning starts one whole period plus m steps after a (re)start: the first period
    #   after an abrupt start is never learned;
    # * a step whose |e| exceeds rc_e_max, or whose command reaches the clamp u_max, adds no
    #   error to the table (R[j] = c[j]: the filter then only leaks c); a clamped or
    #   current-limited loop cannot wind the table up;
    # * a watch on the outcome: e^2 is summed over each whole period since the (re)start; the
    #   second period (learning has started, but no correction is read before the third) is
    #   the law's own, past the start; as soon as a later period's sum passes RC_WATCH = 1.25
    #   times it, the learning makes things worse (it does not converge on this loop:
    #   |Q (1 - gamma z^m T)| > 1 somewhere): c and R are dropped at that step and learning
    #   stays off until the tables restart (a new reference, a new step size, a reset).
    def reset(self) -> None:
        """Back to the state after construction: the loop at rest, no integral, nothing
        learned."""
        super().reset()
        self.x_i = 0.0
        self.x_2 = 0.0
        self._rc_reset()

    def _rc_samples(self, h: float) -> int:
        q = self.rc_period / h
        n = round(q)
        if abs(q - n) > RC_WHOLE_TOL * max(n, 1):
            a, b = max(math.floor(q), 1), max(math.ceil(q), 1)
            raise ValueError(
                f"parameter rc_period = {self.rc_period!r} s is {q:.4f} samples of h = {h!r} s: repetitive "
                f"control needs a whole number; nearest: {1.0 / (a * h):.6g} Hz ({a} samples) or "
                f"{1.0 / (b * h):.6g} Hz ({b} samples)"
            )
        lo = self.rc_lead + 2 * self.rc_order + 2
        if not lo <= n <= RC_MAX:
            raise ValueError(
                f"parameter rc_period = {self.rc_period!r} s is {n} samples of h = {h!r} s: "
                f"repetitive control needs rc_lead + 2 rc_order + 2 = {lo} to {RC_MAX} samples"
            )
        return n

    def _rc_reset(self) -> None:
        if not self._rc:
            return
        self._rc_n = self._rc_samples(self.h)
        self.rc_c = [0.0] * self._rc_n
        self.rc_r = [0.0] * self._rc_n
        self.rc_y = [0.0] * self._rc_n  # y_ref one period back
        self.rc_p = 0  # phase of the step being taken
        self._rc_watch_reset()

    def _rc_watch_reset(self) -> None:
        self.rc_k = 0  # steps since the (re)start, up to N + rc_lead (then learning)
        self.rc_q = 0  # steps into the watched period
        self.rc_np = 0  # whole periods watched since the (re)start, up to 2
        self.rc_acc = 0.0  # sum of e^2 over the watched period
        self.rc_base = 0.0  # sum of e^2 over the second period (the law's own)
        self.rc_off = False  # the learning made things worse: off until a restart

    def _rc_restart(self) -> None:
        """The reference did not repeat: drop what was learned, keep the phase."""
        n = self._rc_n
        self.rc_c = [0.0] * n
        self.rc_r = [0.0] * n
        self._rc_watch_reset()

    def _rc_watch(self, e: float) -> None:
        """After the learning update of a step: the period's mean square error against the first's."""
        N = self._rc_n
        self.rc_acc += e * e
        self.rc_q += 1
        if self.rc_np >= 2 and not self.rc_off and self.rc_acc > RC_WATCH * self.rc_base:
            # this period is already worse than the whole of the first: off at once
            self.rc_c = [0.0] * N
            self.rc_r = [0.0] * N
            self.rc_off = True
        if self.rc_q < N:
            return
        if self.rc_np == 1:
            self.rc_base = self.rc_acc  # the second period's sum of e^2 (the law's own, no correction yet)
        self.rc_np = min(self.rc_np + 1, 2)
        self.rc_q = 0
        self.rc_acc = 0.0

    def _build(self, h: float) -> None:
        super()._build(h)
        if self._integral or self._rc:
            self._inner = self.step  # the generated kernel of this h
            self.step = self._step_outer

    def _step_outer(self, y_ref: float, dy_ref: float, y_s: float, h: float) -> float:
        if h != self.h:
            if not (math.isfinite(h) and h > 0.0):
                raise ValueError(f"step size h = {h!r} s must be finite and > 0")
            h = self._use_step(h)  # the step-size rule of nanopos.control.stepsize, as without
            if self._rc and self._rc_samples(h) != self._rc_n:
                self._rc_reset()
        e = y_ref - self.sensor_gain * y_s
        dxi = self.ki_e * e + self.x_2
        r = y_ref + self.x_i
        dr = dy_ref + dxi
        drop = False
        if self._rc:
            p = self.rc_p
            # not periodic with rc_period: this step reads no correction, the tables restart
            drop = self.rc_k >= self._rc_n and abs(y_ref - self.rc_y[p]) > self.rc_ref_tol
            if not drop:
                c = self.rc_c
                c0 = c[p]
                r += c0
                dr += (c[p + 1 if p + 1 < self._rc_n else 0] - c0) / h
        u = self._inner(r, dr, y_s, h)
        self.x_i += h * dxi
        self.x_2 += h * self.ki2_e * e
        if self._rc:
            if drop:
                self._rc_restart()
            self.rc_y[self.rc_p] = y_ref
            self._rc_learn(e, not self.rc_off and abs(e) <= self.rc_e_max and abs(u) < self.u_max)
            self._rc_watch(e)
        return u

    def _rc_learn(self, e: float, learn: bool) -> None:
        N = self._rc_n
        m = self.rc_lead
        p = self.rc_p
        self.rc_p = p + 1 if p + 1 < N else 0
        if self.rc_k < N + m:
            self.rc_k += 1
            return
        c, R = self.rc_c, self.rc_r
        j = p - m if p >= m else p - m + N
        R[j] = c[j] + self.rc_gain * e if learn else c[j]
        K = self.rc_order
        i = j - 2 * K
        if i < 0:
            i += N
        acc = 0.0
        for w in self.rc_taps:
            acc += w * R[i]
            i = i + 1 if i + 1 < N else 0
        i = j - K
        c[i if i >= 0 else i + N] = acc

    def get_state(self) -> dict:
        """The internal state as a JSON-able value (what an FMU state stores)."""
        st = {**super().get_state(), "x_i": self.x_i, "x_2": self.x_2}
        if self._rc:
            st["rc"] = {
                "c": list(self.rc_c),
                "r": list(self.rc_r),
                "y": list(self.rc_y),
                "p": self.rc_p,
                "k": self.rc_k,
                "q": self.rc_q,
                "np": self.rc_np,
                "acc": self.rc_acc,
                "base": self.rc_base,
                "off": self.rc_off,
            }
        return st

    def step_state(self) -> tuple:
        """:meth:`SmcBase.step_state` and the integrators, then the learning table's
        state when repetitive control is on (what a step changes of :meth:`get_state`),
        one flat tuple of numbers."""
        st = SmcBase.step_state(self) + (self.x_i, self.x_2)
        if self._rc:
            return (
                *st,
                self._rc_n,
                *self.rc_c,
                *self.rc_r,
                *self.rc_y,
                self.rc_p,
                self.rc_k,
                self.rc_q,
                self.rc_np,
                self.rc_acc,
                self.rc_base,
                self.rc_off,
            )
        return st

    def set_step_state(self, st: tuple) -> None:
        """Restore ``st`` read by :meth:`step_state`."""
        i = self._step_state_len(st)
        SmcBase.set_step_state(self, st[:i])
        self.x_i, self.x_2 = st[i], st[i + 1]
        if self._rc:
            n = self._rc_n = st[i + 2]
            j = i + 3
            self.rc_c, self.rc_r, self.rc_y = (
                list(st[j : j + n]),
                list(st[j + n : j + 2 * n]),
                list(st[j + 2 * n : j + 3 * n]),
            )
            self.rc_p, self.rc_k, self.rc_q, self.rc_np, self.rc_acc, self.rc_base, self.rc_off = st[
                j + 3 * n :
            ]

    def set_state(self, st: dict) -> None:
        """Restore the internal state ``st`` read by :meth:`get_state`."""
        super().set_state(st)
        self.x_i = float(st.get("x_i", 0.0))
        self.x_2 = float(st.get("x_2", 0.0))
        if self._rc:
            rc = st["rc"]
            self._rc_n = len(rc["c"])
            self.rc_c = [float(v) for v in rc["c"]]
            self.rc_r = [float(v) for v in rc["r"]]
            self.rc_y = [float(v) for v in rc["y"]]
            self.rc_p, self.rc_k = int(rc["p"]), int(rc["k"])
            self.rc_q, self.rc_np = int(rc["q"]), int(rc["np"])
            self.rc_acc, self.rc_base, self.rc_off = float(rc["acc"]), float(rc["base"]), bool(rc["off"])

    def _state_vec(self) -> np.ndarray:
        v = super()._state_vec()
        if not self._integral:
            return v
        # x_2 only when it moves (ki2_e = 0 would add an uncontrollable pole at z = 1)
        return np.append(v, [self.x_i, self.x_2] if self.ki2_e > 0.0 else [self.x_i])

    def _set_state_vec(self, v) -> None:
        N = self.obs.N + self.filt.m
        super()._set_state_vec(v[:N])
        if self._integral:
            self.x_i = float(v[N])
            if self.ki2_e > 0.0:
                self.x_2 = float(v[N + 1])

    def _linear_copy(self) -> "Gfntsmc":
        # the loop without the learning table (its convergence: docs/fair.md)
        lin = Gfntsmc(**{**self.params, "preset": 0, "feedforward": False, "rc_period": 0.0})
        lin._linear = True
        return lin

    # ---- the law -----------------------------------------------------------------
    def _law(self, z: list, yd: float, dyd: float) -> float:
        """Scaled V~ = T^n V_c for phase variables z~ and reference y_d, dy_d/dt.

        Instances carry the generated ``_law_kernel`` under this name (same results);
        this class method is the reference ``_law_ref``."""
        return self._law_ref(z, yd, dyd)

    def _law_kernel(self):
        """Straight-line source of ``_law_ref`` for this n, exponents and gains (the hot path).

        The same operations in the same order as ``_law_ref`` and ``jets.jspow``
        (coefficients ``(r+1) j - k``, ``e_scale * k!`` and the gains as exact
        literals), for the regular case only: it hands over to ``_law_ref`` (which
        then takes the singular branch of ``jspow`` or raises the divergence guard
        with its message) when a jet's leading coefficient is 0, subnormal or not a number, an
        ``|s_j|`` exceeds the bound or a power overflows, and for the linear copy.
        """
        n, T, es, alpha = self.n, self.T, self.e_scale, self.alpha
        phi1, phi2, phi3 = self.phi
        zs = [f"z{k}" for k in range(n)]
        ln = [f"    {', '.join(zs)} = z", "    s = self.s"]
        f = 1.0
        S = []
        for k in range(n):
            if k > 1:
                f *= k
            num_ = "(z0 - yd)" if k == 0 else (f"(z1 - {lit(T)}*dyd)" if k == 1 else f"z{k}")
            div = es * f
            ln.append(f"    a{k} = {num_}" + ("" if div == 1.0 else f" / {lit(div)}"))  # x/1.0 == x
            S.append(f"a{k}")
        S.append("0.0")  # c_n = 0: e^(n) is solved for
        for j in range(1, n):
            L = n - j + 1
            r = self.r[j - 1]
            r1 = r + 1.0
            ln += [
                f"    c = {S[0]}",
                f"    if c >= {lit(TINY)}:",
                f"        p0 = c ** {lit(r)}",
                f"    elif c <= {lit(-TINY)}:",
                f"        p0 = -((-c) ** {lit(r)})",
                "    else:",
                "        return ref(z, yd, dyd)",
                "    inv = 1.0 / c",
            ]
            for k in range(1, L):
                acc = " + ".join(f"{lit(r1 * jj - k)}*{S[jj]}*p{k - jj}" for jj in range(1, k + 1))
                ln.append(f"    p{k} = ({acc}) * inv" + ("" if k == 1 else f" / {lit(k)}"))
            Sn = []
            for k in range(L):
                nxt = S[k + 1] if k == 0 else f"{lit(k + 1)}*{S[k + 1]}"
                ln.append(f"    b{k} = {S[k]} + {lit(alpha)}*p{k} + {nxt}")
                Sn.append(f"b{k}")
            ln += [
                f"    if not abs(b0) <= {lit(S_BOUND)}:",
                "        return ref(z, yd, dyd)",
                f"    s[{j - 1}] = b0",
            ]
            # the next level reads this one: rename b -> a
            ln += [f"    {', '.join(f'a{k}' for k in range(L))}{',' if L == 1 else ''} = {', '.join(Sn)}"]
            S = [f"a{k}" for k in range(L)]
        ln += [
            "    sl = a0",
            "    if sl > 0.0:",
            f"        q1 = sl ** {lit(self.rho1)}",
            f"        q2 = sl ** {lit(self.rho2)}",
            "    elif sl < 0.0:",
            f"        q1 = -((-sl) ** {lit(self.rho1)})",
            f"        q2 = -((-sl) ** {lit(self.rho2)})",
            "    else:",
            "        q1 = q2 = 0.0",
            f"    target = {lit(-T)} * ({lit(phi1)}*sl + {lit(phi2)}*q1 + {lit(phi3)}*q2)",
            "    V = target - a1" if es == 1.0 else f"    V = {lit(es)}*(target - a1)",
        ]
        for k, ak in enumerate(self._a):
            ln.append(f"    V += {lit(ak)}*z{k}")
        ln += [f"    self.ds_last = target / {lit(T)}", "    return V"]
        # an overflowing power raises here: the reference path raises the guard that names it
        # (and a guard raised by the reference path itself is raised again, identically)
        src = [
            "def law(self, z, yd, dyd):",
            "    ref = self._law_ref",
            "    if self._linear:",
            "        return ref(z, yd, dyd)",
            "    try:",
        ]
        src += ["    " + x for x in ln]
        src += ["    except ArithmeticError:", "        return ref(z, yd, dyd)", ""]
        return compile_function("\n".join(src), "law")

    def _law_ref(self, z: list, yd: float, dyd: float) -> float:
        """The law on the jets of :mod:`jets` (reference for ``_law_kernel``, and its
        singular and failing cases)."""
        n = self.n
        T = self.T
        es = self.e_scale
        S = self._S
        P = self._P
        Sn = self._Sn
        # jet of s_0 = e in scaled time: c_k = e~_k / k!  (c_n = 0: e^(n) is solved for)
        f = 1.0
        for k in range(n):
            if k > 1:
                f *= k
            ek = z[k] - (yd if k == 0 else (T * dyd if k == 1 else 0.0))
            S[k] = ek / (es * f)
        S[n] = 0.0
        alpha = 0.0 if self._linear else self.alpha
        s = self.s
        for j in range(1, n):
            L = n - j + 1
            if alpha != 0.0:
                try:
                    jspow(S, self.r[j - 1], P, L, self.r_int[j - 1])
                except OverflowError:
                    raise ArithmeticError(
                        f"divergence guard: [s_{j - 1}]^r overflows (s_{j - 1} = {S[0]!r})"
                    ) from None
                for k in range(L):
                    Sn[k] = S[k] + alpha * P[k] + (k + 1) * S[k + 1]
            else:
                for k in range(L):
                    Sn[k] = S[k] + (k + 1) * S[k + 1]
            v = Sn[0]
            if not abs(v) <= S_BOUND:
                raise ArithmeticError(f"divergence guard: s_{j} = {v!r} (bound {S_BOUND:g})")
            s[j - 1] = v
            S, Sn = Sn, S
        sl = S[0]
        R = S[1]  # ds_{n-1}/dtau with e^(n) = 0
        phi1, phi2, phi3 = self.phi
        if self._linear:
            reach = phi1 * sl
        else:
            reach = phi1 * sl + phi2 * signed_pow(sl, self.rho1) + phi3 * signed_pow(sl, self.rho2)
        target = -T * reach  # ds_{n-1}/dtau demanded by Eq. 15
        self.ds_last = target / T
        en = target - R  # coefficient of e~_n in ds_{n-1}/dtau is exactly 1 (T = beta)
        V = es * en
        a = self._a
        for k in range(n):
            V += a[k] * z[k]
        return V
