/* The standalone SensorFaults FMU: its variables (fmus/SensorFaults.py, the same model
 * description) mapped onto the sensor fault core (sensor_faults_core.h). */
#include <stdint.h>
#include <stdio.h>

#include "auvftc_fmi2.h"
#include "auvftc_pyfmt.h"
#include "sensor_faults_core.h"

static const char *const STATE[] = {"x", "y", "psi", "u", "v", "r"};

typedef struct {
    auvftc_sensor_faults faults;
    int i_true[6], i_y[6], i_signal[6], i_active[6];
} SensorUnit;

static void publish(SensorUnit *u, auvftc_store *s)
{
    for (int k = 0; k < 6; k++) {
        s->num[u->i_y[k]] = u->faults.y[k];
        s->num[u->i_signal[k]] = u->faults.signal[k];
        s->num[u->i_active[k]] = u->faults.active[k] ? 1.0 : 0.0;
    }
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
    if (auvftc_sensor_faults_init(&u->faults, &cfg, y_true, err) != 0) return -1;
    publish(u, s);
    return 0;
}

static int step(void *core, auvftc_store *s, double t, double h, auvftc_err *err)
{
    (void)h;
    SensorUnit *u = (SensorUnit *)core;
    double y_true[6];
    for (int k = 0; k < 6; k++) y_true[k] = s->num[u->i_true[k]];
    if (auvftc_sensor_faults_step(&u->faults, y_true, t, err) != 0) return -1;
    publish(u, s);
    return 0;
}

const auvftc_unit auvftc_unit_SensorFaults = {
    "SensorFaults", sizeof(SensorUnit), configure, NULL, step, NULL};
