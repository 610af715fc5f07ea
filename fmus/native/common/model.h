/* The contract between the shared FMI glue (fmi2_glue.c, fmi3_glue.c) and one native model.
 *
 * A model is a plain struct (no pointers, fixed-size arrays only) whose first
 * member is the generated <Model>Vars struct of its FMI variables; everything the
 * model computes at initialisation and every state it carries follow it.  Because
 * the struct is plain data, an FMU state is a byte copy of it (get/set/serialize).
 *
 * The glue owns the FMI state machine, memory (through the importer's callbacks),
 * logging, value references and the checks on argument values; the model holds
 * the equations and knows nothing about FMI.
 */
#ifndef NANOPOS_MODEL_H
#define NANOPOS_MODEL_H

#include <stddef.h>

/* what a model's functions answer */
enum { MODEL_OK = 0, MODEL_DISCARD = 1, MODEL_ERROR = 2 };
/* a log level only (never an answer): a warning, the call still succeeds */
enum { MODEL_WARNING = 3 };

/* a sink for messages: the glue routes it to the importer's logger
 * (level: MODEL_OK = info, MODEL_WARNING = warning, MODEL_DISCARD = discard,
 * MODEL_ERROR = error) */
typedef struct ModelLog {
    void (*write)(void *ctx, int level, const char *message);
    void *ctx;
} ModelLog;

/* printf-style helper, defined in the glue (glue_common.c) */
void model_log(const ModelLog *log, int level, const char *fmt, ...)
#if defined(__MINGW32__) /* mingw-w64's C99 printf (fmu_visibility.h): %zu is checked as C99 */
    __attribute__((format(gnu_printf, 3, 4)))
#elif defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;

typedef struct ModelInterface {
    const char *model_name;      /* e.g. "PiezoAxis" */
    size_t size;                 /* sizeof the model struct */
    /* start values of every variable (generated) and a zeroed internal state */
    void (*set_defaults)(void *m);
    /* at fmi2ExitInitializationMode: check the parameters, build everything
     * (discretisation, observers, presets ...), set the outputs valid at t0
     * (t0 = the startTime of fmi2SetupExperiment, 0 without that call) */
    int (*initialize)(void *m, double t0, const ModelLog *log);
    /* one communication step [t, t + h] with the inputs held; outputs of the step */
    int (*do_step)(void *m, double t, double h, const ModelLog *log);
} ModelInterface;

#endif
