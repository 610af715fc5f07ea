/* Bouc-Wen hysteresis (paper Eq. 2), moved exactly along one input jump.
 *
 *     H = d*u - h,   dh/dt = a1*du/dt - a2*|du/dt|*h - a3*du/dt*|h|
 *
 * is rate independent: along a monotone move of the input by du (travelled
 * distance v = |du|, direction s = sign(du)) and on the region g = sign(h),
 *     dh/dv = s*a1 - k*h,   k = a2 + s*g*a3,
 * so the move is solved in closed form (an exponential approach to s*a1/k, a
 * straight line when k == 0) with at most one change of region when h crosses
 * zero.  The operations are those of nanopos.physics.hysteresis.bw_move and of the
 * constant-folded copy in nanopos.control.feedforward (bit-identical to each
 * other): the results agree with the Python to the last bit.
 */
#ifndef NANOPOS_BOUCWEN_H
#define NANOPOS_BOUCWEN_H

#include <stddef.h>

typedef struct { double d, a1, a2, a3; } BwParams;    /* um/V, um/V, 1/V, 1/V */

/* the parameter-only terms of one region: k, s*a1/k (0 when k == 0), -k */
typedef struct { double k, h_inf, nk; } BwTerm;
/* per direction s = +1 (dir[0]) and s = -1 (dir[1]): s*a1 and the terms of the
 * regions h > 0 (t[0]), h < 0 (t[1]) and h == 0 (t[2], the region the state
 * enters from zero: g0 = s if a1 > 0 else -s) */
typedef struct { double sa1; BwTerm t[3]; } BwDir;
typedef struct { BwParams p; BwDir dir[2]; } BwModel;

/* Checks the parameters as BoucWenParams does (finite; d > 0; a1 >= 0;
 * a2 + a3 > 0) and fills the constants.  On failure returns nonzero and writes
 * a message naming the parameter and its value into msg (size n), e.g.
 * "Bouc-Wen parameter d = -1 must be > 0". */
int bw_model_init(BwModel *m, const BwParams *p, char *msg, size_t n);

/* exact state after the input moves monotonically by du from state h0
 * (nanopos.physics.hysteresis.bw_move); du == 0 returns h0 */
double bw_move(double h0, double du, const BwModel *m);

/* a stateful element driven by a zero-order-held input (nanopos.physics.hysteresis.BoucWen) */
typedef struct { double u, h; } BwState;

/* moves from the last input to u (when u differs) and returns H = d*u - h */
double bw_apply(BwState *s, const BwModel *m, double u);

/* |h| bound along any monotone move from inside it: a1 / (a2 + a3) */
double bw_h_bound(const BwModel *m);

#endif
