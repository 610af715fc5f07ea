/*
 * A plain C FMI 2.0 host for the native nanopos FMUs (POSIX dlopen, nothing else):
 * first a round of calls the FMI 2.0 state machine forbids and of bad arguments,
 * each of which must answer an error status (never crash), then the closed loop
 *     ScanReference -> controller -> PiezoAxis   (y_s fed back)
 * in Gauss-Seidel order at a fixed step: at t_k the controller reads y_ref(t_k),
 * dy_ref(t_k), y_s(t_k) and steps, the plant takes the new u and steps, the
 * reference steps.  Halfway it takes the FMU states of all three, runs 10 steps,
 * restores and serialises/deserialises them and checks the repeated steps are
 * bit-identical.  One line per step: t y_ref u y (%.17g).
 *
 *   native_loop N H REF_SO REF_GUID CTRL_SO CTRL_GUID PLANT_SO PLANT_GUID VRS
 *
 * VRS: the value references, comma separated, of ref.y_ref, ref.dy_ref,
 * ctrl.y_ref, ctrl.dy_ref, ctrl.y_s, ctrl.u, plant.u, plant.y_s, plant.y (the
 * test reads them by name from the modelDescriptions).
 * NATIVE_LOOP_RTLD_GLOBAL=1 loads the libraries with RTLD_GLOBAL.  On Windows
 * (_WIN32) LoadLibrary stands for dlopen.
 * Exit status: 0 on success, 2 on a bad command line, 3 when a call answered
 * something else than expected (the message says which).
 */
#include <stddef.h>

#define HOST_NAME "native_loop"
#define HOST_FMU_FIELDS                                                                              \
    Comp (*instantiate)(const char *, int, const char *, const char *, const Callbacks *, int, int); \
    int (*setup)(Comp, int, double, double, int, double);                                          \
    int (*enter)(Comp);                                                                             \
    int (*get_real)(Comp, const VR *, size_t, double *);                                           \
    int (*set_real)(Comp, const VR *, size_t, const double *);                                     \
    int (*do_step)(Comp, double, double, int);                                                     \
    int (*serialize)(Comp, State, char *, size_t);                                                 \
    int (*deserialize)(Comp, const char *, size_t, State *);

typedef struct {
    void (*logger)(void *, const char *, int, const char *, const char *, ...);
    void *(*allocate)(size_t, size_t);
    void (*free_)(void *);
    void (*step_finished)(void *, int);
    void *env;
} Callbacks;

#include "host.h"

static long n_alloc = 0; /* blocks outstanding through the callbacks (host side) */

static void logger(void *env, const char *inst, int status, const char *cat, const char *fmt, ...)
{
    (void)env; (void)cat;
    if (status >= WARNING) {
        va_list ap;
        va_start(ap, fmt);
        fprintf(stderr, "[%s %d] ", inst, status);
        vfprintf(stderr, fmt, ap);
        fputc('\n', stderr);
        va_end(ap);
    }
}

static void *alloc(size_t n, size_t size) { void *p = calloc(n, size); if (p) n_alloc++; return p; }
static void release(void *p) { if (p) n_alloc--; free(p); }

static const Callbacks CB = {logger, alloc, release, NULL, NULL};

static void load(Fmu *f, const char *name, const char *so)
{
    /* NATIVE_LOOP_RTLD_GLOBAL=1: every FMU's symbols in the global scope (as some tools
     * load them): libraries that export their internals would bind each other's */
    const char *global = getenv("NATIVE_LOOP_RTLD_GLOBAL");
    load_common(f, name, so, global && strcmp(global, "1") == 0 ? RTLD_GLOBAL : RTLD_LOCAL, "fmi2", "FMUstate");
    *(void **)&f->instantiate = sym(f, "fmi2Instantiate");
    *(void **)&f->setup = sym(f, "fmi2SetupExperiment");
    *(void **)&f->enter = sym(f, "fmi2EnterInitializationMode");
    *(void **)&f->get_real = sym(f, "fmi2GetReal");
    *(void **)&f->set_real = sym(f, "fmi2SetReal");
    *(void **)&f->do_step = sym(f, "fmi2DoStep");
    *(void **)&f->serialize = sym(f, "fmi2SerializeFMUstate");
    *(void **)&f->deserialize = sym(f, "fmi2DeSerializeFMUstate");
}

static int host_get_real(Fmu *f, Comp c, const VR *vr, size_t n, double *value) { return f->get_real(c, vr, n, value); }
static int host_set_real(Fmu *f, Comp c, const VR *vr, size_t n, const double *value)
{
    return f->set_real(c, vr, n, value);
}
static int host_step(Fmu *f, Comp c, double t, double h) { return f->do_step(c, t, h, 1); }
static int host_serialize(Fmu *f, State s, unsigned char *buf, size_t n) { return f->serialize(f->c, s, (char *)buf, n); }
static int host_deserialize(Fmu *f, const unsigned char *buf, size_t n, State *s)
{
    return f->deserialize(f->c, (const char *)buf, n, s);
}

/* calls that must be refused, on a throwaway instance; then the real one */
static void misuse(Fmu *f, const char *guid, VR out_vr, VR in_vr)
{
    double x = 0.0, nan_ = NAN;
    State s = NULL, foreign = NULL;
    char junk[64];
    Comp c;
    memset(junk, 0x5a, sizeof junk);
    if (f->instantiate("bad", 1, "{not-the-guid}", "", &CB, 0, 0) != NULL) die("%s: bad GUID accepted", f->name);
    if (f->instantiate("me", 0, guid, "", &CB, 0, 0) != NULL) die("%s: Model Exchange accepted", f->name);
    if (f->instantiate("nocb", 1, guid, "", NULL, 0, 0) != NULL) die("%s: NULL callbacks accepted", f->name);
    c = f->instantiate("misuse", 1, guid, NULL, &CB, 0, 0);
    if (c == NULL) die("%s: instantiate failed", f->name);
    EXPECT(f->get_real(c, &out_vr, 1, &x), ERROR);
    EXPECT(f->do_step(c, 0.0, 5e-5, 1), DISCARD); /* every refused step: Discard */
    EXPECT(f->terminate(c), ERROR);
    EXPECT(f->exit_(c), ERROR);
    EXPECT(f->set_state(c, NULL), ERROR);
    EXPECT(f->deserialize(c, junk, sizeof junk, &foreign), ERROR);
    EXPECT(f->deserialize(c, junk, 3, &foreign), ERROR);
    EXPECT(f->setup(c, 0, 0.0, 0.0, 0, 0.0), OK);
    EXPECT(f->enter(c), OK);
    EXPECT(f->setup(c, 0, 0.0, 0.0, 0, 0.0), ERROR);
    EXPECT(f->exit_(c), OK);
    EXPECT(f->enter(c), ERROR);
    EXPECT(f->get_state(c, &s), OK);
    /* a bad t or h: Discard, then stepFailed (FMI 2.0) until the state is restored */
    EXPECT(f->do_step(c, nan_, 5e-5, 1), DISCARD);
    EXPECT(f->do_step(c, 0.0, 5e-5, 1), DISCARD);
    EXPECT(f->set_state(c, s), OK);
    EXPECT(f->do_step(c, 1.0, 5e-5, 1), DISCARD);
    EXPECT(f->set_state(c, s), OK);
    EXPECT(f->do_step(c, 0.0, -5e-5, 1), DISCARD);
    EXPECT(f->set_state(c, s), OK);
    if (in_vr != (VR)-1) {
        EXPECT(f->set_real(c, &in_vr, 1, &nan_), OK);
        EXPECT(f->do_step(c, 0.0, 5e-5, 1), DISCARD);
        EXPECT(f->do_step(c, 0.0, 5e-5, 1), DISCARD);
        EXPECT(f->set_real(c, &in_vr, 1, &nan_), ERROR); /* no input in stepFailed */
        EXPECT(f->set_state(c, s), OK);
    }
    EXPECT(f->do_step(c, 0.0, 5e-5, 1), OK);
    EXPECT(f->terminate(c), OK);
    EXPECT(f->do_step(c, 5e-5, 5e-5, 1), DISCARD);
    EXPECT(f->reset(c), OK);
    EXPECT(f->free_state(c, &s), OK);
    f->free_instance(c);
}

static void start(Fmu *f, const char *guid)
{
    f->c = f->instantiate(f->name, 1, guid, "", &CB, 0, 0);
    if (f->c == NULL) die("%s: instantiate failed", f->name);
    EXPECT(f->setup(f->c, 0, 0.0, 0.0, 0, 0.0), OK);
    EXPECT(f->enter(f->c), OK);
    EXPECT(f->exit_(f->c), OK);
}

int main(int argc, char **argv)
{
    Fmu ref, ctrl, plant;
    Loop L;
    if (argc != 10) {
        fprintf(stderr, "usage: native_loop N H REF_SO REF_GUID CTRL_SO CTRL_GUID PLANT_SO PLANT_GUID VRS\n");
        return 2;
    }
    L.h = strtod(argv[2], NULL);
    parse_vrs(&L, argv[9]);
    load(&ref, "ScanReference", argv[3]);
    load(&ctrl, "controller", argv[5]);
    load(&plant, "PiezoAxis", argv[7]);
    misuse(&ref, argv[4], L.v[0], (VR)-1);
    misuse(&ctrl, argv[6], L.v[5], L.v[4]);
    misuse(&plant, argv[8], L.v[8], L.v[6]);
    start(&ref, argv[4]);
    start(&ctrl, argv[6]);
    start(&plant, argv[8]);
    L.ref = &ref; L.ctrl = &ctrl; L.plant = &plant;
    run_loop(&L, strtol(argv[1], NULL, 10));
    if (n_alloc != 0) die("%ld blocks allocated through the callbacks were not freed", n_alloc);
    dlclose(ref.dl);
    dlclose(ctrl.dl);
    dlclose(plant.dl);
    return 0;
}
