/* The two fault cores (actuator_faults_core.h, sensor_faults_core.h) as the shared library
 * of the Python fault blocks: what auvftc.model.faults.ActuatorFaultMap and
 * auvftc.model.sensor_faults.SensorFaultMap run for kernel = "fast"
 * (auvftc.model.kernel.faults_core; docs/performance.md "The compiled fast path"), so that
 * the numerics of docs/spec.md §2 and §12 (the blend, the faulty values, the sensor
 * faults' random draws) exist once, in C; the Python reference path stays the test oracle.
 *
 * A unity source: auvftc.clib compiles one file into a library (hashing the local
 * includes into its key), so this file includes the .c files the standalone
 * ActuatorFaults and SensorFaults FMUs link (src/auvftc/standalone/build.py) -- the
 * FMU-independent helpers (auvftc_core.c, auvftc_pyfmt.c), the random streams
 * (auvftc_random.c) and the two cores -- and adds entry points that take flat arrays, so
 * the Python side needs no ctypes mirror of the cores' structs (it keeps each struct as
 * an opaque buffer of the size auvftc_faults_lib_layout reports).
 *
 * Pure C11, no global mutable state: each instance is the caller's buffer.
 */
#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF   /* clang contracts by default; GCC in ISO C does not */
#endif

#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "auvftc_core.c"
#include "auvftc_pyfmt.c"
#include "auvftc_random.c"

/* both cores are written as translation units of their own: their file-local checks
 * share names (check_config, check_inputs), renamed around the includes; both define
 * ONSET_TOLERANCE with the same tokens, which C allows */
#define check_config af_check_config
#define check_inputs af_check_inputs
#include "actuator_faults_core.c"
#undef check_config
#undef check_inputs
#define check_config sf_check_config
#define check_inputs sf_check_inputs
#include "sensor_faults_core.c"
#undef check_config
#undef check_inputs

/* the published outputs, in this order */
enum { AF_OUT_TAU = 0, AF_OUT_GAMMA = 3, AF_OUT_SIZE = 6 };
enum { SF_OUT_Y = 0, SF_OUT_SIGNAL = 6, SF_OUT_ACTIVE = 12, SF_OUT_SIZE = 18 };

/* the entry points (declared here: this file is their only definition) */
int auvftc_faults_lib_layout(int64_t *out);
int auvftc_af_lib_init(void *af, const int64_t *ints, const double *p, double *out,
                       char *msg);
int auvftc_af_lib_step(void *af, const double *tau_cmd, double t, double *out, char *msg);
int auvftc_sf_lib_init(void *sf, const int64_t *ints, const double *p, double *out,
                       char *msg);
int auvftc_sf_lib_step(void *sf, const double *y_true, double t, double *out, char *msg);

/* err's message into msg (AUVFTC_ERR_LEN bytes; only the text up to its terminator is
 * read, the rest of err may be uninitialised) */
static int fail_out(const auvftc_err *e, char *msg)
{
    size_t i;
    for (i = 0; i < AUVFTC_ERR_LEN - 1 && e->text[i] != '\0'; i++) msg[i] = e->text[i];
    msg[i] = '\0';
    return -1;
}

/* out (6): tau (3) [N, N, N.m] the applied input, gamma_true (3) [-] */
static void af_publish(const auvftc_actuator_faults *af, double *out)
{
    memcpy(out + AF_OUT_TAU, af->tau, sizeof af->tau);
    memcpy(out + AF_OUT_GAMMA, af->gamma_true, sizeof af->gamma_true);
}

/* out (18): y (6) the faulty measurement, signal (6) = y - y_true, active (6) as 0/1 */
static void sf_publish(const auvftc_sensor_faults *sf, double *out)
{
    int i;
    memcpy(out + SF_OUT_Y, sf->y, sizeof sf->y);
    memcpy(out + SF_OUT_SIGNAL, sf->signal, sizeof sf->signal);
    for (i = 0; i < 6; i++) out[SF_OUT_ACTIVE + i] = sf->active[i] ? 1.0 : 0.0;
}

/*
 * The layout the Python side needs, out (9):
 *   [0] sizeof(auvftc_actuator_faults), [1] sizeof(auvftc_sensor_faults) (the caller's
 *   buffers), [2] AUVFTC_ERR_LEN (the message buffer), [3] offsetof rng (six auvftc_rng,
 *   each four uint64: state hi, lo, increment hi, lo), [4] offsetof held (six doubles),
 *   [5] offsetof frozen (six int), [6] sizeof(auvftc_rng), [7] sizeof(int) -- what a
 *   sensor-fault state restored without this library continues on the reference path
 *   from -- and [8] SF_OUT_SIZE.
 */
int auvftc_faults_lib_layout(int64_t *out)
{
    out[0] = (int64_t)sizeof(auvftc_actuator_faults);
    out[1] = (int64_t)sizeof(auvftc_sensor_faults);
    out[2] = AUVFTC_ERR_LEN;
    out[3] = (int64_t)offsetof(auvftc_sensor_faults, rng);
    out[4] = (int64_t)offsetof(auvftc_sensor_faults, held);
    out[5] = (int64_t)offsetof(auvftc_sensor_faults, frozen);
    out[6] = (int64_t)sizeof(auvftc_rng);
    out[7] = (int64_t)sizeof(int);
    out[8] = SF_OUT_SIZE;
    return 0;
}

/* an int64 code into an int: out of range becomes -1, which the cores refuse with their
 * choice message */
static int as_code(int64_t v)
{
    return v >= 0 && v <= 64 ? (int)v : -1;
}

/*
 * auvftc_actuator_faults_init from flat arrays (the FMU's parameters, SI units):
 *   ints (6)  type (3, auvftc_fault_type), hardover (3, auvftc_hardover_side);
 *   p (18)    gamma (3), lock_value (3), onset (3), ramp (3), tau_min (3), tau_max (3);
 *   out (6)   the outputs after the start (af_publish: tau for zero commands at t = 0).
 * Returns 0, or -1 with the core's message in msg (AUVFTC_ERR_LEN bytes; af unchanged).
 */
int auvftc_af_lib_init(void *af, const int64_t *ints, const double *p, double *out,
                       char *msg)
{
    auvftc_actuator_faults_config cfg;
    auvftc_actuator_faults next;
    auvftc_err e;
    int i;
    for (i = 0; i < 3; i++) {
        cfg.type[i] = as_code(ints[i]);
        cfg.hardover[i] = as_code(ints[3 + i]);
        cfg.gamma[i] = p[i];
        cfg.lock_value[i] = p[3 + i];
        cfg.onset[i] = p[6 + i];
        cfg.ramp[i] = p[9 + i];
        cfg.tau_min[i] = p[12 + i];
        cfg.tau_max[i] = p[15 + i];
    }
    if (auvftc_actuator_faults_init(&next, &cfg, NULL, &e)) return fail_out(&e, msg);
    memcpy(af, &next, sizeof next);
    af_publish(&next, out);
    return 0;
}

/*
 * ActuatorFaults.step (auvftc_actuator_faults_step): the faults of docs/spec.md §2 at the
 * step's start t [s] for tau_cmd (3) [N, N, N.m]; out (6) as af_publish. Returns 0, or
 * -1 with the core's message in msg (a non-finite command; af and out unchanged).
 */
int auvftc_af_lib_step(void *af, const double *tau_cmd, double t, double *out, char *msg)
{
    auvftc_actuator_faults *a = (auvftc_actuator_faults *)af;
    auvftc_err e;
    if (auvftc_actuator_faults_step(a, tau_cmd, t, &e)) return fail_out(&e, msg);
    af_publish(a, out);
    return 0;
}

/*
 * auvftc_sensor_faults_init from flat arrays (the FMU's parameters, SI units):
 *   ints (7)  type (6, auvftc_sensor_fault_type), seed (0 .. UINT32_MAX);
 *   p (30)    onset (6), magnitude (6), rate (6), duration (6), meas_std (6);
 *   out (18)  the outputs after the start (sf_publish: y = 0, nothing active).
 * Returns 0, or -1 with the core's message in msg (AUVFTC_ERR_LEN bytes; sf unchanged).
 */
int auvftc_sf_lib_init(void *sf, const int64_t *ints, const double *p, double *out,
                       char *msg)
{
    auvftc_sensor_faults_config cfg;
    auvftc_sensor_faults next;
    auvftc_err e;
    int i;
    if (ints[6] < 0 || ints[6] > (int64_t)UINT32_MAX)
        return fail_out((auvftc_fail(&e, "the sensor fault core takes 'seed' in 0..%lu",
                                     (unsigned long)UINT32_MAX), &e), msg);
    for (i = 0; i < 6; i++) {
        cfg.type[i] = as_code(ints[i]);
        cfg.onset[i] = p[i];
        cfg.magnitude[i] = p[6 + i];
        cfg.rate[i] = p[12 + i];
        cfg.duration[i] = p[18 + i];
        cfg.meas_std[i] = p[24 + i];
    }
    cfg.seed = (uint32_t)ints[6];
    if (auvftc_sensor_faults_init(&next, &cfg, NULL, &e)) return fail_out(&e, msg);
    memcpy(sf, &next, sizeof next);
    sf_publish(&next, out);
    return 0;
}

/*
 * SensorFaults.step (auvftc_sensor_faults_step): one sample of docs/spec.md §12 at t [s]
 * of the healthy y_true (6); out (18) as sf_publish. Returns 0, or -1 with the core's
 * message in msg (a non-finite input or faulty measurement; sf and out unchanged).
 */
int auvftc_sf_lib_step(void *sf, const double *y_true, double t, double *out, char *msg)
{
    auvftc_sensor_faults *s = (auvftc_sensor_faults *)sf;
    auvftc_err e;
    if (auvftc_sensor_faults_step(s, y_true, t, &e)) return fail_out(&e, msg);
    sf_publish(s, out);
    return 0;
}
