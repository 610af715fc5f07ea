/* Truncated Taylor series ("jets") for exact derivatives of the sliding manifolds
 * (the C twin of src/nanopos/control/jets.py; same operations in the same order).
 *
 * A jet of length L holds the normalised Taylor coefficients c_k = x^(k)(t0) / k!,
 * k = 0..L-1, of a signal at one instant.  Sums, products and the signed power
 * [x]^r = |x|^r sign(x) of jets are the jets of the sums, products and powers, so
 * every derivative the control law needs (paper Eq. 9-13) is exact to rounding.
 *
 * Every function writes the first L coefficients of `out` (a caller-owned array of
 * at least L entries).  `out` may alias an input for jet_add, jet_scale and
 * jet_axpy, not for jet_mul, jet_shift or jet_spow.
 *
 * Signed power: p = [x]^r satisfies x p' = r x' p, i.e.
 *     k c_0 p_k = sum_{j=1..k} ((r + 1) j - k) c_j p_{k-j},   p_0 = [c_0]^r.
 * The recurrence divides by c_0; at c_0 = 0 the jet has its own branch: with m the
 * index of the first non-zero coefficient, [x]^r = O(t^(m r)), so every coefficient
 * below m r is exactly 0 (the non-singular case: the exponents exceed the number of
 * derivatives taken).  An odd-integer exponent is an ordinary power.  Any other case
 * has no finite coefficient and is reported (JET_SINGULAR).
 */
#ifndef NANOPOS_JETS_H
#define NANOPOS_JETS_H

/* longest jet: design order n <= 10 needs n + 1 coefficients */
#define JET_MAX 11

enum {
    JET_OK = 0,
    JET_OVERFLOW = 1,  /* |c_0|^r overflows (Python's OverflowError of x ** r) */
    JET_SINGULAR = 2   /* c_0 = 0 and a needed coefficient is not finite */
};

/* [x]^r = |x|^r sign(x); 0 at x = 0 and for a NaN x (as the Python signed_pow) */
double jet_signed_pow(double x, double r);

void jet_add(const double *a, const double *b, double *out, int L);
void jet_scale(const double *a, double s, double *out, int L);
/* out = s*a + b */
void jet_axpy(double s, const double *a, const double *b, double *out, int L);
void jet_mul(const double *a, const double *b, double *out, int L);
/* jet of d/dt (length L from an input of length L + 1): (k+1) c_{k+1} */
void jet_shift(const double *a, double *out, int L);
/* jet of [a]^r; `integer`: if non-zero, r equals this odd integer and [x]^r = x^r.
 * Answers JET_OK, JET_OVERFLOW or JET_SINGULAR (then `out` is unspecified);
 * L <= JET_MAX. */
int jet_spow(const double *a, double r, double *out, int L, int integer);

#endif
