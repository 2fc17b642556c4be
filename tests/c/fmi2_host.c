/* A minimal non-Python FMI 2.0 co-simulation host (tests/test_c_host.py).
 *
 * It loads one FMU's shared library with dlopen, as any C/C++ tool does, and steps it:
 *
 *   fmi2_host [--init-python] [--normal-exit] LIBPYTHON UNZIPDIR MODEL_ID GUID H STEPS
 *             NIN VR... NOUT VR... [ROLLBACK]
 *
 * LIBPYTHON: the libpython shared library, dlopen'ed with RTLD_GLOBAL before the FMU
 * (pythonfmu's binary does not link libpython: its Py* symbols and those of numpy's
 * extension modules must already be global), or "-" when it is preloaded (LD_PRELOAD)
 * or deliberately missing. --init-python: the host starts the interpreter itself
 * (Py_InitializeEx(0), then PyEval_SaveThread to release the GIL) before loading the FMU,
 * as a host that embeds Python anyway would; otherwise pythonfmu starts it.
 * --normal-exit: return from main (run the exit-time destructors) instead of _exit; see
 * the end of main for why that crashes with pythonfmu 0.7. UNZIPDIR: the extracted FMU. Inputs: STEPS lines of NIN
 * numbers on stdin (the Real inputs VR... at each step). Output: per step, the NOUT Real
 * outputs after fmi2DoStep, printed with 17 significant digits.
 * ROLLBACK (optional step index R): at the start of step R the FMU state is taken,
 * serialised and freed; after the run it is deserialised, set, and steps R.. are run
 * again with the same inputs: the outputs must be bitwise identical.
 *
 * Exit status: 0 ok, 2 loading failed, 3 rollback differs, 4 instantiation failed,
 * 5 an FMI call failed, 1 usage.
 *
 * The FMI 2.0 types and prototypes are written out here (only what is used).
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef void *fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Boolean;
typedef char fmi2Byte;
typedef const char *fmi2String;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;

typedef struct {
    void (*logger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String, fmi2String, ...);
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

typedef const char *(*fmi2GetVersionTYPE)(void);
typedef fmi2Component (*fmi2InstantiateTYPE)(fmi2String, fmi2Type, fmi2String, fmi2String,
                                             const fmi2CallbackFunctions *, fmi2Boolean,
                                             fmi2Boolean);
typedef fmi2Status (*fmi2SetupExperimentTYPE)(fmi2Component, fmi2Boolean, fmi2Real, fmi2Real,
                                              fmi2Boolean, fmi2Real);
typedef fmi2Status (*fmi2ComponentTYPE)(fmi2Component);
typedef void (*fmi2FreeInstanceTYPE)(fmi2Component);
typedef fmi2Status (*fmi2RealIOTYPE)(fmi2Component, const fmi2ValueReference *, size_t,
                                     fmi2Real *);
typedef fmi2Status (*fmi2DoStepTYPE)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean);
typedef fmi2Status (*fmi2GetFMUstateTYPE)(fmi2Component, fmi2FMUstate *);
typedef fmi2Status (*fmi2SetFMUstateTYPE)(fmi2Component, fmi2FMUstate);
typedef fmi2Status (*fmi2SerializedFMUstateSizeTYPE)(fmi2Component, fmi2FMUstate, size_t *);
typedef fmi2Status (*fmi2SerializeFMUstateTYPE)(fmi2Component, fmi2FMUstate, fmi2Byte *, size_t);
typedef fmi2Status (*fmi2DeSerializeFMUstateTYPE)(fmi2Component, const fmi2Byte *, size_t,
                                                  fmi2FMUstate *);

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    (void)env;
    /* the message is printed as text, never used as a format */
    fprintf(stderr, "[%s] status %d %s: %s\n", name ? name : "?", (int)status,
            category ? category : "", message ? message : "");
}

static void *sym(void *lib, const char *name)
{
    void *f = dlsym(lib, name);
    if (!f) {
        fprintf(stderr, "missing symbol %s: %s\n", name, dlerror());
        exit(2);
    }
    return f;
}

#define CHECK(call)                                                          \
    do {                                                                     \
        fmi2Status s_ = (call);                                              \
        if (s_ > fmi2Warning) {                                              \
            fprintf(stderr, "%s returned status %d\n", #call, (int)s_);      \
            return 5;                                                        \
        }                                                                    \
    } while (0)

int main(int argc, char **argv)
{
    int init_python = 0, normal_exit = 0;
    while (argc > 1 && strncmp(argv[1], "--", 2) == 0) {
        if (strcmp(argv[1], "--init-python") == 0) init_python = 1;
        else if (strcmp(argv[1], "--normal-exit") == 0) normal_exit = 1;
        else {
            fprintf(stderr, "unknown option %s\n", argv[1]);
            return 1;
        }
        argv++;
        argc--;
    }
    if (argc < 9) {
        fprintf(stderr, "usage: %s LIBPYTHON UNZIPDIR MODEL_ID GUID H STEPS NIN VR... NOUT VR... "
                        "[ROLLBACK]\n", argv[0]);
        return 1;
    }
    const char *libpython = argv[1], *dir = argv[2], *model = argv[3], *guid = argv[4];
    double h = atof(argv[5]);
    int steps = atoi(argv[6]);
    int a = 7;
    int nin = atoi(argv[a++]);
    fmi2ValueReference *vin = calloc(nin + 1, sizeof *vin);
    for (int i = 0; i < nin; i++) vin[i] = (fmi2ValueReference)strtoul(argv[a++], NULL, 10);
    int nout = atoi(argv[a++]);
    fmi2ValueReference *vout = calloc(nout + 1, sizeof *vout);
    for (int i = 0; i < nout; i++) vout[i] = (fmi2ValueReference)strtoul(argv[a++], NULL, 10);
    int rollback = a < argc ? atoi(argv[a]) : -1;

    void *py = NULL;
    if (strcmp(libpython, "-") != 0 && !(py = dlopen(libpython, RTLD_NOW | RTLD_GLOBAL))) {
        fprintf(stderr, "cannot load %s: %s\n", libpython, dlerror());
        return 2;
    }
    if (init_python) {
        void (*initialize)(int) = (void (*)(int))sym(py ? py : RTLD_DEFAULT, "Py_InitializeEx");
        void *(*save_thread)(void) = (void *(*)(void))sym(py ? py : RTLD_DEFAULT,
                                                          "PyEval_SaveThread");
        initialize(0);      /* no signal handlers: the host keeps its own */
        save_thread();      /* release the GIL: pythonfmu takes it per call */
    }
    char path[4096], resources[4096];
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", dir, model);
    snprintf(resources, sizeof resources, "file://%s/resources", dir);
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "cannot load %s: %s\n", path, dlerror());
        return 2;
    }
    fmi2GetVersionTYPE getVersion = (fmi2GetVersionTYPE)sym(lib, "fmi2GetVersion");
    fmi2InstantiateTYPE instantiate = (fmi2InstantiateTYPE)sym(lib, "fmi2Instantiate");
    fmi2SetupExperimentTYPE setup = (fmi2SetupExperimentTYPE)sym(lib, "fmi2SetupExperiment");
    fmi2ComponentTYPE enterInit = (fmi2ComponentTYPE)sym(lib, "fmi2EnterInitializationMode");
    fmi2ComponentTYPE exitInit = (fmi2ComponentTYPE)sym(lib, "fmi2ExitInitializationMode");
    fmi2ComponentTYPE terminate = (fmi2ComponentTYPE)sym(lib, "fmi2Terminate");
    fmi2FreeInstanceTYPE freeInstance = (fmi2FreeInstanceTYPE)sym(lib, "fmi2FreeInstance");
    fmi2RealIOTYPE setReal = (fmi2RealIOTYPE)sym(lib, "fmi2SetReal");
    fmi2RealIOTYPE getReal = (fmi2RealIOTYPE)sym(lib, "fmi2GetReal");
    fmi2DoStepTYPE doStep = (fmi2DoStepTYPE)sym(lib, "fmi2DoStep");
    fmi2GetFMUstateTYPE getState = (fmi2GetFMUstateTYPE)sym(lib, "fmi2GetFMUstate");
    fmi2SetFMUstateTYPE setState = (fmi2SetFMUstateTYPE)sym(lib, "fmi2SetFMUstate");
    fmi2GetFMUstateTYPE freeState = (fmi2GetFMUstateTYPE)sym(lib, "fmi2FreeFMUstate");
    fmi2SerializedFMUstateSizeTYPE stateSize =
        (fmi2SerializedFMUstateSizeTYPE)sym(lib, "fmi2SerializedFMUstateSize");
    fmi2SerializeFMUstateTYPE serialize = (fmi2SerializeFMUstateTYPE)sym(lib, "fmi2SerializeFMUstate");
    fmi2DeSerializeFMUstateTYPE deserialize =
        (fmi2DeSerializeFMUstateTYPE)sym(lib, "fmi2DeSerializeFMUstate");
    fprintf(stderr, "FMI version %s\n", getVersion());

    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2Component c = instantiate(model, fmi2CoSimulation, guid, resources, &callbacks, 0, 1);
    if (!c) {
        fprintf(stderr, "fmi2Instantiate failed\n");
        return 4;
    }
    CHECK(setup(c, 0, 0.0, 0.0, 0, 0.0));
    CHECK(enterInit(c));
    CHECK(exitInit(c));

    double *in = calloc((size_t)steps * nin + 1, sizeof *in);
    for (long i = 0; i < (long)steps * nin; i++) {
        if (scanf("%lf", &in[i]) != 1) {
            fprintf(stderr, "expected %d x %d input values on stdin\n", steps, nin);
            return 1;
        }
    }
    double *out = calloc((size_t)steps * nout + 1, sizeof *out);
    fmi2Byte *saved = NULL;
    size_t saved_size = 0;
    for (int k = 0; k < steps; k++) {
        if (k == rollback) {
            fmi2FMUstate state = NULL;
            CHECK(getState(c, &state));
            CHECK(stateSize(c, state, &saved_size));
            saved = malloc(saved_size ? saved_size : 1);
            CHECK(serialize(c, state, saved, saved_size));
            CHECK(freeState(c, &state));
            fprintf(stderr, "state at step %d: %zu bytes serialised\n", k, saved_size);
        }
        CHECK(setReal(c, vin, nin, in + (size_t)k * nin));
        CHECK(doStep(c, k * h, h, 1));
        CHECK(getReal(c, vout, nout, out + (size_t)k * nout));
        for (int i = 0; i < nout; i++)
            printf(i ? " %.17g" : "%.17g", out[(size_t)k * nout + i]);
        printf("\n");
    }
    int status = 0;
    if (saved) {
        fmi2FMUstate state = NULL;
        CHECK(deserialize(c, saved, saved_size, &state));
        CHECK(setState(c, state));
        CHECK(freeState(c, &state));
        double *again = calloc(nout + 1, sizeof *again);
        for (int k = rollback; k < steps; k++) {
            CHECK(setReal(c, vin, nin, in + (size_t)k * nin));
            CHECK(doStep(c, k * h, h, 0));
            CHECK(getReal(c, vout, nout, again));
            if (memcmp(again, out + (size_t)k * nout, nout * sizeof *again) != 0) {
                fprintf(stderr, "rollback: step %d differs\n", k);
                status = 3;
                break;
            }
        }
        if (!status) fprintf(stderr, "rollback from step %d: identical\n", rollback);
        free(again);
        free(saved);
    }
    CHECK(terminate(c));
    freeInstance(c);
    fprintf(stderr, "terminated and freed\n");
    fflush(stdout);
    fflush(stderr);
    if (normal_exit) return status;
    /* Leave without running exit-time destructors. pythonfmu 0.7's library cannot be
     * unloaded (it has GNU unique symbols, so dlclose keeps it) and its
     * __attribute__((destructor)) function resets a global std::shared_ptr that the C++
     * static destructors have already destroyed: at exit() that corrupts the heap
     * (free(): corrupted unsorted chunks) or, when pythonfmu started the interpreter,
     * Py_Finalize crashes in scipy. All FMI work is done by now; _exit keeps the status. */
    _exit(status);
}
