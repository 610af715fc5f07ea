/* GfntsmcController: global fast non-singular terminal sliding-mode control with the
 * inverse Bouc-Wen feedforward (the paper's Section 3), general design order n = 2..10.
 * Twin of src/nanopos/control/gfntsmc.py (the reference arithmetic _law_ref; the checks and
 * the presets, declared there) and of src/nanopos/cosim/declarations/gfntsmc.py (the variables).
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
 * 2K + 1 taps (|Q| = cos(pi f h)^(2K) <= 1), gamma = rc_gain in (0, 2).  The first N + m
 * steps after a (re)start learn nothing (one whole period of the reference is seen first,
 * and no error answers the first m).  The learning converges
 * where |Q (1 - gamma z^m T)| < 1 (T: the loop from r to y); Q's leak bounds what cannot be
 * learned (noise, content beyond Q's band).  c and R start at 0; a new step size whose N
 * differs restarts them.  Safety (Gfntsmc._step_outer): y_ref is kept one period back
 * (table Y); a step whose y_ref differs from it by more than rc_ref_tol reads no
 * correction and, once it has succeeded, drops c and R (phase kept, learning waits N + m
 * steps again); a step whose |e| > rc_e_max or whose command reaches u_max adds no error
 * (R[j] = c[j]: the filter only leaks c); e^2 is summed over each whole period since the
 * (re)start (rc_watch): as soon as a later period's sum passes RC_WATCH times the second's (the
 * law's own: no correction is read before the third period),
 * c and R are dropped and learning stays off until the tables restart.  rc_period / h must be a whole number within
 * RC_WHOLE_TOL (relative), else the message names the nearest frequencies that are.  N must
 * lie in rc_lead + 2 rc_order + 2 .. RC_MAX (at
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
#define RC_WHOLE_TOL 1e-6          /* rc_period / h: a whole number within this (relative) */
#define RC_WATCH 1.25              /* learning off once a period's sum of e^2 passes this x the second */
#define RC_TAPS (2 * RC_ORDER_MAX + 1)

typedef struct {
    GfntsmcControllerVars v;
    Smc smc;
    int integral;                  /* ki_e > 0 or ki2_e > 0 */
    double x_i, x_2;               /* the integrators of the integral action */
    StepHold hold;                 /* steps too short to be a sample (stepsize.h) */
    StepWarn warn;                 /* the step-size warning (stepsize.h) */
    GfLaw law;
    /* repetitive control (header) */
    int rc;                        /* rc_period > 0 */
    int rc_n;                      /* N: samples per period at the current step size */
    int rc_p;                      /* phase of the step being taken, 0..N-1 */
    int rc_k;                      /* steps taken since the (re)start, up to N + rc_lead */
    int rc_m, rc_K;                /* rc_lead, rc_order as initialised */
    double rc_period, rc_gamma;    /* rc_period [s], rc_gain as initialised */
    double rc_e_max, rc_ref_tol;   /* rc_e_max, rc_ref_tol [um] as initialised */
    double rc_w[RC_TAPS];          /* the 2K + 1 taps w_i */
    double rc_c[RC_MAX];           /* learned correction c (N used) */
    double rc_r[RC_MAX];           /* c + gamma e before the filter (N used) */
    double rc_y[RC_MAX];           /* y_ref one period back (N used) */
    int rc_q, rc_np, rc_off;       /* steps into the watched period, periods watched (to 2), off */
    double rc_acc, rc_base;        /* sum of e^2 of the watched period, and of the first period */
} GfntsmcController;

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
                return SMC_REFUSED; /* the pythonfmu twin: an ArithmeticError, fmi2Discard */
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
        snprintf(msg, SMC_MSG, "the step overflows: [s_%d]^(lam3/lam4) (s_%d = %s): step refused, "
                 "state untouched", n - 1, n - 1, smc_repr(sl, b1));
        return SMC_REFUSED; /* the pythonfmu twin: OverflowError, fmi2Discard */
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

/* N = round(rc_period / h) (half to even), a whole number of steps, and its range
 * (Gfntsmc._rc_samples): 0, or 1 with the message in msg (SMC_MSG) */
static int rc_samples(const GfntsmcController *g, double h, int *n, char *msg)
{
    char b1[32], b2[32];
    const double x = g->rc_period / h;
    const double q = nearbyint(x);  /* default rounding mode: half to even */
    if (fabs(x - q) > RC_WHOLE_TOL * fmax(q, 1.0)) {
        const double a = fmax(floor(x), 1.0), c = fmax(ceil(x), 1.0);
        snprintf(msg, SMC_MSG, "parameter rc_period = %s s is %.4f samples of h = %s s: repetitive "
                 "control needs a whole number; nearest: %.6g Hz (%.0f samples) or %.6g Hz (%.0f samples)",
                 smc_repr(g->rc_period, b1), x, smc_repr(h, b2), 1.0 / (a * h), a, 1.0 / (c * h), c);
        return 1;
    }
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
    memset(g->rc_y, 0, sizeof g->rc_y);
    g->rc_p = 0;
    g->rc_k = 0;
    g->rc_q = g->rc_np = g->rc_off = 0;
    g->rc_acc = g->rc_base = 0.0;
}

/* Gfntsmc._rc_restart: the reference did not repeat; drop what was learned, keep the phase */
static void rc_drop(GfntsmcController *g)
{
    memset(g->rc_c, 0, sizeof g->rc_c);
    memset(g->rc_r, 0, sizeof g->rc_r);
    g->rc_k = 0;
    g->rc_q = g->rc_np = g->rc_off = 0;
    g->rc_acc = g->rc_base = 0.0;
}

/* Gfntsmc._rc_watch: after the learning update, the period's mean square error against the
 * first period's (header) */
static void rc_watch(GfntsmcController *g, double e)
{
    const int N = g->rc_n;
    g->rc_acc += e * e;
    g->rc_q++;
    if (g->rc_np >= 2 && !g->rc_off && g->rc_acc > RC_WATCH * g->rc_base) {  /* worse than the second */
        memset(g->rc_c, 0, sizeof g->rc_c);
        memset(g->rc_r, 0, sizeof g->rc_r);
        g->rc_off = 1;
    }
    if (g->rc_q < N) return;
    if (g->rc_np == 1) g->rc_base = g->rc_acc;  /* the second period's sum of e^2 (the law's own) */
    g->rc_np = g->rc_np + 1 < 2 ? g->rc_np + 1 : 2;
    g->rc_q = 0;
    g->rc_acc = 0.0;
}

/* Gfntsmc._rc_learn: after the step of phase p with measured error e; learn = 0: the error
 * is not added (header) */
static void rc_learn(GfntsmcController *g, double e, int learn)
{
    const int N = g->rc_n, m = g->rc_m, K = g->rc_K, p = g->rc_p;
    g->rc_p = p + 1 < N ? p + 1 : 0;
    if (g->rc_k < N + m) {
        g->rc_k++;
        return;
    }
    double *c = g->rc_c, *R = g->rc_r;
    const int j = p >= m ? p - m : p - m + N;
    R[j] = learn ? c[j] + g->rc_gamma * e : c[j];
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

/* ---- initialisation, step by step as Gfntsmc.__init__ builds the core --------------
 * The parameters arrive checked: each one by its declared check (PARAM_CHECKS of
 * nanopos/control/gfntsmc.py) when it was set, the exponents together by the declared
 * constraints (model_constraints: lam1/lam2 < 1, lam3/lam4 > 1, the window of every used
 * p_i/q_i) before initialize is called; the preset tables are generated from the same
 * declaration (GfntsmcControllerVars_presets: preset 1 = gfntsmc.py PAPER). */

static int fail(const ModelLog *log, const char *what)
{
    model_log(log, MODEL_ERROR, "invalid parameters: %s", what);
    return MODEL_ERROR;
}

/* the integral action (Gfntsmc.__init__: ki_e, ki2_e; both 0: off) */
static void integral_setup(GfntsmcController *g)
{
    const GfntsmcControllerVars *v = &g->v;
    g->integral = v->ki_e > 0.0 || v->ki2_e > 0.0;
    g->x_i = g->x_2 = 0.0;
}

/* the repetitive control's constants and taps (Gfntsmc.__init__, rc_taps) */
static int rc_setup(GfntsmcController *g, const ModelLog *log)
{
    const GfntsmcControllerVars *v = &g->v;
    if (v->rc_lead < 0 || v->rc_lead > RC_LEAD_MAX || v->rc_order < 0 || v->rc_order > RC_ORDER_MAX)
        return fail(log, "rc_lead or rc_order beyond the instance's tables (the declared checks "
                    "were not applied)");  /* memory safety only: the declared checks refuse these */
    g->rc = v->rc_period > 0.0;
    g->rc_m = v->rc_lead;
    g->rc_K = v->rc_order;
    g->rc_period = v->rc_period;
    g->rc_gamma = v->rc_gain;
    g->rc_e_max = v->rc_e_max;
    g->rc_ref_tol = v->rc_ref_tol;
    rc_binomial_taps(g->rc_K, g->rc_w);
    return MODEL_OK;
}

/* the design model, observer, stable inversion and feedforward (SmcBase._setup) from the
 * parameters as used (L: after the presets) */
static int smc_setup(GfntsmcController *g, const GfntsmcControllerVars *L, const ModelLog *log)
{
    const GfntsmcControllerVars *v = &g->v;
    char m[SMC_MSG];
    SmcParams sp;
    sp.design_modes = L->design_modes; sp.design_delay = L->design_delay; sp.delay_steps = L->delay_steps;
    sp.feedforward = v->feedforward ? 1 : 0;
    sp.T = L->beta;
    sp.e_scale = L->e_scale; sp.kf_qv = L->kf_qv; sp.kf_qw = L->kf_qw; sp.kf_r = L->kf_r;
    sp.sensor_gain = v->sensor_gain; sp.u_max = v->u_max;
    sp.bw.d = v->d; sp.bw.a1 = v->a1; sp.bw.a2 = v->a2; sp.bw.a3 = v->a3;
    if (smc_init(&g->smc, &sp, 5e-5, m)) return fail(log, m);  /* SmcBase h_design */
    return MODEL_OK;
}

/* the tables at the design step (Gfntsmc._rc_reset, called by SmcBase._setup's reset) */
static int rc_reset(GfntsmcController *g, const ModelLog *log)
{
    char m[SMC_MSG];
    int nrc = 0;
    if (g->rc && rc_samples(g, g->smc.h, &nrc, m)) return fail(log, m);
    rc_restart(g, nrc);
    return MODEL_OK;
}

/* the manifold exponents and the law's constants (Gfntsmc._set_exponents) */
static int set_exponents(GfntsmcController *g, const GfntsmcControllerVars *L, const ModelLog *log)
{
    const int pv[9] = {L->p0, L->p1, L->p2, L->p3, L->p4, L->p5, L->p6, L->p7, L->p8};
    const int qv[9] = {L->q0, L->q1, L->q2, L->q3, L->q4, L->q5, L->q6, L->q7, L->q8};
    GfLaw *law = &g->law;
    const int n = g->smc.n;
    char m[SMC_MSG];
    if (n < 2 || n > 10) {  /* the tables hold n <= 10 */
        snprintf(m, sizeof m, "design order n = %d must be 2..10", n);
        return fail(log, m);
    }
    memset(law, 0, sizeof *law);
    for (int j = 1; j < n; j++) {
        const int i = j - 1 + 10 - n;  /* FMU index of the exponent of s_{j-1} */
        law->r[j - 1] = (double)pv[i] / (double)qv[i];
        law->r_int[j - 1] = qv[i] == 1 ? pv[i] : 0;
    }
    law->n = n;
    law->T = L->beta;
    law->e_scale = L->e_scale;
    law->alpha = L->alpha;
    law->phi1 = L->phi1; law->phi2 = L->phi2; law->phi3 = L->phi3;
    law->rho1 = (double)L->lam1 / (double)L->lam2;
    law->rho2 = (double)L->lam3 / (double)L->lam4;
    memcpy(law->a, g->smc.a, sizeof law->a);
    return MODEL_OK;
}

/* the outputs valid at t0 */
static void reset_outputs(GfntsmcControllerVars *v)
{
    v->u = 0.0;
    v->s1 = v->s2 = v->s3 = v->s4 = v->s5 = v->s6 = v->s7 = v->s8 = v->s9 = 0.0;
    v->ds_last = 0.0;
}

static int initialize(void *p, double t0, const ModelLog *log)
{
    GfntsmcController *g = (GfntsmcController *)p;
    GfntsmcControllerVars L;  /* the parameters as used: the preset tables applied */
    (void)t0;
    GfntsmcControllerVars_presets(&g->v, &L);
    integral_setup(g);
    if (rc_setup(g, log) != MODEL_OK) return MODEL_ERROR;
    if (smc_setup(g, &L, log) != MODEL_OK) return MODEL_ERROR;
    if (rc_reset(g, log) != MODEL_OK) return MODEL_ERROR;
    if (set_exponents(g, &L, log) != MODEL_OK) return MODEL_ERROR;
    reset_outputs(&g->v);
    return MODEL_OK;
}

static int do_step(void *p, double t, double h, const ModelLog *log)
{
    const double h_host = h; /* the step as the host passed it (h may be snapped) */
    GfntsmcController *g = (GfntsmcController *)p;
    GfntsmcControllerVars *v = &g->v;
    if (step_held(&g->hold, t, h, g->smc.h_design, g->v.u, log)) return MODEL_OK; /* no sample */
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
    int rc_drop_now = 0;  /* the reference did not repeat: no correction, drop after the step */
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
            if (rc_new < 0 && g->rc_k >= g->rc_n && fabs(v->y_ref - g->rc_y[g->rc_p]) > g->rc_ref_tol)
                rc_drop_now = 1;
            if (rc_new < 0 && !rc_drop_now) {
                const int p0 = g->rc_p;
                c0 = g->rc_c[p0];
                c1 = g->rc_c[p0 + 1 < g->rc_n ? p0 + 1 : 0];
            }
            yr += c0;
            dyr += (c1 - c0) / hs;
        }
    }
    int rc = smc_step(&g->smc, yr, dyr, v->y_s, h, gf_law, g, m);
    if (rc == SMC_EBUILD || rc == SMC_REFUSED) {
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
        else if (rc_drop_now) rc_drop(g);
        g->rc_y[g->rc_p] = v->y_ref;
        rc_learn(g, e, !g->rc_off && fabs(e) <= g->rc_e_max && fabs(g->smc.u) < v->u_max);
        rc_watch(g, e);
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
