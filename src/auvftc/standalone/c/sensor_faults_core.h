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

/* sensor_faults.SENSOR_FAULT_TYPES, in that order (the six state channels and heading2),
 * then "dropout": sensor_faults.FIX_FAULT_TYPES, the fix channels' */
typedef enum {
    AUVFTC_SENSOR_NONE = 0,
    AUVFTC_SENSOR_BIAS = 1,
    AUVFTC_SENSOR_DRIFT = 2,
    AUVFTC_SENSOR_FREEZE = 3,
    AUVFTC_SENSOR_NOISE = 4,
    AUVFTC_SENSOR_OUTLIER = 5,
    AUVFTC_SENSOR_DROPOUT = 6
} auvftc_sensor_fault_type;

/* The six state channels ---------------------------------------------------------- */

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

/* The aiding channels ------------------------------------------------------------- *
 *
 * fix_x, fix_y (the acoustic position fix) and heading2 (the gyro heading):
 * sensor_faults.AIDING_CHANNELS, channels 6, 7, 8 of ALL_SENSOR_CHANNELS
 * (docs/sensor_faults.md §1; auvftc.model.sensor_faults.apply_aiding_faults). A struct of
 * their own beside auvftc_sensor_faults, whose layout the Python fast path reads
 * (auvftc.model.kernel.faults_core), so that struct is unchanged by them; their streams
 * are their own, so the two structs step independently and exactly.
 *
 * The fix channels act per delivered fix (aid[3] != 0), the fix's time of validity
 * aid[2] being the fault clock; between fixes nothing is drawn or changed and the
 * outputs hold the last delivered fix. heading2 is one sample at the sample time like a
 * state channel. The healthy aiding sample is, as auvftc.model.aiding.AidingSample,
 * aid (5) = fix_x [m], fix_y [m], fix_t [s], fix_valid (0/1), heading2 [rad]. */

/* The parameters of fmus/SensorFaults.py's aiding channels; channel k = 0, 1, 2 is
 * fix_x, fix_y, heading2 (the FMU's fault.<a>.*, fix_std, heading2_std). */
typedef struct {
    int type[3];              /* auvftc_sensor_fault_type (DROPOUT on fix_x, fix_y only) */
    double onset[3];          /* [s], >= 0; on the fix's time of validity for the fix */
    double magnitude[3];      /* bias [m, m, rad], drift rate [/s], noise std factor
                                 (>= 1) or outlier size (>= 0); unused by dropout */
    double rate[3];           /* outlier probability per fix (per sample: heading2) */
    double duration[3];       /* [s], > 0, INFINITY: permanent */
    double fix_std;           /* [m] healthy fix noise std per axis (>= 0) */
    double heading2_std;      /* [rad] healthy gyro heading noise std (>= 0) */
    uint32_t seed;            /* channel k draws from SeedSequence([seed, 6 + k]) */
} auvftc_aiding_faults_config;

/* The whole state of the aiding channels (sensor_faults.AidingFaultState and the
 * outputs). */
typedef struct {
    auvftc_aiding_faults_config cfg;
    auvftc_rng rng[3];        /* the channels' streams */
    double held[3];           /* the frozen values (freeze) */
    int frozen[3];            /* 1: held[k] is set */
    double last_fix[3];       /* the last delivered faulty fix x, y [m], t [s] (0 before) */
    double last_signal[2];    /* its fault signal of fix_x, fix_y [m] */
    int fix_active[2];        /* the fix channels' faults acted on the last fix received */
    double fix[3];            /* outputs fix.x, fix.y [m], fix.t [s] */
    int fix_valid;            /* output fix.valid */
    double heading2;          /* output heading2 [rad] */
    double signal[3];         /* outputs fault_signal.fix_x, .fix_y [m], .heading2 [rad] */
    int active[3];            /* outputs active.fix_x, .fix_y, .heading2 */
} auvftc_aiding_faults;

/* The parameter fault.<a>.type of aiding channel k (0 fix_x, 1 fix_y, 2 heading2) from its
 * string: 0, or -1 with the message of the FMU's check_choice (dropout is a choice of the
 * fix channels only) */
int auvftc_aiding_fault_type_from_string(const char *value, int channel, int *out,
                                         auvftc_err *err);

/* The checks of one aiding channel k in SensorFaults.configure's order (its type code,
 * then SensorFault's onset, duration, rate, magnitude): 0 or -1 with the message; for a
 * host that reads the channels one after the other, as the Python FMU does */
int auvftc_aiding_faults_check_channel(const auvftc_aiding_faults_config *cfg, int channel,
                                       auvftc_err *err);

/* Validate cfg (the three channels, then fix_std, heading2_std, as SensorFaults.configure
 * and SensorFaultMap do) and start: the streams from the seed, nothing frozen or
 * delivered, the outputs the healthy aid0 (5, as above; NULL: zeros, the inputs' start
 * values) passed through, signal 0, nothing active. On error af is unchanged. */
int auvftc_aiding_faults_init(auvftc_aiding_faults *af,
                              const auvftc_aiding_faults_config *cfg, const double *aid0,
                              auvftc_err *err);

/* One doStep from the communication point t [s] (SensorFaultMap.step_aiding, after the
 * six state channels' step): the healthy aid (5, as above; fix_x, fix_y, fix_t, heading2
 * finite). On error (a non-finite input or faulty sample) af is unchanged. */
int auvftc_aiding_faults_step(auvftc_aiding_faults *af, const double aid[5], double t,
                              auvftc_err *err);

#endif
