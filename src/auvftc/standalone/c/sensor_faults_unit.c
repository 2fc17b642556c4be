/* The standalone SensorFaults FMU: its variables (fmus/SensorFaults.py, the same model
 * description) mapped onto the sensor fault core (sensor_faults_core.h): the six state
 * channels (auvftc_sensor_faults) and, stepped after them, the aiding channels (the
 * acoustic fix fix_true.* -> fix.*, the gyro heading heading2_true -> heading2:
 * auvftc_aiding_faults), as the Python FMU steps SensorFaultMap.step then step_aiding. */
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "auvftc_fmi2.h"
#include "auvftc_pyfmt.h"
#include "sensor_faults_core.h"

static const char *const STATE[] = {"x", "y", "psi", "u", "v", "r"};
/* sensor_faults.AIDING_CHANNELS, and the fix's inputs/outputs fix_true.<f> -> fix.<f> */
static const char *const AIDING[] = {"fix_x", "fix_y", "heading2"};
static const char *const FIX[] = {"x", "y", "t", "valid"};

typedef struct {
    auvftc_sensor_faults faults;
    auvftc_aiding_faults aiding;
    int i_true[6], i_y[6], i_signal[6], i_active[6];
    /* the aiding channels: fix_true.{x,y,t,valid}, heading2_true in (the core's aid
     * order: x, y, t, valid, heading2); fix.{x,y,t,valid}, heading2, fault_signal.<a>,
     * active.<a> out */
    int i_aid_true[5], i_fix[4], i_h, i_aid_signal[3], i_aid_active[3];
} SensorUnit;

static void publish(SensorUnit *u, auvftc_store *s)
{
    const auvftc_aiding_faults *a = &u->aiding;
    for (int k = 0; k < 6; k++) {
        s->num[u->i_y[k]] = u->faults.y[k];
        s->num[u->i_signal[k]] = u->faults.signal[k];
        s->num[u->i_active[k]] = u->faults.active[k] ? 1.0 : 0.0;
    }
    for (int k = 0; k < 3; k++) s->num[u->i_fix[k]] = a->fix[k];
    s->num[u->i_fix[3]] = a->fix_valid ? 1.0 : 0.0;
    s->num[u->i_h] = a->heading2;
    for (int k = 0; k < 3; k++) {
        s->num[u->i_aid_signal[k]] = a->signal[k];
        s->num[u->i_aid_active[k]] = a->active[k] ? 1.0 : 0.0;
    }
}

/* the healthy aiding sample of the inputs, in the core's order (sensor_faults_core.h) */
static void aiding_inputs(const SensorUnit *u, const auvftc_store *s, double aid[5])
{
    for (int k = 0; k < 5; k++) aid[k] = s->num[u->i_aid_true[k]];
}

/* The aiding channels' parameters into cfg, in the Python FMU's order and with its
 * messages (SensorFaults.configure: per channel check_choice of the type, then
 * SensorFault's onset, duration, rate, magnitude; the fix_std, heading2_std of
 * SensorFaultMap are checked by auvftc_aiding_faults_init), and the variables'
 * indices. */
static int configure_aiding(SensorUnit *u, auvftc_store *s, uint32_t seed,
                            auvftc_aiding_faults_config *cfg, auvftc_err *err)
{
    char name[64];
    int i;
    for (int k = 0; k < 3; k++) {
        static const char *const FIELDS[] = {"onset", "magnitude", "rate", "duration"};
        double *targets[] = {&cfg->onset[k], &cfg->magnitude[k], &cfg->rate[k],
                             &cfg->duration[k]};
        snprintf(name, sizeof name, "fault.%s.type", AIDING[k]);
        if ((i = auvftc_index(s, name, AUVFTC_STRING, err)) < 0 ||
            auvftc_aiding_fault_type_from_string(auvftc_str(s, i), k, &cfg->type[k],
                                                 err) != 0)
            return -1;
        for (int f = 0; f < 4; f++) {
            snprintf(name, sizeof name, "fault.%s.%s", AIDING[k], FIELDS[f]);
            if ((i = auvftc_index(s, name, AUVFTC_REAL, err)) < 0) return -1;
            *targets[f] = s->num[i];
        }
        if (auvftc_aiding_faults_check_channel(cfg, k, err) != 0) return -1;
    }
    if ((i = auvftc_index(s, "fix_std", AUVFTC_REAL, err)) < 0) return -1;
    cfg->fix_std = s->num[i];
    if ((i = auvftc_index(s, "heading2_std", AUVFTC_REAL, err)) < 0) return -1;
    cfg->heading2_std = s->num[i];
    cfg->seed = seed;
    if (auvftc_indices(s, "fix_true.", FIX, 3, AUVFTC_REAL, u->i_aid_true, err) != 0 ||
        auvftc_indices(s, "fix.", FIX, 3, AUVFTC_REAL, u->i_fix, err) != 0 ||
        (u->i_aid_true[3] = auvftc_index(s, "fix_true.valid", AUVFTC_BOOLEAN, err)) < 0 ||
        (u->i_fix[3] = auvftc_index(s, "fix.valid", AUVFTC_BOOLEAN, err)) < 0 ||
        (u->i_aid_true[4] = auvftc_index(s, "heading2_true", AUVFTC_REAL, err)) < 0 ||
        (u->i_h = auvftc_index(s, "heading2", AUVFTC_REAL, err)) < 0 ||
        auvftc_indices(s, "fault_signal.", AIDING, 3, AUVFTC_REAL, u->i_aid_signal, err) ||
        auvftc_indices(s, "active.", AIDING, 3, AUVFTC_BOOLEAN, u->i_aid_active, err))
        return -1;
    return 0;
}

static int configure(void *core, auvftc_store *s, const char *resources, auvftc_err *err)
{
    (void)resources;
    SensorUnit *u = (SensorUnit *)core;
    auvftc_sensor_faults_config cfg;
    char name[64];
    int i, kernel;
    /* kernel only chooses between the Python FMU's two paths of this same core (its
     * fast path is this core through ctypes); checked first, as the Python FMU does */
    static const char *const KERNELS[] = {"reference", "fast"};
    if ((i = auvftc_index(s, "kernel", AUVFTC_STRING, err)) < 0 ||
        auvftc_check_choice(auvftc_str(s, i), "kernel", KERNELS, 2, &kernel, err) != 0)
        return -1;
    for (int k = 0; k < 6; k++) {
        snprintf(name, sizeof name, "fault.%s.type", STATE[k]);
        if ((i = auvftc_index(s, name, AUVFTC_STRING, err)) < 0 ||
            auvftc_sensor_fault_type_from_string(auvftc_str(s, i), k, &cfg.type[k], err) != 0)
            return -1;
        static const char *const FIELDS[] = {"onset", "magnitude", "rate", "duration"};
        double *targets[] = {&cfg.onset[k], &cfg.magnitude[k], &cfg.rate[k],
                             &cfg.duration[k]};
        for (int f = 0; f < 4; f++) {
            snprintf(name, sizeof name, "fault.%s.%s", STATE[k], FIELDS[f]);
            if ((i = auvftc_index(s, name, AUVFTC_REAL, err)) < 0) return -1;
            *targets[f] = s->num[i];
        }
        snprintf(name, sizeof name, "meas_std.%s", STATE[k]);
        if ((i = auvftc_index(s, name, AUVFTC_REAL, err)) < 0) return -1;
        cfg.meas_std[k] = s->num[i];
    }
    /* the seed is unsigned 32-bit; the fmi2Integer (signed 32-bit) carries its bits */
    if ((i = auvftc_index(s, "seed", AUVFTC_INTEGER, err)) < 0) return -1;
    cfg.seed = (uint32_t)(int32_t)s->num[i];
    if (auvftc_indices(s, "y_true.", STATE, 6, AUVFTC_REAL, u->i_true, err) != 0 ||
        auvftc_indices(s, "y.", STATE, 6, AUVFTC_REAL, u->i_y, err) != 0 ||
        auvftc_indices(s, "fault_signal.", STATE, 6, AUVFTC_REAL, u->i_signal, err) != 0 ||
        auvftc_indices(s, "active.", STATE, 6, AUVFTC_BOOLEAN, u->i_active, err) != 0)
        return -1;
    double y_true[6];
    for (int k = 0; k < 6; k++) y_true[k] = s->num[u->i_true[k]];
    /* the six channels first (the Python FMU checks them first), committed only once
     * the aiding channels' parameters are accepted too */
    auvftc_sensor_faults next;
    auvftc_aiding_faults next_aiding;
    auvftc_aiding_faults_config aiding_cfg;
    double aid[5];
    memset(&next, 0, sizeof next);
    memset(&next_aiding, 0, sizeof next_aiding);
    memset(&aiding_cfg, 0, sizeof aiding_cfg);
    if (auvftc_sensor_faults_init(&next, &cfg, y_true, err) != 0) return -1;
    if (configure_aiding(u, s, cfg.seed, &aiding_cfg, err) != 0) return -1;
    aiding_inputs(u, s, aid);
    if (auvftc_aiding_faults_init(&next_aiding, &aiding_cfg, aid, err) != 0) return -1;
    u->faults = next;
    u->aiding = next_aiding;
    publish(u, s);
    return 0;
}

static int step(void *core, auvftc_store *s, double t, double h, auvftc_err *err)
{
    (void)h;
    SensorUnit *u = (SensorUnit *)core;
    double y_true[6];
    for (int k = 0; k < 6; k++) y_true[k] = s->num[u->i_true[k]];
    double aid[5];
    aiding_inputs(u, s, aid);
    if (auvftc_sensor_faults_step(&u->faults, y_true, t, err) != 0) return -1;
    /* then the aiding channels (SensorFaults.step). Their refusal publishes nothing, as
     * the Python FMU writes its outputs once both are done; the six channels' step is
     * kept then, as the Python block keeps it (the same state after the refusal) */
    if (auvftc_aiding_faults_step(&u->aiding, aid, t, err) != 0) return -1;
    publish(u, s);
    return 0;
}

const auvftc_unit auvftc_unit_SensorFaults = {
    "SensorFaults", sizeof(SensorUnit), configure, NULL, step, NULL};
