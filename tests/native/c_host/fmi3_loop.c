/*
 * A plain C FMI 3.0 host for the FMI 3.0 twins of the native nanopos FMUs (POSIX
 * dlopen, nothing else; build/fmus/fmi3): the FMI 3.0 counterpart of native_loop.c.
 * First a round of calls the FMI 3.0 state machine forbids and of bad arguments, each
 * of which must answer an error status (never crash), then the closed loop
 *     ScanReference -> controller -> PiezoAxis   (y_s fed back)
 * in Gauss-Seidel order at a fixed step, with the FMU states of all three taken
 * halfway, 10 steps run, restored through serialised bytes and the repeated steps
 * checked bit-identical.  One line per step: t y_ref u y (%.17g).
 *
 *   fmi3_loop N H REF_SO REF_TOKEN CTRL_SO CTRL_TOKEN PLANT_SO PLANT_TOKEN VRS
 *
 * VRS as for native_loop.  Built for Windows too (mingw-w64: LoadLibrary in place of
 * dlopen), to run the x86_64-windows DLLs under wine.  FMI 3.0 has no memory callbacks: leaks are what
 * AddressSanitizer's leak check reports.  Exit status: 0 on success, 2 on a bad
 * command line, 3 when a call answered something else than expected.
 */
#if defined(_WIN32)
#define WIN32_LEAN_AND_MEAN
#include <windows.h>
#undef ERROR /* wingdi.h's; the status enum below has its own */
#define dlopen(path, flags) ((void *)LoadLibraryA(path))
#define dlsym(lib, name) ((void *)GetProcAddress((HMODULE)(lib), name))
#define dlclose(lib) FreeLibrary((HMODULE)(lib))
#define dlerror() "LoadLibrary failed"
#else
#include <dlfcn.h>
#endif
#include <math.h>
#include <stdarg.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef void *Comp;
typedef void *State;
typedef uint32_t VR;
enum { OK = 0, WARNING = 1, DISCARD = 2, ERROR = 3 };

typedef void (*LogMessage)(void *env, int status, const char *category, const char *message);

typedef struct {
    const char *name;
    void *dl;
    Comp (*instantiate)(const char *, const char *, const char *, bool, bool, bool, bool, const VR *, size_t,
                        void *, LogMessage, void *);
    Comp (*instantiate_me)(const char *, const char *, const char *, bool, bool, void *, LogMessage);
    void (*free_instance)(Comp);
    int (*enter)(Comp, bool, double, double, bool, double);
    int (*exit_)(Comp);
    int (*terminate)(Comp);
    int (*reset)(Comp);
    int (*get_real_n)(Comp, const VR *, size_t, double *, size_t);
    int (*set_real)(Comp, const VR *, size_t, const double *, size_t);
    int (*do_step_)(Comp, double, double, bool, bool *, bool *, bool *, double *);
    int (*get_state)(Comp, State *);
    int (*set_state)(Comp, State);
    int (*free_state)(Comp, State *);
    int (*state_size)(Comp, State, size_t *);
    int (*serialize)(Comp, State, uint8_t *, size_t);
    int (*deserialize)(Comp, const uint8_t *, size_t, State *);
    Comp c;
} Fmu;

static void log_message(void *env, int status, const char *cat, const char *msg)
{
    (void)env; (void)cat;
    if (status >= WARNING) fprintf(stderr, "[%d] %s\n", status, msg);
}

static void die(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    fprintf(stderr, "fmi3_loop: ");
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
    f->dl = dlopen(so, RTLD_NOW | RTLD_LOCAL);
    if (f->dl == NULL) die("dlopen %s: %s", so, dlerror());
    *(void **)&f->instantiate = sym(f, "fmi3InstantiateCoSimulation");
    *(void **)&f->instantiate_me = sym(f, "fmi3InstantiateModelExchange");
    *(void **)&f->free_instance = sym(f, "fmi3FreeInstance");
    *(void **)&f->enter = sym(f, "fmi3EnterInitializationMode");
    *(void **)&f->exit_ = sym(f, "fmi3ExitInitializationMode");
    *(void **)&f->terminate = sym(f, "fmi3Terminate");
    *(void **)&f->reset = sym(f, "fmi3Reset");
    *(void **)&f->get_real_n = sym(f, "fmi3GetFloat64");
    *(void **)&f->set_real = sym(f, "fmi3SetFloat64");
    *(void **)&f->do_step_ = sym(f, "fmi3DoStep");
    *(void **)&f->get_state = sym(f, "fmi3GetFMUState");
    *(void **)&f->set_state = sym(f, "fmi3SetFMUState");
    *(void **)&f->free_state = sym(f, "fmi3FreeFMUState");
    *(void **)&f->state_size = sym(f, "fmi3SerializedFMUStateSize");
    *(void **)&f->serialize = sym(f, "fmi3SerializeFMUState");
    *(void **)&f->deserialize = sym(f, "fmi3DeserializeFMUState");
}

#define EXPECT(call, want)                                                              \
    do {                                                                                \
        int st_ = (call);                                                               \
        if (st_ != (want)) die("%s: %s answered %d, expected %d", f->name, #call, st_, want); \
    } while (0)

/* fmi3DoStep with the four results checked: never an event, a stop or an early return;
 * lastSuccessfulTime the end of the step after fmi3OK, its start after fmi3Discard */
static int do_step(Fmu *f, Comp c, double t, double h)
{
    bool ev = true, term = true, early = true;
    double last = -1.0;
    int st = f->do_step_(c, t, h, true, &ev, &term, &early, &last);
    if (st <= DISCARD && (ev || term || early)) die("%s: fmi3DoStep set a flag", f->name);
    if (st == OK && last != t + h) die("%s: lastSuccessfulTime %.17g after a step to %.17g", f->name, last, t + h);
    /* after a discard lastSuccessfulTime is where the FMU stands: t for a step it refused at
       the right communication point, the end of its last step for a refused call at another t */
    if (st == DISCARD && !(isfinite(last) && (!isfinite(t) || last <= t)))
        die("%s: lastSuccessfulTime %.17g after a discard at %.17g", f->name, last, t);
    return st;
}

#define get_real(c, vr, n, v) get_real_n(c, vr, n, v, n)
#define set_real(c, vr, n, v) set_real(c, vr, n, v, n)

static void misuse(Fmu *f, const char *token, VR out_vr, VR in_vr)
{
    double x = 0.0, nan_ = NAN, two[2];
    State s = NULL, foreign = NULL;
    uint8_t junk[64];
    VR twice[2] = {out_vr, out_vr};
    Comp c;
    memset(junk, 0x5a, sizeof junk);
    if (f->instantiate("bad", "{not-the-token}", "", false, false, false, false, NULL, 0, NULL, log_message, NULL))
        die("%s: bad instantiationToken accepted", f->name);
    if (f->instantiate_me("me", token, "", false, false, NULL, log_message)) die("%s: Model Exchange accepted", f->name);
    if (f->instantiate("nolog", "{not-the-token}", "", false, false, false, false, NULL, 0, NULL, NULL, NULL))
        die("%s: bad token accepted without a logger", f->name);
    c = f->instantiate("misuse", token, NULL, false, false, false, false, NULL, 0, NULL, log_message, NULL);
    if (c == NULL) die("%s: instantiate failed", f->name);
    EXPECT(f->get_real(c, &out_vr, 1, &x), ERROR);
    EXPECT(do_step(f, c, 0.0, 5e-5), DISCARD);  /* every refused step: fmi3Discard, untouched */
    EXPECT(f->terminate(c), ERROR);
    EXPECT(f->exit_(c), ERROR);
    EXPECT(f->set_state(c, NULL), ERROR);
    EXPECT(f->deserialize(c, junk, sizeof junk, &foreign), ERROR);
    EXPECT(f->deserialize(c, junk, 3, &foreign), ERROR);
    EXPECT(f->enter(c, false, 0.0, nan_, false, 0.0), ERROR);
    EXPECT(f->enter(c, false, 0.0, 0.0, false, 0.0), OK);
    EXPECT(f->enter(c, false, 0.0, 0.0, false, 0.0), ERROR);
    EXPECT(f->exit_(c), OK);
    EXPECT(f->get_real_n(c, twice, 2, two, 1), ERROR);
    EXPECT(f->get_state(c, &s), OK);
    EXPECT(do_step(f, c, nan_, 5e-5), DISCARD);  /* then step mode after fmi3Discard */
    EXPECT(f->set_state(c, s), OK);               /* the state taken before: step mode again */
    EXPECT(do_step(f, c, 1.0, 5e-5), DISCARD);
    EXPECT(f->set_state(c, s), OK);
    EXPECT(do_step(f, c, 0.0, -5e-5), DISCARD);
    EXPECT(f->set_state(c, s), OK);
    if (in_vr != (VR)-1) {
        EXPECT(f->set_real(c, &in_vr, 1, &nan_), OK);
        EXPECT(do_step(f, c, 0.0, 5e-5), DISCARD);
        EXPECT(do_step(f, c, 0.0, 5e-5), DISCARD);  /* not allowed after the discard: refused alike */
        EXPECT(f->set_state(c, s), OK);
    }
    EXPECT(do_step(f, c, 0.0, 5e-5), OK);
    EXPECT(f->terminate(c), OK);
    EXPECT(do_step(f, c, 5e-5, 5e-5), DISCARD);
    EXPECT(f->reset(c), OK);
    EXPECT(f->free_state(c, &s), OK);
    f->free_instance(c);
}

static void start(Fmu *f, const char *token)
{
    f->c = f->instantiate(f->name, token, "", false, false, false, false, NULL, 0, NULL, log_message, NULL);
    if (f->c == NULL) die("%s: instantiate failed", f->name);
    EXPECT(f->enter(f->c, false, 0.0, 0.0, false, 0.0), OK);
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
    EXPECT(do_step(f, f->c, t, L->h), OK);
    EXPECT(f->get_real(f->c, &v[5], 1, &u), OK);
    f = L->plant;
    EXPECT(f->set_real(f->c, &v[6], 1, &u), OK);
    EXPECT(do_step(f, f->c, t, L->h), OK);
    EXPECT(f->get_real(f->c, &v[8], 1, &y), OK);
    f = L->ref; EXPECT(do_step(f, f->c, t, L->h), OK);
    row[0] = t; row[1] = r[0]; row[2] = u; row[3] = y;
}

/* serialise a state and read it back into a new one (checks the round trip) */
static State through_bytes(Fmu *f, State s)
{
    size_t n = 0;
    uint8_t *buf;
    State back = NULL;
    EXPECT(f->state_size(f->c, s, &n), OK);
    buf = (uint8_t *)malloc(n);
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
        fprintf(stderr, "usage: fmi3_loop N H REF_SO REF_TOKEN CTRL_SO CTRL_TOKEN PLANT_SO PLANT_TOKEN VRS\n");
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
    dlclose(ref.dl);
    dlclose(ctrl.dl);
    dlclose(plant.dl);
    return 0;
}
