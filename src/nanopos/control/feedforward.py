"""Inverse Bouc-Wen hysteresis compensation shared by every controller.

The paper's feedforward (Eq. 4) is ``u_ff = (y_d + h) / d`` with ``h`` from the
Bouc-Wen model.  Written for a *target* input ``H*`` of the linear part, the
exact inverse is the ``u`` that solves ``d*u - h(u) = H*`` where ``h(u)`` is the
Bouc-Wen state reached by moving the (held) input from its last value to
``u``.  ``InverseBoucWen`` keeps a copy of the model driven by the input that
was really applied (after the amplifier clamp), so the compensation never
counts the drive twice: a controller that wants the linear part to see
``H* = y_d + d*u_fb`` asks for ``command(H*)`` and gets one voltage.

Speed (per-step hot path).  ``command`` runs the same Newton iteration as
:func:`nanopos.physics.hysteresis.bw_inverse` (same start, same iterates, same stopping
test) and ``applied`` the same exact move as :func:`nanopos.physics.hysteresis.bw_move`,
operation for operation, with the parameter-only constants (``a2 +/- a3``,
``+/-a1/k``, ``-k``) computed once: the results are bit-identical to those
functions (``tests/control/test_control_fast_paths.py``).  ``command_apply`` fuses the
two and reuses the last Newton move when the clamp does not act.
"""

from __future__ import annotations

import math

from ..physics.hysteresis import BoucWen, BoucWenParams

__all__ = ["InverseBoucWen"]

_exp = math.exp
_log = math.log


def _constants(p: BoucWenParams) -> tuple:
    """Parameter-only terms of ``bw_move`` (the same operations as there)."""
    a1, a2, a3 = p.a1, p.a2, p.a3
    out = []
    for s in (1.0, -1.0):
        sa1 = s * a1
        # k for g = sign(h) = +1, -1 (``a2 + s*g*a3``), and the start region at h == 0
        k_pos = a2 + s * 1.0 * a3
        k_neg = a2 + s * -1.0 * a3
        g0 = s if a1 > 0.0 else -s
        k0 = a2 + s * g0 * a3
        terms = []
        for k in (k_pos, k_neg, k0):
            terms.append((k, sa1 / k if k != 0.0 else 0.0, -k))
        out.append((sa1, terms))
    return tuple(out)


def _move(h0: float, du: float, c) -> float:
    """``bw_move(h0, du, p)`` with the constants of ``_constants(p)`` (bit-identical)."""
    if du == 0.0:
        return h0
    if du > 0.0:
        sa1, terms = c[0]
        v = du
    else:
        sa1, terms = c[1]
        v = -du  # == abs(du)
    h = h0
    k, h_inf, nk = terms[0 if h > 0.0 else 1] if h != 0.0 else terms[2]
    if k == 0.0:
        h_end = h + sa1 * v
    else:
        h_end = h_inf + (h - h_inf) * _exp(nk * v)
    if h == 0.0 or (h_end > 0.0) == (h > 0.0) or h_end == 0.0:
        return h_end
    # crossed zero inside the move: distance to the crossing, then the other region
    if k == 0.0:
        v_star = -h / sa1
    else:
        v_star = -_log(h_inf / (h_inf - h)) / k
    v_rest = v - v_star
    if v_rest <= 0.0:
        return h_end
    k2, h_inf2, nk2 = terms[2]
    if k2 == 0.0:
        return 0.0 + sa1 * v_rest
    return h_inf2 + (0.0 - h_inf2) * _exp(nk2 * v_rest)


class InverseBoucWen:
    """Exact inverse of a Bouc-Wen model (the controller's *nominal* copy).

    Parameters
    ----------
    params : BoucWenParams
        The controller's model of the hysteresis (it may differ from the
        true plant's).
    u_max : float
        Amplifier clamp [V]; the model copy follows the clamped input.
    """

    __slots__ = ("bw", "u_max", "_c", "_d", "_a1", "_a2", "_a3")

    def __init__(self, params: BoucWenParams | None = None, u_max: float = 10.0):
        self.bw = BoucWen(params or BoucWenParams())
        self.u_max = float(u_max)
        p = self.bw.p
        self._c = _constants(p)
        self._d, self._a1, self._a2, self._a3 = p.d, p.a1, p.a2, p.a3

    @property
    def d(self) -> float:
        """The model's Bouc-Wen slope d [um/V]."""
        return self.bw.p.d

    @property
    def h(self) -> float:
        """Model hysteresis state [um] at the last applied input."""
        return self.bw.h

    def reset(self) -> None:
        """The model copy back at rest (u = 0, h = 0)."""
        self.bw.reset()

    def command_apply(self, H_target: float) -> tuple[float, float, float]:
        """``u = command(H_target)``, then ``applied(u)``: returns (u, u_applied, H_applied)
        with ``H_applied = d*u_applied - h`` the model's output after the move.

        The Newton iteration of ``bw_inverse`` (tol 1e-12, 30 iterations, same start) with
        the move ``h(u) = bw_move(h0, u - u0)`` inline: its start region (the sign of h0)
        is fixed over the iteration, so the region's constants (and ``h0 - h_inf``) for
        either direction are taken once; a crossing of h = 0 and the k = 0 case go
        through ``_move``.  The applied move is the last Newton move when the clamp does
        not act."""
        bw = self.bw
        u0, h0 = bw.u, bw.h
        d, a1, a2, a3 = self._d, self._a1, self._a2, self._a3
        c = self._c
        if h0 == 0.0:
            i = 2
        elif h0 > 0.0:
            i = 0
        else:
            i = 1
        zero0, pos0 = h0 == 0.0, h0 > 0.0
        kp, hip, nkp = c[0][1][i]
        km, him, nkm = c[1][1][i]
        ep, em = h0 - hip, h0 - him
        na2 = -a2  # (s*a2) for s = -1
        tol = 1e-12 * (1.0 + abs(H_target))
        u = (H_target + h0) / d
        for _ in range(30):
            du = u - u0
            if du > 0.0:
                if kp == 0.0:
                    h = _move(h0, du, c)
                else:
                    h = hip + ep * _exp(nkp * du)
                    if not zero0 and (h > 0.0) != pos0 and h != 0.0:
                        h = _move(h0, du, c)  # crossed h = 0
                sa2 = a2
            elif du == 0.0:
                h = h0
                sa2 = a2
            else:  # du < 0 (or not a number, as in bw_move)
                if km == 0.0:
                    h = _move(h0, du, c)
                else:
                    h = him + em * _exp(nkm * -du)
                    if not zero0 and (h > 0.0) != pos0 and h != 0.0:
                        h = _move(h0, du, c)
                sa2 = na2
            r = d * u - h - H_target
            if -tol <= r <= tol:  # abs(r) <= tol (false for nan too)
                break
            # abs(h) as a comparison: the same value but for the sign of an exact zero
            slope = d - (a1 - sa2 * h - a3 * (h if h >= 0.0 else -h))
            if slope <= 0.0:
                raise ArithmeticError(
                    f"Bouc-Wen inverse is ill-posed here: dH/du = {slope!r} <= 0 (h = {h!r})"
                )
            u -= r / slope
        else:
            h = None  # not converged in 30 iterations: bw_inverse returns the last update
        # applied(u), reusing the last move when the clamp does not act
        u_max = self.u_max
        ua = min(max(u, -u_max), u_max)
        if ua != u0:
            bw.h = h if (ua == u and h is not None) else _move(h0, ua - u0, c)
            bw.u = ua
        return u, ua, d * ua - bw.h

    def command(self, H_target: float) -> float:
        """Input [V] that makes the model's ``H`` equal ``H_target`` [um] (not applied yet)."""
        bw = self.bw
        st = bw.u, bw.h
        u = self.command_apply(H_target)[0]
        bw.u, bw.h = st
        return u

    def applied(self, u: float) -> float:
        """Record the input ``u`` really applied over the next step (clamped like the
        amplifier); returns the clamped value."""
        u_max = self.u_max
        u = min(max(u, -u_max), u_max)
        bw = self.bw
        if u != bw.u:
            bw.h = _move(bw.h, u - bw.u, self._c)
            bw.u = u
        return u

    def get_state(self) -> list[float]:
        """The model copy's state ``[u, h]``."""
        return list(self.bw.get_state())

    def set_state(self, st) -> None:
        """Restore the model copy's state ``st`` read by :meth:`get_state`."""
        self.bw.set_state(st)
