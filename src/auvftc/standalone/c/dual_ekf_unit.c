/* The standalone DualEKF FMU: its variables (auvftc.fmi.units.DualObserverSlave, the
 * same model description) mapped onto the dual EKF core (dual_ekf_core.h). */
#include <stdio.h>
#include <string.h>

#include "auvftc_fmi2.h"
#include "auvftc_settings.h"
#include "auvftc_vehicle.h"
#include "dual_ekf_core.h"

static const char *const STATE[] = {"x", "y", "psi", "u", "v", "r"};
static const char *const INPUT[] = {"X", "Y", "N"};
static const char *const NED[] = {"x", "y"};
static const char *const I2[] = {"[1]", "[2]"};
static const char *const I3[] = {"[1]", "[2]", "[3]"};
static const char *const FIX[] = {"x", "y", "t"};
static const char *const I6[] = {"[1]", "[2]", "[3]", "[4]", "[5]", "[6]"};

typedef struct {
    dual_ekf_core core;
    int i_y[6], i_u[3];
    int i_x_hat[6], i_gamma[3], i_P[6], i_innovation, i_step_time, i_status, i_d_hat[2];
    int i_Pw[3], i_detection[3], i_detected[3], i_adapting, i_change, i_drift_selected;
    int i_sensor_fault[6], i_sensor_bias[6], i_sensor_time;
    /* the aiding sensors (ObserverSlave._aiding_variables): fix.x, fix.y, fix.t,
     * fix.valid, heading2 in; aiding_fault[1..2], aiding_detection_time[1..2],
     * heading2_bias_hat out */
    int i_fix[3], i_fix_valid, i_heading2;
    int i_aiding_fault[2], i_aiding_time[2], i_h2_bias;
} DualUnit;

/* ---- the settings API over dual_ekf_fields ------------------------------------------ */
static void field(size_t i, auvftc_setting_info *out)
{
    const dual_ekf_field *f = &dual_ekf_fields[i];
    out->key = f->key;
    out->type = (int)f->type;     /* DEKF_REAL.. DEKF_CHOICE = AUVFTC_SET_REAL.. CHOICE */
    out->count = f->count;
    out->rows = f->rows;
    out->fmu_parameter = f->fmu_parameter;
}

AUVFTC_SETTINGS_SETTERS(dual_ekf, dual_ekf_config)

static void reset_table(void *cfg, const char *table)
{
    dual_ekf_config defaults;
    dual_ekf_config_defaults(&defaults);
    dual_ekf_config *c = (dual_ekf_config *)cfg;
    if (strcmp(table, "fdi") == 0) c->fdi = defaults.fdi;
    else if (strcmp(table, "sensor_fdi") == 0) c->sensor_fdi = defaults.sensor_fdi;
    else if (strcmp(table, "aiding") == 0) c->aiding = defaults.aiding;
}

static const auvftc_settings_api API = {0, field, dual_ekf_api_set_real, dual_ekf_api_set_diag,
                                        dual_ekf_api_set_int, dual_ekf_api_set_choice,
                                        dual_ekf_api_preset, reset_table};

/* ---- the unit ----------------------------------------------------------------------- */
static int bind(DualUnit *u, const auvftc_store *s, auvftc_err *err)
{
    const auvftc_type R = AUVFTC_REAL, B = AUVFTC_BOOLEAN;
    if (auvftc_indices(s, "y.", STATE, 6, R, u->i_y, err) != 0 ||
        auvftc_indices(s, "u.", INPUT, 3, R, u->i_u, err) != 0 ||
        auvftc_indices(s, "x_hat.", STATE, 6, R, u->i_x_hat, err) != 0 ||
        auvftc_indices(s, "gamma_hat", I3, 3, R, u->i_gamma, err) != 0 ||
        auvftc_indices(s, "P_diag", I6, 6, R, u->i_P, err) != 0 ||
        auvftc_indices(s, "d_hat.", NED, 2, R, u->i_d_hat, err) != 0 ||
        auvftc_indices(s, "Pw_diag", I3, 3, R, u->i_Pw, err) != 0 ||
        auvftc_indices(s, "detection_time", I3, 3, R, u->i_detection, err) != 0 ||
        auvftc_indices(s, "fault_detected", I3, 3, B, u->i_detected, err) != 0 ||
        auvftc_indices(s, "sensor_fault", I6, 6, B, u->i_sensor_fault, err) != 0 ||
        auvftc_indices(s, "sensor_bias_hat", I6, 6, R, u->i_sensor_bias, err) != 0 ||
        auvftc_indices(s, "fix.", FIX, 3, R, u->i_fix, err) != 0 ||
        auvftc_indices(s, "aiding_fault", I2, 2, B, u->i_aiding_fault, err) != 0 ||
        auvftc_indices(s, "aiding_detection_time", I2, 2, R, u->i_aiding_time, err) != 0)
        return -1;
    if ((u->i_innovation = auvftc_index(s, "innovation_norm", R, err)) < 0 ||
        (u->i_step_time = auvftc_index(s, "step_time", R, err)) < 0 ||
        (u->i_status = auvftc_index(s, "status", AUVFTC_INTEGER, err)) < 0 ||
        (u->i_adapting = auvftc_index(s, "adapting", B, err)) < 0 ||
        (u->i_change = auvftc_index(s, "change_stat", R, err)) < 0 ||
        (u->i_drift_selected = auvftc_index(s, "drift_selected", B, err)) < 0 ||
        (u->i_sensor_time = auvftc_index(s, "sensor_detection_time", R, err)) < 0 ||
        (u->i_fix_valid = auvftc_index(s, "fix.valid", B, err)) < 0 ||
        (u->i_heading2 = auvftc_index(s, "heading2", R, err)) < 0 ||
        (u->i_h2_bias = auvftc_index(s, "heading2_bias_hat", R, err)) < 0)
        return -1;
    return 0;
}

static int configure(void *core, auvftc_store *s, const char *resources, auvftc_err *err)
{
    DualUnit *u = (DualUnit *)core;
    auvftc_settings_api api = API;
    api.n_fields = dual_ekf_n_fields;
    if (bind(u, s, err) != 0) return -1;
    int i = auvftc_index(s, "model", AUVFTC_STRING, err);
    if (i < 0) return -1;
    auvftc_vehicle vehicle;
    if (auvftc_load_vehicle(auvftc_str(s, i), resources, &vehicle, err) != 0) return -1;
    dual_ekf_config cfg;
    dual_ekf_config_defaults(&cfg);
    if (auvftc_apply_settings(&cfg, &api, s, err) != 0) return -1;
    if (dual_ekf_core_init(&u->core, &cfg, &vehicle, err) != 0) return -1;
    /* ObserverSlave.configure: only x_hat is published before the first sample */
    for (int k = 0; k < 6; k++) s->num[u->i_x_hat[k]] = u->core.cfg.x0[k];
    return 0;
}

static double on_host_axis(double t, double start_time)
{
    return t >= 0 ? t + start_time : t;   /* the library counts from its first sample */
}

static int sample(void *core, auvftc_store *s, double t_k, auvftc_err *err)
{
    DualUnit *u = (DualUnit *)core;
    double y[6], in[3];
    for (int k = 0; k < 6; k++) y[k] = s->num[u->i_y[k]];
    for (int k = 0; k < 3; k++) in[k] = s->num[u->i_u[k]];
    /* ObserverSlave.sample: the aiding sample only with the fusion on; fix.t from the
     * host's time axis to the library's */
    dual_ekf_aid aid;
    const int aided = u->core.cfg.aiding.enabled;
    if (aided) {
        aid.fix_x = s->num[u->i_fix[0]];
        aid.fix_y = s->num[u->i_fix[1]];
        aid.fix_t = s->num[u->i_fix[2]] - s->start_time;
        aid.fix_valid = s->num[u->i_fix_valid] != 0.0;
        aid.heading2 = s->num[u->i_heading2];
    }
    const double started = auvftc_wall_time();
    if (dual_ekf_core_step_aided(&u->core, y, in, aided ? &aid : NULL, err) != 0) return -1;
    const double took = auvftc_wall_time() - started;
    const dual_ekf_outputs *o = &u->core.out;
    double *v = s->num;
    for (int k = 0; k < 6; k++) {
        v[u->i_x_hat[k]] = o->x_hat[k];
        v[u->i_P[k]] = o->P_diag[k];
        v[u->i_sensor_fault[k]] = o->sensor_fault[k] ? 1.0 : 0.0;
        v[u->i_sensor_bias[k]] = o->sensor_bias_hat[k];
    }
    for (int k = 0; k < 3; k++) {
        v[u->i_gamma[k]] = o->gamma_hat[k];
        v[u->i_Pw[k]] = o->Pw_diag[k];
        v[u->i_detection[k]] = on_host_axis(o->detection_time[k], s->start_time);
        v[u->i_detected[k]] = o->fault_detected[k] ? 1.0 : 0.0;
    }
    for (int k = 0; k < 2; k++) v[u->i_d_hat[k]] = o->d_hat[k];
    v[u->i_innovation] = o->innovation_norm;
    v[u->i_step_time] = took > 0 ? took : 0.0;
    v[u->i_status] = o->status ? 1 : 0;
    v[u->i_adapting] = o->adapting ? 1.0 : 0.0;
    v[u->i_change] = o->change_stat;
    v[u->i_drift_selected] = o->drift_selected ? 1.0 : 0.0;
    v[u->i_sensor_time] = on_host_axis(o->sensor_detection_time, s->start_time);
    for (int k = 0; k < 2; k++) {
        v[u->i_aiding_fault[k]] = o->aiding_fault[k] ? 1.0 : 0.0;
        v[u->i_aiding_time[k]] = on_host_axis(o->aiding_detection_time[k], s->start_time);
    }
    v[u->i_h2_bias] = o->heading2_bias_hat;
    if (o->status != 0) {   /* ObserverSlave.sample logs the held sample as a warning */
        auvftc_fail(err, "t = %g s: %s", t_k, o->message);
        return AUVFTC_WARNING;
    }
    return 0;
}

static double sample_period(const void *core)
{
    return ((const DualUnit *)core)->core.cfg.Ts;
}

const auvftc_unit auvftc_unit_DualEKF = {
    "DualEKF", sizeof(DualUnit), configure, sample_period, NULL, sample};
