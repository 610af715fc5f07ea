"""The piezo nanopositioner axis: clamp -> Bouc-Wen -> G(s) -> sensor.

Signal chain (Hammerstein form, ``docs/plant-model.md``)::

    u [V] --clamp +/-u_max--> Bouc-Wen --H [um]--> G(s) --> y [um] (+ disturbance)
          --> y_s = y / sensor_gain [V] (+ seeded white noise, std noise_std [V])

Stepping semantics (sampled data): ``step(u, disturbance, h)`` holds ``u`` and
``disturbance`` over ``[t, t+h]``.  The Bouc-Wen state jumps once, exactly, at
``t`` (the held input moves once; the model is rate independent), so ``H`` is
constant over the step and the linear part advances by its exact ZOH
discretisation.  After the step the outputs are the values at ``t+h``:
``y = C x + disturbance`` and ``y_s = y / sensor_gain + noise``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .. import declare as _d
from . import bench as _bench
from .hysteresis import BoucWen, BoucWenParams
from .linear import REFERENCE_DELAY, REFERENCE_MODES, LinearAxis, Mode, linear_axis
from .params import BW_DEFAULTS, merge_params

__all__ = ["PlantParams", "PiezoAxisPlant", "PARAM_CHECKS", "CONSTRAINTS", "H_BOUND"]

SENSOR_GAIN = 5.0  # um/V (the paper's "5 mm/V" can only mean 5 um/V)
U_MAX = 10.0  # V, amplifier input range (200 V stack, amplifier gain 20)


_b = _d.bounded
_BITS = _d.in_range(0, 32)  # 0 = off, else the converter's resolution in bits
#: the largest bound of |h|, a1/(a2 + a3), that the Bouc-Wen constraint accepts [um]
H_BOUND = 1e6
#: the check of each parameter under its flat name (nanopos.declare; PiezoAxis.fmu declares
#: these, both FMU kinds apply them where a value is set and this core at construction, in the
#: same words).  Finite ranges, chosen so that no valid parameter set overflows the model.
PARAM_CHECKS = {
    "eps": _b(-1.0, 1e3, lo_open=True),
    "noise_std": _b(0.0, 1e3),
    "noise_seed": _d.at_least(0),
    "tau": _d.zero_or_in_range(1e-9, 1e-2),
    **{f"f{i}": _b(0.0, 1e7, lo_open=True) for i in range(1, len(REFERENCE_MODES) + 1)},
    **{f"zeta{i}": _b(0.0, 1e2, lo_open=True) for i in range(1, len(REFERENCE_MODES) + 1)},
    **{f"g{i}": _b(-1e3, 1e3) for i in range(1, len(REFERENCE_MODES) + 1)},
    "d": _b(0.0, 1e3, lo_open=True),
    "a1": _b(0.0, 1e3),
    "a2": _b(-1e3, 1e3),
    "a3": _b(-1e3, 1e3),
    "sensor_gain": _b(1e-6, 1e6),
    "u_max": _b(0.0, 1e4, lo_open=True),
    # the bench effects (physics/bench.py B1-B7); every default is "off"
    "dac_bits": _BITS,
    "adc_bits": _BITS,
    "adc_range": _d.positive,
    "amp_gain": _d.positive,
    **{
        k: _d.nonneg
        for k in ("amp_bw", "amp_slew", "amp_i_max", "c_stack", "creep_gain", "creep_tau", "sensor_bw")
    },
    "gain_error": _d.greater(-1.0),
    "noise_density": _d.nonneg,
}
#: the parameters of kind integer (the others are reals, ``hysteresis`` a boolean)
INTEGER_PARAMS = ("noise_seed", "dac_bits", "adc_bits")

#: The Bouc-Wen coefficients together.  Per unit of input travel v, dh/dv = s*a1 - k*h
#: with k = a2 + a3 while the input drives h away from 0 and k = a2 - a3 while it drives h
#: toward 0 (s = the sign of the move).  With a2 + a3 > 0 (the model's own check, in its own
#: words: without it these do not apply) and a3 <= a2 both regions contract or hold |h|:
#: |h| <= a1/(a2 + a3) whatever the input, and that bound must be <= H_BOUND.  With a3 > a2,
#: |h| grows like exp((a3 - a2) v) on the way back to 0 and overflows.  This core applies
#: them at construction, both FMU kinds at fmi2ExitInitializationMode (the native twin:
#: generated model_constraints).
CONSTRAINTS = [
    _d.Constraint(
        "a3 <= a2",
        "parameter a3 = {a3} must be <= a2 = {a2} (Bouc-Wen: else |h| grows "
        "exponentially on every move back toward 0 and overflows)",
        when="a2 + a3 > 0",
    ),
    _d.Constraint(
        f"a1 <= {H_BOUND!r} * (a2 + a3)",
        "parameter a1 = {a1}: a1/(a2 + a3) = {a1 / (a2 + a3)} um (the bound of |h|) must be "
        f"<= {H_BOUND!r} um",
        when="a2 + a3 > 0",
    ),
]


def check_flat(p: dict) -> None:
    """Raise ValueError, in the declared words, for the first parameter of the flat set ``p``
    (names of :attr:`PiezoAxisPlant.PARAM_DEFAULTS`) that :data:`PARAM_CHECKS`, its kind or
    :data:`CONSTRAINTS` refuse."""
    _d.check_values(PARAM_CHECKS, p)
    for k in INTEGER_PARAMS:
        if k in p:
            _d.integer_value(k, p[k])
    _d.constraint_error(CONSTRAINTS, p)


@dataclass(frozen=True)
class PlantParams:
    """Parameters of the true axis (defaults: the reference plant, docs/plant-model.md).

    ``modes``: the modal table of ``G(s)`` (:class:`~nanopos.physics.linear.Mode`);
    ``tau`` [s]: the delay of the 2/2 Pade factor (0: none); ``eps``: every a_k times
    (1 + eps), paper Section 4.3; ``bouc_wen``: the hysteresis
    (:class:`~nanopos.physics.hysteresis.BoucWenParams`), off when ``hysteresis`` is
    False (then H = d*u); ``sensor_gain`` [um/V]; ``u_max`` [V]: the amplifier input
    clamp; ``noise_std`` [V] and ``noise_seed``: the white sensor noise on y_s;
    ``bench``: the bench effects (:data:`nanopos.physics.bench.BENCH_DEFAULTS`, every
    default 0 = off).  A bad value raises a ValueError naming it.
    """

    modes: tuple[Mode, ...] = REFERENCE_MODES
    tau: float = REFERENCE_DELAY  # s
    eps: float = 0.0  # every a_k times (1 + eps), paper Section 4.3
    bouc_wen: BoucWenParams = field(default_factory=BoucWenParams)
    hysteresis: bool = True  # False: H = d*u (no loop)
    sensor_gain: float = SENSOR_GAIN  # um/V
    u_max: float = U_MAX  # V
    noise_std: float = 0.0  # V, white sensor noise on y_s
    noise_seed: int = 0
    #: bench effects (``physics/bench.py``; every default 0 = off, today's plant)
    bench: dict = field(default_factory=lambda: dict(_bench.BENCH_DEFAULTS))

    def __post_init__(self):
        b = {**_bench.BENCH_DEFAULTS, **self.bench}
        unknown = set(b) - set(_bench.BENCH_DEFAULTS)
        if unknown:
            raise ValueError(f"unknown bench parameter(s) {sorted(unknown)}")
        check_flat({**self.flat(), **b})
        object.__setattr__(self, "bench", b)

    def flat(self) -> dict:
        """The parameters under their flat FMU names (without the bench effects)."""
        bw = self.bouc_wen
        out = {
            "eps": self.eps,
            "noise_std": self.noise_std,
            "noise_seed": self.noise_seed,
            "tau": self.tau,
            "d": bw.d,
            "a1": bw.a1,
            "a2": bw.a2,
            "a3": bw.a3,
            "sensor_gain": self.sensor_gain,
            "u_max": self.u_max,
        }
        for i, m in enumerate(self.modes, start=1):
            out.update({f"f{i}": m.f_hz, f"zeta{i}": m.zeta, f"g{i}": m.gain})
        return out

    def with_first_mode(self, df_rel: float = 0.0, dzeta_rel: float = 0.0) -> "PlantParams":
        """Copy with the first mode's frequency and damping scaled by ``1 + df_rel`` and
        ``1 + dzeta_rel``."""
        m0 = self.modes[0]
        m0 = Mode(m0.f_hz * (1.0 + df_rel), m0.zeta * (1.0 + dzeta_rel), m0.gain)
        return replace(self, modes=(m0,) + tuple(self.modes[1:]))


class PiezoAxisPlant:
    """Exact sampled-data simulator of one axis (no FMI) with the parameters ``params``
    (:class:`PlantParams`; default: the reference plant).  See the module docstring
    for the signal chain and the stepping semantics."""

    #: FMU parameter names and defaults (PiezoAxis.fmu declares exactly these)
    PARAM_DEFAULTS = {
        "eps": 0.0,
        "hysteresis": True,
        "noise_std": 0.0,
        "noise_seed": 0,
        "tau": REFERENCE_DELAY,
        **{f"f{i}": m.f_hz for i, m in enumerate(REFERENCE_MODES, 1)},
        **{f"zeta{i}": m.zeta for i, m in enumerate(REFERENCE_MODES, 1)},
        **{f"g{i}": m.gain for i, m in enumerate(REFERENCE_MODES, 1)},
        **BW_DEFAULTS,
        "sensor_gain": SENSOR_GAIN,
        "u_max": U_MAX,
        **_bench.BENCH_DEFAULTS,
    }

    @classmethod
    def from_params(cls, **kw) -> "PiezoAxisPlant":
        """Build from flat FMU-style parameters ``kw`` (names of ``PARAM_DEFAULTS``)."""
        p = merge_params("plant", cls.PARAM_DEFAULTS, kw)
        check_flat(p)  # before the modes and the Bouc-Wen model are built: the declared words
        n = len(REFERENCE_MODES)
        modes = tuple(Mode(p[f"f{i}"], p[f"zeta{i}"], p[f"g{i}"]) for i in range(1, n + 1))
        return cls(
            PlantParams(
                modes=modes,
                tau=p["tau"],
                eps=p["eps"],
                bouc_wen=BoucWenParams(p["d"], p["a1"], p["a2"], p["a3"]),
                hysteresis=bool(p["hysteresis"]),
                sensor_gain=p["sensor_gain"],
                u_max=p["u_max"],
                noise_std=p["noise_std"],
                noise_seed=int(p["noise_seed"]),
                bench={k: p[k] for k in _bench.BENCH_DEFAULTS},
            )
        )

    def __init__(self, params: PlantParams | None = None):
        self.params = params or PlantParams()
        p = self.params
        self.linear: LinearAxis = linear_axis(p.modes, p.tau, p.eps)
        self.bw = BoucWen(p.bouc_wen)
        b = p.bench
        self.dac_q = 2.0 * p.u_max / 2.0 ** int(b["dac_bits"]) if b["dac_bits"] else 0.0
        self.adc_q = 2.0 * b["adc_range"] / 2.0 ** int(b["adc_bits"]) if b["adc_bits"] else 0.0
        self.amp_w = 2.0 * math.pi * b["amp_bw"]
        self.amp_r = _bench.rate_limit(b["amp_slew"], b["amp_i_max"], b["c_stack"], b["amp_gain"])
        self.amp_on = self.amp_w > 0.0 or math.isfinite(self.amp_r)
        self.i_scale = b["c_stack"] * b["amp_gain"]  # A per (V/s) of input-referred rate
        self.creep_on = b["creep_gain"] > 0.0 and b["creep_tau"] > 0.0
        self.gain = 1.0 + b["gain_error"]
        self.bench_on = any(
            b[k] != v for k, v in _bench.BENCH_DEFAULTS.items() if k not in ("adc_range", "amp_gain")
        )
        self._h_cache = None
        # the noise generator moves in a step only with noise (B6: noise_std or noise_density)
        self._rng_moves = p.noise_std > 0.0 or b["noise_density"] > 0.0
        self.reset()

    def reset(self) -> None:
        """Back to rest: zero states and outputs, the noise generator reseeded (``y_s`` at
        rest carries its first noise draw)."""
        self.z = [0j] * len(self.linear.modal_step(5e-5)[0])  # complex modal states
        self.bw.reset()
        self.rng = np.random.default_rng(int(self.params.noise_seed))
        # the generator only moves with noise: its state read once (the read costs ~2 us)
        self._rng_still = self.rng.bit_generator.state
        self.u_applied = 0.0
        self.H = 0.0
        self.disturbance = 0.0
        self.saturated = 0
        self.y = 0.0
        self.v_amp = 0.0  # amplifier output, input referred [V]
        self.i_amp = 0.0  # mean stack current over the last step [A]
        self.limited = 0  # steps in which the amplifier's rate limit acted
        self.creep = 0.0  # creep state c [um]
        self.y_f = 0.0  # sensor-filtered position [um]
        self.y_s = self._sense(0.0)

    def _sense(self, y: float) -> float:
        p = self.params
        ys = y / p.sensor_gain
        if p.noise_std > 0.0:
            ys += p.noise_std * self.rng.standard_normal()
        return ys

    def step(self, u: float, disturbance: float, h: float) -> float:
        """Advance over [t, t+h] with u [V] and disturbance [um] held; returns y_s [V].

        The linear part advances in its complex diagonal modal form
        (:meth:`LinearAxis.modal_step`): exact for the held input and any h.
        """
        if not math.isfinite(u):
            raise ValueError(f"input u = {u!r} V is not finite")
        if not math.isfinite(disturbance):
            raise ValueError(f"input disturbance = {disturbance!r} um is not finite")
        lam, gam, c = self.linear.modal_step(h)
        p = self.params
        if self.bench_on:
            return self._step_bench(u, disturbance, h, lam, gam, c)
        u = self._clamp(u)
        self.H = self.bw.apply(u) if p.hysteresis else p.bouc_wen.d * u
        self._modal(self.H, disturbance, lam, gam, c)
        self.y_s = self._sense(self.y)
        return self.y_s

    def _clamp(self, u: float) -> float:
        """The +/-u_max clamp of the applied input, counted (plain and bench step)."""
        u_max = self.params.u_max
        if u > u_max:
            u = u_max
            self.saturated += 1
        elif u < -u_max:
            u = -u_max
            self.saturated += 1
        self.u_applied = u
        return u

    def _modal(self, drive: float, disturbance: float, lam, gam, c) -> float:
        """The exact ZOH step of the modal states for the held ``drive``; sets y."""
        z = self.z
        y = disturbance
        for i in range(len(z)):
            zi = lam[i] * z[i] + gam[i] * drive
            z[i] = zi
            y += (c[i] * zi).real
        self.disturbance = disturbance
        self.y = y
        return y

    def _bench_consts(self, h):
        if self._h_cache != h:
            b = self.params.bench
            a_c = math.exp(-h / b["creep_tau"]) if self.creep_on else 0.0
            a_s = math.exp(-2.0 * math.pi * b["sensor_bw"] * h) if b["sensor_bw"] > 0.0 else 0.0
            sig = _bench.noise_sigma(
                self.params.noise_std, b["noise_density"], b["sensor_bw"], self.params.sensor_gain, h
            )
            self._h_cache, self._consts = h, (a_c, a_s, sig)
        return self._consts

    def _step_bench(self, u, disturbance, h, lam, gam, c):
        """One step with the bench effects B1-B7 of :mod:`nanopos.physics.bench`."""
        p, b = self.params, self.params.bench
        a_c, a_s, sig = self._bench_consts(h)
        if self.dac_q > 0.0:  # B1
            u = _bench.quantise(u, self.dac_q)
        u = self._clamp(u)
        v0 = self.v_amp
        if self.amp_on:  # B2
            v1, m, lim = _bench.amplifier_step(v0, u, h, self.amp_w, self.amp_r)
            self.limited += lim
        else:
            v1 = m = u
        self.v_amp = v1
        self.i_amp = self.i_scale * (v1 - v0) / h
        self.H = self.bw.apply(m) if p.hysteresis else p.bouc_wen.d * m
        drive = self.H
        if self.creep_on:  # B3
            self.creep = a_c * self.creep + (1.0 - a_c) * self.H
            drive = drive + b["creep_gain"] * self.creep
        drive = self.gain * drive  # B4
        y = self._modal(drive, disturbance, lam, gam, c)
        if b["sensor_bw"] > 0.0:  # B5
            self.y_f = a_s * self.y_f + (1.0 - a_s) * y
        else:
            self.y_f = y
        ys = self.y_f / p.sensor_gain
        if sig > 0.0:  # B6
            ys += sig * self.rng.standard_normal()
        if self.adc_q > 0.0:  # B7
            r = b["adc_range"]
            ys = _bench.quantise(min(max(ys, -r), r), self.adc_q)
        self.y_s = ys
        return ys

    # ---- state for FMU get/set state --------------------------------------
    def get_state(self) -> dict:
        """The internal state as a JSON-able dict (what an FMU state stores)."""
        return {
            "z": [[zi.real, zi.imag] for zi in self.z],
            "bw": list(self.bw.get_state()),
            "rng": self.rng.bit_generator.state if self._rng_moves else self._rng_still,
            "u_applied": self.u_applied,
            "H": self.H,
            "disturbance": self.disturbance,
            "saturated": self.saturated,
            "y": self.y,
            "y_s": self.y_s,
            "bench": [self.v_amp, self.i_amp, self.limited, self.creep, self.y_f],
        }

    def step_state(self) -> tuple:
        """What a step changes of :meth:`get_state`, as one flat tuple read after every
        step of the FMU (the state a refused step restores, :meth:`set_step_state`): the
        Bouc-Wen state, the outputs and counters, the bench states, the complex modal
        states (last among the numbers: their sum is the slow part of the finiteness
        check), and the noise generator's state when it moves."""
        bw = self.bw
        st = (
            bw.u,
            bw.h,
            self.u_applied,
            self.H,
            self.disturbance,
            self.saturated,
            self.y,
            self.y_s,
            self.v_amp,
            self.i_amp,
            self.limited,
            self.creep,
            self.y_f,
            *self.z,
        )
        if self._rng_moves:
            return (*st, self.rng.bit_generator.state)
        return st

    def set_step_state(self, st: tuple) -> None:
        """Restore ``st`` read by :meth:`step_state`."""
        bw = self.bw
        (
            bw.u,
            bw.h,
            self.u_applied,
            self.H,
            self.disturbance,
            self.saturated,
            self.y,
            self.y_s,
            self.v_amp,
            self.i_amp,
            self.limited,
            self.creep,
            self.y_f,
        ) = st[:13]
        n = 13 + len(self.z)
        self.z = list(st[13:n])
        if self._rng_moves:
            self.rng.bit_generator.state = st[n]

    def set_state(self, st: dict) -> None:
        """Restore the internal state ``st`` read by :meth:`get_state`."""
        self.z = [complex(re, im) for re, im in st["z"]]
        self.bw.set_state(st["bw"])
        self.rng.bit_generator.state = st["rng"]
        self._rng_still = self.rng.bit_generator.state
        self.u_applied = st["u_applied"]
        self.H = st["H"]
        self.disturbance = st["disturbance"]
        self.saturated = int(st["saturated"])
        self.y = st["y"]
        self.y_s = st["y_s"]
        if "bench" in st:
            v, i, lim, cr, yf = st["bench"]
            self.v_amp, self.i_amp, self.limited, self.creep, self.y_f = v, i, int(lim), cr, yf
