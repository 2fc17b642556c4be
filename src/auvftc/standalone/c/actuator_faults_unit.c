/* The standalone ActuatorFaults FMU: its variables (fmus/ActuatorFaults.py, the same
 * model description) mapped onto the fault core (actuator_faults_core.h). */
#include <stdio.h>

#include "actuator_faults_core.h"
#include "auvftc_fmi2.h"
#include "auvftc_pyfmt.h"

static const char *const INPUT[] = {"X", "Y", "N"};

typedef struct {
    auvftc_actuator_faults faults;
    int i_cmd[3], i_tau[3], i_gamma[3];
} FaultsUnit;

static void publish(FaultsUnit *u, auvftc_store *s)
{
    for (int k = 0; k < 3; k++) {
        s->num[u->i_tau[k]] = u->faults.tau[k];
        s->num[u->i_gamma[k]] = u->faults.gamma_true[k];
    }
}

static int configure(void *core, auvftc_store *s, const char *resources, auvftc_err *err)
{
    (void)resources;
    FaultsUnit *u = (FaultsUnit *)core;
    auvftc_actuator_faults_config cfg;
    char name[64];
    int i, kernel;
    /* kernel only chooses between the Python FMU's two paths of this same core (its
     * fast path is this core through ctypes); checked first, as the Python FMU does */
    static const char *const KERNELS[] = {"reference", "fast"};
    if ((i = auvftc_index(s, "kernel", AUVFTC_STRING, err)) < 0 ||
        auvftc_check_choice(auvftc_str(s, i), "kernel", KERNELS, 2, &kernel, err) != 0)
        return -1;
    for (int k = 0; k < 3; k++) {
        snprintf(name, sizeof name, "fault[%d].type", k + 1);
        if ((i = auvftc_index(s, name, AUVFTC_STRING, err)) < 0 ||
            auvftc_fault_type_from_string(auvftc_str(s, i), k + 1, &cfg.type[k], err) != 0)
            return -1;
        snprintf(name, sizeof name, "fault[%d].hardover", k + 1);
        if ((i = auvftc_index(s, name, AUVFTC_STRING, err)) < 0 ||
            auvftc_hardover_side_from_string(auvftc_str(s, i), k + 1, &cfg.hardover[k],
                                             err) != 0)
            return -1;
        static const char *const FIELDS[] = {"gamma", "lock_value", "onset", "ramp"};
        double *targets[] = {&cfg.gamma[k], &cfg.lock_value[k], &cfg.onset[k], &cfg.ramp[k]};
        for (int f = 0; f < 4; f++) {
            snprintf(name, sizeof name, "fault[%d].%s", k + 1, FIELDS[f]);
            if ((i = auvftc_index(s, name, AUVFTC_REAL, err)) < 0) return -1;
            *targets[f] = s->num[i];
        }
    }
    int lo[3], hi[3];
    if (auvftc_indices(s, "tau_min.", INPUT, 3, AUVFTC_REAL, lo, err) != 0 ||
        auvftc_indices(s, "tau_max.", INPUT, 3, AUVFTC_REAL, hi, err) != 0 ||
        auvftc_indices(s, "tau_cmd.", INPUT, 3, AUVFTC_REAL, u->i_cmd, err) != 0 ||
        auvftc_indices(s, "tau.", INPUT, 3, AUVFTC_REAL, u->i_tau, err) != 0)
        return -1;
    static const char *const GAMMA[] = {"[1]", "[2]", "[3]"};
    if (auvftc_indices(s, "gamma_true", GAMMA, 3, AUVFTC_REAL, u->i_gamma, err) != 0)
        return -1;
    double cmd[3];
    for (int k = 0; k < 3; k++) {
        cfg.tau_min[k] = s->num[lo[k]];
        cfg.tau_max[k] = s->num[hi[k]];
        cmd[k] = s->num[u->i_cmd[k]];
    }
    if (auvftc_actuator_faults_init(&u->faults, &cfg, cmd, err) != 0) return -1;
    publish(u, s);
    return 0;
}

static int step(void *core, auvftc_store *s, double t, double h, auvftc_err *err)
{
    (void)h;
    FaultsUnit *u = (FaultsUnit *)core;
    double cmd[3];
    for (int k = 0; k < 3; k++) cmd[k] = s->num[u->i_cmd[k]];
    if (auvftc_actuator_faults_step(&u->faults, cmd, t, err) != 0) return -1;
    publish(u, s);
    return 0;
}

const auvftc_unit auvftc_unit_ActuatorFaults = {
    "ActuatorFaults", sizeof(FaultsUnit), configure, NULL, step, NULL};
