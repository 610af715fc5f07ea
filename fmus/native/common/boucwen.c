/* Bouc-Wen hysteresis (paper Eq. 2), exact move along one input jump: see boucwen.h. */
#include "fmu_visibility.h" /* first: only the fmi2* functions are exported */
#include "detmath.h" /* exp, log, pow, sin, ...: the same bits on every platform */
#include "boucwen.h"
#include "numerics.h"

#include <math.h>
#include <stdio.h>

int bw_model_init(BwModel *m, const BwParams *p, char *msg, size_t n)
{
    const char *names[4] = {"d", "a1", "a2", "a3"};
    const double vals[4] = {p->d, p->a1, p->a2, p->a3};
    char v[40];
    int i, si;
    for (i = 0; i < 4; i++)
        if (!isfinite(vals[i])) {
            num_repr(vals[i], v, sizeof v);
            snprintf(msg, n, "Bouc-Wen parameter %s = %s is not finite", names[i], v);
            return 1;
        }
    if (p->d <= 0.0) {
        num_repr(p->d, v, sizeof v);
        snprintf(msg, n, "Bouc-Wen parameter d = %s must be > 0", v);
        return 1;
    }
    if (p->a1 < 0.0) {
        num_repr(p->a1, v, sizeof v);
        snprintf(msg, n, "Bouc-Wen parameter a1 = %s must be >= 0", v);
        return 1;
    }
    if (p->a2 + p->a3 <= 0.0) {
        num_repr(p->a2 + p->a3, v, sizeof v);
        snprintf(msg, n, "Bouc-Wen parameters a2 + a3 = %s must be > 0 (otherwise h is unbounded)", v);
        return 1;
    }
    m->p = *p;
    /* the constants of nanopos.control.feedforward._constants, same operations */
    for (si = 0; si < 2; si++) {
        double s = si == 0 ? 1.0 : -1.0;
        double g0 = p->a1 > 0.0 ? s : -s;
        double ks[3];
        ks[0] = p->a2 + s * 1.0 * p->a3;   /* h > 0 */
        ks[1] = p->a2 + s * -1.0 * p->a3;  /* h < 0 */
        ks[2] = p->a2 + s * g0 * p->a3;    /* leaving h == 0 */
        m->dir[si].sa1 = s * p->a1;
        for (i = 0; i < 3; i++) {
            m->dir[si].t[i].k = ks[i];
            m->dir[si].t[i].h_inf = ks[i] != 0.0 ? m->dir[si].sa1 / ks[i] : 0.0;
            m->dir[si].t[i].nk = -ks[i];
        }
    }
    return 0;
}

double bw_move(double h0, double du, const BwModel *m)
{
    const BwDir *dir;
    const BwTerm *t, *t2;
    double v, h = h0, h_end, v_star, v_rest;
    if (du == 0.0)
        return h0;
    if (du > 0.0) {
        dir = &m->dir[0];
        v = du;
    } else {
        dir = &m->dir[1];
        v = -du; /* == |du| */
    }
    t = h != 0.0 ? (h > 0.0 ? &dir->t[0] : &dir->t[1]) : &dir->t[2];
    if (t->k == 0.0)
        h_end = h + dir->sa1 * v;
    else
        h_end = t->h_inf + (h - t->h_inf) * det_exp(t->nk * v);
    if (h == 0.0 || (h_end > 0.0) == (h > 0.0) || h_end == 0.0)
        return h_end;
    /* crossed zero inside the move: distance to the crossing, then the other region */
    if (t->k == 0.0)
        v_star = -h / dir->sa1;  /* a2 == a3 on this side: a straight line in u */
    else
        v_star = -det_log(t->h_inf / (t->h_inf - h)) / t->k;
    v_rest = v - v_star;
    if (v_rest <= 0.0)
        return h_end;
    t2 = &dir->t[2];
    if (t2->k == 0.0)
        return 0.0 + dir->sa1 * v_rest;
    return t2->h_inf + (0.0 - t2->h_inf) * det_exp(t2->nk * v_rest);
}

double bw_apply(BwState *s, const BwModel *m, double u)
{
    if (u != s->u) {
        s->h = bw_move(s->h, u - s->u, m);
        s->u = u;
    }
    return m->p.d * u - s->h;
}

double bw_h_bound(const BwModel *m)
{
    return m->p.a1 / (m->p.a2 + m->p.a3);
}
