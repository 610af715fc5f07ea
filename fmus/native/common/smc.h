/* What the two sliding-mode controllers (GFNTSMC, LHOSMC) share: the design model,
 * the phase-variable Kalman observer, the stable inversion of B, the inverse Bouc-Wen
 * feedforward, the sampled-data step and the divergence guards.  The C twin of
 * src/nanopos/control/_smc.py (SmcBase) and observer.py (DesignModel, PhaseObserver,
 * InverseFilter): the same operations in the same order wherever the Python does them
 * in plain floating point, so that the two agree to rounding.
 *
 * One step (samples at t_k, command held over [t_k, t_k + h]):
 *     y   = sensor_gain * y_s                                  [um]
 *     xi_f = xi_p + M (y - C xi_p)                             Kalman measurement update
 *     z~  = xi_f[:n] (delay_steps = 0) or (F xi_f)[:n] (= 1)   phase variables (scaled time)
 *     V~  = law(z~, y_d, dy_d) - w^                            Eq. 13-14 minus the disturbance estimate
 *     H*  = V~ / B~   (InverseFilter)                          stable inversion, Eq. 19
 *     u   = inverse Bouc-Wen command of H* (feedforward on)    solves d*u - h(u) = H*  (Eq. 4)
 *         = H* / d                         (feedforward off)
 *     xi_p <- F xi_f + G V~_applied
 *
 * Step sizes (stepsize.h, the rule of nanopos.control.stepsize and _smc.py
 * SmcBase._use_step): the observer and the inverse filter are designed for one step
 * size.  A step within STEP_RTOL (1e-9 relative) of the current one, or else of a
 * kept one, is that step exactly (the host's ulp-level jitter of h = t_{k+1} - t_k
 * then gives the constant-step arithmetic bit for bit, and no rebuild: two matrix
 * exponentials and a DARE cost 60-110 times a step, benchmarks/native_smc_speed.py).
 * Any other step is another rate: its discretisation is built once and kept, up to
 * STEP_MAX of them (when full, the oldest one that is not the design step goes).
 */
#ifndef NANOPOS_SMC_H
#define NANOPOS_SMC_H

#include <stddef.h>
#include "feedforward.h"
#include "stepsize.h"

#define SMC_NMAX 10                /* design order n <= 10 */
#define SMC_NOBS (SMC_NMAX + 2)    /* observer state: z~ (n), w, and the delayed input */
#define SMC_MMAX 8                 /* order of the inverse filter 1/B~ (zeros of B) */
#define SMC_S_BOUND 1e100          /* |s_j|, |V~| beyond this is divergence */
#define SMC_H_BOUND 1e6            /* um: |H*| beyond this (1 m; the stroke is 40 um) */
#define SMC_MSG 256

/* SMC_REFUSED: this step cannot be taken (an ill-posed Bouc-Wen inversion), the state kept */
enum { SMC_OK = 0, SMC_DIVERGED = 1, SMC_EBUILD = 2, SMC_REFUSED = 3 };

/* the parameters both controllers share (after the preset is applied) */
typedef struct {
    int design_modes, design_delay, delay_steps, feedforward;
    double T;                      /* the law's time unit (beta) [s] */
    double e_scale, kf_qv, kf_qw, kf_r, sensor_gain, u_max;
    BwParams bw;
} SmcParams;

/* one discretisation: what smc_build computes for one step size */
typedef struct {
    double h;
    int N, m;
    double F[SMC_NOBS * SMC_NOBS], G[SMC_NOBS], C[SMC_NOBS], M[SMC_NOBS];
    double Phi[SMC_MMAX * SMC_MMAX], Gam[SMC_MMAX], Cbar[SMC_MMAX], Dbar;
} SmcBuilt;

typedef struct {
    SmcParams p;
    /* design model in scaled time sigma = s*T (observer.py DesignModel), ascending */
    int n;                          /* order: 2*design_modes + (0, 1, 2)[design_delay] */
    double a[SMC_NMAX];             /* a~_0 .. a~_{n-1} */
    int nb;  double b[SMC_NMAX];    /* b~_0 .. b~_{nb-1} */
    int nbu; double bu[SMC_NMAX];   /* B_u (closed-RHP zeros), B_u(0) = 1 */
    int nbt; double btil[SMC_NMAX]; /* B~ = B / B_u */
    /* built for one step size (smc_build) */
    double h;                       /* the step size they were built for [s] */
    int N;                          /* observer state n + 1 + delay_steps */
    double F[SMC_NOBS * SMC_NOBS], G[SMC_NOBS], C[SMC_NOBS], M[SMC_NOBS];
    int m;                          /* inverse filter order (nbt - 1) */
    double Phi[SMC_MMAX * SMC_MMAX], Gam[SMC_MMAX], Cbar[SMC_MMAX], Dbar;
    /* the kept discretisations, oldest first (kept[0] is the design step's) */
    double h_design;
    int nkept;
    SmcBuilt kept[STEP_MAX];
    /* state */
    double xi[SMC_NOBS];            /* observer prediction */
    double xf[SMC_MMAX];            /* inverse filter */
    double z[SMC_NMAX];             /* phase variables the law last used */
    InverseBw ibw;                  /* the controller's Bouc-Wen copy */
    double s[9], ds_last, u;
} Smc;

/* The sliding law: scaled V~ = T^n V_c for phase variables z~ and reference y_d,
 * dy_d/dt; writes the sliding variables it defines into s[0..8] and ds_{n-1}/dt into
 * *ds_last.  Answers SMC_OK or SMC_DIVERGED with a message in msg (size SMC_MSG). */
typedef int (*SmcLaw)(const void *ctx, int n, const double *z, double yd, double dyd,
                      double *V, double *s, double *ds_last, char *msg);

/* Design model, inverse Bouc-Wen copy and observer/filter for h_design; state reset.
 * Answers SMC_OK or SMC_EBUILD with a message naming the parameter and value. */
int smc_init(Smc *c, const SmcParams *p, double h_design, char *msg);
/* (re)builds observer and inverse filter for step size h (SMC_OK / SMC_EBUILD) */
int smc_build(Smc *c, double h, char *msg);
void smc_reset(Smc *c);
/* one step: u (unclamped command) into c->u, the state advanced.  On SMC_DIVERGED
 * (a divergence guard, msg names the quantity) or SMC_EBUILD the state is untouched
 * (only the step-size cache may have been rebuilt). */
int smc_step(Smc *c, double y_ref, double dy_ref, double y_s, double h,
             SmcLaw law, const void *law_ctx, char *msg);
/* the step size smc_step(c, .., h, ..) runs as, without building or changing anything:
 * the current step when h is within STEP_RTOL of it, else the first kept step within
 * STEP_RTOL of h, else h itself (then built).  For a model that needs h before the call
 * (the repetitive control's slope).  Not finite or not > 0: h (smc_step refuses it). */
double smc_step_size(const Smc *c, double h);

/* shortest text that reads back as x (Python's repr of a float); buf >= 32 chars */
const char *smc_repr(double x, char *buf);

#endif
