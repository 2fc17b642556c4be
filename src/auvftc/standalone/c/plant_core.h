/* The core of the standalone AUVPlant FMU: the simulated AUV of docs/spec.md §1 (true
 * state, drift and process forces, measurement), what auvftc.model.plant.Plant with a
 * PlantConfig computes and fmus/AUVPlant.py exposes, in C.
 *
 * integrator = rk4: the state is that of the Python plant to the last bit (the RK4 is the
 * compiled kernel the Python plant runs, src/auvftc/model/kernel/plant_rk4.c, linked in;
 * the noise draws are auvftc_random.h's, which the Python streams equal bit for bit).
 * integrator = solve_ivp: scipy's DOP853 with its step-size control, in C: not bit for
 * bit (numpy sums the stages with BLAS), the state agrees with the Python plant's to
 * about 1e-11 relative over 60 s; the disturbances stay bit for bit.
 *
 * The aiding sensors (docs/spec.md §1, "Aiding sensors"; auvftc.model.aiding.AidingSuite):
 * the acoustic position fix and the gyro heading heading2, from two streams of their own
 * (spawn keys (3,) and (4,) of the seed, after the plant's three), run after the rest of
 * the step, so x, y, d_c and w are the same with and without them; bit for bit the
 * Python suite. Off (aiding_cfg.enabled = 0, what auvftc_plant_init sets), the plant
 * draws nothing more and its aiding state stays zero.
 *
 * The contract of auvftc_core.h: the whole state is the plain struct below, a function
 * that fails leaves it as it was and writes a message naming the FMU variable.
 */
#ifndef AUVFTC_PLANT_CORE_H
#define AUVFTC_PLANT_CORE_H

#include <stdint.h>

#include "auvftc_core.h"
#include "auvftc_random.h"

/* plant.INTEGRATORS, in that order */
typedef enum { AUVFTC_INTEGRATOR_RK4 = 0, AUVFTC_INTEGRATOR_SOLVE_IVP = 1 } auvftc_integrator;

/* plant.MAX_SUBSTEPS: the default of max_substeps */
#define AUVFTC_PLANT_MAX_SUBSTEPS 1000000

/* Every field of PlantConfig (the FMU's parameters of the same names; units SI) except
 * `kernel`, which only chooses between two Python paths of the same RK4, and the aiding
 * sensors' (auvftc_aiding_config). */
typedef struct {
    double x0[6];             /* initial state [m, m, rad, m/s, m/s, rad/s] (x0.x ..) */
    double meas_std[6];       /* measurement noise std (>= 0) (meas_std.x ..) */
    int meas_noise;           /* 0/1: add the measurement noise to y */
    double drift_sigma;       /* random-walk drift intensity [N/sqrt(s)] (>= 0) */
    double drift_bound;       /* bound of the drift force magnitude [N] (>= 0) */
    double drift0[2];         /* initial NED drift force [N] (drift0.x, .y) */
    double current[2];        /* constant NED current velocity [m/s] (current.x, .y) */
    double process_std[3];    /* body-frame process force std [N, N, N.m] (>= 0) */
    uint32_t seed;            /* seed of the three streams */
    int integrator;           /* auvftc_integrator */
    double max_step;          /* largest RK4 step [s] (> 0) */
    double rtol, atol;        /* solve_ivp tolerances (> 0) */
    int32_t max_substeps;     /* most integrator steps of one step (>= 1) */
} auvftc_plant_config;

/* PlantConfig's defaults (plant.py; X0_THESIS, MEAS_STD_THESIS) */
void auvftc_plant_default_config(auvftc_plant_config *cfg);

/* aiding.FIX_TIME_TOLERANCE [s]: an instant (ping, delivery) this close to a
 * communication point counts as at it */
#define AUVFTC_FIX_TIME_TOLERANCE 1e-9
/* The most acoustic fixes in flight (taken, not yet delivered) the state holds (a plain
 * struct has fixed capacities). At most fix_latency_s / fix_period_s + 3 are ever in
 * flight (pings are taken at least a period apart, one per communication point, and
 * each is pending for the latency), so the plant refuses aiding with fix_latency_s >
 * AUVFTC_AIDING_MAX_LATENCY_PERIODS fix_period_s, and the queue never overflows. */
#define AUVFTC_AIDING_MAX_PENDING 64
#define AUVFTC_AIDING_MAX_LATENCY_PERIODS (AUVFTC_AIDING_MAX_PENDING - 4)

/* PlantConfig's aiding fields (auvftc.model.aiding.AidingConfig, in its order; the FMU
 * parameters of the same names; SI units) */
typedef struct {
    int enabled;              /* aiding: 0/1 */
    double fix_period_s;      /* time between acoustic pings [s] (> 0) */
    double fix_std;           /* fix noise sd per axis [m] (>= 0) */
    double fix_latency_s;     /* delay from a fix's time of validity to its delivery [s] */
    double fix_outlier_rate;  /* probability per fix of an outlier, in [0, 1] */
    double fix_outlier_size;  /* outlier size per axis [m] (>= 0), sign +-1 per axis */
    double fix_dropout_rate;  /* probability per ping that the fix is lost, in [0, 1] */
    double heading2_std;      /* white noise sd of heading2 [rad] (>= 0) */
    double heading2_rw;       /* its bias random walk intensity [rad/sqrt(s)] (>= 0) */
    double heading2_bias0;    /* its initial bias [rad] */
} auvftc_aiding_config;

/* AidingConfig's defaults, enabled = 0 (PlantConfig's aiding = false) */
void auvftc_aiding_default_config(auvftc_aiding_config *cfg);

/* The aiding sensors' state (AidingSuite's attributes) and their last sample. */
typedef struct {
    auvftc_rng rng_fix, rng_heading2;   /* aiding.AIDING_STREAMS "fix", "heading2" */
    double bias;              /* true heading2 bias b at t [rad] (AidingSuite.bias) */
    int64_t next_ping;        /* index n of the next ping (AidingSuite.next_ping) */
    int64_t n_pending;        /* fixes in flight, pending[0 .. n_pending - 1] */
    double pending[AUVFTC_AIDING_MAX_PENDING][4];   /* oldest first, each (t_due [s],
                                 fix_t [s], fix_x [m], fix_y [m]) (AidingSuite.pending) */
    double last[3];           /* the held fix (fix_x, fix_y, fix_t) (AidingSuite.last) */
    double heading2;          /* heading2 at t [rad] */
    int64_t fix_valid;        /* 1: a fix was delivered at t */
} auvftc_aiding;

/* The whole state of one plant. */
typedef struct {
    auvftc_plant_config cfg;
    auvftc_vehicle vehicle;
    double veh[24];           /* the vehicle constants as the kernel reads them (V_* of
                                 auv_dynamics.h: m11, m22, m23, M^-1, D_lin, D_quad) */
    auvftc_rng rng_measurement, rng_drift, rng_process;   /* disturbances.STREAMS */
    double t;                 /* time since reset [s] */
    double x[6];              /* true state */
    double y[6];              /* measurement of x at t */
    double d_c[3];            /* NED drift force acting over the next step [N, N, N.m] */
    double w[3];              /* body-frame process force over the next step */
    /* after every field above (their layout is that of the plant without aiding) */
    auvftc_aiding_config aiding_cfg;
    auvftc_aiding aiding;     /* all zero when aiding_cfg.enabled = 0 */
} auvftc_plant;

/* The parameter integrator from its string: 0, or -1 with the FMU's check_choice message
 * ("parameter 'integrator' must be one of rk4, solve_ivp; got 'x'") */
int auvftc_plant_integrator_from_string(const char *value, int *out, auvftc_err *err);

/* Validate cfg and the vehicle as AUVPlant.configure does (PlantConfig.__post_init__,
 * then the inline vehicle, VehicleParams.__post_init__; same order, messages naming the
 * FMU variables), then reset. On error plant is unchanged. */
int auvftc_plant_init(auvftc_plant *plant, const auvftc_plant_config *cfg,
                      const auvftc_vehicle *vehicle, auvftc_err *err);

/* auvftc_plant_init with the aiding sensors' settings (NULL: the defaults, off): cfg,
 * then aiding (AidingConfig.__post_init__, checked whether enabled or not; enabled, also
 * fix_latency_s <= AUVFTC_AIDING_MAX_LATENCY_PERIODS fix_period_s), then the vehicle,
 * then the reset. Returns 0; -1 for a refused setting; AUVFTC_PLANT_NUMERICAL (-2) when
 * the reset's aiding sample is not finite or fix_period_s is too small for its ping
 * schedule (Plant.__init__ raises NumericalError there). On error plant is unchanged. */
#define AUVFTC_PLANT_NUMERICAL (-2)
int auvftc_plant_init_aided(auvftc_plant *plant, const auvftc_plant_config *cfg,
                            const auvftc_aiding_config *aiding,
                            const auvftc_vehicle *vehicle, auvftc_err *err);

/* Plant.reset: t = 0, x = x0, the streams restarted from the seed, d_c, w and y drawn;
 * with aiding, the suite restarted and its sample at t = 0 taken (ping 0). It cannot
 * fail on an initialised plant: its draws are those auvftc_plant_init_aided made. */
void auvftc_plant_reset(auvftc_plant *plant);

/* Plant.step: advance by h [s] (> 0, finite) with the applied tau [N, N, N.m] (finite)
 * held; with aiding, then the suite's step (AidingSuite.step: the bias random walk over
 * h, then the sample at t + h). Refused (plant unchanged) for a bad tau or h, a step
 * needing more than max_substeps integrator steps, a state that became non-finite, or
 * a non-finite aiding value. */
int auvftc_plant_step(auvftc_plant *plant, const double tau[3], double h, auvftc_err *err);

#endif
