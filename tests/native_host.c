/*
 * A native co-simulation host, as OMSimulator or a C test bench would be: no Python in the process.
 * Used by tests/test_fmu_native_host.py, compiled there with `cc`.
 *
 *   native_host UNZIPPED_FMU_DIR STOP STEP VR_IN VALUE VR_OUT [VR_OUT ...]
 *
 * Reads the FMI version (2.0 or 3.0), the model identifier and the guid / instantiation token
 * from modelDescription.xml, instantiates binaries/linux64/<id>.so (FMI 3.0:
 * binaries/x86_64-linux/<id>.so) of the unzipped FMU, sets input VR_IN to VALUE (held), steps
 * from 0 to STOP with communication step STEP and prints "t y1 y2 ..." per step with %.17g.
 * Exit 1 with the FMU's logged reason on any failure.
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef void *Component;
typedef void (*Logger)(void *, const char *, int, const char *, const char *, ...);
typedef struct {
    Logger logger;
    void *(*allocate)(size_t, size_t);
    void (*release)(void *);
    void *step_finished;
    void *environment;
} Callbacks;

static void logger(void *env, const char *name, int status, const char *category, const char *message, ...) {
    (void)env;
    va_list args;
    va_start(args, message);
    fprintf(stderr, "[%s] status %d %s: ", name, status, category);
    vfprintf(stderr, message, args);
    fputc('\n', stderr);
    va_end(args);
}

static void logger3(void *env, int status, const char *category, const char *message) {
    (void)env;
    fprintf(stderr, "[native] status %d %s: %s\n", status, category, message);
}

/* the value of attribute NAME="..." in modelDescription.xml, read the simple way (first match) */
static int attribute(const char *dir, const char *name, char *out, size_t size) {
    char path[4096], line[8192], key[64];
    snprintf(path, sizeof path, "%s/modelDescription.xml", dir);
    snprintf(key, sizeof key, " %s=\"", name);
    FILE *xml = fopen(path, "r");
    if (!xml) return 0;
    int found = 0;
    while (!found && fgets(line, sizeof line, xml)) {
        char *at = strstr(line, key);
        if (at) {
            at += strlen(key);
            size_t n = strcspn(at, "\"");
            if (n < size) { memcpy(out, at, n); out[n] = '\0'; found = 1; }
        }
    }
    fclose(xml);
    return found;
}

#define LOOKUP(type, name) type name = (type)dlsym(lib, #name); \
    if (!name) { fprintf(stderr, "missing %s\n", #name); return 1; }
#define CHECK(call) if ((call) > 1) { fprintf(stderr, "%s failed\n", #call); return 1; }

int main(int argc, char **argv) {
    if (argc < 7) { fprintf(stderr, "usage: %s FMU_DIR STOP STEP VR_IN VALUE VR_OUT...\n", argv[0]); return 2; }
    const char *dir = argv[1];
    double stop = atof(argv[2]), step = atof(argv[3]), value = atof(argv[5]);
    unsigned vr_in = (unsigned)atoi(argv[4]);
    int n_out = argc - 6;
    unsigned vr_out[64];
    double y[64];
    if (n_out > 64) return 2;
    for (int i = 0; i < n_out; i++) vr_out[i] = (unsigned)atoi(argv[6 + i]);

    char version[16], identifier[256], token[256], path[4096], resources[4200];
    if (!attribute(dir, "fmiVersion", version, sizeof version) || !attribute(dir, "modelIdentifier", identifier,
                                                                            sizeof identifier)) {
        fprintf(stderr, "no fmiVersion or modelIdentifier in %s/modelDescription.xml\n", dir);
        return 1;
    }
    int v3 = version[0] == '3';
    if (!attribute(dir, v3 ? "instantiationToken" : "guid", token, sizeof token)) token[0] = '\0';
    snprintf(path, sizeof path, "%s/binaries/%s/%s.so", dir, v3 ? "x86_64-linux" : "linux64", identifier);
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 1; }
    /* FMI 2.0: a file URI; FMI 3.0: a native path ending with the separator */
    snprintf(resources, sizeof resources, v3 ? "%s/resources/" : "file://%s/resources", dir);

    typedef int (*Simple)(Component);
    typedef void (*Free)(Component);
    Component c;
    if (v3) {
        typedef Component (*Instantiate)(const char *, const char *, const char *, bool, bool, bool, bool,
                                         const unsigned *, size_t, void *, void (*)(void *, int, const char *,
                                         const char *), void *);
        typedef int (*Enter)(Component, bool, double, double, bool, double);
        typedef int (*Set)(Component, const unsigned *, size_t, const double *, size_t);
        LOOKUP(Instantiate, fmi3InstantiateCoSimulation) LOOKUP(Enter, fmi3EnterInitializationMode)
        LOOKUP(Simple, fmi3ExitInitializationMode) LOOKUP(Set, fmi3SetFloat64)
        c = fmi3InstantiateCoSimulation("native", token, resources, false, false, false, false, NULL, 0, NULL,
                                        logger3, NULL);
        if (!c) { fprintf(stderr, "fmi3InstantiateCoSimulation returned NULL\n"); return 1; }
        CHECK(fmi3EnterInitializationMode(c, false, 0.0, 0.0, true, stop))
        CHECK(fmi3SetFloat64(c, &vr_in, 1, &value, 1))
        CHECK(fmi3ExitInitializationMode(c))
    } else {
        typedef Component (*Instantiate)(const char *, int, const char *, const char *, const Callbacks *, int, int);
        typedef int (*Setup)(Component, int, double, double, int, double);
        typedef int (*Set)(Component, const unsigned *, size_t, const double *);
        LOOKUP(Instantiate, fmi2Instantiate) LOOKUP(Setup, fmi2SetupExperiment)
        LOOKUP(Simple, fmi2EnterInitializationMode) LOOKUP(Simple, fmi2ExitInitializationMode)
        LOOKUP(Set, fmi2SetReal)
        Callbacks callbacks = {logger, calloc, free, NULL, NULL};
        c = fmi2Instantiate("native", 1 /* fmi2CoSimulation */, token, resources, &callbacks, 0, 0);
        if (!c) { fprintf(stderr, "fmi2Instantiate returned NULL\n"); return 1; }
        CHECK(fmi2SetupExperiment(c, 0, 0.0, 0.0, 1, stop))
        CHECK(fmi2EnterInitializationMode(c))
        CHECK(fmi2SetReal(c, &vr_in, 1, &value))
        CHECK(fmi2ExitInitializationMode(c))
    }
    typedef int (*Step2)(Component, double, double, int);
    typedef int (*Step3)(Component, double, double, bool, bool *, bool *, bool *, double *);
    Step2 step2 = (Step2)dlsym(lib, "fmi2DoStep");
    Step3 step3 = (Step3)dlsym(lib, "fmi3DoStep");
    typedef int (*Get2)(Component, const unsigned *, size_t, double *);
    typedef int (*Get3)(Component, const unsigned *, size_t, double *, size_t);
    Get2 get2 = (Get2)dlsym(lib, "fmi2GetReal");
    Get3 get3 = (Get3)dlsym(lib, "fmi3GetFloat64");
    Simple terminate = (Simple)dlsym(lib, v3 ? "fmi3Terminate" : "fmi2Terminate");
    Free free_instance = (Free)dlsym(lib, v3 ? "fmi3FreeInstance" : "fmi2FreeInstance");
    if (!(v3 ? step3 && get3 : step2 && get2) || !terminate || !free_instance) {
        fprintf(stderr, "missing DoStep, GetReal/GetFloat64, Terminate or FreeInstance\n");
        return 1;
    }
    long n = (long)(stop / step + 0.5);
    for (long k = 0; k < n; k++) {
        double t = k * step, next = (k + 1) * step;  /* the grid t0 + n h, as FMPy's drivers step */
        bool event, done, early;
        double last;
        if (v3) {
            CHECK(step3(c, t, next - t, true, &event, &done, &early, &last))
            CHECK(get3(c, vr_out, (size_t)n_out, y, (size_t)n_out))
        } else {
            CHECK(step2(c, t, next - t, 1))
            CHECK(get2(c, vr_out, (size_t)n_out, y))
        }
        printf("%.17g", next);
        for (int i = 0; i < n_out; i++) printf(" %.17g", y[i]);
        putchar('\n');
    }
    CHECK(terminate(c))
    free_instance(c);
    return 0;
}
