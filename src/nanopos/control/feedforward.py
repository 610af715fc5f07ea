"""Inverse Bouc-Wen hysteresis compensation shared by every controller.

The paper's feedforward (Eq. 4) is ``u_ff = (y_d + h) / d`` with ``h`` from the
Bouc-Wen model.  Written for a *target* input ``H*`` of the linear part, the
exact inverse is the ``u`` that solves ``d*u - h(u) = H*`` where ``h(u)`` is the
Bouc-Wen state reached by moving the (held) input from its last value to
``u``.  ``InverseBoucWen`` keeps a copy of the model driven by the input that
was really applied (after the amplifier clamp), so the compensation never
counts the drive twice: a controller that wants the linear part to see
``H* = y_d + d*u_fb`` asks for ``command(H*)`` and gets one voltage.
"""

from __future__ import annotations

from ..hysteresis import BoucWen, BoucWenParams, bw_inverse

__all__ = ["InverseBoucWen"]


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

    __slots__ = ("bw", "u_max")

    def __init__(self, params: BoucWenParams | None = None, u_max: float = 10.0):
        self.bw = BoucWen(params or BoucWenParams())
        self.u_max = float(u_max)

    @property
    def d(self) -> float:
        return self.bw.p.d

    @property
    def h(self) -> float:
        """Model hysteresis state [um] at the last applied input."""
        return self.bw.h

    def reset(self) -> None:
        self.bw.reset()

    def command(self, H_target: float) -> float:
        """Input [V] that makes the model's ``H`` equal ``H_target`` [um] (not applied yet)."""
        return bw_inverse(self.bw, H_target)

    def applied(self, u: float) -> float:
        """Record the input really applied over the next step (clamped like the amplifier)."""
        u = min(max(u, -self.u_max), self.u_max)
        self.bw.apply(u)
        return u

    def get_state(self) -> list[float]:
        return list(self.bw.get_state())

    def set_state(self, st) -> None:
        self.bw.set_state(st)
