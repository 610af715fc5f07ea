/* Inverse Bouc-Wen feedforward shared by every controller
 * (nanopos.control.feedforward.InverseBoucWen; paper Eq. 4 written for a
 * target input H* of the linear part).
 *
 * The controller keeps a copy of its nominal Bouc-Wen model driven by the input
 * really applied (after the amplifier clamp +/-u_max).  command(H*) is the u
 * that solves d*u - h(u) = H*, h(u) the state reached by moving the held input
 * from its last value to u: Newton iterations from u = (H* + h0)/d, stopping
 * test |r| <= 1e-12 * (1 + |H*|), at most 30 iterations (the last update is
 * returned when it does not converge), exactly as the Python does, so the
 * results agree to the last bit.
 */
#ifndef NANOPOS_FEEDFORWARD_H
#define NANOPOS_FEEDFORWARD_H

#include <stddef.h>
#include "boucwen.h"

typedef struct {
    BwModel m;      /* the controller's nominal model (may differ from the plant's) */
    double u_max;   /* V, the amplifier clamp the model copy follows */
    BwState s;      /* input last applied and the model state there */
} InverseBw;

enum { IBW_OK = 0, IBW_ILL_POSED = 1 };

/* bw_model_init of p (message on failure as there), u_max stored, state zero */
int ibw_init(InverseBw *f, const BwParams *p, double u_max, char *msg, size_t n);
void ibw_reset(InverseBw *f);   /* u = h = 0 */

/* command_apply: u = command(H_target), then the model copy follows the clamped
 * u.  Writes u, u_applied = clamp(u) and H_applied = d*u_applied - h (any of
 * them may be NULL).  Returns IBW_OK, or IBW_ILL_POSED when a Newton slope
 * dH/du = d - dh/du is <= 0 (the Python raises ArithmeticError); then *slope
 * and *h_at (may be NULL) receive the slope and h for the message
 * "Bouc-Wen inverse is ill-posed here: dH/du = %.17g <= 0 (h = %.17g)" and
 * the state is unchanged. */
int ibw_command_apply(InverseBw *f, double H_target, double *u, double *u_applied,
                      double *H_applied, double *slope, double *h_at);

/* command(H_target) without changing the state (same return convention) */
int ibw_command(const InverseBw *f, double H_target, double *u, double *slope, double *h_at);

/* records the input really applied (clamped); returns the clamped value */
double ibw_applied(InverseBw *f, double u);

#endif
