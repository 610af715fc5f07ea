/* The master's step loop in C, for loops whose FMUs are all native (no Python
 * inside an FMI call): the same plan and the same order of FMI calls as
 * nanopos.cosim.master._run_loop, without a Python bytecode per call.
 *
 * At each step k (t = t_start + k*h): record row k from the current outputs,
 * snapshot the outputs, then for each FMU in stepping order: set its inputs
 * (from the current outputs of a source that stepped earlier in this step when
 * the connection is "fresh" -- Gauss-Seidel -- else from the snapshot), doStep,
 * read its outputs (Real, then Integer and Boolean when recorded).  After the
 * last step, record row N.  The first status worse than fmi2Warning stops the
 * loop and is reported with the step, the FMU and the call.
 *
 * FMI 3.0 FMUs (build/fmus/fmi3, fmi_version = 3) are driven through the same steps
 * with the FMI 3.0 calls (fmi3SetFloat64, fmi3DoStep, fmi3GetFloat64, fmi3GetInt32,
 * fmi3GetBoolean: nValues = the number of value references, fmi3DoStep's flags
 * into locals, the FMI 3.0 Booleans converted to the int row buffer).
 * Also here: the memory callbacks the native case runner (nanopos.cosim.native_run)
 * hands to the FMUs, plain calloc/free that count their calls, so that a host can
 * check that no allocation happens while the loop steps (the counters are process
 * wide and not atomic: one case at a time per process, as in every executor).
 *
 * Built by fmus/native/build_native.py next to the native FMUs
 * (build/fmus/native/libnanopos_loop.so); gcc -std=c99, no dependencies.
 */
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#if defined(_WIN32)
#define LOOP_EXPORT __declspec(dllexport)
#else
#define LOOP_EXPORT __attribute__((visibility("default")))
#endif

typedef int (*DoStepFn)(void *c, double t, double h, int no_set_state_prior);
typedef int (*GetRealFn)(void *c, const unsigned int *vr, size_t n, double *value);
typedef int (*SetRealFn)(void *c, const unsigned int *vr, size_t n, const double *value);
typedef int (*GetIntFn)(void *c, const unsigned int *vr, size_t n, int *value);
/* FMI 3.0 */
typedef int (*DoStep3Fn)(void *c, double t, double h, bool no_set_state_prior, bool *event_handling_needed,
                         bool *terminate_simulation, bool *early_return, double *last_successful_time);
typedef int (*GetReal3Fn)(void *c, const uint32_t *vr, size_t n, double *value, size_t n_values);
typedef int (*SetReal3Fn)(void *c, const uint32_t *vr, size_t n, const double *value, size_t n_values);
typedef int (*GetInt3Fn)(void *c, const uint32_t *vr, size_t n, int32_t *value, size_t n_values);
typedef int (*GetBool3Fn)(void *c, const uint32_t *vr, size_t n, bool *value, size_t n_values);

/* one FMU of the loop; every array is owned by the caller */
typedef struct LoopComp {
    void *c;
    DoStepFn do_step;
    GetRealFn get_real;
    SetRealFn set_real;
    GetIntFn get_integer;
    GetIntFn get_boolean;
    size_t n_out;               /* Real outputs read each step */
    const unsigned int *out_vr;
    double *cur;                /* their current values (read at t_start by the caller) */
    double *snap;               /* their values at the start of the step */
    size_t n_int;
    const unsigned int *int_vr;
    int *int_val;
    size_t n_bool;
    const unsigned int *bool_vr;
    int *bool_val;
    size_t n_in;                /* Real inputs set each step */
    const unsigned int *in_vr;
    double *in_val;
    const int *in_src;          /* per input: index of the source in the comps array */
    const int *in_idx;          /* its index among the source's outputs */
    const int *in_fresh;        /* 1: the source's current output, 0: the snapshot */
    int fmi_version;            /* 3: the function pointers are FMI 3.0 ones; else FMI 2.0 */
} LoopComp;

/* the five calls, by the FMI version of the FMU (the pointers are cast back to the
 * type of the function they were taken from) */
static int call_set_real(const LoopComp *cp)
{
    if (cp->fmi_version == 3)
        return ((SetReal3Fn)(void (*)(void))cp->set_real)(cp->c, cp->in_vr, cp->n_in, cp->in_val, cp->n_in);
    return cp->set_real(cp->c, cp->in_vr, cp->n_in, cp->in_val);
}

static int call_do_step(const LoopComp *cp, double t, double h)
{
    if (cp->fmi_version == 3) {
        bool event = false, terminate = false, early = false;
        double last = t;
        return ((DoStep3Fn)(void (*)(void))cp->do_step)(cp->c, t, h, true, &event, &terminate, &early, &last);
    }
    return cp->do_step(cp->c, t, h, 1);
}

static int call_get_real(const LoopComp *cp)
{
    if (cp->fmi_version == 3)
        return ((GetReal3Fn)(void (*)(void))cp->get_real)(cp->c, cp->out_vr, cp->n_out, cp->cur, cp->n_out);
    return cp->get_real(cp->c, cp->out_vr, cp->n_out, cp->cur);
}

static int call_get_integer(const LoopComp *cp)
{
    if (cp->fmi_version == 3) /* int32_t is int on every platform the FMUs are built for */
        return ((GetInt3Fn)(void (*)(void))cp->get_integer)(cp->c, cp->int_vr, cp->n_int,
                                                            (int32_t *)(void *)cp->int_val, cp->n_int);
    return cp->get_integer(cp->c, cp->int_vr, cp->n_int, cp->int_val);
}

static int call_get_boolean(const LoopComp *cp)
{
    if (cp->fmi_version == 3) { /* FMI 3.0 Booleans are C bools: read in chunks, store as int */
        bool buf[64];
        size_t j0, j;
        for (j0 = 0; j0 < cp->n_bool; j0 += 64) {
            size_t n = cp->n_bool - j0 < 64 ? cp->n_bool - j0 : 64;
            int st = ((GetBool3Fn)(void (*)(void))cp->get_boolean)(cp->c, cp->bool_vr + j0, n, buf, n);
            if (st > 1) return st;
            for (j = 0; j < n; j++) cp->bool_val[j0 + j] = buf[j] ? 1 : 0;
        }
        return 0;
    }
    return cp->get_boolean(cp->c, cp->bool_vr, cp->n_bool, cp->bool_val);
}

enum { CALL_SET_REAL = 0, CALL_DO_STEP = 1, CALL_GET_REAL = 2, CALL_GET_INTEGER = 3, CALL_GET_BOOLEAN = 4 };

/* rec_kind: 0 Real (rec_idx into cur), 1 Integer, 2 Boolean */
static void record(const LoopComp *comps, const int *rec_comp, const int *rec_kind, const int *rec_idx,
                   int n_rec, double *row)
{
    int j;
    for (j = 0; j < n_rec; j++) {
        const LoopComp *cp = &comps[rec_comp[j]];
        row[j] = rec_kind[j] == 0 ? cp->cur[rec_idx[j]]
               : rec_kind[j] == 1 ? (double)cp->int_val[rec_idx[j]] : (double)cp->bool_val[rec_idx[j]];
    }
}

/* Steps k_begin .. k_end - 1 of a run, comps in stepping order; rows: the
 * whole run's (n_steps + 1) * n_rec doubles, row k written at step k, row
 * k_end too when last != 0.  Returns 0, or the failing status with
 * *fail_step, *fail_comp, *fail_call set. */
LOOP_EXPORT int nanopos_run_loop(LoopComp *comps, int n_comps, const int *rec_comp, const int *rec_kind,
                                 const int *rec_idx, int n_rec, double t_start, double h, long k_begin,
                                 long k_end, int last, double *rows, long *fail_step, int *fail_comp,
                                 int *fail_call)
{
    long k;
    int i, st;
    size_t j;
    for (k = k_begin; k < k_end; k++) {
        const double t = t_start + k * h;
        record(comps, rec_comp, rec_kind, rec_idx, n_rec, rows + (size_t)k * (size_t)n_rec);
        for (i = 0; i < n_comps; i++)
            if (comps[i].n_out) memcpy(comps[i].snap, comps[i].cur, comps[i].n_out * sizeof(double));
        for (i = 0; i < n_comps; i++) {
            LoopComp *cp = &comps[i];
            *fail_step = k;
            *fail_comp = i;
            if (cp->n_in) {
                for (j = 0; j < cp->n_in; j++) {
                    const LoopComp *src = &comps[cp->in_src[j]];
                    cp->in_val[j] = (cp->in_fresh[j] ? src->cur : src->snap)[cp->in_idx[j]];
                }
                st = call_set_real(cp);
                if (st > 1) { *fail_call = CALL_SET_REAL; return st; }
            }
            st = call_do_step(cp, t, h);
            if (st > 1) { *fail_call = CALL_DO_STEP; return st; }
            if (cp->n_out) {
                st = call_get_real(cp);
                if (st > 1) { *fail_call = CALL_GET_REAL; return st; }
            }
            if (cp->n_int) {
                st = call_get_integer(cp);
                if (st > 1) { *fail_call = CALL_GET_INTEGER; return st; }
            }
            if (cp->n_bool) {
                st = call_get_boolean(cp);
                if (st > 1) { *fail_call = CALL_GET_BOOLEAN; return st; }
            }
        }
    }
    if (last) record(comps, rec_comp, rec_kind, rec_idx, n_rec, rows + (size_t)k_end * (size_t)n_rec);
    return 0;
}

/* ---- counting memory callbacks (fmi2CallbackAllocateMemory / fmi2CallbackFreeMemory) ---- */
static unsigned long n_allocs = 0, n_frees = 0;

LOOP_EXPORT void *nanopos_loop_calloc(size_t n, size_t size)
{
    n_allocs++;
    return calloc(n, size);
}

LOOP_EXPORT void nanopos_loop_free(void *p)
{
    if (p != NULL) n_frees++;
    free(p);
}

/* the calls to nanopos_loop_calloc / nanopos_loop_free (non-NULL) so far in this process */
LOOP_EXPORT void nanopos_loop_alloc_counts(unsigned long *allocs, unsigned long *frees)
{
    *allocs = n_allocs;
    *frees = n_frees;
}
