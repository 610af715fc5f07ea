/* The FMI 3.0 Co-Simulation entry points of every native nanopos FMU.
 *
 * The FMI 3.0 twin of fmi2_glue.c: the same model (MODEL_INTERFACE, model.h) and the
 * same generated variable table (MODEL_VARS, vartable.h), compiled into a second
 * binary (build/fmus/fmi3/<Model>.fmu).  It owns
 *   - the FMI 3.0 state machine of Co-Simulation (FMI 3.0, 4.2): instantiated,
 *     initialization mode, step mode (event mode only when the importer asks for it
 *     with eventModeUsed: the models have no events, so it is passed straight
 *     through), terminated; every call checks the state it is allowed in and
 *     answers fmi3Error otherwise, naming the call and the state; a refused call
 *     changes nothing, so the instance stays usable;
 *   - memory: FMI 3.0 has no memory callbacks, so the instance, its name, the model
 *     and every FMU state come from calloc and go back to free (no globals, no
 *     static mutable state);
 *   - value references: fmi3Get/SetFloat64, Int32 and Boolean through the table
 *     (Real, Integer and Boolean of the declaration), the independent variable
 *     time one past the table; nValues must equal nValueReferences (every
 *     variable is a scalar); every other type's functions answer fmi3OK for no
 *     value reference and fmi3Error naming the variable's type otherwise;
 *   - the step: the same checks and answers as fmi2DoStep (t must be the end of
 *     the last step, non-finite Real inputs answer fmi3Discard with the state
 *     untouched, no Real output is ever non-finite after an fmi3OK), with
 *     lastSuccessfulTime the end of the step (its start after a discard);
 *   - FMU states: the header of fmi2_glue.c with its own magic (a state of the
 *     FMI 2.0 twin is refused) followed by a byte copy of the model struct;
 *   - logging: every refusal through the importer's logMessage callback with the
 *     call, the variable and the value (errors and discards always, the rest with
 *     debug logging on and its category enabled, as the FMI 2.0 twin).
 * The messages are the FMI 2.0 twin's with the fmi3 function names: what does not depend
 * on the FMI version is written once, in glue_common.c (the declared checks of the
 * parameters, applied at fmi3ExitInitializationMode as at fmi2ExitInitializationMode;
 * the printing of values; the log filter; the FMU state's header and validation; the
 * checks and model call of a step).
 */
#include "fmu_visibility.h" /* first: only the fmi3* functions (FMI3_EXPORT) are exported */
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3.h"
#include "glue_common.h"
#include "model.h"
#include "vartable.h"

extern const ModelInterface MODEL_INTERFACE;

#define INSTANCE_MAGIC 0x4e504633u /* "NPF3" */
#define STATE_MAGIC "NPFMU3S1"

/* lifecycle states of FMI 3.0 Co-Simulation; S_STEP_FAILED is step mode after an
 * fmi3Discard of fmi3DoStep (as the FMI 2.0 twin: read, terminate, restore a state or
 * reset; no further step) */
enum {
    S_INSTANTIATED = 1 << 0,
    S_INIT = 1 << 1,
    S_STEP = 1 << 2,
    S_STEP_FAILED = 1 << 3,
    S_TERMINATED = 1 << 4,
    S_ERROR = 1 << 5,
    S_EVENT = 1 << 6
};
#define S_ANY (S_INSTANTIATED | S_INIT | S_STEP | S_STEP_FAILED | S_TERMINATED | S_ERROR | S_EVENT)

typedef struct Instance {
    unsigned int magic;
    int state;
    char *name;
    fmi3LogMessageCallback log_message;
    fmi3InstanceEnvironment env;
    int logging_on;
    int categories;
    int event_mode_used;
    double t_start, t_stop, t_cur;
    int stop_defined;
    fmi3Status last_step_status;
    ModelLog log;
    void *model; /* MODEL_INTERFACE.size bytes, starting with the <Model>Vars struct */
} Instance;

/* the value reference of the independent variable time (one past the table) */
#define VR_TIME ((fmi3ValueReference)MODEL_N_VARS)

/* ---------------------------------------------------------------- helpers */

static const char *state_name(int s)
{
    switch (s) {
    case S_INSTANTIATED: return "instantiated";
    case S_INIT: return "initialization mode";
    case S_STEP: return "step mode";
    case S_STEP_FAILED: return "step mode after fmi3Discard";
    case S_TERMINATED: return "terminated";
    case S_ERROR: return "error";
    case S_EVENT: return "event mode";
    default: return "unknown";
    }
}

/* the FMI 3.0 type of a table row */
static const char *type_name(VarType t)
{
    switch (t) {
    case VT_REAL: return "Float64";
    case VT_INTEGER: return "Int32";
    case VT_BOOLEAN: return "Boolean";
    default: return "String";
    }
}

static void vlog(Instance *inst, fmi3Status status, const char *fmt, va_list ap)
{
    char msg[1024];
    const char *cat_name;
    if (inst->log_message == NULL) return;
    if (!glue_log_wanted((int)status, inst->logging_on, inst->categories, &cat_name)) return;
    vsnprintf(msg, sizeof msg, fmt, ap);
    /* FMI 3.0's logMessage takes the message as it is (no format, no varargs) */
    inst->log_message(inst->env, status, cat_name, msg);
}

static void logf_(Instance *inst, fmi3Status status, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;

static void logf_(Instance *inst, fmi3Status status, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vlog(inst, status, fmt, ap);
    va_end(ap);
}

static void model_write(void *ctx, int level, const char *message)
{
    Instance *inst = (Instance *)ctx;
    fmi3Status st = (fmi3Status)glue_status_of_level(level);
    logf_(inst, st, "%s", message);
}

static Instance *as_instance(fmi3Instance c)
{
    Instance *inst = (Instance *)c;
    if (inst == NULL || inst->magic != INSTANCE_MAGIC) return NULL;
    return inst;
}

static int allowed(Instance *inst, const char *fn, int states)
{
    if (inst->state & states) return 1;
    logf_(inst, fmi3Error, "%s: not allowed in state %s", fn, state_name(inst->state));
    return 0;
}

#define ENTER(fn, states)                                         \
    Instance *inst = as_instance(instance);                       \
    if (inst == NULL) return fmi3Error;                           \
    if (!allowed(inst, fn, states)) return fmi3Error

static void *field(Instance *inst, const VarInfo *v) { return glue_field(inst->model, v); }

/* the table row of value reference vr, or NULL after logging (`type`: what the call
 * reads or writes, as an FMI 3.0 type name) */
static const VarInfo *lookup(Instance *inst, const char *fn, fmi3ValueReference vr, const char *type)
{
    const VarInfo *v;
    if (vr == VR_TIME) {
        if (strcmp(type, "Float64") == 0)
            logf_(inst, fmi3Error, "%s: value reference %u (time) is the independent variable: not "
                  "settable", fn, (unsigned)vr);
        else
            logf_(inst, fmi3Error, "%s: value reference %u (time) is a Float64 variable, not %s", fn,
                  (unsigned)vr, type);
        return NULL;
    }
    if (vr >= MODEL_N_VARS || MODEL_VARS[vr].vr != vr) {
        logf_(inst, fmi3Error, "%s: unknown value reference %u", fn, (unsigned)vr);
        return NULL;
    }
    v = &MODEL_VARS[vr];
    if (strcmp(type_name(v->type), type) != 0) {
        logf_(inst, fmi3Error, "%s: value reference %u (%s) is a %s variable, not %s", fn, (unsigned)vr,
              v->name, type_name(v->type), type);
        return NULL;
    }
    return v;
}

/* may variable v be set to x now?  Logs the refusal. */
static int settable(Instance *inst, const char *fn, const VarInfo *v, double x)
{
    char why[512];
    if (glue_set_refusal(v, x, (inst->state & (S_STEP | S_EVENT)) != 0, why, sizeof why) == NULL) return 1;
    logf_(inst, fmi3Error, "%s: %s", fn, why);
    return 0;
}

#define GET_STATES (S_INIT | S_STEP | S_STEP_FAILED | S_TERMINATED | S_ERROR | S_EVENT)
#define SET_STATES (S_INSTANTIATED | S_INIT | S_STEP | S_EVENT)

/* NULL arrays, or nValues that is not nValueReferences: logs and answers 1 */
static int bad_arrays(Instance *inst, const char *fn, const void *vr, size_t nvr, const void *value,
                      size_t n_values)
{
    if (nvr > 0 && (vr == NULL || value == NULL)) {
        logf_(inst, fmi3Error, "%s: NULL value reference or value array for %lu variables", fn,
              (unsigned long)nvr);
        return 1;
    }
    if (n_values != nvr) {
        logf_(inst, fmi3Error, "%s: nValues = %lu must equal nValueReferences = %lu (every variable "
              "is a scalar)", fn, (unsigned long)n_values, (unsigned long)nvr);
        return 1;
    }
    return 0;
}

/* ------------------------------------------------------ common functions */

const char *fmi3GetVersion(void) { return "3.0"; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[])
{
    char why[256];
    int mask;
    ENTER("fmi3SetDebugLogging", S_ANY);
    if (glue_log_categories(nCategories, categories, &mask, why, sizeof why) != NULL) {
        logf_(inst, fmi3Error, "fmi3SetDebugLogging: %s", why);
        return fmi3Error;
    }
    inst->logging_on = loggingOn ? 1 : 0;
    inst->categories = mask;
    return fmi3OK;
}

/* an instance that logs through logMessage before anything is allocated */
static void stack_instance(Instance *tmp, fmi3String name, fmi3InstanceEnvironment env,
                           fmi3LogMessageCallback log_message)
{
    memset(tmp, 0, sizeof *tmp);
    tmp->name = (char *)(name ? name : "");
    tmp->log_message = log_message;
    tmp->env = env;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage)
{
    Instance tmp;
    (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    stack_instance(&tmp, instanceName, instanceEnvironment, logMessage);
    logf_(&tmp, fmi3Error, "fmi3InstantiateModelExchange: not supported (%s is Co-Simulation only)",
          MODEL_INTERFACE.model_name);
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible,
                                               fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage,
                                               fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption)
{
    Instance tmp;
    (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    stack_instance(&tmp, instanceName, instanceEnvironment, logMessage);
    logf_(&tmp, fmi3Error, "fmi3InstantiateScheduledExecution: not supported (%s is Co-Simulation only)",
          MODEL_INTERFACE.model_name);
    return NULL;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible,
                                         fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate)
{
    Instance tmp, *inst;
    const char *name = instanceName ? instanceName : "";
    size_t len = strlen(name);
    (void)resourcePath; /* the native models need no resources */
    (void)visible;
    (void)earlyReturnAllowed; /* the FMU never returns early */
    (void)intermediateUpdate; /* providesIntermediateUpdate = false: never called */
    stack_instance(&tmp, name, instanceEnvironment, logMessage);
    if (instantiationToken == NULL || strcmp(instantiationToken, MODEL_GUID) != 0) {
        logf_(&tmp, fmi3Error, "fmi3InstantiateCoSimulation: instantiationToken %s does not match %s's %s",
              instantiationToken ? instantiationToken : "NULL", MODEL_INTERFACE.model_name, MODEL_GUID);
        return NULL;
    }
    if (nRequiredIntermediateVariables > 0) {
        logf_(&tmp, fmi3Error, "fmi3InstantiateCoSimulation: %lu required intermediate variables: "
              "none can be provided (providesIntermediateUpdate = false)",
              (unsigned long)nRequiredIntermediateVariables);
        (void)requiredIntermediateVariables;
        return NULL;
    }
    if (MODEL_INTERFACE.size < MODEL_VARS_SIZE) {
        logf_(&tmp, fmi3Error, "fmi3InstantiateCoSimulation: model struct smaller than its variables");
        return NULL;
    }
    inst = (Instance *)calloc(1, sizeof(Instance));
    if (inst == NULL) {
        logf_(&tmp, fmi3Error, "fmi3InstantiateCoSimulation: out of memory");
        return NULL;
    }
    inst->name = (char *)calloc(len + 1, 1);
    inst->model = calloc(1, MODEL_INTERFACE.size);
    if (inst->name == NULL || inst->model == NULL) {
        logf_(&tmp, fmi3Error, "fmi3InstantiateCoSimulation: out of memory");
        free(inst->name);
        free(inst->model);
        free(inst);
        return NULL;
    }
    memcpy(inst->name, name, len + 1);
    inst->magic = INSTANCE_MAGIC;
    inst->log_message = logMessage;
    inst->env = instanceEnvironment;
    inst->logging_on = loggingOn ? 1 : 0;
    inst->categories = CAT_ALL;
    inst->event_mode_used = eventModeUsed ? 1 : 0;
    inst->log.write = model_write;
    inst->log.ctx = inst;
    inst->state = S_INSTANTIATED;
    inst->last_step_status = fmi3OK;
    MODEL_INTERFACE.set_defaults(inst->model);
    return inst;
}

void fmi3FreeInstance(fmi3Instance instance)
{
    Instance *inst = as_instance(instance);
    if (inst == NULL) return;
    inst->magic = 0;
    free(inst->model);
    free(inst->name);
    free(inst);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    char a[40], b[40];
    ENTER("fmi3EnterInitializationMode", S_INSTANTIATED);
    (void)toleranceDefined; /* the models are exact per step: no tolerance */
    (void)tolerance;
    glue_fmt_double(a, sizeof a, startTime);
    if (!isfinite(startTime)) {
        logf_(inst, fmi3Error, "fmi3EnterInitializationMode: startTime = %s is not finite", a);
        return fmi3Error;
    }
    if (stopTimeDefined && !(isfinite(stopTime) && stopTime >= startTime)) {
        glue_fmt_double(b, sizeof b, stopTime);
        logf_(inst, fmi3Error, "fmi3EnterInitializationMode: stopTime = %s must be finite and >= "
              "startTime = %s", b, a);
        return fmi3Error;
    }
    inst->t_start = inst->t_cur = startTime;
    inst->stop_defined = stopTimeDefined ? 1 : 0;
    inst->t_stop = stopTimeDefined ? stopTime : 0.0;
    inst->state = S_INIT;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance)
{
    char why[512];
    ENTER("fmi3ExitInitializationMode", S_INIT);
    if (glue_initialize(inst->model, inst->t_start, &inst->log, "fmi3Reset", why, sizeof why) != NULL) {
        logf_(inst, fmi3Error, "fmi3ExitInitializationMode: %s", why);
        inst->state = S_ERROR;
        return fmi3Error;
    }
    inst->t_cur = inst->t_start;
    /* with eventModeUsed the importer expects event mode first (FMI 3.0, 4.2.2) */
    inst->state = inst->event_mode_used ? S_EVENT : S_STEP;
    return fmi3OK;
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance)
{
    ENTER("fmi3EnterEventMode", S_STEP);
    if (!inst->event_mode_used) {
        logf_(inst, fmi3Error, "fmi3EnterEventMode: not allowed: the instance was created with "
              "eventModeUsed = false");
        return fmi3Error;
    }
    inst->state = S_EVENT;
    return fmi3OK;
}

fmi3Status fmi3EnterStepMode(fmi3Instance instance)
{
    ENTER("fmi3EnterStepMode", S_EVENT);
    inst->state = S_STEP;
    return fmi3OK;
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime)
{
    ENTER("fmi3UpdateDiscreteStates", S_EVENT);
    /* the models have no events: nothing to update, no next event */
    if (discreteStatesNeedUpdate) *discreteStatesNeedUpdate = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (nominalsOfContinuousStatesChanged) *nominalsOfContinuousStatesChanged = fmi3False;
    if (valuesOfContinuousStatesChanged) *valuesOfContinuousStatesChanged = fmi3False;
    if (nextEventTimeDefined) *nextEventTimeDefined = fmi3False;
    if (nextEventTime) *nextEventTime = 0.0;
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance instance)
{
    ENTER("fmi3Terminate", S_STEP | S_STEP_FAILED | S_EVENT);
    inst->state = S_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance)
{
    ENTER("fmi3Reset", S_ANY);
    MODEL_INTERFACE.set_defaults(inst->model);
    inst->t_start = inst->t_cur = inst->t_stop = 0.0;
    inst->stop_defined = 0;
    inst->last_step_status = fmi3OK;
    inst->state = S_INSTANTIATED;
    return fmi3OK;
}

/* ------------------------------------------------------ get / set values */

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Float64 values[], size_t nValues)
{
    size_t i;
    ENTER("fmi3GetFloat64", GET_STATES);
    if (bad_arrays(inst, "fmi3GetFloat64", valueReferences, nValueReferences, values, nValues))
        return fmi3Error;
    for (i = 0; i < nValueReferences; i++) { /* all or nothing: check every reference first */
        if (valueReferences[i] == VR_TIME) continue;
        if (lookup(inst, "fmi3GetFloat64", valueReferences[i], "Float64") == NULL) return fmi3Error;
    }
    for (i = 0; i < nValueReferences; i++)
        values[i] = valueReferences[i] == VR_TIME ? inst->t_cur
                                                  : *(const double *)field(inst, &MODEL_VARS[valueReferences[i]]);
    return fmi3OK;
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Int32 values[], size_t nValues)
{
    size_t i;
    ENTER("fmi3GetInt32", GET_STATES);
    if (bad_arrays(inst, "fmi3GetInt32", valueReferences, nValueReferences, values, nValues))
        return fmi3Error;
    for (i = 0; i < nValueReferences; i++)
        if (lookup(inst, "fmi3GetInt32", valueReferences[i], "Int32") == NULL) return fmi3Error;
    for (i = 0; i < nValueReferences; i++)
        values[i] = (fmi3Int32) * (const int *)field(inst, &MODEL_VARS[valueReferences[i]]);
    return fmi3OK;
}

fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Boolean values[], size_t nValues)
{
    size_t i;
    ENTER("fmi3GetBoolean", GET_STATES);
    if (bad_arrays(inst, "fmi3GetBoolean", valueReferences, nValueReferences, values, nValues))
        return fmi3Error;
    for (i = 0; i < nValueReferences; i++)
        if (lookup(inst, "fmi3GetBoolean", valueReferences[i], "Boolean") == NULL) return fmi3Error;
    for (i = 0; i < nValueReferences; i++)
        values[i] = *(const int *)field(inst, &MODEL_VARS[valueReferences[i]]) ? fmi3True : fmi3False;
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Float64 values[], size_t nValues)
{
    size_t i;
    ENTER("fmi3SetFloat64", SET_STATES);
    if (bad_arrays(inst, "fmi3SetFloat64", valueReferences, nValueReferences, values, nValues))
        return fmi3Error;
    for (i = 0; i < nValueReferences; i++) {
        const VarInfo *v = lookup(inst, "fmi3SetFloat64", valueReferences[i], "Float64");
        if (v == NULL) return fmi3Error;
        if (!settable(inst, "fmi3SetFloat64", v, values[i])) return fmi3Error;
    }
    for (i = 0; i < nValueReferences; i++) *(double *)field(inst, &MODEL_VARS[valueReferences[i]]) = values[i];
    return fmi3OK;
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Int32 values[], size_t nValues)
{
    size_t i;
    ENTER("fmi3SetInt32", SET_STATES);
    if (bad_arrays(inst, "fmi3SetInt32", valueReferences, nValueReferences, values, nValues))
        return fmi3Error;
    for (i = 0; i < nValueReferences; i++) {
        const VarInfo *v = lookup(inst, "fmi3SetInt32", valueReferences[i], "Int32");
        if (v == NULL) return fmi3Error;
        if (!settable(inst, "fmi3SetInt32", v, (double)values[i])) return fmi3Error;
    }
    for (i = 0; i < nValueReferences; i++) *(int *)field(inst, &MODEL_VARS[valueReferences[i]]) = values[i];
    return fmi3OK;
}

fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Boolean values[], size_t nValues)
{
    size_t i;
    ENTER("fmi3SetBoolean", SET_STATES);
    if (bad_arrays(inst, "fmi3SetBoolean", valueReferences, nValueReferences, values, nValues))
        return fmi3Error;
    for (i = 0; i < nValueReferences; i++) {
        const VarInfo *v = lookup(inst, "fmi3SetBoolean", valueReferences[i], "Boolean");
        if (v == NULL) return fmi3Error;
        if (!settable(inst, "fmi3SetBoolean", v, values[i] ? 1.0 : 0.0)) return fmi3Error;
    }
    for (i = 0; i < nValueReferences; i++)
        *(int *)field(inst, &MODEL_VARS[valueReferences[i]]) = values[i] ? 1 : 0;
    return fmi3OK;
}

/* the types no model has: fmi3OK for no variable, else fmi3Error naming the variable's type */
static fmi3Status no_variables_of(Instance *inst, const char *fn, const char *type,
                                  const fmi3ValueReference vr[], size_t nvr, int values_null,
                                  size_t n_values, int check_n_values)
{
    size_t i;
    if (nvr > 0 && (vr == NULL || values_null)) {
        logf_(inst, fmi3Error, "%s: NULL value reference or value array for %lu variables", fn,
              (unsigned long)nvr);
        return fmi3Error;
    }
    if (check_n_values && n_values != nvr) {
        logf_(inst, fmi3Error, "%s: nValues = %lu must equal nValueReferences = %lu (every variable "
              "is a scalar)", fn, (unsigned long)n_values, (unsigned long)nvr);
        return fmi3Error;
    }
    for (i = 0; i < nvr; i++) {
        if (vr[i] == VR_TIME) {
            logf_(inst, fmi3Error, "%s: value reference %u (time) is a Float64 variable, not %s", fn,
                  (unsigned)vr[i], type);
            return fmi3Error;
        }
        if (lookup(inst, fn, vr[i], type) == NULL) return fmi3Error;
    }
    return fmi3OK;
}

#define NO_GETSET(T, N)                                                                               \
    fmi3Status fmi3Get##N(fmi3Instance instance, const fmi3ValueReference valueReferences[],          \
                          size_t nValueReferences, T values[], size_t nValues)                        \
    {                                                                                                 \
        ENTER("fmi3Get" #N, GET_STATES);                                                              \
        return no_variables_of(inst, "fmi3Get" #N, #N, valueReferences, nValueReferences,             \
                               values == NULL, nValues, 1);                                           \
    }                                                                                                 \
    fmi3Status fmi3Set##N(fmi3Instance instance, const fmi3ValueReference valueReferences[],          \
                          size_t nValueReferences, const T values[], size_t nValues)                  \
    {                                                                                                 \
        ENTER("fmi3Set" #N, SET_STATES);                                                              \
        return no_variables_of(inst, "fmi3Set" #N, #N, valueReferences, nValueReferences,             \
                               values == NULL, nValues, 1);                                           \
    }
NO_GETSET(fmi3Float32, Float32)
NO_GETSET(fmi3Int8, Int8)
NO_GETSET(fmi3UInt8, UInt8)
NO_GETSET(fmi3Int16, Int16)
NO_GETSET(fmi3UInt16, UInt16)
NO_GETSET(fmi3UInt32, UInt32)
NO_GETSET(fmi3Int64, Int64)
NO_GETSET(fmi3UInt64, UInt64)
NO_GETSET(fmi3String, String)
#undef NO_GETSET

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, size_t valueSizes[], fmi3Binary values[], size_t nValues)
{
    ENTER("fmi3GetBinary", GET_STATES);
    return no_variables_of(inst, "fmi3GetBinary", "Binary", valueReferences, nValueReferences,
                           values == NULL || valueSizes == NULL, nValues, 1);
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, const size_t valueSizes[], const fmi3Binary values[],
                         size_t nValues)
{
    ENTER("fmi3SetBinary", SET_STATES);
    return no_variables_of(inst, "fmi3SetBinary", "Binary", valueReferences, nValueReferences,
                           values == NULL || valueSizes == NULL, nValues, 1);
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Clock values[])
{
    ENTER("fmi3GetClock", GET_STATES);
    return no_variables_of(inst, "fmi3GetClock", "Clock", valueReferences, nValueReferences,
                           values == NULL, 0, 0);
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Clock values[])
{
    ENTER("fmi3SetClock", SET_STATES);
    return no_variables_of(inst, "fmi3SetClock", "Clock", valueReferences, nValueReferences,
                           values == NULL, 0, 0);
}

/* ------------------------------------------------- variable dependencies */

/* the ModelStructure: every output depends on no input (the outputs change in
 * fmi3DoStep only, never when an input is set: no direct feedthrough) */
static int is_output(fmi3ValueReference vr)
{
    return vr < MODEL_N_VARS && MODEL_VARS[vr].causality == VC_OUTPUT;
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t *nDependencies)
{
    ENTER("fmi3GetNumberOfVariableDependencies", GET_STATES);
    if (nDependencies == NULL) {
        logf_(inst, fmi3Error, "fmi3GetNumberOfVariableDependencies: NULL nDependencies pointer");
        return fmi3Error;
    }
    if (!is_output(valueReference)) {
        logf_(inst, fmi3Error, "fmi3GetNumberOfVariableDependencies: value reference %u is not an output "
              "(the only unknowns of the ModelStructure)", (unsigned)valueReference);
        return fmi3Error;
    }
    *nDependencies = 0;
    return fmi3OK;
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[], size_t nDependencies)
{
    ENTER("fmi3GetVariableDependencies", GET_STATES);
    (void)elementIndicesOfDependent; (void)independents; (void)elementIndicesOfIndependents;
    (void)dependencyKinds;
    if (!is_output(dependent)) {
        logf_(inst, fmi3Error, "fmi3GetVariableDependencies: value reference %u is not an output "
              "(the only unknowns of the ModelStructure)", (unsigned)dependent);
        return fmi3Error;
    }
    if (nDependencies != 0) {
        logf_(inst, fmi3Error, "fmi3GetVariableDependencies: nDependencies = %lu, but output %s depends "
              "on no variable (fmi3GetNumberOfVariableDependencies answers 0)", (unsigned long)nDependencies,
              MODEL_VARS[dependent].name);
        return fmi3Error;
    }
    return fmi3OK;
}

/* ------------------------------------------------------------ FMU states */

static size_t state_bytes(void) { return glue_state_bytes(); }

static const GlueStateKind STATE_KIND = {STATE_MAGIC, "a nanopos native FMI 3.0 FMU", "token", S_ANY};

/* is this a state of this model and structure?  n = its size in bytes */
static int valid_state(Instance *inst, const char *fn, const unsigned char *bytes, size_t n)
{
    char why[512];
    if (glue_state_refusal(&STATE_KIND, bytes, n, why, sizeof why) == NULL) return 1;
    logf_(inst, fmi3Error, "%s: %s", fn, why);
    return 0;
}

static void fill_state(Instance *inst, unsigned char *bytes)
{
    GlueTimes tm = {inst->state, inst->stop_defined, (int)inst->last_step_status,
                    inst->t_start, inst->t_stop, inst->t_cur};
    glue_fill_state(&STATE_KIND, &tm, inst->model, bytes);
}

/* does p, which should be the address of the importer's fmi3FMUState variable, point at one
 * of our states instead (the state passed where its address belongs)?  Reading the
 * 8 bytes a 64-bit pointer variable holds is valid either way. */
static int is_state_itself(const void *p)
{
    return sizeof(void *) >= 8 && p != NULL && memcmp(p, STATE_MAGIC, 8) == 0;
}

static unsigned char *state_slot(Instance *inst, const char *fn, fmi3FMUState *slot)
{
    unsigned char *bytes;
    if (slot == NULL) {
        logf_(inst, fmi3Error, "%s: NULL pointer for the FMU state", fn);
        return NULL;
    }
    if (is_state_itself(slot)) {
        logf_(inst, fmi3Error, "%s: the FMU state was passed where the address of a variable holding "
              "one belongs (pass &state)", fn);
        return NULL;
    }
    if (*slot != NULL) {
        bytes = (unsigned char *)*slot;
        if (memcmp(bytes, STATE_MAGIC, 8) != 0 ||
            strncmp(((StateHeader *)(void *)bytes)->model, MODEL_INTERFACE.model_name, 47) != 0 ||
            ((StateHeader *)(void *)bytes)->model_size != MODEL_INTERFACE.size) {
            logf_(inst, fmi3Error, "%s: *FMUState is neither NULL nor an FMU state of %s", fn,
                  MODEL_INTERFACE.model_name);
            return NULL;
        }
        return bytes;
    }
    bytes = (unsigned char *)calloc(1, state_bytes());
    if (bytes == NULL) logf_(inst, fmi3Error, "%s: out of memory", fn);
    return bytes;
}

#define STATE_STATES S_ANY

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    unsigned char *bytes;
    ENTER("fmi3GetFMUState", STATE_STATES);
    bytes = state_slot(inst, "fmi3GetFMUState", FMUState);
    if (bytes == NULL) return fmi3Error;
    fill_state(inst, bytes);
    *FMUState = bytes;
    return fmi3OK;
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState)
{
    const unsigned char *bytes = (const unsigned char *)FMUState;
    GlueTimes hd;
    ENTER("fmi3SetFMUState", STATE_STATES);
    if (!valid_state(inst, "fmi3SetFMUState", bytes, bytes ? state_bytes() : 0)) return fmi3Error;
    glue_state_times(bytes, &hd);
    /* as the FMI 2.0 twin: the whole FMU state, its lifecycle phase included (event mode
       becomes step mode for an instance created without eventModeUsed) */
    memcpy(inst->model, bytes + sizeof(StateHeader), MODEL_INTERFACE.size);
    inst->state = hd.phase;
    if (inst->state == S_EVENT && !inst->event_mode_used) inst->state = S_STEP;
    inst->stop_defined = hd.stop_defined;
    inst->last_step_status = (fmi3Status)hd.last_step_status;
    inst->t_start = hd.t_start;
    inst->t_stop = hd.t_stop;
    inst->t_cur = hd.t_cur;
    return fmi3OK;
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    ENTER("fmi3FreeFMUState", STATE_STATES);
    if (FMUState == NULL) {
        logf_(inst, fmi3Error, "fmi3FreeFMUState: NULL pointer for the FMU state");
        return fmi3Error;
    }
    if (is_state_itself(FMUState)) { /* the state passed, not its address: refuse, free nothing */
        logf_(inst, fmi3Error, "fmi3FreeFMUState: the FMU state was passed where the address of a "
              "variable holding one belongs (pass &state); nothing freed");
        return fmi3Error;
    }
    if (*FMUState == NULL) return fmi3OK;
    if (memcmp(*FMUState, STATE_MAGIC, 8) != 0) {
        logf_(inst, fmi3Error, "fmi3FreeFMUState: not an FMU state of a nanopos native FMI 3.0 FMU");
        return fmi3Error;
    }
    memset(*FMUState, 0, 8);
    free(*FMUState);
    *FMUState = NULL;
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size)
{
    ENTER("fmi3SerializedFMUStateSize", STATE_STATES);
    if (size == NULL) {
        logf_(inst, fmi3Error, "fmi3SerializedFMUStateSize: NULL size pointer");
        return fmi3Error;
    }
    if (!valid_state(inst, "fmi3SerializedFMUStateSize", (const unsigned char *)FMUState,
                     FMUState ? state_bytes() : 0))
        return fmi3Error;
    *size = state_bytes();
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size)
{
    ENTER("fmi3SerializeFMUState", STATE_STATES);
    if (!valid_state(inst, "fmi3SerializeFMUState", (const unsigned char *)FMUState,
                     FMUState ? state_bytes() : 0))
        return fmi3Error;
    if (serializedState == NULL || size != state_bytes()) {
        logf_(inst, fmi3Error, "fmi3SerializeFMUState: a buffer of %lu bytes is needed, got %lu%s",
              (unsigned long)state_bytes(), (unsigned long)size, serializedState ? "" : " (NULL)");
        return fmi3Error;
    }
    memcpy(serializedState, FMUState, size);
    return fmi3OK;
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState)
{
    unsigned char *bytes;
    ENTER("fmi3DeserializeFMUState", STATE_STATES);
    if (!valid_state(inst, "fmi3DeserializeFMUState", (const unsigned char *)serializedState, size))
        return fmi3Error;
    bytes = state_slot(inst, "fmi3DeserializeFMUState", FMUState);
    if (bytes == NULL) return fmi3Error;
    memcpy(bytes, serializedState, size);
    *FMUState = bytes;
    return fmi3OK;
}

/* ---------------------------------------------------------------- stepping */

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime)
{
    const double t = currentCommunicationPoint, h = communicationStepSize;
    char why[512];
    int rc;
    Instance *inst = as_instance(instance);
    (void)noSetFMUStatePriorToCurrentPoint;
    if (inst == NULL) return fmi3Error;
    /* every refused step is an fmi3Discard with everything untouched, as in the FMI 2.0 twin
       and the pythonfmu FMUs (docs/drop-in.md "One error table"): outside step mode the
       state stays, from step mode the instance goes to step mode after fmi3Discard */
    /* never an event, never a request to stop, never early; NULL pointers are not written */
    if (eventHandlingNeeded) *eventHandlingNeeded = fmi3False;
    if (terminateSimulation) *terminateSimulation = fmi3False;
    if (earlyReturn) *earlyReturn = fmi3False;
    if (lastSuccessfulTime) *lastSuccessfulTime = inst->t_cur;
    if (inst->state != S_STEP) {
        logf_(inst, fmi3Discard, "fmi3DoStep: not allowed in state %s (allowed in: step mode)",
              state_name(inst->state));
        return fmi3Discard;
    }
    rc = glue_step(inst->model, t, h, inst->t_cur, &inst->log, why, sizeof why);
    if (rc != GLUE_OK) {
        fmi3Status st = rc == GLUE_DISCARD ? fmi3Discard : fmi3Error;
        logf_(inst, st, "fmi3DoStep: %s", why);
        inst->state = rc == GLUE_DISCARD ? S_STEP_FAILED : S_ERROR;
        inst->last_step_status = st;
        return st;
    }
    inst->t_cur = t + h;
    inst->last_step_status = fmi3OK;
    if (lastSuccessfulTime) *lastSuccessfulTime = inst->t_cur;
    return fmi3OK;
}

/* ------------------------------------------------- not supported (by design) */

#define REFUSE(fn, why)                                       \
    do {                                                      \
        Instance *inst = as_instance(instance);               \
        if (inst == NULL) return fmi3Error;                   \
        logf_(inst, fmi3Error, "%s: not supported (%s)", fn, why); \
        return fmi3Error;                                     \
    } while (0)

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues)
{
    (void)valueReferences; (void)nValueReferences; (void)orders; (void)values; (void)nValues;
    REFUSE("fmi3GetOutputDerivatives", "maxOutputDerivativeOrder = 0");
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                        size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns,
                                        const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[],
                                        size_t nSensitivity)
{
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed;
    (void)sensitivity; (void)nSensitivity;
    REFUSE("fmi3GetDirectionalDerivative", "providesDirectionalDerivatives = false");
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                    size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns,
                                    const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[],
                                    size_t nSensitivity)
{
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed;
    (void)sensitivity; (void)nSensitivity;
    REFUSE("fmi3GetAdjointDerivative", "providesAdjointDerivatives = false");
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance)
{
    REFUSE("fmi3EnterConfigurationMode", "the model has no structural parameters");
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance)
{
    REFUSE("fmi3ExitConfigurationMode", "the model has no structural parameters");
}

#define NO_CLOCKS "the model has no clocks"

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[],
                                  fmi3IntervalQualifier qualifiers[])
{
    (void)valueReferences; (void)nValueReferences; (void)intervals; (void)qualifiers;
    REFUSE("fmi3GetIntervalDecimal", NO_CLOCKS);
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[])
{
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions; (void)qualifiers;
    REFUSE("fmi3GetIntervalFraction", NO_CLOCKS);
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[])
{
    (void)valueReferences; (void)nValueReferences; (void)shifts;
    REFUSE("fmi3GetShiftDecimal", NO_CLOCKS);
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[])
{
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    REFUSE("fmi3GetShiftFraction", NO_CLOCKS);
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[])
{
    (void)valueReferences; (void)nValueReferences; (void)intervals;
    REFUSE("fmi3SetIntervalDecimal", NO_CLOCKS);
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[])
{
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    REFUSE("fmi3SetIntervalFraction", NO_CLOCKS);
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[])
{
    (void)valueReferences; (void)nValueReferences; (void)shifts;
    REFUSE("fmi3SetShiftDecimal", NO_CLOCKS);
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[],
                                const fmi3UInt64 resolutions[])
{
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    REFUSE("fmi3SetShiftFraction", NO_CLOCKS);
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance)
{
    REFUSE("fmi3EvaluateDiscreteStates", "providesEvaluateDiscreteStates = false");
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime)
{
    (void)clockReference; (void)activationTime;
    REFUSE("fmi3ActivateModelPartition", "no Scheduled Execution instance: Co-Simulation only");
}

#define NOT_ME "no Model Exchange instance: Co-Simulation only"

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance)
{
    REFUSE("fmi3EnterContinuousTimeMode", NOT_ME);
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation)
{
    (void)noSetFMUStatePriorToCurrentPoint; (void)enterEventMode; (void)terminateSimulation;
    REFUSE("fmi3CompletedIntegratorStep", NOT_ME);
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time)
{
    (void)time;
    REFUSE("fmi3SetTime", NOT_ME);
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates)
{
    (void)continuousStates; (void)nContinuousStates;
    REFUSE("fmi3SetContinuousStates", NOT_ME);
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates)
{
    (void)derivatives; (void)nContinuousStates;
    REFUSE("fmi3GetContinuousStateDerivatives", NOT_ME);
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators)
{
    (void)eventIndicators; (void)nEventIndicators;
    REFUSE("fmi3GetEventIndicators", NOT_ME);
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[],
                                   size_t nContinuousStates)
{
    (void)continuousStates; (void)nContinuousStates;
    REFUSE("fmi3GetContinuousStates", NOT_ME);
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nContinuousStates)
{
    (void)nominals; (void)nContinuousStates;
    REFUSE("fmi3GetNominalsOfContinuousStates", NOT_ME);
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators)
{
    (void)nEventIndicators;
    REFUSE("fmi3GetNumberOfEventIndicators", NOT_ME);
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates)
{
    (void)nContinuousStates;
    REFUSE("fmi3GetNumberOfContinuousStates", NOT_ME);
}
