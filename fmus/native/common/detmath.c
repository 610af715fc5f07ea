/* The elementary functions of the native FMUs: see detmath.h (what and how accurate).
 *
 * Notation: a DD is an unevaluated sum hi + lo with |lo| <= ulp(hi)/2 (double-double).
 * two_sum (Knuth) and two_prod (Dekker's splitting, no fused multiply-add) give the exact
 * rounding error of one addition and one product; everything else is plain IEEE double
 * arithmetic in the written order.  The constants come from detmath_tables.h.
 */
#include "fmu_visibility.h" /* first: only the fmi2* functions are exported */
#include "detmath.h"

#include <math.h>
#include <stdint.h>
#include <string.h>

#include "detmath_tables.h"

/* Compilers contract a*b + c into a fused multiply-add where the target has one (arm64;
 * x86-64 with -mfma) unless told not to, and a fused product breaks the exact
 * transformations below (two_prod's split, two_sum).  The build says -ffp-contract=off;
 * this says it to whoever compiles the shipped sources: Clang honours the standard pragma,
 * GCC (which ignores that pragma, and contracts across statements in its GNU modes) its
 * own optimize pragma (tests/native/test_detmath.py builds with -mfma -ffp-contract=fast). */
#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF
#elif defined(__GNUC__)
#pragma GCC optimize("fp-contract=off")
#endif

typedef DetDD DD;

static inline uint64_t bits_of(double x)
{
    uint64_t u;
    memcpy(&u, &x, sizeof u);
    return u;
}

static inline double of_bits(uint64_t u)
{
    double x;
    memcpy(&x, &u, sizeof x);
    return x;
}

/* 2^n, -1022 <= n <= 1023 */
static inline double pow2i(int n) { return of_bits((uint64_t)(n + 1023) << 52); }

/* s + e == a + b exactly */
static inline DD two_sum(double a, double b)
{
    DD r;
    double bb;
    r.hi = a + b;
    bb = r.hi - a;
    r.lo = (a - (r.hi - bb)) + (b - bb);
    return r;
}

/* the same when |a| >= |b| (or a == 0) */
static inline DD fast_two_sum(double a, double b)
{
    DD r;
    r.hi = a + b;
    r.lo = b - (r.hi - a);
    return r;
}

/* p + e == a * b exactly (|a|, |b| < 2^996, no underflow) */
static inline DD two_prod(double a, double b)
{
    DD r;
    double c, ah, al, bh, bl;
    c = 134217729.0 * a; /* 2^27 + 1 */
    ah = c - (c - a);
    al = a - ah;
    c = 134217729.0 * b;
    bh = c - (c - b);
    bl = b - bh;
    r.hi = a * b;
    r.lo = ((ah * bh - r.hi) + ah * bl + al * bh) + al * bl;
    return r;
}

static inline DD dd_add(DD a, DD b)
{
    DD s = two_sum(a.hi, b.hi);
    return fast_two_sum(s.hi, s.lo + (a.lo + b.lo));
}

static inline DD dd_mul(DD a, DD b)
{
    DD p = two_prod(a.hi, b.hi);
    return fast_two_sum(p.hi, p.lo + (a.hi * b.lo + a.lo * b.hi));
}

static inline DD dd_mul_d(DD a, double b)
{
    DD p = two_prod(a.hi, b);
    return fast_two_sum(p.hi, p.lo + a.lo * b);
}

static inline DD dd_const(const double *t, int i)
{
    DD r;
    r.hi = t[2 * i];
    r.lo = t[2 * i + 1];
    return r;
}

/* ---- exp ------------------------------------------------------------------------------
 * x = k ln2/64 + r, k = n 64 + j, |r| <= ln2/128 (Cody-Waite: k LN2_64_CW[0] and
 * k LN2_64_CW[1] are exact for |k| < 2^17); exp(x) = 2^n 2^(j/64) (1 + p(r)) with
 * p(r) = r + r^2/2 + ... + r^8/8! (the first omitted term is below 2^-80), r and r^2 in
 * double-double, r^3/3! on in double (below 2^-25, so its rounding is below 2^-78). */
/* exp(xh + xl) = 2^n (res.hi + res.lo), |xh| <= 746 */
static DD exp_kernel(double xh, double xl, int *n_out)
{
    double kd, r1, rh, rl, t, th, tl;
    DD r, z, s, p, res;
    int k, j;
    kd = xh * INV_LN2_64[0];
    kd = (kd + 0x1.8p52) - 0x1.8p52; /* the nearest integer (ties to even), |kd| < 2^17 */
    k = (int)kd;
    j = (int)((unsigned)k & 63u);
    *n_out = (k - j) / 64;
    r1 = xh - kd * LN2_64_CW[0]; /* exact (Sterbenz) */
    r = two_sum(r1, -(kd * LN2_64_CW[1]));
    r.lo += xl - kd * LN2_64_CW[2];
    r = fast_two_sum(r.hi, r.lo);
    rh = r.hi;
    rl = r.lo;
    z = two_prod(rh, rh);
    t = rh * z.hi *
        (INV_FACT[6] +
         rh * (INV_FACT[8] + rh * (INV_FACT[10] + rh * (INV_FACT[12] + rh * (INV_FACT[14] + rh * INV_FACT[16])))));
    s = fast_two_sum(rh, 0.5 * z.hi);
    s.lo += rl + ((0.5 * z.lo + rh * rl) + t);
    s = fast_two_sum(s.hi, s.lo);
    th = EXP2_J64[2 * j];
    tl = EXP2_J64[2 * j + 1];
    p = two_prod(th, s.hi);
    res = fast_two_sum(th, p.hi);
    res.lo += p.lo + (th * s.lo + (tl + tl * s.hi));
    return res;
}

#if !defined(NANOPOS_SYSTEM_LIBM) /* (the C library's functions in a test build: detmath.h) */
static double exp_dd(double xh, double xl) /* |xh| <= 746 */
{
    int n;
    DD res = exp_kernel(xh, xl, &n);
    double y = res.hi + res.lo;
    if (n > 1000) return (y * pow2i(n - 1000)) * 0x1p1000; /* overflows to inf where it must */
    if (n < -1000) return (y * pow2i(n + 1000)) * 0x1p-1000; /* subnormal: rounded twice */
    return y * pow2i(n);
}

double det_exp(double x)
{
    if (x != x) return x + x;
    if (x > 710.0) return INFINITY;
    if (x < -746.0) return 0.0;
    if (fabs(x) < 0x1p-54) return 1.0 + x;
    return exp_dd(x, 0.0);
}

#endif

/* ---- log ------------------------------------------------------------------------------
 * x = 2^e m, m in [1, 2); c = 1 + j/128 the nearest such point to m (j = 128: c = 2, taken
 * as e + 1, c = 1); m = c (1 + r), |r| <= 2^-8, r in double-double (r = (m - c)/c with the
 * exact remainder of the division); log x = e ln2 + log c + log1p(r), log1p(r) = r - r^2/2
 * + r^3/3 - ... - r^10/10 (the first omitted term is below 2^-88), r^3/3 on in double. */
/* log1p(r) for |r| <= 2^-8, r in double-double: r - r^2/2 + r^3/3 - ... - r^10/10 */
static DD log1p_series(DD r)
{
    double rh = r.hi, rl = r.lo, t;
    DD z = two_prod(rh, rh), s;
    t = rh * z.hi *
        (INV_N[6] -
         rh * (INV_N[8] -
               rh * (INV_N[10] -
                     rh * (INV_N[12] - rh * (INV_N[14] - rh * (INV_N[16] - rh * (INV_N[18] - rh * INV_N[20])))))));
    s = fast_two_sum(rh, -0.5 * z.hi);
    s.lo += rl - ((0.5 * z.lo + rh * rl) - t);
    return fast_two_sum(s.hi, s.lo);
}

static DD log_dd(double x) /* x > 0 finite */
{
    uint64_t u = bits_of(x), mant;
    int e = 0, j;
    double m, c, d, eh;
    DD r, s, a, b;
    if (u < ((uint64_t)1 << 52)) { /* subnormal */
        x *= 0x1p54;
        u = bits_of(x);
        e = -54;
    }
    e += (int)(u >> 52) - 1023;
    mant = u & (((uint64_t)1 << 52) - 1);
    m = of_bits(mant | ((uint64_t)1023 << 52));
    j = (int)((mant + ((uint64_t)1 << 44)) >> 45); /* 0..128 */
    c = 1.0 + j * 0x1p-7;
    d = m - c; /* exact: |d| <= 2^-8, both in [1, 2] */
    if (j == 0) {
        r.hi = d;
        r.lo = 0.0;
    } else if (j == 128) {
        r.hi = 0.5 * d;
        r.lo = 0.0;
        e += 1;
        j = 0;
    } else {
        DD q;
        r.hi = d / c;
        q = two_prod(r.hi, c);
        r.lo = ((d - q.hi) - q.lo) / c;
    }
    s = log1p_series(r);
    if (e == 0 && j == 0) return s; /* near 1: log1p(r) alone, no cancellation */
    eh = e * LN2_CW[0]; /* exact: 42 bits times |e| < 2^11 */
    a = two_sum(eh, LOG_C128[2 * j]);
    b = two_sum(a.hi, s.hi);
    return fast_two_sum(b.hi, b.lo + (a.lo + ((e * LN2_CW[1] + LOG_C128[2 * j + 1]) + s.lo)));
}

#if !defined(NANOPOS_SYSTEM_LIBM) /* (the C library's functions in a test build: detmath.h) */
double det_log(double x)
{
    DD l;
    if (x != x) return x + x;
    if (x < 0.0) return NAN;
    if (x == 0.0) return -INFINITY;
    if (x == INFINITY) return x;
    if (x == 1.0) return 0.0;
    l = log_dd(x);
    return l.hi + l.lo;
}

double det_log1p(double x)
{
    DD u, l;
    if (x != x) return x + x;
    if (x < -1.0) return NAN;
    if (x == -1.0) return -INFINITY;
    if (x == INFINITY) return x;
    if (fabs(x) < 0x1p-54) return x; /* x - x^2/2 rounds to x; keeps -0 */
    if (fabs(x) <= 0x1p-8) {
        u.hi = x;
        u.lo = 0.0;
        l = log1p_series(u);
        return l.hi + l.lo;
    }
    u = two_sum(1.0, x); /* 1 + x = u.hi + u.lo exactly */
    l = log_dd(u.hi);    /* log(u.hi + u.lo) = log(u.hi) + u.lo/u.hi (1 + O(2^-53)), |log| > 2^-9 */
    return l.hi + (l.lo + u.lo / u.hi);
}

#endif

#if !defined(NANOPOS_SYSTEM_LIBM) /* (the C library's functions in a test build: detmath.h) */
/* ---- pow ------------------------------------------------------------------------------
 * x^y = exp(y log x): log x in double-double (log_dd), y log x in double-double (two_prod),
 * exp of a double-double argument (exp_dd), so the error of the product does not reach the
 * last bit.  y = 1, 2, -1, 1/2 are the correctly rounded x, x*x, 1/x, sqrt(x). */
double det_pow(double x, double y)
{
    double ax = fabs(x), ay = fabs(y), sign = 1.0, tp;
    int yint = 0; /* 0: y not an integer, 1: an even one, 2: an odd one */
    DD l, t;
    if (y == 0.0 || x == 1.0) return 1.0;
    if (x != x || y != y) return x + y;
    if (ay >= 0x1p53)
        yint = 1; /* every such double is even (and inf counts as even) */
    else if (floor(y) == y)
        yint = fmod(y, 2.0) != 0.0 ? 2 : 1;
    if (ay == INFINITY) {
        if (ax == 1.0) return 1.0;
        return (ax > 1.0) == (y > 0.0) ? INFINITY : 0.0;
    }
    if (x == 0.0) {
        int neg = signbit(x) && yint == 2;
        if (y < 0.0) return neg ? -INFINITY : INFINITY;
        return neg ? -0.0 : 0.0;
    }
    if (ax == INFINITY) {
        int neg = x < 0.0 && yint == 2;
        if (y < 0.0) return neg ? -0.0 : 0.0;
        return neg ? -INFINITY : INFINITY;
    }
    if (x < 0.0) {
        if (yint == 0) return NAN;
        if (yint == 2) sign = -1.0;
    }
    if (y == 1.0) return x;
    if (y == 2.0) return x * x;
    if (y == -1.0) return 1.0 / x;
    if (y == 0.5) return sqrt(x); /* x > 0 here */
    l = log_dd(ax);
    tp = y * l.hi;
    if (tp > 710.0) return sign * INFINITY;
    if (tp < -746.0) return sign * 0.0;
    t = two_prod(y, l.hi);
    t = fast_two_sum(t.hi, t.lo + y * l.lo);
    if (t.hi > 710.0) return sign * INFINITY;
    if (t.hi < -746.0) return sign * 0.0;
    return sign * exp_dd(t.hi, t.lo);
}

/* ---- sin, cos -------------------------------------------------------------------------
 * x = k pi/2 + r, |r| <= pi/4 (slightly more for large k): pi/2 as four 26-bit chunks
 * whose products with |k| < 2^27 are exact plus a fifth double (~180 bits in all), r in
 * double-double.  Beyond 2^27 pi/2 the argument is first reduced by an exact fmod with
 * the double nearest 2 pi, which is not 2 pi: deterministic, not accurate (see detmath.h).
 * sin r = r + r^3 S(r^2) to r^23/23!, cos r = 1 + C(r^2) to r^22/22! (first omitted terms
 * below 2^-82); the terms up to r^7 (sin) and r^8 (cos) in double-double, the rest double. */
static DD reduce_pio2(double x, int *quadrant)
{
    double kd, r1, q4;
    DD r, s;
    if (fabs(x) >= 0x1p27 * 1.5707963267948966) x = fmod(x, TWO_PI[0]);
    kd = floor(x * TWO_OVER_PI[0] + 0.5);
    q4 = kd - 4.0 * floor(kd * 0.25); /* kd mod 4, exact */
    *quadrant = (int)q4;
    r1 = x - kd * PIO2_CW[0]; /* exact (Sterbenz); the products below are exact too */
    r = two_sum(r1, -(kd * PIO2_CW[1]));
    s = two_sum(r.hi, -(kd * PIO2_CW[2]));
    r.hi = s.hi;
    r.lo += s.lo;
    s = two_sum(r.hi, -(kd * PIO2_CW[3]));
    r.hi = s.hi;
    r.lo += s.lo - kd * PIO2_CW[4];
    return fast_two_sum(r.hi, r.lo);
}

static double sin_kernel(DD r)
{
    DD z = dd_mul(r, r), acc;
    double zh = z.hi;
    double h = INV_FACT[2 * 9] -
               zh * (INV_FACT[2 * 11] -
                     zh * (INV_FACT[2 * 13] -
                           zh * (INV_FACT[2 * 15] -
                                 zh * (INV_FACT[2 * 17] -
                                       zh * (INV_FACT[2 * 19] - zh * (INV_FACT[2 * 21] - zh * INV_FACT[2 * 23]))))));
    /* acc = -1/3! + z (1/5! + z (-1/7! + z h)) */
    acc = dd_add(dd_mul_d(z, h), (DD){-INV_FACT[2 * 7], -INV_FACT[2 * 7 + 1]});
    acc = dd_add(dd_mul(z, acc), dd_const(INV_FACT, 5));
    acc = dd_add(dd_mul(z, acc), (DD){-INV_FACT[2 * 3], -INV_FACT[2 * 3 + 1]});
    acc = dd_mul(dd_mul(z, acc), r);
    acc = dd_add(r, acc);
    return acc.hi + acc.lo;
}

static double cos_kernel(DD r)
{
    DD z = dd_mul(r, r), acc;
    double zh = z.hi;
    double h = -INV_FACT[2 * 10] +
               zh * (INV_FACT[2 * 12] -
                     zh * (INV_FACT[2 * 14] -
                           zh * (INV_FACT[2 * 16] -
                                 zh * (INV_FACT[2 * 18] - zh * (INV_FACT[2 * 20] - zh * INV_FACT[2 * 22])))));
    /* 1 - z/2! + z^2/4! - z^3/6! + z^4/8! + z^5 h */
    acc = dd_add(dd_mul_d(z, h), dd_const(INV_FACT, 8));
    acc = dd_add(dd_mul(z, acc), (DD){-INV_FACT[2 * 6], -INV_FACT[2 * 6 + 1]});
    acc = dd_add(dd_mul(z, acc), dd_const(INV_FACT, 4));
    acc = dd_add(dd_mul(z, acc), (DD){-0.5, 0.0});
    acc = dd_add(dd_mul(z, acc), (DD){1.0, 0.0});
    return acc.hi + acc.lo;
}

double det_sin(double x)
{
    int q;
    DD r;
    if (x != x || fabs(x) == INFINITY) return x - x; /* nan */
    if (fabs(x) < 0x1p-27) return x;                 /* x - x^3/6 rounds to x; keeps -0 */
    if (fabs(x) <= 0x1.921fb54442d18p-1) {
        r.hi = x;
        r.lo = 0.0;
        return sin_kernel(r);
    }
    r = reduce_pio2(x, &q);
    switch (q) {
    case 0: return sin_kernel(r);
    case 1: return cos_kernel(r);
    case 2: return -sin_kernel(r);
    default: return -cos_kernel(r);
    }
}

double det_cos(double x)
{
    int q;
    DD r;
    if (x != x || fabs(x) == INFINITY) return x - x;
    if (fabs(x) < 0x1p-27) return 1.0; /* 1 - x^2/2 rounds to 1 */
    if (fabs(x) <= 0x1.921fb54442d18p-1) {
        r.hi = x;
        r.lo = 0.0;
        return cos_kernel(r);
    }
    r = reduce_pio2(x, &q);
    switch (q) {
    case 0: return cos_kernel(r);
    case 1: return -sin_kernel(r);
    case 2: return -cos_kernel(r);
    default: return sin_kernel(r);
    }
}

/* ---- hypot ----------------------------------------------------------------------------
 * a >= b >= 0 scaled by a power of 2 to a in [1, 2) (exact), s = a^2 + b^2 in
 * double-double, h = sqrt(s.hi) corrected by one Newton step in double-double:
 * h + (s - h^2) / (2h). */
double det_hypot(double x, double y)
{
    double a = fabs(x), b = fabs(y), t, h, sc, un = 1.0;
    DD s, hh;
    int e;
    if (a == INFINITY || b == INFINITY) return INFINITY;
    if (a != a || b != b) return a + b;
    if (a < b) {
        t = a;
        a = b;
        b = t;
    }
    if (b == 0.0) return a;
    if (b < a * 0x1p-27) return a; /* a sqrt(1 + (b/a)^2) rounds to a */
    if (a < 0x1p-900) { /* keep b normal after the scaling below */
        a *= 0x1p600;
        b *= 0x1p600;
        un = 0x1p-600;
    } else if (a > 0x1p900) { /* keep 2^-e normal */
        a *= 0x1p-600;
        b *= 0x1p-600;
        un = 0x1p600;
    }
    e = (int)(bits_of(a) >> 52) - 1023;
    sc = pow2i(-e);
    a *= sc;
    b *= sc;
    s = dd_add(two_prod(a, a), two_prod(b, b));
    h = sqrt(s.hi);
    hh = two_prod(h, h);
    h = h + (((s.hi - hh.hi) - hh.lo) + s.lo) / (2.0 * h);
    return (h * pow2i(e)) * un;
}

#endif

/* ---- double-double for the other files (detmath.h) ------------------------------------ */
DetDD det_dd(double x)
{
    DD r;
    r.hi = x;
    r.lo = 0.0;
    return r;
}

DetDD det_dd_add(DetDD a, DetDD b) { return dd_add(a, b); }

DetDD det_dd_sub(DetDD a, DetDD b)
{
    b.hi = -b.hi;
    b.lo = -b.lo;
    return dd_add(a, b);
}

DetDD det_dd_mul(DetDD a, DetDD b) { return dd_mul(a, b); }

/* three quotient digits, each with the exact remainder of the one before */
DetDD det_dd_div(DetDD a, DetDD b)
{
    double q1 = a.hi / b.hi, q2, q3;
    DD r = det_dd_sub(a, dd_mul_d(b, q1)), q;
    q2 = r.hi / b.hi;
    r = det_dd_sub(r, dd_mul_d(b, q2));
    q3 = r.hi / b.hi;
    q = fast_two_sum(q1, q2);
    return dd_add(q, det_dd(q3));
}

DetDD det_dd_sqrt(DetDD a)
{
    double s;
    DD p;
    if (a.hi <= 0.0) return det_dd(a.hi == 0.0 ? 0.0 : NAN);
    s = sqrt(a.hi);
    p = two_prod(s, s);
    return fast_two_sum(s, (((a.hi - p.hi) - p.lo) + a.lo) / (2.0 * s));
}

DetDD det_dd_exp(DetDD a)
{
    int n;
    DD res = exp_kernel(a.hi, a.lo, &n);
    double sc = pow2i(n); /* |a| < 700: 2^n and both parts stay normal */
    res = fast_two_sum(res.hi, res.lo);
    res.hi *= sc;
    res.lo *= sc;
    return res;
}

DetDD det_dd_log(DetDD a)
{
    DD l = log_dd(a.hi);
    return dd_add(l, det_dd(a.lo / a.hi));
}

/* the area of every layer of the normal ziggurat (common/noise.c): r f(r) + int_r^inf f,
 * f(x) = exp(-x^2/2), r = 3.6541528853610088 (detmath_tables.py, 60 digits) */
DetDD det_ziggurat_area(void) { return dd_const(ZIG_V, 0); }
