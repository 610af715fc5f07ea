/* GfntsmcController: global fast non-singular terminal sliding-mode control with the
 * inverse Bouc-Wen feedforward (the paper's Section 3), general design order n = 2..10.
 * Twin of src/nanopos/control/gfntsmc.py (the reference arithmetic _law_ref) and of
 * fmus/controller/gfntsmc_fmu.py (variables, presets, checks).
 *
 * Law, in scaled time tau = t/T with T = beta (so beta d/dt = d/dtau):
 *     s_0 = e = (y - y_d) / e_scale
 *     s_j = s_{j-1} + alpha [s_{j-1}]^(p_{j-1}/q_{j-1}) + beta ds_{j-1}/dt,  j = 1..n-1     (Eq. 8)
 *     ds_{n-1}/dt = -(phi1 s_{n-1} + phi2 [s_{n-1}]^(lam1/lam2) + phi3 [s_{n-1}]^(lam3/lam4)) (Eq. 15)
 * ds_{n-1}/dt = beta^(n-1) e^(n) + R(e, .., e^(n-1)) (Eq. 10), every derivative exact with
 * jets (common/jets.h); solving for e^(n) and adding the model gives
 *     V_c = y_d^(n) + e_scale e^(n) + sum_k a_k y^(k)                               (Eq. 13-14)
 * then H* = V_c / B~ (Eq. 19) and u from the inverse Bouc-Wen (Eq. 4): common/smc.h.
 * Reference derivatives beyond dy_ref are taken as zero.
 *
 * Exponent indices: p0..p8, q0..q8 are the paper's (n = 10); order n uses the last
 * n-1 pairs (p_{10-n}..p_8 for s_0..s_{n-2}).
 *
 * Integral action (ki_e, ki2_e >= 0; both 0: off, the law as above): the law tracks
 * y_ref + x_I with the slope dy_ref + dx_I, e = y_ref - sensor_gain*y_s [um],
 *     dx_I = ki_e e + x_2,   x_I <- x_I + h dx_I,   x_2 <- x_2 + h ki2_e e
 * (forward Euler: step k uses x_I(k), x_2(k); Gfntsmc._step_outer).
 *
 * Repetitive control (rc_period > 0; 0: off): a learned correction c, a table of
 * N = round(rc_period / h) samples (half to even, as Python's round) replayed once per
 * period, is added to the reference the law and the feedforward see.  At step k, phase
 * p = k mod N:
 *     r  = y_ref + x_I + c[p],   dr/dt = dy_ref + dx_I + (c[p+1 mod N] - c[p]) / h
 * (c read as a piecewise-linear signal: the one-step prediction of r meets c[p+1]), with
 * h the step as run (the snapped step of stepsize.h, known before the call through
 * smc_step_size).  After a successful step, with e the measured error of that step,
 * m = rc_lead (the loop's delay in samples) and K = rc_order, the learning update:
 *     j = p - m mod N,   R[j] = c[j] + gamma e,   c[j - K mod N] = sum_i w_i R[j - 2K + i mod N]
 *     (i = 0..2K, summed from i = 0, starting from 0.0),   w_i = binom(2K, i) / 4^K
 * i.e. c <- Q (c + gamma z^m e) once per period, Q the zero-phase binomial low-pass of
 * 2K + 1 taps (|Q| = cos(pi f h)^(2K) <= 1), gamma = rc_gain in (0, 2).  The first m steps
 * after a (re)start learn nothing (no error answers them yet).  The learning converges
 * where |Q (1 - gamma z^m T)| < 1 (T: the loop from r to y); Q's leak bounds what cannot be
 * learned (noise, content beyond Q's band).  c and R start at 0; a new step size whose N
 * differs restarts them.  N must lie in rc_lead + 2 rc_order + 2 .. RC_MAX (at
 * initialisation for the design step: an error; at a new step size: the step is
 * discarded).  The taps are binom(2K, i) rounded once to double (exact integers,
 * correctly rounded, half to even), divided by 4^K (exact): Python's
 * math.comb(2K, i) / 4.0 ** K (gfntsmc.py rc_taps) bit for bit.  The tables live in the
 * instance (the FMU state is a byte copy of it).
 */
#include "fmu_visibility.h" /* first: only the fmi2* functions are exported */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "model.h"
#include "jets.h"
#include "smc.h"
#include "GfntsmcController_vars.h"

typedef struct {
    int n;
    double T, e_scale, alpha, phi1, phi2, phi3, rho1, rho2;
    double r[9];        /* exponent of s_{j-1}, j = 1..n-1 */
    int r_int[9];       /* p when q == 1 (an ordinary odd power), else 0 */
    double a[SMC_NMAX]; /* design model a~_k (scaled) */
} GfLaw;

#define RC_MAX 8192                /* longest learned period in samples (gfntsmc.py RC_MAX) */
#define RC_ORDER_MAX 128           /* highest order K of the learning filter */
#define RC_LEAD_MAX 64             /* longest phase lead m */
#define RC_TAPS (2 * RC_ORDER_MAX + 1)

typedef struct {
    GfntsmcControllerVars v;
    Smc smc;
    int integral;                  /* ki_e > 0 or ki2_e > 0 */
    double x_i, x_2;               /* the integrators of the integral action */
    StepWarn warn;                 /* the step-size warning (stepsize.h) */
    GfLaw law;
    /* repetitive control (header) */
    int rc;                        /* rc_period > 0 */
    int rc_n;                      /* N: samples per period at the current step size */
    int rc_p;                      /* phase of the step being taken, 0..N-1 */
    int rc_k;                      /* steps taken since the (re)start, up to rc_lead */
    int rc_m, rc_K;                /* rc_lead, rc_order as initialised */
    double rc_period, rc_gamma;    /* rc_period [s], rc_gain as initialised */
    double rc_w[RC_TAPS];          /* the 2K + 1 taps w_i */
    double rc_c[RC_MAX];           /* learned correction c (N used) */
    double rc_r[RC_MAX];           /* c + gamma e before the filter (N used) */
} GfntsmcController;

/* preset 1 ("paper"): the Section 4.1 set on the nominal 10th-order model (n = 10) */
typedef struct {
    int design_modes, design_delay, delay_steps;
    double alpha, beta;
    int p[9], q[9];
    double phi1, phi2, phi3;
    int lam[4];
    double e_scale, kf_qv, kf_qw, kf_r;
} GfLawParams;

static const GfLawParams PAPER = {
    4, 2, 0, 0.005, 1e-4,
    {129, 115, 103, 89, 77, 63, 51, 37, 25}, {13, 13, 13, 13, 13, 13, 13, 13, 13},
    20.0, 20.0, 20.0, {3, 5, 9, 7}, 1.0, 0.05, 0.02, 1e-3,
};

static void set_defaults(void *p)
{
    memset(p, 0, sizeof(GfntsmcController));
    GfntsmcControllerVars_defaults(&((GfntsmcController *)p)->v);
}

/* the sliding law on jets (gfntsmc.py Gfntsmc._law_ref): scaled V~ = T^n V_c */
static int gf_law(const void *ctx, int n, const double *z, double yd, double dyd,
                  double *Vout, double *s, double *ds_last, char *msg)
{
    const GfLaw *g = &((const GfntsmcController *)ctx)->law;
    double A[JET_MAX], B[JET_MAX], P[JET_MAX];
    double *S = A, *Sn = B;
    char b1[32];
    const double T = g->T, es = g->e_scale, alpha = g->alpha;
    /* jet of s_0 = e in scaled time: c_k = e~_k / k!  (c_n = 0: e^(n) is solved for) */
    double f = 1.0;
    for (int k = 0; k < n; k++) {
        if (k > 1) f *= k;
        double ek = z[k] - (k == 0 ? yd : (k == 1 ? T * dyd : 0.0));
        S[k] = ek / (es * f);
    }
    S[n] = 0.0;
    for (int j = 1; j < n; j++) {
        int L = n - j + 1;
        if (alpha != 0.0) {
            int rc = jet_spow(S, g->r[j - 1], P, L, g->r_int[j - 1]);
            if (rc == JET_OVERFLOW) {
                snprintf(msg, SMC_MSG, "divergence guard: [s_%d]^r overflows (s_%d = %s)", j - 1, j - 1,
                         smc_repr(S[0], b1));
                return SMC_DIVERGED;
            }
            if (rc == JET_SINGULAR) {
                snprintf(msg, SMC_MSG, "[x]^%s at x = 0 (s_%d) has no finite derivative of order %d: "
                         "the exponent must exceed the derivative order", smc_repr(g->r[j - 1], b1), j - 1,
                         L - 1);
                return SMC_DIVERGED;
            }
            for (int k = 0; k < L; k++) Sn[k] = S[k] + alpha * P[k] + (k + 1) * S[k + 1];
        } else {
            for (int k = 0; k < L; k++) Sn[k] = S[k] + (k + 1) * S[k + 1];
        }
        double v = Sn[0];
        if (!(fabs(v) <= SMC_S_BOUND)) {
            snprintf(msg, SMC_MSG, "divergence guard: s_%d = %s (bound 1e+100)", j, smc_repr(v, b1));
            return SMC_DIVERGED;
        }
        s[j - 1] = v;
        double *t = S; S = Sn; Sn = t;
    }
    double sl = S[0];
    double R = S[1];  /* ds_{n-1}/dtau with e^(n) = 0 */
    double q1 = jet_signed_pow(sl, g->rho1), q2 = jet_signed_pow(sl, g->rho2);
    if ((isinf(q1) || isinf(q2)) && isfinite(sl)) {  /* Python's OverflowError of x ** r */
        snprintf(msg, SMC_MSG, "divergence guard: [s_%d]^(lam3/lam4) overflows (s_%d = %s)", n - 1, n - 1,
                 smc_repr(sl, b1));
        return SMC_DIVERGED;
    }
    double reach = g->phi1 * sl + g->phi2 * q1 + g->phi3 * q2;
    double target = -T * reach;  /* ds_{n-1}/dtau demanded by Eq. 15 */
    *ds_last = target / T;
    double en = target - R;      /* the coefficient of e~_n in ds_{n-1}/dtau is exactly 1 */
    double V = es * en;          /* Eq. 13-14 */
    for (int k = 0; k < n; k++) V += g->a[k] * z[k];
    *Vout = V;
    return SMC_OK;
}

/* ---- repetitive control ---------------------------------------------------------------- */
/* unsigned integers below 2^288 as nine 32-bit limbs, least significant first: binom(2K, i)
 * <= binom(256, 128) < 2^252, times (2K - i) <= 256 during the recurrence < 2^260 */
#define BIG_LIMBS 9

/* a <- a * f / d, exact (the caller knows d divides a * f); f, d <= 2^16 */
static void big_mul_div(uint32_t *a, uint32_t f, uint32_t d)
{
    uint64_t carry = 0;
    for (int i = 0; i < BIG_LIMBS; i++) {
        uint64_t x = (uint64_t)a[i] * f + carry;
        a[i] = (uint32_t)x;
        carry = x >> 32;
    }
    uint64_t rem = 0;
    for (int i = BIG_LIMBS - 1; i >= 0; i--) {
        uint64_t x = (rem << 32) | a[i];
        a[i] = (uint32_t)(x / d);
        rem = x % d;
    }
}

static int big_bit(const uint32_t *a, int b) { return (int)((a[b / 32] >> (b % 32)) & 1u); }

/* the double nearest to a, ties to even (CPython's int -> float conversion) */
static double big_to_double(const uint32_t *a)
{
    int bits = 32 * BIG_LIMBS;
    while (bits > 0 && !big_bit(a, bits - 1)) bits--;
    if (bits == 0) return 0.0;
    int shift = bits > 53 ? bits - 53 : 0;
    uint64_t mant = 0;
    for (int b = bits - 1; b >= shift; b--) mant = (mant << 1) | (uint64_t)big_bit(a, b);
    if (shift > 0 && big_bit(a, shift - 1)) {  /* at least half an ulp below the kept bits */
        int sticky = 0;
        for (int b = shift - 2; b >= 0 && !sticky; b--) sticky = big_bit(a, b);
        if (sticky || (mant & 1u)) mant++;      /* above half, or a tie to the even neighbour */
    }
    return ldexp((double)mant, shift);          /* mant <= 2^53: exact */
}

/* w_i = binom(2K, i) / 4^K, i = 0..2K (gfntsmc.py rc_taps): each binomial exact, rounded
 * once to double, then divided by 4^K = 2^(2K) (exact) */
static void rc_binomial_taps(int K, double *w)
{
    uint32_t b[BIG_LIMBS] = {1u};
    const double four_k = ldexp(1.0, 2 * K);
    for (int i = 0; i <= 2 * K; i++) {
        w[i] = big_to_double(b) / four_k;
        if (i < 2 * K) big_mul_div(b, (uint32_t)(2 * K - i), (uint32_t)(i + 1));
    }
}

/* N = round(rc_period / h) (half to even) and its range (Gfntsmc._rc_samples): 0, or 1
 * with the message in msg (SMC_MSG) */
static int rc_samples(const GfntsmcController *g, double h, int *n, char *msg)
{
    char b1[32], b2[32];
    const double q = nearbyint(g->rc_period / h);  /* default rounding mode: half to even */
    const int lo = g->rc_m + 2 * g->rc_K + 2;
    if (!((double)lo <= q && q <= (double)RC_MAX)) {
        snprintf(msg, SMC_MSG, "parameter rc_period = %s s is %.0f samples of h = %s s: repetitive "
                 "control needs rc_lead + 2 rc_order + 2 = %d to %d samples", smc_repr(g->rc_period, b1),
                 q, smc_repr(h, b2), lo, RC_MAX);
        return 1;
    }
    *n = (int)q;
    return 0;
}

/* Gfntsmc._rc_reset: empty tables of N samples, phase 0, nothing learned */
static void rc_restart(GfntsmcController *g, int n)
{
    g->rc_n = n;
    memset(g->rc_c, 0, sizeof g->rc_c);
    memset(g->rc_r, 0, sizeof g->rc_r);
    g->rc_p = 0;
    g->rc_k = 0;
}

/* Gfntsmc._rc_learn: after the step of phase p with measured error e (header) */
static void rc_learn(GfntsmcController *g, double e)
{
    const int N = g->rc_n, m = g->rc_m, K = g->rc_K, p = g->rc_p;
    g->rc_p = p + 1 < N ? p + 1 : 0;
    if (g->rc_k < m) {
        g->rc_k++;
        return;
    }
    double *c = g->rc_c, *R = g->rc_r;
    const int j = p >= m ? p - m : p - m + N;
    R[j] = c[j] + g->rc_gamma * e;
    int i = j - 2 * K;
    if (i < 0) i += N;
    double acc = 0.0;
    for (int t = 0; t <= 2 * K; t++) {
        acc += g->rc_w[t] * R[i];
        i = i + 1 < N ? i + 1 : 0;
    }
    i = j - K;
    c[i >= 0 ? i : i + N] = acc;
}

static int fail(const ModelLog *log, const char *what)
{
    model_log(log, MODEL_ERROR, "invalid parameters: %s", what);
    return MODEL_ERROR;
}

static int positive_real(const ModelLog *log, const char *name, double v)
{
    char b[32], m[SMC_MSG];
    if (!isfinite(v)) snprintf(m, sizeof m, "parameter %s = %s is not finite", name, smc_repr(v, b));
    else if (!(v > 0.0)) snprintf(m, sizeof m, "parameter %s = %s must be > 0", name, smc_repr(v, b));
    else return 0;
    fail(log, m);
    return 1;
}

static int odd_int(const ModelLog *log, const char *name, int v)
{
    char m[SMC_MSG];
    if (v > 0 && v % 2 == 1) return 0;
    snprintf(m, sizeof m, "parameter %s = %d must be a positive odd integer", name, v);
    fail(log, m);
    return 1;
}

static int initialize(void *p, double t0, const ModelLog *log)
{
    GfntsmcController *g = (GfntsmcController *)p;
    GfntsmcControllerVars *v = &g->v;
    char m[SMC_MSG], b[32];
    (void)t0;
    if (v->preset != 0 && v->preset != 1) {
        snprintf(m, sizeof m, "parameter preset = %d must be 0 (tuned) or 1 (paper)", v->preset);
        return fail(log, m);
    }
    /* the checks the pythonfmu twin applies when a parameter is set (gfntsmc_fmu.py CHECKS),
     * whatever the preset and the design order use */
    {
        const int pv[9] = {v->p0, v->p1, v->p2, v->p3, v->p4, v->p5, v->p6, v->p7, v->p8};
        const int qv[9] = {v->q0, v->q1, v->q2, v->q3, v->q4, v->q5, v->q6, v->q7, v->q8};
        static const char *const P9[9] = {"p0", "p1", "p2", "p3", "p4", "p5", "p6", "p7", "p8"};
        static const char *const Q9[9] = {"q0", "q1", "q2", "q3", "q4", "q5", "q6", "q7", "q8"};
        for (int i = 0; i < 9; i++)
            if (odd_int(log, P9[i], pv[i]) || odd_int(log, Q9[i], qv[i])) return MODEL_ERROR;
        if (odd_int(log, "lam1", v->lam1) || odd_int(log, "lam2", v->lam2) ||
            odd_int(log, "lam3", v->lam3) || odd_int(log, "lam4", v->lam4))
            return MODEL_ERROR;
        if (v->design_modes < 1 || v->design_modes > 4) {
            snprintf(m, sizeof m, "parameter design_modes = %d must be one of (1, 2, 3, 4)", v->design_modes);
            return fail(log, m);
        }
        if (v->design_delay < 0 || v->design_delay > 2) {
            snprintf(m, sizeof m, "parameter design_delay = %d must be one of (0, 1, 2)", v->design_delay);
            return fail(log, m);
        }
        if (v->delay_steps != 0 && v->delay_steps != 1) {
            snprintf(m, sizeof m, "parameter delay_steps = %d must be one of (0, 1)", v->delay_steps);
            return fail(log, m);
        }
        if (positive_real(log, "alpha", v->alpha) || positive_real(log, "beta", v->beta) ||
            positive_real(log, "phi1", v->phi1) || positive_real(log, "phi2", v->phi2) ||
            positive_real(log, "phi3", v->phi3) || positive_real(log, "e_scale", v->e_scale) ||
            positive_real(log, "kf_qv", v->kf_qv) || positive_real(log, "kf_qw", v->kf_qw) ||
            positive_real(log, "kf_r", v->kf_r))
            return MODEL_ERROR;
    }
    GfLawParams L;
    if (v->preset == 1) {
        L = PAPER;  /* replaces every law, design-model and observer parameter */
    } else {
        L.design_modes = v->design_modes; L.design_delay = v->design_delay; L.delay_steps = v->delay_steps;
        L.alpha = v->alpha; L.beta = v->beta;
        int pp[9] = {v->p0, v->p1, v->p2, v->p3, v->p4, v->p5, v->p6, v->p7, v->p8};
        int qq[9] = {v->q0, v->q1, v->q2, v->q3, v->q4, v->q5, v->q6, v->q7, v->q8};
        memcpy(L.p, pp, sizeof pp);
        memcpy(L.q, qq, sizeof qq);
        L.phi1 = v->phi1; L.phi2 = v->phi2; L.phi3 = v->phi3;
        L.lam[0] = v->lam1; L.lam[1] = v->lam2; L.lam[2] = v->lam3; L.lam[3] = v->lam4;
        L.e_scale = v->e_scale; L.kf_qv = v->kf_qv; L.kf_qw = v->kf_qw; L.kf_r = v->kf_r;
    }
    /* the checks of Gfntsmc.__init__ and SmcBase._setup, in their order */
    if (positive_real(log, "alpha", L.alpha) || positive_real(log, "beta", L.beta) ||
        positive_real(log, "phi1", L.phi1) || positive_real(log, "phi2", L.phi2) ||
        positive_real(log, "phi3", L.phi3))
        return MODEL_ERROR;
    static const char *const LAM[4] = {"lam1", "lam2", "lam3", "lam4"};
    for (int i = 0; i < 4; i++)
        if (odd_int(log, LAM[i], L.lam[i])) return MODEL_ERROR;
    double rho1 = (double)L.lam[0] / (double)L.lam[1], rho2 = (double)L.lam[2] / (double)L.lam[3];
    if (!(rho1 < 1.0)) {
        snprintf(m, sizeof m, "parameters lam1/lam2 = %d/%d must be < 1 (paper Sec. 4.1)", L.lam[0], L.lam[1]);
        return fail(log, m);
    }
    if (!(rho2 > 1.0)) {
        snprintf(m, sizeof m, "parameters lam3/lam4 = %d/%d must be > 1 (paper Sec. 4.1)", L.lam[2], L.lam[3]);
        return fail(log, m);
    }
    if (L.design_modes < 1 || L.design_modes > 4) {
        snprintf(m, sizeof m, "parameter design_modes = %d must be 1..4", L.design_modes);
        return fail(log, m);
    }
    if (L.design_delay < 0 || L.design_delay > 2) {
        snprintf(m, sizeof m, "parameter design_delay = %d must be 0 (none), 1 (lag) or 2 (Pade)", L.design_delay);
        return fail(log, m);
    }
    if (L.delay_steps != 0 && L.delay_steps != 1) {
        snprintf(m, sizeof m, "parameter delay_steps = %d must be 0 or 1", L.delay_steps);
        return fail(log, m);
    }
    if (positive_real(log, "e_scale", L.e_scale) || positive_real(log, "kf_qv", L.kf_qv) ||
        positive_real(log, "kf_qw", L.kf_qw) || positive_real(log, "kf_r", L.kf_r) ||
        positive_real(log, "sensor_gain", v->sensor_gain) || positive_real(log, "u_max", v->u_max) ||
        positive_real(log, "d", v->d))
        return MODEL_ERROR;
    static const char *const BWN[3] = {"a1", "a2", "a3"};
    const double bwv[3] = {v->a1, v->a2, v->a3};
    for (int i = 0; i < 3; i++)
        if (!isfinite(bwv[i])) {
            snprintf(m, sizeof m, "parameter %s = %s is not finite", BWN[i], smc_repr(bwv[i], b));
            return fail(log, m);
        }
    if (!(v->a1 >= 0.0)) {
        snprintf(m, sizeof m, "parameter a1 = %s must be >= 0", smc_repr(v->a1, b));
        return fail(log, m);
    }
    {
        static const char *const KN[2] = {"ki_e", "ki2_e"};
        const double kv[2] = {v->ki_e, v->ki2_e};
        for (int i = 0; i < 2; i++) {
            if (!isfinite(kv[i])) {
                snprintf(m, sizeof m, "parameter %s = %s is not finite", KN[i], smc_repr(kv[i], b));
                return fail(log, m);
            }
            if (!(kv[i] >= 0.0)) {
                snprintf(m, sizeof m, "parameter %s = %s must be >= 0", KN[i], smc_repr(kv[i], b));
                return fail(log, m);
            }
        }
        g->integral = v->ki_e > 0.0 || v->ki2_e > 0.0;
        g->x_i = g->x_2 = 0.0;
    }
    /* repetitive control: the checks of Gfntsmc.__init__ (the glue refuses these values
     * where they are set; here for a model driven without it) */
    if (!isfinite(v->rc_period)) {
        snprintf(m, sizeof m, "parameter rc_period = %s is not finite", smc_repr(v->rc_period, b));
        return fail(log, m);
    }
    if (!(v->rc_period >= 0.0)) {
        snprintf(m, sizeof m, "parameter rc_period = %s must be >= 0.0", smc_repr(v->rc_period, b));
        return fail(log, m);
    }
    if (!isfinite(v->rc_gain)) {
        snprintf(m, sizeof m, "parameter rc_gain = %s is not finite", smc_repr(v->rc_gain, b));
        return fail(log, m);
    }
    if (!(v->rc_gain > 0.0)) {
        snprintf(m, sizeof m, "parameter rc_gain = %s must be > 0.0", smc_repr(v->rc_gain, b));
        return fail(log, m);
    }
    if (!(v->rc_gain < 2.0)) {
        snprintf(m, sizeof m, "parameter rc_gain = %s must be > 0 and < 2", smc_repr(v->rc_gain, b));
        return fail(log, m);
    }
    if (v->rc_lead < 0 || v->rc_lead > RC_LEAD_MAX) {
        snprintf(m, sizeof m, "parameter rc_lead = %d must be 0..%d", v->rc_lead, RC_LEAD_MAX);
        return fail(log, m);
    }
    if (v->rc_order < 0 || v->rc_order > RC_ORDER_MAX) {
        snprintf(m, sizeof m, "parameter rc_order = %d must be 0..%d", v->rc_order, RC_ORDER_MAX);
        return fail(log, m);
    }
    g->rc = v->rc_period > 0.0;
    g->rc_m = v->rc_lead;
    g->rc_K = v->rc_order;
    g->rc_period = v->rc_period;
    g->rc_gamma = v->rc_gain;
    rc_binomial_taps(g->rc_K, g->rc_w);
    SmcParams sp;
    sp.design_modes = L.design_modes; sp.design_delay = L.design_delay; sp.delay_steps = L.delay_steps;
    sp.feedforward = v->feedforward ? 1 : 0;
    sp.T = L.beta;
    sp.e_scale = L.e_scale; sp.kf_qv = L.kf_qv; sp.kf_qw = L.kf_qw; sp.kf_r = L.kf_r;
    sp.sensor_gain = v->sensor_gain; sp.u_max = v->u_max;
    sp.bw.d = v->d; sp.bw.a1 = v->a1; sp.bw.a2 = v->a2; sp.bw.a3 = v->a3;
    if (smc_init(&g->smc, &sp, 5e-5, m)) return fail(log, m);  /* SmcBase h_design */
    if (g->rc) {  /* Gfntsmc._rc_reset at the design step (SmcBase._setup's reset) */
        int nrc = 0;
        if (rc_samples(g, g->smc.h, &nrc, m)) return fail(log, m);
        rc_restart(g, nrc);
    } else {
        rc_restart(g, 0);
    }
    /* exponents (Gfntsmc._set_exponents) */
    GfLaw *law = &g->law;
    int n = g->smc.n;
    if (n < 2 || n > 10) {
        snprintf(m, sizeof m, "design order n = %d must be 2..10", n);
        return fail(log, m);
    }
    static const char *const PN[9] = {"p0", "p1", "p2", "p3", "p4", "p5", "p6", "p7", "p8"};
    static const char *const QN[9] = {"q0", "q1", "q2", "q3", "q4", "q5", "q6", "q7", "q8"};
    memset(law, 0, sizeof *law);
    for (int j = 1; j < n; j++) {
        int i = j - 1 + 10 - n;  /* FMU index of the exponent of s_{j-1} */
        if (odd_int(log, PN[i], L.p[i]) || odd_int(log, QN[i], L.q[i])) return MODEL_ERROR;
        double r = (double)L.p[i] / (double)L.q[i];
        if (!((double)(n - j) < r && r < (double)(n - j + 1))) {
            snprintf(m, sizeof m, "parameters p%d/q%d = %d/%d = %.6g (exponent of s_%d, n = %d) must lie "
                     "strictly between n-j = %d and n-j+1 = %d", i, i, L.p[i], L.q[i], r, j - 1, n, n - j, n - j + 1);
            return fail(log, m);
        }
        law->r[j - 1] = r;
        law->r_int[j - 1] = L.q[i] == 1 ? L.p[i] : 0;
    }
    law->n = n;
    law->T = L.beta;
    law->e_scale = L.e_scale;
    law->alpha = L.alpha;
    law->phi1 = L.phi1; law->phi2 = L.phi2; law->phi3 = L.phi3;
    law->rho1 = rho1; law->rho2 = rho2;
    memcpy(law->a, g->smc.a, sizeof law->a);
    /* outputs valid at t0 */
    v->u = 0.0;
    v->s1 = v->s2 = v->s3 = v->s4 = v->s5 = v->s6 = v->s7 = v->s8 = v->s9 = 0.0;
    v->ds_last = 0.0;
    return MODEL_OK;
}

static int do_step(void *p, double t, double h, const ModelLog *log)
{
    const double h_host = h; /* the step as the host passed it (h may be snapped) */
    GfntsmcController *g = (GfntsmcController *)p;
    GfntsmcControllerVars *v = &g->v;
    char m[SMC_MSG], b[32];
    double e = 0.0, dxi = 0.0, yr = v->y_ref, dyr = v->dy_ref;
    const int outer = g->integral || g->rc;  /* Gfntsmc._step_outer (else the plain kernel) */
    if (outer) {  /* the shifted reference (header) */
        e = v->y_ref - v->sensor_gain * v->y_s;
        dxi = v->ki_e * e + g->x_2;
        yr = v->y_ref + g->x_i;
        dyr = v->dy_ref + dxi;
    }
    int rc_new = -1;  /* >= 0: the tables restart with this N once the step has succeeded */
    if (g->rc) {
        const double hs = smc_step_size(&g->smc, h);  /* the step as smc_step will run it */
        if (isfinite(hs) && hs > 0.0) {  /* else smc_step refuses the step */
            if (h != g->smc.h) {  /* another step size: its N (Gfntsmc._step_outer) */
                int nrc = 0;
                if (rc_samples(g, hs, &nrc, m)) {
                    model_log(log, MODEL_DISCARD, "fmi2DoStep: %s (t = %s s)", m, smc_repr(t, b));
                    return MODEL_DISCARD;
                }
                if (nrc != g->rc_n) rc_new = nrc;
            }
            /* the tables as this step reads them: all zero (phase 0) after a restart */
            double c0 = 0.0, c1 = 0.0;
            if (rc_new < 0) {
                const int p0 = g->rc_p;
                c0 = g->rc_c[p0];
                c1 = g->rc_c[p0 + 1 < g->rc_n ? p0 + 1 : 0];
            }
            yr += c0;
            dyr += (c1 - c0) / hs;
        }
    }
    int rc = smc_step(&g->smc, yr, dyr, v->y_s, h, gf_law, g, m);
    if (rc == SMC_EBUILD) {
        model_log(log, MODEL_DISCARD, "%s (t = %s s)", m, smc_repr(t, b));
        return MODEL_DISCARD;
    }
    if (rc) {  /* a divergence guard: the loop has diverged, the instance cannot go on */
        model_log(log, MODEL_ERROR, "%s (t = %s s)", m, smc_repr(t, b));
        return MODEL_ERROR;
    }
    if (outer) {
        const double hk = g->smc.h;  /* the step as run (stepsize.h) */
        g->x_i += hk * dxi;
        g->x_2 += hk * v->ki2_e * e;
    }
    if (g->rc) {
        if (rc_new >= 0) rc_restart(g, rc_new);
        rc_learn(g, e);
    }
    const double *s = g->smc.s;
    v->u = g->smc.u;
    v->s1 = s[0]; v->s2 = s[1]; v->s3 = s[2]; v->s4 = s[3]; v->s5 = s[4];
    v->s6 = s[5]; v->s7 = s[6]; v->s8 = s[7]; v->s9 = s[8];
    v->ds_last = g->smc.ds_last;
    /* the warning after the step: a refused step changes nothing */
    if (h_host != g->warn.checked) step_warn(&g->warn, t, h_host, g->smc.h_design, log);
    return MODEL_OK;
}

const ModelInterface MODEL_INTERFACE = {
    "GfntsmcController", sizeof(GfntsmcController), set_defaults, initialize, do_step
};
