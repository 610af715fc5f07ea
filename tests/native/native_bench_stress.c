/* Stress host for the bench effects of the native PiezoAxis model, compiled by
 * tests/native/test_native_bench.py with -fsanitize=address,undefined together with the sources
 * the FMU ships.  It calls the model contract (model.h) directly: no FMI, no Python.
 *
 * For every configuration below: initialise, then 20000 steps of pseudo-random held
 * inputs (jumps, some far beyond the clamp, +/-1e300 once in a while) and step sizes
 * (5e-5 s, 1e-7..2e-3 s).  Checks, each an exit status != 0:
 *   - MODEL_OK never comes with a non-finite output;
 *   - a bad step size (0, NaN) is MODEL_DISCARD with the model struct unchanged;
 *   - `limited` and `saturated` never decrease.
 * Prints one line per configuration.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "model.h"
#include "vartable.h"

extern const ModelInterface MODEL_INTERFACE;

static void sink(void *ctx, int level, const char *message)
{
    (void)ctx;
    (void)level;
    (void)message;
}

static const VarInfo *find(const char *name)
{
    for (size_t i = 0; i < MODEL_N_VARS; i++)
        if (strcmp(MODEL_VARS[i].name, name) == 0) return &MODEL_VARS[i];
    fprintf(stderr, "no variable %s\n", name);
    exit(3);
}

static void set(void *m, const char *name, double v)
{
    const VarInfo *vi = find(name);
    if (vi->type == VT_REAL) *(double *)((char *)m + vi->offset) = v;
    else *(int *)((char *)m + vi->offset) = (int)v;
}

static double get(const void *m, const char *name)
{
    const VarInfo *vi = find(name);
    if (vi->type == VT_REAL) return *(const double *)((const char *)m + vi->offset);
    return *(const int *)((const char *)m + vi->offset);
}

static int outputs_finite(const void *m)
{
    for (size_t i = 0; i < MODEL_N_VARS; i++) {
        const VarInfo *vi = &MODEL_VARS[i];
        if (vi->type == VT_REAL && !isfinite(*(const double *)((const char *)m + vi->offset))) return 0;
    }
    return 1;
}

static unsigned long long lcg = 12345;
static double urand(void)
{
    lcg = lcg * 6364136223846793005ULL + 1442695040888963407ULL;
    return (double)(lcg >> 11) / 9007199254740992.0;
}

typedef struct { const char *name; double value; } Param;

int main(void)
{
    static const Param CONFIGS[][16] = {
        {{"dac_bits", 16}, {"adc_bits", 16}, {"amp_bw", 20e3}, {"amp_slew", 150e6}, {"amp_i_max", 0.3},
         {"c_stack", 1.6e-6}, {"creep_gain", 0.02}, {"creep_tau", 0.05}, {"gain_error", 0.05},
         {"sensor_bw", 10e3}, {"noise_density", 2e-5}, {"noise_std", 2e-4}, {"noise_seed", 1}, {NULL, 0}},
        {{"amp_slew", 2e5}, {"c_stack", 1e-6}, {NULL, 0}},
        {{"amp_i_max", 0.3}, {"c_stack", 1.6e-6}, {"hysteresis", 0}, {NULL, 0}},
        {{"dac_bits", 1}, {"adc_bits", 1}, {"adc_range", 1e-3}, {NULL, 0}},
        {{"dac_bits", 32}, {"adc_bits", 32}, {"creep_gain", 5.0}, {"creep_tau", 1e-6}, {NULL, 0}},
        {{"gain_error", -0.999}, {"sensor_bw", 1e-3}, {"noise_density", 1.0}, {NULL, 0}},
    };
    const int n_configs = (int)(sizeof CONFIGS / sizeof CONFIGS[0]);
    ModelLog log = {sink, NULL};
    size_t size = MODEL_INTERFACE.size;
    unsigned char *m = malloc(size), *before = malloc(size);
    int status = 0;
    if (!m || !before) return 4;
    for (int c = 0; c < n_configs && status == 0; c++) {
        MODEL_INTERFACE.set_defaults(m);
        for (const Param *p = CONFIGS[c]; p->name; p++) set(m, p->name, p->value);
        if (MODEL_INTERFACE.initialize(m, 0.0, &log) != MODEL_OK) {
            printf("config %d: initialize failed\n", c);
            status = 1;
            break;
        }
        double t = 0.0, u = 0.0, lim = 0.0, sat = 0.0;
        int k, discarded = 0;
        for (k = 0; k < 20000; k++) {
            double r = urand(), h = 5e-5;
            if (r < 0.3) u = 20.0 * (urand() - 0.5);
            else if (r < 0.31) u = urand() < 0.5 ? 1e300 : -1e300;
            if (urand() < 0.2) h = 1e-7 + 2e-3 * urand();
            set(m, "u", u);
            set(m, "disturbance", urand() < 0.05 ? urand() - 0.5 : 0.0);
            if (k % 1000 == 7) {
                memcpy(before, m, size);
                int rc0 = MODEL_INTERFACE.do_step(m, t, 0.0, &log);
                int rc1 = MODEL_INTERFACE.do_step(m, t, NAN, &log);
                if (rc0 != MODEL_DISCARD || rc1 != MODEL_DISCARD || memcmp(before, m, size) != 0) {
                    printf("config %d: a bad step size was not discarded cleanly\n", c);
                    status = 1;
                    break;
                }
            }
            int rc = MODEL_INTERFACE.do_step(m, t, h, &log);
            if (rc != MODEL_OK) {
                discarded++;
                continue;
            }
            if (!outputs_finite(m)) {
                printf("config %d: step %d: MODEL_OK with a non-finite output\n", c, k);
                status = 1;
                break;
            }
            if (get(m, "limited") < lim || get(m, "saturated") < sat) {
                printf("config %d: step %d: a counter decreased\n", c, k);
                status = 1;
                break;
            }
            lim = get(m, "limited");
            sat = get(m, "saturated");
            t += h;
        }
        printf("config %d: %d steps, %d discarded, limited %g, saturated %g\n", c, k, discarded, lim, sat);
    }
    free(m);
    free(before);
    return status;
}
