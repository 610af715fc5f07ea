"""Bench effects of PiezoAxis (physics/bench.py B1-B7): off by default, each formula against
an independent computation, the FMU bit for bit with the core."""

import math

import numpy as np
import pytest

from nanopos.physics import bench
from nanopos.physics.plant import PiezoAxisPlant

H = 5e-5


def _drive(plant, u, dist=None):
    out = []
    for k, uk in enumerate(u):
        plant.step(float(uk), 0.0 if dist is None else float(dist[k]), H)
        out.append((plant.y, plant.y_s, plant.H))
    return np.array(out)


def test_defaults_leave_the_plant_bit_for_bit_unchanged():
    # explicit "off" values must take the same path as the old plant: equal to the last bit
    rng = np.random.default_rng(3)
    u = np.cumsum(rng.normal(0, 0.8, 3000)).clip(-12, 12)
    a = PiezoAxisPlant.from_params(noise_std=2e-4, noise_seed=4)
    b = PiezoAxisPlant.from_params(noise_std=2e-4, noise_seed=4, **bench.BENCH_DEFAULTS)
    assert not b.bench_on
    np.testing.assert_array_equal(_drive(a, u), _drive(b, u))
    # c_stack alone only reports the current: the displacement stays the same to the bit
    c = PiezoAxisPlant.from_params(noise_std=2e-4, noise_seed=4, c_stack=1e-6)
    assert c.bench_on
    np.testing.assert_array_equal(
        _drive(PiezoAxisPlant.from_params(noise_std=2e-4, noise_seed=4), u), _drive(c, u)
    )


def _fine(v0, u, h, w, r, n=200000):
    """Independent solution of dv/dt = sat_r(w (u - v)): exact sub-steps of the saturated
    and linear regimes on a fine grid (error O(h/n))."""
    dt = h / n
    v, acc = v0, 0.0
    for _ in range(n):
        rate = w * (u - v) if w > 0 else (math.copysign(math.inf, u - v) if u != v else 0.0)
        if abs(rate) > r:
            vn = v + math.copysign(r, rate) * dt
            if w == 0 and (vn - u) * (v - u) < 0:
                vn = u
            acc += (v + vn) / 2 * dt
        elif w > 0:
            E = math.exp(-w * dt)
            vn = u - (u - v) * E
            acc += u * dt - (u - v) * (1 - E) / w
        else:
            vn = u
            acc += u * dt
        v = vn
    return v, acc / h


@pytest.mark.parametrize(
    "v0,u,w,r",
    [
        (0.0, 0.01, 2 * math.pi * 20e3, 1e4),  # small: linear from the start
        (0.0, 5.0, 2 * math.pi * 20e3, 1e4),  # large: rate limited the whole step
        (0.0, 0.6, 2 * math.pi * 20e3, 1e4),  # ramp, then the lag within the step
        (1.0, -0.2, 2 * math.pi * 5e3, 3e4),  # downwards, ramp then lag
        (0.0, 0.3, 0.0, 1e4),  # no lag: ramp reaches u inside the step
        (0.0, 3.0, 0.0, 1e4),  # no lag: ramp the whole step
        (0.2, -0.1, 2 * math.pi * 20e3, math.inf),  # no rate limit
    ],
)
def test_amplifier_step_matches_a_fine_integration(v0, u, w, r):
    v1, m, _ = bench.amplifier_step(v0, u, H, w, r)
    fv, fm = _fine(v0, u, H, w, r)
    # the fine grid is first-order accurate in the one sub-step where the regime switches:
    # its error is below r*dt = r*h/2e5 (<= 1.5e-5 V here) plus rounding
    tol = (0.0 if not math.isfinite(r) else r * H / 2e5) + 1e-12
    assert abs(v1 - fv) <= tol + 1e-12
    assert abs(m - fm) <= tol + 1e-12


def test_rate_limit_and_current():
    r = bench.rate_limit(150e6, 0.3, 1.6e-6, 20.0)
    assert r == pytest.approx(0.3 / 1.6e-6 / 20.0, rel=1e-15)  # the current limit is the lower one
    assert bench.rate_limit(0.0, 0.0, 1e-6, 20.0) == math.inf
    assert bench.rate_limit(100.0, 0.0, 0.0, 20.0) == 5.0
    # "limited" counts slew saturation only: at the limit for the whole step
    w = 2 * math.pi * 20e3
    assert bench.amplifier_step(0.0, 0.4, H, w, 1e4)[2] == 0  # ramp 32 us, then the lag
    assert bench.amplifier_step(0.0, 5.0, H, w, 1e4)[2] == 1  # at the limit all step long
    assert bench.amplifier_step(0.0, 0.3, H, 0.0, 1e4)[2] == 0  # reaches u inside the step
    p = PiezoAxisPlant.from_params(amp_i_max=0.3, c_stack=1.6e-6, hysteresis=False)
    p.step(8.0, 0.0, H)  # an 8 V step would need 0.3 A * 8/0.47 ~ 5 A
    assert p.i_amp == pytest.approx(0.3, rel=1e-12)
    assert p.limited == 1
    assert p.v_amp == pytest.approx(r * H, rel=1e-12)
    # the limit lets go once v reaches u (no lag: it holds u exactly)
    for _ in range(30):
        p.step(8.0, 0.0, H)
    assert p.v_amp == 8.0 and p.i_amp == 0.0


def test_quantisation_is_round_half_up_on_the_grid():
    q = 2 * 10.0 / 2**16
    assert bench.quantise(0.5 * q, q) == q
    assert bench.quantise(-0.5 * q, q) == 0.0
    assert bench.quantise(0.49 * q, q) == 0.0
    p = PiezoAxisPlant.from_params(dac_bits=16, adc_bits=12, hysteresis=False)
    qa = 20.0 / 2**12
    for u in np.linspace(-3, 3, 37):
        p.step(float(u), 0.0, H)
        assert p.u_applied == pytest.approx(round(p.u_applied / q) * q, abs=1e-15)
        assert abs(p.y_s / qa - round(p.y_s / qa)) < 1e-9


def test_creep_and_gain_error_set_the_dc_gain():
    # H held constant: y -> (1 + gain_error)(1 + creep_gain) d u, the creep with time constant tau
    p = PiezoAxisPlant.from_params(hysteresis=False, creep_gain=0.02, creep_tau=0.05, gain_error=0.05)
    n = int(0.6 / H)
    y = _drive(p, np.full(n, 1.0))[:, 0]
    d = 3.2
    # at 0.6 s exp(-12) of the creep is left (2e-7 relative); the first mode's ringing
    # (decay 2 pi 716 * 0.02 = 90 /s) is exp(-54) of the step
    assert y[-1] == pytest.approx(1.05 * 1.02 * d, rel=1e-6)
    # at t = 2 tau the creep has reached 1 - exp(-2) of its share; the ringing is exp(-9) = 1.2e-4
    # of the step there, so 3e-4 relative is its bound with margin
    k = int(0.1 / H)
    expect = 1.05 * d * (1 + 0.02 * (1 - math.exp(-2.0)))
    assert y[k - 1] == pytest.approx(expect, rel=3e-4)
    assert y[k - 1] != pytest.approx(1.05 * 1.02 * d, rel=3e-4)  # the creep is still visible


def test_noise_density_gives_the_stated_rms():
    p = PiezoAxisPlant.from_params(noise_density=2e-5, sensor_bw=10e3, noise_seed=7)
    ys = _drive(p, np.zeros(40000))[:, 1]
    sig = 2e-5 * math.sqrt(math.pi * 10e3 / 2) / 5.0
    # 40000 independent draws: the sample std is within 4 / sqrt(2 N) = 1.4 % of sigma
    assert np.std(ys) == pytest.approx(sig, rel=0.014)


def test_sensor_bandwidth_is_a_first_order_lag():
    p = PiezoAxisPlant.from_params(sensor_bw=1e3, hysteresis=False, tau=0.0)
    a = math.exp(-2 * math.pi * 1e3 * H)
    yf = 0.0
    for _ in range(200):
        p.step(0.5, 0.0, H)
        yf = a * yf + (1 - a) * p.y
        assert p.y_s == pytest.approx(yf / 5.0, rel=1e-12, abs=1e-15)


def test_bad_bench_parameters_are_named():
    for kw, name in (
        ({"dac_bits": 40}, "dac_bits"),
        ({"amp_bw": -1.0}, "amp_bw"),
        ({"gain_error": -1.0}, "gain_error"),
        ({"c_stack": float("nan")}, "c_stack"),
    ):
        with pytest.raises(ValueError, match=name):
            PiezoAxisPlant.from_params(**kw)


def test_bench_preset_runs_and_limits_act_on_a_corner():
    p = PiezoAxisPlant.from_params(**bench.BENCH)
    for _ in range(100):
        p.step(0.0, 0.0, H)
    p.step(5.0, 0.0, H)  # a 5 V jump: 100 V across the stack in one step
    assert p.limited == 1 and abs(p.i_amp) <= 0.3 * (1 + 1e-12)


def test_ensemble_is_seeded_and_spreads():
    a, b = bench.ensemble(6, seed=2), bench.ensemble(6, seed=2)
    assert a == b and a[0] == bench.BENCH
    assert len({m["noise_seed"] for m in a}) == 6
    assert all(-0.1 <= m["gain_error"] <= 0.1 for m in a[1:])
    for m in a:
        PiezoAxisPlant.from_params(**m)  # every member is a valid plant


@pytest.mark.fmu
def test_fmu_bit_for_bit_with_the_core_on_the_bench_preset(fmu_dir):
    from nanopos.cosim.fmi_host import FmuInstance

    rng = np.random.default_rng(5)
    u = np.cumsum(rng.normal(0, 0.6, 1500)).clip(-12, 12)
    core = PiezoAxisPlant.from_params(**bench.BENCH)
    with FmuInstance(fmu_dir / "PiezoAxis.fmu", "bench", dict(bench.BENCH)) as f:
        for k in range(1500):
            f.set("u", float(u[k]))
            f.do_step(k * H, H)
            core.step(float(u[k]), 0.0, H)
            for name in ("y", "y_s", "H", "v_amp", "i_amp"):
                assert f.get(name) == getattr(core, name), (k, name)
        assert f.get("limited") == core.limited > 0


def test_scenario_preset_applies_under_explicit_params(tmp_path):
    from nanopos.experiments.scenario import ScenarioError, load_scenario

    sc = load_scenario("scenarios/tracking_bench.toml")
    _, p = sc.cases[0].components["plant"]
    assert p == bench.BENCH
    txt = open("scenarios/tracking_bench.toml").read()
    f = tmp_path / "s.toml"
    f.write_text(txt.replace('param_set = "bench"', 'param_set = "bench"\nparams = { amp_i_max = 0.0 }'))
    _, p = load_scenario(f).cases[0].components["plant"]
    assert p["amp_i_max"] == 0.0 and p["c_stack"] == bench.BENCH["c_stack"]
    f.write_text(txt.replace('param_set = "bench"', 'param_set = "bnch"'))
    with pytest.raises(
        ScenarioError, match=r"components.plant.param_set = 'bnch'.*known: \['bench', 'exact', 'mismatch'\]"
    ):
        load_scenario(f)
