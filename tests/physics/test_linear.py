"""Linear part of the plant against closed forms (no FMI)."""

import math

import numpy as np
import pytest

from nanopos.physics.linear import REFERENCE_DELAY, REFERENCE_MODES, TIME_SCALE, LinearAxis, pade22
from nanopos.physics.plant import PiezoAxisPlant, PlantParams


def modal_formula(f_hz, modes=REFERENCE_MODES, tau=REFERENCE_DELAY):
    s = 1j * 2 * math.pi * f_hz
    g = sum(m.gain * m.w**2 / (s * s + 2 * m.zeta * m.w * s + m.w**2) for m in modes)
    return g * pade22(s, tau)


def test_order_and_dc_gain():
    L = LinearAxis()
    assert L.order == 10
    assert L.dc_gain == pytest.approx(1.0, rel=1e-12)
    # the SI polynomial spans ~1e43: exactly why it is never used to simulate
    assert L.a[0] / L.a[-1] > 1e35


@pytest.mark.parametrize("f", [10.0, 716.0, 1500.0, 4500.0])
def test_frf_equals_modal_formula_times_pade(f):
    L = LinearAxis()
    want = modal_formula(f)
    for got in (L.freqresp(f), L.freqresp_ss(f)[0]):
        assert abs(got) == pytest.approx(abs(want), rel=1e-9)
        assert np.angle(got) == pytest.approx(np.angle(want), rel=1e-9, abs=1e-12)


def test_frf_peak_is_the_716_hz_mode():
    f = np.linspace(600, 800, 20001)
    G = LinearAxis().freqresp(f)
    k = np.argmax(np.abs(G))
    # a lightly damped mode peaks at f1*sqrt(1 - 2 z^2), gain ~ g1/(2 z)
    assert f[k] == pytest.approx(716.0 * math.sqrt(1 - 2 * 0.02**2), abs=0.02)
    assert abs(G[k]) == pytest.approx(0.99203 / (2 * 0.02), rel=0.01)


@pytest.mark.parametrize("eps", [0.0, 0.05, 0.10, 0.20])
def test_perturbed_poles_are_roots_of_perturbed_polynomial(eps):
    nominal = LinearAxis()
    # perturb the SI coefficients independently (in milliseconds to keep roots accurate)
    T = 1e-3
    a_ms = nominal.a_scaled(T) * (1 + eps)
    roots = np.roots(np.concatenate([[1.0], a_ms[::-1]])) / T
    L = LinearAxis(eps=eps)
    A = L.ss()[0]
    eig = np.linalg.eigvals(A)
    for r in roots:
        assert np.min(np.abs(eig - r)) <= 1e-8 * abs(r)
    assert L.dc_gain == pytest.approx(1 / (1 + eps), rel=1e-10)
    np.testing.assert_allclose(L.b, nominal.b, rtol=1e-12)


def test_unstable_eps_is_rejected():
    with pytest.raises(ValueError, match="eps"):
        LinearAxis(eps=-0.99)


def test_scaled_coefficients_are_well_conditioned():
    L = LinearAxis()
    a = L.a_scaled(TIME_SCALE)
    assert a.max() / a.min() < 1e6


def test_zoh_stepper_matches_solve_ivp():
    """0.1 s of a random piecewise-constant input through the plant's own stepper
    (hysteresis off, d = 1, so H = u) vs an adaptive high-order integrator (DOP853,
    rtol 1e-11, max_step h/8) of the real modal state space; the figure that
    ``python -m nanopos.studies.plant_study`` prints."""
    from nanopos.studies.plant_study import stepper_error

    assert stepper_error(0.1) < 1e-9  # um


def test_complex_modal_step_equals_matrix_exponential():
    """The scalar complex stepper and expm of the real modal form are one map."""
    L = LinearAxis(eps=0.1)
    h = 5e-5
    Phi, Gam = L.discretise(h)
    lam, gam, c = L.modal_step(h)
    rng = np.random.default_rng(3)
    x = rng.normal(size=10)
    z = [complex(x[2 * i], x[2 * i + 1]) for i in range(5)]
    x1 = Phi @ x + Gam * 2.5
    z1 = [lam[i] * z[i] + gam[i] * 2.5 for i in range(5)]
    np.testing.assert_allclose(x1, np.ravel([[zi.real, zi.imag] for zi in z1]), atol=1e-12)
    C = L.ss()[2]
    assert C @ x1 == pytest.approx(sum((c[i] * z1[i]).real for i in range(5)), abs=1e-12)


def test_discretisation_any_step_size_composes():
    """Two half steps equal one full step (exactness for any h)."""
    L = LinearAxis()
    P1, G1 = L.discretise(5e-5)
    P2, G2 = L.discretise(2.5e-5)
    np.testing.assert_allclose(P2 @ P2, P1, atol=1e-13)
    np.testing.assert_allclose(P2 @ G2 + G2, G1, atol=1e-13)


def test_plant_dc_and_sensor_scaling():
    p = PiezoAxisPlant(PlantParams(hysteresis=False))
    for _ in range(40000):
        p.step(1.0, 0.0, 5e-5)
    assert p.y == pytest.approx(3.2, rel=1e-6)  # d * u through unit DC gain
    assert p.y_s == pytest.approx(3.2 / 5.0, rel=1e-6)


def test_saturation_is_clamped_and_counted():
    p = PiezoAxisPlant()
    for _ in range(10):
        p.step(12.0, 0.0, 5e-5)
    p.step(3.0, 0.0, 5e-5)
    assert p.saturated == 10
    assert p.u_applied == 3.0


def test_noise_is_seeded_and_has_its_std():
    a = PiezoAxisPlant(PlantParams(noise_std=2e-4, noise_seed=3))
    b = PiezoAxisPlant(PlantParams(noise_std=2e-4, noise_seed=3))
    ya = np.array([a.step(0.0, 0.0, 5e-5) for _ in range(20000)])
    yb = np.array([b.step(0.0, 0.0, 5e-5) for _ in range(20000)])
    np.testing.assert_array_equal(ya, yb)
    assert ya.std() == pytest.approx(2e-4, rel=0.03)  # 20000 samples: ~0.5 % sampling spread


@pytest.mark.parametrize(
    "kw",
    [
        dict(noise_std=-1.0),
        dict(u_max=0.0),
        dict(eps=float("nan")),
        dict(sensor_gain=-5.0),
        dict(noise_seed=-1),
    ],
)
def test_bad_plant_parameters_are_named(kw):
    name = next(iter(kw))
    with pytest.raises(ValueError, match=name):
        PlantParams(**kw)


@pytest.mark.parametrize("f2", [720.0, 730.0, 800.0])
def test_close_modes_pair_each_root_with_its_own_conjugate(f2):
    # two modes 4-84 Hz apart: a root's nearest neighbour can be the other mode's root
    # rather than its own conjugate; the modal realisation must still be the polynomial's
    from nanopos.physics.linear import Mode

    modes = (Mode(716.0, 0.02, 0.5), Mode(f2, 0.03, 0.5))
    ax = LinearAxis(modes, tau=REFERENCE_DELAY)
    f = np.array([1.0, 300.0, 716.0, 725.0, 2000.0])
    np.testing.assert_allclose(ax.freqresp_ss(f), ax.freqresp(f), rtol=1e-9, atol=0)
    # modal DC gain C (-A)^-1 B equals the polynomial's (1: the shares sum to 1)
    A, B, C = ax.ss()[:3]
    assert abs(C @ np.linalg.solve(-A, B) - 1.0) < 1e-9
