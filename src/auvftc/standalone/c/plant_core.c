/* The core of the standalone AUVPlant FMU (plant_core.h): docs/spec.md §1,
 * auvftc.model.plant.Plant (reset, step, _integrate), auvftc.model.disturbances (the
 * streams, drift_step, measurement, process_force) and the checks of PlantConfig,
 * VehicleParams and fmus/AUVPlant.py's configure, expression by expression.
 *
 * Bit for bit with the Python plant for integrator = rk4: the RK4 is the compiled kernel
 * the Python plant runs (plant_rk4 of src/auvftc/model/kernel/plant_rk4.c, linked in),
 * fed with the vehicle constants packed as auvftc.model.kernel.pack_vehicle packs them
 * (M^-1 computed as numpy.linalg.inv computes it); the disturbances are the same
 * expressions on the same draws (auvftc_random.h), the drift's magnitude is CPython's
 * math.hypot. Compiled in ISO C: no floating-point contraction.
 *
 * The aiding sensors are auvftc.model.aiding.AidingSuite (reset, advance, measure,
 * _ping, _after) and AidingConfig's checks, expression by expression, on the same draws
 * in the same order.
 */
#include "plant_core.h"
#include "auvftc_pyfmt.h"

#include <math.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* the model header of the compiled kernels: the layout V_* of the vehicle constants */
#include "../../model/kernel/auv_dynamics.h"

#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF   /* clang (zig cc) contracts by default; GCC in ISO C does not */
#endif

/* src/auvftc/model/kernel/plant_rk4.c (it has no header of its own): one communication
 * step of `substeps` RK4 steps; `in` is laid out as IN_* there */
int plant_rk4(const double *veh, const double *in, int substeps, double h, int current,
              double *out);
enum { IN_X = 0, IN_TAU = 6, IN_DC = 9, IN_W = 12, IN_VC = 15, IN_SIZE = 17 };

static const char *const INTEGRATORS[] = {"rk4", "solve_ivp"};
/* dynamics.STATE_NAMES / INPUT_NAMES: the suffixes of the FMU variables */
static const char *const STATE_NAMES[] = {"x", "y", "psi", "u", "v", "r"};
static const char *const INPUT_NAMES[] = {"X", "Y", "N"};
static const char *const NED_NAMES[] = {"x", "y"};
/* AUVPlant's inline vehicle message prefix and the variables of a VehicleParams key
 * (_VEHICLE_VARIABLES, quoted as quote_variables quotes four names) */
static const char *const INLINE = "inline vehicle (inline_model = true): ";
static const char *const VAR_M = "'vehicle.M[1,1]'..'vehicle.M[3,3]'";
static const char *const VAR_D = "'vehicle.D[1,1]'..'vehicle.D[3,3]'";
/* (two names, [1] and [3], which quote_variables joins with a comma) */
static const char *const VAR_DQ = "'vehicle.D_quad[1]', 'vehicle.D_quad[3]'";

/* messages in Python's spelling: auvftc_pyfmt.h */

/* "'a', 'b'" for at most two names, else "'first'..'last'" (slave.quote_variables) */
static const char *quote_variables(const char *const *names, int n, char *out)
{
    if (n <= 2) {
        strcpy(out, "'");
        strcat(out, names[0]);
        strcat(out, "'");
        if (n == 2) {
            strcat(out, ", '");
            strcat(out, names[1]);
            strcat(out, "'");
        }
    } else {
        sprintf(out, "'%s'..'%s'", names[0], names[n - 1]);
    }
    return out;
}

/* A PlantConfig array field and the FMU variables that hold it (AUVPlant's
 * _CONFIG_VARIABLES: "<field>.<component>") */
typedef struct {
    const char *field;
    const double *v;
    int n;
    const char *const *suffixes;
} config_array;

/* AUVPlant._config_variables: the variables of a field as a message names them: the
 * entries that are not finite (or negative, for a standard deviation), else all */
static const char *config_variables(const config_array *a, char *out)
{
    char names[6][32];
    const char *all[6];
    const int is_std = strlen(a->field) > 4
                       && strcmp(a->field + strlen(a->field) - 4, "_std") == 0;
    int i, nbad = 0;
    for (i = 0; i < a->n; i++) {
        snprintf(names[i], sizeof names[i], "%s.%s", a->field, a->suffixes[i]);
        all[i] = names[i];
    }
    out[0] = '\0';
    for (i = 0; i < a->n; i++)
        if (!isfinite(a->v[i]) || (is_std && a->v[i] < 0)) {
            if (nbad++) strcat(out, ", ");
            strcat(out, "'");
            strcat(out, names[i]);
            strcat(out, "'");
        }
    return nbad ? out : quote_variables(all, a->n, out);
}

/* CPython 3.11's math.hypot(x, y) (Modules/mathmodule.c, vector_norm: the squares summed
 * exactly with Dekker's splitting, then one differential correction of the square
 * root), so that the drift force's projection (disturbances.drift_step) rounds as the
 * Python plant's. CPython 3.12 computes it another way (fma based) with the same
 * correctly rounded result in all but extremely rare cases. */
static double py_hypot(double a, double b)
{
    const double T27 = 134217729.0;   /* 2^27 + 1 */
    double vec[2], max, x, scale, oldcsum, csum = 1.0, frac1 = 0.0, frac2 = 0.0;
    double frac3 = 0.0, t, hi, lo, h;
    int max_e, i;
    vec[0] = fabs(a);
    vec[1] = fabs(b);
    max = vec[1] > vec[0] ? vec[1] : vec[0];
    if (isinf(vec[0]) || isinf(vec[1])) return INFINITY;
    if (isnan(a) || isnan(b)) return NAN;
    if (max == 0.0) return max;
    frexp(max, &max_e);
    if (max_e >= -1023) {
        scale = ldexp(1.0, -max_e);
        for (i = 0; i < 2; i++) {
            x = vec[i] * scale;
            t = x * T27;
            hi = t - (t - x);
            lo = x - hi;
            x = hi * hi;
            oldcsum = csum;
            csum += x;
            frac1 += (oldcsum - csum) + x;
            x = 2.0 * hi * lo;
            oldcsum = csum;
            csum += x;
            frac2 += (oldcsum - csum) + x;
            frac3 += lo * lo;
        }
        h = sqrt(csum - 1.0 + (frac1 + frac2 + frac3));
        x = h;
        t = x * T27;
        hi = t - (t - x);
        lo = x - hi;
        x = -hi * hi;
        oldcsum = csum;
        csum += x;
        frac1 += (oldcsum - csum) + x;
        x = -2.0 * hi * lo;
        oldcsum = csum;
        csum += x;
        frac2 += (oldcsum - csum) + x;
        x = -lo * lo;
        oldcsum = csum;
        csum += x;
        frac3 += (oldcsum - csum) + x;
        x = csum - 1.0 + (frac1 + frac2 + frac3);
        return (h + x / (2.0 * h)) / scale;
    }
    for (i = 0; i < 2; i++) {   /* subnormal max: CPython divides by max instead */
        x = vec[i] / max;
        x = x * x;
        oldcsum = csum;
        csum += x;
        frac1 += (oldcsum - csum) + x;
    }
    return max * sqrt(csum - 1.0 + frac1);
}

/* ---- the vehicle (auvftc.model.vehicle.VehicleParams) ------------------------------ */

/* The eigenvalues (ascending) of the symmetric 3x3 matrix s (row-major; only its lower
 * triangle is read, as numpy.linalg.eigvalsh reads it), by cyclic Jacobi rotations (at
 * most 64 sweeps; 3x3 converges in a handful). For the checks "positive definite" and
 * "positive semidefinite" of VehicleParams; LAPACK's rounding differs, so the values a
 * message shows may differ from numpy's in the last digits. */
static void eigvalsh3(const double *s, double *ev)
{
    static const int P[3] = {0, 0, 1}, Q[3] = {1, 2, 2};
    double a[3][3], tmp;
    int i, j, sweep, k;
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++) a[i][j] = i >= j ? s[3 * i + j] : s[3 * j + i];
    for (sweep = 0; sweep < 64; sweep++) {
        const double off = fabs(a[0][1]) + fabs(a[0][2]) + fabs(a[1][2]);
        const double diag = fabs(a[0][0]) + fabs(a[1][1]) + fabs(a[2][2]);
        if (off == 0.0 || off <= 1e-300 || (sweep > 4 && off <= 1e-18 * diag)) break;
        for (k = 0; k < 3; k++) {
            const int p = P[k], q = Q[k];
            double theta, t, c, sn, apq = a[p][q];
            int r;
            if (apq == 0.0) continue;
            theta = (a[q][q] - a[p][p]) / (2.0 * apq);
            t = fabs(theta) > 1e150 ? 0.5 / theta
                : (theta >= 0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(theta * theta + 1.0));
            c = 1.0 / sqrt(t * t + 1.0);
            sn = t * c;
            a[p][p] -= t * apq;
            a[q][q] += t * apq;
            a[p][q] = a[q][p] = 0.0;
            for (r = 0; r < 3; r++) {
                double arp, arq;
                if (r == p || r == q) continue;
                arp = a[r][p];
                arq = a[r][q];
                a[r][p] = a[p][r] = c * arp - sn * arq;
                a[r][q] = a[q][r] = sn * arp + c * arq;
            }
        }
    }
    for (i = 0; i < 3; i++) ev[i] = a[i][i];
    for (i = 0; i < 2; i++)
        for (j = 0; j < 2 - i; j++)
            if (ev[j + 1] < ev[j]) { tmp = ev[j]; ev[j] = ev[j + 1]; ev[j + 1] = tmp; }
}

/* M^-1 as numpy.linalg.inv(M) computes it, bit for bit: LAPACK dgesv with B = I as
 * OpenBLAS runs it: LU with partial pivoting (the first largest |pivot|), the column
 * below a pivot scaled by the pivot's reciprocal; then per column of B the unit lower
 * and the upper triangular solves, the diagonal applied as its reciprocal. The kernel
 * reads M^-1 (pack_vehicle), so its last bits matter. */
static void inverse3(const double *m, double *inv)
{
    double a[3][3], b[3], rdiag[3];
    int p[3] = {0, 1, 2}, i, j, k;
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++) a[i][j] = m[3 * i + j];
    for (k = 0; k < 3; k++) {
        int ip = k;
        double r;
        for (i = k + 1; i < 3; i++)
            if (fabs(a[i][k]) > fabs(a[ip][k])) ip = i;
        if (ip != k) {
            int tp = p[k];
            p[k] = p[ip];
            p[ip] = tp;
            for (j = 0; j < 3; j++) {
                double t = a[k][j];
                a[k][j] = a[ip][j];
                a[ip][j] = t;
            }
        }
        r = 1.0 / a[k][k];
        for (i = k + 1; i < 3; i++) a[i][k] *= r;
        for (i = k + 1; i < 3; i++)
            for (j = k + 1; j < 3; j++) a[i][j] -= a[i][k] * a[k][j];
    }
    for (i = 0; i < 3; i++) rdiag[i] = 1.0 / a[i][i];
    for (j = 0; j < 3; j++) {
        for (i = 0; i < 3; i++) b[i] = p[i] == j ? 1.0 : 0.0;
        for (i = 1; i < 3; i++)
            for (k = 0; k < i; k++) b[i] -= a[i][k] * b[k];
        for (i = 2; i >= 0; i--) {
            for (k = i + 1; k < 3; k++) b[i] -= a[i][k] * b[k];
            b[i] *= rdiag[i];
        }
        for (i = 0; i < 3; i++) inv[3 * i + j] = b[i];
    }
}

/* a 3x3 row-major matrix as Python's nested list */
static const char *repr_matrix(const double *m, char *out)
{
    char row[120];
    int i;
    strcpy(out, "[");
    for (i = 0; i < 3; i++) {
        if (i) strcat(out, ", ");
        strcat(out, auvftc_repr_list(m + 3 * i, 3, row));
    }
    return strcat(out, "]");
}

/* AUVPlant._vehicle (inline model: the masses must be positive), then
 * VehicleParams.__post_init__, in that order, keys named as the FMU variables */
static int check_vehicle(const auvftc_vehicle *v, auvftc_err *err)
{
    static const int diag[3] = {0, 4, 8};
    char a[40], big[400], big2[400];
    double ev[3], sym[9];
    double mmax = 1.0, tol;
    int i, j;
    for (i = 0; i < 3; i++)
        if (!(v->M[diag[i]] > 0))
            return auvftc_fail(err, "parameter 'vehicle.M[%d,%d]' = %s: a mass or inertia "
                               "must be positive", i + 1, i + 1, auvftc_repr_real(v->M[diag[i]], a));
    for (i = 0; i < 9; i++)
        if (!isfinite(v->M[i]))
            return auvftc_fail(err, "%s%s must be a finite 3x3 matrix", INLINE, VAR_M);
    if (v->M[1] != 0 || v->M[2] != 0 || v->M[3] != 0 || v->M[6] != 0)
        return auvftc_fail(err, "%s%s must have the 3-DOF structure "
                           "[[m11,0,0],[0,m22,m23],[0,m23,m33]] (surge decoupled)", INLINE,
                           VAR_M);
    /* np.allclose(M, M.T, rtol=0, atol=1e-12 max(1, max|M|)) */
    for (i = 0; i < 9; i++)
        if (fabs(v->M[i]) > mmax) mmax = fabs(v->M[i]);
    tol = 1e-12 * mmax;
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++)
            if (!(fabs(v->M[3 * i + j] - v->M[3 * j + i]) <= tol))
                return auvftc_fail(err, "%s%s must be symmetric, got %s", INLINE, VAR_M,
                                   repr_matrix(v->M, big));
    eigvalsh3(v->M, ev);
    if (ev[0] <= 0)
        return auvftc_fail(err, "%s%s must be positive definite (eigenvalues %s)", INLINE,
                           VAR_M, auvftc_repr_list(ev, 3, big));
    for (i = 0; i < 9; i++)
        if (!isfinite(v->D_lin[i]))
            return auvftc_fail(err, "%s%s must be a finite 3x3 matrix", INLINE, VAR_D);
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++)
            sym[3 * i + j] = 0.5 * (v->D_lin[3 * i + j] + v->D_lin[3 * j + i]);
    eigvalsh3(sym, ev);
    if (ev[0] < 0)
        return auvftc_fail(err, "%s%s must be dissipative (symmetric part positive "
                           "semidefinite)", INLINE, VAR_D);
    for (i = 0; i < 3; i++)
        if (!isfinite(v->D_quad[i]) || v->D_quad[i] < 0)
            return auvftc_fail(err, "%s%s must be 3 finite non-negative values", INLINE,
                               VAR_DQ);
    for (i = 0; i < 3; i++)
        if (!(v->tau_min[i] < v->tau_max[i]))
            return auvftc_fail(err, "%s'tau_min' < 'tau_max' required elementwise, got %s "
                               "and %s", INLINE, auvftc_repr_list(v->tau_min, 3, big),
                               auvftc_repr_list(v->tau_max, 3, big2));
    if (!(v->r_max > 0 && v->psi_max > 0))
        return auvftc_fail(err, "%s'r_max' and 'psi_max' must be positive", INLINE);
    return 0;
}

/* kernel.pack_vehicle: m11, m22, m23, M^-1 (row-major), D_lin (row-major), D_quad */
static void pack_vehicle(const auvftc_vehicle *v, double *k)
{
    int i;
    k[V_M11] = v->M[0];
    k[V_M22] = v->M[4];
    k[V_M23] = v->M[5];
    inverse3(v->M, k + V_MI);
    for (i = 0; i < 9; i++) k[V_DL + i] = v->D_lin[i];
    for (i = 0; i < 3; i++) k[V_DQ + i] = v->D_quad[i];
}

/* ---- the configuration (PlantConfig.__post_init__ as AUVPlant.configure reports it) - */

void auvftc_plant_default_config(auvftc_plant_config *cfg)
{
    static const double meas_std[6] = {5e-2, 5e-2, 5e-2, 1e-2, 1e-2, 1e-2};
    int i;
    memset(cfg, 0, sizeof *cfg);
    cfg->x0[2] = 3.141592653589793 / 15;     /* X0_THESIS: math.pi / 15 */
    for (i = 0; i < 6; i++) cfg->meas_std[i] = meas_std[i];
    cfg->meas_noise = 1;
    cfg->drift_sigma = 0.0;
    cfg->drift_bound = 50.0;
    cfg->seed = 0;
    cfg->integrator = AUVFTC_INTEGRATOR_RK4;
    cfg->max_step = 0.01;
    cfg->rtol = 1e-10;
    cfg->atol = 1e-12;
    cfg->max_substeps = AUVFTC_PLANT_MAX_SUBSTEPS;
}

int auvftc_plant_integrator_from_string(const char *value, int *out, auvftc_err *err)
{
    return auvftc_check_choice(value, "integrator", INTEGRATORS, 2, out, err);
}

static int check_config(const auvftc_plant_config *c, auvftc_err *err)
{
    const config_array arrays[5] = {{"x0", c->x0, 6, STATE_NAMES},
                                    {"meas_std", c->meas_std, 6, STATE_NAMES},
                                    {"drift0", c->drift0, 2, NED_NAMES},
                                    {"current", c->current, 2, NED_NAMES},
                                    {"process_std", c->process_std, 3, INPUT_NAMES}};
    char names[200], names2[200], list[240], a[40];
    int i, k, ignored;
    /* the slave's check (exit_initialization_mode), before configure */
    if (c->max_substeps < 1)
        return auvftc_fail(err, "parameter 'max_substeps' must be an integer >= 1, got %d",
                           (int)c->max_substeps);
    if (c->integrator < 0 || c->integrator > 1) {   /* a host that bypassed the mapping */
        char got[24];
        snprintf(got, sizeof got, "%d", c->integrator);
        return auvftc_check_choice(got, "integrator", INTEGRATORS, 2, &ignored, err);
    }
    for (k = 0; k < 5; k++)                          /* config.as_array */
        for (i = 0; i < arrays[k].n; i++)
            if (!isfinite(arrays[k].v[i]))
                return auvftc_fail(err, "%s must be finite, got %s",
                                   config_variables(&arrays[k], names),
                                   auvftc_repr_list(arrays[k].v, arrays[k].n, list));
    for (i = 0; i < 6; i++)
        if (c->meas_std[i] < 0 || (i < 3 && c->process_std[i] < 0))
            return auvftc_fail(err, "%s and %s must be non-negative",
                               config_variables(&arrays[1], names),
                               config_variables(&arrays[4], names2));
    if (auvftc_as_float(c->drift_sigma, "drift_sigma", 0.0, INFINITY, 0, 0, 0, err)) return -1;
    if (auvftc_as_float(c->drift_bound, "drift_bound", 0.0, INFINITY, 0, 0, 0, err)) return -1;
    if (py_hypot(c->drift0[0], c->drift0[1]) > c->drift_bound)
        return auvftc_fail(err, "%s %s exceeds 'drift_bound' %s",
                           config_variables(&arrays[2], names), auvftc_repr_list(c->drift0, 2, list),
                           auvftc_repr_real(c->drift_bound, a));
    if (auvftc_as_float(c->max_step, "max_step", 0.0, INFINITY, 1, 0, 0, err)) return -1;
    if (auvftc_as_float(c->rtol, "rtol", 0.0, INFINITY, 1, 0, 0, err)) return -1;
    if (auvftc_as_float(c->atol, "atol", 0.0, INFINITY, 1, 0, 0, err)) return -1;
    return 0;
}

/* aiding.AidingConfig's fields in its order, with the range its __post_init__ gives
 * as_float: [0, inf], (0, inf], [0, 1] or any finite value (INFINITY is set at run time:
 * not every C compiler takes it in a static initialiser) */
enum { NON_NEGATIVE, POSITIVE, RATE, FINITE };
static const struct {
    const char *name;
    size_t offset;
    int range;
} AIDING_FIELDS[] = {
    {"fix_period_s", offsetof(auvftc_aiding_config, fix_period_s), POSITIVE},
    {"fix_std", offsetof(auvftc_aiding_config, fix_std), NON_NEGATIVE},
    {"fix_latency_s", offsetof(auvftc_aiding_config, fix_latency_s), NON_NEGATIVE},
    {"fix_outlier_rate", offsetof(auvftc_aiding_config, fix_outlier_rate), RATE},
    {"fix_outlier_size", offsetof(auvftc_aiding_config, fix_outlier_size), NON_NEGATIVE},
    {"fix_dropout_rate", offsetof(auvftc_aiding_config, fix_dropout_rate), RATE},
    {"heading2_std", offsetof(auvftc_aiding_config, heading2_std), NON_NEGATIVE},
    {"heading2_rw", offsetof(auvftc_aiding_config, heading2_rw), NON_NEGATIVE},
    {"heading2_bias0", offsetof(auvftc_aiding_config, heading2_bias0), FINITE},
};

void auvftc_aiding_default_config(auvftc_aiding_config *cfg)
{
    cfg->enabled = 0;
    cfg->fix_period_s = 1.0;
    cfg->fix_std = 0.3;
    cfg->fix_latency_s = 0.5;
    cfg->fix_outlier_rate = 0.0;
    cfg->fix_outlier_size = 5.0;
    cfg->fix_dropout_rate = 0.0;
    cfg->heading2_std = 0.002;
    cfg->heading2_rw = 1e-4;
    cfg->heading2_bias0 = 0.0;
}

/* PlantConfig's aiding checks (AidingConfig.__post_init__, after every other field:
 * whether aiding is on or not), then, aiding on, the capacity of the queue of fixes in
 * flight (plant_core.h, AUVFTC_AIDING_MAX_PENDING) */
static int check_aiding(const auvftc_aiding_config *c, auvftc_err *err)
{
    char a[40], b[40];
    size_t k;
    for (k = 0; k < sizeof AIDING_FIELDS / sizeof AIDING_FIELDS[0]; k++) {
        const int range = AIDING_FIELDS[k].range;
        const double v = *(const double *)((const char *)c + AIDING_FIELDS[k].offset);
        if (auvftc_as_float(v, AIDING_FIELDS[k].name, range == FINITE ? -INFINITY : 0.0,
                            range == RATE ? 1.0 : INFINITY, range == POSITIVE, 0, 0, err))
            return -1;
    }
    if (c->enabled && c->fix_latency_s > AUVFTC_AIDING_MAX_LATENCY_PERIODS * c->fix_period_s)
        return auvftc_fail(err, "'fix_latency_s' = %s s is more than %d times 'fix_period_s' "
                           "= %s s: the C plant core holds at most %d acoustic fixes in "
                           "flight (the Python FMU takes it)", auvftc_repr_real(c->fix_latency_s, a),
                           AUVFTC_AIDING_MAX_LATENCY_PERIODS,
                           auvftc_repr_real(c->fix_period_s, b), AUVFTC_AIDING_MAX_PENDING);
    return 0;
}

/* ---- the disturbances (auvftc.model.disturbances) ---------------------------------- */

/* disturbances.streams: SeedSequence(seed).spawn(3), children "measurement", "drift",
 * "process" (STREAMS order): entropy [seed], spawn keys [0], [1], [2] */
static void seed_streams(auvftc_plant *p)
{
    const uint32_t entropy = p->cfg.seed;
    uint32_t key;
    key = 0;
    auvftc_rng_seed(&p->rng_measurement, &entropy, 1, &key, 1);
    key = 1;
    auvftc_rng_seed(&p->rng_drift, &entropy, 1, &key, 1);
    key = 2;
    auvftc_rng_seed(&p->rng_process, &entropy, 1, &key, 1);
}

/* disturbances.process_force: w = standard_normal(3) * std */
static void process_force(const double *std, auvftc_rng *rng, double *w)
{
    int i;
    for (i = 0; i < 3; i++) w[i] = auvftc_rng_normal(rng) * std[i];
}

/* Plant._measure / disturbances.measurement: y = x + standard_normal(6) * std, with
 * std = 0 when meas_noise is off (the six draws are taken anyway) */
static void measure(const auvftc_plant_config *c, const double *x, auvftc_rng *rng,
                    double *y)
{
    int i;
    for (i = 0; i < 6; i++) {
        const double std = c->meas_noise ? c->meas_std[i] : 0.0;
        y[i] = x[i] + auvftc_rng_normal(rng) * std;
    }
}

/* disturbances.drift_step: the bounded random walk of the NED drift force over h (two
 * normals always drawn, so the stream stays aligned across settings) */
static void drift_step(const double *d_c, double sigma, double bound, double h,
                       auvftc_rng *rng, double *out)
{
    const double k = sigma * sqrt(h);
    const double inc0 = auvftc_rng_normal(rng) * k;
    const double inc1 = auvftc_rng_normal(rng) * k;
    double mag;
    out[0] = d_c[0] + inc0;
    out[1] = d_c[1] + inc1;
    out[2] = 0.0;
    mag = py_hypot(out[0], out[1]);
    if (mag > bound) {
        const double s = bound / mag;
        out[0] *= s;
        out[1] *= s;
    }
}

/* ---- the aiding sensors (auvftc.model.aiding.AidingSuite) -------------------------- */

/* aiding.aiding_streams: SeedSequence(seed, spawn_key=(3,)) "fix" and (4,) "heading2",
 * the children 3 and 4 the plant's SeedSequence(seed).spawn(3) never makes */
static void aiding_seed(auvftc_aiding *a, uint32_t seed)
{
    uint32_t key = 3;
    auvftc_rng_seed(&a->rng_fix, &seed, 1, &key, 1);
    key = 4;
    auvftc_rng_seed(&a->rng_heading2, &seed, 1, &key, 1);
}

/* AidingSuite._after: the index of the first ping not yet due at t (> next_ping); the
 * pings a long step passed over are skipped. -1 (NumericalError) past 2^52 pings. */
static int aiding_after(const auvftc_aiding *a, const auvftc_aiding_config *c, double t,
                        int64_t *out, auvftc_err *err)
{
    const double period = c->fix_period_s;
    const double q = (t + AUVFTC_FIX_TIME_TOLERANCE) / period;
    char ps[40], ts[40];
    int64_t n;
    if (!(q < 4503599627370496.0))   /* 2^52 */
        return auvftc_fail(err, "'fix_period_s' = %s s is too small for t = %s s (more than "
                           "2^52 pings)", auvftc_repr_real(period, ps),
                           auvftc_repr_real(t, ts));
    n = (int64_t)floor(q) + 1;
    /* q is rounded: the first ping not due is n or one either side of it */
    if ((double)(n - 1) * period - AUVFTC_FIX_TIME_TOLERANCE > t)
        n -= 1;
    else if ((double)n * period - AUVFTC_FIX_TIME_TOLERANCE <= t)
        n += 1;
    *out = n > a->next_ping + 1 ? n : a->next_ping + 1;
    return 0;
}

/* AidingSuite._ping: the fix of the ping taken at t for x, fix = (t_due, t, fix_x, fix_y);
 * 0 if it is lost. Always the same six draws of "fix": two normals (noise x, y), a
 * uniform (dropout), a uniform (outlier hit), two uniforms (signs). */
static int aiding_ping(auvftc_aiding *a, const auvftc_aiding_config *c, double t,
                       const double *x, double *fix)
{
    double n1, n2, o1 = 0.0, o2 = 0.0, s1, s2;
    int lost, hit;
    n1 = auvftc_rng_normal(&a->rng_fix);
    n2 = auvftc_rng_normal(&a->rng_fix);
    lost = auvftc_rng_next_double(&a->rng_fix) < c->fix_dropout_rate;
    hit = auvftc_rng_next_double(&a->rng_fix) < c->fix_outlier_rate;
    s1 = auvftc_rng_next_double(&a->rng_fix);
    s2 = auvftc_rng_next_double(&a->rng_fix);
    if (hit) {
        o1 = s1 < 0.5 ? c->fix_outlier_size : -c->fix_outlier_size;
        o2 = s2 < 0.5 ? c->fix_outlier_size : -c->fix_outlier_size;
    }
    if (lost) return 0;
    fix[0] = t + c->fix_latency_s;
    fix[1] = t;
    fix[2] = x[0] + c->fix_std * n1 + o1;
    fix[3] = x[1] + c->fix_std * n2 + o2;
    return 1;
}

/* AidingSuite.measure: the sample at the communication point t for the true state x: the
 * ping due at t (if any) taken, the fixes due at t delivered (the newest; older ones due
 * with it are lost), heading2 drawn. -1 (NumericalError) for a non-finite value or an
 * impossible ping schedule; the caller then drops `a` (it works on a copy). */
static int aiding_measure(auvftc_aiding *a, const auvftc_aiding_config *c, double t,
                          const double *x, auvftc_err *err)
{
    const double tol = AUVFTC_FIX_TIME_TOLERANCE;
    double fix[4], heading2;
    char ts[40];
    int64_t i, kept, newest = -1;
    int taken = 0;
    if (t >= (double)a->next_ping * c->fix_period_s - tol) {
        int64_t next_ping = 0;
        if (aiding_after(a, c, t, &next_ping, err)) return -1;   /* before the draws */
        taken = aiding_ping(a, c, t, x, fix);
        a->next_ping = next_ping;
    }
    heading2 = x[2] + a->bias + c->heading2_std * auvftc_rng_normal(&a->rng_heading2);
    if (!isfinite(heading2) || (taken && !(isfinite(fix[2]) && isfinite(fix[3]))))
        return auvftc_fail(err, "an aiding measurement became non-finite at t = %s s (check "
                           "'fix_std', 'fix_outlier_size', 'heading2_std')",
                           auvftc_repr_real(t, ts));
    if (taken) {
        /* never full: check_aiding bounds the latency in periods (plant_core.h) */
        if (a->n_pending >= AUVFTC_AIDING_MAX_PENDING)
            return auvftc_fail(err, "more than %d acoustic fixes in flight at t = %s s",
                               AUVFTC_AIDING_MAX_PENDING, auvftc_repr_real(t, ts));
        memcpy(a->pending[a->n_pending++], fix, sizeof fix);
    }
    /* pending is oldest first: the newest due fix is delivered, the older due ones lost */
    for (i = 0; i < a->n_pending; i++)
        if (t >= a->pending[i][0] - tol) newest = i;
    a->fix_valid = newest >= 0;
    if (newest >= 0) {
        a->last[0] = a->pending[newest][2];
        a->last[1] = a->pending[newest][3];
        a->last[2] = a->pending[newest][1];
        for (i = 0, kept = 0; i < a->n_pending; i++)
            if (t < a->pending[i][0] - tol) {
                if (kept != i) memcpy(a->pending[kept], a->pending[i], sizeof a->pending[i]);
                kept++;
            }
        a->n_pending = kept;
    }
    a->heading2 = heading2;
    return 0;
}

/* AidingSuite.advance: the bias random walk over a step of h, b += rw sqrt(h) n' (one
 * normal of "heading2", also when rw is 0). -1 (NumericalError) if b is not finite. */
static int aiding_advance(auvftc_aiding *a, const auvftc_aiding_config *c, double h,
                          auvftc_err *err)
{
    char hs[40];
    const double bias = a->bias + auvftc_rng_normal(&a->rng_heading2)
                                  * (c->heading2_rw * sqrt(h));
    if (!isfinite(bias))
        return auvftc_fail(err, "the heading2 bias became non-finite over a step of %s s "
                           "(check 'heading2_rw')", auvftc_repr_real(h, hs));
    a->bias = bias;
    return 0;
}

/* AidingSuite.reset: restarted from the seed (ping 0 due at t = 0, nothing in flight,
 * the bias heading2_bias0, no fix held), then the sample at t for x; off, all zero */
static int aiding_reset(auvftc_plant *p, auvftc_err *err)
{
    auvftc_aiding *a = &p->aiding;
    memset(a, 0, sizeof *a);
    if (!p->aiding_cfg.enabled) return 0;
    aiding_seed(a, p->cfg.seed);
    a->bias = p->aiding_cfg.heading2_bias0;
    return aiding_measure(a, &p->aiding_cfg, p->t, p->x, err);
}

/* ---- solve_ivp (scipy's DOP853) -----------------------------------------------------
 *
 * Plant._solve_ivp: scipy.integrate.DOP853 over [0, h] with tau, d_c and w held, stepped
 * as scipy steps it (scipy/integrate/_ivp/rk.py: RungeKutta._step_impl, rk_step,
 * DOP853._estimate_error_norm; common.py: select_initial_step, norm, validate_tol), at
 * most max_substeps steps. Not bit for bit: numpy evaluates the stage sums and norms with
 * BLAS (its own summation order, fused multiply-adds), this code in index order; the
 * step-size decisions are the same unless an error norm falls within rounding of a
 * threshold, and the states agree to about 1e-12 relative (tests: 1e-9 over 60 s). */

/* scipy.integrate._ivp.dop853_coefficients (Hairer's DOP853) as scipy evaluates them,
 * written as exact hexadecimal doubles: A (12 x 12, lower triangle), B (12), E3 and E5
 * (13: the last weighs f at the new point). The nodes C are not needed: the plant's
 * right-hand side does not depend on t (zero-order hold). */
static const double DOP_A[12][12] = {
    {0.0},
    {0x1.aee6838dae63ap-5},
    {0x1.432ce2aa42cacp-6, 0x1.e4c353ff64302p-5},
    {0x1.e4c353ff64302p-6, 0.0, 0x1.6b927eff8b241p-4},
    {0x1.ee50d7ecde9fap-3, 0.0, -0x1.c4e3ab5ad1507p-1,
     0x1.d983d7ac79ef5p-1},
    {0x1.2f684bda12f68p-5, 0.0, 0.0,
     0x1.5ddb63bdb6d36p-3, 0x1.00f533f66f19ap-3},
    {0x1.3000000000000p-5, 0.0, 0.0,
     0x1.5cad30f3347edp-3, 0x1.ed4b3c332e04dp-5, -0x1.2000000000000p-6},
    {0x1.2fdb8fee78792p-5, 0.0, 0.0,
     0x1.5cf23f6595d72p-3, 0x1.b758640dea698p-4, -0x1.f5fcc20fcd32fp-7,
     0x1.0f1d92efb0b71p-7},
    {0x1.3f8b78b985813p-1, 0.0, 0.0,
     -0x1.ae31bacc6bc8ap+1, -0x1.bc873f08e11f9p-1, 0x1.b9793d88d1855p+4,
     0x1.42770f892ad69p+4, -0x1.5beb4865c42f9p+5},
    {0x1.e9205e321b655p-2, 0.0, 0.0,
     -0x1.3e7a8a34bd27fp+1, -0x1.2e3a9968c93c8p-1, 0x1.53ae4a6d655eep+4,
     0x1.e8ef7b5f258b8p+3, -0x1.0a4e418d711b9p+5, -0x1.4d1b3d9b4a876p-6},
    {-0x1.dfd121f1d399bp-1, 0.0, 0.0,
     0x1.4bed869fb0b9dp+2, 0x1.1768702792ea9p+0, -0x1.04cb0e2110c1cp+3,
     -0x1.2852305e975a8p+4, 0x1.6bd4f06cb863ap+4, 0x1.3f2e777cf109dp+1,
     -0x1.85fc60d2b572cp+1},
    {0x1.22fbd3b09fcdcp+1, 0.0, 0.0,
     -0x1.511a963cafe55p+3, -0x1.001c935ac72acp+1, -0x1.1f57c8eff3006p+4,
     0x1.bf2ea18b58a01p+4, -0x1.6df3a7d1cec13p+1, -0x1.1bee71a9f33a9p+3,
     0x1.8b89c42c81861p+3, 0x1.496ac6253e202p-1},
};
static const double DOP_B[12] = {
    0x1.bcc6368d1177cp-5, 0.0, 0.0,
    0.0, 0.0, 0x1.1cd1ed2ad5ae2p+2,
    0x1.e43a845d5ab9fp+0, -0x1.7346ecf96af43p+2, 0x1.3ea1df2f0eb98p-2,
    -0x1.37a028f43b002p-3, 0x1.9c657697fe72dp-3, 0x1.6e44f50ab6bc2p-5,
};
static const double DOP_E3[13] = {
    -0x1.84b641fbfa1f1p-3, 0.0, 0.0,
    0.0, 0.0, 0x1.1cd1ed2ad5ae2p+2,
    0x1.e43a845d5ab9fp+0, -0x1.7346ecf96af43p+2, -0x1.b0d3a26abb716p-2,
    -0x1.37a028f43b002p-3, 0x1.9c657697fe72dp-3, 0x1.732080ac040edp-6,
    0.0,
};
static const double DOP_E5[13] = {
    0x1.adeaea1607e1ap-7, 0.0, 0.0,
    0.0, 0.0, -0x1.39a3da55ab5c3p+0,
    -0x1.fba83bede8a72p-2, 0x1.aa149f7eda509p+0, -0x1.66bc9b10e7e71p-2,
    0x1.56330d0783989p-2, 0x1.4f8eb54a31435p-4, -0x1.6e44f50ab6bc2p-6,
    0.0,
};

/* the right-hand side the plant integrates (Plant._solve_ivp's fun): dynamics.f with
 * gamma = 1 (dynamics._forces, then _xdot), or dynamics.f_current with the current */
typedef struct {
    const double *veh, *tau, *dc, *w, *vc;
    int current;
} rhs_args;

static void f_body(const rhs_args *a, const double *x, double *out)
{
    const double c = cos(x[2]), s = sin(x[2]);
    const double f1 = 1.0 * a->tau[0] + c * a->dc[0] + s * a->dc[1] + a->w[0];
    const double f2 = 1.0 * a->tau[1] - s * a->dc[0] + c * a->dc[1] + a->w[1];
    const double f3 = 1.0 * a->tau[2] + a->dc[2] + a->w[2];
    auv_xdot(a->veh, x, f1, f2, f3, out);
}

static void rhs(const rhs_args *a, const double *x, double *out)
{
    double c, s, u_c, v_c, xr[6];
    int i;
    if (!a->current) {
        f_body(a, x, out);
        return;
    }
    c = cos(x[2]);
    s = sin(x[2]);
    u_c = c * a->vc[0] + s * a->vc[1];
    v_c = -s * a->vc[0] + c * a->vc[1];
    for (i = 0; i < 6; i++) xr[i] = x[i];
    xr[3] -= u_c;
    xr[4] -= v_c;
    f_body(a, xr, out);
    out[0] += a->vc[0];
    out[1] += a->vc[1];
    out[3] += x[5] * v_c;
    out[4] -= x[5] * u_c;
}

/* common.norm: the RMS norm of 6 values (np.linalg.norm(x) / 6 ** 0.5) */
static double rms6(const double *x)
{
    double sq = 0.0;
    int i;
    for (i = 0; i < 6; i++) sq += x[i] * x[i];
    return sqrt(sq) / pow(6.0, 0.5);
}

static double min2(double a, double b) { return b < a ? b : a; }   /* Python's min */
static double max2(double a, double b) { return b > a ? b : a; }   /* Python's max */

/* common.select_initial_step for t0 = 0, t_bound = h, max_step = inf, direction 1,
 * order = DOP853.error_estimator_order = 7 */
static double initial_step(const rhs_args *a, const double *y0, const double *f0, double h,
                           double rtol, double atol)
{
    double scale[6], v[6], y1[6], f1[6], d0, d1, d2, h0, h1;
    int i;
    for (i = 0; i < 6; i++) {
        scale[i] = atol + fabs(y0[i]) * rtol;
        v[i] = y0[i] / scale[i];
    }
    d0 = rms6(v);
    for (i = 0; i < 6; i++) v[i] = f0[i] / scale[i];
    d1 = rms6(v);
    h0 = (d0 < 1e-5 || d1 < 1e-5) ? 1e-6 : 0.01 * d0 / d1;
    h0 = min2(h0, h);
    for (i = 0; i < 6; i++) y1[i] = y0[i] + h0 * 1.0 * f0[i];
    rhs(a, y1, f1);
    for (i = 0; i < 6; i++) v[i] = (f1[i] - f0[i]) / scale[i];
    d2 = rms6(v) / h0;
    if (d1 <= 1e-15 && d2 <= 1e-15)
        h1 = max2(1e-6, h0 * 1e-3);
    else
        h1 = pow(0.01 / max2(d1, d2), 1.0 / (7 + 1));
    return min2(min2(min2(100 * h0, h1), h), INFINITY);
}

/* rk.rk_step of DOP853 (12 stages) from (t, y) with f = f(y) over hh: y_new, and K (13
 * rows: the stages and f(y_new)) */
static void rk_step(const rhs_args *a, const double *y, const double *f, double hh,
                    double K[13][6], double *y_new)
{
    double ys[6];
    int s, i, j;
    for (j = 0; j < 6; j++) K[0][j] = f[j];
    for (s = 1; s < 12; s++) {
        for (j = 0; j < 6; j++) {
            double dy = 0.0;
            for (i = 0; i < s; i++) dy += K[i][j] * DOP_A[s][i];
            ys[j] = y[j] + dy * hh;
        }
        rhs(a, ys, K[s]);
    }
    for (j = 0; j < 6; j++) {
        double acc = 0.0;
        for (i = 0; i < 12; i++) acc += K[i][j] * DOP_B[i];
        y_new[j] = y[j] + hh * acc;
    }
    rhs(a, y_new, K[12]);
}

/* DOP853._estimate_error_norm */
static double error_norm(double K[13][6], double hh, const double *scale)
{
    double e5 = 0.0, e3 = 0.0, n5, n3, denom;
    int i, j;
    for (j = 0; j < 6; j++) {
        double s5 = 0.0, s3 = 0.0;
        for (i = 0; i < 13; i++) {
            s5 += K[i][j] * DOP_E5[i];
            s3 += K[i][j] * DOP_E3[i];
        }
        s5 /= scale[j];
        s3 /= scale[j];
        e5 += s5 * s5;
        e3 += s3 * s3;
    }
    n5 = sqrt(e5);          /* np.linalg.norm(err5) ** 2 */
    n5 = n5 * n5;
    n3 = sqrt(e3);
    n3 = n3 * n3;
    if (n5 == 0 && n3 == 0) return 0.0;
    denom = n5 + 0.01 * n3;
    return fabs(hh) * n5 / sqrt(denom * 6);
}

/* one DOP853 step (RungeKutta._step_impl with max_step = inf, direction 1) from *t to
 * at most t_bound; 0, or -1 when the step size fell below the spacing of numbers (scipy's
 * TOO_SMALL_STEP). Every rejection multiplies the step by at most 0.9 (SAFETY), so the
 * retries end within a few thousand, when the step is below min_step. */
static int dop_step(const rhs_args *a, double *t, double *y, double *f, double *h_abs_io,
                    double t_bound, double rtol, double atol)
{
    const double SAFETY = 0.9, MIN_FACTOR = 0.2, MAX_FACTOR = 10.0, EXPONENT = -1.0 / 8;
    const double min_step = 10 * fabs(nextafter(*t, INFINITY) - *t);
    double h_abs = *h_abs_io, hh, t_new, y_new[6], scale[6], K[13][6], en, factor;
    int rejected = 0, j;
    if (h_abs < min_step) h_abs = min_step;   /* (h_abs > max_step = inf never) */
    for (;;) {
        if (h_abs < min_step) return -1;
        hh = h_abs;
        t_new = *t + hh;
        if (t_new - t_bound > 0) t_new = t_bound;
        hh = t_new - *t;
        h_abs = fabs(hh);
        rk_step(a, y, f, hh, K, y_new);
        for (j = 0; j < 6; j++)
            scale[j] = atol + max2(fabs(y[j]), fabs(y_new[j])) * rtol;
        en = error_norm(K, hh, scale);
        if (en < 1) {
            factor = en == 0 ? MAX_FACTOR : min2(MAX_FACTOR, SAFETY * pow(en, EXPONENT));
            if (rejected) factor = min2(1, factor);
            h_abs *= factor;
            break;
        }
        /* np.maximum semantics are not needed: Python's max(0.2, nan) is 0.2 */
        h_abs *= max2(MIN_FACTOR, SAFETY * pow(en, EXPONENT));
        rejected = 1;
    }
    *t = t_new;
    for (j = 0; j < 6; j++) {
        y[j] = y_new[j];
        f[j] = K[12][j];
    }
    *h_abs_io = h_abs;
    return 0;
}

static int integrate_dop853(const auvftc_plant *p, const double *tau, double h, double *x,
                            auvftc_err *err)
{
    const auvftc_plant_config *c = &p->cfg;
    /* common.validate_tol: rtol below 100 eps is raised to it (scipy warns) */
    const double rtol = max2(c->rtol, 100 * 2.220446049250313e-16), atol = c->atol;
    rhs_args a;
    double t = 0.0, y[6], f[6], h_abs;
    char ts[40], hs[40], ws[40], list[160];
    int32_t steps = 0;
    int i;
    a.veh = p->veh;
    a.tau = tau;
    a.dc = p->d_c;
    a.w = p->w;
    a.vc = c->current;
    a.current = c->current[0] != 0.0 || c->current[1] != 0.0;
    for (i = 0; i < 6; i++) y[i] = p->x[i];
    rhs(&a, y, f);
    h_abs = initial_step(&a, y, f, h, rtol, atol);
    /* OdeSolver.step: running until t reaches t_bound = h */
    while (t != h) {
        if (steps >= c->max_substeps)
            return auvftc_fail(err, "solve_ivp (DOP853) from t = %s s over %s s took "
                               "'max_substeps' = %d steps and reached only t + %s s: refused "
                               "(use shorter communication steps, or raise 'max_substeps', "
                               "'rtol' or 'atol')", auvftc_repr_real(p->t, ts), auvftc_repr_real(h, hs),
                               (int)c->max_substeps, auvftc_repr_real(t, ws));
        if (dop_step(&a, &t, y, f, &h_abs, h, rtol, atol))
            return auvftc_fail(err, "solve_ivp (DOP853) from t = %s s over %s s did not "
                               "advance to t + h: Required step size is less than spacing "
                               "between numbers. (tau = %s)", auvftc_repr_real(p->t, ts),
                               auvftc_repr_real(h, hs), auvftc_repr_list(tau, 3, list));
        steps++;
        if (t - h >= 0) break;
    }
    for (i = 0; i < 6; i++) x[i] = y[i];
    return 0;
}

/* ---- the plant (auvftc.model.plant.Plant) ------------------------------------------ */

/* Plant.reset on p (its aiding sample may fail: -1, p half reset; callers work on a copy) */
static int plant_reset(auvftc_plant *p, auvftc_err *err)
{
    int i;
    seed_streams(p);
    p->t = 0.0;
    for (i = 0; i < 6; i++) p->x[i] = p->cfg.x0[i];
    p->d_c[0] = p->cfg.drift0[0];
    p->d_c[1] = p->cfg.drift0[1];
    p->d_c[2] = 0.0;
    process_force(p->cfg.process_std, &p->rng_process, p->w);
    measure(&p->cfg, p->x, &p->rng_measurement, p->y);
    /* after everything else, from its own streams (Plant.reset) */
    return aiding_reset(p, err);
}

int auvftc_plant_init_aided(auvftc_plant *plant, const auvftc_plant_config *cfg,
                            const auvftc_aiding_config *aiding,
                            const auvftc_vehicle *vehicle, auvftc_err *err)
{
    auvftc_plant next;
    auvftc_aiding_config off;
    if (aiding == NULL) {
        auvftc_aiding_default_config(&off);
        aiding = &off;
    }
    /* PlantConfig checks its aiding fields after the others, before the vehicle */
    if (check_config(cfg, err)) return -1;
    if (check_aiding(aiding, err)) return -1;
    if (check_vehicle(vehicle, err)) return -1;
    memset(&next, 0, sizeof next);
    next.cfg = *cfg;
    next.aiding_cfg = *aiding;
    next.aiding_cfg.enabled = aiding->enabled != 0;
    next.vehicle = *vehicle;
    pack_vehicle(vehicle, next.veh);
    if (plant_reset(&next, err)) return AUVFTC_PLANT_NUMERICAL;
    *plant = next;
    return 0;
}

int auvftc_plant_init(auvftc_plant *plant, const auvftc_plant_config *cfg,
                      const auvftc_vehicle *vehicle, auvftc_err *err)
{
    return auvftc_plant_init_aided(plant, cfg, NULL, vehicle, err);
}

void auvftc_plant_reset(auvftc_plant *p)
{
    auvftc_err ignored;
    /* the reset's draws are those of the init that succeeded: this cannot fail */
    (void)plant_reset(p, &ignored);
}

/* Plant._integrate for rk4: the substep count exactly as plant.py computes it, then the
 * compiled kernel (plant_rk4.c) with or without the current (current.any()) */
static int integrate_rk4(const auvftc_plant *p, const double *tau, double h, double *x,
                         auvftc_err *err)
{
    const auvftc_plant_config *c = &p->cfg;
    const double n = h / c->max_step;
    double in[IN_SIZE], ceil_n;
    int i, substeps, current;
    if (!(n - 1e-9 <= (double)c->max_substeps)) {   /* also catches an overflow to inf */
        /* plant.py: the count as an integer below 1e15, else f"{n:.3g}" (also inf) */
        char hs[40], ms[40], cs[40];
        if (n < 1e15) {
            snprintf(cs, sizeof cs, "%.0f", ceil(n - 1e-9));
        } else {
            char *q;
            snprintf(cs, sizeof cs, "%.3g", n);
            for (q = cs; *q; q++)   /* Python's '.' whatever the C locale's point */
                if (!((*q >= '0' && *q <= '9') || (*q >= 'a' && *q <= 'z') || *q == '+'
                      || *q == '-'))
                    *q = '.';
        }
        return auvftc_fail(err, "a step of %s s needs %s RK4 steps of at most 'max_step' = "
                           "%s s, more than 'max_substeps' = %d: refused (use shorter "
                           "communication steps, or raise 'max_step' or 'max_substeps')",
                           auvftc_repr_real(h, hs), cs, auvftc_repr_real(c->max_step, ms),
                           (int)c->max_substeps);
    }
    ceil_n = ceil(n - 1e-9);
    substeps = ceil_n < 1.0 ? 1 : (int)ceil_n;
    current = c->current[0] != 0.0 || c->current[1] != 0.0;
    for (i = 0; i < 6; i++) in[IN_X + i] = p->x[i];
    for (i = 0; i < 3; i++) {
        in[IN_TAU + i] = tau[i];
        in[IN_DC + i] = p->d_c[i];
        in[IN_W + i] = p->w[i];
    }
    in[IN_VC] = c->current[0];
    in[IN_VC + 1] = c->current[1];
    plant_rk4(p->veh, in, substeps, h, current, x);
    return 0;
}

int auvftc_plant_step(auvftc_plant *plant, const double tau[3], double h, auvftc_err *err)
{
    auvftc_plant next;
    double x[6];
    char a[40], list[160];
    int i;
    for (i = 0; i < 3; i++)   /* the slave's input check: a non-finite input is rejected */
        if (!isfinite(tau[i]))
            return auvftc_fail(err, "input 'tau.%s' = %s is not finite", INPUT_NAMES[i],
                               auvftc_repr_real(tau[i], a));
    if (!(h > 0 && isfinite(h)))   /* the slave's do_step */
        return auvftc_fail(err, "communication step size %s must be positive and finite",
                           auvftc_repr_real(h, a));
    if (plant->cfg.integrator == AUVFTC_INTEGRATOR_SOLVE_IVP) {
        if (integrate_dop853(plant, tau, h, x, err)) return -1;
    } else if (integrate_rk4(plant, tau, h, x, err)) {
        return -1;
    }
    for (i = 0; i < 6; i++)
        if (!isfinite(x[i]))
            return auvftc_fail(err, "plant state became non-finite at t = %s s (tau = %s)",
                               auvftc_repr_real(plant->t + h, a), auvftc_repr_list(tau, 3, list));
    /* Plant.step: commit, then advance the held forces and measure (on a copy: the
     * streams move only when the step succeeds) */
    next = *plant;
    for (i = 0; i < 6; i++) next.x[i] = x[i];
    next.t = plant->t + h;
    drift_step(plant->d_c, next.cfg.drift_sigma, next.cfg.drift_bound, h, &next.rng_drift,
               next.d_c);
    process_force(next.cfg.process_std, &next.rng_process, next.w);
    measure(&next.cfg, next.x, &next.rng_measurement, next.y);
    /* a drawn force or measurement can overflow with absurd noise settings (1e308):
     * Plant.step refuses such a step as it refuses a non-finite state */
    for (i = 0; i < 6; i++)
        if (!isfinite(next.y[i]) || (i < 3 && !(isfinite(next.d_c[i]) && isfinite(next.w[i]))))
            return auvftc_fail(err, "the drift force, process force or measurement became "
                               "non-finite at t = %s s (check 'meas_std', 'process_std' and "
                               "'drift_sigma')", auvftc_repr_real(next.t, a));
    /* the aiding sensors after everything else, from their own streams (Plant.step:
     * x, y, d_c and w are those without them); a refusal leaves the plant unchanged */
    if (next.aiding_cfg.enabled &&
        (aiding_advance(&next.aiding, &next.aiding_cfg, h, err) ||
         aiding_measure(&next.aiding, &next.aiding_cfg, next.t, next.x, err)))
        return -1;
    *plant = next;
    return 0;
}
