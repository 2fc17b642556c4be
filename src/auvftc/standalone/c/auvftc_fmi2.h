/* The standalone FMI 2.0 co-simulation layer (docs/interop.md, "Standalone FMUs").
 *
 * One generic implementation of the fmi2* functions for every standalone unit: the
 * FMI state machine, the variable store, logging, the sample clock of the discrete
 * units (docs/spec.md §10), FMU states and their serialisation. A unit plugs in as an
 * `auvftc_unit` (its adapter file, e.g. plant_unit.c) that maps the FMU's variables
 * onto its C core (auvftc_core.h). The variables themselves (names, value references,
 * types, start values) come from a table generated at build time from the Python FMU's
 * modelDescription.xml (<Unit>_vars.c), so both FMUs have the same interface by
 * construction.
 */
#ifndef AUVFTC_FMI2_H
#define AUVFTC_FMI2_H

#include <stddef.h>

#include "auvftc_core.h"

typedef enum { AUVFTC_REAL, AUVFTC_INTEGER, AUVFTC_BOOLEAN, AUVFTC_STRING } auvftc_type;
typedef enum { AUVFTC_PARAMETER, AUVFTC_INPUT, AUVFTC_OUTPUT } auvftc_causality;

/* one ScalarVariable of the model description (generated table) */
typedef struct {
    const char *name;
    unsigned int vr;             /* valueReference; the table is sorted by vr */
    auvftc_type type;
    auvftc_causality causality;
    double start_real;           /* start of a Real / Integer / Boolean (0 for outputs) */
    const char *start_string;    /* start of a String */
} auvftc_var;

/* The variable store of an instance: one slot per variable (index = position in the
 * table). Reals, Integers and Booleans live in `num` (a plain array: copied with the
 * FMU state); Strings, which only parameters are, in `str`. */
typedef struct {
    const auvftc_var *vars;
    size_t n;
    double *num;
    char **str;
    unsigned char *set;          /* 1: the host set this variable (fmi2Set*) */
    double start_time;           /* startTime of fmi2SetupExperiment [s]: a unit whose
                                    library counts time from its first sample adds it */
} auvftc_store;

/* the index of the variable called `name` (-1 if there is none) */
int auvftc_find(const auvftc_store *s, const char *name);
/* the index of `name`, which must exist with `type`; otherwise -1 and a message (an
 * adapter that names a variable its FMU does not have is a build defect, reported at
 * fmi2ExitInitializationMode, never a crash) */
int auvftc_index(const auvftc_store *s, const char *name, auvftc_type type, auvftc_err *err);
/* the indices of `count` variables "<prefix><suffix_i>" (e.g. "tau." + X, Y, N) */
int auvftc_indices(const auvftc_store *s, const char *prefix, const char *const *suffixes,
                   int count, auvftc_type type, int *out, auvftc_err *err);
/* the String value of variable i ("" if unset) */
const char *auvftc_str(const auvftc_store *s, int i);

/* What a unit supplies. The core lives in `core_size` bytes owned by the layer (zeroed,
 * copied with the FMU state, so plain data only). */
typedef struct {
    const char *model_identifier;
    size_t core_size;
    /* build the core from the parameters (fmi2ExitInitializationMode) and publish the
     * initial outputs; `resources` is the FMU's resources folder as a path (may be "") */
    int (*configure)(void *core, auvftc_store *s, const char *resources, auvftc_err *err);
    /* sample period Ts [s] of a discrete unit; NULL for a continuous-time unit */
    double (*sample_period)(const void *core);
    /* a continuous-time unit: one communication step [t, t + h) (h > 0, finite) */
    int (*step)(void *core, auvftc_store *s, double t, double h, auvftc_err *err);
    /* a discrete unit: one sample at t_k from the current inputs; publishes outputs */
    int (*sample)(void *core, auvftc_store *s, double t_k, auvftc_err *err);
    /* step and sample return 0 (done), AUVFTC_WARNING (done; err holds a warning the
     * layer logs, as the Python unit logs it) or a negative value (refused: err says
     * why, the core is unchanged) */
} auvftc_unit;

#define AUVFTC_WARNING 1

/* wall-clock seconds (C11 timespec_get where the C library has it, else clock()): what
 * the step_time and solve_time outputs measure */
double auvftc_wall_time(void);

/* the generated part of each FMU (<Unit>_vars.c) */
extern const auvftc_var auvftc_vars[];
extern const size_t auvftc_n_vars;
extern const char auvftc_guid[];
extern const auvftc_unit *const auvftc_this_unit;

#endif
