/*
 * Real-time readiness probe of the native nanopos FMUs: a plain C FMI 2.0
 * host (POSIX dlopen) that runs the closed loop
 *     ScanReference -> controller -> PiezoAxis   (y_s fed back, Gauss-Seidel)
 * and, while it steps, (1) counts every heap allocation of the whole process: malloc,
 * calloc, realloc, free, posix_memalign, aligned_alloc and memalign are defined here,
 * so they interpose glibc's for the dlopened FMU libraries too, and the FMI memory
 * callbacks count theirs; (2) times each doStep of the controller and of the plant
 * (CLOCK_MONOTONIC, ns).
 *
 *   step_probe N WARMUP H REF_SO REF_GUID CTRL_SO CTRL_GUID PLANT_SO PLANT_GUID VRS
 *
 * VRS: value references, comma separated, of ref.y_ref, ref.dy_ref, ctrl.y_ref,
 * ctrl.dy_ref, ctrl.y_s, ctrl.u, plant.u, plant.y_s (read by name by the caller).
 * The first WARMUP steps are neither timed nor counted (caches, first-touch pages).
 * Output, one line each:
 *   setup_allocs A            (calls through the counters during instantiate..init: > 0)
 *   step_allocs A F C         (malloc-family calls, frees, callback calls while stepping)
 *   ctrl_doStep_ns p50 p99 p99.99 max mean
 *   plant_doStep_ns p50 p99 p99.99 max mean
 * Exit status: 0, 2 on a bad command line, 3 when a call fails.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

/* ---- allocation counters: this executable's malloc family interposes glibc's ---- */
extern void *__libc_malloc(size_t);
extern void *__libc_calloc(size_t, size_t);
extern void *__libc_realloc(void *, size_t);
extern void __libc_free(void *);
extern void *__libc_memalign(size_t, size_t);

static volatile int counting = 0;
static long n_malloc = 0, n_free = 0, n_cb = 0;

void *malloc(size_t n) { if (counting) n_malloc++; return __libc_malloc(n); }
void *calloc(size_t n, size_t s) { if (counting) n_malloc++; return __libc_calloc(n, s); }
void *realloc(void *p, size_t n) { if (counting) n_malloc++; return __libc_realloc(p, n); }
void free(void *p) { if (counting && p) n_free++; __libc_free(p); }
void *memalign(size_t a, size_t n) { if (counting) n_malloc++; return __libc_memalign(a, n); }
void *aligned_alloc(size_t a, size_t n) { if (counting) n_malloc++; return __libc_memalign(a, n); }
int posix_memalign(void **p, size_t a, size_t n)
{
    if (counting) n_malloc++;
    *p = __libc_memalign(a, n);
    return *p ? 0 : 12;
}

typedef void *Comp;
typedef unsigned int VR;

typedef struct {
    void (*logger)(void *, const char *, int, const char *, const char *, ...);
    void *(*allocate)(size_t, size_t);
    void (*free_)(void *);
    void (*step_finished)(void *, int);
    void *env;
} Callbacks;

static void logger(void *env, const char *inst, int status, const char *cat, const char *fmt, ...)
{
    (void)env; (void)cat;
    if (status >= 2) {
        va_list ap;
        va_start(ap, fmt);
        fprintf(stderr, "[%s %d] ", inst, status);
        vfprintf(stderr, fmt, ap);
        fputc('\n', stderr);
        va_end(ap);
    }
}

static void *cb_alloc(size_t n, size_t s) { n_cb++; return calloc(n, s); }
static void cb_free(void *p) { if (p) n_cb++; free(p); }
static const Callbacks CB = {logger, cb_alloc, cb_free, NULL, NULL};

typedef struct {
    const char *name;
    void *dl;
    Comp (*instantiate)(const char *, int, const char *, const char *, const Callbacks *, int, int);
    void (*free_instance)(Comp);
    int (*setup)(Comp, int, double, double, int, double);
    int (*enter)(Comp);
    int (*exit_)(Comp);
    int (*terminate)(Comp);
    int (*get_real)(Comp, const VR *, size_t, double *);
    int (*set_real)(Comp, const VR *, size_t, const double *);
    int (*do_step)(Comp, double, double, int);
    Comp c;
} Fmu;

static void die(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    fprintf(stderr, "step_probe: ");
    vfprintf(stderr, fmt, ap);
    fputc('\n', stderr);
    va_end(ap);
    exit(3);
}

static void *sym(Fmu *f, const char *name)
{
    void *p = dlsym(f->dl, name);
    if (p == NULL) die("%s: no symbol %s", f->name, name);
    return p;
}

static void load(Fmu *f, const char *name, const char *so, const char *guid)
{
    f->name = name;
    f->dl = dlopen(so, RTLD_NOW | RTLD_LOCAL);
    if (f->dl == NULL) die("dlopen %s: %s", so, dlerror());
    *(void **)&f->instantiate = sym(f, "fmi2Instantiate");
    *(void **)&f->free_instance = sym(f, "fmi2FreeInstance");
    *(void **)&f->setup = sym(f, "fmi2SetupExperiment");
    *(void **)&f->enter = sym(f, "fmi2EnterInitializationMode");
    *(void **)&f->exit_ = sym(f, "fmi2ExitInitializationMode");
    *(void **)&f->terminate = sym(f, "fmi2Terminate");
    *(void **)&f->get_real = sym(f, "fmi2GetReal");
    *(void **)&f->set_real = sym(f, "fmi2SetReal");
    *(void **)&f->do_step = sym(f, "fmi2DoStep");
    f->c = f->instantiate(name, 1, guid, "", &CB, 0, 0);
    if (f->c == NULL) die("%s: fmi2Instantiate failed", name);
    if (f->setup(f->c, 0, 0.0, 0.0, 0, 0.0) > 1 || f->enter(f->c) > 1 || f->exit_(f->c) > 1)
        die("%s: initialisation failed", name);
}

static long now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (long)ts.tv_sec * 1000000000L + ts.tv_nsec;
}

static int cmp_long(const void *a, const void *b)
{
    long x = *(const long *)a, y = *(const long *)b;
    return (x > y) - (x < y);
}

static void report(const char *what, long *ns, long n)
{
    double mean = 0.0;
    long i;
    for (i = 0; i < n; i++) mean += (double)ns[i];
    qsort(ns, (size_t)n, sizeof *ns, cmp_long);
    printf("%s %ld %ld %ld %ld %.1f\n", what, ns[(n - 1) / 2], ns[(long)(0.99 * (double)(n - 1))],
           ns[(long)(0.9999 * (double)(n - 1))], ns[n - 1], mean / (double)n);
}

int main(int argc, char **argv)
{
    Fmu ref, ctrl, plant;
    long n, warm, k, i, *t_ctrl, *t_plant;
    double h, v_ref[2], v_ctrl_in[3], u = 0.0, y_s = 0.0;
    VR vr[8];
    char *p;
    if (argc != 11) {
        fprintf(stderr, "usage: step_probe N WARMUP H REF_SO REF_GUID CTRL_SO CTRL_GUID PLANT_SO PLANT_GUID VRS\n");
        return 2;
    }
    n = strtol(argv[1], NULL, 10);
    warm = strtol(argv[2], NULL, 10);
    h = strtod(argv[3], NULL);
    if (n < 1 || warm < 0 || !(h > 0.0)) return 2;
    p = argv[10];
    for (i = 0; i < 8; i++) {
        vr[i] = (VR)strtoul(p, &p, 10);
        if (*p == ',') p++;
    }
    t_ctrl = (long *)malloc((size_t)n * sizeof(long));
    t_plant = (long *)malloc((size_t)n * sizeof(long));
    if (t_ctrl == NULL || t_plant == NULL) die("out of memory");
    counting = 1;
    load(&ref, "ref", argv[4], argv[5]);
    load(&ctrl, "ctrl", argv[6], argv[7]);
    load(&plant, "plant", argv[8], argv[9]);
    counting = 0;
    printf("setup_allocs %ld\n", n_malloc);
    fflush(stdout);
    n_malloc = n_free = n_cb = 0;
    if (ref.get_real(ref.c, vr, 2, v_ref) > 1) die("ref getReal");
    for (k = 0; k < warm + n; k++) {
        const double t = (double)k * h;
        long t0, t1, t2;
        if (k == warm) counting = 1;
        v_ctrl_in[0] = v_ref[0];
        v_ctrl_in[1] = v_ref[1];
        v_ctrl_in[2] = y_s;
        if (ctrl.set_real(ctrl.c, &vr[2], 3, v_ctrl_in) > 1) die("ctrl setReal at step %ld", k);
        t0 = now_ns();
        if (ctrl.do_step(ctrl.c, t, h, 1) > 1) die("ctrl doStep at step %ld", k);
        t1 = now_ns();
        if (ctrl.get_real(ctrl.c, &vr[5], 1, &u) > 1) die("ctrl getReal at step %ld", k);
        if (plant.set_real(plant.c, &vr[6], 1, &u) > 1) die("plant setReal at step %ld", k);
        t2 = now_ns();
        if (plant.do_step(plant.c, t, h, 1) > 1) die("plant doStep at step %ld", k);
        if (k >= warm) {
            t_ctrl[k - warm] = t1 - t0;
            t_plant[k - warm] = now_ns() - t2;
        }
        if (plant.get_real(plant.c, &vr[7], 1, &y_s) > 1) die("plant getReal at step %ld", k);
        if (ref.do_step(ref.c, t, h, 1) > 1) die("ref doStep at step %ld", k);
        if (ref.get_real(ref.c, vr, 2, v_ref) > 1) die("ref getReal at step %ld", k);
    }
    counting = 0;
    printf("step_allocs %ld %ld %ld\n", n_malloc, n_free, n_cb);
    report("ctrl_doStep_ns", t_ctrl, n);
    report("plant_doStep_ns", t_plant, n);
    ref.terminate(ref.c); ref.free_instance(ref.c);
    ctrl.terminate(ctrl.c); ctrl.free_instance(ctrl.c);
    plant.terminate(plant.c); plant.free_instance(plant.c);
    free(t_ctrl);
    free(t_plant);
    return 0;
}
