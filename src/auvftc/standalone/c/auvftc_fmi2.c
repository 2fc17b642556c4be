/* The standalone FMI 2.0 co-simulation layer: the fmi2* functions of every standalone
 * FMU (auvftc_fmi2.h; docs/interop.md, "Standalone FMUs").
 *
 * What it enforces, as the Modelica Reference-FMUs do:
 *   - the FMI 2.0 co-simulation state machine: a call in a state where the standard
 *     does not allow it answers fmi2Error with a log line naming the call and the state;
 *   - errors and warnings are always logged, to the instance that produced them (the
 *     logger of fmi2Instantiate), whatever fmi2SetDebugLogging said; a '%' in a message
 *     is doubled, so hosts that format the message and hosts that print it agree;
 *   - bad input loses nothing: a non-finite input value is refused (fmi2Error, the last
 *     good value kept, named in the log), and the next doStep is refused too until a
 *     good value is set; invalid parameters fail fmi2ExitInitializationMode with the
 *     parameter named;
 *   - a step the unit cannot take (h <= 0, h or t not finite, more work than
 *     max_substeps) answers fmi2Error before any work, never fmi2Discard: fmpy and other
 *     masters retry a discarded step forever;
 *   - no global mutable state: every instance owns its store and core, so many
 *     instances, several units and several threads (one instance each) coexist;
 *   - an FMU state is a copy of the instance's plain data (store, clock, core), and its
 *     serialised form starts with a header that names the unit and its GUID, so a state
 *     of another unit, another build, or of the Python FMU (a pickle) is refused with a
 *     message that says which.
 * The discrete units' sample clock follows auvftc.fmi.slave.SampledSlave (docs/spec.md
 * §10): samples at startTime + k Ts whatever the communication steps.
 */
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "auvftc_fmi2.h"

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
typedef enum { fmi2DoStepStatus, fmi2PendingStatus, fmi2LastSuccessfulTime,
               fmi2Terminated } fmi2StatusKind;
typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status,
                                   fmi2String, fmi2String, ...);
typedef struct {
    fmi2CallbackLogger logger;
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

#if defined(_WIN32)
#define EXPORT __declspec(dllexport)
#else
#define EXPORT __attribute__((visibility("default")))
#endif

/* SAMPLE_TOLERANCE of auvftc.fmi.slave: a sample instant closer than this many sample
 * periods to a communication point counts as at it */
#define SAMPLE_TOLERANCE 1e-9
#define MAX_SUBSTEPS_DEFAULT 1000000

typedef enum {
    PH_INSTANTIATED, PH_INITIALIZATION, PH_STEP_COMPLETE, PH_TERMINATED, PH_ERROR
} Phase;

static const char *const PHASE_NAMES[] = {
    "instantiated", "initialization mode", "step complete", "terminated", "error"};

/* what an FMU state holds besides the store and the core */
typedef struct {
    double start_time;   /* startTime of fmi2SetupExperiment: t0 of the sample clock */
    double time;         /* end of the last successful doStep (fmi2LastSuccessfulTime) */
    int64_t samples;     /* samples taken since initialisation (discrete units) */
    int phase;
    int configured;
} Clock;

typedef struct {
    fmi2CallbackFunctions cb;
    char *name;
    char *resources;
    int logging_on;
    const auvftc_unit *unit;
    auvftc_store store;
    unsigned char *bad;       /* per variable: a refused non-finite input is pending */
    Clock clock;
    void *core;
    int i_max_substeps, i_sample_count;
} Instance;

#define STATE_MAGIC "AUVFTCS1"
#define STATE_ID_LEN 64
#define STATE_GUID_LEN 48

typedef struct {
    char magic[8];
    char model[STATE_ID_LEN];
    char guid[STATE_GUID_LEN];
    uint64_t n_vars, core_size;
} StateHeader;

typedef struct {
    StateHeader header;
    Clock clock;
    double *num;
    unsigned char *bad;
    void *core;
} State;

/* ---- errors and logging --------------------------------------------------------- */
static void emit(const Instance *inst, fmi2Status status, const char *category,
                 const char *text)
{
    if (inst == NULL || inst->cb.logger == NULL) return;
    if (status == fmi2OK && !inst->logging_on) return;   /* errors and warnings: always */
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
    inst->cb.logger(inst->cb.componentEnvironment, inst->name, status, category, escaped);
    free(escaped);
}

static const char *category_of(fmi2Status status)
{
    switch (status) {
    case fmi2Warning: return "logStatusWarning";
    case fmi2Discard: return "logStatusDiscard";
    case fmi2Error: return "logStatusError";
    case fmi2Fatal: return "logStatusFatal";
    default: return "logAll";
    }
}

#if defined(__GNUC__)
__attribute__((format(printf, 3, 4)))
#endif
static fmi2Status say(const Instance *inst, fmi2Status status, const char *fmt, ...)
{
    char buf[4096];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(buf, sizeof buf, fmt, ap);
    va_end(ap);
    emit(inst, status, category_of(status), buf);
    return status;
}

double auvftc_wall_time(void)
{
#if defined(TIME_UTC)
    struct timespec ts;
    if (timespec_get(&ts, TIME_UTC) == TIME_UTC) return ts.tv_sec + 1e-9 * ts.tv_nsec;
#endif
    return (double)clock() / CLOCKS_PER_SEC;
}

/* ---- the variable store ---------------------------------------------------------- */
int auvftc_find(const auvftc_store *s, const char *name)
{
    for (size_t i = 0; i < s->n; i++)
        if (strcmp(s->vars[i].name, name) == 0) return (int)i;
    return -1;
}

static const char *const TYPE_NAMES[] = {"Real", "Integer", "Boolean", "String"};

int auvftc_index(const auvftc_store *s, const char *name, auvftc_type type, auvftc_err *err)
{
    int i = auvftc_find(s, name);
    if (i < 0)
        return auvftc_fail(err, "internal: this FMU has no variable '%s'", name);
    if (s->vars[i].type != type)
        return auvftc_fail(err, "internal: variable '%s' is a %s, not a %s", name,
                           TYPE_NAMES[s->vars[i].type], TYPE_NAMES[type]);
    return i;
}

int auvftc_indices(const auvftc_store *s, const char *prefix, const char *const *suffixes,
                   int count, auvftc_type type, int *out, auvftc_err *err)
{
    char name[256];
    for (int k = 0; k < count; k++) {
        snprintf(name, sizeof name, "%s%s", prefix, suffixes[k]);
        if ((out[k] = auvftc_index(s, name, type, err)) < 0) return -1;
    }
    return 0;
}

const char *auvftc_str(const auvftc_store *s, int i)
{
    return (i < 0 || s->str[i] == NULL) ? "" : s->str[i];
}

static int index_of_vr(const Instance *inst, fmi2ValueReference vr)
{
    size_t lo = 0, hi = inst->store.n;
    while (lo < hi) {
        size_t mid = (lo + hi) / 2;
        if (inst->store.vars[mid].vr == vr) return (int)mid;
        if (inst->store.vars[mid].vr < vr) lo = mid + 1;
        else hi = mid;
    }
    return -1;
}

static int load_start_values(Instance *inst)
{
    for (size_t i = 0; i < inst->store.n; i++) {
        const auvftc_var *v = &inst->store.vars[i];
        inst->bad[i] = 0;
        inst->store.set[i] = 0;
        if (v->type == AUVFTC_STRING) {
            free(inst->store.str[i]);
            const char *start = v->start_string ? v->start_string : "";
            inst->store.str[i] = malloc(strlen(start) + 1);
            if (inst->store.str[i] == NULL) return -1;
            strcpy(inst->store.str[i], start);
            inst->store.num[i] = 0.0;
        } else {
            inst->store.num[i] = v->start_real;
        }
    }
    return 0;
}

static void instance_free(Instance *inst)
{
    if (inst == NULL) return;
    if (inst->store.str != NULL)
        for (size_t i = 0; i < inst->store.n; i++) free(inst->store.str[i]);
    free(inst->store.str);
    free(inst->store.num);
    free(inst->bad);
    free(inst->store.set);
    free(inst->core);
    free(inst->name);
    free(inst->resources);
    free(inst);
}

/* ---- resources ------------------------------------------------------------------ */
static int hexval(char ch)
{
    if (ch >= '0' && ch <= '9') return ch - '0';
    if (ch >= 'a' && ch <= 'f') return ch - 'a' + 10;
    if (ch >= 'A' && ch <= 'F') return ch - 'A' + 10;
    return -1;
}

/* fmuResourceLocation (file:///p, file://localhost/p, file:/p; on Windows
 * file:///C:/p) -> a path; "" when there is none (a unit then finds no bundled files) */
static char *resources_path(const char *uri)
{
    const char *p = uri == NULL ? "" : uri;
    if (strncmp(p, "file://localhost/", 17) == 0) p += 16;
    else if (strncmp(p, "file:///", 8) == 0) p += 7;
    else if (strncmp(p, "file:/", 6) == 0) p += 5;
    else if (strncmp(p, "file:", 5) == 0) p = "";
#if defined(_WIN32)
    if (p[0] == '/' && p[1] != '\0' && p[2] == ':') p += 1;   /* /C:/... -> C:/... */
#endif
    size_t n = strlen(p);
    char *out = malloc(n + 1), *q = out;
    if (out == NULL) return NULL;
    for (size_t i = 0; i < n; i++) {
        if (p[i] == '%' && i + 2 < n && hexval(p[i + 1]) >= 0 && hexval(p[i + 2]) >= 0) {
            *q++ = (char)(hexval(p[i + 1]) * 16 + hexval(p[i + 2]));
            i += 2;
        } else {
            *q++ = p[i];
        }
    }
    while (q > out + 1 && (q[-1] == '/' || q[-1] == '\\')) q--;
    *q = '\0';
    return out;
}

/* ---- the state machine ------------------------------------------------------------ */
#define CALLS_ALLOWED(inst, call, mask)                                                  \
    do {                                                                                 \
        if ((inst) == NULL) return fmi2Error;                                            \
        if (!((mask) & (1 << (inst)->clock.phase)))                                     \
            return say((inst), fmi2Error, "%s is not allowed in state '%s'", (call),      \
                       PHASE_NAMES[(inst)->clock.phase]);                                \
    } while (0)

#define M_INST (1 << PH_INSTANTIATED)
#define M_INIT (1 << PH_INITIALIZATION)
#define M_STEP (1 << PH_STEP_COMPLETE)
#define M_TERM (1 << PH_TERMINATED)
#define M_ERR (1 << PH_ERROR)
#define M_ANY (M_INST | M_INIT | M_STEP | M_TERM | M_ERR)

/* ---- inquiry ---------------------------------------------------------------------- */
EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn,
                                      size_t nCategories, const fmi2String categories[])
{
    static const char *const known[] = {"logStatusWarning", "logStatusDiscard",
                                        "logStatusError", "logStatusFatal", "logAll"};
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2SetDebugLogging", M_ANY);
    for (size_t i = 0; i < nCategories; i++) {
        int ok = 0;
        for (size_t j = 0; j < sizeof known / sizeof known[0]; j++)
            ok |= categories != NULL && categories[i] != NULL &&
                  strcmp(categories[i], known[j]) == 0;
        if (!ok)
            return say(inst, fmi2Error, "fmi2SetDebugLogging: unknown log category '%s' "
                       "(known: logStatusWarning, logStatusDiscard, logStatusError, "
                       "logStatusFatal, logAll)",
                       categories && categories[i] ? categories[i] : "(null)");
    }
    inst->logging_on = loggingOn != 0;
    return fmi2OK;
}

/* ---- life cycle ------------------------------------------------------------------- */
EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType,
                                     fmi2String fmuGUID, fmi2String fmuResourceLocation,
                                     const fmi2CallbackFunctions *functions,
                                     fmi2Boolean visible, fmi2Boolean loggingOn)
{
    (void)visible;
    if (functions == NULL) return NULL;
    Instance probe;
    memset(&probe, 0, sizeof probe);
    probe.cb = *functions;
    probe.name = (char *)(instanceName ? instanceName : "");
    const auvftc_unit *unit = auvftc_this_unit;
    if (fmuType != fmi2CoSimulation) {
        say(&probe, fmi2Error, "fmi2Instantiate: %s is a co-simulation FMU only "
            "(fmuType must be fmi2CoSimulation)", unit->model_identifier);
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, auvftc_guid) != 0) {
        say(&probe, fmi2Error, "fmi2Instantiate: GUID %s does not match this binary's %s "
            "(modelDescription.xml and binary of different builds)",
            fmuGUID ? fmuGUID : "(null)", auvftc_guid);
        return NULL;
    }
    Instance *inst = calloc(1, sizeof *inst);
    if (inst == NULL) return NULL;
    inst->cb = *functions;
    inst->unit = unit;
    inst->logging_on = loggingOn != 0;
    size_t n = auvftc_n_vars;
    inst->name = malloc(strlen(probe.name) + 1);
    inst->resources = resources_path(fmuResourceLocation);
    inst->store.vars = auvftc_vars;
    inst->store.n = n;
    inst->store.num = calloc(n + 1, sizeof(double));
    inst->store.str = calloc(n + 1, sizeof(char *));
    inst->bad = calloc(n + 1, 1);
    inst->store.set = calloc(n + 1, 1);
    inst->core = calloc(1, unit->core_size ? unit->core_size : 1);
    if (inst->name == NULL || inst->resources == NULL || inst->store.num == NULL ||
        inst->store.str == NULL || inst->bad == NULL || inst->store.set == NULL ||
        inst->core == NULL) {
        say(&probe, fmi2Error, "fmi2Instantiate: out of memory");
        instance_free(inst);
        return NULL;
    }
    strcpy(inst->name, probe.name);
    if (load_start_values(inst) != 0) {
        say(&probe, fmi2Error, "fmi2Instantiate: out of memory");
        instance_free(inst);
        return NULL;
    }
    inst->i_max_substeps = auvftc_find(&inst->store, "max_substeps");
    inst->i_sample_count = auvftc_find(&inst->store, "sample_count");
    inst->clock.phase = PH_INSTANTIATED;
    return inst;
}

EXPORT void fmi2FreeInstance(fmi2Component c)
{
    Instance *inst = (Instance *)c;
    instance_free(inst);
}

EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                                      fmi2Real tolerance, fmi2Real startTime,
                                      fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2SetupExperiment", M_INST);
    if (!isfinite(startTime))
        return say(inst, fmi2Error, "fmi2SetupExperiment: startTime %g is not finite",
                   startTime);
    inst->clock.start_time = inst->clock.time = inst->store.start_time = startTime;
    return fmi2OK;
}

EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2EnterInitializationMode", M_INST);
    inst->clock.phase = PH_INITIALIZATION;
    return fmi2OK;
}

EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2ExitInitializationMode", M_INIT);
    auvftc_err err;
    err.text[0] = '\0';
    if (inst->i_max_substeps >= 0 && !(inst->store.num[inst->i_max_substeps] >= 1)) {
        inst->clock.phase = PH_ERROR;
        return say(inst, fmi2Error, "invalid parameters: parameter 'max_substeps' must be "
                   "an integer >= 1, got %.0f", inst->store.num[inst->i_max_substeps]);
    }
    memset(inst->core, 0, inst->unit->core_size);
    if (inst->unit->configure(inst->core, &inst->store, inst->resources, &err) != 0) {
        inst->clock.phase = PH_ERROR;
        return say(inst, fmi2Error, "invalid parameters: %s", err.text);
    }
    inst->clock.configured = 1;
    inst->clock.samples = 0;
    inst->clock.time = inst->clock.start_time;
    if (inst->i_sample_count >= 0) inst->store.num[inst->i_sample_count] = 0;
    inst->clock.phase = PH_STEP_COMPLETE;
    return fmi2OK;
}

EXPORT fmi2Status fmi2Terminate(fmi2Component c)
{
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2Terminate", M_STEP | M_ERR);
    inst->clock.phase = PH_TERMINATED;
    return fmi2OK;
}

EXPORT fmi2Status fmi2Reset(fmi2Component c)
{
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2Reset", M_ANY);
    memset(&inst->clock, 0, sizeof inst->clock);
    inst->store.start_time = 0.0;
    memset(inst->core, 0, inst->unit->core_size);
    if (load_start_values(inst) != 0) {
        inst->clock.phase = PH_ERROR;
        return say(inst, fmi2Error, "fmi2Reset: out of memory");
    }
    inst->clock.phase = PH_INSTANTIATED;
    return fmi2OK;
}

/* ---- getting and setting variables ------------------------------------------------- */

static fmi2Status check_refs(Instance *inst, const char *call, const fmi2ValueReference vr[],
                             size_t nvr, const void *values, auvftc_type type, int *idx_out,
                             size_t k)
{
    if (nvr > 0 && (vr == NULL || values == NULL))
        return say(inst, fmi2Error, "%s: NULL value reference or value array", call);
    int idx = index_of_vr(inst, vr[k]);
    if (idx < 0)
        return say(inst, fmi2Error, "%s: no variable has value reference %u", call, vr[k]);
    if (inst->store.vars[idx].type != type)
        return say(inst, fmi2Error, "%s: value reference %u ('%s') is a %s, not a %s", call,
                   vr[k], inst->store.vars[idx].name,
                   TYPE_NAMES[inst->store.vars[idx].type], TYPE_NAMES[type]);
    *idx_out = idx;
    return fmi2OK;
}

#define GET_MASK (M_INIT | M_STEP | M_TERM | M_ERR)
#define SET_MASK (M_INST | M_INIT | M_STEP)

EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                              fmi2Real value[])
{
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2GetReal", GET_MASK);
    for (size_t k = 0; k < nvr; k++) {
        int i;
        if (check_refs(inst, "fmi2GetReal", vr, nvr, value, AUVFTC_REAL, &i, k) != fmi2OK)
            return fmi2Error;
        value[k] = inst->store.num[i];
    }
    return fmi2OK;
}

EXPORT fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                 fmi2Integer value[])
{
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2GetInteger", GET_MASK);
    for (size_t k = 0; k < nvr; k++) {
        int i;
        if (check_refs(inst, "fmi2GetInteger", vr, nvr, value, AUVFTC_INTEGER, &i, k) !=
            fmi2OK)
            return fmi2Error;
        value[k] = (fmi2Integer)inst->store.num[i];
    }
    return fmi2OK;
}

EXPORT fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                 fmi2Boolean value[])
{
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2GetBoolean", GET_MASK);
    for (size_t k = 0; k < nvr; k++) {
        int i;
        if (check_refs(inst, "fmi2GetBoolean", vr, nvr, value, AUVFTC_BOOLEAN, &i, k) !=
            fmi2OK)
            return fmi2Error;
        value[k] = inst->store.num[i] != 0.0;
    }
    return fmi2OK;
}

EXPORT fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                fmi2String value[])
{
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2GetString", GET_MASK);
    for (size_t k = 0; k < nvr; k++) {
        int i;
        if (check_refs(inst, "fmi2GetString", vr, nvr, value, AUVFTC_STRING, &i, k) !=
            fmi2OK)
            return fmi2Error;
        value[k] = inst->store.str[i] ? inst->store.str[i] : "";
    }
    return fmi2OK;
}

/* May the host set variable i now? Parameters before the end of initialisation, inputs
 * until termination; outputs never. */
static fmi2Status settable(Instance *inst, const char *call, int i)
{
    const auvftc_var *v = &inst->store.vars[i];
    if (v->causality == AUVFTC_OUTPUT)
        return say(inst, fmi2Error, "%s: '%s' is an output and cannot be set", call, v->name);
    if (v->causality == AUVFTC_PARAMETER && inst->clock.phase == PH_STEP_COMPLETE)
        return say(inst, fmi2Error, "%s: parameter '%s' is fixed after initialisation", call,
                   v->name);
    return fmi2OK;
}

EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                              const fmi2Real value[])
{
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2SetReal", SET_MASK);
    fmi2Status status = fmi2OK;
    for (size_t k = 0; k < nvr; k++) {
        int i;
        if (check_refs(inst, "fmi2SetReal", vr, nvr, value, AUVFTC_REAL, &i, k) != fmi2OK ||
            settable(inst, "fmi2SetReal", i) != fmi2OK) {
            status = fmi2Error;
            continue;
        }
        if (inst->store.vars[i].causality == AUVFTC_INPUT && !isfinite(value[k])) {
            inst->bad[i] = 1;
            say(inst, fmi2Error, "input '%s' = %g is not finite: value rejected, last good "
                "value %.17g kept; the next doStep is refused", inst->store.vars[i].name,
                value[k], inst->store.num[i]);
            status = fmi2Error;
            continue;
        }
        inst->bad[i] = 0;
        inst->store.set[i] = 1;
        inst->store.num[i] = value[k];
    }
    return status;
}

EXPORT fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                 const fmi2Integer value[])
{
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2SetInteger", SET_MASK);
    fmi2Status status = fmi2OK;
    for (size_t k = 0; k < nvr; k++) {
        int i;
        if (check_refs(inst, "fmi2SetInteger", vr, nvr, value, AUVFTC_INTEGER, &i, k) !=
                fmi2OK || settable(inst, "fmi2SetInteger", i) != fmi2OK) {
            status = fmi2Error;
            continue;
        }
        inst->store.set[i] = 1;
        inst->store.num[i] = value[k];
    }
    return status;
}

EXPORT fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                 const fmi2Boolean value[])
{
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2SetBoolean", SET_MASK);
    fmi2Status status = fmi2OK;
    for (size_t k = 0; k < nvr; k++) {
        int i;
        if (check_refs(inst, "fmi2SetBoolean", vr, nvr, value, AUVFTC_BOOLEAN, &i, k) !=
                fmi2OK || settable(inst, "fmi2SetBoolean", i) != fmi2OK) {
            status = fmi2Error;
            continue;
        }
        inst->store.set[i] = 1;
        inst->store.num[i] = value[k] != 0;
    }
    return status;
}

EXPORT fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                const fmi2String value[])
{
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2SetString", SET_MASK);
    fmi2Status status = fmi2OK;
    for (size_t k = 0; k < nvr; k++) {
        int i;
        if (check_refs(inst, "fmi2SetString", vr, nvr, value, AUVFTC_STRING, &i, k) !=
                fmi2OK || settable(inst, "fmi2SetString", i) != fmi2OK) {
            status = fmi2Error;
            continue;
        }
        if (value[k] == NULL) {
            status = say(inst, fmi2Error, "fmi2SetString: NULL value for '%s'",
                         inst->store.vars[i].name);
            continue;
        }
        char *copy = malloc(strlen(value[k]) + 1);
        if (copy == NULL) {
            status = say(inst, fmi2Error, "fmi2SetString: out of memory");
            continue;
        }
        strcpy(copy, value[k]);
        free(inst->store.str[i]);
        inst->store.str[i] = copy;
        inst->store.set[i] = 1;
    }
    return status;
}

/* ---- stepping --------------------------------------------------------------------- */
static int pending_bad_inputs(Instance *inst, char *names, size_t size)
{
    int count = 0;
    names[0] = '\0';
    for (size_t i = 0; i < inst->store.n; i++) {
        if (!inst->bad[i]) continue;
        size_t used = strlen(names);
        snprintf(names + used, size - used, "%s'%s'", count ? ", " : "",
                 inst->store.vars[i].name);
        count++;
    }
    return count;
}

static fmi2Status do_samples(Instance *inst, double t, double h)
{
    auvftc_err err;
    const double Ts = inst->unit->sample_period(inst->core);
    if (fabs(t - inst->clock.time) > SAMPLE_TOLERANCE * Ts)
        say(inst, fmi2Warning, "doStep from t = %.17g s, but the previous step ended at "
            "%.17g s (FMI 2.0: currentCommunicationPoint = previous one + step size); the "
            "sample clock neither repeats nor skips samples: it takes the sample instants "
            "not taken yet before t + h = %.17g s", t, inst->clock.time, t + h);
    const double end = (t + h - inst->clock.start_time) / Ts - SAMPLE_TOLERANCE;
    if (!isfinite(end))
        return say(inst, fmi2Error, "doStep refused at t = %.17g s: the end of the step "
                   "t + h = %.17g s is not a finite number of sample periods Ts = %g s "
                   "after startTime", t, t + h, Ts);
    const double max_substeps = inst->i_max_substeps >= 0 ?
        inst->store.num[inst->i_max_substeps] : MAX_SUBSTEPS_DEFAULT;
    if (end - (double)inst->clock.samples > max_substeps)
        return say(inst, fmi2Error, "doStep refused: a step from t = %.17g s over %.17g s "
                   "would take %.0f samples of Ts = %g s, more than 'max_substeps' = %.0f: "
                   "nothing taken (use shorter communication steps, or raise "
                   "'max_substeps')", t, h, ceil(end) - (double)inst->clock.samples, Ts,
                   max_substeps);
    const int64_t last = (int64_t)ceil(end);
    for (int64_t k = inst->clock.samples; k < last; k++) {
        err.text[0] = '\0';
        const int rc = inst->unit->sample(inst->core, &inst->store,
                                          inst->clock.start_time + (double)k * Ts, &err);
        if (rc < 0) {
            if (k > inst->clock.samples) inst->clock.phase = PH_ERROR;  /* partly taken */
            return say(inst, fmi2Error, "doStep failed at t = %.17g s (sample %lld): %s", t,
                       (long long)k, err.text);
        }
        if (rc == AUVFTC_WARNING) say(inst, fmi2Warning, "%s", err.text);
        inst->clock.samples = k + 1;
        if (inst->i_sample_count >= 0)
            inst->store.num[inst->i_sample_count] = (double)inst->clock.samples;
    }
    return fmi2OK;
}

EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                             fmi2Real communicationStepSize,
                             fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2DoStep", M_STEP);
    const double t = currentCommunicationPoint, h = communicationStepSize;
    char names[2048];
    if (pending_bad_inputs(inst, names, sizeof names))
        return say(inst, fmi2Error, "doStep refused at t = %.17g s: non-finite input "
                   "values were rejected for %s (last good values kept); set finite "
                   "values first", t, names);
    if (!(h > 0 && isfinite(h)))
        return say(inst, fmi2Error, "doStep refused at t = %.17g s: communication step "
                   "size %g must be positive and finite", t, h);
    if (!isfinite(t))
        return say(inst, fmi2Error, "doStep refused: communication point %g is not "
                   "finite", t);
    fmi2Status status;
    if (inst->unit->sample != NULL) {
        status = do_samples(inst, t, h);
    } else {
        auvftc_err err;
        err.text[0] = '\0';
        const int rc = inst->unit->step(inst->core, &inst->store, t, h, &err);
        status = rc < 0 ? say(inst, fmi2Error, "doStep refused at t = %.17g s: %s", t,
                              err.text) : fmi2OK;
        if (rc == AUVFTC_WARNING) say(inst, fmi2Warning, "%s", err.text);
    }
    if (status == fmi2OK) inst->clock.time = t + h;
    return status;
}

EXPORT fmi2Status fmi2CancelStep(fmi2Component c)
{
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2CancelStep", M_STEP);
    return say(inst, fmi2Error, "fmi2CancelStep: doStep is synchronous, nothing to cancel");
}

EXPORT fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2GetStatus", M_STEP | M_TERM | M_ERR);
    (void)value;
    return say(inst, fmi2Discard, "fmi2GetStatus(%d): doStep is synchronous, there is no "
               "pending status", (int)s);
}

EXPORT fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2GetRealStatus", M_STEP | M_TERM | M_ERR);
    if (s != fmi2LastSuccessfulTime || value == NULL)
        return say(inst, fmi2Discard, "fmi2GetRealStatus: only fmi2LastSuccessfulTime "
                   "is available");
    *value = inst->clock.time;
    return fmi2OK;
}

EXPORT fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s,
                                       fmi2Integer *value)
{
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2GetIntegerStatus", M_STEP | M_TERM | M_ERR);
    (void)value;
    return say(inst, fmi2Discard, "fmi2GetIntegerStatus(%d): no such status", (int)s);
}

EXPORT fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s,
                                       fmi2Boolean *value)
{
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2GetBooleanStatus", M_STEP | M_TERM | M_ERR);
    if (s != fmi2Terminated || value == NULL)
        return say(inst, fmi2Discard, "fmi2GetBooleanStatus: only fmi2Terminated is "
                   "available");
    /* never asks the master to stop: a step that cannot be taken is an fmi2Error */
    *value = 0;
    return fmi2OK;
}

EXPORT fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s,
                                      fmi2String *value)
{
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2GetStringStatus", M_STEP | M_TERM | M_ERR);
    (void)value;
    return say(inst, fmi2Discard, "fmi2GetStringStatus(%d): no such status", (int)s);
}

EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                              size_t nvr, const fmi2Integer order[],
                                              const fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2SetRealInputDerivatives", M_ANY);
    return say(inst, fmi2Error, "fmi2SetRealInputDerivatives: not supported "
               "(canInterpolateInputs = false)");
}

EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                               size_t nvr, const fmi2Integer order[],
                                               fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2GetRealOutputDerivatives", M_ANY);
    return say(inst, fmi2Error, "fmi2GetRealOutputDerivatives: not supported "
               "(maxOutputDerivativeOrder = 0)");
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
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2GetDirectionalDerivative", M_ANY);
    return say(inst, fmi2Error, "fmi2GetDirectionalDerivative: not supported "
               "(providesDirectionalDerivative = false)");
}

/* ---- FMU state ------------------------------------------------------------------- */
static void header_of(const Instance *inst, StateHeader *h)
{
    memset(h, 0, sizeof *h);
    memcpy(h->magic, STATE_MAGIC, 8);
    snprintf(h->model, sizeof h->model, "%s", inst->unit->model_identifier);
    snprintf(h->guid, sizeof h->guid, "%s", auvftc_guid);
    h->n_vars = inst->store.n;
    h->core_size = inst->unit->core_size;
}

static void state_free(State *st)
{
    if (st == NULL) return;
    free(st->num);
    free(st->bad);
    free(st->core);
    free(st);
}

static State *state_new(const Instance *inst)
{
    State *st = calloc(1, sizeof *st);
    if (st == NULL) return NULL;
    st->num = malloc((inst->store.n + 1) * sizeof(double));
    st->bad = malloc(inst->store.n + 1);
    st->core = malloc(inst->unit->core_size ? inst->unit->core_size : 1);
    if (st->num == NULL || st->bad == NULL || st->core == NULL) {
        state_free(st);
        return NULL;
    }
    header_of(inst, &st->header);
    return st;
}

static void state_capture(const Instance *inst, State *st)
{
    st->clock = inst->clock;
    memcpy(st->num, inst->store.num, inst->store.n * sizeof(double));
    memcpy(st->bad, inst->bad, inst->store.n);
    memcpy(st->core, inst->core, inst->unit->core_size);
}

/* a reason why `h` is not a state of this instance's unit, or NULL */
static const char *foreign_state(const Instance *inst, const StateHeader *h)
{
    StateHeader mine;
    header_of(inst, &mine);
    if (memcmp(h->magic, STATE_MAGIC, 8) != 0)
        return "it is not a state of a standalone auvftc FMU";
    if (strncmp(h->model, mine.model, sizeof h->model) != 0)
        return "it is a state of another unit";
    if (strncmp(h->guid, mine.guid, sizeof h->guid) != 0)
        return "it is a state of another build of this unit (different GUID)";
    if (h->n_vars != mine.n_vars || h->core_size != mine.core_size)
        return "its layout differs from this binary's";
    return NULL;
}

EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2GetFMUstate", M_ANY);
    if (FMUstate == NULL) return say(inst, fmi2Error, "fmi2GetFMUstate: NULL argument");
    State *st = (State *)*FMUstate;
    if (st != NULL && foreign_state(inst, &st->header) != NULL) st = NULL;
    if (st == NULL) st = state_new(inst);
    if (st == NULL) return say(inst, fmi2Error, "fmi2GetFMUstate: out of memory");
    state_capture(inst, st);
    *FMUstate = st;
    return fmi2OK;
}

EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2SetFMUstate", M_ANY);
    const State *st = (const State *)FMUstate;
    if (st == NULL) return say(inst, fmi2Error, "fmi2SetFMUstate: NULL state");
    const char *why = foreign_state(inst, &st->header);
    if (why != NULL)
        return say(inst, fmi2Error, "fmi2SetFMUstate refused: %s (this is %s, GUID %s); "
                   "the instance is unchanged", why, inst->unit->model_identifier,
                   auvftc_guid);
    inst->clock = st->clock;
    inst->store.start_time = st->clock.start_time;
    memcpy(inst->store.num, st->num, inst->store.n * sizeof(double));
    memcpy(inst->bad, st->bad, inst->store.n);
    memcpy(inst->core, st->core, inst->unit->core_size);
    return fmi2OK;
}

EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2FreeFMUstate", M_ANY);
    if (FMUstate == NULL) return fmi2OK;
    state_free((State *)*FMUstate);
    *FMUstate = NULL;
    return fmi2OK;
}

static size_t serialized_size(const Instance *inst)
{
    return sizeof(StateHeader) + sizeof(Clock) + inst->store.n * (sizeof(double) + 1) +
           inst->unit->core_size;
}

EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate,
                                             size_t *size)
{
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2SerializedFMUstateSize", M_ANY);
    if (FMUstate == NULL || size == NULL)
        return say(inst, fmi2Error, "fmi2SerializedFMUstateSize: NULL argument");
    const char *why = foreign_state(inst, &((const State *)FMUstate)->header);
    if (why != NULL)
        return say(inst, fmi2Error, "fmi2SerializedFMUstateSize: %s", why);
    *size = serialized_size(inst);
    return fmi2OK;
}

EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate,
                                        fmi2Byte serializedState[], size_t size)
{
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2SerializeFMUstate", M_ANY);
    const State *st = (const State *)FMUstate;
    if (st == NULL || serializedState == NULL)
        return say(inst, fmi2Error, "fmi2SerializeFMUstate: NULL argument");
    const char *why = foreign_state(inst, &st->header);
    if (why != NULL) return say(inst, fmi2Error, "fmi2SerializeFMUstate: %s", why);
    if (size < serialized_size(inst))
        return say(inst, fmi2Error, "fmi2SerializeFMUstate: buffer of %zu bytes, %zu "
                   "needed", size, serialized_size(inst));
    char *p = serializedState;
    memcpy(p, &st->header, sizeof st->header); p += sizeof st->header;
    memcpy(p, &st->clock, sizeof st->clock); p += sizeof st->clock;
    memcpy(p, st->num, inst->store.n * sizeof(double)); p += inst->store.n * sizeof(double);
    memcpy(p, st->bad, inst->store.n); p += inst->store.n;
    memcpy(p, st->core, inst->unit->core_size);
    return fmi2OK;
}

EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[],
                                          size_t size, fmi2FMUstate *FMUstate)
{
    Instance *inst = (Instance *)c;
    CALLS_ALLOWED(inst, "fmi2DeSerializeFMUstate", M_ANY);
    if (serializedState == NULL || FMUstate == NULL)
        return say(inst, fmi2Error, "fmi2DeSerializeFMUstate: NULL argument");
    static const char PYTHON_MAGIC[] = "AUVFTC-FMUSTATE-";   /* auvftc.fmi.state */
    if (size >= sizeof PYTHON_MAGIC - 1 &&
        memcmp(serializedState, PYTHON_MAGIC, sizeof PYTHON_MAGIC - 1) == 0)
        return say(inst, fmi2Error, "fmi2DeSerializeFMUstate refused: these bytes are a "
                   "state serialised by the Python FMU of the unit; the standalone %s FMU "
                   "cannot load it", inst->unit->model_identifier);
    StateHeader h;
    if (size < sizeof h)
        return say(inst, fmi2Error, "fmi2DeSerializeFMUstate refused: %zu bytes is too "
                   "short for a state of the standalone %s FMU", size,
                   inst->unit->model_identifier);
    memcpy(&h, serializedState, sizeof h);
    const char *why = foreign_state(inst, &h);
    if (why == NULL && size != serialized_size(inst))
        why = "its size differs from this binary's";
    if (why != NULL)
        return say(inst, fmi2Error, "fmi2DeSerializeFMUstate refused: %s (this is the "
                   "standalone %s FMU, GUID %s)", why, inst->unit->model_identifier,
                   auvftc_guid);
    State *st = state_new(inst);
    if (st == NULL) return say(inst, fmi2Error, "fmi2DeSerializeFMUstate: out of memory");
    const char *p = serializedState + sizeof h;
    memcpy(&st->clock, p, sizeof st->clock); p += sizeof st->clock;
    memcpy(st->num, p, inst->store.n * sizeof(double)); p += inst->store.n * sizeof(double);
    memcpy(st->bad, p, inst->store.n); p += inst->store.n;
    memcpy(st->core, p, inst->unit->core_size);
    if (st->clock.phase < PH_INSTANTIATED || st->clock.phase > PH_ERROR) {
        state_free(st);
        return say(inst, fmi2Error, "fmi2DeSerializeFMUstate refused: corrupt state");
    }
    *FMUstate = st;
    return fmi2OK;
}
