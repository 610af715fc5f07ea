/* The sampled-data machinery both sliding-mode controllers share: see smc.h.
 * Twin of src/nanopos/control/_smc.py and observer.py. */
#include "fmu_visibility.h" /* first: only the fmi2* functions are exported */
#include "smc.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "numerics.h"

/* ---- the nominal reference plant (nanopos.physics.linear REFERENCE_MODES / _DELAY) ---- */
typedef struct { double f_hz, zeta, gain; } SmcMode;
static const SmcMode REFERENCE_MODES[4] = {
    {716.0, 0.02, 0.99203}, {2200.0, 0.03, 0.00500}, {4500.0, 0.04, 0.00203}, {8000.0, 0.05, 0.00094},
};
static const double REFERENCE_DELAY = 50e-6;  /* s */
static const double SMC_PI = 3.141592653589793;  /* math.pi */

const char *smc_repr(double x, char *buf)
{
    num_repr(x, buf, 32);  /* Python's repr, so that the messages read like the Python ones */
    return buf;
}

/* numpy's polyadd (highest power first): the shorter one padded in front */
static int poly_add(const double *a, int na, const double *b, int nb, double *out)
{
    int n = na > nb ? na : nb;
    for (int k = 0; k < n; k++) {
        int ia = k - (n - na), ib = k - (n - nb);
        double x = ia >= 0 ? a[ia] : 0.0, y = ib >= 0 ? b[ib] : 0.0;
        out[k] = (ia >= 0 && ib >= 0) ? x + y : (ia >= 0 ? x : y);
    }
    return n;
}

/* exp(A) of a balanced similar matrix: B = D^-1 A D with D diagonal powers of 2 (exact, the
 * Parlett-Reinsch iteration LAPACK's dgebal uses), exp(A) = D exp(B) D^-1.  The phase-variable
 * companion matrices of the higher design orders have last rows of a few hundred against unit
 * super-diagonals: their 1-norm overstates the spectrum, the scaling-and-squaring of mat_expm
 * then squares far more often than needed, and the result loses about three digits (measured
 * 2.8e-12 relative on n = 10, h = 100 us, against a 50-digit Taylor series; scipy's expm
 * 8.5e-16).  Balanced, the norm follows the spectrum. */
static int expm_balanced(int n, const double *A, double *E)
{
    double B[NUM_MAX_N * NUM_MAX_N], Eb[NUM_MAX_N * NUM_MAX_N], d[NUM_MAX_N];
    if (n < 1 || n > NUM_MAX_N) return NUM_ESIZE;
    memcpy(B, A, sizeof(double) * n * n);
    for (int i = 0; i < n; i++) d[i] = 1.0;
    for (int iter = 0, done = 0; !done && iter < 100; iter++) {
        done = 1;
        for (int i = 0; i < n; i++) {
            double c = 0.0, r = 0.0;
            for (int j = 0; j < n; j++) {
                if (j == i) continue;
                c += fabs(B[j * n + i]);
                r += fabs(B[i * n + j]);
            }
            if (c == 0.0 || r == 0.0 || !isfinite(c + r)) continue;
            double f = 1.0, g = r / 2.0, sum = c + r;
            while (c < g && f < 0x1p500) { f *= 2.0; c *= 4.0; }
            g = r * 2.0;
            while (c > g && f > 0x1p-500) { f /= 2.0; c /= 4.0; }
            if ((c + r) / f < 0.95 * sum) {
                done = 0;
                d[i] *= f;
                for (int j = 0; j < n; j++) { B[i * n + j] /= f; B[j * n + i] *= f; }
            }
        }
    }
    int rc = mat_expm(n, B, Eb);
    if (rc != NUM_OK) return rc;
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) E[i * n + j] = d[i] * Eb[i * n + j] / d[j];
    return NUM_OK;
}

/* observer.py DesignModel(n_modes, delay, T) */
static int design_model(Smc *c, char *msg)
{
    const SmcParams *p = &c->p;
    double T = p->T;
    double num[SMC_NMAX + 3] = {0.0}, den[SMC_NMAX + 3] = {1.0}, t1[SMC_NMAX + 3], t2[SMC_NMAX + 3];
    int nn = 1, nd = 1;
    for (int i = 0; i < p->design_modes; i++) {
        const SmcMode *m = &REFERENCE_MODES[i];
        double wt = 2.0 * SMC_PI * m->f_hz * T;   /* Mode.w * T */
        double dm[3] = {1.0, 2.0 * m->zeta * wt, wt * wt};
        double g[1] = {m->gain * wt * wt};
        int n1 = poly_mul(num, nn, dm, 3, t1);
        int n2 = poly_mul(g, 1, den, nd, t2);
        nn = poly_add(t1, n1, t2, n2, num);
        nd = poly_mul(den, nd, dm, 3, t1);
        memcpy(den, t1, sizeof(double) * nd);
    }
    double tt = REFERENCE_DELAY / T;
    if (p->design_delay == 1) {
        double lag[2] = {tt, 1.0};
        nd = poly_mul(den, nd, lag, 2, t1);
        memcpy(den, t1, sizeof(double) * nd);
    } else if (p->design_delay == 2) {
        double pn[3] = {tt * tt / 12.0, -tt / 2.0, 1.0}, pd[3] = {tt * tt / 12.0, tt / 2.0, 1.0};
        nn = poly_mul(num, nn, pn, 3, t1);
        memcpy(num, t1, sizeof(double) * nn);
        nd = poly_mul(den, nd, pd, 3, t1);
        memcpy(den, t1, sizeof(double) * nd);
    }
    double lead = den[0];
    int first = 0;
    for (int k = 0; k < nn; k++) num[k] = num[k] / lead;
    while (first < nn - 1 && num[first] == 0.0) first++;  /* np.trim_zeros(.., "f") */
    memmove(num, num + first, sizeof(double) * (nn - first));
    nn -= first;
    for (int k = 0; k < nd; k++) den[k] = den[k] / lead;
    int n = nd - 1;
    if (n < 2 || n > SMC_NMAX || nn > n) {
        snprintf(msg, SMC_MSG, "design order n = %d (design_modes = %d, design_delay = %d) must be 2..%d",
                 n, p->design_modes, p->design_delay, SMC_NMAX);
        return SMC_EBUILD;
    }
    c->n = n;
    for (int k = 0; k < n; k++) c->a[k] = den[nd - 1 - k];
    c->nb = nn;
    for (int k = 0; k < nn; k++) c->b[k] = num[nn - 1 - k];
    for (int k = 0; k < n; k++) {
        if (!isfinite(c->a[k])) {
            char b1[32], b2[32];
            snprintf(msg, SMC_MSG, "design model coefficient a~_%d = %s is not finite (beta = %s)", k,
                     smc_repr(c->a[k], b1), smc_repr(T, b2));
            return SMC_EBUILD;
        }
    }
    /* stable factorisation of B: B = B_s * B_u, B_u the closed-RHP zeros, B_u(0) = 1 */
    Cplx zeros[SMC_NMAX], unst[SMC_NMAX], stab[SMC_NMAX];
    int nz = 0, nu = 0, ns = 0;
    if (nn > 1) {
        if (poly_roots(num, nn, zeros) != NUM_OK) {
            snprintf(msg, SMC_MSG, "the zeros of the design model's B could not be computed");
            return SMC_EBUILD;
        }
        nz = nn - 1;
    }
    for (int i = 0; i < nz; i++) {
        if (zeros[i].re >= 0.0) unst[nu++] = zeros[i];
        else stab[ns++] = zeros[i];
    }
    Cplx pc[SMC_NMAX + 1];
    c->nbu = 1;
    c->bu[0] = 1.0;
    double gain_u = 1.0;
    if (nu) {
        poly_from_roots(unst, nu, pc);
        double last = pc[nu].re;
        c->nbu = nu + 1;
        for (int k = 0; k <= nu; k++) c->bu[k] = pc[nu - k].re / last;  /* ascending */
        Cplx g = cplx(-unst[0].re, -unst[0].im);
        for (int i = 1; i < nu; i++) g = cplx_mul(g, cplx(-unst[i].re, -unst[i].im));
        gain_u = g.re;
    }
    c->nbt = ns + 1;
    if (ns) {
        poly_from_roots(stab, ns, pc);
        for (int k = 0; k <= ns; k++) c->btil[k] = pc[ns - k].re * num[0] * gain_u;
    } else {
        c->btil[0] = 1.0 * num[0] * gain_u;
    }
    if (c->nbt - 1 > SMC_MMAX) {
        snprintf(msg, SMC_MSG, "inverse filter order %d exceeds %d", c->nbt - 1, SMC_MMAX);
        return SMC_EBUILD;
    }
    return SMC_OK;
}

int smc_build(Smc *c, double h, char *msg)
{
    char b1[32];
    int n = c->n, ds = c->p.delay_steps;
    double hs = h / c->p.T;
    if (!(isfinite(hs) && hs > 0.0)) {
        snprintf(msg, SMC_MSG, "step size h = %s s must be finite and > 0", smc_repr(h, b1));
        return SMC_EBUILD;
    }
    /* ---- observer (observer.py PhaseObserver) ---- */
    double Mx[(SMC_NMAX + 1) * (SMC_NMAX + 1)], E[NUM_MAX_N * NUM_MAX_N];
    int n1 = n + 1;
    memset(Mx, 0, sizeof Mx);
    for (int i = 0; i + 1 < n; i++) Mx[i * n1 + i + 1] = 1.0 * hs;
    for (int j = 0; j < n; j++) Mx[(n - 1) * n1 + j] = -c->a[j] * hs;
    Mx[(n - 1) * n1 + n] = 1.0 * hs;
    if (expm_balanced(n1, Mx, E) != NUM_OK) {
        snprintf(msg, SMC_MSG, "observer discretisation failed for h = %s s", smc_repr(h, b1));
        return SMC_EBUILD;
    }
    for (int i = 0; i < n1 * n1; i++)
        if (!isfinite(E[i])) { /* a huge h: the pythonfmu twin's scipy refuses (ValueError), Discard */
            snprintf(msg, SMC_MSG, "the core cannot take this step: the observer's discretisation for "
                     "h = %s s is not finite", smc_repr(h, b1));
            return SMC_EBUILD;
        }
    int N = n + 1 + ds;
    double F[SMC_NOBS * SMC_NOBS], G[SMC_NOBS], Cv[SMC_NOBS];
    memset(F, 0, sizeof F);
    memset(G, 0, sizeof G);
    memset(Cv, 0, sizeof Cv);
    for (int i = 0; i < n; i++) {
        for (int j = 0; j < n; j++) F[i * N + j] = E[i * n1 + j];
        F[i * N + n] = E[i * n1 + n];          /* w enters with the input */
    }
    F[n * N + n] = 1.0;
    if (ds) {
        for (int i = 0; i < n; i++) F[i * N + n + 1] = E[i * n1 + n];  /* the previous input acts now */
        G[n + 1] = 1.0;
    } else {
        for (int i = 0; i < n; i++) G[i] = E[i * n1 + n];
    }
    for (int k = 0; k < c->nbu; k++) Cv[k] = c->bu[k];
    double Gv[SMC_NOBS], Q[SMC_NOBS * SMC_NOBS], At[SMC_NOBS * SMC_NOBS], P[SMC_NOBS * SMC_NOBS];
    double qv = c->p.kf_qv, qw = c->p.kf_qw, r = c->p.kf_r;
    for (int i = 0; i < N; i++) Gv[i] = ds ? F[i * N + n + 1] : G[i];
    for (int i = 0; i < N; i++)
        for (int j = 0; j < N; j++) {
            Q[i * N + j] = Gv[i] * Gv[j] * qv * qv;
            At[i * N + j] = F[j * N + i];
        }
    Q[n * N + n] += qw * qw;
    double R = r * r;
    for (int i = 0; i < N * N; i++)
        if (!isfinite(Q[i]) || !isfinite(At[i])) { /* the twin's scipy: ValueError, Discard */
            snprintf(msg, SMC_MSG, "the core cannot take this step: the observer's noise model for "
                     "h = %s s is not finite", smc_repr(h, b1));
            return SMC_EBUILD;
        }
    if (dare_solve(N, 1, At, Cv, Q, &R, P) != NUM_OK) {
        char b2[32], b3[32], b4[32];
        snprintf(msg, SMC_MSG, "observer: the Riccati equation has no stabilising solution for h = %s s "
                 "(kf_qv = %s, kf_qw = %s, kf_r = %s)", smc_repr(h, b1), smc_repr(qv, b2),
                 smc_repr(qw, b3), smc_repr(r, b4));
        return SMC_EBUILD;
    }
    double S = 0.0;
    for (int j = 0; j < N; j++) {
        double v = 0.0;
        for (int i = 0; i < N; i++) v += Cv[i] * P[i * N + j];
        S += v * Cv[j];
    }
    S = S + r * r;
    double Mg[SMC_NOBS];
    for (int i = 0; i < N; i++) {
        double v = 0.0;
        for (int j = 0; j < N; j++) v += P[i * N + j] * Cv[j];
        Mg[i] = v / S;
        if (!isfinite(Mg[i])) {
            snprintf(msg, SMC_MSG, "observer gain is not finite for h = %s s", smc_repr(h, b1));
            return SMC_EBUILD;
        }
    }
    /* ---- inverse filter (observer.py InverseFilter): H = V~ / B~ for a held V~ ---- */
    int m = c->nbt - 1;
    double Phi[SMC_MMAX * SMC_MMAX], Gam[SMC_MMAX], Cbar[SMC_MMAX], Dbar;
    if (m == 0) {
        Dbar = 1.0 / c->btil[0];
    } else {
        int K = 2 * (m + 1);
        double Mb[NUM_MAX_N * NUM_MAX_N], cm[SMC_MMAX + 1];
        double lead = c->btil[m];
        for (int k = 0; k <= m; k++) cm[k] = c->btil[k] / lead;  /* monic */
        memset(Mb, 0, sizeof(double) * K * K);
        for (int i = 0; i + 1 < m; i++) Mb[i * K + i + 1] = 1.0;
        for (int j = 0; j < m; j++) Mb[(m - 1) * K + j] = -cm[j];
        Mb[(m - 1) * K + m] = 1.0 / lead;
        for (int i = 0; i <= m; i++) Mb[i * K + m + 1 + i] = 1.0;
        for (int i = 0; i < K * K; i++) Mb[i] = Mb[i] * hs;
        if (expm_balanced(K, Mb, E) != NUM_OK) {
            snprintf(msg, SMC_MSG, "inverse filter discretisation failed for h = %s s", smc_repr(h, b1));
            return SMC_EBUILD;
        }
        for (int i = 0; i < m; i++) {
            for (int j = 0; j < m; j++) Phi[i * m + j] = E[i * K + j];
            Gam[i] = E[i * K + m];
        }
        /* I1 = E[:m+1, m+1:] / hs; Cbar = C @ I1[:m, :m] with C = e_0; Dbar = (C @ I1[:m, m]) */
        for (int j = 0; j < m; j++) Cbar[j] = E[0 * K + m + 1 + j] / hs;
        Dbar = E[0 * K + m + 1 + m] / hs;
    }
    /* commit */
    c->h = h;
    c->N = N;
    memcpy(c->F, F, sizeof F);
    memcpy(c->G, G, sizeof G);
    memcpy(c->C, Cv, sizeof Cv);
    memset(c->M, 0, sizeof c->M);
    memcpy(c->M, Mg, sizeof(double) * N);
    c->m = m;
    if (m) {
        memcpy(c->Phi, Phi, sizeof(double) * m * m);
        memcpy(c->Gam, Gam, sizeof(double) * m);
        memcpy(c->Cbar, Cbar, sizeof(double) * m);
    }
    c->Dbar = Dbar;
    return SMC_OK;
}

void smc_reset(Smc *c)
{
    memset(c->xi, 0, sizeof c->xi);
    memset(c->xf, 0, sizeof c->xf);
    memset(c->z, 0, sizeof c->z);
    ibw_reset(&c->ibw);
    memset(c->s, 0, sizeof c->s);
    c->ds_last = 0.0;
    c->u = 0.0;
}

static void built_save(const Smc *c, SmcBuilt *b)
{
    b->h = c->h;
    b->N = c->N;
    b->m = c->m;
    memcpy(b->F, c->F, sizeof b->F);
    memcpy(b->G, c->G, sizeof b->G);
    memcpy(b->C, c->C, sizeof b->C);
    memcpy(b->M, c->M, sizeof b->M);
    memcpy(b->Phi, c->Phi, sizeof b->Phi);
    memcpy(b->Gam, c->Gam, sizeof b->Gam);
    memcpy(b->Cbar, c->Cbar, sizeof b->Cbar);
    b->Dbar = c->Dbar;
}

static void built_load(Smc *c, const SmcBuilt *b)
{
    c->h = b->h;
    c->N = b->N;
    c->m = b->m;
    memcpy(c->F, b->F, sizeof b->F);
    memcpy(c->G, b->G, sizeof b->G);
    memcpy(c->C, b->C, sizeof b->C);
    memcpy(c->M, b->M, sizeof b->M);
    memcpy(c->Phi, b->Phi, sizeof b->Phi);
    memcpy(c->Gam, b->Gam, sizeof b->Gam);
    memcpy(c->Cbar, b->Cbar, sizeof b->Cbar);
    c->Dbar = b->Dbar;
}

/* _smc.py SmcBase._use_step: make the discretisation of h current, a kept one within
 * STEP_RTOL of h (the first, oldest first), else one built for h and kept (at most
 * STEP_MAX; the design step is never dropped).  On SMC_EBUILD nothing changed. */
static int use_step(Smc *c, double h, char *msg)
{
    for (int i = 0; i < c->nkept; i++) {
        double k = c->kept[i].h;
        if (fabs(h - k) <= STEP_RTOL * k) {
            built_load(c, &c->kept[i]);
            return SMC_OK;
        }
    }
    int rc = smc_build(c, h, msg);
    if (rc) return rc;
    if (c->nkept >= STEP_MAX) {
        int j = 0;
        while (j < c->nkept && c->kept[j].h == c->h_design) j++;
        if (j < c->nkept) {
            memmove(&c->kept[j], &c->kept[j + 1], sizeof(SmcBuilt) * (size_t)(c->nkept - j - 1));
            c->nkept--;
        }
    }
    if (c->nkept < STEP_MAX) built_save(c, &c->kept[c->nkept++]);
    return SMC_OK;
}

int smc_init(Smc *c, const SmcParams *p, double h_design, char *msg)
{
    char bmsg[SMC_MSG];
    memset(c, 0, sizeof *c);
    c->p = *p;
    int rc = design_model(c, msg);
    if (rc) return rc;
    if (ibw_init(&c->ibw, &p->bw, p->u_max, bmsg, sizeof bmsg)) {
        snprintf(msg, SMC_MSG, "%s", bmsg);
        return SMC_EBUILD;
    }
    c->h_design = h_design;
    rc = use_step(c, h_design, msg);
    if (rc) return rc;
    smc_reset(c);
    return SMC_OK;
}

/* ``first + row[0]*x[0] + row[1]*x[1] + ...`` summed left to right with the exactly-zero
 * coefficients left out (the generated kernels of _smc.py: affine()); 0.0 without terms */
static double affine(const double *row, const double *x, int n, int has_first, double first)
{
    int any = has_first;
    double acc = has_first ? first : 0.0;
    for (int j = 0; j < n; j++) {
        double cj = row[j];
        if (cj == 0.0) continue;
        double t = cj * x[j];
        if (any) acc += t;
        else { acc = t; any = 1; }
    }
    return acc;
}

/* smc_step's choice of the step below and use_step's search above, side-effect free */
double smc_step_size(const Smc *c, double h)
{
    if (h == c->h) return c->h;
    if (!(isfinite(h) && h > 0.0)) return h;
    if (!(fabs(h - c->h) > STEP_RTOL * c->h)) return c->h;
    for (int i = 0; i < c->nkept; i++) {
        double k = c->kept[i].h;
        if (fabs(h - k) <= STEP_RTOL * k) return k;
    }
    return h;
}

int smc_step(Smc *c, double y_ref, double dy_ref, double y_s, double h,
             SmcLaw law, const void *law_ctx, char *msg)
{
    char b1[32];
    if (h != c->h) {
        if (!(isfinite(h) && h > 0.0)) {
            snprintf(msg, SMC_MSG, "step size h = %s s must be finite and > 0", smc_repr(h, b1));
            return SMC_EBUILD;
        }
        if (fabs(h - c->h) > STEP_RTOL * c->h) {
            int rc = use_step(c, h, msg);  /* another rate: kept per step size (smc.h) */
            if (rc) return rc;
        }
        h = c->h;  /* within STEP_RTOL of the current step: that step, bit for bit */
    }
    const int n = c->n, N = c->N, m = c->m, ds = c->p.delay_steps;
    /* Kalman measurement update */
    double y = c->p.sensor_gain * y_s;
    double innov = y;
    for (int i = 0; i < N; i++) {
        double ci = c->C[i];
        if (ci != 0.0) innov -= ci * c->xi[i];
    }
    double f[SMC_NOBS], z[SMC_NMAX];
    for (int i = 0; i < N; i++) f[i] = c->xi[i] + c->M[i] * innov;
    /* the phase variables the law acts on: the one-step prediction (F xf)[:n] or xf[:n] */
    for (int i = 0; i < n; i++) z[i] = ds ? affine(&c->F[i * N], f, N, 0, 0.0) : f[i];
    double s[9], ds_last = c->ds_last, V;
    memcpy(s, c->s, sizeof s);
    int rc = law(law_ctx, n, z, ds ? y_ref + dy_ref * h : y_ref, dy_ref, &V, s, &ds_last, msg);
    if (rc) return rc;
    V = V - f[n];  /* minus the disturbance estimate w^ */
    if (!(-SMC_S_BOUND <= V && V <= SMC_S_BOUND)) {  /* false for inf and nan too */
        snprintf(msg, SMC_MSG, "GFNTSMC divergence guard: V_c (scaled) = %s", smc_repr(V, b1));
        return SMC_DIVERGED;
    }
    /* stable inversion H* = V~ / B~ (Eq. 19) */
    double H, xf[SMC_MMAX];
    if (m) {
        H = affine(c->Cbar, c->xf, m, c->Dbar != 0.0, c->Dbar * V);
        for (int i = 0; i < m; i++) xf[i] = affine(&c->Phi[i * m], c->xf, m, c->Gam[i] != 0.0, c->Gam[i] * V);
    } else {
        H = c->Dbar != 0.0 ? c->Dbar * V : 0.0;
    }
    if (!(fabs(H) <= SMC_H_BOUND)) {
        snprintf(msg, SMC_MSG, "divergence guard: H* = %s um exceeds 1e+06 um", smc_repr(H, b1));
        return SMC_DIVERGED;
    }
    /* inverse Bouc-Wen feedforward (Eq. 4 written for the target H*) */
    double u, u_app, H_app;
    InverseBw ibw = c->ibw;
    if (c->p.feedforward) {
        double slope = 0.0, h_at = 0.0;
        if (ibw_command_apply(&ibw, H, &u, &u_app, &H_app, &slope, &h_at) != IBW_OK) {
            char b2[32];
            snprintf(msg, SMC_MSG, "Bouc-Wen inverse is ill-posed here: dH/du = %s <= 0 (h = %s)",
                     smc_repr(slope, b1), smc_repr(h_at, b2));
            return SMC_REFUSED; /* fmi2Discard, as the pythonfmu twin: the state is kept */
        }
    } else {
        double d = c->p.bw.d, umax = c->p.u_max;
        u = H / d;
        u_app = (-umax > u) ? -umax : u;         /* Python min(max(u, -u_max), u_max) */
        u_app = (umax < u_app) ? umax : u_app;
        H_app = d * u_app;
    }
    /* what the linear part really gets (exact with the clamp when B~ is a gain; the
     * filter's output is not invertible step by step, so then the clamp is ignored) */
    double V_app = m ? V : H_app * c->btil[0];
    double xi[SMC_NOBS];
    for (int i = 0; i < N; i++) {
        double g = c->G[i];
        if (ds && i < n && g == 0.0) xi[i] = z[i];  /* the prediction the law used (the same sum) */
        else xi[i] = affine(&c->F[i * N], f, N, g != 0.0, g * V_app);
    }
    if (!isfinite(u)) {
        snprintf(msg, SMC_MSG, "divergence guard: u = %s V", smc_repr(u, b1));
        return SMC_DIVERGED;
    }
    /* commit */
    memcpy(c->xi, xi, sizeof(double) * N);
    if (m) memcpy(c->xf, xf, sizeof(double) * m);
    memcpy(c->z, z, sizeof(double) * n);
    c->ibw = ibw;
    memcpy(c->s, s, sizeof s);
    c->ds_last = ds_last;
    c->u = u;
    return SMC_OK;
}
