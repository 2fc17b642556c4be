/* The DualEKF unit's core: auvftc.observers.dual_ekf.DualEKF.step in C (dual_ekf_core.h;
 * docs/spec.md §3, thesis Algorithm 2; docs/observers.md).
 *
 * The filter sample is dual_ekf_step (observers/kernel/dual_ekf_step.c, its own
 * translation unit), the compiled sample the Python fast path calls: this file packs its
 * configuration and state exactly as auvftc.observers.kernel.DualEKFKernel does and adds
 * what the Python code does around it (Observer.step, DualEKF._compute / _commit /
 * _output_fields, fdi.FaultDetector, the settings' validation). With sensor FDI the
 * sample runs as dual_ekf_predict, the sensor step of sensor_fdi_core.c, dual_ekf_update
 * (DualEKF._compute_filter's order: the tests sit between the time update and the
 * measurement updates). With the aiding fusion (aiding.enabled, observers/aiding.py) the
 * filters carry the gyro heading's bias as their last state, and a sample with an aiding
 * sample runs in the two parts too: the aiding's change-test rules before
 * dual_ekf_update, the fusion (AidingFilter.fuse) on its posterior and the bank filters'
 * (sensor_fdi_core.c's post_update), then AidingFilter.advance and on_new_flags; without
 * it every sample is bit for bit the one before the fusion existed.
 *
 * Strict C11, libc and libm only; no globals but constant tables; no I/O.
 */
#include "dual_ekf_core.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

/* the compiled sample (observers/kernel/dual_ekf_step.c), and its two parts for sensor
 * FDI (the tests sit between the time update and the measurement updates) */
int dual_ekf_step(const double *cfg, const int *icfg, const double *in, double *out);
int dual_ekf_predict(const double *cfg, const int *icfg, const double *in, double *pred);
void dual_ekf_predict_state(const double *cfg, const int *icfg, const double *pred,
                            const double *x, const double *P, const double *u,
                            const double *gamma, double *xp, double *Pp);
int dual_ekf_update(const double *cfg, const int *icfg, const double *in, const double *pred,
                    const double *R, const double *Re, int explained, int restart,
                    double *out);

#define CORE_MAGIC 0x44454b46u          /* "DEKF" */
#define PI_VALUE 3.14159265358979323846

/* dual_ekf_step's configuration offsets (C_*, I_* of dual_ekf_step.c and
 * auvftc.observers.kernel; tests/test_standalone_dual_ekf.py checks them against the
 * Python module's) */
enum { K_VEH = 0, K_QC = 24, K_R = K_QC + DEKF_NMAX * DEKF_NMAX, K_RE = K_R + 36,
       K_TS = K_RE + 36,
       K_LAMBDA_X, K_LAMBDA_W, K_EXC_REF, K_LAMBDA_SLOW, K_LAMBDA_FAST, K_RHO,
       K_THRESHOLD, K_RESET_VAR, K_PW_MIN, K_PW_MAX, K_GAMMA_MIN, K_GAMMA_MAX, K_SIZE };
enum { KI_N = 0, KI_RECURRENT, KI_FORGETTING, KI_WEIGHT_FULL, KI_EULER, KI_SUBSTEPS,
       KI_WRAP, KI_HOLD, KI_EXACT, KI_LOSS, KI_SIZE };
/* dual_ekf_step's return codes (STATUS_* of auvftc.observers.kernel) */
enum { KS_OK = 0, KS_EXPM_NONFINITE = 1, KS_EXPM_LARGE_NORM = 2, KS_S_NOT_PD = 3,
       KS_R_GAMMA_NOT_PD = 4, KS_S_GAMMA_NOT_PD = 5 };
/* the input tail after the state: y (6), u (3), k, fast_end, first; the output tail:
 * change_stat, fast_end, adapting, innovation_norm, ln det S */
#define IN_EXTRA 12
#define OUT_EXTRA 5
/* dual_ekf_predict's prediction (PR_* of dual_ekf_step.c: NMAX slots of x-, P-, dx-/dgamma,
 * the three dP-/dgamma_i, phi, Q_d, then eps) */
#define NM DEKF_NMAX
enum { PR_XP = 0, PR_PP = PR_XP + NM, PR_DXP = PR_PP + NM * NM, PR_DPP = PR_DXP + NM * 3,
       PR_PHI = PR_DPP + 3 * NM * NM, PR_QD = PR_PHI + NM * NM, PR_EPS = PR_QD + NM * NM,
       PR_SIZE = PR_EPS + 6 };
#undef NM

/* a sample count of a duration must stay exact as a double (dual_ekf_step keeps k and
 * fast_end as doubles) */
#define COUNT_MAX 9007199254740992.0    /* 2^53 */
#define INT_HOLD_MAX 2147483647

_Static_assert(K_SIZE == DEKF_KCFG_SIZE && KI_SIZE == DEKF_KICFG_SIZE,
               "dual_ekf_step's configuration sizes");

/* ---- the field table ------------------------------------------------------------------ */

static const char *const CH_METHOD[] = {"rk4", "euler", NULL};
static const char *const CH_WEIGHT[] = {"Re", "full", NULL};
static const char *const CH_FORGET[] = {"uniform", "directional", "change_triggered", NULL};
static const char *const CH_DIRECTION[] = {"two_sided", "loss", NULL};
static const char *const CH_DERIV[] = {"recurrent", "static", NULL};
static const char *const CH_SENS[] = {"zoh", "exact", NULL};
static const char *const CH_KERNEL[] = {"fast", "reference", NULL};
static const char *const CH_RESPONSE[] = {"exclude", "detect", NULL};
static const char *const CH_ISOLATION[] = {"bank", "own", NULL};

#define OFF(f) offsetof(dual_ekf_config, f)
#define R1(key, f) {key, DEKF_REAL, 1, 0, OFF(f), NULL, 1}
#define RV(key, f, n) {key, DEKF_REAL, n, 0, OFF(f), NULL, 1}
#define RM(key, f, r) {key, DEKF_REAL, (r) * (r), r, OFF(f), NULL, 1}
#define I1(key, f) {key, DEKF_INT, 1, 0, OFF(f), NULL, 1}
#define B1(key, f) {key, DEKF_BOOL, 1, 0, OFF(f), NULL, 1}
#define CH(key, f, c) {key, DEKF_CHOICE, 1, 0, OFF(f), c, 1}
/* nested tables: only in the `settings` text */
#define NR(key, f) {key, DEKF_REAL, 1, 0, OFF(f), NULL, 0}
#define NB(key, f) {key, DEKF_BOOL, 1, 0, OFF(f), NULL, 0}
#define NC(key, f, c) {key, DEKF_CHOICE, 1, 0, OFF(f), c, 0}

/* in the order of DualEKFSettings' fields (its validation order) */
const dual_ekf_field dual_ekf_fields[] = {
    R1("Ts", Ts), RV("x0", x0, 6), RM("P0", P0, 6), RM("R", R, 6), RM("Q", Q, 6),
    R1("lambda_x", lambda_x), I1("substeps", substeps), CH("method", method, CH_METHOD),
    B1("wrap_heading", wrap_heading), RV("gamma0", gamma0, 3), RM("Pw0", Pw0, 3),
    RM("Re", Re, 6), CH("weight_noise", weight_noise, CH_WEIGHT),
    R1("lambda_w", lambda_w), CH("forgetting", forgetting, CH_FORGET),
    R1("excitation_ref", excitation_ref), R1("lambda_slow", lambda_slow),
    R1("lambda_fast", lambda_fast), R1("change_rho", change_rho),
    R1("change_threshold", change_threshold),
    CH("change_direction", change_direction, CH_DIRECTION),
    R1("change_loss_threshold", change_loss_threshold), R1("change_hold_s", change_hold_s),
    R1("change_reset_sd", change_reset_sd), R1("pw_max", pw_max), R1("pw_min", pw_min),
    R1("gamma_min", gamma_min), R1("gamma_max", gamma_max),
    CH("derivative", derivative, CH_DERIV), CH("sensitivity", sensitivity, CH_SENS),
    B1("drift_aware", drift_aware), R1("drift_q", drift_q), RV("drift0", drift0, 2),
    R1("drift_P0", drift_P0), B1("drift_select", drift_select),
    R1("drift_select_rho", drift_select_rho),
    R1("drift_select_threshold", drift_select_threshold),
    R1("drift_select_min_s", drift_select_min_s),
    NR("fdi.threshold", fdi.threshold), NR("fdi.k_sigma", fdi.k_sigma),
    NR("fdi.hold_time", fdi.hold_time), NB("fdi.latch", fdi.latch),
    NB("fdi.enabled", fdi.enabled),
    NB("sensor_fdi.enabled", sensor_fdi.enabled), NR("sensor_fdi.alpha", sensor_fdi.alpha),
    NR("sensor_fdi.gate_alpha", sensor_fdi.gate_alpha),
    NR("sensor_fdi.window_s", sensor_fdi.window_s),
    NR("sensor_fdi.stuck_s", sensor_fdi.stuck_s), NR("sensor_fdi.start_s", sensor_fdi.start_s),
    NR("sensor_fdi.recovery_s", sensor_fdi.recovery_s),
    NR("sensor_fdi.bias_window_s", sensor_fdi.bias_window_s),
    NC("sensor_fdi.response", sensor_fdi.response, CH_RESPONSE),
    NR("sensor_fdi.exclusion_scale", sensor_fdi.exclusion_scale),
    NC("sensor_fdi.isolation", sensor_fdi.isolation, CH_ISOLATION),
    NR("sensor_fdi.bank_window_s", sensor_fdi.bank_window_s),
    NR("sensor_fdi.confirm_s", sensor_fdi.confirm_s),
    NR("sensor_fdi.confirm_ambiguous_s", sensor_fdi.confirm_ambiguous_s),
    CH("kernel", kernel, CH_KERNEL),
    /* aiding.* (AidingSettings, in its field order) */
    NB("aiding.enabled", aiding.enabled), NR("aiding.fix_std", aiding.fix_std),
    NR("aiding.fix_gate_alpha", aiding.fix_gate_alpha),
    NR("aiding.fix_max_age_s", aiding.fix_max_age_s),
    NR("aiding.fix_timeout_s", aiding.fix_timeout_s),
    NR("aiding.outlier_hold_s", aiding.outlier_hold_s),
    NR("aiding.heading2_std", aiding.heading2_std),
    NR("aiding.heading2_rw", aiding.heading2_rw),
    NR("aiding.heading2_bias_sd0", aiding.heading2_bias_sd0),
    NR("aiding.heading2_alpha", aiding.heading2_alpha),
    NR("aiding.heading2_window_s", aiding.heading2_window_s),
    NR("aiding.heading2_confirm_s", aiding.heading2_confirm_s),
    NR("aiding.disagreement_alpha", aiding.disagreement_alpha),
};
const size_t dual_ekf_n_fields = sizeof(dual_ekf_fields) / sizeof(dual_ekf_fields[0]);

const dual_ekf_field *dual_ekf_field_find(const char *key)
{
    size_t i;
    if (key == NULL) return NULL;
    for (i = 0; i < dual_ekf_n_fields; i++)
        if (strcmp(dual_ekf_fields[i].key, key) == 0) return &dual_ekf_fields[i];
    return NULL;
}

/* ---- defaults and presets (observers/settings.py) -------------------------------------- */

/* MEAS_STD_THESIS squared (RN_THESIS), and Q_CH4: the same products as Python's */
static void thesis_noise(double *M)
{
    int i;
    memset(M, 0, 36 * sizeof(double));
    for (i = 0; i < 3; i++) M[7 * i] = 5e-2 * 5e-2;
    for (i = 3; i < 6; i++) M[7 * i] = 1e-2 * 1e-2;
}

static void eye(double *M, int n, double v)
{
    int i;
    memset(M, 0, (size_t)n * (size_t)n * sizeof(double));
    for (i = 0; i < n; i++) M[i * n + i] = v;
}

void dual_ekf_config_defaults(dual_ekf_config *c)
{
    memset(c, 0, sizeof(*c));
    c->Ts = 0.2;
    c->x0[2] = PI_VALUE / 15;                      /* X0_THESIS */
    eye(c->P0, 6, 1.0);
    thesis_noise(c->R);
    thesis_noise(c->Q);                            /* Q_CH4 */
    c->lambda_x = 1.0;
    c->substeps = 1;
    c->method = DEKF_METHOD_RK4;
    c->wrap_heading = 1;
    c->gamma0[0] = c->gamma0[1] = c->gamma0[2] = 1.0;
    eye(c->Pw0, 3, 1.0);
    thesis_noise(c->Re);
    c->weight_noise = DEKF_WEIGHT_FULL;
    c->lambda_w = 0.97;
    c->forgetting = DEKF_FORGET_DIRECTIONAL;
    c->excitation_ref = 1e-3;
    c->lambda_slow = 1.0;
    c->lambda_fast = 0.97;
    c->change_rho = 0.96;
    c->change_threshold = 16.27;
    c->change_direction = DEKF_DIRECTION_TWO_SIDED;
    c->change_loss_threshold = 19.60;
    c->change_hold_s = 20.0;
    c->change_reset_sd = 0.1;
    c->pw_max = 1.0;
    c->pw_min = 1e-12;
    c->gamma_min = 0.01;
    c->gamma_max = 1.2;
    c->derivative = DEKF_DERIV_RECURRENT;
    c->sensitivity = DEKF_SENS_ZOH;
    c->drift_aware = 0;
    c->drift_q = 1.0;
    c->drift_P0 = 10.0;
    c->drift_select = 0;
    c->drift_select_rho = 0.995;
    c->drift_select_threshold = 5.0;
    c->drift_select_min_s = 10.0;
    c->fdi.threshold = 0.1;                        /* FDISettings */
    c->fdi.k_sigma = 3.0;
    c->fdi.hold_time = 1.0;
    c->fdi.latch = 1;
    c->fdi.enabled = 1;
    c->sensor_fdi.enabled = 0;                     /* SensorFDISettings */
    c->sensor_fdi.alpha = 1e-6;
    c->sensor_fdi.gate_alpha = 1e-7;
    c->sensor_fdi.window_s = 2.0;
    c->sensor_fdi.stuck_s = 1.0;
    c->sensor_fdi.start_s = 5.0;
    c->sensor_fdi.recovery_s = 20.0;
    c->sensor_fdi.bias_window_s = 10.0;
    c->sensor_fdi.response = DEKF_RESPONSE_EXCLUDE;
    c->sensor_fdi.exclusion_scale = 1e10;
    c->sensor_fdi.isolation = DEKF_ISOLATION_BANK;
    c->sensor_fdi.bank_window_s = 10.0;
    c->sensor_fdi.confirm_s = 2.0;
    c->sensor_fdi.confirm_ambiguous_s = 3.0;
    c->kernel = DEKF_KERNEL_FAST;
    c->aiding.enabled = 0;                         /* AidingSettings */
    c->aiding.fix_std = 0.3;
    c->aiding.fix_gate_alpha = 1e-4;
    c->aiding.fix_max_age_s = 5.0;
    c->aiding.fix_timeout_s = 3.0;
    c->aiding.outlier_hold_s = 5.0;
    c->aiding.heading2_std = 0.002;
    c->aiding.heading2_rw = 1e-4;
    c->aiding.heading2_bias_sd0 = 0.01;
    c->aiding.heading2_alpha = 1e-6;
    c->aiding.heading2_window_s = 10.0;
    c->aiding.heading2_confirm_s = 1.0;
    c->aiding.disagreement_alpha = 1e-3;
}

int dual_ekf_config_preset(dual_ekf_config *cfg, const char *name, auvftc_err *err)
{
    dual_ekf_config c;
    dual_ekf_config_defaults(&c);
    if (name == NULL) name = "";
    if (strcmp(name, "thesis") == 0) {             /* _DUAL_THESIS */
        eye(c.P0, 6, 1.0);
        eye(c.Pw0, 3, 1.0);
        thesis_noise(c.R);
        thesis_noise(c.Re);
        thesis_noise(c.Q);
        c.lambda_w = 0.999;
        c.lambda_x = 0.999;
        c.forgetting = DEKF_FORGET_UNIFORM;
        c.pw_max = 1e6;
        c.weight_noise = DEKF_WEIGHT_RE;
        c.derivative = DEKF_DERIV_RECURRENT;
        c.drift_aware = 0;
    } else if (strcmp(name, "drift_aware") == 0) {
        c.drift_aware = 1;
    } else if (strcmp(name, "static") == 0) {
        c.derivative = DEKF_DERIV_STATIC;
    } else if (strcmp(name, "default") != 0) {
        return auvftc_fail(err, "'preset' (in parameter 'settings') must be one of default, "
                           "thesis, drift_aware, static; got '%s'", name);
    }
    *cfg = c;
    return 0;
}

/* ---- generic setters ------------------------------------------------------------------- */

static const dual_ekf_field *field_or_fail(const char *key, auvftc_err *err)
{
    const dual_ekf_field *f = dual_ekf_field_find(key);
    if (f == NULL) auvftc_fail(err, "'%s' is not a dual EKF settings key", key ? key : "");
    return f;
}

int dual_ekf_config_set_real(dual_ekf_config *cfg, const char *key, const double *v,
                             int count, auvftc_err *err)
{
    const dual_ekf_field *f = field_or_fail(key, err);
    double *dst;
    int i, r;
    if (f == NULL) return -1;
    if (f->type != DEKF_REAL)
        return auvftc_fail(err, "'%s' is not a real field", key);
    dst = (double *)((char *)cfg + f->offset);
    r = f->rows;
    if (r > 0 && (count == 1 || count == r)) {     /* scalar times I, or the diagonal */
        double m[36];
        memset(m, 0, sizeof(m));
        for (i = 0; i < r; i++) m[i * r + i] = v[count == 1 ? 0 : i];
        memcpy(dst, m, (size_t)r * (size_t)r * sizeof(double));
        return 0;
    }
    if (count != f->count) {
        if (r > 0)
            return auvftc_fail(err, "'%s' must be a scalar, a list of %d (diagonal) or a "
                               "%dx%d matrix, got %d values", key, r, r, r, count);
        return auvftc_fail(err, "'%s' must have %d values, got %d", key, f->count, count);
    }
    memcpy(dst, v, (size_t)count * sizeof(double));
    return 0;
}

int dual_ekf_config_set_diag(dual_ekf_config *cfg, const char *key, int i, double v,
                             auvftc_err *err)
{
    const dual_ekf_field *f = field_or_fail(key, err);
    double *dst;
    if (f == NULL) return -1;
    if (f->type != DEKF_REAL)
        return auvftc_fail(err, "'%s' is not a real field", key);
    dst = (double *)((char *)cfg + f->offset);
    if (f->rows > 0) {
        if (i < 0 || i >= f->rows)
            return auvftc_fail(err, "'%s[%d]' is not a diagonal entry", key, i + 1);
        dst[i * f->rows + i] = v;
    } else {
        if (i < 0 || i >= f->count)
            return auvftc_fail(err, "'%s[%d]' is not an entry", key, i + 1);
        dst[i] = v;
    }
    return 0;
}

int dual_ekf_config_set_int(dual_ekf_config *cfg, const char *key, int v, auvftc_err *err)
{
    const dual_ekf_field *f = field_or_fail(key, err);
    if (f == NULL) return -1;
    if (f->type != DEKF_INT && f->type != DEKF_BOOL)
        return auvftc_fail(err, "'%s' is not an integer or boolean field", key);
    if (f->type == DEKF_BOOL && v != 0 && v != 1)
        return auvftc_fail(err, "'%s' must be true or false, got %d", key, v);
    *(int *)((char *)cfg + f->offset) = v;
    return 0;
}

int dual_ekf_config_set_choice(dual_ekf_config *cfg, const char *key, const char *v,
                               auvftc_err *err)
{
    const dual_ekf_field *f = field_or_fail(key, err);
    char list[256];
    int i;
    if (f == NULL) return -1;
    if (f->type != DEKF_CHOICE)
        return auvftc_fail(err, "'%s' is not a choice field", key);
    list[0] = '\0';
    for (i = 0; f->choices[i] != NULL; i++) {
        if (v != NULL && strcmp(f->choices[i], v) == 0) {
            *(int *)((char *)cfg + f->offset) = i;
            return 0;
        }
        if (i) strncat(list, ", ", sizeof(list) - strlen(list) - 1);
        strncat(list, f->choices[i], sizeof(list) - strlen(list) - 1);
    }
    return auvftc_fail(err, "'%s' must be one of %s; got '%s'", key, list, v ? v : "");
}

/* ---- validation (DualEKFSettings.__post_init__, FDISettings, SensorFDISettings) -------- */

/* the FMU variables of field `key` as SettingsBinder.fmu_message names them: 'lambda_w';
 * 'x0[i]' for entry i (0-based; -1: the run 'x0[1]'..'x0[6]'); a matrix by its diagonal
 * parameters 'R[1]'..'R[6]'; a nested key 'fdi.threshold' (in parameter 'settings') */
static const char *fmu_name(const char *key, int entry, char *buf, size_t len)
{
    const dual_ekf_field *f = dual_ekf_field_find(key);
    int n = f ? (f->rows > 0 ? f->rows : f->count) : 1;
    if (f == NULL || !f->fmu_parameter)
        snprintf(buf, len, "'%s' (in parameter 'settings')", key);
    else if (n == 1 && f->rows == 0)
        snprintf(buf, len, "'%s'", key);
    else if (entry >= 0)
        snprintf(buf, len, "'%s[%d]'", key, entry + 1);
    else if (n == 2)
        snprintf(buf, len, "'%s[1]', '%s[2]'", key, key);
    else
        snprintf(buf, len, "'%s[1]'..'%s[%d]'", key, key, n);
    return buf;
}

/* config.as_float: finite and inside [lo, hi] (open ends on request) */
static int check_float(double v, const char *key, double lo, double hi, int lo_open,
                       int hi_open, auvftc_err *err)
{
    char nm[160];
    if (!isfinite(v))
        return auvftc_fail(err, "%s must be finite, got %g", fmu_name(key, -1, nm, sizeof(nm)),
                           v);
    if (v < lo || v > hi || (lo_open && v == lo) || (hi_open && v == hi))
        return auvftc_fail(err, "%s must be in %s%.17g, %.17g%s, got %.17g",
                           fmu_name(key, -1, nm, sizeof(nm)), lo_open ? "(" : "[", lo, hi,
                           hi_open ? ")" : "]", v);
    return 0;
}

static int check_bool(int v, const char *key, auvftc_err *err)
{
    char nm[160];
    if (v != 0 && v != 1)
        return auvftc_fail(err, "%s must be true or false, got %d",
                           fmu_name(key, -1, nm, sizeof(nm)), v);
    return 0;
}

static int check_choice(int v, const char *key, auvftc_err *err)
{
    const dual_ekf_field *f = dual_ekf_field_find(key);
    char nm[160];
    int n = 0;
    while (f->choices[n] != NULL) n++;
    if (v < 0 || v >= n)
        return auvftc_fail(err, "%s must be one of its %d choices (index %d given)",
                           fmu_name(key, -1, nm, sizeof(nm)), n, v);
    return 0;
}

static int check_vector(const double *v, int n, const char *key, auvftc_err *err)
{
    char nm[160];
    int i;
    for (i = 0; i < n; i++)
        if (!isfinite(v[i]))
            return auvftc_fail(err, "%s must be finite, got %g", fmu_name(key, i, nm, sizeof(nm)),
                               v[i]);
    return 0;
}

/* eigenvalues of the symmetric n x n A (n <= 6) by cyclic Jacobi rotations (unordered);
 * for the validation only, where LAPACK's rounding does not matter */
static void eigvals_sym(const double *A0, int n, double *ev)
{
    double A[36];
    int sweep, p, q, i;
    memcpy(A, A0, (size_t)n * (size_t)n * sizeof(double));
    for (sweep = 0; sweep < 60; sweep++) {
        double off = 0.0;
        for (p = 0; p < n; p++)
            for (q = p + 1; q < n; q++) off += A[p * n + q] * A[p * n + q];
        if (off == 0.0) break;
        for (p = 0; p < n; p++)
            for (q = p + 1; q < n; q++) {
                const double apq = A[p * n + q];
                double theta, t, c, s;
                if (apq == 0.0) continue;
                theta = (A[q * n + q] - A[p * n + p]) / (2.0 * apq);
                t = (theta >= 0.0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(theta * theta + 1.0));
                if (!isfinite(t)) t = 0.5 / theta;
                c = 1.0 / sqrt(t * t + 1.0);
                s = t * c;
                for (i = 0; i < n; i++) {            /* A = A J (columns p, q) */
                    const double aip = A[i * n + p], aiq = A[i * n + q];
                    A[i * n + p] = c * aip - s * aiq;
                    A[i * n + q] = s * aip + c * aiq;
                }
                for (i = 0; i < n; i++) {            /* A = J' A (rows p, q) */
                    const double api = A[p * n + i], aqi = A[q * n + i];
                    A[p * n + i] = c * api - s * aqi;
                    A[q * n + i] = s * api + c * aqi;
                }
                A[p * n + q] = A[q * n + p] = 0.0;
            }
    }
    for (i = 0; i < n; i++) ev[i] = A[i * n + i];
}

/* config.as_symmetric_matrix: finite, symmetric to 1e-12 of its largest entry,
 * symmetrised in place, positive definite (definite) or semidefinite */
static int check_cov(double *M, int n, const char *key, int definite, auvftc_err *err)
{
    char nm[160];
    double amax = 0.0, ev[6], emin, eabs = 0.0, tol;
    int i, j;
    fmu_name(key, -1, nm, sizeof(nm));
    for (i = 0; i < n * n; i++) {
        if (!isfinite(M[i])) return auvftc_fail(err, "%s must be finite", nm);
        if (fabs(M[i]) > amax) amax = fabs(M[i]);
    }
    tol = 1e-12 * (amax > 1.0 ? amax : 1.0);
    for (i = 0; i < n; i++)
        for (j = i + 1; j < n; j++)
            if (!(fabs(M[i * n + j] - M[j * n + i]) <= tol))
                return auvftc_fail(err, "%s must be symmetric (entry (%d, %d) is %g, (%d, %d) "
                                   "is %g)", nm, i + 1, j + 1, M[i * n + j], j + 1, i + 1,
                                   M[j * n + i]);
    for (i = 0; i < n; i++)
        for (j = 0; j < n; j++) {
            /* 0.5 * (mat + mat.T), entry by entry as numpy forms it */
            const double a = M[i * n + j], b = M[j * n + i];
            if (j > i) M[i * n + j] = M[j * n + i] = 0.5 * (a + b);
            else if (j == i) M[i * n + i] = 0.5 * (a + a);
        }
    for (i = 0; i < n * n; i++)   /* config.as_symmetric_matrix: a + a = inf near DBL_MAX */
        if (!isfinite(M[i]))
            return auvftc_fail(err, "%s must be finite after symmetrising, 0.5 (M + M^T): an "
                               "entry is too large (at most about 8.9e307)", nm);
    eigvals_sym(M, n, ev);
    emin = ev[0];
    for (i = 0; i < n; i++) {
        if (ev[i] < emin) emin = ev[i];
        if (fabs(ev[i]) > eabs) eabs = fabs(ev[i]);
    }
    if (definite && emin <= 0.0)
        return auvftc_fail(err, "%s must be positive definite (smallest eigenvalue %g)", nm,
                           emin);
    if (emin < -1e-12 * (eabs > 1.0 ? eabs : 1.0))
        return auvftc_fail(err, "%s must be positive semidefinite (smallest eigenvalue %g)", nm,
                           emin);
    return 0;
}

/* int(round(v)) for a nonnegative finite v, Python's round (halves to even); -1 when the
 * count would not stay exact (>= 2^53) */
static int64_t py_round_count(double v)
{
    double f;
    if (!(v >= 0.0) || !(v < COUNT_MAX)) return -1;
    f = floor(v);
    if (v - f > 0.5 || (v - f == 0.5 && fmod(f, 2.0) != 0.0)) f += 1.0;
    return (int64_t)f;
}

static int count_of(double seconds, double Ts, const char *key, int64_t *out,
                    auvftc_err *err)
{
    char nm[160];
    const int64_t n = py_round_count(seconds / Ts);
    if (n < 0)
        return auvftc_fail(err, "%s / 'Ts' = %g samples: too many for the sample counter "
                           "(at most 2^53)", fmu_name(key, -1, nm, sizeof(nm)), seconds / Ts);
    *out = n;
    return 0;
}

static int validate(dual_ekf_config *c, auvftc_err *err)
{
    const dual_ekf_sensor_fdi_config *sf = &c->sensor_fdi;
    char nm[160];
    int i;
    /* _check_common */
    if (check_float(c->Ts, "Ts", 0.0, INFINITY, 1, 0, err)) return -1;
    if (check_vector(c->x0, 6, "x0", err)) return -1;
    if (check_cov(c->P0, 6, "P0", 1, err)) return -1;
    if (check_cov(c->R, 6, "R", 1, err)) return -1;
    if (check_cov(c->Q, 6, "Q", 0, err)) return -1;
    if (c->substeps < 1 || c->substeps > 1000)
        return auvftc_fail(err, "'substeps' must be in [1, 1000], got %d", c->substeps);
    if (check_choice(c->method, "method", err)) return -1;
    if (check_bool(c->wrap_heading, "wrap_heading", err)) return -1;
    /* SensorFDISettings */
    if (check_bool(sf->enabled, "sensor_fdi.enabled", err)) return -1;
    if (check_float(sf->alpha, "sensor_fdi.alpha", 0.0, 1.0, 1, 1, err)) return -1;
    if (check_float(sf->gate_alpha, "sensor_fdi.gate_alpha", 0.0, 1.0, 1, 1, err)) return -1;
    if (check_float(sf->window_s, "sensor_fdi.window_s", 0.0, INFINITY, 1, 0, err)) return -1;
    if (check_float(sf->stuck_s, "sensor_fdi.stuck_s", 0.0, INFINITY, 1, 0, err)) return -1;
    if (check_float(sf->bias_window_s, "sensor_fdi.bias_window_s", 0.0, INFINITY, 1, 0, err))
        return -1;
    if (check_float(sf->bank_window_s, "sensor_fdi.bank_window_s", 0.0, INFINITY, 1, 0, err))
        return -1;
    if (check_float(sf->start_s, "sensor_fdi.start_s", 0.0, INFINITY, 0, 0, err)) return -1;
    if (check_float(sf->recovery_s, "sensor_fdi.recovery_s", 0.0, INFINITY, 0, 0, err))
        return -1;
    if (check_float(sf->confirm_s, "sensor_fdi.confirm_s", 0.0, INFINITY, 0, 0, err))
        return -1;
    if (check_float(sf->confirm_ambiguous_s, "sensor_fdi.confirm_ambiguous_s", 0.0, INFINITY,
                    0, 0, err))
        return -1;
    if (check_choice(sf->response, "sensor_fdi.response", err)) return -1;
    if (check_float(sf->exclusion_scale, "sensor_fdi.exclusion_scale", 1.0, INFINITY, 0, 0,
                    err))
        return -1;
    if (check_choice(sf->isolation, "sensor_fdi.isolation", err)) return -1;
    /* AidingSettings.__post_init__ (after sensor_fdi, as _check_common takes them) */
    {
        const dual_ekf_aiding_config *a = &c->aiding;
        const struct { const char *key; double v; int kind; } checks[] = {
            /* kind 0: >= 0; 1: > 0; 2: in (0, 1) */
            {"aiding.fix_std", a->fix_std, 0}, {"aiding.heading2_std", a->heading2_std, 0},
            {"aiding.heading2_rw", a->heading2_rw, 0},
            {"aiding.heading2_bias_sd0", a->heading2_bias_sd0, 0},
            {"aiding.heading2_confirm_s", a->heading2_confirm_s, 0},
            {"aiding.fix_max_age_s", a->fix_max_age_s, 1},
            {"aiding.fix_timeout_s", a->fix_timeout_s, 1},
            {"aiding.outlier_hold_s", a->outlier_hold_s, 1},
            {"aiding.heading2_window_s", a->heading2_window_s, 1},
            {"aiding.fix_gate_alpha", a->fix_gate_alpha, 2},
            {"aiding.heading2_alpha", a->heading2_alpha, 2},
            {"aiding.disagreement_alpha", a->disagreement_alpha, 2}};
        size_t j;
        if (check_bool(a->enabled, "aiding.enabled", err)) return -1;
        for (j = 0; j < sizeof(checks) / sizeof(checks[0]); j++) {
            const int kind = checks[j].kind;
            if (check_float(checks[j].v, checks[j].key, 0.0, kind == 2 ? 1.0 : INFINITY,
                            kind != 0, kind == 2, err))
                return -1;
        }
        if (a->enabled && !(a->fix_std > 0.0))
            return auvftc_fail(err, "%s must be > 0 when the aiding sensors are fused (got "
                               "%g)", fmu_name("aiding.fix_std", -1, nm, sizeof(nm)),
                               a->fix_std);
    }
    /* DualEKFSettings.__post_init__ */
    if (check_float(c->lambda_x, "lambda_x", 0.0, 1.0, 1, 0, err)) return -1;
    if (check_cov(c->Pw0, 3, "Pw0", 1, err)) return -1;
    if (check_cov(c->Re, 6, "Re", 1, err)) return -1;
    if (check_choice(c->weight_noise, "weight_noise", err)) return -1;
    if (check_float(c->lambda_w, "lambda_w", 0.0, 1.0, 1, 0, err)) return -1;
    if (check_choice(c->forgetting, "forgetting", err)) return -1;
    if (check_float(c->excitation_ref, "excitation_ref", 0.0, INFINITY, 1, 0, err)) return -1;
    if (check_float(c->lambda_slow, "lambda_slow", 0.0, 1.0, 1, 0, err)) return -1;
    if (check_float(c->lambda_fast, "lambda_fast", 0.0, 1.0, 1, 0, err)) return -1;
    if (check_float(c->change_rho, "change_rho", 0.0, 1.0, 1, 1, err)) return -1;
    if (check_float(c->change_threshold, "change_threshold", 0.0, INFINITY, 1, 0, err))
        return -1;
    if (check_choice(c->change_direction, "change_direction", err)) return -1;
    if (check_float(c->change_loss_threshold, "change_loss_threshold", 0.0, INFINITY, 1, 0,
                    err))
        return -1;
    if (check_float(c->change_hold_s, "change_hold_s", 0.0, INFINITY, 0, 0, err)) return -1;
    if (check_float(c->change_reset_sd, "change_reset_sd", 0.0, INFINITY, 0, 0, err))
        return -1;
    if (check_float(c->pw_min, "pw_min", 0.0, INFINITY, 1, 0, err)) return -1;
    if (check_float(c->pw_max, "pw_max", c->pw_min, INFINITY, 0, 0, err)) return -1;
    if (check_float(c->gamma_min, "gamma_min", -INFINITY, INFINITY, 0, 0, err)) return -1;
    if (check_float(c->gamma_max, "gamma_max", c->gamma_min, INFINITY, 1, 0, err)) return -1;
    if (check_vector(c->gamma0, 3, "gamma0", err)) return -1;
    for (i = 0; i < 3; i++)
        if (c->gamma0[i] < c->gamma_min || c->gamma0[i] > c->gamma_max)
            return auvftc_fail(err, "%s = %g outside ['gamma_min', 'gamma_max'] = [%g, %g]",
                               fmu_name("gamma0", i, nm, sizeof(nm)), c->gamma0[i],
                               c->gamma_min, c->gamma_max);
    if (check_choice(c->derivative, "derivative", err)) return -1;
    if (check_choice(c->sensitivity, "sensitivity", err)) return -1;
    if (check_bool(c->drift_aware, "drift_aware", err)) return -1;
    if (check_float(c->drift_q, "drift_q", 0.0, INFINITY, 0, 0, err)) return -1;
    if (check_vector(c->drift0, 2, "drift0", err)) return -1;
    if (check_float(c->drift_P0, "drift_P0", 0.0, INFINITY, 1, 0, err)) return -1;
    if (check_bool(c->drift_select, "drift_select", err)) return -1;
    if (check_float(c->drift_select_rho, "drift_select_rho", 0.0, 1.0, 1, 1, err)) return -1;
    if (check_float(c->drift_select_threshold, "drift_select_threshold", 0.0, INFINITY, 0, 0,
                    err))
        return -1;
    if (check_float(c->drift_select_min_s, "drift_select_min_s", 0.0, INFINITY, 0, 0, err))
        return -1;
    if (c->drift_select && !c->drift_aware)
        return auvftc_fail(err, "'drift_select' = true needs 'drift_aware' = true (it weighs "
                           "the drift-aware filter against one without drift)");
    if (c->drift_select && c->forgetting != DEKF_FORGET_CHANGE)
        return auvftc_fail(err, "'drift_select' = true needs 'forgetting' = "
                           "'change_triggered' (its fast phases hold the likelihood ratio "
                           "over an actuator fault), got '%s'", CH_FORGET[c->forgetting]);
    if (c->drift_select && sf->enabled)
        return auvftc_fail(err, "'drift_select' = true needs 'sensor_fdi.enabled' (in "
                           "parameter 'settings') = false (each filter would keep its own "
                           "sensor exclusions)");
    if (check_choice(c->kernel, "kernel", err)) return -1;
    /* FDISettings */
    if (check_float(c->fdi.threshold, "fdi.threshold", 0.0, 1.0, 1, 0, err)) return -1;
    if (check_float(c->fdi.k_sigma, "fdi.k_sigma", 0.0, INFINITY, 0, 0, err)) return -1;
    if (check_float(c->fdi.hold_time, "fdi.hold_time", 0.0, INFINITY, 0, 0, err)) return -1;
    if (check_bool(c->fdi.latch, "fdi.latch", err)) return -1;
    if (check_bool(c->fdi.enabled, "fdi.enabled", err)) return -1;
    return 0;
}

/* ---- the filters (docs/spec.md §3.4, §3.6) ------------------------------------------- */

/* observers/kernel Layout(n) */
typedef struct {
    int x, P, gamma, Pg, dx, dP, Z, V, size;
} Layout;

static Layout layout(int n)
{
    Layout L;
    L.x = 0;
    L.P = L.x + n;
    L.gamma = L.P + n * n;
    L.Pg = L.gamma + 3;
    L.dx = L.Pg + 9;
    L.dP = L.dx + n * 3;
    L.Z = L.dP + 3 * n * n;
    L.V = L.Z + 3;
    L.size = L.V + 9;
    return L;
}

/* M^-1 of the 3 x 3 inertia as numpy.linalg.inv takes it (LAPACK gesv on the identity):
 * the LU factorisation with partial pivoting (the first largest pivot), then per column
 * of I the forward substitution with the unit L and the back substitution with U; on
 * the bundled models this gives numpy's bits (tests/test_standalone_dual_ekf.py). Nonzero
 * if M is singular. */
static int inverse3(const double *M, double *Mi)
{
    double A[3][3];
    int perm[3] = {0, 1, 2};
    int i, j, l, c;
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++) A[i][j] = M[3 * i + j];
    for (j = 0; j < 3; j++) {
        int p = j;
        for (i = j + 1; i < 3; i++)
            if (fabs(A[i][j]) > fabs(A[p][j])) p = i;
        if (!(fabs(A[p][j]) > 0.0) || !isfinite(A[p][j])) return -1;
        if (p != j) {
            const int tp = perm[j];
            perm[j] = perm[p];
            perm[p] = tp;
            for (l = 0; l < 3; l++) {
                const double t = A[j][l];
                A[j][l] = A[p][l];
                A[p][l] = t;
            }
        }
        for (i = j + 1; i < 3; i++) A[i][j] = A[i][j] / A[j][j];
        for (i = j + 1; i < 3; i++)
            for (l = j + 1; l < 3; l++) A[i][l] -= A[i][j] * A[j][l];
    }
    for (c = 0; c < 3; c++) {
        double y[3];
        for (i = 0; i < 3; i++) y[i] = perm[i] == c ? 1.0 : 0.0;     /* P e_c */
        for (i = 0; i < 3; i++)
            for (l = 0; l < i; l++) y[i] -= A[i][l] * y[l];
        for (i = 2; i >= 0; i--) {
            for (l = i + 1; l < 3; l++) y[i] -= A[i][l] * y[l];
            y[i] = y[i] / A[i][i];
        }
        for (i = 0; i < 3; i++) Mi[3 * i + c] = y[i];
    }
    return 0;
}

/* ---- the aiding fusion (observers/aiding.py AidingFilter; docs/sensor_faults.md §4) ----
 *
 * The acoustic fix (an out-of-sequence update by retrodiction through the kinematics,
 * gated by chi2(2)) and the gyro heading (the measurement psi + b of the filter's bias
 * state, its last) fused into a filter's estimate after its update; the fix's outlier /
 * timeout flag, the gyro heading's rate test and the disagreement window once per
 * sample; the compass-gyro disagreement that explains innovations for the change test. Each
 * function is the Python method of its comment, in the same order of operations, so
 * that the flags and times are the same and the values agree to the rounding of numpy's
 * matrix products (BLAS) against the plain loops here. */

/* AidingFilter.__init__: the thresholds, the window and the rate test's variances.
 * Nonzero (err names the key) for a window beyond DEKF_AID_WINDOW_MAX samples. */
static int aiding_init(dual_ekf_aiding_consts *ac, const dual_ekf_config *c, auvftc_err *err)
{
    const dual_ekf_aiding_config *st = &c->aiding;
    const double Ts = c->Ts, R_r = c->R[5 * 6 + 5];
    const int64_t n = py_round_count(st->heading2_window_s / Ts);
    char nm[160];
    int m;
    memset(ac, 0, sizeof(*ac));
    if (n < 0 || n > DEKF_AID_WINDOW_MAX)
        return auvftc_fail(err, "%s = %g s is %g samples of 'Ts'; the standalone unit keeps "
                           "at most %d", fmu_name("aiding.heading2_window_s", -1, nm,
                                                  sizeof(nm)),
                           st->heading2_window_s, st->heading2_window_s / Ts,
                           DEKF_AID_WINDOW_MAX);
    ac->L = n < 1 ? 1 : (int)n;                    /* max(1, int(round(window / Ts))) */
    ac->gate = sfdi_chi2_isf(st->fix_gate_alpha, 2);
    ac->rate_threshold = sfdi_chi2_isf(st->heading2_alpha, 1);
    ac->explain_threshold = sfdi_chi2_isf(st->disagreement_alpha, 1);
    /* Var D_m = 2 heading2_std^2 + Ts^2 R_r (m - 1/2) + heading2_rw^2 m Ts */
    for (m = 1; m <= ac->L; m++)
        ac->rate_var[m - 1] = (2.0 * (st->heading2_std * st->heading2_std)
                               + (Ts * Ts) * R_r * ((double)m - 0.5))
                              + (st->heading2_rw * st->heading2_rw) * (double)m * Ts;
    ac->q_b = (st->heading2_rw * st->heading2_rw) * Ts;
    ac->R_psi = c->R[2 * 6 + 2];
    return 0;
}

/* AidingFilter.initial: bias 0 with its prior, no fix, no flag */
static void aiding_initial(dual_ekf_aiding_state *a, const dual_ekf_config *c)
{
    memset(a, 0, sizeof(*a));
    a->b_hat = 0.0;
    a->P_b = c->aiding.heading2_bias_sd0 * c->aiding.heading2_bias_sd0;
    a->last_fix_t = -INFINITY;
    a->outlier_until = -INFINITY;
    a->rate_alarm_t = NAN;
    a->flag_time[0] = a->flag_time[1] = -1.0;
}

/* X (m x r) = M^-1 B for the m x m M (m <= 2) as numpy.linalg.solve / inv take it (LAPACK
 * gesv: LU with partial pivoting, the first largest pivot, then per column of B the
 * forward substitution with the unit L and the back substitution with U). An exact zero
 * pivot (a singular M, never for an innovation covariance with R positive definite)
 * gives NaN, which the finiteness check reports; a NaN goes through as LAPACK lets it. */
static void lu_solve(const double *M, int m, const double *B, int r, double *X)
{
    double A[4];
    int perm[2] = {0, 1}, i, j, l, col;
    memcpy(A, M, (size_t)m * (size_t)m * sizeof(double));
    for (j = 0; j < m; j++) {
        int p = j;
        for (i = j + 1; i < m; i++)
            if (fabs(A[i * m + j]) > fabs(A[p * m + j])) p = i;
        if (A[p * m + j] == 0.0) {
            for (i = 0; i < m * r; i++) X[i] = NAN;
            return;
        }
        if (p != j) {
            const int tp = perm[j];
            perm[j] = perm[p];
            perm[p] = tp;
            for (l = 0; l < m; l++) {
                const double t = A[j * m + l];
                A[j * m + l] = A[p * m + l];
                A[p * m + l] = t;
            }
        }
        for (i = j + 1; i < m; i++) A[i * m + j] = A[i * m + j] / A[j * m + j];
        for (i = j + 1; i < m; i++)
            for (l = j + 1; l < m; l++) A[i * m + l] -= A[i * m + j] * A[j * m + l];
    }
    for (col = 0; col < r; col++) {
        double y[2];
        for (i = 0; i < m; i++) y[i] = B[perm[i] * r + col];
        for (i = 0; i < m; i++)
            for (l = 0; l < i; l++) y[i] -= A[i * m + l] * y[l];
        for (i = m - 1; i >= 0; i--) {
            for (l = i + 1; l < m; l++) y[i] -= A[i * m + l] * y[l];
            y[i] = y[i] / A[i * m + i];
        }
        for (i = 0; i < m; i++) X[i * r + col] = y[i];
    }
}

/* S = H P H' + R (m x m) of the m x n H, n x n P, m x m R (aiding._update's, fuse's) */
static void innovation_cov(const double *P, int n, int m, const double *H, const double *R,
                           double *S)
{
    double HP[2 * DEKF_NMAX];
    int i, j, l;
    for (i = 0; i < m; i++)
        for (j = 0; j < n; j++) {
            double acc = 0.0;
            for (l = 0; l < n; l++) acc += H[i * n + l] * P[l * n + j];
            HP[i * n + j] = acc;
        }
    for (i = 0; i < m; i++)
        for (j = 0; j < m; j++) {
            double acc = 0.0;
            for (l = 0; l < n; l++) acc += HP[i * n + l] * H[j * n + l];
            S[i * m + j] = acc + R[i * m + j];
        }
}

/* aiding._update: the Kalman update of (x (n), P (n x n)) in place with innovation eps
 * (m), Jacobian H (m x n), noise R (m x m): K = P H' S^-1, x + K eps, P in Joseph form
 * (base.joseph_update, symmetrised) */
static void aiding_update(double *x, double *P, int n, int m, const double *eps,
                          const double *H, const double *R)
{
    static const double I1[1] = {1.0}, I2[4] = {1.0, 0.0, 0.0, 1.0};
    double S[4], Sinv[4], PHt[DEKF_NMAX * 2], K[DEKF_NMAX * 2], KR[DEKF_NMAX * 2];
    double IKC[DEKF_NMAX * DEKF_NMAX], T1[DEKF_NMAX * DEKF_NMAX];
    double Pn[DEKF_NMAX * DEKF_NMAX];
    int i, j, l;
    innovation_cov(P, n, m, H, R, S);
    lu_solve(S, m, m == 1 ? I1 : I2, m, Sinv);     /* numpy.linalg.inv(S) */
    for (i = 0; i < n; i++)                         /* P H' */
        for (j = 0; j < m; j++) {
            double acc = 0.0;
            for (l = 0; l < n; l++) acc += P[i * n + l] * H[j * n + l];
            PHt[i * m + j] = acc;
        }
    for (i = 0; i < n; i++)                         /* K = (P H') S^-1 */
        for (j = 0; j < m; j++) {
            double acc = 0.0;
            for (l = 0; l < m; l++) acc += PHt[i * m + l] * Sinv[l * m + j];
            K[i * m + j] = acc;
        }
    for (i = 0; i < n; i++) {                       /* x + K eps */
        double acc = 0.0;
        for (l = 0; l < m; l++) acc += K[i * m + l] * eps[l];
        x[i] = x[i] + acc;
    }
    for (i = 0; i < n; i++)                         /* I - K H */
        for (j = 0; j < n; j++) {
            double acc = 0.0;
            for (l = 0; l < m; l++) acc += K[i * m + l] * H[l * n + j];
            IKC[i * n + j] = (i == j ? 1.0 : 0.0) - acc;
        }
    for (i = 0; i < n; i++)                         /* (I - K H) P */
        for (j = 0; j < n; j++) {
            double acc = 0.0;
            for (l = 0; l < n; l++) acc += IKC[i * n + l] * P[l * n + j];
            T1[i * n + j] = acc;
        }
    for (i = 0; i < n; i++)                         /* ... (I - K H)' */
        for (j = 0; j < n; j++) {
            double acc = 0.0;
            for (l = 0; l < n; l++) acc += T1[i * n + l] * IKC[j * n + l];
            Pn[i * n + j] = acc;
        }
    for (i = 0; i < n; i++)                         /* K R */
        for (j = 0; j < m; j++) {
            double acc = 0.0;
            for (l = 0; l < m; l++) acc += K[i * m + l] * R[l * m + j];
            KR[i * m + j] = acc;
        }
    for (i = 0; i < n; i++)                         /* + (K R) K' */
        for (j = 0; j < n; j++) {
            double acc = 0.0;
            for (l = 0; l < m; l++) acc += KR[i * m + l] * K[j * m + l];
            Pn[i * n + j] += acc;
        }
    for (i = 0; i < n; i++)                         /* symmetrize */
        for (j = 0; j < n; j++)
            P[i * n + j] = i == j ? 0.5 * (Pn[i * n + i] + Pn[i * n + i])
                                  : 0.5 * (Pn[i * n + j] + Pn[j * n + i]);
}

/* aiding.fix_model: the fix predicted from x (n >= 6) by retrodiction over age a [s]
 * (h (2) [m], H (2 x n) its Jacobian); the mid-point rule of eta_dot = R nu */
static void fix_model(const double *x, double age, int n, double *h, double *H)
{
    const double psi_m = x[2] - 0.5 * age * x[5];
    const double c = cos(psi_m), s = sin(psi_m), u = x[3], v = x[4];
    /* d h / d psi_m (then psi and r through psi_m = psi - a r / 2) */
    const double dpsi0 = age * (s * u + c * v), dpsi1 = -age * (c * u - s * v);
    memset(H, 0, 2 * (size_t)n * sizeof(double));
    h[0] = x[0] - age * (c * u - s * v);
    h[1] = x[1] - age * (s * u + c * v);
    H[0] = 1.0;
    H[n + 1] = 1.0;
    H[2] = dpsi0;
    H[n + 2] = dpsi1;
    H[3] = -age * c;
    H[n + 3] = -age * s;
    H[4] = age * s;
    H[n + 4] = -age * c;
    H[5] = -0.5 * age * dpsi0;
    H[n + 5] = -0.5 * age * dpsi1;
}

/* AidingFilter._fix_noise: fix_std^2 I2 + a Q_pos + (a^3 / 3) R(psi) Q_vel R(psi)' (2 x 2;
 * Q_pos, Q_vel the position and velocity blocks of the state noise intensity Q) */
static void fix_noise(const dual_ekf_config *cfg, const double *x, double age, double *R)
{
    const double *Q = cfg->Q;
    const double c = cos(x[2]), s = sin(x[2]);
    const double a3 = pow(age, 3.0) / 3.0;
    const double fs2 = cfg->aiding.fix_std * cfg->aiding.fix_std;
    const double rot[4] = {c, -s, s, c};
    const double Qv[4] = {Q[3 * 6 + 3], Q[3 * 6 + 4], Q[4 * 6 + 3], Q[4 * 6 + 4]};
    double A[4], B[4];
    int i, j, l;
    for (i = 0; i < 4; i++) A[i] = a3 * rot[i];          /* (a^3 / 3 R) Q_vel R' */
    for (i = 0; i < 2; i++)
        for (j = 0; j < 2; j++) {
            double acc = 0.0;
            for (l = 0; l < 2; l++) acc += A[i * 2 + l] * Qv[l * 2 + j];
            B[i * 2 + j] = acc;
        }
    for (i = 0; i < 2; i++)
        for (j = 0; j < 2; j++) {
            double acc = 0.0;
            for (l = 0; l < 2; l++) acc += B[i * 2 + l] * rot[j * 2 + l];
            R[i * 2 + j] = (fs2 * (i == j ? 1.0 : 0.0) + age * Q[i * 6 + j]) + acc;
        }
}

/* AidingFilter.fuse: (x (n), P (n x n), the gyro heading's bias the last state) in place
 * after the gyro heading and, when a fix is delivered at t [s], the fix; returns d2, the
 * fix's normalised innovation squared (NaN: no fix this sample). A fix beyond the gate,
 * or the gyro heading or the fix while flagged, is not fused. */
static double aiding_fuse(const dual_ekf_config *cfg, const dual_ekf_aiding_consts *ac,
                          const dual_ekf_aiding_state *a, const dual_ekf_aid *aid, double t,
                          int n, double *x, double *P)
{
    const dual_ekf_aiding_config *st = &cfg->aiding;
    double d2 = NAN, age;
    int i, j;
    if (!a->flags[1] && isfinite(aid->heading2)) {
        const int b = n - 1;
        double eps = aid->heading2 - x[b] - x[2], H[DEKF_NMAX], R;
        if (cfg->wrap_heading) eps = sfdi_wrap_angle(eps);
        for (i = 0; i < n; i++) H[i] = i == 2 || i == b ? 1.0 : 0.0;
        R = st->heading2_std * st->heading2_std;
        aiding_update(x, P, n, 1, &eps, H, &R);
    }
    age = t - aid->fix_t;
    if (aid->fix_valid && isfinite(aid->fix_x) && isfinite(aid->fix_y) && -1e-9 <= age &&
        age <= st->fix_max_age_s) {
        const double a0 = 0.0 > age ? 0.0 : age;        /* max(age, 0.0) */
        double h[2], H[2 * DEKF_NMAX], eps[2], R[4], S[4], w[2];
        fix_model(x, a0, n, h, H);
        eps[0] = aid->fix_x - h[0];
        eps[1] = aid->fix_y - h[1];
        fix_noise(cfg, x, a0, R);
        innovation_cov(P, n, 2, H, R, S);
        lu_solve(S, 2, eps, 1, w);
        d2 = eps[0] * w[0] + eps[1] * w[1];
        if (d2 <= ac->gate)                        /* beyond it: an outlier, not fused */
            aiding_update(x, P, n, 2, eps, H, R);
    }
    for (i = 0; i < n; i++)                        /* symmetrize(P) */
        for (j = i + 1; j < n; j++)
            P[i * n + j] = P[j * n + i] = 0.5 * (P[i * n + j] + P[j * n + i]);
    return d2;
}

/* AidingFilter._disagreement: heading2 - y_psi - b_hat [rad] (wrapped) */
static double aiding_disagreement(const dual_ekf_config *cfg, const dual_ekf_aid *aid,
                                  double y_psi, double b_hat)
{
    const double d = aid->heading2 - y_psi - b_hat;
    return cfg->wrap_heading ? sfdi_wrap_angle(d) : d;
}

/* AidingFilter.disagreeing: the windowed GLR of the normalised compass-gyro
 * disagreements, this sample's included, above the chi2(1) quantile of
 * disagreement_alpha (aid non-NULL) */
static int aiding_disagreeing(const dual_ekf_config *cfg, const dual_ekf_aiding_consts *ac,
                              const dual_ekf_aiding_state *a, const dual_ekf_aid *aid,
                              double y_psi)
{
    const double h2s = cfg->aiding.heading2_std;
    const int64_t L = ac->L;
    double s_d, sum, best = -INFINITY;
    int64_t n, j;
    int any_nan = 0;
    if (a->flags[1] || !isfinite(aid->heading2)) return 0;
    s_d = a->P_b + ac->q_b + h2s * h2s + ac->R_psi;
    sum = aiding_disagreement(cfg, aid, y_psi, a->b_hat) / sqrt(s_d);
    n = a->d_seen < L - 1 ? a->d_seen : L - 1;
    for (j = 0; j <= n; j++) {
        double g;
        if (j > 0) sum += a->d_window[((a->d_pos - j) % L + L) % L];
        g = sum * sum / (double)(j + 1);
        if (isnan(g)) any_nan = 1;
        else if (g > best) best = g;
    }
    return !any_nan && best > ac->explain_threshold;     /* numpy.max: NaN if any is */
}

/* AidingFilter._rate_alarm on the rings (newest at pos - 1): the change of heading2 over
 * the last m samples against the trapezoidal integral of the measured yaw rate */
static int aiding_rate_alarm(const dual_ekf_config *cfg, const dual_ekf_aiding_consts *ac,
                             const dual_ekf_aiding_state *a)
{
    const int64_t M = ac->L + 1;
    const int64_t n = a->seen < M ? a->seen : M;
    const double Ts = cfg->Ts;
    double h0, r_prev, cum = 0.0, best = -INFINITY;
    int64_t m;
    int any_nan = 0;
    if (n < 2) return 0;
    h0 = a->h2_window[((a->pos - 1) % M + M) % M];
    r_prev = a->r_window[((a->pos - 1) % M + M) % M];
    for (m = 1; m < n; m++) {
        const int64_t idx = ((a->pos - 1 - m) % M + M) % M;
        const double rr = a->r_window[idx];
        double dh = h0 - a->h2_window[idx], D, g;
        if (cfg->wrap_heading) dh = sfdi_wrap_angle(dh);
        cum += 0.5 * (r_prev + rr);                     /* numpy.cumsum: in order */
        r_prev = rr;
        D = dh - Ts * cum;
        g = D * D / ac->rate_var[m - 1];
        if (isnan(g)) any_nan = 1;
        else if (g > best) best = g;
    }
    return !any_nan && best > ac->rate_threshold;
}

/* AidingFilter.advance: the state after sample t [s] into nx (a copy of a changed): the
 * disagreement window (with the compass y_psi [rad] when compass_ok), the rate test
 * against the measured yaw rate y_r [rad/s] (while rate_ok; else its rings restart), the
 * fix's outlier and timeout tests (d2 from aiding_fuse); (x (n), P (n x n)) the filter's
 * posterior, whose bias state (the last) is kept for the outputs and the next sample's
 * disagreement */
static void aiding_advance(const dual_ekf_config *cfg, const dual_ekf_aiding_consts *ac,
                           const dual_ekf_aiding_state *a, const dual_ekf_aid *aid, double t,
                           double y_psi, double y_r, int compass_ok, int rate_ok, double d2,
                           int n, const double *x, const double *P,
                           dual_ekf_aiding_state *nx)
{
    const dual_ekf_aiding_config *st = &cfg->aiding;
    const int64_t L = ac->L;
    int fix_flag, h2_flag = a->flags[1], lost, i;
    *nx = *a;
    if (isfinite(aid->heading2) && !h2_flag) {
        if (compass_ok) {
            const double P_b = a->P_b + ac->q_b;
            const double innov = aiding_disagreement(cfg, aid, y_psi, a->b_hat);
            nx->d_window[nx->d_pos] =
                innov / sqrt(P_b + st->heading2_std * st->heading2_std + ac->R_psi);
            nx->d_pos = (nx->d_pos + 1) % L;
            nx->d_seen += 1;
        } else {
            nx->d_pos = 0;
            nx->d_seen = 0;
        }
        if (rate_ok && isfinite(y_r)) {
            nx->h2_window[nx->pos] = aid->heading2;
            nx->r_window[nx->pos] = y_r;
            nx->pos = (nx->pos + 1) % (L + 1);
            nx->seen += 1;
            if (aiding_rate_alarm(cfg, ac, nx)) {
                if (isnan(nx->rate_alarm_t)) nx->rate_alarm_t = t;
                h2_flag = t - nx->rate_alarm_t >= st->heading2_confirm_s - 1e-9;
            } else {
                nx->rate_alarm_t = NAN;
            }
        } else {
            nx->pos = 0;
            nx->seen = 0;
            nx->rate_alarm_t = NAN;
        }
    }
    if (!isnan(d2)) {
        if (d2 > ac->gate) {
            nx->fix_rejected += 1;
            nx->outlier_until = t + st->outlier_hold_s;
        } else {
            nx->last_fix_t = t;
        }
    }
    lost = isfinite(nx->last_fix_t) && t - nx->last_fix_t > st->fix_timeout_s + 1e-9;
    fix_flag = lost || t < nx->outlier_until;
    nx->flags[0] = fix_flag;
    nx->flags[1] = h2_flag;
    for (i = 0; i < 2; i++)
        if (nx->flags[i] && nx->flag_time[i] < 0.0) nx->flag_time[i] = t;
    nx->b_hat = x[n - 1];
    nx->P_b = P[(n - 1) * n + (n - 1)];
}

/* AidingFilter.newly_flagged: the gyro heading was flagged at the sample at t [s] */
static int aiding_newly_flagged(const dual_ekf_aiding_state *a, double t)
{
    return a->flags[1] && fabs(a->flag_time[1] - t) < 1e-9;
}

/* the values Observer._check_finite takes of an AidingState (finite_values): the first
 * non-finite sum is the record's */
static int aiding_finite(const dual_ekf_aiding_consts *ac, const dual_ekf_aiding_state *a)
{
    double sum = a->b_hat + a->P_b;
    int i;
    for (i = 0; i <= ac->L; i++) sum += a->h2_window[i] + a->r_window[i];
    for (i = 0; i < ac->L; i++) sum += a->d_window[i];
    return isfinite(sum);
}

/* DualEKFKernel.__init__: dual_ekf_step's cfg and icfg for state dimension n */
static void pack_filter(dual_ekf_filter *f, const dual_ekf_config *c, const double *veh24,
                        int drift, int bias, int64_t hold)
{
    const int n = 6 + (drift ? 2 : 0) + (bias ? 1 : 0);
    double *k = f->kcfg;
    int i, j;
    memset(f, 0, sizeof(*f));
    f->n = n;
    f->drift = drift;
    f->bias = bias;
    memcpy(k + K_VEH, veh24, 24 * sizeof(double));
    /* Q_c (n x n, row stride n inside the 9 x 9 slot): Q, drift_q I2 for the drift, and
     * heading2_rw^2 for the gyro heading's bias (DualEKF._setup) */
    for (i = 0; i < 6; i++)
        for (j = 0; j < 6; j++) k[K_QC + i * n + j] = c->Q[6 * i + j];
    if (drift) {
        k[K_QC + 6 * n + 6] = c->drift_q;
        k[K_QC + 7 * n + 7] = c->drift_q;
    }
    if (bias) k[K_QC + (n - 1) * n + (n - 1)] = c->aiding.heading2_rw * c->aiding.heading2_rw;
    memcpy(k + K_R, c->R, 36 * sizeof(double));
    memcpy(k + K_RE, c->Re, 36 * sizeof(double));
    k[K_TS] = c->Ts;
    k[K_LAMBDA_X] = c->lambda_x;
    k[K_LAMBDA_W] = c->lambda_w;
    k[K_EXC_REF] = c->excitation_ref;
    k[K_LAMBDA_SLOW] = c->lambda_slow;
    k[K_LAMBDA_FAST] = c->lambda_fast;
    k[K_RHO] = c->change_rho;
    /* the change test's threshold in use: dual_ekf_step compares its statistic (T, or
     * T_loss with KI_LOSS) with it (DualEKF._change_test) */
    k[K_THRESHOLD] = c->change_direction == DEKF_DIRECTION_LOSS ? c->change_loss_threshold
                                                                : c->change_threshold;
    k[K_RESET_VAR] = c->change_reset_sd * c->change_reset_sd;
    k[K_PW_MIN] = c->pw_min;
    k[K_PW_MAX] = c->pw_max;
    k[K_GAMMA_MIN] = c->gamma_min;
    k[K_GAMMA_MAX] = c->gamma_max;
    f->kicfg[KI_N] = n;
    f->kicfg[KI_RECURRENT] = c->derivative == DEKF_DERIV_RECURRENT;
    f->kicfg[KI_FORGETTING] = c->forgetting;       /* the same codes as FORGETTING_CODES */
    f->kicfg[KI_WEIGHT_FULL] = c->weight_noise == DEKF_WEIGHT_FULL;
    f->kicfg[KI_EULER] = c->method == DEKF_METHOD_EULER;
    f->kicfg[KI_SUBSTEPS] = c->substeps;
    f->kicfg[KI_WRAP] = c->wrap_heading;
    /* dual_ekf_step uses hold only at a detection, which cannot come within a fast phase:
     * capping it at INT_MAX changes nothing for runs shorter than 2^31 samples */
    f->kicfg[KI_HOLD] = hold > INT_HOLD_MAX ? INT_HOLD_MAX : (int)hold;
    f->kicfg[KI_EXACT] = c->sensitivity == DEKF_SENS_EXACT;
    f->kicfg[KI_LOSS] = c->change_direction == DEKF_DIRECTION_LOSS;
}

/* DualEKF._reset_state of one filter */
static void reset_filter(dual_ekf_filter *f, const dual_ekf_config *c, int64_t hold)
{
    const int n = f->n;
    const Layout L = layout(n);
    int i, j;
    memset(f->s, 0, sizeof(f->s));
    for (i = 0; i < 6; i++) f->s[L.x + i] = c->x0[i];
    for (i = 0; i < 6; i++)
        for (j = 0; j < 6; j++) f->s[L.P + i * n + j] = c->P0[6 * i + j];
    if (f->drift) {
        f->s[L.x + 6] = c->drift0[0];
        f->s[L.x + 7] = c->drift0[1];
        f->s[L.P + 6 * n + 6] = c->drift_P0;
        f->s[L.P + 7 * n + 7] = c->drift_P0;
    }
    if (f->bias)              /* the gyro heading's bias (the last state): prior N(0, sd0^2) */
        f->s[L.P + (n - 1) * n + (n - 1)] =
            c->aiding.heading2_bias_sd0 * c->aiding.heading2_bias_sd0;
    memcpy(f->s + L.gamma, c->gamma0, 3 * sizeof(double));
    memcpy(f->s + L.Pg, c->Pw0, 9 * sizeof(double));
    f->change_stat = 0.0;
    f->fast_end = c->forgetting == DEKF_FORGET_CHANGE ? hold : 0;
    f->adapting = c->forgetting == DEKF_FORGET_CHANGE && hold > 0;
    f->innovation_norm = -1.0;
    for (i = 0; i < 3; i++) {                      /* FaultDetector.reset */
        f->fdi_count[i] = f->fdi_clear[i] = 0;
        f->detected[i] = 0;
        f->detection_time[i] = -1.0;
    }
    aiding_initial(&f->aiding, c);                 /* AidingFilter.initial */
}

/* DualEKF._output_fields of filter f (drift_selected: its value for this filter) */
static void publish(dual_ekf_outputs *o, const dual_ekf_filter *f, int drift_selected)
{
    const int n = f->n;
    const Layout L = layout(n);
    int i;
    for (i = 0; i < 6; i++) {
        o->x_hat[i] = f->s[L.x + i];
        o->P_diag[i] = f->s[L.P + i * n + i];
    }
    for (i = 0; i < 3; i++) {
        o->gamma_hat[i] = f->s[L.gamma + i];
        o->Pw_diag[i] = f->s[L.Pg + 4 * i];
        o->fault_detected[i] = f->detected[i];
        o->detection_time[i] = isfinite(f->detection_time[i]) ? f->detection_time[i] : -1.0;
    }
    o->d_hat[0] = f->drift ? f->s[L.x + 6] : 0.0;
    o->d_hat[1] = f->drift ? f->s[L.x + 7] : 0.0;
    o->adapting = f->adapting;
    o->change_stat = f->change_stat;
    o->drift_selected = drift_selected;
    for (i = 0; i < 6; i++) {
        o->sensor_fault[i] = 0;
        o->sensor_bias_hat[i] = 0.0;
    }
    o->sensor_detection_time = -1.0;
}

/* Observer._make_output: the fields of the filter whose estimate is output */
static void make_output(dual_ekf_core *core, double innovation_norm, int status, double t,
                        int64_t k)
{
    dual_ekf_outputs *o = &core->out;
    const dual_ekf_filter *src = core->has_alt && !core->drift_selected ? &core->alt
                                                                         : &core->main;
    int i;
    /* the drift-free twin's drift_selected is False */
    publish(o, src, src == &core->alt ? 0 : core->drift_selected);
    if (core->cfg.sensor_fdi.enabled)              /* SensorFDI.outputs */
        sfdi_outputs(&core->sensor, o->sensor_fault, o->sensor_bias_hat,
                     &o->sensor_detection_time);
    for (i = 0; i < 2; i++) {                      /* AidingFilter.outputs (of src) */
        const int on = core->cfg.aiding.enabled;
        o->aiding_fault[i] = on ? src->aiding.flags[i] : 0;
        o->aiding_detection_time[i] = on ? src->aiding.flag_time[i] : -1.0;
    }
    o->heading2_bias_hat = core->cfg.aiding.enabled ? src->aiding.b_hat : 0.0;
    o->innovation_norm = innovation_norm;
    o->step_time = 0.0;
    o->status = status;
    o->t = t;
    o->k = k;
    if (status == 0) o->message[0] = '\0';
}

void dual_ekf_core_reset(dual_ekf_core *core)
{
    core->k = 0;
    reset_filter(&core->main, &core->cfg, core->hold);
    if (core->has_alt) reset_filter(&core->alt, &core->cfg, core->hold);
    core->drift_llr = 0.0;
    core->drift_evidence = 0;
    core->drift_selected = core->cfg.drift_aware;
    if (core->cfg.sensor_fdi.enabled) {
        /* SensorFDI.initial, SensorBank.initial(x, P) at the main filter's prior */
        const Layout L = layout(core->main.n);
        sfdi_reset(&core->sfdi, &core->sensor, &core->bank, core->main.n,
                   core->main.s + L.x, core->main.s + L.P);
    }
    make_output(core, -1.0, 0, 0.0, -1);
}

int dual_ekf_core_init(dual_ekf_core *core, const dual_ekf_config *cfg,
                       const auvftc_vehicle *veh, auvftc_err *err)
{
    dual_ekf_config c = *cfg;
    sfdi_consts sfdi;
    dual_ekf_aiding_consts aid;
    double veh24[24];
    int64_t hold = 0, fdi_hold = 0, min_samples = 0;
    int i;
    if (validate(&c, err)) return -1;
    /* the vehicle as pack_vehicle packs it: m11, m22, m23, M^-1, D_lin, D_quad */
    for (i = 0; i < 9; i++)
        if (!isfinite(veh->M[i]) || !isfinite(veh->D_lin[i]))
            return auvftc_fail(err, "parameter 'model': the inertia and damping matrices must "
                               "be finite");
    for (i = 0; i < 3; i++)
        if (!isfinite(veh->D_quad[i]))
            return auvftc_fail(err, "parameter 'model': the quadratic damping must be finite");
    veh24[0] = veh->M[0];
    veh24[1] = veh->M[4];
    veh24[2] = veh->M[5];
    if (inverse3(veh->M, veh24 + 3))
        return auvftc_fail(err, "parameter 'model': the inertia matrix M is singular");
    memcpy(veh24 + 12, veh->D_lin, 9 * sizeof(double));
    memcpy(veh24 + 21, veh->D_quad, 3 * sizeof(double));
    /* the sample counts of DualEKF._setup and FaultDetector */
    if (count_of(c.change_hold_s, c.Ts, "change_hold_s", &hold, err)) return -1;
    if (count_of(c.fdi.hold_time, c.Ts, "fdi.hold_time", &fdi_hold, err)) return -1;
    if (count_of(c.drift_select_min_s, c.Ts, "drift_select_min_s", &min_samples, err))
        return -1;
    memset(&aid, 0, sizeof(aid));
    if (c.aiding.enabled && aiding_init(&aid, &c, err)) return -1;
    memset(&sfdi, 0, sizeof(sfdi));
    if (c.sensor_fdi.enabled) {
        /* SensorFDI.__init__: the sample counts and the chi-square thresholds */
        const dual_ekf_sensor_fdi_config *sf = &c.sensor_fdi;
        if (sfdi_init(&sfdi, c.Ts, sf->alpha, sf->gate_alpha, sf->window_s, sf->stuck_s,
                      sf->start_s, sf->recovery_s, sf->bias_window_s,
                      sf->response == DEKF_RESPONSE_EXCLUDE, sf->exclusion_scale,
                      sf->isolation == DEKF_ISOLATION_BANK, sf->bank_window_s, sf->confirm_s,
                      sf->confirm_ambiguous_s, err))
            return -1;
    }
    core->magic = CORE_MAGIC;
    core->cfg = c;
    core->sfdi = sfdi;
    core->aid = aid;
    core->hold = hold;
    core->fdi_hold = fdi_hold > 1 ? fdi_hold : 1;
    core->drift_min_samples = min_samples > 1 ? min_samples : 1;
    core->has_alt = c.drift_select;
    pack_filter(&core->main, &c, veh24, c.drift_aware, c.aiding.enabled, hold);
    /* the drift hypothesis's twin: the same settings with drift_aware = false */
    pack_filter(&core->alt, &c, veh24, 0, c.aiding.enabled, hold);
    memset(&core->out, 0, sizeof(core->out));
    dual_ekf_core_reset(core);
    return 0;
}

/* ---- one sample ------------------------------------------------------------------------ */

/* a number in a status message as Python's f-string {v:g} gives it (nan, inf, -inf) */
static void num_text(double v, char *buf, size_t len)
{
    if (isnan(v)) snprintf(buf, len, "nan");
    else if (isinf(v)) snprintf(buf, len, v > 0 ? "inf" : "-inf");
    else snprintf(buf, len, "%g", v);
}

static void append(char *dst, size_t len, const char *s)
{
    strncat(dst, s, len - strlen(dst) - 1);
}

/* the values of one filter's sample (DualEKF._compute_filter): dual_ekf_step's output */
typedef struct {
    double out[DEKF_STATE_MAX + OUT_EXTRA];
} sample_values;

/* the aiding fusion's part of one filter's sample (DualEKF._compute_filter with its
 * `fuse`): the filter's aiding state before the sample, the aiding sample, t_k = k Ts */
typedef struct {
    const dual_ekf_core *core;
    const dual_ekf_aiding_state *a;
    const dual_ekf_aid *aid;
    double t;
    int n;
} aiding_ctx;

/* the change test's aiding rules, before the measurement updates (change_triggered
 * only): a gyro heading flagged at the previous sample restarts the window sums (they
 * hold the innovations of its drift); the compass, in this update (Rs its noise, NULL:
 * the settings' R), disagreeing with the gyro heading explains the innovations */
static void aiding_change_rules(const aiding_ctx *ax, const double *y, const double *Rs,
                                int *explained, int *restart)
{
    const dual_ekf_config *c = &ax->core->cfg;
    if (c->forgetting != DEKF_FORGET_CHANGE) return;
    if (aiding_newly_flagged(ax->a, ax->t - c->Ts)) *restart = 1;
    if (!*explained && (Rs == NULL || Rs[2 * 6 + 2] <= c->R[2 * 6 + 2]))
        *explained = aiding_disagreeing(c, &ax->core->aid, ax->a, ax->aid, y[2]);
}

/* after the state filter's update (x (n), P (n x n) in place): AidingFilter.fuse, then
 * advance into nx (a channel out of this update, Rs[i][i] above R's, is out of the
 * disagreement window (the compass) and of the rate test (the yaw rate)), then
 * on_new_flags */
static void aiding_after_update(const aiding_ctx *ax, const double *y, const double *Rs,
                                double *x, double *P, dual_ekf_aiding_state *nx)
{
    const dual_ekf_config *c = &ax->core->cfg;
    const double d2 = aiding_fuse(c, &ax->core->aid, ax->a, ax->aid, ax->t, ax->n, x, P);
    const int compass_ok = Rs == NULL || !(Rs[2 * 6 + 2] > c->R[2 * 6 + 2]);
    const int rate_ok = Rs == NULL || !(Rs[5 * 6 + 5] > c->R[5 * 6 + 5]);
    aiding_advance(c, &ax->core->aid, ax->a, ax->aid, ax->t, y[2], y[5], compass_ok, rate_ok,
                   d2, ax->n, x, P, nx);
    /* AidingFilter.on_new_flags: a gyro heading newly flagged held the estimate to a
     * drift; the heading variance gets the compass's, from which the filter re-learns */
    if (nx->flags[1] && !ax->a->flags[1]) P[2 * ax->n + 2] += ax->core->aid.R_psi;
}

/* the bank filters' post_update (SensorBank.step): the same fusion with the main
 * filter's aiding state */
static void aiding_bank_fuse(void *ctx, double *x, double *P)
{
    const aiding_ctx *ax = (const aiding_ctx *)ctx;
    (void)aiding_fuse(&ax->core->cfg, &ax->core->aid, ax->a, ax->aid, ax->t, ax->n, x, P);
}

/* DualEKF._compute_filter on the compiled sample, for filter f at sample k. forced: the
 * drift hypothesis's forced detection (DualEKF._change_test with forced_change, taken
 * only when k >= f->fast_end): dual_ekf_step takes a detection when k > fast_end and the
 * statistic exceeds the threshold, so it is given the threshold -inf and, for
 * k == fast_end, fast_end = k - 1, which changes neither the forgetting factor nor the
 * suspension of the test (both on k < fast_end). aid: the aiding sample (NULL: none, or
 * the fusion off), the filter's next aiding state into nx. Returns a KS_* code. */
static int run_filter(const dual_ekf_core *core, const dual_ekf_filter *f, const double *y,
                      const double *u, int64_t k, int first, int forced,
                      const dual_ekf_aid *aid, dual_ekf_aiding_state *nx, sample_values *v)
{
    const Layout L = layout(f->n);
    double in[DEKF_STATE_MAX + IN_EXTRA];
    double kcfg[DEKF_KCFG_SIZE];
    int64_t fast_end = f->fast_end;
    int i;
    memcpy(in, f->s, (size_t)L.size * sizeof(double));
    for (i = 0; i < 6; i++) in[L.size + i] = y[i];
    for (i = 0; i < 3; i++) in[L.size + 6 + i] = u[i];
    memcpy(kcfg, f->kcfg, sizeof(kcfg));
    if (forced) {
        kcfg[K_THRESHOLD] = -INFINITY;
        if (fast_end > k - 1) fast_end = k - 1;
    }
    in[L.size + 9] = (double)k;
    in[L.size + 10] = (double)fast_end;
    in[L.size + 11] = first ? 1.0 : 0.0;
    if (aid == NULL) return dual_ekf_step(kcfg, f->kicfg, in, v->out);
    {
        /* dual_ekf_step in its two parts, the aiding's change rules between them */
        double pred[PR_SIZE];
        const aiding_ctx ax = {core, &f->aiding, aid, (double)k * core->cfg.Ts, f->n};
        int explained = 0, restart = 0, code;
        code = dual_ekf_predict(kcfg, f->kicfg, in, pred);
        if (code != KS_OK) return code;
        aiding_change_rules(&ax, y, NULL, &explained, &restart);
        if (forced) explained = 0;      /* a forced detection is taken whatever explains */
        code = dual_ekf_update(kcfg, f->kicfg, in, pred, kcfg + K_R, kcfg + K_RE, explained,
                               restart, v->out);
        if (code != KS_OK) return code;
        aiding_after_update(&ax, y, NULL, v->out + L.x, v->out + L.P, nx);
        return KS_OK;
    }
}

/* the bank filters' time update (sensor_bank's `predict`): the main filter's phi, Q_d,
 * u(k-1) and gamma- */
typedef struct {
    const dual_ekf_filter *f;
    const double *pred, *u, *gamma;
} bank_predict_ctx;

static void bank_predict(void *ctx, const double *x, const double *P, double *xp, double *Pp)
{
    const bank_predict_ctx *p = (const bank_predict_ctx *)ctx;
    dual_ekf_predict_state(p->f->kcfg, p->f->kicfg, p->pred, x, P, p->u, p->gamma, xp, Pp);
}

/* sensor_fdi.scaled_noise: R_ij sqrt(s_i) sqrt(s_j) (6 x 6) */
static void scaled_noise(const double *R, const double *scale, double *Rs)
{
    double r[6];
    int i, j;
    for (i = 0; i < 6; i++) r[i] = sqrt(scale[i]);
    for (i = 0; i < 6; i++)
        for (j = 0; j < 6; j++) Rs[i * 6 + j] = R[i * 6 + j] * (r[i] * r[j]);
}

/* DualEKF._compute_filter with sensor FDI (docs/spec.md §12), for the main filter (the
 * only one: DualEKFSettings refuses drift_select with it): the time update
 * (dual_ekf_predict), the sensor tests and the bank on its prediction
 * (DualEKF._sensor_step: sfdi_step, into core->sensor_next, core->bank_next), then the
 * measurement updates (dual_ekf_update) on the prediction and innovation they leave,
 * with R and Re scaled for the excluded channels. With the aiding sample aid (NULL: none),
 * the fusion in every bank filter after its update and in the main filter after its
 * update, the next aiding state into nx. Returns a KS_* code. */
static int run_filter_sensor(dual_ekf_core *core, const double *y, const double *u,
                             int64_t k, int first, const dual_ekf_aid *aid,
                             dual_ekf_aiding_state *nx, sample_values *v)
{
    const dual_ekf_filter *f = &core->main;
    const dual_ekf_config *c = &core->cfg;
    const Layout L = layout(f->n);
    double in[DEKF_STATE_MAX + IN_EXTRA], pred[PR_SIZE], Rs[36], Res[36];
    bank_predict_ctx ctx;
    sfdi_sample smp;
    sfdi_result res;
    const aiding_ctx ax = {core, &f->aiding, aid, (double)k * c->Ts, f->n};
    int i, code, explained, restart;
    memcpy(in, f->s, (size_t)L.size * sizeof(double));
    for (i = 0; i < 6; i++) in[L.size + i] = y[i];
    for (i = 0; i < 3; i++) in[L.size + 6 + i] = u[i];
    in[L.size + 9] = (double)k;
    in[L.size + 10] = (double)f->fast_end;
    in[L.size + 11] = first ? 1.0 : 0.0;
    code = dual_ekf_predict(f->kcfg, f->kicfg, in, pred);
    if (code != KS_OK) return code;
    ctx.f = f;
    ctx.pred = pred;
    ctx.u = u;
    ctx.gamma = f->s + L.gamma;                    /* gamma- = gamma */
    smp.n = f->n;
    smp.first = first;
    smp.change = c->forgetting == DEKF_FORGET_CHANGE;
    smp.k = (double)k;
    smp.fast_end = (double)f->fast_end;
    smp.change_stat = f->change_stat;
    smp.change_threshold = c->change_threshold;
    smp.change_rho = c->change_rho;
    smp.wrap = c->wrap_heading;
    smp.y = y;
    smp.R = c->R;
    smp.P_gamma = f->s + L.Pg;
    smp.C_dx = pred + PR_DXP;                      /* C dx-/dgamma: the first six rows */
    smp.predict = bank_predict;
    smp.ctx = &ctx;
    smp.post_update = aid != NULL ? aiding_bank_fuse : NULL;
    smp.post_ctx = (void *)&ax;
    sfdi_step(&core->sfdi, &core->sensor, &core->bank, &smp, pred + PR_XP, pred + PR_PP,
              pred + PR_EPS, &core->sensor_next, &core->bank_next, &res);
    scaled_noise(c->R, res.R_scale, Rs);
    scaled_noise(c->Re, res.R_scale, Res);
    explained = res.explained;
    restart = res.restart;
    if (aid != NULL) aiding_change_rules(&ax, y, Rs, &explained, &restart);
    code = dual_ekf_update(f->kcfg, f->kicfg, in, pred, Rs, Res, explained, restart, v->out);
    if (code == KS_OK && aid != NULL)
        aiding_after_update(&ax, y, Rs, v->out + L.x, v->out + L.P, nx);
    return code;
}

/* the NumericalError text of a return code (auvftc.observers.kernel.STATUS_MESSAGES) */
static const char *status_text(int code)
{
    switch (code) {
    case KS_EXPM_NONFINITE: return "non-finite matrix in the matrix exponential";
    case KS_EXPM_LARGE_NORM:
        return "the matrix exponential's block matrix has 1-norm above 64 (Python takes "
               "scipy's expm for it; no standalone form)";
    case KS_S_NOT_PD:
        return "innovation covariance is not positive definite: Matrix is not positive "
               "definite";
    case KS_R_GAMMA_NOT_PD:
        return "weight innovation noise not positive definite: Matrix is not positive "
               "definite";
    default:
        return "innovation covariance is not positive definite: Matrix is not positive "
               "definite";
    }
}

/* Observer._check_finite on one filter's values, in the order of their keys (with sensor:
 * the sensor FDI's next states; nx: its next aiding state); the name of the first
 * non-finite one, or NULL */
static const char *nonfinite_key(const dual_ekf_core *core, const dual_ekf_filter *f,
                                 const sample_values *v, int change, int sensor,
                                 const dual_ekf_aiding_state *nx, int logdet)
{
    static const char *const KEYS[] = {"x", "P", "gamma", "P_gamma", "dx_dgamma",
                                       "dP_dgamma", "change_Z", "change_V"};
    const Layout L = layout(f->n);
    const int starts[9] = {L.x, L.P, L.gamma, L.Pg, L.dx, L.dP, L.Z, L.V, L.size};
    const double *tail = v->out + L.size;
    int part, i;
    for (part = 0; part < 6; part++) {
        double sum = 0.0;
        for (i = starts[part]; i < starts[part + 1]; i++) sum += v->out[i];
        if (!isfinite(sum)) return KEYS[part];
    }
    if (!isfinite(tail[3])) return "innovation_norm";
    if (change) {
        for (part = 6; part < 8; part++) {
            double sum = 0.0;
            for (i = starts[part]; i < starts[part + 1]; i++) sum += v->out[i];
            if (!isfinite(sum)) return KEYS[part];
        }
        if (!isfinite(tail[0])) return "change_stat";
    }
    if (sensor) {                                  /* bank_state, sensor_state */
        const char *bad = sfdi_nonfinite(&core->sfdi, &core->sensor_next, &core->bank_next,
                                         f->n);
        if (bad != NULL) return bad;
    }
    if (nx != NULL && !aiding_finite(&core->aid, nx)) return "aiding_state";
    if (logdet && !isfinite(tail[4])) return "innovation_logdet";
    return NULL;
}

/* DualEKF._commit of one filter: the values, then FaultDetector.step(k Ts, gamma,
 * diag(P_gamma)) (docs/spec.md §3.5) */
static void commit_filter(dual_ekf_filter *f, const sample_values *v, int change,
                          const dual_ekf_core *core, int64_t k)
{
    const dual_ekf_fdi_config *fd = &core->cfg.fdi;
    const Layout L = layout(f->n);
    const double *tail = v->out + L.size;
    const double t = (double)k * core->cfg.Ts;
    int i;
    memcpy(f->s, v->out, (size_t)L.size * sizeof(double));
    f->innovation_norm = tail[3];
    if (change) {
        f->change_stat = tail[0];
        f->fast_end = (int64_t)tail[1];
        f->adapting = tail[2] != 0.0;
    }
    if (!fd->enabled) return;
    for (i = 0; i < 3; i++) {
        const double loss = 1.0 - f->s[L.gamma + i];
        const double p = f->s[L.Pg + 4 * i];
        const double sd = sqrt(p > 0.0 ? p : 0.0);
        if (loss > fd->threshold && loss > fd->k_sigma * sd) {
            f->fdi_count[i] += 1;
            f->fdi_clear[i] = 0;
        } else {
            f->fdi_count[i] = 0;
            f->fdi_clear[i] += 1;
        }
        if (!f->detected[i] && f->fdi_count[i] >= core->fdi_hold) {
            f->detected[i] = 1;
            f->detection_time[i] = t;
        } else if (f->detected[i] && !fd->latch && f->fdi_clear[i] >= core->fdi_hold) {
            f->detected[i] = 0;
        }
    }
}

int dual_ekf_core_step(dual_ekf_core *core, const double y[6], const double u[3],
                       auvftc_err *err)
{
    return dual_ekf_core_step_aided(core, y, u, NULL, err);
}

int dual_ekf_core_step_aided(dual_ekf_core *core, const double y[6], const double u[3],
                             const dual_ekf_aid *aid_in, auvftc_err *err)
{
    /* the values of both filters: static storage would be a global, the stack holds them
     * (about 5 kB) */
    sample_values vm, va;
    const dual_ekf_aid *aid;
    dual_ekf_aiding_state *nx_main, *nx_alt;
    int64_t k;
    int first, change, status = 0, i, code, selected = 0;
    char *msg;
    size_t mlen;
    double llr = 0.0;
    int64_t evidence = 0;

    if (core == NULL || core->magic != CORE_MAGIC)
        return auvftc_fail(err, "dual EKF core used before dual_ekf_core_init");
    k = core->k;
    first = k == 0;
    change = core->cfg.forgetting == DEKF_FORGET_CHANGE;
    /* the aiding sample is used only with the fusion on (Observer._aiding_sample) */
    aid = core->cfg.aiding.enabled ? aid_in : NULL;
    nx_main = aid != NULL ? &core->aiding_next[0] : NULL;
    nx_alt = aid != NULL ? &core->aiding_next[1] : NULL;
    msg = core->out.message;
    mlen = sizeof(core->out.message);

    /* Observer.step (docs/spec.md §3.1): a non-finite input is rejected, the estimate
     * held, the sample counter advances */
    {
        int bad_y = 0, bad_u = 0;
        for (i = 0; i < 6; i++) bad_y |= !isfinite(y[i]);
        for (i = 0; i < 3; i++) bad_u |= !isfinite(u[i]);
        if (bad_y || bad_u) {
            char num[40], item[64];
            int firstitem = 1;
            snprintf(msg, mlen, "rejected non-finite ");
            if (bad_y) {
                append(msg, mlen, "measurement ");
                for (i = 0; i < 6; i++)
                    if (!isfinite(y[i])) {
                        num_text(y[i], num, sizeof(num));
                        snprintf(item, sizeof(item), "%sy[%d] = %s", firstitem ? "" : ", ",
                                 i, num);
                        append(msg, mlen, item);
                        firstitem = 0;
                    }
            }
            if (bad_u) {
                append(msg, mlen, bad_y ? " and input " : "input ");
                firstitem = 1;
                for (i = 0; i < 3; i++)
                    if (!isfinite(u[i])) {
                        num_text(u[i], num, sizeof(num));
                        snprintf(item, sizeof(item), "%su[%d] = %s", firstitem ? "" : ", ",
                                 i, num);
                        append(msg, mlen, item);
                        firstitem = 0;
                    }
            }
            append(msg, mlen, "; estimate held");
            status = 1;
        }
    }

    if (!status) {
        char where[128], num[40];
        const char *bad = NULL;
        num_text((double)k * core->cfg.Ts, num, sizeof(num));
        snprintf(where, sizeof(where), "numerical failure at t = %s s: ", num);
        /* DualEKF._compute: the drift-aware (or only) filter's sample */
        code = core->cfg.sensor_fdi.enabled
                   ? run_filter_sensor(core, y, u, k, first, aid, nx_main, &vm)
                   : run_filter(core, &core->main, y, u, k, first, 0, aid, nx_main, &vm);
        if (code == KS_OK && core->has_alt) {
            /* a detection of the drift-aware filter is one of the drift-free filter's too,
             * unless that one is adapting */
            const Layout L = layout(core->main.n);
            const int64_t main_fast_end = change ? (int64_t)vm.out[L.size + 1]
                                                 : core->main.fast_end;
            const int forced = main_fast_end > core->main.fast_end && k >= core->alt.fast_end;
            const double *tm = vm.out + L.size;
            code = run_filter(core, &core->alt, y, u, k, first, forced, aid, nx_alt, &va);
            if (code == KS_OK) {
                /* the windowed log-likelihood ratio, held in the drift-aware filter's
                 * fast phases (and at sample 0) */
                const double *ta = va.out + layout(core->alt.n).size;
                const int held = first || tm[2] != 0.0;
                const double h = core->cfg.drift_select_threshold;
                llr = core->drift_llr;
                if (!held) {
                    const double l_drift = -0.5 * (tm[3] * tm[3] + tm[4]);
                    const double l_free = -0.5 * (ta[3] * ta[3] + ta[4]);
                    llr = core->cfg.drift_select_rho * llr + (l_drift - l_free);
                    evidence = core->drift_evidence + 1;
                }
                selected = core->drift_selected;
                if (evidence >= core->drift_min_samples)
                    selected = llr > h ? 1 : (llr < -h ? 0 : selected);
            }
        }
        if (code != KS_OK) {
            snprintf(msg, mlen, "%s%s; estimate held", where, status_text(code));
            status = 1;
        } else {
            /* DualEKF._check_finite: the drift-aware filter's values, the ratio, then the
             * drift-free filter's */
            bad = nonfinite_key(core, &core->main, &vm, change, core->cfg.sensor_fdi.enabled,
                                nx_main, core->has_alt);
            if (bad == NULL && core->has_alt) {
                if (!isfinite(llr)) bad = "drift_llr";
                else bad = nonfinite_key(core, &core->alt, &va, change, 0, nx_alt, 1);
            }
            if (bad != NULL) {
                snprintf(msg, mlen, "%s'%s' became non-finite; estimate held", where, bad);
                status = 1;
            }
        }
    }

    if (!status) {                                 /* DualEKF._commit */
        commit_filter(&core->main, &vm, change, core, k);
        if (nx_main != NULL) core->main.aiding = *nx_main;
        if (core->cfg.sensor_fdi.enabled) {
            core->sensor = core->sensor_next;
            if (core->sfdi.bank) core->bank = core->bank_next;
        }
        if (core->has_alt) {
            commit_filter(&core->alt, &va, change, core, k);
            if (nx_alt != NULL) core->alt.aiding = *nx_alt;
            core->drift_llr = llr;
            core->drift_evidence = evidence;
            core->drift_selected = selected;
        }
    }
    core->k = k + 1;
    make_output(core, status == 0 ? core->main.innovation_norm : -1.0, status,
                (double)k * core->cfg.Ts, k);
    return 0;
}
