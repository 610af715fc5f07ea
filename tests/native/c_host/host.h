/*
 * What the plain C closed-loop hosts of the tests share (native_loop.c for FMI 2.0,
 * fmi3_loop.c for FMI 3.0): loading a library (POSIX dlopen, or LoadLibrary on Windows,
 * for the cross-compiled hosts that run the win64 DLLs under wine), the error exit, the
 * status check, the value references of the command line and the closed loop
 *     ScanReference -> controller -> PiezoAxis   (y_s fed back)
 * in Gauss-Seidel order at a fixed step, with the FMU states of all three taken halfway,
 * 10 steps run, restored through serialised bytes and the repeated steps checked
 * bit-identical.  One line per step: t y_ref u y (%.17g).
 *
 * The including file defines HOST_NAME (its name in messages) and HOST_FMU_FIELDS (the
 * function pointers of its FMI version that differ from the other's) before including this
 * header, then defines the five calls declared below (host_get_real ... host_deserialize).
 */
#ifndef NANOPOS_TEST_HOST_H
#define NANOPOS_TEST_HOST_H

#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#if defined(_WIN32)
#define WIN32_LEAN_AND_MEAN
#define NOGDI /* wingdi.h defines ERROR */
#include <windows.h>
#undef ERROR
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

#ifndef HOST_NAME
#error "define HOST_NAME before including host.h"
#endif

typedef void *Comp;
typedef void *State;
typedef uint32_t VR; /* fmi2ValueReference and fmi3ValueReference alike */
enum { OK = 0, WARNING = 1, DISCARD = 2, ERROR = 3 };

typedef struct Fmu {
    const char *name;
    void *dl;
    Comp c;
    /* the calls whose signature FMI 2.0 and 3.0 share */
    void (*free_instance)(Comp);
    int (*exit_)(Comp);
    int (*terminate)(Comp);
    int (*reset)(Comp);
    int (*get_state)(Comp, State *);
    int (*set_state)(Comp, State);
    int (*free_state)(Comp, State *);
    int (*state_size)(Comp, State, size_t *);
    HOST_FMU_FIELDS
} Fmu;

/* the calls of the including host's FMI version, on a started instance f->c */
static int host_get_real(Fmu *f, Comp c, const VR *vr, size_t n, double *value);
static int host_set_real(Fmu *f, Comp c, const VR *vr, size_t n, const double *value);
static int host_step(Fmu *f, Comp c, double t, double h);
static int host_serialize(Fmu *f, State s, unsigned char *buf, size_t n);
static int host_deserialize(Fmu *f, const unsigned char *buf, size_t n, State *s);

static void die(const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 1, 2), noreturn))
#endif
    ;

static void die(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    fprintf(stderr, HOST_NAME ": ");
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

/* the library `so` for f (flags: RTLD_LOCAL or RTLD_GLOBAL) and the shared calls, named
 * with the version's prefix ("fmi2", "fmi3") and spelling of FMU state ("FMUstate") */
static void load_common(Fmu *f, const char *name, const char *so, int flags, const char *fmi, const char *state)
{
    char s[64];
    f->name = name;
    f->dl = dlopen(so, RTLD_NOW | flags);
    if (f->dl == NULL) die("dlopen %s: %s", so, dlerror());
#define SYM(field, fmt_, ...) (snprintf(s, sizeof s, fmt_, __VA_ARGS__), *(void **)&f->field = sym(f, s))
    SYM(free_instance, "%sFreeInstance", fmi);
    SYM(exit_, "%sExitInitializationMode", fmi);
    SYM(terminate, "%sTerminate", fmi);
    SYM(reset, "%sReset", fmi);
    SYM(get_state, "%sGet%s", fmi, state);
    SYM(set_state, "%sSet%s", fmi, state);
    SYM(free_state, "%sFree%s", fmi, state);
    SYM(state_size, "%sSerialized%sSize", fmi, state);
#undef SYM
}

#define EXPECT(call, want)                                                              \
    do {                                                                                \
        int st_ = (call);                                                               \
        if (st_ != (want)) die("%s: %s answered %d, expected %d", f->name, #call, st_, want); \
    } while (0)

typedef struct { Fmu *ref, *ctrl, *plant; VR v[9]; double h; } Loop;

/* the 9 value references of the command line ("1,2,...") */
static void parse_vrs(Loop *L, char *p)
{
    int i;
    for (i = 0; i < 9; i++) {
        L->v[i] = (VR)strtoul(p, &p, 10);
        if (*p == ',') p++;
    }
}

/* one Gauss-Seidel step from t; writes t y_ref u y into row */
static void loop_step(const Loop *L, double t, double row[4])
{
    const VR *v = L->v;
    double r[2], ys, u, y;
    Fmu *f;
    f = L->ref; EXPECT(host_get_real(f, f->c, v, 2, r), OK);
    f = L->plant; EXPECT(host_get_real(f, f->c, &v[7], 1, &ys), OK);
    f = L->ctrl;
    EXPECT(host_set_real(f, f->c, &v[2], 2, r), OK);
    EXPECT(host_set_real(f, f->c, &v[4], 1, &ys), OK);
    EXPECT(host_step(f, f->c, t, L->h), OK);
    EXPECT(host_get_real(f, f->c, &v[5], 1, &u), OK);
    f = L->plant;
    EXPECT(host_set_real(f, f->c, &v[6], 1, &u), OK);
    EXPECT(host_step(f, f->c, t, L->h), OK);
    EXPECT(host_get_real(f, f->c, &v[8], 1, &y), OK);
    f = L->ref; EXPECT(host_step(f, f->c, t, L->h), OK);
    row[0] = t; row[1] = r[0]; row[2] = u; row[3] = y;
}

/* serialise a state and read it back into a new one (checks the round trip) */
static State through_bytes(Fmu *f, State s)
{
    size_t n = 0;
    unsigned char *buf;
    State back = NULL;
    EXPECT(f->state_size(f->c, s, &n), OK);
    buf = (unsigned char *)malloc(n);
    if (buf == NULL) die("out of memory");
    EXPECT(host_serialize(f, s, buf, n), OK);
    EXPECT(host_deserialize(f, buf, n, &back), OK);
    EXPECT(host_serialize(f, s, buf, n - 1), ERROR);
    free(buf);
    return back;
}

/* the loop of n steps on started instances; halfway (n >= 20) the states of all three
 * are taken, 10 steps run, restored through bytes and the 10 steps repeated bit for bit */
static void run_loop(Loop *L, long n)
{
    Fmu *ref = L->ref, *ctrl = L->ctrl, *plant = L->plant, *f;
    long k, i;
    double row[4], again[10][4], first[10][4];
    State sr = NULL, sc = NULL, sp = NULL;
    for (k = 0; k < n; k++) {
        double t = k * L->h;
        if (k == n / 2 && n >= 20) { /* states: take, run 10, restore (via bytes), repeat */
            State br, bc, bp;
            f = ref; EXPECT(ref->get_state(ref->c, &sr), OK);
            f = ctrl; EXPECT(ctrl->get_state(ctrl->c, &sc), OK);
            f = plant; EXPECT(plant->get_state(plant->c, &sp), OK);
            for (i = 0; i < 10; i++) loop_step(L, (k + i) * L->h, first[i]);
            br = through_bytes(ref, sr);
            bc = through_bytes(ctrl, sc);
            bp = through_bytes(plant, sp);
            f = ref; EXPECT(ref->set_state(ref->c, br), OK);
            f = ctrl; EXPECT(ctrl->set_state(ctrl->c, bc), OK);
            EXPECT(ctrl->set_state(ctrl->c, sr), ERROR); /* another model's state */
            f = plant; EXPECT(plant->set_state(plant->c, bp), OK);
            for (i = 0; i < 10; i++) {
                loop_step(L, (k + i) * L->h, again[i]);
                if (memcmp(again[i], first[i], sizeof first[i]) != 0) die("restored run differs at step %ld", k + i);
            }
            f = ref; EXPECT(ref->set_state(ref->c, sr), OK);
            f = ctrl; EXPECT(ctrl->set_state(ctrl->c, sc), OK);
            f = plant; EXPECT(plant->set_state(plant->c, sp), OK);
            f = ref; EXPECT(ref->free_state(ref->c, &br), OK); EXPECT(ref->free_state(ref->c, &sr), OK);
            f = ctrl; EXPECT(ctrl->free_state(ctrl->c, &bc), OK); EXPECT(ctrl->free_state(ctrl->c, &sc), OK);
            f = plant; EXPECT(plant->free_state(plant->c, &bp), OK); EXPECT(plant->free_state(plant->c, &sp), OK);
        }
        loop_step(L, t, row);
        printf("%.17g %.17g %.17g %.17g\n", row[0], row[1], row[2], row[3]);
    }
    f = ref; EXPECT(ref->terminate(ref->c), OK);
    f = ctrl; EXPECT(ctrl->terminate(ctrl->c), OK);
    f = plant; EXPECT(plant->terminate(plant->c), OK);
    ref->free_instance(ref->c);
    ctrl->free_instance(ctrl->c);
    plant->free_instance(plant->c);
}

#endif
