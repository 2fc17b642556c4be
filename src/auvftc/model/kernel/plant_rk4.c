/* One communication step of the simulated AUV in compiled code (SPEC §1; docs/performance.md).
 *
 * plant_rk4 computes what auvftc.model.plant.Plant._integrate computes for the fixed-step
 * "rk4" integrator: `substeps` classical RK4 steps of h / substeps over the communication
 * step h, with the applied input tau, the NED drift force d_c and the body-frame process
 * force w held (zero-order hold), of
 *   - without a current: x_dot = f(x, tau, 1, d_c, w)  (auvftc.model.dynamics._f_tuple,
 *     thesis eq. 2.10), as dynamics.integrate steps it;
 *   - with a constant NED current V_c: x_dot = f_current(x, ...)  (eq. 2.17-2.18: the
 *     hydrodynamic terms act on nu_r = nu - J(psi)^T [V_c, 0]), as Plant._integrate steps it.
 * The scalar expressions follow the Python code term by term and in the same order, and the
 * library is compiled in strict ISO C (no floating-point contraction), so the two paths give
 * the same state to the last bit with the same libm.
 *
 * Pure C11, no Python: linked into the C plant core (standalone/c/plant_core.c), which the
 * Python plant runs through ctypes (standalone/c/plant_core_lib.c, auvftc.model.kernel.core).
 */
#include <math.h>

/* the model (SPEC §1): the vehicle constants V_* (packed as
 * auvftc.model.kernel.pack_vehicle) and auv_xdot (dynamics._xdot) */
#include "auv_dynamics.h"

/* the input vector (plant_core.c integrate_rk4): x, tau, d_c (NED), w (body), V_c */
enum { IN_X = 0, IN_TAU = 6, IN_DC = 9, IN_W = 12, IN_VC = 15, IN_SIZE = 17 };

#define NX 6

static void f_body(const double *k, const double *x, const double *tau, const double *dc,
                   const double *w, double *out)
{
    /* dynamics._forces with gamma = 1 (tau is the applied input), then _xdot */
    const double c = cos(x[2]), s = sin(x[2]);
    const double f1 = tau[0] + c * dc[0] + s * dc[1] + w[0];
    const double f2 = tau[1] - s * dc[0] + c * dc[1] + w[1];
    const double f3 = tau[2] + dc[2] + w[2];
    auv_xdot(k, x, f1, f2, f3, out);
}

static void f_current(const double *k, const double *x, const double *tau, const double *dc,
                      const double *w, const double *vc, double *out)
{
    /* dynamics.f_current: f at the relative velocity, plus the current's kinematics */
    const double c = cos(x[2]), s = sin(x[2]);
    const double u_c = c * vc[0] + s * vc[1];
    const double v_c = -s * vc[0] + c * vc[1];
    double xr[NX];
    int i;
    for (i = 0; i < NX; i++) xr[i] = x[i];
    xr[3] -= u_c;
    xr[4] -= v_c;
    f_body(k, xr, tau, dc, w, out);
    out[0] += vc[0];
    out[1] += vc[1];
    out[3] += x[5] * v_c;
    out[4] -= x[5] * u_c;
}

static void deriv(const double *k, const double *x, const double *in, int current,
                  double *out)
{
    if (current)
        f_current(k, x, in + IN_TAU, in + IN_DC, in + IN_W, in + IN_VC, out);
    else
        f_body(k, x, in + IN_TAU, in + IN_DC, in + IN_W, out);
}

/*
 * plant_rk4: the state after one communication step.
 *
 * veh      (24)  vehicle constants (V_*)
 * in       (17)  x (6) [m, m, rad, m/s, m/s, rad/s], tau (3) [N, N, N m], d_c (3, NED)
 *                [N, N, N m], w (3, body) [N, N, N m], V_c (2, NED) [m/s] (IN_*)
 * substeps       RK4 steps (>= 1) of h / substeps [s]
 * h              communication step [s]
 * current        1: integrate f_current with V_c; 0: f (V_c unused)
 * out      (6)   x(t + h)
 * Returns 0 (a non-finite state is the caller's to report, as on the reference path).
 */
int plant_rk4(const double *veh, const double *in, int substeps, double h, int current,
              double *out)
{
    double x[NX], xs[NX], k1[NX], k2[NX], k3[NX], k4[NX];
    const double hs = h / substeps;
    int i, st;
    for (i = 0; i < NX; i++) x[i] = in[IN_X + i];
    for (st = 0; st < substeps; st++) {
        /* dynamics._rk4_tuple / the loop of Plant._integrate */
        deriv(veh, x, in, current, k1);
        for (i = 0; i < NX; i++) xs[i] = x[i] + 0.5 * hs * k1[i];
        deriv(veh, xs, in, current, k2);
        for (i = 0; i < NX; i++) xs[i] = x[i] + 0.5 * hs * k2[i];
        deriv(veh, xs, in, current, k3);
        for (i = 0; i < NX; i++) xs[i] = x[i] + hs * k3[i];
        deriv(veh, xs, in, current, k4);
        for (i = 0; i < NX; i++)
            x[i] = x[i] + hs / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    for (i = 0; i < NX; i++) out[i] = x[i];
    return 0;
}
