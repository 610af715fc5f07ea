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
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#if defined(_WIN32)
/* the same host for the win64 DLLs (cross-compiled, run under wine in the tests) */
#define WIN32_LEAN_AND_MEAN
#define NOGDI /* wingdi.h defines ERROR */
#include <windows.h>
#define RTLD_NOW 0
#define RTLD_LOCAL 0
#define RTLD_GLOBAL 0
static void *dlopen(const char *path, int flags) { (void)flags; return (void *)LoadLibraryA(path); }
static void *dlsym(void *dl, const char *name)
{
    FARPROC p = GetProcAddress((HMODULE)dl, name);
    void *q;
    memcpy(&q, &p, sizeof q);
    return q;
}
static int dlclose(void *dl) { return FreeLibrary((HMODULE)dl) ? 0 : 1; }
static const char *dlerror(void) { return "LoadLibraryA failed"; }
#else
#include <dlfcn.h>
#endif

typedef void *Comp;
typedef void *State;
typedef unsigned int VR;
enum { OK = 0, WARNING = 1, DISCARD = 2, ERROR = 3 };

typedef struct {
    void (*logger)(void *, const char *, int, const char *, const char *, ...);
    void *(*allocate)(size_t, size_t);
    void (*free_)(void *);
    void (*step_finished)(void *, int);
    void *env;
} Callbacks;

typedef struct {
    const char *name;
    void *dl;
    Comp (*instantiate)(const char *, int, const char *, const char *, const Callbacks *, int, int);
    void (*free_instance)(Comp);
    int (*setup)(Comp, int, double, double, int, double);
    int (*enter)(Comp);
    int (*exit_)(Comp);
    int (*terminate)(Comp);
    int (*reset)(Comp);
    int (*get_real)(Comp, const VR *, size_t, double *);
    int (*set_real)(Comp, const VR *, size_t, const double *);
    int (*do_step)(Comp, double, double, int);
    int (*get_state)(Comp, State *);
    int (*set_state)(Comp, State);
    int (*free_state)(Comp, State *);
    int (*state_size)(Comp, State, size_t *);
    int (*serialize)(Comp, State, char *, size_t);
    int (*deserialize)(Comp, const char *, size_t, State *);
    Comp c;
} Fmu;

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

static void die(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    fprintf(stderr, "native_loop: ");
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

static void load(Fmu *f, const char *name, const char *so)
{
    f->name = name;
    /* NATIVE_LOOP_RTLD_GLOBAL=1: every FMU's symbols in the global scope (as some tools
     * load them): libraries that export their internals would bind each other's */
    const char *global = getenv("NATIVE_LOOP_RTLD_GLOBAL");
    f->dl = dlopen(so, RTLD_NOW | (global && strcmp(global, "1") == 0 ? RTLD_GLOBAL : RTLD_LOCAL));
    if (f->dl == NULL) die("dlopen %s: %s", so, dlerror());
    *(void **)&f->instantiate = sym(f, "fmi2Instantiate");
    *(void **)&f->free_instance = sym(f, "fmi2FreeInstance");
    *(void **)&f->setup = sym(f, "fmi2SetupExperiment");
    *(void **)&f->enter = sym(f, "fmi2EnterInitializationMode");
    *(void **)&f->exit_ = sym(f, "fmi2ExitInitializationMode");
    *(void **)&f->terminate = sym(f, "fmi2Terminate");
    *(void **)&f->reset = sym(f, "fmi2Reset");
    *(void **)&f->get_real = sym(f, "fmi2GetReal");
    *(void **)&f->set_real = sym(f, "fmi2SetReal");
    *(void **)&f->do_step = sym(f, "fmi2DoStep");
    *(void **)&f->get_state = sym(f, "fmi2GetFMUstate");
    *(void **)&f->set_state = sym(f, "fmi2SetFMUstate");
    *(void **)&f->free_state = sym(f, "fmi2FreeFMUstate");
    *(void **)&f->state_size = sym(f, "fmi2SerializedFMUstateSize");
    *(void **)&f->serialize = sym(f, "fmi2SerializeFMUstate");
    *(void **)&f->deserialize = sym(f, "fmi2DeSerializeFMUstate");
}

#define EXPECT(call, want)                                                              \
    do {                                                                                \
        int st_ = (call);                                                               \
        if (st_ != (want)) die("%s: %s answered %d, expected %d", f->name, #call, st_, want); \
    } while (0)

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

typedef struct { Fmu *ref, *ctrl, *plant; VR v[9]; double h; } Loop;

/* one Gauss-Seidel step from t; writes t y_ref u y when out is non-NULL */
static void loop_step(const Loop *L, double t, double row[4])
{
    const VR *v = L->v;
    double r[2], ys, u, y;
    Fmu *f;
    f = L->ref; EXPECT(f->get_real(f->c, v, 2, r), OK);
    f = L->plant; EXPECT(f->get_real(f->c, &v[7], 1, &ys), OK);
    f = L->ctrl;
    EXPECT(f->set_real(f->c, &v[2], 2, r), OK);
    EXPECT(f->set_real(f->c, &v[4], 1, &ys), OK);
    EXPECT(f->do_step(f->c, t, L->h, 1), OK);
    EXPECT(f->get_real(f->c, &v[5], 1, &u), OK);
    f = L->plant;
    EXPECT(f->set_real(f->c, &v[6], 1, &u), OK);
    EXPECT(f->do_step(f->c, t, L->h, 1), OK);
    EXPECT(f->get_real(f->c, &v[8], 1, &y), OK);
    f = L->ref; EXPECT(f->do_step(f->c, t, L->h, 1), OK);
    row[0] = t; row[1] = r[0]; row[2] = u; row[3] = y;
}

/* serialise a state and read it back into a new one (checks the round trip) */
static State through_bytes(Fmu *f, State s)
{
    size_t n = 0;
    char *buf;
    State back = NULL;
    EXPECT(f->state_size(f->c, s, &n), OK);
    buf = (char *)malloc(n);
    if (buf == NULL) die("out of memory");
    EXPECT(f->serialize(f->c, s, buf, n), OK);
    EXPECT(f->deserialize(f->c, buf, n, &back), OK);
    EXPECT(f->serialize(f->c, s, buf, n - 1), ERROR);
    free(buf);
    return back;
}

int main(int argc, char **argv)
{
    Fmu ref, ctrl, plant;
    Loop L;
    long n, k, i;
    char *p;
    double row[4], again[10][4], first[10][4];
    State sr = NULL, sc = NULL, sp = NULL;
    if (argc != 10) {
        fprintf(stderr, "usage: native_loop N H REF_SO REF_GUID CTRL_SO CTRL_GUID PLANT_SO PLANT_GUID VRS\n");
        return 2;
    }
    n = strtol(argv[1], NULL, 10);
    L.h = strtod(argv[2], NULL);
    p = argv[9];
    for (i = 0; i < 9; i++) {
        L.v[i] = (VR)strtoul(p, &p, 10);
        if (*p == ',') p++;
    }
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
    for (k = 0; k < n; k++) {
        double t = k * L.h;
        if (k == n / 2 && n >= 20) { /* states: take, run 10, restore (via bytes), repeat */
            State br, bc, bp;
            Fmu *f = &ref;
            EXPECT(ref.get_state(ref.c, &sr), OK);
            f = &ctrl; EXPECT(ctrl.get_state(ctrl.c, &sc), OK);
            f = &plant; EXPECT(plant.get_state(plant.c, &sp), OK);
            for (i = 0; i < 10; i++) loop_step(&L, (k + i) * L.h, first[i]);
            br = through_bytes(&ref, sr);
            bc = through_bytes(&ctrl, sc);
            bp = through_bytes(&plant, sp);
            f = &ref; EXPECT(ref.set_state(ref.c, br), OK);
            f = &ctrl; EXPECT(ctrl.set_state(ctrl.c, bc), OK);
            EXPECT(ctrl.set_state(ctrl.c, sr), ERROR); /* another model's state */
            f = &plant; EXPECT(plant.set_state(plant.c, bp), OK);
            for (i = 0; i < 10; i++) {
                loop_step(&L, (k + i) * L.h, again[i]);
                if (memcmp(again[i], first[i], sizeof first[i]) != 0) die("restored run differs at step %ld", k + i);
            }
            f = &ref; EXPECT(ref.set_state(ref.c, sr), OK);
            f = &ctrl; EXPECT(ctrl.set_state(ctrl.c, sc), OK);
            f = &plant; EXPECT(plant.set_state(plant.c, sp), OK);
            f = &ref; EXPECT(ref.free_state(ref.c, &br), OK); EXPECT(ref.free_state(ref.c, &sr), OK);
            f = &ctrl; EXPECT(ctrl.free_state(ctrl.c, &bc), OK); EXPECT(ctrl.free_state(ctrl.c, &sc), OK);
            f = &plant; EXPECT(plant.free_state(plant.c, &bp), OK); EXPECT(plant.free_state(plant.c, &sp), OK);
        }
        loop_step(&L, t, row);
        printf("%.17g %.17g %.17g %.17g\n", row[0], row[1], row[2], row[3]);
    }
    {
        Fmu *f = &ref;
        EXPECT(ref.terminate(ref.c), OK);
        f = &ctrl; EXPECT(ctrl.terminate(ctrl.c), OK);
        f = &plant; EXPECT(plant.terminate(plant.c), OK);
    }
    ref.free_instance(ref.c);
    ctrl.free_instance(ctrl.c);
    plant.free_instance(plant.c);
    if (n_alloc != 0) die("%ld blocks allocated through the callbacks were not freed", n_alloc);
    dlclose(ref.dl);
    dlclose(ctrl.dl);
    dlclose(plant.dl);
    return 0;
}
