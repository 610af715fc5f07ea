/*
 * A non-Python FMI 2.0 Co-Simulation host for the nanopos FMUs (C, POSIX dlopen).
 *
 * Runs the closed loop  ScanReference -> PidController -> PiezoAxis  (y_s fed back)
 * at a fixed step in Gauss-Seidel order (at t_k: the controller reads y_ref(t_k),
 * dy_ref(t_k), y_s(t_k) and steps; the plant takes the new u and steps; the reference
 * steps), prints the final position, and leaves.
 *
 *   pid_loop LIBPYTHON N H REF_DIR CTRL_DIR PLANT_DIR
 *
 * LIBPYTHON  the shared libpython the FMUs were built against (libpython3.X.so.1.0);
 *            "-" loads none (to show what then fails)
 * N, H       number of steps and step size [s]
 * *_DIR      folders of the extracted FMUs (modelDescription.xml, binaries/, resources/)
 *
 * What a pythonfmu FMU needs from a host that is not Python (docs/drop-in.md):
 *  1. libpython loaded with RTLD_GLOBAL *before* the FMU binary: the binary leaves the
 *     Py* symbols undefined (no DT_NEEDED on libpython), they must already be global.
 *  2. PYTHONHOME = the base installation (stdlib), PYTHONPATH = site-packages with
 *     numpy and scipy (the FMU carries the nanopos sources in its resources).
 *  3. Nothing at exit: the host returns from main (every exit handler runs).  pythonfmu
 *     0.7.0's binary releases its interpreter state twice there; the FMUs' slave base
 *     makes the first release the only one (docs/drop-in.md, "Process exit").
 * Value references are looked up by name in modelDescription.xml, never hard-coded.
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
typedef fmi2Status (*SetReal_t)(fmi2Component, const fmi2ValueReference *, size_t, const fmi2Real *);
typedef fmi2Status (*DoStep_t)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean);

typedef struct {
    const char *name;
    char dir[4096];
    char xml[1 << 20];
    void *lib;
    fmi2Component c;
    Instantiate_t instantiate;
    SetupExperiment_t setup;
    Component_t enter_init, exit_init, terminate;
    FreeInstance_t free_instance;
    GetReal_t get_real;
    SetReal_t set_real;
    DoStep_t do_step;
} Fmu;

static void logger(fmi2ComponentEnvironment env, fmi2String inst, fmi2Status st, fmi2String cat,
                   fmi2String fmt, ...) {
    va_list ap;
    (void)env;
    (void)cat;
    fprintf(stderr, "[%s] status %d: ", inst, (int)st);
    va_start(ap, fmt);
    vfprintf(stderr, fmt, ap);
    va_end(ap);
    fputc('\n', stderr);
}

static void die(const char *what, const char *detail) {
    fprintf(stderr, "pid_loop: %s: %s\n", what, detail ? detail : "");
    fflush(stderr);
    _exit(2);
}

/* attribute value after `key="` at or after p (our modelDescription.xml is flat XML) */
static void attr(const char *p, const char *key, char *out, size_t n, const char *who) {
    char pat[128];
    snprintf(pat, sizeof pat, "%s=\"", key);
    const char *s = strstr(p, pat);
    if (!s) die("attribute not found", who);
    s += strlen(pat);
    size_t i = 0;
    while (s[i] && s[i] != '"' && i + 1 < n) { out[i] = s[i]; i++; }
    out[i] = 0;
}

static fmi2ValueReference vr_of(const Fmu *f, const char *var) {
    char pat[256], buf[32];
    snprintf(pat, sizeof pat, "<ScalarVariable name=\"%s\"", var);
    const char *p = strstr(f->xml, pat);
    if (!p) die("no variable", var);
    attr(p, "valueReference", buf, sizeof buf, var);
    return (fmi2ValueReference)strtoul(buf, NULL, 10);
}

static void *sym(Fmu *f, const char *name) {
    void *s = dlsym(f->lib, name);
    if (!s) die("missing FMI function", name);
    return s;
}

static void check(fmi2Status st, const Fmu *f, const char *call) {
    if (st > fmi2Warning) {
        fprintf(stderr, "pid_loop: %s of %s returned status %d\n", call, f->name, (int)st);
        fflush(stderr);
        _exit(3);
    }
}

static const fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};

static void load(Fmu *f, const char *name, const char *dir) {
    char path[8192], mid[256], guid[256], uri[8192];
    f->name = name;
    snprintf(f->dir, sizeof f->dir, "%s", dir);
    snprintf(path, sizeof path, "%s/modelDescription.xml", dir);
    FILE *fh = fopen(path, "rb");
    if (!fh) die("cannot open", path);
    size_t n = fread(f->xml, 1, sizeof f->xml - 1, fh);
    f->xml[n] = 0;
    fclose(fh);
    attr(f->xml, "modelIdentifier", mid, sizeof mid, "modelIdentifier");
    attr(f->xml, "guid", guid, sizeof guid, "guid");
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", dir, mid);
    f->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!f->lib) die("dlopen FMU", dlerror());
    f->instantiate = (Instantiate_t)sym(f, "fmi2Instantiate");
    f->setup = (SetupExperiment_t)sym(f, "fmi2SetupExperiment");
    f->enter_init = (Component_t)sym(f, "fmi2EnterInitializationMode");
    f->exit_init = (Component_t)sym(f, "fmi2ExitInitializationMode");
    f->terminate = (Component_t)sym(f, "fmi2Terminate");
    f->free_instance = (FreeInstance_t)sym(f, "fmi2FreeInstance");
    f->get_real = (GetReal_t)sym(f, "fmi2GetReal");
    f->set_real = (SetReal_t)sym(f, "fmi2SetReal");
    f->do_step = (DoStep_t)sym(f, "fmi2DoStep");
    snprintf(uri, sizeof uri, "file://%s/resources", dir);
    f->c = f->instantiate(name, fmi2CoSimulation, guid, uri, &callbacks, 0, 1);
    if (!f->c) die("fmi2Instantiate failed", name);
    check(f->setup(f->c, 0, 0.0, 0.0, 0, 0.0), f, "fmi2SetupExperiment");
    check(f->enter_init(f->c), f, "fmi2EnterInitializationMode");
    check(f->exit_init(f->c), f, "fmi2ExitInitializationMode");
}

static double get1(Fmu *f, fmi2ValueReference vr) {
    double v;
    check(f->get_real(f->c, &vr, 1, &v), f, "fmi2GetReal");
    return v;
}

static void set1(Fmu *f, fmi2ValueReference vr, double v) {
    check(f->set_real(f->c, &vr, 1, &v), f, "fmi2SetReal");
}

int main(int argc, char **argv) {
    if (argc != 7) {
        fprintf(stderr, "usage: %s LIBPYTHON N H REF_DIR CTRL_DIR PLANT_DIR\n", argv[0]);
        return 1;
    }
    /* 1. libpython first, global: the FMU binaries resolve Py* against it */
    if (strcmp(argv[1], "-") != 0 && !dlopen(argv[1], RTLD_NOW | RTLD_GLOBAL))
        die("dlopen libpython", dlerror());
    long n = strtol(argv[2], NULL, 10);
    double h = strtod(argv[3], NULL);
    static Fmu ref, ctrl, plant;
    load(&ref, "ref", argv[4]);
    load(&ctrl, "ctrl", argv[5]);
    load(&plant, "plant", argv[6]);

    fmi2ValueReference r_y = vr_of(&ref, "y_ref"), r_dy = vr_of(&ref, "dy_ref");
    fmi2ValueReference c_y = vr_of(&ctrl, "y_ref"), c_dy = vr_of(&ctrl, "dy_ref");
    fmi2ValueReference c_ys = vr_of(&ctrl, "y_s"), c_u = vr_of(&ctrl, "u");
    fmi2ValueReference p_u = vr_of(&plant, "u"), p_ys = vr_of(&plant, "y_s"), p_y = vr_of(&plant, "y");

    double y = get1(&plant, p_y), ymax = 0.0;
    for (long k = 0; k < n; k++) {
        double t = k * h; /* never accumulated */
        set1(&ctrl, c_y, get1(&ref, r_y));
        set1(&ctrl, c_dy, get1(&ref, r_dy));
        set1(&ctrl, c_ys, get1(&plant, p_ys));
        check(ctrl.do_step(ctrl.c, t, h, 1), &ctrl, "fmi2DoStep");
        set1(&plant, p_u, get1(&ctrl, c_u));
        check(plant.do_step(plant.c, t, h, 1), &plant, "fmi2DoStep");
        check(ref.do_step(ref.c, t, h, 1), &ref, "fmi2DoStep");
        y = get1(&plant, p_y);
        if (y > ymax) ymax = y;
        if (-y > ymax) ymax = -y;
    }
    printf("steps %ld\n", n);
    printf("h %.17g\n", h);
    printf("max_abs_y %.17g\n", ymax);
    printf("y_final %.17g\n", y);
    fflush(stdout);
    Fmu *all[3] = {&ref, &ctrl, &plant};
    for (int i = 0; i < 3; i++) {
        all[i]->terminate(all[i]->c);
        all[i]->free_instance(all[i]->c);
    }
    return 0; /* 3. exit(): every exit handler runs */
}
