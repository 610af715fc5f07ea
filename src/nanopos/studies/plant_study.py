"""Figures of the reference plant: ``python -m nanopos.studies.plant_study``.

Prints the frequency-response peak of the linear part, the poles under the
paper's eps perturbation, the error of the exact ZOH stepper against an
adaptive integrator, and the Bouc-Wen loop of the 1 Hz, +/-10 um sine.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from ..physics.hysteresis import BoucWenParams, bw_move
from ..physics.linear import LinearAxis
from ..physics.plant import PiezoAxisPlant, PlantParams

H = 5e-5


def frf_peak(axis: LinearAxis, f_lo=600.0, f_hi=800.0, n=200001):
    f = np.linspace(f_lo, f_hi, n)
    g = np.abs(axis.freqresp(f))
    k = int(np.argmax(g))
    return f[k], g[k]


def stepper_error(seconds: float = 0.1, seed: int = 7) -> float:
    """max |y_stepper - y_solve_ivp| [um] for a random piecewise-constant input."""
    rng = np.random.default_rng(seed)
    n = round(seconds / H)
    u = rng.uniform(-10, 10, n)
    plant = PiezoAxisPlant(PlantParams(hysteresis=False, bouc_wen=BoucWenParams(d=1.0)))
    A, B, C, _ = plant.linear.ss()
    x = np.zeros(plant.linear.order)
    worst = 0.0
    for k in range(n):
        plant.step(u[k], 0.0, H)
        sol = solve_ivp(
            lambda t, z, uk=u[k]: A @ z + B * uk,
            (0, H),
            x,
            method="DOP853",
            rtol=1e-11,
            atol=1e-14,
            max_step=H / 8,
        )
        x = sol.y[:, -1]
        worst = max(worst, abs(plant.y - C @ x))
    return worst


def exact_loop(p: BoucWenParams, amplitude_um: float = 10.0):
    """(input amplitude [V], loop width at u = 0 [um]) of the periodic loop, closed form."""

    def top(U):
        h_top = brentq(lambda h: bw_move(-h, 2 * U, p) - h, 0.0, p.h_bound)
        return p.d * U - h_top, h_top

    U = brentq(lambda U: top(U)[0] - amplitude_um, 0.5, 9.0)
    h_top = top(U)[1]
    return U, 2.0 * abs(bw_move(-h_top, U, p))


def simulated_loop_width(U: float, periods: int = 3) -> float:
    """Loop width at u = 0 of y through the full plant (20 kHz) for a 1 Hz sine."""
    plant = PiezoAxisPlant()
    n = round(1.0 / H)
    t = np.arange(periods * n) * H
    u = U * np.sin(2 * math.pi * t)
    y = np.array([plant.step(uk, 0.0, H) for uk in u]) * plant.params.sensor_gain
    u, y = u[-n:], y[-n:]
    idx = np.where(np.diff(np.signbit(u)))[0]
    vals = [y[i] - u[i] * (y[i + 1] - y[i]) / (u[i + 1] - u[i]) for i in idx]
    return max(vals) - min(vals)


def main() -> int:
    axis = LinearAxis()
    f, g = frf_peak(axis)
    print(f"linear part: order {axis.order}, DC gain {axis.dc_gain:.12f}")
    print(f"FRF peak: {f:.3f} Hz, |G| = {g:.4f} ({20 * math.log10(g):.2f} dB)")
    for eps in (0.0, 0.05, 0.10, 0.20):
        ax = LinearAxis(eps=eps)
        fr = sorted({round(float(abs(p)) / (2 * math.pi), 1) for p in ax.poles})
        print(f"eps {eps:4.2f}: DC gain {ax.dc_gain:.4f}, pole magnitudes [Hz] {fr}")
    print(
        f"exact ZOH stepper vs solve_ivp (DOP853, rtol 1e-11), 0.1 s random input: "
        f"max |dy| = {stepper_error():.2e} um"
    )
    U, w_exact = exact_loop(BoucWenParams())
    w_sim = simulated_loop_width(U)
    print(
        f"Bouc-Wen, 1 Hz sine for +/-10 um: amplitude {U:.4f} V; loop width at u = 0: "
        f"exact {w_exact:.4f} um, simulated {w_sim:.4f} um ({(w_sim / w_exact - 1) * 100:+.3f} %), "
        f"{w_exact / 20.0 * 100:.1f} % of the span; |h| bound {BoucWenParams().h_bound:.3f} um"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
