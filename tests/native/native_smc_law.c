/* Test shim: the sliding laws of the native controllers called directly (ctypes), so
 * tests/native/test_native_smc.py can compare them with the Python reference arithmetic
 * (_law_ref) at chosen phase states, the c_0 = 0 branches and the guards included.
 * Compiled with the sources a native FMU ships, in place of its model.c, which it
 * includes (the laws are static there): -DLAW=gf_law -DMODEL_STRUCT=GfntsmcController or
 * -DLAW=lh_law -DMODEL_STRUCT=LhosmcController. */
#include <string.h>

#include "model.c"
#if defined(__GNUC__)
#pragma GCC visibility pop /* model.c hides what follows it (fmu_visibility.h): the shim is this library's interface */
#endif
#include "vartable.h"

void *shim_new(void)
{
    /* one instance per test process (GfntsmcController: 167 KiB, its repetitive-control tables) */
    static union { double d; char bytes[1 << 18]; } store;
    if (MODEL_INTERFACE.size > sizeof store.bytes) return NULL;
    MODEL_INTERFACE.set_defaults(store.bytes);
    return store.bytes;
}

int shim_set(void *m, const char *name, double v)
{
    for (size_t i = 0; i < MODEL_N_VARS; i++)
        if (strcmp(MODEL_VARS[i].name, name) == 0) {
            if (MODEL_VARS[i].type == VT_REAL) *(double *)((char *)m + MODEL_VARS[i].offset) = v;
            else *(int *)((char *)m + MODEL_VARS[i].offset) = (int)v;
            return 0;
        }
    return -1;
}

static void sink(void *ctx, int level, const char *message) { (void)ctx; (void)level; (void)message; }

int shim_init(void *m)
{
    ModelLog log = {sink, NULL};
    return MODEL_INTERFACE.initialize(m, 0.0, &log);
}

int shim_n(void *m) { return ((Smc *)((char *)m + offsetof(MODEL_STRUCT, smc)))->n; }

int shim_law(void *m, const double *z, double yd, double dyd, double *V, double *s, double *ds_last,
             char *msg)
{
    return LAW(m, shim_n(m), z, yd, dyd, V, s, ds_last, msg);
}

/* the design model's scaled coefficients a~_0..a~_{n-1} */
void shim_a(void *m, double *out)
{
    const Smc *c = (const Smc *)((char *)m + offsetof(MODEL_STRUCT, smc));
    for (int k = 0; k < c->n; k++) out[k] = c->a[k];
}

/* the observer and inverse filter as built (for step size h when h > 0): N, m and, in
 * this order, F (N x N), G, C, M (N each), Phi (m x m), Gam, Cbar (m each), Dbar, btil~ (m+1) */
int shim_observer(void *m, double h, int *N, int *mf, double *out)
{
    Smc *c = (Smc *)((char *)m + offsetof(MODEL_STRUCT, smc));
    char msg[SMC_MSG];
    if (h > 0.0 && smc_build(c, h, msg) != SMC_OK) return -1;
    int n = c->N, k = 0;
    *N = n;
    *mf = c->m;
    for (int i = 0; i < n * n; i++) out[k++] = c->F[i];
    for (int i = 0; i < n; i++) out[k++] = c->G[i];
    for (int i = 0; i < n; i++) out[k++] = c->C[i];
    for (int i = 0; i < n; i++) out[k++] = c->M[i];
    for (int i = 0; i < c->m * c->m; i++) out[k++] = c->Phi[i];
    for (int i = 0; i < c->m; i++) out[k++] = c->Gam[i];
    for (int i = 0; i < c->m; i++) out[k++] = c->Cbar[i];
    out[k++] = c->Dbar;
    for (int i = 0; i <= c->m; i++) out[k++] = c->btil[i];
    return k;
}
