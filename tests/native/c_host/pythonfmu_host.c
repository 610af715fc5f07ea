/*
 * A C host for one pythonfmu FMU, to see how the process ends: it loads
 * libpython with RTLD_GLOBAL, dlopens the FMU's binary, instantiates, sets up, steps,
 * reads every Real output after each step, then ends the lifecycle in the order of one
 * importer and leaves through exit() (every exit handler runs, as in a real importer).
 *
 *   pythonfmu_host LIBPYTHON FMU_DIR ORDER N H
 *
 * LIBPYTHON  the shared libpython the FMU is run with (loaded RTLD_NOW | RTLD_GLOBAL)
 * FMU_DIR    the extracted FMU (modelDescription.xml, binaries/linux64, resources/)
 * ORDER      how the lifecycle ends:
 *   fmucheck       fmi2Terminate, fmi2FreeInstance, dlclose, exit  (the FMU Compliance
 *                  Checker through FMIL)
 *   keep           fmi2Terminate, fmi2FreeInstance, exit  (the library stays loaded)
 *   nofree         fmi2Terminate, exit  (the instance is never freed)
 *   nofree-dlclose fmi2Terminate, dlclose, exit  (the instance is never freed)
 *   atexit         fmi2Terminate, fmi2FreeInstance, then dlclose from an atexit handler
 *                  (an importer whose library cache is a static object, as FMI++'s)
 *   noterminate    fmi2FreeInstance without fmi2Terminate, dlclose, exit
 *   fmipp          fmi2Terminate, fmi2FreeInstance, then both again on the freed instance,
 *                  exit: FMI++'s FMUCoSimulation (v2) after an explicit terminate(), whose
 *                  destructor terminates and frees the instance it has already freed (a
 *                  host error: an FMU that reads the pointer crashes; the statuses of the
 *                  second pair are printed, not checked)
 * N, H       number of steps and step size [s]
 *
 * Every status above fmi2Warning is reported and ends the host with status 3; a bad
 * command line or a missing file: status 2.  After the lifecycle the host prints
 * "lifecycle done" on stdout: a crash after that line is a crash of the exit.
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

/* the FMI 2.0 types: the header the native FMUs are built with */
#include "../../../fmus/native/common/fmi2.h"

typedef fmi2Component (*Instantiate_t)(fmi2String, fmi2Type, fmi2String, fmi2String,
                                       const fmi2CallbackFunctions *, fmi2Boolean, fmi2Boolean);
typedef fmi2Status (*SetupExperiment_t)(fmi2Component, fmi2Boolean, fmi2Real, fmi2Real, fmi2Boolean,
                                        fmi2Real);
typedef fmi2Status (*Component_t)(fmi2Component);
typedef void (*FreeInstance_t)(fmi2Component);
typedef fmi2Status (*GetReal_t)(fmi2Component, const fmi2ValueReference *, size_t, fmi2Real *);
typedef fmi2Status (*DoStep_t)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean);

#define MAX_VARS 512
static char xml[1 << 20];
static void *fmu_lib;

static void logger(fmi2ComponentEnvironment env, fmi2String inst, fmi2Status st, fmi2String cat,
                   fmi2String fmt, ...)
{
    va_list ap;
    (void)env;
    (void)cat;
    fprintf(stderr, "[%s] status %d: ", inst ? inst : "?", (int)st);
    va_start(ap, fmt);
    vfprintf(stderr, fmt, ap);
    va_end(ap);
    fputc('\n', stderr);
}

static void die(int code, const char *what, const char *detail)
{
    fprintf(stderr, "pythonfmu_host: %s: %s\n", what, detail ? detail : "");
    fflush(stderr);
    _exit(code);
}

static void check(fmi2Status st, const char *call)
{
    if (st > fmi2Warning) {
        fprintf(stderr, "pythonfmu_host: %s returned status %d\n", call, (int)st);
        fflush(stderr);
        _exit(3);
    }
}

/* the value of attribute `key` in the element starting at p, before `end` */
static int attr(const char *p, const char *end, const char *key, char *out, size_t n)
{
    char pat[128];
    snprintf(pat, sizeof pat, " %s=\"", key);
    const char *s = strstr(p, pat);
    if (!s || (end && s > end)) return 0;
    s += strlen(pat);
    size_t i = 0;
    while (s[i] && s[i] != '"' && i + 1 < n) {
        out[i] = s[i];
        i++;
    }
    out[i] = 0;
    return 1;
}

/* the value references of the Real outputs, in the order of the model description */
static size_t real_outputs(fmi2ValueReference *vrs)
{
    size_t n = 0;
    const char *p = xml;
    while ((p = strstr(p, "<ScalarVariable")) != NULL && n < MAX_VARS) {
        const char *end = strstr(p, "</ScalarVariable>");
        const char *close = strchr(p, '>');
        char caus[32], vr[32];
        if (!end || !close) break;
        if (attr(p, close, "causality", caus, sizeof caus) && strcmp(caus, "output") == 0) {
            const char *real = strstr(p, "<Real");
            if (real && real < end && attr(p, close, "valueReference", vr, sizeof vr))
                vrs[n++] = (fmi2ValueReference)strtoul(vr, NULL, 10);
        }
        p = end;
    }
    return n;
}

static void *sym(const char *name)
{
    void *s = dlsym(fmu_lib, name);
    if (!s) die(2, "missing FMI function", name);
    return s;
}

static void close_fmu_library(void)
{
    if (fmu_lib && dlclose(fmu_lib) != 0) die(2, "dlclose", dlerror());
    fmu_lib = NULL;
}

static const fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};

int main(int argc, char **argv)
{
    char path[8192], mid[256], guid[256], uri[8192];
    fmi2ValueReference vrs[MAX_VARS];
    fmi2Real vals[MAX_VARS];
    if (argc != 6) {
        fprintf(stderr, "usage: %s LIBPYTHON FMU_DIR ORDER N H\n", argv[0]);
        return 2;
    }
    const char *dir = argv[2], *order = argv[3];
    long n_steps = strtol(argv[4], NULL, 10);
    double h = strtod(argv[5], NULL);
    static const char *orders[] = {"fmucheck", "keep", "nofree", "nofree-dlclose", "atexit",
                                   "noterminate", "fmipp"};
    int known = 0;
    for (size_t i = 0; i < sizeof orders / sizeof orders[0]; i++) known |= strcmp(order, orders[i]) == 0;
    if (!known) die(2, "unknown ORDER", order);
    if (!dlopen(argv[1], RTLD_NOW | RTLD_GLOBAL)) die(2, "dlopen libpython", dlerror());

    snprintf(path, sizeof path, "%s/modelDescription.xml", dir);
    FILE *fh = fopen(path, "rb");
    if (!fh) die(2, "cannot open", path);
    size_t len = fread(xml, 1, sizeof xml - 1, fh);
    xml[len] = 0;
    fclose(fh);
    if (!attr(xml, NULL, "modelIdentifier", mid, sizeof mid) || !attr(xml, NULL, "guid", guid, sizeof guid))
        die(2, "no modelIdentifier or guid in", path);
    size_t nv = real_outputs(vrs);

    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", dir, mid);
    fmu_lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!fmu_lib) die(2, "dlopen FMU", dlerror());
    Instantiate_t instantiate = (Instantiate_t)sym("fmi2Instantiate");
    SetupExperiment_t setup = (SetupExperiment_t)sym("fmi2SetupExperiment");
    Component_t enter_init = (Component_t)sym("fmi2EnterInitializationMode");
    Component_t exit_init = (Component_t)sym("fmi2ExitInitializationMode");
    Component_t terminate = (Component_t)sym("fmi2Terminate");
    FreeInstance_t free_instance = (FreeInstance_t)sym("fmi2FreeInstance");
    GetReal_t get_real = (GetReal_t)sym("fmi2GetReal");
    DoStep_t do_step = (DoStep_t)sym("fmi2DoStep");

    snprintf(uri, sizeof uri, "file://%s/resources", dir);
    fmi2Component c = instantiate(mid, fmi2CoSimulation, guid, uri, &callbacks, 0, 1);
    if (!c) die(3, "fmi2Instantiate failed", mid);
    check(setup(c, 0, 0.0, 0, 0.0, 0), "fmi2SetupExperiment");
    check(enter_init(c), "fmi2EnterInitializationMode");
    check(exit_init(c), "fmi2ExitInitializationMode");
    for (long k = 0; k < n_steps; k++) {
        check(do_step(c, k * h, h, 1), "fmi2DoStep");
        if (nv) check(get_real(c, vrs, nv, vals), "fmi2GetReal");
    }
    if (strcmp(order, "noterminate") != 0) check(terminate(c), "fmi2Terminate");
    if (strcmp(order, "nofree") != 0 && strcmp(order, "nofree-dlclose") != 0) free_instance(c);
    if (strcmp(order, "fmucheck") == 0 || strcmp(order, "nofree-dlclose") == 0 ||
        strcmp(order, "noterminate") == 0)
        close_fmu_library();
    if (strcmp(order, "atexit") == 0) atexit(close_fmu_library);
    if (strcmp(order, "fmipp") == 0) {
        printf("second fmi2Terminate on the freed instance: status %d\n", (int)terminate(c));
        fflush(stdout);
        free_instance(c);
    }
    printf("lifecycle done: %s, %ld steps, %zu outputs read per step\n", mid, n_steps, nv);
    fflush(stdout);
    return 0; /* exit(): every exit handler runs */
}
