/* PiezoAxis: one axis of a piezo-driven flexure nanopositioner, native twin of
 * fmus/plant/piezo_axis_fmu.py (oracle: src/nanopos/physics/plant.py, linear.py,
 * hysteresis.py).
 *
 * Signal chain (Hammerstein form, docs/plant-model.md):
 *
 *   u [V] --clamp +/-u_max--> Bouc-Wen (Eq. 2) --H [um]--> G(s) (Eq. 1) --> y [um] (+ disturbance)
 *         --> y_s = y / sensor_gain [V] (+ white noise, std noise_std [V])
 *
 *   G(s) = P(s) * sum_i g_i w_i^2 / (s^2 + 2 zeta_i w_i s + w_i^2),   w_i = 2 pi f_i,
 *
 * P(s) the 2/2 Pade approximant of exp(-s tau) (dropped for tau = 0): four
 * modes and the delay give the 10th-order monic ODE of Eq. 1,
 *   y^(n) + sum_k a_k y^(k) = sum_k b_k H^(k).
 * Its SI coefficients span ~1e43, so every polynomial is formed in scaled time
 * sigma = s T, T = 100 us (coefficients alpha_k = a_k T^(n-k) span a few
 * decades).  The robustness test of Section 4.3 multiplies every a_k (k < n) by
 * 1 + eps: the same scaling of every alpha_k.
 *
 * Realisation: the poles p_i (roots of the scaled denominator, divided by T)
 * and the scaled-time residues r_i = N(p)/D'(p) give one complex state per
 * pole pair (or real pole): z' = p z + H/T, contributing Re(c z) to y
 * (c = 2 r for a pair, r for a real pole).  Over a step h with H held the
 * update is exact for any h: z+ = lam z + gam H, lam = exp(p h),
 * gam = (lam - 1)/(p T).  The Bouc-Wen state jumps once, exactly, at the start
 * of the step (the held input moves once; the model is rate independent).
 *
 * Agreement with the Python: the polynomial products, the residues, lam, gam
 * and the step are computed with the same operations in the same order
 * (numerics.h's complex arithmetic is CPython's/numpy's); the roots come from
 * poly_roots (Aberth + long-double Newton polish) instead of LAPACK's
 * companion-matrix eigenvalues, ~1e-15 relative apart.
 *
 * Step size cache: lam and gam are kept for the last h and reused while the
 * new h is within a relative 1e-12 of it (an importer computing
 * h = t_{k+1} - t_k jitters h by ulps; a rebuild costs ten complex
 * exponentials).  Reusing them means stepping by the cached h: a time error
 * of at most 1e-12 h per step (5e-17 s at 20 kHz), far below anything the
 * model resolves.
 *
 * Sensor noise: the Python draws from numpy's default_rng(noise_seed); this
 * twin reproduces that generator (noise.h: SeedSequence, PCG64, the 256-layer
 * ziggurat), the same draws in the same order (one at initialisation for y_s
 * at t0, one per step).  Its ziggurat tables are computed, not numpy's, and
 * agree with numpy's to ~1e-14 relative, so each noise sample agrees to
 * ~2e-14 relative (test_native_plant.py).
 *
 * Bench effects (src/nanopos/physics/bench.py B1-B7, bench.h): with every bench
 * parameter at its "off" default the step above is the whole model; with any of
 * them on the step runs the bench chain of PiezoAxisPlant._step_bench:
 *   u --B1 DAC--> clamp --B2 amplifier (v_amp, its step mean m, i_amp, limited)-->
 *   Bouc-Wen(m) = H --B3 creep, B4 gain--> G(s) --> y --B5 low-pass--> y_f
 *   --/sensor_gain + B6 noise (one draw, sigma of noise_std and noise_density)--> B7 ADC --> y_s
 * The constants that depend on h (creep, sensor pole, noise sigma) are kept for the
 * last h exactly, as the Python does.
 */
#include "fmu_visibility.h" /* first: only the fmi2* functions are exported */
#include "detmath.h" /* exp, log, pow, sin, ...: the same bits on every platform */
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "model.h"
#include "numerics.h"
#include "boucwen.h"
#include "noise.h"
#include "bench.h"
#include "PiezoAxis_vars.h"

#define PA_TIME_SCALE 1e-4   /* s, the unit of scaled time (nanopos.physics.linear.TIME_SCALE) */
#define PA_NMODES 4
#define PA_MAXORD (2 * PA_NMODES + 2)
#define PA_H_RTOL 1e-12      /* relative tolerance of the step-size cache */

typedef struct {
    PiezoAxisVars v;
    /* built at initialisation */
    int order;                 /* 8 (tau = 0) or 10 */
    int nblk;                  /* modal blocks, ascending |pole| (the Python's order) */
    Cplx pole[PA_MAXORD];      /* 1/s */
    Cplx cw[PA_MAXORD];        /* output weight c of each block */
    BwModel bw;
    /* step-size cache */
    double h_cached;           /* 0: empty */
    Cplx lam[PA_MAXORD], gam[PA_MAXORD];
    /* states */
    Cplx z[PA_MAXORD];
    BwState bws;
    NoiseTables ztab;          /* the ziggurat's tables (constants) */
    NoisePcg rng;              /* numpy's default_rng(noise_seed) */
    double u_applied;
    /* bench effects: constants built at initialisation */
    int bench_on, amp_on, creep_on;
    double dac_q, adc_q, amp_w, amp_r, i_scale, gain;
    /* ... the ones of the last h (0: none yet), and the states */
    double bench_h, a_c, a_s, sig;
    double creep, y_f;
} PiezoAxis;

/* ---- helpers ---------------------------------------------------------------- */
static void set_defaults(void *p)
{
    memset(p, 0, sizeof(PiezoAxis));
    PiezoAxisVars_defaults(&((PiezoAxis *)p)->v);
}

/* ---- initialisation, step by step as the Python builds the plant ------------------
 * The parameters arrive checked: each one by its declared check when it was set, the
 * Bouc-Wen coefficients together by the declared constraints (model_constraints,
 * nanopos/cosim/declarations/piezo_axis.py) before initialize is called. */

/* the bench constants (PiezoAxisPlant.__init__, physics/bench.py) */
static void bench_constants(PiezoAxis *m)
{
    const PiezoAxisVars *v = &m->v;
    m->dac_q = v->dac_bits ? 2.0 * v->u_max / ldexp(1.0, v->dac_bits) : 0.0;
    m->adc_q = v->adc_bits ? 2.0 * v->adc_range / ldexp(1.0, v->adc_bits) : 0.0;
    m->amp_w = 2.0 * 3.141592653589793 * v->amp_bw;
    m->amp_r = bench_rate_limit(v->amp_slew, v->amp_i_max, v->c_stack, v->amp_gain);
    m->amp_on = m->amp_w > 0.0 || isfinite(m->amp_r);
    m->i_scale = v->c_stack * v->amp_gain;
    m->creep_on = v->creep_gain > 0.0 && v->creep_tau > 0.0;
    m->gain = 1.0 + v->gain_error;
    m->bench_on = v->dac_bits != 0 || v->adc_bits != 0 || v->amp_bw != 0.0 || v->amp_slew != 0.0 ||
                  v->amp_i_max != 0.0 || v->c_stack != 0.0 || v->creep_gain != 0.0 ||
                  v->creep_tau != 0.0 || v->gain_error != 0.0 || v->sensor_bw != 0.0 ||
                  v->noise_density != 0.0;
}

/* the Bouc-Wen model (BoucWen, physics/hysteresis.py) and the bound of |H| it gives */
static int hysteresis_model(PiezoAxis *m, const ModelLog *log)
{
    const PiezoAxisVars *v = &m->v;
    char msg[200];
    BwParams bwp;
    bwp.d = v->d;
    bwp.a1 = v->a1;
    bwp.a2 = v->a2;
    bwp.a3 = v->a3;
    if (bw_model_init(&m->bw, &bwp, msg, sizeof msg)) {
        model_log(log, MODEL_ERROR, "%s", msg);
        return MODEL_ERROR;
    }
    /* |H| <= d u_max + a1/(a2 + a3) along any input: refuse what would overflow */
    if (!isfinite(v->d * v->u_max + bw_h_bound(&m->bw))) {
        model_log(log, MODEL_ERROR, "parameters d = %g, u_max = %g, a1/(a2 + a3) = %g give a "
                  "hysteresis output that is not finite", v->d, v->u_max, bw_h_bound(&m->bw));
        return MODEL_ERROR;
    }
    return MODEL_OK;
}

/* the scaled-time polynomials N(sigma), D(sigma) of Eq. 1 (LinearAxis.__init__,
 * physics/linear.py): the modes, the 2/2 Pade factor, leading zeros of N trimmed, every
 * a_k times (1 + eps); lengths in *nnum, *nden */
static int scaled_polynomials(const PiezoAxisVars *v, double *num, int *nnum, double *den, int *nden,
                              const ModelLog *log)
{
    const double T = PA_TIME_SCALE;
    const double f[PA_NMODES] = {v->f1, v->f2, v->f3, v->f4};
    const double zeta[PA_NMODES] = {v->zeta1, v->zeta2, v->zeta3, v->zeta4};
    const double g[PA_NMODES] = {v->g1, v->g2, v->g3, v->g4};
    double t1[PA_MAXORD + 1], t2[PA_MAXORD + 1];
    int nn = 1, nd = 1, i, j, k, nlead;
    num[0] = 0.0;
    den[0] = 1.0;
    for (i = 0; i < PA_NMODES; i++) {
        double w = 2.0 * 3.141592653589793 * f[i];  /* Mode.w = 2.0 * math.pi * f_hz */
        double wt = w * T;
        double dm[3];
        double gw[1];
        int n1, n2, nmax, off1, off2;
        dm[0] = 1.0;
        dm[1] = 2.0 * zeta[i] * wt;
        dm[2] = wt * wt;
        gw[0] = g[i] * wt * wt;
        /* num = polyadd(polymul(num, dm), polymul([g wt^2], den)) */
        n1 = poly_mul(num, nn, dm, 3, t1);
        n2 = poly_mul(gw, 1, den, nd, t2);
        nmax = n1 > n2 ? n1 : n2;
        off1 = nmax - n1;
        off2 = nmax - n2;
        for (k = 0; k < nmax; k++) {
            double a = k >= off1 ? t1[k - off1] : 0.0;
            double b = k >= off2 ? t2[k - off2] : 0.0;
            num[k] = (k >= off1 && k >= off2) ? a + b : (k >= off1 ? a : b);
        }
        nn = nmax;
        nd = poly_mul(den, nd, dm, 3, t1);
        memcpy(den, t1, sizeof(double) * (size_t)nd);
    }
    if (v->tau > 0.0) {
        /* 2/2 Pade factor (1 - x/2 + x^2/12)/(1 + x/2 + x^2/12), x = s tau, monic in sigma */
        double tt = v->tau / T;
        double pn[3], pd[3];
        pn[0] = 1.0;
        pn[1] = -6.0 / tt;
        pn[2] = 12.0 / det_pow(tt, 2.0);
        pd[0] = 1.0;
        pd[1] = 6.0 / tt;
        pd[2] = 12.0 / det_pow(tt, 2.0);
        nn = poly_mul(num, nn, pn, 3, t1);
        memcpy(num, t1, sizeof(double) * (size_t)nn);
        nd = poly_mul(den, nd, pd, 3, t1);
        memcpy(den, t1, sizeof(double) * (size_t)nd);
    }
    /* np.trim_zeros(num, "f") */
    for (nlead = 0; nlead < nn && num[nlead] == 0.0; nlead++)
        ;
    memmove(num, num + nlead, sizeof(double) * (size_t)(nn - nlead));
    nn -= nlead;
    for (k = 1; k < nd; k++)
        den[k] *= 1.0 + v->eps;   /* Section 4.3: every a_k times (1 + eps) */
    for (k = 0; k < nd; k++)
        if (!isfinite(den[k]))
            break;
    for (j = 0; j < nn && k == nd; j++)
        if (!isfinite(num[j]))
            k = -1;
    if (k != nd) {
        model_log(log, MODEL_ERROR, "parameters f1..f4 = %g, %g, %g, %g Hz and tau = %g s give a plant "
                  "polynomial that is not finite", f[0], f[1], f[2], f[3], v->tau);
        return MODEL_ERROR;
    }
    *nnum = nn;
    *nden = nd;
    return MODEL_OK;
}

/* the poles sigma (roots of the scaled denominator): stable and distinct
 * (LinearAxis.__init__) */
static int plant_poles(const PiezoAxis *m, const double *den, int nden, Cplx *sig, const ModelLog *log)
{
    const PiezoAxisVars *v = &m->v;
    const double T = PA_TIME_SCALE;
    double smax;
    char r1[40];
    int i, j, rc = poly_roots(den, nden, sig);
    if (rc) {
        model_log(log, MODEL_ERROR, "the plant's poles could not be computed (code %d) for "
                  "f1..f4 = %g, %g, %g, %g Hz, tau = %g s, eps = %g", rc, v->f1, v->f2, v->f3, v->f4,
                  v->tau, v->eps);
        return MODEL_ERROR;
    }
    for (i = 0; i < m->order; i++)
        if (!(sig[i].re / T < 0.0)) {
            num_repr(v->eps, r1, sizeof r1);
            model_log(log, MODEL_ERROR, "eps = %s makes the plant unstable: a pole with Re >= 0: "
                      "%.17g%+.17gj 1/s", r1, sig[i].re / T, sig[i].im / T);
            return MODEL_ERROR;
        }
    /* simple poles are required (residues N(p)/D'(p)).  The Python refuses a
     * relative gap below 1e-9; a double root computed in double precision splits
     * by ~1e-8 relative, passes that test and gives residues ~1e8 that cancel
     * (y then carries errors ~1e-8 relative).  Here a gap below 1e-6 of the
     * largest |pole| is refused: residues stay below ~1e6 times the spread and
     * the modal sum keeps >= 9 significant digits. */
    smax = 0.0;
    for (i = 0; i < m->order; i++)
        if (cplx_abs(sig[i]) > smax)
            smax = cplx_abs(sig[i]);
    for (i = 0; i < m->order; i++)
        for (j = 0; j < m->order; j++)
            if (i != j && cplx_abs(cplx_sub(sig[i], sig[j])) < 1e-6 * smax) {
                model_log(log, MODEL_ERROR, "repeated poles (two closer than 1e-6 of the largest): "
                          "give distinct modes (f1..f4 = %g, %g, %g, %g Hz, zeta1..4 = %g, %g, %g, %g)",
                          v->f1, v->f2, v->f3, v->f4, v->zeta1, v->zeta2, v->zeta3, v->zeta4);
                return MODEL_ERROR;
            }
    return MODEL_OK;
}

/* the modal blocks, ascending |sigma| (np.argsort, stable for short arrays): a real pole
 * with its residue, a complex pair as the upper pole with twice its residue
 * (LinearAxis._modal_realisation) */
static int modal_realisation(PiezoAxis *m, const double *num, int nnum, const double *den, int nden,
                             const Cplx *sig, const ModelLog *log)
{
    const PiezoAxisVars *v = &m->v;
    const double T = PA_TIME_SCALE;
    double dpoly[PA_MAXORD];
    int idx[PA_MAXORD], done[PA_MAXORD];
    int i, j, k;
    for (i = 0; i < m->order; i++) {
        idx[i] = i;
        done[i] = 0;
    }
    for (i = 1; i < m->order; i++) { /* insertion sort: stable */
        int t = idx[i];
        double a = cplx_abs(sig[t]);
        for (j = i - 1; j >= 0 && cplx_abs(sig[idx[j]]) > a; j--)
            idx[j + 1] = idx[j];
        idx[j + 1] = t;
    }
    poly_der(den, nden, dpoly);
    m->nblk = 0;
    for (k = 0; k < m->order; k++) {
        int ii = idx[k];
        Cplx p = sig[ii], r;
        if (done[ii])
            continue;
        r = cplx_div_np(poly_eval(num, nnum, p), poly_eval(dpoly, nden - 1, p));
        if (fabs(p.im) <= 1e-12 * cplx_abs(p)) {
            m->pole[m->nblk] = cplx_div(cplx(p.re, 0.0), cplx(T, 0.0));
            m->cw[m->nblk] = cplx(r.re, 0.0);
            done[ii] = 1;
        } else {
            int jj = -1;
            double best = INFINITY;
            if (p.im < 0) {
                p = cplx_conj(p);
                r = cplx_conj(r);
            }
            for (j = 0; j < m->order; j++) {
                double dd;
                if (done[j] || j == ii)
                    continue;
                dd = cplx_abs(cplx_sub(sig[j], cplx_conj(p)));
                if (dd < best) {
                    best = dd;
                    jj = j;
                }
            }
            done[ii] = 1;
            if (jj >= 0)
                done[jj] = 1;
            m->pole[m->nblk] = cplx_div(p, cplx(T, 0.0));
            m->cw[m->nblk] = cplx_mul(cplx(2.0, 0.0), r);
        }
        if (!(isfinite(m->pole[m->nblk].re) && isfinite(m->pole[m->nblk].im) &&
              isfinite(m->cw[m->nblk].re) && isfinite(m->cw[m->nblk].im))) {
            model_log(log, MODEL_ERROR, "the plant's modal form is not finite for f1..f4 = %g, %g, %g, "
                      "%g Hz, tau = %g s, eps = %g", v->f1, v->f2, v->f3, v->f4, v->tau, v->eps);
            return MODEL_ERROR;
        }
        m->nblk++;
    }
    return MODEL_OK;
}

/* the states and the outputs at t0 (PiezoAxisPlant.reset) */
static void reset_state(PiezoAxis *m)
{
    PiezoAxisVars *v = &m->v;
    int i;
    m->h_cached = 0.0;
    for (i = 0; i < PA_MAXORD; i++)
        m->z[i] = cplx(0.0, 0.0);
    m->bws.u = 0.0;
    m->bws.h = 0.0;
    noise_tables(&m->ztab);
    noise_seed(&m->rng, (uint64_t)v->noise_seed);
    m->u_applied = 0.0;
    m->bench_h = 0.0;
    m->creep = 0.0;
    m->y_f = 0.0;
    v->v_amp = 0.0;
    v->i_amp = 0.0;
    v->limited = 0;
    v->H = 0.0;
    v->saturated = 0;
    v->y = 0.0;
    v->y_s = 0.0 / v->sensor_gain;
    if (v->noise_std > 0.0)
        v->y_s += v->noise_std * noise_normal(&m->rng, &m->ztab);
}

/* PiezoAxisPlant.__init__ then reset: bench, hysteresis, linear part, states */
static int initialize(void *mp, double t0, const ModelLog *log)
{
    PiezoAxis *m = (PiezoAxis *)mp;
    double num[PA_MAXORD + 1], den[PA_MAXORD + 1];
    Cplx sig[PA_MAXORD];
    int nnum, nden;
    (void)t0;
    bench_constants(m);
    if (hysteresis_model(m, log) != MODEL_OK)
        return MODEL_ERROR;
    if (scaled_polynomials(&m->v, num, &nnum, den, &nden, log) != MODEL_OK)
        return MODEL_ERROR;
    m->order = nden - 1;
    if (plant_poles(m, den, nden, sig, log) != MODEL_OK)
        return MODEL_ERROR;
    if (modal_realisation(m, num, nnum, den, nden, sig, log) != MODEL_OK)
        return MODEL_ERROR;
    reset_state(m);
    return MODEL_OK;
}

/* lam = exp(p h), gam = (lam - 1)/(p T) for every block (LinearAxis.modal_step) */
static void discretise(PiezoAxis *m, double h)
{
    int i;
    for (i = 0; i < m->nblk; i++) {
        Cplx lam = cplx_exp(cplx_scale(m->pole[i], h));
        m->lam[i] = lam;
        m->gam[i] = cplx_div(cplx_sub(lam, cplx(1.0, 0.0)), cplx_scale(m->pole[i], PA_TIME_SCALE));
    }
    m->h_cached = h;
}

/* the amplifier clamp to +/-u_max, counted in *sat */
static double clamp_counted(double u, double u_max, int *sat)
{
    if (u > u_max) {
        *sat += 1;
        return u_max;
    }
    if (u < -u_max) {
        *sat += 1;
        return -u_max;
    }
    return u;
}

/* Eq. 1 in modal form with the drive H held: z+ = lam z + gam H into z (not committed),
 * returns y = sum Re(c z+) + disturbance */
static double modal_update(const PiezoAxis *m, double H, double dist, Cplx *z)
{
    double y = dist;
    int i;
    for (i = 0; i < m->nblk; i++) {
        Cplx zi = cplx_add(cplx_mul(m->lam[i], m->z[i]), cplx_scale(m->gam[i], H));
        z[i] = zi;
        y += m->cw[i].re * zi.re - m->cw[i].im * zi.im;
    }
    return y;
}

/* a step whose outputs are not finite is discarded, the state kept (both steps) */
static int discard_nonfinite(const ModelLog *log, double t, double u, double dist, double y, double ys)
{
    model_log(log, MODEL_DISCARD, "the step from t = %.17g s with u = %.17g V, disturbance = %.17g um "
              "gives a non-finite output (y = %.17g um, y_s = %.17g V): step discarded, state kept",
              t, u, dist, y, ys);
    return MODEL_DISCARD;
}

/* commit what both steps advance on copies: modal states, Bouc-Wen, noise, clamp, outputs */
static void commit_step(PiezoAxis *m, const Cplx *z, const BwState *bws, const NoisePcg *rng,
                        double u, int sat, double H, double y, double ys)
{
    PiezoAxisVars *v = &m->v;
    memcpy(m->z, z, sizeof(Cplx) * (size_t)m->nblk);
    m->bws = *bws;
    m->rng = *rng;
    m->u_applied = u;
    v->saturated = sat;
    v->H = H;
    v->y = y;
    v->y_s = ys;
}

/* ---- one step with the bench effects (PiezoAxisPlant._step_bench) ---------- */
static int do_step_bench(PiezoAxis *m, double t, double h, const ModelLog *log)
{
    PiezoAxisVars *v = &m->v;
    double u = v->u, dist = v->disturbance, H, y, ys, v0, v1, mean, drive, creep, y_f, i_amp;
    double a_c = m->a_c, a_s = m->a_s, sig = m->sig;
    int sat = v->saturated, lim = 0;
    BwState bws = m->bws;
    NoisePcg rng = m->rng;  /* everything advances copies: a discarded step keeps the state */
    Cplx z[PA_MAXORD];
    if (m->bench_h != h) {  /* PiezoAxisPlant._bench_consts (kept only with the step) */
        a_c = m->creep_on ? det_exp(-h / v->creep_tau) : 0.0;
        a_s = v->sensor_bw > 0.0 ? det_exp(-2.0 * 3.141592653589793 * v->sensor_bw * h) : 0.0;
        sig = bench_noise_sigma(v->noise_std, v->noise_density, v->sensor_bw, v->sensor_gain, h);
    }
    if (m->dac_q > 0.0) u = bench_quantise(u, m->dac_q);  /* B1 */
    u = clamp_counted(u, v->u_max, &sat);
    v0 = v->v_amp;
    if (m->amp_on)  /* B2 */
        bench_amplifier_step(v0, u, h, m->amp_w, m->amp_r, &v1, &mean, &lim);
    else
        v1 = mean = u;
    H = v->hysteresis ? bw_apply(&bws, &m->bw, mean) : m->bw.p.d * mean;
    drive = H;
    creep = m->creep;
    if (m->creep_on) {  /* B3 */
        creep = a_c * creep + (1.0 - a_c) * H;
        drive = drive + v->creep_gain * creep;
    }
    drive = m->gain * drive;  /* B4 */
    y = modal_update(m, drive, dist, z);
    y_f = v->sensor_bw > 0.0 ? a_s * m->y_f + (1.0 - a_s) * y : y;  /* B5 */
    ys = y_f / v->sensor_gain;
    if (sig > 0.0) ys += sig * noise_normal(&rng, &m->ztab);  /* B6 */
    if (m->adc_q > 0.0) {  /* B7 */
        const double r = v->adc_range;
        double c = ys < -r ? -r : ys;  /* min(max(ys, -r), r) */
        c = r < c ? r : c;
        ys = bench_quantise(c, m->adc_q);
    }
    if (!isfinite(y) || !isfinite(ys) || !isfinite(H) || !isfinite(y_f))
        return discard_nonfinite(log, t, v->u, dist, y, ys);
    i_amp = m->i_scale * (v1 - v0) / h;  /* C dv/dt: overflows for c_stack near its bound */
    if (!isfinite(i_amp) || !isfinite(v1)) {
        model_log(log, MODEL_DISCARD, "the step from t = %.17g s with u = %.17g V gives a non-finite "
                  "amplifier output (v_amp = %.17g V, i_amp = %.17g A): step discarded, state kept",
                  t, v->u, v1, i_amp);
        return MODEL_DISCARD;
    }
    commit_step(m, z, &bws, &rng, u, sat, H, y, ys);
    m->a_c = a_c;
    m->a_s = a_s;
    m->sig = sig;
    m->bench_h = h;
    m->creep = creep;
    m->y_f = y_f;
    v->limited += lim;
    v->v_amp = v1;
    v->i_amp = i_amp;
    return MODEL_OK;
}

/* ---- one step [t, t + h] with u and disturbance held ---------------------- */
static int do_step(void *mp, double t, double h, const ModelLog *log)
{
    PiezoAxis *m = (PiezoAxis *)mp;
    PiezoAxisVars *v = &m->v;
    double u = v->u, dist = v->disturbance, H, y, ys;
    int sat = v->saturated;
    BwState bws = m->bws;
    NoisePcg rng = m->rng;  /* the draw advances a copy: a discarded step keeps the state */
    Cplx z[PA_MAXORD];

    if (!(h > 0.0 && isfinite(h))) {
        model_log(log, MODEL_DISCARD, "step size h = %.17g s must be finite and > 0 (t = %.17g s)", h, t);
        return MODEL_DISCARD;
    }
    if (!isfinite(u) || !isfinite(dist)) {
        model_log(log, MODEL_DISCARD, "input %s = %.17g is not finite (t = %.17g s)",
                  isfinite(u) ? "disturbance" : "u", isfinite(u) ? dist : u, t);
        return MODEL_DISCARD;
    }
    if (!(m->h_cached > 0.0 && fabs(h - m->h_cached) <= PA_H_RTOL * m->h_cached))
        discretise(m, h);
    if (m->bench_on) return do_step_bench(m, t, h, log);
    /* amplifier clamp, counted in `saturated` */
    u = clamp_counted(u, v->u_max, &sat);
    /* Eq. 2: H = d u - h, the Bouc-Wen state moved exactly along the input jump */
    H = v->hysteresis ? bw_apply(&bws, &m->bw, u) : m->bw.p.d * u;
    y = modal_update(m, H, dist, z);  /* Eq. 1 in modal form */
    ys = y / v->sensor_gain;
    if (v->noise_std > 0.0)
        ys += v->noise_std * noise_normal(&rng, &m->ztab);
    if (!isfinite(y) || !isfinite(ys) || !isfinite(H))
        return discard_nonfinite(log, t, v->u, dist, y, ys);
    commit_step(m, z, &bws, &rng, u, sat, H, y, ys);
    return MODEL_OK;
}

const ModelInterface MODEL_INTERFACE = {"PiezoAxis", sizeof(PiezoAxis), set_defaults, initialize, do_step};
