"""Bouc-Wen: exact moves, bound, loop width, inverse (no FMI)."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from nanopos.hysteresis import BoucWen, BoucWenParams, bw_inverse, bw_move
from nanopos.plant import PiezoAxisPlant, PlantParams

P = BoucWenParams()


@pytest.mark.parametrize("h0,du", [(0.0, 3.0), (1.5, -4.0), (-1.9, 5.0), (0.3, -0.1),
                                   (-0.5, 0.2), (1.99, 2.0), (0.0, -0.7)])
def test_move_equals_ode_in_u(h0, du):
    s = math.copysign(1.0, du)
    sol = solve_ivp(lambda v, h: [s * P.a1 - P.a2 * h[0] - s * P.a3 * abs(h[0])], (0, abs(du)), [h0],
                    rtol=1e-12, atol=1e-14, max_step=abs(du) / 200)
    assert bw_move(h0, du, P) == pytest.approx(sol.y[0, -1], abs=1e-10)


def test_moves_compose():
    """Rate independence: one move equals the same move in pieces."""
    h1 = bw_move(-1.2, 2.5, P)
    h2 = bw_move(bw_move(bw_move(-1.2, 1.0, P), 0.7, P), 0.8, P)
    assert h1 == pytest.approx(h2, abs=1e-14)


def test_h_never_exceeds_bound():
    rng = np.random.default_rng(1)
    bw = BoucWen(P)
    worst = 0.0
    for u in np.cumsum(rng.normal(0, 1.5, 20000)).clip(-10, 10):
        bw.apply(u)
        worst = max(worst, abs(bw.h))
    assert P.h_bound == pytest.approx(2.0)
    assert worst <= P.h_bound


def _exact_loop_width(U):
    """Width of the periodic loop at u = 0, from the closed-form moves only."""
    h_top = brentq(lambda h: bw_move(-h, 2 * U, P) - h, 0.0, P.h_bound)
    return 2.0 * abs(bw_move(-h_top, U, P)), P.d * U - h_top


def test_loop_width_of_1hz_sine_through_plant():
    # amplitude that gives +/-10 um on the exact loop
    U = brentq(lambda U: _exact_loop_width(U)[1] - 10.0, 3.0, 4.5)
    width_exact, top = _exact_loop_width(U)
    plant = PiezoAxisPlant(PlantParams())
    h = 5e-5
    t = np.arange(3 * 20000) * h
    u = U * np.sin(2 * math.pi * t)
    y = np.array([plant.step(uk, 0.0, h) for uk in u]) * 5.0
    u, y = u[-20000:], y[-20000:]
    # y at the zero crossings of u (interpolated), rising and falling
    idx = np.where(np.diff(np.signbit(u)))[0]
    vals = [y[i] - u[i] * (y[i + 1] - y[i]) / (u[i + 1] - u[i]) for i in idx]
    width_sim = max(vals) - min(vals)
    assert width_sim == pytest.approx(width_exact, rel=0.01)
    assert width_exact / 20.0 == pytest.approx(0.16, abs=0.01)
    assert U == pytest.approx(3.74, abs=0.01)


@pytest.mark.parametrize("target", [-9.0, -1.0, 0.0, 2.5, 10.0])
def test_inverse_is_exact(target):
    bw = BoucWen(P)
    for u in (1.0, 3.0, -2.0):
        bw.apply(u)
    u = bw_inverse(bw, target)
    assert bw.apply(u) == pytest.approx(target, abs=1e-10)


@pytest.mark.parametrize("kw,name", [(dict(d=0.0), "d"), (dict(a1=-1.0), "a1"),
                                     (dict(a2=-0.6, a3=0.0), "a2 \\+ a3"), (dict(d=float("inf")), "d")])
def test_bad_params_are_named(kw, name):
    with pytest.raises(ValueError, match=name):
        BoucWenParams(**kw)


@pytest.mark.parametrize("h0,du", [(-0.5, 2.0), (0.5, -2.0)])
def test_move_with_a2_equal_a3_crosses_zero(h0, du):
    """a2 == a3 makes one region's rate constant zero (a straight line in u)."""
    p = BoucWenParams(a2=0.3, a3=0.3)
    s = math.copysign(1.0, du)
    sol = solve_ivp(lambda v, h: [s * p.a1 - p.a2 * h[0] - s * p.a3 * abs(h[0])], (0, abs(du)), [h0],
                    rtol=1e-12, atol=1e-14, max_step=abs(du) / 200)
    assert bw_move(h0, du, p) == pytest.approx(sol.y[0, -1], abs=1e-10)
