/* The MPCRNN core as one shared library for ctypes: the Python MPCNPL's fast path
 * (src/auvftc/controllers/kernel/core.py, docs/controllers.md "The compiled fast path")
 * and tests/test_standalone_mpcrnn.py drive the same C sample the standalone MPCRNN FMU
 * runs, so the numerics of one MPC-RNN sample exist once.
 *
 * A unity build: the core and everything it links (standalone/build.py STANDALONE_UNITS
 * ["MPCRNN"], plus auvftc_core.c of the FMI layer) are included as source, so that
 * auvftc.clib compiles one file and hashes every included file into the library's key
 * (an edited kernel rebuilds this library too). tests/test_standalone_mpcrnn.py checks
 * that every C file of that list is included here; file-scope (static) names must
 * therefore differ between the included files, or be renamed around their #include.
 *
 * The entry points take flat arrays, so that Python needs no mirror of the structs: the
 * config is set through the core's field table (mpcrnn_config_set_*), the core and the
 * config are opaque buffers of mpcrnn_lib_sizeof bytes.
 */
#include "mpcrnn_core.c"
#include "auvftc_core.c"
#include "../../controllers/kernel/mpc_build.c"
#include "../../qp/rnn_fast.c"
/* the dense QP solvers of qp_backend "daqp" / "osqp" in C (auvftc_qp_dense.h): its static
 * cholesky would clash with rnn_fast.c's in this one translation unit, so it is renamed
 * here (a new clash fails the build of this file, test_standalone_mpcrnn.py) */
#define cholesky auvftc_qp_dense_cholesky
#include "auvftc_qp_dense.c"
#undef cholesky

#include <time.h>

/* sizeof: 0 mpcrnn_config, 1 mpcrnn_core, 2 auvftc_err */
size_t mpcrnn_lib_sizeof(int which)
{
    return which == 0 ? sizeof(mpcrnn_config)
                      : (which == 1 ? sizeof(mpcrnn_core) : sizeof(auvftc_err));
}

size_t mpcrnn_lib_n_fields(void) { return mpcrnn_n_fields; }

/* row i (< mpcrnn_lib_n_fields) of the field table: key (return), ints [type, count, rows,
 * fmu_parameter, list, width, n_choices], offsets [offset, len_offset] */
const char *mpcrnn_lib_field(int i, int *ints, size_t *offsets)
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

/* choice j (< n_choices) of field i */
const char *mpcrnn_lib_field_choice(int i, int j) { return mpcrnn_fields[i].choices[j]; }

/* mpcrnn_core_init with the vehicle flat: veh (29) = M (9), D_lin (9), D_quad (3),
 * tau_min (3), tau_max (3), r_max, psi_max */
int mpcrnn_lib_init(mpcrnn_core *core, const mpcrnn_config *cfg, const double *veh,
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
 * solve_time (0: the core has no clock) */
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

/* One sample of the Python controller (controllers/kernel/core.py): io (28) = the inputs
 * (15, as above), u(k-1) (3: the controller's own, so that Controller.reset(u0) and the
 * core agree), then the outputs (10, as above) written on success; scratch: NULL or
 * mpcrnn_core_scratch_layout doubles (then it holds the sample's QP data); text (64):
 * the status text ("solved", "max_iter", "fallback:<reason>"). Returns mpcrnn_core_sample's
 * code (err naming the input; the core unchanged). */
int mpcrnn_lib_step(mpcrnn_core *core, double t, double *io, double *scratch, char *text,
                    auvftc_err *err)
{
    mpcrnn_inputs u;
    double u_prev[3];
    unpack_in(io, &u);
    memcpy(u_prev, core->u_prev, sizeof u_prev);
    memcpy(core->u_prev, io + 15, sizeof u_prev);
    if (mpcrnn_core_sample_into(core, t, &u, scratch, err)) {
        memcpy(core->u_prev, u_prev, sizeof u_prev);   /* unchanged on error */
        return -1;
    }
    pack_out(&core->out, io + 18);
    memcpy(text, core->out.status_text, sizeof core->out.status_text);
    return 0;
}

/* Controller.reset(u0): mpcrnn_core_reset with u(k-1) = u0 (3; within the limits) */
void mpcrnn_lib_reset(mpcrnn_core *core, const double *u0)
{
    mpcrnn_core_reset(core);
    memcpy(core->u_prev, u0, 3 * sizeof(double));
    memcpy(core->out.tau_cmd, u0, 3 * sizeof(double));
}

/* the state the Python controller reads back (8): has_warm, has_pred_next, pred_next (6:
 * y(k+1|k) of the DMC offset) */
void mpcrnn_lib_state(const mpcrnn_core *core, double *out)
{
    out[0] = core->has_warm;
    out[1] = core->has_pred_next;
    memcpy(out + 2, core->pred_next, 6 * sizeof(double));
}

/* one sample with flat in (15) and out (10) and the status text (64) */
int mpcrnn_lib_sample(mpcrnn_core *core, double t, const double *in, double *out,
                      char *status_text, auvftc_err *err)
{
    mpcrnn_inputs u;
    unpack_in(in, &u);
    if (mpcrnn_core_sample(core, t, &u, err)) return -1;
    pack_out(&core->out, out);
    memcpy(status_text, core->out.status_text, sizeof core->out.status_text);
    return 0;
}

static double now_s(void)
{
    struct timespec ts;
    timespec_get(&ts, TIME_UTC);   /* C11, also in the Windows UCRT */
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* n samples (rows of 15 inputs at times t[k]) in one call; outs: n rows of 10, the wall
 * time of each sample in secs. Stops at the first error (returns its sample index + 1). */
int mpcrnn_lib_run(mpcrnn_core *core, int n, const double *t, const double *in, double *outs,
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
