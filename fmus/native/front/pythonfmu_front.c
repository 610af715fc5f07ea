/* The binary a pythonfmu FMU of the project ships under its model identifier, in front
 * of pythonfmu's own (which the build renames to <model>.pythonfmu<suffix> beside it;
 * fmus/native/pythonfmu_front.py, docs/drop-in.md "What the modelDescriptions promise").
 *
 * pythonfmu 0.7.0's binary never compares the GUID an importer passes to fmi2Instantiate
 * with the modelDescription's, and never passes it to the Python slave.  This library:
 *
 *   - fmi2Instantiate: refuses a NULL or wrong GUID (NULL instance, an fmi2Error logged
 *     with both GUIDs) before anything is loaded; otherwise loads pythonfmu's binary from
 *     its own folder (once per process) and forwards the call, its arguments unchanged;
 *   - every other function is forwarded unchanged (the instance pointer is pythonfmu's);
 *     called before any instantiate succeeded, it answers fmi2Error (fmi2FreeInstance:
 *     nothing), since no instance of this FMU can exist then;
 *   - fmi2GetTypesPlatform and fmi2GetVersion answer "default" and "2.0" (pythonfmu's).
 *
 * Built per FMU with -DFRONT_MODEL="\"<model>\"" -DFRONT_GUID="\"{...}\"" and
 * -DFRONT_BACKEND="\"<model>.pythonfmu\"" (the file name without the platform suffix).
 * Its only state is the process-wide table of pythonfmu's functions (loaded once, under
 * pthread_once / InitOnceExecuteOnce), and it allocates nothing.
 */
#if !defined(_WIN32)
#define _GNU_SOURCE 1 /* dladdr (glibc) */
#endif

#include <stdio.h>
#include <string.h>

#include "fmi2.h"

#if defined(_WIN32)
#include <windows.h>
#else
#include <dlfcn.h>
#include <pthread.h>
#endif

#if !defined(FRONT_MODEL) || !defined(FRONT_GUID) || !defined(FRONT_BACKEND)
#error "build with -DFRONT_MODEL, -DFRONT_GUID and -DFRONT_BACKEND (fmus/native/pythonfmu_front.py)"
#endif

#if defined(_WIN32)
#define FRONT_SUFFIX ".dll"
#elif defined(__APPLE__)
#define FRONT_SUFFIX ".dylib"
#else
#define FRONT_SUFFIX ".so"
#endif

/* every function forwarded as it is: return type, name, parameters, arguments */
#define FRONT_FORWARDED(X)                                                                           \
    X(fmi2Status, fmi2SetDebugLogging, (fmi2Component c, fmi2Boolean a, size_t n, const fmi2String k[]), \
      (c, a, n, k))                                                                                  \
    X(fmi2Status, fmi2SetupExperiment,                                                               \
      (fmi2Component c, fmi2Boolean td, fmi2Real tol, fmi2Real t0, fmi2Boolean sd, fmi2Real t1),     \
      (c, td, tol, t0, sd, t1))                                                                      \
    X(fmi2Status, fmi2EnterInitializationMode, (fmi2Component c), (c))                               \
    X(fmi2Status, fmi2ExitInitializationMode, (fmi2Component c), (c))                                \
    X(fmi2Status, fmi2Terminate, (fmi2Component c), (c))                                             \
    X(fmi2Status, fmi2Reset, (fmi2Component c), (c))                                                 \
    X(fmi2Status, fmi2GetReal, (fmi2Component c, const fmi2ValueReference r[], size_t n, fmi2Real v[]), \
      (c, r, n, v))                                                                                  \
    X(fmi2Status, fmi2GetInteger,                                                                    \
      (fmi2Component c, const fmi2ValueReference r[], size_t n, fmi2Integer v[]), (c, r, n, v))      \
    X(fmi2Status, fmi2GetBoolean,                                                                    \
      (fmi2Component c, const fmi2ValueReference r[], size_t n, fmi2Boolean v[]), (c, r, n, v))      \
    X(fmi2Status, fmi2GetString,                                                                     \
      (fmi2Component c, const fmi2ValueReference r[], size_t n, fmi2String v[]), (c, r, n, v))       \
    X(fmi2Status, fmi2SetReal,                                                                       \
      (fmi2Component c, const fmi2ValueReference r[], size_t n, const fmi2Real v[]), (c, r, n, v))   \
    X(fmi2Status, fmi2SetInteger,                                                                    \
      (fmi2Component c, const fmi2ValueReference r[], size_t n, const fmi2Integer v[]), (c, r, n, v)) \
    X(fmi2Status, fmi2SetBoolean,                                                                    \
      (fmi2Component c, const fmi2ValueReference r[], size_t n, const fmi2Boolean v[]), (c, r, n, v)) \
    X(fmi2Status, fmi2SetString,                                                                     \
      (fmi2Component c, const fmi2ValueReference r[], size_t n, const fmi2String v[]), (c, r, n, v)) \
    X(fmi2Status, fmi2GetFMUstate, (fmi2Component c, fmi2FMUstate * s), (c, s))                      \
    X(fmi2Status, fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate s), (c, s))                        \
    X(fmi2Status, fmi2FreeFMUstate, (fmi2Component c, fmi2FMUstate * s), (c, s))                     \
    X(fmi2Status, fmi2SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate s, size_t * n), (c, s, n)) \
    X(fmi2Status, fmi2SerializeFMUstate, (fmi2Component c, fmi2FMUstate s, fmi2Byte b[], size_t n),  \
      (c, s, b, n))                                                                                  \
    X(fmi2Status, fmi2DeSerializeFMUstate,                                                           \
      (fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate * s), (c, b, n, s))               \
    X(fmi2Status, fmi2GetDirectionalDerivative,                                                      \
      (fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference k[],       \
       size_t nk, const fmi2Real dk[], fmi2Real du[]),                                               \
      (c, u, nu, k, nk, dk, du))                                                                     \
    X(fmi2Status, fmi2SetRealInputDerivatives,                                                       \
      (fmi2Component c, const fmi2ValueReference r[], size_t n, const fmi2Integer o[],               \
       const fmi2Real v[]),                                                                          \
      (c, r, n, o, v))                                                                               \
    X(fmi2Status, fmi2GetRealOutputDerivatives,                                                      \
      (fmi2Component c, const fmi2ValueReference r[], size_t n, const fmi2Integer o[], fmi2Real v[]), \
      (c, r, n, o, v))                                                                               \
    X(fmi2Status, fmi2DoStep, (fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean p), (c, t, h, p)) \
    X(fmi2Status, fmi2CancelStep, (fmi2Component c), (c))                                            \
    X(fmi2Status, fmi2GetStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Status * v), (c, s, v)) \
    X(fmi2Status, fmi2GetRealStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Real * v), (c, s, v)) \
    X(fmi2Status, fmi2GetIntegerStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Integer * v),  \
      (c, s, v))                                                                                     \
    X(fmi2Status, fmi2GetBooleanStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Boolean * v),  \
      (c, s, v))                                                                                     \
    X(fmi2Status, fmi2GetStringStatus, (fmi2Component c, const fmi2StatusKind s, fmi2String * v),    \
      (c, s, v))

typedef fmi2Component (*InstantiateFn)(fmi2String, fmi2Type, fmi2String, fmi2String,
                                       const fmi2CallbackFunctions *, fmi2Boolean, fmi2Boolean);
typedef void (*FreeInstanceFn)(fmi2Component);

#define FRONT_FIELD(ret, name, params, args) ret(*name) params;
typedef struct {
    InstantiateFn fmi2Instantiate;
    FreeInstanceFn fmi2FreeInstance;
    FRONT_FORWARDED(FRONT_FIELD)
} Backend;
#undef FRONT_FIELD

static Backend backend;       /* pythonfmu's functions, filled once */
static int backend_ok;        /* 1 once every function of the table was found */
static char backend_err[1024]; /* why the load failed (logged at every fmi2Instantiate) */

#if defined(_WIN32)
typedef FARPROC Symbol;
static HMODULE backend_lib;
static INIT_ONCE backend_once = INIT_ONCE_STATIC_INIT;

static Symbol find(const char *name) { return GetProcAddress(backend_lib, name); }

static int open_backend(void) {
    HMODULE self = NULL;
    wchar_t path[32768];
    DWORD n;
    wchar_t *slash;
    const char *b = FRONT_BACKEND FRONT_SUFFIX;
    size_t i, len = strlen(b);
    if (!GetModuleHandleExW(GET_MODULE_HANDLE_EX_FLAG_FROM_ADDRESS | GET_MODULE_HANDLE_EX_FLAG_UNCHANGED_REFCOUNT,
                            (LPCWSTR)(void *)&open_backend, &self)) {
        snprintf(backend_err, sizeof backend_err, "cannot find its own library (GetModuleHandleExW error %lu)",
                 (unsigned long)GetLastError());
        return 0;
    }
    n = GetModuleFileNameW(self, path, (DWORD)(sizeof path / sizeof path[0]));
    slash = wcsrchr(path, L'\\');
    if (n == 0 || n >= sizeof path / sizeof path[0] - len - 1 || slash == NULL) {
        snprintf(backend_err, sizeof backend_err, "cannot read its own library's path");
        return 0;
    }
    for (i = 0; i <= len; i++) slash[1 + i] = (wchar_t)(unsigned char)b[i];
    backend_lib = LoadLibraryExW(path, NULL, LOAD_WITH_ALTERED_SEARCH_PATH);
    if (backend_lib == NULL) {
        snprintf(backend_err, sizeof backend_err,
                 "cannot load pythonfmu's binary %s beside it (LoadLibraryExW error %lu: it needs the "
                 "Python DLL it was built for on the search path)",
                 b, (unsigned long)GetLastError());
        return 0;
    }
    return 1;
}
#else
typedef void *Symbol;
static void *backend_lib;
static pthread_once_t backend_once = PTHREAD_ONCE_INIT;

static Symbol find(const char *name) { return dlsym(backend_lib, name); }

static int open_backend(void) {
    Dl_info self;
    char path[4096];
    const char *slash;
    size_t dir;
    if (dladdr((void *)&open_backend, &self) == 0 || self.dli_fname == NULL) {
        snprintf(backend_err, sizeof backend_err, "cannot find its own library (dladdr)");
        return 0;
    }
    slash = strrchr(self.dli_fname, '/');
    dir = slash ? (size_t)(slash - self.dli_fname) + 1 : 0;
    if (dir + sizeof(FRONT_BACKEND FRONT_SUFFIX) > sizeof path) {
        snprintf(backend_err, sizeof backend_err, "its own library's path is longer than %zu bytes",
                 sizeof path - sizeof(FRONT_BACKEND FRONT_SUFFIX));
        return 0;
    }
    memcpy(path, self.dli_fname, dir);
    memcpy(path + dir, FRONT_BACKEND FRONT_SUFFIX, sizeof(FRONT_BACKEND FRONT_SUFFIX));
    /* RTLD_LOCAL: pythonfmu's fmi2* never shadow this library's for the host */
    backend_lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (backend_lib == NULL) {
        const char *e = dlerror();
        snprintf(backend_err, sizeof backend_err, "cannot load pythonfmu's binary %s: %s", path,
                 e ? e : "unknown dlopen error");
        return 0;
    }
    return 1;
}
#endif

#define FRONT_LOAD(ret, name, params, args)                                                         \
    if ((*(Symbol *)&backend.name = find(#name)) == NULL) missing = #name;

static void load_backend(void) {
    const char *missing = NULL;
    if (!open_backend()) return;
    *(Symbol *)&backend.fmi2Instantiate = find("fmi2Instantiate");
    if (backend.fmi2Instantiate == NULL) missing = "fmi2Instantiate";
    *(Symbol *)&backend.fmi2FreeInstance = find("fmi2FreeInstance");
    if (backend.fmi2FreeInstance == NULL) missing = "fmi2FreeInstance";
    FRONT_FORWARDED(FRONT_LOAD)
    if (missing != NULL) {
        snprintf(backend_err, sizeof backend_err, "pythonfmu's binary %s has no function %s",
                 FRONT_BACKEND FRONT_SUFFIX, missing);
        return;
    }
    backend_ok = 1;
}
#undef FRONT_LOAD

#if defined(_WIN32)
static BOOL CALLBACK load_backend_once(PINIT_ONCE once, PVOID param, PVOID *context) {
    (void)once;
    (void)param;
    (void)context;
    load_backend();
    return TRUE;
}
static void ensure_backend(void) { InitOnceExecuteOnce(&backend_once, load_backend_once, NULL, NULL); }
#else
static void ensure_backend(void) { pthread_once(&backend_once, load_backend); }
#endif

/* the message is passed as the format, every '%' doubled (as the native glue does: hosts
   such as fmpy read no variadic arguments, printf-style hosts print it as it is) */
static void refuse(const fmi2CallbackFunctions *functions, fmi2String instanceName, const char *message) {
    char esc[2 * 1400];
    size_t i, j = 0;
    if (functions == NULL || functions->logger == NULL) return;
    for (i = 0; message[i] != '\0' && j + 2 < sizeof esc; i++) {
        if (message[i] == '%') esc[j++] = '%';
        esc[j++] = message[i];
    }
    esc[j] = '\0';
    functions->logger(functions->componentEnvironment, instanceName ? instanceName : FRONT_MODEL, fmi2Error,
                      "logStatusError", esc);
}

FMI2_EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
FMI2_EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

FMI2_EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                                          fmi2String fmuResourceLocation,
                                          const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                                          fmi2Boolean loggingOn) {
    char msg[1400];
    if (fmuGUID == NULL || strcmp(fmuGUID, FRONT_GUID) != 0) {
        snprintf(msg, sizeof msg, "fmi2Instantiate: GUID %.200s does not match %s's %s",
                 fmuGUID ? fmuGUID : "NULL", FRONT_MODEL, FRONT_GUID);
        refuse(functions, instanceName, msg);
        return NULL;
    }
    ensure_backend();
    if (!backend_ok) {
        snprintf(msg, sizeof msg, "fmi2Instantiate: %s", backend_err);
        refuse(functions, instanceName, msg);
        return NULL;
    }
    return backend.fmi2Instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, functions, visible,
                                   loggingOn);
}

FMI2_EXPORT void fmi2FreeInstance(fmi2Component c) {
    if (backend_ok) backend.fmi2FreeInstance(c);
}

#define FRONT_BODY(ret, name, params, args)                                                         \
    FMI2_EXPORT ret name params {                                                                   \
        if (!backend_ok) return fmi2Error;                                                          \
        return backend.name args;                                                                   \
    }
FRONT_FORWARDED(FRONT_BODY)
#undef FRONT_BODY
