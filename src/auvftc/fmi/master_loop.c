/* The master's communication steps in C (auvftc.fmi.master, docs/spec.md §10): the same
 * Gauss-Seidel and Jacobi loops as Master.step, over the FMUs' own fmi2 functions.
 *
 * Why: a step of the E4.2 loop is 16 FMI calls; through fmpy's Python wrappers and the
 * master's own Python they cost about 110 us, more than the four standalone FMUs compute
 * (docs/performance.md, "The standalone C FMUs"). Here each call is a C call.
 *
 * Layout (filled by auvftc.fmi.loop): `latest` holds every unit's outputs as last read,
 * unit after unit (Reals first, then Integers and Booleans in the model description's
 * order), which is also the layout of one recorded row. A unit's inputs name the index in
 * `latest` of the output that feeds them. Values are doubles in `latest`; Integer and
 * Boolean outputs are stored as 0.0/1.0/..., and converted back on the way in, as
 * Master._feed does.
 *
 * Statuses: doStep answering more than fmi2Warning stops the run (Master._do_step); a get
 * or set answering more than fmi2Warning stops it too (fmpy raises for those). On a stop
 * the failure is written to fail[0..3] = (unit index, call, status, step) and the number
 * of completed steps is returned; the rows of completed steps are written.
 */
#include <stddef.h>
#include <string.h>

typedef void *fmi2Component;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef int fmi2Status;

typedef fmi2Status (*set_real_fn)(fmi2Component, const fmi2ValueReference *, size_t,
                                  const fmi2Real *);
typedef fmi2Status (*get_real_fn)(fmi2Component, const fmi2ValueReference *, size_t,
                                  fmi2Real *);
typedef fmi2Status (*set_int_fn)(fmi2Component, const fmi2ValueReference *, size_t,
                                 const fmi2Integer *);
typedef fmi2Status (*get_int_fn)(fmi2Component, const fmi2ValueReference *, size_t,
                                 fmi2Integer *);
typedef fmi2Status (*do_step_fn)(fmi2Component, fmi2Real, fmi2Real, fmi2Boolean);

/* fmi2Warning: the worst status a run goes on after */
#define LOOP_WARNING 1
/* the largest number of Integer or Boolean variables of one unit's call */
#define LOOP_SCALAR_MAX 256

/* the calls, as fail[1] names them (auvftc.fmi.loop.CALLS, same order) */
enum { CALL_SET_REAL = 0, CALL_SET_INTEGER, CALL_SET_BOOLEAN, CALL_DO_STEP, CALL_GET_REAL,
       CALL_GET_INTEGER, CALL_GET_BOOLEAN };

/* One unit. Mirrored field for field by auvftc.fmi.loop.Unit (ctypes.Structure). */
typedef struct {
    fmi2Component component;
    set_real_fn set_real;
    get_real_fn get_real;
    set_int_fn set_integer;
    get_int_fn get_integer;
    set_int_fn set_boolean;
    get_int_fn get_boolean;
    do_step_fn do_step;
    /* inputs: value references and the index in `latest` of their sources */
    int n_in_real, n_in_int, n_in_bool;
    const fmi2ValueReference *in_real_vr, *in_int_vr, *in_bool_vr;
    const int *in_real_src, *in_int_src, *in_bool_src;
    /* outputs: value references; they are written to latest[offset ...] */
    int n_out_real, n_out_int, n_out_bool;
    const fmi2ValueReference *out_real_vr, *out_int_vr, *out_bool_vr;
    /* the Integer/Boolean outputs in model-description order: kind (0 Integer, 1
     * Boolean) and index into that kind's read */
    int n_out_other;
    const int *other_kind, *other_index;
    int offset;
} loop_unit;

static int feed(const loop_unit *u, const double *from, int *fail)
{
    fmi2Real reals[LOOP_SCALAR_MAX * 4];
    fmi2Integer ints[LOOP_SCALAR_MAX];
    int i;
    fmi2Status s;
    if (u->n_in_real > 0) {
        for (i = 0; i < u->n_in_real; i++) reals[i] = from[u->in_real_src[i]];
        s = u->set_real(u->component, u->in_real_vr, (size_t)u->n_in_real, reals);
        if (s > LOOP_WARNING) { fail[1] = CALL_SET_REAL; fail[2] = s; return -1; }
    }
    if (u->n_in_int > 0) {
        for (i = 0; i < u->n_in_int; i++) ints[i] = (fmi2Integer)from[u->in_int_src[i]];
        s = u->set_integer(u->component, u->in_int_vr, (size_t)u->n_in_int, ints);
        if (s > LOOP_WARNING) { fail[1] = CALL_SET_INTEGER; fail[2] = s; return -1; }
    }
    if (u->n_in_bool > 0) {
        for (i = 0; i < u->n_in_bool; i++) ints[i] = from[u->in_bool_src[i]] != 0.0;
        s = u->set_boolean(u->component, u->in_bool_vr, (size_t)u->n_in_bool, ints);
        if (s > LOOP_WARNING) { fail[1] = CALL_SET_BOOLEAN; fail[2] = s; return -1; }
    }
    return 0;
}

static int read_outputs(const loop_unit *u, double *latest, int *fail)
{
    fmi2Integer ints[LOOP_SCALAR_MAX], bools[LOOP_SCALAR_MAX];
    double *out = latest + u->offset;
    int i;
    fmi2Status s;
    if (u->n_out_real > 0) {
        s = u->get_real(u->component, u->out_real_vr, (size_t)u->n_out_real, out);
        if (s > LOOP_WARNING) { fail[1] = CALL_GET_REAL; fail[2] = s; return -1; }
    }
    if (u->n_out_int > 0) {
        s = u->get_integer(u->component, u->out_int_vr, (size_t)u->n_out_int, ints);
        if (s > LOOP_WARNING) { fail[1] = CALL_GET_INTEGER; fail[2] = s; return -1; }
    }
    if (u->n_out_bool > 0) {
        s = u->get_boolean(u->component, u->out_bool_vr, (size_t)u->n_out_bool, bools);
        if (s > LOOP_WARNING) { fail[1] = CALL_GET_BOOLEAN; fail[2] = s; return -1; }
    }
    for (i = 0; i < u->n_out_other; i++)
        out[u->n_out_real + i] = u->other_kind[i] == 0
                                     ? (double)ints[u->other_index[i]]
                                     : (bools[u->other_index[i]] != 0 ? 1.0 : 0.0);
    return 0;
}

static int step_unit(const loop_unit *u, double t, double h, int *fail)
{
    fmi2Status s = u->do_step(u->component, t, h, 1);
    if (s > LOOP_WARNING) { fail[1] = CALL_DO_STEP; fail[2] = s; return -1; }
    return 0;
}

int auvftc_loop_check(const loop_unit *units, int n_units);
int auvftc_loop_run(const loop_unit *units, const int *order, int n_units, int jacobi,
                    int loop_break, double h, long long k0, int steps, double *latest,
                    double *snapshot, int width, double *rows, int *fail);

/* 0 if every unit's Integer/Boolean calls fit the fixed buffers, else the index + 1 of
 * the first unit that does not (auvftc.fmi.loop then runs the Python loop) */
int auvftc_loop_check(const loop_unit *units, int n_units)
{
    int i;
    for (i = 0; i < n_units; i++) {
        const loop_unit *u = &units[i];
        if (u->n_in_real > 4 * LOOP_SCALAR_MAX || u->n_in_int > LOOP_SCALAR_MAX ||
            u->n_in_bool > LOOP_SCALAR_MAX || u->n_out_int > LOOP_SCALAR_MAX ||
            u->n_out_bool > LOOP_SCALAR_MAX)
            return i + 1;
    }
    return 0;
}

/* `steps` communication steps from t_k = k0 h (t computed as k h, as Master.step does).
 * order: the step order (unit indices); loop_break: its index (Gauss-Seidel), ignored by
 * Jacobi. latest (width): the outputs as last read, updated; snapshot (width): scratch;
 * rows (steps x width): the recorded outputs of each step. Returns the completed steps;
 * fail[0..3] as the header says when that is fewer than `steps`. */
int auvftc_loop_run(const loop_unit *units, const int *order, int n_units, int jacobi,
                    int loop_break, double h, long long k0, int steps, double *latest,
                    double *snapshot, int width, double *rows, int *fail)
{
    int k, j;
    for (k = 0; k < steps; k++) {
        const double t = (double)(k0 + k) * h;
        double *row = rows + (size_t)k * (size_t)width;
        fail[3] = k;
        if (jacobi) {
            memcpy(snapshot, latest, (size_t)width * sizeof(double));
            memcpy(row, latest, (size_t)width * sizeof(double));
            for (j = 0; j < n_units; j++) {
                fail[0] = order[j];
                if (feed(&units[order[j]], snapshot, fail)) return k;
            }
            for (j = 0; j < n_units; j++) {
                fail[0] = order[j];
                if (step_unit(&units[order[j]], t, h, fail)) return k;
            }
            for (j = 0; j < n_units; j++) {
                fail[0] = order[j];
                if (read_outputs(&units[order[j]], latest, fail)) return k;
            }
        } else {
            const loop_unit *lb = &units[loop_break];
            const int lb_width = lb->n_out_real + lb->n_out_other;
            memcpy(snapshot, latest + lb->offset, (size_t)lb_width * sizeof(double));
            for (j = 0; j < n_units; j++) {
                const loop_unit *u = &units[order[j]];
                fail[0] = order[j];
                if (feed(u, latest, fail) || step_unit(u, t, h, fail) ||
                    read_outputs(u, latest, fail))
                    return k;
            }
            memcpy(row, latest, (size_t)width * sizeof(double));
            memcpy(row + lb->offset, snapshot, (size_t)lb_width * sizeof(double));
        }
    }
    return steps;
}
