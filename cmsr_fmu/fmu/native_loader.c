/*
 * The binary of a pythonfmu FMU (CMSR.fmu, the example controllers) for hosts without Python
 * (OMSimulator, Simulink, Dymola, C programs): FMI 2.0, or FMI 3.0 when compiled with
 * -DFMI_VERSION=3.
 *
 * pythonfmu's wrapper (shipped next to this library as <id>.pythonfmu.so, where <id>.so is this
 * library's own file name, the FMU's model identifier) takes the Python C API from the process
 * that loads it; numpy's and scipy's extension modules also expect those symbols in the global
 * scope.  This loader therefore, on the first FMI call:
 *   1. if no Python is in the process yet, loads libpython with RTLD_GLOBAL: the path from the
 *      environment variable CMSR_FMU_LIBPYTHON, else the one recorded when the FMU was built
 *      (resources/python.txt), and sets PYTHONHOME and PYTHONPATH (unless the host set them) to
 *      the build's Python installation and site-packages, so that the interpreter finds numpy,
 *      scipy and the rest;
 *   2. loads the pythonfmu wrapper from its own folder and forwards every function of the FMI
 *      version to it.
 * In a Python host (FMPy, libcosimpy...) step 1 is skipped: the host's interpreter is used.
 * If anything is missing, the instantiate functions return NULL after logging the reason.
 * Compiled by cmsr_fmu/fmu/build.py (attach_native_loader: cc -shared -fPIC -O2 ... -ldl).
 */
#ifndef _GNU_SOURCE
#define _GNU_SOURCE /* dladdr */
#endif
#include <dlfcn.h>
#include <limits.h>
#include <pthread.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#ifndef FMI_VERSION
#define FMI_VERSION 2
#endif
#define EXPORT __attribute__((visibility("default")))

/* ----- the function table of each FMI version ------------------------------------------------
 * FUNCTIONS(X) lists X(return type, name, (parameters), (arguments), value returned before the
 * wrapper is loaded) for every function forwarded as is; INSTANTIATE(X) lists the instantiate
 * functions as X(name, (parameters), (arguments), statement logging `problem` to the host);
 * FREE_INSTANCE names the function that frees an instance. */
#if FMI_VERSION == 2
typedef void *Instance;
#ifndef fmi2FunctionTypes_h /* the standard's types, unless its header was included first (a test does, to
                               check every signature against the standard's declarations) */
typedef void *fmi2ComponentEnvironment;
typedef void *fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef const char *fmi2String;
typedef char fmi2Byte;
typedef int fmi2Status;
typedef int fmi2Type;
typedef int fmi2StatusKind;
typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String, fmi2String, ...);
typedef struct {
    fmi2CallbackLogger logger;
    void *allocateMemory;
    void *freeMemory;
    void *stepFinished;
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;
enum { fmi2Error = 3 };
#endif

#define STATE_FREE(X, name) X(fmi2Status, name, (Instance c), (c), fmi2Error)
#define ACCESS(X, T)                                                                                         \
    X(fmi2Status, fmi2Get##T, (Instance c, const fmi2ValueReference vr[], size_t n, fmi2##T v[]), (c, vr, n, v), \
      fmi2Error)                                                                                             \
    X(fmi2Status, fmi2Set##T, (Instance c, const fmi2ValueReference vr[], size_t n, const fmi2##T v[]),       \
      (c, vr, n, v), fmi2Error)
#define STATUS(X, name, T) X(fmi2Status, name, (Instance c, const fmi2StatusKind k, T * v), (c, k, v), fmi2Error)
#define FUNCTIONS(X)                                                                                         \
    X(const char *, fmi2GetTypesPlatform, (void), (), "default")                                             \
    X(const char *, fmi2GetVersion, (void), (), "2.0")                                                       \
    X(fmi2Status, fmi2SetDebugLogging, (Instance c, fmi2Boolean on, size_t n, const fmi2String cats[]),       \
      (c, on, n, cats), fmi2Error)                                                                           \
    X(fmi2Status, fmi2SetupExperiment,                                                                       \
      (Instance c, fmi2Boolean tol_on, fmi2Real tol, fmi2Real t0, fmi2Boolean stop_on, fmi2Real stop),        \
      (c, tol_on, tol, t0, stop_on, stop), fmi2Error)                                                        \
    STATE_FREE(X, fmi2EnterInitializationMode) STATE_FREE(X, fmi2ExitInitializationMode)                     \
    STATE_FREE(X, fmi2Terminate) STATE_FREE(X, fmi2Reset) STATE_FREE(X, fmi2CancelStep)                      \
    ACCESS(X, Real) ACCESS(X, Integer) ACCESS(X, Boolean) ACCESS(X, String)                                  \
    X(fmi2Status, fmi2GetFMUstate, (Instance c, fmi2FMUstate *s), (c, s), fmi2Error)                         \
    X(fmi2Status, fmi2SetFMUstate, (Instance c, fmi2FMUstate s), (c, s), fmi2Error)                          \
    X(fmi2Status, fmi2FreeFMUstate, (Instance c, fmi2FMUstate *s), (c, s), fmi2Error)                        \
    X(fmi2Status, fmi2SerializedFMUstateSize, (Instance c, fmi2FMUstate s, size_t *n), (c, s, n), fmi2Error) \
    X(fmi2Status, fmi2SerializeFMUstate, (Instance c, fmi2FMUstate s, fmi2Byte b[], size_t n), (c, s, b, n), \
      fmi2Error)                                                                                             \
    X(fmi2Status, fmi2DeSerializeFMUstate, (Instance c, const fmi2Byte b[], size_t n, fmi2FMUstate *s),      \
      (c, b, n, s), fmi2Error)                                                                               \
    X(fmi2Status, fmi2GetDirectionalDerivative,                                                              \
      (Instance c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[], size_t nz,          \
       const fmi2Real dv[], fmi2Real dz[]),                                                                   \
      (c, u, nu, z, nz, dv, dz), fmi2Error)                                                                  \
    X(fmi2Status, fmi2SetRealInputDerivatives,                                                               \
      (Instance c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], const fmi2Real v[]),       \
      (c, vr, n, o, v), fmi2Error)                                                                           \
    X(fmi2Status, fmi2GetRealOutputDerivatives,                                                              \
      (Instance c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], fmi2Real v[]),             \
      (c, vr, n, o, v), fmi2Error)                                                                           \
    X(fmi2Status, fmi2DoStep, (Instance c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior), (c, t, h, no_prior), \
      fmi2Error)                                                                                             \
    STATUS(X, fmi2GetStatus, fmi2Status) STATUS(X, fmi2GetRealStatus, fmi2Real)                              \
    STATUS(X, fmi2GetIntegerStatus, fmi2Integer) STATUS(X, fmi2GetBooleanStatus, fmi2Boolean)                \
    STATUS(X, fmi2GetStringStatus, fmi2String)
#define LOG_TO_HOST(cb, name)                                                                                \
    if (cb && cb->logger) cb->logger(cb->componentEnvironment, name, fmi2Error, "logError", "%s", problem);   \
    else fprintf(stderr, "%s\n", problem)
#define INSTANTIATE(X)                                                                                       \
    X(fmi2Instantiate,                                                                                       \
      (fmi2String name, fmi2Type type, fmi2String guid, fmi2String resources, const fmi2CallbackFunctions *cb, \
       fmi2Boolean visible, fmi2Boolean logging),                                                             \
      (name, type, guid, resources, cb, visible, logging), LOG_TO_HOST(cb, name))
#define FREE_INSTANCE fmi2FreeInstance

#elif FMI_VERSION == 3
typedef void *Instance;
#ifndef fmi3FunctionTypes_h /* as for FMI 2.0 */
typedef void *fmi3InstanceEnvironment;
typedef void *fmi3FMUState;
typedef uint32_t fmi3ValueReference;
typedef float fmi3Float32;
typedef double fmi3Float64;
typedef int8_t fmi3Int8;
typedef uint8_t fmi3UInt8;
typedef int16_t fmi3Int16;
typedef uint16_t fmi3UInt16;
typedef int32_t fmi3Int32;
typedef uint32_t fmi3UInt32;
typedef int64_t fmi3Int64;
typedef uint64_t fmi3UInt64;
typedef bool fmi3Boolean;
typedef const char *fmi3String;
typedef uint8_t fmi3Byte;
typedef const fmi3Byte *fmi3Binary;
typedef bool fmi3Clock;
typedef int fmi3Status;
typedef int fmi3DependencyKind;
typedef int fmi3IntervalQualifier;
typedef void (*fmi3LogMessageCallback)(fmi3InstanceEnvironment, fmi3Status, fmi3String, fmi3String);
typedef void (*fmi3IntermediateUpdateCallback)(fmi3InstanceEnvironment, fmi3Float64, fmi3Boolean, fmi3Boolean,
                                               fmi3Boolean, fmi3Boolean, fmi3Boolean *, fmi3Float64 *);
typedef void (*fmi3ClockUpdateCallback)(fmi3InstanceEnvironment);
typedef void (*fmi3LockPreemptionCallback)(void);
typedef void (*fmi3UnlockPreemptionCallback)(void);
enum { fmi3Error = 3 };
#endif

#define STATE_FREE(X, name) X(fmi3Status, name, (Instance c), (c), fmi3Error)
#define ACCESS(X, T)                                                                                          \
    X(fmi3Status, fmi3Get##T, (Instance c, const fmi3ValueReference vr[], size_t n, fmi3##T v[], size_t nv),   \
      (c, vr, n, v, nv), fmi3Error)                                                                           \
    X(fmi3Status, fmi3Set##T,                                                                                 \
      (Instance c, const fmi3ValueReference vr[], size_t n, const fmi3##T v[], size_t nv), (c, vr, n, v, nv),  \
      fmi3Error)
#define DERIVATIVE(X, name)                                                                                   \
    X(fmi3Status, name,                                                                                       \
      (Instance c, const fmi3ValueReference u[], size_t nu, const fmi3ValueReference k[], size_t nk,           \
       const fmi3Float64 seed[], size_t ns, fmi3Float64 out[], size_t no),                                     \
      (c, u, nu, k, nk, seed, ns, out, no), fmi3Error)
#define VALUES(X, name, T) /* clock intervals and shifts: arrays without a count of values */               \
    X(fmi3Status, name, (Instance c, const fmi3ValueReference vr[], size_t n, T v[]), (c, vr, n, v), fmi3Error)
#define FRACTIONS(X, name, T)                                                                                 \
    X(fmi3Status, name, (Instance c, const fmi3ValueReference vr[], size_t n, T counters[], T resolutions[]), \
      (c, vr, n, counters, resolutions), fmi3Error)
#define FUNCTIONS(X)                                                                                          \
    X(const char *, fmi3GetVersion, (void), (), "3.0")                                                        \
    X(fmi3Status, fmi3SetDebugLogging, (Instance c, fmi3Boolean on, size_t n, const fmi3String cats[]),        \
      (c, on, n, cats), fmi3Error)                                                                            \
    X(fmi3Status, fmi3EnterInitializationMode,                                                                \
      (Instance c, fmi3Boolean tol_on, fmi3Float64 tol, fmi3Float64 t0, fmi3Boolean stop_on, fmi3Float64 stop), \
      (c, tol_on, tol, t0, stop_on, stop), fmi3Error)                                                         \
    STATE_FREE(X, fmi3ExitInitializationMode) STATE_FREE(X, fmi3EnterEventMode) STATE_FREE(X, fmi3Terminate)   \
    STATE_FREE(X, fmi3Reset) STATE_FREE(X, fmi3EnterConfigurationMode) STATE_FREE(X, fmi3ExitConfigurationMode) \
    STATE_FREE(X, fmi3EvaluateDiscreteStates) STATE_FREE(X, fmi3EnterContinuousTimeMode)                      \
    STATE_FREE(X, fmi3EnterStepMode)                                                                          \
    ACCESS(X, Float32) ACCESS(X, Float64) ACCESS(X, Int8) ACCESS(X, UInt8) ACCESS(X, Int16) ACCESS(X, UInt16)  \
    ACCESS(X, Int32) ACCESS(X, UInt32) ACCESS(X, Int64) ACCESS(X, UInt64) ACCESS(X, Boolean) ACCESS(X, String) \
    X(fmi3Status, fmi3GetBinary,                                                                              \
      (Instance c, const fmi3ValueReference vr[], size_t n, size_t sizes[], fmi3Binary v[], size_t nv),        \
      (c, vr, n, sizes, v, nv), fmi3Error)                                                                    \
    X(fmi3Status, fmi3SetBinary,                                                                              \
      (Instance c, const fmi3ValueReference vr[], size_t n, const size_t sizes[], const fmi3Binary v[],        \
       size_t nv),                                                                                             \
      (c, vr, n, sizes, v, nv), fmi3Error)                                                                    \
    VALUES(X, fmi3GetClock, fmi3Clock) VALUES(X, fmi3SetClock, const fmi3Clock)                               \
    X(fmi3Status, fmi3GetNumberOfVariableDependencies, (Instance c, fmi3ValueReference vr, size_t *n),         \
      (c, vr, n), fmi3Error)                                                                                  \
    X(fmi3Status, fmi3GetVariableDependencies,                                                                \
      (Instance c, fmi3ValueReference dependent, size_t at_dependent[], fmi3ValueReference independents[],     \
       size_t at_independents[], fmi3DependencyKind kinds[], size_t n),                                        \
      (c, dependent, at_dependent, independents, at_independents, kinds, n), fmi3Error)                       \
    X(fmi3Status, fmi3GetFMUState, (Instance c, fmi3FMUState *s), (c, s), fmi3Error)                          \
    X(fmi3Status, fmi3SetFMUState, (Instance c, fmi3FMUState s), (c, s), fmi3Error)                           \
    X(fmi3Status, fmi3FreeFMUState, (Instance c, fmi3FMUState *s), (c, s), fmi3Error)                         \
    X(fmi3Status, fmi3SerializedFMUStateSize, (Instance c, fmi3FMUState s, size_t *n), (c, s, n), fmi3Error)  \
    X(fmi3Status, fmi3SerializeFMUState, (Instance c, fmi3FMUState s, fmi3Byte b[], size_t n), (c, s, b, n),  \
      fmi3Error)                                                                                              \
    X(fmi3Status, fmi3DeserializeFMUState, (Instance c, const fmi3Byte b[], size_t n, fmi3FMUState *s),       \
      (c, b, n, s), fmi3Error)                                                                                \
    DERIVATIVE(X, fmi3GetDirectionalDerivative) DERIVATIVE(X, fmi3GetAdjointDerivative)                       \
    X(fmi3Status, fmi3GetIntervalDecimal,                                                                     \
      (Instance c, const fmi3ValueReference vr[], size_t n, fmi3Float64 intervals[], fmi3IntervalQualifier q[]), \
      (c, vr, n, intervals, q), fmi3Error)                                                                    \
    X(fmi3Status, fmi3GetIntervalFraction,                                                                    \
      (Instance c, const fmi3ValueReference vr[], size_t n, fmi3UInt64 counters[], fmi3UInt64 resolutions[],   \
       fmi3IntervalQualifier q[]),                                                                             \
      (c, vr, n, counters, resolutions, q), fmi3Error)                                                        \
    VALUES(X, fmi3GetShiftDecimal, fmi3Float64) FRACTIONS(X, fmi3GetShiftFraction, fmi3UInt64)               \
    VALUES(X, fmi3SetIntervalDecimal, const fmi3Float64) FRACTIONS(X, fmi3SetIntervalFraction, const fmi3UInt64) \
    VALUES(X, fmi3SetShiftDecimal, const fmi3Float64) FRACTIONS(X, fmi3SetShiftFraction, const fmi3UInt64)    \
    X(fmi3Status, fmi3UpdateDiscreteStates,                                                                   \
      (Instance c, fmi3Boolean *update, fmi3Boolean *terminate, fmi3Boolean *nominals, fmi3Boolean *values,    \
       fmi3Boolean *next_defined, fmi3Float64 *next),                                                          \
      (c, update, terminate, nominals, values, next_defined, next), fmi3Error)                                \
    X(fmi3Status, fmi3CompletedIntegratorStep,                                                                \
      (Instance c, fmi3Boolean no_prior, fmi3Boolean *enter_event, fmi3Boolean *terminate),                    \
      (c, no_prior, enter_event, terminate), fmi3Error)                                                       \
    X(fmi3Status, fmi3SetTime, (Instance c, fmi3Float64 t), (c, t), fmi3Error)                                \
    X(fmi3Status, fmi3SetContinuousStates, (Instance c, const fmi3Float64 x[], size_t n), (c, x, n), fmi3Error) \
    X(fmi3Status, fmi3GetContinuousStateDerivatives, (Instance c, fmi3Float64 dx[], size_t n), (c, dx, n),    \
      fmi3Error)                                                                                              \
    X(fmi3Status, fmi3GetEventIndicators, (Instance c, fmi3Float64 z[], size_t n), (c, z, n), fmi3Error)      \
    X(fmi3Status, fmi3GetContinuousStates, (Instance c, fmi3Float64 x[], size_t n), (c, x, n), fmi3Error)     \
    X(fmi3Status, fmi3GetNominalsOfContinuousStates, (Instance c, fmi3Float64 x[], size_t n), (c, x, n),      \
      fmi3Error)                                                                                              \
    X(fmi3Status, fmi3GetNumberOfEventIndicators, (Instance c, size_t *n), (c, n), fmi3Error)                 \
    X(fmi3Status, fmi3GetNumberOfContinuousStates, (Instance c, size_t *n), (c, n), fmi3Error)                \
    X(fmi3Status, fmi3GetOutputDerivatives,                                                                   \
      (Instance c, const fmi3ValueReference vr[], size_t n, const fmi3Int32 orders[], fmi3Float64 v[],         \
       size_t nv),                                                                                             \
      (c, vr, n, orders, v, nv), fmi3Error)                                                                   \
    X(fmi3Status, fmi3DoStep,                                                                                 \
      (Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean no_prior, fmi3Boolean *event_needed,              \
       fmi3Boolean *terminate, fmi3Boolean *early, fmi3Float64 *last_time),                                    \
      (c, t, h, no_prior, event_needed, terminate, early, last_time), fmi3Error)                              \
    X(fmi3Status, fmi3ActivateModelPartition, (Instance c, fmi3ValueReference clock, fmi3Float64 t),           \
      (c, clock, t), fmi3Error)
#define LOG_TO_HOST(log, env)                                                                                 \
    if (log) log(env, fmi3Error, "logStatusError", problem);                                                  \
    else fprintf(stderr, "%s\n", problem)
#define INSTANTIATE(X)                                                                                        \
    X(fmi3InstantiateModelExchange,                                                                           \
      (fmi3String name, fmi3String token, fmi3String resources, fmi3Boolean visible, fmi3Boolean logging,      \
       fmi3InstanceEnvironment env, fmi3LogMessageCallback log),                                               \
      (name, token, resources, visible, logging, env, log), LOG_TO_HOST(log, env))                            \
    X(fmi3InstantiateCoSimulation,                                                                            \
      (fmi3String name, fmi3String token, fmi3String resources, fmi3Boolean visible, fmi3Boolean logging,      \
       fmi3Boolean event_mode, fmi3Boolean early_return, const fmi3ValueReference required[], size_t n_required, \
       fmi3InstanceEnvironment env, fmi3LogMessageCallback log, fmi3IntermediateUpdateCallback update),        \
      (name, token, resources, visible, logging, event_mode, early_return, required, n_required, env, log,     \
       update),                                                                                                \
      LOG_TO_HOST(log, env))                                                                                  \
    X(fmi3InstantiateScheduledExecution,                                                                      \
      (fmi3String name, fmi3String token, fmi3String resources, fmi3Boolean visible, fmi3Boolean logging,      \
       fmi3InstanceEnvironment env, fmi3LogMessageCallback log, fmi3ClockUpdateCallback clock,                 \
       fmi3LockPreemptionCallback lock, fmi3UnlockPreemptionCallback unlock),                                  \
      (name, token, resources, visible, logging, env, log, clock, lock, unlock), LOG_TO_HOST(log, env))
#define FREE_INSTANCE fmi3FreeInstance
#else
#error "FMI_VERSION must be 2 or 3"
#endif

/* ----- the loader, the same for every FMI version --------------------------------------------- */
#define NAME(x) #x
#define STRING(x) NAME(x)
#define DECLARE(ret, name, params, args, fallback) static ret(*real_##name) params;
#define DECLARE_INSTANTIATE(name, params, args, log) static Instance(*real_##name) params;
FUNCTIONS(DECLARE)
INSTANTIATE(DECLARE_INSTANTIATE)
static void (*real_free_instance)(Instance);
static void (*finalize_wrapper)(void);  /* the wrapper's finalizePythonInterpreter, if it has one */

static pthread_once_t once = PTHREAD_ONCE_INIT;
static char problem[2 * PATH_MAX + 256];  /* empty when the wrapper is loaded */
static char fmu_name[256] = "the FMU";    /* "<id>.fmu", from this library's file name */

static void fail(const char *what, const char *detail) {
    snprintf(problem, sizeof problem, "%s native loader: %s%s%s", fmu_name, what, detail ? ": " : "",
             detail ? detail : "");
}

/* This library's path, and that path split into the FMU's binaries/<platform> folder and the model
 * identifier (the file name without ".so"). */
static int own_location(char *file, char *folder, size_t size, char *identifier, size_t n_identifier) {
    Dl_info info;
    if (!dladdr((void *)own_location, &info) || !info.dli_fname) return 0;
    snprintf(file, size, "%s", info.dli_fname);
    snprintf(folder, size, "%s", info.dli_fname);
    char *slash = strrchr(folder, '/');
    if (!slash) return 0;
    *slash = '\0';
    snprintf(identifier, n_identifier, "%s", slash + 1);
    char *suffix = strrchr(identifier, '.');
    if (!suffix || strcmp(suffix, ".so") != 0) return 0;
    *suffix = '\0';
    return 1;
}

/* resources/python.txt: lines "libpython=...", "home=...", "path=..." written by build.py. */
static void read_record(const char *binaries, char *lib, size_t n_lib, char *home, size_t n_home, char *path,
                        size_t n_path) {
    char file[PATH_MAX + 64];
    snprintf(file, sizeof file, "%s/../../resources/python.txt", binaries);
    FILE *f = fopen(file, "r");
    if (!f) return;
    char line[4 * PATH_MAX];
    while (fgets(line, sizeof line, f)) {
        line[strcspn(line, "\r\n")] = '\0';
        if (strlen(line) >= n_path) continue;  /* longer than any buffer: ignored */
        if (!strncmp(line, "libpython=", 10) && strlen(line + 10) < n_lib) strcpy(lib, line + 10);
        else if (!strncmp(line, "home=", 5) && strlen(line + 5) < n_home) strcpy(home, line + 5);
        else if (!strncmp(line, "path=", 5)) strcpy(path, line + 5);
    }
    fclose(f);
}

/* pythonfmu's wrapper resets its interpreter state (a static std::shared_ptr, whose destruction
 * finalizes the Python it started) once more from a destructor function that runs after its C++
 * static destructors: a use-after-free at process exit (slave_core.guard_pythonfmu_teardown).  In a
 * host without Python, with two pythonfmu FMUs, the Python-level guard of one runs inside the other's
 * Py_Finalize, after its own static is gone: "free(): corrupted unsorted chunks" (OMSimulator, the
 * attitude loop).  So this library resets the wrapper's state from its own exit handler, registered
 * after the wrapper was loaded, hence run before the wrapper's static destructors; every later reset
 * is of an empty pointer.  The library is pinned (RTLD_NODELETE), so that process exit, not a host's
 * dlclose, runs the handler (finalizing Python while another FMU still runs would be worse). */
static void finalize_at_exit(void) {
    if (finalize_wrapper) finalize_wrapper();
}

static void load(void) {
    char self[PATH_MAX], binaries[PATH_MAX], identifier[200], wrapper[PATH_MAX + 256];
    problem[0] = '\0';
    if (!own_location(self, binaries, sizeof binaries, identifier, sizeof identifier)) {
        fail("cannot locate its own file (<model identifier>.so)", NULL);
        return;
    }
    snprintf(fmu_name, sizeof fmu_name, "%s.fmu", identifier);
    if (!dlsym(RTLD_DEFAULT, "Py_IsInitialized")) {  /* no Python in this process: bring one */
        static char lib[PATH_MAX], home[PATH_MAX], path[4 * PATH_MAX];
        read_record(binaries, lib, sizeof lib, home, sizeof home, path, sizeof path);
        const char *chosen = getenv("CMSR_FMU_LIBPYTHON");
        if (!chosen || !*chosen) chosen = lib;
        if (!*chosen) { fail("no Python library: set CMSR_FMU_LIBPYTHON to libpython3.x.so", NULL); return; }
        if (!dlopen(chosen, RTLD_NOW | RTLD_GLOBAL)) {
            fail("cannot load the Python library (set CMSR_FMU_LIBPYTHON to the libpython3.x.so of a Python "
                 "with numpy and scipy)", dlerror());
            return;
        }
        if (*home && !getenv("PYTHONHOME")) setenv("PYTHONHOME", home, 0);
        if (*path && !getenv("PYTHONPATH")) setenv("PYTHONPATH", path, 0);
    }
    snprintf(wrapper, sizeof wrapper, "%s/%s.pythonfmu.so", binaries, identifier);
    void *handle = dlopen(wrapper, RTLD_NOW | RTLD_LOCAL);
    if (!handle) { fail("cannot load pythonfmu's wrapper", dlerror()); return; }
#define RESOLVE(ret, name, params, args, fallback)                              \
    real_##name = (ret(*) params)dlsym(handle, #name);                          \
    if (!real_##name) { fail("the wrapper lacks " #name, NULL); return; }
#define RESOLVE_INSTANTIATE(name, params, args, log) RESOLVE(Instance, name, params, args, NULL)
    FUNCTIONS(RESOLVE)
    INSTANTIATE(RESOLVE_INSTANTIATE)
    real_free_instance = (void (*)(Instance))dlsym(handle, STRING(FREE_INSTANCE));
    if (!real_free_instance) { fail("the wrapper lacks " STRING(FREE_INSTANCE), NULL); return; }
    finalize_wrapper = (void (*)(void))dlsym(handle, "finalizePythonInterpreter");
    if (finalize_wrapper && dlopen(self, RTLD_NOW | RTLD_NOLOAD | RTLD_NODELETE)) atexit(finalize_at_exit);
}

static int ready(void) {
    pthread_once(&once, load);
    return problem[0] == '\0';
}

/* the instantiate functions: NULL, with the reason logged, if the wrapper could not be loaded */
#define DEFINE_INSTANTIATE(name, params, args, log) \
    EXPORT Instance name params {                   \
        if (!ready()) {                             \
            log;                                    \
            return NULL;                            \
        }                                           \
        return real_##name args;                    \
    }
INSTANTIATE(DEFINE_INSTANTIATE)

EXPORT void FREE_INSTANCE(Instance c) {
    if (ready()) real_free_instance(c);
}

/* every other function: forward (a failed load has already made the instantiate functions return NULL) */
#define FORWARD(ret, name, params, args, fallback) \
    EXPORT ret name params {                       \
        if (!ready()) return fallback;             \
        return real_##name args;                   \
    }
FUNCTIONS(FORWARD)
