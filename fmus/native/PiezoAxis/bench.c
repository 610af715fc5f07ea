/* See bench.h; the equations are written out in src/nanopos/physics/bench.py. */
#include "fmu_visibility.h" /* first: only the fmi2* functions are exported */
#include "detmath.h" /* exp, log, pow, sin, ...: the same bits on every platform */
#include "bench.h"

#include <math.h>

#define PI 3.141592653589793 /* the double nearest pi (Python's math.pi) */

double bench_quantise(double x, double q)
{
    return q * floor(x / q + 0.5);
}

double bench_rate_limit(double amp_slew, double amp_i_max, double c_stack, double amp_gain)
{
    double r = INFINITY;
    if (amp_slew > 0.0) r = amp_slew;
    if (amp_i_max > 0.0 && c_stack > 0.0) {
        const double ri = amp_i_max / c_stack;
        if (ri < r) r = ri;  /* Python's min(r, ri) */
    }
    return r / amp_gain;
}

void bench_amplifier_step(double v0, double u, double h, double w, double r, double *v1, double *m,
                          int *limited)
{
    const double e0 = u - v0;
    double sg, ae, b, t1, T2, E2;
    *limited = 0;
    if (e0 == 0.0) {
        *v1 = v0;
        *m = v0;
        return;
    }
    sg = e0 > 0.0 ? 1.0 : -1.0;
    ae = fabs(e0);
    if (w <= 0.0) {
        if (ae <= r * h) {  /* reaches u inside the step */
            t1 = ae / r;
            *v1 = u;
            *m = (t1 * (v0 + u) / 2.0 + (h - t1) * u) / h;
            return;
        }
        *v1 = v0 + sg * r * h;
        *m = v0 + sg * r * h / 2.0;
        *limited = 1;
        return;
    }
    b = r / w;
    if (ae <= b) {
        const double E = det_exp(-w * h);
        *v1 = u - e0 * E;
        *m = u - e0 * (1.0 - E) / (w * h);
        return;
    }
    t1 = (ae - b) / r;
    if (t1 >= h) {
        *v1 = v0 + sg * r * h;
        *m = v0 + sg * r * h / 2.0;
        *limited = 1;
        return;
    }
    T2 = h - t1;
    E2 = det_exp(-w * T2);
    *v1 = u - sg * b * E2;
    *m = (t1 * (v0 + sg * r * t1 / 2.0) + T2 * u - sg * b * (1.0 - E2) / w) / h;
}

double bench_noise_sigma(double noise_std, double noise_density, double sensor_bw, double sensor_gain,
                         double h)
{
    double band, sig;
    if (noise_density <= 0.0) return noise_std;
    band = sensor_bw > 0.0 ? PI * sensor_bw / 2.0 : 1.0 / (2.0 * h);
    sig = noise_density * sqrt(band) / sensor_gain;
    return sqrt(noise_std * noise_std + sig * sig);
}
