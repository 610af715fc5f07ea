/* PidController: the paper's PID baseline (Sec. 4.2) on sensor volts
 * (nanopos.control.pid.Pid; the same operations in the same order, so the
 * command agrees with the Python bit for bit).
 *
 *   e     = y_ref/sensor_gain - y_s                         [V]
 *   I_k   = I_{k-1} + dt*e_k                                (backward difference)
 *   D_k   = KD*(e_k - e_{k-1})/dt                           (tau_d = 0, as published)
 *   D_k   = (tau_d*D_{k-1} + KD*(e_k - e_{k-1}))/(tau_d + dt) (tau_d > 0)
 *   u_fb  = KP*e_k + KI*I_k + D_k,   KP 1.5, KI 6500 1/s, KD 0.0005 s
 * dt is the sample interval (the step sizes since the previous sample; the first
 * sample's: its step); a step shorter than STEP_MIN_SAMPLE * 5e-5 s is no sample: u and
 * the state are held and its time counts towards the next interval (stepsize.h;
 * nanopos.control.pid).
 * and u = u_fb, or with the feedforward on the exact inverse Bouc-Wen command
 * of H* = ff_scale*y_ref + d*u_fb (baseline.h).  At initialisation I = 0,
 * e_{-1} = 0, D_{-1} = 0, u = 0.  dy_ref is not used.
 * A step h within STEP_RTOL of a step already used is that step (stepsize.h); a step
 * other than the design step 5e-5 s is warned about once (the step still runs).
 */
#include "fmu_visibility.h" /* first: only the fmi2* functions are exported */
#include <math.h>
#include <string.h>

#include "baseline.h"
#include "model.h"
#include "stepsize.h"
#include "PidController_vars.h"

typedef struct {
    PidControllerVars v;
    FfPart ff;
    double I, e_prev, D;
    double since;                  /* s: from the last sample to the coming step (0: none yet) */
    StepHold hold;                 /* steps too short to be a sample (stepsize.h) */
    StepSnap snap;                 /* the known step sizes (stepsize.h) */
    StepWarn warn;
} PidController;

static void set_defaults(void *p)
{
    PidController *m = (PidController *)p;
    memset(m, 0, sizeof *m);
    PidControllerVars_defaults(&m->v);
}

static int initialize(void *p, double t0, const ModelLog *log)
{
    PidController *m = (PidController *)p;
    const PidControllerVars *v = &m->v;
    (void)t0;
    if (check_param(log, "KP", v->KP, 1, 0.0, 0) || check_param(log, "KI", v->KI, 1, 0.0, 0) ||
        check_param(log, "KD", v->KD, 1, 0.0, 0) || check_param(log, "tau_d", v->tau_d, 1, 0.0, 0) ||
        check_param(log, "sensor_gain", v->sensor_gain, 1, 0.0, 1) ||
        check_param(log, "u_max", v->u_max, 1, 0.0, 1) ||
        check_param(log, "ff_scale", v->ff_scale, 0, 0.0, 0) ||
        ff_init(&m->ff, v->feedforward, v->ff_scale, v->d, v->a1, v->a2, v->a3, v->u_max, log))
        return MODEL_ERROR;
    m->I = 0.0;
    m->e_prev = 0.0;
    m->D = 0.0;
    m->since = 0.0;
    step_snap_init(&m->snap, STEP_DESIGN);
    m->v.u = 0.0;
    return MODEL_OK;
}

static int do_step(void *p, double t, double h, const ModelLog *log)
{
    const double h_host = h; /* the step as the host passed it (h may be snapped) */
    PidController *m = (PidController *)p;
    const PidControllerVars *v = &m->v;
    FfPart ff = m->ff; /* committed with the rest at the end */
    StepSnap snap = m->snap;
    if (step_held(&m->hold, t, h, STEP_DESIGN, v->u, log)) {
        if (m->since > 0.0) m->since += h; /* the time goes to the next sample interval */
        return MODEL_OK;
    }
    if (h != STEP_DESIGN) h = step_snap(&snap, h); /* within STEP_RTOL of a known step: that step */
    const double dt = m->since > 0.0 ? m->since : h; /* the sample interval (the first: its step) */
    const double e = v->y_ref / v->sensor_gain - v->y_s;
    const double I = m->I + dt * e;
    const double de = e - m->e_prev;
    double D, u_fb, u;
    if (v->tau_d > 0.0)
        D = (v->tau_d * m->D + v->KD * de) / (v->tau_d + dt);
    else
        D = v->KD * de / dt;
    u_fb = v->KP * e + v->KI * I + D;
    if (ff_output(&ff, v->y_ref, u_fb, &u, log) != MODEL_OK) return MODEL_DISCARD;
    if (!isfinite(u) || !isfinite(I) || !isfinite(D)) {
        model_log(log, MODEL_DISCARD, "the step from t = %.17g s gives u = %.17g V (I = %.17g, D = %.17g) "
                  "for y_ref = %.17g, y_s = %.17g, h = %.17g: not finite", t, u, I, D, v->y_ref,
                  v->y_s, h);
        return MODEL_DISCARD;
    }
    m->I = I;
    m->e_prev = e;
    m->D = D;
    m->since = h;
    m->ff = ff;
    m->snap = snap;
    m->v.u = u;
    /* the warning after the step: a refused step changes nothing */
    if (h_host != m->warn.checked) step_warn(&m->warn, t, h_host, STEP_DESIGN, log);
    return MODEL_OK;
}

const ModelInterface MODEL_INTERFACE = {"PidController", sizeof(PidController), set_defaults,
                                        initialize, do_step};
