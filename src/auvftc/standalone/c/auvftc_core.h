/* The contract between the standalone FMI layer (auvftc_fmi2.c) and a unit's C core.
 *
 * A core is the unit's whole sample (or communication step) in C: what the Python
 * library object of the unit computes, to 1e-9 relative (the plant and the fault blocks
 * to the last bit), with the numpy path of the library as its test oracle.
 *
 * Rules every core follows, so that the FMI layer stays generic:
 *   - its whole state is one plain struct (no pointers: arrays of fixed capacity), so
 *     fmi2GetFMUstate / fmi2SetFMUstate / serialisation are a copy of the struct;
 *   - no global mutable state and no I/O: instances in several threads are independent;
 *   - a function that cannot do its work leaves the state as it was, writes one message
 *     to `err` that names the FMU variable (as the Python FMU's message does) and
 *     returns a nonzero code; it never prints, aborts or exits;
 *   - bounded work: every loop is bounded by a size or by an explicit cap it checks.
 */
#ifndef AUVFTC_CORE_H
#define AUVFTC_CORE_H

#include <stddef.h>

#define AUVFTC_ERR_LEN 1024

typedef struct {
    char text[AUVFTC_ERR_LEN];
} auvftc_err;

/* printf-style message into err (truncated to AUVFTC_ERR_LEN - 1); returns -1 */
int auvftc_fail(auvftc_err *err, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 2, 3)))
#endif
    ;

/* The 3-DOF vehicle of docs/spec.md §1 as the model files (models/<name>.toml) give it. */
typedef struct {
    double M[9];        /* inertia incl. added mass, row-major 3x3 [kg, kg.m, kg.m2] */
    double D_lin[9];    /* linear damping, row-major 3x3 */
    double D_quad[3];   /* quadratic damping magnitudes of |u|u, |v|v, |r|r */
    double tau_min[3], tau_max[3];   /* actuator limits [N, N, N.m] */
    double r_max, psi_max;           /* output limits [rad/s, rad] */
} auvftc_vehicle;

#endif
