"""Bouc-Wen hysteresis of the piezo stack and its exact inverse.

The model (paper Eq. 2) is

    H = d*u - h
    dh/dt = a1*du/dt - a2*|du/dt|*h - a3*du/dt*|h|

with u the amplifier input [V], H the hysteretic displacement [um] and h [um]
the internal state.  It is *rate independent*: dividing by ``du/dt`` gives an
ODE in ``u`` alone,

    dh/du = a1 - sigma*a2*h - a3*|h|,     sigma = sign(du),

which is linear in ``h`` on each side of ``h = 0``.  Along one monotone input
move (a zero-order-held input jumps once per step) it is therefore integrated
*exactly* in closed form: an exponential approach to ``a1 / k`` with at most one
change of region when ``h`` crosses zero.  No time stepping and no Euler.

Along a monotone move |h| tends to ``a1 / (a2 + a3)`` (2.0 um for the reference
parameters) and never exceeds it when it starts inside that bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["BoucWenParams", "BoucWen", "bw_move", "bw_inverse"]


@dataclass(frozen=True)
class BoucWenParams:
    """Bouc-Wen parameters (paper Section 2.2); units: d in um/V, a1 in um/V,
    a2 and a3 in 1/V."""

    d: float = 3.2
    a1: float = 1.3
    a2: float = 0.6
    a3: float = 0.05

    def __post_init__(self):
        for name in ("d", "a1", "a2", "a3"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ValueError(f"Bouc-Wen parameter {name} = {v!r} is not finite")
        if self.d <= 0.0:
            raise ValueError(f"Bouc-Wen parameter d = {self.d!r} must be > 0")
        if self.a1 < 0.0:
            raise ValueError(f"Bouc-Wen parameter a1 = {self.a1!r} must be >= 0")
        if self.a2 + self.a3 <= 0.0:
            raise ValueError(
                f"Bouc-Wen parameters a2 + a3 = {self.a2 + self.a3!r} must be > 0 (otherwise h is unbounded)"
            )

    @property
    def h_bound(self) -> float:
        """Upper bound of |h| along any monotone move from |h| <= bound [um]."""
        return self.a1 / (self.a2 + self.a3)

    def with_scale(self, **factors: float) -> "BoucWenParams":
        """A copy with each parameter named in ``factors`` (d, a1, a2, a3) multiplied by
        its factor."""
        vals = {k: getattr(self, k) * factors.get(k, 1.0) for k in ("d", "a1", "a2", "a3")}
        return BoucWenParams(**vals)


def _region_move(h0: float, s: float, k: float, a1: float, v: float) -> float:
    """Solve dh/dv = s*a1 - k*h exactly over distance v >= 0 (constant region)."""
    if k == 0.0:
        return h0 + s * a1 * v
    h_inf = s * a1 / k
    return h_inf + (h0 - h_inf) * math.exp(-k * v)


def bw_move(h0: float, du: float, p: BoucWenParams) -> float:
    """Exact state after the input moves monotonically by ``du`` [V] from the state ``h0``
    [um], for the parameters ``p``.

    With v = |du| the travelled distance and s = sign(du),
    ``dh/dv = s*a1 - a2*h - s*a3*|h|``.  On the region with sign(h) = g this is
    ``dh/dv = s*a1 - k_g*h`` with ``k_g = a2 + s*g*a3``.
    """
    if du == 0.0:
        return h0
    s = 1.0 if du > 0.0 else -1.0
    v = abs(du)
    a1, a2, a3 = p.a1, p.a2, p.a3
    h = h0
    # region of the start: at h == 0 the state moves toward sign(s*a1)
    g = (1.0 if h > 0.0 else -1.0) if h != 0.0 else (s if a1 > 0.0 else -s)
    k = a2 + s * g * a3
    h_end = _region_move(h, s, k, a1, v)
    if h == 0.0 or (h_end > 0.0) == (h > 0.0) or h_end == 0.0:
        return h_end
    # crossed zero inside the move: distance to the crossing, then the other region
    if k == 0.0:  # a2 == a3 on this side: a straight line in u
        v_star = -h / (s * a1)
    else:
        h_inf = s * a1 / k
        v_star = -math.log(h_inf / (h_inf - h)) / k
    v_rest = v - v_star
    if v_rest <= 0.0:
        return h_end
    g2 = s if a1 > 0.0 else -s
    k2 = a2 + s * g2 * a3
    return _region_move(0.0, s, k2, a1, v_rest)


class BoucWen:
    """Stateful Bouc-Wen element driven by a zero-order-held input.

    ``apply(u)`` moves the input from the last value to ``u`` (one exact
    monotone move) and returns ``H = d*u - h`` [um].  ``params``: the model
    (default: the paper's); ``u0`` [V] and ``h0`` [um]: the initial input and state.
    """

    __slots__ = ("p", "u", "h")

    def __init__(self, params: BoucWenParams | None = None, u0: float = 0.0, h0: float = 0.0):
        self.p = params or BoucWenParams()
        self.u = float(u0)
        self.h = float(h0)

    def reset(self, u0: float = 0.0, h0: float = 0.0) -> None:
        """Set the input to ``u0`` [V] and the state to ``h0`` [um]."""
        self.u = float(u0)
        self.h = float(h0)

    def apply(self, u: float) -> float:
        """Move the input to ``u`` [V] (one exact monotone move); returns ``H`` [um]."""
        if u != self.u:
            self.h = bw_move(self.h, u - self.u, self.p)
            self.u = u
        return self.p.d * u - self.h

    def output_if(self, u: float) -> float:
        """``H`` that ``apply(u)`` would return, without changing the state."""
        return self.p.d * u - bw_move(self.h, u - self.u, self.p)

    def get_state(self) -> tuple[float, float]:
        """``(u, h)``: the last input [V] and the state [um]."""
        return (self.u, self.h)

    def set_state(self, state: tuple[float, float]) -> None:
        """Restore ``state = (u, h)`` read by :meth:`get_state`."""
        self.u, self.h = float(state[0]), float(state[1])


def bw_inverse(bw: BoucWen, H_target: float, tol: float = 1e-12, max_iter: int = 30) -> float:
    """Input ``u`` that makes ``bw.apply(u)`` return ``H_target``, exactly.

    Solves ``d*u - h(u) = H_target`` by Newton iterations on the exact move
    (``dH/du = d - dh/du`` is at least ``d - a1 - (a2+a3)*|h| ... > 0`` for the
    reference parameters: d = 3.2 exceeds the steepest dh/du, 2.4), starting
    from the value that ignores the change of h.  Does not change ``bw``.  Stops when
    the residual is within ``tol * (1 + |H_target|)`` or after ``max_iter`` iterations;
    an ill-posed inverse (dH/du <= 0) raises ArithmeticError.
    """
    p = bw.p
    u0, h0 = bw.u, bw.h
    u = (H_target + h0) / p.d
    for _ in range(max_iter):
        h = bw_move(h0, u - u0, p)
        r = p.d * u - h - H_target
        if abs(r) <= tol * (1.0 + abs(H_target)):
            return u
        s = 1.0 if u >= u0 else -1.0
        slope = p.d - (p.a1 - s * p.a2 * h - p.a3 * abs(h))
        if slope <= 0.0:
            raise ArithmeticError(f"Bouc-Wen inverse is ill-posed here: dH/du = {slope!r} <= 0 (h = {h!r})")
        u -= r / slope
    return u
