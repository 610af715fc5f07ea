"""Truncated Taylor series ("jets") for exact derivatives of the sliding manifolds.

A jet of length L holds the normalised Taylor coefficients ``c_k = x^(k)(t0) / k!``,
k = 0..L-1, of a signal at one instant.  Sums, products and the signed power
``[x]^r = |x|^r sign(x)`` of jets are the jets of the sums, products and
powers, so every derivative the control law needs (Eq. 9-13 of the paper) is
exact (to rounding), with no symbolic expansion of the Appendix formula.

All functions write into a caller-owned list ``out`` (allocation-light: the
controllers preallocate their buffers once), use only the first ``L``
coefficients and return ``out``.  ``out`` may alias an input for ``jadd``,
``jscale`` and ``jaxpy``, not for ``jmul``/``jspow``/``jshift``.

Signed power
------------
``p = [x]^r`` satisfies ``x p' = r x' p``; in Taylor coefficients

    k c_0 p_k = sum_{j=1..k} ((r + 1) j - k) c_j p_{k-j},   p_0 = [c_0]^r.

The recurrence divides by ``c_0``.  At ``c_0 = 0`` the jet has its own branch:
with ``m`` the index of the first non-zero coefficient, ``[x]^r = O(t^(m r))``,
so every coefficient below ``m r`` is exactly 0 (the non-singular case of the
paper: its exponents exceed the number of derivatives taken).  An odd-integer
exponent (``q = 1``) is an ordinary power.  Any other case (a coefficient at or
above ``m r`` with non-integer r) is not finite and raises ``ArithmeticError``.
"""

from __future__ import annotations

import math

__all__ = ["jet", "jadd", "jscale", "jaxpy", "jmul", "jspow", "jshift", "signed_pow", "derivatives", "TINY"]

#: the smallest normal double: a leading coefficient below it in magnitude (a subnormal)
#: is taken as 0 by :func:`jspow` (its reciprocal overflows to inf and 0 * inf is NaN)
TINY = 2.2250738585072014e-308


def jet(values, L: int | None = None) -> list[float]:
    """Jet from derivatives ``x, x', x'', ...`` (divides by k!)."""
    vals = list(values)
    L = len(vals) if L is None else L
    out = [0.0] * L
    f = 1.0
    for k in range(min(L, len(vals))):
        if k:
            f *= k
        out[k] = float(vals[k]) / f
    return out


def derivatives(c, L: int | None = None) -> list[float]:
    """Derivatives ``x^(k)`` from a jet (multiplies by k!)."""
    L = len(c) if L is None else L
    out = [0.0] * L
    f = 1.0
    for k in range(L):
        if k:
            f *= k
        out[k] = c[k] * f
    return out


def signed_pow(x: float, r: float) -> float:
    """``[x]^r = |x|^r sign(x)``."""
    if x > 0.0:
        return x**r
    if x < 0.0:
        return -((-x) ** r)
    return 0.0


def jadd(a, b, out, L: int):
    for k in range(L):
        out[k] = a[k] + b[k]
    return out


def jscale(a, s: float, out, L: int):
    for k in range(L):
        out[k] = s * a[k]
    return out


def jaxpy(s: float, a, b, out, L: int):
    """``out = s*a + b``."""
    for k in range(L):
        out[k] = s * a[k] + b[k]
    return out


def jmul(a, b, out, L: int):
    for k in range(L):
        acc = 0.0
        for j in range(k + 1):
            acc += a[j] * b[k - j]
        out[k] = acc
    return out


def jshift(a, out, L: int):
    """Jet of d/dt (length L from an input of length L + 1): ``(k+1) c_{k+1}``."""
    for k in range(L):
        out[k] = (k + 1) * a[k + 1]
    return out


def jspow(a, r: float, out, L: int, integer: int = 0):
    """Jet of ``[a]^r`` (first L coefficients).

    ``integer``: if non-zero, r equals this odd integer and ``[x]^r = x^r``.
    """
    c0 = a[0]
    if c0 >= TINY or c0 <= -TINY:
        p0 = signed_pow(c0, r)
        out[0] = p0
        inv = 1.0 / c0
        r1 = r + 1.0
        for k in range(1, L):
            acc = 0.0
            for j in range(1, k + 1):
                acc += (r1 * j - k) * a[j] * out[k - j]
            out[k] = acc * inv / k
        return out
    # c0 == 0 (or subnormal, taken as 0): its own branch
    m = 1
    while m < L and a[m] == 0.0:
        m += 1
    for k in range(L):
        out[k] = 0.0
    if m == L:
        return out  # identically zero up to the order needed
    if integer:
        # x^r by repeated multiplication (r odd integer: sign preserved)
        tmp = [0.0] * L
        out[0] = 1.0
        for _ in range(integer):
            jmul(out, a, tmp, L)
            out[:L] = tmp[:L]
        return out
    if L - 1 < m * r:
        return out  # every coefficient needed lies below the order m*r: exactly 0
    raise ArithmeticError(
        f"[x]^{r!r} at x = 0 (first non-zero Taylor order {m}) has no finite derivative of "
        f"order {L - 1}: the exponent must exceed the derivative order divided by {m}"
    )


def frac(p: int, q: int) -> tuple[float, int]:
    """(p/q, odd integer exponent or 0) for ``jspow``."""
    if q == 1:
        return float(p), int(p)
    return p / q, 0


def isfinite_jet(a, L: int) -> bool:
    for k in range(L):
        if not math.isfinite(a[k]):
            return False
    return True
