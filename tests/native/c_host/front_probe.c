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

typedef struct {
    void (*logger)(void *, const char *, int, const char *, const char *, ...);
    void *(*alloc)(size_t, size_t);
    void (*release)(void *);
    void *step_finished;
    void *env;
} Callbacks;

static void logger(void *env, const char *inst, int status, const char *cat, const char *fmt, ...)
{
    va_list ap;
    (void)env;
    (void)inst;
    (void)cat;
    printf("log %d ", status);
    va_start(ap, fmt);
    vprintf(fmt, ap);
    va_end(ap);
    printf("\n");
}

int main(int argc, char **argv)
{
    void *lib, *c;
    const char *(*version)(void);
    const char *(*types)(void);
    int (*do_step)(void *, double, double, int);
    void (*free_instance)(void *);
    void *(*instantiate)(const char *, int, const char *, const char *, const Callbacks *, int, int);
    Callbacks cb;
    if (argc != 4) {
        fprintf(stderr, "usage: front_probe LIBRARY GUID RESOURCE_URI\n");
        return 2;
    }
    cb.logger = logger;
    cb.alloc = NULL;
    cb.release = NULL;
    cb.step_finished = NULL;
    cb.env = NULL;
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
    c = instantiate("probe", 1, strcmp(argv[2], "NULL") == 0 ? NULL : argv[2], argv[3], &cb, 0, 0);
    printf("instance %s\n", c ? "ok" : "NULL");
    fflush(stdout);
    return 0;
}
