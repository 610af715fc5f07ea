/* Hostile pointers against the native FMUs: a C host built and run by
 * tests/native/test_native_handles.py (and benchmarks/fmi_fuzz.py --sanitizers)
 * with -fsanitize=address,undefined, the FMU libraries rebuilt from their
 * archives' sources/ with the same flags.
 *
 *     handles_harness ROUNDS LIB1 GUID1 LIB2 GUID2 [LIB GUID ...]
 *
 * For every library A (B the next one, cyclically) it passes to every FMI
 * function of A that takes a component or a state:
 *   1. an instance of B (another native FMU);
 *   2. an instance of A already freed;
 *   3. a state of A already freed (fmi2SetFMUstate, the serialize pair, free);
 *   4. a state freed twice;
 *   5. a foreign 16-byte block (as the instance, as the state, as *FMUstate);
 * and more: a state of B, an instance passed as a state and a state as an
 * instance, pointers into the middle of an instance and of a state, a stack
 * address, (void *)1, a state used after the instance that took it was freed
 * (it stays valid and is freed through that instance's callback), and
 * concurrent lifecycles in four threads.  Every refusal must be an fmi2Error
 * (never fmi2OK, never a crash); a refusal with an instance known must log a
 * message at error level naming the call; the real instances must still work
 * afterwards, and every allocation must be returned at the end.  Any sanitizer
 * report aborts the process (-fno-sanitize-recover=all).  Prints one line per
 * library and "cases N failures F"; exit status 0 only when F is 0.
 */
#include <dlfcn.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2.h"

typedef struct Api {
    const char *path, *guid;
    void *dl;
    fmi2Component (*Instantiate)(fmi2String, fmi2Type, fmi2String, fmi2String,
                                 const fmi2CallbackFunctions *, fmi2Boolean, fmi2Boolean);
    void (*FreeInstance)(fmi2Component);
    fmi2Status (*SetDebugLogging)(fmi2Component, fmi2Boolean, size_t, const fmi2String[]);
    fmi2Status (*SetupExperiment)(fmi2Component, fmi2Boolean, fmi2Real, fmi2Real, fmi2Boolean, fmi2Real);
    fmi2Status (*EnterInitializationMode)(fmi2Component);
    fmi2Status (*ExitInitializationMode)(fmi2Component);
    fmi2Status (*Terminate)(fmi2Component);
    fmi2Status (*Reset)(fmi2Component);
    fmi2Status (*GetReal)(fmi2Component, const fmi2ValueReference[], size_t, fmi2Real[]);
    fmi2Status (*GetInteger)(fmi2Component, const fmi2ValueReference[], size_t, fmi2Integer[]);
    fmi2Status (*GetBoolean)(fmi2Component, const fmi2ValueReference[], size_t, fmi2Boolean[]);
    fmi2Status (*GetString)(fmi2Component, const fmi2ValueReference[], size_t, fmi2String[]);
    fmi2Status (*SetReal)(fmi2Component, const fmi2ValueReference[], size_t, const fmi2Real[]);
    fmi2Status (*SetInteger)(fmi2Component, const fmi2ValueReference[], size_t, const fmi2Integer[]);
    fmi2Status (*SetBoolean)(fmi2Component, const fmi2ValueReference[], size_t, const fmi2Boolean[]);
    fmi2Status (*SetString)(fmi2Component, const fmi2ValueReference[], size_t, const fmi2String[]);
    fmi2Status (*GetFMUstate)(fmi2Component, fmi2FMUstate *);
    fmi2Status (*SetFMUstate)(fmi2Component, fmi2FMUstate);
    fmi2Status (*FreeFMUstate)(fmi2Component, fmi2FMUstate *);
    fmi2Status (*SerializedFMUstateSize)(fmi2Component, fmi2FMUstate, size_t *);
    fmi2Status (*SerializeFMUstate)(fmi2Component, fmi2FMUstate, fmi2Byte[], size_t);
    fmi2Status (*DeSerializeFMUstate)(fmi2Component, const fmi2Byte[], size_t, fmi2FMUstate *);
    fmi2Status (*GetDirectionalDerivative)(fmi2Component, const fmi2ValueReference[], size_t,
                                           const fmi2ValueReference[], size_t, const fmi2Real[],
                                           fmi2Real[]);
    fmi2Status (*SetRealInputDerivatives)(fmi2Component, const fmi2ValueReference[], size_t,
                                          const fmi2Integer[], const fmi2Real[]);
    fmi2Status (*GetRealOutputDerivatives)(fmi2Component, const fmi2ValueReference[], size_t,
                                           const fmi2Integer[], fmi2Real[]);
    fmi2Status (*DoStep)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean);
    fmi2Status (*CancelStep)(fmi2Component);
    fmi2Status (*GetStatus)(fmi2Component, const fmi2StatusKind, fmi2Status *);
    fmi2Status (*GetRealStatus)(fmi2Component, const fmi2StatusKind, fmi2Real *);
    fmi2Status (*GetIntegerStatus)(fmi2Component, const fmi2StatusKind, fmi2Integer *);
    fmi2Status (*GetBooleanStatus)(fmi2Component, const fmi2StatusKind, fmi2Boolean *);
    fmi2Status (*GetStringStatus)(fmi2Component, const fmi2StatusKind, fmi2String *);
} Api;

static int cases, failures;
static const double H = 5e-5;

/* ---- callbacks: count what is outstanding, keep the last error message ---- */
static pthread_mutex_t mem_lock = PTHREAD_MUTEX_INITIALIZER;
static long outstanding;
static char last_msg[2048];
static int last_status = -1;

static void *cb_alloc(size_t n, size_t size)
{
    void *p = calloc(n, size);
    pthread_mutex_lock(&mem_lock);
    if (p) outstanding++;
    pthread_mutex_unlock(&mem_lock);
    return p;
}

static void cb_free(void *p)
{
    pthread_mutex_lock(&mem_lock);
    if (p) outstanding--;
    pthread_mutex_unlock(&mem_lock);
    free(p);
}

static void cb_log(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String cat,
                   fmi2String msg, ...)
{
    (void)env; (void)name; (void)cat;
    if (env != NULL) return; /* the threads' instances log nothing here */
    last_status = (int)status;
    snprintf(last_msg, sizeof last_msg, "%s", msg ? msg : "");
}

static const fmi2CallbackFunctions CB = {cb_log, cb_alloc, cb_free, NULL, NULL};
static const fmi2CallbackFunctions CB_QUIET = {cb_log, cb_alloc, cb_free, NULL, (void *)&CB};

static void *sym(Api *a, const char *name)
{
    void *f = dlsym(a->dl, name);
    if (f == NULL) {
        fprintf(stderr, "%s: no symbol %s\n", a->path, name);
        exit(2);
    }
    return f;
}

#define LOAD(field) *(void **)(&a->field) = sym(a, "fmi2" #field)

static void load(Api *a)
{
    a->dl = dlopen(a->path, RTLD_NOW | RTLD_LOCAL);
    if (a->dl == NULL) {
        fprintf(stderr, "dlopen %s: %s\n", a->path, dlerror());
        exit(2);
    }
    LOAD(Instantiate); LOAD(FreeInstance); LOAD(SetDebugLogging); LOAD(SetupExperiment);
    LOAD(EnterInitializationMode); LOAD(ExitInitializationMode); LOAD(Terminate); LOAD(Reset);
    LOAD(GetReal); LOAD(GetInteger); LOAD(GetBoolean); LOAD(GetString);
    LOAD(SetReal); LOAD(SetInteger); LOAD(SetBoolean); LOAD(SetString);
    LOAD(GetFMUstate); LOAD(SetFMUstate); LOAD(FreeFMUstate); LOAD(SerializedFMUstateSize);
    LOAD(SerializeFMUstate); LOAD(DeSerializeFMUstate); LOAD(GetDirectionalDerivative);
    LOAD(SetRealInputDerivatives); LOAD(GetRealOutputDerivatives); LOAD(DoStep); LOAD(CancelStep);
    LOAD(GetStatus); LOAD(GetRealStatus); LOAD(GetIntegerStatus); LOAD(GetBooleanStatus);
    LOAD(GetStringStatus);
}

static void check(int ok, const char *lib, const char *what)
{
    cases++;
    if (!ok) {
        failures++;
        printf("FAIL %s: %s (last message: %s)\n", lib, what, last_msg);
    }
}

/* a refusal: fmi2Error; with a known instance also a message at error level naming fn */
static void refused(const Api *a, fmi2Status st, const char *fn, int logged, const char *what)
{
    char buf[256];
    snprintf(buf, sizeof buf, "%s with %s answered %d, not fmi2Error", fn, what, (int)st);
    check(st == fmi2Error, a->path, buf);
    if (logged) {
        snprintf(buf, sizeof buf, "%s with %s: no error message naming the call", fn, what);
        check(last_status == fmi2Error && strstr(last_msg, fn) != NULL, a->path, buf);
    }
}

static fmi2Component running(const Api *a, const fmi2CallbackFunctions *cb)
{
    fmi2Component c = a->Instantiate("h", fmi2CoSimulation, a->guid, "", cb, 0, 0);
    if (c == NULL) {
        fprintf(stderr, "%s: fmi2Instantiate failed (%s)\n", a->path, last_msg);
        exit(2);
    }
    if (a->SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0) != fmi2OK || a->EnterInitializationMode(c) != fmi2OK ||
        a->ExitInitializationMode(c) != fmi2OK || a->DoStep(c, 0.0, H, 1) != fmi2OK) {
        fprintf(stderr, "%s: the lifecycle failed (%s)\n", a->path, last_msg);
        exit(2);
    }
    return c;
}

/* every function of a that takes a component, given the pointer c that is not one */
static void every_call_refuses_component(const Api *a, fmi2Component c, const char *what)
{
    fmi2ValueReference vr[1] = {0};
    fmi2Real r[1] = {0.0};
    fmi2Integer i[1] = {0};
    fmi2Boolean b[1] = {0};
    fmi2String s[1] = {NULL};
    fmi2FMUstate st = NULL;
    fmi2Status status;
    size_t n = 0;
    fmi2Byte buf[64];
    refused(a, a->SetDebugLogging(c, 1, 0, NULL), "fmi2SetDebugLogging", 0, what);
    refused(a, a->SetupExperiment(c, 0, 0.0, 0.0, 0, 0.0), "fmi2SetupExperiment", 0, what);
    refused(a, a->EnterInitializationMode(c), "fmi2EnterInitializationMode", 0, what);
    refused(a, a->ExitInitializationMode(c), "fmi2ExitInitializationMode", 0, what);
    refused(a, a->DoStep(c, 0.0, H, 1), "fmi2DoStep", 0, what);
    refused(a, a->Reset(c), "fmi2Reset", 0, what);
    refused(a, a->Terminate(c), "fmi2Terminate", 0, what);
    refused(a, a->GetReal(c, vr, 1, r), "fmi2GetReal", 0, what);
    refused(a, a->GetInteger(c, vr, 1, i), "fmi2GetInteger", 0, what);
    refused(a, a->GetBoolean(c, vr, 1, b), "fmi2GetBoolean", 0, what);
    refused(a, a->GetString(c, vr, 1, s), "fmi2GetString", 0, what);
    refused(a, a->SetReal(c, vr, 1, r), "fmi2SetReal", 0, what);
    refused(a, a->SetInteger(c, vr, 1, i), "fmi2SetInteger", 0, what);
    refused(a, a->SetBoolean(c, vr, 1, b), "fmi2SetBoolean", 0, what);
    refused(a, a->SetString(c, vr, 1, s), "fmi2SetString", 0, what);
    refused(a, a->GetFMUstate(c, &st), "fmi2GetFMUstate", 0, what);
    check(st == NULL, a->path, "fmi2GetFMUstate of a foreign component wrote a state");
    refused(a, a->SetFMUstate(c, st), "fmi2SetFMUstate", 0, what);
    refused(a, a->FreeFMUstate(c, &st), "fmi2FreeFMUstate", 0, what);
    refused(a, a->SerializedFMUstateSize(c, st, &n), "fmi2SerializedFMUstateSize", 0, what);
    refused(a, a->SerializeFMUstate(c, st, buf, sizeof buf), "fmi2SerializeFMUstate", 0, what);
    refused(a, a->DeSerializeFMUstate(c, buf, sizeof buf, &st), "fmi2DeSerializeFMUstate", 0, what);
    refused(a, a->GetDirectionalDerivative(c, vr, 1, vr, 1, r, r), "fmi2GetDirectionalDerivative", 0, what);
    refused(a, a->SetRealInputDerivatives(c, vr, 1, i, r), "fmi2SetRealInputDerivatives", 0, what);
    refused(a, a->GetRealOutputDerivatives(c, vr, 1, i, r), "fmi2GetRealOutputDerivatives", 0, what);
    refused(a, a->CancelStep(c), "fmi2CancelStep", 0, what);
    refused(a, a->GetStatus(c, fmi2DoStepStatus, &status), "fmi2GetStatus", 0, what);
    refused(a, a->GetRealStatus(c, fmi2LastSuccessfulTime, r), "fmi2GetRealStatus", 0, what);
    refused(a, a->GetIntegerStatus(c, fmi2DoStepStatus, i), "fmi2GetIntegerStatus", 0, what);
    refused(a, a->GetBooleanStatus(c, fmi2Terminated, b), "fmi2GetBooleanStatus", 0, what);
    refused(a, a->GetStringStatus(c, fmi2PendingStatus, s), "fmi2GetStringStatus", 0, what);
    a->FreeInstance(c); /* not ours: nothing happens */
}

/* every function of a that takes a state, given the pointer s that is not a live one */
static void every_call_refuses_state(const Api *a, fmi2Component c, fmi2FMUstate s, const char *what)
{
    size_t n = 0;
    fmi2Byte buf[64];
    fmi2FMUstate slot = s;
    refused(a, a->SetFMUstate(c, s), "fmi2SetFMUstate", 1, what);
    refused(a, a->SerializedFMUstateSize(c, s, &n), "fmi2SerializedFMUstateSize", 1, what);
    refused(a, a->SerializeFMUstate(c, s, buf, sizeof buf), "fmi2SerializeFMUstate", 1, what);
    refused(a, a->GetFMUstate(c, &slot), "fmi2GetFMUstate", 1, what); /* *FMUstate to overwrite */
    check(slot == s, a->path, "a refused fmi2GetFMUstate changed *FMUstate");
    refused(a, a->FreeFMUstate(c, &slot), "fmi2FreeFMUstate", 1, what);
    check(slot == s, a->path, "a refused fmi2FreeFMUstate changed *FMUstate");
}

/* the instance still works: a state round trip and a step */
static void still_works(const Api *a, fmi2Component c, const char *after)
{
    fmi2FMUstate s = NULL;
    fmi2Real t = -1.0;
    char buf[200];
    snprintf(buf, sizeof buf, "the instance does not work after %s", after);
    check(a->GetRealStatus(c, fmi2LastSuccessfulTime, &t) == fmi2OK && a->GetFMUstate(c, &s) == fmi2OK &&
              a->DoStep(c, t, H, 1) == fmi2OK && a->SetFMUstate(c, s) == fmi2OK &&
              a->DoStep(c, t, H, 1) == fmi2OK && a->FreeFMUstate(c, &s) == fmi2OK && s == NULL,
          a->path, buf);
}

static void one_library(const Api *a, const Api *b)
{
    fmi2Component ca = running(a, &CB), cb = running(b, &CB), gone = running(a, &CB), c2;
    fmi2FMUstate sa = NULL, sb = NULL, freed = NULL, twice = NULL, copy = NULL;
    unsigned char *block = malloc(16);
    int stack_word = 0;
    size_t n = 0;
    fmi2Byte *ser;
    int before = failures;
    memset(block, 0x4e, 16);

    /* 1. an instance of another native FMU */
    every_call_refuses_component(a, cb, "an instance of another native FMU");
    still_works(b, cb, "its use by another FMU's library");
    /* 2. a freed instance */
    a->FreeInstance(gone);
    every_call_refuses_component(a, gone, "a freed instance");
    /* 5. a foreign block, and more pointers that are no instance */
    every_call_refuses_component(a, block, "a foreign 16-byte block as the instance");
    every_call_refuses_component(a, &stack_word, "a stack address as the instance");
    every_call_refuses_component(a, (void *)1, "(void *)1 as the instance");
    every_call_refuses_component(a, (char *)ca + 8, "a pointer into an instance");
    check(a->GetFMUstate(ca, &sa) == fmi2OK && sa != NULL, a->path, "fmi2GetFMUstate");
    every_call_refuses_component(a, sa, "an FMU state as the instance");
    every_call_refuses_state(a, ca, ca, "an instance as the state");
    every_call_refuses_state(a, ca, block, "a foreign 16-byte block as the state");
    every_call_refuses_state(a, ca, (char *)sa + 16, "a pointer into a state");
    every_call_refuses_state(a, ca, &stack_word, "a stack address as the state");
    /* 3. a freed state; 4. a state freed twice */
    check(a->GetFMUstate(ca, &freed) == fmi2OK, a->path, "fmi2GetFMUstate");
    twice = freed;
    check(a->FreeFMUstate(ca, &freed) == fmi2OK && freed == NULL, a->path, "fmi2FreeFMUstate");
    every_call_refuses_state(a, ca, twice, "a freed FMU state"); /* the second free among them */
    /* a state of another native FMU */
    check(b->GetFMUstate(cb, &sb) == fmi2OK, b->path, "fmi2GetFMUstate");
    every_call_refuses_state(a, ca, sb, "an FMU state of another native FMU");
    check(b->FreeFMUstate(cb, &sb) == fmi2OK, b->path, "the other FMU frees its own state");
    still_works(a, ca, "the refusals");

    /* a state outlives the instance that took it; it is freed through that instance's
       callback, whichever instance frees it */
    c2 = running(a, &CB);
    check(a->GetFMUstate(c2, &copy) == fmi2OK, a->path, "fmi2GetFMUstate");
    a->FreeInstance(c2);
    check(a->SerializedFMUstateSize(ca, copy, &n) == fmi2OK && n > 0, a->path,
          "fmi2SerializedFMUstateSize of a state whose instance is freed");
    ser = malloc(n);
    check(a->SerializeFMUstate(ca, copy, ser, n) == fmi2OK, a->path, "fmi2SerializeFMUstate");
    check(a->SetFMUstate(ca, copy) == fmi2OK, a->path, "fmi2SetFMUstate of a state whose instance is freed");
    check(a->FreeFMUstate(ca, &copy) == fmi2OK && copy == NULL, a->path, "fmi2FreeFMUstate by another instance");
    check(a->DeSerializeFMUstate(ca, ser, n, &copy) == fmi2OK, a->path, "fmi2DeSerializeFMUstate");
    check(a->SetFMUstate(ca, copy) == fmi2OK && a->FreeFMUstate(ca, &copy) == fmi2OK, a->path,
          "a deserialised state");
    free(ser);

    check(a->FreeFMUstate(ca, &sa) == fmi2OK, a->path, "fmi2FreeFMUstate");
    a->FreeInstance(ca);
    b->FreeInstance(cb);
    free(block);
    printf("%s: %s\n", a->path, failures == before ? "ok" : "FAILED");
}

/* ---- four threads running lifecycles on one library at once ---- */
typedef struct Job {
    const Api *a;
    int rounds, bad;
} Job;

static void *thread_main(void *arg)
{
    Job *j = (Job *)arg;
    int k;
    for (k = 0; k < j->rounds; k++) {
        /* (a freed pointer is not reused here: another thread may get the same
           address for its new instance or state, which is then that one) */
        fmi2Component c = running(j->a, &CB_QUIET);
        fmi2FMUstate s = NULL;
        if (j->a->GetFMUstate(c, &s) != fmi2OK || j->a->DoStep(c, H, H, 1) != fmi2OK ||
            j->a->SetFMUstate(c, s) != fmi2OK || j->a->DoStep(c, H, H, 1) != fmi2OK)
            j->bad++;
        if (j->a->FreeFMUstate(c, &s) != fmi2OK || s != NULL) j->bad++;
        j->a->FreeInstance(c);
    }
    return NULL;
}

static void threads(const Api *a, int rounds)
{
    pthread_t t[4];
    Job jobs[4];
    int k;
    for (k = 0; k < 4; k++) {
        jobs[k].a = a;
        jobs[k].rounds = rounds;
        jobs[k].bad = 0;
        if (pthread_create(&t[k], NULL, thread_main, &jobs[k]) != 0) {
            fprintf(stderr, "pthread_create failed\n");
            exit(2);
        }
    }
    for (k = 0; k < 4; k++) {
        pthread_join(t[k], NULL);
        check(jobs[k].bad == 0, a->path, "a lifecycle in one of four threads answered a wrong status");
    }
}

int main(int argc, char **argv)
{
    Api apis[16];
    int n = 0, k, rounds;
    if (argc < 6 || (argc - 2) % 2 != 0 || (argc - 2) / 2 > 16) {
        fprintf(stderr, "usage: %s ROUNDS LIB1 GUID1 LIB2 GUID2 [LIB GUID ...]\n", argv[0]);
        return 2;
    }
    rounds = atoi(argv[1]);
    for (k = 2; k + 1 < argc; k += 2) {
        memset(&apis[n], 0, sizeof apis[n]);
        apis[n].path = argv[k];
        apis[n].guid = argv[k + 1];
        load(&apis[n]);
        n++;
    }
    for (k = 0; k < n; k++) one_library(&apis[k], &apis[(k + 1) % n]);
    for (k = 0; k < n; k++) threads(&apis[k], rounds);
    check(outstanding == 0, "all", "allocations not returned at the end");
    printf("cases %d failures %d outstanding %ld\n", cases, failures, outstanding);
    for (k = 0; k < n; k++) dlclose(apis[k].dl);
    return failures == 0 ? 0 : 1;
}
