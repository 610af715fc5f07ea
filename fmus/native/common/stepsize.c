/* See stepsize.h. */
#include "fmu_visibility.h" /* first: only the fmi2* functions are exported */
#include "stepsize.h"

#include <math.h>

#include "smc.h" /* smc_repr: Python's repr of a float */

void step_snap_init(StepSnap *s, double design)
{
    s->n = 1;
    s->steps[0] = design;
}

double step_snap(StepSnap *s, double h)
{
    for (int i = 0; i < s->n; i++) {
        double k = s->steps[i];
        if (fabs(h - k) <= STEP_RTOL * k) return k;
    }
    if (isfinite(h) && h > 0.0 && s->n < STEP_MAX) s->steps[s->n++] = h;
    return h;
}

void step_warn(StepWarn *w, double t, double h, double design, const ModelLog *log)
{
    char bt[32], bh[32], bd[32];
    if (h == w->checked) return;
    w->checked = h;
    if (fabs(h - design) <= STEP_RTOL * design) return;
    if (w->n > STEP_WARN_MAX) return;  /* already said that more are not reported */
    for (int i = 0; i < w->n; i++)
        if (fabs(h - w->warned[i]) <= STEP_RTOL * w->warned[i]) return;
    w->warned[w->n++] = h;
    smc_repr(design, bd);
    if (w->n > STEP_WARN_MAX) {
        model_log(log, MODEL_WARNING, "fmi2DoStep: further step sizes other than the design step "
                  "%s s are not reported", bd);
        return;
    }
    smc_repr(t, bt);
    smc_repr(h, bh);
    model_log(log, MODEL_WARNING, "fmi2DoStep(t=%s, h=%s): step size h = %s s (%.6g Hz) differs "
              "from this controller's design step %s s (%.6g Hz) by more than %g relative; it runs, "
              "as a controller sampled every %s s (gains as designed for %s s), which is not the "
              "designed loop. fmpy.simulate_fmu steps at output_interval: pass output_interval=%s",
              bt, bh, bh, 1.0 / h, bd, 1.0 / design, STEP_RTOL, bh, bd, bd);
}

int step_held(StepHold *s, double t, double h, double design, double u, const ModelLog *log)
{
    char bt[32], bh[32], bd[32], bu[32];
    const double h_min = STEP_MIN_SAMPLE * design;
    if (!(h > 0.0 && h < h_min)) return 0;  /* h <= 0 or NaN: not a short step (refused elsewhere) */
    if (!s->warned) {
        s->warned = 1;
        smc_repr(t, bt);
        smc_repr(h, bh);
        smc_repr(design, bd);
        smc_repr(u, bu);
        model_log(log, MODEL_WARNING, "fmi2DoStep(t=%s, h=%s): step size h = %s s is shorter than this "
                  "controller's shortest sample interval %g s (%g of its design step %s s): no sample, "
                  "u = %s V and the state held (further such steps are not reported)",
                  bt, bh, bh, h_min, STEP_MIN_SAMPLE, bd, bu);
    }
    return 1;
}
