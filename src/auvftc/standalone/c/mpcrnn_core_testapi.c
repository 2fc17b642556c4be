/* Test-only entry points of the MPCRNN core (tests/test_standalone_mpcrnn.py): flat arrays
 * in and out, so that ctypes can drive mpcrnn_core.c without mirroring its structs
 * (linked with auvftc_core.c). Not part of the FMU: the FMI layer calls the core directly.
 */
#include "mpcrnn_core.h"

#include <stdarg.h>
#include <stdio.h>
#include <string.h>
#include <time.h>

/* sizeof: 0 mpcrnn_config, 1 mpcrnn_core, 2 auvftc_err */
size_t mpcrnn_test_sizeof(int which)
{
    return which == 0 ? sizeof(mpcrnn_config)
                      : (which == 1 ? sizeof(mpcrnn_core) : sizeof(auvftc_err));
}

size_t mpcrnn_test_n_fields(void) { return mpcrnn_n_fields; }

/* row i of the field table: key (return), ints [type, count, rows, fmu_parameter, list,
 * width, n_choices], offsets [offset, len_offset] */
const char *mpcrnn_test_field(int i, int *ints, size_t *offsets)
{
    const mpcrnn_field *f = &mpcrnn_fields[i];
    int n = 0;
    if (f->choices)
        while (f->choices[n]) n++;
    ints[0] = (int)f->type;
    ints[1] = f->count;
    ints[2] = f->rows;
    ints[3] = f->fmu_parameter;
    ints[4] = f->list;
    ints[5] = f->width;
    ints[6] = n;
    offsets[0] = f->offset;
    offsets[1] = f->len_offset;
    return f->key;
}

const char *mpcrnn_test_field_choice(int i, int j) { return mpcrnn_fields[i].choices[j]; }

/* veh: M (9), D_lin (9), D_quad (3), tau_min (3), tau_max (3), r_max, psi_max */
int mpcrnn_test_init(mpcrnn_core *core, const mpcrnn_config *cfg, const double *veh,
                     auvftc_err *err)
{
    auvftc_vehicle v;
    memcpy(v.M, veh, 9 * sizeof(double));
    memcpy(v.D_lin, veh + 9, 9 * sizeof(double));
    memcpy(v.D_quad, veh + 18, 3 * sizeof(double));
    memcpy(v.tau_min, veh + 21, 3 * sizeof(double));
    memcpy(v.tau_max, veh + 24, 3 * sizeof(double));
    v.r_max = veh[27];
    v.psi_max = veh[28];
    return mpcrnn_core_init(core, cfg, &v, err);
}

/* in (15): x_hat (6), gamma_hat (3), d_hat (2), Pw_diag (3), adapting;
 * out (10): tau_cmd (3), excitation_level (2), violation, qp_iterations, status, fallback,
 * solve_time */
static void unpack_in(const double *in, mpcrnn_inputs *u)
{
    memcpy(u->x_hat, in, 6 * sizeof(double));
    memcpy(u->gamma_hat, in + 6, 3 * sizeof(double));
    memcpy(u->d_hat, in + 9, 2 * sizeof(double));
    memcpy(u->Pw_diag, in + 11, 3 * sizeof(double));
    u->adapting = in[14] != 0.0;
}

static void pack_out(const mpcrnn_outputs *o, double *out)
{
    memcpy(out, o->tau_cmd, 3 * sizeof(double));
    memcpy(out + 3, o->excitation_level, 2 * sizeof(double));
    out[5] = o->violation;
    out[6] = o->qp_iterations;
    out[7] = o->status;
    out[8] = o->fallback;
    out[9] = o->solve_time;
}

int mpcrnn_test_sample(mpcrnn_core *core, double t, const double *in, double *out,
                       char *status_text, auvftc_err *err)
{
    mpcrnn_inputs u;
    int rc;
    unpack_in(in, &u);
    rc = mpcrnn_core_sample(core, t, &u, err);
    if (rc == 0) {
        pack_out(&core->out, out);
        strcpy(status_text, core->out.status_text);
    }
    return rc;
}

static double now_s(void)
{
    struct timespec ts;
    timespec_get(&ts, TIME_UTC);   /* C11, also in the Windows UCRT */
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* n samples (rows of 15 inputs at times t[k]) in one call; outs: n rows of 10, the wall
 * time of each sample in secs. Stops at the first error (returns its sample index + 1). */
int mpcrnn_test_run(mpcrnn_core *core, int n, const double *t, const double *in, double *outs,
                    double *secs, auvftc_err *err)
{
    int k;
    for (k = 0; k < n; k++) {
        mpcrnn_inputs u;
        double t0;
        unpack_in(in + 15 * k, &u);
        t0 = now_s();
        if (mpcrnn_core_sample(core, t[k], &u, err)) return k + 1;
        secs[k] = now_s() - t0;
        pack_out(&core->out, outs + 10 * k);
    }
    return 0;
}
