/* The AUV 3-DOF model shared by the compiled kernels (SPEC §1; docs/performance.md).
 *
 * Included by plant_rk4.c (this folder), ../../controllers/kernel/mpc_build.c and
 * ../../observers/kernel/dual_ekf_step.c, each compiled into its own library by
 * auvftc.clib (whose library key hashes this header too, so editing it rebuilds them).
 *
 * The model is Fossen's horizontal-plane model (thesis eq. 2.10, SPEC §1):
 *   eta_dot = J(psi) nu,                          eta = [x, y, psi], nu = [u, v, r],
 *   M nu_dot + C(nu) nu + D(nu) nu = f,
 *   J(psi) = [[c, -s, 0], [s, c, 0], [0, 0, 1]],  c = cos psi, s = sin psi,
 *   C(nu) nu = [-(m22 v + m23 r) r, m11 u r, (m22 v + m23 r) u - m11 u v],
 *   D(nu) nu = D_lin nu + D_quad |nu| nu (element-wise),
 *   f = diag(gamma) tau + J(psi)^T d_c + w  (auvftc.model.dynamics._forces),
 * so x_dot = [J(psi) nu, M^-1 (f - C(nu) nu - D(nu) nu)].
 * The scalar expressions follow auvftc.model.dynamics term by term and in the same order;
 * the kernels are compiled in strict ISO C (no floating-point contraction), so every
 * includer gets the same bits as the Python reference's operation order.
 *
 * Pure C11 header: static inline functions only (an includer that does not use one gets
 * no code and no warning for it).
 */
#ifndef AUVFTC_AUV_DYNAMICS_H
#define AUVFTC_AUV_DYNAMICS_H

#include <math.h>
#include <string.h>

/* vehicle constants, packed by the Python wrapper (auvftc.model.kernel.pack_vehicle):
 * m11, m22, m23 [kg, kg, kg m], M^-1 (9, row-major), D_lin (9, row-major), D_quad (3) */
enum { V_M11 = 0, V_M22 = 1, V_M23 = 2, V_MI = 3, V_DL = 12, V_DQ = 21, V_SIZE = 24 };

/* x_dot of the state x = [x, y, psi, u, v, r] under the body-frame force f = (f1, f2, f3)
 * (auvftc.model.dynamics._xdot, same operation order) */
static inline void auv_xdot(const double *k, const double *x, double f1, double f2,
                            double f3, double *out)
{
    const double psi = x[2], u = x[3], v = x[4], r = x[5];
    const double c = cos(psi), s = sin(psi);
    const double m11 = k[V_M11], m22 = k[V_M22], m23 = k[V_M23];
    const double *mi = k + V_MI, *dl = k + V_DL, *dq = k + V_DQ;
    const double a = m22 * v + m23 * r;
    const double g1 = f1 + a * r - (dl[0] * u + dl[1] * v + dl[2] * r) - dq[0] * fabs(u) * u;
    const double g2 = f2 - m11 * u * r - (dl[3] * u + dl[4] * v + dl[5] * r)
                      - dq[1] * fabs(v) * v;
    const double g3 = (f3 - (a * u - m11 * u * v) - (dl[6] * u + dl[7] * v + dl[8] * r)
                       - dq[2] * fabs(r) * r);
    out[0] = c * u - s * v;
    out[1] = s * u + c * v;
    out[2] = r;
    out[3] = mi[0] * g1 + mi[1] * g2 + mi[2] * g3;
    out[4] = mi[3] * g1 + mi[4] * g2 + mi[5] * g3;
    out[5] = mi[6] * g1 + mi[7] * g2 + mi[8] * g3;
}

/* x_dot = f(x, tau, gamma, d_c, w = 0) of the prediction models (the MPC's and the dual
 * EKF's): dynamics._f_tuple with w = 0, i.e. _forces (the "+ 0.0" is the zero w, kept for
 * the reference's operation order), then _xdot */
static inline void auv_f_model(const double *k, const double *x, const double *tau,
                               const double *gam, const double *dc, double *out)
{
    const double c = cos(x[2]), s = sin(x[2]);
    const double f1 = gam[0] * tau[0] + c * dc[0] + s * dc[1] + 0.0;
    const double f2 = gam[1] * tau[1] - s * dc[0] + c * dc[1] + 0.0;
    const double f3 = gam[2] * tau[2] + dc[2] + 0.0;
    auv_xdot(k, x, f1, f2, f3, out);
}

/* the discrete model F (dynamics.integrate): x = x0 after `substeps` classical RK4 steps
 * (or explicit Euler steps if `euler`) of Ts / substeps of auv_f_model, tau, gamma and d_c
 * held (SPEC §3); x may be x0 */
static inline void auv_model_F(const double *k, const double *x0, const double *tau,
                               const double *gam, const double *dc, double Ts,
                               int substeps, int euler, double *x)
{
    double k1[6], k2[6], k3[6], k4[6], xs[6];
    const double h = Ts / substeps;
    int i, st;
    for (i = 0; i < 6; i++) x[i] = x0[i];
    for (st = 0; st < substeps; st++) {
        auv_f_model(k, x, tau, gam, dc, k1);
        if (euler) {
            for (i = 0; i < 6; i++) x[i] = x[i] + h * k1[i];
            continue;
        }
        /* dynamics._rk4_tuple */
        for (i = 0; i < 6; i++) xs[i] = x[i] + 0.5 * h * k1[i];
        auv_f_model(k, xs, tau, gam, dc, k2);
        for (i = 0; i < 6; i++) xs[i] = x[i] + 0.5 * h * k2[i];
        auv_f_model(k, xs, tau, gam, dc, k3);
        for (i = 0; i < 6; i++) xs[i] = x[i] + h * k3[i];
        auv_f_model(k, xs, tau, gam, dc, k4);
        for (i = 0; i < 6; i++)
            x[i] = x[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
}

/* A = df/dx of auv_f_model at (x, d_c) (auvftc.model.dynamics.jacobians), written into the
 * first 6 rows and columns of the n x n row-major A (n >= 6; the rest of A is zeroed):
 *   rows 0-2: d(J(psi) nu)/dx;
 *   rows 3-5: M^-1 (d(J(psi)^T d_c)/dpsi) in column 2, -M^-1 dN/dnu in columns 3-5, with
 *             dN/dnu = d(C(nu) nu)/dnu + D_lin + 2 diag(D_quad |nu|). */
static inline void auv_jacobian_x(const double *k, const double *x, const double *dc, int n,
                                  double *A)
{
    const double psi = x[2], u = x[3], v = x[4], r = x[5];
    const double c = cos(psi), s = sin(psi);
    const double m11 = k[V_M11], m22 = k[V_M22], m23 = k[V_M23];
    const double *mi = k + V_MI, *dl = k + V_DL, *dq = k + V_DQ;
    const double nu_abs[3] = {fabs(u), fabs(v), fabs(r)};
    double dn[9], dfp[3];
    int i, j, l;
    dn[0] = 0.0;
    dn[1] = -m22 * r;
    dn[2] = -m22 * v - 2.0 * m23 * r;
    dn[3] = m11 * r;
    dn[4] = 0.0;
    dn[5] = m11 * u;
    dn[6] = (m22 - m11) * v + m23 * r;
    dn[7] = (m22 - m11) * u;
    dn[8] = m23 * u;
    for (i = 0; i < 3; i++)
        for (j = 0; j < 3; j++)
            dn[3 * i + j] += dl[3 * i + j] + (i == j ? 2.0 * dq[i] * nu_abs[i] : 0.0);
    memset(A, 0, (size_t)n * n * sizeof(double));
    A[0 * n + 2] = -s * u - c * v;
    A[1 * n + 2] = c * u - s * v;
    A[0 * n + 3] = c;
    A[0 * n + 4] = -s;
    A[1 * n + 3] = s;
    A[1 * n + 4] = c;
    A[2 * n + 5] = 1.0;
    dfp[0] = -s * dc[0] + c * dc[1];
    dfp[1] = -c * dc[0] - s * dc[1];
    dfp[2] = 0.0;
    for (i = 0; i < 3; i++) {
        double acc = 0.0;
        for (l = 0; l < 3; l++) acc += mi[3 * i + l] * dfp[l];
        A[(3 + i) * n + 2] = acc;
        for (j = 0; j < 3; j++) {
            double m = 0.0;
            for (l = 0; l < 3; l++) m += mi[3 * i + l] * dn[3 * l + j];
            A[(3 + i) * n + 3 + j] = -m;
        }
    }
}

#endif /* AUVFTC_AUV_DYNAMICS_H */
