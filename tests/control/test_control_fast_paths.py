"""The controllers' per-step fast paths equal the reference arithmetic they replace, bit for bit.

The fast paths (straight-line generated kernels of the sliding-mode laws and of the observer,
the inlined exact Bouc-Wen inverse) perform the same floating-point operations in the same
order as the reference code, so every comparison here is exact equality (``==``; the only
admitted difference is the sign of an exact zero, which ``==`` ignores).  Any re-association,
skipped iteration or changed start of the Newton iteration fails these tests.
"""

import random

import numpy as np
import pytest

from nanopos.control._smc import SmcBase, _matvec
from nanopos.control.feedforward import InverseBoucWen, _constants, _move
from nanopos.control.gfntsmc import Gfntsmc
from nanopos.control.lhosmc import Lhosmc
from nanopos.physics.hysteresis import BoucWen, BoucWenParams, bw_inverse, bw_move
from nanopos.physics.plant import PiezoAxisPlant

H = 5e-5
BW_SETS = [
    BoucWenParams(),
    BoucWenParams(3.52, 1.17, 0.66, 0.045),
    BoucWenParams(3.2, 0.0, 0.6, 0.05),
    BoucWenParams(3.2, 1.3, 0.05, 0.6),
]


@pytest.mark.parametrize("p", BW_SETS)
def test_exact_move_equals_bw_move(p):
    rng = random.Random(7)
    c = _constants(p)
    for _ in range(20000):
        h0 = rng.choice([0.0, rng.uniform(-1.1, 1.1) * p.h_bound, rng.uniform(-1e-3, 1e-3)])
        du = rng.choice([0.0, rng.uniform(-20.0, 20.0), rng.uniform(-1e-3, 1e-3)])
        assert _move(h0, du, c) == bw_move(h0, du, p), (h0, du)


@pytest.mark.parametrize("p", BW_SETS)
def test_inverse_and_fused_apply_equal_bw_inverse_and_apply(p):
    rng = random.Random(11)
    inv = InverseBoucWen(p, u_max=10.0)
    for _ in range(5000):
        u0, h0 = rng.uniform(-10.0, 10.0), rng.uniform(-1.0, 1.0) * p.h_bound
        # targets far away (clamped, zero crossings) and next to the current output
        H_t = rng.choice([rng.uniform(-45.0, 45.0), p.d * u0 - h0 + rng.uniform(-1e-3, 1e-3)])
        ref = bw_inverse(BoucWen(p, u0, h0), H_t)
        inv.set_state((u0, h0))
        assert inv.command(H_t) == ref
        bw = BoucWen(p, u0, h0)
        ua_ref = min(max(ref, -10.0), 10.0)
        bw.apply(ua_ref)
        inv.set_state((u0, h0))
        assert inv.command_apply(H_t) == (ref, ua_ref, p.d * ua_ref - bw.h)
        assert tuple(inv.get_state()) == bw.get_state()


def _law_both(ctrl, z, yd, dyd):
    out = []
    for f in (ctrl._law, ctrl._law_ref):
        ctrl.s = [0.0] * 9
        ctrl.ds_last = 0.0
        try:
            v = f(list(z), yd, dyd)
        except ArithmeticError as e:
            v = repr(e)
        out.append((v, list(ctrl.s), ctrl.ds_last))
    return out


GFN_DESIGNS = [
    {},
    {"design_delay": 1},
    {"design_modes": 2},
    {"design_modes": 2, "design_delay": 2},
    {"design_modes": 3, "design_delay": 1},
    {"design_modes": 4, "design_delay": 2},
    {"preset": 1},
]


@pytest.mark.parametrize("kw", GFN_DESIGNS)
def test_gfntsmc_law_kernel_equals_the_jet_law(kw):
    ctrl = Gfntsmc(**kw)
    rng = np.random.default_rng(ctrl.n)
    for i in range(200):
        # phase states from tiny to large (the guard), some exact zeros (singular jet branch)
        z = [float(v) for v in rng.normal(0.0, 10.0 ** rng.uniform(-4, 2), ctrl.n)]
        if i % 10 == 0:
            z[0] = 0.0
        yd = 0.0 if i % 10 == 0 else float(rng.normal(0.0, 5.0))
        dyd = float(rng.normal(0.0, 2000.0))
        fast, ref = _law_both(ctrl, z, yd, dyd)
        assert fast == ref, (z, yd, dyd)


@pytest.mark.parametrize(
    "kw",
    [{}, {"design_delay": 2}, {"design_modes": 2, "design_delay": 2}, {"design_modes": 4, "design_delay": 2}],
)
def test_lhosmc_law_kernel_equals_the_loop_law(kw):
    ctrl = Lhosmc(**kw)
    rng = np.random.default_rng(ctrl.n + 100)
    for _ in range(200):
        z = [float(v) for v in rng.normal(0.0, 10.0 ** rng.uniform(-4, 3), ctrl.n)]
        fast, ref = _law_both(ctrl, z, float(rng.normal(0.0, 5.0)), float(rng.normal(0.0, 2000.0)))
        assert fast == ref


def _check_kernels(ctrl, seed=5):
    rng = np.random.default_rng(seed)
    N, n = ctrl.obs.N, ctrl.n
    for _ in range(100):
        xi = [float(v) for v in rng.normal(0.0, 3.0, N)]
        y, V = float(rng.normal(0.0, 10.0)), float(rng.normal(0.0, 10.0))
        innov = y
        for c, x in zip(ctrl._C, xi, strict=True):
            innov -= c * x
        xf = [x + m * innov for x, m in zip(xi, ctrl._M, strict=True)]
        z = _matvec(ctrl._Fz, xf) if ctrl.delay_steps else xf[:n]
        assert ctrl._pre(xi, y) == (xf, z)
        assert ctrl._post(xf, V) == _matvec(ctrl._F, xf, ctrl._G, V)
        if ctrl.filt.m:
            x = [float(v) for v in rng.normal(0.0, 3.0, ctrl.filt.m)]
            Hs = ctrl._fD * V
            for c, xx in zip(ctrl._fC, x, strict=True):
                Hs += c * xx
            assert ctrl._filt(x, V) == (Hs, _matvec(ctrl._fPhi, x, ctrl._fGam, V))


@pytest.mark.parametrize(
    "cls,kw",
    [
        (Gfntsmc, {}),
        (Gfntsmc, {"preset": 1}),
        (Lhosmc, {}),
        (Lhosmc, {"design_modes": 2, "design_delay": 2, "delay_steps": 0}),
    ],
)
def test_observer_and_filter_kernels_equal_the_list_loops(cls, kw):
    _check_kernels(cls(**kw))


def test_kernels_follow_a_new_step_size():
    """A step of another h rebuilds the observer matrices and their kernels together."""
    ctrl = Gfntsmc()
    F_old = ctrl._F
    ctrl.step(0.5, 100.0, 0.01, 2.5e-5)
    assert ctrl.h == 2.5e-5 and ctrl._F != F_old
    _check_kernels(ctrl, seed=6)


LOOPS = [
    (Gfntsmc, {}),
    (Gfntsmc, {"feedforward": False}),
    (Gfntsmc, {"preset": 1}),
    (Gfntsmc, {"design_modes": 2, "design_delay": 1, "delay_steps": 0}),
    (Lhosmc, {}),
    (Lhosmc, {"design_modes": 2, "design_delay": 2, "delay_steps": 0}),
]


@pytest.mark.parametrize("cls,kw", LOOPS)
def test_generated_step_equals_the_reference_step(cls, kw):
    """The instance's generated step against ``SmcBase.step`` (the kernels-on-lists method)
    on the same closed loop, until the first divergence guard if any (paper preset)."""
    fast, ref = cls(**kw), cls(**kw)
    pf, pr = PiezoAxisPlant(), PiezoAxisPlant()
    for k in range(400):
        t = k * H
        yr, dyr = 10.0 * np.sin(2 * np.pi * 50 * t), 2 * np.pi * 500 * np.cos(2 * np.pi * 50 * t)
        try:
            uf = fast.step(yr, dyr, pf.y_s, H)
        except ArithmeticError as e:
            with pytest.raises(ArithmeticError) as info:
                SmcBase.step(ref, yr, dyr, pr.y_s, H)
            assert str(info.value) == str(e)
            break
        ur = SmcBase.step(ref, yr, dyr, pr.y_s, H)
        assert uf == ur and fast.get_state() == ref.get_state()
        pf.step(uf, 0.0, H)
        pr.step(ur, 0.0, H)


@pytest.mark.parametrize("cls,kw", [(Gfntsmc, {}), (Gfntsmc, {"preset": 1}), (Lhosmc, {})])
def test_cores_with_generated_kernels_pickle_and_continue_identically(cls, kw):
    import pickle

    a = cls(**kw)
    for k in range(5):
        a.step(0.1 * k, 100.0, 0.02 * k, H)
    b = pickle.loads(pickle.dumps(a))
    assert b.get_state() == a.get_state()
    for k in range(5, 10):
        assert b.step(0.1 * k, 100.0, 0.02 * k, H) == a.step(0.1 * k, 100.0, 0.02 * k, H)
