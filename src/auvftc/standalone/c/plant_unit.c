/* The standalone AUVPlant FMU: its variables (fmus/AUVPlant.py, the same model
 * description) mapped onto the plant core (plant_core.h). */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include "auvftc_fmi2.h"
#include "auvftc_vehicle.h"
#include "plant_core.h"

static const char *const STATE[] = {"x", "y", "psi", "u", "v", "r"};
static const char *const INPUT[] = {"X", "Y", "N"};
static const char *const NED[] = {"x", "y"};
/* vehicle.M[i,j] entries of the inline model (fmus/AUVPlant.py _M_ENTRIES) */
static const int M_ENTRIES[4][2] = {{0, 0}, {1, 1}, {1, 2}, {2, 2}};

typedef struct {
    auvftc_plant plant;
    int i_tau[3], i_eta[3], i_nu[3], i_y[6], i_dc[2];
} PlantUnit;

static void publish(PlantUnit *u, auvftc_store *s)
{
    for (int k = 0; k < 3; k++) {
        s->num[u->i_eta[k]] = u->plant.x[k];
        s->num[u->i_nu[k]] = u->plant.x[3 + k];
    }
    for (int k = 0; k < 6; k++) s->num[u->i_y[k]] = u->plant.y[k];
    for (int k = 0; k < 2; k++) s->num[u->i_dc[k]] = u->plant.d_c[k];
}

static int reals(const auvftc_store *s, const char *prefix, const char *const *names,
                 int n, double *out, auvftc_err *err)
{
    int idx[6];
    if (auvftc_indices(s, prefix, names, n, AUVFTC_REAL, idx, err) != 0) return -1;
    for (int k = 0; k < n; k++) out[k] = s->num[idx[k]];
    return 0;
}

static int real(const auvftc_store *s, const char *name, double *out, auvftc_err *err)
{
    int i = auvftc_index(s, name, AUVFTC_REAL, err);
    if (i < 0) return -1;
    *out = s->num[i];
    return 0;
}

/* the inline vehicle (inline_model = true): the model file's limits with the
 * vehicle.* entries (AUVPlant._vehicle) */
static int inline_vehicle(const auvftc_store *s, auvftc_vehicle *v, auvftc_err *err)
{
    char name[64];
    for (int k = 0; k < 4; k++) {
        const int i = M_ENTRIES[k][0], j = M_ENTRIES[k][1];
        double value;
        snprintf(name, sizeof name, "vehicle.M[%d,%d]", i + 1, j + 1);
        if (real(s, name, &value, err) != 0) return -1;
        if (i == j && !(value > 0))
            return auvftc_fail(err, "parameter '%s' = %.17g: a mass or inertia must be "
                               "positive", name, value);
        v->M[3 * i + j] = v->M[3 * j + i] = value;
    }
    v->M[1] = v->M[2] = v->M[3] = v->M[6] = 0.0;
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            snprintf(name, sizeof name, "vehicle.D[%d,%d]", i + 1, j + 1);
            if (real(s, name, &v->D_lin[3 * i + j], err) != 0) return -1;
        }
    for (int i = 0; i < 3; i++) {
        snprintf(name, sizeof name, "vehicle.D_quad[%d]", i + 1);
        if (real(s, name, &v->D_quad[i], err) != 0) return -1;
    }
    return 0;
}

static int choice(const char *value, const char *name, const char *const *choices, int n,
                  const char *listed, int *out, auvftc_err *err)
{
    for (int k = 0; k < n; k++)
        if (strcmp(value, choices[k]) == 0) {
            *out = k;
            return 0;
        }
    return auvftc_fail(err, "parameter '%s' must be one of %s; got '%s'", name, listed,
                       value);
}

static int configure(void *core, auvftc_store *s, const char *resources, auvftc_err *err)
{
    PlantUnit *u = (PlantUnit *)core;
    static const char *const KERNELS[] = {"reference", "fast"};
    auvftc_plant_config cfg;
    auvftc_plant_default_config(&cfg);
    int integrator, kernel, i;
    if ((i = auvftc_index(s, "integrator", AUVFTC_STRING, err)) < 0) return -1;
    if (auvftc_plant_integrator_from_string(auvftc_str(s, i), &integrator, err) != 0)
        return -1;
    cfg.integrator = integrator;
    /* kernel only chooses between the Python FMU's two paths of the same RK4 */
    if ((i = auvftc_index(s, "kernel", AUVFTC_STRING, err)) < 0) return -1;
    if (choice(auvftc_str(s, i), "kernel", KERNELS, 2, "reference, fast", &kernel, err) != 0)
        return -1;
    if (reals(s, "x0.", STATE, 6, cfg.x0, err) != 0 ||
        reals(s, "meas_std.", STATE, 6, cfg.meas_std, err) != 0 ||
        reals(s, "drift0.", NED, 2, cfg.drift0, err) != 0 ||
        reals(s, "current.", NED, 2, cfg.current, err) != 0 ||
        reals(s, "process_std.", INPUT, 3, cfg.process_std, err) != 0 ||
        real(s, "drift_sigma", &cfg.drift_sigma, err) != 0 ||
        real(s, "drift_bound", &cfg.drift_bound, err) != 0 ||
        real(s, "max_step", &cfg.max_step, err) != 0 ||
        real(s, "rtol", &cfg.rtol, err) != 0 || real(s, "atol", &cfg.atol, err) != 0)
        return -1;
    if ((i = auvftc_index(s, "meas_noise", AUVFTC_BOOLEAN, err)) < 0) return -1;
    cfg.meas_noise = s->num[i] != 0;
    /* the seed is unsigned 32-bit; the fmi2Integer (signed 32-bit) carries its bits */
    if ((i = auvftc_index(s, "seed", AUVFTC_INTEGER, err)) < 0) return -1;
    cfg.seed = (uint32_t)(int32_t)s->num[i];
    if ((i = auvftc_index(s, "max_substeps", AUVFTC_INTEGER, err)) < 0) return -1;
    cfg.max_substeps = (int32_t)s->num[i];

    auvftc_vehicle vehicle;
    if ((i = auvftc_index(s, "model", AUVFTC_STRING, err)) < 0) return -1;
    if (auvftc_load_vehicle(auvftc_str(s, i), resources, &vehicle, err) != 0) return -1;
    if ((i = auvftc_index(s, "inline_model", AUVFTC_BOOLEAN, err)) < 0) return -1;
    if (s->num[i] != 0 && inline_vehicle(s, &vehicle, err) != 0) return -1;

    if (auvftc_indices(s, "tau.", INPUT, 3, AUVFTC_REAL, u->i_tau, err) != 0 ||
        auvftc_indices(s, "eta.", STATE, 3, AUVFTC_REAL, u->i_eta, err) != 0 ||
        auvftc_indices(s, "nu.", STATE + 3, 3, AUVFTC_REAL, u->i_nu, err) != 0 ||
        auvftc_indices(s, "y.", STATE, 6, AUVFTC_REAL, u->i_y, err) != 0 ||
        auvftc_indices(s, "d_c.", NED, 2, AUVFTC_REAL, u->i_dc, err) != 0)
        return -1;
    if (auvftc_plant_init(&u->plant, &cfg, &vehicle, err) != 0) return -1;
    publish(u, s);
    return 0;
}

static int step(void *core, auvftc_store *s, double t, double h, auvftc_err *err)
{
    (void)t;
    PlantUnit *u = (PlantUnit *)core;
    double tau[3];
    for (int k = 0; k < 3; k++) tau[k] = s->num[u->i_tau[k]];
    if (auvftc_plant_step(&u->plant, tau, h, err) != 0) return -1;
    publish(u, s);
    return 0;
}

const auvftc_unit auvftc_unit_AUVPlant = {
    "AUVPlant", sizeof(PlantUnit), configure, NULL, step, NULL};
