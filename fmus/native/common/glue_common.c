/* What the FMI 2.0 and FMI 3.0 glue share (glue_common.h). */
#include "fmu_visibility.h" /* first: only the fmi* functions are exported */
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "glue_common.h"

extern const ModelInterface MODEL_INTERFACE;

static uint64_t glue_state_checksum(const unsigned char *bytes);

/* ---------------------------------------------------------------- values */

const char *glue_causality_name(VarCausality c)
{
    switch (c) {
    case VC_PARAMETER: return "parameter";
    case VC_CALCULATED_PARAMETER: return "calculatedParameter";
    case VC_INPUT: return "input";
    case VC_OUTPUT: return "output";
    case VC_LOCAL: return "local";
    default: return "independent";
    }
}

/* Python's repr of a double, so both twins' messages read alike: the fewest significant
   digits that read back to the same double, fixed notation for decimal exponents -4..15
   (with ".0" on integral values), else d.ddde+XX; "nan", "inf", "-inf" */
void glue_fmt_double(char *buf, size_t n, double x)
{
    int p, e;
    char m[40];
    if (x != x) {
        snprintf(buf, n, "nan");
        return;
    }
    if (isinf(x)) {
        snprintf(buf, n, "%s", x > 0 ? "inf" : "-inf");
        return;
    }
    for (p = 1; p < 17; p++) { /* %.16e always reads back */
        snprintf(m, sizeof m, "%.*e", p - 1, x);
        if (strtod(m, NULL) == x) break;
    }
    snprintf(m, sizeof m, "%.*e", p - 1, x);
    e = atoi(strchr(m, 'e') + 1);
    if (x != 0.0 && (e < -4 || e > 15)) {
        snprintf(buf, n, "%s", m);
        return;
    }
    if (x == 0.0) e = 0;
    snprintf(buf, n, "%.*f", p - 1 - e > 0 ? p - 1 - e : 0, x);
    if (strchr(buf, '.') == NULL && strlen(buf) + 3 <= n) strcat(buf, ".0");
}

/* the value as the call's argument reads: Real shortest round-trip, Integer, Boolean */
void glue_value_text(char *buf, size_t n, VarType type, double x)
{
    if (type == VT_REAL)
        glue_fmt_double(buf, n, x);
    else if (type == VT_BOOLEAN)
        snprintf(buf, n, "%s", x != 0.0 ? "true" : "false");
    else
        snprintf(buf, n, "%d", (int)x);
}

/* the generated constraint messages (vartable.h) */
void vt_append_text(char *buf, size_t n, const char *text)
{
    size_t used = strlen(buf);
    if (used < n) snprintf(buf + used, n - used, "%s", text);
}

/* as nanopos.declare prints a message field: an integer value as an integer (a value that is
 * not an int32 as a real), a real as Python's repr of the double, NaN as "nan" whatever its
 * sign bit */
void vt_append_value(char *buf, size_t n, VarType type, double x)
{
    char a[40];
    if (x != x) {
        vt_append_text(buf, n, "nan");
        return;
    }
    if (type == VT_INTEGER && !(x >= -2147483648.0 && x <= 2147483647.0)) type = VT_REAL;
    glue_value_text(a, sizeof a, type, x);
    vt_append_text(buf, n, a);
}

void vt_append_format(char *buf, size_t n, const char *format, double x)
{
    size_t used = strlen(buf);
    if (x != x) {
        vt_append_text(buf, n, "nan");
        return;
    }
    if (used < n) snprintf(buf + used, n - used, format, x);
}

/* NULL when the check holds, else what the value must be */
const char *glue_check_value(const VarInfo *v, double x, char *buf, size_t n)
{
    int i;
    char a[40];
    switch (v->check) {
    case CHECK_NONE: return NULL;
    case CHECK_POSITIVE: return x > 0 ? NULL : "must be > 0";
    case CHECK_NONNEG: return x >= 0 ? NULL : "must be >= 0";
    case CHECK_ODD:
        return (x > 0 && x == floor(x) && fmod(x, 2.0) == 1.0) ? NULL : "must be a positive odd integer";
    case CHECK_ONE_OF: {
        size_t used;
        for (i = 0; i < v->n_args; i++)
            if (x == v->args[i]) return NULL;
        snprintf(buf, n, "must be one of (");
        for (i = 0; i < v->n_args; i++) {
            used = strlen(buf);
            glue_value_text(a, sizeof a, v->type, v->args[i]);
            snprintf(buf + used, n - used, "%s%s", i ? ", " : "", a);
        }
        used = strlen(buf);
        snprintf(buf + used, n - used, ")");
        return buf;
    }
    case CHECK_GREATER:
        if (x > v->args[0]) return NULL;
        glue_value_text(a, sizeof a, v->type, v->args[0]);
        snprintf(buf, n, "must be > %s", a);
        return buf;
    case CHECK_AT_LEAST:
        if (x >= v->args[0]) return NULL;
        glue_value_text(a, sizeof a, v->type, v->args[0]);
        snprintf(buf, n, "must be >= %s", a);
        return buf;
    case CHECK_IN_RANGE: {
        char b[40];
        if (x >= v->args[0] && x <= v->args[1]) return NULL;
        glue_value_text(a, sizeof a, v->type, v->args[0]);
        glue_value_text(b, sizeof b, v->type, v->args[1]);
        snprintf(buf, n, "must be in [%s, %s]", a, b);
        return buf;
    }
    case CHECK_INTERVAL: {
        char b[40];
        int lo_open = v->args[2] != 0.0, hi_open = v->args[3] != 0.0;
        if ((lo_open ? x > v->args[0] : x >= v->args[0]) && (hi_open ? x < v->args[1] : x <= v->args[1]))
            return NULL;
        glue_value_text(a, sizeof a, v->type, v->args[0]);
        glue_value_text(b, sizeof b, v->type, v->args[1]);
        snprintf(buf, n, "must be in %c%s, %s%c", lo_open ? '(' : '[', a, b, hi_open ? ')' : ']');
        return buf;
    }
    case CHECK_ZERO_OR_IN_RANGE: {
        char b[40];
        if (x == 0.0 || (x >= v->args[0] && x <= v->args[1])) return NULL;
        glue_value_text(a, sizeof a, v->type, v->args[0]);
        glue_value_text(b, sizeof b, v->type, v->args[1]);
        snprintf(buf, n, "must be 0 or in [%s, %s]", a, b);
        return buf;
    }
    }
    return "has an unknown check";
}

/* the value of variable v in the model struct vars, as a double */
static double var_value(const void *vars, const VarInfo *v)
{
    const char *p = (const char *)vars + v->offset;
    return v->type == VT_REAL ? *(const double *)p : (double)*(const int *)p;
}

/* NULL when parameter v may have the value x (a Real finite, then its declared check), else
 * "parameter NAME = VALUE ..." in buf */
static const char *param_refusal(const VarInfo *v, double x, char *buf, size_t n)
{
    char text[40], what[256];
    const char *why;
    glue_value_text(text, sizeof text, v->type, x);
    if (v->type == VT_REAL && !isfinite(x)) {
        snprintf(buf, n, "parameter %s = %s is not finite", v->name, text);
        return buf;
    }
    why = glue_check_value(v, x, what, sizeof what);
    if (why != NULL) {
        snprintf(buf, n, "parameter %s = %s: %s", v->name, text, why);
        return buf;
    }
    return NULL;
}

const char *vt_check_parameters(const void *vars, char *buf, size_t n)
{
    size_t i;
    for (i = 0; i < MODEL_N_VARS; i++) {
        const VarInfo *v = &MODEL_VARS[i];
        if (v->causality == VC_PARAMETER && param_refusal(v, var_value(vars, v), buf, n) != NULL) return buf;
    }
    return model_constraints(vars, buf, n);
}

/* ------------------------------------------------------------- setting */

const char *glue_set_refusal(const VarInfo *v, double x, int fixed_now, char *buf, size_t n)
{
    char text[40];
    if (v->causality == VC_INPUT) return NULL; /* non-finite inputs: refused at the step */
    if (v->causality != VC_PARAMETER) {
        snprintf(buf, n, "%s (value reference %u) is not settable (causality %s)", v->name, v->vr,
                 glue_causality_name(v->causality));
        return buf;
    }
    if (fixed_now && v->variability != VV_TUNABLE) {
        glue_value_text(text, sizeof text, v->type, x);
        snprintf(buf, n, "parameter %s is fixed: cannot set it to %s after initialisation", v->name, text);
        return buf;
    }
    return param_refusal(v, x, buf, n);
}

/* ------------------------------------------------------------- logging */

const char *glue_log_categories(size_t n, const char *const categories[], int *mask, char *buf,
                                size_t len)
{
    static const char *const names[] = {"logStatusWarning", "logStatusDiscard", "logStatusError",
                                        "logStatusFatal", "logAll"};
    static const int bits[] = {CAT_WARNING, CAT_DISCARD, CAT_ERROR, CAT_FATAL, CAT_ALL};
    size_t i;
    int j;
    *mask = 0;
    if (n > 0 && categories == NULL) {
        snprintf(buf, len, "NULL categories for %lu categories", (unsigned long)n);
        return buf;
    }
    for (i = 0; i < n; i++) {
        int found = 0;
        for (j = 0; j < 5 && categories[i] != NULL; j++)
            if (strcmp(categories[i], names[j]) == 0) {
                *mask |= bits[j];
                found = 1;
            }
        if (!found) {
            snprintf(buf, len, "unknown log category %s%s%s", categories[i] ? "\"" : "",
                     categories[i] ? categories[i] : "NULL", categories[i] ? "\"" : "");
            return buf;
        }
    }
    if (n == 0) *mask = CAT_ALL;
    return NULL;
}

int glue_log_wanted(int status, int logging_on, int categories, const char **cat_name)
{
    int cat;
    switch (status) {
    case GLUE_OK: cat = 0; *cat_name = "logAll"; break;
    case GLUE_WARNING: cat = CAT_WARNING; *cat_name = "logStatusWarning"; break;
    case GLUE_DISCARD: cat = CAT_DISCARD; *cat_name = "logStatusDiscard"; break;
    case GLUE_FATAL: cat = CAT_FATAL; *cat_name = "logStatusFatal"; break;
    default: cat = CAT_ERROR; *cat_name = "logStatusError"; break;
    }
    return status >= GLUE_DISCARD || (logging_on && (cat == 0 || (categories & cat)));
}

int glue_status_of_level(int level)
{
    return level == MODEL_OK        ? GLUE_OK
           : level == MODEL_WARNING ? GLUE_WARNING
           : level == MODEL_DISCARD ? GLUE_DISCARD
                                    : GLUE_ERROR;
}

void model_log(const ModelLog *log, int level, const char *fmt, ...)
{
    char msg[1024];
    va_list ap;
    if (log == NULL || log->write == NULL) return;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    log->write(log->ctx, level, msg);
}


/* ---------------------------------------------------------- the model */

void *glue_field(void *model, const VarInfo *v) { return (char *)model + v->offset; }

const VarInfo *glue_nonfinite_output(void *model)
{
    size_t i;
    for (i = 0; i < MODEL_N_VARS; i++) {
        const VarInfo *v = &MODEL_VARS[i];
        if (v->type == VT_REAL && v->causality == VC_OUTPUT && !isfinite(*(double *)glue_field(model, v)))
            return v;
    }
    return NULL;
}

const char *glue_initialize(void *model, double t0, const ModelLog *log, const char *reset, char *buf,
                            size_t n)
{
    char why[512], a[40];
    const VarInfo *bad;
    if (vt_check_parameters(model, why, sizeof why) != NULL) { /* every declared check */
        snprintf(buf, n, "invalid parameters: %s", why);
        return buf;
    }
    if (MODEL_INTERFACE.initialize(model, t0, log) != MODEL_OK) {
        snprintf(buf, n, "%s cannot be initialised with these parameters (%s to start again)",
                 MODEL_INTERFACE.model_name, reset);
        return buf;
    }
    bad = glue_nonfinite_output(model);
    if (bad != NULL) {
        glue_fmt_double(a, sizeof a, *(double *)glue_field(model, bad));
        snprintf(buf, n, "output %s = %s is not finite", bad->name, a);
        return buf;
    }
    return NULL;
}

int glue_step(void *model, double t, double h, double t_cur, const ModelLog *log, char *buf, size_t n)
{
    char a[40], b[40];
    size_t i;
    int rc;
    const VarInfo *bad;
    if (!(h > 0.0 && isfinite(h))) {
        glue_fmt_double(a, sizeof a, h);
        snprintf(buf, n, "communicationStepSize = %s s must be finite and > 0", a);
        return GLUE_DISCARD;
    }
    if (!isfinite(t) || fabs(t - t_cur) > TIME_RTOL * fmax(fabs(t_cur), h)) {
        glue_fmt_double(a, sizeof a, t);
        glue_fmt_double(b, sizeof b, t_cur);
        snprintf(buf, n, "currentCommunicationPoint = %s s is not the end of the last step, %s s "
                 "(relative tolerance %g)", a, b, TIME_RTOL);
        return GLUE_DISCARD;
    }
    for (i = 0; i < MODEL_N_VARS; i++) {
        const VarInfo *v = &MODEL_VARS[i];
        if (v->type == VT_REAL && v->causality == VC_INPUT) {
            double x = *(const double *)glue_field(model, v);
            if (!isfinite(x)) {
                glue_fmt_double(a, sizeof a, x);
                glue_fmt_double(b, sizeof b, t);
                snprintf(buf, n, "input %s = %s is not finite (t = %s s)", v->name, a, b);
                return GLUE_DISCARD;
            }
        }
    }
    rc = MODEL_INTERFACE.do_step(model, t, h, log);
    /* t is printed only for a refused or failed step: never on the step path */
    if (rc == MODEL_DISCARD) {
        glue_fmt_double(b, sizeof b, t);
        snprintf(buf, n, "step from t = %s s refused, the state is unchanged", b);
        return GLUE_DISCARD;
    }
    if (rc != MODEL_OK) {
        glue_fmt_double(b, sizeof b, t);
        snprintf(buf, n, "the step from t = %s s failed", b);
        return GLUE_ERROR;
    }
    bad = glue_nonfinite_output(model);
    if (bad != NULL) { /* a model that breaks its contract: never an OK with it */
        glue_fmt_double(b, sizeof b, t);
        glue_fmt_double(a, sizeof a, *(double *)glue_field(model, bad));
        snprintf(buf, n, "output %s = %s is not finite after the step from t = %s s", bad->name, a, b);
        return GLUE_ERROR;
    }
    return GLUE_OK;
}

/* ---------------------------------------------------------- FMU states */

size_t glue_state_bytes(void) { return sizeof(StateHeader) + MODEL_INTERFACE.size; }

/* 64-bit checksum of n bytes (FNV-1a over 8-byte words, then the tail) */
static uint64_t checksum(const unsigned char *p, size_t n, uint64_t h)
{
    size_t i = 0;
    for (; i + 8 <= n; i += 8) {
        uint64_t w;
        memcpy(&w, p + i, 8);
        h = (h ^ w) * 0x100000001b3ull;
        h ^= h >> 29;
    }
    for (; i < n; i++) h = (h ^ p[i]) * 0x100000001b3ull;
    return h;
}

static uint64_t glue_state_checksum(const unsigned char *bytes)
{
    StateHeader hd;
    memcpy(&hd, bytes, sizeof hd);
    hd.checksum = 0;
    return checksum(bytes + sizeof hd, MODEL_INTERFACE.size,
                    checksum((const unsigned char *)&hd, sizeof hd, 0xcbf29ce484222325ull));
}


void glue_fill_state(const GlueStateKind *kind, const GlueTimes *times, const void *model,
                     unsigned char *bytes)
{
    StateHeader hd;
    memset(&hd, 0, sizeof hd);
    memcpy(hd.magic, kind->magic, 8);
    strncpy(hd.model, MODEL_INTERFACE.model_name, sizeof hd.model - 1);
    strncpy(hd.guid, MODEL_GUID, sizeof hd.guid - 1);
    hd.model_size = MODEL_INTERFACE.size;
    hd.vars_size = MODEL_VARS_SIZE;
    hd.phase = times->phase;
    hd.stop_defined = times->stop_defined;
    hd.last_step_status = times->last_step_status;
    hd.t_start = times->t_start;
    hd.t_stop = times->t_stop;
    hd.t_cur = times->t_cur;
    memcpy(bytes, &hd, sizeof hd);
    memcpy(bytes + sizeof hd, model, MODEL_INTERFACE.size);
    hd.checksum = glue_state_checksum(bytes);
    memcpy(bytes, &hd, sizeof hd);
}

const char *glue_state_refusal(const GlueStateKind *kind, const unsigned char *bytes, size_t n,
                               char *buf, size_t len)
{
    StateHeader hd;
    if (bytes == NULL) {
        snprintf(buf, len, "NULL FMU state");
        return buf;
    }
    if (n < sizeof hd) {
        snprintf(buf, len, "%lu bytes are too few for an FMU state of %s (%lu bytes)", (unsigned long)n,
                 MODEL_INTERFACE.model_name, (unsigned long)glue_state_bytes());
        return buf;
    }
    memcpy(&hd, bytes, sizeof hd);
    if (memcmp(hd.magic, kind->magic, 8) != 0) {
        snprintf(buf, len, "not an FMU state of %s", kind->what);
        return buf;
    }
    hd.model[sizeof hd.model - 1] = '\0';
    hd.guid[sizeof hd.guid - 1] = '\0';
    if (strcmp(hd.model, MODEL_INTERFACE.model_name) != 0) {
        snprintf(buf, len, "the FMU state is one of %s, not of %s", hd.model, MODEL_INTERFACE.model_name);
        return buf;
    }
    if (strcmp(hd.guid, MODEL_GUID) != 0 || hd.model_size != MODEL_INTERFACE.size ||
        hd.vars_size != MODEL_VARS_SIZE) {
        snprintf(buf, len, "the FMU state is one of another build of %s (%s %s, %llu bytes; this one: "
                 "%s %s, %lu bytes)", hd.model, kind->id_word, hd.guid, (unsigned long long)hd.model_size,
                 kind->id_word, MODEL_GUID, (unsigned long)MODEL_INTERFACE.size);
        return buf;
    }
    if (n != glue_state_bytes()) {
        snprintf(buf, len, "the FMU state has %lu bytes, expected %lu (truncated or padded)",
                 (unsigned long)n, (unsigned long)glue_state_bytes());
        return buf;
    }
    if (glue_state_checksum(bytes) != hd.checksum) {
        snprintf(buf, len, "the FMU state's checksum does not match its bytes (corrupted)");
        return buf;
    }
    if (!(hd.phase & kind->phases) || (hd.phase & (hd.phase - 1)) != 0) {
        snprintf(buf, len, "the FMU state has no valid lifecycle phase (%d)", (int)hd.phase);
        return buf;
    }
    return NULL;
}

void glue_state_times(const unsigned char *bytes, GlueTimes *times)
{
    StateHeader hd;
    memcpy(&hd, bytes, sizeof hd);
    times->phase = hd.phase;
    times->stop_defined = hd.stop_defined;
    times->last_step_status = hd.last_step_status;
    times->t_start = hd.t_start;
    times->t_stop = hd.t_stop;
    times->t_cur = hd.t_cur;
}
