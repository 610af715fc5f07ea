/* Stress host for the native sliding-mode controller models, compiled by
 * tests/native/test_native_smc.py with -fsanitize=address,undefined (and run under valgrind
 * where installed) together with the sources a native FMU ships.  It calls the model
 * contract (model.h) directly: no FMI, no Python.
 *
 * For every design in the list below: initialise, then close the loop over a crude
 * plant (one 716 Hz mode driven by the clamped d*u, one sample of delay, y_s = y/5) on a
 * 100 Hz triangle, with ulp-level jitter of h and a change of h half way; stop at the
 * first guard.  Checks, each an exit status != 0:
 *   - MODEL_OK never comes with a non-finite output;
 *   - a step answered MODEL_ERROR or MODEL_DISCARD leaves the model struct unchanged
 *     byte for byte (but for the step-size cache when h has just changed);
 *   - a bad step size (0, NaN) is MODEL_DISCARD with the state unchanged;
 *   - absurd finite inputs (|y_s|, |y_ref| = 1e300, dy_ref = -1e308) trip a guard
 *     (not MODEL_OK) with the state unchanged, and the run then goes on.
 * Prints one line per design: steps run and how it ended.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "model.h"
#include "vartable.h"

extern const ModelInterface MODEL_INTERFACE;

static int n_logs;
static char last_msg[512];

static void sink(void *ctx, int level, const char *message)
{
    (void)ctx;
    (void)level;
    n_logs++;
    snprintf(last_msg, sizeof last_msg, "%s", message);
}

static const VarInfo *find(const char *name)
{
    for (size_t i = 0; i < MODEL_N_VARS; i++)
        if (strcmp(MODEL_VARS[i].name, name) == 0) return &MODEL_VARS[i];
    return NULL;
}

static void set(void *m, const char *name, double v)
{
    const VarInfo *vi = find(name);
    if (!vi) { fprintf(stderr, "no variable %s\n", name); exit(3); }
    if (vi->type == VT_REAL) *(double *)((char *)m + vi->offset) = v;
    else *(int *)((char *)m + vi->offset) = (int)v;
}

static int outputs_finite(const void *m)
{
    for (size_t i = 0; i < MODEL_N_VARS; i++) {
        const VarInfo *vi = &MODEL_VARS[i];
        if (vi->type == VT_REAL && !isfinite(*(const double *)((const char *)m + vi->offset))) return 0;
    }
    return 1;
}

typedef struct { const char *name; double value; } Param;

int main(void)
{
    const int is_gf = find("preset") != NULL;
    /* designs: {name, value} lists, {NULL} terminated; the last one is the paper preset */
    static const Param DESIGNS[][5] = {
        {{NULL, 0}},
        {{"feedforward", 0}, {NULL, 0}},
        {{"design_delay", 1}, {NULL, 0}},
        {{"design_delay", 2}, {"delay_steps", 0}, {NULL, 0}},
        {{"design_modes", 2}, {"design_delay", 2}, {NULL, 0}},
        {{"design_modes", 3}, {"design_delay", 1}, {NULL, 0}},
        {{"design_modes", 4}, {"design_delay", 2}, {"feedforward", 0}, {NULL, 0}},
        {{"design_modes", 4}, {NULL, 0}},
        {{"preset", 1}, {NULL, 0}},
    };
    const int n_designs = (int)(sizeof DESIGNS / sizeof DESIGNS[0]) - (is_gf ? 0 : 1);
    ModelLog log = {sink, NULL};
    size_t size = MODEL_INTERFACE.size;
    unsigned char *m = malloc(size), *before = malloc(size);
    if (!m || !before) return 4;
    for (int d = 0; d < n_designs; d++) {
        MODEL_INTERFACE.set_defaults(m);
        for (const Param *p = DESIGNS[d]; p->name; p++) set(m, p->name, p->value);
        if (MODEL_INTERFACE.initialize(m, 0.0, &log) != MODEL_OK) {
            printf("design %d: initialize failed: %s\n", d, last_msg);
            return 1;
        }
        double x1 = 0.0, x2 = 0.0, u_prev = 0.0, t = 0.0;
        const double w = 2.0 * 3.141592653589793 * 716.0, h0 = 5e-5;
        int k, end = MODEL_OK;
        for (k = 0; k < 4000; k++) {
            double h = k < 2000 ? h0 * (1.0 + ((k % 5) - 2) * 2.2e-16) : 2.0 * h0;
            double c = fmod(100.0 * t + 0.25, 1.0);
            double yr = c < 0.5 ? 10.0 * (4.0 * c - 1.0) : 10.0 * (3.0 - 4.0 * c);
            double dyr = c < 0.5 ? 4000.0 : -4000.0;
            set(m, "y_ref", yr);
            set(m, "dy_ref", dyr);
            set(m, "y_s", x1 / 5.0);
            if (k == 100) {  /* a bad step size: discarded, nothing changed */
                memcpy(before, m, size);
                int rc0 = MODEL_INTERFACE.do_step(m, t, 0.0, &log);
                int rc1 = MODEL_INTERFACE.do_step(m, t, NAN, &log);
                if (rc0 != MODEL_DISCARD || rc1 != MODEL_DISCARD || memcmp(before, m, size) != 0) {
                    printf("design %d: a bad step size was not discarded cleanly\n", d);
                    return 1;
                }
            }
            if (k == 150) {  /* absurd finite inputs: a guard, nothing changed, the run goes on */
                static const char *const IN[3] = {"y_s", "dy_ref", "y_ref"};
                for (int i = 0; i < 3; i++) {
                    const VarInfo *vi = find(IN[i]);
                    double keep = *(double *)(m + vi->offset);
                    *(double *)(m + vi->offset) = i == 1 ? -1e308 : 1e300;
                    memcpy(before, m, size);
                    int rcx = MODEL_INTERFACE.do_step(m, t, h, &log);
                    if (rcx == MODEL_OK || memcmp(before, m, size) != 0) {
                        printf("design %d: %s = 1e300 gave %d or changed the state\n", d, IN[i], rcx);
                        return 1;
                    }
                    *(double *)(m + vi->offset) = keep;
                }
            }
            memcpy(before, m, size);
            int rc = MODEL_INTERFACE.do_step(m, t, h, &log);
            if (rc != MODEL_OK) {
                /* nothing changed; at the change of h (k = 2000) the step-size cache may
                 * have been rebuilt, so there only the Vars block is compared */
                if (memcmp(before, m, k == 2000 ? MODEL_VARS_SIZE : size) != 0) {
                    printf("design %d: step %d failed (%d) and changed the variables\n", d, k, rc);
                    return 1;
                }
                end = rc;
                break;
            }
            if (!outputs_finite(m)) {
                printf("design %d: step %d: MODEL_OK with a non-finite output\n", d, k);
                return 1;
            }
            const VarInfo *vu = find("u");
            double u = *(double *)(m + vu->offset);
            u = u > 10.0 ? 10.0 : (u < -10.0 ? -10.0 : u);
            /* the crude plant: one mode, one sample of delay (exact enough for a stress run) */
            double a = 3.2 * u_prev;
            double x2n = x2 + h * (w * w * (a - x1) - 2.0 * 0.02 * w * x2);
            x1 = x1 + h * x2n;
            x2 = x2n;
            u_prev = u;
            t += h;
        }
        printf("design %d: %d steps, %s%s%s\n", d, k, end == MODEL_OK ? "ran to the end" : "stopped: ",
               end == MODEL_OK ? "" : last_msg, "");
    }
    free(m);
    free(before);
    printf("logs: %d\n", n_logs);
    return 0;
}
