"""LHOSMC core (no FMI): validation, equality with the linear GFNTSMC, closed loops."""

import math

import numpy as np
import pytest
from test_gfntsmc import H, bench_plant, core_loop, triangle

from nanopos.control.gfntsmc import Gfntsmc
from nanopos.control.lhosmc import Lhosmc
from nanopos.physics.linear import linear_axis
from nanopos.physics.plant import PiezoAxisPlant, PlantParams
from nanopos.studies import analysis


@pytest.mark.parametrize(
    "kw,words",
    [
        (dict(bl=0.0), "bl = 0.0"),
        (dict(k_sw=-1.0), "k_sw = -1.0"),
        (dict(beta=0.0), "beta = 0.0"),
        (dict(phi1=-5.0), "phi1 = -5.0"),
        (dict(design_delay=7), "design_delay = 7"),
        (dict(kf_qw=math.inf), "kf_qw = inf"),
        (dict(alpha=1.0), "unknown Lhosmc parameter"),
    ],
)
def test_validation_names_the_parameter(kw, words):
    with pytest.raises(ValueError) as info:
        Lhosmc.from_params(**kw)
    assert words in str(info.value)


@pytest.mark.parametrize("modes,delay", [(1, 0), (2, 1), (4, 2)])
def test_linear_surface_law_equals_the_linear_gfntsmc(modes, delay):
    """Two implementations of the same linear law: the binomial surface of the LHOSMC (no
    switching) and the GFNTSMC's jet recursion with alpha = 0, phi2 = phi3 = 0."""
    beta, phi1 = 1e-4, 5000.0
    lh = Lhosmc(design_modes=modes, design_delay=delay, beta=beta, phi1=phi1, k_sw=0.0)
    gf = Gfntsmc(design_modes=modes, design_delay=delay, beta=beta, phi1=phi1)._linear_copy()
    rng = np.random.default_rng(modes)
    for _ in range(20):
        z = [float(v) for v in rng.normal(0, 1, lh.n)]
        yd, dyd = float(rng.normal()), float(rng.normal()) / beta
        v1, v2 = lh._law(z, yd, dyd), gf._law(z, yd, dyd)
        # rounding of sums of up to C(9, 4) = 126 times the phase variables' size
        assert v1 == pytest.approx(v2, rel=1e-11, abs=1e-11 * sum(abs(x) for x in z) * 512)


def test_defaults_have_the_tuned_gfntsmc_linear_loop():
    """Same method: the LHOSMC's linear version (slope phi1 + k_sw/bl) is the GFNTSMC's."""
    A1, B1, C1, D1 = Lhosmc().linear_feedback_ss(H)
    A2, B2, C2, D2 = Gfntsmc().linear_feedback_ss(H)
    for m1, m2 in ((A1, A2), (B1, B2), (C1, C2), (D1, D2)):
        assert m1 == pytest.approx(m2, rel=1e-9, abs=1e-9 * np.abs(m2).max())  # probing rounding


@pytest.mark.parametrize("eps", [0.0, 0.20])
def test_closed_loop_is_stable_for_eps(eps):
    assert analysis.analyse(Lhosmc(), linear_axis(eps=eps)).stable
    mx, rms, _ = core_loop(Lhosmc(), PiezoAxisPlant(PlantParams(eps=eps)), periods=3)
    # bounded (a diverging loop hits the 10 V clamp: several um) and settled (+5 nm for corners)
    assert mx.max() < 1.0 and rms[-1] <= rms[-2] * 1.05 + 5e-3


def test_closed_loop_on_the_bench_plant():
    mx, rms, _ = core_loop(Lhosmc(), bench_plant(), periods=3)
    assert mx.max() < 1.0 and rms[-1] <= rms[-2] * 1.05 + 5e-3  # as above


def test_state_round_trip():
    c = Lhosmc()
    for k in range(100):
        yr, dyr = triangle(k * H, 100.0)
        c.step(yr, dyr, 0.3 * yr / 5.0, H)
    st = c.get_state()
    a = [c.step(1.0, 0.0, 0.1, H) for _ in range(20)]
    c.set_state(st)
    assert a == [c.step(1.0, 0.0, 0.1, H) for _ in range(20)]
