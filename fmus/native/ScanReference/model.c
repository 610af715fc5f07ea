/* ScanReference: the scan reference y_ref(t) [um] and its slope dy_ref(t) [um/s]
 * (nanopos.physics.reference.ScanReference; the operations are the same, in the same
 * order, so the values agree with the Python bit for bit).
 *
 * Every value is computed from the absolute time t, never accumulated.  With
 * x = frequency*t + phase/(2 pi) cycles and c = x - floor(x):
 *   waveform 0 triangle   4Ac on [0, 1/4), A(2 - 4c) on [1/4, 3/4), A(4c - 4) on [3/4, 1)
 *   waveform 1 sine       A sin(2 pi c)
 *   waveform 2 staircase  A(-1 + 2 floor(c*steps)/(steps - 1)), dy_ref = 0
 *   waveform 3 ramp       A(2c - 1)
 * plus offset.  A cycle position within SNAP cycles of a corner is snapped onto
 * it, so a sample on a corner sees the corner value and the slope of the
 * segment that starts there.  After initialisation the outputs hold the values
 * at t0, after a step (t, h) the values at t + h.
 *
 * Rounded triangle corners, corner_time = T > 0 (0: sharp): the triangle convolved
 * with a triangular kernel of width T, which changes it within +/-w = T/2 of each
 * corner only.  With tau = t - t_c from the corner value y_c where the slope changes
 * from v1 to v2 = -v1:
 *   y = y_c + v1 tau + (v2 - v1) R(tau),  dy = v1 + (v2 - v1) R'(tau)
 *   R = (tau + w)^3/(6 w^2),       R' = (tau + w)^2/(2 w^2)       on [-w, 0]
 *   R = tau + (w - tau)^3/(6 w^2), R' = 1 - (w - tau)^2/(2 w^2)   on [0, w]
 * Needs T f <= 1/2 (the windows of two corners do not overlap).  The powers are
 * libm's pow, as Python's ** on floats.
 */
#include "fmu_visibility.h" /* first: only the fmi2* functions are exported */
#include "detmath.h" /* exp, log, pow, sin, ...: the same bits on every platform */
#include <math.h>
#include <string.h>

#include "model.h"
#include "smc.h" /* smc_repr: Python's repr of a float */
#include "ScanReference_vars.h"

#define PI 3.141592653589793   /* the double nearest pi (Python's math.pi) */
#define SNAP 1e-9              /* cycles: far above the rounding of f*t, far below a sample */

typedef struct {
    ScanReferenceVars v;
    double phase_cycles;       /* phase/(2 pi) */
} ScanReference;

static void set_defaults(void *p)
{
    ScanReference *m = (ScanReference *)p;
    memset(m, 0, sizeof *m);
    ScanReferenceVars_defaults(&m->v);
}

/* position in the cycle, c in [0, 1), snapped onto corners */
static double cycle_position(const ScanReference *m, double t)
{
    double x = m->v.frequency * t + m->phase_cycles;
    double c = x - floor(x), grid, q;
    if (m->v.waveform == 0)
        grid = 4.0;
    else if (m->v.waveform == 2)
        grid = (double)m->v.steps;
    else
        grid = 1.0;
    q = nearbyint(c * grid);   /* ties to even, as Python's round() */
    if (fabs(c * grid - q) < SNAP * grid) c = q / grid;
    if (c >= 1.0) c -= 1.0;
    return c;
}

static void value(const ScanReference *m, double t, double *y_out, double *dy_out)
{
    const double c = cycle_position(m, t);
    const double A = m->v.amplitude, f = m->v.frequency;
    double y, dy;
    if (m->v.waveform == 0 && m->v.corner_time > 0.0) {
        const double hw = 0.5 * m->v.corner_time * f; /* half-width of a corner window [cycles] */
        static const double CC[2] = {0.25, 0.75};
        for (int i = 0; i < 2; i++) {
            const double yc = i == 0 ? A : -A, v1 = i == 0 ? 4.0 * A * f : -4.0 * A * f;
            if (fabs(c - CC[i]) < hw) {
                const double wt = 0.5 * m->v.corner_time;
                const double tau = (c - CC[i]) / f;
                const double dv = -2.0 * v1;
                double R, dR;
                if (tau <= 0.0) {
                    R = det_pow(tau + wt, 3.0) / (6.0 * wt * wt);
                    dR = det_pow(tau + wt, 2.0) / (2.0 * wt * wt);
                } else {
                    R = tau + det_pow(wt - tau, 3.0) / (6.0 * wt * wt);
                    dR = 1.0 - det_pow(wt - tau, 2.0) / (2.0 * wt * wt);
                }
                *y_out = m->v.offset + yc + v1 * tau + dv * R;
                *dy_out = v1 + dv * dR;
                return;
            }
        }
    }
    switch (m->v.waveform) {
    case 0:
        if (c < 0.25) {
            y = 4.0 * A * c;
            dy = 4.0 * A * f;
        } else if (c < 0.75) {
            y = A * (2.0 - 4.0 * c);
            dy = -4.0 * A * f;
        } else {
            y = A * (4.0 * c - 4.0);
            dy = 4.0 * A * f;
        }
        break;
    case 1: {
        const double a = 2.0 * PI * c;
        y = A * det_sin(a);
        dy = 2.0 * PI * f * A * det_cos(a);
        break;
    }
    case 2: {
        double level = floor(c * m->v.steps);
        if (level > m->v.steps - 1) level = m->v.steps - 1;
        y = A * (-1.0 + 2.0 * level / (m->v.steps - 1));
        dy = 0.0;
        break;
    }
    default:
        y = A * (2.0 * c - 1.0);
        dy = 2.0 * A * f;
        break;
    }
    *y_out = m->v.offset + y;
    *dy_out = dy;
}

static int initialize(void *p, double t0, const ModelLog *log)
{
    ScanReference *m = (ScanReference *)p;
    const ScanReferenceVars *v = &m->v;
    /* the parameters arrive checked: each by its declared check where it was set, corner_time
     * with frequency by the declared constraint (model_constraints, reference.py CONSTRAINTS) */
    /* the largest |y_ref| and |dy_ref| of any waveform must be finite */
    if (!isfinite(fabs(v->offset) + v->amplitude) || !isfinite(2.0 * PI * v->frequency * v->amplitude)
        || !isfinite(4.0 * v->amplitude * v->frequency)) {
        model_log(log, MODEL_ERROR, "parameters amplitude = %.17g um, frequency = %.17g Hz, offset = "
                  "%.17g um overflow y_ref or dy_ref", v->amplitude, v->frequency, v->offset);
        return MODEL_ERROR;
    }
    m->phase_cycles = v->phase / (2.0 * PI);
    value(m, t0, &m->v.y_ref, &m->v.dy_ref);
    return MODEL_OK;
}

static int do_step(void *p, double t, double h, const ModelLog *log)
{
    ScanReference *m = (ScanReference *)p;
    double y, dy;
    value(m, t + h, &y, &dy);
    if (!isfinite(y) || !isfinite(dy)) {
        model_log(log, MODEL_DISCARD, "y_ref = %.17g, dy_ref = %.17g at t = %.17g s are not finite",
                  y, dy, t + h);
        return MODEL_DISCARD;
    }
    m->v.y_ref = y;
    m->v.dy_ref = dy;
    return MODEL_OK;
}

const ModelInterface MODEL_INTERFACE = {"ScanReference", sizeof(ScanReference), set_defaults,
                                        initialize, do_step};
