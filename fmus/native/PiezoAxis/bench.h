/* Bench effects of a real axis, B1-B7 of src/nanopos/physics/bench.py (DAC, amplifier,
 * creep, DC-gain error, sensor bandwidth and noise density, ADC): the same closed-form
 * formulas, the same operations in the same order, so that the values agree with the
 * Python bit for bit (libm's exp and sqrt, C99 double). */
#ifndef NANOPOS_PA_BENCH_H
#define NANOPOS_PA_BENCH_H

/* q floor(x/q + 1/2): round half up onto the grid of step q (B1, B7) */
double bench_quantise(double x, double q);

/* the input-referred rate limit r [V/s] of B2 (INFINITY when no limit is set) */
double bench_rate_limit(double amp_slew, double amp_i_max, double c_stack, double amp_gain);

/* the exact step of B2 from v0 with the held input u: v1, the mean of v over the step and
 * limited (1 when the rate limit holds for the whole step); w [rad/s] the lag (0: none) */
void bench_amplifier_step(double v0, double u, double h, double w, double r, double *v1, double *m,
                          int *limited);

/* the standard deviation [V] of the per-step sensor noise draw (B6) */
double bench_noise_sigma(double noise_std, double noise_density, double sensor_bw, double sensor_gain,
                         double h);

#endif
