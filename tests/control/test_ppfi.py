"""PPF-I baseline core (no FMI): Tustin PPF, signs, linear model, state, feedforward."""

import math

import numpy as np
import pytest
from ss_helpers import assert_state_round_trip, ss_freq, ss_run

from nanopos.control.ppfi import PPF_FF_SCALE, PpfI

H = 5e-5
B0, A1, A0 = 6.320e7, 11740.0, 4.855e7


def C_ppf(s):
    return B0 / (s * s + A1 * s + A0)


def test_step_equals_linear_feedback_ss():
    rng = np.random.default_rng(4)
    ys = rng.normal(0, 0.3, 500)
    c = PpfI()
    got = np.array([c.step(0.0, 0.0, y, H) for y in ys])
    want = ss_run(*c.linear_feedback_ss(H), ys)
    np.testing.assert_allclose(got, want, rtol=1e-11, atol=1e-12)  # rounding of O(1) V sums


def test_signs_positive_ppf_and_integral_on_the_error():
    # PPF alone (KI = 0): a constant y_s = 1 V settles at +C_PPF(0) = +1.302 V (positive feedback)
    c = PpfI(KI=0.0)
    for _ in range(4000):  # 0.2 s: the PPF poles (1.1 kHz, zeta 0.84) have long settled
        u = c.step(0.0, 0.0, 1.0, H)
    assert u == pytest.approx(B0 / A0, rel=1e-9)
    # integral alone (PPF gain 0): a 5 um reference at y_s = 0 ramps u up at KI V/s per volt
    c = PpfI(ppf_b0=0.0)
    us = [c.step(5.0, 0.0, 0.0, H) for _ in range(10)]
    assert us == pytest.approx([1490.0 * H * (k + 1) for k in range(10)], rel=1e-12)


def test_ppf_is_exactly_the_tustin_image():
    """Tustin maps z = e^{jwh} to s = j*(2/h)*tan(w*h/2): the implemented PPF equals
    C_PPF there, and the integral is the backward difference, to rounding."""
    ss = PpfI().linear_feedback_ss(H)
    for f in (1.0, 50.0, 716.0, 1109.0, 3000.0, 9000.0):
        w = 2 * np.pi * f
        z = np.exp(1j * w * H)
        want = C_ppf(1j * 2 / H * math.tan(w * H / 2)) - 1490.0 * H / (1 - 1 / z)
        got = ss_freq(*ss, f)
        assert abs(got - want) <= 1e-9 * abs(want), f


def test_discrete_response_matches_continuous_design_below_1khz():
    """|K_d - K_c| <= |w_w - w| * max|dC/dw| on [w, w_w] (Tustin warping,
    w_w = (2/h) tan(w h / 2), mean-value bound) + KI*E_I (backward-difference
    integral, closed form); the warping itself is (w h)^2/12 relative to leading order."""
    ss = PpfI().linear_feedback_ss(H)
    for f in np.logspace(0, 3, 25):
        w = 2 * np.pi * f
        x = w * H
        ww = 2 / H * math.tan(x / 2)
        assert ww / w - 1 == pytest.approx(x * x / 12, rel=0.02)  # next term x^4/120: 0.8 % at 1 kHz
        grid = np.linspace(w, ww, 200)
        dC = np.abs(-B0 * (2j * grid + A1) / ((1j * grid) ** 2 + A1 * 1j * grid + A0) ** 2 * 1j)
        E_I = H * math.hypot(0.5, 1 / math.tan(x / 2) / 2 - 1 / x)
        bound = (ww - w) * dC.max() * 1.01 + 1490.0 * E_I  # 1 %: max of |dC/dw| on a 200-point grid
        K_c = C_ppf(1j * w) - 1490.0 / (1j * w)
        err = abs(ss_freq(*ss, f) - K_c)
        # + 1e-9*|K_c|: rounding of the solve near the integrator pole z = 1 (|z - 1| = 3e-4 at 1 Hz)
        assert err <= bound + 1e-9 * abs(K_c), f
    # at 1 kHz the warping is 0.83 % of the frequency: the PPF response moves by < 3 %
    w = 2 * np.pi * 1000
    assert abs(C_ppf(1j * 2 / H * math.tan(w * H / 2)) / C_ppf(1j * w) - 1) < 0.03


def test_reference_weight_and_scale_act_only_with_feedforward():
    rng = np.random.default_rng(2)
    a = PpfI()
    b = PpfI(ppf_ref=0.3, ff_scale=5.0)  # ignored: feedforward off is the published law
    for k in range(300):
        i = (4 * math.sin(k / 30), 0.0, rng.normal(0, 0.4))
        assert a.step(*i, H) == b.step(*i, H)
    assert PPF_FF_SCALE == pytest.approx(1 - 0.64 * B0 / A0, rel=1e-15)


def test_feedforward_ppf_acts_on_the_error():
    """With feedforward on and ppf_ref = 1, tracking exactly (y_s = y_ref/5) leaves
    only the integral in u_fb: the command is the inverse Bouc-Wen of ff_scale*y_ref
    plus d*KI*int(0) = the reference alone."""
    from nanopos.control.feedforward import InverseBoucWen

    c = PpfI(feedforward=True)
    inv = InverseBoucWen()
    for k in range(500):
        y_ref = 9 * math.sin(2 * math.pi * k / 300)
        u = c.step(y_ref, 0.0, y_ref / 5, H)
        want = inv.applied(inv.command(y_ref))
        assert u == pytest.approx(want, abs=1e-12), k  # same Newton solve: rounding only


def test_state_round_trip_is_json_and_complete():
    c = PpfI(feedforward=True)
    assert_state_round_trip(c, 6)


def test_from_params_names_defaults_and_errors():
    assert PpfI.from_params().get_state() == PpfI().get_state()
    c = PpfI.from_params(KI=1000.0, feedforward=True, ppf_ref=0.0, ff_scale=PPF_FF_SCALE)
    assert (c.KI, c.ff.enabled, c.ppf_ref, c.ff.scale) == (1000.0, True, 0.0, PPF_FF_SCALE)
    with pytest.raises(ValueError, match="ki"):
        PpfI.from_params(ki=1.0)
    with pytest.raises(ValueError, match="ppf_a1 = 0.0"):
        PpfI.from_params(ppf_a1=0.0)
    with pytest.raises(ValueError, match="ppf_ref = inf"):
        PpfI.from_params(ppf_ref=math.inf)
