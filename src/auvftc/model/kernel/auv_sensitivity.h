/* The prediction of the discrete model F under an input plan and its exact derivative
 * (SPEC §3, §6; auvftc.model.dynamics.rollout_sensitivity is the numpy oracle).
 *
 * Included by ../../controllers/kernel/rollout.c (the NMPC's SQP and MPC-NPLT of the
 * Python orchestration) and by the standalone MPCRNN core, so the arithmetic exists once.
 *
 * The plan U holds Nu input blocks (3 each); block j is applied at step j and the last one
 * is held from step Nu - 1 to N - 1. The derivative is propagated forward through every
 * classical RK4 stage (RK4 on the variational equation X' = A(x) X + B E_j, with
 * A = df/dx at the stage states and B = df/dtau = [0; M^-1 diag(gamma)]), so it is the
 * derivative of the discrete model, not of the continuous one.
 *
 * Pure C11 header: static inline functions only.
 */
#ifndef AUVFTC_AUV_SENSITIVITY_H
#define AUVFTC_AUV_SENSITIVITY_H

#include <math.h>
#include <string.h>

#include "auv_dynamics.h"

/* doubles of work auv_rollout_sensitivity needs for a plan of Nu blocks */
#define AUV_SENS_WORK(Nu) (6 * 6 + 6 * 3 * (size_t)(Nu) * 6)

/* the tangent's stage derivative K = A(xs) T + Bu on the first c columns (nd wide rows):
 * A (6 x 6) at the stage state xs, T = Xc + a K_prev (or Xc if Kp is NULL), Bu non-zero only
 * on the columns of block j (rows 3-5) */
static inline void auv_sens_stage(const double *k, const double *xs, const double *dc,
                                  const double *Xc, const double *Kp, double a,
                                  const double *Bj, int j, int c, int nd, double *A,
                                  double *T, double *K)
{
    int r, l, col;
    auv_jacobian_x(k, xs, dc, 6, A);
    for (r = 0; r < 6; r++)
        for (col = 0; col < c; col++)
            T[r * nd + col] = Kp ? Xc[r * nd + col] + a * Kp[r * nd + col]
                                 : Xc[r * nd + col];
    for (r = 0; r < 6; r++) {
        double *kr = K + (size_t)r * nd;
        for (col = 0; col < c; col++) {
            double acc = 0.0;
            for (l = 0; l < 6; l++) acc += A[r * 6 + l] * T[l * nd + col];
            kr[col] = acc;
        }
        if (r >= 3)
            for (col = 0; col < 3; col++) kr[3 * j + col] += Bj[(r - 3) * 3 + col];
    }
}

/* Y (N x 6, rows x(1)..x(N)) and dY (6N x 3Nu row-major, dY[6i + a][3j + b] =
 * d x_a(i+1) / d U[j][b]) of the plan U (Nu x 3) from x0, gamma and the NED drift force dc
 * held, `substeps` RK4 steps of Ts / substeps per sample. work: AUV_SENS_WORK(Nu) doubles.
 * Returns 0, or 1 if the prediction or its derivative is not finite. */
static inline int auv_rollout_sensitivity(const double *k, const double *x0, const double *U,
                                          int N, int Nu, const double *gam, const double *dc,
                                          double Ts, int substeps, double *Y, double *dY,
                                          double *work)
{
    const int nd = 3 * Nu;
    const double h = Ts / substeps;
    const double *mi = k + V_MI;
    double Bj[9], xk[6], xs[6], k1[6], k2[6], k3[6], k4[6];
    double *A = work, *X = work + 36, *T = X + 6 * nd, *K1 = T + 6 * nd, *K2 = K1 + 6 * nd,
           *K3 = K2 + 6 * nd, *K4 = K3 + 6 * nd;
    double bad = 0.0;
    int i, st, r, col, a, b;
    for (a = 0; a < 3; a++)
        for (b = 0; b < 3; b++) Bj[3 * a + b] = mi[3 * a + b] * gam[b];
    memset(X, 0, 6 * (size_t)nd * sizeof(double));
    memcpy(xk, x0, sizeof xk);
    for (i = 0; i < N; i++) {
        const int j = i < Nu - 1 ? i : Nu - 1;
        const int c = 3 * (j + 1);          /* columns that can be non-zero so far */
        const double *tau = U + 3 * j;
        for (st = 0; st < substeps; st++) {
            auv_f_model(k, xk, tau, gam, dc, k1);
            auv_sens_stage(k, xk, dc, X, NULL, 0.0, Bj, j, c, nd, A, T, K1);
            for (r = 0; r < 6; r++) xs[r] = xk[r] + 0.5 * h * k1[r];
            auv_f_model(k, xs, tau, gam, dc, k2);
            auv_sens_stage(k, xs, dc, X, K1, 0.5 * h, Bj, j, c, nd, A, T, K2);
            for (r = 0; r < 6; r++) xs[r] = xk[r] + 0.5 * h * k2[r];
            auv_f_model(k, xs, tau, gam, dc, k3);
            auv_sens_stage(k, xs, dc, X, K2, 0.5 * h, Bj, j, c, nd, A, T, K3);
            for (r = 0; r < 6; r++) xs[r] = xk[r] + h * k3[r];
            auv_f_model(k, xs, tau, gam, dc, k4);
            auv_sens_stage(k, xs, dc, X, K3, h, Bj, j, c, nd, A, T, K4);
            for (r = 0; r < 6; r++)
                xk[r] = xk[r] + (h / 6.0) * (k1[r] + 2.0 * k2[r] + 2.0 * k3[r] + k4[r]);
            for (r = 0; r < 6; r++)
                for (col = 0; col < c; col++) {
                    const size_t e = (size_t)r * nd + col;
                    X[e] = X[e] + (h / 6.0) * (K1[e] + 2.0 * K2[e] + 2.0 * K3[e] + K4[e]);
                }
        }
        for (r = 0; r < 6; r++) {
            Y[6 * i + r] = xk[r];
            bad += xk[r] * 0.0;
            memcpy(dY + (size_t)(6 * i + r) * nd, X + (size_t)r * nd,
                   (size_t)nd * sizeof(double));
            for (col = 0; col < c; col++) bad += X[r * nd + col] * 0.0;
        }
        if (bad != 0.0 || bad != bad) return 1;   /* NaN or inf anywhere */
    }
    return 0;
}

#endif /* AUVFTC_AUV_SENSITIVITY_H */
