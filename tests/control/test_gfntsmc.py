"""GFNTSMC core (no FMI): the law's maths, validation, state, linear model, closed loops."""

import json
import math
from decimal import Decimal, localcontext

import numpy as np
import pytest

from nanopos.control.gfntsmc import PAPER, Gfntsmc
from nanopos.physics.hysteresis import BoucWenParams
from nanopos.physics.linear import REFERENCE_DELAY, linear_axis
from nanopos.physics.plant import PiezoAxisPlant, PlantParams
from nanopos.studies import analysis

H = 5e-5


# ---- helpers ----------------------------------------------------------------------------------
def triangle(t, f, A=10.0):
    ph = (f * t + 0.25) % 1.0  # starts at 0 going up
    if ph < 0.5:
        return A * (4 * ph - 1), 4 * A * f
    return A * (3 - 4 * ph), -4 * A * f


def bench_plant():
    """Bouc-Wen parameters each off by 10 %, first mode -3 % / +50 % damping, 0.2 mV (1 nm) noise."""
    p = PlantParams(
        bouc_wen=BoucWenParams().with_scale(d=1.1, a1=0.9, a2=1.1, a3=0.9), noise_std=2e-4, noise_seed=3
    ).with_first_mode(-0.03, 0.5)
    return PiezoAxisPlant(p)


def core_loop(ctrl, plant, f=50.0, periods=3, skip=1):
    """In-process loop (no FMI); per-period MAX/RMS errors [um] after `skip` periods, and u."""
    n_per = int(round(1.0 / f / H))
    errs, us = [], []
    for k in range(n_per * periods):
        yr, dyr = triangle(k * H, f)
        u = ctrl.step(yr, dyr, plant.y_s, H)
        assert math.isfinite(u)
        us.append(u)
        plant.step(u, 0.0, H)
        errs.append(plant.y - triangle((k + 1) * H, f)[0])  # y(t_{k+1}) against y_d(t_{k+1})
    e = np.array(errs[skip * n_per :]).reshape(-1, n_per)
    return np.abs(e).max(axis=1), np.sqrt((e**2).mean(axis=1)), np.array(us[skip * n_per :])


# ---- the law: ds_{n-1}/dt equals the reaching law ---------------------------------------------
def _dsign_pow(x: Decimal, r: Decimal) -> Decimal:
    if x == 0:
        return Decimal(0)
    return (abs(x) ** r).copy_sign(x)


def _reaching_check(ctrl, z, yd, dyd):
    """Independent check of Eq. 15 in 200-digit decimal arithmetic: the manifolds are evaluated
    along the polynomial e(tau) = sum e~_k tau^k / k! (k <= n, e~_n from the returned V_c) and
    differentiated by nested central differences (step 1e-12): no jets involved."""
    n, T = ctrl.n, ctrl.T
    V = ctrl._law(list(z), yd, dyd)
    # y~_n - y_d~_n (the latter 0): e~_n from the model with the returned V_c
    en = (V - sum(a * zk for a, zk in zip(ctrl.model.a, z, strict=True))) / ctrl.e_scale
    e = [(z[k] - (yd if k == 0 else (T * dyd if k == 1 else 0.0))) / ctrl.e_scale for k in range(n)]
    e.append(en)
    with localcontext() as cx:
        cx.prec = 200
        D = Decimal
        delta = D("1e-12")  # truncation ~1e-24 per level; roundoff 1e-200 * 1e12^10 = 1e-80
        coef = [D(e[k]) / math.factorial(k) for k in range(n + 1)]
        alpha = D(ctrl.alpha)
        rs = [D(r) for r in ctrl.r]
        memo = {}

        def s(j, m):  # s_j at tau = m*delta
            key = (j, m)
            if key not in memo:
                if j == 0:
                    tau = m * delta
                    v = coef[-1]
                    for c in reversed(coef[:-1]):  # Horner
                        v = v * tau + c
                    memo[key] = v
                else:
                    x = s(j - 1, m)
                    dx = (s(j - 1, m + 1) - s(j - 1, m - 1)) / (2 * delta)
                    memo[key] = x + alpha * _dsign_pow(x, rs[j - 1]) + dx
            return memo[key]

        ds = (s(n - 1, 1) - s(n - 1, -1)) / (2 * delta) / D(T)  # d/dt = (1/T) d/dtau
        sl = s(n - 1, 0)
        phi1, phi2, phi3 = (D(v) for v in ctrl.phi)
        reach = -(phi1 * sl + phi2 * _dsign_pow(sl, D(ctrl.rho1)) + phi3 * _dsign_pow(sl, D(ctrl.rho2)))
        return float(ds), float(reach), float(sl)


@pytest.mark.parametrize("modes,delay", [(1, 0), (1, 1), (2, 1), (3, 0), (4, 2)])
def test_computed_Vc_makes_ds_dt_equal_the_reaching_law(modes, delay):
    rng = np.random.default_rng(modes * 10 + delay)
    ctrl = Gfntsmc(design_modes=modes, design_delay=delay, alpha=0.5, phi1=3000.0, phi2=800.0, phi3=500.0)
    assert ctrl.n == 2 * modes + (0, 1, 2)[delay]
    for _ in range(3):
        # phase variables in scaled time, both signs, sized so that s_j = O(1) (s_j grows about as
        # 2^j z): the fast-terminal terms matter and nothing overflows
        amp = 1.5 / 2.0 ** (ctrl.n - 2)
        z = [float(v) for v in rng.uniform(-amp, amp, ctrl.n)]
        yd, dyd = float(rng.uniform(-amp, amp)), float(rng.uniform(-amp, amp)) / ctrl.T
        ds, reach, sl = _reaching_check(ctrl, z, yd=yd, dyd=dyd)
        assert abs(sl) > 1e-3  # a non-trivial point of the reaching phase
        assert ds == pytest.approx(reach, rel=1e-10)  # the identity is exact: rounding only
        assert ctrl.ds_last == pytest.approx(reach, rel=1e-12)


def test_paper_preset_law_is_exact_too():
    ctrl = Gfntsmc(preset=1)
    assert ctrl.n == 10 and ctrl.r[0] == 129 / 13 and ctrl.r[-1] == 25 / 13
    z = [0.006, -0.003, 0.002, 0.001, -0.0005, 0.0002, 0.0001, -0.0001, 0.00003, 0.00001]
    ds, reach, sl = _reaching_check(ctrl, z, yd=0.001, dyd=1.0)
    assert abs(sl) > 1e-3
    assert ds == pytest.approx(reach, rel=1e-10)


# ---- parameter validation ---------------------------------------------------------------------
@pytest.mark.parametrize(
    "kw,words",
    [
        (dict(p8=24), "p8 = 24"),
        (dict(q8=12), "q8 = 12"),
        (dict(p8=27), "p8/q8 = 27/13"),  # 2.08 is not in (1, 2) for n = 2
        (dict(p8=11), "p8/q8 = 11/13"),  # 0.85 < 1
        (dict(design_modes=2, p7=51), "p7/q7 = 51/13"),  # n = 4: s_0's exponent must lie in (3, 4)
        (dict(alpha=0.0), "alpha = 0.0"),
        (dict(beta=-1e-4), "beta = -0.0001"),
        (dict(phi1=0.0), "phi1 = 0.0"),
        (dict(phi2=-1.0), "phi2 = -1.0"),
        (dict(phi3=math.nan), "phi3 = nan"),
        (dict(lam1=7, lam2=5), "lam1/lam2 = 7/5"),
        (dict(lam3=5, lam4=7), "lam3/lam4 = 5/7"),
        (dict(lam2=4), "lam2 = 4"),
        (dict(preset=2), "preset = 2"),
        (dict(design_modes=5), "design_modes = 5"),
        (dict(design_delay=3), "design_delay = 3"),
        (dict(delay_steps=2), "delay_steps = 2"),
        (dict(kf_r=0.0), "kf_r = 0.0"),
        (dict(e_scale=-1.0), "e_scale = -1.0"),
        (dict(gamma=1.0), "unknown Gfntsmc parameter"),
    ],
)
def test_validation_names_the_violated_constraint(kw, words):
    with pytest.raises(ValueError) as info:
        Gfntsmc.from_params(**kw)
    assert words in str(info.value)


def test_presets():
    t = Gfntsmc()
    assert (t.preset, t.n) == (0, 2)
    p = Gfntsmc.from_params(preset=1, alpha=3.0)  # law parameters are replaced by the published set
    assert p.n == 10 and p.alpha == PAPER["alpha"] == 0.005 and p.beta == 1e-4 and p.phi == (20.0,) * 3
    # the paper model: the RHP zero pair of the Pade numerator is the part not inverted
    zu = p.model.zeros_unstable
    assert len(zu) == 2
    assert np.sort_complex(zu) == pytest.approx(
        np.sort_complex(np.array([3 + 1j * math.sqrt(3), 3 - 1j * math.sqrt(3)]) / REFERENCE_DELAY), rel=1e-9
    )


# ---- state, diagnostics, linear model ---------------------------------------------------------
def test_state_round_trip_is_json_and_complete():
    c = Gfntsmc()
    pl = PiezoAxisPlant()
    for k in range(300):
        yr, dyr = triangle(k * H, 100.0)
        pl.step(c.step(yr, dyr, pl.y_s, H), 0.0, H)
    st = json.loads(json.dumps(c.get_state()))
    ys = [pl.y_s + 1e-3 * math.sin(k) for k in range(50)]
    run1 = [c.step(1.0, 0.0, y, H) for y in ys]
    c.set_state(st)
    run2 = [c.step(1.0, 0.0, y, H) for y in ys]
    assert run1 == run2
    d = c.diagnostics()
    assert sorted(d) == sorted([f"s{j}" for j in range(1, 10)] + ["ds_last"])
    assert d["s1"] != 0.0 and all(d[f"s{j}"] == 0.0 for j in range(2, 10))  # n = 2: only s_1


def test_linear_feedback_ss_reproduces_the_linear_law():
    c = Gfntsmc()
    A, B, C, D = c.linear_feedback_ss(H)
    lin = c._linear_copy()
    rng = np.random.default_rng(2)
    x = np.zeros(A.shape[0])
    for _ in range(400):
        ys = rng.normal(0, 0.05)
        u_lti = float(C[0] @ x + D[0, 0] * ys)
        x = A @ x + B[:, 0] * ys
        u = lin.step(0.0, 0.0, ys, H)
        assert u == pytest.approx(u_lti, rel=1e-8, abs=1e-10)  # probes of 1e-6: rounding only


def test_tuned_linear_version_is_stable_with_margins_on_every_standard_plant():
    c = Gfntsmc()
    for label, ax in analysis.standard_plants().items():
        r = analysis.analyse(c, ax, label)
        assert r.stable, label
        assert r.gm_up > 1.5 and r.pm > 25.0, (label, r.gm_up, r.pm)  # the design targets (docs)


def test_paper_preset_linear_version_has_no_feedback_stiffness():
    r = analysis.analyse(Gfntsmc(preset=1), linear_axis(), "nominal")
    # |1 + L| = 1 within 1 %: the published law attenuates nothing at 1 or 50 Hz
    assert abs(r.stiff_1hz - 1.0) < 0.01 and abs(r.stiff_50hz - 1.0) < 0.01


# ---- closed loops with the plant core ---------------------------------------------------------
@pytest.mark.parametrize("eps", [0.0, 0.05, 0.10, 0.20])
def test_tuned_closed_loop_is_stable_for_eps(eps):
    r = analysis.analyse(Gfntsmc(), linear_axis(eps=eps), f"eps {eps}")
    assert r.stable  # the analysis says so; the nonlinear loop must agree
    mx, rms, _ = core_loop(Gfntsmc(), PiezoAxisPlant(PlantParams(eps=eps)), periods=3)
    # bounded: a diverging loop runs into the +/-10 V clamp (errors of several um)
    assert mx.max() < 1.0
    # settled: the last period is not worse than the one before (+ 5 nm for the corner transients)
    assert rms[-1] <= rms[-2] * 1.05 + 5e-3


def test_tuned_closed_loop_on_the_bench_plant():
    mx, rms, _ = core_loop(Gfntsmc(), bench_plant(), periods=3)
    assert mx.max() < 1.0 and rms[-1] <= rms[-2] * 1.05 + 5e-3  # as above


@pytest.mark.parametrize("plant", ["nominal", "bench"])
def test_tuned_u_has_under_1_percent_of_its_energy_above_5_kHz(plant):
    """Measure: one-sided periodogram of u over 2 whole periods of the 50 Hz triangle after 1
    period of transient (no window: whole periods, so no leakage), DC removed; energy above
    5 kHz divided by the energy above 0 Hz."""
    pl = PiezoAxisPlant() if plant == "nominal" else bench_plant()
    _, _, u = core_loop(Gfntsmc(), pl, periods=3, skip=1)
    U = np.fft.rfft(u - u.mean())
    f = np.fft.rfftfreq(len(u), H)
    E = np.abs(U) ** 2
    frac = E[f > 5000.0].sum() / E[f > 0].sum()
    assert frac < 0.01, frac


def test_paper_preset_trips_the_divergence_guard_instead_of_emitting_nan():
    c = Gfntsmc(preset=1)
    pl = PiezoAxisPlant()
    with pytest.raises(ArithmeticError, match="divergence guard"):
        for k in range(2000):
            yr, dyr = triangle(k * H, 50.0)
            u = c.step(yr, dyr, pl.y_s, H)
            assert math.isfinite(u)
            pl.step(u, 0.0, H)


def test_stable_inversion_of_the_paper_model():
    """1/B~ is a stable filter with B~(0) = B(0), and a held V settles to V / B(0)."""
    from nanopos.control.observer import InverseFilter

    c = Gfntsmc(preset=1)
    m = c.model
    assert m.btil[0] == pytest.approx(m.b[0], rel=1e-12)
    assert np.all(np.roots(m.btil[::-1]).real < 0)
    f = InverseFilter(m.btil, H / c.T)
    assert max(abs(np.linalg.eigvals(f.Phi))) < 1.0
    x = [0.0] * f.m
    for _ in range(4000):  # 0.2 s: the slowest filter pole (the 2.15 kHz zero, zeta 0.03) has settled
        Hk = f.output(np.array(x), 1.0)
        x = list(f.update(np.array(x), 1.0))
    assert Hk == pytest.approx(1.0 / m.b[0], rel=1e-9)


def test_observer_phase_variables_converge_on_a_plant_equal_to_the_design_model():
    """Plant = the n = 2 design model exactly (one mode, no delay, no hysteresis, no noise),
    feedforward off, delay_steps = 0: the Kalman estimate of (y, T y') at t_k converges to the
    plant's true values (from its modal state), so the law runs on the true phase variables."""
    import cmath

    from nanopos.physics.linear import REFERENCE_MODES

    c = Gfntsmc(delay_steps=0, feedforward=False)
    pl = PiezoAxisPlant(PlantParams(modes=REFERENCE_MODES[:1], tau=0.0, hysteresis=False))
    lam, gam, cc = pl.linear.modal_step(H)
    lc = [cmath.log(v) / H for v in lam]  # continuous modal eigenvalues
    b = [g * l / (v - 1.0) for g, l, v in zip(gam, lc, lam, strict=True)]
    assert abs(sum((ci * bi).real for ci, bi in zip(cc, b, strict=True))) < 1e-6  # CB = 0: rel. degree 2
    for _ in range(20):  # the plant moves before the controller starts: the filter must find it
        pl.step(1.0, 0.0, H)
    errs, sizes = [], []
    for k in range(1200):
        yr, dyr = triangle(k * H, 100.0)
        y_true = sum((ci * zi).real for ci, zi in zip(cc, pl.z, strict=True))
        dy_true = sum((ci * li * zi).real for ci, li, zi in zip(cc, lc, pl.z, strict=True))
        u = c.step(yr, dyr, pl.y_s, H)
        errs.append(max(abs(c.z[0] - y_true), abs(c.z[1] - c.T * dy_true)))
        sizes.append(max(abs(y_true), abs(c.T * dy_true)))
        pl.step(u, 0.0, H)
    assert max(sizes) > 5.0  # it tracks the +/-10 um triangle
    # the estimation error decays geometrically (observer |z| <= 0.83); after 40 ms only rounding
    # of um-size signals through a few hundred steps is left
    assert max(errs[-400:]) < 1e-9 * max(sizes)
    assert max(errs[:5]) > 1e-3  # it did start wrong (the initial state is unknown to the filter)
