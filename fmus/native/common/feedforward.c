/* Inverse Bouc-Wen feedforward (paper Eq. 4): see feedforward.h.  The
 * operations are those of InverseBoucWen.command_apply in
 * src/nanopos/control/feedforward.py, in the same order. */
#include "fmu_visibility.h" /* first: only the fmi2* functions are exported */
#include "detmath.h" /* exp, log, pow, sin, ...: the same bits on every platform */
#include "feedforward.h"

#include <math.h>
#include <stddef.h>

int ibw_init(InverseBw *f, const BwParams *p, double u_max, char *msg, size_t n)
{
    if (bw_model_init(&f->m, p, msg, n))
        return 1;
    f->u_max = u_max;
    f->s.u = 0.0;
    f->s.h = 0.0;
    return 0;
}

void ibw_reset(InverseBw *f)
{
    f->s.u = 0.0;
    f->s.h = 0.0;
}

/* Python's min(max(u, -u_max), u_max), NaN passing through as there */
static double clamp(double u, double u_max)
{
    double lo = -u_max;
    double x = lo > u ? lo : u;
    return u_max < x ? u_max : x;
}

/* the Newton iteration; *h_conv the model state at the returned u when it
 * converged, *conv 1 then */
static int newton(const InverseBw *f, double H_target, double *u_out, double *h_conv, int *conv,
                  double *slope_out, double *h_at)
{
    const BwModel *m = &f->m;
    double u0 = f->s.u, h0 = f->s.h;
    double d = m->p.d, a1 = m->p.a1, a2 = m->p.a2, a3 = m->p.a3;
    int i = h0 == 0.0 ? 2 : (h0 > 0.0 ? 0 : 1);
    int zero0 = h0 == 0.0, pos0 = h0 > 0.0, it;
    double kp = m->dir[0].t[i].k, hip = m->dir[0].t[i].h_inf, nkp = m->dir[0].t[i].nk;
    double km = m->dir[1].t[i].k, him = m->dir[1].t[i].h_inf, nkm = m->dir[1].t[i].nk;
    double ep = h0 - hip, em = h0 - him;
    double na2 = -a2;
    double tol = 1e-12 * (1.0 + fabs(H_target));
    double u = (H_target + h0) / d, h = h0, sa2, r, slope;
    *conv = 0;
    for (it = 0; it < 30; it++) {
        double du = u - u0;
        if (du > 0.0) {
            if (kp == 0.0)
                h = bw_move(h0, du, m);
            else {
                h = hip + ep * det_exp(nkp * du);
                if (!zero0 && (h > 0.0) != pos0 && h != 0.0)
                    h = bw_move(h0, du, m); /* crossed h = 0 */
            }
            sa2 = a2;
        } else if (du == 0.0) {
            h = h0;
            sa2 = a2;
        } else { /* du < 0 (or not a number) */
            if (km == 0.0)
                h = bw_move(h0, du, m);
            else {
                h = him + em * det_exp(nkm * -du);
                if (!zero0 && (h > 0.0) != pos0 && h != 0.0)
                    h = bw_move(h0, du, m);
            }
            sa2 = na2;
        }
        r = d * u - h - H_target;
        if (-tol <= r && r <= tol) {
            *conv = 1;
            break;
        }
        slope = d - (a1 - sa2 * h - a3 * (h >= 0.0 ? h : -h));
        if (slope <= 0.0) {
            if (slope_out)
                *slope_out = slope;
            if (h_at)
                *h_at = h;
            return IBW_ILL_POSED;
        }
        u -= r / slope;
    }
    *u_out = u;
    *h_conv = h;
    return IBW_OK;
}

int ibw_command_apply(InverseBw *f, double H_target, double *u, double *u_applied,
                      double *H_applied, double *slope, double *h_at)
{
    double uc, h, ua, u0 = f->s.u, h0 = f->s.h;
    int conv;
    int rc = newton(f, H_target, &uc, &h, &conv, slope, h_at);
    if (rc)
        return rc;
    ua = clamp(uc, f->u_max);
    if (ua != u0) {
        f->s.h = (ua == uc && conv) ? h : bw_move(h0, ua - u0, &f->m);
        f->s.u = ua;
    }
    if (u)
        *u = uc;
    if (u_applied)
        *u_applied = ua;
    if (H_applied)
        *H_applied = f->m.p.d * ua - f->s.h;
    return IBW_OK;
}

int ibw_command(const InverseBw *f, double H_target, double *u, double *slope, double *h_at)
{
    double uc, h;
    int conv;
    int rc = newton(f, H_target, &uc, &h, &conv, slope, h_at);
    if (rc == IBW_OK && u)
        *u = uc;
    return rc;
}

double ibw_applied(InverseBw *f, double u)
{
    u = clamp(u, f->u_max);
    if (u != f->s.u) {
        f->s.h = bw_move(f->s.h, u - f->s.u, &f->m);
        f->s.u = u;
    }
    return u;
}
