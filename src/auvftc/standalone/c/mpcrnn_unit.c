/* The standalone MPCRNN FMU: its variables (auvftc.fmi.units.ControllerSlave, the same
 * model description) mapped onto the MPC-RNN core (mpcrnn_core.h). */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "auvftc_fmi2.h"
#include "auvftc_settings.h"
#include "auvftc_vehicle.h"
#include "mpcrnn_core.h"

static const char *const STATE[] = {"x", "y", "psi", "u", "v", "r"};
static const char *const INPUT[] = {"X", "Y", "N"};
static const char *const NED[] = {"x", "y"};
static const char *const I3[] = {"[1]", "[2]", "[3]"};

typedef struct {
    mpcrnn_core core;
    int i_x_hat[6], i_gamma[3], i_d_hat[2], i_Pw[3], i_adapting;
    int i_tau[3], i_level_psi, i_level_xy, i_solve_time, i_violation, i_iterations;
    int i_status, i_fallback;
} MPCUnit;

/* ---- the settings API over mpcrnn_fields ---------------------------------------------- */
static void field(size_t i, auvftc_setting_info *out)
{
    const mpcrnn_field *f = &mpcrnn_fields[i];
    out->key = f->key;
    out->type = (int)f->type;     /* MPCRNN_REAL.. MPCRNN_CHOICE = AUVFTC_SET_REAL.. */
    out->count = f->count;
    out->rows = f->rows;
    out->fmu_parameter = f->fmu_parameter;
}

AUVFTC_SETTINGS_SETTERS(mpcrnn, mpcrnn_config)

static void reset_table(void *cfg, const char *table)
{
    mpcrnn_config defaults;
    mpcrnn_config_defaults(&defaults);
    mpcrnn_config *c = (mpcrnn_config *)cfg;
    if (strcmp(table, "reference") == 0) c->reference = defaults.reference;
    else if (strcmp(table, "qp_settings") == 0) c->qp_settings = defaults.qp_settings;
    else if (strcmp(table, "excitation") == 0) c->excitation = defaults.excitation;
}

static const auvftc_settings_api API = {0, field, mpcrnn_api_set_real, mpcrnn_api_set_diag,
                                        mpcrnn_api_set_int, mpcrnn_api_set_choice,
                                        mpcrnn_api_preset, reset_table};

/* ---- the reference.* parameters (ControllerSlave._reference) -------------------------- */
static int reals3(const auvftc_store *s, const char *prefix, double *out, auvftc_err *err)
{
    int idx[3];
    if (auvftc_indices(s, prefix, I3, 3, AUVFTC_REAL, idx, err) != 0) return -1;
    for (int k = 0; k < 3; k++) out[k] = s->num[idx[k]];
    return 0;
}

/* "t x y psi; t x y psi; ..." (numbers separated by blanks or commas, never evaluated) */
static int parse_waypoints(const char *text, mpcrnn_config *cfg, auvftc_err *err)
{
    double times[MPCRNN_WAYPOINTS_MAX], points[3 * MPCRNN_WAYPOINTS_MAX];
    int n = 0, j = 0;
    const char *p = text;
    while (*p != '\0') {
        const char *end = strchr(p, ';');
        size_t len = end ? (size_t)(end - p) : strlen(p);
        char chunk[1024];
        if (len >= sizeof chunk)
            return auvftc_fail(err, "parameter 'reference.waypoints', waypoint %d: too long",
                               j + 1);
        memcpy(chunk, p, len);
        chunk[len] = '\0';
        p = end ? end + 1 : p + len;
        for (char *c = chunk; *c; c++)
            if (*c == ',') *c = ' ';
        char *q = chunk;
        while (*q == ' ' || *q == '\t' || *q == '\n' || *q == '\r') q++;
        if (*q == '\0') continue;                 /* an empty chunk, as Python skips it */
        j++;
        double row[4];
        int got = 0;
        while (*q != '\0') {
            char *stop;
            errno = 0;
            double v = strtod(q, &stop);
            if (stop == q)
                return auvftc_fail(err, "parameter 'reference.waypoints', waypoint %d: "
                                   "could not convert '%s' to a number", j, q);
            if (got < 4) row[got] = v;
            got++;
            q = stop;
            while (*q == ' ' || *q == '\t' || *q == '\n' || *q == '\r') q++;
        }
        if (got != 4)
            return auvftc_fail(err, "parameter 'reference.waypoints', waypoint %d: expected "
                               "'t x y psi', got %d numbers", j, got);
        if (n >= MPCRNN_WAYPOINTS_MAX)
            return auvftc_fail(err, "parameter 'reference.waypoints': more than %d "
                               "waypoints (the standalone FMU's capacity)",
                               MPCRNN_WAYPOINTS_MAX);
        times[n] = row[0];
        for (int k = 0; k < 3; k++) points[3 * n + k] = row[1 + k];
        n++;
    }
    if (n == 0) return auvftc_fail(err, "parameter 'reference.waypoints' is empty");
    if (mpcrnn_config_set_real(cfg, "reference.times", times, n, err) != 0) return -1;
    return mpcrnn_config_set_real(cfg, "reference.points", points, 3 * n, err);
}

static int reference_parameters(const auvftc_store *s, mpcrnn_config *cfg, auvftc_err *err)
{
    int i = auvftc_index(s, "reference.kind", AUVFTC_STRING, err);
    if (i < 0) return -1;
    const char *kind = auvftc_str(s, i);
    if (kind[0] == '\0') return 0;                /* keep the settings' reference */
    if (strcmp(kind, "setpoint") != 0 && strcmp(kind, "cosine") != 0 &&
        strcmp(kind, "waypoints") != 0)
        return auvftc_fail(err, "parameter 'reference.kind' must be one of (empty), "
                           "setpoint, cosine, waypoints; got '%s'", kind);
    mpcrnn_config defaults;
    mpcrnn_config_defaults(&defaults);
    cfg->reference = defaults.reference;          /* the parameters replace it whole */
    if (mpcrnn_config_set_choice(cfg, "reference.kind", kind, err) != 0) return -1;
    if (strcmp(kind, "setpoint") == 0)
        return reals3(s, "reference.point", cfg->reference.point, err);
    if (strcmp(kind, "cosine") == 0)
        return reals3(s, "reference.offset", cfg->reference.offset, err) ||
               reals3(s, "reference.amplitude", cfg->reference.amplitude, err) ||
               reals3(s, "reference.omega", cfg->reference.omega, err) ||
               reals3(s, "reference.phase", cfg->reference.phase, err) ? -1 : 0;
    if ((i = auvftc_index(s, "reference.waypoints", AUVFTC_STRING, err)) < 0) return -1;
    return parse_waypoints(auvftc_str(s, i), cfg, err);
}

/* ---- the unit ------------------------------------------------------------------------- */
static int bind(MPCUnit *u, const auvftc_store *s, auvftc_err *err)
{
    const auvftc_type R = AUVFTC_REAL;
    if (auvftc_indices(s, "x_hat.", STATE, 6, R, u->i_x_hat, err) != 0 ||
        auvftc_indices(s, "gamma_hat", I3, 3, R, u->i_gamma, err) != 0 ||
        auvftc_indices(s, "d_hat.", NED, 2, R, u->i_d_hat, err) != 0 ||
        auvftc_indices(s, "Pw_diag", I3, 3, R, u->i_Pw, err) != 0 ||
        auvftc_indices(s, "tau_cmd.", INPUT, 3, R, u->i_tau, err) != 0)
        return -1;
    if ((u->i_adapting = auvftc_index(s, "adapting", AUVFTC_BOOLEAN, err)) < 0 ||
        (u->i_level_psi = auvftc_index(s, "excitation_level.psi", R, err)) < 0 ||
        (u->i_level_xy = auvftc_index(s, "excitation_level.xy", R, err)) < 0 ||
        (u->i_solve_time = auvftc_index(s, "solve_time", R, err)) < 0 ||
        (u->i_violation = auvftc_index(s, "violation", R, err)) < 0 ||
        (u->i_iterations = auvftc_index(s, "qp_iterations", AUVFTC_INTEGER, err)) < 0 ||
        (u->i_status = auvftc_index(s, "status", AUVFTC_INTEGER, err)) < 0 ||
        (u->i_fallback = auvftc_index(s, "fallback", AUVFTC_BOOLEAN, err)) < 0)
        return -1;
    return 0;
}

static int configure(void *core, auvftc_store *s, const char *resources, auvftc_err *err)
{
    MPCUnit *u = (MPCUnit *)core;
    auvftc_settings_api api = API;
    api.n_fields = mpcrnn_n_fields;
    if (bind(u, s, err) != 0) return -1;
    int i = auvftc_index(s, "model", AUVFTC_STRING, err);
    if (i < 0) return -1;
    auvftc_vehicle vehicle;
    if (auvftc_load_vehicle(auvftc_str(s, i), resources, &vehicle, err) != 0) return -1;
    mpcrnn_config cfg;
    mpcrnn_config_defaults(&cfg);
    /* the reference parameters are checked first, as ControllerSlave.configure does */
    mpcrnn_config probe = cfg;
    if (reference_parameters(s, &probe, err) != 0) return -1;
    if (auvftc_apply_settings(&cfg, &api, s, err) != 0) return -1;
    if (reference_parameters(s, &cfg, err) != 0) return -1;
    if (mpcrnn_core_init(&u->core, &cfg, &vehicle, err) != 0) return -1;
    for (int k = 0; k < 3; k++) s->num[u->i_tau[k]] = u->core.cfg.u0[k];
    return 0;
}

static int sample(void *core, auvftc_store *s, double t_k, auvftc_err *err)
{
    MPCUnit *u = (MPCUnit *)core;
    mpcrnn_inputs in;
    const double *v = s->num;
    for (int k = 0; k < 6; k++) in.x_hat[k] = v[u->i_x_hat[k]];
    for (int k = 0; k < 3; k++) {
        in.gamma_hat[k] = v[u->i_gamma[k]];
        in.Pw_diag[k] = v[u->i_Pw[k]];
    }
    for (int k = 0; k < 2; k++) in.d_hat[k] = v[u->i_d_hat[k]];
    in.adapting = v[u->i_adapting] != 0;
    const double started = auvftc_wall_time();
    if (mpcrnn_core_sample(&u->core, t_k, &in, err) != 0) return -1;
    const double took = auvftc_wall_time() - started;
    const mpcrnn_outputs *o = &u->core.out;
    double *w = s->num;
    for (int k = 0; k < 3; k++) w[u->i_tau[k]] = o->tau_cmd[k];
    w[u->i_level_psi] = o->excitation_level[0];
    w[u->i_level_xy] = o->excitation_level[1];
    w[u->i_solve_time] = took > 0 ? took : 0.0;
    w[u->i_violation] = o->violation;
    w[u->i_iterations] = o->qp_iterations;
    w[u->i_status] = o->status;
    w[u->i_fallback] = o->fallback ? 1.0 : 0.0;
    if (o->status != 0) {   /* ControllerSlave.sample logs it as a warning */
        auvftc_fail(err, "t = %g s: %s", t_k, o->status_text);
        return AUVFTC_WARNING;
    }
    return 0;
}

static double sample_period(const void *core)
{
    return ((const MPCUnit *)core)->core.cfg.Ts;
}

const auvftc_unit auvftc_unit_MPCRNN = {
    "MPCRNN", sizeof(MPCUnit), configure, sample_period, NULL, sample};
