/* Test-only entry points of the DualEKF core (tests/test_standalone_dual_ekf.py drives the
 * core through ctypes with flat arrays; linked with auvftc_core.c). Not part of the FMU.
 */
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "dual_ekf_core.h"

size_t dekf_test_core_size(void);
size_t dekf_test_config_size(void);
size_t dekf_test_n_fields(void);
const char *dekf_test_field(size_t i, int *type, int *count, int *rows, size_t *offset,
                            int *fmu, char *choices, size_t len);
int dekf_test_init(dual_ekf_core *core, const dual_ekf_config *cfg, const double *veh29,
                   char *msg);
void dekf_test_outputs(const dual_ekf_core *core, double *o, char *msg);
int dekf_test_step(dual_ekf_core *core, const double *y, const double *u, double *o,
                   char *msg);
int dekf_test_filter(const dual_ekf_core *core, int which, double *s, double *extra);
void dekf_test_set_filter(dual_ekf_core *core, int which, const double *s);

size_t dekf_test_core_size(void) { return sizeof(dual_ekf_core); }
size_t dekf_test_config_size(void) { return sizeof(dual_ekf_config); }
size_t dekf_test_n_fields(void) { return dual_ekf_n_fields; }

/* field i of the table; choices joined by ',' into `choices` (len bytes) */
const char *dekf_test_field(size_t i, int *type, int *count, int *rows, size_t *offset,
                            int *fmu, char *choices, size_t len)
{
    const dual_ekf_field *f = &dual_ekf_fields[i];
    int j;
    *type = (int)f->type;
    *count = f->count;
    *rows = f->rows;
    *offset = f->offset;
    *fmu = f->fmu_parameter;
    choices[0] = '\0';
    if (f->choices)
        for (j = 0; f->choices[j] != NULL; j++) {
            if (j) strncat(choices, ",", len - strlen(choices) - 1);
            strncat(choices, f->choices[j], len - strlen(choices) - 1);
        }
    return f->key;
}

/* the vehicle from 29 doubles: M (9), D_lin (9), D_quad (3), tau_min, tau_max, r_max,
 * psi_max */
static void vehicle(const double *v, auvftc_vehicle *veh)
{
    memcpy(veh->M, v, 9 * sizeof(double));
    memcpy(veh->D_lin, v + 9, 9 * sizeof(double));
    memcpy(veh->D_quad, v + 18, 3 * sizeof(double));
    memcpy(veh->tau_min, v + 21, 3 * sizeof(double));
    memcpy(veh->tau_max, v + 24, 3 * sizeof(double));
    veh->r_max = v[27];
    veh->psi_max = v[28];
}

int dekf_test_init(dual_ekf_core *core, const dual_ekf_config *cfg, const double *veh29,
                   char *msg)
{
    auvftc_vehicle veh;
    auvftc_err err;
    int rc;
    err.text[0] = '\0';
    vehicle(veh29, &veh);
    rc = dual_ekf_core_init(core, cfg, &veh, &err);
    memcpy(msg, err.text, sizeof(err.text));
    return rc;
}

#define DEKF_TEST_NOUT 47

/* the outputs as 47 doubles: x_hat (6), gamma_hat (3), P_diag (6), innovation_norm,
 * step_time, status, d_hat (2), Pw_diag (3), detection_time (3), fault_detected (3),
 * adapting, change_stat, drift_selected, sensor_fault (6), sensor_bias_hat (6),
 * sensor_detection_time, t, k; the status message into msg (AUVFTC_ERR_LEN bytes) */
void dekf_test_outputs(const dual_ekf_core *core, double *o, char *msg)
{
    const dual_ekf_outputs *p = &core->out;
    int i, j = 0;
    for (i = 0; i < 6; i++) o[j++] = p->x_hat[i];
    for (i = 0; i < 3; i++) o[j++] = p->gamma_hat[i];
    for (i = 0; i < 6; i++) o[j++] = p->P_diag[i];
    o[j++] = p->innovation_norm;
    o[j++] = p->step_time;
    o[j++] = p->status;
    for (i = 0; i < 2; i++) o[j++] = p->d_hat[i];
    for (i = 0; i < 3; i++) o[j++] = p->Pw_diag[i];
    for (i = 0; i < 3; i++) o[j++] = p->detection_time[i];
    for (i = 0; i < 3; i++) o[j++] = p->fault_detected[i];
    o[j++] = p->adapting;
    o[j++] = p->change_stat;
    o[j++] = p->drift_selected;
    for (i = 0; i < 6; i++) o[j++] = p->sensor_fault[i];
    for (i = 0; i < 6; i++) o[j++] = p->sensor_bias_hat[i];
    o[j++] = p->sensor_detection_time;
    o[j++] = p->t;
    o[j++] = (double)p->k;
    memcpy(msg, p->message, sizeof(p->message));
}

int dekf_test_step(dual_ekf_core *core, const double *y, const double *u, double *o,
                   char *msg)
{
    auvftc_err err;
    int rc;
    err.text[0] = '\0';
    rc = dual_ekf_core_step(core, y, u, &err);
    if (rc) {
        memcpy(msg, err.text, sizeof(err.text));
        return rc;
    }
    dekf_test_outputs(core, o, msg);
    return 0;
}

/* filter `which` (0 the main one, 1 the drift-free twin): its n and its state
 * (dual_ekf_step's layout(n), DEKF_STATE_MAX doubles), then in extra: change_stat,
 * fast_end, adapting, innovation_norm and the core's drift_llr, drift_evidence,
 * drift_selected, k */
int dekf_test_filter(const dual_ekf_core *core, int which, double *s, double *extra)
{
    const dual_ekf_filter *f = which ? &core->alt : &core->main;
    memcpy(s, f->s, sizeof(f->s));
    extra[0] = f->change_stat;
    extra[1] = (double)f->fast_end;
    extra[2] = f->adapting;
    extra[3] = f->innovation_norm;
    extra[4] = core->drift_llr;
    extra[5] = (double)core->drift_evidence;
    extra[6] = core->drift_selected;
    extra[7] = (double)core->k;
    return f->n;
}

/* overwrite filter `which`'s state (layout(n) doubles): the tests put it where the
 * compiled sample declines (a block matrix of 1-norm above 64) */
void dekf_test_set_filter(dual_ekf_core *core, int which, const double *s)
{
    dual_ekf_filter *f = which ? &core->alt : &core->main;
    memcpy(f->s, s, sizeof(f->s));
}
