/* Truncated Taylor series arithmetic: see jets.h (twin of src/nanopos/control/jets.py). */
#include "fmu_visibility.h" /* first: only the fmi2* functions are exported */
#include "detmath.h" /* exp, log, pow, sin, ...: the same bits on every platform */
#include "jets.h"

#include <math.h>

double jet_signed_pow(double x, double r)
{
    if (x > 0.0) return det_pow(x, r);
    if (x < 0.0) return -det_pow(-x, r);
    return 0.0;
}

void jet_add(const double *a, const double *b, double *out, int L)
{
    for (int k = 0; k < L; k++) out[k] = a[k] + b[k];
}

void jet_scale(const double *a, double s, double *out, int L)
{
    for (int k = 0; k < L; k++) out[k] = s * a[k];
}

void jet_axpy(double s, const double *a, const double *b, double *out, int L)
{
    for (int k = 0; k < L; k++) out[k] = s * a[k] + b[k];
}

void jet_mul(const double *a, const double *b, double *out, int L)
{
    for (int k = 0; k < L; k++) {
        double acc = 0.0;
        for (int j = 0; j <= k; j++) acc += a[j] * b[k - j];
        out[k] = acc;
    }
}

void jet_shift(const double *a, double *out, int L)
{
    for (int k = 0; k < L; k++) out[k] = (double)(k + 1) * a[k + 1];
}

int jet_spow(const double *a, double r, double *out, int L, int integer)
{
    double c0 = a[0];
    /* jets.py TINY: a subnormal leading coefficient is taken as 0 (its reciprocal
       overflows, 0 * inf is NaN); a NaN one takes the zero branch too, as in the Python */
    if (c0 >= 2.2250738585072014e-308 || c0 <= -2.2250738585072014e-308) {
        double p0 = jet_signed_pow(c0, r);
        /* x ** r of a finite x that overflows raises OverflowError in Python */
        if (isinf(p0) && isfinite(c0)) return JET_OVERFLOW;
        out[0] = p0;
        double inv = 1.0 / c0;
        double r1 = r + 1.0;
        for (int k = 1; k < L; k++) {
            double acc = 0.0;
            for (int j = 1; j <= k; j++) acc += (r1 * j - k) * a[j] * out[k - j];
            out[k] = acc * inv / k;
        }
        return JET_OK;
    }
    /* c0 == 0 (or subnormal, or NaN): its own branch */
    int m = 1; /* the first non-zero Taylor order above the (zero or subnormal) c0 */
    while (m < L && a[m] == 0.0) m++;
    for (int k = 0; k < L; k++) out[k] = 0.0;
    if (m == L) return JET_OK;  /* identically zero up to the order needed */
    if (integer) {
        /* x^r by repeated multiplication (r an odd integer: the sign is kept) */
        double tmp[JET_MAX];
        out[0] = 1.0;
        for (int i = 0; i < integer; i++) {
            jet_mul(out, a, tmp, L);
            for (int k = 0; k < L; k++) out[k] = tmp[k];
        }
        return JET_OK;
    }
    if ((double)(L - 1) < m * r) return JET_OK;  /* every coefficient needed lies below m r */
    return JET_SINGULAR;
}
