/* What the FMI 2.0 and the FMI 3.0 glue (fmi2_glue.c, fmi3_glue.c) share: everything of an
 * FMU instance that does not depend on the FMI version.  Each glue keeps its own entry
 * points, state machine, instance struct and importer callbacks; it calls these for
 *   - values as the messages print them (Python's repr of a double) and the declared
 *     checks of the parameters (vartable.h: vt_check_parameters and the vt_append_*
 *     helpers of the generated constraint messages are defined here);
 *   - why a variable cannot be set to a value now;
 *   - which log messages reach the importer (the status and category filter), and
 *     model_log (model.h);
 *   - the FMU state: its header, checksum, filling and validation;
 *   - the checks and the model call of a communication step.
 * A function that refuses writes the message, without the name of the FMI call, into the
 * caller's buffer; the glue logs it with the call's name and its own status codes.  The
 * status numbers of FMI 2.0 and 3.0 are the same (OK 0, Warning 1, Discard 2, Error 3,
 * Fatal 4), and so are the ones used here.
 */
#ifndef NANOPOS_GLUE_COMMON_H
#define NANOPOS_GLUE_COMMON_H

#include <stddef.h>
#include <stdint.h>

#include "model.h"
#include "vartable.h"

/* t of a step must equal the end of the last step up to this fraction of max(|t_last|, h):
 * far above the rounding of masters that accumulate t or compute it as t0 + k*h (about
 * 1e-16 relative per step, 1e-10 after 1e6 steps), far below one step (1e-9 of h at t = 0) */
#define TIME_RTOL 1e-9

/* the statuses of both FMI versions (same numbers) */
enum { GLUE_OK = 0, GLUE_WARNING = 1, GLUE_DISCARD = 2, GLUE_ERROR = 3, GLUE_FATAL = 4 };

/* log categories (modelDescription LogCategories) */
enum { CAT_WARNING = 1 << 0, CAT_DISCARD = 1 << 1, CAT_ERROR = 1 << 2, CAT_FATAL = 1 << 3 };
#define CAT_ALL (CAT_WARNING | CAT_DISCARD | CAT_ERROR | CAT_FATAL)

/* Python's repr of a double (the messages of both kinds of FMU read alike) */
void glue_fmt_double(char *buf, size_t n, double x);
/* a value as a set call's argument reads: Real as glue_fmt_double, Integer, Boolean */
void glue_value_text(char *buf, size_t n, VarType type, double x);
const char *glue_causality_name(VarCausality c);
/* NULL when the declared check of v holds for x, else what the value must be */
const char *glue_check_value(const VarInfo *v, double x, char *buf, size_t n);
/* NULL when v may be set to x now (fixed_now: the instance is past initialisation, so a
 * fixed parameter is not settable), else why not ("parameter KP = -1.0: must be >= 0").
 * An input may always be set: a non-finite input is refused at the step. */
const char *glue_set_refusal(const VarInfo *v, double x, int fixed_now, char *buf, size_t n);

/* the log categories of fmiXSetDebugLogging (n names; none: all of them) as a mask of CAT_*:
 * NULL, or why they are refused */
const char *glue_log_categories(size_t n, const char *const categories[], int *mask, char *buf,
                                size_t len);
/* may a message of this status reach the importer?  Errors and discards always (they explain
 * a status), the rest only with debug logging on and its category enabled.  *cat_name: the
 * message's category. */
int glue_log_wanted(int status, int logging_on, int categories, const char **cat_name);
/* the status of a model's log level (model.h) */
int glue_status_of_level(int level);

/* the address of variable v in the model struct */
void *glue_field(void *model, const VarInfo *v);
/* the first Real output of the model struct that is not finite, or NULL */
const VarInfo *glue_nonfinite_output(void *model);

/* the header of an FMU state; the model struct's bytes follow it */
typedef struct StateHeader {
    char magic[8];
    char model[48];
    char guid[48];
    uint64_t model_size;
    uint64_t vars_size;
    uint64_t checksum; /* over the header (this field 0) and the model bytes */
    int32_t phase;
    int32_t stop_defined;
    int32_t last_step_status;
    int32_t reserved;
    double t_start, t_stop, t_cur;
} StateHeader;

/* what an FMU state holds besides the model struct */
typedef struct GlueTimes {
    int phase; /* the lifecycle state (one bit of the glue's states) */
    int stop_defined;
    int last_step_status;
    double t_start, t_stop, t_cur;
} GlueTimes;

/* how one glue's states are told apart: the magic (8 bytes), how its messages name a
 * state's kind ("a nanopos native FMU") and a build's identity ("GUID"), and the mask of
 * its lifecycle states */
typedef struct GlueStateKind {
    const char *magic;
    const char *what;
    const char *id_word;
    int phases;
} GlueStateKind;

/* the bytes of an FMU state of this model (header + model struct) */
size_t glue_state_bytes(void);
/* write the state of model and times into bytes (glue_state_bytes() of them) */
void glue_fill_state(const GlueStateKind *kind, const GlueTimes *times, const void *model,
                     unsigned char *bytes);
/* NULL when bytes (n of them) are a valid state of this model and build, else why not */
const char *glue_state_refusal(const GlueStateKind *kind, const unsigned char *bytes, size_t n,
                               char *buf, size_t len);
/* the times stored in a valid state */
void glue_state_times(const unsigned char *bytes, GlueTimes *times);

/* fmiXExitInitializationMode's work: every declared check of the parameters, the model's
 * initialize at t0 and its outputs finite.  NULL, or why not (reset: the name of the call
 * that starts again, "fmi2Reset") */
const char *glue_initialize(void *model, double t0, const ModelLog *log, const char *reset, char *buf,
                            size_t n);

/* One communication step [t, t + h] of the model from t_cur, the end of the last step: the
 * step size, t and the Real inputs are checked (a refusal: GLUE_DISCARD, nothing changed),
 * then the model steps (GLUE_DISCARD: it refused, unchanged; GLUE_ERROR: it failed or left
 * an output non-finite).  GLUE_OK, or the status and the message in buf. */
int glue_step(void *model, double t, double h, double t_cur, const ModelLog *log, char *buf,
              size_t n);

#endif
