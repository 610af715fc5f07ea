"""Inverse Bouc-Wen feedforward: exact inverse on a matching plant copy."""

import math

from nanopos.control.feedforward import InverseBoucWen
from nanopos.physics.hysteresis import BoucWen


def test_inverse_makes_the_true_model_follow_the_target():
    inv = InverseBoucWen()
    true = BoucWen()
    worst = 0.0
    for k in range(4000):
        target = 9.0 * math.sin(2 * math.pi * k / 1000.0) + 0.5 * math.sin(2 * math.pi * k / 37.0)
        u = inv.applied(inv.command(target))
        worst = max(worst, abs(true.apply(u) - target))
    assert worst < 1e-9  # um: Newton stops at 1e-12 relative; a nanometre is the physical scale


def test_clamp_is_followed_by_the_model_copy():
    inv = InverseBoucWen(u_max=2.0)
    assert inv.applied(inv.command(40.0)) == 2.0
    assert inv.bw.u == 2.0
    ref = BoucWen()
    ref.apply(2.0)
    assert inv.h == ref.h
