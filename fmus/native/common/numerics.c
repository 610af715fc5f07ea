/* Small dense numerics for the native models: see numerics.h. */
#include "fmu_visibility.h" /* first: only the fmi2* functions are exported */
#include "detmath.h" /* exp, log, pow, sin, ...: the same bits on every platform */
#include "numerics.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ---- complex scalars ---------------------------------------------------- */
Cplx cplx(double re, double im)
{
    Cplx z;
    z.re = re;
    z.im = im;
    return z;
}

Cplx cplx_add(Cplx a, Cplx b) { return cplx(a.re + b.re, a.im + b.im); }
Cplx cplx_sub(Cplx a, Cplx b) { return cplx(a.re - b.re, a.im - b.im); }
Cplx cplx_conj(Cplx a) { return cplx(a.re, -a.im); }
double cplx_abs(Cplx a) { return det_hypot(a.re, a.im); }

Cplx cplx_mul(Cplx a, Cplx b)
{
    return cplx(a.re * b.re - a.im * b.im, a.re * b.im + a.im * b.re);
}

Cplx cplx_scale(Cplx a, double x)
{
    /* CPython 3.11: x becomes complex(x, 0.0), then the complex product */
    return cplx(a.re * x - a.im * 0.0, a.re * 0.0 + a.im * x);
}

Cplx cplx_div(Cplx a, Cplx b)
{
    double abr = b.re < 0 ? -b.re : b.re;
    double abi = b.im < 0 ? -b.im : b.im;
    if (abr >= abi) {
        if (abr == 0.0)
            return cplx(NAN, NAN);
        double ratio = b.im / b.re;
        double denom = b.re + b.im * ratio;
        return cplx((a.re + a.im * ratio) / denom, (a.im - a.re * ratio) / denom);
    }
    if (abi >= abr) {
        double ratio = b.re / b.im;
        double denom = b.re * ratio + b.im;
        return cplx((a.re * ratio + a.im) / denom, (a.im * ratio - a.re) / denom);
    }
    return cplx(NAN, NAN); /* a NaN in b */
}

Cplx cplx_div_np(Cplx a, Cplx b)
{
    double abr = fabs(b.re), abi = fabs(b.im);
    if (abr >= abi) {
        if (abr == 0.0 && abi == 0.0)
            return cplx(a.re / abr, a.im / abr);
        double rat = b.im / b.re;
        double scl = 1.0 / (b.re + b.im * rat);
        return cplx((a.re + a.im * rat) * scl, (a.im - a.re * rat) * scl);
    }
    double rat = b.re / b.im;
    double scl = 1.0 / (b.im + b.re * rat);
    return cplx((a.re * rat + a.im) * scl, (a.im * rat - a.re) * scl);
}

Cplx cplx_exp(Cplx a)
{
    double l = det_exp(a.re);
    return cplx(l * det_cos(a.im), l * det_sin(a.im));
}

/* ---- Python's repr of a float ------------------------------------------- */
void num_repr(double x, char *buf, int n)
{
    char tmp[40];
    int prec, e, i, j, nd;
    char digits[24];
    if (n <= 0)
        return;
    if (isnan(x)) {
        snprintf(buf, (size_t)n, "nan");
        return;
    }
    if (isinf(x)) {
        snprintf(buf, (size_t)n, x > 0 ? "inf" : "-inf");
        return;
    }
    for (prec = 1; prec <= 17; prec++) {
        snprintf(tmp, sizeof tmp, "%.*e", prec - 1, x);
        if (strtod(tmp, NULL) == x)
            break;
    }
    /* tmp: [-]d[.ddd]e[+-]XX */
    {
        const char *q = tmp;
        int neg = 0;
        char out[48];
        int k = 0;
        if (*q == '-') {
            neg = 1;
            q++;
        }
        nd = 0;
        for (; *q && *q != 'e'; q++)
            if (*q >= '0' && *q <= '9' && nd < 20)
                digits[nd++] = *q;
        digits[nd] = 0;
        e = atoi(q + 1);
        /* strip trailing zeros of the mantissa (keep one digit) */
        while (nd > 1 && digits[nd - 1] == '0')
            digits[--nd] = 0;
        if (neg)
            out[k++] = '-';
        if (e >= -4 && e < 16) {
            if (e < 0) {
                out[k++] = '0';
                out[k++] = '.';
                for (i = 0; i < -e - 1; i++)
                    out[k++] = '0';
                for (i = 0; i < nd; i++)
                    out[k++] = digits[i];
            } else {
                for (i = 0; i <= e; i++)
                    out[k++] = i < nd ? digits[i] : '0';
                out[k++] = '.';
                if (nd > e + 1)
                    for (j = e + 1; j < nd; j++)
                        out[k++] = digits[j];
                else
                    out[k++] = '0';
            }
            out[k] = 0;
        } else {
            out[k++] = digits[0];
            if (nd > 1) {
                out[k++] = '.';
                for (i = 1; i < nd; i++)
                    out[k++] = digits[i];
            }
            out[k] = 0;
            snprintf(out + k, sizeof out - (size_t)k, "e%c%02d", e < 0 ? '-' : '+', e < 0 ? -e : e);
        }
        snprintf(buf, (size_t)n, "%s", out);
    }
}

/* ---- polynomials ---------------------------------------------------------- */
int poly_mul(const double *a, int na, const double *b, int nb, double *out)
{
    int k, i, n = na + nb - 1;
    for (k = 0; k < n; k++) {
        double s = 0.0;
        for (i = 0; i < na; i++) {
            int j = k - i;
            if (j >= 0 && j < nb)
                s += a[i] * b[j];
        }
        out[k] = s;
    }
    return n;
}

Cplx poly_eval(const double *p, int np, Cplx x)
{
    Cplx y = cplx(0.0, 0.0);
    int k;
    for (k = 0; k < np; k++) {
        y = cplx_mul(y, x);
        y = cplx(y.re + p[k], y.im + 0.0);
    }
    return y;
}

int poly_der(const double *p, int np, double *out)
{
    int k;
    for (k = 0; k < np - 1; k++)
        out[k] = p[k] * (double)(np - 1 - k);
    return np - 1;
}

/* double-double complex helpers for the polishing step (detmath.h: no long double, whose
 * width and x87 precision differ between platforms and host processes) */
typedef struct {
    DetDD re, im;
} DCplx;

static DCplx dc_mul(DCplx a, DCplx b)
{
    DCplx r;
    r.re = det_dd_sub(det_dd_mul(a.re, b.re), det_dd_mul(a.im, b.im));
    r.im = det_dd_add(det_dd_mul(a.re, b.im), det_dd_mul(a.im, b.re));
    return r;
}

/* Smith's division, as cplx_div */
static DCplx dc_div(DCplx a, DCplx b)
{
    DCplx r;
    if (fabs(b.re.hi) >= fabs(b.im.hi)) {
        DetDD t = det_dd_div(b.im, b.re), den = det_dd_add(b.re, det_dd_mul(b.im, t));
        r.re = det_dd_div(det_dd_add(a.re, det_dd_mul(a.im, t)), den);
        r.im = det_dd_div(det_dd_sub(a.im, det_dd_mul(a.re, t)), den);
    } else {
        DetDD t = det_dd_div(b.re, b.im), den = det_dd_add(det_dd_mul(b.re, t), b.im);
        r.re = det_dd_div(det_dd_add(det_dd_mul(a.re, t), a.im), den);
        r.im = det_dd_div(det_dd_sub(det_dd_mul(a.im, t), a.re), den);
    }
    return r;
}

static int dc_is_zero(DCplx a) { return a.re.hi == 0.0 && a.im.hi == 0.0; }

/* |a| from the leading parts (enough for the step tests below) */
static double dc_abs(DCplx a) { return det_hypot(a.re.hi, a.im.hi); }

/* p(x) and p'(x) by Horner */
static void horner2(const double *a, int np, Cplx x, Cplx *f, Cplx *df)
{
    Cplx y = cplx(a[0], 0.0), dy = cplx(0.0, 0.0);
    int k;
    for (k = 1; k < np; k++) {
        dy = cplx_add(cplx_mul(dy, x), y);
        y = cplx_mul(y, x);
        y.re += a[k];
    }
    *f = y;
    *df = dy;
}

static void horner2dd(const double *a, int np, DCplx x, DCplx *f, DCplx *df)
{
    DCplx y, dy;
    int k;
    y.re = det_dd(a[0]);
    y.im = det_dd(0.0);
    dy.re = dy.im = det_dd(0.0);
    for (k = 1; k < np; k++) {
        dy = dc_mul(dy, x);
        dy.re = det_dd_add(dy.re, y.re);
        dy.im = det_dd_add(dy.im, y.im);
        y = dc_mul(y, x);
        y.re = det_dd_add(y.re, det_dd(a[k]));
    }
    *f = y;
    *df = dy;
}

int poly_roots(const double *p, int np, Cplx *roots)
{
    double a[NUM_MAX_DEG + 1];
    Cplx z[NUM_MAX_DEG];
    int n = np - 1, i, j, k, it;
    double r;
    if (np < 2 || n > NUM_MAX_DEG)
        return NUM_ESIZE;
    for (k = 0; k < np; k++)
        if (!isfinite(p[k]))
            return NUM_ENONFINITE;
    if (p[0] == 0.0)
        return NUM_ESIZE;
    for (k = 0; k < np; k++)
        a[k] = p[k] / p[0];
    if (n == 1) {
        roots[0] = cplx(-a[1], 0.0);
        return NUM_OK;
    }
    /* start on a circle: radius the largest |a_k|^(1/k) (bounds every root by 2x) */
    r = 0.0;
    for (k = 1; k <= n; k++) {
        double t = det_pow(fabs(a[k]), 1.0 / k);
        if (t > r)
            r = t;
    }
    if (r == 0.0) { /* x^n */
        for (i = 0; i < n; i++)
            roots[i] = cplx(0.0, 0.0);
        return NUM_OK;
    }
    for (i = 0; i < n; i++) {
        double ang = 2.0 * 3.14159265358979323846 * i / n + 0.4;
        z[i] = cplx(r * det_cos(ang), r * det_sin(ang));
    }
    for (it = 0; it < 500; it++) {
        int done = 1;
        for (i = 0; i < n; i++) {
            Cplx f, df, ratio, sum = cplx(0.0, 0.0), w;
            double az = cplx_abs(z[i]), bound = 0.0;
            horner2(a, np, z[i], &f, &df);
            if (f.re == 0.0 && f.im == 0.0)
                continue;
            /* |p(z)| at the rounding level of its evaluation: z is a root as far
             * as double arithmetic can tell (multiple roots never get further) */
            for (k = 0; k < np; k++)
                bound = bound * az + fabs(a[k]);
            if (cplx_abs(f) <= 8.0 * np * 2.220446049250313e-16 * bound)
                continue;
            ratio = cplx_div(f, df);
            for (j = 0; j < n; j++) {
                if (j == i)
                    continue;
                sum = cplx_add(sum, cplx_div(cplx(1.0, 0.0), cplx_sub(z[i], z[j])));
            }
            w = cplx_div(ratio, cplx_sub(cplx(1.0, 0.0), cplx_mul(ratio, sum)));
            if (!(isfinite(w.re) && isfinite(w.im)))
                return NUM_ENOCONV;
            z[i] = cplx_sub(z[i], w);
            if (cplx_abs(w) > 1e-15 * cplx_abs(z[i]))
                done = 0;
        }
        if (done)
            break;
    }
    if (it == 500)
        return NUM_ENOCONV;
    /* Newton polishing in double-double on the original coefficients */
    for (i = 0; i < n; i++) {
        DCplx x, f, df, w;
        double sep = INFINITY, aw;
        for (j = 0; j < n; j++)
            if (j != i) {
                double d = cplx_abs(cplx_sub(z[i], z[j]));
                if (d < sep)
                    sep = d;
            }
        x.re = det_dd(z[i].re);
        x.im = det_dd(z[i].im);
        for (it = 0; it < 6; it++) {
            horner2dd(p, np, x, &f, &df);
            if (dc_is_zero(f))
                break;
            if (dc_is_zero(df))
                break;
            w = dc_div(f, df);
            aw = dc_abs(w);
            /* a step that would leave the root's neighbourhood is not a polish */
            if (!(aw < 0.25 * sep))
                break;
            x.re = det_dd_sub(x.re, w.re);
            x.im = det_dd_sub(x.im, w.im);
            if (aw <= 1e-19 * dc_abs(x))
                break;
        }
        roots[i] = cplx(x.re.hi, x.im.hi);
        if (!(isfinite(roots[i].re) && isfinite(roots[i].im)))
            return NUM_ENONFINITE;
    }
    return NUM_OK;
}

int poly_from_roots(const Cplx *roots, int nr, Cplx *out)
{
    int k, j;
    if (nr < 0 || nr > NUM_MAX_DEG)
        return NUM_ESIZE;
    out[0] = cplx(1.0, 0.0);
    for (k = 0; k < nr; k++) {
        /* out(x) * (x - r_k) as np.convolve(out, [1, -r_k]) */
        Cplx mr = cplx(-roots[k].re, -roots[k].im);
        out[k + 1] = cplx_mul(out[k], mr);
        for (j = k; j >= 1; j--)
            out[j] = cplx_add(out[j], cplx_mul(out[j - 1], mr));
    }
    return NUM_OK;
}

/* ---- real matrices ---------------------------------------------------------- */
void mat_mul(int n, int k, int m, const double *A, const double *B, double *C)
{
    int i, j, l;
    for (i = 0; i < n; i++)
        for (j = 0; j < m; j++) {
            double s = 0.0;
            for (l = 0; l < k; l++)
                s += A[i * k + l] * B[l * m + j];
            C[i * m + j] = s;
        }
}

void mat_vec(int n, int m, const double *A, const double *x, double *y)
{
    int i, j;
    for (i = 0; i < n; i++) {
        double s = 0.0;
        for (j = 0; j < m; j++)
            s += A[i * m + j] * x[j];
        y[i] = s;
    }
}

void mat_identity(int n, double *A)
{
    int i;
    memset(A, 0, sizeof(double) * (size_t)n * (size_t)n);
    for (i = 0; i < n; i++)
        A[i * n + i] = 1.0;
}

int mat_lu(int n, double *A, int *piv)
{
    int i, j, k;
    if (n < 1 || n > NUM_MAX_N)
        return NUM_ESIZE;
    for (k = 0; k < n; k++) {
        int p = k;
        double best = fabs(A[k * n + k]);
        for (i = k + 1; i < n; i++)
            if (fabs(A[i * n + k]) > best) {
                best = fabs(A[i * n + k]);
                p = i;
            }
        piv[k] = p;
        if (!(best > 0.0))
            return NUM_ESINGULAR;
        if (p != k)
            for (j = 0; j < n; j++) {
                double t = A[k * n + j];
                A[k * n + j] = A[p * n + j];
                A[p * n + j] = t;
            }
        for (i = k + 1; i < n; i++) {
            double f = A[i * n + k] / A[k * n + k];
            A[i * n + k] = f;
            for (j = k + 1; j < n; j++)
                A[i * n + j] -= f * A[k * n + j];
        }
    }
    return NUM_OK;
}

void mat_lu_solve(int n, const double *LU, const int *piv, double *B, int nrhs)
{
    int i, j, c;
    for (i = 0; i < n; i++)
        if (piv[i] != i)
            for (c = 0; c < nrhs; c++) {
                double t = B[i * nrhs + c];
                B[i * nrhs + c] = B[piv[i] * nrhs + c];
                B[piv[i] * nrhs + c] = t;
            }
    for (c = 0; c < nrhs; c++) {
        for (i = 1; i < n; i++) {
            double s = B[i * nrhs + c];
            for (j = 0; j < i; j++)
                s -= LU[i * n + j] * B[j * nrhs + c];
            B[i * nrhs + c] = s;
        }
        for (i = n - 1; i >= 0; i--) {
            double s = B[i * nrhs + c];
            for (j = i + 1; j < n; j++)
                s -= LU[i * n + j] * B[j * nrhs + c];
            B[i * nrhs + c] = s / LU[i * n + i];
        }
    }
}

int mat_solve(int n, const double *A, double *B, int nrhs)
{
    double LU[NUM_MAX_N * NUM_MAX_N];
    int piv[NUM_MAX_N], rc;
    if (n < 1 || n > NUM_MAX_N)
        return NUM_ESIZE;
    memcpy(LU, A, sizeof(double) * (size_t)n * (size_t)n);
    rc = mat_lu(n, LU, piv);
    if (rc)
        return rc;
    mat_lu_solve(n, LU, piv, B, nrhs);
    return NUM_OK;
}

int mat_inv(int n, const double *A, double *Ainv)
{
    if (n < 1 || n > NUM_MAX_N)
        return NUM_ESIZE;
    mat_identity(n, Ainv);
    return mat_solve(n, A, Ainv, n);
}

static double norm1(int n, const double *A)
{
    double best = 0.0;
    int i, j;
    for (j = 0; j < n; j++) {
        double s = 0.0;
        for (i = 0; i < n; i++)
            s += fabs(A[i * n + j]);
        if (s > best || isnan(s))
            best = s;
    }
    return best;
}

int mat_expm(int n, const double *A, double *E)
{
    /* Pade coefficients b_0..b_m of the [m/m] approximant of exp */
    static const double b3[] = {120.0, 60.0, 12.0, 1.0};
    static const double b5[] = {30240.0, 15120.0, 3360.0, 420.0, 30.0, 1.0};
    static const double b7[] = {17297280.0, 8648640.0, 1995840.0, 277200.0, 25200.0, 1512.0, 56.0, 1.0};
    static const double b9[] = {17643225600.0, 8821612800.0, 2075673600.0, 302702400.0, 30270240.0,
                                2162160.0, 110880.0, 3960.0, 90.0, 1.0};
    static const double b13[] = {64764752532480000.0, 32382376266240000.0, 7771770303897600.0,
                                 1187353796428800.0, 129060195264000.0, 10559470521600.0,
                                 670442572800.0, 33522128640.0, 1323241920.0, 40840800.0,
                                 960960.0, 16380.0, 182.0, 1.0};
    /* largest 1-norm for which degree m reaches unit roundoff (Higham 2005) */
    static const double theta[] = {1.495585217958292e-2, 2.539398330063230e-1,
                                   9.504178996162932e-1, 2.097847961257068e0};
    static const int degs[] = {3, 5, 7, 9};
    double X[NUM_MAX_N * NUM_MAX_N], A2[NUM_MAX_N * NUM_MAX_N], P[NUM_MAX_N * NUM_MAX_N];
    double U[NUM_MAX_N * NUM_MAX_N], V[NUM_MAX_N * NUM_MAX_N], T[NUM_MAX_N * NUM_MAX_N];
    double nrm;
    int nn = n * n, i, s = 0, m = 13, rc;
    const double *b = b13;
    if (n < 1 || n > NUM_MAX_N)
        return NUM_ESIZE;
    for (i = 0; i < nn; i++)
        if (!isfinite(A[i]))
            return NUM_ENONFINITE;
    memcpy(X, A, sizeof(double) * (size_t)nn);
    nrm = norm1(n, X);
    for (i = 0; i < 4; i++)
        if (nrm <= theta[i]) {
            m = degs[i];
            b = i == 0 ? b3 : i == 1 ? b5 : i == 2 ? b7 : b9;
            break;
        }
    if (m == 13 && nrm > 5.371920351148152e0) {
        /* s = ceil(log2(q)) exactly, from q's binary exponent (no libm log2, whose last bit
         * differs between C runtimes): q = f 2^e, f in [1/2, 1) */
        double q = nrm / 5.371920351148152e0, f;
        int e;
        if (!isfinite(q))
            return NUM_ENONFINITE;
        f = frexp(q, &e);
        s = f == 0.5 ? e - 1 : e;
        if (s < 0)
            s = 0;
        if (s > 1000)
            return NUM_ENONFINITE;
        {
            double sc = ldexp(1.0, -s);
            for (i = 0; i < nn; i++)
                X[i] *= sc;
        }
    }
    mat_mul(n, n, n, X, X, A2);
    if (m < 13) {
        /* U = X * (b_1 I + b_3 X^2 + ...), V = b_0 I + b_2 X^2 + ... */
        int k;
        double W[NUM_MAX_N * NUM_MAX_N];
        mat_identity(n, P); /* P = X^(2j) */
        memset(W, 0, sizeof(double) * (size_t)nn);
        memset(V, 0, sizeof(double) * (size_t)nn);
        for (k = 0; 2 * k <= m; k++) {
            for (i = 0; i < nn; i++) {
                V[i] += b[2 * k] * P[i];
                if (2 * k + 1 <= m)
                    W[i] += b[2 * k + 1] * P[i];
            }
            if (2 * (k + 1) <= m) {
                mat_mul(n, n, n, P, A2, T);
                memcpy(P, T, sizeof(double) * (size_t)nn);
            }
        }
        mat_mul(n, n, n, X, W, U);
    } else {
        double A4[NUM_MAX_N * NUM_MAX_N], A6[NUM_MAX_N * NUM_MAX_N], W[NUM_MAX_N * NUM_MAX_N];
        mat_mul(n, n, n, A2, A2, A4);
        mat_mul(n, n, n, A4, A2, A6);
        /* U = X [A6 (b13 A6 + b11 A4 + b9 A2) + b7 A6 + b5 A4 + b3 A2 + b1 I] */
        for (i = 0; i < nn; i++)
            T[i] = b[13] * A6[i] + b[11] * A4[i] + b[9] * A2[i];
        mat_mul(n, n, n, A6, T, W);
        for (i = 0; i < nn; i++)
            W[i] += b[7] * A6[i] + b[5] * A4[i] + b[3] * A2[i];
        for (i = 0; i < n; i++)
            W[i * n + i] += b[1];
        mat_mul(n, n, n, X, W, U);
        /* V = A6 (b12 A6 + b10 A4 + b8 A2) + b6 A6 + b4 A4 + b2 A2 + b0 I */
        for (i = 0; i < nn; i++)
            T[i] = b[12] * A6[i] + b[10] * A4[i] + b[8] * A2[i];
        mat_mul(n, n, n, A6, T, V);
        for (i = 0; i < nn; i++)
            V[i] += b[6] * A6[i] + b[4] * A4[i] + b[2] * A2[i];
        for (i = 0; i < n; i++)
            V[i * n + i] += b[0];
    }
    /* (V - U) E = (V + U) */
    for (i = 0; i < nn; i++) {
        P[i] = V[i] - U[i];
        E[i] = V[i] + U[i];
    }
    rc = mat_solve(n, P, E, n);
    if (rc)
        return rc;
    for (i = 0; i < s; i++) {
        mat_mul(n, n, n, E, E, T);
        memcpy(E, T, sizeof(double) * (size_t)nn);
    }
    for (i = 0; i < nn; i++)
        if (!isfinite(E[i]))
            return NUM_ENONFINITE;
    return NUM_OK;
}

int zoh_discretise(int n, int m, const double *A, const double *B, double h, double *Phi, double *Gam)
{
    double M[NUM_MAX_N * NUM_MAX_N], E[NUM_MAX_N * NUM_MAX_N];
    int N = n + m, i, j, rc;
    if (n < 1 || m < 1 || N > NUM_MAX_N)
        return NUM_ESIZE;
    if (!(isfinite(h) && h > 0.0))
        return NUM_ENONFINITE;
    memset(M, 0, sizeof(double) * (size_t)N * (size_t)N);
    for (i = 0; i < n; i++) {
        for (j = 0; j < n; j++)
            M[i * N + j] = A[i * n + j] * h;
        for (j = 0; j < m; j++)
            M[i * N + n + j] = B[i * m + j] * h;
    }
    rc = mat_expm(N, M, E);
    if (rc)
        return rc;
    for (i = 0; i < n; i++) {
        for (j = 0; j < n; j++)
            Phi[i * n + j] = E[i * N + j];
        for (j = 0; j < m; j++)
            Gam[i * m + j] = E[i * N + n + j];
    }
    return NUM_OK;
}

static void transpose(int n, int m, const double *A, double *At)
{
    int i, j;
    for (i = 0; i < n; i++)
        for (j = 0; j < m; j++)
            At[j * n + i] = A[i * m + j];
}

int dare_solve(int n, int m, const double *A, const double *B, const double *Q, const double *R, double *X)
{
    /* structure-preserving doubling: A_k, G_k, H_k with A_0 = A,
     * G_0 = B R^-1 B', H_0 = Q; W = I + G_k H_k;
     * A_{k+1} = A_k W^-1 A_k, G_{k+1} = G_k + A_k W^-1 G_k A_k',
     * H_{k+1} = H_k + A_k' H_k W^-1 A_k  ->  X */
    double Ak[NUM_MAX_N * NUM_MAX_N], G[NUM_MAX_N * NUM_MAX_N], H[NUM_MAX_N * NUM_MAX_N];
    double W[NUM_MAX_N * NUM_MAX_N], T1[NUM_MAX_N * NUM_MAX_N], T2[NUM_MAX_N * NUM_MAX_N];
    double WiA[NUM_MAX_N * NUM_MAX_N], WiG[NUM_MAX_N * NUM_MAX_N], At[NUM_MAX_N * NUM_MAX_N];
    double RB[NUM_MAX_N * NUM_MAX_N], Bt[NUM_MAX_N * NUM_MAX_N];
    double LU[NUM_MAX_N * NUM_MAX_N];
    int piv[NUM_MAX_N];
    int nn = n * n, i, j, it, rc;
    if (n < 1 || n > NUM_MAX_N || m < 1 || m > n)
        return NUM_ESIZE;
    for (i = 0; i < nn; i++)
        if (!isfinite(A[i]) || !isfinite(Q[i]))
            return NUM_ENONFINITE;
    for (i = 0; i < n * m; i++)
        if (!isfinite(B[i]))
            return NUM_ENONFINITE;
    for (i = 0; i < m * m; i++)
        if (!isfinite(R[i]))
            return NUM_ENONFINITE;
    /* G = B R^-1 B' */
    transpose(n, m, B, Bt);          /* m x n */
    memcpy(RB, Bt, sizeof(double) * (size_t)(m * n));
    rc = mat_solve(m, R, RB, n);     /* R^-1 B' */
    if (rc)
        return rc;
    mat_mul(n, m, n, B, RB, G);
    for (i = 0; i < n; i++)
        for (j = 0; j < i; j++) { /* symmetrise */
            double s = 0.5 * (G[i * n + j] + G[j * n + i]);
            G[i * n + j] = G[j * n + i] = s;
        }
    memcpy(Ak, A, sizeof(double) * (size_t)nn);
    memcpy(H, Q, sizeof(double) * (size_t)nn);
    for (it = 0; it < 100; it++) {
        double dn = 0.0, hn = 0.0;
        mat_mul(n, n, n, G, H, W);
        for (i = 0; i < n; i++)
            W[i * n + i] += 1.0;
        memcpy(LU, W, sizeof(double) * (size_t)nn);
        rc = mat_lu(n, LU, piv);
        if (rc)
            return rc;
        memcpy(WiA, Ak, sizeof(double) * (size_t)nn);
        mat_lu_solve(n, LU, piv, WiA, n); /* W^-1 A_k */
        memcpy(WiG, G, sizeof(double) * (size_t)nn);
        mat_lu_solve(n, LU, piv, WiG, n); /* W^-1 G_k */
        transpose(n, n, Ak, At);
        /* H += A' H W^-1 A */
        mat_mul(n, n, n, H, WiA, T1);
        mat_mul(n, n, n, At, T1, T2);
        for (i = 0; i < nn; i++) {
            dn += fabs(T2[i]);
            H[i] += T2[i];
        }
        /* G += A W^-1 G A' */
        mat_mul(n, n, n, WiG, At, T1);
        mat_mul(n, n, n, Ak, T1, T2);
        for (i = 0; i < nn; i++)
            G[i] += T2[i];
        /* A = A W^-1 A */
        mat_mul(n, n, n, Ak, WiA, T1);
        memcpy(Ak, T1, sizeof(double) * (size_t)nn);
        for (i = 0; i < n; i++)
            for (j = 0; j < i; j++) {
                double s = 0.5 * (H[i * n + j] + H[j * n + i]);
                H[i * n + j] = H[j * n + i] = s;
                s = 0.5 * (G[i * n + j] + G[j * n + i]);
                G[i * n + j] = G[j * n + i] = s;
            }
        for (i = 0; i < nn; i++) {
            if (!isfinite(H[i]) || !isfinite(G[i]) || !isfinite(Ak[i]))
                return NUM_ENONFINITE;
            hn += fabs(H[i]);
        }
        if (dn <= 1e-15 * hn)
            break;
    }
    if (it == 100)
        return NUM_ENOCONV;
    memcpy(X, H, sizeof(double) * (size_t)nn);
    return NUM_OK;
}

/* ---- complex matrices -------------------------------------------------------- */
void cmat_mul(int n, int k, int m, const Cplx *A, const Cplx *B, Cplx *C)
{
    int i, j, l;
    for (i = 0; i < n; i++)
        for (j = 0; j < m; j++) {
            Cplx s = cplx(0.0, 0.0);
            for (l = 0; l < k; l++)
                s = cplx_add(s, cplx_mul(A[i * k + l], B[l * m + j]));
            C[i * m + j] = s;
        }
}

int cmat_solve(int n, const Cplx *A, Cplx *B, int nrhs)
{
    Cplx LU[NUM_MAX_N * NUM_MAX_N];
    int i, j, k, c;
    if (n < 1 || n > NUM_MAX_N)
        return NUM_ESIZE;
    memcpy(LU, A, sizeof(Cplx) * (size_t)n * (size_t)n);
    for (k = 0; k < n; k++) {
        int p = k;
        double best = cplx_abs(LU[k * n + k]);
        for (i = k + 1; i < n; i++)
            if (cplx_abs(LU[i * n + k]) > best) {
                best = cplx_abs(LU[i * n + k]);
                p = i;
            }
        if (!(best > 0.0))
            return NUM_ESINGULAR;
        if (p != k) {
            for (j = 0; j < n; j++) {
                Cplx t = LU[k * n + j];
                LU[k * n + j] = LU[p * n + j];
                LU[p * n + j] = t;
            }
            for (c = 0; c < nrhs; c++) {
                Cplx t = B[k * nrhs + c];
                B[k * nrhs + c] = B[p * nrhs + c];
                B[p * nrhs + c] = t;
            }
        }
        for (i = k + 1; i < n; i++) {
            Cplx f = cplx_div(LU[i * n + k], LU[k * n + k]);
            for (j = k + 1; j < n; j++)
                LU[i * n + j] = cplx_sub(LU[i * n + j], cplx_mul(f, LU[k * n + j]));
            for (c = 0; c < nrhs; c++)
                B[i * nrhs + c] = cplx_sub(B[i * nrhs + c], cplx_mul(f, B[k * nrhs + c]));
        }
    }
    for (c = 0; c < nrhs; c++)
        for (i = n - 1; i >= 0; i--) {
            Cplx s = B[i * nrhs + c];
            for (j = i + 1; j < n; j++)
                s = cplx_sub(s, cplx_mul(LU[i * n + j], B[j * nrhs + c]));
            B[i * nrhs + c] = cplx_div(s, LU[i * n + i]);
        }
    return NUM_OK;
}

int cmat_inv(int n, const Cplx *A, Cplx *Ainv)
{
    int i;
    if (n < 1 || n > NUM_MAX_N)
        return NUM_ESIZE;
    for (i = 0; i < n * n; i++)
        Ainv[i] = cplx(0.0, 0.0);
    for (i = 0; i < n; i++)
        Ainv[i * n + i] = cplx(1.0, 0.0);
    return cmat_solve(n, A, Ainv, n);
}
