/* PpfiController: the paper's PPF damping + integral tracking baseline
 * (Sec. 4.2) on sensor volts (nanopos.control.ppfi.PpfI; the same operations
 * in the same order, so the command agrees with the Python bit for bit).
 *
 *   C_PPF(s) = ppf_b0/(s^2 + ppf_a1*s + ppf_a0)     Eq. 25: 6.320e7/(s^2 + 11740 s + 4.855e7)
 *   u_fb     = C_PPF*x + KI*int(y_ref/sg - y_s) dt,  x = y_s (positive feedback),
 *              or x = y_s - ppf_ref*y_ref/sg with the feedforward on
 * C_PPF by Tustin (s -> (2/h)(z-1)/(z+1), no prewarping) in direct form II
 * transposed, the integral by a backward difference I_k = I_{k-1} + h*e_k.
 * u = u_fb, or with the feedforward on the exact inverse Bouc-Wen command of
 * H* = ff_scale*y_ref + d*u_fb (baseline.h).  dy_ref is not used.
 * A step h within STEP_RTOL of a step already used is that step (stepsize.h: the
 * coefficients are those of that step, bit for bit); a step other than the design
 * step 5e-5 s is warned about once (the step still runs).
 */
#include "fmu_visibility.h" /* first: only the fmi2* functions are exported */
#include <math.h>
#include <string.h>

#include "baseline.h"
#include "model.h"
#include "stepsize.h"
#include "PpfiController_vars.h"

typedef struct { double n0, n1, n2, d1, d2; } Tustin;  /* num and den[1], den[2] in z^-1, den[0] = 1 */

typedef struct {
    PpfiControllerVars v;
    FfPart ff;
    double w_ref;                  /* ppf_ref with the feedforward on, else 0 */
    double h_coeffs;               /* the step the coefficients are for (0: none yet) */
    Tustin c;                      /* Tustin image of C_PPF at h_coeffs */
    double s1, s2, I;              /* DF-II-T states, the integral */
    StepSnap snap;                 /* the known step sizes (stepsize.h) */
    StepHold hold;                 /* steps too short to be a sample (stepsize.h) */
    StepWarn warn;
} PpfiController;

static void set_defaults(void *p)
{
    PpfiController *m = (PpfiController *)p;
    memset(m, 0, sizeof *m);
    PpfiControllerVars_defaults(&m->v);
}

/* Tustin image of b0/(s^2 + a1 s + a0) at step h (nanopos.control.ppfi.tustin_ppf) */
static Tustin tustin(double b0, double a1, double a0, double h)
{
    Tustin t;
    const double c = 2.0 / h;
    const double d0 = c * c + a1 * c + a0;
    t.d1 = (2.0 * a0 - 2.0 * c * c) / d0;
    t.d2 = (c * c - a1 * c + a0) / d0;
    t.n0 = b0 / d0;
    t.n1 = 2.0 * b0 / d0;
    t.n2 = b0 / d0;
    return t;
}

static int initialize(void *p, double t0, const ModelLog *log)
{
    PpfiController *m = (PpfiController *)p;
    const PpfiControllerVars *v = &m->v;
    (void)t0;
    if (check_param(log, "ppf_b0", v->ppf_b0, 1, 0.0, 0) ||
        check_param(log, "ppf_a1", v->ppf_a1, 1, 0.0, 1) ||   /* a stable filter */
        check_param(log, "ppf_a0", v->ppf_a0, 1, 0.0, 1) ||
        check_param(log, "KI", v->KI, 1, 0.0, 0) ||
        check_param(log, "sensor_gain", v->sensor_gain, 1, 0.0, 1) ||
        check_param(log, "u_max", v->u_max, 1, 0.0, 1) ||
        check_param(log, "ff_scale", v->ff_scale, 0, 0.0, 0) ||
        ff_init(&m->ff, v->feedforward, v->ff_scale, v->d, v->a1, v->a2, v->a3, v->u_max, log) ||
        check_param(log, "ppf_ref", v->ppf_ref, 0, 0.0, 0))
        return MODEL_ERROR;
    m->w_ref = m->ff.enabled ? v->ppf_ref : 0.0;
    m->h_coeffs = 0.0;
    m->s1 = m->s2 = m->I = 0.0;
    step_snap_init(&m->snap, STEP_DESIGN);
    m->v.u = 0.0;
    return MODEL_OK;
}

static int do_step(void *p, double t, double h, const ModelLog *log)
{
    const double h_host = h; /* the step as the host passed it (h may be snapped) */
    PpfiController *m = (PpfiController *)p;
    const PpfiControllerVars *v = &m->v;
    if (step_held(&m->hold, t, h, STEP_DESIGN, m->v.u, log)) return MODEL_OK; /* no sample */
    const double sg = v->sensor_gain;
    /* everything into locals, committed at the end: a refused step changes nothing */
    StepSnap snap = m->snap;
    if (h != m->h_coeffs) h = step_snap(&snap, h); /* within STEP_RTOL of a known step: that step */
    const Tustin c = h == m->h_coeffs ? m->c : tustin(v->ppf_b0, v->ppf_a1, v->ppf_a0, h);
    FfPart ff = m->ff;
    double x, val, s1, s2, I, u_fb, u;
    x = m->w_ref != 0.0 ? v->y_s - m->w_ref * v->y_ref / sg : v->y_s;
    val = c.n0 * x + m->s1;                          /* C_PPF * y_s (positive feedback) */
    s1 = c.n1 * x - c.d1 * val + m->s2;
    s2 = c.n2 * x - c.d2 * val;
    I = m->I + h * (v->y_ref / sg - v->y_s);
    u_fb = val + v->KI * I;
    if (ff_output(&ff, v->y_ref, u_fb, &u, log) != MODEL_OK) return MODEL_DISCARD;
    if (!isfinite(u) || !isfinite(s1) || !isfinite(s2) || !isfinite(I)) {
        model_log(log, MODEL_DISCARD, "the step from t = %.17g s gives u = %.17g V (s1 = %.17g, "
                  "s2 = %.17g, I = %.17g) for y_ref = %.17g, y_s = %.17g, h = %.17g: not finite", t, u,
                  s1, s2, I, v->y_ref, v->y_s, h);
        return MODEL_DISCARD;
    }
    m->c = c;
    m->h_coeffs = h;
    m->s1 = s1;
    m->s2 = s2;
    m->I = I;
    m->ff = ff;
    m->snap = snap;
    m->v.u = u;
    /* the warning after the step: a refused step changes nothing */
    if (h_host != m->warn.checked) step_warn(&m->warn, t, h_host, STEP_DESIGN, log);
    return MODEL_OK;
}

const ModelInterface MODEL_INTERFACE = {"PpfiController", sizeof(PpfiController), set_defaults,
                                        initialize, do_step};
