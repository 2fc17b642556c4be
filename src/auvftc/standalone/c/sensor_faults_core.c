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

/* ---- the aiding channels (auvftc.model.sensor_faults.apply_aiding_faults) ---------- */

/* sensor_faults.FIX_FAULT_TYPES: SENSOR_FAULT_TYPES and "dropout"; heading2 has the
 * first six (channel_fault_types) */
static const char *const AIDING_FAULT_TYPES[] = {"none", "bias", "drift", "freeze", "noise",
                                                 "outlier", "dropout"};
/* sensor_faults.AIDING_CHANNELS: the suffixes of the variables fault.<a>.* */
static const char *const AIDING_CHANNELS[] = {"fix_x", "fix_y", "heading2"};
/* the aiding channels' first stream id (len(SENSOR_CHANNELS)): channel k draws from
 * SeedSequence([seed, 6 + k]) (sensor_faults.initial_aiding_state) */
#define AIDING_FIRST_STREAM 6

/* the number of fault types of aiding channel k (channel_fault_types) */
static int aiding_n_types(int k)
{
    return k < 2 ? 7 : 6;
}

/* SensorFault.active of aiding channel k at its clock [s] (a fix's time of validity for
 * fix_x, fix_y; the sample time for heading2) */
static int aiding_active_at(const auvftc_aiding_faults_config *c, int k, double clock)
{
    return c->type[k] != AUVFTC_SENSOR_NONE && clock >= c->onset[k] - ONSET_TOLERANCE
           && clock < c->onset[k] + c->duration[k] - ONSET_TOLERANCE;
}

int auvftc_aiding_fault_type_from_string(const char *value, int channel, int *out,
                                         auvftc_err *err)
{
    char name[32];
    if (channel < 0 || channel > 2)
        return auvftc_fail(err, "internal: aiding channel %d is not 0..2", channel);
    snprintf(name, sizeof name, "fault.%s.type", AIDING_CHANNELS[channel]);
    return auvftc_check_choice(value, name, AIDING_FAULT_TYPES, aiding_n_types(channel), out,
                               err);
}

int auvftc_aiding_faults_check_channel(const auvftc_aiding_faults_config *c, int k,
                                       auvftc_err *err)
{
    char name[40];
    int ignored;
    const char *ch;
    if (k < 0 || k > 2)
        return auvftc_fail(err, "internal: aiding channel %d is not 0..2", k);
    ch = AIDING_CHANNELS[k];
    if (c->type[k] < 0 || c->type[k] >= aiding_n_types(k)) {  /* a host that bypassed
                                                                  the mapping */
        char got[24];
        snprintf(name, sizeof name, "fault.%s.type", ch);
        snprintf(got, sizeof got, "%d", c->type[k]);
        return auvftc_check_choice(got, name, AIDING_FAULT_TYPES, aiding_n_types(k),
                                   &ignored, err);
    }
    snprintf(name, sizeof name, "fault.%s.onset", ch);
    if (auvftc_as_float(c->onset[k], name, 0.0, INFINITY, 0, 0, 0, err)) return -1;
    snprintf(name, sizeof name, "fault.%s.duration", ch);
    if (auvftc_as_float(c->duration[k], name, 0.0, INFINITY, 1, 0, 1, err)) return -1;
    snprintf(name, sizeof name, "fault.%s.rate", ch);
    if (auvftc_as_float(c->rate[k], name, 0.0, 1.0, 0, 0, 0, err)) return -1;
    snprintf(name, sizeof name, "fault.%s.magnitude", ch);
    if (c->type[k] == AUVFTC_SENSOR_NOISE)
        return auvftc_as_float(c->magnitude[k], name, 1.0, INFINITY, 0, 0, 0, err);
    if (c->type[k] == AUVFTC_SENSOR_OUTLIER)
        return auvftc_as_float(c->magnitude[k], name, 0.0, INFINITY, 0, 0, 0, err);
    return auvftc_as_float(c->magnitude[k], name, -INFINITY, INFINITY, 0, 0, 0, err);
}

/* SensorFaults.configure (the three channels) then SensorFaultMap (fix_std,
 * heading2_std) */
static int check_aiding_config(const auvftc_aiding_faults_config *c, auvftc_err *err)
{
    int k;
    for (k = 0; k < 3; k++)
        if (auvftc_aiding_faults_check_channel(c, k, err)) return -1;
    if (auvftc_as_float(c->fix_std, "fix_std", 0.0, INFINITY, 0, 0, 0, err)) return -1;
    return auvftc_as_float(c->heading2_std, "heading2_std", 0.0, INFINITY, 0, 0, 0, err);
}

/* SensorFaultMap.step_aiding's input check (the FMU's names of the inputs) */
static int check_aiding_inputs(const double *aid, auvftc_err *err)
{
    static const char *const NAMES[] = {"fix_true.x", "fix_true.y", "fix_true.t", NULL,
                                        "heading2_true"};
    char a[40];
    int k;
    for (k = 0; k < 5; k++)
        if (NAMES[k] != NULL && !isfinite(aid[k]))
            return auvftc_fail(err, "input '%s' = %s is not finite", NAMES[k],
                               auvftc_repr_real(aid[k], a));
    return 0;
}

int auvftc_aiding_faults_init(auvftc_aiding_faults *af,
                              const auvftc_aiding_faults_config *cfg, const double *aid0,
                              auvftc_err *err)
{
    static const double zeros[5] = {0.0, 0.0, 0.0, 0.0, 0.0};
    auvftc_aiding_faults next;
    uint32_t entropy[2];
    int k;
    if (check_aiding_config(cfg, err)) return -1;
    if (aid0 == NULL) aid0 = zeros;
    /* no input check: SensorFaults.configure passes its inputs through unchecked (the
     * FMI layer has refused a non-finite one already) */
    memset(&next, 0, sizeof next);
    next.cfg = *cfg;
    entropy[0] = cfg->seed;
    for (k = 0; k < 3; k++) {
        entropy[1] = (uint32_t)(AIDING_FIRST_STREAM + k);
        auvftc_rng_seed(&next.rng[k], entropy, 2, NULL, 0);
    }
    for (k = 0; k < 3; k++) next.fix[k] = aid0[k];
    next.fix_valid = aid0[3] != 0.0;
    next.heading2 = aid0[4];
    *af = next;
    return 0;
}

/* sensor_faults._fault_value: one active fault of bias, drift, freeze, noise or outlier
 * of aiding channel k on value at its clock [s]; std the healthy noise std a "noise"
 * fault scales; the draws (noise: one normal; outlier: the hit's uniform, then the
 * sign's) from rng; held / frozen updated by freeze */
static double aiding_fault_value(const auvftc_aiding_faults_config *c, int k, double value,
                                 double clock, double std, double *held, int *frozen,
                                 auvftc_rng *rng)
{
    switch (c->type[k]) {
    case AUVFTC_SENSOR_BIAS:
        return value + c->magnitude[k];
    case AUVFTC_SENSOR_DRIFT:
        return value + c->magnitude[k] * auvftc_py_max(0.0, clock - c->onset[k]);
    case AUVFTC_SENSOR_FREEZE:
        if (!*frozen) {
            *held = value;
            *frozen = 1;
        }
        return *held;
    case AUVFTC_SENSOR_NOISE: {
        /* Python's magnitude ** 2 is libm's pow (float_pow) */
        const double extra = std * sqrt(pow(c->magnitude[k], 2.0) - 1.0);
        return value + extra * auvftc_rng_normal(rng);
    }
    case AUVFTC_SENSOR_OUTLIER: {
        /* always both draws: the uniform of the hit, then the sign's */
        const int hit = auvftc_rng_next_double(rng) < c->rate[k];
        const double sign = auvftc_rng_next_double(rng) < 0.5 ? 1.0 : -1.0;
        return value + (hit ? sign * c->magnitude[k] : 0.0);
    }
    default:                   /* none is never active; dropout is handled by the caller */
        return value;
    }
}

int auvftc_aiding_faults_step(auvftc_aiding_faults *af, const double aid[5], double t,
                              auvftc_err *err)
{
    /* apply_aiding_faults on a copy of the state, committed only if the faulty sample is
     * finite (SensorFaultMap.step_aiding refuses one that is not) */
    auvftc_aiding_faults next = *af;
    const auvftc_aiding_faults_config *c = &af->cfg;
    const double fix_x = aid[0], fix_y = aid[1], fix_t = aid[2], h_true = aid[4];
    const int valid = aid[3] != 0.0;
    double f_fix[2], h_out = h_true;
    char a[40], b[40], d[40], e[40];
    int j, h_active;
    if (check_aiding_inputs(aid, err)) return -1;
    if (c->type[0] == AUVFTC_SENSOR_NONE && c->type[1] == AUVFTC_SENSOR_NONE) {
        /* healthy: the input as it is (a held fix included), nothing remembered */
        next.fix[0] = fix_x;
        next.fix[1] = fix_y;
        next.fix[2] = fix_t;
        next.fix_valid = valid;
        f_fix[0] = f_fix[1] = 0.0;
        next.fix_active[0] = next.fix_active[1] = 0;
    } else if (!valid) {
        /* between fixes: the last delivered fix, its signal and active flags held */
        for (j = 0; j < 3; j++) next.fix[j] = af->last_fix[j];
        next.fix_valid = 0;
        f_fix[0] = af->last_signal[0];
        f_fix[1] = af->last_signal[1];
    } else {
        int dropped = 0;
        for (j = 0; j < 2; j++) {
            next.fix_active[j] = aiding_active_at(c, j, fix_t);
            if (!next.fix_active[j])
                next.frozen[j] = 0;    /* a later fault of the channel freezes anew */
            else if (c->type[j] == AUVFTC_SENSOR_DROPOUT)
                dropped = 1;
        }
        if (dropped) {
            /* the fix is lost: the other channel does not see it (no draw, no freeze) */
            for (j = 0; j < 3; j++) next.fix[j] = af->last_fix[j];
            next.fix_valid = 0;
            f_fix[0] = af->last_signal[0];
            f_fix[1] = af->last_signal[1];
        } else {
            const double values_in[2] = {fix_x, fix_y};
            for (j = 0; j < 2; j++) {
                double v = values_in[j];
                if (next.fix_active[j])
                    v = aiding_fault_value(c, j, v, fix_t, c->fix_std, &next.held[j],
                                           &next.frozen[j], &next.rng[j]);
                next.last_fix[j] = next.fix[j] = v;
                next.last_signal[j] = f_fix[j] = v - values_in[j];
            }
            next.last_fix[2] = next.fix[2] = fix_t;
            next.fix_valid = 1;
        }
    }
    h_active = aiding_active_at(c, 2, t);
    if (!h_active)
        next.frozen[2] = 0;
    else
        h_out = aiding_fault_value(c, 2, h_true, t, c->heading2_std, &next.held[2],
                                   &next.frozen[2], &next.rng[2]);
    next.heading2 = h_out;
    next.signal[0] = f_fix[0];
    next.signal[1] = f_fix[1];
    next.signal[2] = h_out - h_true;
    next.active[0] = next.fix_active[0];
    next.active[1] = next.fix_active[1];
    next.active[2] = h_active;
    if (!isfinite(next.fix[0]) || !isfinite(next.fix[1]) || !isfinite(next.heading2))
        return auvftc_fail(err, "faulty aiding sample not finite at t = %s: fix = (%s, %s), "
                           "heading2 = %s", auvftc_repr_real(t, a),
                           auvftc_repr_real(next.fix[0], b), auvftc_repr_real(next.fix[1], d),
                           auvftc_repr_real(next.heading2, e));
    *af = next;
    return 0;
}
