/* A minimal non-Python FMI 2.0 co-simulation host (tests/test_c_host.py).
 *
 * It does what any C/C++ tool does and nothing more: dlopen each FMU's
 * binaries/linux64/<id>.so, dlsym the fmi2* functions, instantiate with
 * file://<dir>/resources, step, terminate, free, and leave through a normal exit()
 * (return from main). No libpython is loaded by the host, no environment is set.
 *
 *   fmi2_host [--init-python LIBPYTHON] [--threads] [--no-python] [--repeat N] H STEPS UNIT
 *             [-- UNIT ...]
 *   UNIT = UNZIPDIR MODEL_ID GUID NIN VR... NOUT VR... [ROLLBACK]
 *
 * --init-python: the host embeds Python itself (dlopen LIBPYTHON, Py_InitializeEx(0),
 * PyEval_SaveThread) before loading the FMUs, as a host that uses Python anyway would;
 * the FMUs must then use that interpreter. --threads: every unit is stepped in its own
 * thread (one instance per thread, as FMI allows). Inputs on stdin: for each of STEPS
 * steps, for each unit, its NIN numbers (the Real inputs VR...). Output: per step one
 * line with every unit's NOUT Real outputs after fmi2DoStep, 17 significant digits.
 * ROLLBACK (optional step index R): at the start of step R the unit's state is taken,
 * serialised and freed; after the run it is deserialised, set, and steps R.. are run
 * again with the same inputs: the outputs must be bitwise identical.
 *
 * --repeat N: each unit's whole life (instantiate, the STEPS steps, the rollback,
 * terminate, free) is run N times in this process (default 1), with the same inputs;
 * every repetition must give bitwise the outputs of the first (which are printed), so
 * a state that survives fmi2FreeInstance or leaks into the next instance shows. The
 * host frees everything it allocated, so that under valgrind only the FMU's own
 * allocations can be lost.
 *
 * --no-python: before exiting, the host reads its own memory map (/proc/self/maps) and
 * fails if any libpython is mapped (the standalone FMUs must not need one).
 *
 * Exit status: 0 ok, 1 usage, 2 loading failed, 3 rollback differs, 4 instantiation
 * failed, 5 an FMI call failed, 6 a libpython was mapped under --no-python, 7 a
 * repetition of --repeat gave other outputs.
 *
 * The same file compiles for Windows (zig cc -target x86_64-windows-gnu; run under
 * wine): LoadLibrary/GetProcAddress, binaries/win64/<id>.dll, Windows threads, and
 * UNZIPDIR as a Windows path (Z:/tmp/...). --init-python and --no-python are Linux only.
 *
 * The FMI 2.0 types and prototypes are written out here (only what is used).
 */
#define _GNU_SOURCE
#if defined(_WIN32)
#include <windows.h>
#else
#include <dlfcn.h>
#include <pthread.h>
#endif
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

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

typedef struct {
    const char *dir, *model, *guid;
    int nin, nout, rollback;
    fmi2ValueReference *vin, *vout;
    double *in, *out;                 /* steps x nin, steps x nout */
    fmi2InstantiateTYPE instantiate;
    fmi2SetupExperimentTYPE setup;
    fmi2ComponentTYPE enterInit, exitInit, terminate;
    fmi2FreeInstanceTYPE freeInstance;
    fmi2RealIOTYPE setReal, getReal;
    fmi2DoStepTYPE doStep;
    fmi2GetFMUstateTYPE getState, freeState;
    fmi2SetFMUstateTYPE setState;
    fmi2SerializedFMUstateSizeTYPE stateSize;
    fmi2SerializeFMUstateTYPE serialize;
    fmi2DeSerializeFMUstateTYPE deserialize;
    int status;                       /* the unit's result (exit status code) */
} Unit;

static double H;
static int STEPS;
static int REPEAT = 1;

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...)
{
    (void)env;
    char text[4096];
    va_list ap;
    va_start(ap, message);
    vsnprintf(text, sizeof text, message ? message : "", ap);   /* the standard's rule */
    va_end(ap);
    fprintf(stderr, "[%s] status %d %s: %s\n", name ? name : "?", (int)status,
            category ? category : "", text);
}

#if defined(_WIN32)
static void *sym(void *lib, const char *name)
{
    void *f = (void *)GetProcAddress((HMODULE)lib, name);
    if (!f) {
        fprintf(stderr, "missing symbol %s: error %lu\n", name, GetLastError());
        exit(2);
    }
    return f;
}
#else
static void *sym(void *lib, const char *name)
{
    void *f = dlsym(lib, name);
    if (!f) {
        fprintf(stderr, "missing symbol %s: %s\n", name, dlerror());
        exit(2);
    }
    return f;
}
#endif

#define CHECK(call)                                                          \
    do {                                                                     \
        fmi2Status s_ = (call);                                              \
        if (s_ > fmi2Warning) {                                              \
            fprintf(stderr, "%s: %s returned status %d\n", u->model, #call, (int)s_); \
            return 5;                                                        \
        }                                                                    \
    } while (0)

static int load(Unit *u)
{
    char path[4096];
#if defined(_WIN32)
    snprintf(path, sizeof path, "%s/binaries/win64/%s.dll", u->dir, u->model);
    void *lib = (void *)LoadLibraryA(path);
    if (!lib) {
        fprintf(stderr, "cannot load %s: error %lu\n", path, GetLastError());
        return 2;
    }
#else
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", u->dir, u->model);
    void *lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!lib) {
        fprintf(stderr, "cannot load %s: %s\n", path, dlerror());
        return 2;
    }
#endif
    fprintf(stderr, "%s: FMI version %s\n", u->model,
            ((fmi2GetVersionTYPE)sym(lib, "fmi2GetVersion"))());
    u->instantiate = (fmi2InstantiateTYPE)sym(lib, "fmi2Instantiate");
    u->setup = (fmi2SetupExperimentTYPE)sym(lib, "fmi2SetupExperiment");
    u->enterInit = (fmi2ComponentTYPE)sym(lib, "fmi2EnterInitializationMode");
    u->exitInit = (fmi2ComponentTYPE)sym(lib, "fmi2ExitInitializationMode");
    u->terminate = (fmi2ComponentTYPE)sym(lib, "fmi2Terminate");
    u->freeInstance = (fmi2FreeInstanceTYPE)sym(lib, "fmi2FreeInstance");
    u->setReal = (fmi2RealIOTYPE)sym(lib, "fmi2SetReal");
    u->getReal = (fmi2RealIOTYPE)sym(lib, "fmi2GetReal");
    u->doStep = (fmi2DoStepTYPE)sym(lib, "fmi2DoStep");
    u->getState = (fmi2GetFMUstateTYPE)sym(lib, "fmi2GetFMUstate");
    u->setState = (fmi2SetFMUstateTYPE)sym(lib, "fmi2SetFMUstate");
    u->freeState = (fmi2GetFMUstateTYPE)sym(lib, "fmi2FreeFMUstate");
    u->stateSize = (fmi2SerializedFMUstateSizeTYPE)sym(lib, "fmi2SerializedFMUstateSize");
    u->serialize = (fmi2SerializeFMUstateTYPE)sym(lib, "fmi2SerializeFMUstate");
    u->deserialize = (fmi2DeSerializeFMUstateTYPE)sym(lib, "fmi2DeSerializeFMUstate");
    return 0;
}

/* One unit's whole life: instantiate, STEPS steps, optional rollback, terminate, free;
 * the outputs of the steps go to `out` (STEPS x nout). */
static int run_once(Unit *u, double *out)
{
    char resources[4200];
    /* file:///C:/... for a Windows path, file:///tmp/... for a POSIX one */
    snprintf(resources, sizeof resources, "file://%s%s/resources", u->dir[0] == '/' ? "" : "/",
             u->dir);
    fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    fmi2Component c = u->instantiate(u->model, fmi2CoSimulation, u->guid, resources,
                                     &callbacks, 0, 0);
    if (!c) {
        fprintf(stderr, "%s: fmi2Instantiate failed\n", u->model);
        return 4;
    }
    CHECK(u->setup(c, 0, 0.0, 0.0, 0, 0.0));
    CHECK(u->enterInit(c));
    CHECK(u->exitInit(c));
    fmi2Byte *saved = NULL;
    size_t saved_size = 0;
    for (int k = 0; k < STEPS; k++) {
        if (k == u->rollback) {
            fmi2FMUstate state = NULL;
            CHECK(u->getState(c, &state));
            CHECK(u->stateSize(c, state, &saved_size));
            saved = malloc(saved_size ? saved_size : 1);
            CHECK(u->serialize(c, state, saved, saved_size));
            CHECK(u->freeState(c, &state));
        }
        CHECK(u->setReal(c, u->vin, u->nin, u->in + (size_t)k * u->nin));
        CHECK(u->doStep(c, k * H, H, 1));
        CHECK(u->getReal(c, u->vout, u->nout, out + (size_t)k * u->nout));
    }
    int status = 0;
    if (saved) {
        fmi2FMUstate state = NULL;
        CHECK(u->deserialize(c, saved, saved_size, &state));
        CHECK(u->setState(c, state));
        CHECK(u->freeState(c, &state));
        double *again = calloc(u->nout + 1, sizeof *again);
        for (int k = u->rollback; k < STEPS && !status; k++) {
            CHECK(u->setReal(c, u->vin, u->nin, u->in + (size_t)k * u->nin));
            CHECK(u->doStep(c, k * H, H, 0));
            CHECK(u->getReal(c, u->vout, u->nout, again));
            if (memcmp(again, out + (size_t)k * u->nout, u->nout * sizeof *again) != 0) {
                fprintf(stderr, "%s: rollback: step %d differs\n", u->model, k);
                status = 3;
            }
        }
        if (!status) fprintf(stderr, "%s: rollback from step %d identical\n", u->model, u->rollback);
        free(again);
        free(saved);
    }
    CHECK(u->terminate(c));
    u->freeInstance(c);
    return status;
}

/* REPEAT lives of the unit; the first one's outputs are kept in u->out */
static int run(Unit *u)
{
    int status = run_once(u, u->out);
    if (status || REPEAT < 2) return status;
    double *again = calloc((size_t)STEPS * u->nout + 1, sizeof *again);
    if (!again) return 5;
    for (int r = 1; r < REPEAT && !status; r++) {
        status = run_once(u, again);
        if (!status && memcmp(again, u->out, (size_t)STEPS * u->nout * sizeof *again) != 0) {
            fprintf(stderr, "%s: repetition %d gave other outputs than the first\n", u->model,
                    r + 1);
            status = 7;
        }
    }
    if (!status) fprintf(stderr, "%s: %d repetitions identical\n", u->model, REPEAT);
    free(again);
    return status;
}

#if defined(_WIN32)
static DWORD WINAPI run_thread(LPVOID arg)
{
    Unit *u = (Unit *)arg;
    u->status = run(u);
    return 0;
}
#else
static void *run_thread(void *arg)
{
    Unit *u = (Unit *)arg;
    u->status = run(u);
    return NULL;
}

/* 1 if a libpython is mapped into this process */
static int python_mapped(void)
{
    FILE *fh = fopen("/proc/self/maps", "r");
    char line[4096];
    int found = 0;
    if (!fh) return 0;
    while (fgets(line, sizeof line, fh))
        if (strstr(line, "libpython")) {
            fprintf(stderr, "libpython mapped: %s", line);
            found = 1;
        }
    fclose(fh);
    return found;
}
#endif

/* UNZIPDIR MODEL_ID GUID NIN VR... NOUT VR... [ROLLBACK], up to "--" or the end. */
static int parse_unit(Unit *u, int argc, char **argv, int a)
{
    if (a + 5 > argc) return -1;
    u->dir = argv[a++];
    u->model = argv[a++];
    u->guid = argv[a++];
    u->nin = atoi(argv[a++]);
    u->vin = calloc(u->nin + 1, sizeof *u->vin);
    for (int i = 0; i < u->nin && a < argc; i++) u->vin[i] = (fmi2ValueReference)strtoul(argv[a++], NULL, 10);
    if (a >= argc) return -1;
    u->nout = atoi(argv[a++]);
    u->vout = calloc(u->nout + 1, sizeof *u->vout);
    for (int i = 0; i < u->nout && a < argc; i++) u->vout[i] = (fmi2ValueReference)strtoul(argv[a++], NULL, 10);
    u->rollback = -1;
    if (a < argc && strcmp(argv[a], "--") != 0) u->rollback = atoi(argv[a++]);
    if (a < argc && strcmp(argv[a], "--") == 0) a++;
    return a;
}

int main(int argc, char **argv)
{
    const char *libpython = NULL;
    int threads = 0, no_python = 0, a = 1;
    while (a < argc && strncmp(argv[a], "--", 2) == 0 && argv[a][2]) {
        if (strcmp(argv[a], "--init-python") == 0 && a + 1 < argc) libpython = argv[++a];
        else if (strcmp(argv[a], "--threads") == 0) threads = 1;
        else if (strcmp(argv[a], "--no-python") == 0) no_python = 1;
        else if (strcmp(argv[a], "--repeat") == 0 && a + 1 < argc && atoi(argv[a + 1]) >= 1)
            REPEAT = atoi(argv[++a]);
        else {
            fprintf(stderr, "unknown option %s\n", argv[a]);
            return 1;
        }
        a++;
    }
    if (a + 2 > argc) {
        fprintf(stderr, "usage: %s [--init-python LIBPYTHON] [--threads] [--no-python] "
                "[--repeat N] H STEPS UNIT [-- UNIT ...]\n",
                argv[0]);
        return 1;
    }
    H = atof(argv[a++]);
    STEPS = atoi(argv[a++]);
    Unit units[16];
    int n = 0;
    while (a < argc && n < 16) {
        memset(&units[n], 0, sizeof units[n]);
        a = parse_unit(&units[n], argc, argv, a);
        if (a < 0) {
            fprintf(stderr, "incomplete unit specification\n");
            return 1;
        }
        n++;
    }
#if defined(_WIN32)
    if (libpython || no_python) {
        fprintf(stderr, "--init-python and --no-python are Linux options\n");
        return 1;
    }
#else
    if (libpython) {
        void *py = dlopen(libpython, RTLD_NOW | RTLD_GLOBAL);
        if (!py) {
            fprintf(stderr, "cannot load %s: %s\n", libpython, dlerror());
            return 2;
        }
        ((void (*)(int))sym(py, "Py_InitializeEx"))(0);   /* no signal handlers */
        ((void *(*)(void))sym(py, "PyEval_SaveThread"))();  /* the FMUs take the GIL */
    }
#endif
    for (int u = 0; u < n; u++) {
        int rc = load(&units[u]);
        if (rc) return rc;
        units[u].in = calloc((size_t)STEPS * units[u].nin + 1, sizeof(double));
        units[u].out = calloc((size_t)STEPS * units[u].nout + 1, sizeof(double));
    }
    for (int k = 0; k < STEPS; k++)
        for (int u = 0; u < n; u++)
            for (int i = 0; i < units[u].nin; i++)
                if (scanf("%lf", &units[u].in[(size_t)k * units[u].nin + i]) != 1) {
                    fprintf(stderr, "expected %d steps of inputs on stdin\n", STEPS);
                    return 1;
                }
    if (threads) {
#if defined(_WIN32)
        HANDLE tid[16];
        for (int u = 0; u < n; u++) tid[u] = CreateThread(NULL, 0, run_thread, &units[u], 0, NULL);
        for (int u = 0; u < n; u++) {
            WaitForSingleObject(tid[u], INFINITE);
            CloseHandle(tid[u]);
        }
#else
        pthread_t tid[16];
        for (int u = 0; u < n; u++) pthread_create(&tid[u], NULL, run_thread, &units[u]);
        for (int u = 0; u < n; u++) pthread_join(tid[u], NULL);
#endif
    } else {
        for (int u = 0; u < n; u++) units[u].status = run(&units[u]);
    }
    int status = 0;
    for (int u = 0; u < n; u++)
        if (units[u].status && !status) status = units[u].status;
    for (int k = 0; k < STEPS; k++) {
        int first = 1;
        for (int u = 0; u < n; u++)
            for (int i = 0; i < units[u].nout; i++) {
                printf(first ? "%.17g" : " %.17g", units[u].out[(size_t)k * units[u].nout + i]);
                first = 0;
            }
        printf("\n");
    }
    fprintf(stderr, "all units terminated and freed\n");
    for (int u = 0; u < n; u++) {
        free(units[u].vin);
        free(units[u].vout);
        free(units[u].in);
        free(units[u].out);
    }
#if !defined(_WIN32)
    if (no_python) {
        if (python_mapped()) return status ? status : 6;
        fprintf(stderr, "no libpython mapped\n");
    }
#endif
    return status;                  /* a normal exit: exit-time destructors run */
}
