"""Linear loop analysis against its own consistency checks and against simulation
of the core loop (no FMI)."""

import math

import numpy as np
import pytest

from nanopos.control.pid import Pid
from nanopos.control.ppfi import PpfI
from nanopos.physics.hysteresis import BoucWenParams
from nanopos.physics.linear import linear_axis
from nanopos.physics.plant import PiezoAxisPlant, PlantParams
from nanopos.studies.analysis import _ctrl as ctrl_model
from nanopos.studies.analysis import (
    analyse,
    bench_modes,
    closed_loop_matrix,
    max_abs_pole,
    plant_ss,
    standard_plants,
)
from nanopos.studies.baseline_study import exact_plant_params, run_triangle

H = 5e-5


def unclamped(**kw) -> PlantParams:
    """Plant parameters without the amplifier's +/-u_max clamp (u_max = 1e300, beyond the
    FMUs' declared range, set past the check): an unstable loop must grow unbounded here."""
    params = PlantParams(**kw)
    object.__setattr__(params, "u_max", 1e300)
    return params


CONTROLLERS = {"pid": Pid, "ppfi": PpfI}


@pytest.mark.parametrize("eps", [0.0, 0.2])
def test_plant_model_dc_gain_is_the_small_signal_gain(eps):
    P = plant_ss(linear_axis(eps=eps))
    dc = (P.C @ np.linalg.solve(np.eye(P.A.shape[0]) - P.A, P.B))[0, 0]
    # 3.2 um/V / 5 um/V through G(0) = 1/(1 + eps): exact up to the solve's rounding
    assert dc == pytest.approx(0.64 / (1 + eps), rel=1e-9)


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_margins_agree_between_frequency_response_and_eigenvalues(name):
    ctrl = CONTROLLERS[name]()
    for label, axis in standard_plants().items():
        r = analyse(ctrl, axis, label)
        assert r.stable, label
        # the phase crossover's 1/|L| and the eigenvalue crossing are the same number; 1e-4
        # relative is the bisection/refinement accuracy of the two independent methods
        assert r.gm_up == pytest.approx(r.gm_up_eig, rel=1e-4), label
        K, P = ctrl_model(ctrl, H), plant_ss(axis)
        assert np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(K, P, 0.99 * r.gm_up)))) < 1.0
        assert np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(K, P, 1.01 * r.gm_up)))) > 1.0
        # stable over the whole small-signal slope range of the hysteresis (0.8 .. 3.2 um/V)
        assert r.gm_low_eig < 0.25, label
        assert 0.0 < r.pm < 90.0, label
        # integral action: the loop is far stiffer at 1 Hz than at 50 Hz
        assert r.stiff_1hz > 20 * r.stiff_50hz > 20, label


def _pulse_response(ctrl, eps=0.0, n=1600):
    """Core loop, hysteresis off (H = 3.2*u), no amplifier clamp (a linear loop), a 1 um
    output-disturbance pulse at k = 0."""
    plant = PiezoAxisPlant(unclamped(eps=eps, hysteresis=False, bouc_wen=BoucWenParams()))
    ctrl.reset()
    y = np.empty(n)
    for k in range(n):
        u = ctrl.step(0.0, 0.0, plant.y_s, H)
        plant.step(u, 1.0 if k == 0 else 0.0, H)
        y[k] = plant.y
    return y


def _rate(y, a, b, c):
    """Per-step growth factor between the RMS of y over [a, b) and [b, c) (equal lengths)."""
    r1 = math.sqrt(np.mean(y[a:b] ** 2))
    r2 = math.sqrt(np.mean(y[b:c] ** 2))
    return (r2 / r1) ** (1.0 / (b - a))


@pytest.mark.parametrize("eps", [0.0, 0.05, 0.10, 0.20])
@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_simulated_pulse_response_is_the_analysed_loop(name, eps):
    """The analysis' closed-loop matrix reproduces the simulated core loop sample by
    sample (so its poles are the simulated loop's), and the simulated decay rate is
    that of the slowest poles."""
    ctrl = CONTROLLERS[name]()
    axis = linear_axis(eps=eps)
    r = analyse(ctrl, axis)
    assert r.stable
    y = _pulse_response(ctrl, eps)
    # the model: after the pulse the controller sees y_s = 0.2 V with the plant at rest
    K, P = ctrl_model(ctrl, H), plant_ss(axis)
    Acl = closed_loop_matrix(K, P)
    Kd = K[3][0, 0]
    x = np.concatenate([P.B[:, 0] * Kd * 0.2, K[1][:, 0] * 0.2])  # state at k = 2
    Cy = np.concatenate([P.C[0] * 5.0, np.zeros(K[0].shape[0])])
    pred = []
    for _ in range(len(y) - 1):
        pred.append(Cy @ x)
        x = Acl @ x
    # rounding only (the plant steps in complex modal form, the model in real modal form)
    np.testing.assert_allclose(y[1:], pred, rtol=0, atol=1e-12 * np.max(np.abs(y)))
    z = [d[2] for d in r.dominant]  # the two slowest distinct poles (one per conjugate pair)
    got = _rate(y, 1000, 1300, 1600)
    if z[0] - z[1] > 0.005:
        # the next-slowest pole is >= 0.5 % faster per step: after 1000 steps its share of
        # the RMS ratio is below 1e-2, so the measured factor matches max|z| to 5e-4
        assert got == pytest.approx(r.max_abs_z, abs=5e-4)
    else:
        # two poles of nearly the same modulus: the measured factor lies between them
        assert z[1] - 5e-4 <= got <= z[0] + 5e-4
    assert got < 1.0


def test_predicted_instability_of_a_slow_derivative_filter_is_simulated():
    """docs/plant-model.md: a derivative filter as slow as 100 rad/s destabilises the PID.
    The analysis finds the limit between 1e-5 s and 5e-5 s; the (unclamped) core loop
    grows at the predicted rate."""
    assert analyse(Pid(tau_d=1e-5), linear_axis()).stable
    for tau_d, n in ((5e-5, 3000), (1e-2, 900)):
        ctrl = Pid(tau_d=tau_d)
        r = analyse(ctrl, linear_axis())
        assert not r.stable and r.max_abs_z > 1.0
        y = _pulse_response(ctrl, n=n)
        c = n // 3
        assert _rate(y, c, 2 * c, n) == pytest.approx(r.max_abs_z, abs=5e-4)  # as above


def test_bench_plant_modes():
    m = bench_modes()
    assert m[0].f_hz == pytest.approx(716 * 0.97) and m[0].zeta == pytest.approx(0.03)


CASES = [("pid", False), ("pid", True), ("ppfi", False), ("ppfi", True)]


@pytest.mark.parametrize("eps", [0.0, 0.05, 0.10, 0.20])
@pytest.mark.parametrize("name,ff", CASES)
def test_nonlinear_core_loop_settles_to_a_periodic_orbit(name, ff, eps):
    """With hysteresis, 50 Hz triangle: a stable loop forgets its start, so the error
    over the last period equals the one before it (the slowest pole, |z| <= 0.99,
    has decayed by 0.99^2000 ~ 2e-9 after the 0.1 s settling time)."""
    ctrl = CONTROLLERS[name](feedforward=ff)
    assert max_abs_pole(ctrl, linear_axis(eps=eps)) < 1.0
    r = run_triangle(ctrl, exact_plant_params(eps), 50.0, measure=0.04, record=True)
    e = r["e"]
    assert np.max(np.abs(e[400:] - e[:400])) < 1e-6  # um: 10 um transient x 2e-9, plus rounding
    assert r["max"] < 10.0 and r["saturated"] == 0


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_margins_agree_with_python_control(name):
    """An independent implementation: python-control's stability_margins on the same
    discrete loop (it warns that it falls back to its frequency-response method)."""
    import warnings

    import control

    ctrl = CONTROLLERS[name]()
    K, P = ctrl_model(ctrl, H), plant_ss(linear_axis())
    L = control.series(control.ss(*K, H), control.ss(P.A, P.B, P.C, 0.0, H)) * (-1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        gm, pm, _, wpc, wgc, _ = control.stability_margins(L)
    r = analyse(ctrl, linear_axis())
    # both refine the crossings to well below 1e-6 relative (agreement seen: 1e-11)
    assert r.gm_up == pytest.approx(gm, rel=1e-6)
    assert r.pm == pytest.approx(pm, rel=1e-6)
    assert r.f_gm_up == pytest.approx(wpc / (2 * math.pi), rel=1e-6)
    assert r.f_pm == pytest.approx(wgc / (2 * math.pi), rel=1e-6)


def test_one_sample_of_extra_delay_is_the_jacobi_loop():
    """delay_samples = 1 models a Jacobi-coupled co-simulation (the plant steps on the
    controller output of the previous communication point).  The analysis says the
    published PID is unstable there and PPF-I is not; the core loop run in Jacobi
    order grows / decays at the predicted rates."""
    for ctrl, n in ((Pid(), 1500), (PpfI(), 1600)):
        r = analyse(ctrl, linear_axis(), delay_samples=1)
        plant = PiezoAxisPlant(unclamped(hysteresis=False))
        ctrl.reset()
        u_prev, y = 0.0, np.empty(n)
        for k in range(n):
            ys = plant.y_s
            plant.step(u_prev, 1.0 if k == 0 else 0.0, H)
            u_prev = ctrl.step(0.0, 0.0, ys, H)
            y[k] = plant.y
        c = n // 3
        z = [d[2] for d in r.dominant]
        got = _rate(y, c, 2 * c, n)
        # as in the Gauss-Seidel case: slowest pole, or between the two slowest if they are close
        assert z[1] - 5e-4 <= got <= z[0] + 5e-4
        if z[0] - z[1] > 0.005:
            assert got == pytest.approx(z[0], abs=5e-4)
    assert not analyse(Pid(), linear_axis(), delay_samples=1).stable
    assert analyse(PpfI(), linear_axis(), delay_samples=1).stable
