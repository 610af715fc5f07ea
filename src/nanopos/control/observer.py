"""Design model, stable inversion of B(s) and phase-variable observer shared by
the sliding-mode controllers (GFNTSMC, LHOSMC).  numpy/scipy only.

Everything here works in **scaled time** ``tau = t / T`` (T = the law's time
unit, the manifold's beta): a signal's k-th derivative is carried as
``x~_k = T^k x^(k)`` and the design ODE (paper Eq. 1, 12)

    y^(n) + sum_k a_k y^(k) = V_c = sum_k b_k H^(k)

becomes ``y~_n + sum a~_k y~_k = V~`` with ``a~_k = a_k T^(n-k)``,
``b~_k = b_k T^(n-k)`` and ``V~ = T^n V_c``.  The raw SI coefficients of the
10th-order model span 1e43; the scaled ones a few decades.

Design model
------------
The first ``n_modes`` modes of the nominal reference plant (``nanopos.physics.linear``),
with unit-share gains as in the plant, and a delay model:
``delay = 0`` none, ``1`` first-order lag ``1/(1 + s*tau)`` (all-pole), ``2`` the
plant's 2/2 Pade factor.  Order ``n = 2*n_modes + (0, 1, 2)[delay]``, i.e. any
n in 2..10.  (The full nominal model is ``n_modes = 4, delay = 2``.)

Stable inversion (Eq. 19, ``u_fb = V_c / B(s)``)
-----------------------------------------------
``B`` is factored by its zeros into ``B = B_s * B_u`` with the zeros of
``B_u`` in the closed right half plane and ``B_u(0) = 1``.  The controller
inverts only ``B~ = B / B_u`` (stable zeros -> stable filter poles, same DC
gain as B) and treats the remaining all-pass-like factor as part of the
plant: the design model seen from ``V`` is ``y = B_u(s)/A(s) V``.  With the
Pade factor in the model B_u is the Pade numerator (zeros at
``(3 +/- j*sqrt(3))/tau``, 9.55 +/- j5.51 kHz); without it B has no RHP zero on
this plant and the inversion is exact.  ``1/B~`` is realised in controllable
form, discretised exactly for a held ``V`` and its output averaged over the
step (the held H that best matches the continuous filter output).

Observer
--------
A steady-state Kalman filter on the ZOH discretisation of the phase-variable
form of ``B_u/A`` driven by the held ``V~`` plus an input-disturbance state
``w`` (random walk) and, optionally, one sample of input delay (``delay_steps
= 1``: the plant's 50 us delay is one sample at 20 kHz; the law is then
evaluated on the one-step prediction).  It never differentiates the
measurement numerically.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from ..physics.linear import REFERENCE_DELAY, REFERENCE_MODES

__all__ = ["DesignModel", "PhaseObserver", "InverseFilter"]


class DesignModel:
    """Scaled-time design model ``A(sigma) y = B(sigma) H`` with sigma = s*T."""

    def __init__(
        self, n_modes: int, delay: int, T: float, modes=REFERENCE_MODES, tau: float = REFERENCE_DELAY
    ):
        if n_modes not in (1, 2, 3, 4) or n_modes > len(modes):
            raise ValueError(f"parameter design_modes = {n_modes!r} must be 1..{len(modes)}")
        if delay not in (0, 1, 2):
            raise ValueError(f"parameter design_delay = {delay!r} must be 0 (none), 1 (lag) or 2 (Pade)")
        if not (math.isfinite(T) and T > 0.0):
            raise ValueError(f"time unit T = {T!r} s must be > 0")
        self.T = float(T)
        num = np.zeros(1)
        den = np.ones(1)
        for m in modes[:n_modes]:
            wt = m.w * T
            dm = np.array([1.0, 2.0 * m.zeta * wt, wt * wt])
            num = np.polyadd(np.polymul(num, dm), np.polymul([m.gain * wt * wt], den))
            den = np.polymul(den, dm)
        tt = tau / T
        if delay == 1:
            den = np.polymul(den, [tt, 1.0])
        elif delay == 2:
            num = np.polymul(num, [tt * tt / 12.0, -tt / 2.0, 1.0])
            den = np.polymul(den, [tt * tt / 12.0, tt / 2.0, 1.0])
        lead = den[0]
        num = np.trim_zeros(num / lead, "f")
        den = den / lead
        self.n = len(den) - 1
        self.a = den[::-1][: self.n].copy()  # a~_0..a~_{n-1}, ascending
        self.b = num[::-1].copy()  # b~_0..b~_m, ascending
        # ---- stable factorisation of B ----
        zeros = np.roots(num) if len(num) > 1 else np.zeros(0, complex)
        unstable = zeros[zeros.real >= 0.0]
        stable = zeros[zeros.real < 0.0]
        self.zeros_unstable = unstable / T  # 1/s
        bu = np.real(np.poly(unstable)) if len(unstable) else np.ones(1)
        bu = bu / bu[-1]  # B_u(0) = 1
        self.bu = bu[::-1].copy()  # ascending, B_u(0) = 1
        gain_u = np.real(np.prod(-unstable)) if len(unstable) else 1.0
        btil = np.atleast_1d(np.real(np.poly(stable))) * num[0] * gain_u
        self.btil = btil[::-1].copy()  # ascending, B~(0) = B(0)
        self.dc_gain = float(self.b[0] / self.a[0])


class InverseFilter:
    """``H = V~ / B~(sigma)`` for a held ``V~``: exact state update, step-averaged output."""

    def __init__(self, btil: np.ndarray, h_scaled: float):
        btil = np.asarray(btil, float)
        self.m = len(btil) - 1
        if self.m == 0:
            self.gain = 1.0 / btil[0]
            self.Phi = np.zeros((0, 0))
            self.Gam = np.zeros(0)
            self.Cbar = np.zeros(0)
            self.Dbar = self.gain
            return
        m = self.m
        c = btil / btil[-1]  # monic
        A = np.zeros((m, m))
        A[:-1, 1:] = np.eye(m - 1)
        A[-1, :] = -c[:m]
        B = np.zeros(m)
        B[-1] = 1.0 / btil[-1]
        C = np.zeros(m)
        C[0] = 1.0  # H = xi_0 with xi^(m)*btil_m + ... = V
        # exact ZOH state update and the step average of the output
        M = np.zeros((2 * (m + 1), 2 * (m + 1)))
        M[:m, :m] = A
        M[:m, m] = B
        M[: m + 1, m + 1 :] = np.eye(m + 1)
        E = scipy.linalg.expm(M * h_scaled)
        self.Phi = E[:m, :m].copy()
        self.Gam = E[:m, m].copy()
        I1 = E[: m + 1, m + 1 :] / h_scaled  # (1/h) * int_0^h exp(M s) ds
        self.Cbar = C @ I1[:m, :m]
        self.Dbar = float(C @ I1[:m, m])
        self.gain = 1.0 / btil[0]

    def output(self, x, v: float) -> float:
        return float(self.Cbar @ x) + self.Dbar * v if self.m else self.Dbar * v

    def update(self, x, v: float):
        return self.Phi @ x + self.Gam * v if self.m else x


class PhaseObserver:
    """Steady-state Kalman filter for ``z~ = (y~, y~', ..., y~^(n-1))`` of the
    model ``y = B_u/A V``, with an input disturbance ``w`` and an optional
    one-sample input delay.

    Augmented state ``xi = [z~ (n), w, (v_prev)]``; ``V~`` held over each step.

    Parameters
    ----------
    qv, qw : float
        Std of the white input noise per step (scaled V units) and of the
        random-walk increment of ``w`` per step.
    r : float
        Measurement noise std [um] (the sensor noise in um; a floor for the
        model error).
    """

    def __init__(self, model: DesignModel, h: float, delay_steps: int, qv: float, qw: float, r: float):
        if delay_steps not in (0, 1):
            raise ValueError(f"parameter delay_steps = {delay_steps!r} must be 0 or 1")
        for name, v in (("kf_qv", qv), ("kf_qw", qw), ("kf_r", r)):
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"parameter {name} = {v!r} must be > 0")
        n = model.n
        self.n = n
        self.delay_steps = delay_steps
        hs = h / model.T
        Ac = np.zeros((n, n))
        Ac[:-1, 1:] = np.eye(n - 1)
        Ac[-1, :] = -model.a
        Bc = np.zeros(n)
        Bc[-1] = 1.0
        M = np.zeros((n + 1, n + 1))
        M[:n, :n] = Ac * hs
        M[:n, n] = Bc * hs
        E = scipy.linalg.expm(M)
        Phi, Gam = E[:n, :n], E[:n, n]
        N = n + 1 + delay_steps
        F = np.zeros((N, N))
        G = np.zeros(N)
        F[:n, :n] = Phi
        F[:n, n] = Gam  # w enters with the input
        F[n, n] = 1.0
        if delay_steps:
            F[:n, n + 1] = Gam  # the previous input acts now
            G[n + 1] = 1.0
        else:
            G[:n] = Gam
        C = np.zeros(N)
        C[: len(model.bu)] = model.bu
        self.F, self.G, self.C = F, G, C
        Gv = G if not delay_steps else F[:, n + 1]
        Q = np.outer(Gv, Gv) * qv * qv
        Q[n, n] += qw * qw
        R = np.array([[r * r]])
        P = scipy.linalg.solve_discrete_are(F.T, C[:, None], Q, R)
        S = float(C @ P @ C) + r * r
        self.M = P @ C / S  # filter (measurement-update) gain
        self.P = P
        self.N = N

    def poles(self) -> np.ndarray:
        """Eigenvalues of the estimation-error dynamics ``(I - M C) F``... as z."""
        return np.linalg.eigvals(self.F - np.outer(self.F @ self.M, self.C))
