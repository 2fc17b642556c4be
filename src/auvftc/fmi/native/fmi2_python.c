/* auvftc's FMI 2.0 co-simulation binary: the fmi2* functions, implemented by embedding
 * CPython and calling the FMU's pythonfmu slave class through a small Python bridge
 * (resources/auvftc/fmi/native/bridge.py, run once per instance).
 *
 * Why our own (docs/interop.md, "The native layer"): pythonfmu 0.7's library does not
 * link libpython (a C host must preload it and set PYTHONHOME/PYTHONPATH), it finalises
 * Python from a library destructor (the process crashes at exit), it routes every
 * instance's log messages to the most recently created instance, drops errors when
 * logging is off, and turns every refusal into fmi2Fatal.
 *
 * What this file does, and nothing more:
 *   - finds a Python: the host's, when one is already in the process (fmpy, libcosimpy,
 *     ecospy); otherwise it dlopen()s the libpython recorded at build time in
 *     resources/auvftc-python.txt (RTLD_GLOBAL, so that numpy's extension modules see
 *     its symbols), sets the interpreter's home from that file, starts it and releases
 *     the GIL. AUVFTC_LIBPYTHON and AUVFTC_PYTHONHOME override the file;
 *   - resolves every Python C-API function it uses with dlsym: the library has no
 *     undefined symbol outside libc/libdl and loads with RTLD_NOW in any host;
 *   - holds the GIL (PyGILState_Ensure/Release) around every call, so hosts may call
 *     from several threads (one instance per thread, as FMI allows);
 *   - never finalises Python: no destructor, no atexit handler; the interpreter ends
 *     with the process;
 *   - passes the host's logger to the bridge as a trampoline with a fixed signature
 *     (auvftc_native_log), so each message reaches the instance that produced it.
 * Every failure to start is logged through the host's logger with what to do, before
 * fmi2Instantiate returns NULL.
 */
#define _GNU_SOURCE
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <dlfcn.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <pthread.h>
#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

/* ---- FMI 2.0 types (the standard's fmi2TypesPlatform.h / fmi2FunctionTypes.h) ---- */
typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef void *fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef char fmi2Char;
typedef const fmi2Char *fmi2String;
typedef char fmi2Byte;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef enum { fmi2DoStepStatus, fmi2PendingStatus, fmi2LastSuccessfulTime, fmi2Terminated } fmi2StatusKind;
typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String, fmi2String, ...);
typedef struct {
    fmi2CallbackLogger logger;
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

#define EXPORT __attribute__((visibility("default")))

/* ---- the Python C-API, resolved at run time ---------------------------------------- */
static struct {
    int (*IsInitialized)(void);
    void (*ConfigInit)(PyConfig *);
    PyStatus (*ConfigSetBytesString)(PyConfig *, wchar_t **, const char *);
    void (*ConfigClear)(PyConfig *);
    PyStatus (*InitializeFromConfig)(const PyConfig *);
    int (*StatusException)(PyStatus);
    PyThreadState *(*SaveThread)(void);
    PyGILState_STATE (*GILEnsure)(void);
    void (*GILRelease)(PyGILState_STATE);
    PyObject *(*ImportModule)(const char *);
    PyObject *(*GetAttrString)(PyObject *, const char *);
    PyObject *(*CallFunction)(PyObject *, const char *, ...);
    PyObject *(*CallMethod)(PyObject *, const char *, const char *, ...);
    PyObject *(*DictGetItemString)(PyObject *, const char *);
    long long (*LongAsLongLong)(PyObject *);
    void (*DecRef)(PyObject *);
    void (*IncRef)(PyObject *);
    PyObject *(*ErrOccurred)(void);
    void (*ErrFetch)(PyObject **, PyObject **, PyObject **);
    void (*ErrClear)(void);
    PyObject *(*ObjectStr)(PyObject *);
    const char *(*UnicodeAsUTF8)(PyObject *);
    const char *(*GetVersion)(void);
} py;

static pthread_mutex_t start_lock = PTHREAD_MUTEX_INITIALIZER;
static int py_ready = 0;           /* the table above is filled and an interpreter runs */

typedef struct {
    fmi2CallbackFunctions cb;
    char *name;
    int logging_on;
    PyObject *obj;                 /* the bridge's Instance */
} Component;

/* The message argument of the FMI logger is a printf format: every '%' is doubled,
 * so that a host that formats (as the standard says) and one that prints the argument
 * as it is both show the text. */
static void log_message(const fmi2CallbackFunctions *cb, const char *name, fmi2Status status,
                        const char *category, const char *text)
{
    size_t n = strlen(text), extra = 0;
    for (size_t i = 0; i < n; i++) extra += text[i] == '%';
    char *escaped = malloc(n + extra + 1);
    if (escaped == NULL) return;
    char *q = escaped;
    for (size_t i = 0; i < n; i++) {
        *q++ = text[i];
        if (text[i] == '%') *q++ = '%';
    }
    *q = '\0';
    if (cb != NULL && cb->logger != NULL)
        cb->logger(cb->componentEnvironment, name ? name : "", status, category, escaped);
    else
        fprintf(stderr, "[%s] %s\n", name ? name : "auvftc", text);
    free(escaped);
}

/* The host's logger with a fixed signature, for the bridge (ctypes cannot call a
 * variadic function portably). */
EXPORT void auvftc_native_log(void *component, int status, const char *category,
                              const char *message)
{
    Component *c = (Component *)component;
    if (c != NULL)
        log_message(&c->cb, c->name, (fmi2Status)status, category ? category : "logAll",
                    message ? message : "");
}

static void log_to(const fmi2CallbackFunctions *cb, const char *name, fmi2Status status,
                   const char *category, const char *fmt, ...)
{
    char buf[4096];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    log_message(cb, name, status, category, buf);
}

/* ---- resources ------------------------------------------------------------------ */
static int hexval(char ch)
{
    if (ch >= '0' && ch <= '9') return ch - '0';
    if (ch >= 'a' && ch <= 'f') return ch - 'a' + 10;
    if (ch >= 'A' && ch <= 'F') return ch - 'A' + 10;
    return -1;
}

/* fmuResourceLocation (a file URI: file:///p, file://localhost/p, file:/p) -> path. */
static char *resources_path(const char *uri)
{
    const char *p = uri;
    if (p == NULL) return NULL;
    if (strncmp(p, "file://localhost/", 17) == 0) p += 16;
    else if (strncmp(p, "file:///", 8) == 0) p += 7;
    else if (strncmp(p, "file:/", 6) == 0) p += 5;
    else if (strncmp(p, "file:", 5) == 0) return NULL;   /* a host name: not a local path */
    size_t n = strlen(p);
    char *out = malloc(n + 1), *q = out;
    if (out == NULL) return NULL;
    for (size_t i = 0; i < n; i++) {
        if (p[i] == '%' && i + 2 < n + 1 && hexval(p[i + 1]) >= 0 && hexval(p[i + 2]) >= 0) {
            *q++ = (char)(hexval(p[i + 1]) * 16 + hexval(p[i + 2]));
            i += 2;
        } else {
            *q++ = p[i];
        }
    }
    while (q > out + 1 && q[-1] == '/') q--;             /* no trailing slash */
    *q = '\0';
    return out;
}

/* One "key=value" entry of resources/auvftc-python.txt (written by auvftc build). */
static int config_value(const char *resources, const char *key, char *out, size_t size)
{
    char path[4096], line[4096];
    snprintf(path, sizeof path, "%s/auvftc-python.txt", resources);
    FILE *fh = fopen(path, "r");
    if (fh == NULL) return 0;
    size_t klen = strlen(key);
    int found = 0;
    while (fgets(line, sizeof line, fh) != NULL) {
        if (strncmp(line, key, klen) == 0 && line[klen] == '=') {
            char *v = line + klen + 1;
            v[strcspn(v, "\r\n")] = '\0';
            snprintf(out, size, "%s", v);
            found = 1;
            break;
        }
    }
    fclose(fh);
    return found;
}

/* An exclusive flock on the libpython file (see fmi2Instantiate); -1 if none is known. */
static int process_lock(const char *resources)
{
    char libpath[4096] = "";
    const char *env = getenv("AUVFTC_LIBPYTHON");
    if (env != NULL && *env) snprintf(libpath, sizeof libpath, "%s", env);
    else if (!config_value(resources, "libpython", libpath, sizeof libpath)) return -1;
    int fd = open(libpath, O_RDONLY | O_CLOEXEC);
    if (fd >= 0 && flock(fd, LOCK_EX) != 0) {
        close(fd);
        fd = -1;
    }
    return fd;
}

/* ---- starting Python ------------------------------------------------------------ */
static int resolve(void *lib, const fmi2CallbackFunctions *cb, const char *name)
{
#define SYM(field, symbol)                                                              \
    do {                                                                                \
        *(void **)(&py.field) = dlsym(lib, symbol);                                     \
        if (py.field == NULL) {                                                         \
            log_to(cb, name, fmi2Error, "logStatusError",                               \
                   "the Python library has no symbol %s: it is not a CPython 3.11+ "    \
                   "shared library (set AUVFTC_LIBPYTHON to one)", symbol);             \
            return 0;                                                                   \
        }                                                                               \
    } while (0)
    SYM(IsInitialized, "Py_IsInitialized");
    SYM(ConfigInit, "PyConfig_InitPythonConfig");
    SYM(ConfigSetBytesString, "PyConfig_SetBytesString");
    SYM(ConfigClear, "PyConfig_Clear");
    SYM(InitializeFromConfig, "Py_InitializeFromConfig");
    SYM(StatusException, "PyStatus_Exception");
    SYM(SaveThread, "PyEval_SaveThread");
    SYM(GILEnsure, "PyGILState_Ensure");
    SYM(GILRelease, "PyGILState_Release");
    SYM(ImportModule, "PyImport_ImportModule");
    SYM(GetAttrString, "PyObject_GetAttrString");
    SYM(CallFunction, "PyObject_CallFunction");
    SYM(CallMethod, "PyObject_CallMethod");
    SYM(DictGetItemString, "PyDict_GetItemString");
    SYM(LongAsLongLong, "PyLong_AsLongLong");
    SYM(DecRef, "Py_DecRef");
    SYM(IncRef, "Py_IncRef");
    SYM(ErrOccurred, "PyErr_Occurred");
    SYM(ErrFetch, "PyErr_Fetch");
    SYM(ErrClear, "PyErr_Clear");
    SYM(ObjectStr, "PyObject_Str");
    SYM(UnicodeAsUTF8, "PyUnicode_AsUTF8");
    SYM(GetVersion, "Py_GetVersion");
#undef SYM
    return 1;
}

static int version_ok(const fmi2CallbackFunctions *cb, const char *name)
{
    int major = 0, minor = 0;
    const char *v = py.GetVersion();
    if (sscanf(v, "%d.%d", &major, &minor) != 2 || major != 3 || minor < 11) {
        log_to(cb, name, fmi2Error, "logStatusError",
               "this FMU needs CPython 3.11 or newer; the Python found is %.20s. Run it "
               "from a Python 3.11+ host, or set AUVFTC_LIBPYTHON to a libpython3.11+",
               v);
        return 0;
    }
    return 1;
}

/* Start (or join) an interpreter; returns 1 when py is usable. Called under start_lock. */
static int start_python(const char *resources, const fmi2CallbackFunctions *cb,
                        const char *name)
{
    if (py_ready) return 1;
    void *lib = RTLD_DEFAULT;
    if (dlsym(RTLD_DEFAULT, "Py_IsInitialized") == NULL) {
        char libpath[4096] = "";
        const char *env = getenv("AUVFTC_LIBPYTHON");
        if (env != NULL && *env) snprintf(libpath, sizeof libpath, "%s", env);
        else if (!config_value(resources, "libpython", libpath, sizeof libpath)) {
            log_to(cb, name, fmi2Error, "logStatusError",
                   "no Python in this process and no libpython recorded in %s/"
                   "auvftc-python.txt: rebuild the FMU with 'auvftc build', or set "
                   "AUVFTC_LIBPYTHON to a CPython 3.11+ shared library", resources);
            return 0;
        }
        lib = dlopen(libpath, RTLD_NOW | RTLD_GLOBAL);
        if (lib == NULL) {
            log_to(cb, name, fmi2Error, "logStatusError",
                   "cannot load the Python library '%s' (%s). Install a CPython 3.11+ "
                   "built with a shared libpython (pyenv, Debian's libpython3.11, conda) "
                   "and set AUVFTC_LIBPYTHON to it, with AUVFTC_PYTHONHOME to its "
                   "prefix", libpath, dlerror());
            return 0;
        }
    }
    if (!resolve(lib, cb, name) || !version_ok(cb, name)) return 0;
    if (!py.IsInitialized()) {
        char home[4096] = "";
        const char *env = getenv("AUVFTC_PYTHONHOME");
        if (env != NULL && *env) snprintf(home, sizeof home, "%s", env);
        else config_value(resources, "home", home, sizeof home);
        PyConfig config;
        py.ConfigInit(&config);
        config.install_signal_handlers = 0;   /* the host owns SIGINT */
        config.parse_argv = 0;
        PyStatus st = py.ConfigSetBytesString(&config, &config.program_name, "auvftc-fmu");
        if (!py.StatusException(st) && home[0])
            st = py.ConfigSetBytesString(&config, &config.home, home);
        if (!py.StatusException(st))
            st = py.InitializeFromConfig(&config);
        py.ConfigClear(&config);
        if (py.StatusException(st)) {
            log_to(cb, name, fmi2Error, "logStatusError",
                   "the Python interpreter did not start (%s%s): its standard library "
                   "was not found under home '%s'. Set AUVFTC_PYTHONHOME to the prefix "
                   "of the Python that AUVFTC_LIBPYTHON belongs to",
                   st.func ? st.func : "", st.err_msg ? st.err_msg : "", home);
            return 0;
        }
        py.SaveThread();                      /* every call takes the GIL itself */
    }
    py_ready = 1;
    return 1;
}

/* The pending Python exception as text (for a log line); clears it. */
static void exception_text(char *out, size_t size)
{
    PyObject *type = NULL, *value = NULL, *tb = NULL;
    snprintf(out, size, "unknown error");
    if (!py.ErrOccurred()) return;
    py.ErrFetch(&type, &value, &tb);
    PyObject *s = value ? py.ObjectStr(value) : NULL;
    const char *txt = s ? py.UnicodeAsUTF8(s) : NULL;
    if (txt) snprintf(out, size, "%s", txt);
    if (s) py.DecRef(s);
    if (type) py.DecRef(type);
    if (value) py.DecRef(value);
    if (tb) py.DecRef(tb);
}

/* ---- calling the bridge --------------------------------------------------------- */
#define ADDR(p) ((unsigned long long)(uintptr_t)(p))

static fmi2Status status_of(Component *c, PyObject *res, const char *what)
{
    if (res == NULL) {
        char msg[2048];
        exception_text(msg, sizeof msg);
        log_to(&c->cb, c->name, fmi2Fatal, "logStatusFatal",
               "%s: internal error in the Python bridge: %s", what, msg);
        return fmi2Fatal;
    }
    long long s = py.LongAsLongLong(res);
    py.DecRef(res);
    return (s >= fmi2OK && s <= fmi2Pending) ? (fmi2Status)s : fmi2Fatal;
}

#define CALL(c, method, ...)                                                            \
    do {                                                                                \
        if ((c) == NULL) return fmi2Error;                                              \
        PyGILState_STATE gil_ = py.GILEnsure();                                         \
        fmi2Status st_ = status_of((c), py.CallMethod((c)->obj, method, __VA_ARGS__),   \
                                   method);                                             \
        py.GILRelease(gil_);                                                            \
        return st_;                                                                     \
    } while (0)

/* ---- FMI 2.0: common functions ------------------------------------------------ */
static Component *instantiate_locked(const char *instanceName, const char *fmuGUID,
                                     const char *resources,
                                     const fmi2CallbackFunctions *functions,
                                     fmi2Boolean visible, fmi2Boolean loggingOn);

EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType,
                                     fmi2String fmuGUID, fmi2String fmuResourceLocation,
                                     const fmi2CallbackFunctions *functions,
                                     fmi2Boolean visible, fmi2Boolean loggingOn)
{
    const char *name = instanceName ? instanceName : "";
    if (fmuType != fmi2CoSimulation) {
        log_to(functions, name, fmi2Error, "logStatusError",
               "this FMU supports co-simulation only (fmi2CoSimulation)");
        return NULL;
    }
    char *resources = resources_path(fmuResourceLocation);
    if (resources == NULL) {
        log_to(functions, name, fmi2Error, "logStatusError",
               "fmuResourceLocation '%s' is not a local file URI (file:///...)",
               fmuResourceLocation ? fmuResourceLocation : "(null)");
        return NULL;
    }
    /* One instantiation at a time in the whole process, Python start included: hosts
     * may instantiate from several threads, and every FMU carries its own copy of this
     * library (its own statics), so a mutex is not enough: an flock on the libpython
     * file serialises all of them (flocks of separate open files conflict even within
     * one process). */
    pthread_mutex_lock(&start_lock);
    int lock_fd = process_lock(resources);
    Component *c = start_python(resources, functions, name) ? instantiate_locked(
        instanceName, fmuGUID, resources, functions, visible, loggingOn) : NULL;
    if (lock_fd >= 0) {
        flock(lock_fd, LOCK_UN);
        close(lock_fd);
    }
    pthread_mutex_unlock(&start_lock);
    free(resources);
    return c;
}

static Component *instantiate_locked(const char *instanceName, const char *fmuGUID,
                                     const char *resources,
                                     const fmi2CallbackFunctions *functions,
                                     fmi2Boolean visible, fmi2Boolean loggingOn)
{
    const char *name = instanceName ? instanceName : "";

    Component *c = calloc(1, sizeof *c);
    if (c == NULL) return NULL;
    if (functions != NULL) c->cb = *functions;
    c->name = strdup(name);
    c->logging_on = loggingOn;

    char bridge[4200];
    snprintf(bridge, sizeof bridge, "%s/auvftc/fmi/native/bridge.py", resources);
    PyGILState_STATE gil = py.GILEnsure();
    PyObject *runpy = py.ImportModule("runpy");
    PyObject *ns = runpy ? py.CallMethod(runpy, "run_path", "(s)", bridge) : NULL;
    PyObject *fn = ns ? py.DictGetItemString(ns, "instantiate") : NULL;   /* borrowed */
    PyObject *obj = NULL;
    if (fn != NULL)
        obj = py.CallFunction(fn, "(KKsssii)", ADDR(c), ADDR(&auvftc_native_log), name,
                              fmuGUID ? fmuGUID : "", resources, visible, loggingOn);
    if (obj == NULL) {
        char msg[2048];
        exception_text(msg, sizeof msg);
        log_to(&c->cb, c->name, fmi2Error, "logStatusError",
               "cannot start the FMU's Python bridge '%s': %s", bridge, msg);
    }
    if (ns) py.DecRef(ns);
    if (runpy) py.DecRef(runpy);
    /* an instance that could not start says why (through the logger) and alive() = 0 */
    if (obj != NULL) {
        PyObject *alive = py.CallMethod(obj, "alive", NULL);
        long long ok = alive != NULL ? py.LongAsLongLong(alive) : 0;
        if (alive != NULL) py.DecRef(alive); else py.ErrClear();
        if (!ok) { py.DecRef(obj); obj = NULL; }
    }
    py.GILRelease(gil);
    if (obj == NULL) {
        free(c->name);
        free(c);
        return NULL;
    }
    c->obj = obj;
    return c;
}

EXPORT void fmi2FreeInstance(fmi2Component component)
{
    Component *c = (Component *)component;
    if (c == NULL) return;
    PyGILState_STATE gil = py.GILEnsure();
    PyObject *res = py.CallMethod(c->obj, "free_instance", NULL);
    if (res) py.DecRef(res); else py.ErrClear();
    py.DecRef(c->obj);
    py.GILRelease(gil);
    free(c->name);
    free(c);
}

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn,
                                      size_t nCategories, const fmi2String categories[])
{
    CALL((Component *)c, "set_debug_logging", "(iKK)", loggingOn,
         (unsigned long long)nCategories, ADDR(categories));
}

EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                                      fmi2Real tolerance, fmi2Real startTime,
                                      fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    CALL((Component *)c, "setup_experiment", "(iddid)", toleranceDefined, tolerance,
         startTime, stopTimeDefined, stopTime);
}

EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    CALL((Component *)c, "enter_initialization_mode", NULL);
}

EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    CALL((Component *)c, "exit_initialization_mode", NULL);
}

EXPORT fmi2Status fmi2Terminate(fmi2Component c) { CALL((Component *)c, "terminate", NULL); }
EXPORT fmi2Status fmi2Reset(fmi2Component c) { CALL((Component *)c, "reset", NULL); }

#define GETSET(fname, method, T)                                                        \
    EXPORT fmi2Status fname(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, \
                            T value[])                                                  \
    {                                                                                   \
        CALL((Component *)c, method, "(KKK)", ADDR(vr), (unsigned long long)nvr,        \
             ADDR(value));                                                              \
    }
GETSET(fmi2GetReal, "get_real", fmi2Real)
GETSET(fmi2GetInteger, "get_integer", fmi2Integer)
GETSET(fmi2GetBoolean, "get_boolean", fmi2Boolean)
GETSET(fmi2GetString, "get_string", fmi2String)
GETSET(fmi2SetReal, "set_real", const fmi2Real)
GETSET(fmi2SetInteger, "set_integer", const fmi2Integer)
GETSET(fmi2SetBoolean, "set_boolean", const fmi2Boolean)
GETSET(fmi2SetString, "set_string", const fmi2String)

EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state)
{
    CALL((Component *)c, "get_fmu_state", "(K)", ADDR(state));
}

EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state)
{
    CALL((Component *)c, "set_fmu_state", "(K)", ADDR(state));
}

EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state)
{
    CALL((Component *)c, "free_fmu_state", "(K)", ADDR(state));
}

EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size)
{
    CALL((Component *)c, "serialized_fmu_state_size", "(KK)", ADDR(state), ADDR(size));
}

EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state,
                                        fmi2Byte serializedState[], size_t size)
{
    CALL((Component *)c, "serialize_fmu_state", "(KKK)", ADDR(state), ADDR(serializedState),
         (unsigned long long)size);
}

EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[],
                                          size_t size, fmi2FMUstate *state)
{
    CALL((Component *)c, "deserialize_fmu_state", "(KKK)", ADDR(serializedState),
         (unsigned long long)size, ADDR(state));
}

EXPORT fmi2Status fmi2GetDirectionalDerivative(fmi2Component c,
                                               const fmi2ValueReference vUnknown_ref[],
                                               size_t nUnknown,
                                               const fmi2ValueReference vKnown_ref[],
                                               size_t nKnown, const fmi2Real dvKnown[],
                                               fmi2Real dvUnknown[])
{
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown;
    (void)dvUnknown;
    CALL((Component *)c, "unsupported", "(s)", "fmi2GetDirectionalDerivative");
}

/* ---- FMI 2.0: co-simulation functions ----------------------------------------- */
EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                              size_t nvr, const fmi2Integer order[],
                                              const fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    CALL((Component *)c, "unsupported", "(s)", "fmi2SetRealInputDerivatives");
}

EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                               size_t nvr, const fmi2Integer order[],
                                               fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    CALL((Component *)c, "unsupported", "(s)", "fmi2GetRealOutputDerivatives");
}

EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                             fmi2Real communicationStepSize,
                             fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    CALL((Component *)c, "do_step", "(ddi)", currentCommunicationPoint,
         communicationStepSize, noSetFMUStatePriorToCurrentPoint);
}

EXPORT fmi2Status fmi2CancelStep(fmi2Component c)
{
    CALL((Component *)c, "unsupported", "(s)", "fmi2CancelStep");
}

#define STATUSFN(fname, T, type)                                                        \
    EXPORT fmi2Status fname(fmi2Component c, const fmi2StatusKind s, T *value)          \
    {                                                                                   \
        CALL((Component *)c, "get_status", "(iKi)", (int)s, ADDR(value), type);         \
    }
STATUSFN(fmi2GetStatus, fmi2Status, 0)
STATUSFN(fmi2GetRealStatus, fmi2Real, 1)
STATUSFN(fmi2GetIntegerStatus, fmi2Integer, 2)
STATUSFN(fmi2GetBooleanStatus, fmi2Boolean, 3)
STATUSFN(fmi2GetStringStatus, fmi2String, 4)
