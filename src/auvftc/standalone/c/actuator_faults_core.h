/* The core of the standalone ActuatorFaults FMU: the actuator faults of docs/spec.md §2
 * (thesis eq. 2.22-2.23), what auvftc.model.faults computes and fmus/ActuatorFaults.py
 * exposes (its parameters, its doStep), in C, to the last bit.
 *
 * The contract of auvftc_core.h: the whole state is the plain struct below, a function
 * that fails leaves it as it was and writes a message naming the FMU variable.
 */
#ifndef AUVFTC_ACTUATOR_FAULTS_CORE_H
#define AUVFTC_ACTUATOR_FAULTS_CORE_H

#include "auvftc_core.h"

/* faults.FAULT_TYPES, in that order */
typedef enum {
    AUVFTC_FAULT_NONE = 0,
    AUVFTC_FAULT_LOE = 1,
    AUVFTC_FAULT_FLOAT = 2,
    AUVFTC_FAULT_LOCK = 3,
    AUVFTC_FAULT_HARDOVER = 4
} auvftc_fault_type;

/* faults.HARDOVER_SIDES, in that order */
typedef enum { AUVFTC_HARDOVER_MAX = 0, AUVFTC_HARDOVER_MIN = 1 } auvftc_hardover_side;

/* The parameters of fmus/ActuatorFaults.py, actuator i = 0, 1, 2 (surge X, sway Y, yaw N)
 * being the FMU's fault[i + 1].* and tau_min/tau_max.X, .Y, .N. */
typedef struct {
    int type[3];              /* auvftc_fault_type: fault[i].type */
    int hardover[3];          /* auvftc_hardover_side: fault[i].hardover */
    double gamma[3];          /* loss-of-effectiveness factor (0 < gamma <= 1 for loe) */
    double lock_value[3];     /* lock-in-place value [N, N, N.m], within the limits */
    double onset[3];          /* onset time [s] (>= 0) */
    double ramp[3];           /* development time [s] (>= 0; 0: abrupt) */
    double tau_min[3], tau_max[3];   /* actuator limits (hard-over values) [N, N, N.m] */
} auvftc_actuator_faults_config;

/* The whole state of one instance. */
typedef struct {
    auvftc_actuator_faults_config cfg;
    double tau[3];            /* output tau.X/.Y/.N: applied input over the step */
    double gamma_true[3];     /* output gamma_true[i]: true effectiveness */
} auvftc_actuator_faults;

/* The parameter fault[index].type (index 1..3) from its string: 0, or -1 with the message
 * of the FMU's check_choice ("parameter 'fault[1].type' must be one of none, loe, ...") */
int auvftc_fault_type_from_string(const char *value, int index, int *out, auvftc_err *err);
/* The parameter fault[index].hardover (index 1..3): "max" or "min" */
int auvftc_hardover_side_from_string(const char *value, int index, int *out,
                                     auvftc_err *err);

/* Validate cfg as ActuatorFaults.configure does (same checks, same order, same messages)
 * and start: tau = the faults applied at t = 0 to tau_cmd0 (3; NULL: zeros, the inputs'
 * start values), gamma_true = 1. On error af is unchanged. */
int auvftc_actuator_faults_init(auvftc_actuator_faults *af,
                                const auvftc_actuator_faults_config *cfg,
                                const double *tau_cmd0, auvftc_err *err);

/* One doStep from the communication point t [s]: the static map evaluated at the step's
 * start (ActuatorFaults.step, docs/spec.md §10) for the commanded tau_cmd (3, finite). */
int auvftc_actuator_faults_step(auvftc_actuator_faults *af, const double tau_cmd[3],
                                double t, auvftc_err *err);

#endif
