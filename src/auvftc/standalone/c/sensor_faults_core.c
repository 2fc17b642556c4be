/* The core of the standalone SensorFaults FMU (sensor_faults_core.h): docs/spec.md §12,
 * auvftc.model.sensor_faults (SensorFault.active, initial_state, apply_sensor_faults) and
 * the checks of fmus/SensorFaults.py's configure, expression by expression, so that the
 * faulty measurement equals the Python FMU's to the last bit (compiled in ISO C: no
 * floating-point contraction; the draws are auvftc_random.h's, which the Python model's
 * streams equal bit for bit).
 */
#include "sensor_faults_core.h"
#include "auvftc_pyfmt.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF   /* clang (zig cc) contracts by default; GCC in ISO C does not */
#endif

/* faults.ONSET_TOLERANCE: a sample within it of an onset counts as at the onset */
#define ONSET_TOLERANCE 1e-9

static const char *const SENSOR_FAULT_TYPES[] = {"none", "bias", "drift", "freeze", "noise",
                                                 "outlier"};
/* sensor_faults.SENSOR_CHANNELS (dynamics.STATE_NAMES): the suffixes of the variables */
static const char *const CHANNELS[] = {"x", "y", "psi", "u", "v", "r"};

/* messages in Python's spelling: auvftc_pyfmt.h */

/* ---- the fault model (auvftc.model.sensor_faults) --------------------------------- */

/* SensorFault.active: the fault of channel i acts at t */
static int active_at(const auvftc_sensor_faults_config *c, int i, double t)
{
    return c->type[i] != AUVFTC_SENSOR_NONE && t >= c->onset[i] - ONSET_TOLERANCE
           && t < c->onset[i] + c->duration[i] - ONSET_TOLERANCE;
}

/* sensor_faults.initial_state: channel i's stream is that of
 * numpy.random.PCG64(SeedSequence([seed, i])) (auvftc.model.random.stream) */
static void seed_streams(auvftc_rng *rng, uint32_t seed)
{
    uint32_t entropy[2];
    int i;
    entropy[0] = seed;
    for (i = 0; i < 6; i++) {
        entropy[1] = (uint32_t)i;
        auvftc_rng_seed(&rng[i], entropy, 2, NULL, 0);
    }
}

/* ---- the FMU's interface ---------------------------------------------------------- */

int auvftc_sensor_fault_type_from_string(const char *value, int channel, int *out,
                                         auvftc_err *err)
{
    char name[32];
    if (channel < 0 || channel > 5)
        return auvftc_fail(err, "internal: sensor channel %d is not 0..5", channel);
    snprintf(name, sizeof name, "fault.%s.type", CHANNELS[channel]);
    return auvftc_check_choice(value, name, SENSOR_FAULT_TYPES, 6, out, err);
}

/* SensorFaults.configure: per channel its type (check_choice), SensorFault.__post_init__
 * (onset, duration, rate, magnitude: in that order; the keys named as the FMU variables,
 * fault.<c>.onset ...), then meas_std.<c> */
static int check_config(const auvftc_sensor_faults_config *c, auvftc_err *err)
{
    char name[40];
    int i, ignored;
    for (i = 0; i < 6; i++) {
        const char *ch = CHANNELS[i];
        if (c->type[i] < 0 || c->type[i] > 5) {   /* a host that bypassed the mapping */
            char got[24];
            snprintf(name, sizeof name, "fault.%s.type", ch);
            snprintf(got, sizeof got, "%d", c->type[i]);
            return auvftc_check_choice(got, name, SENSOR_FAULT_TYPES, 6, &ignored, err);
        }
        snprintf(name, sizeof name, "fault.%s.onset", ch);
        if (auvftc_as_float(c->onset[i], name, 0.0, INFINITY, 0, 0, 0, err)) return -1;
        snprintf(name, sizeof name, "fault.%s.duration", ch);
        if (auvftc_as_float(c->duration[i], name, 0.0, INFINITY, 1, 0, 1, err)) return -1;
        snprintf(name, sizeof name, "fault.%s.rate", ch);
        if (auvftc_as_float(c->rate[i], name, 0.0, 1.0, 0, 0, 0, err)) return -1;
        snprintf(name, sizeof name, "fault.%s.magnitude", ch);
        if (c->type[i] == AUVFTC_SENSOR_NOISE) {
            if (auvftc_as_float(c->magnitude[i], name, 1.0, INFINITY, 0, 0, 0, err)) return -1;
        } else if (c->type[i] == AUVFTC_SENSOR_OUTLIER) {
            if (auvftc_as_float(c->magnitude[i], name, 0.0, INFINITY, 0, 0, 0, err)) return -1;
        } else if (auvftc_as_float(c->magnitude[i], name, -INFINITY, INFINITY, 0, 0, 0, err)) {
            return -1;
        }
        snprintf(name, sizeof name, "meas_std.%s", ch);
        if (auvftc_as_float(c->meas_std[i], name, 0.0, INFINITY, 0, 0, 0, err)) return -1;
    }
    return 0;
}

/* the slave's input check (auvftc.fmi.slave: a non-finite input is rejected) */
static int check_inputs(const double *y_true, auvftc_err *err)
{
    char a[40];
    int i;
    for (i = 0; i < 6; i++)
        if (!isfinite(y_true[i]))
            return auvftc_fail(err, "input 'y_true.%s' = %s is not finite", CHANNELS[i],
                               auvftc_repr_real(y_true[i], a));
    return 0;
}

int auvftc_sensor_faults_init(auvftc_sensor_faults *sf,
                              const auvftc_sensor_faults_config *cfg,
                              const double *y_true0, auvftc_err *err)
{
    static const double zeros[6] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0};
    auvftc_sensor_faults next;
    int i;
    if (check_config(cfg, err)) return -1;
    if (y_true0 == NULL) y_true0 = zeros;
    if (check_inputs(y_true0, err)) return -1;
    memset(&next, 0, sizeof next);
    next.cfg = *cfg;
    seed_streams(next.rng, cfg->seed);
    for (i = 0; i < 6; i++) {
        next.held[i] = 0.0;
        next.frozen[i] = 0;
        next.y[i] = y_true0[i];
        next.signal[i] = 0.0;
        next.active[i] = 0;
    }
    *sf = next;
    return 0;
}

int auvftc_sensor_faults_step(auvftc_sensor_faults *sf, const double y_true[6], double t,
                              auvftc_err *err)
{
    /* apply_sensor_faults on a copy of the state, committed only if the result is finite
     * (SensorFaults.step refuses a non-finite faulty measurement) */
    auvftc_sensor_faults next = *sf;
    const auvftc_sensor_faults_config *c = &sf->cfg;
    char a[40], b[240];
    int i;
    if (check_inputs(y_true, err)) return -1;
    for (i = 0; i < 6; i++) {
        double out = y_true[i];
        next.active[i] = 0;
        if (!active_at(c, i, t)) {
            next.frozen[i] = 0;        /* a later fault of the channel freezes anew */
        } else {
            next.active[i] = 1;
            switch (c->type[i]) {
            case AUVFTC_SENSOR_BIAS:
                out = y_true[i] + c->magnitude[i];
                break;
            case AUVFTC_SENSOR_DRIFT:
                out = y_true[i] + c->magnitude[i] * auvftc_py_max(0.0, t - c->onset[i]);
                break;
            case AUVFTC_SENSOR_FREEZE:
                if (!next.frozen[i]) {
                    next.held[i] = y_true[i];
                    next.frozen[i] = 1;
                }
                out = next.held[i];
                break;
            case AUVFTC_SENSOR_NOISE: {
                /* Python's magnitude ** 2 is libm's pow (float_pow) */
                const double extra = c->meas_std[i] * sqrt(pow(c->magnitude[i], 2.0) - 1.0);
                out = y_true[i] + extra * auvftc_rng_normal(&next.rng[i]);
                break;
            }
            case AUVFTC_SENSOR_OUTLIER: {
                /* always both draws: the uniform of the hit, then the sign's */
                const int hit = auvftc_rng_next_double(&next.rng[i]) < c->rate[i];
                const double sign = auvftc_rng_next_double(&next.rng[i]) < 0.5 ? 1.0 : -1.0;
                out = y_true[i] + (hit ? sign * c->magnitude[i] : 0.0);
                break;
            }
            default:
                break;
            }
        }
        next.y[i] = out;
        next.signal[i] = out - y_true[i];
    }
    for (i = 0; i < 6; i++)
        if (!isfinite(next.y[i]))
            return auvftc_fail(err, "faulty measurement not finite at t = %s: %s",
                               auvftc_repr_real(t, a), auvftc_repr_list(next.y, 6, b));
    *sf = next;
    return 0;
}
