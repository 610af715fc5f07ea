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
#include <stdbool.h>
#include <stddef.h>

typedef void (*LogMessage)(void *env, int status, const char *category, const char *message);

#define HOST_NAME "fmi3_loop"
#define HOST_FMU_FIELDS                                                                                    \
    Comp (*instantiate)(const char *, const char *, const char *, bool, bool, bool, bool, const VR *, size_t, \
                        void *, LogMessage, void *);                                                      \
    Comp (*instantiate_me)(const char *, const char *, const char *, bool, bool, void *, LogMessage);       \
    int (*enter)(Comp, bool, double, double, bool, double);                                              \
    int (*get_real_n)(Comp, const VR *, size_t, double *, size_t);                                       \
    int (*set_real_n)(Comp, const VR *, size_t, const double *, size_t);                                 \
    int (*do_step_)(Comp, double, double, bool, bool *, bool *, bool *, double *);                       \
    int (*serialize)(Comp, State, uint8_t *, size_t);                                                    \
    int (*deserialize)(Comp, const uint8_t *, size_t, State *);

#include "host.h"

static void log_message(void *env, int status, const char *cat, const char *msg)
{
    (void)env; (void)cat;
    if (status >= WARNING) fprintf(stderr, "[%d] %s\n", status, msg);
}

static void load(Fmu *f, const char *name, const char *so)
{
    load_common(f, name, so, RTLD_LOCAL, "fmi3", "FMUState");
    *(void **)&f->instantiate = sym(f, "fmi3InstantiateCoSimulation");
    *(void **)&f->instantiate_me = sym(f, "fmi3InstantiateModelExchange");
    *(void **)&f->enter = sym(f, "fmi3EnterInitializationMode");
    *(void **)&f->get_real_n = sym(f, "fmi3GetFloat64");
    *(void **)&f->set_real_n = sym(f, "fmi3SetFloat64");
    *(void **)&f->do_step_ = sym(f, "fmi3DoStep");
    *(void **)&f->serialize = sym(f, "fmi3SerializeFMUState");
    *(void **)&f->deserialize = sym(f, "fmi3DeserializeFMUState");
}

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

static int host_get_real(Fmu *f, Comp c, const VR *vr, size_t n, double *value)
{
    return f->get_real_n(c, vr, n, value, n);
}
static int host_set_real(Fmu *f, Comp c, const VR *vr, size_t n, const double *value)
{
    return f->set_real_n(c, vr, n, value, n);
}
static int host_step(Fmu *f, Comp c, double t, double h) { return do_step(f, c, t, h); }
static int host_serialize(Fmu *f, State s, unsigned char *buf, size_t n) { return f->serialize(f->c, s, buf, n); }
static int host_deserialize(Fmu *f, const unsigned char *buf, size_t n, State *s)
{
    return f->deserialize(f->c, buf, n, s);
}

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
    EXPECT(host_get_real(f, c, &out_vr, 1, &x), ERROR);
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
        EXPECT(host_set_real(f, c, &in_vr, 1, &nan_), OK);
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

int main(int argc, char **argv)
{
    Fmu ref, ctrl, plant;
    Loop L;
    if (argc != 10) {
        fprintf(stderr, "usage: fmi3_loop N H REF_SO REF_TOKEN CTRL_SO CTRL_TOKEN PLANT_SO PLANT_TOKEN VRS\n");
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
    dlclose(ref.dl);
    dlclose(ctrl.dl);
    dlclose(plant.dl);
    return 0;
}
