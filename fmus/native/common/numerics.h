/* Small dense numerics for the native models (C99, libm only, no allocation).
 *
 * Every routine works on caller-owned fixed-size arrays (row-major, n x m
 * doubles, n <= NUM_MAX_N) and on the stack; nothing here allocates or keeps
 * state.  A routine that can fail returns 0 on success and a NUM_E* code
 * otherwise (its outputs are then unspecified; callers compute into locals).
 *
 * Conventions
 *  - polynomials: coefficient arrays with the HIGHEST power first (numpy's
 *    convention: p[0] x^(np-1) + ... + p[np-1]), length np = degree + 1;
 *  - matrices: row-major, A[i*n + j] is row i, column j;
 *  - complex numbers: the struct Cplx below, with the arithmetic of CPython's
 *    complex type operation for operation (so that results agree with the
 *    Python oracle to the last bit where the same operations are done).
 */
#ifndef NANOPOS_NUMERICS_H
#define NANOPOS_NUMERICS_H

/* largest matrix dimension handled: the InverseFilter's 2*(m+1) <= 22 expm,
 * the observer's N <= 12, the plant's 10 (+1 for the ZOH augmentation) */
#define NUM_MAX_N 24
/* largest polynomial degree handled by poly_roots / poly_from_roots */
#define NUM_MAX_DEG 24

enum {
    NUM_OK = 0,
    NUM_ESIZE = 1,      /* a dimension is < 1 or > NUM_MAX_N (NUM_MAX_DEG) */
    NUM_ESINGULAR = 2,  /* a pivot is exactly zero / the matrix is singular */
    NUM_ENOCONV = 3,    /* an iteration did not converge */
    NUM_ENONFINITE = 4  /* an input or a result is not finite */
};

/* ---- complex scalars ---------------------------------------------------- */
typedef struct { double re, im; } Cplx;

Cplx cplx(double re, double im);
Cplx cplx_add(Cplx a, Cplx b);
Cplx cplx_sub(Cplx a, Cplx b);
/* (a.re*b.re - a.im*b.im, a.re*b.im + a.im*b.re): CPython's and numpy's product */
Cplx cplx_mul(Cplx a, Cplx b);
/* a * x for a real x, as CPython 3.11 does it (x promoted to complex(x, 0)) */
Cplx cplx_scale(Cplx a, double x);
/* a / b with CPython's _Py_c_quot (Smith's method: ratio, denom, divide);
 * b == 0 gives (nan, nan) -- callers never divide by zero */
Cplx cplx_div(Cplx a, Cplx b);
/* a / b with numpy's complex128 division (ratio, scl = 1/denom, multiply) */
Cplx cplx_div_np(Cplx a, Cplx b);
/* cmath.exp for a finite argument: l = exp(re); (l*cos(im), l*sin(im)) */
Cplx cplx_exp(Cplx a);
double cplx_abs(Cplx a);               /* hypot(re, im) */
Cplx cplx_conj(Cplx a);

/* Python's repr of a float (shortest round-trip digits, '1e-05', '5.0',
 * 'nan', 'inf'), for messages that read like the Python ones; buf >= 32 */
void num_repr(double x, char *buf, int n);

/* ---- polynomials (highest power first) ---------------------------------- */
/* out = a * b (np.polymul/np.convolve: out[k] = sum_i a[i]*b[k-i], i ascending);
 * out has na + nb - 1 entries and must not alias a or b.  Returns na + nb - 1. */
int poly_mul(const double *a, int na, const double *b, int nb, double *out);
/* np.polyval at a complex point: y = 0; for each p[k]: y = y*x + p[k] */
Cplx poly_eval(const double *p, int np, Cplx x);
/* np.polyder: np - 1 coefficients p[k]*(np-1-k); returns np - 1 */
int poly_der(const double *p, int np, double *out);
/* All np - 1 complex roots of p (p[0] != 0, all finite), written to roots[]
 * in no particular order.  Method: simultaneous Aberth-Ehrlich iterations on
 * the monic polynomial in double, then each root polished by Newton steps on
 * the original coefficients evaluated in long double (where long double is
 * wider than double the roots are then those of the double coefficients to
 * about an ulp; np.roots, eigenvalues of the companion matrix, is backward
 * stable only: the two agree to its error, ~1e-15 relative for the plant).
 * Returns NUM_OK, NUM_ESIZE (np < 2 or degree > NUM_MAX_DEG), NUM_ENONFINITE
 * or NUM_ENOCONV. */
int poly_roots(const double *p, int np, Cplx *roots);
/* np.poly(roots): monic polynomial with the given roots, nr + 1 complex
 * coefficients (highest first), by successive products with (x - r_k) */
int poly_from_roots(const Cplx *roots, int nr, Cplx *out);

/* ---- real matrices (row-major) ------------------------------------------ */
/* C (n x m) = A (n x k) * B (k x m); C must not alias A or B */
void mat_mul(int n, int k, int m, const double *A, const double *B, double *C);
/* y (n) = A (n x m) x (m) */
void mat_vec(int n, int m, const double *A, const double *x, double *y);
void mat_identity(int n, double *A);
/* LU with partial pivoting in place: A = P L U; piv[i] the row swapped with i.
 * Returns NUM_OK or NUM_ESINGULAR (an exactly zero pivot) / NUM_ESIZE */
int mat_lu(int n, double *A, int *piv);
/* solves (LU from mat_lu) X = B in place, B is n x nrhs */
void mat_lu_solve(int n, const double *LU, const int *piv, double *B, int nrhs);
/* X = A^-1 B, B (n x nrhs) overwritten; A is not changed */
int mat_solve(int n, const double *A, double *B, int nrhs);
/* Ainv = A^-1 (may not alias A) */
int mat_inv(int n, const double *A, double *Ainv);
/* E = exp(A): scaling and squaring with a degree-13 Pade approximant
 * (Higham 2005; lower degrees for small norms), the 1-norm deciding the
 * scaling.  Returns NUM_OK, NUM_ESIZE, NUM_ENONFINITE, NUM_ESINGULAR. */
int mat_expm(int n, const double *A, double *E);
/* Exact zero-order-hold discretisation of x' = A x + B w (A n x n, B n x m)
 * over a step h > 0: Phi = exp(A h), Gam = int_0^h exp(A s) ds B, from the
 * exponential of the augmented matrix [[A h, B h], [0, 0]] (n + m <= NUM_MAX_N) */
int zoh_discretise(int n, int m, const double *A, const double *B, double h,
                   double *Phi, double *Gam);
/* Stabilising solution X (n x n, symmetric) of the discrete algebraic Riccati
 * equation  A' X A - X - A' X B (R + B' X B)^-1 B' X A + Q = 0
 * (the convention of scipy.linalg.solve_discrete_are(A, B, Q, R)); A n x n,
 * B n x m, Q n x n symmetric >= 0, R m x m symmetric > 0, m <= n.
 * Method: the structure-preserving doubling algorithm (quadratic
 * convergence), stopped when the relative change of X is <= 1e-15 or after
 * 100 doublings (NUM_ENOCONV). */
int dare_solve(int n, int m, const double *A, const double *B, const double *Q,
               const double *R, double *X);

/* ---- complex matrices (row-major, Cplx) ---------------------------------- */
void cmat_mul(int n, int k, int m, const Cplx *A, const Cplx *B, Cplx *C);
/* X = A^-1 B in place (B n x nrhs), LU with partial pivoting on |.| */
int cmat_solve(int n, const Cplx *A, Cplx *B, int nrhs);
int cmat_inv(int n, const Cplx *A, Cplx *Ainv);

#endif
