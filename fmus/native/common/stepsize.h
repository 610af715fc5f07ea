/* Step sizes as the controllers see them (the C twin of nanopos.control.stepsize and
 * of the step-size warning of nanopos.cosim.slave.ControllerSlave).
 *
 * Rule (every controller): a step h within STEP_RTOL (relative) of a step the
 * controller already uses is *that* step, exactly, so that a host's ulp-level jitter
 * of h = t_{k+1} - t_k gives bit for bit the arithmetic of the constant-step run.
 * STEP_RTOL = 1e-9 covers the rounding of a host's time arithmetic for 227 s of
 * simulated time at 20 kHz and is far below any step chosen on purpose (the reasons
 * are written out in src/nanopos/control/stepsize.py).  A step further than that from
 * every known step is another rate: it becomes known (up to STEP_MAX of them; the
 * design step is known from the start and never dropped).
 */
#ifndef NANOPOS_STEPSIZE_H
#define NANOPOS_STEPSIZE_H

#include "model.h"

#define STEP_DESIGN 5e-5      /* s: 20 kHz, the step the controllers are designed for */
#define STEP_RTOL 1e-9        /* relative (above) */
#define STEP_MAX 16           /* distinct step sizes a controller keeps */
#define STEP_WARN_MAX 4       /* distinct step sizes the warning names */
/* a step shorter than this fraction of a controller's design step is no sample: u and the
 * state are held (MIN_SAMPLE_FRACTION of stepsize.py, which says why) */
#define STEP_MIN_SAMPLE 1e-3

/* StepSnap of stepsize.py: the known steps, the design step first */
typedef struct {
    int n;
    double steps[STEP_MAX];
} StepSnap;

void step_snap_init(StepSnap *s, double design);
/* the representative of h: the first known step within STEP_RTOL, else h itself, which
 * becomes known (while fewer than STEP_MAX are; h finite and > 0 only) */
double step_snap(StepSnap *s, double h);

/* the warning of ControllerSlave._check_step: once per distinct step size (STEP_RTOL)
 * that is not the design step, at most STEP_WARN_MAX, then one line saying that more
 * are not reported */
typedef struct {
    double checked;           /* the last step size compared with the design step (0: none) */
    int n;
    double warned[STEP_WARN_MAX + 1];
} StepWarn;

/* logs through log at MODEL_WARNING when h is not the design step (the step still runs) */
void step_warn(StepWarn *w, double t, double h, double design, const ModelLog *log);

/* the rule for steps shorter than STEP_MIN_SAMPLE * design (the held steps of
 * ControllerSlave.step_core): 1 when a step of h is no sample (the model then changes
 * nothing and answers MODEL_OK), after a warning the first time; 0 for a sample */
typedef struct {
    int warned;
} StepHold;

int step_held(StepHold *s, double t, double h, double design, double u, const ModelLog *log);

#endif
