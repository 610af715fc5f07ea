"""PID baseline core (no FMI): law, discretisation, linear model, state, feedforward."""

import math

import numpy as np
import pytest
from ss_helpers import assert_state_round_trip, ss_freq, ss_run

from nanopos.control.pid import Pid
from nanopos.physics.hysteresis import BoucWen

H = 5e-5


@pytest.mark.parametrize("tau_d", [0.0, 1e-5, 1e-3])
def test_step_equals_linear_feedback_ss(tau_d):
    rng = np.random.default_rng(3)
    ys = rng.normal(0, 0.3, 500)
    c = Pid(tau_d=tau_d)
    got = np.array([c.step(0.0, 0.0, y, H) for y in ys])
    want = ss_run(*c.linear_feedback_ss(H), ys)
    # same arithmetic in another order: rounding only (outputs are O(100) V, eps 2e-16)
    np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-10)


def test_error_is_in_sensor_volts():
    # a 5 um reference with y_s = 0 is a 1 V error: first output KP + KI*h + KD/h per volt
    c = Pid()
    assert c.step(5.0, 0.0, 0.0, H) == pytest.approx(1.5 + 6500 * H + 0.0005 / H, rel=1e-14)


@pytest.mark.parametrize("tau_d", [0.0, 2e-4])
def test_discrete_response_is_exactly_the_backward_difference_image(tau_d):
    """K(z) = KP + KI/s_bd + KD*s_bd/(tau_d*s_bd + 1), s_bd = (1 - 1/z)/h, to rounding."""
    c = Pid(tau_d=tau_d)
    ss = c.linear_feedback_ss(H)
    for f in (1.0, 50.0, 716.0, 3000.0, 9000.0):
        z = np.exp(1j * 2 * np.pi * f * H)
        s_bd = (1 - 1 / z) / H
        want = 1.5 + 6500 / s_bd + 0.0005 * s_bd / (tau_d * s_bd + 1)
        got = -ss_freq(*ss, f)  # the model maps y_s to u, i.e. carries the minus sign of e = -y_s
        assert abs(got - want) <= 1e-9 * abs(want), f


def test_discrete_response_matches_continuous_design_below_1khz():
    """|K_d - K_c| <= KI*E_I + KD*E_D with the closed-form errors of the backward
    difference at x = w*h (module docstring), and the bound is attained (the two
    errors are both real and positive to leading order): the test fails for any
    other discretisation (Tustin, forward Euler) or a wrong sign."""
    c = Pid()
    ss = c.linear_feedback_ss(H)
    for f in np.logspace(0, 3, 25):
        w = 2 * np.pi * f
        x = w * H
        E_I = H * math.hypot(0.5, 1 / math.tan(x / 2) / 2 - 1 / x)
        E_D = abs(1 - np.exp(-1j * x) - 1j * x) / H
        bound = 6500 * E_I + 0.0005 * E_D
        err = abs(-ss_freq(*ss, f) - (1.5 + 6500 / (1j * w) + 0.0005 * 1j * w))
        assert err <= bound * (1 + 1e-9), f
        assert err >= 0.95 * bound, f  # leading-order errors add: within 5 % of their sum
    # and the known sizes: 0.16 V/V at DC (KI*h/2), about 0.66 V/V at 1 kHz
    assert 6500 * H / 2 == pytest.approx(0.1625)


def test_closed_form_error_bounds_hold():
    # the two approximations the docstring states, on the range they are used for (f <= 1 kHz)
    x = np.linspace(1e-4, 2 * np.pi * 1000 * H, 2000)
    assert np.all(np.abs(1 - np.exp(-1j * x) - 1j * x) <= x**2 / 2)
    E_I = np.hypot(0.5, 1 / np.tan(x / 2) / 2 - 1 / x)
    assert np.all(E_I <= 0.5 + x**2 / 140)  # 0.5 + x^2/144 + O(x^4)


def test_state_round_trip_is_json_and_complete():
    c = Pid(tau_d=1e-4, feedforward=True)
    assert_state_round_trip(c, 5)
    c.reset()
    assert c.get_state() == Pid(tau_d=1e-4, feedforward=True).get_state()


def test_from_params_names_defaults_and_errors():
    assert Pid.from_params().get_state() == Pid().get_state()
    c = Pid.from_params(KP=2.0, tau_d=1e-4, feedforward=True)
    assert (c.KP, c.KI, c.KD, c.tau_d, c.ff.enabled) == (2.0, 6500.0, 0.0005, 1e-4, True)
    with pytest.raises(ValueError, match="Kp"):
        Pid.from_params(Kp=1.0)
    with pytest.raises(ValueError, match="KD = -1"):
        Pid.from_params(KD=-1.0)
    with pytest.raises(ValueError, match="KI = nan"):
        Pid.from_params(KI=math.nan)
    with pytest.raises(ValueError, match="a2 \\+ a3"):
        Pid.from_params(a2=-0.6, a3=0.0)


def test_feedforward_gives_the_linear_part_the_reference_plus_the_feedback():
    """With the feedforward on and the true Bouc-Wen equal to the controller's model,
    the linear part sees H = ff_scale*y_ref + d*u_fb exactly (u_fb from a twin PID
    without feedforward fed the same samples): the hysteresis is cancelled and the
    loop gain is the design's."""
    rng = np.random.default_rng(9)
    c = Pid(feedforward=True, ff_scale=0.7)
    twin = Pid()
    true = BoucWen()
    for k in range(2000):
        y_ref = 8 * math.sin(2 * math.pi * k / 400)
        ys = y_ref / 5 + rng.normal(0, 0.02)
        u = c.step(y_ref, 0.0, ys, H)
        u_fb = twin.step(y_ref, 0.0, ys, H)
        Hlin = true.apply(u)
        # Newton stops at 1e-12 relative of |H*| <= 40 um: 1e-9 um is far below a nanometre
        assert abs(Hlin - (0.7 * y_ref + 3.2 * u_fb)) <= 1e-9, k
