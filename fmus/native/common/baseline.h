/* What the two linear baselines (PidController, PpfiController) share: the
 * parameter checks of nanopos.physics.params.finite and the optional inverse Bouc-Wen
 * feedforward (nanopos.control._baseline.FeedforwardPart). */
#ifndef NANOPOS_BASELINE_H
#define NANOPOS_BASELINE_H

#include "feedforward.h"
#include "model.h"

/* the optional feedforward: with it on, the command is the exact inverse of
 * the nominal Bouc-Wen model for H* = scale*y_ref + d*u_fb (the model copy then
 * follows the clamped command); off, u = u_fb */
typedef struct {
    int enabled;
    double scale;
    InverseBw inv;
} FfPart;

/* MODEL_OK, or MODEL_ERROR after logging "parameter <name> = <v> must be >= lo"
 * (strict: "> lo"); has_lo = 0: finite only */
int check_param(const ModelLog *log, const char *name, double v, int has_lo, double lo, int strict);

/* the feedforward part (its Bouc-Wen model is checked and built even when it is
 * off, as in the Python); MODEL_OK or MODEL_ERROR after logging */
int ff_init(FfPart *ff, int enabled, double scale, double d, double a1, double a2, double a3,
            double u_max, const ModelLog *log);

/* the command for feedback u_fb at reference y_ref, advancing ff (pass a copy
 * and commit it with the rest of the step); MODEL_OK, or MODEL_DISCARD after
 * logging when the inverse is ill-posed there */
int ff_output(FfPart *ff, double y_ref, double u_fb, double *u, const ModelLog *log);

#endif
