/* LhosmcController: linear high-order sliding-mode control (the paper's third
 * benchmark).  Twin of src/nanopos/control/lhosmc.py (the reference arithmetic
 * _law_ref; the checks, declared there) and src/nanopos/cosim/declarations/lhosmc.py
 * (the variables).
 *
 * Linear high-order surface, equivalent control and a continuous switching term:
 *     s     = sum_{k=0}^{n-1} C(n-1, k) beta^k e^(k) = (1 + beta d/dt)^(n-1) e,  e = (y - y_d)/e_scale
 *     ds/dt = -phi1 s - k_sw sat(s / bl)
 * solved for e^(n) as the GFNTSMC does (same scaled time T = beta, design model,
 * observer, stable inversion of B and inverse Bouc-Wen feedforward: common/smc.h).
 * Reference derivatives beyond dy_ref are taken as zero.
 */
#include "fmu_visibility.h" /* first: only the fmi2* functions are exported */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "model.h"
#include "smc.h"
#include "LhosmcController_vars.h"

typedef struct {
    int n;
    double T, e_scale, phi1, k_sw, bl;
    double binom[SMC_NMAX];  /* C(n-1, k) */
    double a[SMC_NMAX];      /* design model a~_k (scaled) */
} LhLaw;

typedef struct {
    LhosmcControllerVars v;
    Smc smc;
    StepHold hold;                 /* steps too short to be a sample (stepsize.h) */
    StepWarn warn;                 /* the step-size warning (stepsize.h) */
    LhLaw law;
} LhosmcController;

static void set_defaults(void *p)
{
    memset(p, 0, sizeof(LhosmcController));
    LhosmcControllerVars_defaults(&((LhosmcController *)p)->v);
}

/* lhosmc.py Lhosmc._law_ref: scaled V~ = T^n V_c */
static int lh_law(const void *ctx, int n, const double *z, double yd, double dyd,
                  double *Vout, double *s_out, double *ds_last, char *msg)
{
    const LhLaw *g = &((const LhosmcController *)ctx)->law;
    const double T = g->T, es = g->e_scale;
    char b1[32];
    double s = 0.0, R = 0.0;  /* R: ds/dtau without the e~_n term (its coefficient C(n-1, n-1) = 1) */
    for (int k = 0; k < n; k++) {
        double ek = (z[k] - (k == 0 ? yd : (k == 1 ? T * dyd : 0.0))) / es;
        s += g->binom[k] * ek;
        if (k) R += g->binom[k - 1] * ek;
    }
    if (!(fabs(s) <= SMC_S_BOUND)) {
        snprintf(msg, SMC_MSG, "divergence guard: s = %s (bound 1e+100)", smc_repr(s, b1));
        return SMC_DIVERGED;
    }
    double x = s / g->bl;
    double reach = g->phi1 * s + g->k_sw * ((-1.0 < x && x < 1.0) ? x : (x > 0 ? 1.0 : -1.0));
    s_out[n - 2] = s;
    double target = -T * reach;
    *ds_last = target / T;
    double V = es * (target - R);
    for (int k = 0; k < n; k++) V += g->a[k] * z[k];
    *Vout = V;
    return SMC_OK;
}

static int fail(const ModelLog *log, const char *what)
{
    model_log(log, MODEL_ERROR, "invalid parameters: %s", what);
    return MODEL_ERROR;
}

static int initialize(void *p, double t0, const ModelLog *log)
{
    LhosmcController *g = (LhosmcController *)p;
    LhosmcControllerVars *v = &g->v;
    char m[SMC_MSG];
    (void)t0;
    /* the parameters arrive checked: each by its declared check (lhosmc.py PARAM_CHECKS) where
     * it was set, the design order by the declared constraint (model_constraints) */
    SmcParams sp;
    sp.design_modes = v->design_modes; sp.design_delay = v->design_delay; sp.delay_steps = v->delay_steps;
    sp.feedforward = v->feedforward ? 1 : 0;
    sp.T = v->beta;
    sp.e_scale = v->e_scale; sp.kf_qv = v->kf_qv; sp.kf_qw = v->kf_qw; sp.kf_r = v->kf_r;
    sp.sensor_gain = v->sensor_gain; sp.u_max = v->u_max;
    sp.bw.d = v->d; sp.bw.a1 = v->a1; sp.bw.a2 = v->a2; sp.bw.a3 = v->a3;
    if (smc_init(&g->smc, &sp, 5e-5, m)) return fail(log, m);  /* SmcBase h_design */
    LhLaw *law = &g->law;
    int n = g->smc.n;
    memset(law, 0, sizeof *law);
    law->n = n;
    law->T = v->beta; law->e_scale = v->e_scale;
    law->phi1 = v->phi1; law->k_sw = v->k_sw; law->bl = v->bl;
    for (int k = 0; k < n; k++) {  /* math.comb(n - 1, k), exact in double for n <= 10 */
        double c = 1.0;
        for (int i = 1; i <= k; i++) c = c * (double)(n - i) / (double)i;
        law->binom[k] = c;
    }
    memcpy(law->a, g->smc.a, sizeof law->a);
    v->u = 0.0;
    return MODEL_OK;
}

static int do_step(void *p, double t, double h, const ModelLog *log)
{
    const double h_host = h; /* the step as the host passed it (h may be snapped) */
    LhosmcController *g = (LhosmcController *)p;
    if (step_held(&g->hold, t, h, g->smc.h_design, g->v.u, log)) return MODEL_OK; /* no sample */
    char m[SMC_MSG], b[32];
    int rc = smc_step(&g->smc, g->v.y_ref, g->v.dy_ref, g->v.y_s, h, lh_law, g, m);
    if (rc == SMC_EBUILD || rc == SMC_REFUSED) {
        model_log(log, MODEL_DISCARD, "%s (t = %s s)", m, smc_repr(t, b));
        return MODEL_DISCARD;
    }
    if (rc) {  /* a divergence guard: the loop has diverged, the instance cannot go on */
        model_log(log, MODEL_ERROR, "%s (t = %s s)", m, smc_repr(t, b));
        return MODEL_ERROR;
    }
    g->v.u = g->smc.u;
    /* the warning after the step: a refused step changes nothing */
    if (h_host != g->warn.checked) step_warn(&g->warn, t, h_host, g->smc.h_design, log);
    return MODEL_OK;
}

const ModelInterface MODEL_INTERFACE = {
    "LhosmcController", sizeof(LhosmcController), set_defaults, initialize, do_step
};
