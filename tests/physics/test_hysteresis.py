"""Bouc-Wen: exact moves, bound, loop width, inverse (no FMI)."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from nanopos.physics.hysteresis import BoucWen, BoucWenParams, bw_inverse, bw_move

P = BoucWenParams()


@pytest.mark.parametrize(
    "h0,du", [(0.0, 3.0), (1.5, -4.0), (-1.9, 5.0), (0.3, -0.1), (-0.5, 0.2), (1.99, 2.0), (0.0, -0.7)]
)
def test_move_equals_ode_in_u(h0, du):
    s = math.copysign(1.0, du)
    sol = solve_ivp(
        lambda v, h: [s * P.a1 - P.a2 * h[0] - s * P.a3 * abs(h[0])],
        (0, abs(du)),
        [h0],
        rtol=1e-12,
        atol=1e-14,
        max_step=abs(du) / 200,
    )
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


def test_loop_width_of_1hz_sine_through_plant():
    """The 1 Hz sine that gives +/-10 um on the exact periodic loop (closed-form
    moves only), through the full plant at 20 kHz: loop width at u = 0 within 1 %
    (the linear part lags the 1 Hz input by ~0.4 mrad), ~16 % of the span."""
    from nanopos.studies.plant_study import exact_loop, simulated_loop_width

    U, width_exact = exact_loop(P)
    width_sim = simulated_loop_width(U)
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


@pytest.mark.parametrize(
    "kw,name",
    [
        (dict(d=0.0), "d"),
        (dict(a1=-1.0), "a1"),
        (dict(a2=-0.6, a3=0.0), "a2 \\+ a3"),
        (dict(d=float("inf")), "d"),
    ],
)
def test_bad_params_are_named(kw, name):
    with pytest.raises(ValueError, match=name):
        BoucWenParams(**kw)


@pytest.mark.parametrize("h0,du", [(-0.5, 2.0), (0.5, -2.0)])
def test_move_with_a2_equal_a3_crosses_zero(h0, du):
    """a2 == a3 makes one region's rate constant zero (a straight line in u)."""
    p = BoucWenParams(a2=0.3, a3=0.3)
    s = math.copysign(1.0, du)
    sol = solve_ivp(
        lambda v, h: [s * p.a1 - p.a2 * h[0] - s * p.a3 * abs(h[0])],
        (0, abs(du)),
        [h0],
        rtol=1e-12,
        atol=1e-14,
        max_step=abs(du) / 200,
    )
    assert bw_move(h0, du, p) == pytest.approx(sol.y[0, -1], abs=1e-10)
