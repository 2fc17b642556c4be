/* The standalone AUVPlant FMU: its variables (fmus/AUVPlant.py, the same model
 * description) mapped onto the plant core (plant_core.h).
 *
 * With the aiding sensors (docs/spec.md §1, "Aiding sensors"): the parameters aiding and
 * fix_* / heading2_* go to the core, which checks them as the Python FMU does and runs
 * the suite on its streams; the outputs fix.x, fix.y, fix.t, fix.valid, heading2 and
 * heading2_bias are published each step (with aiding = false they stay 0 / false, the
 * Python FMU's outputs then). */
#include <math.h>
#include <stddef.h>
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
/* the aiding sensors' parameters (auvftc.model.aiding.AidingConfig, in its order) and
 * their fields of the core's config */
static const struct {
    const char *name;
    size_t offset;
} AIDING[] = {
    {"fix_period_s", offsetof(auvftc_aiding_config, fix_period_s)},
    {"fix_std", offsetof(auvftc_aiding_config, fix_std)},
    {"fix_latency_s", offsetof(auvftc_aiding_config, fix_latency_s)},
    {"fix_outlier_rate", offsetof(auvftc_aiding_config, fix_outlier_rate)},
    {"fix_outlier_size", offsetof(auvftc_aiding_config, fix_outlier_size)},
    {"fix_dropout_rate", offsetof(auvftc_aiding_config, fix_dropout_rate)},
    {"heading2_std", offsetof(auvftc_aiding_config, heading2_std)},
    {"heading2_rw", offsetof(auvftc_aiding_config, heading2_rw)},
    {"heading2_bias0", offsetof(auvftc_aiding_config, heading2_bias0)}};
/* the aiding outputs (Reals; fix.valid is the Boolean) */
static const char *const FIX[] = {"x", "y", "t"};
static const char *const HEADING2[] = {"heading2", "heading2_bias"};

typedef struct {
    auvftc_plant plant;
    int i_tau[3], i_eta[3], i_nu[3], i_y[6], i_dc[2];
    int i_fix[3], i_fix_valid, i_heading2[2];
} PlantUnit;

static void publish(PlantUnit *u, auvftc_store *s)
{
    const auvftc_aiding *a = &u->plant.aiding;
    for (int k = 0; k < 3; k++) {
        s->num[u->i_eta[k]] = u->plant.x[k];
        s->num[u->i_nu[k]] = u->plant.x[3 + k];
    }
    for (int k = 0; k < 6; k++) s->num[u->i_y[k]] = u->plant.y[k];
    for (int k = 0; k < 2; k++) s->num[u->i_dc[k]] = u->plant.d_c[k];
    /* the aiding state is all zero with aiding off: the start values (0, false) */
    for (int k = 0; k < 3; k++) s->num[u->i_fix[k]] = a->last[k];
    s->num[u->i_fix_valid] = a->fix_valid ? 1.0 : 0.0;
    s->num[u->i_heading2[0]] = a->heading2;
    s->num[u->i_heading2[1]] = a->bias;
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

/* the aiding parameters into the core's config (the core checks them) */
static int read_aiding(const auvftc_store *s, auvftc_aiding_config *c, auvftc_err *err)
{
    auvftc_aiding_default_config(c);
    for (size_t k = 0; k < sizeof AIDING / sizeof AIDING[0]; k++)
        if (real(s, AIDING[k].name, (double *)((char *)c + AIDING[k].offset), err) != 0)
            return -1;
    int i = auvftc_index(s, "aiding", AUVFTC_BOOLEAN, err);
    if (i < 0) return -1;
    c->enabled = s->num[i] != 0;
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
        auvftc_indices(s, "d_c.", NED, 2, AUVFTC_REAL, u->i_dc, err) != 0 ||
        auvftc_indices(s, "fix.", FIX, 3, AUVFTC_REAL, u->i_fix, err) != 0 ||
        auvftc_indices(s, "", HEADING2, 2, AUVFTC_REAL, u->i_heading2, err) != 0)
        return -1;
    if ((u->i_fix_valid = auvftc_index(s, "fix.valid", AUVFTC_BOOLEAN, err)) < 0) return -1;
    auvftc_aiding_config aiding;
    if (read_aiding(s, &aiding, err) != 0) return -1;
    if (auvftc_plant_init_aided(&u->plant, &cfg, &aiding, &vehicle, err) != 0) return -1;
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
