/* The core of the standalone SensorFaults FMU: the sensor faults of docs/spec.md §12,
 * what auvftc.model.sensor_faults computes and fmus/SensorFaults.py exposes (its
 * parameters, its doStep), in C, to the last bit (random draws included: the streams of
 * auvftc_random.h, which the Python model draws from too).
 *
 * The contract of auvftc_core.h: the whole state is the plain struct below, a function
 * that fails leaves it as it was and writes a message naming the FMU variable.
 */
#ifndef AUVFTC_SENSOR_FAULTS_CORE_H
#define AUVFTC_SENSOR_FAULTS_CORE_H

#include <stdint.h>

#include "auvftc_core.h"
#include "auvftc_random.h"

/* sensor_faults.SENSOR_FAULT_TYPES, in that order */
typedef enum {
    AUVFTC_SENSOR_NONE = 0,
    AUVFTC_SENSOR_BIAS = 1,
    AUVFTC_SENSOR_DRIFT = 2,
    AUVFTC_SENSOR_FREEZE = 3,
    AUVFTC_SENSOR_NOISE = 4,
    AUVFTC_SENSOR_OUTLIER = 5
} auvftc_sensor_fault_type;

/* The parameters of fmus/SensorFaults.py; channel i = 0..5 is x, y, psi, u, v, r (the
 * FMU's fault.<c>.*, meas_std.<c>). */
typedef struct {
    int type[6];              /* auvftc_sensor_fault_type: fault.<c>.type */
    double onset[6];          /* [s], >= 0 */
    double magnitude[6];      /* bias, drift rate [/s], noise std factor (>= 1) or
                                 outlier size (>= 0), in the channel's unit */
    double rate[6];           /* outlier probability per sample, in [0, 1] */
    double duration[6];       /* [s], > 0, INFINITY: permanent */
    double meas_std[6];       /* healthy noise std of the channel (>= 0) */
    uint32_t seed;            /* seed: channel i draws from SeedSequence([seed, i]) */
} auvftc_sensor_faults_config;

/* The whole state of one instance (sensor_faults.SensorFaultState and the outputs). */
typedef struct {
    auvftc_sensor_faults_config cfg;
    auvftc_rng rng[6];        /* the channels' streams */
    double held[6];           /* the frozen values (freeze) */
    int frozen[6];            /* 1: held[i] is set */
    double y[6];              /* output y.<c>: the measurement after the faults */
    double signal[6];         /* output fault_signal.<c> = y - y_true */
    int active[6];            /* output active.<c> */
} auvftc_sensor_faults;

/* The parameter fault.<channel>.type (channel 0..5) from its string: 0, or -1 with the
 * message of the FMU's check_choice */
int auvftc_sensor_fault_type_from_string(const char *value, int channel, int *out,
                                         auvftc_err *err);

/* Validate cfg as SensorFaults.configure does (same checks, order and messages) and
 * start: the streams from the seed, nothing frozen, y = y_true0 (6; NULL: zeros, the
 * inputs' start values), signal 0, nothing active. On error sf is unchanged. */
int auvftc_sensor_faults_init(auvftc_sensor_faults *sf,
                              const auvftc_sensor_faults_config *cfg,
                              const double *y_true0, auvftc_err *err);

/* One doStep from the communication point t [s]: one sample of the faults at the step's
 * start (SensorFaults.step, docs/spec.md §10, §12) of the healthy y_true (6, finite). */
int auvftc_sensor_faults_step(auvftc_sensor_faults *sf, const double y_true[6], double t,
                              auvftc_err *err);

#endif
