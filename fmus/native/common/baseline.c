/* See baseline.h. */
#include "fmu_visibility.h" /* first: only the fmi2* functions are exported */
#include "baseline.h"

#include <math.h>

int check_param(const ModelLog *log, const char *name, double v, int has_lo, double lo, int strict)
{
    if (!isfinite(v)) {
        model_log(log, MODEL_ERROR, "parameter %s = %.17g is not finite", name, v);
        return MODEL_ERROR;
    }
    if (has_lo && (strict ? v <= lo : v < lo)) {
        model_log(log, MODEL_ERROR, "parameter %s = %.17g must be %s %.17g", name, v,
                  strict ? ">" : ">=", lo);
        return MODEL_ERROR;
    }
    return MODEL_OK;
}

int ff_init(FfPart *ff, int enabled, double scale, double d, double a1, double a2, double a3,
            double u_max, const ModelLog *log)
{
    char msg[256];
    BwParams p;
    p.d = d;
    p.a1 = a1;
    p.a2 = a2;
    p.a3 = a3;
    ff->enabled = enabled ? 1 : 0;
    ff->scale = scale;
    if (ibw_init(&ff->inv, &p, u_max, msg, sizeof msg) != 0) {
        model_log(log, MODEL_ERROR, "%s", msg);
        return MODEL_ERROR;
    }
    return MODEL_OK;
}

int ff_output(FfPart *ff, double y_ref, double u_fb, double *u, const ModelLog *log)
{
    double slope = 0.0, h_at = 0.0;
    if (!ff->enabled) {
        *u = u_fb;
        return MODEL_OK;
    }
    if (ibw_command_apply(&ff->inv, ff->scale * y_ref + ff->inv.m.p.d * u_fb, u, NULL, NULL, &slope,
                          &h_at) != IBW_OK) {
        model_log(log, MODEL_DISCARD, "Bouc-Wen inverse is ill-posed here: dH/du = %.17g <= 0 "
                  "(h = %.17g)", slope, h_at);
        return MODEL_DISCARD;
    }
    return MODEL_OK;
}
