"""Jet arithmetic against closed forms (no FMI)."""

import math

import pytest

from nanopos.control.jets import derivatives, jet, jmul, jshift, jspow

L = 11  # orders 0..10: what the n = 10 law needs


def _falling(a, k):
    p = 1.0
    for i in range(k):
        p *= a - i
    return p


def _bell_table(x, n):
    """Partial Bell polynomials B[m][k](x_1, x_2, ...) for m, k <= n (x[i] = g^(i))."""
    B = [[0.0] * (n + 1) for _ in range(n + 1)]
    B[0][0] = 1.0
    for m in range(1, n + 1):
        for k in range(1, m + 1):
            B[m][k] = sum(math.comb(m - 1, i - 1) * x[i] * B[m - i][k - 1] for i in range(1, m - k + 2))
    return B


def test_sin_plus_2_to_25_13_matches_faa_di_bruno():
    """d^m/dt^m [sin t + 2]^(25/13) = sum_k f^(k)(g) B_{m,k}(g', g'', ...) (Faa di Bruno),
    f^(k)(x) = (r)_k x^(r-k): independent of the jets' recurrence."""
    r = 25 / 13
    for t in (-2.0, -0.4, 0.0, 0.3, 1.7, 3.0):
        g = [math.sin(t + i * math.pi / 2) for i in range(L)]  # g^(i) of sin; + 2 on g_0
        x0 = g[0] + 2.0
        B = _bell_table(g, L - 1)
        out = [0.0] * L
        jspow(jet([x0] + g[1:]), r, out, L)
        d = derivatives(out)
        for m in range(L):
            terms = [_falling(r, k) * x0 ** (r - k) * B[m][k] for k in range(0 if m == 0 else 1, m + 1)]
            if m == 0:
                terms = [x0**r]
            exact = sum(terms)
            scale = sum(abs(v) for v in terms)
            # 1e-12 of the closed form's own magnitude (the size of its terms where they cancel)
            assert abs(d[m] - exact) <= 1e-12 * scale, (t, m, d[m], exact)


@pytest.mark.parametrize("t0", [-1.3, -0.2, -1e-3, -1e-7, 0.0, 1e-7, 1e-4, 0.05, 0.7, 2.0])
def test_t_cubed_to_129_13_through_zero(t0):
    """[t^3]^(129/13) = |t|^a sign(t), a = 387/13; k-th derivative (a)_k |t|^(a-k) sign(t)^(k+1);
    at t = 0 every derivative up to 10 < a is exactly 0 (the c_0 = 0 branch)."""
    r = 129 / 13
    a = 3 * r
    x = [t0**3, 3 * t0**2, 3 * t0, 1.0] + [0.0] * (L - 4)
    out = [0.0] * L
    d = derivatives(jspow(x, r, out, L))
    for k in range(L):
        if t0 == 0.0:
            assert d[k] == 0.0
            continue
        exact = _falling(a, k) * abs(t0) ** (a - k) * math.copysign(1.0, t0) ** (k + 1)
        if exact == 0.0:  # underflow for |t0| = 1e-7: the jet must underflow as well
            assert abs(d[k]) < 1e-300
        else:
            assert abs(d[k] - exact) <= 1e-12 * abs(exact), (k, d[k], exact)  # rounding only


def test_zero_branch_is_exact_where_the_exponent_allows_and_refuses_otherwise():
    r = 25 / 13
    # [sin t]^r at t = 0: x = t - t^3/6 ...: derivatives of order 0 and 1 exist and are 0
    s = jet([0.0, 1.0, 0.0, -1.0])
    out = [1.0] * 4
    assert jspow(s, r, out, 2)[:2] == [0.0, 0.0]
    with pytest.raises(ArithmeticError, match="no finite derivative of order 2"):
        jspow(s, r, out, 3)
    # an identically zero jet stays zero whatever the order
    assert jspow([0.0] * 6, r, [1.0] * 6, 6) == [0.0] * 6
    # odd integer exponent (q = 1): ordinary power, exact at 0
    x = jet([0.0, 2.0, 0.0, 0.0, 0.0])
    out = [0.0] * 5
    assert jspow(x, 3.0, out, 5, integer=3) == [0.0, 0.0, 0.0, 8.0, 0.0]


def test_mul_and_shift():
    t = 0.37
    s = jet([math.sin(t + i * math.pi / 2) for i in range(L)])
    c = jet([math.cos(t + i * math.pi / 2) for i in range(L)])
    p = derivatives(jmul(s, c, [0.0] * L, L))
    for k in range(L):  # sin*cos = sin(2t)/2
        exact = 0.5 * 2.0**k * math.sin(2 * t + k * math.pi / 2)
        assert abs(p[k] - exact) <= 1e-13 * 2.0**k  # rounding of ~k products of size 2^k
    ds = derivatives(jshift(s, [0.0] * (L - 1), L - 1))
    assert ds == pytest.approx([math.cos(t + i * math.pi / 2) for i in range(L - 1)], rel=1e-14, abs=1e-15)
