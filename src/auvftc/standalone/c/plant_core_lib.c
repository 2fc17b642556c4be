/* The plant core (plant_core.h) as the shared library of the Python plant: what
 * auvftc.model.plant.Plant runs for kernel = "fast" and integrator = "rk4"
 * (auvftc.model.kernel.core, docs/performance.md "The compiled fast path"), so that the
 * plant's numerics (the drift, current, process and measurement noise draws, the RK4 of
 * docs/spec.md §1, the aiding sensors) exist once, in C; the Python reference path stays
 * the test oracle.
 *
 * A unity source: auvftc.clib compiles one file into a library (hashing the local
 * includes into its key), so this file includes the .c files the core needs -- the
 * compiled RK4 (model/kernel/plant_rk4.c), the FMU-independent helpers (auvftc_core.c,
 * auvftc_pyfmt.c), the random streams (auvftc_random.c) and the core itself -- and adds
 * entry points that take flat arrays, so the Python side needs no ctypes mirror of the
 * core's structs (it keeps the struct as an opaque buffer of auvftc_plant_lib_layout's
 * size).
 *
 * Pure C11, no global mutable state: each plant is the caller's buffer.
 */
#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF   /* clang contracts by default; GCC in ISO C does not */
#endif

#include <stddef.h>
#include <stdint.h>
#include <string.h>

/* plant_rk4.c first, its file-local names renamed: plant_core.c declares the same input
 * layout (IN_*, which it restates because plant_rk4.c has no header) and a right-hand
 * side of its own named f_body, which would clash in one translation unit */
#define IN_X PLANT_RK4_IN_X
#define IN_TAU PLANT_RK4_IN_TAU
#define IN_DC PLANT_RK4_IN_DC
#define IN_W PLANT_RK4_IN_W
#define IN_VC PLANT_RK4_IN_VC
#define IN_SIZE PLANT_RK4_IN_SIZE
#define f_body plant_rk4_f_body
#define f_current plant_rk4_f_current
#define deriv plant_rk4_deriv
#include "../../model/kernel/plant_rk4.c"
#undef IN_X
#undef IN_TAU
#undef IN_DC
#undef IN_W
#undef IN_VC
#undef IN_SIZE
#undef f_body
#undef f_current
#undef deriv
#undef NX

#include "auvftc_core.c"
#include "auvftc_pyfmt.c"
#include "auvftc_random.c"
#include "plant_core.c"

/* the published part of the state, in this order (25 doubles) */
enum { OUT_T = 0, OUT_X = 1, OUT_Y = 7, OUT_DC = 13, OUT_W = 16, OUT_AID = 19,
       OUT_SIZE = 25 };

/* the entry points (declared here: this file is their only definition) */
int auvftc_plant_lib_layout(int64_t *out);
int auvftc_plant_lib_init(void *plant, const double *c, const int64_t *ints,
                          const double *vehicle, const double *veh, double *out, char *msg);
int auvftc_plant_lib_reset(void *plant, double *out);
int auvftc_plant_lib_step(void *plant, const double *tau, double h, double *out, char *msg);

/* out (25): t [s], x (6), y (6), d_c (3, NED) [N, N, N.m], w (3, body) [N, N, N.m],
 * then the aiding sample: fix_x [m], fix_y [m], fix_t [s], fix_valid (0/1), heading2
 * [rad], the true heading2 bias [rad] (all 0 with aiding off) */
static void publish(const auvftc_plant *p, double *out)
{
    const auvftc_aiding *a = &p->aiding;
    out[OUT_T] = p->t;
    memcpy(out + OUT_X, p->x, sizeof p->x);
    memcpy(out + OUT_Y, p->y, sizeof p->y);
    memcpy(out + OUT_DC, p->d_c, sizeof p->d_c);
    memcpy(out + OUT_W, p->w, sizeof p->w);
    out[OUT_AID] = a->last[0];
    out[OUT_AID + 1] = a->last[1];
    out[OUT_AID + 2] = a->last[2];
    out[OUT_AID + 3] = a->fix_valid ? 1.0 : 0.0;
    out[OUT_AID + 4] = a->heading2;
    out[OUT_AID + 5] = a->bias;
}

/* err's message into msg (AUVFTC_ERR_LEN bytes; only the text up to its terminator is
 * read, the rest of err may be uninitialised) */
static int fail_out(const auvftc_err *e, char *msg)
{
    size_t i;
    for (i = 0; i < AUVFTC_ERR_LEN - 1 && e->text[i] != '\0'; i++) msg[i] = e->text[i];
    msg[i] = '\0';
    return -1;
}

/*
 * The layout the Python side needs, out (17):
 *   [0] sizeof(auvftc_plant) (the caller's buffer), [1] AUVFTC_ERR_LEN (its message
 *   buffer), [2] OUT_SIZE, [3..5] the offsets of rng_measurement, rng_drift and
 *   rng_process (each four uint64: state hi, lo, increment hi, lo -- a state restored
 *   without this library continues on the reference path from them), [6] sizeof
 *   auvftc_rng, [7] offsetof t, [8] offsetof x;
 *   the aiding suite's state (restored without the library likewise): [9], [10] the
 *   offsets of its streams "fix" and "heading2", [11] of bias (double), [12] of
 *   next_ping (int64), [13] of n_pending (int64), [14] of pending (double [.][4]), [15]
 *   of last (double [3]), [16] AUVFTC_AIDING_MAX_PENDING.
 */
int auvftc_plant_lib_layout(int64_t *out)
{
    out[0] = (int64_t)sizeof(auvftc_plant);
    out[1] = AUVFTC_ERR_LEN;
    out[2] = OUT_SIZE;
    out[3] = (int64_t)offsetof(auvftc_plant, rng_measurement);
    out[4] = (int64_t)offsetof(auvftc_plant, rng_drift);
    out[5] = (int64_t)offsetof(auvftc_plant, rng_process);
    out[6] = (int64_t)sizeof(auvftc_rng);
    out[7] = (int64_t)offsetof(auvftc_plant, t);
    out[8] = (int64_t)offsetof(auvftc_plant, x);
    out[9] = (int64_t)offsetof(auvftc_plant, aiding.rng_fix);
    out[10] = (int64_t)offsetof(auvftc_plant, aiding.rng_heading2);
    out[11] = (int64_t)offsetof(auvftc_plant, aiding.bias);
    out[12] = (int64_t)offsetof(auvftc_plant, aiding.next_ping);
    out[13] = (int64_t)offsetof(auvftc_plant, aiding.n_pending);
    out[14] = (int64_t)offsetof(auvftc_plant, aiding.pending);
    out[15] = (int64_t)offsetof(auvftc_plant, aiding.last);
    out[16] = AUVFTC_AIDING_MAX_PENDING;
    return 0;
}

/*
 * auvftc_plant_init_aided from flat arrays (PlantConfig's fields, SI units):
 *   c (33)     x0 (6), meas_std (6), drift_sigma, drift_bound, drift0 (2), current (2),
 *              process_std (3), max_step, rtol, atol, then the aiding fields in
 *              AidingConfig's order: fix_period_s, fix_std, fix_latency_s,
 *              fix_outlier_rate, fix_outlier_size, fix_dropout_rate, heading2_std,
 *              heading2_rw, heading2_bias0;
 *   ints (5)   meas_noise (0/1), integrator (auvftc_integrator), max_substeps (1 ..
 *              INT32_MAX), seed (0 .. UINT32_MAX), aiding (0/1);
 *   vehicle (29) M (9, row-major), D_lin (9), D_quad (3), tau_min (3), tau_max (3),
 *              r_max, psi_max;
 *   veh (24)   the packed vehicle constants to run with (auvftc.model.kernel.
 *              pack_vehicle: M^-1 as the Python model computed it), or NULL for the
 *              core's own (plant_core.c's inverse3, equal to numpy's on OpenBLAS);
 *   out (25)   the published state after the reset (publish).
 * Returns 0, or -1 (a refused setting) or AUVFTC_PLANT_NUMERICAL (-2: the reset's
 * aiding sample is not finite, Plant's NumericalError) with the core's message in msg
 * (AUVFTC_ERR_LEN bytes; plant unchanged).
 */
int auvftc_plant_lib_init(void *plant, const double *c, const int64_t *ints,
                          const double *vehicle, const double *veh, double *out, char *msg)
{
    auvftc_plant_config cfg;
    auvftc_aiding_config aid;
    auvftc_vehicle v;
    auvftc_plant next;
    auvftc_err e;
    int rc;
    if (ints[2] < 1 || ints[2] > INT32_MAX || ints[3] < 0 || ints[3] > (int64_t)UINT32_MAX)
        return fail_out((auvftc_fail(&e, "the plant core takes 'max_substeps' in 1..%ld "
                                     "and 'seed' in 0..%lu", (long)INT32_MAX,
                                     (unsigned long)UINT32_MAX), &e), msg);
    auvftc_plant_default_config(&cfg);
    memcpy(cfg.x0, c, 6 * sizeof(double));
    memcpy(cfg.meas_std, c + 6, 6 * sizeof(double));
    cfg.drift_sigma = c[12];
    cfg.drift_bound = c[13];
    memcpy(cfg.drift0, c + 14, 2 * sizeof(double));
    memcpy(cfg.current, c + 16, 2 * sizeof(double));
    memcpy(cfg.process_std, c + 18, 3 * sizeof(double));
    cfg.max_step = c[21];
    cfg.rtol = c[22];
    cfg.atol = c[23];
    cfg.meas_noise = ints[0] != 0;
    cfg.integrator = (int)ints[1];
    cfg.max_substeps = (int32_t)ints[2];
    cfg.seed = (uint32_t)ints[3];
    aid.enabled = ints[4] != 0;
    aid.fix_period_s = c[24];
    aid.fix_std = c[25];
    aid.fix_latency_s = c[26];
    aid.fix_outlier_rate = c[27];
    aid.fix_outlier_size = c[28];
    aid.fix_dropout_rate = c[29];
    aid.heading2_std = c[30];
    aid.heading2_rw = c[31];
    aid.heading2_bias0 = c[32];
    memcpy(v.M, vehicle, 9 * sizeof(double));
    memcpy(v.D_lin, vehicle + 9, 9 * sizeof(double));
    memcpy(v.D_quad, vehicle + 18, 3 * sizeof(double));
    memcpy(v.tau_min, vehicle + 21, 3 * sizeof(double));
    memcpy(v.tau_max, vehicle + 24, 3 * sizeof(double));
    v.r_max = vehicle[27];
    v.psi_max = vehicle[28];
    rc = auvftc_plant_init_aided(&next, &cfg, &aid, &v, &e);
    if (rc) {
        fail_out(&e, msg);
        return rc;
    }
    if (veh != NULL) {
        /* the constants only feed the RK4 (reset draws no vehicle-dependent value) */
        memcpy(next.veh, veh, sizeof next.veh);
    }
    memcpy(plant, &next, sizeof next);
    publish(&next, out);
    return 0;
}

/* Plant.reset (auvftc_plant_reset); out (25) the published state. Returns 0. */
int auvftc_plant_lib_reset(void *plant, double *out)
{
    auvftc_plant *p = (auvftc_plant *)plant;
    auvftc_plant_reset(p);
    publish(p, out);
    return 0;
}

/*
 * Plant.step (auvftc_plant_step): advance by h [s] with tau (3) [N, N, N.m] held; out
 * (25) the published state after the step. Returns 0, or -1 with the core's message in
 * msg (AUVFTC_ERR_LEN bytes) and the plant and out unchanged.
 */
int auvftc_plant_lib_step(void *plant, const double *tau, double h, double *out, char *msg)
{
    auvftc_plant *p = (auvftc_plant *)plant;
    auvftc_err e;
    if (auvftc_plant_step(p, tau, h, &e)) return fail_out(&e, msg);
    publish(p, out);
    return 0;
}
