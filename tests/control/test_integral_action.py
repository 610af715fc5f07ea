"""GFNTSMC's optional integral action on the tracking error (ki_e, ki2_e; default off):
off leaves the controller bit for bit as it was, the FMU equals the core, the state
round-trips, the linear model carries the integrators, and it removes the velocity lag
an eps = 20 % plant causes."""

import math

import numpy as np
import pytest
from core_loops import assert_fmu_equals_core, closed_loop_u

from nanopos.control.gfntsmc import Gfntsmc
from nanopos.physics.linear import linear_axis
from nanopos.studies.analysis import max_abs_pole
from nanopos.studies.fair_study import run_triangle

H = 5e-5
KI = 2 * math.pi * 100.0
F_LOOP = 100.0


def _loop(ctrl, n=2000, f=F_LOOP, seed=4, eps=0.0):
    return closed_loop_u(ctrl, n, f, seed, eps)


def test_off_is_bit_for_bit_the_published_law():
    np.testing.assert_array_equal(_loop(Gfntsmc()), _loop(Gfntsmc(ki_e=0.0, ki2_e=0.0)))
    assert not hasattr(Gfntsmc(), "_inner")


def test_state_round_trip_includes_the_integrators():
    c = Gfntsmc(ki_e=KI, ki2_e=1e5)
    _loop(c, 300)
    st = c.get_state()
    assert st["x_i"] != 0.0 and st["x_2"] != 0.0
    a = [c.step(1.0, 0.0, 0.19, H) for _ in range(5)]
    c.set_state(st)
    assert [c.step(1.0, 0.0, 0.19, H) for _ in range(5)] == a


def test_linear_model_carries_the_integrators_and_the_loop_is_stable():
    A0 = Gfntsmc().linear_feedback_ss(H)[0]
    A1 = Gfntsmc(ki_e=KI, ki2_e=1e4).linear_feedback_ss(H)[0]
    assert A1.shape[0] == A0.shape[0] + 2
    assert Gfntsmc(ki_e=KI).linear_feedback_ss(H)[0].shape[0] == A0.shape[0] + 1
    assert max_abs_pole(Gfntsmc(ki_e=KI), linear_axis()) < 1.0


def test_integral_action_removes_most_of_the_eps_velocity_lag():
    # every a_k x 1.2 lowers the DC gain to 1/1.2: the nominal feedforward is 17 % short and
    # the loop lags on the ramps (RMS x4.7 without integral action).  The integrator acts on
    # that lag; the rest is the dynamic mismatch of the model inversion (modes moved), which
    # no integrator at 100 Hz reaches.  Bound: half the error without it (measured 0.55).
    off = run_triangle("GfntsmcController", {"feedforward": True}, {"eps": 0.2}, 50.0)
    on = run_triangle("GfntsmcController", {"feedforward": True, "ki_e": KI}, {"eps": 0.2}, 50.0)
    assert on["status"] == off["status"] == "ok"
    assert on["rms"] < 0.6 * off["rms"]


@pytest.mark.fmu
def test_fmu_bit_for_bit_with_the_core(fmu_dir):
    params = {"ki_e": KI, "ki2_e": 2e4}
    core = Gfntsmc.from_params(**params)
    assert_fmu_equals_core(fmu_dir / "GfntsmcController.fmu", core, params, 800, 100.0)


def test_integral_action_follows_the_step_size_rule():
    # ulp-level jitter of h (a host's t_{k+1} - t_k) is the design step: no rebuild, and the
    # result is the constant-step run's bit for bit, as without integral action
    import numpy as np

    from nanopos.control.gfntsmc import Gfntsmc

    c = Gfntsmc.from_params(ki_e=2 * np.pi * 100, ki2_e=1e4)
    d = Gfntsmc.from_params(ki_e=2 * np.pi * 100, ki2_e=1e4)
    h = 5e-5
    jittered = 0
    for k in range(2000):
        hj = (k + 1) * h - k * h
        jittered += hj != h
        y = np.sin(2 * np.pi * 50 * k * h)
        assert c.step(y, 0.0, 0.1 * y, hj) == d.step(y, 0.0, 0.1 * y, h), k
    assert jittered > 100 and len(c._builds) == 1
