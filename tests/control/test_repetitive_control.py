"""GFNTSMC's optional repetitive control (rc_period > 0; default off; control/gfntsmc.py):
off leaves the controller bit for bit as it was; the update is the documented recursion;
the tables round-trip through the state and a pickle; bad values are refused with the
parameter named; the convergence factor of studies.rc_study predicts which designs learn
and which diverge; and on the eps = 20 % plant the learning removes what the law and the
integral action leave."""

import math
import pickle

import numpy as np
import pytest
from core_loops import assert_fmu_equals_core, closed_loop_u

from nanopos.control.gfntsmc import RC_DEFAULTS, RC_MAX, RC_WATCH, Gfntsmc, rc_taps
from nanopos.studies import rc_study
from nanopos.studies.fair_study import run_triangle

H = 5e-5
F = 50.0
RC = {"rc_period": 1.0 / F}
F_LOOP = F


def _loop(ctrl, n=2000, f=F_LOOP, seed=4, eps=0.0):
    return closed_loop_u(ctrl, n, f, seed, eps)


def test_off_is_bit_for_bit_the_published_law():
    np.testing.assert_array_equal(_loop(Gfntsmc()), _loop(Gfntsmc(rc_period=0.0, rc_gain=1.5)))
    assert not hasattr(Gfntsmc(), "_inner")


def test_taps_are_the_normalised_binomials():
    assert rc_taps(0) == (1.0,)
    assert rc_taps(1) == (0.25, 0.5, 0.25)
    for K in (4, 32, 128):
        w = np.array(rc_taps(K))
        assert len(w) == 2 * K + 1 and abs(w.sum() - 1.0) < 1e-14 and np.all(w == w[::-1])


def test_the_update_is_the_documented_recursion():
    # an independent re-implementation of the docstring's recursion, fed the same errors: a
    # reference periodic with rc_period (random samples repeated), learning from step N + m on,
    # and no error added from a step with |e| > rc_e_max or |u| >= u_max.  The measurement
    # repeats too (open loop): every period's e^2 sums to the first's exactly, so the watch
    # (test below) never switches the learning off here
    c = Gfntsmc(**RC, rc_order=2, rc_lead=3, rc_gain=0.6, rc_e_max=1.5)
    N, m, K, g = c._rc_n, 3, 2, 0.6
    assert N == 400
    cc, R = np.zeros(N), np.zeros(N)
    w = np.array(rc_taps(K))
    rng = np.random.default_rng(1)
    Y, Ys = rng.normal(size=N), 0.2 * rng.normal(size=N)
    gated = learned = 0
    for k in range(4 * N + 7):
        y_ref, y_s = float(Y[k % N]), float(Ys[k % N])
        e = y_ref - c.sensor_gain * y_s
        u = c.step(y_ref, 0.0, y_s, H)
        if k >= N + m:
            j = (k - m) % N
            ok = abs(e) <= 1.5 and abs(u) < c.u_max
            R[j] = cc[j] + g * e if ok else cc[j]
            cc[(j - K) % N] = float(np.dot(w, R[(j - 2 * K + np.arange(2 * K + 1)) % N]))
            gated += not ok
            learned += ok
        if k % 97 == 0:
            np.testing.assert_allclose(c.rc_c, cc, rtol=1e-13, atol=1e-13)
        if k < N + m:
            assert not any(c.rc_c)  # one whole period of the reference first
    np.testing.assert_allclose(c.rc_c, cc, rtol=1e-13, atol=1e-13)
    assert np.count_nonzero(cc) > N // 2
    assert gated > 100 and learned > 100  # both branches taken
    assert not c.rc_off


def test_the_watch_switches_learning_off_once_a_period_is_worse_than_the_second():
    c = Gfntsmc(**RC)
    N = c._rc_n
    Y = np.sin(np.arange(N) * 2 * np.pi / N)
    second = 0.0
    for k in range(3 * N):  # three periods of the same error: learning on, tables filling
        e = 0.1 * Y[k % N]
        c.step(float(Y[k % N]), 0.0, float((Y[k % N] - e) / c.sensor_gain), H)
        second += e * e if N <= k < 2 * N else 0.0
    assert any(c.rc_c) and not c.rc_off
    acc = prev = 0.0
    for k in range(3 * N, 4 * N):  # the error x 2.5, its sum of squares x 6.25: past RC_WATCH x the second
        e = 0.25 * Y[k % N]
        c.step(float(Y[k % N]), 0.0, float((Y[k % N] - e) / c.sensor_gain), H)
        prev, acc = acc, acc + e * e
        if c.rc_off:
            break
    assert c.rc_off and not any(c.rc_c) and not any(c.rc_r)
    assert prev <= RC_WATCH * second < acc  # off at the first step whose running sum passes it
    for j in range(k + 1, k + 41):  # the reference goes on repeating: off, nothing is learned
        c.step(float(Y[j % N]), 0.0, 0.0, H)
    assert c.rc_off and not any(c.rc_c)
    c.step(5.0, 0.0, 0.0, H)  # a reference that does not repeat restarts the tables, and the watch
    assert not c.rc_off and c.rc_k == 1


def test_a_reference_that_does_not_repeat_drops_the_tables():
    c = Gfntsmc(**RC)
    N = c._rc_n
    Y = np.sin(np.arange(N) * 2 * np.pi / N)
    for k in range(3 * N):
        c.step(float(Y[k % N]), 0.0, 0.0, H)
    assert any(c.rc_c) and c.rc_k == N + c.rc_lead
    st = c.get_state()
    c.step(float(Y[(3 * N) % N]) + 0.011, 0.0, 0.0, H)  # beyond rc_ref_tol = 0.01 um
    assert not any(c.rc_c) and not any(c.rc_r) and c.rc_k == 1 and c.rc_p == 1
    c.set_state(st)
    c.step(float(Y[(3 * N) % N]) + 0.009, 0.0, 0.0, H)  # within: the tables are kept
    assert any(c.rc_c) and c.rc_k == N + c.rc_lead


@pytest.mark.parametrize(
    "f,near",
    [
        (150.0, "150.376 Hz (133 samples) or 149.254 Hz (134 samples)"),
        (75.0, "75.188 Hz (266 samples) or 74.9064 Hz (267 samples)"),
    ],
)
def test_a_period_between_two_samples_is_refused_naming_the_nearest(f, near):
    with pytest.raises(
        ValueError, match=r"rc_period = .* s is 133\.3333 samples" if f == 150.0 else r"is 266\.6667 samples"
    ) as ei:
        Gfntsmc(rc_period=1.0 / f)
    assert near in str(ei.value)
    assert Gfntsmc(rc_period=133 * H)._rc_n == 133  # 150.376 Hz has a table


def test_state_and_pickle_round_trip_include_the_tables():
    c = Gfntsmc(**RC)
    _loop(c, 900)
    st = c.get_state()
    assert any(st["rc"]["c"]) and st["rc"]["p"] == 900 % 400
    a = [c.step(1.0, 0.0, 0.19, H) for _ in range(50)]
    c.set_state(st)
    assert [c.step(1.0, 0.0, 0.19, H) for _ in range(50)] == a
    c.set_state(st)
    d = pickle.loads(pickle.dumps(c))
    assert [d.step(1.0, 0.0, 0.19, H) for _ in range(50)] == a


@pytest.mark.parametrize(
    "params,needle",
    [
        ({"rc_gain": 0.0}, "rc_gain"),
        ({"rc_gain": 2.0}, "rc_gain"),
        ({"rc_lead": -1}, "rc_lead"),
        ({"rc_lead": 65}, "rc_lead"),
        ({"rc_order": 129}, "rc_order"),
        ({"rc_period": -0.01}, "rc_period"),
        ({"rc_period": 1.0}, "rc_period = 1.0 s is 20000 samples"),  # longer than RC_MAX
        (
            {"rc_period": 0.01, "rc_order": 128},
            "rc_period = 0.01 s is 200 samples",
        ),  # shorter than the filter
    ],
)
def test_bad_values_are_refused_naming_the_parameter(params, needle):
    with pytest.raises(ValueError, match=needle):
        Gfntsmc(**{**RC, **params})


def test_longest_period_is_accepted():
    assert Gfntsmc(rc_period=RC_MAX * H)._rc_n == RC_MAX


def test_a_new_rate_restarts_the_tables_and_ulp_jitter_does_not():
    from nanopos.physics.reference import ScanReference

    c = Gfntsmc(**RC)
    _loop(c, 500)
    assert any(c.rc_c)
    ref = ScanReference(frequency=F_LOOP)
    for k in range(500):
        ref.step(k * H, H)
    hj = 501 * H - 500 * H  # ulp-level jitter: the same step, tables kept
    c.step(ref.y_ref, ref.dy_ref, ref.y_ref / c.sensor_gain, hj)  # the reference goes on repeating, e = 0
    assert any(c.rc_c) and c._rc_n == 400
    c.step(0.0, 0.0, 0.0, 2 * H)  # another rate: 200 samples per period, learning restarts
    assert c._rc_n == 200 and not any(c.rc_c[:150])


def test_convergence_factor_predicts_learning_and_divergence():
    # rho = |Q| |1 - gamma z^m T| from the measured learning response, exact plant.
    # The default design has rho < 1 everywhere and its error settles; (order 1, lead 3,
    # gain 0.5) has rho > 1 near 2.4 kHz (measured 1.19) and its error grows by two decades
    # until the clamp bounds it.
    f = rc_study.probe_frequencies(n=24)
    T = rc_study.learning_response({}, {}, f)
    d = RC_DEFAULTS
    assert rc_study.rho(T, f, d["rc_gain"], d["rc_lead"], d["rc_order"]).max() < 0.9
    assert rc_study.rho(T, f, 0.5, 3, 1).max() > 1.05

    def per_period(**rc):
        r = run_triangle(
            "GfntsmcController", {"feedforward": True, **RC, **rc}, {}, F, transient_periods=27, keep=True
        )["result"]
        e = r["plant.y"] - r["ref.y_ref"]
        return np.sqrt(np.mean(e[: 30 * 400].reshape(30, 400) ** 2, axis=1))

    good = per_period()
    assert good[-1] < 0.5 * good[0] and abs(good[-1] / good[-5] - 1.0) < 0.02
    bad = per_period(rc_gain=0.5, rc_lead=3, rc_order=1)
    law = per_period(rc_period=0.0)
    # unwatched it grew from ~24 nm (period 3) to micrometres (the clamp and the power terms
    # bound it); the watch (RC_WATCH) sees a period worse than the law's own, drops the
    # tables and leaves the law alone: the error ends where the law's is
    assert bad.max() > 1.2 * law[3:].max()  # it did start to run away
    assert abs(bad[-5:].mean() / law[-5:].mean() - 1.0) < 0.05


def test_learning_holds_the_error_over_eps_where_the_law_and_the_integrator_do_not():
    # exact plant, 50 Hz, 10 periods to learn then 3 measured (experiments/robust_rc.py):
    # measured RMS law 28.2 / 132 nm, ki 28 / 72 nm, rc 14.1 / 13.5 nm at eps 0 / 20 %
    # (rc_lead 3; rc_lead 2 gave 12.9 / 12.8 nm but diverges on the bench at 150 Hz, below).
    # Bounds: rc within 10 % over eps and below 0.55 of the law's nominal error (measured
    # 0.50); the integral action still more than 2x apart (what it cannot reach).
    def rms(eps, **ctrl):
        r = run_triangle(
            "GfntsmcController", {"feedforward": True, **ctrl}, {"eps": eps}, F, transient_periods=10
        )
        assert r["status"] == "ok"
        return r["rms"]

    law0 = rms(0.0)
    rc0, rc20 = rms(0.0, **RC), rms(0.2, **RC)
    assert abs(rc20 / rc0 - 1.0) < 0.10 and rc0 < 0.55 * law0
    assert rms(0.2, ki_e=2 * math.pi * 100) > 2.0 * rms(0.0, ki_e=2 * math.pi * 100)


@pytest.mark.fmu
def test_fmu_bit_for_bit_with_the_core(fmu_dir):
    params = {**RC, "rc_order": 3}
    assert_fmu_equals_core(fmu_dir / "GfntsmcController.fmu", Gfntsmc.from_params(**params), params, 1000, F)


N150 = 133  # 150.376 Hz at 20 kHz (150 Hz itself is 133.33 samples and refused)


def bench_150_error(step, seed: int, periods: int = 8) -> np.ndarray:
    """e = y_ref - y over ``periods`` periods of a 10 um, 150.376 Hz triangle on the bench plant
    (quantisation, amplifier limits, sensor noise seed ``seed``); ``step(y_ref, dy_ref, y_s)``
    returns the command."""
    from test_gfntsmc import triangle

    from nanopos.physics import bench
    from nanopos.physics.plant import PiezoAxisPlant

    f = 1.0 / (N150 * H)
    plant = PiezoAxisPlant.from_params(**{**bench.BENCH, "noise_seed": seed})
    e = []
    for k in range(periods * N150):
        yr, dyr = triangle(k * H, f)
        e.append(yr - plant.y)
        plant.step(step(yr, dyr, plant.y_s), 0.0, H)
    return np.array(e)


def rms_last(e: np.ndarray, periods: int = 3) -> float:
    return float(np.sqrt(np.mean(e[-periods * N150 :] ** 2)))


@pytest.mark.parametrize("seed", [1, 2])
def test_bench_at_150_hz_stays_bounded(seed):
    # the law alone: 1.36 um RMS there.  With rc_lead 2 the learning did not converge on this
    # loop (the amplifier's bandwidth and current limit add lag) and the first table played
    # already kicked the law out of its small basin: 60 um RMS by the fifth period, before any
    # watch on e could see it.  The default (rc_lead 3) converges there: 0.14-0.15 um.
    def run(**rc):
        c = Gfntsmc(**rc)
        return rms_last(bench_150_error(lambda yr, dyr, ys: c.step(yr, dyr, ys, H), seed))

    law = run()
    rc = run(rc_period=N150 * H)
    assert 1.2 < law < 1.5
    assert rc < 0.25 * law
    assert run(rc_period=N150 * H, rc_lead=2) > 10.0 * law  # what the default no longer does
