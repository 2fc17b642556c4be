/* The core of the standalone MPCRNN FMU (mpcrnn_core.h): the orchestration of one MPC-NPL
 * sample that auvftc.controllers.mpc (MPCNPL._step, build_problem_fast, _problem,
 * reference_preview_fast, _shift_maps), controllers/base.py (Controller.step and its
 * fallback), controllers/reference.py and controllers/excitation.py do in Python around the
 * two compiled kernels, which are linked as their own translation units and called as the
 * Python fast path calls them:
 *   mpc_build (controllers/kernel/mpc_build.c): y0, Ad, Bd, G, H, f (docs/spec.md §4 1-4);
 *   rnn_fast  (qp/rnn_fast.c): the projection network of docs/spec.md §5;
 * and, for qp_backend "daqp" / "osqp", the dense C solvers of auvftc_qp_dense.c (called as
 * DAQPSolver.solve / OSQPSolver.solve are, with MPCNPL._shifted_warm's warm start).
 * The scalar expressions follow the Python ones in the same order (compiled in ISO C, no
 * floating-point contraction), so that the inputs of both kernels are those of the Python
 * fast path and the outputs agree with the Python FMU's to rounding.
 */
#include "mpcrnn_core.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF   /* clang (zig cc) contracts by default; GCC in ISO C does not */
#endif

/* the model header of the compiled kernels (docs/spec.md §1): auv_model_F for the DMC
 * offset's one-step prediction and auv_jacobian_x for the large-norm linearisation */
#include "../../model/kernel/auv_dynamics.h"

/* ---- the two kernels (separate translation units) ------------------------------------- */
int mpc_build(const double *veh, const double *in, const double *qh, const double *rbar2,
              int N, int Nu, int substeps, double Ts, int q_diag, double *out, double *work);
int mpc_build_traj(const double *veh, const double *in, const double *U, const double *qh,
                   const double *rbar2, int N, int Nu, int substeps, double Ts, int q_diag,
                   double *out, double *Y, double *work);
double mpc_nl_cost(int N, int Nu, const double *qh, int q_diag, const double *rbar2,
                   const double *rb, const double *y, const double *dmc, const double *du);
int rnn_fast(int n, int m, const double *H, const double *f, const double *E,
             const double *lower, const double *upper, const double *zwarm,
             const double *set, double *x, double *z_out, double *info);

/* mpc_build's return codes (controllers/kernel/__init__.py STATUS_REASONS, EXPM_LARGE_NORM) */
enum { BUILD_OK = 0, BUILD_PREDICTION = 1, BUILD_LINEARIZATION = 2, BUILD_QP = 3,
       BUILD_LARGE_NORM = 4 };
/* rnn_fast's return codes (qp/rnn_fast.py STATUS) */
enum { QP_SOLVED = 0, QP_MAX_ITER = 1, QP_INFEASIBLE = 2, QP_NUMERICAL = 3, QP_NOT_PD = 4 };
#define RNN_INFO_SIZE 10

#define MPCRNN_MAGIC 0x4d504352u   /* "MPCR" */
#define PI 3.141592653589793
#define TWO_PI (2.0 * PI)

/* ---- settings: choices, defaults, presets, the field table ------------------------------ */

static const char *const REF_KINDS[] = {"setpoint", "cosine", "waypoints", NULL};
static const char *const QP_BACKENDS[] = {"rnn", "osqp", "daqp", NULL};
static const char *const KERNELS[] = {"reference", "fast", NULL};
static const char *const GATINGS[] = {"max", "per_channel", NULL};
static const char *const XY_SCALES[] = {"fixed", "gamma_hat", NULL};
static const char *const LINEARISATIONS[] = {"point", "trajectory", "trajectory_repeated", NULL};
static const char *const STATE_NAMES[] = {"x", "y", "psi", "u", "v", "r"};

#define OFF(member) offsetof(mpcrnn_config, member)
#define SCALAR(key, type, member, fmu) {key, type, 1, 0, OFF(member), NULL, fmu, 0, 1, 0}
#define VECTOR(key, n, member, fmu) {key, MPCRNN_REAL, n, 0, OFF(member), NULL, fmu, 0, 1, 0}
#define MATRIX(key, n, member) {key, MPCRNN_REAL, n * n, n, OFF(member), NULL, 1, 0, 1, 0}
#define CHOICE(key, member, list, fmu) {key, MPCRNN_CHOICE, 1, 0, OFF(member), list, fmu, 0, 1, 0}
#define LIST(key, cap, width, member, len) \
    {key, MPCRNN_REAL, cap, 0, OFF(member), NULL, 0, 1, width, OFF(len)}

const mpcrnn_field mpcrnn_fields[] = {
    SCALAR("Ts", MPCRNN_REAL, Ts, 1),
    SCALAR("N", MPCRNN_INT, N, 1),
    SCALAR("Nu", MPCRNN_INT, Nu, 1),
    MATRIX("Q", 6, Q),
    MATRIX("R", 3, R),
    VECTOR("u0", 3, u0, 1),
    CHOICE("reference.kind", reference.kind, REF_KINDS, 0),
    VECTOR("reference.point", 3, reference.point, 0),
    VECTOR("reference.amplitude", 3, reference.amplitude, 0),
    VECTOR("reference.omega", 3, reference.omega, 0),
    VECTOR("reference.phase", 3, reference.phase, 0),
    VECTOR("reference.offset", 3, reference.offset, 0),
    LIST("reference.times", MPCRNN_WAYPOINTS_MAX, 1, reference.times, reference.n_waypoints),
    LIST("reference.points", 3 * MPCRNN_WAYPOINTS_MAX, 3, reference.points,
         reference.n_points),
    SCALAR("wrap_heading", MPCRNN_BOOL, wrap_heading, 1),
    SCALAR("model_substeps", MPCRNN_INT, model_substeps, 1),
    VECTOR("du_min", 3, du_min, 1),
    VECTOR("du_max", 3, du_max, 1),
    SCALAR("output_constraints", MPCRNN_BOOL, output_constraints, 1),
    SCALAR("dmc_offset", MPCRNN_BOOL, dmc_offset, 1),
    SCALAR("drift_feedforward", MPCRNN_BOOL, drift_feedforward, 1),
    CHOICE("qp_backend", qp_backend, QP_BACKENDS, 1),
    SCALAR("qp_settings.lam", MPCRNN_REAL, qp_settings.lam, 0),
    SCALAR("qp_settings.tol", MPCRNN_REAL, qp_settings.tol, 0),
    SCALAR("qp_settings.max_iter", MPCRNN_INT, qp_settings.max_iter, 0),
    SCALAR("qp_settings.step", MPCRNN_REAL, qp_settings.step, 0),
    SCALAR("qp_settings.adaptive_step", MPCRNN_BOOL, qp_settings.adaptive_step, 0),
    SCALAR("qp_settings.check_every", MPCRNN_INT, qp_settings.check_every, 0),
    SCALAR("qp_settings.eps_infeasible", MPCRNN_REAL, qp_settings.eps_infeasible, 0),
    CHOICE("qp_settings.kernel", qp_settings.kernel, KERNELS, 0),
    SCALAR("qp_settings.polish", MPCRNN_BOOL, qp_settings.polish, 0),
    SCALAR("qp_settings.shortcut", MPCRNN_BOOL, qp_settings.shortcut, 0),
    /* qp_backend = "osqp" (OSQPSolver: OSQP's names; polish and warm_start its aliases) */
    SCALAR("qp_settings.rho", MPCRNN_REAL, qp_settings.rho, 0),
    SCALAR("qp_settings.sigma", MPCRNN_REAL, qp_settings.sigma, 0),
    SCALAR("qp_settings.alpha", MPCRNN_REAL, qp_settings.alpha, 0),
    SCALAR("qp_settings.eps_abs", MPCRNN_REAL, qp_settings.eps_abs, 0),
    SCALAR("qp_settings.eps_rel", MPCRNN_REAL, qp_settings.eps_rel, 0),
    SCALAR("qp_settings.eps_prim_inf", MPCRNN_REAL, qp_settings.eps_prim_inf, 0),
    SCALAR("qp_settings.eps_dual_inf", MPCRNN_REAL, qp_settings.eps_dual_inf, 0),
    SCALAR("qp_settings.delta", MPCRNN_REAL, qp_settings.delta, 0),
    SCALAR("qp_settings.adaptive_rho_tolerance", MPCRNN_REAL, qp_settings.adaptive_rho_tolerance,
           0),
    SCALAR("qp_settings.scaling", MPCRNN_INT, qp_settings.scaling, 0),
    SCALAR("qp_settings.adaptive_rho_interval", MPCRNN_INT, qp_settings.adaptive_rho_interval, 0),
    SCALAR("qp_settings.check_termination", MPCRNN_INT, qp_settings.check_termination, 0),
    SCALAR("qp_settings.polish_refine_iter", MPCRNN_INT, qp_settings.polish_refine_iter, 0),
    SCALAR("qp_settings.adaptive_rho", MPCRNN_BOOL, qp_settings.adaptive_rho, 0),
    SCALAR("qp_settings.check_dualgap", MPCRNN_BOOL, qp_settings.check_dualgap, 0),
    SCALAR("qp_settings.polishing", MPCRNN_BOOL, qp_settings.polishing, 0),
    SCALAR("qp_settings.warm_starting", MPCRNN_BOOL, qp_settings.warm_starting, 0),
    SCALAR("qp_settings.warm_start", MPCRNN_BOOL, qp_settings.warm_start, 0),
    SCALAR("qp_settings.verbose", MPCRNN_BOOL, qp_settings.verbose, 0),
    /* "osqp" and "daqp" (their solver's answer checked against QP.kkt_residual_rel) */
    SCALAR("qp_settings.kkt_check", MPCRNN_REAL, qp_settings.kkt_check, 0),
    /* qp_backend = "daqp" (DAQPSolver: daqp.solve's names; max_iter its alias) */
    SCALAR("qp_settings.primal_tol", MPCRNN_REAL, qp_settings.primal_tol, 0),
    SCALAR("qp_settings.dual_tol", MPCRNN_REAL, qp_settings.dual_tol, 0),
    SCALAR("qp_settings.iter_limit", MPCRNN_INT, qp_settings.iter_limit, 0),
    SCALAR("accept_unconverged", MPCRNN_BOOL, accept_unconverged, 1),
    SCALAR("excitation.enabled", MPCRNN_BOOL, excitation.enabled, 0),
    SCALAR("excitation.psi_rms", MPCRNN_REAL, excitation.psi_rms, 0),
    LIST("excitation.psi_omegas", MPCRNN_OMEGAS_MAX, 1, excitation.psi_omegas,
         excitation.n_psi_omegas),
    LIST("excitation.psi_phases", MPCRNN_OMEGAS_MAX, 1, excitation.psi_phases,
         excitation.n_psi_phases),
    SCALAR("excitation.xy_rms", MPCRNN_REAL, excitation.xy_rms, 0),
    LIST("excitation.xy_omegas", MPCRNN_OMEGAS_MAX, 1, excitation.xy_omegas,
         excitation.n_xy_omegas),
    LIST("excitation.xy_phases", MPCRNN_OMEGAS_MAX, 1, excitation.xy_phases,
         excitation.n_xy_phases),
    SCALAR("excitation.sd_on", MPCRNN_REAL, excitation.sd_on, 0),
    SCALAR("excitation.sd_off", MPCRNN_REAL, excitation.sd_off, 0),
    SCALAR("excitation.ramp_s", MPCRNN_REAL, excitation.ramp_s, 0),
    CHOICE("excitation.gating", excitation.gating, GATINGS, 0),
    CHOICE("excitation.xy_scale", excitation.xy_scale, XY_SCALES, 0),
    SCALAR("excitation.xy_scale_min", MPCRNN_REAL, excitation.xy_scale_min, 0),
    CHOICE("kernel", kernel, KERNELS, 1),
    CHOICE("linearisation", linearisation, LINEARISATIONS, 1),
    SCALAR("max_linearisations", MPCRNN_INT, max_linearisations, 1),
    SCALAR("linearisation_tol", MPCRNN_REAL, linearisation_tol, 1),
};
const size_t mpcrnn_n_fields = sizeof mpcrnn_fields / sizeof mpcrnn_fields[0];

const mpcrnn_field *mpcrnn_field_find(const char *key)
{
    size_t i;
    if (key == NULL) return NULL;
    for (i = 0; i < mpcrnn_n_fields; i++)
        if (strcmp(mpcrnn_fields[i].key, key) == 0) return &mpcrnn_fields[i];
    return NULL;
}

static void set_cosine_ch4(mpcrnn_reference_config *r)
{
    /* reference.CH4_COSINE: [0.5 cos(t / (3 pi)) + 1.5, 2.5, pi / 3] */
    int i;
    for (i = 0; i < 3; i++) r->amplitude[i] = r->omega[i] = r->phase[i] = 0.0;
    r->amplitude[0] = 0.5;
    r->omega[0] = 1.0 / (3.0 * PI);
    r->offset[0] = 1.5;
    r->offset[1] = 2.5;
    r->offset[2] = PI / 3.0;
    r->kind = MPCRNN_REF_COSINE;
}

void mpcrnn_config_defaults(mpcrnn_config *cfg)
{
    int i;
    static const double psi_om[3] = {0.9, 1.7, 2.9}, xy_om[2] = {0.8, 1.5};
    memset(cfg, 0, sizeof *cfg);
    cfg->Ts = 0.2;
    cfg->N = 20;
    cfg->Nu = 5;
    for (i = 0; i < 6; i++) cfg->Q[7 * i] = 5e4;
    for (i = 0; i < 3; i++) cfg->R[4 * i] = 1.0;
    cfg->u0[0] = 4.0;
    cfg->u0[1] = 4.0;
    cfg->u0[2] = 0.0;
    set_cosine_ch4(&cfg->reference);
    cfg->wrap_heading = 1;
    cfg->model_substeps = 1;
    for (i = 0; i < 3; i++) {
        cfg->du_min[i] = -INFINITY;
        cfg->du_max[i] = INFINITY;
    }
    cfg->qp_backend = MPCRNN_QP_RNN;
    /* RNNSolver.DEFAULTS, with the controller's kernel as MPCNPL's make_qp_solver sets it */
    cfg->qp_settings.lam = 100.0;
    cfg->qp_settings.tol = 1e-9;
    cfg->qp_settings.max_iter = 20000;
    cfg->qp_settings.step = 1.9;
    cfg->qp_settings.adaptive_step = 1;
    cfg->qp_settings.check_every = 5;
    cfg->qp_settings.eps_infeasible = 1e-7;
    cfg->qp_settings.kernel = MPCRNN_KERNEL_FAST;
    cfg->qp_settings.polish = 1;
    cfg->qp_settings.shortcut = 1;
    /* OSQPSolver's and DAQPSolver's defaults (a shared key's default is the backend's:
     * resolved in mpcrnn_core_init from qp_settings.given) */
    {
        auvftc_osqp_settings o;
        auvftc_daqp_settings d;
        mpcrnn_qp_config *q = &cfg->qp_settings;
        auvftc_osqp_defaults(&o);
        auvftc_daqp_defaults(&d);
        q->rho = o.rho;
        q->sigma = o.sigma;
        q->alpha = o.alpha;
        q->eps_abs = o.eps_abs;
        q->eps_rel = o.eps_rel;
        q->eps_prim_inf = o.eps_prim_inf;
        q->eps_dual_inf = o.eps_dual_inf;
        q->delta = o.delta;
        q->adaptive_rho_tolerance = o.adaptive_rho_tolerance;
        q->scaling = o.scaling;
        q->adaptive_rho_interval = o.adaptive_rho_interval;
        q->check_termination = o.check_termination;
        q->polish_refine_iter = o.polish_refine_iter;
        q->adaptive_rho = o.adaptive_rho;
        q->check_dualgap = o.check_dualgap;
        q->polishing = o.polishing;
        q->warm_starting = q->warm_start = o.warm_starting;
        q->verbose = 0;
        q->kkt_check = o.kkt_check;
        q->primal_tol = d.primal_tol;
        q->dual_tol = d.dual_tol;
        q->iter_limit = d.iter_limit;
        q->given = 0;
    }
    /* ExcitationSettings() */
    cfg->excitation.psi_rms = 0.04;
    cfg->excitation.n_psi_omegas = 3;
    memcpy(cfg->excitation.psi_omegas, psi_om, sizeof psi_om);
    cfg->excitation.xy_rms = 0.05;
    cfg->excitation.n_xy_omegas = 2;
    memcpy(cfg->excitation.xy_omegas, xy_om, sizeof xy_om);
    cfg->excitation.sd_on = 0.010;
    cfg->excitation.sd_off = 0.006;
    cfg->excitation.ramp_s = 2.0;
    cfg->kernel = MPCRNN_KERNEL_FAST;
    cfg->linearisation = MPCRNN_LIN_POINT;
    cfg->max_linearisations = 5;
    cfg->linearisation_tol = 1e-6;
}

int mpcrnn_config_preset(mpcrnn_config *cfg, const char *name, auvftc_err *err)
{
    int i;
    if (name != NULL && strcmp(name, "E3.1") == 0) {
        /* settings.PRESETS["E3.1"]: N = 9, Nu = 1, Q = 1e4 I6, setpoint [2.4, 2, pi/4] */
        mpcrnn_config_defaults(cfg);
        cfg->N = 9;
        cfg->Nu = 1;
        for (i = 0; i < 6; i++) cfg->Q[7 * i] = 1e4;
        cfg->reference.kind = MPCRNN_REF_SETPOINT;
        cfg->reference.point[0] = 2.4;
        cfg->reference.point[1] = 2.0;
        cfg->reference.point[2] = PI / 4.0;
        return 0;
    }
    if (name != NULL && strcmp(name, "E4") == 0) {
        mpcrnn_config_defaults(cfg);   /* the defaults are the E4 tuning */
        return 0;
    }
    return auvftc_fail(err, "'preset' (in parameter 'settings') must be one of E3.1, E4; "
                            "got '%s'", name ? name : "");
}

/* the bit of qp_settings.given of a qp_settings.* field (-1: another field) */
static int qp_bit(const mpcrnn_field *f)
{
    const mpcrnn_field *first = mpcrnn_field_find("qp_settings.lam");
    const int bit = (int)(f - first);
    return strncmp(f->key, "qp_settings.", 12) == 0 && bit >= 0 && bit < 64 ? bit : -1;
}

/* record that a qp_settings.* key was set (a key the backend does not take is refused by
 * check_config, as Python's solver refuses it) */
static void mark_given(mpcrnn_config *cfg, const mpcrnn_field *f)
{
    const int bit = qp_bit(f);
    if (bit >= 0) cfg->qp_settings.given |= (uint64_t)1 << bit;
}

/* 1 if qp_settings.<name> was set */
static int qp_given(const mpcrnn_qp_config *q, const char *name)
{
    char key[64];
    const mpcrnn_field *f;
    int bit;
    snprintf(key, sizeof key, "qp_settings.%s", name);
    f = mpcrnn_field_find(key);
    bit = f != NULL ? qp_bit(f) : -1;
    return bit >= 0 && ((q->given >> bit) & 1u);
}

static int field_for(const char *key, mpcrnn_type want, const mpcrnn_field **out,
                     auvftc_err *err)
{
    const mpcrnn_field *f = mpcrnn_field_find(key);
    if (f == NULL) return auvftc_fail(err, "unknown MPCRNN settings key '%s'", key ? key : "");
    if (f->type != want && !(want == MPCRNN_INT && f->type == MPCRNN_BOOL))
        return auvftc_fail(err, "settings key '%s' has another type", key);
    *out = f;
    return 0;
}

int mpcrnn_config_set_real(mpcrnn_config *cfg, const char *key, const double *v, int count,
                           auvftc_err *err)
{
    const mpcrnn_field *f = NULL;
    double *dst;
    int i;
    if (field_for(key, MPCRNN_REAL, &f, err)) return -1;
    dst = (double *)((char *)cfg + f->offset);
    if (f->list) {
        int *len = (int *)((char *)cfg + f->len_offset);
        if (count < 0 || count > f->count || count % f->width)
            return auvftc_fail(err, "'%s' (in parameter 'settings') takes up to %d entries "
                               "of %d numbers, got %d numbers", key, f->count / f->width,
                               f->width, count);
        memcpy(dst, v, (size_t)count * sizeof(double));
        *len = count / f->width;
        return 0;
    }
    if (f->rows) {
        const int n = f->rows;
        if (count == 1 || count == n) {
            for (i = 0; i < n * n; i++) dst[i] = 0.0;
            for (i = 0; i < n; i++) dst[i * n + i] = v[count == 1 ? 0 : i];
            return 0;
        }
        if (count != n * n)
            return auvftc_fail(err, "'%s' must be a scalar, a list of %d (diagonal) or a "
                               "%dx%d matrix, got %d numbers", key, n, n, n, count);
    } else if (count != f->count) {
        return auvftc_fail(err, "'%s' takes %d numbers, got %d", key, f->count, count);
    }
    memcpy(dst, v, (size_t)count * sizeof(double));
    mark_given(cfg, f);   /* the qp_settings.* are scalars: only this path sets them */
    return 0;
}

int mpcrnn_config_set_diag(mpcrnn_config *cfg, const char *key, int i, double v,
                           auvftc_err *err)
{
    const mpcrnn_field *f = NULL;
    double *dst;
    if (field_for(key, MPCRNN_REAL, &f, err)) return -1;
    dst = (double *)((char *)cfg + f->offset);
    if (f->list || i < 0 || i >= (f->rows ? f->rows : f->count))
        return auvftc_fail(err, "'%s[%d]' does not exist", key, i + 1);
    if (f->rows) dst[i * f->rows + i] = v;
    else dst[i] = v;
    mark_given(cfg, f);
    return 0;
}

int mpcrnn_config_set_int(mpcrnn_config *cfg, const char *key, int v, auvftc_err *err)
{
    const mpcrnn_field *f = NULL;
    if (field_for(key, MPCRNN_INT, &f, err)) return -1;
    if (f->type == MPCRNN_BOOL && v != 0 && v != 1)
        return auvftc_fail(err, "'%s' must be true or false, got %d", key, v);
    *(int *)((char *)cfg + f->offset) = v;
    mark_given(cfg, f);
    return 0;
}

int mpcrnn_config_set_choice(mpcrnn_config *cfg, const char *key, const char *v,
                             auvftc_err *err)
{
    const mpcrnn_field *f = NULL;
    int i;
    if (field_for(key, MPCRNN_CHOICE, &f, err)) return -1;
    for (i = 0; f->choices[i] != NULL; i++)
        if (v != NULL && strcmp(f->choices[i], v) == 0) {
            *(int *)((char *)cfg + f->offset) = i;
            mark_given(cfg, f);
            return 0;
        }
    {
        char list[160] = "";
        for (i = 0; f->choices[i] != NULL; i++) {
            if (i) strncat(list, ", ", sizeof list - strlen(list) - 1);
            strncat(list, f->choices[i], sizeof list - strlen(list) - 1);
        }
        return auvftc_fail(err, "'%s' must be one of %s; got '%s'", key, list, v ? v : "");
    }
}

/* ---- FMU names in messages (fmi/binder.py SettingsBinder.fmu_message) ------------------
 * A field with an FMU parameter of its own is named by it ('N', 'u0[2]', 'Q[1]'..'Q[6]');
 * a nested key as "'excitation.sd_on' (in parameter 'settings')"; the reference by the
 * reference.* parameters that ControllerSlave._reference maps onto it. */
static const char *fmu_name(const char *key, int entry, char *buf, size_t n)
{
    const mpcrnn_field *f = mpcrnn_field_find(key);
    if (strncmp(key, "reference.", 10) == 0) {
        const char *sub = key + 10;
        if (strcmp(sub, "times") == 0 || strcmp(sub, "points") == 0)
            snprintf(buf, n, "'reference.waypoints' (or '%s' in parameter 'settings')", key);
        else if (strcmp(sub, "kind") == 0)
            snprintf(buf, n, "'reference.kind'");
        else if (entry >= 0)
            snprintf(buf, n, "'%s[%d]'", key, entry + 1);
        else
            snprintf(buf, n, "'%s[1]'..'%s[3]'", key, key);
        return buf;
    }
    if (f == NULL || !f->fmu_parameter) {
        snprintf(buf, n, "'%s' (in parameter 'settings')", key);
    } else if (f->count > 1) {
        const int len = f->rows ? f->rows : f->count;
        if (entry >= 0) snprintf(buf, n, "'%s[%d]'", key, entry + 1);
        else snprintf(buf, n, "'%s[1]'..'%s[%d]'", key, key, len);
    } else {
        snprintf(buf, n, "'%s'", key);
    }
    return buf;
}

/* config.as_float: finite, in [lo, hi] with open ends on request */
static int check_real(const char *key, double v, double lo, double hi, int lo_open,
                      int hi_open, auvftc_err *err)
{
    char nm[160];
    if (!isfinite(v))
        return auvftc_fail(err, "%s must be finite, got %.16g", fmu_name(key, -1, nm, sizeof nm),
                           v);
    if (v < lo || v > hi || (lo_open && v == lo) || (hi_open && v == hi))
        return auvftc_fail(err, "%s must be in %c%.16g, %.16g%c, got %.16g",
                           fmu_name(key, -1, nm, sizeof nm), lo_open ? '(' : '[', lo, hi,
                           hi_open ? ')' : ']', v);
    return 0;
}

static int check_int(const char *key, int v, int lo, int hi, auvftc_err *err)
{
    char nm[160];
    if (v < lo || v > hi)
        return auvftc_fail(err, "%s must be in [%d, %d], got %d", fmu_name(key, -1, nm, sizeof nm),
                           lo, hi, v);
    return 0;
}

static int check_bool(const char *key, int v, auvftc_err *err)
{
    char nm[160];
    if (v != 0 && v != 1)
        return auvftc_fail(err, "%s must be true or false, got %d",
                           fmu_name(key, -1, nm, sizeof nm), v);
    return 0;
}

static int check_choice(const char *key, int v, const char *const *choices, auvftc_err *err)
{
    char nm[160];
    int n = 0;
    while (choices[n] != NULL) n++;
    if (v < 0 || v >= n)
        return auvftc_fail(err, "%s must be one of the %d allowed strings, got index %d",
                           fmu_name(key, -1, nm, sizeof nm), n, v);
    return 0;
}

/* config.as_array (finite unless allow_inf; NaN never) */
static int check_vector(const char *key, const double *v, int n, int allow_inf, auvftc_err *err)
{
    char nm[160];
    int i;
    for (i = 0; i < n; i++)
        if (isnan(v[i]) || (!allow_inf && isinf(v[i])))
            return auvftc_fail(err, "%s must be finite, got %.16g", fmu_name(key, i, nm, sizeof nm),
                               v[i]);
    return 0;
}

/* ---- small dense linear algebra ---------------------------------------------------------- */

/* eigen-decomposition of a symmetric n x n matrix (n <= 6) by cyclic Jacobi rotations:
 * w (n) eigenvalues, V (n x n, columns the eigenvectors, may be NULL); bounded sweeps */
static void jacobi_eigen(const double *A, int n, double *w, double *V)
{
    double a[36], v[36];
    int i, j, p, q, sweep;
    memcpy(a, A, (size_t)n * n * sizeof(double));
    for (i = 0; i < n * n; i++) v[i] = 0.0;
    for (i = 0; i < n; i++) v[i * n + i] = 1.0;
    for (sweep = 0; sweep < 100; sweep++) {
        double off = 0.0, diag = 0.0;
        for (p = 0; p < n; p++) {
            diag += a[p * n + p] * a[p * n + p];
            for (q = p + 1; q < n; q++) off += a[p * n + q] * a[p * n + q];
        }
        if (off == 0.0 || off <= 1e-36 * diag) break;
        for (p = 0; p < n; p++)
            for (q = p + 1; q < n; q++) {
                const double apq = a[p * n + q];
                double theta, t, c, s;
                if (apq == 0.0) continue;
                theta = (a[q * n + q] - a[p * n + p]) / (2.0 * apq);
                t = (theta >= 0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(theta * theta + 1.0));
                c = 1.0 / sqrt(t * t + 1.0);
                s = t * c;
                for (j = 0; j < n; j++) {      /* columns p, q */
                    const double ajp = a[j * n + p], ajq = a[j * n + q];
                    a[j * n + p] = c * ajp - s * ajq;
                    a[j * n + q] = s * ajp + c * ajq;
                }
                for (j = 0; j < n; j++) {      /* rows p, q */
                    const double apj = a[p * n + j], aqj = a[q * n + j];
                    a[p * n + j] = c * apj - s * aqj;
                    a[q * n + j] = s * apj + c * aqj;
                }
                for (j = 0; j < n; j++) {
                    const double vjp = v[j * n + p], vjq = v[j * n + q];
                    v[j * n + p] = c * vjp - s * vjq;
                    v[j * n + q] = s * vjp + c * vjq;
                }
            }
    }
    for (i = 0; i < n; i++) w[i] = a[i * n + i];
    if (V != NULL) memcpy(V, v, (size_t)n * n * sizeof(double));
}

/* config.as_symmetric_matrix on an already shaped n x n matrix, in place (symmetrised) */
static int check_weight(const char *key, double *M, int n, int definite, auvftc_err *err)
{
    char nm[160];
    double amax = 0.0, w[6], evmax = 0.0, evmin;
    int i, j;
    for (i = 0; i < n * n; i++)
        if (!isfinite(M[i]))
            return auvftc_fail(err, "%s must be finite, got %.16g",
                               fmu_name(key, i % (n + 1) == 0 ? i / (n + 1) : -1, nm, sizeof nm),
                               M[i]);
    for (i = 0; i < n * n; i++) amax = fmax(amax, fabs(M[i]));
    for (i = 0; i < n; i++)
        for (j = i + 1; j < n; j++)
            if (!(fabs(M[i * n + j] - M[j * n + i]) <= 1e-12 * fmax(1.0, amax)))
                return auvftc_fail(err, "%s must be symmetric", fmu_name(key, -1, nm, sizeof nm));
    for (i = 0; i < n; i++)
        for (j = i + 1; j < n; j++) {
            const double s = 0.5 * (M[i * n + j] + M[j * n + i]);
            M[i * n + j] = M[j * n + i] = s;
        }
    for (i = 0; i < n * n; i++)   /* config.as_symmetric_matrix: a + a = inf near DBL_MAX */
        if (!isfinite(M[i]) || !isfinite(M[i] + M[i]))
            return auvftc_fail(err, "%s must be finite after symmetrising, 0.5 (M + M^T): an "
                               "entry is too large (at most about 8.9e307)",
                               fmu_name(key, -1, nm, sizeof nm));
    jacobi_eigen(M, n, w, NULL);
    evmin = w[0];
    for (i = 0; i < n; i++) {
        evmin = fmin(evmin, w[i]);
        evmax = fmax(evmax, fabs(w[i]));
    }
    if (definite && evmin <= 0)
        return auvftc_fail(err, "%s must be positive definite (smallest eigenvalue %.16g)",
                           fmu_name(key, -1, nm, sizeof nm), evmin);
    if (evmin < -1e-12 * fmax(1.0, evmax))
        return auvftc_fail(err, "%s must be positive semidefinite (smallest eigenvalue %.16g)",
                           fmu_name(key, -1, nm, sizeof nm), evmin);
    return 0;
}

/* mpc.sqrt_psd: V diag(sqrt(max(w, 0))) V'; a diagonal Q gives diag(sqrt(Q_ii)) exactly
 * (what numpy's eigh gives for it), any other Q its Jacobi square root */
static int sqrt_psd(const double *Q, double *Qh)
{
    double w[6], V[36];
    int i, j, l, diag = 1;
    for (i = 0; i < 6; i++)
        for (j = 0; j < 6; j++)
            if (i != j && Q[i * 6 + j] != 0.0) diag = 0;
    if (diag) {
        for (i = 0; i < 36; i++) Qh[i] = 0.0;
        for (i = 0; i < 6; i++) Qh[7 * i] = sqrt(fmax(Q[7 * i], 0.0));
        return 1;
    }
    jacobi_eigen(Q, 6, w, V);
    for (i = 0; i < 6; i++) w[i] = sqrt(fmax(w[i], 0.0));
    for (i = 0; i < 6; i++)
        for (j = 0; j < 6; j++) {
            double acc = 0.0;
            for (l = 0; l < 6; l++) acc += V[i * 6 + l] * w[l] * V[j * 6 + l];
            Qh[i * 6 + j] = acc;
        }
    for (i = 0; i < 6; i++)
        for (j = 0; j < 6; j++)
            if (i != j && Qh[i * 6 + j] != 0.0) return 0;
    return 1;
}

/* M^-1 (3 x 3) as numpy.linalg.inv computes it (LAPACK dgesv on the identity): LU with
 * partial pivoting, the column below a pivot scaled by its reciprocal (dgetf2), then
 * forward substitution with the unit L and back substitution with U by division (dgetrs),
 * so that pack_vehicle's M^-1 is the Python one to the last bit on the bundled models;
 * 0 if M is singular */
static int inverse3(const double *M, double *Mi)
{
    double A[9], B[9];
    int perm[3] = {0, 1, 2}, i, j, k;
    memcpy(A, M, sizeof A);
    for (j = 0; j < 3; j++) {
        int p = j;
        double r;
        for (i = j + 1; i < 3; i++)
            if (fabs(A[i * 3 + j]) > fabs(A[p * 3 + j])) p = i;
        if (!(fabs(A[p * 3 + j]) > 0.0)) return 0;
        if (p != j) {
            const int t = perm[j];
            perm[j] = perm[p];
            perm[p] = t;
            for (k = 0; k < 3; k++) {
                const double a = A[j * 3 + k];
                A[j * 3 + k] = A[p * 3 + k];
                A[p * 3 + k] = a;
            }
        }
        r = 1.0 / A[j * 3 + j];
        for (i = j + 1; i < 3; i++) A[i * 3 + j] *= r;
        for (i = j + 1; i < 3; i++)
            for (k = j + 1; k < 3; k++) A[i * 3 + k] -= A[i * 3 + j] * A[j * 3 + k];
    }
    for (i = 0; i < 3; i++)              /* B = P I */
        for (k = 0; k < 3; k++) B[i * 3 + k] = perm[i] == k ? 1.0 : 0.0;
    for (k = 0; k < 3; k++)
        for (i = k + 1; i < 3; i++)
            for (j = 0; j < 3; j++) B[i * 3 + j] -= A[i * 3 + k] * B[k * 3 + j];
    for (k = 2; k >= 0; k--) {
        for (j = 0; j < 3; j++) B[k * 3 + j] /= A[k * 3 + k];
        for (i = 0; i < k; i++)
            for (j = 0; j < 3; j++) B[i * 3 + j] -= A[i * 3 + k] * B[k * 3 + j];
    }
    for (i = 0; i < 9; i++) {
        if (!isfinite(B[i])) return 0;
        Mi[i] = B[i];
    }
    return 1;
}

/* ---- small numerics in Python's semantics ------------------------------------------------ */

/* Python's round(x) of a float: nearest integer, ties to even (x finite) */
static double round_half_even(double x)
{
    double r = floor(x);
    const double d = x - r;            /* exact */
    if (d > 0.5 || (d == 0.5 && fmod(r, 2.0) != 0.0)) r += 1.0;
    return r;
}

/* numpy's float remainder (npy_divmod): the sign of the divisor b > 0 */
static double np_mod(double a, double b)
{
    double m = fmod(a, b);
    if (m != 0.0) {
        if ((b < 0) != (m < 0)) m += b;
    } else {
        m = copysign(0.0, b);
    }
    return m;
}

/* dynamics.wrap_angle: to (-pi, pi] */
static double wrap_angle(double a)
{
    double w = np_mod(a + PI, TWO_PI) - PI;
    return w == -PI ? PI : w;
}

/* np.interp(t, xp, fp) at one point (numpy's compiled arr_interp), fp with stride 3 */
static double interp(double t, const double *xp, const double *fp, int n)
{
    int lo, hi;
    if (n == 1 || t <= xp[0]) return fp[0];   /* held before the first time (and at it) */
    if (t >= xp[n - 1]) return fp[3 * (n - 1)];
    lo = 0;                            /* xp[lo] <= t < xp[hi] */
    hi = n - 1;
    while (hi - lo > 1) {
        const int mid = lo + (hi - lo) / 2;
        if (xp[mid] <= t) lo = mid;
        else hi = mid;
    }
    if (xp[lo] == t) return fp[3 * lo];
    {
        const double slope = (fp[3 * (lo + 1)] - fp[3 * lo]) / (xp[lo + 1] - xp[lo]);
        double r = slope * (t - xp[lo]) + fp[3 * lo];
        if (isnan(r)) {
            r = slope * (t - xp[lo + 1]) + fp[3 * (lo + 1)];
            if (isnan(r) && fp[3 * lo] == fp[3 * (lo + 1)]) r = fp[3 * lo];
        }
        return r;
    }
}

/* reference.position(t): (x, y, psi) of the configured reference */
static void ref_position(const mpcrnn_reference_config *r, double t, double *pos)
{
    int i;
    switch (r->kind) {
    case MPCRNN_REF_SETPOINT:
        for (i = 0; i < 3; i++) pos[i] = r->point[i];
        break;
    case MPCRNN_REF_COSINE:     /* Cosine.position: o + a cos(t w + ph) */
        for (i = 0; i < 3; i++)
            pos[i] = r->offset[i] + r->amplitude[i] * cos(t * r->omega[i] + r->phase[i]);
        break;
    default:                    /* Waypoints: np.interp per axis, held beyond the ends */
        for (i = 0; i < 3; i++) pos[i] = interp(t, r->times, r->points + i, r->n_waypoints);
        break;
    }
}

/* excitation.schroeder_phases */
static void schroeder_phases(int n, double *out)
{
    int k;
    for (k = 1; k <= n; k++) {
        const double ph = -PI * k * (k - 1) / n;
        out[k - 1] = ph - TWO_PI * floor((ph + PI) / TWO_PI) + 0.0;
    }
}

/* ---- init ------------------------------------------------------------------------------- */

static int check_excitation(mpcrnn_excitation_config *e, double Ts, auvftc_err *err)
{
    /* ExcitationSettings.__post_init__ and excitation_from, in their order */
    int axis, i;
    if (check_bool("excitation.enabled", e->enabled, err) ||
        check_choice("excitation.gating", e->gating, GATINGS, err) ||
        check_choice("excitation.xy_scale", e->xy_scale, XY_SCALES, err) ||
        check_real("excitation.xy_scale_min", e->xy_scale_min, 0.0, 1.0, 0, 0, err))
        return -1;
    for (axis = 0; axis < 2; axis++) {
        const char *nm = axis ? "xy" : "psi";
        double rms = axis ? e->xy_rms : e->psi_rms;
        double *om = axis ? e->xy_omegas : e->psi_omegas;
        double *ph = axis ? e->xy_phases : e->psi_phases;
        int *nom = axis ? &e->n_xy_omegas : &e->n_psi_omegas;
        int *nph = axis ? &e->n_xy_phases : &e->n_psi_phases;
        char key[64];
        snprintf(key, sizeof key, "excitation.%s_rms", nm);
        if (check_real(key, rms, 0.0, INFINITY, 0, 0, err)) return -1;
        snprintf(key, sizeof key, "excitation.%s_omegas", nm);
        if (*nom < 0 || *nom > MPCRNN_OMEGAS_MAX)
            return auvftc_fail(err, "'%s' (in parameter 'settings'): at most %d frequencies "
                               "in the standalone FMU, got %d", key, MPCRNN_OMEGAS_MAX, *nom);
        for (i = 0; i < *nom; i++)
            if (!isfinite(om[i]) || !(om[i] > 0.0))
                return auvftc_fail(err, "'%s[%d]' (in parameter 'settings') must be in (0, "
                                   "inf], got %.16g", key, i, om[i]);
        if (*nom == 0)
            return auvftc_fail(err, "'%s' (in parameter 'settings') must name at least one "
                               "frequency", key);
        snprintf(key, sizeof key, "excitation.%s_phases", nm);
        if (*nph < 0 || *nph > MPCRNN_OMEGAS_MAX)
            return auvftc_fail(err, "'%s' (in parameter 'settings'): at most %d phases, got %d",
                               key, MPCRNN_OMEGAS_MAX, *nph);
        for (i = 0; i < *nph; i++)
            if (!isfinite(ph[i]))
                return auvftc_fail(err, "'%s[%d]' (in parameter 'settings') must be finite, "
                                   "got %.16g", key, i, ph[i]);
        if (*nph == 0) {
            schroeder_phases(*nom, ph);
            *nph = *nom;
        }
        if (*nph != *nom)
            return auvftc_fail(err, "'%s' (in parameter 'settings') must have one phase per "
                               "frequency of 'excitation.%s_omegas' (%d), got %d (or be "
                               "empty: Schroeder phases)", key, nm, *nom, *nph);
    }
    if (check_real("excitation.sd_off", e->sd_off, 0.0, INFINITY, 0, 0, err) ||
        check_real("excitation.sd_on", e->sd_on, 0.0, INFINITY, 0, 0, err))
        return -1;
    if (!(e->sd_on > e->sd_off))
        return auvftc_fail(err, "'excitation.sd_on' = %.16g must be greater than "
                           "'excitation.sd_off' = %.16g (in parameter 'settings')",
                           e->sd_on, e->sd_off);
    if (check_real("excitation.ramp_s", e->ramp_s, 0.0, INFINITY, 0, 0, err)) return -1;
    for (axis = 0; axis < 2; axis++) {
        const double *om = axis ? e->xy_omegas : e->psi_omegas;
        const int nom = axis ? e->n_xy_omegas : e->n_psi_omegas;
        for (i = 0; i < nom; i++)
            if (om[i] * Ts >= PI)
                return auvftc_fail(err, "'excitation.%s_omegas[%d]' (in parameter 'settings') "
                                   "= %.16g rad/s must be below the Nyquist frequency pi / Ts "
                                   "= %g rad/s", axis ? "xy" : "psi", i, om[i], PI / Ts);
    }
    return 0;
}

static int check_reference(mpcrnn_reference_config *r, auvftc_err *err)
{
    char nm[160];
    int i;
    if (check_choice("reference.kind", r->kind, REF_KINDS, err)) return -1;
    if (r->kind == MPCRNN_REF_SETPOINT) return check_vector("reference.point", r->point, 3, 0, err);
    if (r->kind == MPCRNN_REF_COSINE)
        return check_vector("reference.amplitude", r->amplitude, 3, 0, err) ||
               check_vector("reference.omega", r->omega, 3, 0, err) ||
               check_vector("reference.phase", r->phase, 3, 0, err) ||
               check_vector("reference.offset", r->offset, 3, 0, err) ? -1 : 0;
    /* Waypoints.__post_init__ */
    if (r->n_waypoints < 1 || r->n_waypoints > MPCRNN_WAYPOINTS_MAX)
        return auvftc_fail(err, "%s must hold 1 to %d waypoints (the standalone FMU's "
                           "capacity), got %d", fmu_name("reference.times", -1, nm, sizeof nm),
                           MPCRNN_WAYPOINTS_MAX, r->n_waypoints);
    for (i = 0; i < r->n_waypoints; i++)
        if (!isfinite(r->times[i]))
            return auvftc_fail(err, "%s must be a non-empty finite 1-D list",
                               fmu_name("reference.times", -1, nm, sizeof nm));
    for (i = 1; i < r->n_waypoints; i++)
        if (!(r->times[i] - r->times[i - 1] > 0))
            return auvftc_fail(err, "%s must be strictly increasing",
                               fmu_name("reference.times", -1, nm, sizeof nm));
    for (i = 0; i < 3 * r->n_waypoints; i++)
        if (r->n_points != r->n_waypoints || !isfinite(r->points[i]))
            return auvftc_fail(err, "%s must be a finite (%d, 3) array (one [x, y, psi] per "
                               "time)", fmu_name("reference.points", -1, nm, sizeof nm),
                               r->n_waypoints);
    return 0;
}

/* the qp_settings.* keys each backend takes, as its Python solver names them (RNNSolver
 * .DEFAULTS; OSQPSolver: the OSQP settings with a C form, its aliases and kkt_check;
 * DAQPSolver: the daqp.solve settings with a C form, max_iter and kkt_check) */
static const char *const RNN_KEYS[] = {"lam", "tol", "max_iter", "step", "adaptive_step",
                                       "check_every", "eps_infeasible", "kernel", "polish",
                                       "shortcut", NULL};
static const char *const OSQP_KEYS[] = {"rho", "sigma", "alpha", "eps_abs", "eps_rel",
                                        "eps_prim_inf", "eps_dual_inf", "delta",
                                        "adaptive_rho_tolerance", "scaling",
                                        "adaptive_rho_interval", "check_termination",
                                        "polish_refine_iter", "adaptive_rho", "check_dualgap",
                                        "polishing", "polish", "warm_starting", "warm_start",
                                        "verbose", "max_iter", "kkt_check", NULL};
static const char *const DAQP_KEYS[] = {"primal_tol", "dual_tol", "iter_limit", "max_iter",
                                        "kkt_check", NULL};

static int check_qp_keys(const mpcrnn_qp_config *q, int backend, auvftc_err *err)
{
    const char *const *keys = backend == MPCRNN_QP_OSQP ? OSQP_KEYS
                              : (backend == MPCRNN_QP_DAQP ? DAQP_KEYS : RNN_KEYS);
    size_t i;
    for (i = 0; i < mpcrnn_n_fields; i++) {
        const mpcrnn_field *f = &mpcrnn_fields[i];
        const int bit = qp_bit(f);
        int j, ok = 0;
        if (bit < 0 || !((q->given >> bit) & 1u)) continue;
        for (j = 0; keys[j] != NULL; j++) ok = ok || strcmp(f->key + 12, keys[j]) == 0;
        if (!ok) {
            char list[512] = "";
            for (j = 0; keys[j] != NULL; j++) {
                if (j) strncat(list, ", ", sizeof list - strlen(list) - 1);
                strncat(list, keys[j], sizeof list - strlen(list) - 1);
            }
            return auvftc_fail(err, "'%s' (in parameter 'settings') is not a setting of "
                               "qp_backend = '%s'; its settings (with a standalone form): %s",
                               f->key, QP_BACKENDS[backend], list);
        }
    }
    return 0;
}

/* OSQP's and DAQP's own checks of the values (and OSQPSolver's of kkt_check) */
static int check_dense_settings(const mpcrnn_qp_config *q, int backend, auvftc_err *err)
{
    int i;
    if (backend == MPCRNN_QP_OSQP) {
        struct { const char *k; double v, lo, hi; int lo_open, hi_open; } r[] = {
            {"qp_settings.rho", q->rho, 0.0, INFINITY, 1, 1},
            {"qp_settings.sigma", q->sigma, 0.0, INFINITY, 1, 1},
            {"qp_settings.alpha", q->alpha, 0.0, 2.0, 1, 1},
            {"qp_settings.eps_abs", q->eps_abs, 0.0, INFINITY, 0, 1},
            {"qp_settings.eps_rel", q->eps_rel, 0.0, INFINITY, 0, 1},
            {"qp_settings.eps_prim_inf", q->eps_prim_inf, 0.0, INFINITY, 0, 1},
            {"qp_settings.eps_dual_inf", q->eps_dual_inf, 0.0, INFINITY, 0, 1},
            {"qp_settings.delta", q->delta, 0.0, INFINITY, 1, 1},
            {"qp_settings.adaptive_rho_tolerance", q->adaptive_rho_tolerance, 1.0, INFINITY, 0,
             1},
            {"qp_settings.kkt_check", q->kkt_check, 0.0, INFINITY, 1, 1}};
        struct { const char *k; int v, lo; } n[] = {
            {"qp_settings.max_iter", q->max_iter, 1},
            {"qp_settings.scaling", q->scaling, 0},
            {"qp_settings.adaptive_rho_interval", q->adaptive_rho_interval, 0},
            {"qp_settings.check_termination", q->check_termination, 0},
            {"qp_settings.polish_refine_iter", q->polish_refine_iter, 0}};
        for (i = 0; i < (int)(sizeof r / sizeof r[0]); i++)
            if (check_real(r[i].k, r[i].v, r[i].lo, r[i].hi, r[i].lo_open, r[i].hi_open, err))
                return -1;
        for (i = 0; i < (int)(sizeof n / sizeof n[0]); i++)
            if (check_int(n[i].k, n[i].v, n[i].lo, INT32_MAX, err)) return -1;
        return check_bool("qp_settings.adaptive_rho", q->adaptive_rho, err) ||
               check_bool("qp_settings.check_dualgap", q->check_dualgap, err) ||
               check_bool("qp_settings.polishing", q->polishing, err) ||
               check_bool("qp_settings.warm_starting", q->warm_starting, err) ||
               check_bool("qp_settings.warm_start", q->warm_start, err) ||
               check_bool("qp_settings.verbose", q->verbose, err) ? -1 : 0;
    }
    if (backend == MPCRNN_QP_DAQP)
        return check_real("qp_settings.primal_tol", q->primal_tol, 0.0, INFINITY, 0, 1, err) ||
               check_real("qp_settings.dual_tol", q->dual_tol, 0.0, INFINITY, 0, 1, err) ||
               check_real("qp_settings.kkt_check", q->kkt_check, 0.0, INFINITY, 1, 1, err) ||
               check_int("qp_settings.iter_limit", q->iter_limit, 1, INT32_MAX, err) ||
               check_int("qp_settings.max_iter", q->max_iter, 1, INT32_MAX, err) ? -1 : 0;
    return 0;
}

static int check_config(mpcrnn_config *c, const auvftc_vehicle *veh, auvftc_err *err)
{
    char nm[160];
    int i;
    /* _Common.__post_init__ */
    if (check_real("Ts", c->Ts, 0.0, INFINITY, 1, 0, err) ||
        check_int("N", c->N, 1, 10000, err) ||
        check_int("Nu", c->Nu, 1, c->N, err))
        return -1;
    if (c->N > MPCRNN_N_MAX)
        return auvftc_fail(err, "'N' = %d exceeds the standalone MPCRNN FMU's capacity N <= %d",
                           c->N, MPCRNN_N_MAX);
    if (c->Nu > MPCRNN_NU_MAX)
        return auvftc_fail(err, "'Nu' = %d exceeds the standalone MPCRNN FMU's capacity "
                           "Nu <= %d", c->Nu, MPCRNN_NU_MAX);
    if (check_weight("Q", c->Q, 6, 0, err) || check_weight("R", c->R, 3, 1, err) ||
        check_vector("u0", c->u0, 3, 0, err) || check_reference(&c->reference, err) ||
        check_bool("wrap_heading", c->wrap_heading, err) ||
        check_int("model_substeps", c->model_substeps, 1, 1000, err))
        return -1;
    /* MPCSettings.__post_init__ */
    if (check_vector("du_min", c->du_min, 3, 1, err) ||
        check_vector("du_max", c->du_max, 3, 1, err))
        return -1;
    for (i = 0; i < 3; i++) {
        if (c->du_min[i] > 0 || c->du_min[i] == INFINITY)
            return auvftc_fail(err, "%s must be <= 0 (or -inf), got %.16g",
                               fmu_name("du_min", i, nm, sizeof nm), c->du_min[i]);
        if (c->du_max[i] < 0 || c->du_max[i] == -INFINITY)
            return auvftc_fail(err, "%s must be >= 0 (or inf), got %.16g",
                               fmu_name("du_max", i, nm, sizeof nm), c->du_max[i]);
    }
    if (check_bool("output_constraints", c->output_constraints, err) ||
        check_bool("dmc_offset", c->dmc_offset, err) ||
        check_bool("drift_feedforward", c->drift_feedforward, err) ||
        check_choice("qp_backend", c->qp_backend, QP_BACKENDS, err) ||
        check_choice("kernel", c->kernel, KERNELS, err) ||
        check_bool("accept_unconverged", c->accept_unconverged, err) ||
        check_choice("linearisation", c->linearisation, LINEARISATIONS, err) ||
        check_int("max_linearisations", c->max_linearisations, 1, 100, err) ||
        check_real("linearisation_tol", c->linearisation_tol, 0.0, INFINITY, 0, 0, err) ||
        check_excitation(&c->excitation, c->Ts, err))
        return -1;
    /* Controller.__init__: u0 within the input limits */
    for (i = 0; i < 3; i++)
        if (c->u0[i] < veh->tau_min[i] || c->u0[i] > veh->tau_max[i])
            return auvftc_fail(err, "%s = %.16g is outside the input limits [%.16g, %.16g]",
                               fmu_name("u0", i, nm, sizeof nm), c->u0[i], veh->tau_min[i],
                               veh->tau_max[i]);
    /* the qp_settings keys the backend takes (make_solver: the solver refuses others) */
    if (check_qp_keys(&c->qp_settings, c->qp_backend, err) ||
        check_dense_settings(&c->qp_settings, c->qp_backend, err))
        return -1;
    /* kernel = "reference" (and qp_settings.kernel) name the Python FMU's numpy oracle:
     * here both values run the one compiled path, which agrees with that oracle to the
     * network's tolerance (docs/controllers.md, "The compiled fast path") */
    /* RNNSolver.__init__ (positive_float, positive_int) */
    {
        const mpcrnn_qp_config *q = &c->qp_settings;
        struct { const char *k; double v, hi; } pos[] = {
            {"qp_settings.lam", q->lam, INFINITY}, {"qp_settings.tol", q->tol, INFINITY},
            {"qp_settings.step", q->step, 2.0},
            {"qp_settings.eps_infeasible", q->eps_infeasible, INFINITY}};
        for (i = 0; i < 4; i++)
            if (!(pos[i].v > 0.0 && isfinite(pos[i].v)) || !(pos[i].v < pos[i].hi))
                return auvftc_fail(err, "'%s' (in parameter 'settings') must be in (0, %g), "
                                   "got %.16g", pos[i].k, pos[i].hi, pos[i].v);
        if (q->max_iter < 1)
            return auvftc_fail(err, "'qp_settings.max_iter' (in parameter 'settings') must be "
                               "an integer >= 1, got %d", q->max_iter);
        if (q->check_every < 1)
            return auvftc_fail(err, "'qp_settings.check_every' (in parameter 'settings') must "
                               "be an integer >= 1, got %d", q->check_every);
        if (check_bool("qp_settings.adaptive_step", q->adaptive_step, err) ||
            check_bool("qp_settings.polish", q->polish, err) ||
            check_bool("qp_settings.shortcut", q->shortcut, err) ||
            check_choice("qp_settings.kernel", q->kernel, KERNELS, err))
            return -1;
    }
    return 0;
}

void mpcrnn_core_reset(mpcrnn_core *core)
{
    int i;
    for (i = 0; i < 3; i++) core->u_prev[i] = core->cfg.u0[i];
    core->has_warm = 0;
    core->has_pred_next = 0;
    core->osqp_rho = core->osqp.rho;   /* OSQP's step size as a fresh workspace has it */
    core->level[0] = core->level[1] = core->target[0] = core->target[1] = 0.0;
    core->samples = 0;
    memset(&core->out, 0, sizeof core->out);
    for (i = 0; i < 3; i++) core->out.tau_cmd[i] = core->cfg.u0[i];
    strcpy(core->out.status_text, "solved");
}

int mpcrnn_core_init(mpcrnn_core *core, const mpcrnn_config *cfg, const auvftc_vehicle *veh,
                     auvftc_err *err)
{
    /* built in a local copy first, so that core is untouched on error */
    mpcrnn_core *c = (mpcrnn_core *)malloc(sizeof *c);
    double Mi[9];
    int i, j, w, N, Nu, nd, r;
    if (c == NULL) return auvftc_fail(err, "MPCRNN: out of memory");
    memset(c, 0, sizeof *c);
    c->cfg = *cfg;
    for (i = 0; i < 9; i++)
        if (!isfinite(veh->M[i]) || !isfinite(veh->D_lin[i])) {
            free(c);
            return auvftc_fail(err, "parameter 'model': M and D_lin must be finite");
        }
    if (!inverse3(veh->M, Mi)) {
        free(c);
        return auvftc_fail(err, "parameter 'model': the inertia matrix M is singular");
    }
    if (check_config(&c->cfg, veh, err)) {
        free(c);
        return -1;
    }
    /* pack_vehicle: m11, m22, m23, M^-1, D_lin, D_quad */
    c->veh[V_M11] = veh->M[0];
    c->veh[V_M22] = veh->M[4];
    c->veh[V_M23] = veh->M[5];
    for (i = 0; i < 9; i++) {
        c->veh[V_MI + i] = Mi[i];
        c->veh[V_DL + i] = veh->D_lin[i];
    }
    for (i = 0; i < 3; i++) {
        c->veh[V_DQ + i] = veh->D_quad[i];
        c->u_min[i] = veh->tau_min[i];
        c->u_max[i] = veh->tau_max[i];
    }
    c->psi_max = veh->psi_max;
    c->r_max = veh->r_max;
    /* MPCNPL.__init__ */
    N = c->cfg.N;
    Nu = c->cfg.Nu;
    nd = 3 * Nu;
    c->nd = nd;
    c->q_diag = sqrt_psd(c->cfg.Q, c->qh);
    {
        const mpcrnn_qp_config *q = &c->cfg.qp_settings;
        c->qp_set[0] = q->tol;                 /* rnn_fast.SETTINGS order */
        c->qp_set[1] = (double)q->max_iter;
        c->qp_set[2] = (double)q->check_every;
        c->qp_set[3] = q->eps_infeasible;
        c->qp_set[4] = q->lam;
        c->qp_set[5] = q->polish ? 1.0 : 0.0;
        c->qp_set[6] = q->shortcut ? 1.0 : 0.0;
        /* OSQPSolver(**qp_settings): OSQPSolver.DEFAULTS where a shared key is not given,
         * the aliases polish -> polishing, warm_start -> warm_starting */
        auvftc_osqp_defaults(&c->osqp);
        c->osqp.rho = q->rho;
        c->osqp.sigma = q->sigma;
        c->osqp.alpha = q->alpha;
        c->osqp.eps_abs = q->eps_abs;
        c->osqp.eps_rel = q->eps_rel;
        c->osqp.eps_prim_inf = q->eps_prim_inf;
        c->osqp.eps_dual_inf = q->eps_dual_inf;
        c->osqp.delta = q->delta;
        c->osqp.adaptive_rho_tolerance = q->adaptive_rho_tolerance;
        c->osqp.scaling = q->scaling;
        c->osqp.adaptive_rho = q->adaptive_rho;
        c->osqp.adaptive_rho_interval = q->adaptive_rho_interval;
        c->osqp.check_termination = q->check_termination;
        c->osqp.check_dualgap = q->check_dualgap;
        c->osqp.polish_refine_iter = q->polish_refine_iter;
        c->osqp.kkt_check = q->kkt_check;
        if (qp_given(q, "max_iter")) c->osqp.max_iter = q->max_iter;
        if (qp_given(q, "polishing")) c->osqp.polishing = q->polishing;
        else if (qp_given(q, "polish")) c->osqp.polishing = q->polish;
        if (qp_given(q, "warm_starting")) c->osqp.warm_starting = q->warm_starting;
        else if (qp_given(q, "warm_start")) c->osqp.warm_starting = q->warm_start;
        /* DAQPSolver(**qp_settings): max_iter for iter_limit; kkt_check off unless given */
        auvftc_daqp_defaults(&c->daqp);
        c->daqp.primal_tol = q->primal_tol;
        c->daqp.dual_tol = q->dual_tol;
        if (qp_given(q, "iter_limit")) c->daqp.iter_limit = q->iter_limit;
        else if (qp_given(q, "max_iter")) c->daqp.iter_limit = q->max_iter;
        c->daqp_kkt_check = qp_given(q, "kkt_check") ? q->kkt_check : 0.0;
    }
    /* increment rows: the entries of tile(du_min/du_max, Nu) with a finite bound */
    c->n_du = 0;
    for (j = 0; j < nd; j++)
        if (isfinite(c->cfg.du_min[j % 3]) || isfinite(c->cfg.du_max[j % 3]))
            c->du_rows[c->n_du++] = j;
    c->n_y = c->cfg.output_constraints ? 2 * N : 0;
    c->m = nd + c->n_du + c->n_y;
    /* _shift_maps (the z part): input rows block j <- j + 1, the last keeps itself;
     * increment row of entry e <- the row of entry e + 3 (if any); output rows sample
     * i <- min(i + 1, N - 1) */
    for (j = 0; j < nd; j++) c->zmap[j] = j < nd - 3 ? j + 3 : j;
    for (r = 0; r < c->n_du; r++) {
        int src = -1;
        for (w = 0; w < c->n_du; w++)
            if (c->du_rows[w] == c->du_rows[r] + 3) src = w + nd;
        c->zmap[nd + r] = src;
    }
    for (i = 0; i < N && c->n_y; i++)
        for (j = 0; j < 2; j++)
            c->zmap[nd + c->n_du + 2 * i + j] = nd + c->n_du + 2 * (i + 1 < N ? i + 1 : N - 1) + j;
    /* Excitation.__init__ */
    {
        const mpcrnn_excitation_config *e = &c->cfg.excitation;
        c->exc_max_step = e->ramp_s == 0 ? INFINITY : c->cfg.Ts / e->ramp_s;
        c->exc_snap = c->exc_max_step * (1.0 + 1e-9);
        c->exc_a_psi = e->psi_rms * sqrt(2.0 / e->n_psi_omegas);
        c->exc_a_xy = e->xy_rms * sqrt(2.0 / e->n_xy_omegas);
    }
    c->magic = MPCRNN_MAGIC;
    mpcrnn_core_reset(c);
    *core = *c;
    free(c);
    return 0;
}

/* ---- one sample ----------------------------------------------------------------------------- */

/* Excitation.update (docs/controllers.md, information-gated excitation): the levels of
 * this sample from Pw_diag, adapting and gamma_hat, rate-limited by Ts / ramp_s */
static void excitation_update(mpcrnn_core *c, const double *pw, int adapting, const double *g)
{
    const mpcrnn_excitation_config *s = &c->cfg.excitation;
    double target[2];
    int i;
    if (adapting) {
        target[0] = target[1] = 1.0;
    } else {
        double v[2];
        const double var0 = fmax(pw[0], 0.0), var1 = fmax(pw[1], 0.0), var2 = fmax(pw[2], 0.0);
        if (s->gating == MPCRNN_GATING_MAX) {
            v[0] = v[1] = fmax(fmax(var0, var1), var2);
        } else {
            v[0] = var2;
            v[1] = var1 > var0 ? var1 : var0;
        }
        for (i = 0; i < 2; i++) {
            double ramp = (sqrt(v[i]) - s->sd_off) / (s->sd_on - s->sd_off);
            ramp = fmin(fmax(ramp, 0.0), 1.0);
            /* the ends compared as variances (Pw_diag = sd_on^2 is exactly full on) */
            target[i] = v[i] >= s->sd_on * s->sd_on ? 1.0
                        : (v[i] <= s->sd_off * s->sd_off ? 0.0 : ramp);
        }
    }
    if (s->xy_scale == MPCRNN_XY_GAMMA_HAT) {
        /* while adapting the floor, not gamma_hat (still the healthy value after a fault) */
        const double gm = adapting ? 0.0 : (g[1] > g[0] ? g[1] : g[0]);
        const double sc = gm > s->xy_scale_min ? gm : s->xy_scale_min;
        target[1] *= sc < 1.0 ? sc : 1.0;
    }
    for (i = 0; i < 2; i++) {
        const double diff = target[i] - c->level[i];
        c->level[i] = fabs(diff) <= c->exc_snap ? target[i]
                      : c->level[i] + copysign(c->exc_max_step, diff);
        c->target[i] = target[i];
    }
}

/* Excitation.signals + Excitation.add at one preview time tau, on the row r (6) */
static void excitation_add(const mpcrnn_core *c, double tau, double *r)
{
    const mpcrnn_excitation_config *s = &c->cfg.excitation;
    const double lp = c->level[0], lx = c->level[1];
    int j;
    if (lp == 0.0 && lx == 0.0) return;
    if (lp != 0.0) {
        double sp = 0.0, dp = 0.0;
        for (j = 0; j < s->n_psi_omegas; j++) {
            const double arg = tau * s->psi_omegas[j] + s->psi_phases[j];
            sp += sin(arg);
            dp += cos(arg) * s->psi_omegas[j];
        }
        r[2] += lp * (c->exc_a_psi * sp);
        r[5] += lp * (c->exc_a_psi * dp);
    }
    if (lx != 0.0) {
        double sx = 0.0, dxs = 0.0, cy = 0.0, dys = 0.0;
        double cp, spsi, dx, dy;
        for (j = 0; j < s->n_xy_omegas; j++) {
            const double arg = tau * s->xy_omegas[j] + s->xy_phases[j];
            const double sn = sin(arg), cs = cos(arg);
            sx += sn;
            dxs += cs * s->xy_omegas[j];
            cy += cs;
            dys += sn * s->xy_omegas[j];
        }
        cp = cos(r[2]);
        spsi = sin(r[2]);
        dx = lx * (c->exc_a_xy * dxs);
        dy = lx * (-c->exc_a_xy * dys);
        r[0] += lx * (c->exc_a_xy * sx);
        r[1] += lx * (c->exc_a_xy * cy);
        r[3] += cp * dx + spsi * dy;
        r[4] += -spsi * dx + cp * dy;
    }
}

/* the heading-aligned reference r_bar (N x 6) at t = t_k (docs/spec.md §4.7, §7;
 * MPCNPL.reference_preview_fast and align_heading). With t = k Ts exactly the preview
 * times are (k + i) Ts, else t + i Ts
 * (the off-grid and the reference path, `grid` = 0), i = 1..N. */
static void preview(const mpcrnn_core *c, double t, int grid, const double *x, double *rb)
{
    const int N = c->cfg.N;
    const double Ts = c->cfg.Ts;
    const double kq = t / Ts;
    double kd = 0.0, maxstep = 0.0;
    int i, j;
    if (grid) {
        grid = isfinite(kq);
        if (grid) {
            kd = round_half_even(kq);
            grid = kd * Ts == t;
        }
    }
    for (i = 0; i < N; i++) {
        /* (k + 1 + i) Ts: the integer sum is exact in double below 2^53, and rounded once
         * (as Python's int -> float) above */
        const double tau = grid ? (kd + (double)(1 + i)) * Ts : t + Ts * (double)(1 + i);
        double *r = rb + 6 * i;
        ref_position(&c->cfg.reference, tau, r);
        r[3] = r[4] = r[5] = 0.0;
        if (c->cfg.excitation.enabled) excitation_add(c, tau, r);
    }
    if (!c->cfg.wrap_heading) return;
    /* align_heading: unwrap the psi column if a step exceeds pi (np.unwrap), then shift it
     * by the multiple of 2 pi that puts r_bar[0, 2] - psi_now in [-pi, pi] */
    for (i = 1; i < N; i++) maxstep = fmax(maxstep, fabs(rb[6 * i + 2] - rb[6 * (i - 1) + 2]));
    if (N > 1 && maxstep > PI) {
        double cum = 0.0, prev = rb[2];
        for (i = 1; i < N; i++) {
            const double p = rb[6 * i + 2], dd = p - prev;
            double ddmod = np_mod(dd + PI, TWO_PI) - PI, corr;
            if (ddmod == -PI && dd > 0) ddmod = PI;
            corr = fabs(dd) < PI ? 0.0 : ddmod - dd;
            cum += corr;
            prev = p;
            rb[6 * i + 2] = p + cum;
        }
    }
    {
        const double shift = TWO_PI * round_half_even((x[2] - rb[2]) / TWO_PI);
        for (j = 0; j < N; j++) rb[6 * j + 2] += shift;
    }
}

/* the large-norm linearisation (mpc_build's EXPM_LARGE_NORM: Python then runs
 * MPCNPL.build_problem, whose ZOH uses scipy's expm): Ad, Bd = expm([[A, B], [0, 0]] Ts)
 * by scaling and squaring until the norm is <= 1/4 (the degree-10 Taylor polynomial of
 * dynamics.expm_small, no norm limit), then G, H, f as step_response_G and build_problem.
 * Returns a BUILD_* code. */
static int build_large_norm(const mpcrnn_core *c, const double *x, const double *g,
                            const double *dc, const double *rb, const double *y0,
                            const double *rbar2, double *G, double *H,
                            double *f, double *Gs, double *es)
{
    enum { NA = 9 };
    const int N = c->cfg.N, nd = c->nd, ny = 6 * N;
    const double Ts = c->cfg.Ts;
    double A[36], Z[NA * NA], X[NA * NA], E[NA * NA], T[NA * NA], Ad[36], Bd[18], P[18], Pn[18];
    double norm = 0.0;
    int i, j, l, k, s = 0;
    auv_jacobian_x(c->veh, x, dc, 6, A);
    memset(Z, 0, sizeof Z);
    for (i = 0; i < 6; i++) {
        for (j = 0; j < 6; j++) Z[i * NA + j] = A[i * 6 + j] * Ts;
        for (j = 0; j < 3; j++)
            Z[i * NA + 6 + j] = (i < 3 ? 0.0 : c->veh[V_MI + 3 * (i - 3) + j] * g[j]) * Ts;
    }
    for (j = 0; j < NA; j++) {
        double col = 0.0;
        for (i = 0; i < NA; i++) col += fabs(Z[i * NA + j]);
        if (col > norm || col != col) norm = col;
    }
    if (!isfinite(norm)) return BUILD_LINEARIZATION;
    if (norm > 0.25) s = (int)ceil(log2(norm / 0.25));
    if (s > 1100) return BUILD_LINEARIZATION;   /* bounded: 2^1100 exceeds any double */
    for (i = 0; i < NA * NA; i++) X[i] = Z[i] * pow(0.5, s);
    for (i = 0; i < NA * NA; i++) E[i] = X[i] * 0.1;
    for (i = 0; i < NA; i++) E[i * NA + i] += 1.0;
    for (k = 9; k >= 1; k--) {
        for (i = 0; i < NA; i++)
            for (j = 0; j < NA; j++) {
                double acc = 0.0;
                for (l = 0; l < NA; l++) acc += X[i * NA + l] * E[l * NA + j];
                T[i * NA + j] = acc * (1.0 / k) + (i == j ? 1.0 : 0.0);
            }
        memcpy(E, T, sizeof T);
    }
    for (k = 0; k < s; k++) {
        for (i = 0; i < NA; i++)
            for (j = 0; j < NA; j++) {
                double acc = 0.0;
                for (l = 0; l < NA; l++) acc += E[i * NA + l] * E[l * NA + j];
                T[i * NA + j] = acc;
            }
        memcpy(E, T, sizeof T);
    }
    for (i = 0; i < 6; i++) {
        for (j = 0; j < 6; j++) Ad[i * 6 + j] = E[i * NA + j];
        for (j = 0; j < 3; j++) Bd[i * 3 + j] = E[i * NA + 6 + j];
    }
    for (i = 0; i < 36; i++)
        if (!isfinite(Ad[i])) return BUILD_LINEARIZATION;
    for (i = 0; i < 18; i++)
        if (!isfinite(Bd[i])) return BUILD_LINEARIZATION;
    /* step_response_G: S_j = sum_{l<j} Ad^l Bd in the first column block, then shifted */
    memset(G, 0, (size_t)ny * nd * sizeof(double));
    memcpy(P, Bd, sizeof P);
    for (i = 0; i < N; i++) {
        for (j = 0; j < 6; j++)
            for (l = 0; l < 3; l++)
                G[(6 * i + j) * nd + l] = (i ? G[(6 * (i - 1) + j) * nd + l] : 0.0) + P[3 * j + l];
        for (j = 0; j < 6; j++)
            for (l = 0; l < 3; l++) {
                double acc = 0.0;
                for (k = 0; k < 6; k++) acc += Ad[6 * j + k] * P[3 * k + l];
                Pn[3 * j + l] = acc;
            }
        memcpy(P, Pn, sizeof P);
    }
    for (k = 1; k < c->cfg.Nu; k++)
        for (i = 6 * k; i < ny; i++)
            for (l = 0; l < 3; l++) G[i * nd + 3 * k + l] = G[(i - 6 * k) * nd + l];
    /* Gs = Qbar^1/2 G, es = Qbar^1/2 (r_bar - y0) (Qh symmetric), H, f */
    for (i = 0; i < N; i++)
        for (j = 0; j < 6; j++) {
            double acc = 0.0;
            for (l = 0; l < nd; l++) {
                double gg = 0.0;
                for (k = 0; k < 6; k++) gg += c->qh[6 * j + k] * G[(6 * i + k) * nd + l];
                Gs[l * ny + 6 * i + j] = gg;
            }
            for (k = 0; k < 6; k++) acc += (rb[6 * i + k] - y0[6 * i + k]) * c->qh[6 * j + k];
            es[6 * i + j] = acc;
        }
    for (j = 0; j < nd; j++) {
        double acc = 0.0;
        for (l = 0; l < nd; l++) {
            double h = 0.0;
            for (i = 0; i < ny; i++) h += Gs[j * ny + i] * Gs[l * ny + i];
            H[j * nd + l] = 2.0 * h + rbar2[j * nd + l];
        }
        for (i = 0; i < ny; i++) acc += Gs[j * ny + i] * es[i];
        f[j] = -2.0 * acc;
    }
    for (i = 0; i < nd * nd; i++)
        if (!isfinite(H[i])) return BUILD_QP;
    for (i = 0; i < nd; i++)
        if (!isfinite(f[i])) return BUILD_QP;
    return BUILD_OK;
}

/* a fallback (docs/spec.md §4.6, §10; Controller.step's "fallback:<reason>"): the last input
 * saturated, the warm start and the DMC memory dropped */
static void set_fallback(mpcrnn_core *c, const char *reason, int iters)
{
    int i;
    for (i = 0; i < 3; i++)   /* np.clip(u_prev, u_min, u_max) */
        c->out.tau_cmd[i] = fmin(fmax(c->u_prev[i], c->u_min[i]), c->u_max[i]);
    c->out.violation = 0.0;
    c->out.qp_iterations = iters;
    c->out.fallback = 1;
    c->out.status = 2;
    snprintf(c->out.status_text, sizeof c->out.status_text, "fallback:%s", reason);
    /* _on_fallback -> MPCNPL._reset: no warm start, no DMC memory */
    c->has_warm = 0;
    c->has_pred_next = 0;
}

static const char *const BUILD_REASONS[] = {"", "prediction_nonfinite", "linearization_nonfinite",
                                            "qp_nonfinite"};
static const char *const QP_STATUS[] = {"solved", "max_iter", "infeasible", "numerical_error"};

/* qp_backend "daqp" / "osqp": DAQPSolver.solve / OSQPSolver.solve (qp/daqp_backend.py,
 * qp/osqp_backend.py) in C (auvftc_qp_dense.h), with the same warm start (daqp: the shifted
 * z seeds the working set; osqp: the shifted x and y = -z) and the same status mapping;
 * returns the status code (QP_SOLVED .. QP_NUMERICAL), x in du, z, the iterations */
static int dense_qp(mpcrnn_core *c, int nd, int m, const double *H, const double *f,
                    const double *E, const double *lo, const double *hi, const double *xw,
                    const double *zw, double *work, double *du, double *z, int *iters)
{
    int code, i;
    if (c->cfg.qp_backend == MPCRNN_QP_OSQP) {
        double kkt;
        int polished;
        return auvftc_osqp_backend(nd, m, H, f, E, lo, hi, xw, zw, &c->osqp, &c->osqp_rho,
                                   work, du, z, iters, &polished, &kkt);
    }
    code = auvftc_daqp_solve(nd, m, H, f, E, lo, hi, zw, &c->daqp, work, du, z, iters);
    if (code == QP_NUMERICAL) {         /* fallback_x: the warm start's x, or zeros */
        for (i = 0; i < nd; i++) du[i] = xw != NULL ? xw[i] : 0.0;
        for (i = 0; i < m; i++) z[i] = 0.0;
    } else if (code == QP_SOLVED && c->daqp_kkt_check > 0 &&
               auvftc_qp_kkt_rel(nd, m, H, f, E, lo, hi, du, z) > c->daqp_kkt_check) {
        code = QP_NUMERICAL;            /* DAQPSolver's kkt_check */
    }
    return code;
}

/* MPCNPL._problem (docs/spec.md §4.5): E = [Itil; increment rows; G rows of psi and r],
 * the input bounds as increments from u(k-1), the output bounds around y0 */
static void qp_rows(const mpcrnn_core *c, const double *G, const double *y0, double *E,
                    double *lo, double *hi)
{
    const mpcrnn_config *s = &c->cfg;
    const int nd = c->nd, Nu = s->Nu;
    int i, j;
    for (i = 0; i < Nu; i++)
        for (j = 0; j <= i; j++)
            for (int l = 0; l < 3; l++) E[(3 * i + l) * nd + 3 * j + l] = 1.0;
    for (i = 0; i < nd; i++) {
        lo[i] = c->u_min[i % 3] - c->u_prev[i % 3];
        hi[i] = c->u_max[i % 3] - c->u_prev[i % 3];
    }
    for (i = 0; i < c->n_du; i++) {
        const int e = c->du_rows[i];
        E[(nd + i) * nd + e] = 1.0;
        lo[nd + i] = s->du_min[e % 3];
        hi[nd + i] = s->du_max[e % 3];
    }
    for (i = 0; i < c->n_y; i++) {
        const int row = 6 * (i / 2) + (i % 2 ? 5 : 2);   /* psi, r of sample i / 2 */
        const double bound = i % 2 ? c->r_max : c->psi_max;
        memcpy(E + (size_t)(nd + c->n_du + i) * nd, G + (size_t)row * nd,
               (size_t)nd * sizeof(double));
        lo[nd + c->n_du + i] = -bound - y0[row];
        hi[nd + c->n_du + i] = bound - y0[row];
    }
}

/* the QP (docs/spec.md §5) by the backend qp_backend names: the network (RNNSolver's fast
 * integrator) from the warm z, or the dense solver (dense_qp); the status code, or -1 for
 * an H the network finds not positive definite (qp_invalid); qpout[3] the network's code */
static int qp_solve(mpcrnn_core *c, const double *H, const double *f, const double *E,
                    const double *lo, const double *hi, const double *zw, const double *xw,
                    double *qpwork, double *du, double *z, double *info, double *qpout,
                    int *iters)
{
    const int nd = c->nd, m = c->m;
    int code, i;
    if (c->cfg.qp_backend == MPCRNN_QP_RNN) {
        code = rnn_fast(nd, m, H, f, E, lo, hi, zw, c->qp_set, du, z, info);
        qpout[3] = (double)code;
        *iters = (int)info[0];
        if (code == QP_NOT_PD) {      /* ConfigError from the solver: qp_invalid */
            *iters = 0;
            return -1;
        }
        if (code == QP_NUMERICAL)     /* fallback_x: zeros (the warm start is a plain z) */
            for (i = 0; i < nd; i++) du[i] = 0.0;
        return code;
    }
    code = dense_qp(c, nd, m, H, f, E, lo, hi, xw, zw, qpwork, du, z, iters);
    qpout[3] = (double)code;
    return code;
}

/* MPCNPL.plan_inputs: the inputs U (3Nu) of the increments du_plan from u(k-1), clipped to
 * the input limits, and the increments du (3Nu) of the clipped plan */
static void plan_inputs(const mpcrnn_core *c, const double *du_plan, double *U, double *du)
{
    double acc[3] = {0.0, 0.0, 0.0};
    int i;
    for (i = 0; i < c->nd; i++) {
        const int a = i % 3;
        acc[a] = acc[a] + du_plan[i];
        U[i] = fmin(fmax(c->u_prev[a] + acc[a], c->u_min[a]), c->u_max[a]);
        du[i] = U[i] - (i < 3 ? c->u_prev[a] : U[i - 3]);
    }
}

int mpcrnn_core_sample_into(mpcrnn_core *core, double t, const mpcrnn_inputs *in,
                            double *scratch, auvftc_err *err)
{
    mpcrnn_core *c = core;
    const mpcrnn_config *s;
    int N, Nu, nd, ny, m, i, j, code;
    double x[6], g[3], d[3], dmc[6];
    double *buf, *inp, *rb, *out, *y0, *G, *H, *f, *work, *rbar2, *E, *lo, *hi, *du, *z, *info;
    double *qpout, *qpwork = NULL;
    double *tU, *tdu, *tY, *tsx, *tsz, *tsinfo, *tnl;
    size_t total, off[MPCRNN_SCR_COUNT];

    if (c == NULL || c->magic != MPCRNN_MAGIC)
        return auvftc_fail(err, "MPCRNN: the core is not initialised");
    s = &c->cfg;
    /* Controller.step: the input checks, before anything changes */
    for (i = 0; i < 6; i++)
        if (!isfinite(in->x_hat[i]))
            return auvftc_fail(err, "input 'x_hat.%s' must be finite, got %.16g",
                               STATE_NAMES[i], in->x_hat[i]);
    for (i = 0; i < 3; i++)
        if (!isfinite(in->gamma_hat[i]))
            return auvftc_fail(err, "input 'gamma_hat[%d]' must be finite, got %.16g", i + 1,
                               in->gamma_hat[i]);
    for (i = 0; i < 2; i++)
        if (!isfinite(in->d_hat[i]))
            return auvftc_fail(err, "input 'd_hat.%s' must be finite, got %.16g",
                               i ? "y" : "x", in->d_hat[i]);
    for (i = 0; i < 3; i++)
        if (!isfinite(in->Pw_diag[i]) || in->Pw_diag[i] < 0)
            return auvftc_fail(err, "input 'Pw_diag[%d]' must be finite and >= 0 (a variance), "
                               "got %.16g", i + 1, in->Pw_diag[i]);
    if (!isfinite(t)) return auvftc_fail(err, "MPCRNN: the sample time t_k must be finite");

    N = s->N;
    Nu = s->Nu;
    nd = c->nd;
    ny = 6 * N;
    m = c->m;
    /* scratch of this sample (dead between samples, so not part of the state):
     * mpc_build's in, out and work, 2 Rbar, E, lower, upper, the network's x, z, info */
    total = mpcrnn_core_scratch_layout(c, off);
    buf = scratch != NULL ? scratch : (double *)calloc(total, sizeof(double));
    if (buf == NULL) return auvftc_fail(err, "MPCRNN: out of memory for the sample's scratch");
    if (s->qp_backend != MPCRNN_QP_RNN) {
        /* the dense solver's workspace (auvftc_qp_dense.h), before anything changes */
        const size_t wo = auvftc_osqp_work_size(nd, m), wd = auvftc_daqp_work_size(nd, m);
        qpwork = (double *)calloc(s->qp_backend == MPCRNN_QP_OSQP ? wo : wd, sizeof(double));
        if (qpwork == NULL) {
            if (scratch == NULL) free(buf);
            return auvftc_fail(err, "MPCRNN: out of memory for the QP solver's workspace");
        }
    }
    if (scratch != NULL) memset(scratch, 0, total * sizeof(double));   /* as calloc's */
    inp = buf + off[MPCRNN_SCR_IN];
    rb = buf + off[MPCRNN_SCR_RBAR];
    out = buf + off[MPCRNN_SCR_Y0];
    y0 = out;
    G = buf + off[MPCRNN_SCR_G];
    H = buf + off[MPCRNN_SCR_H];
    f = buf + off[MPCRNN_SCR_F];
    work = buf + off[MPCRNN_SCR_WORK];
    rbar2 = buf + off[MPCRNN_SCR_RBAR2];
    E = buf + off[MPCRNN_SCR_E];
    lo = buf + off[MPCRNN_SCR_LOWER];
    hi = buf + off[MPCRNN_SCR_UPPER];
    du = buf + off[MPCRNN_SCR_DU];
    z = buf + off[MPCRNN_SCR_Z];
    info = buf + off[MPCRNN_SCR_INFO];
    qpout = buf + off[MPCRNN_SCR_QP];
    qpout[3] = -1.0;                   /* the network has not run */
    /* MPC-NPLT's block: the plan's U and increments, its prediction, the saved solution */
    tU = buf + off[MPCRNN_SCR_TRAJ];
    tdu = tU + nd;
    tY = tdu + nd;
    tsx = tY + ny;
    tsz = tsx + nd;
    tsinfo = tsz + m;
    tnl = tsinfo + RNN_INFO_SIZE;

    for (i = 0; i < 6; i++) x[i] = in->x_hat[i];
    for (i = 0; i < 3; i++) g[i] = in->gamma_hat[i];
    d[0] = in->d_hat[0];
    d[1] = in->d_hat[1];
    d[2] = 0.0;
    c->samples++;
    memset(&c->out, 0, sizeof c->out);
    if (s->excitation.enabled) excitation_update(c, in->Pw_diag, in->adapting != 0, g);

    /* build_problem_fast: drift feedforward, DMC offset, reference, mpc_build */
    {
        const double zero3[3] = {0.0, 0.0, 0.0};
        const double *dc = s->drift_feedforward ? d : zero3;
        for (i = 0; i < 6; i++) dmc[i] = 0.0;
        if (s->dmc_offset && c->has_pred_next) {
            for (i = 0; i < 6; i++) dmc[i] = x[i] - c->pred_next[i];
            dmc[2] = wrap_angle(dmc[2]);
        }
        preview(c, t, 1, x, rb);
        for (i = 0; i < 6; i++) inp[i] = x[i];
        for (i = 0; i < 3; i++) {
            inp[6 + i] = c->u_prev[i];
            inp[9 + i] = g[i];
            inp[12 + i] = dc[i];
        }
        for (i = 0; i < 6; i++) inp[15 + i] = dmc[i];
        /* 2 Rbar = 2 kron(I_Nu, R) */
        for (i = 0; i < Nu; i++)
            for (j = 0; j < 9; j++) rbar2[(3 * i + j / 3) * nd + 3 * i + j % 3] = 2.0 * s->R[j];
        if (s->linearisation == MPCRNN_LIN_POINT) {
            code = mpc_build(c->veh, inp, c->qh, rbar2, N, Nu, s->model_substeps, s->Ts,
                             c->q_diag, out, work);
            if (code == BUILD_LARGE_NORM) {
                /* Python's build_problem: the full preview at t + i Ts, then the numpy QP
                 * data */
                preview(c, t, 0, x, rb);
                code = build_large_norm(c, x, g, dc, rb, y0, rbar2, G, H, f, work,
                                        work + (size_t)ny * nd);
            }
        } else {
            /* MPCNPL._solve_along_trajectory: linearised along the shifted previous plan
             * (the held input without one) */
            int ok = c->has_warm;
            for (i = 0; i < nd && ok; i++) ok = isfinite(c->warm_x[i]);
            for (i = 0; i < nd; i++) tdu[i] = ok ? c->warm_x[i] : 0.0;
            plan_inputs(c, tdu, tU, tdu);
            code = mpc_build_traj(c->veh, inp, tU, c->qh, rbar2, N, Nu, s->model_substeps,
                                  s->Ts, c->q_diag, out, tY, work);
        }
        if (code != BUILD_OK) {
            set_fallback(c, code >= 1 && code <= 3 ? BUILD_REASONS[code] : "numerical_error", 0);
            goto publish;
        }
    }

    qp_rows(c, G, y0, E, lo, hi);

    /* the QP (docs/spec.md §5): the network (RNNSolver._solve_fast) or the dense solver of
     * qp_backend, warm-started from the shifted previous solution (warm_vector: ignored
     * unless finite) */
    {
        const double *zw = NULL, *xw = NULL;
        int iters;
        if (c->has_warm) {
            zw = c->warm_z;
            xw = c->warm_x;
            for (i = 0; i < m; i++)
                if (!isfinite(c->warm_z[i])) zw = NULL;
            for (i = 0; i < nd; i++)
                if (!isfinite(c->warm_x[i])) xw = NULL;
        }
        code = qp_solve(c, H, f, E, lo, hi, zw, xw, qpwork, du, z, info, qpout, &iters);
        if (code < 0) {
            set_fallback(c, "qp_invalid", 0);
            goto publish;
        }
        tnl[0] = 1.0;
        if (s->linearisation == MPCRNN_LIN_REPEATED) {
            /* MPC-NPLPT: re-linearise along each new plan until no input moves by more than
             * linearisation_tol of its range, max_linearisations, or a plan no better than the one it was
             * linearised along (that plan's solution, saved, stays) */
            int have_cost = 0, n_lin = 1, saved_code = 0, saved_iters = 0;
            double cost_plan = 0.0;
            while (n_lin < s->max_linearisations) {
                double diff = 0.0, cost_new;
                int finite = 1;
                if (code != QP_SOLVED && code != QP_MAX_ITER) break;
                for (i = 0; i < nd; i++) {   /* relative to the input's range (MPCNPL) */
                    const double span = c->u_max[i % 3] - c->u_min[i % 3];
                    const double range = isfinite(span) && span > 0 ? span : 1.0;
                    finite = finite && isfinite(du[i]);
                    diff = fmax(diff, fabs(du[i] - tdu[i]) / range);
                }
                if (!finite || diff <= s->linearisation_tol) break;
                plan_inputs(c, du, tU, tdu);
                if (mpc_build_traj(c->veh, inp, tU, c->qh, rbar2, N, Nu, s->model_substeps,
                                   s->Ts, c->q_diag, out, tY, work) != BUILD_OK)
                    break;
                qp_rows(c, G, y0, E, lo, hi);
                cost_new = mpc_nl_cost(N, Nu, c->qh, c->q_diag, rbar2, rb, tY, dmc, tdu);
                if (have_cost && !(cost_new < cost_plan)) {
                    memcpy(du, tsx, (size_t)nd * sizeof(double));
                    memcpy(z, tsz, (size_t)m * sizeof(double));
                    memcpy(info, tsinfo, RNN_INFO_SIZE * sizeof(double));
                    code = saved_code;
                    iters = saved_iters;
                    break;
                }
                memcpy(tsx, du, (size_t)nd * sizeof(double));
                memcpy(tsz, z, (size_t)m * sizeof(double));
                memcpy(tsinfo, info, RNN_INFO_SIZE * sizeof(double));
                saved_code = code;
                saved_iters = iters;
                cost_plan = cost_new;
                have_cost = 1;
                code = qp_solve(c, H, f, E, lo, hi, tsz, tsx, qpwork, du, z, info, qpout,
                                &iters);
                if (code < 0) {
                    set_fallback(c, "qp_invalid", 0);
                    goto publish;
                }
                n_lin++;
            }
            tnl[0] = (double)n_lin;
            if (s->qp_backend == MPCRNN_QP_RNN) qpout[3] = (double)code;
        }
        for (i = 0; i < nd; i++)
            if (!isfinite(du[i])) {
                set_fallback(c, "qp_nonfinite", iters);
                goto publish;
            }
        if (code != QP_SOLVED && !(code == QP_MAX_ITER && s->accept_unconverged)) {
            char reason[40];
            snprintf(reason, sizeof reason, "qp_%s", QP_STATUS[code]);
            set_fallback(c, reason, iters);
            goto publish;
        }
        /* the applied input: the first move within the increment limits, saturated */
        {
            double u[3], viol = 0.0;
            for (i = 0; i < 3; i++) {
                const double du0 = fmin(fmax(du[i], s->du_min[i]), s->du_max[i]);
                u[i] = fmin(fmax(c->u_prev[i] + du0, c->u_min[i]), c->u_max[i]);
            }
            for (i = 0; i < 3; i++)
                if (!isfinite(u[i])) {   /* Controller.step: "non-finite command" */
                    set_fallback(c, "numerical_error", 0);
                    goto publish;
                }
            /* MPCProblem.violation of the applied plan (first move replaced) */
            memcpy(qpout, du, 3 * sizeof(double));   /* the QP's own first move */
            for (i = 0; i < 3; i++) du[i] = u[i] - c->u_prev[i];
            for (i = 0; i < m; i++) {
                const double *ei = E + (size_t)i * nd;
                double ex = 0.0;
                for (j = 0; j < nd; j++) ex += ei[j] * du[j];
                viol = fmax(viol, fmax(lo[i] - ex, ex - hi[i]));
            }
            /* the warm start of the next sample (docs/spec.md §4.6): z shifted by one sample */
            for (i = 0; i < m; i++) {
                const int src = c->zmap[i];
                c->warm_z[i] = z[src >= 0 ? src : 0] * (src >= 0 ? 1.0 : 0.0);
            }
            /* x shifted by one block, the last block 0 (the QP's x: entries >= 3 are not the
             * applied first move) */
            for (i = 0; i < nd; i++) c->warm_x[i] = i + 3 < nd ? du[i + 3] : 0.0;
            c->has_warm = 1;
            if (s->dmc_offset) {
                const double zero3[3] = {0.0, 0.0, 0.0};
                auv_model_F(c->veh, x, u, g, s->drift_feedforward ? d : zero3, s->Ts,
                            s->model_substeps, 0, c->pred_next);
                c->has_pred_next = 1;
            }
            for (i = 0; i < 3; i++) c->out.tau_cmd[i] = u[i];
            c->out.violation = viol;
            c->out.qp_iterations = iters;
            c->out.status = code == QP_SOLVED ? 0 : 1;
            c->out.fallback = 0;
            strcpy(c->out.status_text, code == QP_SOLVED ? "solved" : "max_iter");
        }
    }

publish:
    for (i = 0; i < 3; i++) c->u_prev[i] = c->out.tau_cmd[i];
    c->out.excitation_level[0] = c->level[0];
    c->out.excitation_level[1] = c->level[1];
    c->out.solve_time = 0.0;
    if (scratch == NULL) free(buf);
    free(qpwork);
    return 0;
}

/* ---- the sample with a caller's scratch (mpcrnn_core.h) ---------------------------------- */

size_t mpcrnn_core_scratch_layout(const mpcrnn_core *core, size_t *off)
{
    const size_t N = (size_t)core->cfg.N, nd = (size_t)core->nd, ny = 6 * N;
    const size_t m = (size_t)core->m;
    /* the sizes in the order of the MPCRNN_SCR_* indices: mpc_build's in (x, u, gamma,
     * d_c, DMC offset) directly followed by r_bar, its out (y0, Ad, Bd, G, H, f) in one
     * block, its work, then the constraint rows and the network's outputs */
    const size_t size[MPCRNN_SCR_COUNT] = {
        21, ny, ny, 36, 18, ny * nd, nd * nd, nd, ny * nd + ny + 36 + 36 * nd, nd * nd, m * nd,
        m, m, nd, m, RNN_INFO_SIZE, 4, 3 * nd + ny + m + RNN_INFO_SIZE + 3};
    size_t o = 0;
    int i;
    for (i = 0; i < MPCRNN_SCR_COUNT; i++) {
        off[i] = o;
        o += size[i];
    }
    return o;
}

int mpcrnn_core_sample(mpcrnn_core *core, double t, const mpcrnn_inputs *in, auvftc_err *err)
{
    return mpcrnn_core_sample_into(core, t, in, NULL, err);
}
