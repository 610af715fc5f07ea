/* The FMI 2.0 Co-Simulation entry points of every native nanopos FMU.
 *
 * One copy for all models: the glue knows the model only through
 * MODEL_INTERFACE (model.h) and the generated variable table MODEL_VARS
 * (vartable.h).  It owns
 *   - the FMI 2.0 state machine (FMI 2.0, 4.2.4): every call checks the state
 *     it is allowed in and answers fmi2Error otherwise, naming the call and the
 *     state; a refused call changes nothing, so the instance stays usable;
 *   - memory: every byte through the importer's allocateMemory / freeMemory
 *     (the one static mutable datum is the handle table's fixed bucket array,
 *     handles.c: a foreign pointer comes with no instance to hold it);
 *   - value references: fmi2Get... / fmi2Set... through the table (type, causality,
 *     variability and the declared check of a parameter);
 *   - the step: t must equal the last t + h (relative tolerance TIME_RTOL),
 *     non-finite Real inputs answer fmi2Discard with the state untouched, and
 *     no Real output is ever non-finite after an fmi2OK;
 *   - pointers: every instance and FMU state handed out is in the library's
 *     table (handles.h) until it is freed; any other pointer (another FMU's
 *     instance or state, a freed one, a foreign block) is refused with fmi2Error
 *     before anything is read at it;
 *   - FMU states: a header (magic, model name, GUID, sizes, lifecycle phase,
 *     time, checksum) followed by a byte copy of the model struct; a state of
 *     another model or build, truncated or corrupted is refused, a valid one
 *     restores everything, the lifecycle phase included.
 * Every refusal goes to the importer's logger with the call, the variable and
 * the value.  What does not depend on the FMI version (the declared checks, the
 * printing of values, the log filter, the FMU state's header and validation, the
 * checks and model call of a step) is in glue_common.c, shared with fmi3_glue.c.
 */
#include "fmu_visibility.h" /* first: only the fmi2* functions are exported */
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2.h"
#include "glue_common.h"
#include "handles.h"
#include "model.h"
#include "vartable.h"

extern const ModelInterface MODEL_INTERFACE;

#define STATE_MAGIC "NPFMUS01"

/* lifecycle states of FMI 2.0 Co-Simulation (stepInProgress and stepCanceled
 * cannot occur: fmi2DoStep never answers fmi2Pending) */
enum {
    S_INSTANTIATED = 1 << 0,
    S_INIT = 1 << 1,
    S_STEP_COMPLETE = 1 << 2,
    S_STEP_FAILED = 1 << 3,
    S_TERMINATED = 1 << 4,
    S_ERROR = 1 << 5
};
#define S_ANY (S_INSTANTIATED | S_INIT | S_STEP_COMPLETE | S_STEP_FAILED | S_TERMINATED | S_ERROR)

typedef struct Instance {
    HandleNode node; /* first: the instance's entry in the handle table */
    int state;
    char *name;
    fmi2CallbackLogger logger;
    fmi2CallbackAllocateMemory allocate;
    fmi2CallbackFreeMemory free_memory;
    fmi2ComponentEnvironment env;
    int logging_on;
    int categories;
    double t_start, t_stop, t_cur;
    int stop_defined;
    fmi2Status last_step_status;
    ModelLog log;
    void *model; /* MODEL_INTERFACE.size bytes, starting with the <Model>Vars struct */
} Instance;

/* An FMU state as handed out: the box (the table entry and the free function of
   the instance that allocated it), then the state's bytes: the header, then the
   model struct's bytes.  The bytes alone are what fmi2SerializeFMUstate writes. */
typedef struct StateBox {
    HandleNode node;
    fmi2CallbackFreeMemory free_memory;
    double align; /* the bytes after the box start 8-byte aligned */
} StateBox;

#define BOX_BYTES(box) ((unsigned char *)(box) + sizeof(StateBox))

/* ---------------------------------------------------------------- helpers */

static const char *state_name(int s)
{
    switch (s) {
    case S_INSTANTIATED: return "instantiated";
    case S_INIT: return "initialization mode";
    case S_STEP_COMPLETE: return "step complete";
    case S_STEP_FAILED: return "step failed (after fmi2Discard)";
    case S_TERMINATED: return "terminated";
    case S_ERROR: return "error";
    default: return "unknown";
    }
}

static const char *type_name(VarType t)
{
    switch (t) {
    case VT_REAL: return "Real";
    case VT_INTEGER: return "Integer";
    case VT_BOOLEAN: return "Boolean";
    default: return "String";
    }
}

static void vlog(Instance *inst, fmi2Status status, const char *fmt, va_list ap)
{
    char msg[1024];
    const char *cat_name;
    if (inst->logger == NULL) return;
    if (!glue_log_wanted((int)status, inst->logging_on, inst->categories, &cat_name)) return;
    vsnprintf(msg, sizeof msg, fmt, ap);
    /* the message is passed as the format (hosts such as fmpy read no variadic
       arguments), every '%' doubled so that printf-style hosts print it as is */
    {
        char esc[2 * sizeof msg];
        size_t i, j = 0;
        for (i = 0; msg[i] != '\0' && j + 2 < sizeof esc; i++) {
            if (msg[i] == '%') esc[j++] = '%';
            esc[j++] = msg[i];
        }
        esc[j] = '\0';
        inst->logger(inst->env, inst->name, status, cat_name, esc);
    }
}

static void logf_(Instance *inst, fmi2Status status, const char *fmt, ...)
#if defined(__MINGW32__) /* mingw-w64's C99 printf (fmu_visibility.h): %zu is checked as C99 */
    __attribute__((format(gnu_printf, 3, 4)))
#elif defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;

static void logf_(Instance *inst, fmi2Status status, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vlog(inst, status, fmt, ap);
    va_end(ap);
}

static void model_write(void *ctx, int level, const char *message)
{
    Instance *inst = (Instance *)ctx;
    fmi2Status st = (fmi2Status)glue_status_of_level(level);
    logf_(inst, st, "%s", message);
}

/* the instance behind c if this library handed it out and has not freed it, else
   NULL (nothing is read at c; nothing can be logged without a logger) */
static Instance *as_instance(fmi2Component c)
{
    return handle_known(c, HANDLE_INSTANCE) ? (Instance *)c : NULL;
}

/* is call `fn` allowed in the instance's state?  Logs and answers 0 if not. */
static int allowed(Instance *inst, const char *fn, int states)
{
    if (inst->state & states) return 1;
    logf_(inst, fmi2Error, "%s: not allowed in state %s", fn, state_name(inst->state));
    return 0;
}

#define ENTER(fn, states)                                         \
    Instance *inst = as_instance(c);                              \
    if (inst == NULL) return fmi2Error;                           \
    if (!allowed(inst, fn, states)) return fmi2Error

static void *field(Instance *inst, const VarInfo *v) { return glue_field(inst->model, v); }

static const VarInfo *lookup(Instance *inst, const char *fn, fmi2ValueReference vr, VarType type)
{
    const VarInfo *v;
    if (vr >= MODEL_N_VARS || MODEL_VARS[vr].vr != vr) {
        logf_(inst, fmi2Error, "%s: unknown value reference %u", fn, vr);
        return NULL;
    }
    v = &MODEL_VARS[vr];
    if (v->type != type) {
        logf_(inst, fmi2Error, "%s: value reference %u (%s) is a %s variable, not %s", fn, vr,
              v->name, type_name(v->type), type_name(type));
        return NULL;
    }
    return v;
}

/* may variable v be set to x now?  Logs the refusal. */
static int settable(Instance *inst, const char *fn, const VarInfo *v, double x)
{
    char why[512];
    if (glue_set_refusal(v, x, inst->state == S_STEP_COMPLETE, why, sizeof why) == NULL) return 1;
    logf_(inst, fmi2Error, "%s: %s", fn, why);
    return 0;
}

#define GET_STATES (S_INIT | S_STEP_COMPLETE | S_STEP_FAILED | S_TERMINATED | S_ERROR)
#define SET_STATES (S_INSTANTIATED | S_INIT | S_STEP_COMPLETE)

static int bad_arrays(Instance *inst, const char *fn, const void *vr, size_t nvr, const void *value)
{
    if (nvr > 0 && (vr == NULL || value == NULL)) {
        logf_(inst, fmi2Error, "%s: NULL value reference or value array for %lu variables", fn, (unsigned long)nvr);
        return 1;
    }
    return 0;
}

/* ------------------------------------------------------ common functions */

const char *fmi2GetTypesPlatform(void) { return "default"; }

const char *fmi2GetVersion(void) { return "2.0"; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    char why[256];
    int mask;
    ENTER("fmi2SetDebugLogging", S_ANY);
    if (glue_log_categories(nCategories, categories, &mask, why, sizeof why) != NULL) {
        logf_(inst, fmi2Error, "fmi2SetDebugLogging: %s", why);
        return fmi2Error;
    }
    inst->logging_on = loggingOn ? 1 : 0;
    inst->categories = mask;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn)
{
    Instance tmp, *inst;
    const char *name = instanceName ? instanceName : "";
    size_t len = strlen(name);
    (void)fmuResourceLocation; /* the native models need no resources */
    (void)visible;
    if (functions == NULL || functions->allocateMemory == NULL || functions->freeMemory == NULL) {
        if (functions != NULL && functions->logger != NULL)
            functions->logger(functions->componentEnvironment, name, fmi2Error, "logStatusError",
                              "fmi2Instantiate: allocateMemory and freeMemory callbacks are required");
        return NULL;
    }
    /* a stack instance to log through before anything is allocated */
    memset(&tmp, 0, sizeof tmp);
    tmp.name = (char *)name;
    tmp.logger = functions->logger;
    tmp.env = functions->componentEnvironment;
    if (fmuType != fmi2CoSimulation) {
        logf_(&tmp, fmi2Error, "fmi2Instantiate: fmuType %d is not supported (%s is Co-Simulation only)",
              (int)fmuType, MODEL_INTERFACE.model_name);
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, MODEL_GUID) != 0) {
        logf_(&tmp, fmi2Error, "fmi2Instantiate: GUID %s does not match %s's %s",
              fmuGUID ? fmuGUID : "NULL", MODEL_INTERFACE.model_name, MODEL_GUID);
        return NULL;
    }
    if (MODEL_INTERFACE.size < MODEL_VARS_SIZE) {
        logf_(&tmp, fmi2Error, "fmi2Instantiate: model struct smaller than its variables");
        return NULL;
    }
    inst = (Instance *)functions->allocateMemory(1, sizeof(Instance));
    if (inst == NULL) {
        logf_(&tmp, fmi2Error, "fmi2Instantiate: out of memory");
        return NULL;
    }
    memset(inst, 0, sizeof *inst);
    inst->logger = functions->logger;
    inst->allocate = functions->allocateMemory;
    inst->free_memory = functions->freeMemory;
    inst->env = functions->componentEnvironment;
    inst->name = (char *)inst->allocate(len + 1, 1);
    inst->model = inst->allocate(1, MODEL_INTERFACE.size);
    if (inst->name == NULL || inst->model == NULL) {
        logf_(&tmp, fmi2Error, "fmi2Instantiate: out of memory");
        if (inst->name) inst->free_memory(inst->name);
        if (inst->model) inst->free_memory(inst->model);
        inst->free_memory(inst);
        return NULL;
    }
    memcpy(inst->name, name, len + 1);
    inst->logging_on = loggingOn ? 1 : 0;
    inst->categories = CAT_ALL;
    inst->log.write = model_write;
    inst->log.ctx = inst;
    inst->state = S_INSTANTIATED;
    inst->last_step_status = fmi2OK;
    MODEL_INTERFACE.set_defaults(inst->model);
    handle_add(&inst->node, HANDLE_INSTANCE);
    return inst;
}

void fmi2FreeInstance(fmi2Component c)
{
    Instance *inst = (Instance *)c;
    fmi2CallbackFreeMemory f;
    if (!handle_remove(c, HANDLE_INSTANCE)) return; /* not ours, or freed already */
    f = inst->free_memory;
    f(inst->model);
    f(inst->name);
    f(inst);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    char a[40], b[40];
    ENTER("fmi2SetupExperiment", S_INSTANTIATED);
    (void)toleranceDefined; /* the models are exact per step: no tolerance */
    (void)tolerance;
    glue_fmt_double(a, sizeof a, startTime);
    if (!isfinite(startTime)) {
        logf_(inst, fmi2Error, "fmi2SetupExperiment: startTime = %s is not finite", a);
        return fmi2Error;
    }
    if (stopTimeDefined && !(isfinite(stopTime) && stopTime >= startTime)) {
        glue_fmt_double(b, sizeof b, stopTime);
        logf_(inst, fmi2Error, "fmi2SetupExperiment: stopTime = %s must be finite and >= startTime = %s",
              b, a);
        return fmi2Error;
    }
    inst->t_start = inst->t_cur = startTime;
    inst->stop_defined = stopTimeDefined ? 1 : 0;
    inst->t_stop = stopTimeDefined ? stopTime : 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    ENTER("fmi2EnterInitializationMode", S_INSTANTIATED);
    inst->state = S_INIT;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    char why[512];
    ENTER("fmi2ExitInitializationMode", S_INIT);
    if (glue_initialize(inst->model, inst->t_start, &inst->log, "fmi2Reset", why, sizeof why) != NULL) {
        logf_(inst, fmi2Error, "fmi2ExitInitializationMode: %s", why);
        inst->state = S_ERROR;
        return fmi2Error;
    }
    inst->t_cur = inst->t_start;
    inst->state = S_STEP_COMPLETE;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    ENTER("fmi2Terminate", S_STEP_COMPLETE | S_STEP_FAILED);
    inst->state = S_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c)
{
    ENTER("fmi2Reset", S_ANY);
    MODEL_INTERFACE.set_defaults(inst->model);
    inst->t_start = inst->t_cur = inst->t_stop = 0.0;
    inst->stop_defined = 0;
    inst->last_step_status = fmi2OK;
    inst->state = S_INSTANTIATED;
    return fmi2OK;
}

/* ------------------------------------------------------ get / set values */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    size_t i;
    ENTER("fmi2GetReal", GET_STATES);
    if (bad_arrays(inst, "fmi2GetReal", vr, nvr, value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        const VarInfo *v = lookup(inst, "fmi2GetReal", vr[i], VT_REAL);
        double x;
        if (v == NULL) return fmi2Error;
        x = *(const double *)field(inst, v);
        if (v->causality == VC_OUTPUT && !isfinite(x)) { /* never with fmi2OK, whatever the state */
            char a[40];
            glue_fmt_double(a, sizeof a, x);
            logf_(inst, fmi2Error, "fmi2GetReal: output %s = %s is not finite (state %s)", v->name, a,
                  state_name(inst->state));
            return fmi2Error;
        }
        value[i] = x;
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[])
{
    size_t i;
    ENTER("fmi2GetInteger", GET_STATES);
    if (bad_arrays(inst, "fmi2GetInteger", vr, nvr, value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        const VarInfo *v = lookup(inst, "fmi2GetInteger", vr[i], VT_INTEGER);
        if (v == NULL) return fmi2Error;
        value[i] = *(const int *)field(inst, v);
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[])
{
    size_t i;
    ENTER("fmi2GetBoolean", GET_STATES);
    if (bad_arrays(inst, "fmi2GetBoolean", vr, nvr, value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        const VarInfo *v = lookup(inst, "fmi2GetBoolean", vr[i], VT_BOOLEAN);
        if (v == NULL) return fmi2Error;
        value[i] = *(const int *)field(inst, v) ? fmi2True : fmi2False;
    }
    return fmi2OK;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[])
{
    size_t i;
    ENTER("fmi2GetString", GET_STATES);
    if (bad_arrays(inst, "fmi2GetString", vr, nvr, value)) return fmi2Error;
    for (i = 0; i < nvr; i++)
        if (lookup(inst, "fmi2GetString", vr[i], VT_STRING) == NULL) return fmi2Error;
    return nvr == 0 ? fmi2OK : fmi2Error; /* no model has String variables */
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[])
{
    size_t i;
    ENTER("fmi2SetReal", SET_STATES);
    if (bad_arrays(inst, "fmi2SetReal", vr, nvr, value)) return fmi2Error;
    for (i = 0; i < nvr; i++) { /* all or nothing: check every value first */
        const VarInfo *v = lookup(inst, "fmi2SetReal", vr[i], VT_REAL);
        if (v == NULL) return fmi2Error;
        if (!settable(inst, "fmi2SetReal", v, value[i])) return fmi2Error;
    }
    for (i = 0; i < nvr; i++) *(double *)field(inst, &MODEL_VARS[vr[i]]) = value[i];
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[])
{
    size_t i;
    ENTER("fmi2SetInteger", SET_STATES);
    if (bad_arrays(inst, "fmi2SetInteger", vr, nvr, value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        const VarInfo *v = lookup(inst, "fmi2SetInteger", vr[i], VT_INTEGER);
        if (v == NULL) return fmi2Error;
        if (!settable(inst, "fmi2SetInteger", v, (double)value[i])) return fmi2Error;
    }
    for (i = 0; i < nvr; i++) *(int *)field(inst, &MODEL_VARS[vr[i]]) = value[i];
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[])
{
    size_t i;
    ENTER("fmi2SetBoolean", SET_STATES);
    if (bad_arrays(inst, "fmi2SetBoolean", vr, nvr, value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        const VarInfo *v = lookup(inst, "fmi2SetBoolean", vr[i], VT_BOOLEAN);
        if (v == NULL) return fmi2Error;
        if (!settable(inst, "fmi2SetBoolean", v, value[i] ? 1.0 : 0.0)) return fmi2Error;
    }
    for (i = 0; i < nvr; i++) *(int *)field(inst, &MODEL_VARS[vr[i]]) = value[i] ? 1 : 0;
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[])
{
    size_t i;
    ENTER("fmi2SetString", SET_STATES);
    if (bad_arrays(inst, "fmi2SetString", vr, nvr, value)) return fmi2Error;
    for (i = 0; i < nvr; i++)
        if (lookup(inst, "fmi2SetString", vr[i], VT_STRING) == NULL) return fmi2Error;
    return nvr == 0 ? fmi2OK : fmi2Error;
}

/* ------------------------------------------------------------ FMU states */

static size_t state_bytes(void) { return glue_state_bytes(); }

static const GlueStateKind STATE_KIND = {STATE_MAGIC, "a nanopos native FMU", "GUID", S_ANY};

/* is this a state of this model and structure?  n = its size in bytes */
static int valid_state(Instance *inst, const char *fn, const unsigned char *bytes, size_t n)
{
    char why[512];
    if (glue_state_refusal(&STATE_KIND, bytes, n, why, sizeof why) == NULL) return 1;
    logf_(inst, fmi2Error, "%s: %s", fn, why);
    return 0;
}

static void fill_state(Instance *inst, unsigned char *bytes)
{
    GlueTimes tm = {inst->state, inst->stop_defined, (int)inst->last_step_status,
                    inst->t_start, inst->t_stop, inst->t_cur};
    glue_fill_state(&STATE_KIND, &tm, inst->model, bytes);
}

/* is p, which should be the address of the importer's fmi2FMUstate variable, one of our live
 * states instead (the state passed where its address belongs)?  Asked of the handle table:
 * nothing is read at p. */
static int is_state_itself(const void *p)
{
    return p != NULL && handle_known(p, HANDLE_STATE);
}

/* the box of FMU state s if this library handed it out and has not freed it, else
   NULL after logging (nothing is read at s) */
static StateBox *known_state(Instance *inst, const char *fn, const void *s)
{
    if (s == NULL) {
        logf_(inst, fmi2Error, "%s: NULL FMU state", fn);
        return NULL;
    }
    if (!handle_known(s, HANDLE_STATE)) {
        logf_(inst, fmi2Error, "%s: %p is not a live FMU state of %s (freed already, of another FMU, "
              "or never handed out)", fn, s, MODEL_INTERFACE.model_name);
        return NULL;
    }
    return (StateBox *)s;
}

/* *slot: NULL (a new state is allocated and entered in the table) or a live state
   of ours to overwrite */
static StateBox *state_slot(Instance *inst, const char *fn, fmi2FMUstate *slot)
{
    StateBox *box;
    if (slot == NULL) {
        logf_(inst, fmi2Error, "%s: NULL pointer for the FMU state", fn);
        return NULL;
    }
    if (is_state_itself(slot)) {
        logf_(inst, fmi2Error, "%s: the FMU state was passed where the address of a variable holding "
              "one belongs (pass &state)", fn);
        return NULL;
    }
    if (*slot != NULL) {
        if (!handle_known(*slot, HANDLE_STATE)) {
            logf_(inst, fmi2Error, "%s: *FMUstate = %p is neither NULL nor a live FMU state of %s", fn,
                  *slot, MODEL_INTERFACE.model_name);
            return NULL;
        }
        return (StateBox *)*slot;
    }
    box = (StateBox *)inst->allocate(1, sizeof(StateBox) + state_bytes());
    if (box == NULL) {
        logf_(inst, fmi2Error, "%s: out of memory", fn);
        return NULL;
    }
    box->free_memory = inst->free_memory;
    handle_add(&box->node, HANDLE_STATE);
    return box;
}

#define STATE_STATES (S_INSTANTIATED | S_INIT | S_STEP_COMPLETE | S_STEP_FAILED | S_TERMINATED | S_ERROR)

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    StateBox *box;
    ENTER("fmi2GetFMUstate", STATE_STATES);
    box = state_slot(inst, "fmi2GetFMUstate", FMUstate);
    if (box == NULL) return fmi2Error;
    fill_state(inst, BOX_BYTES(box));
    *FMUstate = box;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    const StateBox *box;
    const unsigned char *bytes;
    GlueTimes hd;
    ENTER("fmi2SetFMUstate", STATE_STATES);
    box = known_state(inst, "fmi2SetFMUstate", FMUstate);
    if (box == NULL) return fmi2Error;
    bytes = BOX_BYTES(box);
    if (!valid_state(inst, "fmi2SetFMUstate", bytes, state_bytes())) return fmi2Error;
    glue_state_times(bytes, &hd);
    /* FMI 2.0's state machine has no transition for fmi2SetFMUstate: a state restores
       into an instance of its own phase only, except that the running phases restore
       into one another (a state taken before a refused step brings a stepFailed or
       error instance back; the instance takes the state's phase), as in the pythonfmu
       twin (docs/drop-in.md "One error table") */
    if (hd.phase != inst->state &&
        !((hd.phase & (S_STEP_COMPLETE | S_STEP_FAILED)) &&
          (inst->state & (S_STEP_COMPLETE | S_STEP_FAILED | S_ERROR)))) {
        logf_(inst, fmi2Error, "fmi2SetFMUstate: a state taken in state %s, restored in state %s: "
              "another lifecycle phase", state_name(hd.phase), state_name(inst->state));
        return fmi2Error;
    }
    memcpy(inst->model, bytes + sizeof(StateHeader), MODEL_INTERFACE.size);
    inst->state = hd.phase;
    inst->stop_defined = hd.stop_defined;
    inst->last_step_status = (fmi2Status)hd.last_step_status;
    inst->t_start = hd.t_start;
    inst->t_stop = hd.t_stop;
    inst->t_cur = hd.t_cur;
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    StateBox *box;
    ENTER("fmi2FreeFMUstate", STATE_STATES);
    if (FMUstate == NULL) {
        logf_(inst, fmi2Error, "fmi2FreeFMUstate: NULL pointer for the FMU state");
        return fmi2Error;
    }
    if (is_state_itself(FMUstate)) { /* the state passed, not its address: refuse, free nothing */
        logf_(inst, fmi2Error, "fmi2FreeFMUstate: the FMU state was passed where the address of a "
              "variable holding one belongs (pass &state); nothing freed");
        return fmi2Error;
    }
    if (*FMUstate == NULL) return fmi2OK;
    if (!handle_remove(*FMUstate, HANDLE_STATE)) {
        logf_(inst, fmi2Error, "fmi2FreeFMUstate: %p is not a live FMU state of %s (freed already, of "
              "another FMU, or never handed out)", *FMUstate, MODEL_INTERFACE.model_name);
        return fmi2Error;
    }
    box = (StateBox *)*FMUstate;
    box->free_memory(box); /* the allocating instance's callback: it may be freed by now */
    *FMUstate = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    const StateBox *box;
    ENTER("fmi2SerializedFMUstateSize", STATE_STATES);
    if (size == NULL) {
        logf_(inst, fmi2Error, "fmi2SerializedFMUstateSize: NULL size pointer");
        return fmi2Error;
    }
    box = known_state(inst, "fmi2SerializedFMUstateSize", FMUstate);
    if (box == NULL || !valid_state(inst, "fmi2SerializedFMUstateSize", BOX_BYTES(box), state_bytes()))
        return fmi2Error;
    *size = state_bytes();
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size)
{
    const StateBox *box;
    ENTER("fmi2SerializeFMUstate", STATE_STATES);
    box = known_state(inst, "fmi2SerializeFMUstate", FMUstate);
    if (box == NULL || !valid_state(inst, "fmi2SerializeFMUstate", BOX_BYTES(box), state_bytes()))
        return fmi2Error;
    if (serializedState == NULL || size != state_bytes()) {
        logf_(inst, fmi2Error, "fmi2SerializeFMUstate: a buffer of %lu bytes is needed, got %lu%s",
              (unsigned long)state_bytes(), (unsigned long)size, serializedState ? "" : " (NULL)");
        return fmi2Error;
    }
    memcpy(serializedState, BOX_BYTES(box), size);
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    StateBox *box;
    ENTER("fmi2DeSerializeFMUstate", STATE_STATES);
    if (!valid_state(inst, "fmi2DeSerializeFMUstate", (const unsigned char *)serializedState, size))
        return fmi2Error;
    box = state_slot(inst, "fmi2DeSerializeFMUstate", FMUstate);
    if (box == NULL) return fmi2Error;
    memcpy(BOX_BYTES(box), serializedState, size);
    *FMUstate = box;
    return fmi2OK;
}

/* ------------------------------------------------- not supported (by design) */

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    ENTER("fmi2GetDirectionalDerivative", S_ANY);
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    logf_(inst, fmi2Error, "fmi2GetDirectionalDerivative: not supported "
          "(providesDirectionalDerivative = false)");
    return fmi2Error;
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    ENTER("fmi2SetRealInputDerivatives", S_ANY);
    (void)vr; (void)nvr; (void)order; (void)value;
    logf_(inst, fmi2Error, "fmi2SetRealInputDerivatives: not supported (canInterpolateInputs = false)");
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    ENTER("fmi2GetRealOutputDerivatives", S_ANY);
    (void)vr; (void)nvr; (void)order; (void)value;
    logf_(inst, fmi2Error, "fmi2GetRealOutputDerivatives: not supported (maxOutputDerivativeOrder = 0)");
    return fmi2Error;
}

/* ---------------------------------------------------------------- stepping */

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    const double t = currentCommunicationPoint, h = communicationStepSize;
    char why[512];
    int rc;
    Instance *inst = as_instance(c);
    (void)noSetFMUStatePriorToCurrentPoint;
    if (inst == NULL) return fmi2Error;
    /* every refused step is an fmi2Discard with everything untouched, as in the pythonfmu
       twin (docs/drop-in.md "One error table"): outside stepComplete the state stays,
       from stepComplete the instance goes to stepFailed (FMI 2.0) */
    if (inst->state != S_STEP_COMPLETE) {
        logf_(inst, fmi2Discard, "fmi2DoStep: not allowed in state %s (allowed in: step complete)",
              state_name(inst->state));
        return fmi2Discard;
    }
    rc = glue_step(inst->model, t, h, inst->t_cur, &inst->log, why, sizeof why);
    if (rc != GLUE_OK) {
        fmi2Status st = rc == GLUE_DISCARD ? fmi2Discard : fmi2Error;
        logf_(inst, st, "fmi2DoStep: %s", why);
        inst->state = rc == GLUE_DISCARD ? S_STEP_FAILED : S_ERROR;
        inst->last_step_status = st;
        return st;
    }
    inst->t_cur = t + h;
    inst->last_step_status = fmi2OK;
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    Instance *inst = as_instance(c);
    if (inst == NULL) return fmi2Error;
    logf_(inst, fmi2Error, "fmi2CancelStep: not allowed in state %s (no asynchronous step is ever in "
          "progress)", state_name(inst->state));
    return fmi2Error;
}

#define STATUS_STATES (S_STEP_COMPLETE | S_STEP_FAILED | S_TERMINATED)

static int status_kind_ok(Instance *inst, const char *fn, fmi2StatusKind s, const void *value)
{
    if (value == NULL) {
        logf_(inst, fmi2Error, "%s: NULL value pointer", fn);
        return 0;
    }
    if ((int)s < (int)fmi2DoStepStatus || (int)s > (int)fmi2Terminated) {
        logf_(inst, fmi2Error, "%s: unknown status kind %d", fn, (int)s);
        return 0;
    }
    return 1;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    ENTER("fmi2GetStatus", STATUS_STATES);
    if (!status_kind_ok(inst, "fmi2GetStatus", s, value)) return fmi2Error;
    if (s == fmi2DoStepStatus) {
        *value = inst->last_step_status;
        return fmi2OK;
    }
    logf_(inst, fmi2Discard, "fmi2GetStatus: status kind %d is not an fmi2Status of this FMU", (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    ENTER("fmi2GetRealStatus", STATUS_STATES);
    if (!status_kind_ok(inst, "fmi2GetRealStatus", s, value)) return fmi2Error;
    if (s == fmi2LastSuccessfulTime) {
        *value = inst->t_cur;
        return fmi2OK;
    }
    logf_(inst, fmi2Discard, "fmi2GetRealStatus: status kind %d is not a Real status", (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    ENTER("fmi2GetIntegerStatus", STATUS_STATES);
    if (!status_kind_ok(inst, "fmi2GetIntegerStatus", s, value)) return fmi2Error;
    logf_(inst, fmi2Discard, "fmi2GetIntegerStatus: status kind %d is not an Integer status", (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    ENTER("fmi2GetBooleanStatus", STATUS_STATES);
    if (!status_kind_ok(inst, "fmi2GetBooleanStatus", s, value)) return fmi2Error;
    if (s == fmi2Terminated) {
        *value = fmi2False; /* the slave never asks to end the simulation */
        return fmi2OK;
    }
    logf_(inst, fmi2Discard, "fmi2GetBooleanStatus: status kind %d is not a Boolean status", (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    ENTER("fmi2GetStringStatus", STATUS_STATES);
    if (!status_kind_ok(inst, "fmi2GetStringStatus", s, value)) return fmi2Error;
    logf_(inst, fmi2Discard, "fmi2GetStringStatus: no pending asynchronous step (status kind %d)", (int)s);
    return fmi2Discard;
}
