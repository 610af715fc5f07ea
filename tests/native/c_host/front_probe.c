/*
 * Probe of the project's front in a pythonfmu FMU (fmus/native/front/pythonfmu_front.c)
 * from a plain C host, natively or cross-compiled for Windows and run under wine:
 *
 *     front_probe LIBRARY GUID RESOURCE_URI
 *
 * prints one line per call: the version and types platform, a doStep and a
 * freeInstance on no instance, then fmi2Instantiate with GUID (every logged message as
 * "log <status> <message>", then "instance NULL" or "instance ok").  No Python is
 * loaded by this host: a right GUID gets as far as loading pythonfmu's binary.
 */
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

/* the FMI 2.0 types: the header the native FMUs are built with */
#include "../../../fmus/native/common/fmi2.h"

#if defined(_WIN32)
#include <windows.h>
static void *open_lib(const char *path) { return (void *)LoadLibraryA(path); }
static void *find(void *lib, const char *name)
{
    FARPROC p = GetProcAddress((HMODULE)lib, name);
    void *q;
    memcpy(&q, &p, sizeof q);
    return q;
}
#else
#include <dlfcn.h>
static void *open_lib(const char *path) { return dlopen(path, RTLD_NOW | RTLD_LOCAL); }
static void *find(void *lib, const char *name) { return dlsym(lib, name); }
#endif

static void logger(fmi2ComponentEnvironment env, fmi2String inst, fmi2Status status, fmi2String cat,
                   fmi2String fmt, ...)
{
    va_list ap;
    (void)env;
    (void)inst;
    (void)cat;
    printf("log %d ", (int)status);
    va_start(ap, fmt);
    vprintf(fmt, ap);
    va_end(ap);
    printf("\n");
}

static const fmi2CallbackFunctions CB = {logger, NULL, NULL, NULL, NULL};

int main(int argc, char **argv)
{
    void *lib;
    fmi2Component c;
    const char *(*version)(void);
    const char *(*types)(void);
    fmi2Status (*do_step)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean);
    void (*free_instance)(fmi2Component);
    fmi2Component (*instantiate)(fmi2String, fmi2Type, fmi2String, fmi2String, const fmi2CallbackFunctions *,
                                 fmi2Boolean, fmi2Boolean);
    if (argc != 4) {
        fprintf(stderr, "usage: front_probe LIBRARY GUID RESOURCE_URI\n");
        return 2;
    }
    lib = open_lib(argv[1]);
    if (lib == NULL) {
        printf("cannot load %s\n", argv[1]);
        return 1;
    }
    *(void **)&version = find(lib, "fmi2GetVersion");
    *(void **)&types = find(lib, "fmi2GetTypesPlatform");
    *(void **)&do_step = find(lib, "fmi2DoStep");
    *(void **)&free_instance = find(lib, "fmi2FreeInstance");
    *(void **)&instantiate = find(lib, "fmi2Instantiate");
    if (!version || !types || !do_step || !free_instance || !instantiate) {
        printf("missing fmi2 functions\n");
        return 1;
    }
    printf("version %s\n", version());
    printf("platform %s\n", types());
    printf("doStep before instantiate %d\n", do_step(NULL, 0.0, 5e-5, 1));
    free_instance(NULL);
    printf("freeInstance before instantiate returned\n");
    c = instantiate("probe", fmi2CoSimulation, strcmp(argv[2], "NULL") == 0 ? NULL : argv[2], argv[3], &CB, 0, 0);
    printf("instance %s\n", c ? "ok" : "NULL");
    fflush(stdout);
    return 0;
}
