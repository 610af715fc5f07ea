"""Linear dynamics of one nanopositioner axis: modes + Pade delay, 10th order.

The reference plant (``docs/plant-model.md``, *inferred*; the paper
publishes no coefficients) is

    G(s) = P(s) * sum_i g_i * w_i^2 / (s^2 + 2*z_i*w_i*s + w_i^2)

with ``P(s)`` the 2/2 Pade approximant of ``exp(-s*tau)``, tau = 50 us, and four
modes (716 / 2200 / 4500 / 8000 Hz).  Unit DC gain, 8 modal + 2 delay states.

Numerics
--------
The monic 10th-order denominator ``s^10 + a_9 s^9 + ... + a_0`` (paper Eq. 1)
has coefficients spanning about 1e43 in SI time.  Every polynomial here is
therefore built in **scaled time** ``tau_s = t / T`` with ``T = TIME_SCALE``
(100 us), i.e. in the variable ``sigma = s*T``, where the coefficients span a
few decades only.  ``a_k(SI) = alpha_k * T**(k - 10)``, so the paper's
robustness test (every a_k times 1 + eps) is the same scaling of every
``alpha_k``.  The state-space realisation used for simulation is the **real
modal form** obtained from the poles and residues of that scaled-time
transfer function (one 2x2 block per complex pole pair), converted to SI time;
its entries are of the order of the pole magnitudes (<= 1e5 1/s), and it is
discretised exactly for a zero-order-held input by a matrix exponential.
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.linalg

__all__ = [
    "Mode",
    "REFERENCE_MODES",
    "REFERENCE_DELAY",
    "TIME_SCALE",
    "LinearAxis",
    "pade22",
]

TIME_SCALE = 1e-4  # s: the unit of scaled time used for every polynomial


@dataclass(frozen=True)
class Mode:
    """One second-order mode ``gain * w^2 / (s^2 + 2 zeta w s + w^2)``, w = 2*pi*f_hz.

    ``f_hz`` [Hz] > 0, ``zeta`` > 0 (a stable mode), ``gain`` its share of the DC gain.
    """

    f_hz: float
    zeta: float
    gain: float

    def __post_init__(self):
        for name in ("f_hz", "zeta", "gain"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ValueError(f"mode {name} = {v!r} is not finite")
        if self.f_hz <= 0.0:
            raise ValueError(f"mode f_hz = {self.f_hz!r} must be > 0")
        if self.zeta <= 0.0:
            raise ValueError(f"mode zeta = {self.zeta!r} must be > 0 (a stable mode)")

    @property
    def w(self) -> float:
        """Angular frequency [rad/s]."""
        return 2.0 * math.pi * self.f_hz


REFERENCE_MODES: tuple[Mode, ...] = (
    Mode(716.0, 0.02, 0.99203),
    Mode(2200.0, 0.03, 0.00500),
    Mode(4500.0, 0.04, 0.00203),
    Mode(8000.0, 0.05, 0.00094),
)
REFERENCE_DELAY = 50e-6  # s


def pade22(s, tau: float):
    """2/2 Pade approximant of exp(-s*tau), evaluated at complex ``s``."""
    x = s * tau
    return (1.0 - x / 2.0 + x * x / 12.0) / (1.0 + x / 2.0 + x * x / 12.0)


class LinearAxis:
    """The linear part ``G(s)`` from ``H`` [um] to ``y`` [um].

    Parameters
    ----------
    modes : sequence of Mode
        Modal table (frequency [Hz], damping ratio, DC-gain share).
    tau : float
        Delay [s] approximated by a 2/2 Pade factor; 0 drops the factor.
    eps : float
        Robustness perturbation of the paper (Section 4.3): every denominator
        coefficient ``a_0 .. a_{n-1}`` of the monic ODE (Eq. 1) is multiplied
        by ``1 + eps``; the numerator ``b_k`` is unchanged.  Must keep the
        plant stable.
    """

    def __init__(self, modes=REFERENCE_MODES, tau: float = REFERENCE_DELAY, eps: float = 0.0):
        self.modes = tuple(modes)
        if not self.modes:
            raise ValueError("modes: at least one mode is needed")
        if not (math.isfinite(tau) and tau >= 0.0):
            raise ValueError(f"tau = {tau!r} s must be finite and >= 0")
        if not (math.isfinite(eps) and eps > -1.0):
            raise ValueError(f"eps = {eps!r} must be finite and > -1")
        self.tau = float(tau)
        self.eps = float(eps)
        T = TIME_SCALE
        num = np.zeros(1)
        den = np.ones(1)
        for m in self.modes:  # sum of modes over a common denominator
            wt = m.w * T
            dm = np.array([1.0, 2.0 * m.zeta * wt, wt * wt])
            num = np.polyadd(np.polymul(num, dm), np.polymul([m.gain * wt * wt], den))
            den = np.polymul(den, dm)
        if self.tau > 0.0:
            tt = self.tau / T
            num = np.polymul(num, [1.0, -6.0 / tt, 12.0 / tt**2])
            den = np.polymul(den, [1.0, 6.0 / tt, 12.0 / tt**2])
        num = np.trim_zeros(num, "f")
        self.order = len(den) - 1
        den = den.copy()
        den[1:] *= 1.0 + self.eps
        # scaled-time coefficients, highest power first (numpy convention)
        self.num_scaled = num
        self.den_scaled = den
        sig = np.roots(den)
        self.poles = sig / T  # 1/s
        if np.any(self.poles.real >= 0.0):
            raise ValueError(
                f"eps = {eps!r} makes the plant unstable: poles with Re >= 0: "
                f"{self.poles[self.poles.real >= 0.0]}"
            )
        self._A, self._B, self._C = self._modal_realisation(sig)
        self._disc_cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._modal_cache: dict[float, tuple] = {}

    # ---- polynomial form (paper Eq. 1) -----------------------------------
    @property
    def a(self) -> np.ndarray:
        """SI coefficients a_0..a_{n-1} of ``y^(n) + sum a_k y^(k)`` (ascending)."""
        n = self.order
        alpha = self.den_scaled[::-1][:n]
        return alpha * TIME_SCALE ** (np.arange(n) - n)

    @property
    def b(self) -> np.ndarray:
        """SI coefficients b_0..b_m of ``sum b_k H^(k)`` (ascending)."""
        n = self.order
        beta = self.num_scaled[::-1]
        return beta * TIME_SCALE ** (np.arange(len(beta)) - n)

    def a_scaled(self, T: float = TIME_SCALE) -> np.ndarray:
        """a_k in the time unit T [s]: ``a_k * T**(n-k)`` (ascending)."""
        n = self.order
        return self.a * T ** (n - np.arange(n))

    def b_scaled(self, T: float = TIME_SCALE) -> np.ndarray:
        """b_k in the time unit T [s]: ``b_k * T**(n-k)`` (ascending)."""
        n = self.order
        return self.b * T ** (n - np.arange(len(self.b)))

    # ---- state space -------------------------------------------------------
    def _modal_realisation(self, sig: np.ndarray):
        T = TIME_SCALE
        dpoly = np.polyder(self.den_scaled)
        # simple poles: residue N(p)/D'(p); distinct poles are required
        if len(sig) > 1:
            gaps = np.abs(sig[:, None] - sig[None, :]) + np.eye(len(sig)) * 1e300
            if gaps.min() < 1e-9 * np.abs(sig).max():
                raise ValueError("repeated poles: give distinct modes")
        blocks_A, blocks_B, blocks_C = [], [], []
        diag = []  # (pole [1/s], output weight) of one complex mode per block
        done = np.zeros(len(sig), bool)
        order = np.argsort(np.abs(sig))
        for i in order:
            if done[i]:
                continue
            p = sig[i]
            r = np.polyval(self.num_scaled, p) / np.polyval(dpoly, p)
            if abs(p.imag) <= 1e-12 * abs(p):
                blocks_A.append(np.array([[p.real]]))
                blocks_B.append(np.array([1.0]))
                blocks_C.append(np.array([r.real]))
                diag.append((complex(p.real / T, 0.0), complex(r.real, 0.0)))
                done[i] = True
            else:
                # the partner is the root nearest this root's conjugate (searched before the
                # pair is put upper-half first: otherwise a close pole of another mode is taken)
                j = np.argmin(
                    np.abs(sig - sig[i].conjugate()) + done * 1e300 + (np.arange(len(sig)) == i) * 1e300
                )
                if p.imag < 0:
                    p, r = p.conjugate(), r.conjugate()
                done[i] = done[j] = True
                a_, b_ = p.real, p.imag
                blocks_A.append(np.array([[a_, -b_], [b_, a_]]))
                blocks_B.append(np.array([1.0, 0.0]))
                blocks_C.append(np.array([2.0 * r.real, -2.0 * r.imag]))
                diag.append((complex(p) / T, 2.0 * complex(r)))
        A = scipy.linalg.block_diag(*blocks_A) / T
        B = np.concatenate(blocks_B) / T
        C = np.concatenate(blocks_C)
        self._diag = diag
        return A, B, C

    def ss(self):
        """Real modal realisation in SI time: ``x' = A x + B H``, ``y = C x``."""
        return self._A.copy(), self._B.copy(), self._C.copy(), 0.0

    def modal_step(self, h: float) -> tuple[tuple[complex, ...], tuple[complex, ...], tuple[complex, ...]]:
        """Exact ZOH step of the complex diagonal form, one complex state per block.

        Block i (pole p_i [1/s], scaled-time residue r_i) has
        ``z' = p_i z + H / T`` and contributes ``Re(c_i z)`` to y (``c_i = 2 r_i``
        for a complex pair, ``r_i`` for a real pole), so over a step h with H
        held: ``z+ = lam_i z + gam_i H`` with ``lam_i = exp(p_i h)``,
        ``gam_i = (lam_i - 1) / (p_i T)``.  Returns
        ``(lam, gam, c)`` (cached per h).  It is the real modal form of ``ss()``
        with ``x = (Re z, Im z)`` per block, stepped with scalar complex maths.
        """
        hit = self._modal_cache.get(h)  # only validated h are ever cached
        if hit is None:
            if not (math.isfinite(h) and h > 0.0):
                raise ValueError(f"step size h = {h!r} s must be finite and > 0")
            lam = tuple(cmath.exp(p * h) for p, _ in self._diag)
            gam = tuple((lk - 1.0) / (p * TIME_SCALE) for lk, (p, _) in zip(lam, self._diag, strict=True))
            c = tuple(ck for _, ck in self._diag)
            if len(self._modal_cache) > 64:
                self._modal_cache.clear()
            hit = self._modal_cache[h] = (lam, gam, c)
        return hit

    def discretise(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        """Exact ZOH discretisation ``x+ = Phi x + Gamma H`` for step h [s] (cached)."""
        if not (math.isfinite(h) and h > 0.0):
            raise ValueError(f"step size h = {h!r} s must be finite and > 0")
        hit = self._disc_cache.get(h)
        if hit is not None:
            return hit
        n = self.order
        M = np.zeros((n + 1, n + 1))
        M[:n, :n] = self._A * h
        M[:n, n] = self._B * h
        E = scipy.linalg.expm(M)
        out = (E[:n, :n].copy(), E[:n, n].copy())
        if len(self._disc_cache) > 64:
            self._disc_cache.clear()
        self._disc_cache[h] = out
        return out

    # ---- frequency domain ---------------------------------------------------
    def freqresp(self, f_hz) -> np.ndarray:
        """G(j 2 pi f) at the frequencies ``f_hz`` [Hz], from the scaled-time polynomials."""
        sig = 1j * 2.0 * math.pi * np.asarray(f_hz, float) * TIME_SCALE
        return np.polyval(self.num_scaled, sig) / np.polyval(self.den_scaled, sig)

    def freqresp_ss(self, f_hz) -> np.ndarray:
        """G(j 2 pi f) at the frequencies ``f_hz`` [Hz], from the modal realisation
        (independent of the polynomials)."""
        f = np.atleast_1d(np.asarray(f_hz, float))
        out = np.empty(f.shape, complex)
        n = self.order
        for k, fk in enumerate(f):
            out[k] = self._C @ np.linalg.solve(1j * 2 * math.pi * fk * np.eye(n) - self._A, self._B)
        return out

    @property
    def dc_gain(self) -> float:
        """G(0) [um/um]: the sum of the modes' shares over 1 + eps (1 for the reference plant)."""
        return float((self.num_scaled[-1] / self.den_scaled[-1]).real)


@lru_cache(maxsize=256)  # bounded: a Monte-Carlo study validates one plant per sample
def _cached_axis(modes: tuple, tau: float, eps: float) -> LinearAxis:
    return LinearAxis(modes, tau, eps)


def linear_axis(modes=REFERENCE_MODES, tau: float = REFERENCE_DELAY, eps: float = 0.0) -> LinearAxis:
    """Shared, cached LinearAxis (construction computes roots and residues)."""
    return _cached_axis(tuple(modes), float(tau), float(eps))
