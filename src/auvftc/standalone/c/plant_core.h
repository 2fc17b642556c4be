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
 * `kernel`, which only chooses between two Python paths of the same RK4. */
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
} auvftc_plant;

/* The parameter integrator from its string: 0, or -1 with the FMU's check_choice message
 * ("parameter 'integrator' must be one of rk4, solve_ivp; got 'x'") */
int auvftc_plant_integrator_from_string(const char *value, int *out, auvftc_err *err);

/* Validate cfg and the vehicle as AUVPlant.configure does (PlantConfig.__post_init__,
 * then the inline vehicle, VehicleParams.__post_init__; same order, messages naming the
 * FMU variables), then reset. On error plant is unchanged. */
int auvftc_plant_init(auvftc_plant *plant, const auvftc_plant_config *cfg,
                      const auvftc_vehicle *vehicle, auvftc_err *err);

/* Plant.reset: t = 0, x = x0, the streams restarted from the seed, d_c, w and y drawn. */
void auvftc_plant_reset(auvftc_plant *plant);

/* Plant.step: advance by h [s] (> 0, finite) with the applied tau [N, N, N.m] (finite)
 * held. Refused (plant unchanged) for a bad tau or h, a step needing more than
 * max_substeps integrator steps, or a state that became non-finite. */
int auvftc_plant_step(auvftc_plant *plant, const double tau[3], double h, auvftc_err *err);

#endif
