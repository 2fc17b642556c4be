/* The DualEKF core as one shared library for ctypes: what the Python DualEKF's fast path
 * (kernel = "fast", auvftc.observers.kernel.core) and tests/test_standalone_dual_ekf.py
 * call, so that the numerics of a sample exist once (dual_ekf_core.h; docs/observers.md
 * "The compiled fast path").
 *
 * A unity build: auvftc.clib compiles one source per library (its key hashes the files
 * included here), so the translation units the standalone DualEKF FMU links
 * (src/auvftc/standalone/build.py UNITS["DualEKF"]: dual_ekf_core.c, sensor_fdi_core.c,
 * dual_ekf_step.c, and auvftc_core.c of the layer) are included one after the other. Their
 * file-scope names that coincide (each file is written as its own translation unit) are
 * renamed around the include by the macros below; nothing else changes, so the library
 * computes the FMU's bits.
 *
 * The entry points take flat arrays (no structs cross the boundary but the opaque core and
 * config buffers, whose sizes the caller asks for): dekf_lib_*.
 *
 * Strict C11, libc and libm only; no globals but constant tables; no I/O.
 */
#include "auvftc_core.c"
#include "sensor_fdi_core.c"

/* sensor_fdi_core.c's NMAX is SFDI_NMAX, dual_ekf_step.c's the same 8 (a redefinition
 * with other tokens is an error); its NG is dual_ekf_step.c's too */
#undef NMAX
#undef NG

/* dual_ekf_step.c: its Layout / layout and the offsets of its prediction vector PR_* have
 * twins (equal by construction, tests/test_standalone_dual_ekf.py) in dual_ekf_core.c */
#define Layout dekf_step_Layout
#define layout dekf_step_layout
#define PR_XP DEKF_STEP_PR_XP
#define PR_PP DEKF_STEP_PR_PP
#define PR_DXP DEKF_STEP_PR_DXP
#define PR_DPP DEKF_STEP_PR_DPP
#define PR_PHI DEKF_STEP_PR_PHI
#define PR_QD DEKF_STEP_PR_QD
#define PR_EPS DEKF_STEP_PR_EPS
#define PR_SIZE DEKF_STEP_PR_SIZE
#include "../../observers/kernel/dual_ekf_step.c"
#undef Layout
#undef layout
#undef PR_XP
#undef PR_PP
#undef PR_DXP
#undef PR_DPP
#undef PR_PHI
#undef PR_QD
#undef PR_EPS
#undef PR_SIZE

/* dual_ekf_core.c's scaled_noise has a twin in sensor_fdi_core.c */
#define scaled_noise dekf_core_scaled_noise
#include "dual_ekf_core.c"
#undef scaled_noise

#include <math.h>
#include <string.h>

size_t dekf_lib_core_size(void);
size_t dekf_lib_config_size(void);
size_t dekf_lib_n_fields(void);
const char *dekf_lib_field(size_t i, int *type, int *count, int *rows, size_t *offset,
                           int *fmu, char *choices, size_t len);
int dekf_lib_init(dual_ekf_core *core, const dual_ekf_config *cfg, const double *veh29,
                  char *msg);
void dekf_lib_outputs(const dual_ekf_core *core, double *o, char *msg);
int dekf_lib_step(dual_ekf_core *core, const double *y, const double *u, double *o,
                  char *msg);
int dekf_lib_filter(const dual_ekf_core *core, int which, double *s, double *extra);
void dekf_lib_set_filter(dual_ekf_core *core, int which, const double *s);
void dekf_lib_outputs_aided(const dual_ekf_core *core, double *o, char *msg);
int dekf_lib_step_aided(dual_ekf_core *core, const double *y, const double *u,
                        const double *aid, double *o, char *msg);
size_t dekf_lib_aiding_size(void);
int dekf_lib_aiding(const dual_ekf_core *core, int which, double *a);

/* the sizes of the opaque buffers and of the field table (dual_ekf_core.h) */
size_t dekf_lib_core_size(void) { return sizeof(dual_ekf_core); }
size_t dekf_lib_config_size(void) { return sizeof(dual_ekf_config); }
size_t dekf_lib_n_fields(void) { return dual_ekf_n_fields; }

/* field i of the table (dual_ekf_fields): its key, and in the pointers its type, count,
 * rows, offset and fmu_parameter; the choices joined by ',' into `choices` (len bytes) */
const char *dekf_lib_field(size_t i, int *type, int *count, int *rows, size_t *offset,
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
 * psi_max (auvftc.model.vehicle.VehicleParams) */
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

/* dual_ekf_core_init with the vehicle as 29 doubles; the message (AUVFTC_ERR_LEN bytes)
 * into msg. Nonzero: cfg refused, core untouched. */
int dekf_lib_init(dual_ekf_core *core, const dual_ekf_config *cfg, const double *veh29,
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

/* the latest outputs (core->out) as 47 doubles: x_hat (6), gamma_hat (3), P_diag (6),
 * innovation_norm, step_time, status, d_hat (2), Pw_diag (3), detection_time (3),
 * fault_detected (3), adapting, change_stat, drift_selected, sensor_fault (6),
 * sensor_bias_hat (6), sensor_detection_time, t, k; the status message into msg
 * (AUVFTC_ERR_LEN bytes) */
void dekf_lib_outputs(const dual_ekf_core *core, double *o, char *msg)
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

/* one sample (dual_ekf_core_step) and its outputs (dekf_lib_outputs). Nonzero only for
 * a core that was not initialised (the message into msg). */
int dekf_lib_step(dual_ekf_core *core, const double *y, const double *u, double *o,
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
    dekf_lib_outputs(core, o, msg);
    return 0;
}

/* filter `which` (0 the main one, 1 the drift-free twin): returns its n; its state into s
 * (dual_ekf_step's layout(n): layout(n).size <= DEKF_STATE_MAX doubles); into extra (14
 * doubles):
 * change_stat, fast_end, adapting, innovation_norm, the core's drift_llr, drift_evidence,
 * drift_selected, k (the next sample's index), then the filter's fault detector:
 * detected (3), detection_time (3) */
int dekf_lib_filter(const dual_ekf_core *core, int which, double *s, double *extra)
{
    const dual_ekf_filter *f = which ? &core->alt : &core->main;
    int i;
    memcpy(s, f->s, (size_t)layout(f->n).size * sizeof(double));
    extra[0] = f->change_stat;
    extra[1] = (double)f->fast_end;
    extra[2] = f->adapting;
    extra[3] = f->innovation_norm;
    extra[4] = core->drift_llr;
    extra[5] = (double)core->drift_evidence;
    extra[6] = core->drift_selected;
    extra[7] = (double)core->k;
    for (i = 0; i < 3; i++) {
        extra[8 + i] = f->detected[i];
        extra[11 + i] = isfinite(f->detection_time[i]) ? f->detection_time[i] : -1.0;
    }
    return f->n;
}

/* overwrite filter `which`'s state (layout(n).size doubles read): for tests that put the
 * filter where a sample fails, and the Python wrapper's writable state */
void dekf_lib_set_filter(dual_ekf_core *core, int which, const double *s)
{
    dual_ekf_filter *f = which ? &core->alt : &core->main;
    memcpy(f->s, s, (size_t)layout(f->n).size * sizeof(double));
}

/* the latest outputs as dekf_lib_outputs' 47 doubles and the aiding fusion's 5 after
 * them: aiding_fault (2), aiding_detection_time (2), heading2_bias_hat */
void dekf_lib_outputs_aided(const dual_ekf_core *core, double *o, char *msg)
{
    const dual_ekf_outputs *p = &core->out;
    dekf_lib_outputs(core, o, msg);
    o[47] = p->aiding_fault[0];
    o[48] = p->aiding_fault[1];
    o[49] = p->aiding_detection_time[0];
    o[50] = p->aiding_detection_time[1];
    o[51] = p->heading2_bias_hat;
}

/* one sample with the aiding sensors' sample aid (dual_ekf_core_step_aided): aid the 5
 * doubles fix_x, fix_y, fix_t (library axis), fix_valid (nonzero: a new fix), heading2,
 * or NULL (no aiding data this sample); the outputs as dekf_lib_outputs_aided (52). Nonzero
 * only for a core that was not initialised (the message into msg). */
int dekf_lib_step_aided(dual_ekf_core *core, const double *y, const double *u,
                        const double *aid, double *o, char *msg)
{
    auvftc_err err;
    dual_ekf_aid a;
    int rc;
    err.text[0] = '\0';
    if (aid != NULL) {
        a.fix_x = aid[0];
        a.fix_y = aid[1];
        a.fix_t = aid[2];
        a.fix_valid = aid[3] != 0.0;       /* bool(fix_valid): NaN counts as true */
        a.heading2 = aid[4];
    }
    rc = dual_ekf_core_step_aided(core, y, u, aid != NULL ? &a : NULL, &err);
    if (rc) {
        memcpy(msg, err.text, sizeof(err.text));
        return rc;
    }
    dekf_lib_outputs_aided(core, o, msg);
    return 0;
}

/* the doubles dekf_lib_aiding writes at most */
size_t dekf_lib_aiding_size(void) { return 14 + 3 * DEKF_AID_WINDOW_MAX + 2; }

/* filter `which`'s aiding state (observers.aiding.AidingState): returns its window L (0
 * when the fusion is off: nothing written); into a: b_hat, P_b, last_fix_t,
 * outlier_until, pos, seen, rate_alarm_t, d_pos, d_seen, flags (2), fix_rejected,
 * flag_time (2), then h2_window (L + 1), r_window (L + 1), d_window (L) */
int dekf_lib_aiding(const dual_ekf_core *core, int which, double *a)
{
    const dual_ekf_aiding_state *s = which ? &core->alt.aiding : &core->main.aiding;
    const int L = core->aid.L;
    int i, j = 0;
    if (!core->cfg.aiding.enabled) return 0;
    a[j++] = s->b_hat;
    a[j++] = s->P_b;
    a[j++] = s->last_fix_t;
    a[j++] = s->outlier_until;
    a[j++] = (double)s->pos;
    a[j++] = (double)s->seen;
    a[j++] = s->rate_alarm_t;
    a[j++] = (double)s->d_pos;
    a[j++] = (double)s->d_seen;
    a[j++] = s->flags[0];
    a[j++] = s->flags[1];
    a[j++] = (double)s->fix_rejected;
    a[j++] = s->flag_time[0];
    a[j++] = s->flag_time[1];
    for (i = 0; i <= L; i++) a[j++] = s->h2_window[i];
    for (i = 0; i <= L; i++) a[j++] = s->r_window[i];
    for (i = 0; i < L; i++) a[j++] = s->d_window[i];
    return L;
}
