/* The core of the standalone ActuatorFaults FMU (actuator_faults_core.h): docs/spec.md §2,
 * auvftc.model.faults (ActuatorFault.blend / faulty_value / effectiveness, apply_faults)
 * and the checks of fmus/ActuatorFaults.py's configure, expression by expression, so
 * that the applied input and the true effectiveness equal the Python FMU's to the last
 * bit (compiled in ISO C: no floating-point contraction).
 */
#include "actuator_faults_core.h"
#include "auvftc_pyfmt.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF   /* clang (zig cc) contracts by default; GCC in ISO C does not */
#endif

/* faults.ONSET_TOLERANCE: a step that starts within it of the onset counts as at it */
#define ONSET_TOLERANCE 1e-9

static const char *const FAULT_TYPES[] = {"none", "loe", "float", "lock", "hardover"};
static const char *const HARDOVER_SIDES[] = {"max", "min"};
/* dynamics.INPUT_NAMES: the suffixes of tau_min.*, tau_max.*, tau_cmd.* */
static const char *const INPUT_NAMES[] = {"X", "Y", "N"};

/* messages in Python's spelling: auvftc_pyfmt.h */

/* ---- the fault model (auvftc.model.faults) ---------------------------------------- */

/* ActuatorFault.blend: the development s(t) in [0, 1] of actuator i's fault at t */
static double blend(const auvftc_actuator_faults_config *c, int i, double t)
{
    if (c->type[i] == AUVFTC_FAULT_NONE || t < c->onset[i] - ONSET_TOLERANCE) return 0.0;
    if (c->ramp[i] == 0.0) return 1.0;
    return auvftc_py_min(1.0, auvftc_py_max(0.0, t - c->onset[i]) / c->ramp[i]);
}

/* ActuatorFault.faulty_value: the fully developed faulty input for tau_i */
static double faulty_value(const auvftc_actuator_faults_config *c, int i, double tau_i)
{
    switch (c->type[i]) {
    case AUVFTC_FAULT_LOE: return c->gamma[i] * tau_i;
    case AUVFTC_FAULT_FLOAT: return 0.0;
    case AUVFTC_FAULT_LOCK: return c->lock_value[i];
    case AUVFTC_FAULT_HARDOVER:
        return c->hardover[i] == AUVFTC_HARDOVER_MAX ? c->tau_max[i] : c->tau_min[i];
    default: return tau_i;
    }
}

/* faults.apply_faults: the applied input (eq. 2.22-2.23) */
static void apply_faults(const auvftc_actuator_faults_config *c, const double *tau_cmd,
                         double t, double *out)
{
    int i;
    for (i = 0; i < 3; i++) {
        const double s = blend(c, i, t), tau_i = tau_cmd[i];
        out[i] = s == 0.0 ? tau_i : (1.0 - s) * tau_i + s * faulty_value(c, i, tau_i);
    }
}

/* faults.effectiveness (ActuatorFault.effectiveness): 1 healthy, the ramped gamma for
 * loe, the ramped 0 for float, lock and hard-over */
static void effectiveness(const auvftc_actuator_faults_config *c, double t, double *out)
{
    int i;
    for (i = 0; i < 3; i++) {
        const double s = blend(c, i, t);
        const double target = c->type[i] == AUVFTC_FAULT_NONE ? 1.0
                              : c->type[i] == AUVFTC_FAULT_LOE ? c->gamma[i] : 0.0;
        out[i] = (1.0 - s) + s * target;
    }
}

/* ---- the FMU's interface ---------------------------------------------------------- */

int auvftc_fault_type_from_string(const char *value, int index, int *out, auvftc_err *err)
{
    char name[32];
    snprintf(name, sizeof name, "fault[%d].type", index);
    return auvftc_check_choice(value, name, FAULT_TYPES, 5, out, err);
}

int auvftc_hardover_side_from_string(const char *value, int index, int *out,
                                     auvftc_err *err)
{
    char name[32];
    snprintf(name, sizeof name, "fault[%d].hardover", index);
    return auvftc_check_choice(value, name, HARDOVER_SIDES, 2, out, err);
}

/* an enum given as an int: one of the n choices, else the choice message for its
 * number (a host that bypassed the string mapping) */
static int check_enum(int v, const char *name, const char *const *choices, int n,
                      auvftc_err *err)
{
    char got[24];
    int ignored;
    if (v >= 0 && v < n) return 0;
    snprintf(got, sizeof got, "%d", v);
    return auvftc_check_choice(got, name, choices, n, &ignored, err);
}

/* ActuatorFaults.configure: per actuator its choices and ActuatorFault.__post_init__
 * (onset, ramp, lock_value, gamma: in that order), then the limits, then the lock values
 * within them; the keys named as the FMU variables (fault[i].onset, ...) */
static int check_config(const auvftc_actuator_faults_config *c, auvftc_err *err)
{
    char name[40], a[40], b[40], d[40];
    int i;
    for (i = 0; i < 3; i++) {
        snprintf(name, sizeof name, "fault[%d].type", i + 1);
        if (check_enum(c->type[i], name, FAULT_TYPES, 5, err)) return -1;
        snprintf(name, sizeof name, "fault[%d].hardover", i + 1);
        if (check_enum(c->hardover[i], name, HARDOVER_SIDES, 2, err)) return -1;
        snprintf(name, sizeof name, "fault[%d].onset", i + 1);
        if (auvftc_as_float(c->onset[i], name, 0.0, INFINITY, 0, 0, 0, err)) return -1;
        snprintf(name, sizeof name, "fault[%d].ramp", i + 1);
        if (auvftc_as_float(c->ramp[i], name, 0.0, INFINITY, 0, 0, 0, err)) return -1;
        snprintf(name, sizeof name, "fault[%d].lock_value", i + 1);
        if (auvftc_as_float(c->lock_value[i], name, -INFINITY, INFINITY, 0, 0, 0, err)) return -1;
        snprintf(name, sizeof name, "fault[%d].gamma", i + 1);
        if (auvftc_as_float(c->gamma[i], name, 0.0, 1.0, c->type[i] == AUVFTC_FAULT_LOE, 0, 0,
                     err))
            return -1;
    }
    for (i = 0; i < 3; i++) {
        const double lo = c->tau_min[i], hi = c->tau_max[i];
        if (!(isfinite(lo) && isfinite(hi) && lo < hi))
            return auvftc_fail(err, "'tau_min.%s' < 'tau_max.%s' (finite) required, got "
                               "%s and %s", INPUT_NAMES[i], INPUT_NAMES[i],
                               auvftc_repr_real(lo, a), auvftc_repr_real(hi, b));
    }
    for (i = 0; i < 3; i++)   /* faults.check_fault_limits, one actuator at a time */
        if (c->type[i] == AUVFTC_FAULT_LOCK
            && !(c->tau_min[i] <= c->lock_value[i] && c->lock_value[i] <= c->tau_max[i]))
            return auvftc_fail(err, "'fault[%d].lock_value' = %s is outside ['tau_min.%s', "
                               "'tau_max.%s'] = [%s, %s]", i + 1,
                               auvftc_repr_real(c->lock_value[i], a), INPUT_NAMES[i],
                               INPUT_NAMES[i], auvftc_repr_real(c->tau_min[i], b),
                               auvftc_repr_real(c->tau_max[i], d));
    return 0;
}

/* the slave's input check (auvftc.fmi.slave: a non-finite input is rejected) */
static int check_inputs(const double *tau_cmd, auvftc_err *err)
{
    char a[40];
    int i;
    for (i = 0; i < 3; i++)
        if (!isfinite(tau_cmd[i]))
            return auvftc_fail(err, "input 'tau_cmd.%s' = %s is not finite", INPUT_NAMES[i],
                               auvftc_repr_real(tau_cmd[i], a));
    return 0;
}

int auvftc_actuator_faults_init(auvftc_actuator_faults *af,
                                const auvftc_actuator_faults_config *cfg,
                                const double *tau_cmd0, auvftc_err *err)
{
    static const double zeros[3] = {0.0, 0.0, 0.0};
    auvftc_actuator_faults next;
    if (check_config(cfg, err)) return -1;
    if (tau_cmd0 == NULL) tau_cmd0 = zeros;
    if (check_inputs(tau_cmd0, err)) return -1;
    next.cfg = *cfg;
    /* configure: tau from the inputs at t = 0; gamma_true keeps its start value 1 */
    apply_faults(&next.cfg, tau_cmd0, 0.0, next.tau);
    next.gamma_true[0] = next.gamma_true[1] = next.gamma_true[2] = 1.0;
    *af = next;
    return 0;
}

int auvftc_actuator_faults_step(auvftc_actuator_faults *af, const double tau_cmd[3],
                                double t, auvftc_err *err)
{
    if (check_inputs(tau_cmd, err)) return -1;
    /* ActuatorFaults.step: evaluated at the step's start t, whatever h (docs/spec.md §10) */
    apply_faults(&af->cfg, tau_cmd, t, af->tau);
    effectiveness(&af->cfg, t, af->gamma_true);
    return 0;
}
